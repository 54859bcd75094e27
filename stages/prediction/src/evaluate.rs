//! Scores of DESIGN section 4 for any [`HumanPredictor`] on a [`Walk`]:
//! coverage of the true future position by each step's 95% ellipse, ADE and
//! FDE of the mean, and the fraction of tube particles inside the inflated
//! map.

use crate::walks::Walk;
use crate::{HumanPredictor, Vec2};

/// 95% quantile of the chi-square distribution with 2 degrees of freedom:
/// the squared Mahalanobis radius of a 2-D Gaussian's 95% ellipse.
pub const CHI2_2DOF_95: f64 = 5.991_464_547_107_979;

/// When the forecasts are taken along a walk.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Schedule {
    /// Fixes fed before the first forecast, seconds.
    pub warmup_s: f64,
    /// Time between forecasts, seconds.
    pub every_s: f64,
}

impl Default for Schedule {
    fn default() -> Self {
        Self {
            warmup_s: 1.0,
            every_s: 0.5,
        }
    }
}

/// Accumulated scores; merge several walks with [`Scores::merge`].
#[derive(Clone, Debug, Default, PartialEq)]
pub struct Scores {
    pub forecasts: usize,
    /// Per step k = 1..=H (index k-1): forecasts whose 95% ellipse held the truth.
    pub covered: Vec<usize>,
    /// Sum over forecasts of the mean error over the H steps, metres.
    pub ade_sum: f64,
    /// Sum over forecasts of the error at step H, metres.
    pub fde_sum: f64,
    /// Tube positions inside the map inflated by the person's radius.
    pub inside: usize,
    pub tube_points: usize,
    /// Forecast calls that returned an error.
    pub errors: usize,
}

impl Scores {
    /// Fraction of forecasts whose step-`h` ellipse held the truth (h >= 1).
    pub fn coverage(&self, h: usize) -> f64 {
        match (
            h.checked_sub(1).and_then(|i| self.covered.get(i)),
            self.forecasts,
        ) {
            (Some(&c), n) if n > 0 => c as f64 / n as f64,
            _ => f64::NAN,
        }
    }

    pub fn ade(&self) -> f64 {
        self.ade_sum / self.forecasts as f64
    }

    pub fn fde(&self) -> f64 {
        self.fde_sum / self.forecasts as f64
    }

    pub fn inside_fraction(&self) -> f64 {
        if self.tube_points == 0 {
            0.0
        } else {
            self.inside as f64 / self.tube_points as f64
        }
    }

    pub fn merge(&mut self, other: &Scores) {
        if self.covered.len() < other.covered.len() {
            self.covered.resize(other.covered.len(), 0);
        }
        for (a, b) in self.covered.iter_mut().zip(&other.covered) {
            *a += b;
        }
        self.forecasts += other.forecasts;
        self.ade_sum += other.ade_sum;
        self.fde_sum += other.fde_sum;
        self.inside += other.inside;
        self.tube_points += other.tube_points;
        self.errors += other.errors;
    }
}

/// True when `truth` lies in the 95% ellipse of `mean`, `cov = [xx, xy, yy]`.
pub fn in_ellipse95(truth: Vec2, mean: [f32; 2], cov: [f32; 3]) -> bool {
    let e = Vec2::new(truth.x - mean[0] as f64, truth.y - mean[1] as f64);
    let (xx, xy, yy) = (cov[0] as f64, cov[1] as f64, cov[2] as f64);
    let det = xx * yy - xy * xy;
    if det.is_nan() || det <= 0.0 {
        return e.norm() < 1e-9;
    }
    let d2 = (yy * e.x * e.x - 2.0 * xy * e.x * e.y + xx * e.y * e.y) / det;
    d2 <= CHI2_2DOF_95
}

/// Feeds the walk's fixes to `pred` in time order and scores a forecast
/// every `schedule.every_s` whose whole horizon lies within the walk.
/// `radius` is the person's radius, for the inside-obstacle count.
pub fn evaluate_walk<P: HumanPredictor>(
    pred: &mut P,
    walk: &Walk,
    schedule: Schedule,
    radius: f64,
) -> Scores {
    let (m, h) = (pred.particles_per_step(), pred.horizon());
    let mut tube = vec![[0.0f32; 2]; m * h];
    let mut mean = vec![[0.0f32; 2]; h];
    let mut cov = vec![[0.0f32; 3]; h];
    let mut scores = Scores {
        covered: vec![0; h],
        ..Scores::default()
    };
    let mut next = schedule.warmup_s;
    for (i, fix) in walk.fixes.iter().enumerate() {
        let t = i as f64 * walk.dt_s;
        pred.update(t, fix);
        if t + 1e-9 < next {
            continue;
        }
        next += schedule.every_s;
        let info = match pred.forecast_into(t, &[], &mut tube, &mut mean, &mut cov) {
            Ok(info) => info,
            Err(_) => {
                scores.errors += 1;
                continue;
            }
        };
        let end = t + h as f64 * info.dt_s;
        if walk.truth_at(end).is_none() {
            break;
        }
        scores.forecasts += 1;
        let mut ade = 0.0;
        for k in 0..h {
            let Some(truth) = walk.truth_at(t + (k + 1) as f64 * info.dt_s) else {
                continue;
            };
            let err = (truth - Vec2::new(mean[k][0] as f64, mean[k][1] as f64)).norm();
            ade += err;
            if k + 1 == h {
                scores.fde_sum += err;
            }
            if in_ellipse95(truth, mean[k], cov[k]) {
                scores.covered[k] += 1;
            }
        }
        scores.ade_sum += ade / h as f64;
        for p in &tube[..m * h] {
            scores.tube_points += 1;
            if walk.map.distance(Vec2::new(p[0] as f64, p[1] as f64)) < radius {
                scores.inside += 1;
            }
        }
    }
    scores
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn ellipse_test_matches_the_chi_square_radius() {
        // Unit variance in x, 4 in y: the 95% ellipse has semi-axes 2.45 and 4.9.
        let cov = [1.0, 0.0, 4.0];
        assert!(in_ellipse95(Vec2::new(2.4, 0.0), [0.0, 0.0], cov));
        assert!(!in_ellipse95(Vec2::new(2.5, 0.0), [0.0, 0.0], cov));
        assert!(in_ellipse95(Vec2::new(0.0, 4.85), [0.0, 0.0], cov));
        assert!(!in_ellipse95(Vec2::new(0.0, 4.95), [0.0, 0.0], cov));
        assert!(!in_ellipse95(
            Vec2::new(0.1, 0.0),
            [0.0, 0.0],
            [0.0, 0.0, 0.0]
        ));
    }
}
