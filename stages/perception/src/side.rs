//! The side rules of a two-robot track (README step 8). The ranges are
//! the same from the track and from its mirror image about the robots'
//! line, and where the line points at the person one step's fix says next
//! to nothing across it: the side comes from the track's history and the
//! motion. Here: the tuned constants; a step's change of the across-line
//! velocity scaled by its information across (`scale_across_velocity`);
//! no step across the line (`no_step_across`); the side decision after a
//! doubt (`check_side`). The y² inflation and the along-only candidate
//! step are part of the pair update (`pair.rs`).

use crate::kalman::ConstantVelocityKf;
use crate::pair::PairLine;
use crate::{crb, Perception, Vec2};

/// Two ranges: the fallback step goes along the robots' line only until
/// the two-range step has disagreed with the track this long, seconds.
pub(crate) const SIDE_UNKNOWN_FULL_S: f64 = 0.5;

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
    /// Two robots: the side of the robots' line after a passage where the
    /// track's side was in doubt (`SIDE_DOUBT_SIGMAS`). The ranges are the
    /// same from the track and from its mirror image about the line, at
    /// every step, so only the motion can tell them apart: where the line
    /// sweeps over a person (the team turns or translates across its bar)
    /// the mirror image moves with the line, the person does not. Both are
    /// scored against the last state whose side was clear, carried to now
    /// by the constant-velocity model (squared Mahalanobis distance), and
    /// the track is mirrored when its image is the more plausible one.
    pub(crate) fn check_side(&mut self, t: f64) {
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

    /// Two ranges never tell the side (see `pair_update`): whichever
    /// way this step went (one range alone, the candidate), it must
    /// not take the track across the line; the motion can. Seen: a
    /// candidate step took a track 1.5 m behind the line to 2.2 m in
    /// front in one step (the replays of `SIDE_INFO_STD_M`: 2042 →
    /// 1902 ghost picks). `before`: the filter before this step.
    pub(crate) fn no_step_across(&mut self, line: &PairLine, before: &ConstantVelocityKf) {
        let y0 = line.n.dot(&(before.position() - line.mid));
        let y1 = line.n.dot(&(self.kf.position() - line.mid));
        if y0 * y1 < 0.0 {
            self.kf.shorten_step(before, 0.5 * y0 / (y0 - y1));
        }
    }

    /// Scales this step's change of the across-line velocity (from
    /// `v_pred`, the predicted one) by the step's information across
    /// (`SIDE_INFO_STD_M`) from the pair's `anchors`.
    pub(crate) fn scale_across_velocity(
        &mut self,
        line: &PairLine,
        anchors: [Vec2; 2],
        v_pred: Vec2,
        sigma: f64,
        dz: f64,
    ) {
        let n = line.n;
        let f = crb::fisher(anchors, self.kf.position(), sigma, dz);
        let var_across = (n.transpose() * crb::inverse_floored(&f, 1e-12) * n)[(0, 0)];
        let w = (SIDE_INFO_STD_M * SIDE_INFO_STD_M / var_across.max(1e-12)).min(1.0);
        let v = self.kf.velocity();
        let dv = n.dot(&(v - v_pred));
        self.kf.set_velocity(v - n * ((1.0 - w) * dv));
    }

    /// Forgets the side state (a new track's side is decided afresh).
    pub(crate) fn forget_side(&mut self) {
        self.side_in_doubt = false;
        self.side_clear = None;
        self.side_clear_since = None;
    }
}
