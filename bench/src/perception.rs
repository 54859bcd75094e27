//! `tandem-bench perception` (issue 3, item 6): the perception methods over
//! seeded walks (the `perception` scenario's route, a sharp-turn route
//! passing behind the robots' line, a U-turn route) for σ, NLOS probability
//! and team size; RMSE, p95 error, failures, ghost picks and the unsmoothed
//! candidate's RMSE over the snapshot Cramér–Rao bound; ns per update; and
//! the paper's Fig. 6 and Fig. 7 equivalents as PNGs.

use anyhow::{Context, Result};
use plotters::coord::Shift;
use plotters::prelude::*;
use serde::Serialize;
use std::path::{Path, PathBuf};
use std::time::Instant;
use tandem_launcher::output::JsonArgs;
use tandem_perception::walks::{self, Frame, RangeModel, Score, StepRecord};
use tandem_perception::{Config, Method, Perception, RangeMeasurement};

#[derive(clap::Args, Debug)]
pub struct PerceptionArgs {
    #[command(flatten)]
    pub json: JsonArgs,
    /// Directory for the PNG plots.
    #[arg(long, default_value = "target/bench/perception")]
    pub out: PathBuf,
    /// Seed of the range noise.
    #[arg(long, default_value_t = 1)]
    pub seed: u64,
    /// Only σ = 0.05 m and fewer timed updates (a smoke run).
    #[arg(long)]
    pub quick: bool,
}

const METHODS: [Method; 4] = [
    Method::RegionTwoPhase,
    Method::CircleIntersection,
    Method::FrontVectorOnly,
    Method::VelocityOnly,
];
const NLOS_BIAS_M: f64 = 0.3;

#[derive(Serialize)]
struct Row {
    method: Method,
    robots: usize,
    sigma_m: f64,
    nlos_p: f64,
    steps: usize,
    rmse_m: f64,
    p95_m: f64,
    max_m: f64,
    failures: usize,
    ghost_picks: usize,
    raw_rmse_over_crb: f64,
}

/// One method on one route (two robots, σ = 0.05 m, no NLOS): the
/// paper's Fig. 6c contrast per walk.
#[derive(Serialize)]
struct RouteRow {
    route: &'static str,
    method: Method,
    steps: usize,
    near_line_steps: usize,
    rmse_m: f64,
    p95_m: f64,
    max_m: f64,
    failures: usize,
    ghost_picks: usize,
}

#[derive(Serialize)]
struct Timing {
    robots: usize,
    updates: usize,
    mean_ns: f64,
    p50_ns: u64,
    p99_ns: u64,
}

/// Ours with a team of `robots` in `layout`, clean and with NLOS on one
/// anchor (robot 0), σ = 0.05 m, over every route.
#[derive(Serialize)]
struct TeamRow {
    layout: &'static str,
    robots: usize,
    clean_rmse_m: f64,
    nlos_rmse_m: f64,
    clean_ghost_picks: usize,
    nlos_ghost_picks: usize,
    nlos_failures: usize,
}

/// NLOS on one anchor in the team table: robot 0's range is biased by
/// `NLOS_BIAS_M` in this share of the steps.
const ONE_ANCHOR_NLOS_P: f64 = 0.3;

#[derive(Serialize)]
struct Report {
    routes: Vec<(&'static str, f64)>,
    nlos_bias_m: f64,
    rows: Vec<Row>,
    teams: Vec<TeamRow>,
    per_route: Vec<RouteRow>,
    timing: Vec<Timing>,
    plots: Vec<PathBuf>,
}

pub fn run(args: &PerceptionArgs) -> Result<()> {
    let sigmas: &[f64] = if args.quick {
        &[0.05]
    } else {
        &[0.02, 0.05, 0.10, 0.20]
    };
    let walks_by_team = walks_by_team();
    let routes: Vec<(&'static str, f64)> = walks::routes()
        .iter()
        .zip(&walks_by_team[0].1)
        .map(|((name, ..), f)| (*name, f.len() as f64 * walks::DT))
        .collect();
    let rows = sweep(sigmas, &walks_by_team, args.seed);
    let teams = team_rows(args.seed);
    let per_route = per_route(&walks_by_team[0].1, args.seed);
    let timing = [2usize, 4]
        .iter()
        .map(|&n| {
            time_updates(
                &walks_by_team[n - 2].1[0],
                n,
                if args.quick { 1 } else { 10 },
                args.seed,
            )
        })
        .collect();

    std::fs::create_dir_all(&args.out)
        .with_context(|| format!("creating {}", args.out.display()))?;
    let two = &walks_by_team[0].1;
    let plots = write_plots(&args.out, &two[0], &two[0], args.seed).context("writing plots")?;

    let report = Report {
        routes,
        nlos_bias_m: NLOS_BIAS_M,
        rows,
        teams,
        per_route,
        timing,
        plots,
    };
    args.json.emit(&report, || print_markdown(&report))?;
    Ok(())
}

/// The frames of every route walked by a team of 2, 3 and 4 robots.
fn walks_by_team() -> Vec<(usize, Vec<Vec<Frame>>)> {
    [2usize, 3, 4]
        .iter()
        .map(|&n| {
            let frames = walks::routes()
                .iter()
                .map(|(_, start, wps)| walks::walk(*start, wps, walks::SPEED, n, 0.6))
                .collect();
            (n, frames)
        })
        .collect()
}

/// Ours for 2, 3 and 4 robots on one bar and 3 and 4 at a 1.2 × 0.8 m
/// table (`walks::Layout::Table`), clean and with NLOS on robot 0.
fn team_rows(seed: u64) -> Vec<TeamRow> {
    let layouts = [
        ("bar", walks::Layout::Bar, &[2usize, 3, 4][..]),
        ("table", walks::Layout::Table, &[3usize, 4][..]),
    ];
    let sigma = 0.05;
    let cfg = Config {
        sigma_m: sigma,
        ..Config::default()
    };
    let nlos = RangeModel {
        nlos_p: ONE_ANCHOR_NLOS_P,
        nlos_bias_m: NLOS_BIAS_M,
        nlos_robot: Some(0),
        ..RangeModel::clean(sigma)
    };
    let mut rows = Vec::new();
    for (name, layout, sizes) in layouts {
        for &n in sizes {
            let score = |model: &RangeModel| {
                let mut total = Score {
                    min_line_dist: f64::INFINITY,
                    ..Score::default()
                };
                for (k, (_, start, wps)) in walks::routes().iter().enumerate() {
                    let legs: Vec<walks::Leg> = wps.iter().map(|&w| walks::Leg::To(w)).collect();
                    let frames = walks::walk_layout(*start, &legs, walks::SPEED, n, layout, 0.6);
                    let s =
                        walks::evaluate(&frames, cfg.clone(), model, seed * 100 + k as u64, None);
                    total.absorb(&s);
                }
                total
            };
            let (clean, biased) = (score(&RangeModel::clean(sigma)), score(&nlos));
            rows.push(TeamRow {
                layout: name,
                robots: n,
                clean_rmse_m: clean.rmse(),
                nlos_rmse_m: biased.rmse(),
                clean_ghost_picks: clean.ghost_picks,
                nlos_ghost_picks: biased.ghost_picks,
                nlos_failures: biased.failures,
            });
        }
    }
    rows
}

/// One row per σ, NLOS probability, team size and method, each over every
/// route.
fn sweep(sigmas: &[f64], walks_by_team: &[(usize, Vec<Vec<Frame>>)], seed: u64) -> Vec<Row> {
    let mut rows = Vec::new();
    for &sigma in sigmas {
        for nlos_p in [0.0, 0.1] {
            for (n, route_frames) in walks_by_team {
                for method in METHODS {
                    rows.push(sweep_row(method, *n, sigma, nlos_p, route_frames, seed));
                }
            }
        }
    }
    rows
}

/// One method with `robots` robots, range noise σ and NLOS probability
/// `nlos_p`, scored over every route together.
fn sweep_row(
    method: Method,
    robots: usize,
    sigma: f64,
    nlos_p: f64,
    route_frames: &[Vec<Frame>],
    seed: u64,
) -> Row {
    let cfg = Config {
        method,
        sigma_m: sigma,
        ..Config::default()
    };
    let model = RangeModel {
        nlos_p,
        nlos_bias_m: NLOS_BIAS_M,
        ..RangeModel::clean(sigma)
    };
    let mut total = Score {
        min_line_dist: f64::INFINITY,
        ..Score::default()
    };
    for (k, frames) in route_frames.iter().enumerate() {
        let s = walks::evaluate(frames, cfg.clone(), &model, seed * 100 + k as u64, None);
        total.absorb(&s);
    }
    Row {
        method,
        robots,
        sigma_m: sigma,
        nlos_p,
        steps: total.steps,
        rmse_m: total.rmse(),
        p95_m: total.p95(),
        max_m: total.max_err,
        failures: total.failures,
        ghost_picks: total.ghost_picks,
        raw_rmse_over_crb: total.raw_over_crb(),
    }
}

/// Every method on each route walked by two robots, σ = 0.05 m, no NLOS.
fn per_route(two_robot_frames: &[Vec<Frame>], seed: u64) -> Vec<RouteRow> {
    let mut per_route = Vec::new();
    for (k, ((name, ..), frames)) in walks::routes().iter().zip(two_robot_frames).enumerate() {
        let near = walks::near_line_steps(frames, 20.0);
        for method in METHODS {
            let cfg = Config {
                method,
                ..Config::default()
            };
            let s = walks::evaluate(
                frames,
                cfg,
                &RangeModel::clean(0.05),
                seed * 100 + k as u64,
                None,
            );
            per_route.push(RouteRow {
                route: name,
                method,
                steps: s.steps,
                near_line_steps: near,
                rmse_m: s.rmse(),
                p95_m: s.p95(),
                max_m: s.max_err,
                failures: s.failures,
                ghost_picks: s.ghost_picks,
            });
        }
    }
    per_route
}

/// ns per `update` on the `perception` route (ranges precomputed, so only
/// the update is timed), repeated `reps` times.
fn time_updates(frames: &[Frame], n: usize, reps: usize, seed: u64) -> Timing {
    use rand::{Rng, SeedableRng};
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed);
    let noise = rand_distr::Normal::new(0.0, 0.05).expect("sigma > 0");
    let ranges: Vec<Vec<RangeMeasurement>> = frames
        .iter()
        .map(|f| {
            f.anchors
                .iter()
                .enumerate()
                .map(|(i, a)| RangeMeasurement {
                    robot_id: i as u32,
                    anchor: *a,
                    range_3d_m: ((f.truth - a).norm_squared() + 0.36).sqrt() + rng.sample(noise),
                })
                .collect()
        })
        .collect();
    let mut ns = Vec::with_capacity(frames.len() * reps);
    for rep in 0..reps {
        let mut per = Perception::new(Config::default(), n).expect("valid config");
        for (k, (f, r)) in frames.iter().zip(&ranges).enumerate() {
            let seq = (rep * frames.len() + k) as u64;
            let t0 = Instant::now();
            let e = per.update(f.t, seq, r, f.v_front, f.p_mid);
            ns.push(t0.elapsed().as_nanos() as u64);
            std::hint::black_box(e);
        }
    }
    let mean_ns = ns.iter().sum::<u64>() as f64 / ns.len() as f64;
    ns.sort_unstable();
    let pct = |q: f64| ns[((ns.len() - 1) as f64 * q) as usize];
    Timing {
        robots: n,
        updates: ns.len(),
        mean_ns,
        p50_ns: pct(0.5),
        p99_ns: pct(0.99),
    }
}

fn method_name(m: Method) -> &'static str {
    match m {
        Method::RegionTwoPhase => "region + two-phase (ours)",
        Method::CircleIntersection => "circle intersection",
        Method::FrontVectorOnly => "front vector only",
        Method::VelocityOnly => "velocity only",
    }
}

fn print_markdown(r: &Report) {
    let routes: Vec<String> = r
        .routes
        .iter()
        .map(|(n, s)| format!("{n} ({s:.0} s)"))
        .collect();
    println!(
        "Perception over {} at 50 Hz, person {} m/s; NLOS: each range +{} m with probability p.\n",
        routes.join(", "),
        walks::SPEED,
        r.nlos_bias_m
    );
    println!("| method | robots | σ (m) | NLOS p | steps | RMSE (m) | p95 (m) | max (m) | failures | ghost picks | candidate RMSE / CRB |");
    println!("|---|---|---|---|---|---|---|---|---|---|---|");
    for row in &r.rows {
        println!(
            "| {} | {} | {:.2} | {:.1} | {} | {:.3} | {:.3} | {:.2} | {} | {} | {:.2} |",
            method_name(row.method),
            row.robots,
            row.sigma_m,
            row.nlos_p,
            row.steps,
            row.rmse_m,
            row.p95_m,
            row.max_m,
            row.failures,
            row.ghost_picks,
            row.raw_rmse_over_crb
        );
    }
    print_teams(r);
    println!("\nPer walk, two robots, σ = 0.05 m, no NLOS (\"near line\": steps with the person within 20° of the robots' line):\n");
    println!("| walk | method | steps | near line | RMSE (m) | p95 (m) | max (m) | failures | ghost picks |");
    println!("|---|---|---|---|---|---|---|---|---|");
    for row in &r.per_route {
        println!(
            "| {} | {} | {} | {} | {:.3} | {:.3} | {:.2} | {} | {} |",
            row.route,
            method_name(row.method),
            row.steps,
            row.near_line_steps,
            row.rmse_m,
            row.p95_m,
            row.max_m,
            row.failures,
            row.ghost_picks
        );
    }
    println!("\n| robots | updates | mean (ns) | p50 (ns) | p99 (ns) |\n|---|---|---|---|---|");
    for t in &r.timing {
        println!(
            "| {} | {} | {:.0} | {} | {} |",
            t.robots, t.updates, t.mean_ns, t.p50_ns, t.p99_ns
        );
    }
    println!();
    for p in &r.plots {
        println!("plot: {}", p.display());
    }
}

/// The table of ours by team layout and size.
fn print_teams(r: &Report) {
    println!(
        "\nOurs by team, σ = 0.05 m: robots on one 1.2 m bar (evenly, end to end) or at a \
         1.2 x 0.8 m table (front corners, then the back edge's middle or its corners); NLOS: \
         robot 0's range +{} m in {:.0} % of the steps (issue 17 goal: RMSE within 1.5x of clean).\n",
        r.nlos_bias_m,
        100.0 * ONE_ANCHOR_NLOS_P
    );
    println!("| layout | robots | RMSE clean (m) | RMSE NLOS on robot 0 (m) | NLOS / clean | ghost picks clean / NLOS | failures NLOS |");
    println!("|---|---|---|---|---|---|---|");
    for t in &r.teams {
        println!(
            "| {} | {} | {:.3} | {:.3} | {:.2} | {} / {} | {} |",
            t.layout,
            t.robots,
            t.clean_rmse_m,
            t.nlos_rmse_m,
            t.nlos_rmse_m / t.clean_rmse_m,
            t.clean_ghost_picks,
            t.nlos_ghost_picks,
            t.nlos_failures
        );
    }
}

/// Fig. 6 (error over time, chosen vs rejected candidate, failures of the
/// baseline) and Fig. 7 (paths and ghosts) on the `perception` route, which
/// passes beside the team and across the robots' line; two robots,
/// σ = 0.05 m.
fn write_plots(
    dir: &Path,
    fig6_frames: &[Frame],
    fig7_frames: &[Frame],
    seed: u64,
) -> Result<Vec<PathBuf>> {
    tandem_launcher::plots::register_font();
    let model = RangeModel::clean(0.05);
    let base_cfg = Config {
        method: Method::CircleIntersection,
        ..Config::default()
    };
    let (mut ours, mut base) = (Vec::new(), Vec::new());
    walks::evaluate(
        fig6_frames,
        Config::default(),
        &model,
        seed,
        Some(&mut ours),
    );
    walks::evaluate(fig6_frames, base_cfg, &model, seed, Some(&mut base));
    let fig6 = dir.join("fig6_perception_error.png");
    fig6_plot(&fig6, &ours, &base)?;
    let mut ours = Vec::new();
    walks::evaluate(
        fig7_frames,
        Config::default(),
        &model,
        seed,
        Some(&mut ours),
    );
    let fig7 = dir.join("fig7_perception_paths.png");
    fig7_plot(&fig7, fig7_frames, &ours)?;
    Ok(vec![fig6, fig7])
}

/// Fig. 6: (a) our estimation error, (b) the chosen and the rejected
/// candidate's distance to the truth, (c) cumulative failures, ours
/// against circle intersection; one panel each over time.
fn fig6_plot(path: &Path, ours: &[StepRecord], base: &[StepRecord]) -> Result<()> {
    let root = BitMapBackend::new(path, (1200, 1000)).into_drawing_area();
    root.fill(&WHITE)?;
    let panels = root.split_evenly((3, 1));
    let t_max = ours.last().map_or(1.0, |r| r.t);
    fig6a_error(&panels[0], ours, t_max)?;
    fig6b_candidates(&panels[1], ours, t_max)?;
    fig6c_failures(&panels[2], ours, base, t_max)?;
    root.present()?;
    Ok(())
}

type Panel<'a> = DrawingArea<BitMapBackend<'a>, Shift>;

fn fig6a_error(panel: &Panel, ours: &[StepRecord], t_max: f64) -> Result<()> {
    let err: Vec<(f64, f64)> = ours
        .iter()
        .map(|r| (r.t, (r.estimate - r.truth).norm()))
        .collect();
    let e_max = err.iter().map(|p| p.1).fold(0.05, f64::max);
    let mut c = ChartBuilder::on(panel)
        .caption(
            "(a) estimation error, ours (perception walk, 2 robots, σ = 0.05 m)",
            ("sans-serif", 20),
        )
        .margin(10)
        .x_label_area_size(30)
        .y_label_area_size(50)
        .build_cartesian_2d(0.0..t_max, 0.0..e_max * 1.05)?;
    c.configure_mesh()
        .x_desc("t (s)")
        .y_desc("error (m)")
        .draw()?;
    c.draw_series(LineSeries::new(err, &BLUE))?;
    Ok(())
}

fn fig6b_candidates(panel: &Panel, ours: &[StepRecord], t_max: f64) -> Result<()> {
    let chosen: Vec<(f64, f64)> = ours
        .iter()
        .filter(|r| r.rejected.is_some())
        .filter_map(|r| r.raw.map(|p| (r.t, (p - r.truth).norm())))
        .collect();
    let rejected: Vec<(f64, f64)> = ours
        .iter()
        .filter_map(|r| r.rejected.map(|p| (r.t, (p - r.truth).norm())))
        .collect();
    let d_max = rejected
        .iter()
        .chain(&chosen)
        .map(|p| p.1)
        .fold(0.1, f64::max);
    let mut c = ChartBuilder::on(panel)
        .caption(
            "(b) distance to truth: chosen vs rejected candidate",
            ("sans-serif", 20),
        )
        .margin(10)
        .x_label_area_size(30)
        .y_label_area_size(50)
        .build_cartesian_2d(0.0..t_max, 0.0..d_max * 1.05)?;
    c.configure_mesh()
        .x_desc("t (s)")
        .y_desc("distance (m)")
        .draw()?;
    c.draw_series(
        rejected
            .iter()
            .map(|&p| Circle::new(p, 1, RGBColor(150, 150, 150).filled())),
    )?
    .label("rejected")
    .legend(|(x, y)| Circle::new((x, y), 3, RGBColor(150, 150, 150).filled()));
    c.draw_series(chosen.iter().map(|&p| Circle::new(p, 1, GREEN.filled())))?
        .label("chosen")
        .legend(|(x, y)| Circle::new((x, y), 3, GREEN.filled()));
    c.configure_series_labels()
        .label_font(("sans-serif", 16))
        .background_style(WHITE)
        .border_style(BLACK)
        .draw()?;
    Ok(())
}

fn fig6c_failures(
    panel: &Panel,
    ours: &[StepRecord],
    base: &[StepRecord],
    t_max: f64,
) -> Result<()> {
    let cumulative = |rs: &[StepRecord]| -> Vec<(f64, f64)> {
        let mut n = 0.0;
        rs.iter()
            .map(|r| {
                if r.raw.is_none() {
                    n += 1.0;
                }
                (r.t, n)
            })
            .collect()
    };
    let (co, cb) = (cumulative(ours), cumulative(base));
    let f_max = cb
        .last()
        .map_or(1.0, |p| p.1)
        .max(co.last().map_or(1.0, |p| p.1))
        .max(1.0);
    let mut c = ChartBuilder::on(panel)
        .caption("(c) cumulative localisation failures", ("sans-serif", 20))
        .margin(10)
        .x_label_area_size(30)
        .y_label_area_size(50)
        .build_cartesian_2d(0.0..t_max, 0.0..f_max * 1.1)?;
    c.configure_mesh()
        .x_desc("t (s)")
        .y_desc("failures")
        .draw()?;
    c.draw_series(LineSeries::new(cb, &RED))?
        .label("circle intersection")
        .legend(|(x, y)| PathElement::new(vec![(x, y), (x + 20, y)], RED));
    c.draw_series(LineSeries::new(co, &BLUE))?
        .label("ours")
        .legend(|(x, y)| PathElement::new(vec![(x, y), (x + 20, y)], BLUE));
    c.configure_series_labels()
        .label_font(("sans-serif", 16))
        .background_style(WHITE)
        .border_style(BLACK)
        .draw()?;
    Ok(())
}

fn fig7_plot(path: &Path, frames: &[Frame], ours: &[StepRecord]) -> Result<()> {
    let pts = frames.iter().flat_map(|f| [f.truth, f.p_mid]);
    let (mut lo, mut hi) = (
        (f64::INFINITY, f64::INFINITY),
        (f64::NEG_INFINITY, f64::NEG_INFINITY),
    );
    for p in pts {
        lo = (lo.0.min(p.x), lo.1.min(p.y));
        hi = (hi.0.max(p.x), hi.1.max(p.y));
    }
    let pad = 2.0;
    let root = BitMapBackend::new(path, (1200, 1000)).into_drawing_area();
    root.fill(&WHITE)?;
    let mut c = ChartBuilder::on(&root)
        .caption(
            "true path, estimate and rejected ghost candidates (2 robots, σ = 0.05 m)",
            ("sans-serif", 22),
        )
        .margin(15)
        .x_label_area_size(35)
        .y_label_area_size(45)
        .build_cartesian_2d(lo.0 - pad..hi.0 + pad, lo.1 - pad..hi.1 + pad)?;
    c.configure_mesh().x_desc("x (m)").y_desc("y (m)").draw()?;
    let grey = RGBColor(160, 160, 160);
    c.draw_series(
        ours.iter()
            .step_by(5)
            .filter_map(|r| r.rejected)
            .map(|p| Circle::new((p.x, p.y), 1, grey.filled())),
    )?
    .label("rejected (ghost) candidates")
    .legend(move |(x, y)| Circle::new((x, y), 3, grey.filled()));
    let cyan = RGBColor(0, 170, 200);
    c.draw_series(LineSeries::new(
        frames.iter().map(|f| (f.truth.x, f.truth.y)),
        cyan.stroke_width(3),
    ))?
    .label("ground truth")
    .legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 20, y)], cyan.stroke_width(3)));
    let orange = RGBColor(240, 140, 0);
    c.draw_series(LineSeries::new(
        ours.iter().map(|r| (r.estimate.x, r.estimate.y)),
        orange.stroke_width(2),
    ))?
    .label("estimate")
    .legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 20, y)], orange.stroke_width(2)));
    c.draw_series(LineSeries::new(
        frames.iter().map(|f| (f.p_mid.x, f.p_mid.y)),
        &BLACK,
    ))?
    .label("team midpoint")
    .legend(|(x, y)| PathElement::new(vec![(x, y), (x + 20, y)], BLACK));
    c.configure_series_labels()
        .label_font(("sans-serif", 16))
        .background_style(WHITE)
        .border_style(BLACK)
        .draw()?;
    root.present()?;
    Ok(())
}
