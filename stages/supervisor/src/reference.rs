//! The reference path of `D_prog` (eq. 10): the person's estimated path.
//!
//! The formation follows the person, so the path it should progress along
//! is the one the person walked. We keep it as a polyline of breadcrumbs
//! (an estimated position every `spacing` metres, each with its cumulative
//! arc length), in a ring of fixed capacity. The formation's progress is the
//! change over the window of the arc length of its centre's projection onto
//! this polyline (`arc_length_of`). The last segment is extended as a line;
//! a formation still behind the person's first breadcrumb (at start-up)
//! gets minus its distance to that crumb, so it gains arc length as it
//! approaches. Crumbs are dropped only while the person walks; while they
//! stand at the start, the first crumb is the mean of their estimates, so
//! the estimate's jitter cannot hook the path's start backwards.

use crate::Vec2;

#[derive(Clone, Debug)]
pub(crate) struct PersonPath {
    spacing: f64,
    /// Ring of `(position, cumulative arc length)`.
    buf: Vec<(Vec2, f64)>,
    head: usize,
    len: usize,
    /// Estimates averaged into the first crumb (while it is the only one).
    first_n: u32,
    /// Logical index of the crumb the reference starts at (`restart`).
    start: usize,
}

impl PersonPath {
    pub fn new(spacing: f64, capacity: usize) -> Self {
        Self {
            spacing,
            buf: vec![(Vec2::zeros(), 0.0); capacity.max(2)],
            head: 0,
            len: 0,
            first_n: 0,
            start: 0,
        }
    }

    /// The reference starts afresh at the newest crumb: projections ignore
    /// the path walked before it. For a person who turned back towards the
    /// team: their path before the turn runs back past the team, and a
    /// team projected onto that older leg loses arc length as it turns and
    /// follows them (a hairpin read as negative progress).
    pub fn restart(&mut self) {
        self.start = self.len.saturating_sub(1);
    }

    /// The person stands (before walking off): the only crumb so far becomes
    /// the running mean of their estimates; with none, this is the first.
    pub fn observe_standing(&mut self, p: Vec2) {
        match self.len {
            0 => self.observe(p),
            1 => {
                self.first_n = self.first_n.saturating_add(1);
                let i = self.head;
                let (q, s) = self.buf[i];
                self.buf[i] = (q + (p - q) / (self.first_n as f64 + 1.0), s);
            }
            _ => {}
        }
    }

    fn at(&self, i: usize) -> (Vec2, f64) {
        self.buf[(self.head + i) % self.buf.len()]
    }

    /// Adds the person's estimated position when it is `spacing` from the
    /// last breadcrumb (the first position is always kept).
    pub fn observe(&mut self, p: Vec2) {
        let cap = self.buf.len();
        let s = match self.last() {
            None => 0.0,
            Some((q, s)) => {
                let d = (p - q).norm();
                if d < self.spacing {
                    return;
                }
                s + d
            }
        };
        if self.len == cap {
            self.head = (self.head + 1) % cap;
            self.len -= 1;
            self.start = self.start.saturating_sub(1);
        }
        self.buf[(self.head + self.len) % cap] = (p, s);
        self.len += 1;
    }

    /// The breadcrumbs, oldest first, with their arc lengths.
    pub fn crumbs(&self) -> impl Iterator<Item = (Vec2, f64)> + '_ {
        (0..self.len).map(|i| self.at(i))
    }

    pub fn last(&self) -> Option<(Vec2, f64)> {
        (self.len > 0).then(|| self.at(self.len - 1))
    }

    /// Arc length of the projection of `q` onto the path (the last segment
    /// extended forwards); `None` before the first breadcrumb. Behind the
    /// first breadcrumb, and with only one, it is minus the distance to that
    /// crumb (approaching it is progress).
    /// Only the crumbs from the last `restart` on count.
    pub fn arc_length_of(&self, q: Vec2) -> Option<f64> {
        let first = self.start.min(self.len.saturating_sub(1));
        match self.len - first.min(self.len) {
            0 => None,
            1 => {
                let (p, s) = self.at(first);
                Some(s - (q - p).norm())
            }
            _ => {
                let n = self.len;
                let mut best_d2 = f64::INFINITY;
                let mut best_s = 0.0;
                for i in first..n - 1 {
                    let (a, sa) = self.at(i);
                    let (b, sb) = self.at(i + 1);
                    let ab = b - a;
                    let l2 = ab.norm_squared();
                    let u = if l2 > 0.0 { (q - a).dot(&ab) / l2 } else { 0.0 };
                    let uc = u.clamp(0.0, 1.0);
                    let d2 = (a + ab * uc - q).norm_squared();
                    if d2 < best_d2 {
                        best_d2 = d2;
                        best_s = if i == first && u < 0.0 {
                            // Behind the path's start (a team still
                            // closing in at start-up): minus the distance to
                            // the first crumb, as with one crumb. Extending
                            // the first segment instead made its direction,
                            // set by two noisy estimates 0.25 m apart,
                            // decide whether an approaching team progressed.
                            sa - (q - a).norm()
                        } else if i == n - 2 && u > 1.0 {
                            // Extend the last segment forwards.
                            sa + u * (sb - sa)
                        } else {
                            sa + uc * (sb - sa)
                        };
                    }
                }
                Some(best_s)
            }
        }
    }

    /// Unit direction of the person's last `lookback` metres of travel.
    pub fn heading(&self, lookback: f64) -> Option<Vec2> {
        let (end, s_end) = self.last()?;
        let mut start = end;
        for i in (0..self.len).rev() {
            let (p, s) = self.at(i);
            start = p;
            if s_end - s >= lookback {
                break;
            }
        }
        let d = end - start;
        let n = d.norm();
        (n > 1e-6).then(|| d / n)
    }
}

/// Arc length of the projection of `q` onto `path` (clamped to its ends);
/// 0 for fewer than two points. No allocation.
pub(crate) fn arc_length_on(path: &[Vec2], q: Vec2) -> f64 {
    tandem_map::polyline_projection(path, q).0
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn arc_length_on_a_route() {
        let path = [
            Vec2::new(0.0, 0.0),
            Vec2::new(4.0, 0.0),
            Vec2::new(4.0, 3.0),
        ];
        assert!((arc_length_on(&path, Vec2::new(1.0, 0.5)) - 1.0).abs() < 1e-12);
        assert!((arc_length_on(&path, Vec2::new(4.5, 2.0)) - 6.0).abs() < 1e-12);
        assert_eq!(arc_length_on(&path, Vec2::new(-3.0, 0.0)), 0.0);
        assert!((arc_length_on(&path, Vec2::new(4.0, 9.0)) - 7.0).abs() < 1e-12);
        assert_eq!(arc_length_on(&path[..1], Vec2::new(1.0, 1.0)), 0.0);
    }

    #[test]
    fn projection_follows_an_l_shaped_path() {
        let mut p = PersonPath::new(0.25, 64);
        // Person walks 5 m along x, then 5 m along y.
        for k in 0..=50 {
            p.observe(Vec2::new(k as f64 * 0.1, 0.0));
        }
        for k in 1..=50 {
            p.observe(Vec2::new(5.0, k as f64 * 0.1));
        }
        assert!((p.last().unwrap().1 - 10.0).abs() < 0.3);
        let s = p.arc_length_of(Vec2::new(2.0, 0.4)).unwrap();
        assert!((s - 2.0).abs() < 0.15, "s = {s}");
        let s = p.arc_length_of(Vec2::new(4.6, 3.0)).unwrap();
        assert!((s - 8.0).abs() < 0.3, "s = {s}");
        // Behind the first breadcrumb: negative arc length, growing as it approaches.
        let s1 = p.arc_length_of(Vec2::new(-2.0, 0.0)).unwrap();
        let s2 = p.arc_length_of(Vec2::new(-1.0, 0.0)).unwrap();
        assert!((s1 + 2.0).abs() < 1e-9 && (s2 + 1.0).abs() < 1e-9);
        let h = p.heading(1.0).unwrap();
        assert!((h - Vec2::new(0.0, 1.0)).norm() < 1e-9);
    }

    #[test]
    fn a_restarted_path_ignores_the_leg_before_the_turn() {
        // Out along x to 10, then back along y = 0.5 (a hairpin); the team
        // at x = 8, between the legs, a little nearer the outbound one.
        let mut p = PersonPath::new(0.25, 256);
        for k in 0..=100 {
            p.observe(Vec2::new(k as f64 * 0.1, 0.0));
        }
        for k in 0..=30 {
            p.observe(Vec2::new(10.0 - k as f64 * 0.1, 0.5));
        }
        let team = |x: f64| Vec2::new(x, 0.2);
        // The whole path: the team following the person back (x falling)
        // projects onto the outbound leg and loses arc length.
        let (a, b) = (p.arc_length_of(team(8.0)), p.arc_length_of(team(7.5)));
        assert!(b.unwrap() < a.unwrap() - 0.4, "{a:?} {b:?}");
        // Restarted where the person turned towards the team (x = 8.5):
        // the team is behind the new start, and following gains arc length.
        let mut p = PersonPath::new(0.25, 256);
        for k in 0..=100 {
            p.observe(Vec2::new(k as f64 * 0.1, 0.0));
        }
        for k in 0..=15 {
            p.observe(Vec2::new(10.0 - k as f64 * 0.1, 0.5));
        }
        p.restart();
        let s0 = p.arc_length_of(team(8.0)).unwrap();
        for k in 16..=40 {
            p.observe(Vec2::new(10.0 - k as f64 * 0.1, 0.5));
        }
        let (a, b) = (p.arc_length_of(team(8.0)), p.arc_length_of(team(7.0)));
        assert!(b.unwrap() > a.unwrap() + 0.9, "{a:?} {b:?}");
        assert!(a.unwrap() >= s0 - 1e-9);
        // The ring dropping old crumbs keeps the start on the same crumb.
        let mut p = PersonPath::new(1.0, 4);
        for k in 0..4 {
            p.observe(Vec2::new(k as f64, 0.0));
        }
        p.restart();
        p.observe(Vec2::new(3.0, 1.0));
        assert!((p.arc_length_of(Vec2::new(3.0, -1.0)).unwrap() - 2.0).abs() < 1e-9);
    }

    #[test]
    fn a_standing_person_leaves_one_breadcrumb() {
        let mut p = PersonPath::new(0.25, 8);
        for _ in 0..100 {
            p.observe(Vec2::new(1.0, 1.0));
        }
        assert_eq!(p.len, 1);
        assert_eq!(p.heading(1.0), None);
        assert!((p.arc_length_of(Vec2::new(1.0, 4.0)).unwrap() + 3.0).abs() < 1e-12);
    }

    #[test]
    fn the_ring_keeps_the_newest_breadcrumbs_and_absolute_arc_length() {
        let mut p = PersonPath::new(1.0, 4);
        for k in 0..10 {
            p.observe(Vec2::new(k as f64, 0.0));
        }
        assert_eq!(p.len, 4);
        // Oldest kept is x = 6; arc length stays absolute.
        assert!((p.arc_length_of(Vec2::new(7.5, 1.0)).unwrap() - 7.5).abs() < 1e-9);
    }
}
