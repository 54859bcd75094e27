//! prediction stage process: `HumanFix` → `Forecast`
//! (`tandem_stages::stage::prediction`).

use anyhow::Result;
use clap::Parser;
use tandem_pipeline::*;
use tandem_stages::stage::prediction::PredictionStage;
use tandem_stages::StageFiles;

#[derive(Parser, Debug)]
#[command(
    version,
    about = "tandem prediction stage: particle forecast tube of the person"
)]
struct Args {
    #[command(flatten)]
    stage: StageArgs,
    #[command(flatten)]
    files: StageFiles,
}

fn main() {
    let args = Args::parse();
    tandem_pipeline::logging::init("prediction", None);
    if let Err(e) = run(args) {
        tracing::error!("{e:#}");
        std::process::exit(1);
    }
}

fn run(args: Args) -> Result<()> {
    let cfg = args.files.load_config()?;
    let map = args.files.load_map()?;
    let mut rt = Runtime::new(StageId::Prediction, args.stage)?;
    let input = In::<HumanFix>::new(&rt.node)?;
    let mut stage = PredictionStage::new(cfg.prediction.clone(), map, args.files.seed, &rt.node)?;
    rt.serve(&input, &mut stage)?;
    Ok(())
}
