//! Snapshot Cramér–Rao bound of the range geometry, so a bench can report
//! how far an estimator is from the best any unbiased one could do.

use crate::Mat2;
use tandem_map::Vec2;

/// Largest bound reported, metres: with all anchors and the point on one
/// line the information across it is zero and the bound infinite.
pub const CRB_CAP_M: f64 = 1.0e3;

/// Fisher information of the 2D position from 3D ranges of standard
/// deviation `sigma_m`: `Σ g gᵀ / σ²` with `g = (p − a) / √(|p − a|² + Δz²)`,
/// the gradient of the 3D range. (`|g| = r/d`: the brief's unit vectors
/// anchor → point, shortened by the projection's stretch of the noise.)
pub fn fisher(anchors: impl IntoIterator<Item = Vec2>, p: Vec2, sigma_m: f64, dz_m: f64) -> Mat2 {
    let mut f = Mat2::zeros();
    for a in anchors {
        let rel = p - a;
        let h = (rel.norm_squared() + dz_m * dz_m).sqrt().max(1e-9);
        let g = rel / h;
        f += g * g.transpose();
    }
    f / (sigma_m * sigma_m)
}

/// Eigenvalues `l1 >= l2` of a symmetric 2×2 matrix and the unit
/// eigenvector of `l1`.
pub fn sym_eigen(m: &Mat2) -> (f64, f64, Vec2) {
    let (a, b, c) = (m[(0, 0)], 0.5 * (m[(0, 1)] + m[(1, 0)]), m[(1, 1)]);
    let half_tr = 0.5 * (a + c);
    let disc = (0.25 * (a - c) * (a - c) + b * b).sqrt();
    let (l1, l2) = (half_tr + disc, half_tr - disc);
    let v1 = if b.abs() > 1e-300 {
        Vec2::new(l1 - c, b).normalize()
    } else if a >= c {
        Vec2::new(1.0, 0.0)
    } else {
        Vec2::new(0.0, 1.0)
    };
    (l1, l2, v1)
}

/// Inverse of a symmetric positive semi-definite 2×2 matrix whose
/// eigenvalues are floored at `min_eig` first, so the result is finite.
pub fn inverse_floored(m: &Mat2, min_eig: f64) -> Mat2 {
    let (l1, l2, v1) = sym_eigen(m);
    let v2 = Vec2::new(-v1.y, v1.x);
    let floor = |l: f64| {
        if l.is_finite() {
            l.max(min_eig)
        } else {
            min_eig
        }
    };
    v1 * v1.transpose() / floor(l1) + v2 * v2.transpose() / floor(l2)
}

/// `sqrt(trace(F⁻¹))`: the snapshot bound on the 2D position error (metres)
/// at `p`, capped at [`CRB_CAP_M`].
pub fn snapshot_crb(
    anchors: impl IntoIterator<Item = Vec2>,
    p: Vec2,
    sigma_m: f64,
    dz_m: f64,
) -> f64 {
    let f = fisher(anchors, p, sigma_m, dz_m);
    let cov = inverse_floored(&f, 1.0 / (CRB_CAP_M * CRB_CAP_M));
    let crb = cov.trace().max(0.0).sqrt();
    if crb.is_finite() {
        crb.min(CRB_CAP_M)
    } else {
        CRB_CAP_M
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn bound_of_a_right_angle_geometry_is_sigma_times_root_two() {
        // Two anchors seen at a right angle, no height: F = I / σ².
        let p = Vec2::zeros();
        let anchors = [Vec2::new(3.0, 0.0), Vec2::new(0.0, 3.0)];
        let crb = snapshot_crb(anchors, p, 0.05, 0.0);
        assert!((crb - 0.05 * 2f64.sqrt()).abs() < 1e-12);
        // The height difference weakens each range by r/d = 3/√(9 + 0.36).
        let with_dz = snapshot_crb(anchors, p, 0.05, 0.6);
        assert!((with_dz - crb * (9.36f64).sqrt() / 3.0).abs() < 1e-12);
    }

    #[test]
    fn collinear_geometry_is_capped_not_infinite() {
        let anchors = [Vec2::new(-0.6, 0.0), Vec2::new(0.6, 0.0)];
        let crb = snapshot_crb(anchors, Vec2::new(3.0, 0.0), 0.05, 0.6);
        assert!(crb.is_finite() && crb <= CRB_CAP_M && crb > 10.0);
        let shallow = snapshot_crb(anchors, Vec2::new(0.0, 4.0), 0.05, 0.6);
        let good = snapshot_crb(anchors, Vec2::new(0.0, 1.0), 0.05, 0.6);
        assert!(shallow > good);
    }

    #[test]
    fn floored_inverse_matches_the_true_inverse_when_well_conditioned() {
        let m = Mat2::new(4.0, 1.0, 1.0, 3.0);
        let inv = inverse_floored(&m, 1e-9);
        assert!((inv - m.try_inverse().unwrap()).abs().max() < 1e-12);
        let singular = Mat2::new(1.0, 1.0, 1.0, 1.0);
        let inv = inverse_floored(&singular, 1e-6);
        assert!(inv.iter().all(|v| v.is_finite()));
        assert!(inv.trace() > 1e5);
    }
}
