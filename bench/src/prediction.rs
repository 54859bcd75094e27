//! `tandem-bench prediction` (issue 9, item 5): the particle forecast
//! against the constant-velocity baseline on seeded synthetic walks that
//! turn round obstacles and pass through doorways (and, with `--tracks`, on
//! recorded pedestrian walks fed through the same fix model): coverage of
//! the true position by each step's 95% ellipse at h = 5, 10, 20, ADE/FDE of
//! the mean, fraction of tube particles inside obstacles; the time per
//! forecast for M in {64, 256, 1024, 4096}; and a PNG of one forecast tube
//! over the map with the true future path.

use anyhow::{Context, Result};
use plotters::prelude::*;
use serde::Serialize;
use std::path::{Path, PathBuf};
use std::time::Instant;
use tandem_launcher::output::JsonArgs;
use tandem_launcher::plots::outline;
use tandem_map::Map;
use tandem_prediction::evaluate::{evaluate_walk, Schedule, Scores};
use tandem_prediction::walks::{self, Walk, WalkKind};
use tandem_prediction::{Config, ConstantVelocity, HumanPredictor, Predictor, Vec2};

#[derive(clap::Args, Debug)]
pub struct PredictionArgs {
    #[command(flatten)]
    pub json: JsonArgs,
    /// Directory for the PNG and `prediction.json`.
    #[arg(long, default_value = "target/bench/prediction")]
    pub out: PathBuf,
    /// First walk seed (the library was tuned on seeds 0..40).
    #[arg(long, default_value_t = 500)]
    pub seed: u64,
    /// Walks per kind.
    #[arg(long, default_value_t = 20)]
    pub walks: u64,
    /// Also evaluate on recorded pedestrian walks in the ETH/OpenTraj
    /// `obsmat` format (e.g. shared/data/pedestrians/hotel_obsmat.txt).
    #[arg(long)]
    pub tracks: Option<PathBuf>,
    /// Fewer walks and timing repetitions (a smoke run).
    #[arg(long)]
    pub quick: bool,
}

const HORIZONS: [usize; 3] = [5, 10, 20];
const HUMAN_RADIUS_M: f64 = 0.25;

#[derive(Serialize)]
struct Row {
    walks: String,
    count: usize,
    forecasts: usize,
    coverage: [f64; 3],
    coverage_cv: [f64; 3],
    ade_m: f64,
    ade_cv_m: f64,
    fde_m: f64,
    fde_cv_m: f64,
    inside_fraction: f64,
}

#[derive(Serialize)]
struct Timing {
    m: usize,
    h: usize,
    forecasts: usize,
    mean_us: f64,
    p50_us: f64,
    p99_us: f64,
    min_us: f64,
    update_mean_us: f64,
}

#[derive(Serialize)]
struct Report {
    seeds: (u64, u64),
    horizons: [usize; 3],
    rows: Vec<Row>,
    timing: Vec<Timing>,
    target_us_m256_h20: f64,
    plots: Vec<PathBuf>,
}

fn row(name: String, count: usize, ours: &Scores, cv: &Scores) -> Row {
    Row {
        walks: name,
        count,
        forecasts: ours.forecasts,
        coverage: HORIZONS.map(|h| ours.coverage(h)),
        coverage_cv: HORIZONS.map(|h| cv.coverage(h)),
        ade_m: ours.ade(),
        ade_cv_m: cv.ade(),
        fde_m: ours.fde(),
        fde_cv_m: cv.fde(),
        inside_fraction: ours.inside_fraction(),
    }
}

/// Scores of ours and of the baseline on one walk.
fn score(walk: &Walk, seed: u64) -> Result<(Scores, Scores)> {
    let cfg = Config::default();
    let mut ours = Predictor::new(cfg.clone(), walk.map.clone(), seed).context("predictor")?;
    let mut cv = ConstantVelocity::new(cfg).context("baseline")?;
    Ok((
        evaluate_walk(&mut ours, walk, Schedule::default(), HUMAN_RADIUS_M),
        evaluate_walk(&mut cv, walk, Schedule::default(), HUMAN_RADIUS_M),
    ))
}

pub fn run(args: &PredictionArgs) -> Result<()> {
    let n_walks = if args.quick { 4 } else { args.walks.max(1) };
    let seeds = (args.seed, args.seed + n_walks);
    let mut rows = Vec::new();
    let (mut turn_ours, mut turn_cv) = (Scores::default(), Scores::default());
    for kind in WalkKind::ALL {
        let (mut ours, mut cv) = (Scores::default(), Scores::default());
        for seed in seeds.0..seeds.1 {
            let walk = walks::generate(kind, seed)?;
            let (o, c) = score(&walk, seed)?;
            ours.merge(&o);
            cv.merge(&c);
        }
        if kind != WalkKind::Open {
            turn_ours.merge(&ours);
            turn_cv.merge(&cv);
        }
        rows.push(row(kind.name().to_string(), n_walks as usize, &ours, &cv));
    }
    rows.push(row(
        "all turning (pillar, doorway, slalom, corner)".to_string(),
        4 * n_walks as usize,
        &turn_ours,
        &turn_cv,
    ));
    if let Some(path) = &args.tracks {
        let text =
            std::fs::read_to_string(path).with_context(|| format!("reading {}", path.display()))?;
        // obsmat: one annotation every 0.4 s (the frame step is read from
        // the file); resampled to the 50 Hz fix rate; walks of at least
        // warm-up + horizon + 1 s. A file without such a walk is an error.
        let tracks = walks::tracks_from_obsmat(&text, walks::OBSMAT_DT_S, walks::WALK_DT_S, 4.0)
            .with_context(|| format!("{}", path.display()))?;
        let map = walks::map_around(&tracks, 3.0);
        let (mut ours, mut cv) = (Scores::default(), Scores::default());
        for (i, t) in tracks.iter().enumerate() {
            let walk = Walk::from_path(map.clone(), t.dt_s, t.points.clone(), args.seed + i as u64);
            let (o, c) = score(&walk, args.seed + i as u64)?;
            ours.merge(&o);
            cv.merge(&c);
        }
        let name = path
            .file_name()
            .map(|n| n.to_string_lossy().into_owned())
            .unwrap_or_default();
        rows.push(row(format!("recorded: {name}"), tracks.len(), &ours, &cv));
    }

    let timing = [64usize, 256, 1024, 4096]
        .iter()
        .map(|&m| time_forecasts(m, if args.quick { 20 } else { 200 }))
        .collect::<Result<Vec<_>>>()?;

    std::fs::create_dir_all(&args.out)
        .with_context(|| format!("creating {}", args.out.display()))?;
    let png = args.out.join("prediction_tube.png");
    tube_plot(&png, args.seed).context("writing the tube plot")?;
    let report = Report {
        seeds,
        horizons: HORIZONS,
        rows,
        timing,
        target_us_m256_h20: 150.0,
        plots: vec![png],
    };
    let json = serde_json::to_string_pretty(&report)?;
    std::fs::write(args.out.join("prediction.json"), &json)?;
    args.json.emit(&report, || print_markdown(&report))?;
    Ok(())
}

/// µs per `forecast_into` (M particles, H = 20) from a fixed filter state on
/// a `slalom` walk, repeated `reps` times; and µs per `update` while warming up.
fn time_forecasts(m: usize, reps: usize) -> Result<Timing> {
    let walk = walks::generate(WalkKind::Slalom, 1)?;
    let cfg = Config {
        particles: m,
        ..Config::default()
    };
    let h = cfg.horizon;
    let mut pred = Predictor::new(cfg, walk.map.clone(), 1)?;
    let warm = (3.0 / walk.dt_s) as usize;
    let t_update = Instant::now();
    for (i, fix) in walk.fixes.iter().take(warm).enumerate() {
        pred.update(i as f64 * walk.dt_s, fix);
    }
    let update_mean_us = t_update.elapsed().as_secs_f64() * 1e6 / warm as f64;
    let t = (warm - 1) as f64 * walk.dt_s;
    let mut tube = vec![[0.0f32; 2]; m * h];
    let mut mean = vec![[0.0f32; 2]; h];
    let mut cov = vec![[0.0f32; 3]; h];
    let reps = if m >= 1024 { (reps / 4).max(5) } else { reps };
    let mut us = Vec::with_capacity(reps);
    for _ in 0..reps {
        let t0 = Instant::now();
        let info = pred.forecast_into(t, &[], &mut tube, &mut mean, &mut cov)?;
        us.push(t0.elapsed().as_secs_f64() * 1e6);
        std::hint::black_box(info);
    }
    let mean_us = us.iter().sum::<f64>() / us.len() as f64;
    us.sort_by(f64::total_cmp);
    let pct = |q: f64| tandem_map::stats::percentile_sorted(&us, q);
    Ok(Timing {
        m,
        h,
        forecasts: us.len(),
        mean_us,
        p50_us: pct(0.5),
        p99_us: pct(0.99),
        min_us: us[0],
        update_mean_us,
    })
}

fn print_markdown(r: &Report) {
    println!(
        "Prediction: particle filter + map-aware forecast (ours) vs constant-velocity Kalman (CV); \
         walks with seeds {}..{}, fixes = truth + N(0, 0.05²) at 50 Hz, a forecast every 0.5 s, M = 256, H = 20, dt = 0.1 s.\n",
        r.seeds.0, r.seeds.1
    );
    println!("| walks | n | forecasts | coverage h=5 | h=10 | h=20 | CV coverage h=5 | h=10 | h=20 | ADE ours (m) | ADE CV (m) | FDE ours (m) | FDE CV (m) | inside obstacles |");
    println!("|---|---|---|---|---|---|---|---|---|---|---|---|---|---|");
    for w in &r.rows {
        println!(
            "| {} | {} | {} | {:.3} | {:.3} | {:.3} | {:.3} | {:.3} | {:.3} | {:.3} | {:.3} | {:.3} | {:.3} | {:.4} |",
            w.walks,
            w.count,
            w.forecasts,
            w.coverage[0],
            w.coverage[1],
            w.coverage[2],
            w.coverage_cv[0],
            w.coverage_cv[1],
            w.coverage_cv[2],
            w.ade_m,
            w.ade_cv_m,
            w.fde_m,
            w.fde_cv_m,
            w.inside_fraction
        );
    }
    println!(
        "\nTime per forecast (H = 20, slalom map; target for M = 256: under {:.0} µs):\n",
        r.target_us_m256_h20
    );
    println!("| M | forecasts | mean (µs) | p50 (µs) | p99 (µs) | min (µs) | update mean (µs) |\n|---|---|---|---|---|---|---|");
    for t in &r.timing {
        println!(
            "| {} | {} | {:.1} | {:.1} | {:.1} | {:.1} | {:.1} |",
            t.m, t.forecasts, t.mean_us, t.p50_us, t.p99_us, t.min_us, t.update_mean_us
        );
    }
    println!();
    for p in &r.plots {
        println!("plot: {}", p.display());
    }
}

/// One forecast tube on a `corner` walk, taken where the true path turns
/// the most over the next 2 s, with the map, the past path, the true future
/// path and the forecast mean.
fn tube_plot(path: &Path, seed: u64) -> Result<()> {
    tandem_launcher::plots::register_font();
    let walk = walks::generate(WalkKind::Corner, seed)?;
    let cfg = Config::default();
    let (m, h) = (cfg.particles, cfg.horizon);
    let steps_ahead = (h as f64 * cfg.dt_s / walk.dt_s).round() as usize;
    let warm = (1.0 / walk.dt_s) as usize;
    let turn = |i: usize| {
        let a = walk.truth_velocity[i];
        let b = walk.truth_velocity[i + steps_ahead];
        a.normalize().dot(&b.normalize())
    };
    let last = walk.truth.len().saturating_sub(steps_ahead + 1);
    let at = (warm..last)
        .min_by(|&a, &b| turn(a).total_cmp(&turn(b)))
        .unwrap_or(warm);
    let mut pred = Predictor::new(cfg.clone(), walk.map.clone(), seed)?;
    for (i, fix) in walk.fixes.iter().take(at + 1).enumerate() {
        pred.update(i as f64 * walk.dt_s, fix);
    }
    let t = at as f64 * walk.dt_s;
    let mut tube = vec![[0.0f32; 2]; m * h];
    let mut mean = vec![[0.0f32; 2]; h];
    let mut cov = vec![[0.0f32; 3]; h];
    pred.forecast_into(t, &[], &mut tube, &mut mean, &mut cov)?;
    draw_tube(path, &walk.map, &walk, at, steps_ahead, &tube, &mean, m, h)
}

#[allow(clippy::too_many_arguments)]
fn draw_tube(
    path: &Path,
    map: &Map,
    walk: &Walk,
    at: usize,
    ahead: usize,
    tube: &[[f32; 2]],
    mean: &[[f32; 2]],
    m: usize,
    h: usize,
) -> Result<()> {
    let (w, hgt) = (map.max[0] - map.min[0], map.max[1] - map.min[1]);
    let px = 900.0 / w.max(hgt);
    let root = BitMapBackend::new(path, ((w * px) as u32 + 120, (hgt * px) as u32 + 110))
        .into_drawing_area();
    root.fill(&WHITE)?;
    let mut c = ChartBuilder::on(&root)
        .caption(
            format!(
                "forecast tube (M = {m}, H = {h}, dt = 0.1 s) at t = {:.1} s",
                at as f64 * walk.dt_s
            ),
            ("sans-serif", 20),
        )
        .margin(10)
        .x_label_area_size(35)
        .y_label_area_size(45)
        .build_cartesian_2d(map.min[0]..map.max[0], map.min[1]..map.max[1])?;
    c.configure_mesh().x_desc("x (m)").y_desc("y (m)").draw()?;
    let grey = RGBColor(120, 120, 120);
    c.draw_series(
        map.obstacles
            .iter()
            .map(|s| Polygon::new(outline(s), grey.filled())),
    )?
    .label("obstacles")
    .legend(move |(x, y)| Rectangle::new([(x, y - 5), (x + 12, y + 5)], grey.filled()));
    for k in 0..h {
        let f = k as f64 / (h - 1).max(1) as f64;
        let color = RGBColor(
            (40.0 + 200.0 * f) as u8,
            (90.0 * (1.0 - f)) as u8,
            (230.0 * (1.0 - f) + 20.0) as u8,
        );
        c.draw_series(
            tube[k * m..(k + 1) * m]
                .iter()
                .map(|p| Circle::new((p[0] as f64, p[1] as f64), 1, color.filled())),
        )?;
    }
    let past = at.saturating_sub(150);
    c.draw_series(LineSeries::new(
        walk.truth[past..=at].iter().map(|p| (p.x, p.y)),
        BLACK.stroke_width(2),
    ))?
    .label("past path")
    .legend(|(x, y)| PathElement::new(vec![(x, y), (x + 20, y)], BLACK.stroke_width(2)));
    let cyan = RGBColor(0, 170, 200);
    let end = (at + ahead).min(walk.truth.len() - 1);
    c.draw_series(LineSeries::new(
        walk.truth[at..=end].iter().map(|p| (p.x, p.y)),
        cyan.stroke_width(3),
    ))?
    .label("true future path (2 s)")
    .legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 20, y)], cyan.stroke_width(3)));
    let orange = RGBColor(240, 140, 0);
    let now: Vec2 = walk.truth[at];
    c.draw_series(LineSeries::new(
        std::iter::once((now.x, now.y)).chain(mean.iter().map(|p| (p[0] as f64, p[1] as f64))),
        orange.stroke_width(3),
    ))?
    .label("forecast mean (particles: blue = 0.1 s ... red = 2 s)")
    .legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 20, y)], orange.stroke_width(3)));
    c.configure_series_labels()
        .background_style(WHITE)
        .border_style(BLACK)
        .draw()?;
    root.present()?;
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_quick_prediction_bench_writes_every_row_timing_and_the_plot() {
        let out = std::env::temp_dir().join(format!(
            "tandem-bench-prediction-test-{}",
            std::process::id()
        ));
        let args = PredictionArgs {
            json: JsonArgs {
                json: true,
                json_out: None,
            },
            out: out.clone(),
            seed: 500,
            walks: 20,
            tracks: None,
            quick: true,
        };
        run(&args).unwrap();
        let text = std::fs::read_to_string(out.join("prediction.json")).unwrap();
        let json: serde_json::Value = serde_json::from_str(&text).unwrap();
        let rows = json["rows"].as_array().unwrap();
        // Five walk kinds plus the pooled turning row.
        assert_eq!(rows.len(), 6);
        for r in rows {
            assert!(r["forecasts"].as_u64().unwrap() > 20, "{r}");
            assert_eq!(r["inside_fraction"].as_f64().unwrap(), 0.0, "{r}");
            for c in r["coverage"].as_array().unwrap() {
                assert!((0.0..=1.0).contains(&c.as_f64().unwrap()), "{r}");
            }
            assert!(r["ade_m"].as_f64().unwrap() > 0.0);
            assert!(r["ade_cv_m"].as_f64().unwrap() > 0.0);
        }
        let ms: Vec<u64> = json["timing"]
            .as_array()
            .unwrap()
            .iter()
            .map(|t| t["m"].as_u64().unwrap())
            .collect();
        assert_eq!(ms, [64, 256, 1024, 4096]);
        let png = std::fs::metadata(out.join("prediction_tube.png")).unwrap();
        assert!(png.len() > 10_000, "{} bytes", png.len());
        std::fs::remove_dir_all(&out).ok();
    }
}
