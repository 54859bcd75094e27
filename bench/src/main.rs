//! `tandem-bench`: benchmarks of tandem. Every subcommand prints a Markdown
//! table a person can paste into an issue and, with `--json`, writes the
//! same numbers as JSON. Benchmarks report time; tests never assert on it.

use clap::{Parser, Subcommand};

mod child;
mod e2e;
mod ipc;
mod kkt;
mod load;
mod machine;
mod perception;
mod prediction;
mod recorded;
mod report;
mod solver;

#[derive(Parser, Debug)]
#[command(
    name = "tandem-bench",
    version,
    about = "tandem benchmarks: Markdown tables and JSON"
)]
struct Cli {
    /// Log level or filter (`info`, `debug`, ...); overrides RUST_LOG.
    #[arg(long, global = true, value_name = "FILTER")]
    log_level: Option<String>,
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand, Debug)]
enum Command {
    /// Print payload sizes of every message layout.
    Layouts,
    /// One hop and a 4-hop chain of the stage runtime against bare
    /// iceoryx2, per payload and wait strategy, with receiver CPU.
    Ipc(ipc::IpcArgs),
    /// The whole pipeline via `tandem run` at several rates, idle and
    /// loaded, S-MPC and baseline: e2e, per-stage hop/compute, misses, CPU.
    E2e(e2e::E2eArgs),
    /// Child processes of the benches (IPC peers, load spinners).
    #[command(hide = true)]
    Child(child::ChildArgs),
    /// Perception accuracy against its baselines, ns per update, Fig. 6/7 PNGs.
    Perception(perception::PerceptionArgs),
    /// Prediction coverage, ADE/FDE against constant velocity, particles
    /// inside obstacles, time per forecast, a PNG of one tube.
    Prediction(prediction::PredictionArgs),
    /// The planner's SQP on its dense QP against the Clarabel-subproblem
    /// SQP on recorded or loaded instances, plus scaling in M, H, robots
    /// and obstacles.
    Solver(solver::SolverArgs),
    /// The interior point's KKT factorisation: the hand-written band
    /// Cholesky against faer's dense and sparse Cholesky, as a kernel and
    /// in the planner on recorded runs (`[planner] kkt_factor`).
    Kkt(kkt::KktArgs),
    /// How often and how long the CPUs themselves are unavailable (the
    /// sim-driver's machine stall probe, alone): can this machine meet a
    /// realtime pipeline's deadlines at all?
    Machine(machine::MachineArgs),
}

fn main() {
    let cli = Cli::parse();
    if let Some(level) = &cli.log_level {
        // The runs and peers it starts read RUST_LOG; no thread runs yet.
        std::env::set_var("RUST_LOG", level);
    }
    tandem_pipeline::logging::init("tandem-bench", cli.log_level.as_deref());
    let result: anyhow::Result<()> = match cli.command {
        Command::Layouts => {
            println!("| service | bytes |\n|---|---|");
            for (name, size) in tandem_pipeline::payload_sizes() {
                println!("| {name} | {size} |");
            }
            Ok(())
        }
        Command::Perception(args) => perception::run(&args),
        Command::Ipc(args) => child::SelfCommand::current()
            .and_then(|cmd| ipc::run(&args, &cmd))
            .and_then(|r| args.json.print(&r, || println!("{}", ipc::markdown(&r)))),
        Command::E2e(args) => e2e::cli(&args),
        Command::Child(args) => child::run(args),
        Command::Prediction(args) => prediction::run(&args),
        Command::Solver(args) => solver::run(&args),
        Command::Kkt(args) => kkt::run(&args),
        Command::Machine(args) => machine::run(&args),
    };
    if let Err(e) = result {
        tracing::error!("{e:#}");
        std::process::exit(tandem_launcher::exit::ExitCode::of_error(&e).code());
    }
}
