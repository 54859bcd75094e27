//! The `GuidePath` of a role reversal (paper 3.3.3: the path is
//! "communicated back to the human"): the path the team has actually
//! driven since it took the lead, then the route still ahead of it. It is
//! refreshed every `REFRESH_S` while the team leads, so the wearable shows
//! where the team went (the S-MPC's own trajectory round the risk, not
//! only the route it was given) and the person following walks in its
//! tracks.

use crate::protocol::MAX_WAYPOINTS;
use crate::Vec2;
use tandem_map::polyline_projection;

/// A driven point is kept every this much travel, metres.
pub const DRIVEN_SPACING_M: f64 = 0.25;

/// The guide is republished this often while the team leads, seconds.
pub const REFRESH_S: f64 = 1.0;

/// Points closer than this are one, metres.
const SAME_POINT_M: f64 = 1e-6;

/// At most this many driven points (half the guide's capacity); when full,
/// every other one is dropped and the spacing doubles.
const MAX_DRIVEN: usize = MAX_WAYPOINTS / 2;

/// The driven path and the published guide (preallocated: no allocation
/// per step).
#[derive(Clone, Debug)]
pub struct Guide {
    driven: Vec<Vec2>,
    spacing_m: f64,
    points: Vec<Vec2>,
    n_driven: usize,
    /// Index of the first route point still ahead of the team.
    ahead_from: usize,
    refreshed_at: f64,
    changed: bool,
}

impl Default for Guide {
    fn default() -> Self {
        Self {
            driven: Vec::with_capacity(MAX_DRIVEN),
            spacing_m: DRIVEN_SPACING_M,
            points: Vec::with_capacity(MAX_WAYPOINTS),
            n_driven: 0,
            ahead_from: 0,
            refreshed_at: f64::NEG_INFINITY,
            changed: false,
        }
    }
}

impl Guide {
    /// The team takes the lead at `t` along `route` from `from`.
    pub fn start(&mut self, t: f64, from: Vec2, route: &[Vec2]) {
        self.driven.clear();
        self.driven.push(from);
        self.spacing_m = DRIVEN_SPACING_M;
        self.ahead_from = 0;
        self.rebuild(t, from, route);
    }

    /// One step of the lead: the formation centre is at `center`.
    pub fn update(&mut self, t: f64, center: Vec2, route: &[Vec2]) {
        let moved = self
            .driven
            .last()
            .is_none_or(|l| (center - l).norm() >= self.spacing_m);
        if moved {
            if self.driven.len() == MAX_DRIVEN {
                self.thin();
            }
            self.driven.push(center);
        }
        if t - self.refreshed_at >= REFRESH_S {
            self.rebuild(t, center, route);
        }
    }

    /// Keeps every other driven point (always the first and the last).
    fn thin(&mut self) {
        let last = *self.driven.last().expect("full");
        let mut k = 0;
        for i in (0..self.driven.len()).step_by(2) {
            self.driven[k] = self.driven[i];
            k += 1;
        }
        self.driven.truncate(k);
        if self.driven.last() != Some(&last) {
            self.driven.push(last);
        }
        self.spacing_m *= 2.0;
    }

    fn rebuild(&mut self, t: f64, center: Vec2, route: &[Vec2]) {
        let (s, _) = polyline_projection(route, center);
        let mut acc = 0.0;
        for (i, w) in route.windows(2).enumerate() {
            acc += (w[1] - w[0]).norm();
            if acc > s {
                self.ahead_from = self.ahead_from.max(i + 1);
                break;
            }
            self.ahead_from = self.ahead_from.max(i + 2);
        }
        self.points.clear();
        self.points.extend_from_slice(&self.driven);
        // The driven path ends where the team is.
        let last = *self.driven.last().unwrap_or(&center);
        if (center - last).norm() > SAME_POINT_M {
            self.points.push(center);
        }
        self.n_driven = self.points.len();
        let end = *self.points.last().unwrap_or(&center);
        let room = MAX_WAYPOINTS - self.n_driven;
        let ahead = route.get(self.ahead_from..).unwrap_or(&[]);
        let ahead = ahead
            .iter()
            .skip_while(|p| (**p - end).norm() <= SAME_POINT_M);
        self.points.extend(ahead.take(room));
        self.refreshed_at = t;
        self.changed = true;
    }

    /// The guide: driven points first (`n_driven` of them), then the route
    /// ahead.
    pub fn points(&self) -> &[Vec2] {
        &self.points
    }

    pub fn n_driven(&self) -> usize {
        self.n_driven
    }

    /// True once after each refresh.
    pub fn take_changed(&mut self) -> bool {
        std::mem::take(&mut self.changed)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_guide_is_the_driven_path_then_the_route_ahead() {
        let route = [
            Vec2::new(0.0, 0.0),
            Vec2::new(4.0, 0.0),
            Vec2::new(4.0, 4.0),
            Vec2::new(8.0, 4.0),
        ];
        let mut g = Guide::default();
        g.start(0.0, route[0], &route);
        assert!(g.take_changed());
        // At the start the guide is the route (its first point the team's).
        assert_eq!(g.n_driven(), 1);
        assert_eq!(g.points(), &route);
        // The team drives 0.3 m beside the route (its own trajectory).
        let mut t: f64 = 0.0;
        while t < 5.0 {
            t += 0.02;
            let x = (0.8 * t).min(4.0);
            g.update(t, Vec2::new(x, 0.3), &route);
        }
        assert!(g.take_changed());
        assert!(!g.take_changed(), "changed only once per refresh");
        let n = g.n_driven();
        // About 4 m of driving at 0.25 m spacing.
        assert!((14..=18).contains(&n), "{n} driven points");
        assert_eq!(g.points()[0], route[0]);
        assert!(g.points()[1..n].iter().all(|p| (p.y - 0.3).abs() < 1e-9));
        // The driven path ends at the team.
        assert!((g.points()[n - 1] - Vec2::new(4.0, 0.3)).norm() < 1e-9);
        // What follows is the route from its corner at (4, 0) on: the
        // team passed (4, 0)'s projection, so (4, 4) and (8, 4) are ahead.
        assert_eq!(&g.points()[n..], &route[2..]);
    }

    #[test]
    fn a_long_lead_thins_the_driven_path_and_stays_in_capacity() {
        let route = [Vec2::new(0.0, 0.0), Vec2::new(100.0, 0.0)];
        let mut g = Guide::default();
        g.start(0.0, route[0], &route);
        for k in 1..=5000 {
            let t = k as f64 * 0.02;
            g.update(t, Vec2::new(0.8 * t, 0.0), &route);
        }
        assert!(g.points().len() <= MAX_WAYPOINTS);
        assert!(g.n_driven() <= MAX_DRIVEN + 1);
        // Refreshed within the last second, when the team was past 79.2.
        let last = g.points()[g.n_driven() - 1];
        assert!(
            (79.2..=80.0).contains(&last.x),
            "last driven point {last:?}"
        );
        assert_eq!(g.points()[0], route[0]);
    }
}
