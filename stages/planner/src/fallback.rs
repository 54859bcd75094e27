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
    let nr = prob.n_robots;
    let h = prob.horizon;
    let n = prob.n_vars();
    let q = 2 * nr;
    let w = prob.weights;
    let nx = 2 * n;
    let pidx = |k: usize, e: usize| n + k * q + e;

    // P, upper triangle. Effort and rate on δu.
    let (mut pi, mut pj, mut pv) = (Vec::new(), Vec::new(), Vec::new());
    for k in 0..h {
        for i in 0..nr {
            let j = var(nr, k, i);
            let next = if k + 1 < h { 2.0 * w.w_rate } else { 0.0 };
            for d in 0..2 {
                pi.push(j + d);
                pj.push(j + d);
                pv.push(2.0 * w.w_u + 2.0 * w.w_rate + next);
                if k > 0 {
                    pi.push(j - 2 * nr + d);
                    pj.push(j + d);
                    pv.push(-2.0 * w.w_rate);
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
                    pi.push(pidx(k, a));
                    pj.push(pidx(k, c));
                    pv.push(v);
                }
            }
        }
    }
    let p_mat = CscMatrix::new_from_triplets(nx, nx, pi, pj, pv);
    let mut lin_cost = lin.grad_u.clone();
    lin_cost.extend(lin.grad_p.iter().flat_map(|g| [g.x, g.y]));

    // A: dynamics, then facet rows, then position rows.
    let (mut ai, mut aj, mut av) = (Vec::new(), Vec::new(), Vec::new());
    let mut b = Vec::new();
    for k in 0..h {
        for e in 0..q {
            let r = k * q + e;
            ai.push(r);
            aj.push(pidx(k, e));
            av.push(1.0);
            if k > 0 {
                ai.push(r);
                aj.push(pidx(k - 1, e));
                av.push(-1.0);
            }
            ai.push(r);
            aj.push(k * q + e);
            av.push(-prob.dt);
            b.push(0.0);
        }
    }
    let mut row = n;
    for (r, u) in qp.urows.iter().enumerate() {
        let j = u.j as usize;
        let a = u.a;
        for d in 0..2 {
            ai.push(row);
            aj.push(j + d);
            av.push(a[d]);
            if u.accel && u.k > 0 {
                ai.push(row);
                aj.push(j - 2 * nr + d);
                av.push(-a[d]);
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
                ai.push(row);
                aj.push(pidx(id.k, e));
                av.push(c);
            }
        }
        b.push(qp.rhs(mu + r));
        row += 1;
    }
    let m_ineq = row - n;
    let a_mat = CscMatrix::new_from_triplets(row, nx, ai, aj, av);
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
