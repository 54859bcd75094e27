//! The particle filter over `x = [p, v]` (paper section 2.2) and its forecast
//! tube (DESIGN section 4).

use crate::motion::{disc_usable, Mode, Motion, StepCounts, NO_CELL};
use crate::{
    check_buffers, checked_fix, max_eigen, Config, Counters, Fix, FixStatus, ForecastError,
    ForecastInfo, HumanPredictor, MovingDisc, Particle, PredictorError, RejectReason, RestoreError,
    UpdateInfo, UpdateOutcome, Vec2,
};
use nalgebra::{Matrix2, Matrix4, Vector4};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rand_distr::StandardNormal;
use tandem_map::Map;

/// A forecast particle steers on one step in this many (see `propagate`).
const STEER_EVERY: usize = 4;
/// Bandwidth `h` of the regularisation kernel after resampling (see
/// `resample`); 0.4–1.0 scored alike on the tuning seeds.
const REGULARISE_H: f64 = 0.7;
/// A start course passing the inflated map closer than this counts as
/// running into it (steering gate in `forecast_into`), metres.
const INTENT_MARGIN_M: f64 = 0.05;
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
    /// Per forecast particle: whether its course at the start of the
    /// forecast runs into the map (only those steer).
    gate: Vec<bool>,
    /// Per forecast particle: its grid cell after the last step (a cache
    /// of `Motion::step`), or `NO_CELL`.
    cells: Vec<u32>,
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
            gate: vec![true; m],
            cells: vec![NO_CELL; m],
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
            RejectReason::OutsideMap => self.counters.rejected_outside_map += 1,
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
                        // The filter slides but does not steer: at 50 Hz the fixes
                        // pin the state, and steering on the prior biased it.
                        Mode::Slide,
                        &mut NO_CELL.clone(),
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

    /// Systematic resampling (low variance, O(M)) into `scratch`, then
    /// regularised: every copy is moved by the Liu–West shrinkage kernel
    /// `x' = a x + (1 - a) x̄ + N(0, h² Σ)`, `a = sqrt(1 - h²)`, with `x̄`, `Σ`
    /// the weighted mean and covariance of `[p, v]` before resampling. The
    /// kernel keeps the mean and covariance, but the copies of one particle
    /// no longer share its velocity: without it 256 particles ran out of
    /// velocities in the tail of the posterior in every turn and lagged
    /// behind the turn (slalom ADE 7 % above the Kalman baseline's, 3 % with
    /// it; tuned on seeds 0..40). A jittered position inside the inflated
    /// map keeps the copy's own position.
    fn resample(&mut self) {
        let m = self.particles.len();
        let (mut mean, mut cov) = (Vector4::zeros(), Matrix4::zeros());
        for q in &self.particles {
            mean += state(q) * q.weight;
        }
        for q in &self.particles {
            let d = state(q) - mean;
            cov += d * d.transpose() * q.weight;
        }
        let h2 = REGULARISE_H * REGULARISE_H;
        let kernel = (cov * h2 + Matrix4::identity() * 1e-12)
            .cholesky()
            .map(|c| c.l());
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
        if let Some(l) = kernel {
            let a = (1.0 - h2).sqrt();
            let pull = mean * (1.0 - a);
            for q in self.scratch.iter_mut() {
                let n = Vector4::from_fn(|_, _| self.rng.sample::<f64, _>(StandardNormal));
                let y = state(q) * a + pull + l * n;
                let position = Vec2::new(y[0], y[1]);
                if self.motion.is_free(position) {
                    q.position = position;
                }
                q.velocity = cap(Vec2::new(y[2], y[3]), self.cfg.max_speed_mps);
            }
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
        step_index: usize,
        counts: &mut StepCounts,
    ) {
        let (p_lo, p_hi) = self.fp.split_at_mut(distinct);
        let (v_lo, v_hi) = self.fv.split_at_mut(distinct);
        let (c_lo, c_hi) = self.cells.split_at_mut(distinct);
        for i in 0..pairs {
            // Steering casts a ray, the costliest part of a step: each
            // particle steers every `STEER_EVERY` steps, staggered.
            let steering = (i + step_index).is_multiple_of(STEER_EVERY) && self.gate[i];
            let mode = if steering { Mode::Steer } else { Mode::Walk };
            self.motion.advance_pair(
                (&mut p_lo[i], &mut v_lo[i], &mut c_lo[i]),
                (&mut p_hi[i], &mut v_hi[i], &mut c_hi[i]),
                dt,
                sub,
                noise,
                &mut self.forecast_rng,
                moving,
                t_rel,
                mode,
                counts,
            );
        }
        for i in pairs..distinct {
            let steering = (i + step_index).is_multiple_of(STEER_EVERY) && self.gate[i];
            let mode = if steering { Mode::Steer } else { Mode::Walk };
            self.motion.advance(
                &mut p_lo[i],
                &mut v_lo[i],
                dt,
                sub,
                noise,
                &mut self.forecast_rng,
                moving,
                t_rel,
                mode,
                &mut c_lo[i],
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
        if d2_min.is_nan() || d2_min > self.cfg.reinit_mahalanobis_sq {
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

    /// The forecast's particle set: an equally weighted copy of the
    /// posterior (systematic selection), since the planner averages the
    /// tube with weight 1/M (eq. 7). The first `m - pairs` slots get
    /// distinct draws; the last `pairs` slots repeat the first ones and
    /// take the opposite noise (antithetic). Returns `(pairs, distinct)`.
    fn draw_forecast_set(&mut self) -> (usize, usize) {
        let m = self.cfg.particles;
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
        (pairs, distinct)
    }

    /// Which particles steer (`gate`): those whose course, as they start,
    /// runs into the map within `look` seconds. A particle heading past an
    /// obstacle does not steer away from it when the noise later turns it
    /// towards it (it still slides and wraps). Without this gate the
    /// tube's mean was pushed off the line of walkers passing obstacles
    /// closely (slalom ADE +3 % vs +1 %). Antithetic twins share the gate.
    fn gate_steering(&mut self, pairs: usize, distinct: usize, look: f64) {
        let steers = self.cfg.avoid_time_s > 0.0;
        for i in 0..distinct {
            let reach = self.fv[i].norm() * look;
            self.gate[i] = steers
                && self
                    .motion
                    .heads_into(self.fp[i], self.fv[i], reach, INTENT_MARGIN_M);
        }
        let (lo, hi) = self.gate.split_at_mut(distinct);
        hi[..pairs].copy_from_slice(&lo[..pairs]);
    }

    /// Writes the forecast set's positions into one step's `row` of the
    /// tube and returns that step's mean and covariance (xx, xy, yy),
    /// accumulated about `origin` against cancellation.
    fn write_step(&self, row: &mut [[f32; 2]], origin: Vec2) -> ([f32; 2], [f32; 3]) {
        let m = row.len();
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
        let mean = [(origin.x + mx) as f32, (origin.y + my) as f32];
        let cov = [
            (sxx / n - mx * mx).max(0.0) as f32,
            (sxy / n - mx * my) as f32,
            (syy / n - my * my).max(0.0) as f32,
        ];
        (mean, cov)
    }
}

/// `[px, py, vx, vy]` of a particle.
fn state(q: &Particle) -> Vector4<f64> {
    Vector4::new(q.position.x, q.position.y, q.velocity.x, q.velocity.y)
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
        let map = self.motion.map();
        let outside = (map.min[0] - fix.position.x)
            .max(fix.position.x - map.max[0])
            .max(map.min[1] - fix.position.y)
            .max(fix.position.y - map.max[1]);
        if outside > crate::OUTSIDE_MAP_LIMIT_M {
            return self.reject(RejectReason::OutsideMap);
        }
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
        let (pairs, distinct) = self.draw_forecast_set();
        let mut counts = StepCounts::default();
        let noise = self.cfg.forecast_velocity_noise;
        // Bring the set from the filter's time to t_sim (a forecast asked
        // for a little after the last fix). Moving discs are given at t_sim,
        // so they are not applied to this lead-in.
        let lead = (t_sim - t0).clamp(0.0, self.cfg.max_predict_s);
        // Steering is for particles whose course runs into the map within
        // the lead-in, the horizon and the look-ahead.
        let look = lead + h as f64 * dt + self.cfg.avoid_time_s;
        self.gate_steering(pairs, distinct, look);
        self.cells.fill(NO_CELL);
        if lead > 1e-9 {
            let sub = self.motion.substeps(lead);
            self.propagate(pairs, distinct, lead, sub, noise, &[], 0.0, 0, &mut counts);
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
                k + 1,
                &mut counts,
            );
            let (mean_k, cov_k) = self.write_step(&mut tube[k * m..(k + 1) * m], origin);
            mean[k] = mean_k;
            cov[k] = cov_k;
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

#[cfg(test)]
mod tests {
    use super::*;
    use crate::evaluate::{evaluate_walk, Schedule, Scores};
    use crate::walks::{generate, WalkKind};
    use crate::ConstantVelocity;
    use tandem_map::Shape;

    const R: f64 = 0.25;

    fn fix_at(p: Vec2, v: Vec2) -> Fix {
        Fix {
            position: p,
            velocity: v,
            cov: [[0.0025, 0.0], [0.0, 0.0025]],
            status: FixStatus::Ok,
        }
    }

    /// Feeds a straight walk from `start` at `v` for `secs` at 50 Hz with
    /// N(0, 0.05²) noise; returns the last time.
    fn walk_straight<P: HumanPredictor>(
        pred: &mut P,
        start: Vec2,
        v: Vec2,
        secs: f64,
        seed: u64,
    ) -> f64 {
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let n = (secs / 0.02).round() as usize;
        for i in 0..=n {
            let t = i as f64 * 0.02;
            let noise = Vec2::new(rng.sample(StandardNormal), rng.sample(StandardNormal)) * 0.05;
            pred.update(t, &fix_at(start + v * t + noise, v));
        }
        n as f64 * 0.02
    }

    struct Out {
        tube: Vec<[f32; 2]>,
        mean: Vec<[f32; 2]>,
        cov: Vec<[f32; 3]>,
    }

    fn buffers(m: usize, h: usize) -> Out {
        Out {
            tube: vec![[0.0; 2]; m * h],
            mean: vec![[0.0; 2]; h],
            cov: vec![[0.0; 3]; h],
        }
    }

    fn forecast<P: HumanPredictor>(
        pred: &mut P,
        t: f64,
        moving: &[MovingDisc],
    ) -> (Out, ForecastInfo) {
        let mut o = buffers(pred.particles_per_step(), pred.horizon());
        let info = pred
            .forecast_into(t, moving, &mut o.tube, &mut o.mean, &mut o.cov)
            .unwrap();
        (o, info)
    }

    fn room() -> Map {
        let mut m = Map::open([0.0, 0.0], [10.0, 6.0]);
        m.obstacles.push(Shape::Disc {
            center: Vec2::new(6.0, 3.0),
            radius: 0.8,
        });
        m.obstacles.push(Shape::Box {
            center: Vec2::new(8.5, 1.0),
            half_extents: Vec2::new(0.4, 0.6),
            angle: 0.4,
        });
        m
    }

    fn open_map() -> Map {
        Map::open([-20.0, -20.0], [40.0, 20.0])
    }

    fn assert_free(map: &Map, tube: &[[f32; 2]]) {
        for (j, p) in tube.iter().enumerate() {
            let d = map.distance(Vec2::new(p[0] as f64, p[1] as f64));
            assert!(
                d >= R,
                "tube entry {j} at {p:?} is {d} m from the map (< {R})"
            );
        }
    }

    /// Default config (steering on) and pure sliding (`avoid_time_s = 0`).
    fn configs() -> [Config; 2] {
        [
            Config::default(),
            Config {
                avoid_time_s: 0.0,
                ..Config::default()
            },
        ]
    }

    #[test]
    fn no_particle_inside_after_forecasting_into_a_wall() {
        let map = room();
        for cfg in configs() {
            let steering = cfg.avoid_time_s > 0.0;
            let mut pred = Predictor::new(cfg, map.clone(), 1).unwrap();
            // Walking down-right into the bottom wall, 0.5 m above it.
            let t = walk_straight(&mut pred, Vec2::new(1.0, 1.2), Vec2::new(0.8, -0.6), 1.0, 2);
            let (o, info) = forecast(&mut pred, t, &[]);
            if !steering {
                assert!(info.slid > 0, "the forecast must have met the wall");
            }
            assert_free(&map, &o.tube);
            // Slid or steered, not stopped: the cloud keeps moving along the wall.
            let last = o.mean[19];
            assert!(last[0] > 2.6, "mean at 2 s: {last:?}");
            assert!((last[1] as f64) < 0.8, "mean at 2 s: {last:?}");
        }
    }

    #[test]
    fn no_particle_inside_after_forecasting_into_a_disc_and_a_moving_disc() {
        let map = room();
        for cfg in configs() {
            let steering = cfg.avoid_time_s > 0.0;
            let mut pred = Predictor::new(cfg, map.clone(), 3).unwrap();
            // Head-on towards the static disc at (6, 3).
            let t = walk_straight(&mut pred, Vec2::new(3.0, 3.05), Vec2::new(1.2, 0.0), 1.0, 4);
            let moving = [MovingDisc {
                center: Vec2::new(4.9, 5.2),
                radius: 0.4,
                velocity: Vec2::new(0.0, -1.0),
            }];
            let (o, info) = forecast(&mut pred, t, &moving);
            assert!(info.pushed > 0, "{info:?}");
            if !steering {
                assert!(info.slid > 0, "{info:?}");
            }
            assert_eq!(info.unresolved, 0);
            assert_free(&map, &o.tube);
            let m = pred.particles_per_step();
            for k in 0..20 {
                let c = moving[0].center + moving[0].velocity * ((k + 1) as f64 * 0.1);
                for p in &o.tube[k * m..(k + 1) * m] {
                    let d = (Vec2::new(p[0] as f64, p[1] as f64) - c).norm();
                    assert!(
                        d >= 0.4 + R - 1e-5,
                        "step {} particle {p:?} inside the moving disc",
                        k + 1
                    );
                }
            }
            // Head-on, the cloud turns off the disc's line to go round it
            // (most go below: the moving disc comes down on the upper side).
            let last = &o.tube[19 * m..];
            let above = last.iter().filter(|p| p[1] > 3.5).count();
            let below = last.iter().filter(|p| p[1] < 2.5).count();
            if steering {
                assert!(
                    above + below > m / 2 && below > m / 4,
                    "{above} above, {below} below"
                );
            }
        }
    }

    #[test]
    fn tube_spread_grows_with_the_horizon() {
        let mut pred = Predictor::new(Config::default(), open_map(), 5).unwrap();
        let t = walk_straight(&mut pred, Vec2::zeros(), Vec2::new(1.0, 0.3), 2.0, 6);
        let (o, _) = forecast(&mut pred, t, &[]);
        let trace: Vec<f32> = o.cov.iter().map(|c| c[0] + c[2]).collect();
        for k in 1..20 {
            assert!(trace[k] > trace[k - 1], "trace {trace:?}");
        }
        assert!(trace[19] > 10.0 * trace[0], "trace {trace:?}");
    }

    #[test]
    fn straight_walk_in_open_space_matches_constant_velocity() {
        let cfg = Config {
            particles: 4096,
            ..Config::default()
        };
        let v = Vec2::new(1.1, -0.4);
        let mut worst: f64 = 0.0;
        for seed in 0..3 {
            let mut pred = Predictor::new(cfg.clone(), open_map(), seed).unwrap();
            let mut cv = ConstantVelocity::new(cfg.clone()).unwrap();
            walk_straight(&mut pred, Vec2::zeros(), v, 3.0, 10 + seed);
            let t = walk_straight(&mut cv, Vec2::zeros(), v, 3.0, 10 + seed);
            let (a, _) = forecast(&mut pred, t, &[]);
            let (b, _) = forecast(&mut cv, t, &[]);
            for k in 0..20 {
                let d = ((a.mean[k][0] - b.mean[k][0]) as f64)
                    .hypot((a.mean[k][1] - b.mean[k][1]) as f64);
                worst = worst.max(d);
            }
        }
        assert!(worst < 0.05, "mean forecasts differ by up to {worst} m");
    }

    #[test]
    fn filter_recovers_after_lost() {
        let mut pred = Predictor::new(Config::default(), open_map(), 7).unwrap();
        let v = Vec2::new(1.0, 0.0);
        let t_lost = walk_straight(&mut pred, Vec2::zeros(), v, 2.0, 8);
        // 3 s without a measurement while the person turns and walks on.
        let lost = Fix {
            status: FixStatus::Lost,
            ..fix_at(Vec2::new(f64::NAN, f64::NAN), Vec2::zeros())
        };
        let mut t = t_lost;
        for _ in 0..150 {
            t += 0.02;
            assert_eq!(pred.update(t, &lost).outcome, UpdateOutcome::Predicted);
        }
        assert_eq!(pred.counters().predicted_only, 150);
        let turn_at = Vec2::new(2.0, 0.0);
        let v2 = Vec2::new(0.0, 1.0);
        let truth = |t: f64| {
            if t < 2.0 {
                v * t
            } else {
                turn_at + v2 * (t - 2.0)
            }
        };
        let mut rng = ChaCha8Rng::seed_from_u64(9);
        for _ in 0..50 {
            t += 0.02;
            let noise = Vec2::new(rng.sample(StandardNormal), rng.sample(StandardNormal)) * 0.05;
            let info = pred.update(t, &fix_at(truth(t) + noise, Vec2::zeros()));
            assert!(
                !matches!(info.outcome, UpdateOutcome::Rejected(_)),
                "{info:?}"
            );
        }
        let (p, vel) = pred.estimate().unwrap();
        assert!(
            (p - truth(t)).norm() < 0.1,
            "estimate {p:?} vs {:?}",
            truth(t)
        );
        assert!((vel - v2).norm() < 0.5, "velocity {vel:?}");
        let (o, _) = forecast(&mut pred, t, &[]);
        let m10 = Vec2::new(o.mean[9][0] as f64, o.mean[9][1] as f64);
        assert!(
            (m10 - truth(t + 1.0)).norm() < 0.6,
            "1 s ahead {m10:?} vs {:?}",
            truth(t + 1.0)
        );
    }

    #[test]
    fn bad_fixes_are_rejected_and_the_last_good_state_kept() {
        let mut pred = Predictor::new(Config::default(), open_map(), 11).unwrap();
        let t = walk_straight(&mut pred, Vec2::zeros(), Vec2::new(1.0, 0.0), 1.0, 12);
        let before = pred.particles().to_vec();
        let good = pred.estimate().unwrap().0;
        let nan = fix_at(Vec2::new(f64::NAN, 1.0), Vec2::zeros());
        let inf = Fix {
            cov: [[f64::INFINITY, 0.0], [0.0, 1.0]],
            ..fix_at(good, Vec2::zeros())
        };
        let jump = fix_at(good + Vec2::new(0.0, 1.5), Vec2::zeros());
        let bad_cov = Fix {
            cov: [[0.01, 0.5], [0.5, 0.01]],
            ..fix_at(good, Vec2::zeros())
        };
        let outcomes = [
            pred.update(t + 0.02, &nan).outcome,
            pred.update(t + 0.04, &inf).outcome,
            pred.update(t + 0.06, &jump).outcome,
            pred.update(t + 0.08, &bad_cov).outcome,
            pred.update(t - 0.5, &fix_at(good, Vec2::zeros())).outcome,
        ];
        assert_eq!(
            outcomes,
            [
                UpdateOutcome::Rejected(RejectReason::NotFinite),
                UpdateOutcome::Rejected(RejectReason::NotFinite),
                UpdateOutcome::Rejected(RejectReason::Jump),
                UpdateOutcome::Rejected(RejectReason::BadCovariance),
                UpdateOutcome::Rejected(RejectReason::TimeWentBack),
            ]
        );
        assert_eq!(pred.particles(), &before[..]);
        assert_eq!(pred.t_sim(), Some(t));
        let absurd = fix_at(Vec2::new(1e300, 0.0), Vec2::zeros());
        assert_eq!(
            pred.update(t + 0.09, &absurd).outcome,
            UpdateOutcome::Rejected(RejectReason::OutsideMap)
        );
        assert_eq!(pred.particles(), &before[..]);
        let c = pred.counters();
        assert_eq!(
            (
                c.rejected_not_finite,
                c.rejected_jump,
                c.rejected_bad_cov,
                c.rejected_time,
                c.rejected_outside_map
            ),
            (2, 1, 1, 1, 1)
        );
        // Nor can an absurd first fix initialise the filter.
        let mut fresh = Predictor::new(Config::default(), open_map(), 0).unwrap();
        assert_eq!(
            fresh.update(0.0, &absurd).outcome,
            UpdateOutcome::Rejected(RejectReason::OutsideMap)
        );
        assert_eq!(fresh.t_sim(), None);
        // Still tracking: the next good fix is used.
        let next = pred.update(t + 0.1, &fix_at(good + Vec2::new(0.1, 0.0), Vec2::zeros()));
        assert_eq!(next.outcome, UpdateOutcome::Updated);
        let (o, _) = forecast(&mut pred, t + 0.1, &[]);
        assert!(o
            .mean
            .iter()
            .chain(o.tube.iter())
            .flatten()
            .all(|x| x.is_finite()));
        assert!(o.cov.iter().flatten().all(|x| x.is_finite()));
    }

    #[test]
    fn a_long_gap_allows_a_long_move() {
        // After 2 s without fixes a 4 m displacement is plausible (3 m/s).
        let mut pred = Predictor::new(Config::default(), open_map(), 13).unwrap();
        let t = walk_straight(&mut pred, Vec2::zeros(), Vec2::new(1.0, 0.0), 1.0, 14);
        let far = pred.estimate().unwrap().0 + Vec2::new(0.0, 4.0);
        let info = pred.update(t + 2.0, &fix_at(far, Vec2::zeros()));
        assert!(
            matches!(
                info.outcome,
                UpdateOutcome::Updated | UpdateOutcome::Reinitialised
            ),
            "{info:?}"
        );
        assert!((pred.estimate().unwrap().0 - far).norm() < 0.2);
    }

    #[test]
    fn api_errors_instead_of_panics() {
        let mut pred = Predictor::new(Config::default(), open_map(), 15).unwrap();
        let mut o = buffers(256, 20);
        assert_eq!(
            pred.forecast_into(0.0, &[], &mut o.tube, &mut o.mean, &mut o.cov),
            Err(ForecastError::NotInitialised)
        );
        let lost = Fix {
            status: FixStatus::Coasting,
            ..fix_at(Vec2::zeros(), Vec2::zeros())
        };
        assert_eq!(pred.update(0.0, &lost).outcome, UpdateOutcome::Ignored);
        assert_eq!(
            pred.update(0.0, &fix_at(Vec2::new(1.0, 1.0), Vec2::new(1.0, 0.0)))
                .outcome,
            UpdateOutcome::Initialised
        );
        let mut small = buffers(256, 19);
        assert!(matches!(
            pred.forecast_into(0.0, &[], &mut small.tube, &mut o.mean, &mut o.cov),
            Err(ForecastError::BufferTooSmall { buffer: "tube", .. })
        ));
        assert_eq!(
            pred.forecast_into(f64::NAN, &[], &mut o.tube, &mut o.mean, &mut o.cov),
            Err(ForecastError::BadTime)
        );
        // A NaN moving disc is skipped and counted.
        let bad = [MovingDisc {
            center: Vec2::new(f64::NAN, 0.0),
            radius: 1.0,
            velocity: Vec2::zeros(),
        }];
        let info = pred
            .forecast_into(0.0, &bad, &mut o.tube, &mut o.mean, &mut o.cov)
            .unwrap();
        assert_eq!(info.ignored_moving, 1);
        assert!(o.tube.iter().flatten().all(|x| x.is_finite()));
        let bad_map = Map::open([0.0, 0.0], [f64::NAN, 1.0]);
        assert!(matches!(
            Predictor::new(Config::default(), bad_map, 0),
            Err(PredictorError::Map(_))
        ));
        let bad_cfg = Config {
            particles: 0,
            ..Config::default()
        };
        assert!(matches!(
            Predictor::new(bad_cfg, open_map(), 0),
            Err(PredictorError::Config(_))
        ));
    }

    #[test]
    fn seeded_forecasts_repeat_and_restore_hands_over_the_state() {
        let map = room();
        let run = |seed| {
            let mut pred = Predictor::new(Config::default(), map.clone(), seed).unwrap();
            let t = walk_straight(&mut pred, Vec2::new(1.0, 3.0), Vec2::new(1.0, 0.1), 1.5, 16);
            let (o, _) = forecast(&mut pred, t, &[]);
            (pred, t, o.tube)
        };
        let (a, t, tube_a) = run(17);
        let (_, _, tube_b) = run(17);
        assert_eq!(tube_a, tube_b);
        // A replacement process restores the exported set and forecasts the
        // same distribution (its own randomness, so not the same samples).
        let mut b = Predictor::new(Config::default(), map.clone(), 99).unwrap();
        b.restore(t, a.particles()).unwrap();
        assert_eq!(b.t_sim(), Some(t));
        let (pa, va) = a.estimate().unwrap();
        let (pb, vb) = b.estimate().unwrap();
        assert!((pa - pb).norm() < 0.02 && (va - vb).norm() < 0.05);
        let mut a = a;
        let (oa, _) = forecast(&mut a, t, &[]);
        let (ob, _) = forecast(&mut b, t, &[]);
        let d = ((oa.mean[19][0] - ob.mean[19][0]) as f64)
            .hypot((oa.mean[19][1] - ob.mean[19][1]) as f64);
        assert!(d < 0.1, "restored forecast differs by {d} m");
        assert_eq!(b.restore(t, &[]), Err(RestoreError::Empty));
        let mut bad = a.particles().to_vec();
        bad[3].position.x = f64::NAN;
        assert_eq!(b.restore(t, &bad), Err(RestoreError::BadParticle(3)));
        // A set of another size is resampled to M.
        b.restore(t, &a.particles()[..10]).unwrap();
        assert_eq!(b.particles().len(), 256);
    }

    fn scores_on(kinds: &[WalkKind], seeds: std::ops::Range<u64>) -> (Scores, Scores) {
        let cfg = Config::default();
        let (mut ours, mut cv) = (Scores::default(), Scores::default());
        for &kind in kinds {
            for seed in seeds.clone() {
                let walk = generate(kind, seed).unwrap();
                let mut pred = Predictor::new(cfg.clone(), walk.map.clone(), seed).unwrap();
                ours.merge(&evaluate_walk(&mut pred, &walk, Schedule::default(), R));
                let mut base = ConstantVelocity::new(cfg.clone()).unwrap();
                cv.merge(&evaluate_walk(&mut base, &walk, Schedule::default(), R));
            }
        }
        (ours, cv)
    }

    #[test]
    fn coverage_and_ade_on_walks_around_obstacles_and_through_doors() {
        // Seeds 500.. were not used for tuning (tuning used 0..40).
        let (ours, cv) = scores_on(&WalkKind::TURNING, 500..520);
        assert!(ours.forecasts > 1500, "{} forecasts", ours.forecasts);
        assert_eq!(ours.errors, 0);
        for h in [5, 10, 20] {
            let c = ours.coverage(h);
            assert!((0.88..=0.99).contains(&c), "coverage at h = {h}: {c}");
        }
        assert_eq!(ours.inside, 0, "particles inside obstacles");
        assert!(
            ours.ade() < cv.ade(),
            "ADE ours {} vs constant velocity {}",
            ours.ade(),
            cv.ade()
        );
        assert!(
            ours.fde() < cv.fde(),
            "FDE ours {} vs CV {}",
            ours.fde(),
            cv.fde()
        );
    }

    #[test]
    fn beats_constant_velocity_on_each_walk_that_turns_round_obstacles() {
        // Each kind on its own (seeds 500..520, not used for tuning): where
        // the route turns round an obstacle the map-aware forecast must be
        // at least 5 % better in ADE than constant velocity, and better on
        // doorway walks too (no margin: the walker goes straight through
        // the door, 2 % better here). Coverage per kind is checked where it
        // is not saturated (doorway walks are covered ≈ 100 % by both).
        for kind in WalkKind::TURNING {
            let (ours, cv) = scores_on(&[kind], 500..520);
            assert!(
                ours.forecasts > 300,
                "{kind:?}: {} forecasts",
                ours.forecasts
            );
            let margin = if kind == WalkKind::Doorway { 1.0 } else { 0.95 };
            assert!(
                ours.ade() < margin * cv.ade(),
                "{kind:?}: ADE ours {} vs constant velocity {}",
                ours.ade(),
                cv.ade()
            );
            assert!(
                ours.fde() < cv.fde(),
                "{kind:?}: FDE ours {} vs constant velocity {}",
                ours.fde(),
                cv.fde()
            );
            if kind == WalkKind::Doorway {
                continue;
            }
            for h in [5, 10, 20] {
                let c = ours.coverage(h);
                assert!(
                    (0.88..=0.99).contains(&c),
                    "{kind:?}: coverage at h = {h}: {c}"
                );
            }
        }
    }
}
