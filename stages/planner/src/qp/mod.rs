//! The project's convex QP solver: a Mehrotra predictor–corrector
//! primal-dual interior point on the condensed subproblem
//!
//! ```text
//! min ½ δᵀ H δ + gᵀ δ   s.t.  A δ ≤ −c
//! ```
//!
//! with δ the velocity step (n = 2NH, 80 for two robots and H = 20). `A` is
//! never formed: speed and acceleration facet rows touch one or two 2-vector
//! blocks of δ, and obstacle rows act on positions, which are prefix sums
//! of δ; so `Aδ`, `Aᵀy` are O(m + n).
//!
//! Each iteration solves with `K = H + Aᵀ D A`. Every term of K is either a
//! per-step position block `W_k` (tracking, risk, formation, constraint
//! curvature, obstacle rows), entering as `dt² Lᵀ diag(W) L` with `L` the
//! block prefix sum, or block-tridiagonal in δ (effort, rate, facet rows).
//! In the scaled positions `y` with `δ = (I − S) y` (`S` the block shift,
//! so `dt y` is the position step) K becomes
//! `K_y = (I − S)ᵀ T (I − S) + dt² diag(W)`: banded, lower bandwidth
//! `2q + 1` for q = 2N (the tridiagonal part couples a robot only with
//! itself). K_y is assembled from the parts, never by differencing K, and
//! factored by a banded Cholesky in a preallocated band: about n (2q+2)²/2
//! flops instead of n³/3. With [`Hessian::Dense`] (a dense H of unknown
//! structure) K is formed densely and factored with faer's in-place
//! Cholesky (`Par::Seq`). Nothing allocates per solve once the row capacity
//! is reached.
//!
//! Files, split like Clarabel's solver:
//! - `data`: the subproblem ([`QpData`]), its Hessian and its row types;
//! - `operator`: the [`KktOperator`] trait, all the loop asks of a QP;
//! - `interior_point`: the Mehrotra loop ([`InteriorPoint`]);
//! - `kkt`: the condensed QP's KKT system, the [`KktOperator`] the planner
//!   runs ([`CondensedKkt`]);
//! - `structured`: products with H, A, Aᵀ and the suffix-sum scatter;
//! - `band`: the banded Cholesky;
//! - `faer_factor`: faer's dense and sparse Cholesky of the same band, the
//!   `[planner] kkt_factor` alternatives measured against it;
//! - `vector`: norms and dot products.

mod band;
mod data;
mod faer_factor;
mod interior_point;
mod kkt;
mod operator;
mod structured;
mod vector;

pub use band::Band;
pub use data::{Hessian, HessianParts, QpData, RowId, URow};
pub use faer_factor::{BandSystem, KktFactor};
pub use interior_point::InteriorPoint;
pub use kkt::{CondensedKkt, KktWorkspace};
pub use operator::KktOperator;
pub use structured::{a_mul, at_mul, hess_mul, scatter_suffix, scatter_suffix_lower, sym_mul};
pub use vector::inf_norm;

#[derive(Debug, Clone, Copy, PartialEq, Eq, thiserror::Error)]
pub enum QpError {
    #[error("no convergence within the iteration cap (likely infeasible)")]
    MaxIterations,
    #[error("primal infeasible: the multipliers certify that no step within the step bound keeps every row")]
    Infeasible,
    #[error("iterates diverged (primal or dual infeasible)")]
    Diverged,
    #[error("a non-finite number appeared")]
    NotFinite,
    #[error("the reduced KKT matrix is not positive definite")]
    Factorisation,
}

/// The planner's QP solver: the interior point on the condensed KKT
/// system, both preallocated for one (N, H).
pub struct DenseQp {
    pub ipm: InteriorPoint,
    kkt: KktWorkspace,
}

impl DenseQp {
    pub fn new(n_robots: usize, horizon: usize, m_capacity: usize) -> Self {
        Self {
            ipm: InteriorPoint::new(2 * n_robots * horizon, m_capacity),
            kkt: KktWorkspace::new(n_robots, horizon),
        }
    }

    /// Factors `K_y` with `kind` from now on.
    pub fn set_kkt_factor(&mut self, kind: KktFactor) -> Result<(), QpError> {
        self.kkt.set_kkt_factor(kind)
    }

    /// What factors `K_y` (`KktWorkspace::kkt_factor_name`).
    pub fn kkt_factor_name(&self) -> &'static str {
        self.kkt.kkt_factor_name()
    }

    /// Solves the QP; on success `ipm.x` holds δ and `ipm.z` the
    /// multipliers. Returns the number of interior-point iterations.
    pub fn solve(&mut self, qp: &QpData<'_>) -> Result<u32, (QpError, u32)> {
        self.solve_warm(qp, &[])
    }

    /// As [`DenseQp::solve`], with the rows' multipliers started from
    /// `z_warm` (the previous SQP iteration's, in the same row order; rows
    /// past its end start cold).
    pub fn solve_warm(&mut self, qp: &QpData<'_>, z_warm: &[f64]) -> Result<u32, (QpError, u32)> {
        let mut kkt = CondensedKkt {
            ws: &mut self.kkt,
            qp,
        };
        self.ipm.solve(&mut kkt, z_warm)
    }
}

#[cfg(test)]
mod tests;
