//! [`Perception`]: the stage's state and its update, one step in the order
//! of the README's "How a step works": check the sample and the ranges
//! (`input.rs`), predict, form candidates (`candidates.rs`), pick one
//! (`pick.rs`), update the filter (`pair.rs` for a pair of ranges, with the
//! side rules of `side.rs`), then the status and the estimate
//! (`estimate.rs`). Three or more robots on one line are first fused into
//! the two-robot case (`collinear.rs`).

use crate::candidates::CandidateSet;
use crate::kalman::ConstantVelocityKf;
use crate::multilateration::RangeObs;
use crate::{
    noise, Config, ConfigError, Estimate, Mat2, Method, RangeMeasurement, RangeRejectCounts,
    Status, UpdateRejectCounts, Vec2, MAX_ROBOTS,
};

#[derive(Debug, thiserror::Error, PartialEq)]
pub enum PerceptionError {
    #[error(transparent)]
    Config(#[from] ConfigError),
}

// The fields are `pub(crate)` because the step's parts are `impl
// Perception` blocks in their own files (`input.rs`, `candidates.rs`,
// `pick.rs`, `pair.rs`, `side.rs`, `estimate.rs`).
/// The perception stage's algorithm: one per stage process.
#[derive(Clone, Debug)]
pub struct Perception {
    /// The configuration as given.
    pub(crate) base: Config,
    /// The configuration in use: `base` with `sigma_m` from the ranges
    /// (`sigma_from_ranges`).
    pub(crate) cfg: Config,
    pub(crate) noise: noise::RangeNoise,
    pub(crate) n_robots_max: usize,
    pub(crate) obs: Vec<RangeObs>,
    pub(crate) active: Vec<usize>,
    pub(crate) scratch: Vec<usize>,
    pub(crate) seen: Vec<bool>,
    pub(crate) kf: ConstantVelocityKf,
    pub(crate) initialised: bool,
    pub(crate) status: Status,
    pub(crate) coast_s: f64,
    pub(crate) last_seq: Option<u64>,
    pub(crate) last_t: Option<f64>,
    pub(crate) last_p_mid: Option<Vec2>,
    pub(crate) formation_dir: Option<Vec2>,
    pub(crate) behind_s: f64,
    pub(crate) range_rejects: RangeRejectCounts,
    pub(crate) update_rejects: UpdateRejectCounts,
    /// Two-robot tracks mirrored by the side decision (`check_side`).
    pub(crate) side_flips: u64,
    pub(crate) last: Option<Estimate>,
    /// Time the two-range step has disagreed with the track in a row.
    pub(crate) side_unknown_s: f64,
    /// Two robots: the track's side of the robots' line is in doubt (it is
    /// closer to the line than `SIDE_DOUBT_SIGMAS` of its spread across).
    pub(crate) side_in_doubt: bool,
    /// The last filter state whose side was clear, and its time.
    pub(crate) side_clear: Option<(f64, ConstantVelocityKf)>,
    /// Two robots: the time the track left its last doubt, while it has
    /// not yet stayed clear for `SIDE_CLEAR_HOLD_S` (until then
    /// `side_clear` stays the state from before that doubt).
    pub(crate) side_clear_since: Option<f64>,
    /// This step's robots whose ranges were fused into the end robots'
    /// (`collinear.rs`; 0 when none were).
    pub(crate) fused_mask: u32,
    /// Per robot: the share of its recent two-range steps whose range the
    /// NLOS test found long, an exponential average over
    /// `NLOS_SHARE_TAU_S` (`pair.rs`); above `NLOS_SHARE_SEEN` the
    /// robot's ranges are judged at `nlos_seen_sigmas`.
    pub(crate) nlos_share: Vec<f64>,
    /// Three or more robots off one line: the time the fix of all ranges,
    /// consistent in itself, has contradicted the track since it last
    /// agreed (`candidates.rs`, `reacquisition`).
    pub(crate) fix_disagree_s: f64,
    /// Ranges on one line (two robots, or a bar's fused ends): the track
    /// was started from a candidate on the robots' line (mirrored
    /// candidates merged, or a single one), so it has no side yet; the
    /// first step with two distinct candidates picks one as a start does
    /// (`pick.rs`) and restarts the track there. `Some(None)`: a first
    /// start (eq. 1 picks); `Some(Some(p))`: a start after `Lost`, the
    /// candidate nearest the position `p` held before it.
    pub(crate) side_pending: Option<Option<Vec2>>,
    /// Time since the start that set `side_pending`, seconds; it lapses
    /// after `pick::SIDE_PENDING_MAX_S`.
    pub(crate) side_pending_s: f64,
}

impl Perception {
    /// `n_robots_max`: robot ids `0..n_robots_max` are known, at most
    /// [`MAX_ROBOTS`].
    pub fn new(cfg: Config, n_robots_max: usize) -> Result<Self, PerceptionError> {
        cfg.validate()?;
        if n_robots_max == 0 || n_robots_max > MAX_ROBOTS {
            return Err(ConfigError {
                key: "n_robots_max",
                value: n_robots_max as f64,
                rule: crate::config::ROBOT_COUNT_RULE,
            }
            .into());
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
            fused_mask: 0,
            nlos_share: vec![0.0; n_robots_max],
            fix_disagree_s: 0.0,
            side_pending: None,
            side_pending_s: 0.0,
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
        self.forget_side();
        self.side_pending = None;
        self.fix_disagree_s = 0.0;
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

        let tracking = self.predict(dt);
        let prior = tracking.then(|| (self.kf.position(), self.kf.position_covariance()));
        let cands = match self.reacquisition(prior, dt) {
            Some(c) => c,
            None => {
                self.fuse_collinear(prior, &mut rejected);
                self.candidates(prior, &mut rejected)
            }
        };
        let (chosen, pick, tracking) = self.pick(&cands, tracking, dt, v_front, p_mid);

        let measured = self.measure(&cands, chosen, tracking, dt, v_front);
        if self.cfg.method == Method::RegionTwoPhase && self.obs.len() == 2 && measured {
            if tracking {
                self.check_side(t_sim);
            } else {
                self.forget_side();
            }
        }
        if self.initialised && self.cfg.max_speed_mps > 0.0 {
            // A person walks, at most runs: a faster track is the filter
            // running off (after the ranges' across-line part misled it), and
            // at that speed it follows the mirror image of a person standing
            // beside a turning team. Seen without: 160 m errors (narrow-gap).
            self.kf.limit_speed(self.cfg.max_speed_mps);
        }
        self.advance_status(measured, dt);

        self.range_rejects.merge(&rejected);
        let e = self.step_estimate(
            t_sim,
            seq,
            &cands,
            chosen.filter(|_| measured),
            pick,
            rejected,
        );
        self.last = Some(e);
        e
    }

    /// Carries the filter to this step's time; returns whether it is
    /// tracking (initialised and not `Lost`).
    fn predict(&mut self, dt: f64) -> bool {
        if self.initialised && self.status != Status::Lost && dt > self.cfg.coast_to_lost_s {
            // A gap longer than the coast limit: extrapolating across it
            // would be fiction.
            self.status = Status::Lost;
            self.kf.freeze_velocity();
        }
        if self.initialised {
            self.kf.predict(dt);
        }
        self.initialised && self.status != Status::Lost
    }

    /// Updates (or, when not tracking, starts) the filter with the chosen
    /// candidate; returns whether the step was measured.
    fn measure(
        &mut self,
        cands: &CandidateSet,
        chosen: Option<usize>,
        tracking: bool,
        dt: f64,
        v_front: Vec2,
    ) -> bool {
        let mut measured = false;
        if let Some(i) = chosen {
            let (z, r) = (cands.pos[i], cands.cov[i]);
            if tracking && !cands.reacquire {
                let pair = cands
                    .pair
                    .filter(|_| self.cfg.method == Method::RegionTwoPhase);
                measured = match (pair, cands.along) {
                    (Some((i, j)), _) => self.update_from_pair(i, j, cands, dt),
                    // A merged candidate says nothing about the side of the
                    // robots' line (its mirror image is itself): update only
                    // along the line and let the prediction carry the person
                    // across it.
                    (None, Some(u)) => self.update_merged(z, u, r, v_front),
                    (None, None) => self.kf.update(z, &r),
                };
            } else {
                let held = self.initialised.then(|| self.kf.position());
                let on_line = self.cfg.method == Method::RegionTwoPhase
                    && self.obs.len() == 2
                    && (cands.n < 2 || cands.merged);
                self.side_pending = on_line.then_some(held);
                self.side_pending_s = 0.0;
                self.kf.reset(z, &r, self.cfg.init_velocity_std_mps);
                self.initialised = true;
                measured = true;
            }
        }
        measured
    }

    /// The update from a merged candidate `z` (covariance `r`) along the
    /// robots' line `u` only.
    fn update_merged(&mut self, z: Vec2, u: Vec2, r: Mat2, v_front: Vec2) -> bool {
        // Every measurement of this kind is its own mirror image, so the
        // side comes from the prior that the person is on the `v_front`
        // side (eq. 1's premise): a prediction that drifted behind the
        // line is mirrored to the front.
        let n = Vec2::new(-u.y, u.x);
        let across = n.dot(&(self.kf.position() - z)) * n.dot(&v_front).signum();
        let std = (n.transpose() * self.kf.position_covariance() * n)[(0, 0)]
            .max(0.0)
            .sqrt();
        // Only for a two-robot team: a pair left by the residual test
        // need not be the bar across `v_front`.
        if self.obs.len() == 2
            && self.cfg.front_side_sigmas > 0.0
            && across < -self.cfg.front_side_sigmas * std
        {
            self.kf.reflect(z, u);
        }
        self.kf.update_along(z, u, (u.transpose() * r * u)[(0, 0)])
    }

    /// The status after this step: `Ok` when measured, else `Coasting`
    /// until `coast_to_lost_s`, then `Lost` (velocity frozen).
    fn advance_status(&mut self, measured: bool, dt: f64) {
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
    }
}

#[cfg(test)]
mod tests {
    use crate::*;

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

    /// The corners of a 1.2 x 0.8 m table facing +y, robots 0-3 as
    /// `Team::layout` puts them (front right, front left, back left, back
    /// right), and their ranges to `p`, robot `biased` `bias` m long.
    fn table_ranges(p: Vec2, biased: usize, bias: f64) -> [RangeMeasurement; 4] {
        let corners = [(-0.6, 0.4), (0.6, 0.4), (0.6, -0.4), (-0.6, -0.4)];
        std::array::from_fn(|i| {
            let a = Vec2::new(corners[i].0, corners[i].1);
            RangeMeasurement {
                robot_id: i as u32,
                anchor: a,
                range_3d_m: ((p - a).norm_squared() + 0.36).sqrt()
                    + if i == biased { bias } else { 0.0 },
            }
        })
    }

    #[test]
    fn a_start_with_one_long_range_at_a_table_drops_that_range() {
        // The bench's walk that started 2.7 m off: robot 1's first range
        // +0.35 m, the person 1.9 m ahead of the table's centre.
        let truth = Vec2::new(0.0, 1.9);
        let mut per = Perception::new(Config::default(), 4).unwrap();
        let e = per.update(0.0, 0, &table_ranges(truth, 1, 0.35), FRONT, Vec2::zeros());
        assert!(e.initialised);
        assert!((e.position - truth).norm() < 0.05, "{:?}", e.position);
        assert_eq!(e.used_mask, 0b1101);
    }

    #[test]
    fn a_table_track_that_all_ranges_contradict_restarts_at_their_fix() {
        // Started (and held for 1 s) where every range put the person then:
        // 3 m to the left of where the ranges put them from t = 1 s on.
        let (wrong, truth) = (Vec2::new(-3.0, 1.5), Vec2::new(0.0, 1.9));
        let mut per = Perception::new(Config::default(), 4).unwrap();
        let mut step = |k: u64, p: Vec2| {
            per.update(
                0.02 * k as f64,
                k,
                &table_ranges(p, 9, 0.0),
                FRONT,
                Vec2::zeros(),
            )
        };
        for k in 0..50 {
            assert!((step(k, wrong).position - wrong).norm() < 0.05);
        }
        let mut restarted_at = None;
        for k in 50..150 {
            let e = step(k, truth);
            let err = (e.position - truth).norm();
            if restarted_at.is_none() && err < 0.05 {
                restarted_at = Some(k);
            }
            if let Some(r) = restarted_at {
                assert!(err < 0.05, "step {k} (restarted at {r}): {err} m off");
            }
        }
        // Disagreeing for REACQUIRE_S = 0.5 s of 50 Hz steps: the 25th.
        let r = restarted_at.expect("the track never reached the ranges' fix");
        assert!((70..=80).contains(&r), "restarted at step {r}");
    }

    #[test]
    fn a_track_started_on_the_robots_line_takes_its_side_from_the_front_vector() {
        // The first step's ranges put the person on the line between the
        // robots (one merged candidate); then the person stands 1.5 m in
        // front, and the track must go there, not to the mirror behind.
        let truth = Vec2::new(0.3, 1.5);
        let mut per = Perception::new(Config::default(), 2).unwrap();
        let e = per.update(
            0.0,
            0,
            &ranges_to(Vec2::new(0.3, 0.0)),
            FRONT,
            Vec2::zeros(),
        );
        assert!(e.initialised && e.n_candidates == 1 && e.position.y.abs() < 0.05);
        let mut e = e;
        for k in 1..100 {
            e = per.update(0.02 * k as f64, k, &ranges_to(truth), FRONT, Vec2::zeros());
            assert!(
                e.position.y > -0.05,
                "step {k}: behind the line at {:?}",
                e.position
            );
        }
        assert!((e.position - truth).norm() < 0.05, "{:?}", e.position);
    }
}
