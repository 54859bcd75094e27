//! The world side of tandem: the simulated robots, bar, person, obstacles
//! and UWB sensor (DESIGN section 2), scenario files, the metrics a run is
//! judged by, and the `sim-driver` and `tandem` processes.
//!
//! The sim-driver is the clock of a run: it publishes `SensorFrame`s at the
//! fixed rate and applies the newest valid `Command`. Downstream stages do
//! not know it is a simulator.

pub mod eval;
pub mod launch;
pub mod metrics;
pub mod person;
pub mod plots;
pub mod recorded;
pub mod route;
pub mod scenario;
pub mod uwb;
pub mod world;

pub use tandem_map::Vec2;
