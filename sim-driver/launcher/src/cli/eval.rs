//! `tandem eval`: every scenario (or, with `--tracks`, every recorded walk
//! of an EWAP `obsmat` file), ours against the baseline MPC, over seeds in
//! lockstep; a Markdown table, and the runs as JSON with `--json`.

use super::load_config;
use crate::eval::{self, EvalRun};
use crate::recorded::{self, TrackRun};
use anyhow::{bail, Result};
use std::path::{Path, PathBuf};
use tandem_sim::scenario::Scenario;

#[derive(clap::Args, Debug)]
pub struct EvalArgs {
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
}

pub fn run(a: EvalArgs) -> Result<()> {
    match &a.tracks {
        Some(file) => tracks(file, &a),
        None => scenarios(a),
    }
}

fn scenarios(a: EvalArgs) -> Result<()> {
    let names: Vec<String> = if a.scenarios.is_empty() {
        Scenario::built_in_names()
            .into_iter()
            .map(String::from)
            .collect()
    } else {
        a.scenarios
    };
    let scenarios = names
        .iter()
        .map(|n| Scenario::built_in(n))
        .collect::<Result<Vec<_>, _>>()?;
    let total = scenarios.len() as u64 * 2 * a.seeds;
    let opts = eval::EvalOptions {
        scenarios,
        seeds: (1..=a.seeds).collect(),
        controllers: vec![false, true],
        config: load_config(&a.config)?,
        out: a.out,
    };
    let mut n = 0;
    let runs = eval::eval(&opts, |r| {
        n += 1;
        print_scenario_progress(n, total, r);
    })?;
    println!("{}", eval::markdown(&runs));
    write_json(a.json.as_deref(), &runs)
}

fn print_scenario_progress(n: u64, total: u64, r: &EvalRun) {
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
}

fn tracks(file: &Path, a: &EvalArgs) -> Result<()> {
    recorded::check_min_s(a.min_s)?;
    if a.seeds == 0 {
        bail!("--seeds must be at least 1");
    }
    let (walks, skipped) = usable_walks(file, a)?;
    let total = walks.len() as u64 * 2 * a.seeds;
    eprintln!(
        "{}: {} walks of at least {} s to run ({} skipped), {total} runs",
        file.display(),
        walks.len(),
        a.min_s,
        skipped.len()
    );
    let n_walks = walks.len();
    let opts = recorded::TrackEvalOptions {
        walks,
        seeds: (1..=a.seeds).collect(),
        controllers: vec![false, true],
        config: load_config(&a.config)?,
        out: a.out.clone(),
    };
    let t0 = std::time::Instant::now();
    let mut n = 0;
    let runs = recorded::eval_tracks(&opts, |r| {
        n += 1;
        print_track_progress(n, total, r);
    })?;
    println!("{}", recorded::markdown(&runs));
    println!(
        "Ran {n_walks} walks of {} ({} skipped), {} runs in {:.0} s wall.",
        file.display(),
        skipped.len(),
        runs.len(),
        t0.elapsed().as_secs_f64()
    );
    write_json(a.json.as_deref(), &runs)
}

/// The file's walks of at least `--min-s` with `--uwb-sigma` and `--nlos`
/// applied, and the skipped ones (each reported on stderr); an error when
/// none is left.
fn usable_walks(file: &Path, a: &EvalArgs) -> Result<recorded::Walks> {
    let (mut walks, skipped) = recorded::walks_of(file, a.min_s)?;
    for (_, scenario) in &mut walks {
        if let Some(sigma) = a.uwb_sigma {
            scenario.uwb.sigma_m = sigma;
        }
        if let Some(p) = a.nlos {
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
            "{}: no usable walk of at least {} s ({} skipped)",
            file.display(),
            a.min_s,
            skipped.len()
        );
    }
    Ok((walks, skipped))
}

fn print_track_progress(n: u64, total: u64, r: &TrackRun) {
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
}

fn write_json<T: serde::Serialize>(path: Option<&Path>, runs: &[T]) -> Result<()> {
    if let Some(p) = path {
        std::fs::write(p, serde_json::to_vec_pretty(runs)?)?;
        println!("runs written to {}", p.display());
    }
    Ok(())
}
