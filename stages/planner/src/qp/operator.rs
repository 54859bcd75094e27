//! What the interior point needs of a QP `min ½ xᵀ H x + gᵀ x  s.t.
//! A x ≤ b`: its sizes and data, the products with `H`, `A` and `Aᵀ`, and
//! a factor-and-solve of the reduced KKT matrix `K = H + Aᵀ D A`. The loop
//! never sees how `H` and `A` are stored; the planner's condensed,
//! structured QP implements this in [`super::kkt`].

use super::QpError;

pub trait KktOperator {
    /// Variables.
    fn n(&self) -> usize;
    /// Inequality rows.
    fn m(&self) -> usize;
    /// `g`, n entries.
    fn gradient(&self) -> &[f64];
    /// `b_r`, the bound of row r.
    fn rhs(&self, r: usize) -> f64;
    /// `out = H x` (n).
    fn hess_mul(&mut self, x: &[f64], out: &mut [f64]);
    /// `out = A x` (m).
    fn a_mul(&mut self, x: &[f64], out: &mut [f64]);
    /// `out = Aᵀ y` (n).
    fn at_mul(&mut self, y: &[f64], out: &mut [f64]);
    /// Factors `K = H + Aᵀ diag(d) A` for the row scalings `d` (m, ≥ 0).
    fn factor(&mut self, d: &[f64]) -> Result<(), QpError>;
    /// With the last factorisation, solves `K dx = −r_d − Aᵀ t` and writes
    /// `A dx` into `a_dx`.
    fn solve(&mut self, r_d: &[f64], t: &[f64], dx: &mut [f64], a_dx: &mut [f64]);
}
