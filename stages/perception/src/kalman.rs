//! Constant-velocity Kalman filter smoothing the chosen candidate
//! (DESIGN 3.5). State `[p_x, p_y, v_x, v_y]`; white-acceleration process
//! noise of spectral density `q` (m²/s³). Fixed-size matrices: no heap.

use crate::Mat2;
use nalgebra::{Matrix2x4, Matrix4, Vector4};
use tandem_map::Vec2;

#[derive(Clone, Debug, PartialEq)]
pub struct ConstantVelocityKf {
    x: Vector4<f64>,
    p: Matrix4<f64>,
    q: f64,
}

/// Largest variance the filter carries, m² (or m²/s²): keeps a long coast
/// finite.
const VAR_CAP: f64 = 1.0e6;

impl ConstantVelocityKf {
    pub fn new(accel_psd: f64) -> Self {
        Self {
            x: Vector4::zeros(),
            p: Matrix4::identity() * VAR_CAP,
            q: accel_psd,
        }
    }

    /// Restarts at `position` (covariance `r`) with zero velocity of
    /// standard deviation `velocity_std`.
    pub fn reset(&mut self, position: Vec2, r: &Mat2, velocity_std: f64) {
        self.x = Vector4::new(position.x, position.y, 0.0, 0.0);
        self.p = Matrix4::zeros();
        self.p.fixed_view_mut::<2, 2>(0, 0).copy_from(r);
        let vv = velocity_std * velocity_std;
        self.p[(2, 2)] = vv;
        self.p[(3, 3)] = vv;
    }

    /// Propagates by `dt` seconds (eq. of the constant-velocity model).
    pub fn predict(&mut self, dt: f64) {
        if !(dt > 0.0) {
            return;
        }
        let mut f = Matrix4::identity();
        f[(0, 2)] = dt;
        f[(1, 3)] = dt;
        let (q3, q2, q1) = (
            self.q * dt.powi(3) / 3.0,
            self.q * dt * dt / 2.0,
            self.q * dt,
        );
        let qm = Matrix4::new(
            q3, 0.0, q2, 0.0, //
            0.0, q3, 0.0, q2, //
            q2, 0.0, q1, 0.0, //
            0.0, q2, 0.0, q1,
        );
        self.x = f * self.x;
        self.p = f * self.p * f.transpose() + qm;
        self.cap();
    }

    /// Position measurement `z` with covariance `r`. Returns false (and
    /// leaves the state unchanged) when the update would not be finite.
    pub fn update(&mut self, z: Vec2, r: &Mat2) -> bool {
        let h = Matrix2x4::new(1.0, 0.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0);
        let s = h * self.p * h.transpose() + r;
        let Some(s_inv) = s.try_inverse() else {
            return false;
        };
        let k = self.p * h.transpose() * s_inv;
        let innov = z - Vec2::new(self.x[0], self.x[1]);
        let x = self.x + k * innov;
        // Joseph form: stays symmetric positive semi-definite.
        let ikh = Matrix4::identity() - k * h;
        let p = ikh * self.p * ikh.transpose() + k * r * k.transpose();
        if !(x.iter().all(|v| v.is_finite()) && p.iter().all(|v| v.is_finite())) {
            return false;
        }
        self.x = x;
        self.p = (p + p.transpose()) * 0.5;
        self.cap();
        true
    }

    /// Extended-Kalman step with a nonlinear measurement of the position,
    /// `z = h(p) + noise(r)`, linearised at `p_lin` (the prediction, or a
    /// better point: one step of the iterated filter). `model(p)` returns
    /// `h(p)` and its Jacobian. Returns the normalised innovation squared
    /// `νᵀS⁻¹ν` (χ², 2 degrees of freedom), or `None` (state unchanged)
    /// when the update would not be finite.
    pub fn update_nonlinear(
        &mut self,
        z: Vec2,
        p_lin: Vec2,
        model: impl Fn(Vec2) -> (Vec2, Mat2),
        r: &Mat2,
    ) -> Option<f64> {
        let (hz, h_pos) = model(p_lin);
        let mut h = Matrix2x4::zeros();
        h.fixed_view_mut::<2, 2>(0, 0).copy_from(&h_pos);
        let s = h * self.p * h.transpose() + r;
        let s_inv = s.try_inverse()?;
        let k = self.p * h.transpose() * s_inv;
        let innov = z - hz - h_pos * (self.position() - p_lin);
        let x = self.x + k * innov;
        let ikh = Matrix4::identity() - k * h;
        let p = ikh * self.p * ikh.transpose() + k * r * k.transpose();
        let nis = (innov.transpose() * s_inv * innov)[(0, 0)];
        if !(x.iter().all(|v| v.is_finite()) && p.iter().all(|v| v.is_finite()) && nis.is_finite())
        {
            return None;
        }
        self.x = x;
        self.p = (p + p.transpose()) * 0.5;
        self.cap();
        Some(nis)
    }

    /// Scalar measurement of the position along the unit vector `u` only:
    /// `z = uᵀp` with variance `r`. Returns false (state unchanged) when the
    /// update would not be finite.
    pub fn update_along(&mut self, z: Vec2, u: Vec2, r: f64) -> bool {
        let h = nalgebra::RowVector4::new(u.x, u.y, 0.0, 0.0);
        let s = (h * self.p * h.transpose())[(0, 0)] + r;
        if !(s > 0.0 && s.is_finite()) {
            return false;
        }
        let k = self.p * h.transpose() / s;
        let innov = u.dot(&z) - u.dot(&self.position());
        let x = self.x + k * innov;
        let ikh = Matrix4::identity() - k * h;
        let p = ikh * self.p * ikh.transpose() + k * k.transpose() * r;
        if !(x.iter().all(|v| v.is_finite()) && p.iter().all(|v| v.is_finite())) {
            return false;
        }
        self.x = x;
        self.p = (p + p.transpose()) * 0.5;
        self.cap();
        true
    }

    /// Mirrors the state about the line through `a` along the unit `u`
    /// (position, velocity and covariance).
    pub fn reflect(&mut self, a: Vec2, u: Vec2) {
        let s = u * u.transpose() * 2.0 - Mat2::identity();
        let p = s * (self.position() - a) + a;
        let v = s * self.velocity();
        self.x = Vector4::new(p.x, p.y, v.x, v.y);
        let mut t = Matrix4::zeros();
        t.fixed_view_mut::<2, 2>(0, 0).copy_from(&s);
        t.fixed_view_mut::<2, 2>(2, 2).copy_from(&s);
        self.p = t * self.p * t.transpose();
    }

    /// Scales the velocity down to `max_speed` when it is faster (a
    /// person's physical limit); the covariance is kept.
    pub fn limit_speed(&mut self, max_speed: f64) {
        let v = self.velocity();
        let speed = v.norm();
        if speed > max_speed && max_speed > 0.0 {
            let v = v * (max_speed / speed);
            self.x[2] = v.x;
            self.x[3] = v.y;
        }
    }

    /// Sets the velocity; the covariance is kept.
    pub fn set_velocity(&mut self, v: Vec2) {
        self.x[2] = v.x;
        self.x[3] = v.y;
    }

    /// Keeps only the fraction `lambda` of the change of the state since
    /// `before` (the covariance of the full step is kept).
    pub fn shorten_step(&mut self, before: &Self, lambda: f64) {
        self.x = before.x + (self.x - before.x) * lambda;
    }

    /// Stops the constant-velocity extrapolation (used once `Lost`).
    pub fn freeze_velocity(&mut self) {
        self.x[2] = 0.0;
        self.x[3] = 0.0;
    }

    pub fn position(&self) -> Vec2 {
        Vec2::new(self.x[0], self.x[1])
    }

    pub fn velocity(&self) -> Vec2 {
        Vec2::new(self.x[2], self.x[3])
    }

    pub fn position_covariance(&self) -> Mat2 {
        self.p.fixed_view::<2, 2>(0, 0).into_owned()
    }

    fn cap(&mut self) {
        for i in 0..4 {
            if self.p[(i, i)] > VAR_CAP {
                let s = (VAR_CAP / self.p[(i, i)]).sqrt();
                for j in 0..4 {
                    self.p[(i, j)] *= s;
                    self.p[(j, i)] *= s;
                }
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::{Rng, SeedableRng};
    use rand_chacha::ChaCha8Rng;

    #[test]
    fn tracks_a_constant_velocity_walk_and_its_speed() {
        let mut kf = ConstantVelocityKf::new(0.5);
        let r = Mat2::identity() * 0.05f64.powi(2);
        let v = Vec2::new(1.0, -0.5);
        let mut rng = ChaCha8Rng::seed_from_u64(1);
        let noise = rand_distr::Normal::new(0.0, 0.05).unwrap();
        kf.reset(Vec2::zeros(), &r, 1.5);
        for k in 1..=500 {
            let t = k as f64 * 0.02;
            kf.predict(0.02);
            let z = v * t + Vec2::new(rng.sample(noise), rng.sample(noise));
            assert!(kf.update(z, &r));
        }
        assert!(
            (kf.position() - v * 10.0).norm() < 0.05,
            "{:?}",
            kf.position()
        );
        assert!((kf.velocity() - v).norm() < 0.1, "{:?}", kf.velocity());
        assert!(kf.position_covariance()[(0, 0)] < 0.05f64.powi(2));
    }

    #[test]
    fn prediction_widens_the_covariance_and_stays_finite() {
        let mut kf = ConstantVelocityKf::new(1.0);
        kf.reset(Vec2::new(1.0, 2.0), &(Mat2::identity() * 1e-4), 1.0);
        let before = kf.position_covariance().trace();
        kf.predict(0.5);
        assert!(kf.position_covariance().trace() > before);
        for _ in 0..1000 {
            kf.predict(100.0);
        }
        assert!(kf.position_covariance().iter().all(|v| v.is_finite()));
        assert!(kf.position().iter().all(|v| v.is_finite()));
        assert!(!kf.update(Vec2::zeros(), &Mat2::new(f64::NAN, 0.0, 0.0, 1.0)));
        assert!(!kf.update_along(Vec2::zeros(), Vec2::new(1.0, 0.0), f64::NAN));
    }

    #[test]
    fn an_along_line_update_leaves_the_across_coordinate_to_the_prediction() {
        let mut kf = ConstantVelocityKf::new(1.0);
        kf.reset(Vec2::new(1.0, 2.0), &(Mat2::identity() * 0.01), 1.0);
        assert!(kf.update_along(Vec2::new(1.5, -3.0), Vec2::new(1.0, 0.0), 0.01));
        assert!((kf.position().x - 1.25).abs() < 1e-9, "{:?}", kf.position());
        assert!((kf.position().y - 2.0).abs() < 1e-12);
    }
}
