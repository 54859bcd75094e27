//! The step's input: the range measurement, the checks of the sample
//! (seq, time, formation) and of each range (the [`crate::RangeReject`]
//! reasons), each valid range's projected annulus, the σ of this step
//! (`sigma_from_ranges`, README step 0) and the formation's direction of
//! travel.

use crate::multilateration::RangeObs;
use crate::{projection, Annulus, Perception, RangeReject, RangeRejectCounts, UpdateReject, Vec2};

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

impl RangeObs {
    /// A valid range with its projected annulus `d ± buffer` (see
    /// [`projection`]); `dz`: the tag's height above the anchors, metres.
    pub(crate) fn of(robot_id: u32, anchor: Vec2, range_3d_m: f64, dz: f64, buffer: f64) -> Self {
        let (r_in, r_out) = projection::project_shell(range_3d_m, dz, buffer);
        Self {
            robot_id,
            anchor,
            range_3d_m,
            annulus: Annulus {
                center: anchor,
                r_m: projection::project_range(range_3d_m, dz),
                r_in,
                r_out,
            },
        }
    }
}

/// Largest σ of one range taken from the ranges (`sigma_from_ranges`),
/// metres: beyond it the ranges are not UWB ranges of a walking person.
const MAX_SIGMA_M: f64 = 1.0;

/// Formation speed below which its direction is not trusted
/// ([`Method::VelocityOnly`](crate::Method::VelocityOnly)), m/s.
const MIN_FORMATION_SPEED_MPS: f64 = 0.05;

impl Perception {
    pub(crate) fn check_sample(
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

    pub(crate) fn track_formation(&mut self, dt: f64, p_mid: Vec2) {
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

    pub(crate) fn validate_ranges(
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
            self.obs.push(RangeObs::of(
                m.robot_id,
                m.anchor,
                m.range_3d_m,
                self.cfg.dz_m,
                buffer,
            ));
        }
    }

    /// The σ of this step: the one the ranges show when it is larger than
    /// the configured one, else the configured one; the annuli follow. For
    /// every team: with three or more robots off one line the configured
    /// σ made the residual test and the update trust ranges noisier than
    /// stated (bench walks, seeds 1-4, σ = 0.1 m told 0.05 m: four robots
    /// at a table 0.087 m RMSE clean, 0.089 m with 5 % NLOS, against
    /// 0.065 / 0.071 m with the measured σ; three 0.111 / 0.113 against
    /// 0.080 / 0.089 m). Its cost where the stated σ is right and NLOS
    /// raises the estimate (σ = 0.05 m, 10 % NLOS on every anchor): four
    /// at a table 0.0425 → 0.0443 m, three 0.0552 → 0.0531 m.
    pub(crate) fn choose_sigma(&mut self) {
        let sigma = if self.base.sigma_from_ranges {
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
}

pub(crate) fn sane(v: Vec2) -> bool {
    v.iter().all(|c| c.is_finite() && c.abs() <= MAX_COORD_M)
}
