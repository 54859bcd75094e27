//! `tandem run`: one scenario with every stage as its own process, then the
//! summary as a Markdown table (or JSON with `--json`); the exit code says
//! whether the task completed, the team collided or the run was stopped.

use crate::exit::{bad_input, ExitCode};
use crate::launch::{self, RunOptions, Summary};
use crate::output::JsonArgs;
use anyhow::Result;
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use tandem_pipeline::registry;
use tandem_pipeline::ClockMode;
use tandem_sim::scenario::Scenario;
use tandem_stages::TandemConfig;

#[derive(clap::Args, Debug, Clone)]
pub struct RunArgs {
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
    #[command(flatten)]
    json: JsonArgs,
    /// Run id (default: generated).
    #[arg(long)]
    run_id: Option<String>,
    /// Skip the PNG plots.
    #[arg(long)]
    no_plots: bool,
    /// No live progress line.
    #[arg(long)]
    quiet: bool,
    /// Do not write recording.mcap (the recorder process is not started
    /// unless --live asks for it).
    #[arg(long)]
    no_record: bool,
    /// Serve the live Foxglove view on ws://127.0.0.1:PORT (default 8765)
    /// from the recorder process.
    #[arg(long, value_name = "PORT", num_args = 0..=1, default_missing_value = "8765")]
    live: Option<u16>,
    /// A split run: the hosts file saying which stages run on which host
    /// (README, "Several hosts"). Run the same command on every host, each
    /// with its own --host.
    #[arg(long, requires = "host", conflicts_with = "run_id")]
    hosts: Option<PathBuf>,
    /// This host's name in the hosts file.
    #[arg(long, requires = "hosts")]
    host: Option<String>,
}

pub fn run(a: RunArgs) -> Result<ExitCode> {
    let opts = options_from(&a)?;
    let out = opts.out.clone();
    match launch::run_part(opts)? {
        launch::Outcome::Run(summary) => {
            a.json.emit(&summary, || print_summary(&summary, &out))?;
            Ok(ExitCode::of_summary(&summary))
        }
        launch::Outcome::Host(h) => {
            a.json.emit(&h, || print_host_summary(&h, &out))?;
            Ok(if h.interrupted {
                ExitCode::Interrupted
            } else {
                ExitCode::Success
            })
        }
    }
}

/// The split run's parts, from `--hosts` and `--host`.
fn split_from(a: &RunArgs) -> Result<Option<launch::SplitHost>> {
    let (Some(file), Some(host)) = (&a.hosts, &a.host) else {
        return Ok(None);
    };
    let hosts = tandem_bridge::Hosts::from_file(file).map_err(bad_input)?;
    hosts.host(host).map_err(bad_input)?;
    let file = std::fs::canonicalize(file).map_err(bad_input)?;
    Ok(Some(launch::SplitHost {
        hosts,
        file,
        host: host.clone(),
    }))
}

fn options_from(a: &RunArgs) -> Result<RunOptions> {
    let scenario = match &a.scenario_file {
        Some(p) => Scenario::from_file(p).map_err(bad_input)?,
        None => Scenario::built_in(&a.scenario).map_err(bad_input)?,
    };
    let mut config = match &a.config {
        Some(p) => TandemConfig::from_file(p).map_err(bad_input)?,
        None => TandemConfig::default(),
    };
    if let Some(r) = a.rate {
        config.pipeline.rate_hz = r;
        config
            .validate()
            .map_err(|e| bad_input(format!("--rate: {e}")))?;
    }
    if let Some(d) = a.duration {
        if !(d.is_finite() && d > 0.0) {
            return Err(bad_input(format!("--duration {d}: must be positive")));
        }
    }
    let split = split_from(a)?;
    let run_id = match &split {
        Some(sp) => sp.hosts.local_run_id(&sp.host),
        None => a.run_id.clone().unwrap_or_else(registry::new_run_id),
    };
    tandem_pipeline::RunContext::new(&run_id).map_err(bad_input)?;
    let out = match &a.out {
        Some(o) => o.clone(),
        None => {
            let stamp = std::time::SystemTime::now()
                .duration_since(std::time::UNIX_EPOCH)
                .map(|d| d.as_secs())
                .unwrap_or(0);
            let host = split
                .as_ref()
                .map_or(String::new(), |sp| format!("-{}", sp.host));
            PathBuf::from("runs").join(format!(
                "{}-{}{host}-{stamp}",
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
        progress: !a.quiet && !a.json.to_stdout(),
        plots: !a.no_plots,
        record: !a.no_record,
        live: a.live,
        binaries: BTreeMap::new(),
        split,
    })
}

/// A host of a split run without the sim-driver: its stages, its bridge's
/// link and traffic.
fn print_host_summary(h: &launch::HostSummary, out: &Path) {
    println!(
        "\n## tandem run: host '{}' of run '{}' ({})\n",
        h.host,
        h.run,
        h.stages.join(", ")
    );
    println!("| metric | value |\n|---|---|");
    println!("| wall time | {:.1} s |", h.wall_time_s);
    let restarts: Vec<String> = h.restarts.iter().map(|(k, v)| format!("{k} {v}")).collect();
    println!("| restarts | {} |", restarts.join(", "));
    let misses: Vec<String> = h
        .deadline_misses
        .iter()
        .map(|(k, v)| format!("{k} {v}"))
        .collect();
    println!("| deadline misses | {} |", joined_or_none(misses));
    if let Some(b) = &h.bridge {
        print_bridge_rows(b);
    }
    println!(
        "\nOutputs in {}: host-{}.json, logs/",
        out.display(),
        h.host
    );
}

/// The bridge's peers and traffic.
fn print_bridge_rows(b: &tandem_bridge::BridgeReport) {
    for (name, p) in &b.peers {
        println!(
            "| link to '{name}' | clock offset {:.3} ms, round trip {:.0} µs, {} losses, longest silence {:.2} s |",
            p.clock_offset_ns as f64 / 1e6,
            p.rtt_min_us,
            p.link_losses,
            p.longest_silence_s
        );
    }
    for (service, r) in &b.services {
        let hop = r.hop_us.as_ref().map_or(String::new(), |h| {
            format!(", hop p50 / p99 {:.0} / {:.0} µs", h.p50, h.p99)
        });
        println!(
            "| bridge {} {service} | {} samples, {:.1} kB/s{hop}{} |",
            r.direction,
            r.samples,
            r.bytes_per_s / 1e3,
            if r.refused > 0 {
                format!(", {} refused", r.refused)
            } else {
                String::new()
            }
        );
    }
}

/// The summary table, then the output files that exist.
fn print_summary(s: &Summary, out: &Path) {
    let w = &s.world;
    println!(
        "\n## tandem run: {} ({}, {} clock, {} Hz, seed {})\n",
        w.scenario, s.controller, s.clock, s.rate_hz, w.seed
    );
    println!("| metric | value |\n|---|---|");
    print_task_rows(s);
    print_person_rows(s);
    print_timing_rows(s);
    print_outputs(out);
}

/// Rows of the task itself: completion, time, motion and safety.
fn print_task_rows(s: &Summary) {
    let w = &s.world;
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
}

/// Rows about the person: perception, the supervisor's triggers and the
/// person's choices.
fn print_person_rows(s: &Summary) {
    let w = &s.world;
    println!(
        "| perception RMSE / p95 / failures / ghost picks | {:.3} m / {:.3} m / {} / {} |",
        w.perception.rmse_m, w.perception.p95_m, w.perception.failures, w.perception.ghost_picks
    );
    let triggers: Vec<String> = w
        .triggers
        .iter()
        .map(|t| format!("{} at {:.1} s", t.kind, t.t_s))
        .collect();
    println!("| triggers | {} |", joined_or_none(triggers));
    let choices: Vec<String> = w
        .choices
        .iter()
        .map(|c| {
            format!(
                "{} at {:.1} s ({}, {:.1} s after the alert)",
                c.choice, c.t_s, c.source, c.response_s
            )
        })
        .collect();
    println!("| choices | {} |", joined_or_none(choices));
}

fn joined_or_none(items: Vec<String>) -> String {
    if items.is_empty() {
        "none".into()
    } else {
        items.join(", ")
    }
}

/// Rows of the pipeline's timing: solves, latencies, misses, stalls.
fn print_timing_rows(s: &Summary) {
    let w = &s.world;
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
    let t = &w.tick_lateness_us;
    if t.count > 0 {
        println!(
            "| sim-driver tick lateness p50 / p99 / p99.9 / max | {:.0} / {:.0} / {:.0} / {:.0} µs |",
            t.p50, t.p99, t.p999, t.max
        );
    }
    println!(
        "| sim-driver CPU (of it the tick loop) | {:.1} % ({:.1} %) of a core |",
        w.sim_driver_cpu_percent, w.tick_loop_cpu_percent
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
    if let Some(b) = &s.bridge {
        print_bridge_rows(b);
    }
    if let Some(r) = &s.recording {
        println!(
            "| recording.mcap | {:.1} MB ({:.0} MB per sim minute), {} messages, {} lost, recorder {:.1} % of a core |",
            r.file_bytes as f64 * 1e-6,
            r.mb_per_sim_minute,
            r.messages,
            r.lost,
            100.0 * r.cpu_share_of_core
        );
    }
}

fn print_outputs(out: &Path) {
    println!("\nOutputs in {}:", out.display());
    for f in [
        "summary.json",
        "map.png",
        "estimation_error.png",
        "timeline.png",
        "cost_terms.png",
        "latency.png",
        "recording.mcap",
    ] {
        let p = out.join(f);
        if p.exists() {
            println!("  {}", p.display());
        }
    }
}
