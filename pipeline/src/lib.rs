//! tandem's runtime. It knows iceoryx2, clocks, deadlines, stamps,
//! histograms and processes, and nothing of humans or robots beyond the
//! message layouts it carries.
//!
//! - [`messages`]: every sample layout and its service.
//! - [`ipc`]: a run's isolated iceoryx2 namespace, publishers/subscribers
//!   with wake-up events, opened with one set of settings.
//! - [`runtime`]: the stage loop (wait, deadline, stamp, health, control).
//! - [`stage`]: the `Stage` trait a stage process implements for it.
//! - [`state`]: a stage's handover state on disk, for a restarted process.
//! - [`logging`]: leveled logs (`tracing`, `RUST_LOG`) for every process.
//! - [`latency`]: hdrhistogram recording and HdrHistogram logs.
//! - [`clock`]: monotonic stamps and the clock modes.
//! - [`machine`]: the machine stall probe (is the CPU itself available?).
//! - [`process`]: child processes for the launcher (spawn, watch, restart).
//! - [`registry`]: which runs are alive, for `tandem status` / `swap`.

pub mod affinity;
pub mod clock;
pub mod ipc;
pub mod latency;
pub mod logging;
pub mod machine;
pub mod messages;
pub mod process;
pub mod registry;
pub mod runtime;
pub mod stage;
pub mod state;

pub use clock::{monotonic_ns, ClockMode};
/// Re-exported for processes that run their own loop (the sim-driver).
pub use iceoryx2;
pub use ipc::{In, IpcError, Out, RunContext, StageNode};
pub use messages::*;
pub use runtime::{Cycle, Event, Runtime, SeqGuard, StageArgs, WaitStrategy};
pub use stage::Stage;
/// Re-exported so binaries log through the same `tracing` as the pipeline.
pub use tracing;
