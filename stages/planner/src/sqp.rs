//! The SQP iteration loop: linearise, solve the convex QP subproblem,
//! test KKT residuals, line-search the l1 merit, repeat within the
//! iteration cap and the optional deadline.

use crate::fallback::solve_with_clarabel;
use crate::line_search::{backtrack, directional_derivative, update_penalty};
use crate::linearisation::{Linearisation, Polygon, PARTS};
use crate::problem::{integrate, Problem, Tube};
use crate::qp::{at_mul, hess_mul, inf_norm, DenseQp, Hessian, HessianParts, QpData, QpError};
use crate::status::{Failure, QpBackend, SolveStatus};
use std::time::Instant;
use tandem_map::{Clock, Vec2};

/// Relative merit decrease counted as no progress, and how many such
/// iterations in a row end the SQP.
const STALL_TOL: f64 = 1e-9;
const STALL_ITERATIONS: usize = 3;

/// QP re-solves per SQP iteration when the step violates pruned facets.
const MAX_SCREENING_ROUNDS: usize = 3;

/// Budgets and tolerances of one solve.
#[derive(Clone, Copy, Debug)]
pub struct SqpSettings {
    pub max_iterations: usize,
    pub qp_max_iterations: usize,
    pub kkt_tol: f64,
    pub feasibility_tol: f64,
    pub step_tol: f64,
    /// A feasible iterate whose QP predicts a relative decrease below this
    /// has converged.
    pub predicted_reduction_tol: f64,
    pub qp_tol: f64,
    pub accept_violation: f64,
    pub activation: f64,
    pub facet_activation: f64,
    pub backend: QpBackend,
    /// Wall-clock budget (realtime runs only; `None` = iteration caps
    /// only, so lockstep runs and tests are reproducible).
    pub deadline: Option<Deadline>,
}

/// A realtime solve's two instants, and the clock they are read against.
#[derive(Clone, Copy, Debug)]
pub struct Deadline {
    /// Stop iterating (then one Clarabel subproblem may still run).
    pub iterate_until: Instant,
    /// The command is due: no QP starts after this, Clarabel is given only
    /// the time left before it, and a solve that runs out of it fails into
    /// the documented failure path (braking or the recovery plan).
    pub answer_by: Instant,
    /// The clock both instants are on and the solve reads: the process's
    /// monotonic clock in the product; a test injects its own to run out
    /// of time where it wants, whatever the machine's speed.
    pub clock: Clock,
}

impl Deadline {
    pub fn new(iterate_until: Instant, answer_by: Instant, clock: Clock) -> Self {
        Self {
            iterate_until,
            answer_by,
            clock,
        }
    }

    fn iterations_over(d: Option<Deadline>) -> bool {
        d.is_some_and(|d| d.clock.now() >= d.iterate_until)
    }

    /// Seconds left before `answer_by` (`None` without a deadline).
    pub fn time_left_s(d: Option<Deadline>) -> Option<f64> {
        d.map(|d| {
            d.answer_by
                .saturating_duration_since(d.clock.now())
                .as_secs_f64()
        })
    }

    pub fn answer_due(d: Option<Deadline>) -> bool {
        Self::time_left_s(d).is_some_and(|t| t <= 0.0)
    }
}

/// SQP workspace, sized for one (N, H) at construction.
pub struct Sqp {
    pub lin: Linearisation,
    qp: DenseQp,
    polygon: Polygon,
    /// Iterate; the caller writes the warm start here, the solve leaves the
    /// solution here.
    pub u: Vec<f64>,
    trial: Vec<f64>,
    delta: Vec<f64>,
    lambda: Vec<f64>,
    lambda_u: Vec<f64>,
    lambda_p: Vec<f64>,
    pos_trial: Vec<Vec2>,
    scratch: Vec<f64>,
    scratch2: Vec<f64>,
    scratch3: Vec<f64>,
    /// The last solve's final multipliers by row identity
    /// (`Linearisation::facet_index`, `Linearisation::row_slot`; NaN for
    /// rows it did not have), to start the next solve's first QP.
    warm_u: Vec<f64>,
    warm_p: Vec<f64>,
    /// Whether the last solve converged (its multipliers are worth
    /// starting from), and its plan.
    warm_valid: bool,
    warm_plan: Vec<f64>,
}

impl Sqp {
    /// Factors the interior point's `K_y` with `kind` from now on.
    pub fn set_kkt_factor(&mut self, kind: crate::qp::KktFactor) -> Result<(), QpError> {
        self.qp.set_kkt_factor(kind)
    }

    /// What factors `K_y` (`DenseQp::kkt_factor_name`).
    pub fn kkt_factor_name(&self) -> &'static str {
        self.qp.kkt_factor_name()
    }

    pub fn new(n_robots: usize, horizon: usize, obstacle_capacity: usize, sides: usize) -> Self {
        let n = 2 * n_robots * horizon;
        // The banded QP and the Clarabel subproblem read the Hessian's
        // parts; the condensed matrix is not needed.
        let mut lin = Linearisation::new(n_robots, horizon, obstacle_capacity, sides);
        lin.dense_hessian = false;
        let m_cap = 2 * sides * n_robots * horizon + (PARTS * obstacle_capacity + 1) * horizon;
        Self {
            lin,
            qp: DenseQp::new(n_robots, horizon, m_cap),
            polygon: Polygon::new(sides),
            u: vec![0.0; n],
            trial: vec![0.0; n],
            delta: vec![0.0; n],
            lambda: Vec::with_capacity(m_cap),
            lambda_u: Vec::with_capacity(m_cap),
            lambda_p: Vec::with_capacity(m_cap),
            pos_trial: vec![Vec2::zeros(); n_robots * horizon],
            scratch: vec![0.0; n],
            scratch2: vec![0.0; n],
            scratch3: vec![0.0; n],
            warm_u: Vec::with_capacity(2 * sides * n_robots * horizon),
            warm_p: Vec::with_capacity((PARTS * obstacle_capacity + 1) * horizon),
            warm_valid: false,
            warm_plan: vec![0.0; n],
        }
    }

    pub fn polygon(&self) -> &Polygon {
        &self.polygon
    }

    /// Total violation of the plan in `self.u` over the candidate obstacle
    /// pairs of the last solve (`Linearisation::total_violation_all`), the
    /// obstacles in `skip` left out; leaves its positions in
    /// `self.lin.pos`. Sum and largest violation.
    pub fn total_violation(&mut self, prob: &Problem, skip: &[usize]) -> (f64, f64) {
        integrate(prob, &self.u, &mut self.lin.pos);
        self.lin.constraint_values_u(prob, &self.u, &self.polygon);
        self.lin.total_violation_all(prob, skip)
    }

    /// The QP subproblem of the linearisation `lin` (Hessian as parts).
    pub(crate) fn qp_data<'a>(lin: &'a Linearisation, prob: &Problem) -> QpData<'a> {
        QpData {
            n_robots: prob.n_robots,
            horizon: prob.horizon,
            dt: prob.dt,
            hessian: Hessian::Parts(HessianParts {
                w_u: prob.weights.w_u,
                w_rate: prob.weights.w_rate,
                formation: &lin.formation,
                blocks: &lin.blocks,
            }),
            gradient: &lin.grad,
            urows: &lin.urows,
            urow_c: &lin.urow_c,
            rows: &lin.rows,
            row_c: &lin.row_c,
            row_coef: &lin.row_coef,
        }
    }

    /// Relative KKT residual at the current linearisation with multipliers
    /// `lambda`: max of stationarity, complementarity and violation.
    fn kkt_residual(&mut self, prob: &Problem) -> (f64, f64) {
        let qp = Self::qp_data(&self.lin, prob);
        at_mul(&qp, &self.lambda, &mut self.scratch, &mut self.scratch2);
        let g_inf = self.lin.grad.iter().fold(1.0f64, |a, &g| a.max(g.abs()));
        let mut stat = 0.0f64;
        for j in 0..self.scratch.len() {
            stat = stat.max((self.lin.grad[j] + self.scratch[j]).abs());
        }
        let m = qp.m();
        let mut comp = 0.0f64;
        for r in 0..m {
            comp = comp.max(self.lambda[r] * qp.rhs(r).abs());
        }
        ((stat.max(comp)) / g_inf, self.lin.max_violation())
    }

    /// Solves from the warm start in `self.u`. On return `self.u` holds the
    /// plan (unless `failure` is set) and `self.lin.pos` its positions.
    /// The SQP iteration (linearise, KKT test, QP step, penalty, line
    /// search, stall and convergence tests) stays one loop on purpose: its
    /// exits are the algorithm, and reading them in one place is the check.
    pub fn solve(&mut self, prob: &Problem, tube: Tube<'_>, s: &SqpSettings) -> SolveStatus {
        let mut st = SolveStatus::default();
        self.qp.ipm.max_iterations = s.qp_max_iterations;
        self.qp.ipm.tolerance = s.qp_tol;
        // The first QP starts from the last solve's multipliers when this
        // solve continues it. A start holding one velocity per robot over
        // the horizon is a cold start (the planner's without a previous
        // plan, an instance's re-solve): it starts cold, so that a cold
        // solve does not depend on what was solved before.
        let q = 2 * prob.n_robots;
        let held = self.u.chunks_exact(q).all(|step| step == &self.u[..q]);
        let warm_multipliers = self.warm_valid && !held;
        let shift = if warm_multipliers {
            self.plan_shift(q)
        } else {
            0
        };
        self.lin.begin(prob, s.activation, &self.u);
        self.lambda.clear();
        self.lambda_u.clear();
        self.lambda_p.clear();
        let mut have_lambda = false;
        let mut nu = 0.0f64;
        let mut converged = false;
        let mut stalls = 0;

        let mut it = 0;
        while it < s.max_iterations + 1 {
            self.linearise_here(prob, tube, s);
            // Multipliers in the current row layout (rows only grow; new
            // rows start at zero).
            self.lambda_u.resize(self.lin.urows.len(), 0.0);
            self.lambda_p.resize(self.lin.n_rows(), 0.0);
            if it == 0 && warm_multipliers {
                self.warm_first_multipliers(prob, shift);
            }
            self.lambda.clear();
            self.lambda.extend_from_slice(&self.lambda_u);
            self.lambda.extend_from_slice(&self.lambda_p);
            if have_lambda {
                let (kkt, viol) = self.kkt_residual(prob);
                st.kkt_residual = kkt;
                if kkt <= s.kkt_tol && viol <= s.feasibility_tol {
                    converged = true;
                    break;
                }
            }
            if it == s.max_iterations {
                break;
            }
            if Deadline::iterations_over(s.deadline) {
                st.out_of_time = true;
                break;
            }
            it += 1;
            let backend = if st.fallback_used {
                QpBackend::Clarabel
            } else {
                s.backend
            };
            if !self.qp_step(prob, backend, s, &mut st) {
                st.failure = Some(Failure::QpFailed);
                break;
            }
            st.sqp_iterations += 1;
            have_lambda = true;
            let step_inf = inf_norm(&self.delta);
            if !step_inf.is_finite() {
                st.failure = Some(Failure::NotFinite);
                break;
            }
            let feasible = self.lin.max_violation() <= s.feasibility_tol;
            // The QP predicts no decrease: the iterate is a KKT point to
            // the accuracy the interior point delivers (its barrier
            // multipliers on ~m inactive rows leave an O(m·μ) residual that
            // the KKT test alone cannot get under).
            let flat = self.predicted_reduction(prob)
                <= s.predicted_reduction_tol * self.lin.terms.total.abs().max(1.0);
            let lambda_inf = self.lambda.iter().fold(0.0f64, |a, &l| a.max(l));
            nu = update_penalty(nu, lambda_inf);
            let (phi0, phi1) = self.take_step(prob, tube, nu);
            // Stagnation while infeasible (a pinned formation sliding along
            // an obstacle: the Gauss–Newton model misses the constraint's
            // curvature and the iterates creep): stop early and let the
            // fallback decide.
            stalls = if !feasible && phi0 - phi1 <= STALL_TOL * phi0.abs().max(1.0) {
                stalls + 1
            } else {
                0
            };
            if feasible && (step_inf <= s.step_tol || flat) {
                converged = true;
                break;
            }
            if stalls >= STALL_ITERATIONS {
                break;
            }
        }

        if !converged
            && st.failure.is_none()
            && !st.fallback_used
            && s.backend == QpBackend::Dense
            && !Deadline::answer_due(s.deadline)
        {
            self.clarabel_step(prob, tube, s, &mut st, nu);
        }
        st.converged = converged;
        self.evaluate_final(prob, tube, s, &mut st);
        self.keep_multipliers(prob, st.converged);
        st
    }

    /// Linearises the problem at the current iterate with the settings'
    /// activation distances and the current row multipliers.
    fn linearise_here(&mut self, prob: &Problem, tube: Tube<'_>, s: &SqpSettings) {
        self.lin.linearise(
            prob,
            tube,
            &self.u,
            &[],
            &self.polygon,
            s.activation,
            s.facet_activation,
            &self.lambda_p,
        );
    }

    /// Budget spent without convergence: one more subproblem through
    /// Clarabel (DESIGN section 5 fallback), taken with the line search.
    fn clarabel_step(
        &mut self,
        prob: &Problem,
        tube: Tube<'_>,
        s: &SqpSettings,
        st: &mut SolveStatus,
        nu: f64,
    ) {
        self.linearise_here(prob, tube, s);
        st.fallback_used = true;
        if self.qp_step(prob, QpBackend::Clarabel, s, st) {
            st.sqp_iterations += 1;
            let lambda_inf = self.lambda.iter().fold(0.0f64, |a, &l| a.max(l));
            let _ = self.take_step(prob, tube, update_penalty(nu, lambda_inf));
        } else {
            st.failure = Some(Failure::QpFailed);
        }
    }

    /// The returned iterate evaluated over every candidate pair: its cost,
    /// violation and row count; a non-finite or infeasible one fails.
    fn evaluate_final(
        &mut self,
        prob: &Problem,
        tube: Tube<'_>,
        s: &SqpSettings,
        st: &mut SolveStatus,
    ) {
        st.cost = Linearisation::cost(prob, tube, &self.u, &mut self.lin.pos);
        self.lin.constraint_values_u(prob, &self.u, &self.polygon);
        self.lin.update_rows(prob, s.activation, false);
        st.max_violation = self.lin.max_violation_all(prob);
        st.active_rows = self.lin.n_rows() as u32;
        if st.failure.is_none() {
            if !(st.cost.total.is_finite() && self.u.iter().all(|v| v.is_finite())) {
                st.failure = Some(Failure::NotFinite);
            } else if st.max_violation > s.accept_violation {
                st.failure = Some(Failure::Infeasible);
            }
        }
        if st.failure.is_some() {
            st.converged = false;
        }
    }

    /// Stores the final multipliers by row identity, and the plan, for the
    /// next solve.
    fn keep_multipliers(&mut self, prob: &Problem, converged: bool) {
        self.warm_valid = converged;
        if !converged {
            return;
        }
        self.warm_plan.copy_from_slice(&self.u);
        let sides = self.polygon.normals.len();
        self.warm_u.clear();
        self.warm_u.resize(self.lin.c_u.len(), f64::NAN);
        for (row, &l) in self.lin.urows.iter().zip(&self.lambda_u) {
            self.warm_u[Linearisation::facet_index(prob, sides, row, row.k as usize)] = l;
        }
        self.warm_p.clear();
        self.warm_p.resize(Linearisation::row_slots(prob), f64::NAN);
        for (id, &l) in self.lin.rows.iter().zip(&self.lambda_p) {
            self.warm_p[Linearisation::row_slot(prob, id, id.k)] = l;
        }
    }

    /// Whole model steps the warm start in `u` is the last plan moved by
    /// (0, 1 or 2; the planner shifts it by the elapsed time): the one that
    /// matches the last plan best.
    fn plan_shift(&self, q: usize) -> usize {
        let h = self.u.len() / q;
        (0..3.min(h))
            .map(|s| {
                let len = (h - s) * q;
                let d: f64 = self.u[..len]
                    .iter()
                    .zip(&self.warm_plan[s * q..])
                    .map(|(a, b)| (a - b) * (a - b))
                    .sum();
                (s, d / len as f64)
            })
            .fold(
                (0, f64::INFINITY),
                |best, x| if x.1 < best.1 { x } else { best },
            )
            .0
    }

    /// The first QP's multipliers from the last solve's: the same row
    /// identity, at the step the warm start moved it to; rows it did not
    /// have start cold (1).
    fn warm_first_multipliers(&mut self, prob: &Problem, shift: usize) {
        let sides = self.polygon.normals.len();
        let h = prob.horizon;
        for (row, l) in self.lin.urows.iter().zip(self.lambda_u.iter_mut()) {
            let k = row.k as usize + shift;
            let w = if k < h {
                self.warm_u[Linearisation::facet_index(prob, sides, row, k)]
            } else {
                f64::NAN
            };
            *l = if w.is_nan() { 1.0 } else { w };
        }
        for (id, l) in self.lin.rows.iter().zip(self.lambda_p.iter_mut()) {
            let k = id.k + shift;
            let w = if k < h {
                self.warm_p
                    .get(Linearisation::row_slot(prob, id, k))
                    .copied()
                    .unwrap_or(f64::NAN)
            } else {
                f64::NAN
            };
            *l = if w.is_nan() { 1.0 } else { w };
        }
    }

    fn store_multipliers(
        all: &mut Vec<f64>,
        u: &mut Vec<f64>,
        p: &mut Vec<f64>,
        z: &[f64],
        mu: usize,
    ) {
        all.clear();
        all.extend_from_slice(z);
        u.clear();
        u.extend_from_slice(&z[..mu]);
        p.clear();
        p.extend_from_slice(&z[mu..]);
    }

    /// Model decrease `−(gᵀδ + ½ δᵀHδ)` predicted by the last QP.
    fn predicted_reduction(&mut self, prob: &Problem) -> f64 {
        let qp = Self::qp_data(&self.lin, prob);
        hess_mul(
            &qp,
            &self.delta,
            &mut self.scratch,
            &mut self.scratch2,
            &mut self.scratch3,
        );
        let quad: f64 = self
            .delta
            .iter()
            .zip(&self.scratch)
            .map(|(d, h)| d * h)
            .sum();
        let lin: f64 = self
            .delta
            .iter()
            .zip(&self.lin.grad)
            .map(|(d, g)| d * g)
            .sum();
        -(lin + 0.5 * quad)
    }

    /// Solves the QP at the current linearisation into `delta`/`lambda`.
    fn qp_step(
        &mut self,
        prob: &Problem,
        backend: QpBackend,
        s: &SqpSettings,
        st: &mut SolveStatus,
    ) -> bool {
        // Re-solve while the step overruns facets left out of the QP.
        for _ in 0..MAX_SCREENING_ROUNDS {
            let backend = if st.fallback_used {
                QpBackend::Clarabel
            } else {
                backend
            };
            if !self.qp_solve_once(prob, backend, s, st) {
                return false;
            }
            if !self
                .lin
                .screen_facets(prob, &self.polygon, &self.u, &self.delta, s.feasibility_tol)
            {
                return true;
            }
        }
        let backend = if st.fallback_used {
            QpBackend::Clarabel
        } else {
            backend
        };
        self.qp_solve_once(prob, backend, s, st)
    }

    fn qp_solve_once(
        &mut self,
        prob: &Problem,
        backend: QpBackend,
        s: &SqpSettings,
        st: &mut SolveStatus,
    ) -> bool {
        if Deadline::answer_due(s.deadline) {
            st.out_of_time = true;
            return false;
        }
        if backend == QpBackend::Dense {
            let qp = Self::qp_data(&self.lin, prob);
            // Multipliers of the last QP in this row layout (facet rows
            // added by screening sit at the end of the facet block).
            self.lambda_u.resize(self.lin.urows.len(), 0.0);
            self.lambda.clear();
            self.lambda.extend_from_slice(&self.lambda_u);
            self.lambda.extend_from_slice(&self.lambda_p);
            // Every velocity of a feasible step is within v_max (the speed
            // polygon), so the step is within v_max + ‖u‖∞ of the iterate:
            // the interior point's infeasibility certificate holds for the
            // full subproblem, the facets screening left out included.
            self.qp.ipm.step_bound = prob.v_max + inf_norm(&self.u);
            match self.qp.solve_warm(&qp, &self.lambda) {
                Ok(iters) => {
                    st.qp_iterations += iters;
                    self.delta.copy_from_slice(&self.qp.ipm.x);
                    Self::store_multipliers(
                        &mut self.lambda,
                        &mut self.lambda_u,
                        &mut self.lambda_p,
                        &self.qp.ipm.z,
                        self.lin.urows.len(),
                    );
                    return true;
                }
                Err((e, iters)) => {
                    st.qp_iterations += iters;
                    if e == QpError::Infeasible {
                        // Proven infeasible: Clarabel on the same QP would
                        // only prove it again (`PrimalInfeasible` after
                        // 20-35 of its iterations, 3-4 ms here).
                        return false;
                    }
                    st.fallback_used = true;
                }
            }
        }
        let qp = Self::qp_data(&self.lin, prob);
        let time_left = Deadline::time_left_s(s.deadline);
        match solve_with_clarabel(
            prob,
            &self.lin,
            &qp,
            s.qp_max_iterations.max(50) as u32,
            time_left,
        ) {
            Ok(step) => {
                st.qp_iterations += step.iterations;
                self.delta.copy_from_slice(&step.delta);
                Self::store_multipliers(
                    &mut self.lambda,
                    &mut self.lambda_u,
                    &mut self.lambda_p,
                    &step.multipliers,
                    self.lin.urows.len(),
                );
                true
            }
            Err((_, iters)) => {
                st.qp_iterations += iters;
                false
            }
        }
    }

    /// l1-merit backtracking along `delta`; updates `u`. Returns the merit
    /// before and after.
    fn take_step(&mut self, prob: &Problem, tube: Tube<'_>, nu: f64) -> (f64, f64) {
        let l1 = self.lin.l1_violation();
        let phi0 = self.lin.terms.total + nu * l1;
        let gd: f64 = self
            .lin
            .grad
            .iter()
            .zip(&self.delta)
            .map(|(g, d)| g * d)
            .sum();
        let deriv = directional_derivative(gd, nu, l1);
        let (u, delta, trial, pos) = (&self.u, &self.delta, &mut self.trial, &mut self.pos_trial);
        let lin = &self.lin;
        let polygon = &self.polygon;
        let step = backtrack(phi0, deriv, |alpha| {
            for j in 0..u.len() {
                trial[j] = u[j] + alpha * delta[j];
            }
            // `cost` leaves the trial positions in `pos`.
            let cost = Linearisation::cost(prob, tube, trial, pos);
            cost.total + nu * lin.l1_violation_at(prob, polygon, trial, pos)
        });
        let alpha = step.alpha;
        for j in 0..self.u.len() {
            self.u[j] += alpha * self.delta[j];
        }
        (phi0, step.merit)
    }
}
