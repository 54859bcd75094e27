//! The particle filter over `x = [p, v]` (paper section 2.2) and its forecast
//! tube (DESIGN section 4).

use crate::motion::{disc_usable, Motion, StepCounts};
use crate::{
    check_buffers, checked_fix, max_eigen, Config, Counters, Fix, FixStatus, ForecastError,
    ForecastInfo, HumanPredictor, MovingDisc, Particle, PredictorError, RejectReason, RestoreError,
    UpdateInfo, UpdateOutcome, Vec2,
};
use nalgebra::Matrix2;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rand_distr::StandardNormal;
use tandem_map::Map;

/// How far `project_free` may search for a free point for a particle, metres.
const MAX_PROJECT_M: f64 = 3.0;

/// The state the jump test compares a new fix against.
#[derive(Clone, Copy, Debug)]
struct GoodState {
    t: f64,
    position: Vec2,
    /// Largest eigenvalue of the weighted position covariance, m².
    var_max: f64,
}

/// Particle filter plus map-aware forecast. Allocation-free after `new`.
#[derive(Clone, Debug)]
pub struct Predictor {
    cfg: Config,
    motion: Motion,
    particles: Vec<Particle>,
    /// Resampling target, swapped with `particles`.
    scratch: Vec<Particle>,
    /// Forecast working set (equally weighted positions and velocities).
    fp: Vec<Vec2>,
    fv: Vec<Vec2>,
    /// Filter randomness; the forecast has its own stream, so forecasting
    /// (or not) never changes what the filter does.
    rng: ChaCha8Rng,
    forecast_rng: ChaCha8Rng,
    /// Time of the particle set; `None` before the first valid fix.
    t: Option<f64>,
    good: Option<GoodState>,
    counters: Counters,
}

impl Predictor {
    pub fn new(cfg: Config, map: Map, seed: u64) -> Result<Self, PredictorError> {
        cfg.validate()?;
        map.validate()?;
        let m = cfg.particles;
        let motion = Motion::new(
            map,
            cfg.human_radius_m,
            cfg.max_speed_mps,
            cfg.avoid_time_s,
            cfg.grid_resolution_m,
        );
        let blank = Particle {
            position: Vec2::zeros(),
            velocity: Vec2::zeros(),
            weight: 1.0 / m as f64,
        };
        Ok(Self {
            motion,
            particles: vec![blank; m],
            scratch: vec![blank; m],
            fp: vec![Vec2::zeros(); m],
            fv: vec![Vec2::zeros(); m],
            rng: ChaCha8Rng::seed_from_u64(seed),
            forecast_rng: ChaCha8Rng::seed_from_u64(seed ^ 0x9e37_79b9_7f4a_7c15),
            t: None,
            good: None,
            counters: Counters::default(),
            cfg,
        })
    }

    pub fn config(&self) -> &Config {
        &self.cfg
    }

    pub fn map(&self) -> &Map {
        self.motion.map()
    }

    /// The weighted particle set at [`Self::t_sim`].
    pub fn particles(&self) -> &[Particle] {
        &self.particles
    }

    /// Time of the particle set, `None` before the first valid fix.
    pub fn t_sim(&self) -> Option<f64> {
        self.t
    }

    /// Weighted mean position and velocity, `None` before the first fix.
    pub fn estimate(&self) -> Option<(Vec2, Vec2)> {
        self.t?;
        let mut p = Vec2::zeros();
        let mut v = Vec2::zeros();
        for q in &self.particles {
            p += q.position * q.weight;
            v += q.velocity * q.weight;
        }
        Some((p, v))
    }

    /// Takes over a particle set exported by another process (its
    /// `particles()` at its `t_sim()`). A set of another size is
    /// resampled to M; particles inside the map are moved out.
    pub fn restore(&mut self, t_sim: f64, particles: &[Particle]) -> Result<(), RestoreError> {
        if !t_sim.is_finite() {
            return Err(RestoreError::BadTime);
        }
        if particles.is_empty() {
            return Err(RestoreError::Empty);
        }
        let mut total = 0.0;
        for (i, q) in particles.iter().enumerate() {
            let finite = q
                .position
                .iter()
                .chain(q.velocity.iter())
                .all(|v| v.is_finite());
            if !finite || !q.weight.is_finite() || q.weight < 0.0 {
                return Err(RestoreError::BadParticle(i));
            }
            total += q.weight;
        }
        if total <= 0.0 {
            return Err(RestoreError::ZeroWeight);
        }
        let m = self.cfg.particles;
        // Systematic selection from the given set into the scratch buffer.
        let step = total / m as f64;
        let mut u = self.rng.random::<f64>() * step;
        let mut j = 0;
        let mut cum = particles[0].weight;
        for k in 0..m {
            while u > cum && j + 1 < particles.len() {
                j += 1;
                cum += particles[j].weight;
            }
            let src = particles[j];
            let position = self
                .motion
                .project_free(src.position, MAX_PROJECT_M)
                .ok_or(RestoreError::NoFreeState(j))?;
            self.scratch[k] = Particle {
                position,
                velocity: cap(src.velocity, self.cfg.max_speed_mps),
                weight: 1.0 / m as f64,
            };
            u += step;
        }
        std::mem::swap(&mut self.particles, &mut self.scratch);
        self.t = Some(t_sim);
        self.good = Some(self.good_state(t_sim));
        Ok(())
    }

    fn reject(&mut self, reason: RejectReason) -> UpdateInfo {
        match reason {
            RejectReason::NotFinite => self.counters.rejected_not_finite += 1,
            RejectReason::BadCovariance => self.counters.rejected_bad_cov += 1,
            RejectReason::Jump => self.counters.rejected_jump += 1,
            RejectReason::TimeWentBack => self.counters.rejected_time += 1,
        }
        UpdateInfo {
            outcome: UpdateOutcome::Rejected(reason),
            ess: self.ess(),
            resampled: false,
        }
    }

    fn ess(&self) -> f64 {
        let s: f64 = self.particles.iter().map(|q| q.weight * q.weight).sum();
        if s > 0.0 {
            1.0 / s
        } else {
            0.0
        }
    }

    /// Draws every particle around the fix: positions from its covariance
    /// (moved out of the map), velocities around its velocity.
    fn initialise(&mut self, t_sim: f64, fix: &Fix, s: &Matrix2<f64>) -> bool {
        let Some(l) = s.cholesky().map(|c| c.l()) else {
            return false;
        };
        let v0 = cap(fix.velocity, self.cfg.max_speed_mps);
        let w = 1.0 / self.cfg.particles as f64;
        let sv = self.cfg.init_velocity_std_mps;
        for k in 0..self.particles.len() {
            let n = Vec2::new(
                self.rng.sample(StandardNormal),
                self.rng.sample(StandardNormal),
            );
            let nv = Vec2::new(
                self.rng.sample(StandardNormal),
                self.rng.sample(StandardNormal),
            );
            let raw = fix.position + l * n;
            let Some(position) = self.motion.project_free(raw, MAX_PROJECT_M) else {
                return false;
            };
            self.particles[k] = Particle {
                position,
                velocity: cap(v0 + nv * sv, self.cfg.max_speed_mps),
                weight: w,
            };
        }
        self.t = Some(t_sim);
        true
    }

    /// Propagates the particle set to `t_sim` through the motion model with
    /// the filter's noise (eq. 3).
    fn predict(&mut self, t_sim: f64) {
        let Some(t0) = self.t else {
            return;
        };
        let dt = (t_sim - t0).min(self.cfg.max_predict_s);
        if dt > 0.0 {
            let n_steps = (dt / self.cfg.dt_s).ceil().max(1.0) as usize;
            let h = dt / n_steps as f64;
            let sub = self.motion.substeps(h);
            let mut counts = StepCounts::default();
            for q in self.particles.iter_mut() {
                for _ in 0..n_steps {
                    self.motion.advance(
                        &mut q.position,
                        &mut q.velocity,
                        h,
                        sub,
                        self.cfg.velocity_noise,
                        &mut self.rng,
                        &[],
                        0.0,
                        &mut counts,
                    );
                }
            }
        }
        self.t = Some(t_sim.max(t0));
    }

    fn good_state(&self, t: f64) -> GoodState {
        let (mut mx, mut my) = (0.0, 0.0);
        for q in &self.particles {
            mx += q.weight * q.position.x;
            my += q.weight * q.position.y;
        }
        let (mut xx, mut xy, mut yy) = (0.0, 0.0, 0.0);
        for q in &self.particles {
            let (dx, dy) = (q.position.x - mx, q.position.y - my);
            xx += q.weight * dx * dx;
            xy += q.weight * dx * dy;
            yy += q.weight * dy * dy;
        }
        GoodState {
            t,
            position: Vec2::new(mx, my),
            var_max: max_eigen(xx, xy, yy),
        }
    }

    /// Systematic resampling (low variance, O(M)) into `scratch`.
    fn resample(&mut self) {
        let m = self.particles.len();
        let step = 1.0 / m as f64;
        let mut u = self.rng.random::<f64>() * step;
        let mut j = 0;
        let mut cum = self.particles[0].weight;
        for k in 0..m {
            while u > cum && j + 1 < m {
                j += 1;
                cum += self.particles[j].weight;
            }
            self.scratch[k] = Particle {
                weight: step,
                ..self.particles[j]
            };
            u += step;
        }
        std::mem::swap(&mut self.particles, &mut self.scratch);
        self.counters.resamples += 1;
    }

    /// One forecast step of the working set: antithetic pairs
    /// `(i, distinct + i)`, then the unpaired particle of an odd M.
    #[allow(clippy::too_many_arguments)]
    fn propagate(
        &mut self,
        pairs: usize,
        distinct: usize,
        dt: f64,
        sub: usize,
        noise: f64,
        moving: &[MovingDisc],
        t_rel: f64,
        counts: &mut StepCounts,
    ) {
        let (p_lo, p_hi) = self.fp.split_at_mut(distinct);
        let (v_lo, v_hi) = self.fv.split_at_mut(distinct);
        for i in 0..pairs {
            self.motion.advance_pair(
                (&mut p_lo[i], &mut v_lo[i]),
                (&mut p_hi[i], &mut v_hi[i]),
                dt,
                sub,
                noise,
                &mut self.forecast_rng,
                moving,
                t_rel,
                counts,
            );
        }
        for i in pairs..distinct {
            self.motion.advance(
                &mut p_lo[i],
                &mut v_lo[i],
                dt,
                sub,
                noise,
                &mut self.forecast_rng,
                moving,
                t_rel,
                counts,
            );
        }
    }

    fn accept_fix(&mut self, t_sim: f64, fix: &Fix, s: &Matrix2<f64>) -> UpdateInfo {
        self.predict(t_sim);
        let Some(s_inv) = s.try_inverse() else {
            return self.reject(RejectReason::BadCovariance);
        };
        // Gaussian likelihood of the fix, in log space relative to the best
        // particle so the weights never underflow.
        let z = fix.position;
        let mut d2_min = f64::INFINITY;
        for q in self.particles.iter() {
            let e = z - q.position;
            let d2 = (e.transpose() * s_inv * e)[0];
            d2_min = d2_min.min(d2);
        }
        if !(d2_min <= self.cfg.reinit_mahalanobis_sq) {
            if !self.initialise(t_sim, fix, s) {
                return self.reject(RejectReason::NotFinite);
            }
            self.counters.reinitialised += 1;
            self.counters.accepted += 1;
            self.good = Some(self.good_state(t_sim));
            return UpdateInfo {
                outcome: UpdateOutcome::Reinitialised,
                ess: self.ess(),
                resampled: false,
            };
        }
        let mut total = 0.0;
        for q in self.particles.iter_mut() {
            let e = z - q.position;
            let d2 = (e.transpose() * s_inv * e)[0];
            q.weight *= (-0.5 * (d2 - d2_min)).exp();
            total += q.weight;
        }
        if total > 0.0 && total.is_finite() {
            for q in self.particles.iter_mut() {
                q.weight /= total;
            }
        } else {
            let w = 1.0 / self.particles.len() as f64;
            for q in self.particles.iter_mut() {
                q.weight = w;
            }
        }
        let ess = self.ess();
        let resampled = ess < self.cfg.resample_ess_fraction * self.particles.len() as f64;
        if resampled {
            self.resample();
        }
        self.counters.accepted += 1;
        self.good = Some(self.good_state(t_sim));
        UpdateInfo {
            outcome: UpdateOutcome::Updated,
            ess,
            resampled,
        }
    }
}

fn cap(v: Vec2, max: f64) -> Vec2 {
    let n = v.norm();
    if n > max {
        v * (max / n)
    } else {
        v
    }
}

impl HumanPredictor for Predictor {
    fn update(&mut self, t_sim: f64, fix: &Fix) -> UpdateInfo {
        if !t_sim.is_finite() {
            return self.reject(RejectReason::NotFinite);
        }
        if let Some(t0) = self.t {
            if t_sim < t0 - 1e-9 {
                return self.reject(RejectReason::TimeWentBack);
            }
        }
        if fix.status != FixStatus::Ok {
            if self.t.is_none() {
                return UpdateInfo {
                    outcome: UpdateOutcome::Ignored,
                    ess: 0.0,
                    resampled: false,
                };
            }
            // No measurement: predict only.
            self.predict(t_sim);
            self.counters.predicted_only += 1;
            return UpdateInfo {
                outcome: UpdateOutcome::Predicted,
                ess: self.ess(),
                resampled: false,
            };
        }
        let s = match checked_fix(fix, self.cfg.min_fix_std_m) {
            Ok(s) => s,
            Err(reason) => return self.reject(reason),
        };
        let Some(good) = self.good else {
            if !self.initialise(t_sim, fix, &s) {
                return self.reject(RejectReason::NotFinite);
            }
            self.counters.initialised += 1;
            self.counters.accepted += 1;
            self.good = Some(self.good_state(t_sim));
            return UpdateInfo {
                outcome: UpdateOutcome::Initialised,
                ess: self.ess(),
                resampled: false,
            };
        };
        // A person cannot move faster than `max_jump_speed_mps`; allow for
        // the fix's and the state's uncertainty.
        let elapsed = (t_sim - good.t).max(0.0);
        let s_max = max_eigen(s[(0, 0)], s[(0, 1)], s[(1, 1)]);
        let allowed = self.cfg.max_jump_speed_mps * elapsed
            + self.cfg.jump_sigmas * (s_max.sqrt() + good.var_max.sqrt());
        if (fix.position - good.position).norm() > allowed {
            return self.reject(RejectReason::Jump);
        }
        self.accept_fix(t_sim, fix, &s)
    }

    fn forecast_into(
        &mut self,
        t_sim: f64,
        moving: &[MovingDisc],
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
        // An equally weighted copy of the posterior (systematic selection),
        // since the planner averages the tube with weight 1/M (eq. 7). The
        // first `m - pairs` slots get distinct draws; the last `pairs` slots
        // repeat the first ones and take the opposite noise (antithetic).
        let pairs = m / 2;
        let distinct = m - pairs;
        let step = 1.0 / distinct as f64;
        let mut u = self.forecast_rng.random::<f64>() * step;
        let mut j = 0;
        let mut cum = self.particles[0].weight;
        for k in 0..distinct {
            while u > cum && j + 1 < m {
                j += 1;
                cum += self.particles[j].weight;
            }
            self.fp[k] = self.particles[j].position;
            self.fv[k] = self.particles[j].velocity;
            u += step;
        }
        for k in 0..pairs {
            self.fp[distinct + k] = self.fp[k];
            self.fv[distinct + k] = self.fv[k];
        }
        let mut counts = StepCounts::default();
        let noise = self.cfg.forecast_velocity_noise;
        // Bring the set from the filter's time to t_sim (a forecast asked
        // for a little after the last fix). Moving discs are given at t_sim,
        // so they are not applied to this lead-in.
        let lead = (t_sim - t0).clamp(0.0, self.cfg.max_predict_s);
        if lead > 1e-9 {
            let sub = self.motion.substeps(lead);
            self.propagate(pairs, distinct, lead, sub, noise, &[], 0.0, &mut counts);
        }
        let ignored_moving = moving.iter().filter(|d| !disc_usable(d)).count() as u32;
        let sub = self.motion.substeps(dt);
        // Reference point for the moments, against cancellation.
        let origin = self.fp[0];
        for k in 0..h {
            self.propagate(
                pairs,
                distinct,
                dt,
                sub,
                noise,
                moving,
                k as f64 * dt,
                &mut counts,
            );
            let row = &mut tube[k * m..(k + 1) * m];
            let (mut sx, mut sy, mut sxx, mut sxy, mut syy) = (0.0, 0.0, 0.0, 0.0, 0.0);
            for (out, p) in row.iter_mut().zip(&self.fp) {
                *out = [p.x as f32, p.y as f32];
                let (dx, dy) = (p.x - origin.x, p.y - origin.y);
                sx += dx;
                sy += dy;
                sxx += dx * dx;
                sxy += dx * dy;
                syy += dy * dy;
            }
            let n = m as f64;
            let (mx, my) = (sx / n, sy / n);
            mean[k] = [(origin.x + mx) as f32, (origin.y + my) as f32];
            cov[k] = [
                (sxx / n - mx * mx).max(0.0) as f32,
                (sxy / n - mx * my) as f32,
                (syy / n - my * my).max(0.0) as f32,
            ];
        }
        Ok(ForecastInfo {
            m,
            h,
            dt_s: dt,
            t_sim: t0.max(t_sim),
            slid: counts.slid,
            pushed: counts.pushed,
            unresolved: counts.unresolved,
            ignored_moving,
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
