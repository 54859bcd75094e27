//! `tandem-bench`: benchmarks of tandem. Every subcommand prints a Markdown
//! table a person can paste into an issue and, with `--json`, writes the
//! same numbers as JSON. Benchmarks report time; tests never assert on it.

use clap::{Parser, Subcommand};

mod perception;
mod prediction;

#[derive(Parser, Debug)]
#[command(name = "tandem-bench", about = "tandem benchmarks: Markdown tables and JSON")]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand, Debug)]
enum Command {
    /// Print payload sizes of every message layout.
    Layouts,
    /// Perception accuracy against its baselines, ns per update, Fig. 6/7 PNGs.
    Perception(perception::PerceptionArgs),
    /// Prediction coverage, ADE/FDE against constant velocity, particles
    /// inside obstacles, time per forecast, a PNG of one tube.
    Prediction(prediction::PredictionArgs),
}

fn main() {
    let cli = Cli::parse();
    let result: anyhow::Result<()> = match cli.command {
        Command::Layouts => {
            println!("| service | bytes |\n|---|---|");
            for (name, size) in tandem_pipeline::payload_sizes() {
                println!("| {name} | {size} |");
            }
            Ok(())
        }
        Command::Perception(args) => perception::run(&args),
        Command::Prediction(args) => prediction::run(&args),
    };
    if let Err(e) = result {
        eprintln!("tandem-bench: {e:#}");
        std::process::exit(1);
    }
}
