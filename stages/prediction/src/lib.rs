//! Prediction (DESIGN section 4, paper section 2.2): a particle filter over
//! the person's position and velocity, and a map-aware forecast of a tube
//! of M particles over H steps, written straight into the caller's buffers.
//!
//! - [`Predictor`]: the particle filter and its forecast (ours).
//! - [`ConstantVelocity`]: the constant-velocity Kalman baseline, same API.
//! - [`walks`] and [`evaluate`]: seeded synthetic walks with noisy fixes and
//!   the scores of section 4 (coverage, ADE/FDE, particles inside
//!   obstacles), shared by the tests and `tandem-bench prediction`.
//!
//! Pure library code: no clock reads, no I/O; after construction neither
//! `update` nor `forecast_into` allocates.

pub mod config;
pub mod constant_velocity;
pub mod evaluate;
mod filter;
mod motion;
pub mod walks;

pub use config::{Config, ConfigError, MAX_HORIZON, MAX_PARTICLES};
pub use constant_velocity::ConstantVelocity;
pub use filter::Predictor;
pub use tandem_map::{Map, Vec2};

use serde::{Deserialize, Serialize};

/// Quality of a perception fix (DESIGN section 3, step 6).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub enum FixStatus {
    /// A measured position.
    Ok,
    /// Perception is coasting on its own prediction: not a measurement.
    Coasting,
    /// No estimate.
    Lost,
}

/// The perception output the filter consumes (`HumanFix`).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Fix {
    /// Metres, map frame.
    pub position: Vec2,
    /// m/s; used only to initialise the particle velocities.
    pub velocity: Vec2,
    /// Covariance of `position`, m².
    pub cov: [[f64; 2]; 2],
    pub status: FixStatus,
}

/// A disc obstacle moving at constant velocity, known at forecast time.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct MovingDisc {
    /// Centre at the forecast's `t_sim`, metres.
    pub center: Vec2,
    pub radius: f64,
    /// m/s; the centre at step k is `center + velocity * k * dt_s`.
    pub velocity: Vec2,
}

/// One particle of the filter (exported and restored when a replacement
/// process takes over).
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[repr(C)]
pub struct Particle {
    pub position: Vec2,
    pub velocity: Vec2,
    /// Normalised weight (the set sums to 1).
    pub weight: f64,
}

/// Why a fix was not used.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum RejectReason {
    /// NaN or infinite position, velocity, covariance or time.
    NotFinite,
    /// Covariance not symmetric positive definite.
    BadCovariance,
    /// Farther from the last good state than a person can move.
    Jump,
    /// Time earlier than the filter's.
    TimeWentBack,
    /// More than `OUTSIDE_MAP_LIMIT_M` outside the map's workspace.
    OutsideMap,
}

/// A fix farther than this outside the map's workspace is absurd and
/// rejected, metres.
pub const OUTSIDE_MAP_LIMIT_M: f64 = 50.0;

/// What an update did.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum UpdateOutcome {
    /// First valid fix: the particles were drawn around it.
    Initialised,
    /// Predicted to `t_sim` and weighted by the fix.
    Updated,
    /// The fix was valid but no particle explained it (e.g. after a long
    /// `Lost`): the particles were drawn around it again.
    Reinitialised,
    /// `Coasting`/`Lost`: predicted to `t_sim` only.
    Predicted,
    /// `Coasting`/`Lost` before the first valid fix: nothing to do.
    Ignored,
    /// The fix was rejected; the state is unchanged (last good state kept).
    Rejected(RejectReason),
}

#[derive(Clone, Copy, Debug, PartialEq)]
pub struct UpdateInfo {
    pub outcome: UpdateOutcome,
    /// Effective sample size after the update (before any resampling).
    pub ess: f64,
    pub resampled: bool,
}

/// Running counts since construction.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
pub struct Counters {
    pub accepted: u64,
    pub initialised: u64,
    pub reinitialised: u64,
    pub predicted_only: u64,
    pub rejected_not_finite: u64,
    pub rejected_bad_cov: u64,
    pub rejected_jump: u64,
    pub rejected_time: u64,
    pub rejected_outside_map: u64,
    pub resamples: u64,
}

/// Summary of one forecast.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct ForecastInfo {
    /// Particles per step (the tube is `h * m` long).
    pub m: usize,
    /// Steps.
    pub h: usize,
    pub dt_s: f64,
    /// Time of step 0 (the tube's step k is at `t_sim + k * dt_s`).
    pub t_sim: f64,
    /// Particle steps that hit the static map and slid along it.
    pub slid: u32,
    /// Particle steps pushed out of a moving disc.
    pub pushed: u32,
    /// Particle steps that could not be freed from a moving disc (pinned
    /// against the static map by it); they stay outside the static map.
    pub unresolved: u32,
    /// Moving discs skipped because they were not finite or had no radius.
    pub ignored_moving: u32,
}

#[derive(Debug, thiserror::Error, PartialEq)]
pub enum ForecastError {
    #[error("no valid fix yet")]
    NotInitialised,
    #[error("{buffer} buffer holds {got} entries, needs {need}")]
    BufferTooSmall {
        buffer: &'static str,
        need: usize,
        got: usize,
    },
    #[error("t_sim is not finite")]
    BadTime,
    #[error("no free position near the person: the map covers the estimate")]
    NoFreeState,
}

#[derive(Debug, thiserror::Error, PartialEq)]
pub enum PredictorError {
    #[error("config: {0}")]
    Config(#[from] ConfigError),
    #[error("map: {0}")]
    Map(#[from] tandem_map::MapError),
}

#[derive(Debug, thiserror::Error, PartialEq)]
pub enum RestoreError {
    #[error("no particles given")]
    Empty,
    #[error("particle {0} is not finite or has a negative weight")]
    BadParticle(usize),
    #[error("weights sum to zero")]
    ZeroWeight,
    #[error("t_sim is not finite")]
    BadTime,
    #[error("no free position near particle {0}")]
    NoFreeState(usize),
}

/// What the prediction stage process drives; implemented by the particle
/// filter and the constant-velocity baseline so either can be plugged in.
pub trait HumanPredictor {
    /// Feeds one perception fix stamped `t_sim` (seconds, sim time).
    fn update(&mut self, t_sim: f64, fix: &Fix) -> UpdateInfo;

    /// Writes the forecast from `t_sim` in place: `tube[k * m + i]` is
    /// particle i at step k + 1 (`k = 0..h`), `mean[k]` its mean and
    /// `cov[k] = [xx, xy, yy]` its covariance (m²).
    fn forecast_into(
        &mut self,
        t_sim: f64,
        moving: &[MovingDisc],
        tube: &mut [[f32; 2]],
        mean: &mut [[f32; 2]],
        cov: &mut [[f32; 3]],
    ) -> Result<ForecastInfo, ForecastError>;

    /// Particles per forecast step (m).
    fn particles_per_step(&self) -> usize;
    /// Forecast steps (h).
    fn horizon(&self) -> usize;
    fn counters(&self) -> &Counters;
}

/// Checks the three output buffers against `h` and `m`.
pub(crate) fn check_buffers(
    h: usize,
    m: usize,
    tube: &[[f32; 2]],
    mean: &[[f32; 2]],
    cov: &[[f32; 3]],
) -> Result<(), ForecastError> {
    let checks = [
        ("tube", h * m, tube.len()),
        ("mean", h, mean.len()),
        ("cov", h, cov.len()),
    ];
    for (buffer, need, got) in checks {
        if got < need {
            return Err(ForecastError::BufferTooSmall { buffer, need, got });
        }
    }
    Ok(())
}

/// Validates a fix's numbers; returns the covariance with the floor added.
pub(crate) fn checked_fix(fix: &Fix, min_std: f64) -> Result<nalgebra::Matrix2<f64>, RejectReason> {
    let c = fix.cov;
    let finite = fix
        .position
        .iter()
        .chain(fix.velocity.iter())
        .all(|v| v.is_finite())
        && c.iter().flatten().all(|v| v.is_finite());
    if !finite {
        return Err(RejectReason::NotFinite);
    }
    let asym = (c[0][1] - c[1][0]).abs();
    let scale = c[0][0].abs().max(c[1][1].abs());
    if asym > 1e-9 + 1e-6 * scale || c[0][0] < 0.0 || c[1][1] < 0.0 {
        return Err(RejectReason::BadCovariance);
    }
    let off = 0.5 * (c[0][1] + c[1][0]);
    let floor = min_std * min_std;
    let s = nalgebra::Matrix2::new(c[0][0] + floor, off, off, c[1][1] + floor);
    if s.determinant() <= 0.0 {
        return Err(RejectReason::BadCovariance);
    }
    Ok(s)
}

/// Largest eigenvalue of a symmetric 2x2 matrix `[xx, xy, yy]`.
pub(crate) fn max_eigen(xx: f64, xy: f64, yy: f64) -> f64 {
    let mid = 0.5 * (xx + yy);
    let d = (0.25 * (xx - yy) * (xx - yy) + xy * xy).sqrt();
    (mid + d).max(0.0)
}
