//! Perception (DESIGN section 3, paper section 2.1): UWB ranges from the
//! robots to the person's tag in, one planar position with velocity,
//! covariance and status out.
//!
//! Per update: validate every range ([`RangeReject`]) and the sample itself
//! ([`UpdateReject`]); project each range to the plane
//! ([`projection`]); form candidates, from the region of plausibility of a
//! pair of robots ([`region`]) or, with three or more robots, from
//! Gauss–Newton multilateration with rejection of an implausible range
//! ([`multilateration`]); pick one with the two-phase filter
//! ([`ambiguity`]: eq. 1 at start, eq. 2 afterwards); smooth it with a
//! constant-velocity Kalman filter ([`kalman`]). The brittle baselines of
//! the paper are the other [`Method`]s.
//!
//! Pure library code: no clock reads (the sim time comes in), no I/O, and
//! after [`Perception::new`] an update allocates nothing.

// `!(x > 0.0)` is used on purpose: a NaN must fail the check.
#![allow(clippy::neg_cmp_op_on_partial_ord)]

pub mod ambiguity;
pub mod circle;
pub mod config;
pub mod crb;
pub mod kalman;
pub mod multilateration;
pub mod noise;
pub mod projection;
pub mod region;
pub mod walks;

pub use config::{Config, ConfigError, Method, MAX_ROBOTS};
pub use crb::{snapshot_crb, CRB_CAP_M};
pub use region::{region_of_plausibility, Annulus, PairRegion, RegionPiece};
pub use tandem_map::Vec2;

use kalman::ConstantVelocityKf;
use multilateration::{gauss_newton, normalised_residual, RangeObs, Solution};
use serde::{Deserialize, Serialize};

/// 2×2 matrix (covariances, m²).
pub type Mat2 = nalgebra::Matrix2<f64>;

/// Largest |coordinate| accepted for an anchor, `p_mid` or `v_front`:
/// beyond it the geometry would overflow, so such input is refused.
pub const MAX_COORD_M: f64 = 1.0e6;

/// One UWB range from a robot's anchor to the person's tag.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct RangeMeasurement {
    /// Robot id, `0..n_robots_max`.
    pub robot_id: u32,
    /// The robot's (anchor's) position in the plane, metres.
    pub anchor: Vec2,
    /// Measured 3D range, metres.
    pub range_3d_m: f64,
}

/// Quality of the estimate (DESIGN 3.6).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub enum Status {
    /// A valid region this step; the estimate is measured.
    Ok,
    /// No valid region this step: the filter predicts and its covariance
    /// grows.
    Coasting,
    /// Coasting for longer than `coast_to_lost_s`, or never initialised:
    /// the position is held (zero velocity) and must not be trusted. The
    /// next valid region re-initialises with eq. 1.
    Lost,
}

/// Why one range was not used.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub enum RangeReject {
    /// NaN or infinite range.
    NonFinite,
    /// Negative range.
    Negative,
    /// Range exactly zero.
    Zero,
    /// Longer than `max_range_m`.
    TooLong,
    /// `robot_id >= n_robots_max`.
    UnknownRobot,
    /// A second range from the same robot in one update (the first counts).
    DuplicateRobot,
    /// Anchor position not finite or beyond [`MAX_COORD_M`].
    BadAnchor,
    /// Rejected by the multilateration residual test (NLOS or faulty).
    Residual,
}

/// Why a whole update was refused (the state is left as it was).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub enum UpdateReject {
    /// `t_sim` is NaN or infinite.
    NonFiniteTime,
    /// Same `seq` as the last accepted update.
    DuplicateSeq,
    /// `seq` lower than the last accepted one.
    OutOfOrderSeq,
    /// `t_sim` earlier than the last accepted update.
    TimeBackwards,
    /// `v_front` or `p_mid` not finite or absurd.
    BadFormation,
}

/// Range rejections by reason.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
pub struct RangeRejectCounts {
    pub non_finite: u64,
    pub negative: u64,
    pub zero: u64,
    pub too_long: u64,
    pub unknown_robot: u64,
    pub duplicate_robot: u64,
    pub bad_anchor: u64,
    pub residual: u64,
}

impl RangeRejectCounts {
    pub fn add(&mut self, r: RangeReject) {
        *self.slot(r) += 1;
    }

    pub fn get(&self, r: RangeReject) -> u64 {
        let mut c = *self;
        *c.slot(r)
    }

    pub fn total(&self) -> u64 {
        self.non_finite
            + self.negative
            + self.zero
            + self.too_long
            + self.unknown_robot
            + self.duplicate_robot
            + self.bad_anchor
            + self.residual
    }

    fn merge(&mut self, o: &RangeRejectCounts) {
        self.non_finite += o.non_finite;
        self.negative += o.negative;
        self.zero += o.zero;
        self.too_long += o.too_long;
        self.unknown_robot += o.unknown_robot;
        self.duplicate_robot += o.duplicate_robot;
        self.bad_anchor += o.bad_anchor;
        self.residual += o.residual;
    }

    fn slot(&mut self, r: RangeReject) -> &mut u64 {
        match r {
            RangeReject::NonFinite => &mut self.non_finite,
            RangeReject::Negative => &mut self.negative,
            RangeReject::Zero => &mut self.zero,
            RangeReject::TooLong => &mut self.too_long,
            RangeReject::UnknownRobot => &mut self.unknown_robot,
            RangeReject::DuplicateRobot => &mut self.duplicate_robot,
            RangeReject::BadAnchor => &mut self.bad_anchor,
            RangeReject::Residual => &mut self.residual,
        }
    }
}

/// Refused updates by reason.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
pub struct UpdateRejectCounts {
    pub non_finite_time: u64,
    pub duplicate_seq: u64,
    pub out_of_order_seq: u64,
    pub time_backwards: u64,
    pub bad_formation: u64,
}

impl UpdateRejectCounts {
    pub fn add(&mut self, r: UpdateReject) {
        match r {
            UpdateReject::NonFiniteTime => self.non_finite_time += 1,
            UpdateReject::DuplicateSeq => self.duplicate_seq += 1,
            UpdateReject::OutOfOrderSeq => self.out_of_order_seq += 1,
            UpdateReject::TimeBackwards => self.time_backwards += 1,
            UpdateReject::BadFormation => self.bad_formation += 1,
        }
    }
}

/// Which rule chose the candidate this step.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub enum Pick {
    /// No candidate this step.
    None,
    /// Only one candidate (merged region or unambiguous multilateration).
    Single,
    /// eq. (1): alignment with the front vector (or, for
    /// [`Method::VelocityOnly`], with the formation's velocity).
    FrontVector,
    /// eq. (2): minimum displacement from the previous estimate.
    MinDisplacement,
}

/// Everything one update produces. `Copy`, fixed size, never NaN.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Estimate {
    /// Sim time of the filter state, seconds (the input's `t_sim` unless the
    /// update was refused).
    pub t_sim: f64,
    /// The input's `seq`.
    pub seq: u64,
    pub status: Status,
    /// False until the first valid region; then `position` is meaningless.
    pub initialised: bool,
    /// Smoothed position, metres.
    pub position: Vec2,
    /// Smoothed velocity, m/s.
    pub velocity: Vec2,
    /// Position covariance, m².
    pub covariance: Mat2,
    /// This step's candidates (first `n_candidates` valid).
    pub candidates: [Vec2; 2],
    pub n_candidates: usize,
    /// Index of the chosen candidate in `candidates`.
    pub chosen: Option<usize>,
    pub pick: Pick,
    /// The region reached the robots' line: one candidate on it.
    pub merged: bool,
    /// The chosen candidate before smoothing.
    pub raw: Option<Vec2>,
    /// Ranges that passed validation this step.
    pub ranges_valid: u32,
    /// Ranges that formed the candidates this step.
    pub ranges_used: u32,
    /// Bit `i` set: robot `i`'s range formed the candidates.
    pub used_mask: u32,
    /// This step's rejected ranges, by reason.
    pub ranges_rejected: RangeRejectCounts,
    /// Set when the whole update was refused.
    pub rejected_update: Option<UpdateReject>,
    /// Snapshot Cramér–Rao bound at the chosen candidate (or the estimate)
    /// from the ranges used, metres; [`CRB_CAP_M`] when there is none.
    pub crb_m: f64,
    /// Time since the last valid region, seconds.
    pub coast_s: f64,
}

#[derive(Debug, thiserror::Error, PartialEq)]
pub enum PerceptionError {
    #[error(transparent)]
    Config(#[from] ConfigError),
}

/// Up to two candidates with their measurement covariances.
#[derive(Clone, Copy, Debug)]
struct CandidateSet {
    pos: [Vec2; 2],
    cov: [Mat2; 2],
    n: usize,
    merged: bool,
    /// Set for a merged pair candidate: the unit direction of the robots'
    /// line, the only direction in which it measures the person.
    along: Option<Vec2>,
    /// Set when the candidates come from one pair of ranges: their indices
    /// in `obs`.
    pair: Option<(usize, usize)>,
    /// A pair's two mirrored half-region candidates and covariances, also
    /// when they were merged into one.
    halves: [Vec2; 2],
    halves_cov: [Mat2; 2],
    used_mask: u32,
    used: u32,
}

impl CandidateSet {
    fn empty() -> Self {
        Self {
            pos: [Vec2::zeros(); 2],
            cov: [Mat2::zeros(); 2],
            n: 0,
            merged: false,
            along: None,
            pair: None,
            halves: [Vec2::zeros(); 2],
            halves_cov: [Mat2::zeros(); 2],
            used_mask: 0,
            used: 0,
        }
    }

    fn push(&mut self, p: Vec2, c: Mat2) {
        let finite = p.iter().chain(c.iter()).all(|v| v.is_finite());
        if self.n < 2 && finite {
            self.pos[self.n] = p;
            self.cov[self.n] = c;
            self.n += 1;
        }
    }
}

/// The perception stage's algorithm: one per stage process.
#[derive(Clone, Debug)]
pub struct Perception {
    /// The configuration as given.
    base: Config,
    /// The configuration in use: `base` with `sigma_m` from the ranges
    /// (`sigma_from_ranges`).
    cfg: Config,
    noise: noise::RangeNoise,
    n_robots_max: usize,
    obs: Vec<RangeObs>,
    active: Vec<usize>,
    scratch: Vec<usize>,
    seen: Vec<bool>,
    kf: ConstantVelocityKf,
    initialised: bool,
    status: Status,
    coast_s: f64,
    last_seq: Option<u64>,
    last_t: Option<f64>,
    last_p_mid: Option<Vec2>,
    formation_dir: Option<Vec2>,
    behind_s: f64,
    range_rejects: RangeRejectCounts,
    update_rejects: UpdateRejectCounts,
    /// Two-robot tracks mirrored by the side decision (`check_side`).
    side_flips: u64,
    last: Option<Estimate>,
    /// Time the two-range step has disagreed with the track in a row.
    side_unknown_s: f64,
    /// Two robots: the track's side of the robots' line is in doubt (it is
    /// closer to the line than `SIDE_DOUBT_SIGMAS` of its spread across).
    side_in_doubt: bool,
    /// The last filter state whose side was clear, and its time.
    side_clear: Option<(f64, ConstantVelocityKf)>,
    /// Two robots: the time the track left its last doubt, while it has
    /// not yet stayed clear for `SIDE_CLEAR_HOLD_S` (until then
    /// `side_clear` stays the state from before that doubt).
    side_clear_since: Option<f64>,
}

/// Largest σ of one range taken from the ranges (`sigma_from_ranges`),
/// metres: beyond it the ranges are not UWB ranges of a walking person.
const MAX_SIGMA_M: f64 = 1.0;

/// Formation speed below which its direction is not trusted
/// ([`Method::VelocityOnly`]), m/s.
const MIN_FORMATION_SPEED_MPS: f64 = 0.05;

/// Two ranges: the fallback step goes along the robots' line only until
/// the two-range step has disagreed with the track this long, seconds.
const SIDE_UNKNOWN_FULL_S: f64 = 0.5;

/// Two robots: where one step's fix is less precise across the robots'
/// line than this (std at the track, metres), the step's change of the
/// track's across-line velocity is scaled down by (this / that std)²: a
/// step that says next to nothing about the position across cannot say
/// more about the velocity across. Tuned on replays of seven pipeline runs
/// × 8 seeds (`examples/replay.rs`, README; 63556 ghost picks before), before
/// the step-level no-cross rule, the candidate-step bound and
/// `SIDE_FLIP_MARGIN` (all in: 1391), with the doubt thresholds at 2/3:
/// 0.3 → 4982 ghost picks, 0.5 → 2743, 0.7 → 3501; without the scaling
/// 10010 (the velocity of a
/// standing person 6.6 m out, where the bar points at them, ran to 1.8 m/s
/// across and took the track to the mirror).
const SIDE_INFO_STD_M: f64 = 0.5;

/// Two robots: the track's side is in doubt once it is closer to the line
/// than this many of its across-line spreads, and clear again beyond
/// `SIDE_CLEAR_SIGMAS` (hysteresis). Same replays: 1.5/2.5 → 2278,
/// 2/3 → 2743, 3/4 → 2042 ghost picks (noise: one lock-in is 300–600);
/// without the side decision 8084 (at 2/3).
const SIDE_DOUBT_SIGMAS: f64 = 3.0;
const SIDE_CLEAR_SIGMAS: f64 = 4.0;

/// Two robots: the state the side decision compares with is the last one
/// before the doubt, and stays so until the track has been clear for this
/// long after it, seconds. Near the robots' line a biased (NLOS) range
/// pushes the track away from the line (both ranges long: the squared
/// distance from it too large), out of the doubt for a step or two, with
/// its across-line velocity reversed; a reference taken there told the
/// next decision that the track had turned back (the person walking past
/// the end of the bar at σ = 0.1 m with 5 % NLOS, README).
const SIDE_CLEAR_HOLD_S: f64 = 1.0;

/// The side decision after a doubt compares with the last clear state only
/// if that is at most this old, seconds (the motion model says little
/// beyond). Same replays (doubt at 2/3): 4 s → 7114, 8 s → 2743,
/// 16 s → 3184 ghost picks.
const SIDE_LOOKBACK_S: f64 = 8.0;

/// The image must be more plausible than the track by this much (χ²) for
/// the track to be mirrored: the motion model is weak evidence where a
/// walking person passes a turning team (seen: a right track mirrored
/// there, 440 ghost picks). Replays of seven σ = 0.05 m pipeline runs:
/// 0 → 2341, 1 → 1413, 2 → 1692, 4 → 3100 ghost picks. Since the
/// reference hold (`SIDE_CLEAR_HOLD_S`), the fixed range escape and the
/// one-sided NLOS test at `nlos_sigmas` = 2.5 (README, σ = 0.1 m): the
/// walks with 5 % NLOS (7 walks × 16 seeds) 1 → 2 lock-ins onto the
/// mirror (a person crossing the line at 1 m/s beside the bar's end: the
/// evidence after a 1–2 s doubt is a χ² difference of 0.9–1.0), 0.5 → 0;
/// 0 → 3 lock-ins on nine σ = 0.05 m pipeline geometries (1722 ghost
/// picks), 0.5 → 0.
const SIDE_FLIP_MARGIN: f64 = 0.5;

impl Perception {
    /// `n_robots_max`: robot ids `0..n_robots_max` are known, at most
    /// [`MAX_ROBOTS`].
    pub fn new(cfg: Config, n_robots_max: usize) -> Result<Self, PerceptionError> {
        cfg.validate()?;
        if n_robots_max == 0 || n_robots_max > MAX_ROBOTS {
            return Err(ConfigError::RobotCount(n_robots_max).into());
        }
        Ok(Self {
            kf: ConstantVelocityKf::new(cfg.accel_psd),
            noise: noise::RangeNoise::new(n_robots_max, cfg.sigma_m),
            base: cfg.clone(),
            cfg,
            n_robots_max,
            obs: Vec::with_capacity(n_robots_max),
            active: Vec::with_capacity(n_robots_max),
            scratch: Vec::with_capacity(n_robots_max),
            seen: vec![false; n_robots_max],
            initialised: false,
            status: Status::Lost,
            coast_s: 0.0,
            last_seq: None,
            last_t: None,
            last_p_mid: None,
            formation_dir: None,
            behind_s: 0.0,
            range_rejects: RangeRejectCounts::default(),
            update_rejects: UpdateRejectCounts::default(),
            side_flips: 0,
            last: None,
            side_unknown_s: 0.0,
            side_in_doubt: false,
            side_clear: None,
            side_clear_since: None,
        })
    }

    /// The configuration as given (`sigma_m` the configured one).
    pub fn config(&self) -> &Config {
        &self.base
    }

    /// The σ of one range in use, metres: the configured `sigma_m`, or
    /// more where the ranges show more (`sigma_from_ranges`).
    pub fn sigma_m(&self) -> f64 {
        self.cfg.sigma_m
    }

    /// The σ the ranges show (second differences, [`noise`]), metres.
    pub fn measured_sigma_m(&self) -> f64 {
        self.noise.sigma()
    }

    /// Ranges rejected since construction, by reason.
    pub fn range_rejects(&self) -> &RangeRejectCounts {
        &self.range_rejects
    }

    /// Updates refused since construction, by reason.
    pub fn update_rejects(&self) -> &UpdateRejectCounts {
        &self.update_rejects
    }

    /// Two robots: how often the side decision after a doubt mirrored the
    /// track since construction.
    pub fn side_flips(&self) -> u64 {
        self.side_flips
    }

    /// Two robots: the track's side of the robots' line is in doubt
    /// (README step 8).
    pub fn side_in_doubt(&self) -> bool {
        self.side_in_doubt
    }

    /// Forgets the track (the next valid region initialises with eq. 1);
    /// counters and the seq/time order are kept.
    pub fn reset_track(&mut self) {
        self.side_in_doubt = false;
        self.side_clear = None;
        self.side_clear_since = None;
        self.initialised = false;
        self.status = Status::Lost;
        self.coast_s = 0.0;
        self.kf = ConstantVelocityKf::new(self.cfg.accel_psd);
    }

    /// One perception step at sim time `t_sim` for sample `seq`.
    /// `v_front`: the formation's front vector (any length > 0), pointing
    /// from the team to the side where the person is (eq. 1; in role
    /// reversal that is backwards); with a zero `v_front` the track cannot
    /// (re)initialise. `p_mid`: the formation's midpoint. Never panics,
    /// never returns NaN.
    pub fn update(
        &mut self,
        t_sim: f64,
        seq: u64,
        ranges: &[RangeMeasurement],
        v_front: Vec2,
        p_mid: Vec2,
    ) -> Estimate {
        if let Some(reason) = self.check_sample(t_sim, seq, v_front, p_mid) {
            self.update_rejects.add(reason);
            let mut e = self.state_estimate(self.last_t.unwrap_or(0.0), seq);
            e.rejected_update = Some(reason);
            return e;
        }
        let dt = self.last_t.map_or(0.0, |t| t_sim - t);
        self.last_seq = Some(seq);
        self.last_t = Some(t_sim);
        self.track_formation(dt, p_mid);

        let mut rejected = RangeRejectCounts::default();
        self.validate_ranges(t_sim, ranges, &mut rejected);
        self.choose_sigma();

        if self.initialised && self.status != Status::Lost && dt > self.cfg.coast_to_lost_s {
            // A gap longer than the coast limit: extrapolating across it
            // would be fiction.
            self.status = Status::Lost;
            self.kf.freeze_velocity();
        }
        if self.initialised {
            self.kf.predict(dt);
        }
        let tracking = self.initialised && self.status != Status::Lost;
        let prior = tracking.then(|| (self.kf.position(), self.kf.position_covariance()));

        let cands = self.candidates(prior, &mut rejected);
        let (mut chosen, mut pick) = self.choose(&cands, tracking, v_front, p_mid);
        let mut tracking = tracking;
        if self.cfg.method == Method::RegionTwoPhase && cands.n == 2 && self.obs.len() == 2 {
            // The person is on the `v_front` side of the team (the contract
            // eq. 1 relies on too). A track that stays on the other side
            // while its mirror image is on this one has locked onto the
            // ghost (noise can flip it where the person crosses near the
            // robots' line): re-initialise with eq. (1).
            let front = ambiguity::front_vector_pick(&cands.pos[..2], p_mid, v_front);
            let behind = chosen.is_some_and(|i| (cands.pos[i] - p_mid).dot(&v_front) < 0.0);
            if behind && front.is_some() && front != chosen {
                self.behind_s += dt;
            } else {
                self.behind_s = 0.0;
            }
            if self.cfg.behind_to_reinit_s > 0.0 && self.behind_s > self.cfg.behind_to_reinit_s {
                chosen = front;
                pick = Pick::FrontVector;
                tracking = false;
                self.behind_s = 0.0;
            }
        }

        let mut measured = false;
        if let Some(i) = chosen {
            let (z, r) = (cands.pos[i], cands.cov[i]);
            if tracking {
                let pair = cands
                    .pair
                    .filter(|_| self.cfg.method == Method::RegionTwoPhase);
                measured = match (pair, cands.along) {
                    (Some((i, j)), _) => self.update_from_pair(i, j, &cands, dt),
                    // A merged candidate says nothing about the side of the
                    // robots' line (its mirror image is itself): update only
                    // along the line and let the prediction carry the person
                    // across it.
                    (None, Some(u)) => {
                        // Every measurement of this kind is its own mirror
                        // image, so the side comes from the prior that the
                        // person is on the `v_front` side (eq. 1's premise):
                        // a prediction that drifted behind the line is
                        // mirrored to the front.
                        let n = Vec2::new(-u.y, u.x);
                        let across = n.dot(&(self.kf.position() - z)) * n.dot(&v_front).signum();
                        let std = (n.transpose() * self.kf.position_covariance() * n)[(0, 0)]
                            .max(0.0)
                            .sqrt();
                        // Only for a two-robot team: a pair left by the
                        // residual test need not be the bar across `v_front`.
                        if self.obs.len() == 2
                            && self.cfg.front_side_sigmas > 0.0
                            && across < -self.cfg.front_side_sigmas * std
                        {
                            self.kf.reflect(z, u);
                        }
                        self.kf.update_along(z, u, (u.transpose() * r * u)[(0, 0)])
                    }
                    (None, None) => self.kf.update(z, &r),
                };
            } else {
                self.kf.reset(z, &r, self.cfg.init_velocity_std_mps);
                self.initialised = true;
                measured = true;
            }
        }
        if self.cfg.method == Method::RegionTwoPhase && self.obs.len() == 2 && measured {
            if tracking {
                self.check_side(t_sim);
            } else {
                self.side_in_doubt = false;
                self.side_clear = None;
                self.side_clear_since = None;
            }
        }
        if self.initialised && self.cfg.max_speed_mps > 0.0 {
            // A person walks, at most runs: a faster track is the filter
            // running off (after the ranges' across-line part misled it), and
            // at that speed it follows the mirror image of a person standing
            // beside a turning team. Seen without: 160 m errors (narrow-gap).
            self.kf.limit_speed(self.cfg.max_speed_mps);
        }
        if measured {
            self.status = Status::Ok;
            self.coast_s = 0.0;
        } else if self.initialised {
            self.coast_s += dt;
            if self.status == Status::Lost || self.coast_s > self.cfg.coast_to_lost_s {
                self.status = Status::Lost;
                self.kf.freeze_velocity();
            } else {
                self.status = Status::Coasting;
            }
        }

        self.range_rejects.merge(&rejected);
        let mut e = self.state_estimate(t_sim, seq);
        e.candidates = cands.pos;
        e.n_candidates = cands.n;
        e.chosen = chosen.filter(|_| measured);
        e.pick = if e.chosen.is_some() { pick } else { Pick::None };
        e.merged = cands.merged;
        e.raw = e.chosen.map(|i| cands.pos[i]);
        e.ranges_valid = self.obs.len() as u32;
        e.ranges_used = cands.used;
        e.used_mask = cands.used_mask;
        e.ranges_rejected = rejected;
        let at = e.raw.unwrap_or(e.position);
        let mask = cands.used_mask;
        e.crb_m = if cands.used >= 2 {
            snapshot_crb(
                self.obs
                    .iter()
                    .filter(|o| mask & (1 << o.robot_id) != 0)
                    .map(|o| o.anchor),
                at,
                self.cfg.sigma_m,
                self.cfg.dz_m,
            )
        } else {
            CRB_CAP_M
        };
        self.last = Some(e);
        e
    }

    fn check_sample(
        &self,
        t_sim: f64,
        seq: u64,
        v_front: Vec2,
        p_mid: Vec2,
    ) -> Option<UpdateReject> {
        if !t_sim.is_finite() {
            return Some(UpdateReject::NonFiniteTime);
        }
        if let Some(last) = self.last_seq {
            if seq == last {
                return Some(UpdateReject::DuplicateSeq);
            }
            if seq < last {
                return Some(UpdateReject::OutOfOrderSeq);
            }
        }
        if self.last_t.is_some_and(|t| t_sim < t) {
            return Some(UpdateReject::TimeBackwards);
        }
        if !(sane(v_front) && sane(p_mid)) {
            return Some(UpdateReject::BadFormation);
        }
        None
    }

    fn track_formation(&mut self, dt: f64, p_mid: Vec2) {
        if let Some(prev) = self.last_p_mid {
            if dt > 0.0 {
                let v = (p_mid - prev) / dt;
                let speed = v.norm();
                if speed.is_finite() && speed > MIN_FORMATION_SPEED_MPS {
                    self.formation_dir = Some(v / speed);
                }
            }
        }
        self.last_p_mid = Some(p_mid);
    }

    fn validate_ranges(
        &mut self,
        t_sim: f64,
        ranges: &[RangeMeasurement],
        rejected: &mut RangeRejectCounts,
    ) {
        self.obs.clear();
        self.seen.iter_mut().for_each(|s| *s = false);
        let buffer = self.cfg.buffer_m();
        for m in ranges {
            let reason = if (m.robot_id as usize) >= self.n_robots_max {
                Some(RangeReject::UnknownRobot)
            } else if !sane(m.anchor) {
                Some(RangeReject::BadAnchor)
            } else if !m.range_3d_m.is_finite() {
                Some(RangeReject::NonFinite)
            } else if m.range_3d_m < 0.0 {
                Some(RangeReject::Negative)
            } else if m.range_3d_m == 0.0 {
                Some(RangeReject::Zero)
            } else if m.range_3d_m > self.cfg.max_range_m {
                Some(RangeReject::TooLong)
            } else if self.seen[m.robot_id as usize] {
                Some(RangeReject::DuplicateRobot)
            } else {
                None
            };
            if let Some(r) = reason {
                rejected.add(r);
                continue;
            }
            self.seen[m.robot_id as usize] = true;
            self.noise.observe(m.robot_id as usize, t_sim, m.range_3d_m);
            let (r_in, r_out) = projection::project_shell(m.range_3d_m, self.cfg.dz_m, buffer);
            self.obs.push(RangeObs {
                robot_id: m.robot_id,
                anchor: m.anchor,
                range_3d_m: m.range_3d_m,
                annulus: Annulus {
                    center: m.anchor,
                    r_m: projection::project_range(m.range_3d_m, self.cfg.dz_m),
                    r_in,
                    r_out,
                },
            });
        }
    }

    /// The σ of this step: with exactly two ranges (the two-robot method,
    /// which has no redundancy to expose a wrong σ) the one the ranges
    /// show when it is larger than the configured one, else the configured
    /// one; the annuli follow. With three or more ranges the residual test
    /// rejects biased ranges, and a σ raised by their share (the estimate
    /// counts each once above its median) took the bench's 3 and 4 robots
    /// at σ = 0.05 m, 10 % NLOS from 0.077 / 0.058 m RMSE to 0.092 / 0.075 m.
    fn choose_sigma(&mut self) {
        let sigma = if self.base.sigma_from_ranges && self.obs.len() == 2 {
            // Never below the configured σ (a sensor's stated noise), never
            // absurd.
            self.noise
                .sigma()
                .clamp(self.base.sigma_m, self.base.sigma_m.max(MAX_SIGMA_M))
        } else {
            self.base.sigma_m
        };
        if sigma == self.cfg.sigma_m {
            return;
        }
        self.cfg.sigma_m = sigma;
        let (dz, buffer) = (self.cfg.dz_m, self.cfg.buffer_m());
        for o in &mut self.obs {
            let (r_in, r_out) = projection::project_shell(o.range_3d_m, dz, buffer);
            o.annulus.r_in = r_in;
            o.annulus.r_out = r_out;
        }
    }

    /// Forms this step's candidates (DESIGN 3.2, 3.3, 3.6).
    fn candidates(
        &mut self,
        prior: Option<(Vec2, Mat2)>,
        rejected: &mut RangeRejectCounts,
    ) -> CandidateSet {
        let n = self.obs.len();
        self.active.clear();
        self.active.extend(0..n);
        if n < 2 {
            return CandidateSet::empty();
        }
        if self.cfg.method == Method::CircleIntersection {
            return self.circle_candidates();
        }
        loop {
            if self.active.len() == 2 {
                return self.pair_candidates(self.active[0], self.active[1], prior.map(|p| p.0));
            }
            let mut sols = [None; 3];
            let n_sols = self.solve_from_seeds(&self.active, prior, &mut sols);
            let Some(best) = best_solution(&sols[..n_sols]) else {
                return CandidateSet::empty();
            };
            // Residual test (Baarda's w) on the ranges alone; with a
            // prediction, also temporal consistency (paper 2.1.2): a
            // solution the filter finds implausible points at a bad range
            // that the geometry alone cannot expose (three ranges in 2D have
            // one redundant degree of freedom, and a biased range at a
            // shallow angle moves the solution instead of the residual).
            let inconsistent = prior.is_some_and(|(p, cov)| {
                let d = best.position - p;
                let m = crb::inverse_floored(&(cov + best.covariance), 1e-12);
                (d.transpose() * m * d)[(0, 0)] > self.cfg.innovation_gate_chi2
            });
            if best.max_w > self.cfg.residual_threshold || inconsistent {
                let k = self.identify_outlier(prior);
                self.active.remove(k);
                rejected.add(RangeReject::Residual);
                continue;
            }
            return self.solutions_to_candidates(&sols[..n_sols], &best);
        }
    }

    /// Gauss–Newton from the region candidates of the widest usable pair
    /// and from the prior; returns how many distinct solutions were found.
    fn solve_from_seeds(
        &self,
        idx: &[usize],
        prior: Option<(Vec2, Mat2)>,
        out: &mut [Option<Solution>; 3],
    ) -> usize {
        let mut seeds = [Vec2::zeros(); 3];
        let mut n_seeds = 0;
        let pair = self.widest_pair_seeds(idx);
        // With an anchor off the widest pair's line the ranges themselves
        // resolve the mirror ambiguity, so with a prediction one seed (the
        // pair candidate on its side) is enough; otherwise both sides.
        let off_line = pair.is_some_and(|(_, _, a, b)| {
            let e = (b - a).normalize();
            idx.iter()
                .any(|&k| e.perp(&(self.obs[k].anchor - a)).abs() > self.cfg.min_baseline_m)
        });
        match (pair, prior) {
            (Some((l, r, _, _)), Some((p, _))) if off_line => {
                seeds[0] = if (l - p).norm() <= (r - p).norm() {
                    l
                } else {
                    r
                };
                n_seeds = 1;
            }
            (Some((l, r, _, _)), _) => {
                seeds[0] = l;
                seeds[1] = r;
                n_seeds = 2;
            }
            (None, Some((p, _))) => {
                seeds[0] = p;
                n_seeds = 1;
            }
            (None, None) => {}
        }
        let mut n = 0;
        for &seed in &seeds[..n_seeds] {
            let Some(s) = gauss_newton(&self.obs, idx, seed, self.cfg.dz_m, self.cfg.sigma_m)
            else {
                continue;
            };
            let dup = out[..n]
                .iter()
                .flatten()
                .any(|o| (o.position - s.position).norm() < 1e-3);
            if !dup {
                out[n] = Some(s);
                n += 1;
            }
        }
        n
    }

    /// Candidates of the widest anchor pair (in `idx`) whose annuli
    /// intersect, and that pair's anchors.
    fn widest_pair_seeds(&self, idx: &[usize]) -> Option<(Vec2, Vec2, Vec2, Vec2)> {
        let mut best: Option<(f64, Vec2, Vec2, Vec2, Vec2)> = None;
        for (a, &i) in idx.iter().enumerate() {
            for &j in &idx[a + 1..] {
                let sep = (self.obs[i].anchor - self.obs[j].anchor).norm();
                if best.is_some_and(|(s, ..)| s >= sep) {
                    continue;
                }
                let halves = match region_of_plausibility(
                    &self.obs[i].annulus,
                    &self.obs[j].annulus,
                    self.cfg.min_baseline_m,
                ) {
                    PairRegion::Empty => continue,
                    PairRegion::Split { left, right } | PairRegion::Merged { left, right, .. } => {
                        (left.candidate, right.candidate)
                    }
                };
                best = Some((
                    sep,
                    halves.0,
                    halves.1,
                    self.obs[i].anchor,
                    self.obs[j].anchor,
                ));
            }
        }
        best.map(|(_, l, r, a, b)| (l, r, a, b))
    }

    /// Index (into `self.active`) of the range to drop: leave each out,
    /// solve with the rest, and score the result by its χ² plus its
    /// Mahalanobis distance to the filter's prediction (temporal
    /// consistency, paper 2.1.2); without a prediction, by χ² minus the
    /// left-out range's squared normalised residual.
    fn identify_outlier(&mut self, prior: Option<(Vec2, Mat2)>) -> usize {
        let (dz, sigma) = (self.cfg.dz_m, self.cfg.sigma_m);
        let mut best = (f64::INFINITY, 0usize);
        for k in 0..self.active.len() {
            self.scratch.clear();
            self.scratch.extend(
                self.active
                    .iter()
                    .enumerate()
                    .filter(|&(a, _)| a != k)
                    .map(|(_, &i)| i),
            );
            let left_out = self.active[k];
            let mut sols = [None; 3];
            let n = if self.scratch.len() == 2 {
                let c = self.pair_candidates(self.scratch[0], self.scratch[1], prior.map(|p| p.0));
                for (s, slot) in sols.iter_mut().enumerate().take(c.n) {
                    let chi2 = self
                        .scratch
                        .iter()
                        .map(|&i| normalised_residual(&self.obs[i], c.pos[s], dz, sigma).powi(2))
                        .sum();
                    *slot = Some(Solution {
                        position: c.pos[s],
                        covariance: c.cov[s],
                        chi2,
                        max_w: 0.0,
                    });
                }
                c.n
            } else {
                let idx = std::mem::take(&mut self.scratch);
                let n = self.solve_from_seeds(&idx, prior, &mut sols);
                self.scratch = idx;
                n
            };
            for s in sols[..n].iter().flatten() {
                let score = match prior {
                    Some((p, cov)) => {
                        let d = s.position - p;
                        let m = crb::inverse_floored(&(cov + s.covariance), 1e-12);
                        s.chi2 + (d.transpose() * m * d)[(0, 0)]
                    }
                    None => {
                        s.chi2
                            - normalised_residual(&self.obs[left_out], s.position, dz, sigma)
                                .powi(2)
                    }
                };
                if score < best.0 {
                    best = (score, k);
                }
            }
        }
        best.1
    }

    fn solutions_to_candidates(&self, sols: &[Option<Solution>], best: &Solution) -> CandidateSet {
        let mut c = CandidateSet::empty();
        c.push(best.position, best.covariance);
        let merge_m = self.cfg.merge_separation_sigmas * self.cfg.sigma_m;
        let second = sols
            .iter()
            .flatten()
            .filter(|s| {
                s.position != best.position && s.chi2 <= best.chi2 + self.cfg.ghost_chi2_margin
            })
            .filter(|s| (s.position - best.position).norm() >= merge_m)
            .min_by(|a, b| a.chi2.total_cmp(&b.chi2));
        if let Some(s) = second {
            c.push(s.position, s.covariance);
        }
        self.mark_used(&mut c);
        c
    }

    /// The two-robot method (DESIGN 3.2–3.3) on ranges `i`, `j`. `lin`:
    /// the filter's prediction, where the measurement covariance is
    /// linearised (else at the candidate).
    fn pair_candidates(&self, i: usize, j: usize, lin: Option<Vec2>) -> CandidateSet {
        let mut c = CandidateSet::empty();
        let (oi, oj) = (&self.obs[i], &self.obs[j]);
        let (left, right, spread) =
            match region_of_plausibility(&oi.annulus, &oj.annulus, self.cfg.min_baseline_m) {
                PairRegion::Empty => return c,
                PairRegion::Split { left, right } => {
                    let g = left.area_centroid - right.area_centroid;
                    let mix = (left.covariance + right.covariance) * 0.5 + g * g.transpose() * 0.25;
                    (left, right, mix)
                }
                PairRegion::Merged {
                    merged,
                    left,
                    right,
                } => (left, right, merged.covariance),
            };
        // Measurement covariance: the linearised two-range covariance,
        // never wider than the whole region (it blows up along the normal of
        // the robots' line where the circles are tangent). It is evaluated
        // at the prediction (reflected to the candidate's side), as an EKF
        // would: near the line a candidate can sit far off it while the
        // person is on it, and the covariance at the candidate would then
        // claim an accuracy across the line that the geometry does not give.
        let (sigma, dz) = (self.cfg.sigma_m, self.cfg.dz_m);
        let e = (oj.anchor - oi.anchor).normalize();
        let at = lin.map_or(left.candidate, |p| {
            let rel = p - oi.anchor;
            if e.perp(&rel) >= 0.0 {
                p
            } else {
                oi.anchor + e * (2.0 * rel.dot(&e)) - rel
            }
        });
        let f = crb::fisher([oi.anchor, oj.anchor], at, sigma, dz);
        let cap = crb::sym_eigen(&spread).0.max((0.2 * sigma).powi(2));
        let r_left = clamp_cov(
            &crb::inverse_floored(&f, 1.0 / cap),
            (0.2 * sigma).powi(2),
            cap,
        );
        let mirror = |m: &Mat2| {
            // Reflection about the robots' line: R ↦ S R S, S = 2eeᵀ − I.
            let s = e * e.transpose() * 2.0 - Mat2::identity();
            s * m * s
        };
        let gap = left.candidate - right.candidate;
        let nrm = Vec2::new(-e.y, e.x);
        // The spread across the line at the prediction decides: measured
        // at the candidate instead, the walks gave 10-100 times more ghost
        // picks (a noisy candidate far off the line looks separable while
        // the person is on it).
        let across_std = (nrm.transpose() * r_left * nrm)[(0, 0)].max(0.0).sqrt();
        if gap.norm() >= self.cfg.merge_separation_sigmas * across_std {
            c.push(left.candidate, r_left);
            c.push(right.candidate, mirror(&r_left));
        } else {
            // The mirrored candidates are closer than their own spread across
            // the line: the noise cannot tell them apart, so they are one
            // candidate on the line with the two's mixture covariance.
            let half = gap * 0.5;
            let cov = (r_left + mirror(&r_left)) * 0.5 + half * half.transpose();
            c.push((left.candidate + right.candidate) * 0.5, cov);
            c.merged = true;
            c.along = Some(e);
        }
        c.used = 2;
        c.used_mask = (1 << oi.robot_id) | (1 << oj.robot_id);
        c.pair = Some((i, j));
        c.halves = [left.candidate, right.candidate];
        c.halves_cov = [r_left, mirror(&r_left)];
        c
    }

    /// The Kalman update from the pair `i`, `j` (see [`pair_update`]);
    /// where that fails to stay consistent with the ranges, from the
    /// half-region candidate nearest the prediction (eq. 2) instead.
    fn update_from_pair(&mut self, i: usize, j: usize, c: &CandidateSet, dt: f64) -> bool {
        let (oa, ob) = (&self.obs[i], &self.obs[j]);
        let Some(line) = PairLine::new(oa, ob, self.cfg.min_baseline_m) else {
            return false;
        };
        // Only for a two-robot team: with more, the residual test has had
        // its say and the pair left need not share a bias.
        let nlos_test = self.obs.len() == 2;
        let before = self.kf.clone();
        let (anchors, (sigma, dz)) = ([oa.anchor, ob.anchor], (self.cfg.sigma_m, self.cfg.dz_m));
        let ok = self.pair_or_candidate_update(i, j, &line, c, dt, nlos_test);
        if ok {
            // Two ranges never tell the side (see `pair_update`): whichever
            // way this step went (one range alone, the candidate), it must
            // not take the track across the line; the motion can. Seen: a
            // candidate step took a track 1.5 m behind the line to 2.2 m in
            // front in one step (the replays of `SIDE_INFO_STD_M`: 2042 →
            // 1902 ghost picks).
            let y0 = line.n.dot(&(before.position() - line.mid));
            let y1 = line.n.dot(&(self.kf.position() - line.mid));
            if y0 * y1 < 0.0 {
                self.kf.shorten_step(&before, 0.5 * y0 / (y0 - y1));
            }
        }
        let v_pred = before.velocity();
        if ok {
            // Scale this step's change of the across-line velocity by the
            // step's information across (SIDE_INFO_STD_M).
            let n = line.n;
            let f = crb::fisher(anchors, self.kf.position(), sigma, dz);
            let var_across = (n.transpose() * crb::inverse_floored(&f, 1e-12) * n)[(0, 0)];
            let w = (SIDE_INFO_STD_M * SIDE_INFO_STD_M / var_across.max(1e-12)).min(1.0);
            let v = self.kf.velocity();
            let dv = n.dot(&(v - v_pred));
            self.kf.set_velocity(v - n * ((1.0 - w) * dv));
        }
        ok
    }

    /// [`pair_update`], or where it fails to stay consistent with the
    /// ranges the half-region candidate nearest the prediction.
    fn pair_or_candidate_update(
        &mut self,
        i: usize,
        j: usize,
        line: &PairLine,
        c: &CandidateSet,
        dt: f64,
        nlos_test: bool,
    ) -> bool {
        let (oa, ob) = (&self.obs[i], &self.obs[j]);
        let line = *line;
        let step = pair_update(&mut self.kf, &line, oa, ob, &self.cfg, nlos_test);
        if step != PairStep::SideUnknown {
            self.side_unknown_s = 0.0;
        }
        match step {
            PairStep::Updated => true,
            PairStep::Failed => false,
            PairStep::SideUnknown => {
                let k =
                    ambiguity::min_displacement_pick(&c.halves, self.kf.position()).unwrap_or(0);
                // Along the robots' line only: the step failed because the
                // ranges' across-line part disagrees with the track, and the
                // candidate carries the same across-line part. Used in full
                // it pulled a track 2 m across in one step (its velocity by
                // 2 m/s) where the line swept over a person 6 m out, and the
                // track then followed the mirror (narrow-gap, dropped-obstacle).
                // A disagreement that lasts `SIDE_UNKNOWN_FULL_S` is the
                // track's, not the ranges': then the candidate in full (a
                // track held off across for good reached 19 m errors at
                // σ = 0.1 m on the bench's walks).
                let (z, r) = (c.halves[k], c.halves_cov[k]);
                let u = line.e;
                self.side_unknown_s += dt;
                let before = self.kf.clone();
                let (ok, reach) = if self.side_unknown_s > SIDE_UNKNOWN_FULL_S {
                    (self.kf.update(z, &r), (z - before.position()).norm())
                } else {
                    let along = u.dot(&(z - before.position())).abs();
                    (
                        self.kf.update_along(z, u, (u.transpose() * r * u)[(0, 0)]),
                        along,
                    )
                };
                // Never past the candidate (along the line: past its along
                // part): where the track's spread is large and correlated
                // the gain overshoots. Seen: an along-only step took a track
                // stuck on the line, spread 5.4 m across, 9 m across it; a
                // full one put a track 0.1 m from the line 14 m out, the
                // candidate 3.5 m out.
                let step = (self.kf.position() - before.position()).norm();
                if ok && step > reach {
                    self.kf.shorten_step(&before, reach / step);
                }
                ok
            }
        }
    }

    /// Two robots: the side of the robots' line after a passage where the
    /// track's side was in doubt (`SIDE_DOUBT_SIGMAS`). The ranges are the
    /// same from the track and from its mirror image about the line, at
    /// every step, so only the motion can tell them apart: where the line
    /// sweeps over a person (the team turns or translates across its bar)
    /// the mirror image moves with the line, the person does not. Both are
    /// scored against the last state whose side was clear, carried to now
    /// by the constant-velocity model (squared Mahalanobis distance), and
    /// the track is mirrored when its image is the more plausible one.
    fn check_side(&mut self, t: f64) {
        let (a, b) = (self.obs[0].anchor, self.obs[1].anchor);
        let Some(e) = (b - a).try_normalize(1e-9) else {
            return;
        };
        let mid = (a + b) * 0.5;
        let n = Vec2::new(-e.y, e.x);
        let p = self.kf.position();
        let pc = self.kf.position_covariance();
        let y = n.dot(&(p - mid));
        let sy = (n.transpose() * pc * n)[(0, 0)].max(0.0).sqrt();
        if !self.side_in_doubt {
            if y.abs() < SIDE_DOUBT_SIGMAS * sy {
                self.side_in_doubt = true;
                return;
            }
            let held = self
                .side_clear_since
                .is_some_and(|t0| t - t0 < SIDE_CLEAR_HOLD_S);
            if !held {
                self.side_clear_since = None;
                self.side_clear = Some((t, self.kf.clone()));
            }
            return;
        }
        if y.abs() <= SIDE_CLEAR_SIGMAS * sy {
            return;
        }
        self.side_in_doubt = false;
        self.side_clear_since = Some(t);
        if let Some((t0, then)) = &self.side_clear {
            if t - t0 <= SIDE_LOOKBACK_S {
                let mut then = then.clone();
                then.predict(t - t0);
                let m = crb::inverse_floored(&(then.position_covariance() + pc), 1e-12);
                let nis = |q: Vec2| {
                    let d = q - then.position();
                    (d.transpose() * m * d)[(0, 0)]
                };
                if nis(p - n * (2.0 * y)) + SIDE_FLIP_MARGIN < nis(p) {
                    // The image's velocity is the line's doing, not the
                    // person's: restart from the clear state's.
                    self.kf.reflect(mid, e);
                    self.kf.set_velocity(then.velocity());
                    self.side_flips += 1;
                }
            }
        }
    }

    /// The brittle baseline: plain circle intersection of the widest pair;
    /// with more robots, least squares on all ranges from those crossings.
    fn circle_candidates(&self) -> CandidateSet {
        let n = self.obs.len();
        let mut best: Option<(f64, usize, usize)> = None;
        for i in 0..n {
            for j in i + 1..n {
                let sep = (self.obs[i].anchor - self.obs[j].anchor).norm();
                if sep >= self.cfg.min_baseline_m && best.is_none_or(|(s, _, _)| sep > s) {
                    best = Some((sep, i, j));
                }
            }
        }
        let Some((_, i, j)) = best else {
            return CandidateSet::empty();
        };
        let (oi, oj) = (&self.obs[i], &self.obs[j]);
        let (dz, sigma) = (self.cfg.dz_m, self.cfg.sigma_m);
        let ri = projection::project_range(oi.range_3d_m, dz);
        let rj = projection::project_range(oj.range_3d_m, dz);
        let Some(crossings) = circle::circle_intersection(oi.anchor, ri, oj.anchor, rj) else {
            return CandidateSet::empty();
        };
        if n == 2 {
            let mut c = CandidateSet::empty();
            for p in crossings {
                let f = crb::fisher([oi.anchor, oj.anchor], p, sigma, dz);
                c.push(p, crb::inverse_floored(&f, 1e-4));
            }
            c.used = 2;
            c.used_mask = (1 << oi.robot_id) | (1 << oj.robot_id);
            return c;
        }
        let mut sols = [None; 3];
        let mut n_sols = 0;
        for seed in crossings {
            if let Some(s) = gauss_newton(&self.obs, &self.active, seed, dz, sigma) {
                sols[n_sols] = Some(s);
                n_sols += 1;
            }
        }
        match best_solution(&sols[..n_sols]) {
            Some(b) => self.solutions_to_candidates(&sols[..n_sols], &b),
            None => CandidateSet::empty(),
        }
    }

    fn mark_used(&self, c: &mut CandidateSet) {
        c.used = self.active.len() as u32;
        c.used_mask = self
            .active
            .iter()
            .fold(0, |m, &i| m | (1 << self.obs[i].robot_id));
    }

    /// The two-phase filter (paper 2.1.2) or a baseline's rule.
    fn choose(
        &self,
        c: &CandidateSet,
        tracking: bool,
        v_front: Vec2,
        p_mid: Vec2,
    ) -> (Option<usize>, Pick) {
        let pos = &c.pos[..c.n];
        if c.n == 0 {
            return (None, Pick::None);
        }
        if c.n == 1 {
            return (Some(0), Pick::Single);
        }
        if !tracking && self.initialised && self.cfg.method == Method::RegionTwoPhase {
            // Re-initialisation after `Lost` with a track behind it: the
            // candidate nearest the held position. eq. (1) would pick the
            // ghost whenever the person is behind `v_front` (after a
            // hairpin the planner keeps the bar, see step 6 of the README).
            if let Some(i) = ambiguity::min_displacement_pick(pos, self.kf.position()) {
                return (Some(i), Pick::MinDisplacement);
            }
        }
        let front = match self.cfg.method {
            Method::RegionTwoPhase | Method::CircleIntersection => (!tracking).then_some(v_front),
            Method::FrontVectorOnly => Some(v_front),
            Method::VelocityOnly => Some(self.formation_dir.unwrap_or(v_front)),
        };
        if let Some(v) = front {
            if let Some(i) = ambiguity::front_vector_pick(pos, p_mid, v) {
                return (Some(i), Pick::FrontVector);
            }
        }
        if tracking {
            // eq. (2), with p̂(t−1) carried to t by the constant-velocity
            // model (the same as eq. 2 for small dt).
            if let Some(i) = ambiguity::min_displacement_pick(pos, self.kf.position()) {
                return (Some(i), Pick::MinDisplacement);
            }
        }
        (None, Pick::None)
    }

    /// The filter state as an estimate with no candidates.
    fn state_estimate(&self, t_sim: f64, seq: u64) -> Estimate {
        let (position, velocity, covariance) = if self.initialised {
            (
                self.kf.position(),
                self.kf.velocity(),
                self.kf.position_covariance(),
            )
        } else {
            (Vec2::zeros(), Vec2::zeros(), Mat2::identity() * 1.0e6)
        };
        Estimate {
            t_sim,
            seq,
            status: self.status,
            initialised: self.initialised,
            position,
            velocity,
            covariance,
            candidates: [Vec2::zeros(); 2],
            n_candidates: 0,
            chosen: None,
            pick: Pick::None,
            merged: false,
            raw: None,
            ranges_valid: 0,
            ranges_used: 0,
            used_mask: 0,
            ranges_rejected: RangeRejectCounts::default(),
            rejected_update: None,
            crb_m: self.last.map_or(CRB_CAP_M, |e| e.crb_m),
            coast_s: self.coast_s,
        }
    }
}

fn sane(v: Vec2) -> bool {
    v.iter().all(|c| c.is_finite() && c.abs() <= MAX_COORD_M)
}

fn best_solution(sols: &[Option<Solution>]) -> Option<Solution> {
    sols.iter()
        .flatten()
        .copied()
        .min_by(|a, b| a.chi2.total_cmp(&b.chi2))
}

/// Clamps the eigenvalues of a symmetric covariance into `[lo, hi]` (m²).
fn clamp_cov(c: &Mat2, lo: f64, hi: f64) -> Mat2 {
    let (l1, l2, v1) = crb::sym_eigen(c);
    let v2 = Vec2::new(-v1.y, v1.x);
    v1 * v1.transpose() * l1.clamp(lo, hi) + v2 * v2.transpose() * l2.clamp(lo, hi)
}

/// The frame of a pair's line: midpoint, unit vector from `a` to `b`,
/// its left normal, half the baseline.
#[derive(Clone, Copy, Debug)]
struct PairLine {
    mid: Vec2,
    e: Vec2,
    n: Vec2,
    a: f64,
}

impl PairLine {
    fn new(oa: &RangeObs, ob: &RangeObs, min_baseline_m: f64) -> Option<Self> {
        let half = (ob.anchor - oa.anchor) * 0.5;
        let a = half.norm();
        if !(a > 0.5 * min_baseline_m) {
            return None;
        }
        let e = half / a;
        Some(Self {
            mid: oa.anchor + half,
            e,
            n: Vec2::new(-e.y, e.x),
            a,
        })
    }
}

/// Extended-Kalman update of `kf` with one plane range `o` (σ `s_r`);
/// undone (false: the caller uses both ranges) when the step leaves the
/// prediction's spread, leaves
/// `o`'s annulus (by more than its width) or goes beyond the outer circle
/// of the biased range `long` (a positive bias: the person is inside it).
fn single_range_update(
    kf: &mut ConstantVelocityKf,
    o: &RangeObs,
    s_r: f64,
    long: &RangeObs,
    cfg: &Config,
) -> bool {
    let before = kf.clone();
    let c = o.anchor;
    let model = |p: Vec2| {
        let d = p - c;
        let rho = d.norm().max(1e-9);
        let g = d / rho;
        // Second row unused (zero Jacobian, huge noise): one measurement.
        (Vec2::new(rho, 0.0), Mat2::new(g.x, g.y, 0.0, 0.0))
    };
    let r = Mat2::new(s_r * s_r, 0.0, 0.0, 1.0);
    if kf
        .update_nonlinear(Vec2::new(o.annulus.r_m, 0.0), kf.position(), model, &r)
        .is_none()
    {
        return false;
    }
    let p = kf.position();
    let step = p - before.position();
    let spread = crb::inverse_floored(&before.position_covariance(), 1e-12);
    let w = o.annulus.r_out - o.annulus.r_in;
    let in_shell = (o.annulus.r_in - w..=o.annulus.r_out + w).contains(&(p - o.anchor).norm());
    let inside_long = (p - long.anchor).norm() <= long.annulus.r_out + w;
    if !(in_shell && inside_long)
        || (step.transpose() * spread * step)[(0, 0)] > cfg.innovation_gate_chi2
    {
        *kf = before;
        return false;
    }
    true
}

/// What [`pair_update`] did.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
enum PairStep {
    Updated,
    /// Not finite: state unchanged.
    Failed,
    /// The step left the prediction's spread: state unchanged, update
    /// with the candidate.
    SideUnknown,
}

/// The Kalman update of `kf` from one pair of ranges, sign-free across the
/// robots' line. In the frame of the line (`x` along it, `y` across) the two
/// plane ranges measure `x = (ρ_a² − ρ_b²)/(4a)` and
/// `y² = (ρ_a² + ρ_b²)/2 − x² − a²`; `y` itself only up to its sign. The
/// filter is updated with `(x, y²)`, an extended Kalman step at the
/// prediction with the second-order term (`E[y²] = ŷ² + P_yy`): the
/// measurement moves the estimate towards or away from the line, its
/// information about `y` fades near the line (`∂y²/∂y = 2y`) instead of
/// claiming an accuracy across it that the geometry does not give, and the
/// filter's motion carries the person from one side to the other. The
/// candidate on the prediction's side (eq. 2 for mirrored candidates) is
/// the same point.
fn pair_update(
    kf: &mut ConstantVelocityKf,
    line: &PairLine,
    oa: &RangeObs,
    ob: &RangeObs,
    cfg: &Config,
    nlos_test: bool,
) -> PairStep {
    let PairLine { mid, e, n, a } = *line;
    let (ra, rb) = (oa.annulus.r_m, ob.annulus.r_m);
    // σ of a plane range: the 3D σ stretched by d/ρ (projection).
    let floor = 0.1 * cfg.sigma_m.max(cfg.dz_m);
    let sa = cfg.sigma_m * oa.range_3d_m / ra.max(floor);
    let sb = cfg.sigma_m * ob.range_3d_m / rb.max(floor);
    // Temporal consistency per range (paper 2.1.2): a range longer than
    // the prediction allows by `nlos_sigmas` of its innovation σ is a
    // biased (NLOS) one; with two ranges the geometry cannot tell, the
    // track can. One: update with the other range alone (a circle:
    // sign-free too).
    let nlos_k = cfg.nlos_sigmas;
    let pc = kf.position_covariance();
    let long = |o: &RangeObs, s_r: f64| {
        let d = kf.position() - o.anchor;
        let rho = d.norm();
        if !(rho > 1e-9) {
            return false;
        }
        let g = d / rho;
        let s2 = (g.transpose() * pc * g)[(0, 0)] + s_r * s_r;
        o.annulus.r_m - rho > nlos_k * s2.sqrt()
    };
    // Not for a track hugging the line (closer to it than half its spread
    // across: step 7's ambiguous case): it predicts the ranges short. At
    // σ = 0.05 m: half → 0 ghost picks with NLOS, one spread → 1329.
    let y0 = n.dot(&(kf.position() - mid));
    let p_yy0 = (n.transpose() * pc * n)[(0, 0)].max(0.0);
    if nlos_test && y0.abs() >= 0.5 * p_yy0.sqrt() {
        match (long(oa, sa), long(ob, sb)) {
            // Both long: the prediction is short of both (a track hugging
            // the line, step 7), not two biases at once; update as usual.
            (true, false) if single_range_update(kf, ob, sb, oa, cfg) => return PairStep::Updated,
            (false, true) if single_range_update(kf, oa, sa, ob, cfg) => return PairStep::Updated,
            _ => {}
        }
    }
    let rel = kf.position() - mid;
    let (xp, yp) = (e.dot(&rel), n.dot(&rel));
    // Jacobian of (x, y²) by (ρ_a, ρ_b), at the prediction.
    let (pa, pb) = (
        ((xp + a).powi(2) + yp * yp).sqrt(),
        ((xp - a).powi(2) + yp * yp).sqrt(),
    );
    let ja = Vec2::new(pa / (2.0 * a), pa * (1.0 - xp / a));
    let jb = Vec2::new(-pb / (2.0 * a), pb * (1.0 + xp / a));
    let mut r = ja * ja.transpose() * (sa * sa) + jb * jb.transpose() * (sb * sb);
    let x_m = (ra * ra - rb * rb) / (4.0 * a);
    // E[ρ²] = ρ² + σ² and E[x²] = x² + var(x): an unbiased y²; negative
    // when the circles do not meet.
    let mut q_m =
        (ra * ra + rb * rb) * 0.5 - x_m * x_m - a * a - 0.5 * (sa * sa + sb * sb) + r[(0, 0)];
    // Second order: under the prediction E[y²] = ŷ² + P_yy and
    // var(y²) = 4ŷ²P_yy + 2P_yy²; to first order only, the expected y² is
    // too small near the line and the estimate is held off it.
    let p_yy = (n.transpose() * kf.position_covariance() * n)[(0, 0)].max(0.0);
    q_m -= p_yy;
    // The y² noise is inflated by `across_noise_factor` (its std by the
    // square root, the correlation with x kept): linearised at the
    // prediction rather than at the truth, and non-Gaussian near the line,
    // the plain value lets noisy y² steps bend the track's velocity where
    // the line sweeps over the person (see README).
    let f = cfg.across_noise_factor;
    // Only the part of the y² noise that is not shared with x is inflated:
    // the regression of x on y² (β = cov/var(y²)) and the variance of x
    // given y² stay. Inflating var(y²) alone (its covariance by √f) changed
    // β: where the line points at a person 6.6 m out (correlation 0.996)
    // the filter then took x − βy² as a 4 cm measurement while its error was
    // 20 cm, and put the difference into the position and velocity across
    // the line (the replays of `SIDE_INFO_STD_M`, doubt at 2/3: 41559 →
    // 2743 ghost picks with the other rules of README step 8).
    let beta = r[(0, 1)] / r[(1, 1)].max(1e-300);
    r[(0, 0)] += (f - 1.0) * beta * r[(0, 1)];
    r[(1, 1)] *= f;
    r[(0, 1)] *= f;
    r[(1, 0)] *= f;
    // The ranges' own y² noise, for the escape below.
    let var_q_ranges = r[(1, 1)];
    r[(1, 1)] += 2.0 * p_yy * p_yy;
    let model = |p: Vec2| {
        let rel = p - mid;
        let (x, y) = (e.dot(&rel), n.dot(&rel));
        // Rows: ∂x/∂p = eᵀ, ∂y²/∂p = 2y nᵀ.
        (
            Vec2::new(x, y * y),
            Mat2::new(e.x, e.y, 2.0 * y * n.x, 2.0 * y * n.y),
        )
    };
    // The ranges put the person clearly off the line (their y², before the
    // second-order term, over 3 of its σ, the ranges' own) while the
    // prediction sits on it (|ŷ| under a tenth of the measured distance,
    // its spread wider than that distance): linearised at the
    // prediction, y² has no slope there (y = 0 is a fixed point of the
    // filter) and the track would hug the line while the person walks off
    // it. Linearise on the prediction's side at the measured distance
    // instead (one step of the iterated filter); the side itself is only as
    // good as the prediction's. Seen at σ = 0.2 m: 104 m errors without.
    // Judged with the y² after the second-order term (−P_yy) and with
    // its noise after +2P_yy², the test could not pass once the spread was
    // wide, the case it is for: a track held on the line for 4 s, spread
    // 2.8 m, while the person stood 1.5 m off it (σ = 0.1 m), then put on
    // the mirror.
    let p_pred = kf.position();
    let mut p_lin = p_pred;
    let q_ranges = q_m + p_yy;
    if q_ranges > 3.0 * var_q_ranges.sqrt() && p_yy > q_ranges && 100.0 * yp * yp < q_ranges {
        let s = if yp < 0.0 { -1.0 } else { 1.0 };
        p_lin = p_pred + n * (s * q_ranges.sqrt() - yp);
    }
    let before = kf.clone();
    if kf
        .update_nonlinear(Vec2::new(x_m, q_m), p_lin, model, &r)
        .is_none()
    {
        return PairStep::Failed;
    }
    // Sign-free: the ranges move the track towards the line or away from
    // it, never across it; a linearised step can overshoot the line. Such
    // a step is shortened to end halfway to the line (the replays of
    // `SIDE_INFO_STD_M`, doubt at 2/3: 3369 → 2743 ghost picks).
    let y_new = n.dot(&(kf.position() - mid));
    if yp * y_new < 0.0 {
        kf.shorten_step(&before, 0.5 * yp / (yp - y_new));
    }
    // A step far outside the prediction's own spread is a linearisation
    // gone wrong (near the line y² bends); a track outside either annulus
    // (by more than its width) has left the region of plausibility. Either
    // way: undo the step, use the half-region candidate.
    let step = kf.position() - p_pred;
    let spread = crb::inverse_floored(&before.position_covariance(), 1e-12);
    let p_new = kf.position();
    let outside = [oa, ob].iter().any(|o| {
        let w = o.annulus.r_out - o.annulus.r_in;
        !((o.annulus.r_in - w..=o.annulus.r_out + w).contains(&(p_new - o.anchor).norm()))
    });
    if outside || (step.transpose() * spread * step)[(0, 0)] > cfg.innovation_gate_chi2 {
        *kf = before;
        return PairStep::SideUnknown;
    }
    PairStep::Updated
}

#[cfg(test)]
mod walk_tests;

#[cfg(test)]
mod tests {
    use super::*;

    const A0: Vec2 = Vec2::new(-0.6, 0.0);
    const A1: Vec2 = Vec2::new(0.6, 0.0);
    const FRONT: Vec2 = Vec2::new(0.0, 1.0);

    fn ranges_to(p: Vec2) -> [RangeMeasurement; 2] {
        [A0, A1].map(|a| RangeMeasurement {
            robot_id: if a == A0 { 0 } else { 1 },
            anchor: a,
            range_3d_m: ((p - a).norm_squared() + 0.36).sqrt(),
        })
    }

    fn finite(e: &Estimate) -> bool {
        e.position
            .iter()
            .chain(e.velocity.iter())
            .chain(e.covariance.iter())
            .chain(e.candidates.iter().flat_map(|c| c.iter()))
            .all(|v| v.is_finite())
            && e.crb_m.is_finite()
            && e.coast_s.is_finite()
    }

    #[test]
    fn initialises_in_front_then_follows_a_person_walking_to_the_side() {
        let mut per = Perception::new(Config::default(), 2).unwrap();
        let e = per.update(
            0.0,
            0,
            &ranges_to(Vec2::new(0.2, 1.5)),
            FRONT,
            Vec2::zeros(),
        );
        assert_eq!(
            (e.status, e.pick, e.n_candidates),
            (Status::Ok, Pick::FrontVector, 2)
        );
        assert!((e.position - Vec2::new(0.2, 1.5)).norm() < 1e-6);
        assert!((e.raw.unwrap() - e.position).norm() < 1e-9);
        assert!(e.crb_m > 0.05 && e.crb_m < 0.5);
        for k in 1..100 {
            let p = Vec2::new(0.2 + 0.02 * k as f64, 1.5);
            let e = per.update(0.02 * k as f64, k, &ranges_to(p), FRONT, Vec2::zeros());
            assert_eq!(e.status, Status::Ok);
            assert!(
                (e.position - p).norm() < 0.05,
                "{k}: {:?} vs {p:?}",
                e.position
            );
        }
        let e = per.update(
            2.0,
            100,
            &ranges_to(Vec2::new(2.2, 1.5)),
            FRONT,
            Vec2::zeros(),
        );
        assert_eq!(e.pick, Pick::MinDisplacement);
        assert!(
            (e.velocity - Vec2::new(1.0, 0.0)).norm() < 0.2,
            "{:?}",
            e.velocity
        );
    }

    #[test]
    fn coasts_without_ranges_then_is_lost_then_recovers_from_its_history() {
        let cfg = Config::default();
        let mut per = Perception::new(cfg.clone(), 2).unwrap();
        let p0 = Vec2::new(0.0, 1.5);
        for k in 0..50 {
            let p = p0 + Vec2::new(0.02 * k as f64, 0.0);
            per.update(0.02 * k as f64, k, &ranges_to(p), FRONT, Vec2::zeros());
        }
        let mut t = 0.98;
        let mut seq = 50;
        let mut last_cov = 0.0;
        let mut saw_coasting = false;
        while t < 0.98 + cfg.coast_to_lost_s - 0.05 {
            t += 0.02;
            seq += 1;
            let e = per.update(t, seq, &[], FRONT, Vec2::zeros());
            assert_eq!(e.status, Status::Coasting);
            assert_eq!(e.chosen, None);
            assert!(e.covariance.trace() > last_cov, "covariance must widen");
            last_cov = e.covariance.trace();
            saw_coasting = true;
        }
        assert!(saw_coasting);
        let mut lost_at = None;
        for _ in 0..10 {
            t += 0.02;
            seq += 1;
            let e = per.update(t, seq, &[], FRONT, Vec2::zeros());
            if e.status == Status::Lost {
                lost_at.get_or_insert(e.position);
                assert_eq!(e.velocity, Vec2::zeros());
                assert_eq!(e.position, lost_at.unwrap());
            }
        }
        assert!(
            lost_at.is_some(),
            "coasting past coast_to_lost_s must give Lost"
        );
        // The person reappears behind the old track, and behind `v_front`
        // (as after a hairpin: the planner keeps the bar): the track's
        // history re-initialises on the person's side; eq. 1 would take
        // the mirror image (-0.5, -2.0).
        let back = Vec2::new(-0.5, 2.0);
        let e = per.update(t + 0.02, seq + 1, &ranges_to(back), -FRONT, Vec2::zeros());
        assert_eq!(
            (e.status, e.pick, e.coast_s),
            (Status::Ok, Pick::MinDisplacement, 0.0)
        );
        assert!((e.position - back).norm() < 1e-6);
        // Without a track (never initialised) eq. 1 starts it.
        let mut fresh = Perception::new(cfg, 2).unwrap();
        let e = fresh.update(0.0, 0, &ranges_to(back), FRONT, Vec2::zeros());
        assert_eq!(e.pick, Pick::FrontVector);
        assert!((e.position - back).norm() < 1e-6);
    }

    #[test]
    fn one_valid_range_is_not_a_region() {
        let mut per = Perception::new(Config::default(), 2).unwrap();
        per.update(
            0.0,
            0,
            &ranges_to(Vec2::new(0.0, 1.5)),
            FRONT,
            Vec2::zeros(),
        );
        let r = ranges_to(Vec2::new(0.0, 1.5));
        let e = per.update(0.02, 1, &r[..1], FRONT, Vec2::zeros());
        assert_eq!(
            (e.status, e.n_candidates, e.ranges_valid),
            (Status::Coasting, 0, 1)
        );
    }

    #[test]
    fn every_kind_of_bad_range_is_rejected_and_counted() {
        let mut per = Perception::new(Config::default(), 2).unwrap();
        let good = ranges_to(Vec2::new(0.0, 1.5));
        let bad = |robot_id: u32, anchor: Vec2, range_3d_m: f64| RangeMeasurement {
            robot_id,
            anchor,
            range_3d_m,
        };
        let cases = [
            (bad(0, A0, f64::NAN), RangeReject::NonFinite),
            (bad(0, A0, f64::INFINITY), RangeReject::NonFinite),
            (bad(0, A0, -1.0), RangeReject::Negative),
            (bad(0, A0, 0.0), RangeReject::Zero),
            (bad(0, A0, 1.0e4), RangeReject::TooLong),
            (bad(7, A0, 1.6), RangeReject::UnknownRobot),
            (
                bad(0, Vec2::new(f64::NAN, 0.0), 1.6),
                RangeReject::BadAnchor,
            ),
            (bad(0, Vec2::new(1.0e9, 0.0), 1.6), RangeReject::BadAnchor),
            (good[1], RangeReject::DuplicateRobot),
        ];
        for (k, (m, reason)) in cases.iter().enumerate() {
            let e = per.update(
                k as f64 * 0.02,
                k as u64,
                &[good[0], good[1], *m],
                FRONT,
                Vec2::zeros(),
            );
            assert_eq!(e.ranges_rejected.get(*reason), 1, "{reason:?}");
            assert_eq!(e.ranges_rejected.total(), 1, "{reason:?}");
            assert_eq!((e.ranges_valid, e.status), (2, Status::Ok), "{reason:?}");
            assert!(finite(&e));
        }
        assert_eq!(per.range_rejects().non_finite, 2);
        assert_eq!(per.range_rejects().total(), cases.len() as u64);
    }

    #[test]
    fn bad_seq_time_and_formation_refuse_the_update_and_keep_the_state() {
        let mut per = Perception::new(Config::default(), 2).unwrap();
        let r = ranges_to(Vec2::new(0.0, 1.5));
        let ok = per.update(1.0, 10, &r, FRONT, Vec2::zeros());
        let cases = [
            (1.02, 10, FRONT, Vec2::zeros(), UpdateReject::DuplicateSeq),
            (1.02, 9, FRONT, Vec2::zeros(), UpdateReject::OutOfOrderSeq),
            (0.5, 11, FRONT, Vec2::zeros(), UpdateReject::TimeBackwards),
            (
                f64::NAN,
                11,
                FRONT,
                Vec2::zeros(),
                UpdateReject::NonFiniteTime,
            ),
            (
                1.02,
                11,
                Vec2::new(f64::NAN, 1.0),
                Vec2::zeros(),
                UpdateReject::BadFormation,
            ),
            (
                1.02,
                11,
                FRONT,
                Vec2::new(0.0, f64::INFINITY),
                UpdateReject::BadFormation,
            ),
        ];
        for (t, seq, v, p, reason) in cases {
            let e = per.update(t, seq, &r, v, p);
            assert_eq!(e.rejected_update, Some(reason));
            assert_eq!(
                (e.position, e.status, e.t_sim),
                (ok.position, ok.status, 1.0)
            );
            assert!(finite(&e));
        }
        let u = per.update_rejects();
        assert_eq!(
            (
                u.duplicate_seq,
                u.out_of_order_seq,
                u.time_backwards,
                u.non_finite_time,
                u.bad_formation
            ),
            (1, 1, 1, 1, 2)
        );
        // The order is kept: seq 11 at a later time is accepted.
        let e = per.update(1.02, 11, &r, FRONT, Vec2::zeros());
        assert_eq!((e.rejected_update, e.status), (None, Status::Ok));
    }

    #[test]
    fn garbage_input_never_panics_and_never_gives_nan() {
        use rand::{Rng, SeedableRng};
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(99);
        let mut per = Perception::new(Config::default(), 4).unwrap();
        let pick = |rng: &mut rand_chacha::ChaCha8Rng| match rng.random_range(0..8) {
            0 => f64::NAN,
            1 => f64::INFINITY,
            2 => -rng.random_range(0.0..10.0),
            3 => 0.0,
            4 => 1.0e12,
            _ => rng.random_range(0.0..8.0),
        };
        let mut t = 0.0;
        for seq in 0..5000u64 {
            t += rng.random_range(-0.01..0.05);
            let n = rng.random_range(0..6);
            let ranges: Vec<_> = (0..n)
                .map(|_| RangeMeasurement {
                    robot_id: rng.random_range(0..6),
                    anchor: Vec2::new(pick(&mut rng) - 4.0, pick(&mut rng) - 4.0),
                    range_3d_m: pick(&mut rng),
                })
                .collect();
            let v = Vec2::new(pick(&mut rng), pick(&mut rng));
            let e = per.update(t, seq ^ rng.random_range(0..2), &ranges, v, Vec2::zeros());
            assert!(finite(&e), "{e:?}");
        }
    }

    #[test]
    fn unsmoothed_candidates_reach_the_cramer_rao_bound() {
        use rand::{Rng, SeedableRng};
        let anchors = [A0, A1, Vec2::new(-0.6, -0.8), Vec2::new(0.6, -0.8)];
        let truth = Vec2::new(0.3, 1.6);
        for n in [2usize, 4] {
            let mut per = Perception::new(Config::default(), n).unwrap();
            let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(n as u64);
            let noise = rand_distr::Normal::new(0.0, 0.05).unwrap();
            let (mut sq, mut k) = (0.0, 0);
            for seq in 0..4000u64 {
                let ranges: Vec<_> = anchors[..n]
                    .iter()
                    .enumerate()
                    .map(|(i, a)| RangeMeasurement {
                        robot_id: i as u32,
                        anchor: *a,
                        range_3d_m: ((truth - a).norm_squared() + 0.36).sqrt() + rng.sample(noise),
                    })
                    .collect();
                let e = per.update(seq as f64 * 0.02, seq, &ranges, FRONT, Vec2::zeros());
                if let Some(raw) = e.raw {
                    sq += (raw - truth).norm_squared();
                    k += 1;
                }
            }
            let rmse = (sq / k as f64).sqrt();
            let crb = snapshot_crb(anchors[..n].iter().copied(), truth, 0.05, 0.6);
            let ratio = rmse / crb;
            // Seen: 2 robots 0.116 / 0.117 m = 0.996, 4 robots 0.0928 /
            // 0.0927 m = 1.001: both estimators are efficient here.
            assert!(
                k == 4000 && (0.9..1.15).contains(&ratio),
                "{n} robots: {rmse} / {crb} = {ratio}"
            );
        }
    }

    #[test]
    fn robot_count_is_checked() {
        assert!(Perception::new(Config::default(), 0).is_err());
        assert!(Perception::new(Config::default(), MAX_ROBOTS + 1).is_err());
        let bad = Config {
            sigma_m: 0.0,
            ..Config::default()
        };
        assert!(matches!(
            Perception::new(bad, 2),
            Err(PerceptionError::Config(_))
        ));
    }
}
