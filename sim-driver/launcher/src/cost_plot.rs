//! The planner's cost by term over time, with what the supervisor judged:
//! one panel per run (`cost_terms.png`), and ours above the baseline for
//! `tandem costs` (`costs_<scenario>.png`). Log y axis: values under its
//! floor (a zero term, such as the baseline's risk) are not drawn.

use crate::plots::{register_font, trigger_color};
use anyhow::Result;
use plotters::coord::Shift;
use plotters::prelude::*;
use std::path::Path;
use tandem_sim::metrics::{ChoiceRecord, FrameRecord, TriggerRecord};

/// Lowest value the log axis shows.
const FLOOR: f64 = 1e-3;

/// The planner's terms in `FrameRecord::cost_terms` order, with colours.
const TERMS: [(&str, RGBColor); 5] = [
    ("effort", RGBColor(0, 120, 220)),
    ("rate", RGBColor(150, 150, 150)),
    ("tracking", RGBColor(0, 160, 0)),
    ("formation", RGBColor(170, 90, 255)),
    ("risk", RGBColor(230, 120, 0)),
];
const JUDGED: RGBColor = RGBColor(0, 0, 0);
const PASSAGE: RGBColor = RGBColor(220, 0, 0);
/// Shades of the windows, in turn.
const BANDS: [RGBColor; 3] = [
    RGBColor(255, 215, 90),
    RGBColor(150, 200, 255),
    RGBColor(170, 230, 160),
];

/// One panel: a run's frames and what is drawn over them.
pub struct CostPanel<'a> {
    pub title: String,
    pub frames: &'a [FrameRecord],
    pub triggers: &'a [TriggerRecord],
    pub choices: &'a [ChoiceRecord],
    /// Shaded time windows (label, from, to), seconds.
    pub windows: &'a [(String, f64, f64)],
    /// Horizontal lines (label, value): `D_cost`'s thresholds.
    pub levels: &'a [(String, f64)],
}

type Area<'a> = DrawingArea<BitMapBackend<'a>, Shift>;

/// Width of the legend column right of each panel, pixels.
const LEGEND_PX: u32 = 340;

/// `cost_terms.png` of one run.
pub fn write_run(path: &Path, panel: &CostPanel<'_>) -> Result<()> {
    register_font();
    let root = BitMapBackend::new(path, (1500, 560)).into_drawing_area();
    root.fill(&WHITE)?;
    let (t_max, y_max) = extent(&[panel]);
    draw(&root, panel, t_max, y_max)?;
    root.present()?;
    Ok(())
}

/// Several runs stacked on the same axes (`costs_<scenario>.png`).
pub fn write_stacked(path: &Path, panels: &[CostPanel<'_>]) -> Result<()> {
    register_font();
    let n = panels.len().max(1);
    let root = BitMapBackend::new(path, (1500, 520 * n as u32)).into_drawing_area();
    root.fill(&WHITE)?;
    let refs: Vec<&CostPanel<'_>> = panels.iter().collect();
    let (t_max, y_max) = extent(&refs);
    for (area, panel) in root.split_evenly((n, 1)).iter().zip(panels) {
        draw(area, panel, t_max, y_max)?;
    }
    root.present()?;
    Ok(())
}

/// The longest run and the largest finite value drawn, for shared axes.
fn extent(panels: &[&CostPanel<'_>]) -> (f64, f64) {
    let t_max = panels
        .iter()
        .filter_map(|p| p.frames.last().map(|f| f.t))
        .fold(1.0, f64::max);
    let values = panels.iter().flat_map(|p| {
        p.frames.iter().flat_map(|f| {
            let terms = f.cost_terms.into_iter().flatten();
            let judged = f
                .judged
                .into_iter()
                .flat_map(|j| [j.d_cost, Some(j.j_passage)]);
            terms.chain(judged.flatten())
        })
    });
    let levels = panels.iter().flat_map(|p| p.levels.iter().map(|l| l.1));
    let y_max = values
        .chain(levels)
        .filter(|v| v.is_finite())
        .fold(1.0, f64::max);
    (t_max, y_max * 2.0)
}

/// How a legend entry is drawn.
enum Key {
    Line(RGBColor, u32),
    Dashed(RGBColor),
    Band(RGBColor),
}

type Chart<'a, 'b> = ChartContext<
    'a,
    BitMapBackend<'b>,
    Cartesian2d<
        plotters::coord::types::RangedCoordf64,
        plotters::coord::combinators::LogCoord<f64>,
    >,
>;

/// One panel: the chart on the left, its legend in a column on the right.
fn draw(area: &Area<'_>, p: &CostPanel<'_>, t_max: f64, y_max: f64) -> Result<()> {
    let (w, _) = area.dim_in_pixel();
    let (left, right) = area.split_horizontally(w.saturating_sub(LEGEND_PX));
    let mut chart = ChartBuilder::on(&left)
        .caption(&p.title, ("sans-serif", 18))
        .margin(10)
        .x_label_area_size(30)
        .y_label_area_size(60)
        .build_cartesian_2d(0.0..t_max, (FLOOR..y_max).log_scale())?;
    chart
        .configure_mesh()
        .x_desc("sim time [s]")
        .y_desc("cost (planner units)")
        .draw()?;
    let mut keys = Vec::new();
    for (i, (label, a, b)) in p.windows.iter().enumerate() {
        let band = BANDS[i % BANDS.len()];
        chart.draw_series(std::iter::once(Rectangle::new(
            [(*a, FLOOR), (*b, y_max)],
            band.mix(0.4).filled(),
        )))?;
        keys.push((
            format!("window: {label} ({a:.1}-{b:.1} s)"),
            Key::Band(band),
        ));
    }
    for (i, (name, color)) in TERMS.iter().enumerate() {
        let pts = p.frames.iter().map(|f| (f.t, f.cost_terms.map(|c| c[i])));
        line(&mut chart, pts, color.stroke_width(1))?;
        let zero = p
            .frames
            .iter()
            .all(|f| f.cost_terms.is_none_or(|c| c[i] == 0.0));
        let note = if zero { " (0 throughout)" } else { "" };
        keys.push((format!("MPC {name}{note}"), Key::Line(*color, 1)));
    }
    draw_judged(&mut chart, p, &mut keys)?;
    draw_marks(&mut chart, p, y_max, &mut keys)?;
    legend(&right, &keys)
}

/// A series drawn only where it has a value above the axis floor.
fn line(
    chart: &mut Chart<'_, '_>,
    pts: impl Iterator<Item = (f64, Option<f64>)>,
    style: ShapeStyle,
) -> Result<()> {
    let mut run: Vec<(f64, f64)> = Vec::new();
    let mut runs = Vec::new();
    for (t, v) in pts {
        match v.filter(|v| *v > FLOOR && v.is_finite()) {
            Some(v) => run.push((t, v)),
            None if !run.is_empty() => runs.push(std::mem::take(&mut run)),
            None => {}
        }
    }
    runs.push(run);
    for r in runs.into_iter().filter(|r| !r.is_empty()) {
        chart.draw_series(LineSeries::new(r, style))?;
    }
    Ok(())
}

/// The judged `D_cost` signal and `J_passage`, when the run has them.
fn draw_judged(
    chart: &mut Chart<'_, '_>,
    p: &CostPanel<'_>,
    keys: &mut Vec<(String, Key)>,
) -> Result<()> {
    if p.frames.iter().all(|f| f.judged.is_none()) {
        return Ok(());
    }
    let judged = p
        .frames
        .iter()
        .map(|f| (f.t, f.judged.and_then(|j| j.d_cost)));
    line(chart, judged, JUDGED.stroke_width(2))?;
    keys.push((
        "D_cost judged: total - tracking + J_passage".into(),
        Key::Line(JUDGED, 2),
    ));
    let passage = p
        .frames
        .iter()
        .map(|f| (f.t, f.judged.map(|j| j.j_passage)));
    line(chart, passage, PASSAGE.stroke_width(2))?;
    let zero = p
        .frames
        .iter()
        .all(|f| f.judged.is_none_or(|j| j.j_passage == 0.0));
    let note = if zero { " (0 throughout)" } else { "" };
    keys.push((
        format!("J_passage (supervisor){note}"),
        Key::Line(PASSAGE, 2),
    ));
    Ok(())
}

/// Threshold levels, trigger lines and the person's answers.
fn draw_marks(
    chart: &mut Chart<'_, '_>,
    p: &CostPanel<'_>,
    y_max: f64,
    keys: &mut Vec<(String, Key)>,
) -> Result<()> {
    let t_max = p.frames.last().map_or(1.0, |f| f.t);
    let level = RGBColor(120, 0, 0);
    for (label, v) in p.levels {
        let pts = vec![(0.0, *v), (t_max, *v)];
        chart.draw_series(DashedLineSeries::new(pts, 8, 6, level.stroke_width(1)))?;
        keys.push((label.clone(), Key::Dashed(level)));
    }
    for tr in p.triggers {
        let color = trigger_color(&tr.kind);
        chart.draw_series(std::iter::once(PathElement::new(
            vec![(tr.t_s, FLOOR), (tr.t_s, y_max)],
            color.stroke_width(2),
        )))?;
        keys.push((
            format!("{} fired at {:.1} s", tr.kind, tr.t_s),
            Key::Line(color, 2),
        ));
    }
    for c in p.choices {
        let pts = vec![(c.t_s, FLOOR), (c.t_s, y_max)];
        chart.draw_series(DashedLineSeries::new(pts, 6, 4, BLACK.stroke_width(1)))?;
        keys.push((
            format!("{} ({}) at {:.1} s", c.choice, c.source, c.t_s),
            Key::Dashed(BLACK),
        ));
    }
    Ok(())
}

/// The legend column: one line per entry, its key then its label.
fn legend(area: &Area<'_>, keys: &[(String, Key)]) -> Result<()> {
    let font = ("sans-serif", 14).into_font();
    for (i, (label, key)) in keys.iter().enumerate() {
        let y = 40 + 18 * i as i32;
        match key {
            Key::Line(c, w) => {
                area.draw(&PathElement::new(
                    vec![(5, y), (30, y)],
                    c.stroke_width(*w + 1),
                ))?;
            }
            Key::Dashed(c) => {
                for x in [5, 17] {
                    area.draw(&PathElement::new(
                        vec![(x, y), (x + 8, y)],
                        c.stroke_width(1),
                    ))?;
                }
            }
            Key::Band(c) => {
                area.draw(&Rectangle::new(
                    [(5, y - 5), (30, y + 5)],
                    c.mix(0.6).filled(),
                ))?;
            }
        }
        area.draw(&Text::new(label.clone(), (38, y - 7), font.clone()))?;
    }
    Ok(())
}
