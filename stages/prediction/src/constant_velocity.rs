//! The constant-velocity baseline (DESIGN section 4; the baseline MPC's
//! prediction, section 5): a Kalman filter with a white-noise-acceleration
//! model over the same fixes, forecast by straight-line extrapolation.
//!
//! Output form is the particle filter's: the tube has M columns, all at the
//! mean (zero spread: the deterministic baseline has no particle cloud),
//! and `cov` carries the Kalman covariance propagated along the line with
//! `forecast_velocity_noise`, so a Gaussian constant-velocity forecast can
//! be scored for coverage too. It ignores the map and moving obstacles.

use crate::{
    check_buffers, checked_fix, max_eigen, Config, ConfigError, Counters, Fix, FixStatus,
    ForecastError, ForecastInfo, HumanPredictor, MovingDisc, RejectReason, UpdateInfo,
    UpdateOutcome, Vec2,
};
use nalgebra::{Matrix2, Matrix2x4, Matrix4, Vector4};

/// The baseline has no map: a fix with a coordinate beyond this is absurd
/// and rejected (`RejectReason::OutsideMap`), metres.
pub const CV_MAX_COORDINATE_M: f64 = 1e6;

#[derive(Clone, Debug)]
pub struct ConstantVelocity {
    cfg: Config,
    /// `[px, py, vx, vy]`.
    x: Vector4<f64>,
    p: Matrix4<f64>,
    t: Option<f64>,
    /// Time, position and largest position variance of the last good
    /// state, for the jump test.
    t_good: f64,
    good_position: Vec2,
    good_var_max: f64,
    counters: Counters,
}

/// Process noise of a velocity random walk of intensity `q²` over `dt`.
fn process_noise(q: f64, dt: f64) -> Matrix4<f64> {
    let q2 = q * q;
    let (a, b, c) = (q2 * dt * dt * dt / 3.0, q2 * dt * dt / 2.0, q2 * dt);
    Matrix4::new(
        a, 0.0, b, 0.0, 0.0, a, 0.0, b, b, 0.0, c, 0.0, 0.0, b, 0.0, c,
    )
}

fn transition(dt: f64) -> Matrix4<f64> {
    Matrix4::new(
        1.0, 0.0, dt, 0.0, 0.0, 1.0, 0.0, dt, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 0.0, 1.0,
    )
}

impl ConstantVelocity {
    pub fn new(cfg: Config) -> Result<Self, ConfigError> {
        cfg.validate()?;
        Ok(Self {
            cfg,
            x: Vector4::zeros(),
            p: Matrix4::identity(),
            t: None,
            t_good: 0.0,
            good_position: Vec2::zeros(),
            good_var_max: 0.0,
            counters: Counters::default(),
        })
    }

    /// Position and velocity estimate, `None` before the first fix.
    pub fn estimate(&self) -> Option<(Vec2, Vec2)> {
        self.t?;
        Some((
            Vec2::new(self.x[0], self.x[1]),
            Vec2::new(self.x[2], self.x[3]),
        ))
    }

    fn predict(&mut self, t_sim: f64) {
        let Some(t0) = self.t else {
            return;
        };
        let dt = (t_sim - t0).min(self.cfg.max_predict_s);
        if dt > 0.0 {
            let f = transition(dt);
            self.x = f * self.x;
            self.p = f * self.p * f.transpose() + process_noise(self.cfg.velocity_noise, dt);
        }
        self.t = Some(t_sim.max(t0));
    }

    fn reject(&mut self, reason: RejectReason) -> UpdateInfo {
        match reason {
            RejectReason::NotFinite => self.counters.rejected_not_finite += 1,
            RejectReason::BadCovariance => self.counters.rejected_bad_cov += 1,
            RejectReason::Jump => self.counters.rejected_jump += 1,
            RejectReason::TimeWentBack => self.counters.rejected_time += 1,
            RejectReason::OutsideMap => self.counters.rejected_outside_map += 1,
        }
        UpdateInfo {
            outcome: UpdateOutcome::Rejected(reason),
            ess: 0.0,
            resampled: false,
        }
    }

    fn initialise(&mut self, t_sim: f64, fix: &Fix, s: &Matrix2<f64>) {
        let n = fix.velocity.norm();
        let v = if n > self.cfg.max_speed_mps {
            fix.velocity * (self.cfg.max_speed_mps / n)
        } else {
            fix.velocity
        };
        self.x = Vector4::new(fix.position.x, fix.position.y, v.x, v.y);
        let sv = self.cfg.init_velocity_std_mps.powi(2);
        self.p = Matrix4::zeros();
        self.p.fixed_view_mut::<2, 2>(0, 0).copy_from(s);
        self.p[(2, 2)] = sv;
        self.p[(3, 3)] = sv;
        self.t = Some(t_sim);
        self.mark_good(t_sim);
    }

    fn mark_good(&mut self, t_sim: f64) {
        self.t_good = t_sim;
        self.good_position = Vec2::new(self.x[0], self.x[1]);
        self.good_var_max = max_eigen(self.p[(0, 0)], self.p[(0, 1)], self.p[(1, 1)]);
    }
}

impl HumanPredictor for ConstantVelocity {
    fn update(&mut self, t_sim: f64, fix: &Fix) -> UpdateInfo {
        if !t_sim.is_finite() {
            return self.reject(RejectReason::NotFinite);
        }
        if let Some(t0) = self.t {
            if t_sim < t0 - 1e-9 {
                return self.reject(RejectReason::TimeWentBack);
            }
        }
        let info = |outcome| UpdateInfo {
            outcome,
            ess: 0.0,
            resampled: false,
        };
        if fix.status != FixStatus::Ok {
            if self.t.is_none() {
                return info(UpdateOutcome::Ignored);
            }
            self.predict(t_sim);
            self.counters.predicted_only += 1;
            return info(UpdateOutcome::Predicted);
        }
        let s = match checked_fix(fix, self.cfg.min_fix_std_m) {
            Ok(s) => s,
            Err(reason) => return self.reject(reason),
        };
        // No map here: bound the coordinates so the f32 outputs stay finite.
        if fix.position.amax() > CV_MAX_COORDINATE_M {
            return self.reject(RejectReason::OutsideMap);
        }
        if self.t.is_none() {
            self.initialise(t_sim, fix, &s);
            self.counters.initialised += 1;
            self.counters.accepted += 1;
            return info(UpdateOutcome::Initialised);
        }
        let elapsed = (t_sim - self.t_good).max(0.0);
        let s_max = max_eigen(s[(0, 0)], s[(0, 1)], s[(1, 1)]);
        let allowed = self.cfg.max_jump_speed_mps * elapsed
            + self.cfg.jump_sigmas * (s_max.sqrt() + self.good_var_max.sqrt());
        if (fix.position - self.good_position).norm() > allowed {
            return self.reject(RejectReason::Jump);
        }
        self.predict(t_sim);
        let h = Matrix2x4::new(1.0, 0.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0);
        let innovation = fix.position - h * self.x;
        let cov = h * self.p * h.transpose() + s;
        let Some(cov_inv) = cov.try_inverse() else {
            return self.reject(RejectReason::BadCovariance);
        };
        let d2 = (innovation.transpose() * cov_inv * innovation)[0];
        if d2.is_nan() || d2 > self.cfg.reinit_mahalanobis_sq {
            self.initialise(t_sim, fix, &s);
            self.counters.reinitialised += 1;
            self.counters.accepted += 1;
            return info(UpdateOutcome::Reinitialised);
        }
        let gain = self.p * h.transpose() * cov_inv;
        self.x += gain * innovation;
        // Joseph form keeps P symmetric positive semi-definite.
        let a = Matrix4::identity() - gain * h;
        self.p = a * self.p * a.transpose() + gain * s * gain.transpose();
        self.mark_good(t_sim);
        self.counters.accepted += 1;
        info(UpdateOutcome::Updated)
    }

    fn forecast_into(
        &mut self,
        t_sim: f64,
        _moving: &[MovingDisc],
        tube: &mut [[f32; 2]],
        mean: &mut [[f32; 2]],
        cov: &mut [[f32; 3]],
    ) -> Result<ForecastInfo, ForecastError> {
        let (m, h, dt) = (self.cfg.particles, self.cfg.horizon, self.cfg.dt_s);
        check_buffers(h, m, tube, mean, cov)?;
        if !t_sim.is_finite() {
            return Err(ForecastError::BadTime);
        }
        let t0 = self.t.ok_or(ForecastError::NotInitialised)?;
        let lead = (t_sim - t0).clamp(0.0, self.cfg.max_predict_s);
        let q = self.cfg.forecast_velocity_noise;
        for k in 0..h {
            let tau = lead + (k + 1) as f64 * dt;
            let f = transition(tau);
            let x = f * self.x;
            let p = f * self.p * f.transpose() + process_noise(q, tau);
            let c = [x[0] as f32, x[1] as f32];
            mean[k] = c;
            cov[k] = [p[(0, 0)] as f32, p[(0, 1)] as f32, p[(1, 1)] as f32];
            tube[k * m..(k + 1) * m].fill(c);
        }
        Ok(ForecastInfo {
            m,
            h,
            dt_s: dt,
            t_sim: t0.max(t_sim),
            slid: 0,
            pushed: 0,
            unresolved: 0,
            ignored_moving: 0,
        })
    }

    fn particles_per_step(&self) -> usize {
        self.cfg.particles
    }

    fn horizon(&self) -> usize {
        self.cfg.horizon
    }

    fn counters(&self) -> &Counters {
        &self.counters
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn fix(p: Vec2) -> Fix {
        Fix {
            position: p,
            velocity: Vec2::new(1.0, 0.5),
            cov: [[0.0025, 0.0], [0.0, 0.0025]],
            status: FixStatus::Ok,
        }
    }

    #[test]
    fn exact_line_is_extrapolated_with_zero_spread_in_the_tube() {
        let mut cv = ConstantVelocity::new(Config::default()).unwrap();
        let v = Vec2::new(1.0, 0.5);
        let mut t = 0.0;
        for i in 0..200 {
            t = i as f64 * 0.02;
            cv.update(t, &fix(v * t));
        }
        let (m, h) = (256, 20);
        let mut tube = vec![[0.0f32; 2]; m * h];
        let mut mean = vec![[0.0f32; 2]; h];
        let mut cov = vec![[0.0f32; 3]; h];
        let info = cv
            .forecast_into(t, &[], &mut tube, &mut mean, &mut cov)
            .unwrap();
        assert_eq!((info.m, info.h), (256, 20));
        for k in 0..h {
            let want = v * (t + (k + 1) as f64 * 0.1);
            assert!(
                ((mean[k][0] as f64) - want.x).abs() < 1e-3
                    && ((mean[k][1] as f64) - want.y).abs() < 1e-3
            );
            assert!(tube[k * m..(k + 1) * m].iter().all(|p| *p == mean[k]));
            if k > 0 {
                assert!(cov[k][0] > cov[k - 1][0] && cov[k][2] > cov[k - 1][2]);
            }
        }
    }

    #[test]
    fn rejects_nan_and_jumps_and_predicts_when_lost() {
        let mut cv = ConstantVelocity::new(Config::default()).unwrap();
        assert_eq!(
            cv.update(0.0, &fix(Vec2::zeros())).outcome,
            UpdateOutcome::Initialised
        );
        let before = cv.estimate().unwrap();
        let nan = fix(Vec2::new(f64::NAN, 0.0));
        assert_eq!(
            cv.update(0.02, &nan).outcome,
            UpdateOutcome::Rejected(RejectReason::NotFinite)
        );
        assert_eq!(
            cv.update(0.02, &fix(Vec2::new(2.0, 0.0))).outcome,
            UpdateOutcome::Rejected(RejectReason::Jump)
        );
        assert_eq!(cv.estimate().unwrap(), before);
        let lost = Fix {
            status: FixStatus::Lost,
            ..nan
        };
        assert_eq!(cv.update(1.0, &lost).outcome, UpdateOutcome::Predicted);
        let (p, _) = cv.estimate().unwrap();
        assert!((p - Vec2::new(1.0, 0.5)).norm() < 1e-9, "coasted to {p:?}");
        assert_eq!(cv.counters().rejected_jump, 1);
        assert_eq!(
            cv.update(1.1, &fix(Vec2::new(0.0, 1e300))).outcome,
            UpdateOutcome::Rejected(RejectReason::OutsideMap)
        );
        assert_eq!(cv.counters().rejected_not_finite, 1);
    }
}
