//! Three or more robots on one line (a bar): their ranges cannot tell the
//! side of the line either, so the two-robot method and its side rules
//! apply, and the extra ranges reduce the noise. In the line's frame (`s`
//! along it from the first end, `y` across) a plane range to the anchor at
//! `s_i` is `ρ_i² = (x − s_i)² + y²`, i.e. `ρ_i² − s_i² = w − 2 s_i x` with
//! `w = x² + y²`: linear in `(x, w)`, and sign-free in `y` like the pair
//! update. Weighted least squares over every range (weight `1/(4ρ²σ²)`, the
//! variance of `ρ²`) gives `(x, w)`; a range whose normalised residual
//! (Baarda's w, with the fit's leverage) is over `residual_threshold` is
//! dropped first (with a prediction, the one it disagrees with most). The
//! fit then goes to the two-robot method as the two end robots' ranges that
//! have exactly this `(x, w)`; the pair's formulas recover it.

use crate::multilateration::RangeObs;
use crate::{Mat2, Method, Perception, RangeReject, RangeRejectCounts, Vec2};

/// A range longer than the fit by more than this many of its normalised
/// residual's σ is dropped even when the two-sided test
/// (`residual_threshold`) passes: NLOS only lengthens a range, and at a
/// bar's end the fit's leverage leaves a bias only √(1 − h) of itself in
/// the residual (three robots: h = 5/6 at the ends, so a +0.3 m bias at
/// σ = 0.05 m has w ≈ 2.4, under the two-sided 4). Three robots, robot 0
/// +0.2–0.5 m on 30 % of the steps (`examples/teams_under_nlos.rs`):
/// 0.258 m RMSE and 751 ghost picks (a person crossing the line beyond
/// that end, followed onto the mirror) → 0.056 m and 8. At 2.5 the clean
/// σ = 0.1 m walks lost (0.080 → 0.085 m, 5 → 13 ghost picks).
const LONG_RANGE_W: f64 = 3.0;

/// A fit of `(x, w)` over the collinear ranges.
#[derive(Clone, Copy, Debug)]
struct LineFit {
    x: f64,
    w: f64,
    /// Largest normalised residual and its index in `obs`.
    max_w: f64,
    worst: usize,
    /// Largest normalised residual of a range longer than the fit, and
    /// its index in `obs`.
    long_w: f64,
    longest: usize,
}

impl Perception {
    /// Replaces three or more valid ranges from anchors on one line by the
    /// two end robots' fused ranges (see the module); anything else is left
    /// as it is. `prior`: the filter's prediction, to tell which range a
    /// failed residual test is about.
    pub(crate) fn fuse_collinear(
        &mut self,
        prior: Option<(Vec2, Mat2)>,
        rejected: &mut RangeRejectCounts,
    ) {
        self.fused_mask = 0;
        if self.cfg.method != Method::RegionTwoPhase || self.obs.len() < 3 {
            return;
        }
        let Some((a, e)) = self.common_line() else {
            // Off one line: multilateration, which needs three ranges (a
            // pair left from a spread team is not the bar the two-robot
            // side rules are for).
            if let Some(prior) = prior {
                self.drop_long_ranges(prior, None, 3, rejected);
            }
            return;
        };
        if let Some(prior) = prior {
            self.drop_long_ranges(prior, Some((a, e)), 2, rejected);
            if self.obs.len() < 3 {
                return;
            }
        }
        let fit = loop {
            let Some(fit) = self.fit_line(a, e) else {
                return;
            };
            let long = fit.long_w > LONG_RANGE_W;
            if fit.max_w <= self.cfg.residual_threshold && !long {
                break fit;
            }
            let k = if fit.max_w <= self.cfg.residual_threshold {
                fit.longest
            } else {
                prior.map_or(fit.worst, |p| self.least_consistent(p))
            };
            self.obs.remove(k);
            rejected.add(RangeReject::Residual);
            if self.obs.len() < 3 {
                return;
            }
        };
        let (mut lo, mut hi) = (0, 0);
        let s = |o: &RangeObs| e.dot(&(o.anchor - a));
        for (i, o) in self.obs.iter().enumerate() {
            if s(o) < s(&self.obs[lo]) {
                lo = i;
            }
            if s(o) > s(&self.obs[hi]) {
                hi = i;
            }
        }
        self.fused_mask = self.obs.iter().fold(0, |m, o| m | (1 << o.robot_id));
        // The ends in their order in the input, as a two-robot team's.
        let ends = [self.obs[lo.min(hi)], self.obs[lo.max(hi)]];
        let fused = ends.map(|o| self.fused_obs(&o, s(&o), &fit));
        self.obs.clear();
        self.obs.extend(fused);
    }

    /// The line through the two farthest-apart anchors, `(point, unit
    /// direction)`, when every anchor is within `min_baseline_m` of it.
    pub(crate) fn common_line(&self) -> Option<(Vec2, Vec2)> {
        let mut best = (0.0, 0, 0);
        for (i, oi) in self.obs.iter().enumerate() {
            for (j, oj) in self.obs.iter().enumerate().skip(i + 1) {
                let d = (oj.anchor - oi.anchor).norm();
                if d > best.0 {
                    best = (d, i, j);
                }
            }
        }
        let (sep, i, j) = best;
        if !(sep >= self.cfg.min_baseline_m) {
            return None;
        }
        let a = self.obs[i].anchor;
        let e = (self.obs[j].anchor - a) / sep;
        let on_line = self
            .obs
            .iter()
            .all(|o| e.perp(&(o.anchor - a)).abs() <= self.cfg.min_baseline_m);
        on_line.then_some((a, e))
    }

    /// Weighted least squares of `(x, w)` over `obs`, with each range's
    /// normalised residual; `None` when the anchors do not span the line.
    fn fit_line(&self, a: Vec2, e: Vec2) -> Option<LineFit> {
        let sigma = self.cfg.sigma_m;
        let floor = 0.1 * sigma.max(self.cfg.dz_m);
        // Rows [1, −2 s], right-hand side ρ² − s², weight 1/var(ρ²).
        let row = |o: &RangeObs| {
            let s = e.dot(&(o.anchor - a));
            let rho = o.annulus.r_m;
            let var = 4.0 * rho.max(floor).powi(2) * sigma * sigma;
            (s, rho * rho - s * s, 1.0 / var)
        };
        let mut n = Mat2::zeros();
        let mut g = Vec2::zeros();
        for o in &self.obs {
            let (s, b, wt) = row(o);
            let h = Vec2::new(1.0, -2.0 * s);
            n += h * h.transpose() * wt;
            g += h * (b * wt);
        }
        let inv = n.try_inverse()?;
        let sol = inv * g;
        let (w, x) = (sol.x, sol.y);
        let mut fit = LineFit {
            x,
            w,
            max_w: 0.0,
            worst: 0,
            long_w: 0.0,
            longest: 0,
        };
        for (i, o) in self.obs.iter().enumerate() {
            let (s, b, wt) = row(o);
            let h = Vec2::new(1.0, -2.0 * s);
            let leverage = (h.transpose() * inv * h)[(0, 0)] * wt;
            let r = b - (w - 2.0 * s * x);
            let z = r * wt.sqrt() / (1.0 - leverage).max(1e-9).sqrt();
            if !z.is_finite() {
                return None;
            }
            if z.abs() > fit.max_w {
                fit.max_w = z.abs();
                fit.worst = i;
            }
            if z > fit.long_w {
                fit.long_w = z;
                fit.longest = i;
            }
        }
        Some(fit)
    }

    /// Temporal consistency (paper 2.1.2), as the two-robot NLOS test: a
    /// range longer than the prediction allows by `nlos_sigmas` of its
    /// innovation σ is biased (NLOS only lengthens a range) and dropped, the
    /// longest first, while more than `keep` remain. On a `line`: not for a
    /// prediction hugging it (closer to it than half its spread across),
    /// which predicts every range short, nor while two or more ranges are
    /// long: a prediction short of several ranges is the track's error,
    /// not several biases at once (the two-robot rule, `pair.rs`). A biased
    /// end robot's range is what the residual test cannot see: the fit's
    /// leverage there passes most of the bias into the solution.
    fn drop_long_ranges(
        &mut self,
        (p, pc): (Vec2, Mat2),
        line: Option<(Vec2, Vec2)>,
        keep: usize,
        rejected: &mut RangeRejectCounts,
    ) {
        if let Some((a, e)) = line {
            let n = Vec2::new(-e.y, e.x);
            let p_yy = (n.transpose() * pc * n)[(0, 0)].max(0.0);
            if n.dot(&(p - a)).abs() < 0.5 * p_yy.sqrt() {
                return;
            }
            // Several long ranges: the track's error (README, "An anchor
            // with NLOS": dropping an end here put the track 3-5 m off).
            let long = self
                .obs
                .iter()
                .filter(|o| self.innovation((p, pc), o) > self.cfg.nlos_sigmas)
                .count();
            if long >= 2 {
                return;
            }
        }
        while self.obs.len() > keep {
            let (k, z) = self
                .obs
                .iter()
                .map(|o| self.innovation((p, pc), o))
                .enumerate()
                .max_by(|x, y| x.1.total_cmp(&y.1))
                .unwrap_or((0, 0.0));
            if !(z > self.cfg.nlos_sigmas) {
                break;
            }
            self.obs.remove(k);
            rejected.add(RangeReject::Residual);
        }
    }

    /// The range (index in `obs`) the prediction `(p, P)` disagrees with
    /// most, in σ of its innovation.
    fn least_consistent(&self, prior: (Vec2, Mat2)) -> usize {
        let score = |i: usize| self.innovation(prior, &self.obs[i]).abs();
        (0..self.obs.len())
            .max_by(|&i, &j| score(i).total_cmp(&score(j)))
            .unwrap_or(0)
    }

    /// How much longer `o`'s range is than the prediction `(p, P)` says,
    /// in σ of the innovation (negative: shorter).
    pub(crate) fn innovation(&self, (p, pc): (Vec2, Mat2), o: &RangeObs) -> f64 {
        let d = p - o.anchor;
        let rho = d.norm().max(1e-9);
        let g = d / rho;
        let s2 = (g.transpose() * pc * g)[(0, 0)] + self.cfg.sigma_m.powi(2);
        (o.annulus.r_m - rho) / s2.sqrt()
    }

    /// The end robot `o` (at `s` along the line) with the range that has
    /// the fit's `(x, w)`.
    fn fused_obs(&self, o: &RangeObs, s: f64, fit: &LineFit) -> RangeObs {
        let dz = self.cfg.dz_m;
        let rho2 = (fit.w - 2.0 * s * fit.x + s * s).max(0.0);
        let range_3d_m = (rho2 + dz * dz).sqrt();
        RangeObs::of(o.robot_id, o.anchor, range_3d_m, dz, self.cfg.buffer_m())
    }
}

#[cfg(test)]
mod tests {
    use crate::*;

    /// Three anchors on a 1.8 m bar along y, the person in front (+x).
    fn bar(n: usize) -> Vec<Vec2> {
        (0..n)
            .map(|i| Vec2::new(0.0, -0.9 + 1.8 * i as f64 / (n - 1) as f64))
            .collect()
    }

    fn ranges(anchors: &[Vec2], p: Vec2, dz: f64, bias: &[f64]) -> Vec<RangeMeasurement> {
        anchors
            .iter()
            .enumerate()
            .map(|(i, &a)| RangeMeasurement {
                robot_id: i as u32,
                anchor: a,
                range_3d_m: ((p - a).norm_squared() + dz * dz).sqrt() + bias.get(i).unwrap_or(&0.0),
            })
            .collect()
    }

    #[test]
    fn exact_collinear_ranges_fuse_to_the_end_ranges() {
        let cfg = Config::default();
        let mut p = Perception::new(cfg.clone(), 4).unwrap();
        let person = Vec2::new(3.0, 0.7);
        let mut rejected = RangeRejectCounts::default();
        p.validate_ranges(0.0, &ranges(&bar(3), person, cfg.dz_m, &[]), &mut rejected);
        p.fuse_collinear(None, &mut rejected);
        assert_eq!(p.obs.len(), 2);
        assert_eq!((p.obs[0].robot_id, p.obs[1].robot_id), (0, 2));
        assert_eq!(p.fused_mask, 0b111);
        for o in &p.obs {
            let truth = ((person - o.anchor).norm_squared() + cfg.dz_m.powi(2)).sqrt();
            assert!(
                (o.range_3d_m - truth).abs() < 1e-9,
                "{} vs {truth}",
                o.range_3d_m
            );
        }
    }

    #[test]
    fn a_prediction_short_of_several_ranges_drops_none_but_one_long_range_goes() {
        // The person 3 m ahead of a 1.8 m bar; the prediction 0.3 m nearer
        // the bar, spread 5 cm: every range looks long against it, which is
        // the track's error, and all three are fused. With the prediction
        // at the person, robot 0's range 0.4 m long is dropped.
        let cfg = Config::default();
        let mut p = Perception::new(cfg.clone(), 4).unwrap();
        let person = Vec2::new(3.0, 0.2);
        let spread = Mat2::identity() * 0.05f64.powi(2);
        let mut rejected = RangeRejectCounts::default();
        let clean = ranges(&bar(3), person, cfg.dz_m, &[]);
        p.validate_ranges(0.0, &clean, &mut rejected);
        let short = (person - Vec2::new(0.3, 0.0), spread);
        p.fuse_collinear(Some(short), &mut rejected);
        assert_eq!((p.fused_mask, rejected.residual), (0b111, 0));
        let biased = ranges(&bar(3), person, cfg.dz_m, &[0.4, 0.0, 0.0]);
        p.validate_ranges(0.1, &biased, &mut rejected);
        p.fuse_collinear(Some((person, spread)), &mut rejected);
        assert_eq!(rejected.residual, 1);
        assert_eq!(p.obs.len(), 2);
        assert!(p.obs.iter().all(|o| o.robot_id != 0));
    }

    #[test]
    fn a_biased_range_is_dropped_and_a_table_is_not_a_line() {
        let cfg = Config::default();
        let mut p = Perception::new(cfg.clone(), 4).unwrap();
        let person = Vec2::new(3.0, 0.7);
        let mut rejected = RangeRejectCounts::default();
        // Robot 1 (the middle one) 1 m long: NLOS.
        let r = ranges(&bar(4), person, cfg.dz_m, &[0.0, 1.0, 0.0, 0.0]);
        p.validate_ranges(0.0, &r, &mut rejected);
        p.fuse_collinear(None, &mut rejected);
        assert_eq!(rejected.residual, 1);
        assert_eq!(p.fused_mask, 0b1101);
        // A table: anchors off one line are left to multilateration.
        let table = [
            Vec2::new(-0.4, -0.6),
            Vec2::new(0.4, -0.6),
            Vec2::new(0.4, 0.6),
            Vec2::new(-0.4, 0.6),
        ];
        p.validate_ranges(0.1, &ranges(&table, person, cfg.dz_m, &[]), &mut rejected);
        p.fuse_collinear(None, &mut rejected);
        assert_eq!(p.obs.len(), 4);
        assert_eq!(p.fused_mask, 0);
    }
}
