//! tandem's recorder: a passive subscriber of every service of a run that
//! writes `recording.mcap` in the run folder and, with `--live`, serves the
//! same channels on a Foxglove WebSocket. It is never on the command path:
//! no stage waits for it, and iceoryx2's safe overflow lets a slow recorder
//! lose its own oldest samples (counted as seq gaps) instead of stalling a
//! publisher.
//!
//! - [`channels`]: the MCAP channels: one raw channel per service (the
//!   `#[repr(C)]` bytes, encoding [`channels::RAW_ENCODING`]), the layout
//!   version in each channel's metadata, and which bytes a replay compares.
//! - [`scene`]: the Foxglove `SceneUpdate` a viewer shows (robots, bar,
//!   person estimate, forecast tube, sensed obstacles).
//! - [`record`]: the recorder loop (`tandem-recorder` is a short main).
//! - [`reader`]: reads a recording back and refuses foreign, truncated or
//!   other-layout files with a clear error (`tandem replay`, tests).

pub mod channels;
pub mod reader;
pub mod record;
pub mod scene;

pub use channels::{Recorded, RAW_ENCODING};
pub use reader::{Recording, RecordingError};
