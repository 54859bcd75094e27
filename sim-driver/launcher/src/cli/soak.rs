//! `tandem soak`: randomised seeded scenarios back to back for a wall-clock
//! duration; the triggers' true/false positives and misses, and throughput.
//! Its exit code is 0 when it ran to its end whatever the runs did (they
//! are statistics, known limits included); see the README's exit codes.

use super::load_config;
use crate::eval::{self, EvalRun};
use crate::exit::{bad_input, ExitCode};
use crate::output::JsonArgs;
use crate::progress::Progress;
use anyhow::{bail, Context, Result};
use std::path::PathBuf;
use std::time::Duration;
use tandem_sim::scenario::Scenario;

#[derive(clap::Args, Debug)]
pub struct SoakArgs {
    /// Wall-clock duration, e.g. 3600s, 60m, 1h.
    #[arg(long, default_value = "10m")]
    duration: String,
    #[arg(long, default_value_t = 1)]
    seed: u64,
    #[arg(long)]
    config: Option<PathBuf>,
    #[arg(long, default_value = "runs/soak")]
    out: PathBuf,
    #[command(flatten)]
    json: JsonArgs,
}

pub fn run(a: SoakArgs) -> Result<ExitCode> {
    let limit = parse_duration(&a.duration).map_err(bad_input)?;
    let config = load_config(&a.config)?;
    let bases: Vec<Scenario> = Scenario::built_in_names()
        .into_iter()
        .filter(|n| *n != "perception")
        .map(Scenario::built_in)
        .collect::<Result<_, _>>()?;
    let t0 = std::time::Instant::now();
    let mut totals = eval::SoakTotals::default();
    let mut runs = Vec::new();
    let mut i = 0u64;
    let bar = Progress::timed(limit);
    while t0.elapsed() < limit {
        let base = &bases[(i as usize) % bases.len()];
        let run_seed = a.seed.wrapping_mul(1_000_003).wrapping_add(i);
        bar.set_message(format!("run {i}: {} seed {run_seed}", base.name));
        let r = eval::soak_run(
            base,
            run_seed,
            &config,
            a.out.join(format!("{i:05}-{}", base.name)),
        )?;
        totals.add(&r);
        print_progress(t0.elapsed().as_secs_f64(), i, run_seed, &r);
        runs.push(r);
        i += 1;
        bar.set_position(t0.elapsed().as_secs());
    }
    drop(bar);
    a.json.emit(
        &serde_json::json!({ "totals": totals, "runs": runs }),
        || println!("{}", totals.markdown()),
    )?;
    Ok(ExitCode::Success)
}

fn print_progress(elapsed_s: f64, i: u64, run_seed: u64, r: &EvalRun) {
    tracing::info!(
        "[soak {elapsed_s:>6.0} s] run {i}: {} seed {run_seed}: completed {}, detections {:?}, repeats {:?}, false alarms {:?}",
        r.scenario,
        r.task_completed,
        r.score.detections,
        r.score.repeats,
        r.score.false_alarms
    );
}

/// A wall-clock duration such as `90s`, `10m`, `1h` (a bare number is
/// seconds).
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
