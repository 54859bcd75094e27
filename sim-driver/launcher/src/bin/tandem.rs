//! `tandem`: run the pipeline, watch it, swap a stage, talk to it. The
//! command line is parsed here; each subcommand's body is in
//! `tandem_launcher::cli`. The exit code says how it went
//! (`tandem_launcher::exit::ExitCode`, the README's table).

use clap::{Parser, Subcommand};
use std::path::PathBuf;
use tandem_launcher::cli;
use tandem_launcher::exit::{bad_input, ExitCode};
use tandem_launcher::output::JsonArgs;

#[derive(Parser, Debug)]
#[command(
    name = "tandem",
    version,
    about = "A robot team carrying an object behind a walking person: the real-time pipeline"
)]
struct Cli {
    /// Log level or filter (`info`, `debug`, `warn,tandem_stages=debug`);
    /// overrides RUST_LOG, and the run's processes get it too.
    #[arg(long, global = true, value_name = "FILTER")]
    log_level: Option<String>,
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
        #[command(flatten)]
        json: JsonArgs,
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
    /// The person's wearable: alerts, choices, guide path; in this
    /// terminal, or as a web page for a phone with --web.
    Hmi {
        #[arg(long)]
        run_id: Option<String>,
        /// Serve the wearable as a web page on http://127.0.0.1:PORT
        /// (default 8080) instead of this terminal.
        #[arg(long, value_name = "PORT", num_args = 0..=1, default_missing_value = "8080")]
        web: Option<u16>,
    },
    /// Configuration helpers.
    Config {
        #[command(subcommand)]
        what: ConfigCmd,
    },
    /// List the built-in scenarios.
    Scenarios,
    /// Every scenario, ours against the baseline MPC, over K seeds
    /// (lockstep): a Markdown table, or JSON with --json / --json-out.
    Eval(cli::eval::EvalArgs),
    /// The MPC's own cost terms around each scenario's gap or box, ours
    /// against the baseline (lockstep, one seed), next to what D_cost and
    /// D_prog judged: a Markdown table and costs_<scenario>.png.
    Costs(cli::costs::CostsArgs),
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
    let cli = Cli::parse();
    if let Some(level) = &cli.log_level {
        // The run's processes read RUST_LOG; set before any thread starts.
        std::env::set_var("RUST_LOG", level);
    }
    tandem_pipeline::logging::init("tandem", cli.log_level.as_deref());
    let done = |r: anyhow::Result<()>| r.map(|()| ExitCode::Success);
    let result = match cli.command {
        Cmd::Run(a) => cli::run::run(a),
        Cmd::Status { run_id, json } => done(cli::status::run(run_id, &json)),
        Cmd::Swap { stage, bin, run_id } => done(cli::swap::run(stage, bin, run_id)),
        Cmd::Hmi { run_id, web } => done(cli::hmi::run(run_id, web)),
        Cmd::Config { what } => done(match what {
            ConfigCmd::PrintDefault => cli::config::print_default(),
            ConfigCmd::Check { file } => cli::config::check(&file).map_err(bad_input),
        }),
        Cmd::Scenarios => done(cli::scenarios::run()),
        Cmd::Eval(a) => cli::eval::run(a),
        Cmd::Costs(a) => cli::costs::run(a),
        Cmd::Soak(a) => cli::soak::run(a),
        Cmd::Replay(a) => cli::replay::run(a),
    };
    let code = result.unwrap_or_else(|e| {
        tracing::error!("{e:#}");
        ExitCode::of_error(&e)
    });
    std::process::exit(code.code());
}
