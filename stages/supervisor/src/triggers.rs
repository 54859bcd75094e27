//! The dual-trigger failsafe (paper 3.1): `D_cost` and `D_prog` (robot
//! state failure) and `D_gap` (coordination gap), each a raw condition over
//! a sliding window in sim time, debounced and latched by a `Latch`.

use crate::config::{CostTriggerConfig, GapTriggerConfig, ProgressTriggerConfig};
use crate::window::{lower_median, Latch, TimeWindow};
use serde::{Deserialize, Serialize};

/// Cost recorded for a failed solve or a fallback: above any threshold,
/// finite so no statistic can turn into NaN or infinity.
pub(crate) const FAILURE_COST: f64 = f64::MAX;

#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, Serialize, Deserialize)]
pub enum TriggerKind {
    /// High-effort failure, eq. (9).
    DCost,
    /// Low-effort failure (stagnation), eq. (10).
    DProg,
    /// Coordination gap, eq. (11).
    DGap,
}

impl TriggerKind {
    pub const ALL: [TriggerKind; 3] = [TriggerKind::DCost, TriggerKind::DProg, TriggerKind::DGap];

    /// Wire code: 0 `D_cost`, 1 `D_prog`, 2 `D_gap` (the pipeline's `TRIGGER_*`).
    pub fn code(self) -> u32 {
        match self {
            TriggerKind::DCost => 0,
            TriggerKind::DProg => 1,
            TriggerKind::DGap => 2,
        }
    }

    pub fn from_code(code: u32) -> Option<Self> {
        Self::ALL.get(code as usize).copied()
    }

    /// The name used in logs and `summary.json`.
    pub fn name(self) -> &'static str {
        match self {
            TriggerKind::DCost => "D_cost",
            TriggerKind::DProg => "D_prog",
            TriggerKind::DGap => "D_gap",
        }
    }

    fn bit(self) -> u8 {
        match self {
            TriggerKind::DCost => 1,
            TriggerKind::DProg => 2,
            TriggerKind::DGap => 4,
        }
    }
}

/// A set of triggers as a bitmask (bit 0 `D_cost`, 1 `D_prog`, 2 `D_gap`).
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Hash, Serialize, Deserialize)]
pub struct TriggerSet(u8);

impl TriggerSet {
    pub const EMPTY: TriggerSet = TriggerSet(0);

    pub fn from_bits(bits: u8) -> Self {
        TriggerSet(bits & 7)
    }

    pub fn bits(self) -> u8 {
        self.0
    }

    pub fn insert(&mut self, k: TriggerKind) {
        self.0 |= k.bit();
    }

    pub fn insert_all(&mut self, other: TriggerSet) {
        self.0 |= other.0;
    }

    pub fn contains(self, k: TriggerKind) -> bool {
        self.0 & k.bit() != 0
    }

    pub fn is_empty(self) -> bool {
        self.0 == 0
    }

    /// Members in the order `D_cost`, `D_prog`, `D_gap`.
    pub fn iter(self) -> impl Iterator<Item = TriggerKind> {
        TriggerKind::ALL
            .into_iter()
            .filter(move |k| self.contains(*k))
    }

    /// The trigger an alert is raised for when several are active: a high
    /// cost explains the others, and a stagnation is more specific than a gap.
    pub fn primary(self) -> Option<TriggerKind> {
        self.iter().next()
    }
}

/// `D_cost`, eq. (9).
#[derive(Clone, Debug)]
pub(crate) struct CostTrigger {
    cfg: CostTriggerConfig,
    window: TimeWindow<f64>,
    scratch: Vec<f64>,
    latch: Latch,
    pub median: Option<f64>,
    pub fraction: Option<f64>,
}

impl CostTrigger {
    pub fn new(cfg: &CostTriggerConfig, max_rate_hz: f64) -> Self {
        let cap = TimeWindow::<f64>::capacity_for(cfg.window_s, max_rate_hz);
        Self {
            cfg: cfg.clone(),
            window: TimeWindow::new(cfg.window_s, cap),
            scratch: Vec::with_capacity(cap.max(2)),
            latch: Latch::new(cfg.hold_s, cfg.release_s),
            median: None,
            fraction: None,
        }
    }

    pub fn reset(&mut self) {
        self.window.clear();
        self.latch.reset();
        self.median = None;
        self.fraction = None;
    }

    pub fn active(&self) -> bool {
        self.latch.active()
    }

    /// `cost` already mapped (a failure is `FAILURE_COST`). True when it fires.
    pub fn update(&mut self, t: f64, cost: f64) -> bool {
        self.window.push(t, cost);
        let median = lower_median(self.window.iter().map(|(_, c)| c), &mut self.scratch);
        let n = self.window.len().max(1) as f64;
        let above = self
            .window
            .iter()
            .filter(|&(_, c)| c > self.cfg.tau_sustained)
            .count();
        let fraction = above as f64 / n;
        self.median = median;
        self.fraction = Some(fraction);
        // eq. (9)
        let raw = self.window.covers(t)
            && (median.is_some_and(|m| m > self.cfg.tau_severe) || fraction >= self.cfg.p_sus);
        self.latch.update(t, raw)
    }

    /// True when a (mapped) cost shows no sign of high effort: at most
    /// `tau_sustained` (used by the Wait resolution rule).
    pub fn healthy(cost: f64, cfg: &CostTriggerConfig) -> bool {
        cost <= cfg.tau_sustained
    }
}

/// `D_prog`, eq. (10).
#[derive(Clone, Debug)]
pub(crate) struct ProgressTrigger {
    cfg: ProgressTriggerConfig,
    /// Arc length of the formation centre's projection onto the person's path.
    window: TimeWindow<f64>,
    latch: Latch,
    pub progress: Option<f64>,
    pub c_task: bool,
    /// The raw condition of eq. (10) at the last update (the debounce runs).
    raw: bool,
}

impl ProgressTrigger {
    pub fn new(cfg: &ProgressTriggerConfig, max_rate_hz: f64) -> Self {
        Self {
            cfg: cfg.clone(),
            window: TimeWindow::new(
                cfg.window_s,
                TimeWindow::<f64>::capacity_for(cfg.window_s, max_rate_hz),
            ),
            latch: Latch::new(cfg.hold_s, cfg.release_s),
            progress: None,
            c_task: false,
            raw: false,
        }
    }

    pub fn reset(&mut self) {
        self.window.clear();
        self.latch.reset();
        self.progress = None;
        self.c_task = false;
        self.raw = false;
    }

    pub fn active(&self) -> bool {
        self.latch.active()
    }

    /// True while the condition of eq. (10) holds and the debounce runs
    /// (or the trigger is active on it).
    pub fn pending(&self) -> bool {
        self.raw
    }

    /// `arc_length`: the formation centre's projection (None before the
    /// person has been seen). `human_ok` false (person coasting or lost)
    /// gives no evidence. `no_task`: the person comes to the team or is
    /// near it without walking away (`GiveWayConfig`), so the task needs no
    /// motion whatever the person's speed or the tracking error. True when
    /// it fires.
    pub fn update(
        &mut self,
        t: f64,
        arc_length: Option<f64>,
        person_speed: f64,
        tracking_error: f64,
        human_ok: bool,
        no_task: bool,
    ) -> bool {
        // C_task: the person is moving or the formation is far off its reference.
        self.c_task = human_ok
            && !no_task
            && (person_speed >= self.cfg.v_task || tracking_error >= self.cfg.e_task);
        // Progress is judged over a window in which motion was needed
        // throughout: a team still standing (or backing off) while the
        // person stood at the start fired D_prog 2.5 s after they set off.
        if !self.c_task {
            self.window.clear();
        }
        if let Some(s) = arc_length {
            self.window.push(t, s);
        }
        self.progress = match (self.window.oldest(), self.window.newest()) {
            (Some((_, s0)), Some((_, s1))) => Some(s1 - s0),
            _ => None,
        };
        // eq. (10)
        let raw = self.c_task
            && self.window.covers(t)
            && self.progress.is_some_and(|d_prog| d_prog < self.cfg.tau_p);
        self.raw = raw;
        self.latch.update(t, raw)
    }
}

/// `D_gap`, eq. (11).
#[derive(Clone, Debug)]
pub(crate) struct GapTrigger {
    cfg: GapTriggerConfig,
    window: TimeWindow<bool>,
    latch: Latch,
    pub fraction: Option<f64>,
}

impl GapTrigger {
    pub fn new(cfg: &GapTriggerConfig, max_rate_hz: f64) -> Self {
        Self {
            cfg: cfg.clone(),
            window: TimeWindow::new(
                cfg.window_s,
                TimeWindow::<bool>::capacity_for(cfg.window_s, max_rate_hz),
            ),
            latch: Latch::new(cfg.hold_s, cfg.release_s),
            fraction: None,
        }
    }

    pub fn reset(&mut self) {
        self.window.clear();
        self.latch.reset();
        self.fraction = None;
    }

    pub fn active(&self) -> bool {
        self.latch.active()
    }

    /// True when it fires. Without a valid person estimate, and while the
    /// person walks towards the team (`person_comes`: the separation is
    /// theirs to close), the sample shows no gap. While `defer` (the team
    /// is blocked, or `D_prog`'s condition holds) the trigger does not
    /// fire; its debounce keeps running, so a gap that outlasts the
    /// deferral fires at once.
    pub fn update(
        &mut self,
        t: f64,
        separation: f64,
        v_towards: f64,
        human_ok: bool,
        person_comes: bool,
        defer: bool,
    ) -> bool {
        // eq. (11), per sample
        let gap =
            human_ok && !person_comes && separation > self.cfg.d_max && v_towards < self.cfg.v_min;
        self.window.push(t, gap);
        let n = self.window.len().max(1) as f64;
        let fraction = self.window.iter().filter(|&(_, g)| g).count() as f64 / n;
        self.fraction = Some(fraction);
        let raw = self.window.covers(t) && fraction >= self.cfg.fraction;
        self.latch.update_deferred(t, raw, defer)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::SeedableRng;
    use rand_chacha::ChaCha8Rng;
    use rand_distr::{Distribution, Normal};

    const DT: f64 = 0.02; // 50 Hz, the pipeline rate

    /// Times (s) at which the trigger fired over the series.
    fn run_cost(series: &[f64]) -> Vec<f64> {
        run_cost_with(&CostTriggerConfig::default(), series)
    }

    fn run_cost_with(cfg: &CostTriggerConfig, series: &[f64]) -> Vec<f64> {
        let mut tr = CostTrigger::new(cfg, 200.0);
        let mut fired = Vec::new();
        for (k, &c) in series.iter().enumerate() {
            let t = k as f64 * DT;
            if tr.update(t, c) {
                fired.push(t);
            }
        }
        fired
    }

    /// Nominal following cost O(1-10) with noise, plus `high` over [t0, t0 + len).
    fn cost_series(seed: u64, total_s: f64, t0: f64, len: f64, high: f64) -> Vec<f64> {
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let noise = Normal::new(0.0, 1.5).unwrap();
        let n = (total_s / DT) as usize;
        (0..n)
            .map(|k| {
                let t = k as f64 * DT;
                let base = (5.0_f64 + noise.sample(&mut rng)).max(0.0);
                if t >= t0 && t < t0 + len {
                    high + noise.sample(&mut rng) * 10.0
                } else {
                    base
                }
            })
            .collect()
    }

    #[test]
    fn d_cost_fires_once_on_a_sustained_severe_cost() {
        let series = cost_series(1, 20.0, 5.0, 8.0, 300.0);
        let fired = run_cost(&series);
        assert_eq!(fired.len(), 1, "{fired:?}");
        // Median crosses after half the window (0.5 s), then the 1.5 s hold.
        assert!(
            fired[0] > 5.0 + 1.5 && fired[0] < 5.0 + 2.5,
            "fired at {}",
            fired[0]
        );
    }

    #[test]
    fn d_cost_ignores_a_spike_of_one_window_length() {
        let cfg = CostTriggerConfig::default();
        for seed in 0..10 {
            let series = cost_series(seed, 20.0, 5.0, cfg.window_s, 1000.0);
            assert!(run_cost(&series).is_empty(), "seed {seed}");
        }
        // Repeated spikes with nominal gaps between them: still no alert.
        let mut series = cost_series(11, 30.0, 0.0, 0.0, 0.0);
        for (k, c) in series.iter_mut().enumerate() {
            let t = k as f64 * DT;
            if (t % 4.0) >= 2.0 && (t % 4.0) < 2.0 + cfg.window_s {
                *c = 500.0;
            }
        }
        assert!(run_cost(&series).is_empty());
        // It is the debounce that keeps these spikes out: without it each one fires.
        let no_hold = CostTriggerConfig { hold_s: 0.0, ..cfg };
        assert_eq!(run_cost_with(&no_hold, &series).len(), 7);
    }

    #[test]
    fn d_cost_fires_on_a_sustained_fraction_above_tau_sustained() {
        // After 4 s, 80 % of the samples at 80: above tau_sustained = 50 but
        // below tau_severe = 150, so the median rule never fires and the
        // fraction rule (>= p_sus = 0.6) carries the decision.
        let cfg = CostTriggerConfig::default();
        let mut rng = ChaCha8Rng::seed_from_u64(7);
        let u = rand_distr::Uniform::new(0.0, 1.0).unwrap();
        let series: Vec<f64> = (0..1000)
            .map(|k| {
                let t = k as f64 * DT;
                if t >= 4.0 && u.sample(&mut rng) < 0.8 {
                    80.0
                } else {
                    5.0
                }
            })
            .collect();
        let fired = run_cost(&series);
        assert_eq!(fired.len(), 1, "{fired:?}");
        assert!(fired[0] > 4.0 + cfg.hold_s);
        // The median never exceeds tau_severe on this series.
        let mut tr = CostTrigger::new(&cfg, 200.0);
        for (k, &c) in series.iter().enumerate() {
            tr.update(k as f64 * DT, c);
            assert!(tr.median.unwrap() <= cfg.tau_severe);
        }
    }

    #[test]
    fn d_cost_counts_planner_failures_as_evidence() {
        // Costs are low but every solve after 3 s fails.
        let series: Vec<f64> = (0..500)
            .map(|k| {
                if k as f64 * DT >= 3.0 {
                    FAILURE_COST
                } else {
                    2.0
                }
            })
            .collect();
        let fired = run_cost(&series);
        assert_eq!(fired.len(), 1);
        let mut tr = CostTrigger::new(&CostTriggerConfig::default(), 200.0);
        for (k, &c) in series.iter().enumerate() {
            tr.update(k as f64 * DT, c);
        }
        assert_eq!(tr.median, Some(FAILURE_COST));
        assert!(tr.median.unwrap().is_finite());
    }

    /// Formation moving along x at `speed(t)`; the person walks ahead at 1 m/s.
    fn run_prog(total_s: f64, speed: impl Fn(f64) -> f64, person_speed: f64) -> Vec<f64> {
        run_prog_with(
            &ProgressTriggerConfig::default(),
            total_s,
            speed,
            person_speed,
        )
    }

    fn run_prog_with(
        cfg: &ProgressTriggerConfig,
        total_s: f64,
        speed: impl Fn(f64) -> f64,
        person_speed: f64,
    ) -> Vec<f64> {
        let mut path =
            crate::reference::PersonPath::new(cfg.breadcrumb_spacing_m, cfg.breadcrumb_capacity);
        let mut tr = ProgressTrigger::new(cfg, 200.0);
        let mut x = 0.0;
        let mut fired = Vec::new();
        let n = (total_s / DT) as usize;
        for k in 0..n {
            let t = k as f64 * DT;
            x += speed(t) * DT;
            let person = Vec2::new(2.0 + person_speed * t, 0.0);
            path.observe(person);
            let s = path.arc_length_of(Vec2::new(x, 0.05));
            // Tracking error: distance to D_safe = 1.5 m behind the person.
            let e = ((person.x - 1.5) - x).abs();
            if tr.update(t, s, person_speed, e, true, false) {
                fired.push(t);
            }
        }
        fired
    }
    use crate::Vec2;

    #[test]
    fn d_prog_fires_when_the_formation_stops_behind_a_moving_person() {
        // Follows at 1 m/s, then stuck from t = 5 s.
        let fired = run_prog(20.0, |t| if t < 5.0 { 1.0 } else { 0.0 }, 1.0);
        assert_eq!(fired.len(), 1, "{fired:?}");
        let cfg = ProgressTriggerConfig::default();
        // Progress falls under tau_p about (window - tau_p / v) after the stop, then the hold.
        let expected = 5.0 + cfg.window_s - cfg.tau_p / 1.0 + cfg.hold_s;
        assert!(
            (fired[0] - expected).abs() < 0.2,
            "fired at {} expected {expected}",
            fired[0]
        );
    }

    #[test]
    fn d_prog_ignores_a_pause_of_one_window_length() {
        let w = ProgressTriggerConfig::default().window_s;
        for v in [0.5, 0.8, 1.2] {
            let fired = run_prog(
                20.0,
                |t| if (5.0..5.0 + w).contains(&t) { 0.0 } else { v },
                v,
            );
            assert!(fired.is_empty(), "v = {v}: {fired:?}");
            // The debounce is what keeps the pause out.
            let no_hold = ProgressTriggerConfig {
                hold_s: 0.0,
                ..ProgressTriggerConfig::default()
            };
            let pause = |t: f64| if (5.0..5.0 + w).contains(&t) { 0.0 } else { v };
            assert_eq!(run_prog_with(&no_hold, 20.0, pause, v).len(), 1);
        }
    }

    #[test]
    fn d_prog_judges_only_a_window_in_which_motion_was_needed_throughout() {
        // The person stands 2 s, then walks at 0.7 m/s; the team stands
        // until 2.5 s and then accelerates slowly (0.25 m/s²) to 0.9 m/s.
        let cfg = ProgressTriggerConfig::default();
        let mut path =
            crate::reference::PersonPath::new(cfg.breadcrumb_spacing_m, cfg.breadcrumb_capacity);
        let mut tr = ProgressTrigger::new(&cfg, 200.0);
        let (mut x, mut person) = (0.0, 1.5);
        let mut fired = Vec::new();
        for k in 0..1000 {
            let t = k as f64 * DT;
            let v_p = if t < 2.0 { 0.0 } else { 0.7 };
            person += v_p * DT;
            x += (0.25 * (t - 2.5)).clamp(0.0, 0.9) * DT;
            if v_p > 0.0 {
                path.observe(Vec2::new(person, 0.0));
            } else {
                path.observe_standing(Vec2::new(person, 0.0));
            }
            let s = path.arc_length_of(Vec2::new(x, 0.0));
            if tr.update(t, s, v_p, 0.0, true, false) {
                fired.push(t);
            }
        }
        assert!(fired.is_empty(), "{fired:?}");
    }

    #[test]
    fn d_prog_does_not_fire_when_the_person_stands_still() {
        // Person at rest, formation parked at the follow distance: no task, no alert.
        let fired = run_prog(20.0, |_| 0.0, 0.0);
        assert!(fired.is_empty(), "{fired:?}");
    }

    #[test]
    fn d_prog_fires_on_high_tracking_error_even_if_the_person_stopped() {
        // The person stands 8 m ahead; the formation is stuck at 0: C_task via tracking error.
        let cfg = ProgressTriggerConfig::default();
        let mut tr = ProgressTrigger::new(&cfg, 200.0);
        let mut path =
            crate::reference::PersonPath::new(cfg.breadcrumb_spacing_m, cfg.breadcrumb_capacity);
        for k in 0..=32 {
            path.observe(Vec2::new(k as f64 * 0.25, 0.0));
        }
        let mut fired = 0;
        for k in 0..500 {
            let s = path.arc_length_of(Vec2::new(0.0, 0.0));
            if tr.update(k as f64 * DT, s, 0.0, 6.5, true, false) {
                fired += 1;
            }
        }
        assert_eq!(fired, 1);
        // Without a valid person estimate there is no task, so no alert.
        let mut tr = ProgressTrigger::new(&cfg, 200.0);
        for k in 0..500 {
            let s = path.arc_length_of(Vec2::new(0.0, 0.0));
            assert!(!tr.update(k as f64 * DT, s, 1.0, 6.5, false, false));
        }
    }

    fn run_gap(total_s: f64, sep: impl Fn(f64) -> f64, v_towards: impl Fn(f64) -> f64) -> Vec<f64> {
        run_gap_with(&GapTriggerConfig::default(), total_s, sep, v_towards)
    }

    fn run_gap_with(
        cfg: &GapTriggerConfig,
        total_s: f64,
        sep: impl Fn(f64) -> f64,
        v_towards: impl Fn(f64) -> f64,
    ) -> Vec<f64> {
        let mut tr = GapTrigger::new(cfg, 200.0);
        let mut fired = Vec::new();
        for k in 0..(total_s / DT) as usize {
            let t = k as f64 * DT;
            if tr.update(t, sep(t), v_towards(t), true, false, false) {
                fired.push(t);
            }
        }
        fired
    }

    #[test]
    fn d_gap_fires_on_a_sustained_gap() {
        // Separation grows from 2 m at 0.3 m/s while the team crawls at 0.1 m/s towards the person.
        let fired = run_gap(30.0, |t| 2.0 + 0.3 * t, |_| 0.1);
        assert_eq!(fired.len(), 1, "{fired:?}");
        let cfg = GapTriggerConfig::default();
        let t_open = (cfg.d_max - 2.0) / 0.3;
        let expected = t_open + cfg.fraction * cfg.window_s + cfg.hold_s;
        assert!(
            (fired[0] - expected).abs() < 0.1,
            "fired at {} expected {expected}",
            fired[0]
        );
    }

    #[test]
    fn d_gap_ignores_a_gap_of_one_window_length_and_a_fast_catch_up() {
        let w = GapTriggerConfig::default().window_s;
        let burst = |t: f64| {
            if (5.0..5.0 + w).contains(&t) {
                6.0
            } else {
                2.0
            }
        };
        let fired = run_gap(20.0, burst, |_| 0.0);
        assert!(fired.is_empty(), "{fired:?}");
        // The debounce is what keeps it out.
        let no_hold = GapTriggerConfig {
            hold_s: 0.0,
            ..GapTriggerConfig::default()
        };
        assert_eq!(run_gap_with(&no_hold, 20.0, burst, |_| 0.0).len(), 1);
        // Far behind but closing in at 0.5 m/s: not a gap by eq. (11).
        let fired = run_gap(20.0, |_| 6.0, |_| 0.5);
        assert!(fired.is_empty());
        // Far and not closing, but for a person estimate that is lost: no evidence.
        let mut tr = GapTrigger::new(&GapTriggerConfig::default(), 200.0);
        for k in 0..1000 {
            assert!(!tr.update(k as f64 * DT, 8.0, 0.0, false, false, false));
        }
    }

    #[test]
    fn trigger_set_bits_and_primary() {
        let mut s = TriggerSet::EMPTY;
        assert!(s.is_empty() && s.primary().is_none());
        s.insert(TriggerKind::DGap);
        s.insert(TriggerKind::DProg);
        assert_eq!(s.bits(), 6);
        assert_eq!(s.primary(), Some(TriggerKind::DProg));
        assert_eq!(
            s.iter().collect::<Vec<_>>(),
            vec![TriggerKind::DProg, TriggerKind::DGap]
        );
        assert_eq!(TriggerSet::from_bits(0xff).bits(), 7);
        assert_eq!(TriggerKind::DCost.name(), "D_cost");
    }
}
