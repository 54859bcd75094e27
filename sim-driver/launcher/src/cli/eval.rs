//! `tandem eval`: every scenario (or, with `--tracks`, every recorded walk
//! of an EWAP `obsmat` file), ours against the baseline MPC, over seeds in
//! lockstep; a Markdown table, or the runs as JSON with `--json` (and
//! `--json-out FILE`). The exit code is the worst outcome of our runs
//! (the baseline's are the comparison and never fail the command).

use super::load_config;
use crate::eval::{self, EvalRun};
use crate::exit::{bad_input, ExitCode};
use crate::output::JsonArgs;
use crate::progress::Progress;
use crate::recorded::{self, TrackRun};
use anyhow::Result;
use std::path::{Path, PathBuf};
use tandem_sim::scenario::{Scenario, Team};

#[derive(clap::Args, Debug)]
pub struct EvalArgs {
    /// Seeds per scenario and controller.
    #[arg(long, default_value_t = 10)]
    seeds: u64,
    /// Only these scenarios (default: all built-in).
    #[arg(long, num_args = 1.., value_delimiter = ',')]
    scenarios: Vec<String>,
    #[arg(long)]
    config: Option<PathBuf>,
    #[arg(long, default_value = "runs/eval")]
    out: PathBuf,
    #[command(flatten)]
    json: JsonArgs,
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
    /// With --tracks: the team of this scenario (a built-in name such as
    /// `bar-3` or `table-4`, or a scenario file) instead of two robots on
    /// a 1.2 m bar: its object, robots, sizes and limits; the walk sets
    /// its start.
    #[arg(long, requires = "tracks", value_name = "SCENARIO")]
    team: Option<String>,
}

pub fn run(a: EvalArgs) -> Result<ExitCode> {
    match &a.tracks {
        Some(file) => tracks(file, &a),
        None => scenarios(a),
    }
}

fn scenarios(a: EvalArgs) -> Result<ExitCode> {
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
        .collect::<Result<Vec<_>, _>>()
        .map_err(bad_input)?;
    if a.seeds == 0 {
        return Err(bad_input("--seeds must be at least 1"));
    }
    let total = scenarios.len() as u64 * 2 * a.seeds;
    let nth = |n: u64| nth_run(&names, a.seeds, n);
    let bar = Progress::bar(total);
    bar.set_message(nth(0));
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
        bar.inc(1);
        bar.set_message(nth(n));
    })?;
    drop(bar);
    a.json
        .emit(&runs, || println!("{}", eval::markdown(&runs)))?;
    Ok(outcome(runs.iter()))
}

/// What run `n` (from 0) of an evaluation is: `eval::eval` and
/// `recorded::eval_tracks` run scenario (walk) by scenario, ours then the
/// baseline, seed by seed from 1.
fn nth_run(names: &[String], seeds: u64, n: u64) -> String {
    let Some(name) = names.get((n / (2 * seeds)) as usize) else {
        return "writing the table".to_string();
    };
    let controller = if (n / seeds).is_multiple_of(2) {
        "smpc"
    } else {
        "baseline"
    };
    format!("{name} {controller} seed {}", n % seeds + 1)
}

/// The worst outcome of our runs: a collision, else a task not completed.
fn outcome<'a>(runs: impl Iterator<Item = &'a EvalRun>) -> ExitCode {
    runs.filter(|r| r.controller == "smpc")
        .map(|r| ExitCode::of_run(r.collisions, false, r.task_completed))
        .fold(ExitCode::Success, ExitCode::worst)
}

fn print_scenario_progress(n: u64, total: u64, r: &EvalRun) {
    tracing::info!(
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

fn tracks(file: &Path, a: &EvalArgs) -> Result<ExitCode> {
    recorded::check_min_s(a.min_s).map_err(bad_input)?;
    if a.seeds == 0 {
        return Err(bad_input("--seeds must be at least 1"));
    }
    let (walks, skipped) = usable_walks(file, a)?;
    let total = walks.len() as u64 * 2 * a.seeds;
    tracing::info!(
        "{}: {} walks of at least {} s to run ({} skipped), {total} runs",
        file.display(),
        walks.len(),
        a.min_s,
        skipped.len()
    );
    let n_walks = walks.len();
    let names: Vec<String> = walks.iter().map(|(w, _)| w.name.clone()).collect();
    let nth = |n: u64| nth_run(&names, a.seeds, n);
    let bar = Progress::bar(total);
    bar.set_message(nth(0));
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
        bar.inc(1);
        bar.set_message(nth(n));
    })?;
    drop(bar);
    a.json.emit(&runs, || {
        println!("{}", recorded::markdown(&runs));
        println!(
            "Ran {n_walks} walks of {} ({} skipped), {} runs in {:.0} s wall.",
            file.display(),
            skipped.len(),
            runs.len(),
            t0.elapsed().as_secs_f64()
        );
    })?;
    Ok(outcome(runs.iter().map(|r| &r.run)))
}

/// The file's walks of at least `--min-s` with `--uwb-sigma` and `--nlos`
/// applied, and the skipped ones (each reported on stderr); an error when
/// none is left.
fn usable_walks(file: &Path, a: &EvalArgs) -> Result<recorded::Walks> {
    let team = match &a.team {
        None => Team::default(),
        Some(t) => {
            let s = if Path::new(t).is_file() {
                Scenario::from_file(Path::new(t))
            } else {
                Scenario::built_in(t)
            };
            s.map_err(|e| bad_input(format!("--team: {e}")))?.team
        }
    };
    let (mut walks, skipped) = recorded::walks_of(file, a.min_s, &team).map_err(bad_input)?;
    for (_, scenario) in &mut walks {
        if let Some(sigma) = a.uwb_sigma {
            scenario.uwb.sigma_m = sigma;
        }
        if let Some(p) = a.nlos {
            scenario.uwb.nlos_prob = p;
        }
        scenario
            .validate()
            .map_err(|e| bad_input(format!("--uwb-sigma / --nlos: {e}")))?;
    }
    for (name, why) in &skipped {
        tracing::info!("skipped {name}: {why}");
    }
    if walks.is_empty() {
        return Err(bad_input(format!(
            "{}: no usable walk of at least {} s ({} skipped)",
            file.display(),
            a.min_s,
            skipped.len()
        )));
    }
    Ok((walks, skipped))
}

fn print_track_progress(n: u64, total: u64, r: &TrackRun) {
    tracing::info!(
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

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_bar_names_the_run_eval_runs_next() {
        let names = vec!["nominal".to_string(), "narrow-gap".to_string()];
        let order: Vec<String> = (0..8).map(|n| nth_run(&names, 2, n)).collect();
        assert_eq!(
            order,
            [
                "nominal smpc seed 1",
                "nominal smpc seed 2",
                "nominal baseline seed 1",
                "nominal baseline seed 2",
                "narrow-gap smpc seed 1",
                "narrow-gap smpc seed 2",
                "narrow-gap baseline seed 1",
                "narrow-gap baseline seed 2",
            ]
        );
        assert_eq!(nth_run(&names, 2, 8), "writing the table");
    }
}
