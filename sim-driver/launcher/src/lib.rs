//! The `tandem` command: it starts a run's processes (every stage and the
//! sim-driver), watches their health, restarts and swaps them, answers the
//! control socket, and merges the world's record with the stages' reports
//! into `summary.json` and the plots (`launch`, `plots`); `eval` and `soak`
//! run many scenarios back to back (`eval`), and `eval --tracks` replays
//! recorded pedestrians (`recorded`). Each subcommand of the `tandem`
//! binary is a module of `cli`.

pub mod cli;
pub mod contract;
pub mod eval;
pub mod launch;
pub mod plots;
pub mod recorded;

pub use tandem_map::Vec2;
