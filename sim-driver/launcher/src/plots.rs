//! PNG plots of a run (plotters): the map with true, estimated and ghost
//! paths and the team's path (paper Fig. 7), estimation error over time
//! (Fig. 6), cost and triggers on one timeline, the cost by term with what
//! the supervisor judged (`cost_plot`), latency percentile curves.

use crate::launch::Summary;
use anyhow::{Context, Result};
use hdrhistogram::Histogram;
use plotters::prelude::*;
use std::path::{Path, PathBuf};
use tandem_map::{Map, Shape};
use tandem_sim::metrics::FrameRecord;

#[derive(serde::Deserialize)]
struct Trace {
    map: Map,
    appeared: Vec<Shape>,
    route: Vec<[f64; 2]>,
    frames: Vec<FrameRecord>,
}

/// The plots' one font, bundled (DejaVu Sans, `assets/`, Bitstream Vera
/// licence beside it) and drawn by plotters' pure-Rust `ab_glyph` path, so
/// drawing text needs no system font library.
const FONT: &[u8] = include_bytes!("../assets/DejaVuSans.ttf");

/// Registers the bundled font as "sans-serif", once per process; every
/// function here that draws calls it, and so must any other caller of
/// plotters (the benches).
pub fn register_font() {
    static ONCE: std::sync::Once = std::sync::Once::new();
    ONCE.call_once(|| {
        if plotters::style::register_font("sans-serif", FontStyle::Normal, FONT).is_err() {
            tracing::warn!("plots: the bundled font does not parse: plots will have no text");
        }
    });
}

/// Writes every plot into `dir` and returns their paths.
pub fn write_all(dir: &Path, summary: &Summary) -> Result<Vec<PathBuf>> {
    register_font();
    let trace: Trace = serde_json::from_slice(
        &std::fs::read(dir.join("trace.json")).context("reading trace.json")?,
    )?;
    let mut out = Vec::new();
    let p = dir.join("map.png");
    map_plot(&p, &trace, summary).context("map.png")?;
    out.push(p);
    let p = dir.join("estimation_error.png");
    error_plot(&p, &trace).context("estimation_error.png")?;
    out.push(p);
    let p = dir.join("timeline.png");
    timeline_plot(&p, &trace, summary).context("timeline.png")?;
    out.push(p);
    let p = dir.join("cost_terms.png");
    cost_terms_plot(&p, &trace, summary, dir).context("cost_terms.png")?;
    out.push(p);
    let p = dir.join("latency.png");
    latency_plot(&p, dir).context("latency.png")?;
    out.push(p);
    Ok(out)
}

/// Outline of a shape as a closed polygon, for drawing.
pub fn outline(s: &Shape) -> Vec<(f64, f64)> {
    match s {
        Shape::Disc { center, radius } => (0..48)
            .map(|k| {
                let a = k as f64 / 48.0 * std::f64::consts::TAU;
                (center.x + radius * a.cos(), center.y + radius * a.sin())
            })
            .collect(),
        Shape::Box {
            center,
            half_extents,
            angle,
        } => {
            let (sn, cs) = angle.sin_cos();
            [(-1.0, -1.0), (1.0, -1.0), (1.0, 1.0), (-1.0, 1.0)]
                .iter()
                .map(|(a, b)| {
                    let (x, y) = (a * half_extents.x, b * half_extents.y);
                    (center.x + cs * x - sn * y, center.y + sn * x + cs * y)
                })
                .collect()
        }
        Shape::Polygon { vertices } => vertices.iter().map(|v| (v.x, v.y)).collect(),
    }
}

fn draw_shape<DB: DrawingBackend>(
    chart: &mut ChartContext<
        '_,
        DB,
        Cartesian2d<plotters::coord::types::RangedCoordf64, plotters::coord::types::RangedCoordf64>,
    >,
    s: &Shape,
    color: RGBColor,
) -> Result<()>
where
    DB::ErrorType: 'static,
{
    let poly = outline(s);
    chart
        .draw_series(std::iter::once(Polygon::new(poly, color.filled())))
        .map_err(|e| anyhow::anyhow!("{e:?}"))?;
    Ok(())
}

fn map_plot(path: &Path, t: &Trace, s: &Summary) -> Result<()> {
    let (w, h) = (t.map.max[0] - t.map.min[0], t.map.max[1] - t.map.min[1]);
    let px_w = 1200u32;
    let px_h = ((px_w as f64) * h / w).clamp(300.0, 1200.0) as u32 + 80;
    let root = BitMapBackend::new(path, (px_w, px_h)).into_drawing_area();
    root.fill(&WHITE)?;
    let mut chart = ChartBuilder::on(&root)
        .caption(
            format!(
                "{} ({}): person, estimate, ghost candidates, team",
                s.world.scenario, s.controller
            ),
            ("sans-serif", 20),
        )
        .margin(10)
        .x_label_area_size(30)
        .y_label_area_size(40)
        .build_cartesian_2d(t.map.min[0]..t.map.max[0], t.map.min[1]..t.map.max[1])?;
    chart
        .configure_mesh()
        .x_desc("x [m]")
        .y_desc("y [m]")
        .draw()?;
    for o in &t.map.obstacles {
        draw_shape(&mut chart, o, RGBColor(200, 60, 40))?;
    }
    for o in &t.appeared {
        draw_shape(&mut chart, o, RGBColor(240, 150, 40))?;
    }
    draw_paths(&mut chart, t)?;
    draw_bar(&mut chart, t)?;
    chart
        .configure_series_labels()
        .background_style(WHITE.mix(0.85))
        .border_style(BLACK)
        .position(SeriesLabelPosition::UpperLeft)
        .draw()?;
    root.present()?;
    Ok(())
}

type MapChart<'a, 'b> = ChartContext<
    'a,
    BitMapBackend<'b>,
    Cartesian2d<plotters::coord::types::RangedCoordf64, plotters::coord::types::RangedCoordf64>,
>;

/// The ghost candidates, the person's planned route, and the person's true
/// and estimated paths and the team centre's (frames thinned to about 3000).
fn draw_paths(chart: &mut MapChart, t: &Trace) -> Result<()> {
    let every = (t.frames.len() / 3000).max(1);
    chart
        .draw_series(
            t.frames
                .iter()
                .step_by(every * 2)
                .filter_map(|f| f.ghost)
                .map(|g| Circle::new((g[0], g[1]), 1, RGBColor(150, 150, 150).filled())),
        )?
        .label("rejected ghost candidates")
        .legend(|(x, y)| Circle::new((x, y), 3, RGBColor(150, 150, 150).filled()));
    chart
        .draw_series(LineSeries::new(
            t.route.iter().map(|p| (p[0], p[1])),
            RGBColor(200, 200, 255),
        ))?
        .label("person's planned route")
        .legend(|(x, y)| PathElement::new(vec![(x, y), (x + 20, y)], RGBColor(200, 200, 255)));
    chart
        .draw_series(LineSeries::new(
            t.frames
                .iter()
                .step_by(every)
                .map(|f| (f.human[0], f.human[1])),
            RGBColor(0, 180, 200).stroke_width(2),
        ))?
        .label("person, ground truth")
        .legend(|(x, y)| PathElement::new(vec![(x, y), (x + 20, y)], RGBColor(0, 180, 200)));
    chart
        .draw_series(LineSeries::new(
            t.frames
                .iter()
                .step_by(every)
                .filter_map(|f| f.estimate.map(|e| (e[0], e[1]))),
            RGBColor(255, 140, 0),
        ))?
        .label("person, estimated")
        .legend(|(x, y)| PathElement::new(vec![(x, y), (x + 20, y)], RGBColor(255, 140, 0)));
    chart
        .draw_series(LineSeries::new(
            t.frames
                .iter()
                .step_by(every)
                .map(|f| (f.center[0], f.center[1])),
            RGBColor(40, 40, 40).stroke_width(2),
        ))?
        .label("team centre")
        .legend(|(x, y)| PathElement::new(vec![(x, y), (x + 20, y)], BLACK));
    Ok(())
}

/// The bar between the outer robots, about 60 times over the run.
fn draw_bar(chart: &mut MapChart, t: &Trace) -> Result<()> {
    let stride = (t.frames.len() / 60).max(1);
    for f in t.frames.iter().step_by(stride) {
        if f.robots.len() >= 2 {
            let (a, b) = (f.robots[0], f.robots[f.robots.len() - 1]);
            chart.draw_series(std::iter::once(PathElement::new(
                vec![(a[0], a[1]), (b[0], b[1])],
                RGBColor(90, 90, 90),
            )))?;
        }
    }
    Ok(())
}

fn error_plot(path: &Path, t: &Trace) -> Result<()> {
    let pts: Vec<(f64, f64)> = t
        .frames
        .iter()
        .filter_map(|f| f.fix_error_m.map(|e| (f.t, e)))
        .collect();
    let root = BitMapBackend::new(path, (1000, 400)).into_drawing_area();
    root.fill(&WHITE)?;
    let t_max = t.frames.last().map(|f| f.t).unwrap_or(1.0).max(1.0);
    let e_max = pts.iter().map(|p| p.1).fold(0.05, f64::max) * 1.1;
    let mut chart = ChartBuilder::on(&root)
        .caption(
            "Estimation error over time (perception)",
            ("sans-serif", 20),
        )
        .margin(10)
        .x_label_area_size(30)
        .y_label_area_size(50)
        .build_cartesian_2d(0.0..t_max, 0.0..e_max)?;
    chart
        .configure_mesh()
        .x_desc("sim time [s]")
        .y_desc("|estimate - truth| [m]")
        .draw()?;
    chart.draw_series(LineSeries::new(pts, RGBColor(255, 140, 0)))?;
    root.present()?;
    Ok(())
}

fn timeline_plot(path: &Path, t: &Trace, s: &Summary) -> Result<()> {
    let pts: Vec<(f64, f64)> = t
        .frames
        .iter()
        .filter_map(|f| f.cost.map(|c| (f.t, c.max(1e-3))))
        .collect();
    let root = BitMapBackend::new(path, (1000, 450)).into_drawing_area();
    root.fill(&WHITE)?;
    let t_max = t.frames.last().map(|f| f.t).unwrap_or(1.0).max(1.0);
    let c_max = pts.iter().map(|p| p.1).fold(1.0, f64::max) * 2.0;
    let mut chart = ChartBuilder::on(&root)
        .caption(
            "Planner cost, triggers and protocol state",
            ("sans-serif", 20),
        )
        .margin(10)
        .x_label_area_size(30)
        .y_label_area_size(60)
        .build_cartesian_2d(0.0..t_max, (1e-3..c_max).log_scale())?;
    chart
        .configure_mesh()
        .x_desc("sim time [s]")
        .y_desc("total cost")
        .draw()?;
    chart
        .draw_series(LineSeries::new(pts, BLUE))?
        .label("planner cost")
        .legend(|(x, y)| PathElement::new(vec![(x, y), (x + 20, y)], BLUE));
    // Shade frames outside Following.
    let shade: Vec<(f64, f64)> = t
        .frames
        .iter()
        .filter(|f| f.state != 0)
        .map(|f| (f.t, f.t + 1.0 / s.rate_hz))
        .collect();
    chart.draw_series(shade.iter().step_by(5).map(|(a, b)| {
        Rectangle::new(
            [(*a, 1e-3), (*b + 4.0 / s.rate_hz, c_max)],
            RGBColor(255, 220, 180).mix(0.5).filled(),
        )
    }))?;
    for tr in &s.world.triggers {
        let color = trigger_color(&tr.kind);
        chart
            .draw_series(std::iter::once(PathElement::new(
                vec![(tr.t_s, 1e-3), (tr.t_s, c_max)],
                color.stroke_width(2),
            )))?
            .label(format!("{} at {:.1} s", tr.kind, tr.t_s))
            .legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 20, y)], color));
    }
    for c in &s.world.choices {
        let x = c.t_s;
        chart
            .draw_series(DashedLineSeries::new(
                vec![(x, 1e-3), (x, c_max)],
                6,
                4,
                BLACK.stroke_width(1),
            ))?
            .label(format!(
                "{} ({}) at {:.1} s, {:.1} s after the alert",
                c.choice, c.source, c.t_s, c.response_s
            ))
            .legend(|(x, y)| PathElement::new(vec![(x, y), (x + 20, y)], BLACK));
    }
    chart
        .configure_series_labels()
        .background_style(WHITE.mix(0.85))
        .border_style(BLACK)
        .draw()?;
    root.present()?;
    Ok(())
}

/// The planner's cost by term, the judged `D_cost` signal and `J_passage`,
/// and `D_cost`'s thresholds from the run's `config.toml` (none drawn when
/// it does not load).
fn cost_terms_plot(path: &Path, t: &Trace, s: &Summary, dir: &Path) -> Result<()> {
    let levels = match tandem_stages::TandemConfig::from_file(&dir.join("config.toml")) {
        Ok(c) if s.controller != "baseline" => d_cost_levels(&c),
        _ => Vec::new(),
    };
    let panel = crate::cost_plot::CostPanel {
        title: format!(
            "{} ({}): MPC cost by term, D_cost judged, J_passage",
            s.world.scenario, s.controller
        ),
        frames: &t.frames,
        triggers: &s.world.triggers,
        choices: &s.world.choices,
        windows: &[],
        levels: &levels,
    };
    crate::cost_plot::write_run(path, &panel)
}

/// The colour a trigger's line has in every plot.
pub fn trigger_color(kind: &str) -> RGBColor {
    match kind {
        "D_cost" => RED,
        "D_prog" => MAGENTA,
        _ => GREEN,
    }
}

/// `D_cost`'s thresholds as labelled levels for a cost plot.
pub fn d_cost_levels(config: &tandem_stages::TandemConfig) -> Vec<(String, f64)> {
    let c = &config.supervisor.d_cost;
    vec![
        (
            format!("tau_severe {} (window median)", c.tau_severe),
            c.tau_severe,
        ),
        (
            format!("tau_sustained {} (fraction {})", c.tau_sustained, c.p_sus),
            c.tau_sustained,
        ),
    ]
}

/// HdrHistogram-style percentile curves of every histogram in
/// `dir/stages/*.hlog` but the hops, microseconds on a log axis.
fn latency_plot(path: &Path, dir: &Path) -> Result<()> {
    let mut hists: Vec<(String, Histogram<u64>)> = Vec::new();
    if let Ok(entries) = std::fs::read_dir(dir.join("stages")) {
        let mut files: Vec<PathBuf> = entries
            .flatten()
            .map(|e| e.path())
            .filter(|p| p.extension().is_some_and(|x| x == "hlog"))
            .collect();
        files.sort();
        for f in files {
            let bytes = std::fs::read(&f)?;
            for (name, h) in
                tandem_pipeline::latency::read_hlog(&bytes).map_err(|e| anyhow::anyhow!(e))?
            {
                if !h.is_empty() && !name.ends_with(".hop") && name != "planner.solve" {
                    hists.push((name, h));
                }
            }
        }
    }
    let curves: Vec<(String, &Histogram<u64>)> =
        hists.iter().map(|(n, h)| (n.clone(), h)).collect();
    percentile_png(path, "Latency by percentile (x: 1/(1-q), log)", &curves)
}

/// `(1/(1-q), value µs)` points of a histogram, up to the quantile its
/// sample count supports (x ≤ count): beyond that the curve would only
/// repeat the maximum.
pub fn percentile_curve(h: &Histogram<u64>) -> Vec<(f64, f64)> {
    let mut out = Vec::new();
    let x_max = (h.len() as f64).clamp(1.0, 1e6);
    let mut x = 1.0f64;
    while x <= x_max {
        let q = 1.0 - 1.0 / x;
        out.push((x, (h.value_at_quantile(q) as f64 / 1000.0).max(0.1)));
        x *= 1.2;
    }
    out.push((x_max, (h.max() as f64 / 1000.0).max(0.1)));
    out
}

/// The usual HdrHistogram percentile plot (x = 1/(1-q), log; y = latency
/// in µs, log) of several histograms.
pub fn percentile_png(
    path: &Path,
    title: &str,
    curves: &[(String, &Histogram<u64>)],
) -> Result<()> {
    register_font();
    let curves: Vec<(String, Vec<(f64, f64)>)> = curves
        .iter()
        .filter(|(_, h)| !h.is_empty())
        .map(|(n, h)| (n.clone(), percentile_curve(h)))
        .collect();
    let root = BitMapBackend::new(path, (1000, 520)).into_drawing_area();
    root.fill(&WHITE)?;
    let pts = curves.iter().flat_map(|(_, c)| c.iter());
    let y_max = pts.clone().map(|p| p.1).fold(1.0, f64::max) * 1.5;
    let y_min = pts
        .clone()
        .map(|p| p.1)
        .fold(f64::INFINITY, f64::min)
        .min(y_max)
        / 1.5;
    let x_max = pts.map(|p| p.0).fold(10.0, f64::max) * 1.2;
    let mut chart = ChartBuilder::on(&root)
        .caption(title, ("sans-serif", 18))
        .margin(10)
        .x_label_area_size(35)
        .y_label_area_size(60)
        .build_cartesian_2d(
            (1.0..x_max).log_scale(),
            (y_min.max(0.05)..y_max).log_scale(),
        )?;
    chart
        .configure_mesh()
        .x_desc("percentile as 1/(1-q): 10 = p90, 100 = p99, 1000 = p99.9, 10000 = p99.99")
        .y_desc("latency [µs]")
        .draw()?;
    let palette = [
        BLUE,
        RED,
        RGBColor(0, 150, 0),
        MAGENTA,
        CYAN,
        BLACK,
        RGBColor(255, 140, 0),
        RGBColor(120, 60, 0),
        RGBColor(128, 128, 128),
        RGBColor(0, 0, 110),
        RGBColor(170, 110, 255),
    ];
    for (i, (name, c)) in curves.into_iter().enumerate() {
        let color = palette[i % palette.len()];
        chart
            .draw_series(LineSeries::new(c, color.stroke_width(2)))?
            .label(name)
            .legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 20, y)], color));
    }
    chart
        .configure_series_labels()
        .background_style(WHITE.mix(0.85))
        .border_style(BLACK)
        .position(SeriesLabelPosition::UpperLeft)
        .draw()?;
    root.present()?;
    Ok(())
}
