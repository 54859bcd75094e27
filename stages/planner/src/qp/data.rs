//! One QP subproblem as the interior point sees it: the Hessian (dense, or
//! as the planner's structured parts), the gradient and the two kinds of
//! inequality rows, speed and acceleration facet rows on δ and position
//! rows on the integrated positions. The caller (the SQP) fills them from
//! its linearisation; nothing here knows what an obstacle is.

use tandem_map::Vec2;

/// The parts the condensed Hessian is the sum of:
/// `H = E + dt² Lᵀ diag(F + W_k) L`, with `E` effort and rate on δ
/// (`w_u |u_k|² + w_rate |u_k − u_{k−1}|²`), `F` the formation block and
/// `W_k` the other per-step position blocks.
#[derive(Clone, Copy)]
pub struct HessianParts<'a> {
    pub w_u: f64,
    pub w_rate: f64,
    /// `F`, q × q row-major (q = 2N), the same at every step.
    pub formation: &'a [f64],
    /// `W_k`, H blocks q × q row-major.
    pub blocks: &'a [f64],
}

/// The QP's Hessian, and with it the Newton solve.
#[derive(Clone, Copy)]
pub enum Hessian<'a> {
    /// n × n column-major of unknown structure: dense K, faer's Cholesky.
    Dense(&'a [f64]),
    /// The planner's parts: banded K_y.
    Parts(HessianParts<'a>),
}

/// A speed (`accel == false`: `a_f · u(k,i) ≤ v_max cos(π/S)`) or
/// acceleration (`a_f · (u(k,i) − u(k−1,i)) ≤ a_max dt cos(π/S)`) facet row.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct URow {
    pub k: u32,
    pub i: u32,
    pub f: u32,
    pub accel: bool,
    /// Precompiled for the QP's kernels: the row is `a · (u[j] + cm u[jm])`
    /// with `cm = −1` for an acceleration row past step 0, else `cm = 0`
    /// and `jm = j` (branch-free products).
    pub j: u32,
    pub jm: u32,
    pub cm: f64,
    pub a: Vec2,
}

impl URow {
    /// `a` is the facet's (rotated) unit normal; robot i's velocity at
    /// step k is δ's 2-block `k N + i`.
    pub fn new(k: usize, i: usize, f: usize, accel: bool, n_robots: usize, a: Vec2) -> Self {
        let j = (k * n_robots + i) * 2;
        let has_prev = accel && k > 0;
        Self {
            k: k as u32,
            i: i as u32,
            f: f as u32,
            accel,
            j: j as u32,
            jm: if has_prev {
                (j - 2 * n_robots) as u32
            } else {
                j as u32
            },
            cm: if has_prev { -1.0 } else { 0.0 },
            a,
        }
    }
}

/// A position row: `coef · p(k+1) ≤ −c`, with `p(k+1)` the 2N positions at
/// step k+1. The QP reads only `k`; `o` and `part` name the row for the
/// caller (the linearisation: obstacle `o`, or the baseline's human
/// constraint when `o == usize::MAX`; `part` 0 is the capsule, for boxes 1
/// and 2 the end robots' discs and 3 to 6 the box corners against the
/// segment, `smd::corner_smd`).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct RowId {
    pub o: usize,
    pub k: usize,
    pub part: u8,
}

/// One QP subproblem `min ½ δᵀ H δ + gᵀ δ  s.t.  A δ ≤ −c`, borrowed from
/// the caller.
pub struct QpData<'a> {
    pub n_robots: usize,
    pub horizon: usize,
    pub dt: f64,
    pub hessian: Hessian<'a>,
    pub gradient: &'a [f64],
    /// Speed and acceleration facet rows and their values `c ≤ 0`.
    pub urows: &'a [URow],
    pub urow_c: &'a [f64],
    /// Position rows, their values and `2N` coefficients each
    /// (`∂c/∂p(k+1, i)`).
    pub rows: &'a [RowId],
    pub row_c: &'a [f64],
    pub row_coef: &'a [f64],
}

impl QpData<'_> {
    pub fn n(&self) -> usize {
        2 * self.n_robots * self.horizon
    }
    pub fn m(&self) -> usize {
        self.urows.len() + self.rows.len()
    }
    /// Right-hand side `−c` of row `r`.
    #[inline]
    pub fn rhs(&self, r: usize) -> f64 {
        let mu = self.urows.len();
        if r < mu {
            -self.urow_c[r]
        } else {
            -self.row_c[r - mu]
        }
    }
}
