//! The obstacle rows' curvature: the Lagrangian Hessian `Σ_r λ_r ∇²c_r`
//! on the end robots (central differences of the analytic smd gradient)
//! that Gauss–Newton leaves out, and the projection onto the PSD cone that
//! keeps each step's position block, and with it the QP, convex.

use super::rows::part_value_at;
use super::{Linearisation, HUMAN};
use crate::problem::{Obstacle, Problem};
use tandem_map::Vec2;

/// Step of the central differences of the analytic smd gradient that give
/// a row's curvature, m.
const CURVATURE_FD_M: f64 = 1e-6;

/// Rows with a smaller multiplier add no curvature (inactive).
const CURVATURE_MIN_MULTIPLIER: f64 = 1e-6;

/// A finite-difference curvature larger than this (1/m) straddles a kink of
/// the smd (closest point jumping between features) and is dropped.
const CURVATURE_MAX: f64 = 50.0;

/// Hessian of row `(o, k, part)`'s value `margin − smd` with respect to
/// `[a; b]` (row-major 4 × 4), by central differences of the analytic
/// gradient. For a convex obstacle smd is convex in each end, so this is
/// negative semidefinite: the tangential curvature that lets SQP slide the
/// capsule round an obstacle. `None` at a kink or for a missing part.
pub(super) fn part_hessian(
    prob: &Problem,
    a: Vec2,
    b: Vec2,
    o: usize,
    k: usize,
    part: u8,
) -> Option<[f64; 16]> {
    let h = CURVATURE_FD_M;
    let mut m = [0.0; 16];
    for col in 0..4 {
        let mut e = [Vec2::zeros(); 2];
        e[col / 2][col % 2] = h;
        let (_, ga_p, gb_p) = part_value_at(prob, a + e[0], b + e[1], o, k, part)?;
        let (_, ga_m, gb_m) = part_value_at(prob, a - e[0], b - e[1], o, k, part)?;
        let d = [ga_p - ga_m, gb_p - gb_m];
        for row in 0..4 {
            m[row * 4 + col] = d[row / 2][row % 2] / (2.0 * h);
        }
    }
    for r in 0..4 {
        for c in 0..r {
            let v = 0.5 * (m[r * 4 + c] + m[c * 4 + r]);
            m[r * 4 + c] = v;
            m[c * 4 + r] = v;
        }
    }
    if m.iter().any(|v| !v.is_finite() || v.abs() > CURVATURE_MAX) {
        return None;
    }
    Some(m)
}

/// Projects the symmetric row-major `q × q` matrix `m` onto the PSD cone
/// (cyclic Jacobi eigen-decomposition, negative eigenvalues set to zero).
/// `v` is q × q scratch.
pub fn project_psd(m: &mut [f64], v: &mut [f64], q: usize) {
    v.iter_mut().for_each(|x| *x = 0.0);
    for i in 0..q {
        v[i * q + i] = 1.0;
    }
    let norm: f64 = m.iter().map(|x| x * x).sum::<f64>().sqrt();
    if norm == 0.0 {
        return;
    }
    for _sweep in 0..30 {
        let mut off = 0.0;
        for i in 0..q {
            for j in 0..i {
                off += m[i * q + j] * m[i * q + j];
            }
        }
        if off.sqrt() <= 1e-14 * norm {
            break;
        }
        for p in 0..q {
            for r in p + 1..q {
                let apr = m[p * q + r];
                if apr.abs() <= 1e-300 {
                    continue;
                }
                let theta = (m[r * q + r] - m[p * q + p]) / (2.0 * apr);
                let t = theta.signum() / (theta.abs() + (theta * theta + 1.0).sqrt());
                let t = if theta == 0.0 { 1.0 } else { t };
                let c = 1.0 / (t * t + 1.0).sqrt();
                let s = t * c;
                // m ← Jᵀ m J with the rotation in the (p, r) plane.
                for k in 0..q {
                    let mkp = m[k * q + p];
                    let mkr = m[k * q + r];
                    m[k * q + p] = c * mkp - s * mkr;
                    m[k * q + r] = s * mkp + c * mkr;
                }
                for k in 0..q {
                    let mpk = m[p * q + k];
                    let mrk = m[r * q + k];
                    m[p * q + k] = c * mpk - s * mrk;
                    m[r * q + k] = s * mpk + c * mrk;
                }
                for k in 0..q {
                    let vkp = v[k * q + p];
                    let vkr = v[k * q + r];
                    v[k * q + p] = c * vkp - s * vkr;
                    v[k * q + r] = s * vkp + c * vkr;
                }
            }
        }
    }
    // m ← V diag(max(λ, 0)) Vᵀ; the eigenvalues sit on m's diagonal.
    let mut lam = [0.0f64; 2 * MAX_CURVATURE_ROBOTS];
    for i in 0..q {
        lam[i] = m[i * q + i].max(0.0);
    }
    for i in 0..q {
        for j in 0..q {
            let mut acc = 0.0;
            for e in 0..q {
                acc += v[i * q + e] * lam[e] * v[j * q + e];
            }
            m[i * q + j] = acc;
        }
    }
}

/// Teams up to this size get the constraint curvature (the projection's
/// eigenvalues live on the stack).
pub const MAX_CURVATURE_ROBOTS: usize = 8;

impl Linearisation {
    /// Lagrangian Hessian of the obstacle rows: `Σ_r λ_r ∇²c_r` on the end
    /// robots' positions (rows of the previous QP with their multipliers
    /// `lambda_rows`). Gauss–Newton alone leaves out this (negative,
    /// tangential) curvature, and a formation pinned against an obstacle
    /// with the reference behind it then creeps round it over many SQP
    /// iterations. Each affected step's block, with formation, is
    /// projected onto the PSD cone so the QP stays convex.
    pub(super) fn add_constraint_curvature(&mut self, prob: &Problem, lambda_rows: &[f64]) {
        let n = prob.n_robots;
        let q = 2 * n;
        if !(2..=MAX_CURVATURE_ROBOTS).contains(&n) {
            return;
        }
        self.curved.iter_mut().for_each(|c| *c = false);
        for (r, &lam) in lambda_rows.iter().enumerate().take(self.rows.len()) {
            let id = self.rows[r];
            // The interior point leaves λ ~ μ/s > 0 on every inactive row;
            // and a box's capsule row is the least of its end and corner
            // rows, which carry its curvature (and need no parry query).
            if lam <= CURVATURE_MIN_MULTIPLIER
                || id.o == HUMAN
                || (id.part == 0 && matches!(prob.obstacles[id.o], Obstacle::Box { .. }))
            {
                continue;
            }
            let k = id.k;
            let (a, b) = (self.pos[k * n], self.pos[k * n + n - 1]);
            let Some(hs) = part_hessian(prob, a, b, id.o, k, id.part) else {
                continue;
            };
            self.curved[k] = true;
            let blk = &mut self.blocks[k * q * q..(k + 1) * q * q];
            // [a; b] are the coordinates 0, 1 and q−2, q−1.
            let map = [0, 1, q - 2, q - 1];
            for (ri, &gr) in map.iter().enumerate() {
                for (ci, &gc) in map.iter().enumerate() {
                    blk[gr * q + gc] += lam * hs[ri * 4 + ci];
                }
            }
        }
        if !self.curved.iter().any(|&c| c) {
            return;
        }
        for k in 0..prob.horizon {
            if !self.curved[k] {
                continue;
            }
            let blk = &mut self.blocks[k * q * q..(k + 1) * q * q];
            for (b, f) in blk.iter_mut().zip(&self.formation) {
                *b += f;
            }
            project_psd(blk, &mut self.eig, q);
            for (b, f) in blk.iter_mut().zip(&self.formation) {
                *b -= f;
            }
        }
    }
}
