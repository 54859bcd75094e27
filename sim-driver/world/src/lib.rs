//! The world side of tandem: the simulated robots, bar, person, obstacles
//! and UWB sensor (DESIGN section 2), scenario files, the metrics a run is
//! judged by, and the `sim-driver` process. It links no stage algorithm:
//! the world knows the stages only by the samples they exchange.
//!
//! The sim-driver is the clock of a run: it publishes `SensorFrame`s at the
//! fixed rate and applies the newest valid `Command`. Downstream stages do
//! not know it is a simulator.

pub mod driver;
pub mod metrics;
pub mod person;
pub mod route;
pub mod scenario;
pub mod steer;
pub mod uwb;
pub mod world;

pub use tandem_map::Vec2;
