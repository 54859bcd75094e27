//! `tandem costs`: the planner's own cost terms (effort, rate, tracking,
//! formation, risk) around each scenario's difficulty, ours against the
//! baseline MPC, next to what the supervisor judged (`D_cost`'s signal,
//! total − tracking + `J_passage`, and `D_prog`'s progress): the paper's
//! claims (4.2.1 "its cost function spiked", 4.2.2 "controller cost
//! remained low") measured on this MPC.
//!
//! The windows come from the scenario and the runs, one episode per
//! expectation: a difficulty that happens (an event at or after the
//! expectation's `after_s`, the dropped box) is looked at from the event
//! on; one that lies ahead (no event, the gap) in the `WINDOW_S` up to the
//! expected trigger (ours) or to the team's first stall after `after_s`
//! (the baseline, which has no supervisor), and the `WINDOW_S` after; each
//! against the `WINDOW_S` before.

use crate::cost_plot::{self, CostPanel};
use crate::eval::{run_dir, run_one};
use crate::launch::Summary;
use anyhow::{Context, Result};
use serde::Serialize;
use std::path::{Path, PathBuf};
use tandem_sim::metrics::FrameRecord;
use tandem_sim::scenario::{Expectation, Scenario};
use tandem_stages::TandemConfig;

/// Length of each window, seconds.
pub const WINDOW_S: f64 = 10.0;
/// The team stalls when the centroid of its centre over this long,
/// seconds, barely moved from the one before (`CostRun::first_stall`).
const STALL_WINDOW_S: f64 = 2.0;

pub struct CostsOptions {
    pub scenarios: Vec<Scenario>,
    pub seed: u64,
    pub config: TandemConfig,
    pub out: PathBuf,
}

/// One run's summary and frames.
pub struct CostRun {
    pub summary: Summary,
    pub frames: Vec<FrameRecord>,
}

#[derive(serde::Deserialize)]
struct Trace {
    frames: Vec<FrameRecord>,
}

impl CostRun {
    fn read(summary: Summary, dir: &Path) -> Result<Self> {
        let path = dir.join("trace.json");
        let bytes = std::fs::read(&path).with_context(|| format!("reading {}", path.display()))?;
        let trace: Trace = serde_json::from_slice(&bytes)?;
        Ok(Self {
            summary,
            frames: trace.frames,
        })
    }

    fn baseline(&self) -> bool {
        self.summary.controller == "baseline"
    }

    /// The first trigger of `e`'s kind within its expectation window.
    fn fired(&self, e: &Expectation) -> Option<f64> {
        self.summary
            .world
            .triggers
            .iter()
            .find(|t| t.kind == e.trigger && t.t_s >= e.after_s && t.t_s <= e.after_s + e.within_s)
            .map(|t| t.t_s)
    }

    /// When the team first stalls after `after_s`: the centroid of its
    /// centre over the last `STALL_WINDOW_S` moved slower than `speed_mps`
    /// from the centroid of the window before (the sim's stuck measure: a
    /// team sliding to and fro along a wall's face moves, its centroid
    /// does not). The later window's start, when the team stood still.
    fn first_stall(&self, after_s: f64, speed_mps: f64) -> Option<f64> {
        let dt = match self.frames.as_slice() {
            [a, b, ..] if b.t > a.t => b.t - a.t,
            _ => return None,
        };
        let n = ((STALL_WINDOW_S / dt).round() as usize).max(1);
        let centroid = |fs: &[FrameRecord]| {
            let sum = fs
                .iter()
                .fold([0.0, 0.0], |s, f| [s[0] + f.center[0], s[1] + f.center[1]]);
            [sum[0] / fs.len() as f64, sum[1] / fs.len() as f64]
        };
        (2 * n..=self.frames.len()).find_map(|end| {
            let start = self.frames[end - n].t;
            let old = centroid(&self.frames[end - 2 * n..end - n]);
            let new = centroid(&self.frames[end - n..end]);
            let moved = (new[0] - old[0]).hypot(new[1] - old[1]);
            (start > after_s && moved < speed_mps * STALL_WINDOW_S).then_some(start)
        })
    }

    /// The newest frame at or before `t`.
    fn frame_at(&self, t: f64) -> Option<&FrameRecord> {
        self.frames.iter().take_while(|f| f.t <= t).last()
    }
}

/// One expectation of a scenario, looked at in both runs.
#[derive(Clone, Debug, Serialize)]
pub struct Episode {
    /// The trigger the scenario expects (`D_cost`, `D_prog`, `D_gap`).
    pub trigger: String,
    pub after_s: f64,
    pub within_s: f64,
    /// The scenario event that makes the difficulty, if one does.
    pub event_s: Option<f64>,
    /// The scenario's `task.stuck_speed_mps`: slower progress is a stall.
    pub stall_speed_mps: f64,
}

impl Episode {
    /// The scenario's `D_cost` and `D_prog` expectations: the paper's cost
    /// claims are about those (4.2.1, 4.2.2); `D_gap` judges separation.
    pub fn of(s: &Scenario) -> Vec<Episode> {
        s.expect
            .iter()
            .filter(|e| e.trigger == "D_cost" || e.trigger == "D_prog")
            .map(|e| Episode {
                trigger: e.trigger.clone(),
                after_s: e.after_s,
                within_s: e.within_s,
                event_s: s
                    .events
                    .iter()
                    .map(|ev| ev.at_s())
                    .filter(|&t| t >= e.after_s - 1e-9 && t <= e.after_s + e.within_s)
                    .min_by(f64::total_cmp),
                stall_speed_mps: s.task.stuck_speed_mps,
            })
            .collect()
    }

    fn expectation(&self) -> Expectation {
        Expectation {
            trigger: self.trigger.clone(),
            after_s: self.after_s,
            within_s: self.within_s,
        }
    }

    /// Where the window before the difficulty ends: the event, else the
    /// expected trigger (ours) or the first stall, else the expectation's
    /// end.
    fn mark(&self, run: &CostRun) -> (String, f64) {
        if let Some(t) = self.event_s {
            return ("the event".into(), t);
        }
        let fired = (!run.baseline())
            .then(|| run.fired(&self.expectation()))
            .flatten();
        match (fired, run.first_stall(self.after_s, self.stall_speed_mps)) {
            (Some(t), _) => (self.trigger.clone(), t),
            (None, Some(t)) => ("the stall".into(), t),
            (None, None) => ("the expectation's end".into(), self.after_s + self.within_s),
        }
    }

    /// The episode's windows in `run`.
    pub fn windows(&self, run: &CostRun) -> Vec<Window> {
        let (what, m) = self.mark(run);
        let w = |label: String, t0: f64, t1: f64| Window {
            label,
            t0: t0.max(0.0),
            t1,
        };
        if self.event_s.is_some() {
            return vec![
                w("before".into(), m - WINDOW_S, m),
                w(format!("from {what}"), m, m + WINDOW_S),
            ];
        }
        vec![
            w("before".into(), m - 2.0 * WINDOW_S, m - WINDOW_S),
            w(format!("up to {what}"), m - WINDOW_S, m),
            w(format!("after {what}"), m, m + WINDOW_S),
        ]
    }

    /// A short name for tables and plots.
    pub fn name(&self) -> String {
        match self.event_s {
            Some(t) => format!("{} (event at {t:.0} s)", self.trigger),
            None => format!("{} (ahead, after {:.0} s)", self.trigger, self.after_s),
        }
    }
}

#[derive(Clone, Debug, Serialize, PartialEq)]
pub struct Window {
    pub label: String,
    pub t0: f64,
    pub t1: f64,
}

/// Mean and maximum over a window's frames (`None` without a sample).
#[derive(Clone, Copy, Debug, Default, Serialize, PartialEq)]
pub struct Stat {
    pub mean: Option<f64>,
    pub max: Option<f64>,
}

impl Stat {
    pub fn of(values: impl Iterator<Item = f64>) -> Stat {
        let (mut n, mut sum, mut max) = (0usize, 0.0, f64::NEG_INFINITY);
        for v in values.filter(|v| v.is_finite()) {
            n += 1;
            sum += v;
            max = max.max(v);
        }
        Stat {
            mean: (n > 0).then(|| sum / n as f64),
            max: (n > 0).then_some(max),
        }
    }
}

/// The planner's terms and the judged signals over one window of one run.
#[derive(Clone, Debug, Serialize)]
pub struct WindowRow {
    pub scenario: String,
    pub episode: String,
    pub controller: String,
    pub window: Window,
    pub total: Stat,
    /// effort, rate, tracking, formation, risk.
    pub terms: [Stat; 5],
    /// The planner's part of `D_cost`'s signal, total − tracking (the
    /// baseline's too, which no supervisor judges).
    pub total_minus_tracking: Stat,
    /// `D_cost`'s judged signal, total − tracking + `J_passage` (ours).
    pub d_cost: Option<Stat>,
    pub j_passage: Option<Stat>,
    /// Frames whose solve failed (1 or 2 in `planner_flags`).
    pub failed_frames: u64,
}

impl WindowRow {
    fn of(scenario: &str, episode: &Episode, run: &CostRun, window: Window) -> WindowRow {
        let frames: Vec<&FrameRecord> = run
            .frames
            .iter()
            .filter(|f| f.t >= window.t0 && f.t < window.t1)
            .collect();
        let terms: Vec<[f64; 5]> = frames.iter().filter_map(|f| f.cost_terms).collect();
        let term = |i: usize| Stat::of(terms.iter().map(|c| c[i]));
        let judged: Vec<_> = frames.iter().filter_map(|f| f.judged).collect();
        let has_judged = !judged.is_empty();
        WindowRow {
            scenario: scenario.to_string(),
            episode: episode.name(),
            controller: run.summary.controller.clone(),
            total: Stat::of(frames.iter().filter_map(|f| f.cost)),
            terms: [term(0), term(1), term(2), term(3), term(4)],
            total_minus_tracking: Stat::of(
                frames
                    .iter()
                    .filter_map(|f| Some(f.cost? - f.cost_terms?[2])),
            ),
            d_cost: has_judged.then(|| Stat::of(judged.iter().filter_map(|j| j.d_cost))),
            j_passage: has_judged.then(|| Stat::of(judged.iter().map(|j| j.j_passage))),
            failed_frames: frames
                .iter()
                .filter(|f| f.planner_flags.is_some_and(|p| p & 3 != 0))
                .count() as u64,
            window,
        }
    }
}

/// What the supervisor judged at an episode's expected trigger (ours),
/// with both controllers' first stall.
#[derive(Clone, Debug, Serialize)]
pub struct JudgedRow {
    pub scenario: String,
    pub episode: String,
    pub fired_s: Option<f64>,
    /// The frame the values are from: the last before the trigger, or
    /// the end of the episode's last window when it did not fire.
    pub at_s: Option<f64>,
    pub d_cost_median: Option<f64>,
    pub tau_severe: f64,
    pub d_cost: Option<f64>,
    pub j_passage: Option<f64>,
    pub total_minus_tracking: Option<f64>,
    pub d_prog_m: Option<f64>,
    pub tau_p: f64,
    pub ours_stall_s: Option<f64>,
    pub baseline_stall_s: Option<f64>,
}

impl JudgedRow {
    fn of(o: &CostsOptions, sc: &str, e: &Episode, ours: &CostRun, base: &CostRun) -> JudgedRow {
        let fired = ours.fired(&e.expectation());
        let end = e.windows(ours).last().map_or(e.after_s, |w| w.t1);
        // Strictly before the trigger: the frame whose judgement raised it.
        let frame = ours.frame_at(fired.map_or(end, |t| t - 1e-6));
        let judged = frame.and_then(|f| f.judged);
        let sup = &o.config.supervisor;
        JudgedRow {
            scenario: sc.to_string(),
            episode: e.name(),
            fired_s: fired,
            at_s: frame.map(|f| f.t),
            d_cost_median: judged.and_then(|j| j.d_cost_median),
            tau_severe: sup.d_cost.tau_severe,
            d_cost: judged.and_then(|j| j.d_cost),
            j_passage: judged.map(|j| j.j_passage),
            total_minus_tracking: frame.and_then(|f| Some(f.cost? - f.cost_terms?[2])),
            d_prog_m: judged.and_then(|j| j.d_prog_m),
            tau_p: sup.d_prog.tau_p,
            ours_stall_s: ours.first_stall(e.after_s, e.stall_speed_mps),
            baseline_stall_s: base.first_stall(e.after_s, e.stall_speed_mps),
        }
    }
}

/// Everything `tandem costs` measured.
#[derive(Clone, Debug, Serialize)]
pub struct CostsReport {
    pub seed: u64,
    pub window_s: f64,
    pub rows: Vec<WindowRow>,
    pub judged: Vec<JudgedRow>,
    pub plots: Vec<PathBuf>,
}

/// Runs ours and the baseline on every scenario in lockstep and measures
/// the episodes; `progress` hears of each run before it starts.
pub fn costs(o: &CostsOptions, mut progress: impl FnMut(&str)) -> Result<CostsReport> {
    let mut report = CostsReport {
        seed: o.seed,
        window_s: WINDOW_S,
        rows: Vec::new(),
        judged: Vec::new(),
        plots: Vec::new(),
    };
    for sc in &o.scenarios {
        let mut runs = Vec::new();
        for baseline in [false, true] {
            progress(&format!(
                "{} {}",
                sc.name,
                if baseline { "baseline" } else { "smpc" }
            ));
            let dir = run_dir(&o.out, &sc.name, baseline, o.seed);
            let (_, summary) = run_one(sc, baseline, o.seed, &o.config, dir.clone())?;
            runs.push(CostRun::read(summary, &dir)?);
        }
        let (ours, base) = (&runs[0], &runs[1]);
        for e in Episode::of(sc) {
            for run in [ours, base] {
                for w in e.windows(run) {
                    report.rows.push(WindowRow::of(&sc.name, &e, run, w));
                }
            }
            report
                .judged
                .push(JudgedRow::of(o, &sc.name, &e, ours, base));
        }
        let path = o.out.join(format!("costs_{}.png", sc.name));
        plot(&path, o, sc, ours, base).with_context(|| path.display().to_string())?;
        report.plots.push(path);
    }
    Ok(report)
}

/// `costs_<scenario>.png`: ours above the baseline on the same axes, the
/// episodes' windows shaded.
fn plot(
    path: &Path,
    o: &CostsOptions,
    sc: &Scenario,
    ours: &CostRun,
    base: &CostRun,
) -> Result<()> {
    let (w_ours, w_base) = (shaded(sc, ours), shaded(sc, base));
    let levels = crate::plots::d_cost_levels(&o.config);
    cost_plot::write_stacked(
        path,
        &[
            panel(o, sc, ours, &w_ours, &levels),
            panel(o, sc, base, &w_base, &[]),
        ],
    )
}

/// The windows of every episode of `run` but the "before" ones.
fn shaded(sc: &Scenario, run: &CostRun) -> Vec<(String, f64, f64)> {
    Episode::of(sc)
        .iter()
        .flat_map(|e| {
            e.windows(run)
                .into_iter()
                .filter(|w| w.label != "before")
                .map(move |w| (format!("{} {}", e.trigger, w.label), w.t0, w.t1))
        })
        .collect()
}

fn panel<'a>(
    o: &CostsOptions,
    sc: &Scenario,
    run: &'a CostRun,
    windows: &'a [(String, f64, f64)],
    levels: &'a [(String, f64)],
) -> CostPanel<'a> {
    let what = if run.baseline() {
        " (no supervisor)"
    } else {
        ", D_cost judged, J_passage"
    };
    CostPanel {
        title: format!(
            "{} ({}, seed {}): MPC cost by term{what}",
            sc.name, run.summary.controller, o.seed
        ),
        frames: &run.frames,
        triggers: &run.summary.world.triggers,
        choices: &run.summary.world.choices,
        windows,
        levels,
    }
}

/// A number for the table: three significant digits or so.
fn num(v: f64) -> String {
    let a = v.abs();
    if a == 0.0 {
        "0".into()
    } else if a >= 100.0 {
        format!("{v:.0}")
    } else if a >= 10.0 {
        format!("{v:.1}")
    } else if a >= 0.01 {
        format!("{v:.2}")
    } else {
        format!("{v:.0e}")
    }
}

fn opt(v: Option<f64>) -> String {
    v.map_or_else(|| "-".into(), num)
}

fn stat(s: &Stat) -> String {
    match (s.mean, s.max) {
        (Some(m), Some(x)) => format!("{} / {}", num(m), num(x)),
        _ => "-".into(),
    }
}

/// The report as two Markdown tables: the terms per window, and what the
/// supervisor judged at each episode's trigger.
pub fn markdown(r: &CostsReport) -> String {
    let mut out = format!(
        "MPC cost terms, mean / max over each {} s window (seed {}):\n\n\
         | scenario | episode | controller | window | s | total | effort | rate | tracking | formation | risk | total − tracking | D_cost judged | J_passage | failed frames |\n\
         |---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|\n",
        r.window_s, r.seed
    );
    for w in &r.rows {
        let terms: Vec<String> = w.terms.iter().map(stat).collect();
        out.push_str(&format!(
            "| {} | {} | {} | {} | {:.1}–{:.1} | {} | {} | {} | {} | {} | {} |\n",
            w.scenario,
            w.episode,
            w.controller,
            w.window.label,
            w.window.t0,
            w.window.t1,
            stat(&w.total),
            terms.join(" | "),
            stat(&w.total_minus_tracking),
            w.d_cost.as_ref().map_or("-".into(), stat),
            w.j_passage.as_ref().map_or("-".into(), stat),
            w.failed_frames,
        ));
    }
    out.push_str(&judged_markdown(&r.judged));
    out
}

fn judged_markdown(rows: &[JudgedRow]) -> String {
    let mut out = String::from(
        "\nWhat the supervisor judged (ours), on the last frame before the expected trigger:\n\n\
         | scenario | episode | fired s | frame s | D_cost median (tau_severe) | D_cost judged | J_passage | total − tracking | d_prog m (tau_p) | ours stalls s | baseline stalls s |\n\
         |---|---|---|---|---|---|---|---|---|---|---|\n",
    );
    for j in rows {
        out.push_str(&format!(
            "| {} | {} | {} | {} | {} ({}) | {} | {} | {} | {} ({}) | {} | {} |\n",
            j.scenario,
            j.episode,
            opt(j.fired_s),
            opt(j.at_s),
            opt(j.d_cost_median),
            num(j.tau_severe),
            opt(j.d_cost),
            opt(j.j_passage),
            opt(j.total_minus_tracking),
            opt(j.d_prog_m),
            num(j.tau_p),
            opt(j.ours_stall_s),
            opt(j.baseline_stall_s),
        ));
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn episodes_are_read_from_the_scenarios_events_and_expectations() {
        let gap = Episode::of(&Scenario::built_in("narrow-gap").unwrap());
        assert_eq!(gap.len(), 1);
        assert_eq!((gap[0].trigger.as_str(), gap[0].event_s), ("D_cost", None));
        let bx = Episode::of(&Scenario::built_in("dropped-obstacle").unwrap());
        assert_eq!(bx[0].event_s, Some(14.0));
        let both = Episode::of(&Scenario::built_in("integrated").unwrap());
        let events: Vec<Option<f64>> = both.iter().map(|e| e.event_s).collect();
        assert_eq!(events, [None, Some(88.0)]);
        assert!(Episode::of(&Scenario::built_in("fast-human").unwrap()).is_empty());
    }

    #[test]
    fn stats_skip_non_finite_values_and_say_when_empty() {
        let s = Stat::of([1.0, f64::NAN, 3.0].into_iter());
        assert_eq!((s.mean, s.max), (Some(2.0), Some(3.0)));
        assert_eq!(Stat::of(std::iter::empty()), Stat::default());
        assert_eq!(num(0.0), "0");
        assert_eq!(num(123.4), "123");
        assert_eq!(num(0.5), "0.50");
    }
}
