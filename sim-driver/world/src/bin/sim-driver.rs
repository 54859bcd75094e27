//! sim-driver: the world and the clock of a run. Publishes a `SensorFrame`
//! per tick, applies the newest valid `Command` (braking when none is
//! fresher than `command_timeout`), plays the scripted person who answers
//! alerts, and records ground truth for the summary
//! (`tandem_sim::driver`).

use anyhow::Result;
use clap::Parser;
use std::path::PathBuf;
use tandem_pipeline::StageArgs;
use tandem_sim::driver::{self, DriverOptions};
use tandem_sim::scenario::Scenario;

#[derive(Parser, Debug)]
#[command(
    version,
    about = "tandem's sim-driver: world, clock and scripted person"
)]
struct Args {
    #[command(flatten)]
    stage: StageArgs,
    /// Built-in scenario name.
    #[arg(long, default_value = "integrated")]
    scenario: String,
    /// Scenario file (overrides --scenario).
    #[arg(long)]
    scenario_file: Option<PathBuf>,
    #[arg(long, default_value_t = 1)]
    seed: u64,
    /// End after this much sim time (default: the scenario's).
    #[arg(long)]
    duration: Option<f64>,
    /// A supervisor is part of the run: in lockstep, also wait for its
    /// `Directive` of each frame.
    #[arg(long)]
    supervisor: bool,
    /// Lockstep with a recorder: publish frame k+1 only after the
    /// recorder's mark of frame k, so the recording loses nothing.
    #[arg(long)]
    await_recorder: bool,
    /// Never apply a command older than this many periods.
    #[arg(long, default_value_t = 2)]
    command_timeout_periods: u64,
    /// Lockstep: give up waiting for a frame's command after this long.
    #[arg(long, default_value_t = 3000)]
    lockstep_timeout_ms: u64,
    /// Realtime runs under `SCHED_FIFO`: wake the machine stall probe
    /// (one thread per CPU, 10 above `--rt-priority`) every this many ms,
    /// to tell late commands during machine stalls from the pipeline's
    /// own; 0 turns it off.
    #[arg(long, default_value_t = 0.0)]
    machine_probe_ms: f64,
    /// Keep running this long after the task completed, seconds.
    #[arg(long, default_value_t = 2.0)]
    linger_s: f64,
}

fn main() {
    let args = Args::parse();
    tandem_pipeline::logging::init("sim-driver", None);
    if let Err(e) = run(args) {
        tracing::error!("{e:#}");
        std::process::exit(1);
    }
}

fn run(args: Args) -> Result<()> {
    let scenario = match &args.scenario_file {
        Some(p) => Scenario::from_file(p)?,
        None => Scenario::built_in(&args.scenario)?,
    };
    let opts = DriverOptions {
        stage: args.stage,
        seed: args.seed,
        duration: args.duration,
        supervisor: args.supervisor,
        await_recorder: args.await_recorder,
        command_timeout_periods: args.command_timeout_periods,
        lockstep_timeout_ms: args.lockstep_timeout_ms,
        machine_probe_ms: args.machine_probe_ms,
        linger_s: args.linger_s,
    };
    driver::run(scenario, opts)
}
