//! perception stage process: `SensorFrame` → `HumanFix`
//! (`tandem_stages::stage::perception`).

use anyhow::Result;
use clap::Parser;
use tandem_pipeline::*;
use tandem_stages::stage::perception::PerceptionStage;
use tandem_stages::StageFiles;

#[derive(Parser, Debug)]
#[command(
    version,
    about = "tandem perception stage: UWB ranges to one person position"
)]
struct Args {
    #[command(flatten)]
    stage: StageArgs,
    #[command(flatten)]
    files: StageFiles,
}

fn main() {
    let args = Args::parse();
    tandem_pipeline::logging::init("perception", None);
    if let Err(e) = run(args) {
        tracing::error!("{e:#}");
        std::process::exit(1);
    }
}

fn run(args: Args) -> Result<()> {
    let cfg = args.files.load_config()?;
    let mut rt = Runtime::new(StageId::Perception, args.stage)?;
    let input = In::<SensorFrame>::new(&rt.node)?;
    let mut stage = PerceptionStage::new(cfg.perception.clone(), &rt.node)?;
    rt.serve(&input, &mut stage)?;
    Ok(())
}
