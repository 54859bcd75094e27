//! The person's wearable (paper 3.2), the `tandem-hmi` process: it shows
//! the supervisor's alert, its three choices, the team's state and the
//! guide path, and sends the person's choice on `HumanChoice`; in a
//! terminal (keys), or as a web page for a phone or watch (`--web PORT`,
//! buttons and a map to tap a redirect goal on).
//!
//! - [`state`]: what the wearable knows and shows, and the checks a
//!   choice passes before it goes out (plain data, unit-tested).
//! - [`ports`]: the run's samples in, the choice out (iceoryx2).
//! - [`web`]: the page's HTTP server (axum; server-sent events).
//!
//! The texts shared with the supervisor's vocabulary (the alert screen,
//! "Sent: wait.") are `tandem_supervisor::hmi`.

pub mod ports;
pub mod state;
pub mod web;

pub use ports::{Polled, Wearable};
pub use state::{Answer, ChoiceError, ChoiceRequest, Source, WearableState};
