//! Sliding windows in sim time and the debounce/hysteresis latch.
//!
//! A `TimeWindow` is a ring buffer of `(t_sim, value)` with a capacity fixed
//! at construction; pushing never allocates. It keeps the samples of the
//! last `span_s` seconds, and says whether it has been observed for a whole
//! span yet (a trigger must not judge a half-filled window).

/// Slack for comparing sim times that were summed from fixed steps.
const T_EPS: f64 = 1e-9;

#[derive(Clone, Debug)]
pub(crate) struct TimeWindow<T: Copy> {
    span_s: f64,
    buf: Vec<(f64, T)>,
    /// Index of the oldest sample.
    head: usize,
    len: usize,
    /// Time of the first sample since the last clear.
    started: Option<f64>,
}

impl<T: Copy + Default> TimeWindow<T> {
    /// A window of `span_s` seconds holding at most `capacity` samples
    /// (when calls come faster than `capacity / span_s` Hz the window covers
    /// the newest `capacity` samples only).
    pub fn new(span_s: f64, capacity: usize) -> Self {
        let capacity = capacity.max(2);
        Self {
            span_s,
            buf: vec![(0.0, T::default()); capacity],
            head: 0,
            len: 0,
            started: None,
        }
    }

    /// Capacity for a window of `span_s` at up to `rate_hz` calls.
    pub fn capacity_for(span_s: f64, rate_hz: f64) -> usize {
        (span_s * rate_hz).ceil() as usize + 2
    }

    pub fn clear(&mut self) {
        self.head = 0;
        self.len = 0;
        self.started = None;
    }

    pub fn push(&mut self, t: f64, value: T) {
        let cap = self.buf.len();
        if self.len == cap {
            self.head = (self.head + 1) % cap;
            self.len -= 1;
        }
        let idx = (self.head + self.len) % cap;
        self.buf[idx] = (t, value);
        self.len += 1;
        self.started.get_or_insert(t);
        while self.len > 1 && self.buf[self.head].0 < t - self.span_s - T_EPS {
            self.head = (self.head + 1) % cap;
            self.len -= 1;
        }
    }

    /// True once samples have been pushed for at least one whole span.
    pub fn covers(&self, t: f64) -> bool {
        self.started.is_some_and(|s| t - s >= self.span_s - T_EPS)
    }

    pub fn len(&self) -> usize {
        self.len
    }

    pub fn oldest(&self) -> Option<(f64, T)> {
        (self.len > 0).then(|| self.buf[self.head])
    }

    pub fn newest(&self) -> Option<(f64, T)> {
        (self.len > 0).then(|| self.buf[(self.head + self.len - 1) % self.buf.len()])
    }

    /// Samples oldest first.
    pub fn iter(&self) -> impl Iterator<Item = (f64, T)> + '_ {
        let cap = self.buf.len();
        (0..self.len).map(move |i| self.buf[(self.head + i) % cap])
    }
}

/// Lower median of `values` using `scratch` (which must have the capacity
/// of the largest input, so nothing is allocated). `None` for no values.
/// The lower median never averages two samples, so a failure sample
/// (`f64::MAX`) cannot overflow.
pub(crate) fn lower_median(
    values: impl Iterator<Item = f64>,
    scratch: &mut Vec<f64>,
) -> Option<f64> {
    scratch.clear();
    scratch.extend(values);
    if scratch.is_empty() {
        return None;
    }
    let mid = (scratch.len() - 1) / 2;
    let (_, m, _) = scratch.select_nth_unstable_by(mid, f64::total_cmp);
    Some(*m)
}

/// Debounce and hysteresis for one trigger: the raw condition must hold
/// continuously for `hold_s` before the latch turns active (fires once), and
/// must be clear continuously for `release_s` before it can fire again.
#[derive(Clone, Debug)]
pub(crate) struct Latch {
    hold_s: f64,
    release_s: f64,
    raw_since: Option<f64>,
    clear_since: Option<f64>,
    active: bool,
}

impl Latch {
    pub fn new(hold_s: f64, release_s: f64) -> Self {
        Self {
            hold_s,
            release_s,
            raw_since: None,
            clear_since: None,
            active: false,
        }
    }

    pub fn reset(&mut self) {
        self.raw_since = None;
        self.clear_since = None;
        self.active = false;
    }

    pub fn active(&self) -> bool {
        self.active
    }

    /// Feeds the raw condition at `t`; true on the step the latch fires.
    pub fn update(&mut self, t: f64, raw: bool) -> bool {
        self.update_deferred(t, raw, false)
    }

    /// As `update`, but while `defer` is true the latch does not fire: the
    /// hold keeps running, so a condition that held for `hold_s` fires on
    /// the first step without `defer`.
    pub fn update_deferred(&mut self, t: f64, raw: bool, defer: bool) -> bool {
        if raw {
            self.clear_since = None;
            let since = *self.raw_since.get_or_insert(t);
            if !self.active && !defer && t - since >= self.hold_s - T_EPS {
                self.active = true;
                return true;
            }
        } else {
            self.raw_since = None;
            if self.active {
                let since = *self.clear_since.get_or_insert(t);
                if t - since >= self.release_s - T_EPS {
                    self.active = false;
                    self.clear_since = None;
                }
            }
        }
        false
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn window_keeps_only_its_span_and_reports_coverage() {
        let mut w: TimeWindow<f64> =
            TimeWindow::new(1.0, TimeWindow::<f64>::capacity_for(1.0, 50.0));
        for k in 0..=200 {
            let t = k as f64 * 0.02;
            w.push(t, t);
            assert_eq!(w.covers(t), t >= 1.0 - 1e-9, "t = {t}");
        }
        // 1 s at 50 Hz: 51 samples (both ends inclusive).
        assert_eq!(w.len(), 51);
        let (t_old, _) = w.oldest().unwrap();
        assert!((t_old - 3.0).abs() < 1e-9);
        w.clear();
        assert_eq!(w.len(), 0);
        assert!(!w.covers(10.0));
    }

    #[test]
    fn window_faster_than_its_capacity_keeps_the_newest() {
        let mut w: TimeWindow<u32> = TimeWindow::new(1.0, 10);
        for k in 0..100u32 {
            w.push(k as f64 * 0.01, k);
        }
        assert_eq!(w.len(), 10);
        assert_eq!(w.oldest().unwrap().1, 90);
        assert_eq!(w.newest().unwrap().1, 99);
        let v: Vec<u32> = w.iter().map(|(_, v)| v).collect();
        assert_eq!(v, (90..100).collect::<Vec<_>>());
    }

    #[test]
    fn lower_median_of_odd_even_and_failures() {
        let mut s = Vec::with_capacity(8);
        assert_eq!(lower_median([3.0, 1.0, 2.0].into_iter(), &mut s), Some(2.0));
        assert_eq!(
            lower_median([4.0, 1.0, 3.0, 2.0].into_iter(), &mut s),
            Some(2.0)
        );
        assert_eq!(
            lower_median([f64::MAX, f64::MAX, 1.0].into_iter(), &mut s),
            Some(f64::MAX)
        );
        assert_eq!(lower_median(std::iter::empty(), &mut s), None);
        assert_eq!(s.capacity(), 8);
    }

    #[test]
    fn a_deferred_latch_fires_once_the_deferral_ends() {
        let mut l = Latch::new(0.5, 0.3);
        let mut fires = Vec::new();
        // raw throughout; deferred for the first 1.0 s.
        for k in 0..20 {
            let t = k as f64 * 0.1;
            if l.update_deferred(t, true, t < 1.0 - 1e-9) {
                fires.push(k);
            }
        }
        assert_eq!(fires, vec![10]);
        // Without the deferral it fires after the hold.
        let mut l = Latch::new(0.5, 0.3);
        let first = (0..20).find(|&k| l.update(k as f64 * 0.1, true));
        assert_eq!(first, Some(5));
    }

    #[test]
    fn latch_fires_once_after_hold_and_rearms_after_release() {
        let mut l = Latch::new(0.5, 0.3);
        let dt = 0.1;
        let mut fires = Vec::new();
        // raw: 0.4 s true (too short), 1 s false, 2 s true, 0.2 s false
        // (too short to re-arm), 1 s true, 0.5 s false, 1 s true.
        let pattern = [
            (4, true),
            (10, false),
            (20, true),
            (2, false),
            (10, true),
            (5, false),
            (10, true),
        ];
        let mut k = 0;
        for (n, raw) in pattern {
            for _ in 0..n {
                if l.update(k as f64 * dt, raw) {
                    fires.push(k);
                }
                k += 1;
            }
        }
        // Fires 0.5 s into the 2 s block (k = 14 + 5) and 0.5 s into the last
        // block (k = 14 + 20 + 2 + 10 + 5 + 5); the 0.2 s gap does not re-arm.
        assert_eq!(fires, vec![19, 56]);
    }
}
