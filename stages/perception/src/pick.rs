//! Which candidate (README step 6): the two-phase filter (paper 2.1.2:
//! eq. 1 at start, eq. 2 afterwards, the track's history after `Lost`),
//! the baselines' rules, and the re-initialisation of a two-robot track
//! left behind the robots' line (`behind_to_reinit_s`, off by default).

use crate::candidates::CandidateSet;
use crate::{ambiguity, Method, Perception, Pick, Vec2};

/// A start's side rule (eq. 1, or the held position) decides a track
/// started on the robots' line only this long after that start, seconds:
/// its premise, the person on the `v_front` side, holds at the start. A
/// person standing on the bar's extension stays on the line for seconds
/// and then steps off to either side; eq. 1 there put the track in front
/// of a person who was behind, and the team closed on them
/// (`tests/tests/person_safety.rs`, the bar's extension).
pub(crate) const SIDE_PENDING_MAX_S: f64 = 0.5;

impl Perception {
    /// This step's candidate (`choose`) and whether the filter
    /// keeps tracking: a two-robot track behind the robots' line while its
    /// mirror image is in front for `behind_to_reinit_s` (off by default)
    /// is re-initialised with eq. (1).
    pub(crate) fn pick(
        &mut self,
        cands: &CandidateSet,
        tracking: bool,
        dt: f64,
        v_front: Vec2,
        p_mid: Vec2,
    ) -> (Option<usize>, Pick, bool) {
        // A track started on the robots' line has no side yet: the first
        // two distinct candidates are picked as at a start (eq. 1, or the
        // held position after `Lost`) and the track restarts there. Taken
        // from the track instead, the side was a coin toss: a start whose
        // ranges put the person on the line (one range +0.36 m, bar of
        // three) left the track there, and the two-range steps never move
        // a track across the line (README step 8), so it stayed at the
        // line until the side rules put it on the mirror (3.4 m off).
        if self.side_pending.is_some() {
            self.side_pending_s += dt;
            if self.side_pending_s > SIDE_PENDING_MAX_S {
                self.side_pending = None;
            }
        }
        let start_side = self.side_pending.filter(|_| {
            tracking
                && cands.n == 2
                && !cands.merged
                && self.obs.len() == 2
                && self.cfg.method == Method::RegionTwoPhase
        });
        if let Some(held) = start_side {
            let pos = &cands.pos[..2];
            let start = match held {
                Some(p) => {
                    ambiguity::min_displacement_pick(pos, p).map(|i| (i, Pick::MinDisplacement))
                }
                None => ambiguity::front_vector_pick(pos, p_mid, v_front)
                    .map(|i| (i, Pick::FrontVector)),
            };
            if let Some((i, pick)) = start {
                return (Some(i), pick, false);
            }
        }
        let mut tracking = tracking;
        let (mut chosen, mut pick) = self.choose(cands, tracking, v_front, p_mid);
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
        (chosen, pick, tracking)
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
}
