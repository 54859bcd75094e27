//! Cost, gradient, Gauss–Newton Hessian and linearised constraints of the
//! OCP at an iterate `ū` (DESIGN section 5), written into one preallocated
//! [`Linearisation`] the SQP hands to the QP.
//!
//! Files:
//! - `cost`: the cost terms of eq. (5) and eq. (7), their gradient and
//!   Gauss–Newton Hessian blocks (smoothed hinge, footprint risk);
//! - `rows`: the constraint rows, speed and acceleration facets of the
//!   velocity polygons and obstacle / human position rows, and the
//!   violations measured over them;
//! - `curvature`: the obstacle rows' Lagrangian curvature and the PSD
//!   projection that keeps the QP convex;
//! - `condensing`: position-space terms carried to the velocity step
//!   (condensed gradient, position blocks, the constant Hessian).

mod condensing;
mod cost;
mod curvature;
mod rows;
#[cfg(test)]
mod tests;

pub use condensing::{constant_hessian, formation_block, formation_block_into};
pub use cost::{
    clip_psd, com_of, formation_error_sq, hinge, risk_derivatives, risk_value, RiskDerivatives,
};
pub use curvature::{project_psd, MAX_CURVATURE_ROBOTS};
pub(crate) use rows::part_value;
pub use rows::{Polygon, HUMAN, PARTS};

use crate::problem::{Problem, Tube};
use crate::qp::{scatter_suffix, RowId, URow};
use crate::status::CostTerms;
use tandem_map::Vec2;

/// Workspace and result of one linearisation.
pub struct Linearisation {
    pub n_robots: usize,
    pub horizon: usize,
    /// Positions `pos[k*N + i]` at step k+1.
    pub pos: Vec<Vec2>,
    pub terms: CostTerms,
    /// Effort and rate gradient (the u-space part).
    pub grad_u: Vec<f64>,
    /// Position-space gradient `grad_p[k*N + i]`.
    pub grad_p: Vec<Vec2>,
    /// Condensed gradient.
    pub grad: Vec<f64>,
    /// Per step: com-space Hessian block `[xx, xy, yy]` (tracking).
    pub com_blocks: Vec<[f64; 3]>,
    /// Per step: the risk's Hessian on the end robots `[a; b]`, row-major
    /// 4 × 4, projected onto the PSD cone.
    pub risk_blocks: Vec<f64>,
    /// Condensed Gauss–Newton Hessian, n × n column-major (symmetric);
    /// built only with `dense_hessian` (the SQP's banded QP reads the parts,
    /// `formation` and `blocks`, instead).
    pub hessian: Vec<f64>,
    pub dense_hessian: bool,
    /// Every facet's value `c ≤ 0`: speed facets, then acceleration facets.
    pub c_u: Vec<f64>,
    /// Facet rows in the QP, in insertion order, and their values.
    pub urows: Vec<URow>,
    pub urow_c: Vec<f64>,
    urow_slot: Vec<u32>,
    /// Position rows in insertion order.
    pub rows: Vec<RowId>,
    pub row_c: Vec<f64>,
    /// `2N` coefficients per row: ∂c/∂p(k+1, i).
    pub row_coef: Vec<f64>,
    /// Row index for pair `o*H + k` (obstacles) or `n_obs*H + k` (human).
    pair_row: Vec<u32>,
    /// Obstacles that survive coarse pruning for this solve.
    pub candidates: Vec<usize>,
    /// Polygon orientation (cos, sin) per speed block then per accel block.
    orient: Vec<Vec2>,
    suffix: Vec<f64>,
    /// Per step: the position-space Hessian block beyond formation (com
    /// blocks spread to the robots, plus the obstacle rows' curvature
    /// weighted by their multipliers, the sum with formation projected onto
    /// the PSD cone), row-major `2N × 2N`. The Clarabel fallback reads it.
    pub blocks: Vec<f64>,
    /// Formation block (row-major `2N × 2N`) of the current weights; the
    /// condensed Hessian is effort and rate plus `formation + blocks[k]`
    /// at every step (`qp::HessianParts`).
    pub formation: Vec<f64>,
    /// Per step: whether a curvature term was added (projection needed).
    curved: Vec<bool>,
    eig: Vec<f64>,
}

const NO_ROW: u32 = u32::MAX;

impl Linearisation {
    pub fn new(n_robots: usize, horizon: usize, obstacle_capacity: usize, sides: usize) -> Self {
        let n = 2 * n_robots * horizon;
        let q = 2 * n_robots;
        let row_cap = (PARTS * obstacle_capacity + 1) * horizon;
        Self {
            n_robots,
            horizon,
            pos: vec![Vec2::zeros(); n_robots * horizon],
            terms: CostTerms::default(),
            grad_u: vec![0.0; n],
            grad_p: vec![Vec2::zeros(); n_robots * horizon],
            grad: vec![0.0; n],
            com_blocks: vec![[0.0; 3]; horizon],
            risk_blocks: vec![0.0; 16 * horizon],
            hessian: vec![0.0; n * n],
            dense_hessian: true,
            c_u: vec![0.0; 2 * sides * n_robots * horizon],
            urows: Vec::with_capacity(2 * sides * n_robots * horizon),
            urow_c: Vec::with_capacity(2 * sides * n_robots * horizon),
            urow_slot: vec![NO_ROW; 2 * sides * n_robots * horizon],
            rows: Vec::with_capacity(row_cap),
            row_c: Vec::with_capacity(row_cap),
            row_coef: Vec::with_capacity(row_cap * q),
            pair_row: Vec::with_capacity(row_cap),
            candidates: Vec::with_capacity(obstacle_capacity),
            orient: vec![Vec2::new(1.0, 0.0); 2 * n_robots * horizon],
            suffix: vec![0.0; horizon * q * q],
            blocks: vec![0.0; horizon * q * q],
            formation: vec![0.0; q * q],
            curved: vec![false; horizon],
            eig: vec![0.0; (q * q).max(16)],
        }
    }

    #[allow(clippy::too_many_arguments)]
    /// Full linearisation at `u`: cost, gradients, Hessian, constraint rows.
    /// Pairs closer than `activation` join the row set (rows only grow
    /// during one solve, so multipliers keep their meaning).
    pub fn linearise(
        &mut self,
        prob: &Problem,
        tube: Tube<'_>,
        u: &[f64],
        h_const: &[f64],
        polygon: &Polygon,
        activation: f64,
        facet_activation: f64,
        lambda_rows: &[f64],
    ) {
        self.cost_and_gradients(prob, tube, u);
        self.condense_gradient(prob);
        self.position_blocks(prob);
        self.add_constraint_curvature(prob, lambda_rows);
        if self.dense_hessian {
            self.hessian.copy_from_slice(h_const);
            scatter_suffix(
                &mut self.hessian,
                &self.blocks,
                &mut self.suffix,
                prob.n_robots,
                prob.horizon,
                prob.dt,
            );
        }

        self.constraint_values_u(prob, u, polygon);
        self.update_urows(prob, polygon, facet_activation);
        self.update_rows(prob, activation, true);
    }
}
