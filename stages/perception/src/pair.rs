//! The Kalman update from one pair of ranges (README step 7): sign-free
//! across the robots' line (`pair_update`: `(x, y²)` in the line's frame;
//! one range alone where the other is NLOS), and where that step leaves
//! the ranges' region the half-region candidate nearest the prediction
//! (along the line only, at first).

use crate::candidates::CandidateSet;
use crate::kalman::ConstantVelocityKf;
use crate::multilateration::RangeObs;
use crate::side::SIDE_UNKNOWN_FULL_S;
use crate::{ambiguity, crb, Config, Mat2, Perception, Vec2};

impl Perception {
    /// The Kalman update from the pair `i`, `j` (see [`pair_update`]);
    /// where that fails to stay consistent with the ranges, from the
    /// half-region candidate nearest the prediction (eq. 2) instead.
    pub(crate) fn update_from_pair(
        &mut self,
        i: usize,
        j: usize,
        c: &CandidateSet,
        dt: f64,
    ) -> bool {
        let (oa, ob) = (&self.obs[i], &self.obs[j]);
        let Some(line) = PairLine::new(oa, ob, self.cfg.min_baseline_m) else {
            return false;
        };
        // Only for a two-robot team: with more, the residual test has had
        // its say and the pair left need not share a bias. Not for a bar's
        // two fused ends either: they come from one fit, whose long ranges
        // `fuse_collinear` has already dropped (README, "An anchor with
        // NLOS").
        let share = |o: &RangeObs| {
            self.nlos_share
                .get(o.robot_id as usize)
                .copied()
                .unwrap_or(0.0)
        };
        let nlos = NlosRule {
            test: self.obs.len() == 2 && self.fused_mask == 0,
            share: [share(oa), share(ob)],
        };
        let before = self.kf.clone();
        let (anchors, (sigma, dz)) = ([oa.anchor, ob.anchor], (self.cfg.sigma_m, self.cfg.dz_m));
        let ok = self.pair_or_candidate_update(i, j, &line, c, dt, nlos);
        if ok {
            self.no_step_across(&line, &before);
        }
        let v_pred = before.velocity();
        if ok {
            self.scale_across_velocity(&line, anchors, v_pred, sigma, dz);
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
        nlos: NlosRule,
    ) -> bool {
        let (oa, ob) = (&self.obs[i], &self.obs[j]);
        let ids = [oa.robot_id as usize, ob.robot_id as usize];
        let line = *line;
        let mut long = None;
        let step = pair_update(&mut self.kf, &line, (oa, ob), &self.cfg, nlos, &mut long);
        if let Some(long) = long {
            // 1 − e^(−dt/τ): the same time constant at any rate.
            let k = -(-dt.max(0.0) / NLOS_SHARE_TAU_S).exp_m1();
            for (id, l) in ids.into_iter().zip(long) {
                if let Some(s) = self.nlos_share.get_mut(id) {
                    *s += k * (f64::from(u8::from(l)) - *s);
                }
            }
        }
        if step != PairStep::SideUnknown {
            self.side_unknown_s = 0.0;
        }
        match step {
            PairStep::Updated => true,
            PairStep::Failed => false,
            PairStep::SideUnknown => self.candidate_update(&line, c, dt),
        }
    }

    /// The half-region candidate nearest the prediction (eq. 2), for a
    /// step where [`pair_update`] left the ranges' region: along the
    /// robots' line only until the disagreement has lasted
    /// `SIDE_UNKNOWN_FULL_S`, then in full.
    fn candidate_update(&mut self, line: &PairLine, c: &CandidateSet, dt: f64) -> bool {
        let k = ambiguity::min_displacement_pick(&c.halves, self.kf.position()).unwrap_or(0);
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

/// The frame of a pair's line: midpoint, unit vector from `a` to `b`,
/// its left normal, half the baseline.
#[derive(Clone, Copy, Debug)]
pub(crate) struct PairLine {
    pub(crate) mid: Vec2,
    pub(crate) e: Vec2,
    pub(crate) n: Vec2,
    pub(crate) a: f64,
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

/// The NLOS test of a pair update ([`nlos_update`]): whether to run it,
/// and each robot's NLOS share (above [`NLOS_SHARE_SEEN`] its lower cut,
/// above [`NLOS_SHARE_MAX`] no NLOS believed).
#[derive(Clone, Copy, Debug)]
struct NlosRule {
    test: bool,
    share: [f64; 2],
}

/// Time constant of a robot's NLOS share (`Perception::nlos_share`), s.
const NLOS_SHARE_TAU_S: f64 = 5.0;

/// A robot whose NLOS share is above this has its ranges judged at
/// `nlos_seen_sigmas`.
const NLOS_SHARE_SEEN: f64 = 0.05;

/// A robot whose ranges are long more often than this (its NLOS share) is
/// no longer believed to have NLOS: its ranges are used as they are until
/// the share has fallen back. NLOS comes and goes with the path between
/// tag and robot; a range long at most steps for seconds while the other
/// fits is the track off along the other's circle, and the test, judging
/// each range by that track, would keep it there. Seen: a track 5-12 m
/// off for 27 s (`integrated`, the realtime default run, after the team's
/// turn at the dropped box put it on the mirror), robot 1 long at 1120 of
/// 1400 steps by 0.3-1.8 m, no NLOS in the ranges. A robot with NLOS on
/// 30 % of its ranges reaches 0.31-0.36 (test
/// `only_a_robot_with_nlos_has_its_ranges_judged_at_the_lower_cut`).
/// Replays (perception README, "A track held off by the NLOS test"):
/// 0.3, 0.4, 0.5, 0.7 → 4, 6, 8, 11 runs over 1 m RMSE of 80 at
/// σ = 0.1 m with 5 % NLOS (11 without the bound); 0.5 adds a mirror
/// lock-in there, 0.3 is under the share of a robot with 30 % NLOS.
const NLOS_SHARE_MAX: f64 = 0.4;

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
    (oa, ob): (&RangeObs, &RangeObs),
    cfg: &Config,
    nlos: NlosRule,
    long: &mut Option<[bool; 2]>,
) -> PairStep {
    let PairLine { mid, e, n, a } = *line;
    let (ra, rb) = (oa.annulus.r_m, ob.annulus.r_m);
    // σ of a plane range: the 3D σ stretched by d/ρ (projection).
    let floor = 0.1 * cfg.sigma_m.max(cfg.dz_m);
    let sa = cfg.sigma_m * oa.range_3d_m / ra.max(floor);
    let sb = cfg.sigma_m * ob.range_3d_m / rb.max(floor);
    if nlos.test && nlos_update(kf, line, (oa, ob), (sa, sb), cfg, nlos, long) {
        return PairStep::Updated;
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
    inflate_y2_noise(&mut r, cfg.across_noise_factor);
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
    let p_pred = kf.position();
    let p_lin = linearisation_point(p_pred, n, yp, q_m + p_yy, var_q_ranges, p_yy);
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
    if left_region(kf, &before, p_pred, oa, ob, cfg) {
        *kf = before;
        return PairStep::SideUnknown;
    }
    PairStep::Updated
}

/// Temporal consistency per range (paper 2.1.2): a range longer than
/// the prediction allows by `nlos_sigmas` of its innovation σ is a
/// biased (NLOS) one; with two ranges the geometry cannot tell, the
/// track can. One: update with the other range alone (a circle:
/// sign-free too). Returns whether `kf` was updated so; `long_out` gets
/// which ranges are long at the plain cut, when the test judged them.
///
/// The cut is `nlos_seen_sigmas` for a robot seen to have NLOS (more
/// than [`NLOS_SHARE_SEEN`] of its recent ranges long at the plain cut):
/// where a range is often biased, a smaller excess already makes the bias
/// the likelier cause. At the plain cut, biases short of it got through
/// one after another, pulled the track away from the anchor, and so made
/// the next biased range look less long. Isolated bench, σ = 0.05 m,
/// robot 0 +0.3 m on 30 % of the steps, two robots, 8 seeds: 1.53-1.69x
/// the clean RMSE and one lock-in onto the mirror (15x) at one cut for
/// every robot; 1.14-1.21x and none so. The cost is where both robots
/// have NLOS and the noise is small: σ = 0.02 m, 10 % NLOS, 0.049 →
/// 0.059 m and 2 → 6 ghost picks (perception README, step 7).
fn nlos_update(
    kf: &mut ConstantVelocityKf,
    line: &PairLine,
    (oa, ob): (&RangeObs, &RangeObs),
    (sa, sb): (f64, f64),
    cfg: &Config,
    NlosRule { share, .. }: NlosRule,
    long_out: &mut Option<[bool; 2]>,
) -> bool {
    let PairLine { mid, n, .. } = *line;
    let pc = kf.position_covariance();
    // How many innovation σ the range is longer than the prediction.
    let excess = |o: &RangeObs, s_r: f64| {
        let d = kf.position() - o.anchor;
        let rho = d.norm();
        if !(rho > 1e-9) {
            return 0.0;
        }
        let g = d / rho;
        let s2 = (g.transpose() * pc * g)[(0, 0)] + s_r * s_r;
        (o.annulus.r_m - rho) / s2.sqrt()
    };
    // Not for a track hugging the line (closer to it than half its spread
    // across: step 7's ambiguous case): it predicts the ranges short. At
    // σ = 0.05 m: half → 0 ghost picks with NLOS, one spread → 1329.
    let y0 = n.dot(&(kf.position() - mid));
    let p_yy0 = (n.transpose() * pc * n)[(0, 0)].max(0.0);
    if y0.abs() >= 0.5 * p_yy0.sqrt() {
        let (ta, tb) = (excess(oa, sa), excess(ob, sb));
        // The share counts ranges long at the plain cut, whatever the cut
        // in use: a lowered cut does not keep itself lowered.
        *long_out = Some([ta > cfg.nlos_sigmas, tb > cfg.nlos_sigmas]);
        let long = |t: f64, share: f64| {
            let cut = if share > NLOS_SHARE_SEEN {
                cfg.nlos_seen_sigmas
            } else {
                cfg.nlos_sigmas
            };
            share <= NLOS_SHARE_MAX && t > cut
        };
        let (long_a, long_b) = (long(ta, share[0]), long(tb, share[1]));
        match (long_a, long_b) {
            // Both long: the prediction is short of both (a track hugging
            // the line, step 7), not two biases at once; update as usual.
            (true, false) if single_range_update(kf, ob, sb, oa, cfg) => return true,
            (false, true) if single_range_update(kf, oa, sa, ob, cfg) => return true,
            _ => {}
        }
    }
    false
}

/// The y² noise is inflated by `across_noise_factor` (its std by the
/// square root, the correlation with x kept): linearised at the
/// prediction rather than at the truth, and non-Gaussian near the line,
/// the plain value lets noisy y² steps bend the track's velocity where
/// the line sweeps over the person (see README).
/// `f` = `across_noise_factor`; `r`: the covariance of `(x, y²)`.
fn inflate_y2_noise(r: &mut Mat2, f: f64) {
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
}

/// Where `(x, y²)` is linearised: at the prediction, except where the
/// ranges put the person clearly off the line (their y², before the
/// second-order term, over 3 of its σ, the ranges' own) while the
/// prediction sits on it (|ŷ| under a tenth of the measured distance,
/// its spread wider than that distance): linearised at the
/// prediction, y² has no slope there (y = 0 is a fixed point of the
/// filter) and the track would hug the line while the person walks off
/// it. Linearise on the prediction's side at the measured distance
/// instead (one step of the iterated filter); the side itself is only as
/// good as the prediction's. Seen at σ = 0.2 m: 104 m errors without.
/// Judged with the y² after the second-order term (−P_yy) and with
/// its noise after +2P_yy², the test could not pass once the spread was
/// wide, the case it is for: a track held on the line for 4 s, spread
/// 2.8 m, while the person stood 1.5 m off it (σ = 0.1 m), then put on
/// the mirror.
/// `q_ranges`: the ranges' y², `var_q_ranges` its variance, `p_yy` the
/// prediction's across-line variance, `yp` its distance across.
fn linearisation_point(
    p_pred: Vec2,
    n: Vec2,
    yp: f64,
    q_ranges: f64,
    var_q_ranges: f64,
    p_yy: f64,
) -> Vec2 {
    let mut p_lin = p_pred;
    if q_ranges > 3.0 * var_q_ranges.sqrt() && p_yy > q_ranges && 100.0 * yp * yp < q_ranges {
        let s = if yp < 0.0 { -1.0 } else { 1.0 };
        p_lin = p_pred + n * (s * q_ranges.sqrt() - yp);
    }
    p_lin
}

/// Whether the pair step from `before` (at `p_pred`) to `kf` went far
/// outside the prediction's spread or left either annulus (by more than
/// its width).
fn left_region(
    kf: &ConstantVelocityKf,
    before: &ConstantVelocityKf,
    p_pred: Vec2,
    oa: &RangeObs,
    ob: &RangeObs,
    cfg: &Config,
) -> bool {
    let step = kf.position() - p_pred;
    let spread = crb::inverse_floored(&before.position_covariance(), 1e-12);
    let p_new = kf.position();
    let outside = [oa, ob].iter().any(|o| {
        let w = o.annulus.r_out - o.annulus.r_in;
        !((o.annulus.r_in - w..=o.annulus.r_out + w).contains(&(p_new - o.anchor).norm()))
    });
    outside || (step.transpose() * spread * step)[(0, 0)] > cfg.innovation_gate_chi2
}
