//! Three or more robots (DESIGN 3.6): Gauss–Newton (Levenberg–Marquardt
//! damped) on the 3D ranges, and the normalised-residual test that finds an
//! NLOS or faulty range.

use crate::crb::{fisher, inverse_floored};
use crate::region::Annulus;
use crate::Mat2;
use tandem_map::Vec2;

/// One validated range, ready for the geometry.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct RangeObs {
    pub robot_id: u32,
    pub anchor: Vec2,
    pub range_3d_m: f64,
    /// The projected plausible shell `d ± kσ` (see [`crate::projection`]).
    pub annulus: Annulus,
}

/// A least-squares position from a subset of ranges.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Solution {
    pub position: Vec2,
    /// `σ² (JᵀJ)⁻¹`, eigenvalues floored so it stays finite.
    pub covariance: Mat2,
    /// `Σ (e_i / σ)²` over the subset.
    pub chi2: f64,
    /// Largest Baarda w-statistic `|e_i| / (σ √(1 − h_ii))`.
    pub max_w: f64,
}

const MAX_ITER: usize = 30;
/// Largest position variance reported, m².
const VAR_CAP_M2: f64 = 1.0e4;

fn model(anchor: Vec2, p: Vec2, dz: f64) -> (f64, Vec2) {
    let rel = p - anchor;
    let h = (rel.norm_squared() + dz * dz).sqrt().max(1e-9);
    (h, rel / h)
}

fn cost(obs: &[RangeObs], idx: &[usize], p: Vec2, dz: f64) -> f64 {
    idx.iter()
        .map(|&i| {
            let (h, _) = model(obs[i].anchor, p, dz);
            (obs[i].range_3d_m - h).powi(2)
        })
        .sum()
}

/// Minimises `Σ (d_i − √(|p − a_i|² + Δz²))²` over the ranges `idx` from
/// `seed`. `None` for fewer than two ranges or a non-finite seed.
pub fn gauss_newton(
    obs: &[RangeObs],
    idx: &[usize],
    seed: Vec2,
    dz_m: f64,
    sigma_m: f64,
) -> Option<Solution> {
    if idx.len() < 2 || !seed.iter().all(|v| v.is_finite()) {
        return None;
    }
    let mut p = seed;
    let mut c = cost(obs, idx, p, dz_m);
    let mut lambda = 1e-4;
    for _ in 0..MAX_ITER {
        let (mut jtj, mut jte) = (Mat2::zeros(), Vec2::zeros());
        for &i in idx {
            let (h, g) = model(obs[i].anchor, p, dz_m);
            jtj += g * g.transpose();
            jte += g * (obs[i].range_3d_m - h);
        }
        let scale = 0.5 * jtj.trace() + 1e-12;
        let mut accepted = false;
        let mut step_norm = 0.0;
        for _ in 0..10 {
            let a = jtj + Mat2::identity() * (lambda * scale);
            let Some(delta) = a.lu().solve(&jte) else {
                lambda *= 10.0;
                continue;
            };
            let trial = p + delta;
            let tc = cost(obs, idx, trial, dz_m);
            if tc.is_finite() && tc <= c {
                p = trial;
                c = tc;
                step_norm = delta.norm();
                lambda = (lambda * 0.3).max(1e-9);
                accepted = true;
                break;
            }
            lambda *= 10.0;
        }
        if !accepted || step_norm < 1e-7 {
            break;
        }
    }
    let f = fisher(idx.iter().map(|&i| obs[i].anchor), p, sigma_m, dz_m);
    let covariance = inverse_floored(&f, 1.0 / VAR_CAP_M2);
    let s2 = sigma_m * sigma_m;
    let mut max_w: f64 = 0.0;
    for &i in idx {
        let (h, g) = model(obs[i].anchor, p, dz_m);
        let e = obs[i].range_3d_m - h;
        // Leverage of range i: h_ii = gᵀ (JᵀJ)⁻¹ g = gᵀ cov g / σ².
        let lev = (g.transpose() * covariance * g)[(0, 0)] / s2;
        let redundancy = (1.0 - lev).max(1e-6);
        max_w = max_w.max(e.abs() / (sigma_m * redundancy.sqrt()));
    }
    let chi2 = c / s2;
    if !(p.iter().all(|v| v.is_finite()) && chi2.is_finite()) {
        return None;
    }
    Some(Solution {
        position: p,
        covariance,
        chi2,
        max_w,
    })
}

/// Normalised residual of range `i` at `p` (its 3D range error over σ).
pub fn normalised_residual(o: &RangeObs, p: Vec2, dz_m: f64, sigma_m: f64) -> f64 {
    let (h, _) = model(o.anchor, p, dz_m);
    (o.range_3d_m - h) / sigma_m
}

#[cfg(test)]
mod tests {
    use super::*;

    fn obs(anchor: Vec2, truth: Vec2, bias: f64) -> RangeObs {
        let d = ((truth - anchor).norm_squared() + 0.36).sqrt() + bias;
        RangeObs {
            robot_id: 0,
            anchor,
            range_3d_m: d,
            annulus: Annulus {
                center: anchor,
                r_m: 0.5,
                r_in: 0.0,
                r_out: 1.0,
            },
        }
    }

    #[test]
    fn converges_to_the_truth_from_a_rough_seed() {
        let truth = Vec2::new(0.4, 1.6);
        let anchors = [
            Vec2::new(-0.6, 0.0),
            Vec2::new(0.6, 0.0),
            Vec2::new(0.0, -0.6),
        ];
        let o: Vec<_> = anchors.iter().map(|&a| obs(a, truth, 0.0)).collect();
        let s = gauss_newton(&o, &[0, 1, 2], Vec2::new(1.0, 1.0), 0.6, 0.05).unwrap();
        assert!((s.position - truth).norm() < 1e-7, "{:?}", s.position);
        assert!(s.chi2 < 1e-9 && s.max_w < 1e-3);
        // Mirror seed: the third anchor removes the ambiguity but GN can
        // still land in the mirror's local minimum, with a large χ².
        let m = gauss_newton(&o, &[0, 1, 2], Vec2::new(0.4, -1.6), 0.6, 0.05).unwrap();
        assert!((m.position - truth).norm() < 1e-6 || m.chi2 > 100.0);
    }

    #[test]
    fn a_biased_range_shows_up_in_the_normalised_residual() {
        let truth = Vec2::new(0.4, 1.6);
        let anchors = [
            Vec2::new(-0.6, 0.0),
            Vec2::new(0.6, 0.0),
            Vec2::new(-0.6, -0.8),
            Vec2::new(0.6, -0.8),
        ];
        let mut o: Vec<_> = anchors.iter().map(|&a| obs(a, truth, 0.0)).collect();
        o[2].range_3d_m += 0.5;
        let s = gauss_newton(&o, &[0, 1, 2, 3], truth, 0.6, 0.05).unwrap();
        assert!(s.max_w > 4.0, "w = {}", s.max_w);
        let clean = gauss_newton(&o, &[0, 1, 3], truth, 0.6, 0.05).unwrap();
        assert!((clean.position - truth).norm() < 1e-6);
        assert!(normalised_residual(&o[2], clean.position, 0.6, 0.05) > 9.9);
        assert!(gauss_newton(&o, &[0], truth, 0.6, 0.05).is_none());
        assert!(gauss_newton(&o, &[0, 1], Vec2::new(f64::NAN, 0.0), 0.6, 0.05).is_none());
    }
}
