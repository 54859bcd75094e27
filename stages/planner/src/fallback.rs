//! The fallback QP solver: the same QP subproblem handed to Clarabel in
//! its sparse, non-condensed form when the interior point fails.
//!
//! Non-condensed: variables `[δu; δp]` (2n) with the dynamics as n equality
//! rows `δp(k) − δp(k−1) − dt δu(k) = 0`. Clarabel is 2–5x faster on this
//! form than on the dense condensed one (notes/solver-crates.md). Settings
//! from the same notes: verbose and presolve off, iterative refinement off.

use crate::linearisation::{formation_block, Linearisation};
use crate::problem::{var, Problem};
use crate::qp::QpData;
use clarabel::algebra::CscMatrix;
use clarabel::solver::{
    DefaultSettingsBuilder, DefaultSolver, IPSolver, NonnegativeConeT, SolverStatus,
    SupportedConeT, ZeroConeT,
};

/// Clarabel's answer: the step δu and row multipliers, iterations.
pub struct ClarabelStep {
    pub delta: Vec<f64>,
    pub multipliers: Vec<f64>,
    pub iterations: u32,
}

#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[error("clarabel: {0}")]
pub struct ClarabelError(pub String);

/// Solves the subproblem of `qp` (built from `lin` at the current iterate)
/// with Clarabel. Allocates: it runs only when the dense QP failed.
pub fn solve_with_clarabel(
    prob: &Problem,
    lin: &Linearisation,
    qp: &QpData<'_>,
    max_iterations: u32,
    time_limit_s: Option<f64>,
) -> Result<ClarabelStep, (ClarabelError, u32)> {
    let n = prob.n_vars();
    let (p_mat, lin_cost) = cost(prob, lin);
    let (a_mat, b, m_ineq) = constraints(prob, qp);
    let cones: [SupportedConeT<f64>; 2] = [ZeroConeT(n), NonnegativeConeT(m_ineq)];
    let settings = DefaultSettingsBuilder::default()
        .verbose(false)
        .presolve_enable(false)
        .iterative_refinement_enable(false)
        .max_iter(max_iterations)
        .time_limit(time_limit_s.unwrap_or(f64::INFINITY))
        .tol_gap_abs(1e-8)
        .tol_gap_rel(1e-8)
        .tol_feas(1e-8)
        .build()
        .map_err(|e| (ClarabelError(format!("{e:?}")), 0))?;
    let mut solver = DefaultSolver::new(&p_mat, &lin_cost, &a_mat, &b, &cones, settings)
        .map_err(|e| (ClarabelError(format!("{e:?}")), 0))?;
    solver.solve();
    let sol = &solver.solution;
    let iterations = sol.iterations;
    match sol.status {
        SolverStatus::Solved | SolverStatus::AlmostSolved
            if sol.x.iter().all(|v| v.is_finite()) =>
        {
            Ok(ClarabelStep {
                delta: sol.x[..n].to_vec(),
                multipliers: sol.z[n..].iter().map(|z| z.max(0.0)).collect(),
                iterations,
            })
        }
        other => Err((ClarabelError(format!("{other:?}")), iterations)),
    }
}

/// A sparse matrix's entries in triplet form, for `CscMatrix::new_from_triplets`.
#[derive(Default)]
struct Triplets {
    i: Vec<usize>,
    j: Vec<usize>,
    v: Vec<f64>,
}

impl Triplets {
    fn push(&mut self, i: usize, j: usize, v: f64) {
        self.i.push(i);
        self.j.push(j);
        self.v.push(v);
    }

    fn into_csc(self, rows: usize, cols: usize) -> CscMatrix<f64> {
        CscMatrix::new_from_triplets(rows, cols, self.i, self.j, self.v)
    }
}

/// Column of δp(k)'s coordinate `e` in `[δu; δp]`.
fn p_index(prob: &Problem, k: usize, e: usize) -> usize {
    prob.n_vars() + k * 2 * prob.n_robots + e
}

/// The cost: P (upper triangle) and the linear term on `[δu; δp]`.
fn cost(prob: &Problem, lin: &Linearisation) -> (CscMatrix<f64>, Vec<f64>) {
    let (nr, h, w) = (prob.n_robots, prob.horizon, prob.weights);
    let q = 2 * nr;
    let nx = 2 * prob.n_vars();
    let mut p = Triplets::default();
    // Effort and rate on δu.
    for k in 0..h {
        for i in 0..nr {
            let j = var(nr, k, i);
            let next = if k + 1 < h { 2.0 * w.w_rate } else { 0.0 };
            for d in 0..2 {
                p.push(j + d, j + d, 2.0 * w.w_u + 2.0 * w.w_rate + next);
                if k > 0 {
                    p.push(j - 2 * nr + d, j + d, -2.0 * w.w_rate);
                }
            }
        }
    }
    // Formation plus the position blocks (tracking, clipped risk and the
    // obstacle rows' curvature) on δp(k): the same model as the dense QP.
    let form = formation_block(nr, w.w_f);
    for k in 0..h {
        let blk = &lin.blocks[k * q * q..(k + 1) * q * q];
        for a in 0..q {
            for c in a..q {
                let v = form[a * q + c] + blk[a * q + c];
                if v != 0.0 {
                    p.push(p_index(prob, k, a), p_index(prob, k, c), v);
                }
            }
        }
    }
    let mut lin_cost = lin.grad_u.clone();
    lin_cost.extend(lin.grad_p.iter().flat_map(|g| [g.x, g.y]));
    (p.into_csc(nx, nx), lin_cost)
}

/// A and b: the dynamics (equalities, the first n rows), then the facet
/// rows on δu, then the position rows on δp; and the number of
/// inequality rows.
fn constraints(prob: &Problem, qp: &QpData<'_>) -> (CscMatrix<f64>, Vec<f64>, usize) {
    let (nr, h, n) = (prob.n_robots, prob.horizon, prob.n_vars());
    let q = 2 * nr;
    let mut a = Triplets::default();
    let mut b = Vec::new();
    for k in 0..h {
        for e in 0..q {
            let r = k * q + e;
            a.push(r, p_index(prob, k, e), 1.0);
            if k > 0 {
                a.push(r, p_index(prob, k - 1, e), -1.0);
            }
            a.push(r, k * q + e, -prob.dt);
            b.push(0.0);
        }
    }
    let mut row = n;
    for (r, u) in qp.urows.iter().enumerate() {
        let j = u.j as usize;
        for d in 0..2 {
            a.push(row, j + d, u.a[d]);
            if u.accel && u.k > 0 {
                a.push(row, j - 2 * nr + d, -u.a[d]);
            }
        }
        b.push(qp.rhs(r));
        row += 1;
    }
    let mu = qp.urows.len();
    for (r, id) in qp.rows.iter().enumerate() {
        for e in 0..q {
            let c = qp.row_coef[r * q + e];
            if c != 0.0 {
                a.push(row, p_index(prob, id.k, e), c);
            }
        }
        b.push(qp.rhs(mu + r));
        row += 1;
    }
    (a.into_csc(row, 2 * n), b, row - n)
}
