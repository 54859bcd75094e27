//! `tandem`: run the pipeline, watch it, swap a stage, talk to it. The
//! command line is parsed here; each subcommand's body is in
//! `tandem_launcher::cli`.

use clap::{Parser, Subcommand};
use std::path::PathBuf;
use tandem_launcher::cli;

#[derive(Parser, Debug)]
#[command(
    name = "tandem",
    version,
    about = "A robot team carrying an object behind a walking person: the real-time pipeline"
)]
struct Cli {
    #[command(subcommand)]
    command: Cmd,
}

#[derive(Subcommand, Debug)]
enum Cmd {
    /// Run a scenario with every stage as its own process.
    Run(cli::run::RunArgs),
    /// List the running stages of a run with pid, rate, misses, latency.
    Status {
        #[arg(long)]
        run_id: Option<String>,
        /// Print JSON instead of a table.
        #[arg(long)]
        json: bool,
    },
    /// Replace a running stage process without stopping the others.
    Swap {
        /// perception, prediction, planner or supervisor.
        stage: String,
        /// Binary to start instead of the current one.
        #[arg(long)]
        bin: Option<PathBuf>,
        #[arg(long)]
        run_id: Option<String>,
    },
    /// The person's wearable in this terminal: alerts, choices, guide path.
    Hmi {
        #[arg(long)]
        run_id: Option<String>,
    },
    /// Configuration helpers.
    Config {
        #[command(subcommand)]
        what: ConfigCmd,
    },
    /// List the built-in scenarios.
    Scenarios,
    /// Every scenario, ours against the baseline MPC, over K seeds
    /// (lockstep): a Markdown table, and JSON with --json.
    Eval(cli::eval::EvalArgs),
    /// Play a recording's inputs into a fresh pipeline (or one stage) in
    /// lockstep and compare its outputs with the recording.
    Replay(cli::replay::ReplayArgs),
    /// Randomised seeded scenarios back to back for a wall-clock duration:
    /// true/false positives and misses per trigger, and throughput.
    Soak(cli::soak::SoakArgs),
}

#[derive(Subcommand, Debug)]
enum ConfigCmd {
    /// Print the built-in default configuration (copy it to start your own).
    PrintDefault,
    /// Check a configuration file.
    Check { file: PathBuf },
}

fn main() {
    let result = match Cli::parse().command {
        Cmd::Run(a) => cli::run::run(a),
        Cmd::Status { run_id, json } => cli::status::run(run_id, json),
        Cmd::Swap { stage, bin, run_id } => cli::swap::run(stage, bin, run_id),
        Cmd::Hmi { run_id } => cli::hmi::run(run_id),
        Cmd::Config { what } => match what {
            ConfigCmd::PrintDefault => cli::config::print_default(),
            ConfigCmd::Check { file } => cli::config::check(&file),
        },
        Cmd::Scenarios => cli::scenarios::run(),
        Cmd::Eval(a) => cli::eval::run(a),
        Cmd::Soak(a) => cli::soak::run(a),
        Cmd::Replay(a) => cli::replay::run(a),
    };
    if let Err(e) = result {
        eprintln!("tandem: {e:#}");
        std::process::exit(1);
    }
}
