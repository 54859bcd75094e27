//! This step's candidates (DESIGN 3.2, 3.3, 3.6; README steps 2–5): the
//! region of plausibility of a pair of ranges ([`crate::region`]), with
//! mirrored candidates merged where the noise cannot tell them apart; with
//! three or more ranges Gauss–Newton multilateration with the residual
//! test and a leave-one-out search for the bad range
//! ([`crate::multilateration`]), three off one line first through the
//! one-sided NLOS test against the prediction (README step 2b); the circle
//! baseline's plain crossings.
//! `CandidateSet` carries them, with their measurement covariances, to the
//! pick and the update.

use crate::multilateration::{gauss_newton, normalised_residual, Solution};
use crate::{
    circle, crb, projection, region_of_plausibility, Mat2, Method, PairRegion, Perception,
    RangeReject, RangeRejectCounts, Vec2,
};

/// Three or more robots off one line: a track that the fix of all ranges
/// contradicts while that fix is consistent in itself is restarted at the
/// fix once the disagreement has lasted this long, seconds (steps where
/// the fix is not decisive count neither way).
pub(crate) const REACQUIRE_S: f64 = 0.5;

/// Up to two candidates with their measurement covariances.
#[derive(Clone, Copy, Debug)]
pub(crate) struct CandidateSet {
    pub(crate) pos: [Vec2; 2],
    pub(crate) cov: [Mat2; 2],
    pub(crate) n: usize,
    pub(crate) merged: bool,
    /// Set for a merged pair candidate: the unit direction of the robots'
    /// line, the only direction in which it measures the person.
    pub(crate) along: Option<Vec2>,
    /// Set when the candidates come from one pair of ranges: their indices
    /// in `obs`.
    pub(crate) pair: Option<(usize, usize)>,
    /// A pair's two mirrored half-region candidates and covariances, also
    /// when they were merged into one.
    pub(crate) halves: [Vec2; 2],
    pub(crate) halves_cov: [Mat2; 2],
    pub(crate) used_mask: u32,
    pub(crate) used: u32,
    /// The track is restarted at the one candidate (`reacquisition`).
    pub(crate) reacquire: bool,
}

impl CandidateSet {
    pub(crate) fn empty() -> Self {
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
            reacquire: false,
        }
    }

    pub(crate) fn push(&mut self, p: Vec2, c: Mat2) {
        let finite = p.iter().chain(c.iter()).all(|v| v.is_finite());
        if self.n < 2 && finite {
            self.pos[self.n] = p;
            self.cov[self.n] = c;
            self.n += 1;
        }
    }
}

impl Perception {
    /// Forms this step's candidates (DESIGN 3.2, 3.3, 3.6).
    pub(crate) fn candidates(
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
        // Three ranges of a spread team, none dropped as long already (a
        // larger team's NLOS test leaves three): the NLOS test, ours only
        // (as `fuse_collinear`'s; the pick ablations are about two robots).
        let ours = self.cfg.method == Method::RegionTwoPhase;
        let mut long = prior
            .filter(|_| ours && n == 3 && rejected.residual == 0)
            .and_then(|prior| self.drop_long_active_range(prior));
        loop {
            if self.active.len() == 2 {
                let c = self.pair_candidates(self.active[0], self.active[1], prior.map(|p| p.0));
                match long.take() {
                    // The two left do not meet (their shells are narrow at
                    // a small σ): solve with all three after all.
                    Some(i) if c.n == 0 => {
                        self.active.push(i);
                        self.active.sort_unstable();
                        continue;
                    }
                    Some(_) => rejected.add(RangeReject::Residual),
                    None => {}
                }
                return c;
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
                innovation_chi2(best.position - p, &(cov + best.covariance))
                    > self.cfg.innovation_gate_chi2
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

    /// Three or more ranges off one line, a track (`prior`): restarts a
    /// track that the ranges have contradicted for [`REACQUIRE_S`]. The
    /// fix of all ranges is solved without the prediction (Gauss–Newton
    /// from both candidates of the widest pair); it is decisive when it
    /// passes the residual test and no distinct solution does. A decisive
    /// fix outside the prediction's gate (`innovation_gate_chi2`) adds the
    /// step's `dt` to the disagreement, one inside it clears it. The
    /// steps below cannot leave a wrong track on their own: the NLOS test
    /// and the gate judge the ranges by the prediction, so against a
    /// track started from a biased range (one NLOS range at the first
    /// fix) the consistent ranges look long or implausible, are dropped,
    /// and the pair left has a mirror image that agrees with the track
    /// (bench walks, four robots at a table, σ = 0.05 m, 10 % NLOS: 3.5 m
    /// off for the whole walk). A biased range that moves the fix
    /// without failing the residual test (three ranges, shallow angle)
    /// lasts as long as its bias; the restart then costs that bias.
    pub(crate) fn reacquisition(
        &mut self,
        prior: Option<(Vec2, Mat2)>,
        dt: f64,
    ) -> Option<CandidateSet> {
        let n = self.obs.len();
        let prior = prior.filter(|_| self.cfg.method == Method::RegionTwoPhase && n >= 3)?;
        if self.common_line().is_some() {
            return None;
        }
        self.active.clear();
        self.active.extend(0..n);
        let idx = std::mem::take(&mut self.active);
        let mut sols = [None; 3];
        let n_sols = self.solve_from_seeds(&idx, None, &mut sols);
        self.active = idx;
        let best = best_solution(&sols[..n_sols])?;
        let passes = |s: &Solution| s.max_w <= self.cfg.residual_threshold;
        let merge_m = self.cfg.merge_separation_sigmas * self.cfg.sigma_m;
        let rival = sols[..n_sols]
            .iter()
            .flatten()
            .any(|s| passes(s) && (s.position - best.position).norm() >= merge_m);
        if !passes(&best) || rival {
            return None;
        }
        let chi2 = innovation_chi2(best.position - prior.0, &(prior.1 + best.covariance));
        if chi2 <= self.cfg.innovation_gate_chi2 {
            self.fix_disagree_s = 0.0;
            return None;
        }
        self.fix_disagree_s += dt;
        if self.fix_disagree_s < REACQUIRE_S {
            return None;
        }
        self.fix_disagree_s = 0.0;
        let mut c = CandidateSet::empty();
        c.push(best.position, best.covariance);
        c.reacquire = true;
        self.mark_used(&mut c);
        Some(c)
    }

    /// Three ranges off one line (a spread team: a table's front corners
    /// and the middle of its back edge): the NLOS test of the collinear
    /// and larger teams (`drop_long_ranges`, a range longer than the
    /// prediction allows by `nlos_sigmas` of its innovation σ), leaving
    /// the range out of this step's solve (`active`) rather than `obs`, so
    /// that the pair left is solved as any leave-one-out subset is (its
    /// mirror image told apart by the prediction, not by a bar's side
    /// rules). The residual test alone cannot see it: with the person
    /// ahead of such a team a front corner's range has a redundancy of
    /// about 0.2, and a 0.3 m bias moves the fix ~0.5 m sideways while
    /// its residual stays under 3σ.
    /// Returns the range left out (its index in `obs`).
    fn drop_long_active_range(&mut self, prior: (Vec2, Mat2)) -> Option<usize> {
        let (k, z) = self
            .active
            .iter()
            .map(|&i| self.innovation(prior, &self.obs[i]))
            .enumerate()
            .max_by(|x, y| x.1.total_cmp(&y.1))
            .unwrap_or((0, 0.0));
        (z > self.cfg.nlos_sigmas).then(|| self.active.remove(k))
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
    /// consistency, paper 2.1.2); without a prediction, by χ² plus the
    /// left-out range's squared normalised residual when that range is
    /// short (NLOS only lengthens a range).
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
                        s.chi2 + innovation_chi2(s.position - p, &(cov + s.covariance))
                    }
                    None => {
                        // The subset's own fit, and the left-out range
                        // where it cannot be NLOS (shorter than the
                        // solution says); a long one costs next to nothing,
                        // which breaks ties towards the solution that
                        // agrees best with all ranges. Rewarding a large
                        // left-out residual instead favoured a subset's
                        // wrong local minimum, far from every range (4
                        // robots at a table, one range +0.35 m: χ² 244
                        // beat the right subset's 1.9, and the track
                        // started 2.7 m off).
                        let r = normalised_residual(&self.obs[left_out], s.position, dz, sigma);
                        s.chi2 + if r < 0.0 { r * r } else { 1e-3 * r * r }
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
    pub(crate) fn pair_candidates(&self, i: usize, j: usize, lin: Option<Vec2>) -> CandidateSet {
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
        c.used_mask = (1 << oi.robot_id) | (1 << oj.robot_id) | self.fused_mask;
        c.used = c.used_mask.count_ones();
        c.pair = Some((i, j));
        c.halves = [left.candidate, right.candidate];
        c.halves_cov = [r_left, mirror(&r_left)];
        c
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
}

/// The squared Mahalanobis distance of `d` under the covariance `s` (a
/// prediction's plus a solution's).
fn innovation_chi2(d: Vec2, s: &Mat2) -> f64 {
    (d.transpose() * crb::inverse_floored(s, 1e-12) * d)[(0, 0)]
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
