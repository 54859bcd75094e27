//! What one solve reports (`PlannerStatus` in the pipeline): cost split by
//! term, iteration counts, fallback and failure flags, solve time.

use serde::{Deserialize, Serialize};

/// Cost of a plan, split by the terms of eq. (5) and eq. (7).
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct CostTerms {
    pub total: f64,
    pub effort: f64,
    pub rate: f64,
    /// Tracking, or the rendezvous term in wait mode.
    pub tracking: f64,
    pub formation: f64,
    pub risk: f64,
}

/// Which QP solver handles the SQP subproblems.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum QpBackend {
    /// The project's dense primal-dual interior point on faer (`qp/`).
    Dense,
    /// Clarabel on the sparse, non-condensed subproblem (`fallback`).
    Clarabel,
}

/// Why a plan was rejected (and the team brakes).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Failure {
    /// Both QP solvers failed on a subproblem (e.g. primal infeasible).
    QpFailed,
    /// The final iterate violates a constraint by more than
    /// `tolerances.accept_violation_m`.
    Infeasible,
    /// A non-finite number appeared.
    NotFinite,
}

/// Result of one planner solve.
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct SolveStatus {
    /// Cost of the returned plan (the braking plan on failure).
    pub cost: CostTerms,
    pub sqp_iterations: u32,
    /// Interior-point (or Clarabel) iterations summed over the SQP.
    pub qp_iterations: u32,
    /// KKT test passed.
    pub converged: bool,
    /// Clarabel was called on at least one subproblem.
    pub fallback_used: bool,
    /// `Some` when the plan was rejected: a braking command is returned,
    /// unless `recovery` is set.
    pub failure: Option<Failure>,
    /// The plan is infeasible (`failure` is `Infeasible`) but violates the
    /// constraints far less than braking would, so it is returned and
    /// driven instead: a formation a moving obstacle is driving into backs
    /// away rather than stopping in its path, and one that starts inside
    /// its obstacle margin moves out instead of braking there for ever.
    pub recovery: bool,
    /// Largest constraint violation of the returned plan (m or m/s; ≤ 0 is feasible).
    pub max_violation: f64,
    /// Final KKT stationarity residual (relative).
    pub kkt_residual: f64,
    /// Position rows (obstacle / human pairs) in the final QP.
    pub active_rows: u32,
    /// A realtime solve was cut by its deadline: iterations stopped at
    /// `iterate_until`, or a QP was not started after `answer_by` (see
    /// `sqp::Deadline`).
    pub out_of_time: bool,
    /// The person's discs could not all be kept (they walked into the
    /// team faster than it can back off): the plan was made with them held
    /// where the person is now, no nearer than the footprint is (give way
    /// without a forecast; see `Planner::plan`).
    #[serde(default)]
    pub person_relaxed: bool,
    /// Wall-clock solve time, microseconds (reported, never used to decide).
    pub solve_us: u64,
}

impl SolveStatus {
    pub fn failed(&self) -> bool {
        self.failure.is_some()
    }

    /// The returned plan is to be driven (not replaced by braking).
    pub fn drivable(&self) -> bool {
        self.failure.is_none() || self.recovery
    }
}
