//! planner stage process: `Forecast` (+ `SensorFrame`, `Directive`) →
//! `Command` and `PlannerStatus` (`tandem_stages::stage::planner`). With
//! `--baseline` it runs the deterministic MPC.

use anyhow::Result;
use clap::Parser;
use tandem_pipeline::*;
use tandem_planner::Controller;
use tandem_stages::stage::planner::{PlannerStage, Timing};
use tandem_stages::StageFiles;

#[derive(Parser, Debug)]
#[command(
    version,
    about = "tandem planner stage: stochastic MPC (or the baseline MPC)"
)]
struct Args {
    #[command(flatten)]
    stage: StageArgs,
    #[command(flatten)]
    files: StageFiles,
    /// Run the deterministic baseline MPC.
    #[arg(long)]
    baseline: bool,
}

fn main() {
    let args = Args::parse();
    tandem_pipeline::logging::init("planner", None);
    if let Err(e) = run(args) {
        tracing::error!("{e:#}");
        std::process::exit(1);
    }
}

fn run(args: Args) -> Result<()> {
    let mut cfg = args.files.load_config()?;
    if args.baseline {
        cfg.planner.controller = Controller::Baseline;
    }
    let map = args.files.load_map()?;
    let timing = Timing::of(&args.stage);
    let mut rt = Runtime::new(StageId::Planner, args.stage)?;
    let input = In::<Forecast>::new(&rt.node)?;
    let mut stage = PlannerStage::new(cfg.planner.clone(), map, timing, &rt.node)?;
    rt.serve(&input, &mut stage)?;
    Ok(())
}
