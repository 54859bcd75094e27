//! What one update produces: the [`Estimate`] (fixed size, `Copy`, never
//! NaN), its [`Status`] and the rule that chose its candidate ([`Pick`]);
//! and the filter state, with or without this step's candidates, as an
//! estimate.

use crate::candidates::CandidateSet;
use crate::{snapshot_crb, Mat2, Perception, RangeRejectCounts, UpdateReject, Vec2, CRB_CAP_M};
use serde::{Deserialize, Serialize};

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

/// Which rule chose the candidate this step.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub enum Pick {
    /// No candidate this step.
    None,
    /// Only one candidate (merged region or unambiguous multilateration).
    Single,
    /// eq. (1): alignment with the front vector (or, for
    /// [`Method::VelocityOnly`](crate::Method::VelocityOnly), with the
    /// formation's velocity).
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

impl Perception {
    /// The filter state as an estimate with no candidates.
    pub(crate) fn state_estimate(&self, t_sim: f64, seq: u64) -> Estimate {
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

    /// This step's estimate: the filter state with the step's candidates,
    /// the pick, the counts and the bound. `chosen`: the candidate the
    /// filter was updated with.
    pub(crate) fn step_estimate(
        &self,
        t_sim: f64,
        seq: u64,
        cands: &CandidateSet,
        chosen: Option<usize>,
        pick: Pick,
        rejected: RangeRejectCounts,
    ) -> Estimate {
        let mut e = self.state_estimate(t_sim, seq);
        e.candidates = cands.pos;
        e.n_candidates = cands.n;
        e.chosen = chosen;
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
        e
    }
}
