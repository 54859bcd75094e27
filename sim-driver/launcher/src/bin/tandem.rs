//! `tandem`: run the pipeline, watch it, swap a stage, talk to it.

use anyhow::{bail, Context, Result};
use clap::{Parser, Subcommand};
use std::collections::BTreeMap;
use std::path::PathBuf;
use std::time::Duration;
use tandem_launcher::contract::{Reply, Request};
use tandem_launcher::launch::{self, RunOptions, Summary};
use tandem_pipeline::registry;
use tandem_pipeline::ClockMode;
use tandem_sim::scenario::Scenario;
use tandem_stages::TandemConfig;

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
    Run(RunArgs),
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
    Eval {
        /// Seeds per scenario and controller.
        #[arg(long, default_value_t = 10)]
        seeds: u64,
        /// Only these scenarios (default: all built-in).
        #[arg(long, value_delimiter = ',')]
        scenarios: Vec<String>,
        #[arg(long)]
        config: Option<PathBuf>,
        #[arg(long, default_value = "runs/eval")]
        out: PathBuf,
        /// Write the runs as JSON to this file.
        #[arg(long)]
        json: Option<PathBuf>,
        /// Instead of the scenarios: every walk of an EWAP `obsmat` file
        /// (recorded pedestrians) replayed as the person, the team 1.5 m
        /// behind its start in an open map with a disc and a box.
        #[arg(long, conflicts_with = "scenarios")]
        tracks: Option<PathBuf>,
        /// With --tracks: only walks at least this long, seconds.
        #[arg(long, default_value_t = 12.0, requires = "tracks")]
        min_s: f64,
        /// With --tracks: UWB range noise σ, metres (the scenarios' 0.05 by
        /// default; real ranging is nearer 0.10).
        #[arg(long, requires = "tracks")]
        uwb_sigma: Option<f64>,
        /// With --tracks: probability of an NLOS range (bias +0.2-0.5 m).
        #[arg(long, requires = "tracks")]
        nlos: Option<f64>,
    },
    /// Randomised seeded scenarios back to back for a wall-clock duration:
    /// true/false positives and misses per trigger, and throughput.
    Soak {
        /// Wall-clock duration, e.g. 3600s, 60m, 1h.
        #[arg(long, default_value = "10m")]
        duration: String,
        #[arg(long, default_value_t = 1)]
        seed: u64,
        #[arg(long)]
        config: Option<PathBuf>,
        #[arg(long, default_value = "runs/soak")]
        out: PathBuf,
        #[arg(long)]
        json: Option<PathBuf>,
    },
}

#[derive(Subcommand, Debug)]
enum ConfigCmd {
    /// Print the built-in default configuration (copy it to start your own).
    PrintDefault,
    /// Check a configuration file.
    Check { file: PathBuf },
}

#[derive(clap::Args, Debug, Clone)]
struct RunArgs {
    /// Built-in scenario.
    #[arg(long, default_value = "integrated")]
    scenario: String,
    /// A scenario file of your own (overrides --scenario).
    #[arg(long)]
    scenario_file: Option<PathBuf>,
    /// Run the deterministic baseline MPC without supervisor.
    #[arg(long)]
    baseline: bool,
    #[arg(long, value_enum, default_value_t = ClockMode::Realtime)]
    clock: ClockMode,
    /// Pipeline rate in Hz (overrides the config's pipeline.rate_hz).
    #[arg(long)]
    rate: Option<f64>,
    #[arg(long, default_value_t = 1)]
    seed: u64,
    /// Sim seconds to run (default: the scenario's duration).
    #[arg(long)]
    duration: Option<f64>,
    /// Configuration file (TOML); see `tandem config print-default`.
    #[arg(long)]
    config: Option<PathBuf>,
    /// Output folder (default: a fresh folder under runs/).
    #[arg(long)]
    out: Option<PathBuf>,
    /// Print the summary as JSON.
    #[arg(long)]
    json: bool,
    /// Run id (default: generated).
    #[arg(long)]
    run_id: Option<String>,
    /// Skip the PNG plots.
    #[arg(long)]
    no_plots: bool,
    /// No live progress line.
    #[arg(long)]
    quiet: bool,
}

fn main() {
    let cli = Cli::parse();
    let result = match cli.command {
        Cmd::Run(a) => cmd_run(a),
        Cmd::Status { run_id, json } => cmd_status(run_id, json),
        Cmd::Swap { stage, bin, run_id } => cmd_swap(stage, bin, run_id),
        Cmd::Hmi { run_id } => cmd_hmi(run_id),
        Cmd::Config { what } => match what {
            ConfigCmd::PrintDefault => {
                print!("{}", TandemConfig::default().to_toml());
                Ok(())
            }
            ConfigCmd::Check { file } => TandemConfig::from_file(&file)
                .map(|_| println!("{}: ok", file.display()))
                .map_err(Into::into),
        },
        Cmd::Eval {
            seeds,
            config,
            out,
            json,
            tracks: Some(file),
            min_s,
            uwb_sigma,
            nlos,
            ..
        } => cmd_eval_tracks(&file, min_s, (uwb_sigma, nlos), seeds, config, out, json),
        Cmd::Eval {
            seeds,
            scenarios,
            config,
            out,
            json,
            tracks: None,
            ..
        } => cmd_eval(seeds, scenarios, config, out, json),
        Cmd::Soak {
            duration,
            seed,
            config,
            out,
            json,
        } => cmd_soak(&duration, seed, config, out, json),
        Cmd::Scenarios => {
            for name in Scenario::built_in_names() {
                let s = Scenario::built_in(name).expect("built-in scenarios parse");
                println!("{name:18} {}", s.description);
            }
            Ok(())
        }
    };
    if let Err(e) = result {
        eprintln!("tandem: {e:#}");
        std::process::exit(1);
    }
}

fn options_from(a: &RunArgs) -> Result<RunOptions> {
    let scenario = match &a.scenario_file {
        Some(p) => Scenario::from_file(p)?,
        None => Scenario::built_in(&a.scenario)?,
    };
    let mut config = match &a.config {
        Some(p) => TandemConfig::from_file(p)?,
        None => TandemConfig::default(),
    };
    if let Some(r) = a.rate {
        config.pipeline.rate_hz = r;
        config
            .validate()
            .map_err(|e| anyhow::anyhow!("--rate: {e}"))?;
    }
    let run_id = a.run_id.clone().unwrap_or_else(registry::new_run_id);
    let out = match &a.out {
        Some(o) => o.clone(),
        None => {
            let stamp = std::time::SystemTime::now()
                .duration_since(std::time::UNIX_EPOCH)
                .map(|d| d.as_secs())
                .unwrap_or(0);
            PathBuf::from("runs").join(format!(
                "{}-{}-{stamp}",
                scenario.name,
                if a.baseline { "baseline" } else { "smpc" }
            ))
        }
    };
    Ok(RunOptions {
        scenario,
        baseline: a.baseline,
        clock: a.clock,
        seed: a.seed,
        duration: a.duration,
        config,
        out,
        run_id,
        progress: !a.quiet && !a.json,
        plots: !a.no_plots,
        binaries: BTreeMap::new(),
    })
}

fn cmd_run(a: RunArgs) -> Result<()> {
    let opts = options_from(&a)?;
    let out = opts.out.clone();
    let summary = launch::run(opts)?;
    if a.json {
        println!("{}", serde_json::to_string_pretty(&summary)?);
    } else {
        print_summary(&summary, &out);
    }
    Ok(())
}

fn print_summary(s: &Summary, out: &std::path::Path) {
    let w = &s.world;
    println!(
        "\n## tandem run: {} ({}, {} clock, {} Hz, seed {})\n",
        w.scenario, s.controller, s.clock, s.rate_hz, w.seed
    );
    println!("| metric | value |\n|---|---|");
    println!("| task completed | {} |", w.task_completed);
    if let Some(t) = w.completion_time_s {
        println!("| time to completion | {t:.1} s |");
    }
    println!(
        "| sim time / wall time | {:.1} s / {:.1} s ({:.1}x) |",
        w.sim_time_s, s.wall_time_s, s.realtime_factor
    );
    println!("| cycles | {} |", w.cycles);
    println!("| collisions | {} |", w.collisions);
    println!(
        "| min person distance (centre) | {:.2} m |",
        w.min_human_distance_m
    );
    println!("| max separation | {:.2} m |", w.max_separation_m);
    println!(
        "| time stuck | {:.1} s{} |",
        w.time_stuck_s,
        if w.stuck { " (stuck at the end)" } else { "" }
    );
    println!(
        "| perception RMSE / p95 / failures / ghost picks | {:.3} m / {:.3} m / {} / {} |",
        w.perception.rmse_m, w.perception.p95_m, w.perception.failures, w.perception.ghost_picks
    );
    let triggers: Vec<String> = w
        .triggers
        .iter()
        .map(|t| format!("{} at {:.1} s", t.kind, t.t_s))
        .collect();
    println!(
        "| triggers | {} |",
        if triggers.is_empty() {
            "none".into()
        } else {
            triggers.join(", ")
        }
    );
    let choices: Vec<String> = w
        .choices
        .iter()
        .map(|c| format!("{} at {:.1} s", c.choice, c.t_s))
        .collect();
    println!(
        "| choices | {} |",
        if choices.is_empty() {
            "none".into()
        } else {
            choices.join(", ")
        }
    );
    println!(
        "| planner solves / fallbacks / failures | {} / {} / {} |",
        w.planner.solves, w.planner.fallbacks, w.planner.failures
    );
    println!(
        "| planner solve p50 / p99 / max | {:.0} / {:.0} / {:.0} µs |",
        w.planner.solve_us.p50, w.planner.solve_us.p99, w.planner.solve_us.max
    );
    println!(
        "| e2e sensor→command p50 / p99 / p99.9 / max | {:.0} / {:.0} / {:.0} / {:.0} µs |",
        w.e2e_latency_us.p50, w.e2e_latency_us.p99, w.e2e_latency_us.p999, w.e2e_latency_us.max
    );
    let misses: Vec<String> = s
        .deadline_misses
        .iter()
        .map(|(k, v)| format!("{k} {v}"))
        .collect();
    println!("| deadline misses | {} |", misses.join(", "));
    println!(
        "| command late / stale (robots braked) | {} / {} |",
        w.command_late, w.command_stale
    );
    if let Some(m) = &w.machine_stalls {
        println!(
            "| machine stalls ≥ 2 ms (probe) / late commands in them | {} (max {:.1} ms) / {} |",
            m.count, m.max_ms, w.command_late_in_machine_stall
        );
    }
    println!("\nOutputs in {}:", out.display());
    for f in [
        "summary.json",
        "map.png",
        "estimation_error.png",
        "timeline.png",
        "latency.png",
    ] {
        let p = out.join(f);
        if p.exists() {
            println!("  {}", p.display());
        }
    }
}

fn cmd_status(run_id: Option<String>, json: bool) -> Result<()> {
    let rec = registry::find(run_id.as_deref())?;
    let st = match launch::request(&rec.run_id, &Request::Status, Duration::from_secs(3))? {
        Reply::Status(st) => st,
        Reply::Error { message } => bail!("{message}"),
        other => bail!("unexpected reply to status: {other:?}"),
    };
    if json {
        println!("{}", serde_json::to_string(&st)?);
        return Ok(());
    }
    println!(
        "run {} | scenario {} | sim {:.1} s | frame {} | supervisor {}",
        rec.run_id,
        st.scenario,
        st.t_sim,
        st.frame,
        st.supervisor_state.name()
    );
    println!("| stage | pid | epoch | rate Hz | cycles | deadline misses | overruns | rejected | restarts | compute p50 µs | p99 µs | p99.9 µs | max µs |");
    println!("|---|---|---|---|---|---|---|---|---|---|---|---|---|");
    for s in &st.stages {
        let pid = s.pid.map_or_else(|| "down".to_string(), |p| p.to_string());
        println!(
            "| {} | {pid} | {} | {:.1} | {} | {} | {} | {} | {} | {:.1} | {:.1} | {:.1} | {:.1} |",
            s.stage,
            s.epoch,
            s.rate_hz,
            s.cycles,
            s.deadline_misses,
            s.budget_overruns,
            s.rejected,
            s.restarts,
            s.compute_us.p50,
            s.compute_us.p99,
            s.compute_us.p999,
            s.compute_us.max,
        );
    }
    Ok(())
}

fn cmd_swap(stage: String, bin: Option<PathBuf>, run_id: Option<String>) -> Result<()> {
    let rec = registry::find(run_id.as_deref())?;
    let bin = match &bin {
        Some(b) => Some(
            std::fs::canonicalize(b)
                .with_context(|| format!("replacement binary {}", b.display()))?,
        ),
        None => None,
    };
    let req = Request::Swap {
        stage: stage.clone(),
        bin,
    };
    match launch::request(&rec.run_id, &req, Duration::from_secs(30))? {
        Reply::Swapped { event } => {
            println!(
                "swapped {stage}: {}",
                event.to_string().trim_start_matches("swapped: ")
            );
            Ok(())
        }
        Reply::Error { message } => bail!("{message}"),
        other => bail!("unexpected reply to swap: {other:?}"),
    }
}

fn cmd_hmi(run_id: Option<String>) -> Result<()> {
    use std::os::unix::process::CommandExt;
    let rec = registry::find(run_id.as_deref())?;
    let bin = tandem_pipeline::process::find_binary("tandem-hmi")?;
    let e = std::process::Command::new(&bin)
        .args(["--run-id", &rec.run_id])
        .exec();
    Err(anyhow::anyhow!("starting {}: {e}", bin.display()))
}

fn load_config(path: &Option<PathBuf>) -> Result<TandemConfig> {
    Ok(match path {
        Some(p) => TandemConfig::from_file(p)?,
        None => TandemConfig::default(),
    })
}

fn cmd_eval(
    seeds: u64,
    scenarios: Vec<String>,
    config: Option<PathBuf>,
    out: PathBuf,
    json: Option<PathBuf>,
) -> Result<()> {
    use tandem_launcher::eval;
    let names: Vec<String> = if scenarios.is_empty() {
        Scenario::built_in_names()
            .into_iter()
            .map(String::from)
            .collect()
    } else {
        scenarios
    };
    let scenarios = names
        .iter()
        .map(|n| Scenario::built_in(n))
        .collect::<Result<Vec<_>, _>>()?;
    let total = scenarios.len() as u64 * 2 * seeds;
    let opts = eval::EvalOptions {
        scenarios,
        seeds: (1..=seeds).collect(),
        controllers: vec![false, true],
        config: load_config(&config)?,
        out,
    };
    let mut n = 0;
    let runs = eval::eval(&opts, |r| {
        n += 1;
        eprintln!(
            "[{n}/{total}] {} {} seed {}: completed {}, triggers {:?}, {:.1} sim s in {:.1} s",
            r.scenario,
            r.controller,
            r.seed,
            r.task_completed,
            r.score.detections,
            r.sim_time_s,
            r.wall_time_s
        );
    })?;
    println!("{}", eval::markdown(&runs));
    if let Some(p) = json {
        std::fs::write(&p, serde_json::to_vec_pretty(&runs)?)?;
        println!("runs written to {}", p.display());
    }
    Ok(())
}

fn cmd_eval_tracks(
    file: &std::path::Path,
    min_s: f64,
    (uwb_sigma, nlos): (Option<f64>, Option<f64>),
    seeds: u64,
    config: Option<PathBuf>,
    out: PathBuf,
    json: Option<PathBuf>,
) -> Result<()> {
    use tandem_launcher::recorded;
    recorded::check_min_s(min_s)?;
    if seeds == 0 {
        bail!("--seeds must be at least 1");
    }
    let (mut walks, skipped) = recorded::walks_of(file, min_s)?;
    for (_, scenario) in &mut walks {
        if let Some(sigma) = uwb_sigma {
            scenario.uwb.sigma_m = sigma;
        }
        if let Some(p) = nlos {
            scenario.uwb.nlos_prob = p;
        }
        scenario
            .validate()
            .map_err(|e| anyhow::anyhow!("--uwb-sigma / --nlos: {e}"))?;
    }
    for (name, why) in &skipped {
        eprintln!("skipped {name}: {why}");
    }
    if walks.is_empty() {
        bail!(
            "{}: no usable walk of at least {min_s} s ({} skipped)",
            file.display(),
            skipped.len()
        );
    }
    let total = walks.len() as u64 * 2 * seeds;
    eprintln!(
        "{}: {} walks of at least {min_s} s to run ({} skipped), {total} runs",
        file.display(),
        walks.len(),
        skipped.len()
    );
    let n_walks = walks.len();
    let opts = recorded::TrackEvalOptions {
        walks,
        seeds: (1..=seeds).collect(),
        controllers: vec![false, true],
        config: load_config(&config)?,
        out,
    };
    let t0 = std::time::Instant::now();
    let mut n = 0;
    let runs = recorded::eval_tracks(&opts, |r| {
        n += 1;
        eprintln!(
            "[{n}/{total}] {} {} seed {}: completed {}, person contact at-fault {} / walked-into {}, min clearance {:.2} m, {} triggers, {:.1} sim s in {:.1} s",
            r.walk.name,
            r.run.controller,
            r.run.seed,
            r.run.task_completed,
            r.person_contact_frames.at_fault,
            r.person_contact_frames.walked_into,
            r.min_footprint_clearance_m,
            r.triggers.len(),
            r.run.sim_time_s,
            r.run.wall_time_s
        );
    })?;
    println!("{}", recorded::markdown(&runs));
    println!(
        "Ran {n_walks} walks of {} ({} skipped), {} runs in {:.0} s wall.",
        file.display(),
        skipped.len(),
        runs.len(),
        t0.elapsed().as_secs_f64()
    );
    if let Some(p) = json {
        std::fs::write(&p, serde_json::to_vec_pretty(&runs)?)?;
        println!("runs written to {}", p.display());
    }
    Ok(())
}

fn parse_duration(s: &str) -> Result<Duration> {
    let s = s.trim();
    let (num, unit) = s.split_at(
        s.find(|c: char| !(c.is_ascii_digit() || c == '.'))
            .unwrap_or(s.len()),
    );
    let v: f64 = num
        .parse()
        .with_context(|| format!("duration '{s}': expected e.g. 90s, 10m, 1h"))?;
    let secs = match unit {
        "" | "s" => v,
        "m" => v * 60.0,
        "h" => v * 3600.0,
        _ => bail!("duration '{s}': unit must be s, m or h"),
    };
    if !(secs.is_finite() && secs > 0.0) {
        bail!("duration '{s}' must be positive");
    }
    Ok(Duration::from_secs_f64(secs))
}

fn cmd_soak(
    duration: &str,
    seed: u64,
    config: Option<PathBuf>,
    out: PathBuf,
    json: Option<PathBuf>,
) -> Result<()> {
    use tandem_launcher::eval;
    let limit = parse_duration(duration)?;
    let config = load_config(&config)?;
    let bases: Vec<Scenario> = Scenario::built_in_names()
        .into_iter()
        .filter(|n| *n != "perception")
        .map(Scenario::built_in)
        .collect::<Result<_, _>>()?;
    let t0 = std::time::Instant::now();
    let mut totals = eval::SoakTotals::default();
    let mut runs = Vec::new();
    let mut i = 0u64;
    while t0.elapsed() < limit {
        let base = &bases[(i as usize) % bases.len()];
        let run_seed = seed.wrapping_mul(1_000_003).wrapping_add(i);
        let r = eval::soak_run(
            base,
            run_seed,
            &config,
            out.join(format!("{i:05}-{}", base.name)),
        )?;
        totals.add(&r);
        eprintln!(
            "[soak {:>6.0} s] run {i}: {} seed {run_seed}: completed {}, detections {:?}, repeats {:?}, false alarms {:?}",
            t0.elapsed().as_secs_f64(),
            r.scenario,
            r.task_completed,
            r.score.detections,
            r.score.repeats,
            r.score.false_alarms
        );
        runs.push(r);
        i += 1;
    }
    println!("{}", totals.markdown());
    if let Some(p) = json {
        std::fs::write(
            &p,
            serde_json::to_vec_pretty(&serde_json::json!({ "totals": totals, "runs": runs }))?,
        )?;
        println!("written to {}", p.display());
    }
    Ok(())
}
