//! The `tandem` command: it starts a run's processes (every stage and the
//! sim-driver), watches their health, restarts and swaps them, answers the
//! control socket, and merges the world's record with the stages' reports
//! into `summary.json` and the plots (`launch`, `plots`); `eval` and `soak`
//! run many scenarios back to back (`eval`), `eval --tracks` replays
//! recorded pedestrians (`recorded`), and `costs` sets the planner's cost
//! terms beside what the supervisor judged (`costs`, drawn by `cost_plot`). Each subcommand of the `tandem`
//! binary is a module of `cli`. `exit` holds the exit codes, `output` what
//! `--json` means, `progress` the progress display and `child_logs` the
//! children's warnings repeated on the launcher's terminal.

pub mod child_logs;
pub mod cli;
pub mod contract;
pub mod cost_plot;
pub mod costs;
pub mod eval;
pub mod exit;
pub mod launch;
pub mod output;
pub mod plots;
pub mod progress;
pub mod recorded;
pub mod team;

pub use tandem_map::Vec2;
