//! Replays whole-pipeline geometries (files of `walks::frames_from_text`
//! lines: `t, person x, y, robot 0 x, y, robot 1 x, y`) through the stage
//! with fresh σ = 0.05 m range noise and prints steps, failures, ghost
//! picks, RMSE, p95 and max error per file and seed, as a Markdown table.
//! `REPLAY_SIGMA=0.1 REPLAY_NLOS=0.05`: σ of the ranges and the share of
//! NLOS ranges (+0.2–0.5 m, as the sim's `[uwb]`) for the table; the
//! stage keeps its default configuration (σ = 0.05 m), as in the pipeline.
//! A measurement, not a test:
//! `cargo run --release -p tandem-perception --example replay -- FILE... [--seeds N]`
//! `REPLAY_DUMP=out.txt` (`REPLAY_SEED`, default 1): every step of the
//! first file there, `t truth_x truth_y est_x est_y ghost_x ghost_y
//! ghost_pick side_m err_m` (`side_m`: the person's signed distance from
//! the robots' line). `REPLAY_TRACE=seed,t0,t1`: the filter's state at
//! every step in `[t0, t1]` (side of the line, spreads, velocity along and
//! across the line, status, pick) instead of the table.

use tandem_perception::walks::{evaluate, frames_from_text, Frame, RangeModel, StepRecord};
use tandem_perception::{Config, Perception, Vec2};

/// The command line: `FILE... [--seeds N]`.
fn parse_args() -> (Vec<String>, u64) {
    let mut files = Vec::new();
    let mut seeds = 4u64;
    let mut args = std::env::args().skip(1);
    while let Some(a) = args.next() {
        if a == "--seeds" {
            seeds = args.next().and_then(|s| s.parse().ok()).unwrap_or(4);
        } else {
            files.push(a);
        }
    }
    (files, seeds)
}

/// `REPLAY_TRACE=seed,t0,t1`, when it holds three numbers.
fn trace_spec() -> Option<(u64, f64, f64)> {
    let spec = std::env::var("REPLAY_TRACE").ok()?;
    let v: Vec<f64> = spec.split(',').filter_map(|s| s.parse().ok()).collect();
    (v.len() == 3).then(|| (v[0] as u64, v[1], v[2]))
}

fn env_f64(k: &str, d: f64) -> f64 {
    std::env::var(k)
        .ok()
        .and_then(|v| v.parse().ok())
        .unwrap_or(d)
}

fn main() {
    let (files, seeds) = parse_args();
    if let Some((seed, t0, t1)) = trace_spec() {
        for f in &files {
            trace(f, seed, t0, t1);
        }
        return;
    }
    let dump = std::env::var("REPLAY_DUMP").ok();
    let dump_seed: u64 = std::env::var("REPLAY_SEED")
        .ok()
        .and_then(|s| s.parse().ok())
        .unwrap_or(1);
    let model = RangeModel::nlos(env_f64("REPLAY_SIGMA", 0.05), env_f64("REPLAY_NLOS", 0.0));
    println!("| trace | seed | steps | failures | ghost picks | RMSE (m) | p95 (m) | max (m) |");
    println!("| --- | --- | --- | --- | --- | --- | --- | --- |");
    for (fi, path) in files.iter().enumerate() {
        let Ok(text) = std::fs::read_to_string(path) else {
            eprintln!("cannot read {path}");
            continue;
        };
        let frames = frames_from_text(&text);
        if frames.is_empty() {
            continue;
        }
        let name = std::path::Path::new(path)
            .file_stem()
            .map_or(path.clone(), |s| s.to_string_lossy().into_owned());
        for seed in 1..=seeds {
            let mut recs = Vec::new();
            let s = evaluate(&frames, Config::default(), &model, seed, Some(&mut recs));
            println!(
                "| {name} | {seed} | {} | {} | {} | {:.3} | {:.3} | {:.2} |",
                s.steps,
                s.failures,
                s.ghost_picks,
                s.rmse(),
                s.p95(),
                s.max_err
            );
            if let (0, Some(out), true) = (fi, dump.as_ref(), seed == dump_seed) {
                write_dump(out, &recs, &frames);
            }
        }
    }
}

/// Every step of one replay, a line each, into `out` (the columns of
/// `REPLAY_DUMP` in the header).
fn write_dump(out: &str, recs: &[StepRecord], frames: &[Frame]) {
    let mut text = String::new();
    for (r, f) in recs.iter().zip(frames) {
        let g = r.rejected.unwrap_or(Vec2::new(f64::NAN, f64::NAN));
        let e = (f.anchors[1] - f.anchors[0]).normalize();
        let side = e.perp(&(f.truth - f.p_mid));
        text += &format!(
            "{:.2} {:.3} {:.3} {:.3} {:.3} {:.3} {:.3} {} {:.3} {:.3}\n",
            r.t,
            r.truth.x,
            r.truth.y,
            r.estimate.x,
            r.estimate.y,
            g.x,
            g.y,
            r.ghost_pick as u8,
            side,
            (r.estimate - r.truth).norm()
        );
    }
    if let Err(e) = std::fs::write(out, text) {
        eprintln!("cannot write {out}: {e}");
    }
}

/// Steps `t0..=t1` of `path` under `seed` (the same ranges as
/// `walks::evaluate` with the table's `REPLAY_SIGMA` / `REPLAY_NLOS`
/// model), in the robots' line's frame.
fn trace(path: &str, seed: u64, t0: f64, t1: f64) {
    use rand::SeedableRng;
    let frames = frames_from_text(&std::fs::read_to_string(path).unwrap_or_default());
    let Some(f0) = frames.first() else { return };
    let n_robots = f0.anchors.len();
    let Ok(mut per) = Perception::new(Config::default(), n_robots) else {
        return;
    };
    // The ranges of `evaluate` for this seed (the same draws), so a trace
    // shows a run of the table.
    let model = RangeModel::nlos(env_f64("REPLAY_SIGMA", 0.05), env_f64("REPLAY_NLOS", 0.0));
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed);
    let Ok(noise) = rand_distr::Normal::new(0.0, model.sigma_m) else {
        return;
    };
    let mut ranges = Vec::new();
    for (k, f) in frames.iter().enumerate() {
        model.draw(f, &mut rng, noise, &mut ranges);
        let e = per.update(f.t, k as u64, &ranges, f.v_front, f.p_mid);
        if f.t < t0 || f.t > t1 {
            continue;
        }
        let u = (f.anchors[1] - f.anchors[0]).normalize();
        let nrm = Vec2::new(-u.y, u.x);
        let spread = |d: Vec2| (d.transpose() * e.covariance * d)[(0, 0)].max(0.0).sqrt();
        println!(
            "{:.2} side truth {:+.3} est {:+.3} (spread {:.3}, along {:.3}) err {:.3} v along {:+.2} across {:+.2} {:?} {:?} n{} merged {} flips {}",
            f.t,
            u.perp(&(f.truth - f.p_mid)),
            u.perp(&(e.position - f.p_mid)),
            spread(nrm),
            spread(u),
            (e.position - f.truth).norm(),
            u.dot(&e.velocity),
            nrm.dot(&e.velocity),
            e.status,
            e.pick,
            e.n_candidates,
            e.merged as u8,
            per.side_flips(),
        );
    }
}
