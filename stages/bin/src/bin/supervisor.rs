//! supervisor stage process: `PlannerStatus` (+ `SensorFrame`, `HumanFix`,
//! `HumanChoice`) → `Directive`, `Alert`, `GuidePath`
//! (`tandem_stages::stage::supervisor`, which also describes the handover
//! of an episode at a swap and after a restart).

use anyhow::Result;
use clap::Parser;
use tandem_pipeline::*;
use tandem_stages::stage::supervisor::SupervisorStage;
use tandem_stages::StageFiles;

#[derive(Parser, Debug)]
#[command(
    version,
    about = "tandem supervisor stage: dual-trigger failsafe and shared-autonomy protocol"
)]
struct Args {
    #[command(flatten)]
    stage: StageArgs,
    #[command(flatten)]
    files: StageFiles,
}

fn main() {
    let args = Args::parse();
    tandem_pipeline::logging::init("supervisor", None);
    if let Err(e) = run(args) {
        tracing::error!("{e:#}");
        std::process::exit(1);
    }
}

fn run(args: Args) -> Result<()> {
    let cfg = args.files.load_config()?;
    let map = args.files.load_map()?;
    let mut rt = Runtime::new(StageId::Supervisor, args.stage)?;
    let input = In::<PlannerStatus>::new(&rt.node)?;
    let mut stage = SupervisorStage::new(cfg.supervisor.clone(), map, &rt)?;
    rt.serve(&input, &mut stage)?;
    Ok(())
}
