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

use crate::linearisation::{scatter_suffix_lower, Polygon, RowId, URow};
use faer::dyn_stack::{MemBuffer, MemStack};
use faer::linalg::cholesky::llt;
use faer::{MatMut, MatRef, Par};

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

/// One QP subproblem, borrowed from the linearisation.
pub struct QpData<'a> {
    pub n_robots: usize,
    pub horizon: usize,
    pub dt: f64,
    pub polygon: &'a Polygon,
    pub hessian: Hessian<'a>,
    pub gradient: &'a [f64],
    /// Speed and acceleration facet rows and their values `c ≤ 0`.
    pub urows: &'a [URow],
    pub urow_c: &'a [f64],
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

#[derive(Debug, Clone, Copy, PartialEq, Eq, thiserror::Error)]
pub enum QpError {
    #[error("no convergence within the iteration cap (likely infeasible)")]
    MaxIterations,
    #[error("iterates diverged (primal or dual infeasible)")]
    Diverged,
    #[error("a non-finite number appeared")]
    NotFinite,
    #[error("the reduced KKT matrix is not positive definite")]
    Factorisation,
}

/// Preallocated interior-point workspace.
pub struct DenseQp {
    n: usize,
    n_robots: usize,
    horizon: usize,
    /// Solution δ and row multipliers λ ≥ 0 after a successful solve.
    pub x: Vec<f64>,
    pub z: Vec<f64>,
    s: Vec<f64>,
    dx: Vec<f64>,
    ds: Vec<f64>,
    dz: Vec<f64>,
    rd: Vec<f64>,
    rp: Vec<f64>,
    rc: Vec<f64>,
    tm: Vec<f64>,
    b: Vec<f64>,
    inv_s: Vec<f64>,
    tn: Vec<f64>,
    pos_tmp: Vec<f64>,
    kkt: Vec<f64>,
    diag: Vec<[f64; 3]>,
    cross: Vec<[f64; 3]>,
    blocks: Vec<f64>,
    suffix: Vec<f64>,
    mem: MemBuffer,
    /// K_y, then its Cholesky factor.
    band: Band,
    /// Whether the last factorisation was the banded one.
    banded: bool,
    /// Right-hand side, then solution, of the banded system.
    ty: Vec<f64>,
    pub max_iterations: usize,
    pub tolerance: f64,
}

impl DenseQp {
    pub fn new(n_robots: usize, horizon: usize, m_capacity: usize) -> Self {
        let n = 2 * n_robots * horizon;
        let q = 2 * n_robots;
        let req = llt::factor::cholesky_in_place_scratch::<f64>(n, Par::Seq, Default::default())
            .or(llt::solve::solve_in_place_scratch::<f64>(n, 1, Par::Seq));
        let vm = || Vec::with_capacity(m_capacity);
        let bw = 2 * q + 1;
        Self {
            n,
            n_robots,
            horizon,
            x: vec![0.0; n],
            z: vm(),
            s: vm(),
            dx: vec![0.0; n],
            ds: vm(),
            dz: vm(),
            rd: vec![0.0; n],
            rp: vm(),
            rc: vm(),
            tm: vm(),
            b: vm(),
            inv_s: vm(),
            tn: vec![0.0; n],
            pos_tmp: vec![0.0; n],
            kkt: vec![0.0; n * n],
            diag: vec![[0.0; 3]; n_robots * horizon],
            cross: vec![[0.0; 3]; n_robots * horizon],
            blocks: vec![0.0; horizon * q * q],
            suffix: vec![0.0; horizon * q * q],
            mem: MemBuffer::new(req),
            band: Band::new(n, bw),
            banded: false,
            ty: vec![0.0; n],
            max_iterations: 50,
            tolerance: 1e-9,
        }
    }

    /// Solves the QP; on success `x` holds δ and `z` the multipliers.
    /// Returns the number of interior-point iterations.
    pub fn solve(&mut self, qp: &QpData<'_>) -> Result<u32, (QpError, u32)> {
        self.solve_warm(qp, &[])
    }

    /// As [`DenseQp::solve`], with the rows' multipliers started from
    /// `z_warm` (the previous SQP iteration's, in the same row order; rows
    /// past its end start cold).
    pub fn solve_warm(&mut self, qp: &QpData<'_>, z_warm: &[f64]) -> Result<u32, (QpError, u32)> {
        assert_eq!(qp.n(), self.n, "QP size differs from the workspace");
        let n = self.n;
        let m = qp.m();
        for v in [
            &mut self.z,
            &mut self.s,
            &mut self.ds,
            &mut self.dz,
            &mut self.rp,
            &mut self.rc,
            &mut self.tm,
            &mut self.b,
            &mut self.inv_s,
        ] {
            v.clear();
            v.resize(m, 0.0);
        }
        self.x.iter_mut().for_each(|v| *v = 0.0);
        let mut rhs_inf = 0.0f64;
        for r in 0..m {
            let b = qp.rhs(r);
            self.b[r] = b;
            rhs_inf = rhs_inf.max(b.abs());
            self.s[r] = b.max(S_FLOOR);
            self.z[r] = z_warm.get(r).map_or(1.0, |&z| z.max(Z_FLOOR));
        }
        let g_inf = qp.gradient.iter().fold(0.0f64, |a, &g| a.max(g.abs()));
        let tol = self.tolerance;
        let mut it = 0u32;
        self.residuals(qp);
        let mut fresh = true;
        loop {
            let gap = dot(&self.s, &self.z);
            let mu = if m > 0 { gap / m as f64 } else { 0.0 };
            let rp_inf = inf_norm(&self.rp);
            let rd_inf = inf_norm(&self.rd);
            let x_inf = inf_norm(&self.x);
            if !(rd_inf.is_finite() && rp_inf.is_finite() && mu.is_finite() && x_inf.is_finite()) {
                return Err((QpError::NotFinite, it));
            }
            // Full accuracy, or reduced accuracy once complementarity has
            // collapsed: on degenerate vertices (two facets active at once)
            // z/s grows past 1e20 and further iterations only lose digits.
            let primal_ok = rp_inf <= tol * (1.0 + rhs_inf);
            let done = primal_ok && mu <= tol && rd_inf <= tol * (1.0 + g_inf);
            let stalled = primal_ok && mu <= 1e-6 * tol && rd_inf <= 1e3 * tol * (1.0 + g_inf);
            if done || stalled {
                if fresh {
                    return Ok(it);
                }
                // The residuals were updated, not evaluated: confirm.
                self.residuals(qp);
                fresh = true;
                continue;
            }
            if it as usize >= self.max_iterations {
                return Err((QpError::MaxIterations, it));
            }
            let z_inf = max_abs(&self.z);
            if z_inf > 1e12 || x_inf > 1e6 {
                return Err((QpError::Diverged, it));
            }
            it += 1;

            for r in 0..m {
                self.inv_s[r] = 1.0 / self.s[r];
            }
            self.factor(qp).map_err(|e| (e, it))?;

            // Predictor (affine scaling): target s∘z = 0.
            for r in 0..m {
                self.rc[r] = -self.s[r] * self.z[r];
            }
            self.direction(qp);
            let alpha_aff = self.max_step();
            let gap_aff = affine_gap(&self.s, &self.ds, &self.z, &self.dz, alpha_aff);
            let mu_aff = if m > 0 { gap_aff / m as f64 } else { 0.0 };
            let sigma = if mu > 0.0 {
                (mu_aff / mu).clamp(0.0, 1.0).powi(3)
            } else {
                0.0
            };
            // Corrector: centring plus the second-order term.
            for r in 0..m {
                self.rc[r] = -self.s[r] * self.z[r] - self.ds[r] * self.dz[r] + sigma * mu;
            }
            self.direction(qp);
            let alpha = (0.99 * self.max_step()).min(1.0);
            for j in 0..n {
                self.x[j] += alpha * self.dx[j];
            }
            for r in 0..m {
                self.s[r] = (self.s[r] + alpha * self.ds[r]).max(1e-300);
                self.z[r] = (self.z[r] + alpha * self.dz[r]).max(1e-300);
            }
            // The first two KKT blocks are linear, so a Newton step of
            // length α scales their residuals by (1 − α) exactly (up to
            // rounding); re-evaluating them is only needed to confirm.
            let keep = 1.0 - alpha;
            self.rd.iter_mut().for_each(|v| *v *= keep);
            self.rp.iter_mut().for_each(|v| *v *= keep);
            fresh = false;
        }
    }

    /// r_d = Hx + g + Aᵀz, r_p = Ax + s − b.
    fn residuals(&mut self, qp: &QpData<'_>) {
        let n = self.n;
        hess_mul(qp, &self.x, &mut self.rd, &mut self.pos_tmp, &mut self.tn);
        at_mul(qp, &self.z, &mut self.tn, &mut self.pos_tmp);
        for j in 0..n {
            self.rd[j] += qp.gradient[j] + self.tn[j];
        }
        a_mul(qp, &self.x, &mut self.tm, &mut self.pos_tmp);
        for r in 0..self.rp.len() {
            self.rp[r] = self.tm[r] + self.s[r] - self.b[r];
        }
    }

    /// Factors K = H + Aᵀ diag(z/s) A: banded in y when the Hessian's
    /// parts are known, else dense.
    fn factor(&mut self, qp: &QpData<'_>) -> Result<(), QpError> {
        self.scale_rows(qp);
        match qp.hessian {
            Hessian::Parts(parts) => {
                self.banded = true;
                self.factor_banded(qp, &parts)
            }
            Hessian::Dense(h) => {
                self.banded = false;
                self.factor_dense(qp, h)
            }
        }
    }

    /// Aggregates the rows' `d a aᵀ` (d = z/s): facet rows per 2-block
    /// (`diag`, and `cross` for the (k, k−1) coupling of acceleration
    /// rows), position rows per step (`blocks`, q × q).
    fn scale_rows(&mut self, qp: &QpData<'_>) {
        self.diag.iter_mut().for_each(|b| *b = [0.0; 3]);
        self.cross.iter_mut().for_each(|b| *b = [0.0; 3]);
        for (r, row) in qp.urows.iter().enumerate() {
            let d = (self.z[r] * self.inv_s[r]).min(MAX_SCALING);
            let a = row.a;
            let b = [d * a.x * a.x, d * a.x * a.y, d * a.y * a.y];
            let blk = row.j as usize / 2;
            for e in 0..3 {
                self.diag[blk][e] += b[e];
            }
            if row.cm != 0.0 {
                let prev = row.jm as usize / 2;
                for e in 0..3 {
                    self.diag[prev][e] += b[e];
                    self.cross[blk][e] += b[e];
                }
            }
        }
        self.blocks.iter_mut().for_each(|b| *b = 0.0);
        let q = 2 * self.n_robots;
        let qq = q * q;
        let mu = qp.urows.len();
        for (r, id) in qp.rows.iter().enumerate() {
            let d = (self.z[mu + r] * self.inv_s[mu + r]).min(MAX_SCALING);
            let c = &qp.row_coef[r * q..(r + 1) * q];
            let blk = &mut self.blocks[id.k * qq..(id.k + 1) * qq];
            for a in 0..q {
                if c[a] == 0.0 {
                    continue;
                }
                for b in 0..q {
                    blk[a * q + b] += d * c[a] * c[b];
                }
            }
        }
    }

    /// Dense K, faer's Cholesky in place.
    fn factor_dense(&mut self, qp: &QpData<'_>, hessian: &[f64]) -> Result<(), QpError> {
        let n = self.n;
        let nr = self.n_robots;
        let h = self.horizon;
        if hessian.len() != n * n {
            return Err(QpError::Factorisation);
        }
        self.kkt.copy_from_slice(hessian);
        for blk in 0..nr * h {
            let j = 2 * blk;
            add_block(&mut self.kkt, n, j, j, self.diag[blk], 1.0);
            if blk >= nr {
                let jm = j - 2 * nr;
                add_block(&mut self.kkt, n, j, jm, self.cross[blk], -1.0);
                add_block(&mut self.kkt, n, jm, j, self.cross[blk], -1.0);
            }
        }
        if !qp.rows.is_empty() {
            scatter_suffix_lower(&mut self.kkt, &self.blocks, &mut self.suffix, nr, h, qp.dt);
        }
        let stack = MemStack::new(&mut self.mem);
        let reg = llt::factor::LltRegularization {
            dynamic_regularization_delta: REG_DELTA,
            dynamic_regularization_epsilon: REG_EPS,
        };
        let kmat = MatMut::from_column_major_slice_mut(&mut self.kkt, n, n);
        llt::factor::cholesky_in_place(kmat, reg, Par::Seq, stack, Default::default())
            .map(|_| ())
            .map_err(|_| QpError::Factorisation)
    }

    /// `K_y = (I − S)ᵀ T (I − S) + dt² diag(F + W_k + Σ d c cᵀ)` into the
    /// band, then its Cholesky factor in place.
    ///
    /// `T` (effort, rate, facet rows) is block tridiagonal and couples each
    /// robot only with itself: per robot and step a 2×2 diagonal `t_k` and
    /// coupling `c_k` (between steps k and k−1). With `M = (I−S)ᵀT(I−S)`,
    /// `M_kk = t_k + t_{k+1} − 2 c_{k+1}`, `M_{k,k−1} = c_k − t_k + c_{k+1}`,
    /// `M_{k,k−2} = −c_k` (terms past the horizon are zero).
    fn factor_banded(&mut self, qp: &QpData<'_>, parts: &HessianParts<'_>) -> Result<(), QpError> {
        let nr = self.n_robots;
        let h = self.horizon;
        let q = 2 * nr;
        let qq = q * q;
        let dt2 = qp.dt * qp.dt;
        self.band.clear();
        let ld = self.band.ld();
        let band = self.band.data_mut();
        for k in 0..h {
            let w = &parts.blocks[k * qq..(k + 1) * qq];
            let r = &self.blocks[k * qq..(k + 1) * qq];
            for b in 0..q {
                let col = &mut band[(k * q + b) * ld..];
                for a in b..q {
                    let e = a * q + b;
                    col[a - b] += dt2 * (parts.formation[e] + w[e] + r[e]);
                }
            }
        }
        let rate = 2.0 * parts.w_rate;
        let t = |k: usize, i: usize| -> [f64; 3] {
            if k >= h {
                return [0.0; 3];
            }
            let e = 2.0 * parts.w_u + rate + if k + 1 < h { rate } else { 0.0 };
            let d = self.diag[k * nr + i];
            [d[0] + e, d[1], d[2] + e]
        };
        let c = |k: usize, i: usize| -> [f64; 3] {
            if k == 0 || k >= h {
                return [0.0; 3];
            }
            let x = self.cross[k * nr + i];
            [-rate - x[0], -x[1], -rate - x[2]]
        };
        for k in 0..h {
            for i in 0..nr {
                let r = k * q + 2 * i;
                let (tk, tk1, ck, ck1) = (t(k, i), t(k + 1, i), c(k, i), c(k + 1, i));
                let mkk: [f64; 3] = std::array::from_fn(|e| tk[e] + tk1[e] - 2.0 * ck1[e]);
                band[r * ld] += mkk[0];
                band[r * ld + 1] += mkk[1];
                band[(r + 1) * ld] += mkk[2];
                if k >= 1 {
                    let m1: [f64; 3] = std::array::from_fn(|e| ck[e] - tk[e] + ck1[e]);
                    add_band_block(band, ld, r, r - q, m1);
                }
                if k >= 2 {
                    add_band_block(band, ld, r, r - 2 * q, [-ck[0], -ck[1], -ck[2]]);
                }
            }
        }
        self.band.factor()
    }

    /// Newton direction for the current `rc` (target complementarity):
    /// K dx = −r_d − Aᵀ S⁻¹(rc + Z r_p); ds = −r_p − A dx; dz = S⁻¹(rc − Z ds).
    fn direction(&mut self, qp: &QpData<'_>) {
        let n = self.n;
        let m = self.s.len();
        for r in 0..m {
            self.tm[r] = (self.rc[r] + self.z[r] * self.rp[r]) * self.inv_s[r];
        }
        if self.banded {
            // In y: K_y y = (I − S)ᵀ rhs, dx = (I − S) y. The position rows'
            // part of (I − S)ᵀ Aᵀ is formed directly (dt c per row), not by
            // differencing suffix sums.
            let (h, q) = (self.horizon, 2 * self.n_robots);
            at_mul_y(qp, &self.tm, &mut self.ty, &mut self.tn);
            for k in 0..h {
                for e in 0..q {
                    let j = k * q + e;
                    let next = if k + 1 < h { self.rd[j + q] } else { 0.0 };
                    self.ty[j] = -(self.rd[j] - next) - self.ty[j];
                }
            }
            self.band.solve(&mut self.ty);
            for j in 0..n {
                let prev = if j >= q { self.ty[j - q] } else { 0.0 };
                self.dx[j] = self.ty[j] - prev;
                self.pos_tmp[j] = qp.dt * self.ty[j];
            }
            a_mul_at(qp, &self.dx, &self.pos_tmp, &mut self.tm);
        } else {
            at_mul(qp, &self.tm, &mut self.tn, &mut self.pos_tmp);
            for j in 0..n {
                self.dx[j] = -self.rd[j] - self.tn[j];
            }
            let stack = MemStack::new(&mut self.mem);
            let l = MatRef::from_column_major_slice(&self.kkt, n, n);
            let rhs = MatMut::from_column_major_slice_mut(&mut self.dx, n, 1);
            llt::solve::solve_in_place(l, rhs, Par::Seq, stack);
            a_mul(qp, &self.dx, &mut self.tm, &mut self.pos_tmp);
        }
        for r in 0..m {
            self.ds[r] = -self.rp[r] - self.tm[r];
            self.dz[r] = (self.rc[r] - self.z[r] * self.ds[r]) * self.inv_s[r];
        }
    }

    /// Largest α ≤ 1 keeping s + α ds ≥ 0 and z + α dz ≥ 0.
    fn max_step(&self) -> f64 {
        step_to_boundary(&self.s, &self.ds).min(step_to_boundary(&self.z, &self.dz))
    }
}

/// Start of the slacks (floor on the row's own slack): rows far from
/// active start near their answer; 0.01 (m or m/s) cost fewer iterations
/// than 0.1 or 0.5 in closed loop.
const S_FLOOR: f64 = 0.01;
/// Floor on warm-started multipliers. Started from the previous SQP
/// iteration's λ (floored here) instead of 1, the interior point's p99
/// fell from 54 to 38 iterations per solve in the `solve_timing` closed
/// loop (mean 13.3 → 13.7); a floor of 0.1 did the same, 0.001 worse
/// (p99 43, mean 16.1).
const Z_FLOOR: f64 = 0.01;

/// Cap on the barrier scaling z/s entering K: beyond it a row is fully
/// active and more weight only destroys the factorisation's accuracy.
const MAX_SCALING: f64 = 1e14;

/// Dynamic regularisation of the Cholesky factorisations: a pivot at or
/// below `REG_EPS` is replaced by `REG_DELTA` (faer's convention).
const REG_DELTA: f64 = 1e-10;
const REG_EPS: f64 = 1e-14;

/// Adds the symmetric 2×2 `b` as the off-diagonal block at rows `r, r+1`,
/// columns `c, c+1` (`c < r`) of a lower band with column stride `ld`.
#[inline]
fn add_band_block(band: &mut [f64], ld: usize, r: usize, c: usize, b: [f64; 3]) {
    band[c * ld + (r - c)] += b[0];
    band[c * ld + (r + 1 - c)] += b[1];
    band[(c + 1) * ld + (r - c - 1)] += b[1];
    band[(c + 1) * ld + (r - c)] += b[2];
}

/// A symmetric positive definite band matrix, lower bandwidth `bw`, stored
/// as its lower band column by column (`K[i, j]` at `j * (bw + 1) + (i − j)`,
/// `j ≤ i ≤ j + bw`), and after [`Band::factor`] its Cholesky factor `L`.
/// `bw` identity columns pad the end, so every column has `bw` entries
/// below the diagonal and the kernels run fixed-length loops (unrolled for
/// the bandwidths of one to four robots).
pub struct Band {
    n: usize,
    bw: usize,
    data: Vec<f64>,
    inv_diag: Vec<f64>,
    /// `L` by rows: `L[i, i − t]` at `i * (bw + 1) + t` (zero where
    /// i − t < 0), for the back substitution.
    rows: Vec<f64>,
    /// Pending updates of the substitutions (bw + 1).
    acc: Vec<f64>,
}

impl Band {
    pub fn new(n: usize, bw: usize) -> Self {
        let mut b = Self {
            n,
            bw,
            data: vec![0.0; (n + bw) * (bw + 1)],
            inv_diag: vec![0.0; n],
            rows: vec![0.0; (n + bw) * (bw + 1)],
            acc: vec![0.0; bw + 1],
        };
        b.clear();
        b
    }

    /// Column stride of the storage.
    #[inline]
    pub fn ld(&self) -> usize {
        self.bw + 1
    }

    /// Sets the matrix to zero (the padding to identity).
    pub fn clear(&mut self) {
        self.data.iter_mut().for_each(|v| *v = 0.0);
        let ld = self.ld();
        for j in self.n..self.n + self.bw {
            self.data[j * ld] = 1.0;
        }
    }

    /// The storage, for assembly: entry (i, j), i ≥ j, at `j * ld + i − j`.
    #[inline]
    pub fn data_mut(&mut self) -> &mut [f64] {
        &mut self.data
    }

    /// `K[i, j] += v` for `j ≤ i ≤ j + bw`.
    #[inline]
    pub fn add(&mut self, i: usize, j: usize, v: f64) {
        let ld = self.ld();
        self.data[j * ld + (i - j)] += v;
    }

    /// Cholesky factorisation in place (right-looking); a pivot at or
    /// below `REG_EPS` is replaced by `REG_DELTA`.
    pub fn factor(&mut self) -> Result<(), QpError> {
        match self.bw {
            5 => band_factor::<6>(&mut self.data, &mut self.rows, &mut self.inv_diag, self.n),
            9 => band_factor::<10>(&mut self.data, &mut self.rows, &mut self.inv_diag, self.n),
            13 => band_factor::<14>(&mut self.data, &mut self.rows, &mut self.inv_diag, self.n),
            17 => band_factor::<18>(&mut self.data, &mut self.rows, &mut self.inv_diag, self.n),
            _ => band_factor_dyn(
                &mut self.data,
                &mut self.rows,
                &mut self.inv_diag,
                self.n,
                self.bw,
            ),
        }
    }

    /// Solves `L Lᵀ x = b` in place (`b` has n entries).
    pub fn solve(&mut self, b: &mut [f64]) {
        let n = self.n;
        let b = &mut b[..n];
        let (d, r, inv) = (&self.data, &self.rows, &self.inv_diag);
        match self.bw {
            5 => band_solve::<6>(d, r, inv, b),
            9 => band_solve::<10>(d, r, inv, b),
            13 => band_solve::<14>(d, r, inv, b),
            17 => band_solve::<18>(d, r, inv, b),
            _ => band_solve_dyn(d, r, inv, b, &mut self.acc),
        }
    }
}

#[inline]
fn pivot(d: f64) -> Result<f64, QpError> {
    if d.is_nan() {
        return Err(QpError::NotFinite);
    }
    Ok(if d <= REG_EPS { REG_DELTA } else { d }.sqrt())
}

fn band_factor<const LD: usize>(
    a: &mut [f64],
    rows: &mut [f64],
    inv: &mut [f64],
    n: usize,
) -> Result<(), QpError> {
    let bw = LD - 1;
    // Column j's subdiagonal, zero-padded: each trailing column then takes a
    // full-length (LD) update, which vectorises; the extra entries are
    // rows below the band's reach and subtract zero.
    let mut l = [0.0f64; 2 * MAX_UNROLLED_LD];
    for j in 0..n {
        let (head, tail) = a[j * LD..].split_at_mut(LD);
        let col: &mut [f64; LD] = head.try_into().expect("band column");
        let p = pivot(col[0])?;
        col[0] = p;
        let r = 1.0 / p;
        inv[j] = r;
        for v in &mut col[1..] {
            *v *= r;
        }
        l[..LD - 1].copy_from_slice(&col[1..]);
        for t in 1..LD {
            rows[(j + t) * LD + t] = col[t];
        }
        let tail = &mut tail[..bw * LD];
        for kk in 1..LD {
            let lk = l[kk - 1];
            let src: &[f64; LD] = l[kk - 1..kk - 1 + LD].try_into().expect("window");
            let dst: &mut [f64; LD] = (&mut tail[(kk - 1) * LD..kk * LD])
                .try_into()
                .expect("band column");
            for t in 0..LD {
                dst[t] -= src[t] * lk;
            }
        }
    }
    Ok(())
}

/// Largest column stride of the unrolled band kernels.
const MAX_UNROLLED_LD: usize = 18;

fn band_factor_dyn(
    a: &mut [f64],
    rows: &mut [f64],
    inv: &mut [f64],
    n: usize,
    bw: usize,
) -> Result<(), QpError> {
    let ld = bw + 1;
    for j in 0..n {
        let (head, tail) = a[j * ld..].split_at_mut(ld);
        let l = pivot(head[0])?;
        head[0] = l;
        let r = 1.0 / l;
        inv[j] = r;
        head[1..].iter_mut().for_each(|v| *v *= r);
        for t in 1..=bw {
            rows[(j + t) * ld + t] = head[t];
        }
        for kk in 1..=bw {
            let lk = head[kk];
            if lk == 0.0 {
                continue;
            }
            let dst = &mut tail[(kk - 1) * ld..(kk - 1) * ld + (bw + 1 - kk)];
            for (d, &s) in dst.iter_mut().zip(&head[kk..]) {
                *d -= s * lk;
            }
        }
    }
    Ok(())
}

/// Forward and back substitution with the pending updates of the next
/// `bw` unknowns held in a sliding window (registers, for a fixed `LD`):
/// each unknown then waits only on its own window entry.
fn band_solve<const LD: usize>(cols: &[f64], rows: &[f64], inv: &[f64], b: &mut [f64]) {
    let mut acc = [0.0f64; LD];
    for (j, bj) in b.iter_mut().enumerate() {
        let col: &[f64; LD] = cols[j * LD..(j + 1) * LD].try_into().expect("band column");
        let x = (*bj - acc[0]) * inv[j];
        *bj = x;
        for t in 0..LD - 1 {
            acc[t] = acc[t + 1] + col[t + 1] * x;
        }
        acc[LD - 1] = 0.0;
    }
    let mut acc = [0.0f64; LD];
    for (j, bj) in b.iter_mut().enumerate().rev() {
        let row: &[f64; LD] = rows[j * LD..(j + 1) * LD].try_into().expect("band row");
        let x = (*bj - acc[0]) * inv[j];
        *bj = x;
        for t in 0..LD - 1 {
            acc[t] = acc[t + 1] + row[t + 1] * x;
        }
        acc[LD - 1] = 0.0;
    }
}

fn band_solve_dyn(cols: &[f64], rows: &[f64], inv: &[f64], b: &mut [f64], acc: &mut [f64]) {
    let ld = acc.len();
    for (m, l) in [(cols, false), (rows, true)] {
        acc.iter_mut().for_each(|v| *v = 0.0);
        let n = b.len();
        for step in 0..n {
            let j = if l { n - 1 - step } else { step };
            let x = (b[j] - acc[0]) * inv[j];
            b[j] = x;
            let v = &m[j * ld..(j + 1) * ld];
            for t in 0..ld - 1 {
                acc[t] = acc[t + 1] + v[t + 1] * x;
            }
            acc[ld - 1] = 0.0;
        }
    }
}

// The reductions below run four lanes: a single accumulator chains every
// element's add or max on the one before (latency-bound, and `f64::max`
// folds do not vectorise); with four the loop vectorises.

/// Max |v|, NaN if any entry is NaN (`f64::max` would hide it).
pub fn inf_norm(v: &[f64]) -> f64 {
    // x · 0 is NaN exactly for NaN and ±∞ entries.
    let mut poison = [0.0f64; 4];
    let chunks = v.chunks_exact(4);
    let rest = chunks.remainder();
    for c in chunks {
        for l in 0..4 {
            poison[l] += c[l] * 0.0;
        }
    }
    let tail: f64 = rest.iter().map(|x| x * 0.0).sum();
    let m = max_abs(v);
    if (poison.iter().sum::<f64>() + tail).is_nan() && v.iter().any(|x| x.is_nan()) {
        f64::NAN
    } else {
        m
    }
}

/// Max |v| (NaN entries ignored).
fn max_abs(v: &[f64]) -> f64 {
    let mut acc = [0.0f64; 4];
    let chunks = v.chunks_exact(4);
    let rest = chunks.remainder();
    for c in chunks {
        for l in 0..4 {
            acc[l] = acc[l].max(c[l].abs());
        }
    }
    let m = rest.iter().fold(0.0f64, |a, x| a.max(x.abs()));
    acc[0].max(acc[1]).max(acc[2].max(acc[3])).max(m)
}

/// aᵀb.
fn dot(a: &[f64], b: &[f64]) -> f64 {
    let mut acc = [0.0f64; 4];
    let (ca, cb) = (a.chunks_exact(4), b.chunks_exact(4));
    let tail: f64 = ca
        .remainder()
        .iter()
        .zip(cb.remainder())
        .map(|(x, y)| x * y)
        .sum();
    for (x, y) in ca.zip(cb) {
        for l in 0..4 {
            acc[l] += x[l] * y[l];
        }
    }
    (acc[0] + acc[1]) + (acc[2] + acc[3]) + tail
}

/// (s + α ds)ᵀ(z + α dz).
fn affine_gap(s: &[f64], ds: &[f64], z: &[f64], dz: &[f64], alpha: f64) -> f64 {
    let mut acc = [0.0f64; 4];
    let n4 = s.len() / 4 * 4;
    for r in (0..n4).step_by(4) {
        for l in 0..4 {
            let i = r + l;
            acc[l] += (s[i] + alpha * ds[i]) * (z[i] + alpha * dz[i]);
        }
    }
    let tail: f64 = (n4..s.len())
        .map(|i| (s[i] + alpha * ds[i]) * (z[i] + alpha * dz[i]))
        .sum();
    (acc[0] + acc[1]) + (acc[2] + acc[3]) + tail
}

/// Largest α ≤ 1 keeping v + α dv ≥ 0: min of −v/dv over dv < 0.
fn step_to_boundary(v: &[f64], dv: &[f64]) -> f64 {
    let ratio = |x: f64, d: f64| if d < 0.0 { -x / d } else { f64::INFINITY };
    let mut acc = [1.0f64; 4];
    let (cv, cd) = (v.chunks_exact(4), dv.chunks_exact(4));
    let tail = cv
        .remainder()
        .iter()
        .zip(cd.remainder())
        .fold(1.0f64, |a, (&x, &d)| a.min(ratio(x, d)));
    for (x, d) in cv.zip(cd) {
        for l in 0..4 {
            acc[l] = acc[l].min(ratio(x[l], d[l]));
        }
    }
    acc[0].min(acc[1]).min(acc[2].min(acc[3])).min(tail)
}

#[inline]
fn add_block(m: &mut [f64], n: usize, r: usize, c: usize, b: [f64; 3], sign: f64) {
    m[c * n + r] += sign * b[0];
    m[(c + 1) * n + r] += sign * b[1];
    m[c * n + r + 1] += sign * b[1];
    m[(c + 1) * n + r + 1] += sign * b[2];
}

/// out = H x for symmetric column-major H.
pub fn sym_mul(h: &[f64], x: &[f64], out: &mut [f64], n: usize) {
    out.iter_mut().for_each(|v| *v = 0.0);
    for (c, &xc) in x.iter().enumerate() {
        if xc == 0.0 {
            continue;
        }
        let col = &h[c * n..(c + 1) * n];
        for (o, &hv) in out.iter_mut().zip(col) {
            *o += hv * xc;
        }
    }
}

/// out = H x, from the Hessian's parts (O(n q)) or the dense product. `pos` and `acc` are n scratch.
pub fn hess_mul(qp: &QpData<'_>, x: &[f64], out: &mut [f64], pos: &mut [f64], acc: &mut [f64]) {
    let parts = match qp.hessian {
        Hessian::Parts(p) => p,
        Hessian::Dense(h) => {
            sym_mul(h, x, out, x.len());
            return;
        }
    };
    let h = qp.horizon;
    let q = 2 * qp.n_robots;
    let qq = q * q;
    let rate = 2.0 * parts.w_rate;
    // Effort and rate: tridiagonal per coordinate.
    for k in 0..h {
        let e = 2.0 * parts.w_u + rate + if k + 1 < h { rate } else { 0.0 };
        for a in 0..q {
            let j = k * q + a;
            let mut v = e * x[j];
            if k > 0 {
                v -= rate * x[j - q];
            }
            if k + 1 < h {
                v -= rate * x[j + q];
            }
            out[j] = v;
        }
    }
    // Position blocks: dt Lᵀ (F + W_k) dt L x.
    for a in 0..q {
        let mut p = 0.0;
        for k in 0..h {
            p += qp.dt * x[k * q + a];
            pos[k * q + a] = p;
        }
    }
    for k in 0..h {
        let w = &parts.blocks[k * qq..(k + 1) * qq];
        let p = &pos[k * q..(k + 1) * q];
        for a in 0..q {
            let row = a * q;
            let mut v = 0.0;
            for b in 0..q {
                v += (parts.formation[row + b] + w[row + b]) * p[b];
            }
            acc[k * q + a] = v;
        }
    }
    for a in 0..q {
        let mut s = 0.0;
        for k in (0..h).rev() {
            s += acc[k * q + a];
            out[k * q + a] += qp.dt * s;
        }
    }
}

/// out = A x (m rows). `pos` is n scratch for the integrated positions.
pub fn a_mul(qp: &QpData<'_>, x: &[f64], out: &mut [f64], pos: &mut [f64]) {
    let h = qp.horizon;
    if !qp.rows.is_empty() {
        let q = 2 * qp.n_robots;
        for e in 0..q {
            let mut acc = 0.0;
            for k in 0..h {
                acc += qp.dt * x[k * q + e];
                pos[k * q + e] = acc;
            }
        }
    }
    a_mul_at(qp, x, pos, out);
}

/// out = A x with the position step `pos` (= dt L x) already known.
fn a_mul_at(qp: &QpData<'_>, x: &[f64], pos: &[f64], out: &mut [f64]) {
    for (o, row) in out.iter_mut().zip(qp.urows) {
        let (j, jm) = (row.j as usize, row.jm as usize);
        *o = row.a.x * (x[j] + row.cm * x[jm]) + row.a.y * (x[j + 1] + row.cm * x[jm + 1]);
    }
    let q = 2 * qp.n_robots;
    let mu = qp.urows.len();
    for (r, id) in qp.rows.iter().enumerate() {
        let c = &qp.row_coef[r * q..(r + 1) * q];
        let p = &pos[id.k * q..(id.k + 1) * q];
        out[mu + r] = c.iter().zip(p).map(|(a, b)| a * b).sum();
    }
}

/// out = (I − S)ᵀ Aᵀ y, the right-hand side of the banded system: the
/// facet rows' part differenced (it is local in δ), the position rows'
/// `dt c` directly, because `(I − S)ᵀ Lᵀ = I`. `f` is n scratch.
fn at_mul_y(qp: &QpData<'_>, y: &[f64], out: &mut [f64], f: &mut [f64]) {
    let h = qp.horizon;
    let q = 2 * qp.n_robots;
    f.iter_mut().for_each(|v| *v = 0.0);
    for (row, &yr) in qp.urows.iter().zip(y) {
        let (j, jm) = (row.j as usize, row.jm as usize);
        let (gx, gy) = (row.a.x * yr, row.a.y * yr);
        f[j] += gx;
        f[j + 1] += gy;
        f[jm] += row.cm * gx;
        f[jm + 1] += row.cm * gy;
    }
    for k in 0..h {
        for e in 0..q {
            let j = k * q + e;
            out[j] = f[j] - if k + 1 < h { f[j + q] } else { 0.0 };
        }
    }
    let mu = qp.urows.len();
    for (r, id) in qp.rows.iter().enumerate() {
        let c = &qp.row_coef[r * q..(r + 1) * q];
        let yr = qp.dt * y[mu + r];
        for e in 0..q {
            out[id.k * q + e] += yr * c[e];
        }
    }
}

/// out = Aᵀ y (n entries). `adj` is n scratch.
pub fn at_mul(qp: &QpData<'_>, y: &[f64], out: &mut [f64], adj: &mut [f64]) {
    let nr = qp.n_robots;
    let h = qp.horizon;
    out.iter_mut().for_each(|v| *v = 0.0);
    for (row, &yr) in qp.urows.iter().zip(y) {
        let (j, jm) = (row.j as usize, row.jm as usize);
        let (gx, gy) = (row.a.x * yr, row.a.y * yr);
        out[j] += gx;
        out[j + 1] += gy;
        out[jm] += row.cm * gx;
        out[jm + 1] += row.cm * gy;
    }
    if qp.rows.is_empty() {
        return;
    }
    let q = 2 * nr;
    adj.iter_mut().for_each(|v| *v = 0.0);
    let mu = qp.urows.len();
    for (r, id) in qp.rows.iter().enumerate() {
        let c = &qp.row_coef[r * q..(r + 1) * q];
        let yr = y[mu + r];
        for e in 0..q {
            adj[id.k * q + e] += yr * c[e];
        }
    }
    for e in 0..q {
        let mut acc = 0.0;
        for k in (0..h).rev() {
            acc += adj[k * q + e];
            out[k * q + e] += qp.dt * acc;
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::{Rng, SeedableRng};
    use rand_chacha::ChaCha8Rng;

    struct Owned {
        hessian: Vec<f64>,
        gradient: Vec<f64>,
        urows: Vec<URow>,
        urow_c: Vec<f64>,
        rows: Vec<RowId>,
        row_c: Vec<f64>,
        row_coef: Vec<f64>,
    }

    fn random_qp(
        rng: &mut ChaCha8Rng,
        nr: usize,
        h: usize,
        poly: &Polygon,
        n_rows: usize,
    ) -> Owned {
        let n = 2 * nr * h;
        // H = BᵀB + 0.1 I.
        let b: Vec<f64> = (0..n * n).map(|_| rng.random_range(-0.3..0.3)).collect();
        let mut hessian = vec![0.0; n * n];
        for i in 0..n {
            for j in 0..n {
                let mut s = if i == j { 0.1 } else { 0.0 };
                for k in 0..n {
                    s += b[k * n + i] * b[k * n + j];
                }
                hessian[j * n + i] = s;
            }
        }
        let gradient = (0..n).map(|_| rng.random_range(-3.0..3.0)).collect();
        let sides = poly.normals.len();
        let mut urows = Vec::new();
        for accel in [false, true] {
            for k in 0..h {
                for i in 0..nr {
                    for f in 0..sides {
                        urows.push(URow::new(k, i, f, accel, nr, poly.normals[f]));
                    }
                }
            }
        }
        let urow_c = (0..urows.len())
            .map(|_| -rng.random_range(0.05..0.8))
            .collect();
        let q = 2 * nr;
        let rows = (0..n_rows)
            .map(|r| RowId {
                o: r,
                k: rng.random_range(0..h),
                part: 0,
            })
            .collect();
        let row_c = (0..n_rows).map(|_| -rng.random_range(0.0..0.3)).collect();
        let row_coef = (0..n_rows * q)
            .map(|_| rng.random_range(-1.0..1.0))
            .collect();
        Owned {
            hessian,
            gradient,
            urows,
            urow_c,
            rows,
            row_c,
            row_coef,
        }
    }

    fn data<'a>(o: &'a Owned, nr: usize, h: usize, poly: &'a Polygon) -> QpData<'a> {
        QpData {
            n_robots: nr,
            horizon: h,
            dt: 0.1,
            polygon: poly,
            hessian: Hessian::Dense(&o.hessian),
            gradient: &o.gradient,
            urows: &o.urows,
            urow_c: &o.urow_c,
            rows: &o.rows,
            row_c: &o.row_c,
            row_coef: &o.row_coef,
        }
    }

    #[test]
    fn a_and_at_are_adjoint() {
        let mut rng = ChaCha8Rng::seed_from_u64(3);
        let poly = Polygon::new(6);
        let (nr, h) = (3, 4);
        let o = random_qp(&mut rng, nr, h, &poly, 5);
        let qp = data(&o, nr, h, &poly);
        let x: Vec<f64> = (0..qp.n()).map(|_| rng.random_range(-1.0..1.0)).collect();
        let y: Vec<f64> = (0..qp.m()).map(|_| rng.random_range(-1.0..1.0)).collect();
        let mut ax = vec![0.0; qp.m()];
        let mut aty = vec![0.0; qp.n()];
        let mut tmp = vec![0.0; qp.n()];
        a_mul(&qp, &x, &mut ax, &mut tmp);
        at_mul(&qp, &y, &mut aty, &mut tmp);
        let l: f64 = ax.iter().zip(&y).map(|(a, b)| a * b).sum();
        let r: f64 = aty.iter().zip(&x).map(|(a, b)| a * b).sum();
        assert!((l - r).abs() < 1e-10, "{l} vs {r}");
    }

    #[test]
    fn solution_satisfies_kkt_conditions() {
        let mut rng = ChaCha8Rng::seed_from_u64(5);
        let poly = Polygon::new(8);
        for (nr, h, rows) in [(2, 5, 6), (2, 20, 30), (4, 8, 12)] {
            let o = random_qp(&mut rng, nr, h, &poly, rows);
            let qp = data(&o, nr, h, &poly);
            let mut solver = DenseQp::new(nr, h, qp.m());
            let iters = solver.solve(&qp).expect("feasible QP solves");
            assert!(iters > 0 && iters < 40);
            let (n, m) = (qp.n(), qp.m());
            let mut ax = vec![0.0; m];
            let mut tmp = vec![0.0; n];
            a_mul(&qp, &solver.x, &mut ax, &mut tmp);
            let mut active = 0;
            for r in 0..m {
                assert!(ax[r] <= qp.rhs(r) + 1e-7, "row {r} violated");
                assert!(solver.z[r] >= 0.0);
                let comp = solver.z[r] * (qp.rhs(r) - ax[r]);
                assert!(comp < 1e-6, "row {r}: complementarity {comp}");
                if solver.z[r] > 1e-6 {
                    active += 1;
                }
            }
            assert!(active > 0, "random instance should have active rows");
            let mut hx = vec![0.0; n];
            sym_mul(&o.hessian, &solver.x, &mut hx, n);
            let mut atz = vec![0.0; n];
            at_mul(&qp, &solver.z, &mut atz, &mut tmp);
            for j in 0..n {
                assert!((hx[j] + o.gradient[j] + atz[j]).abs() < 1e-7);
            }
        }
    }

    /// A QP whose Hessian has the planner's structure: effort, rate,
    /// formation and random PSD position blocks (`scale` sets their size),
    /// given both as parts and as the dense condensed matrix.
    struct Structured {
        o: Owned,
        w_u: f64,
        w_rate: f64,
        formation: Vec<f64>,
        blocks: Vec<f64>,
    }

    fn structured_qp(
        rng: &mut ChaCha8Rng,
        nr: usize,
        h: usize,
        poly: &Polygon,
        n_rows: usize,
        scale: f64,
    ) -> Structured {
        let mut o = random_qp(rng, nr, h, poly, n_rows);
        let (n, q) = (2 * nr * h, 2 * nr);
        let w_u = rng.random_range(0.01..0.2);
        let w_rate = rng.random_range(0.1..2.0);
        let formation = crate::linearisation::formation_block(nr, rng.random_range(1.0..10.0));
        let mut blocks = vec![0.0; h * q * q];
        for k in 0..h {
            // BᵀB with B q × q, times a per-step magnitude up to `scale`.
            let mag = scale * rng.random_range(0.0f64..1.0).powi(2);
            let b: Vec<f64> = (0..q * q).map(|_| rng.random_range(-1.0..1.0)).collect();
            for a in 0..q {
                for c in 0..q {
                    let v: f64 = (0..q).map(|e| b[e * q + a] * b[e * q + c]).sum();
                    blocks[k * q * q + a * q + c] = mag * v;
                }
            }
        }
        let mut hess = vec![0.0; n * n];
        for k in 0..h {
            for a in 0..q {
                let j = k * q + a;
                hess[j * n + j] += 2.0 * w_u + 2.0 * w_rate;
                if k > 0 {
                    let jm = j - q;
                    hess[jm * n + jm] += 2.0 * w_rate;
                    hess[jm * n + j] -= 2.0 * w_rate;
                    hess[j * n + jm] -= 2.0 * w_rate;
                }
            }
        }
        let mut all = blocks.clone();
        for k in 0..h {
            for (b, f) in all[k * q * q..(k + 1) * q * q].iter_mut().zip(&formation) {
                *b += f;
            }
        }
        let mut suffix = vec![0.0; h * q * q];
        crate::linearisation::scatter_suffix(&mut hess, &all, &mut suffix, nr, h, 0.1);
        o.hessian = hess;
        Structured {
            o,
            w_u,
            w_rate,
            formation,
            blocks,
        }
    }

    fn structured_data<'a>(
        st: &'a Structured,
        nr: usize,
        h: usize,
        poly: &'a Polygon,
        banded: bool,
    ) -> QpData<'a> {
        let mut d = data(&st.o, nr, h, poly);
        if banded {
            d.hessian = Hessian::Parts(HessianParts {
                w_u: st.w_u,
                w_rate: st.w_rate,
                formation: &st.formation,
                blocks: &st.blocks,
            });
        }
        d
    }

    fn rel_diff(a: &[f64], b: &[f64]) -> f64 {
        let num: f64 = a.iter().zip(b).map(|(x, y)| (x - y) * (x - y)).sum();
        let den: f64 = b.iter().map(|y| y * y).sum();
        (num / den).sqrt()
    }

    /// Sets an interior-point state with barrier scalings z/s spread over
    /// [1e-8, 1e`log_max`] (some rows at the 1e14 cap) and random residuals.
    fn random_state(
        solver: &mut DenseQp,
        qp: &QpData<'_>,
        rng: &mut ChaCha8Rng,
        log_max: f64,
        active: f64,
    ) {
        let m = qp.m();
        for v in [
            &mut solver.z,
            &mut solver.s,
            &mut solver.ds,
            &mut solver.dz,
            &mut solver.rp,
            &mut solver.rc,
            &mut solver.tm,
            &mut solver.b,
            &mut solver.inv_s,
        ] {
            v.clear();
            v.resize(m, 0.0);
        }
        // Near a solution: inactive rows have a slack and z/s ≤ 1; active
        // rows a multiplier O(1) and a vanishing slack, z/s up to
        // 10^log_max (the 1e14 cap applies above it).
        for r in 0..m {
            let (z, s) = if rng.random_range(0.0..1.0) < active {
                let z = 10f64.powf(rng.random_range(-2.0..2.0));
                let lo = if log_max > 6.0 { 4.0 } else { log_max - 2.0 };
                (z, z / 10f64.powf(rng.random_range(lo..log_max)))
            } else {
                let s = 10f64.powf(rng.random_range(-3.0..0.0));
                (s * 10f64.powf(rng.random_range(-8.0..0.0)), s)
            };
            solver.s[r] = s;
            solver.z[r] = z;
            solver.inv_s[r] = 1.0 / s;
            solver.rp[r] = rng.random_range(-1e-8..1e-8);
        }
        let mu = solver
            .s
            .iter()
            .zip(&solver.z)
            .map(|(s, z)| s * z)
            .sum::<f64>()
            / m as f64;
        for r in 0..m {
            solver.rc[r] = -solver.s[r] * solver.z[r] + 0.1 * mu;
        }
        for j in 0..qp.n() {
            solver.rd[j] = rng.random_range(-1.0..1.0);
        }
    }

    /// Double-double accumulator (TwoSum / FMA TwoProd): sums of products
    /// to about 32 digits, for reference residuals.
    #[derive(Clone, Copy, Default)]
    struct Dd(f64, f64);

    impl Dd {
        fn add(self, x: f64) -> Dd {
            let s = self.0 + x;
            let bp = s - self.0;
            let e = (self.0 - (s - bp)) + (x - bp);
            let lo = self.1 + e;
            let hi = s + lo;
            Dd(hi, lo - (hi - s))
        }
        fn add_prod(self, a: f64, b: f64) -> Dd {
            let p = a * b;
            self.add(p).add(a.mul_add(b, -p))
        }
        fn add_dd(self, x: Dd) -> Dd {
            self.add(x.0).add(x.1)
        }
        fn val(self) -> f64 {
            self.0 + self.1
        }
    }

    /// `rhs − K dx` with rhs = −r_d − Aᵀ S⁻¹(rc + Z r_p) and
    /// K = H + Aᵀ diag(min(z/s, cap)) A from the structured parts, in
    /// double-double: the residual of the exact system both solves face.
    fn reference_residual(
        solver: &DenseQp,
        qp: &QpData<'_>,
        st: &Structured,
        dx: &[f64],
    ) -> Vec<f64> {
        let (nr, h, dt) = (qp.n_robots, qp.horizon, qp.dt);
        let (n, q) = (2 * nr * h, 2 * nr);
        let m = qp.m();
        let mu = qp.urows.len();
        let mut out = vec![Dd::default(); n];
        // Position rows' and blocks' contributions through positions.
        let mut pos = vec![Dd::default(); n];
        for e in 0..q {
            let mut acc = Dd::default();
            for k in 0..h {
                acc = acc.add_prod(dt, dx[k * q + e]);
                pos[k * q + e] = acc;
            }
        }
        let mut adj = vec![Dd::default(); n];
        for k in 0..h {
            for a in 0..q {
                let mut v = Dd::default();
                for b in 0..q {
                    let w = st.formation[a * q + b] + st.blocks[k * q * q + a * q + b];
                    v = v
                        .add_prod(w, pos[k * q + b].0)
                        .add_prod(w, pos[k * q + b].1);
                }
                adj[k * q + a] = Dd(-v.0, -v.1);
            }
        }
        for r in 0..m {
            let d = (solver.z[r] * solver.inv_s[r]).min(MAX_SCALING);
            let t = (solver.rc[r] + solver.z[r] * solver.rp[r]) * solver.inv_s[r];
            if r < mu {
                let row = qp.urows[r];
                let (j, jm) = (row.j as usize, row.jm as usize);
                let ax = Dd::default()
                    .add_prod(row.a.x, dx[j])
                    .add_prod(row.a.y, dx[j + 1])
                    .add_prod(row.a.x * row.cm, dx[jm])
                    .add_prod(row.a.y * row.cm, dx[jm + 1]);
                // −(d · a·dx) − t, times the row's coefficients.
                let y = Dd::default().add_prod(-d, ax.0).add_prod(-d, ax.1).add(-t);
                for (col, coef) in [
                    (j, row.a.x),
                    (j + 1, row.a.y),
                    (jm, row.a.x * row.cm),
                    (jm + 1, row.a.y * row.cm),
                ] {
                    out[col] = out[col].add_prod(coef, y.0).add_prod(coef, y.1);
                }
            } else {
                let id = qp.rows[r - mu];
                let c = &qp.row_coef[(r - mu) * q..(r - mu + 1) * q];
                let mut cp = Dd::default();
                for e in 0..q {
                    cp = cp
                        .add_prod(c[e], pos[id.k * q + e].0)
                        .add_prod(c[e], pos[id.k * q + e].1);
                }
                let y = Dd::default().add_prod(-d, cp.0).add_prod(-d, cp.1).add(-t);
                for e in 0..q {
                    let a = &mut adj[id.k * q + e];
                    *a = a.add_prod(c[e], y.0).add_prod(c[e], y.1);
                }
            }
        }
        for e in 0..q {
            let mut acc = Dd::default();
            for k in (0..h).rev() {
                acc = acc.add_dd(adj[k * q + e]);
                out[k * q + e] = out[k * q + e].add_prod(dt, acc.0).add_prod(dt, acc.1);
            }
        }
        let rate = 2.0 * st.w_rate;
        (0..n)
            .map(|j| {
                let k = j / q;
                let e = 2.0 * st.w_u + rate + if k + 1 < h { rate } else { 0.0 };
                let mut v = out[j].add(-solver.rd[j]).add_prod(-e, dx[j]);
                if k > 0 {
                    v = v.add_prod(rate, dx[j - q]);
                }
                if k + 1 < h {
                    v = v.add_prod(rate, dx[j + q]);
                }
                v.val()
            })
            .collect()
    }

    /// The Newton direction of both factorisations at one state, and the
    /// reference (the dense direction after one refinement step with a
    /// double-double residual).
    fn directions(
        st: &Structured,
        nr: usize,
        h: usize,
        poly: &Polygon,
        seed: u64,
        log_max: f64,
        active: f64,
    ) -> [Vec<f64>; 3] {
        let mut out: [Vec<f64>; 3] = Default::default();
        for banded in [false, true] {
            let qp = structured_data(st, nr, h, poly, banded);
            let mut solver = DenseQp::new(nr, h, qp.m());
            let mut r = ChaCha8Rng::seed_from_u64(seed);
            random_state(&mut solver, &qp, &mut r, log_max, active);
            solver.factor(&qp).expect("positive definite");
            assert_eq!(solver.banded, banded);
            solver.direction(&qp);
            let dx = solver.dx.clone();
            if !banded {
                let res = reference_residual(&solver, &qp, st, &dx);
                solver.rd.iter_mut().zip(&res).for_each(|(r, v)| *r = -v);
                solver.rp.iter_mut().for_each(|v| *v = 0.0);
                solver.rc.iter_mut().for_each(|v| *v = 0.0);
                solver.direction(&qp);
                out[2] = dx.iter().zip(&solver.dx).map(|(a, b)| a + b).collect();
            }
            out[banded as usize] = dx;
        }
        out
    }

    #[test]
    fn banded_newton_direction_equals_the_dense_one() {
        let mut rng = ChaCha8Rng::seed_from_u64(21);
        let poly = Polygon::new(8);
        let mut worst = 0.0f64;
        // (robots, H, position rows, block magnitude, largest z/s as a
        // power of ten, fraction of rows active). Every row equally scaled
        // (fraction 1.0), up to the 1e14 cap, or a few rows active at up
        // to 1e4: the two agree to 1e-9.
        for (nr, h, rows, scale, log_max, active) in [
            (2, 20, 40, 1.0, 4.0, 0.1),
            (2, 20, 40, 100.0, 4.0, 0.3),
            (2, 20, 80, 10.0, 15.0, 1.0),
            (2, 40, 120, 10.0, 15.0, 1.0),
            (2, 10, 30, 1.0, 15.0, 1.0),
            (3, 8, 24, 10.0, 15.0, 1.0),
            (4, 20, 60, 10.0, 15.0, 1.0),
            (1, 12, 10, 1.0, 15.0, 1.0),
        ] {
            for _ in 0..50 {
                let st = structured_qp(&mut rng, nr, h, &poly, rows, scale);
                let [dense, banded, _] =
                    directions(&st, nr, h, &poly, rng.random(), log_max, active);
                let e = rel_diff(&banded, &dense);
                assert!(
                    e < 1e-9,
                    "N {nr} H {h} 1e{log_max} {active}: dx differs by {e:e}"
                );
                worst = worst.max(e);
            }
        }
        eprintln!("banded vs dense dx: largest relative difference {worst:e}");
    }

    #[test]
    fn banded_newton_direction_is_accurate_with_few_rows_strongly_active() {
        // A few rows active at z/s up to 1e10 (an interior point near its
        // answer), the rest inactive: K is ill-conditioned, and both
        // directions are measured against the refined reference. The
        // banded system carries cond(I − S)² (≈ 700 at H = 20) on top of
        // K's condition number, so it is less accurate than the dense one.
        let mut rng = ChaCha8Rng::seed_from_u64(25);
        let poly = Polygon::new(8);
        let (mut worst_banded, mut worst_dense) = (0.0f64, 0.0f64);
        for (nr, h, rows, log_max) in [(2, 20, 40, 8.0), (2, 20, 60, 10.0), (3, 10, 30, 10.0)] {
            for _ in 0..50 {
                let st = structured_qp(&mut rng, nr, h, &poly, rows, 10.0);
                let [dense, banded, reference] =
                    directions(&st, nr, h, &poly, rng.random(), log_max, 0.1);
                worst_banded = worst_banded.max(rel_diff(&banded, &reference));
                worst_dense = worst_dense.max(rel_diff(&dense, &reference));
            }
        }
        eprintln!("relative error of dx: banded {worst_banded:e}, dense {worst_dense:e}");
        assert!(worst_banded < 1e-5, "banded {worst_banded:e}");
    }

    #[test]
    fn banded_qp_solve_equals_the_dense_one() {
        let mut rng = ChaCha8Rng::seed_from_u64(22);
        let poly = Polygon::new(8);
        for (nr, h, rows, scale) in [(2, 20, 40, 1.0), (2, 20, 60, 50.0), (3, 10, 30, 5.0)] {
            for _ in 0..4 {
                let st = structured_qp(&mut rng, nr, h, &poly, rows, scale);
                let mut out = Vec::new();
                for banded in [false, true] {
                    let qp = structured_data(&st, nr, h, &poly, banded);
                    let mut solver = DenseQp::new(nr, h, qp.m());
                    let it = solver.solve(&qp).expect("feasible QP solves");
                    out.push((solver.x.clone(), it));
                }
                let e = rel_diff(&out[1].0, &out[0].0);
                assert!(e < 1e-7, "solutions differ by {e:e}");
                assert!(
                    out[0].1.abs_diff(out[1].1) <= 1,
                    "{} vs {}",
                    out[0].1,
                    out[1].1
                );
            }
        }
    }

    #[test]
    fn structured_product_equals_the_dense_hessian() {
        let mut rng = ChaCha8Rng::seed_from_u64(23);
        let poly = Polygon::new(8);
        for (nr, h) in [(2, 20), (3, 7), (1, 5)] {
            let st = structured_qp(&mut rng, nr, h, &poly, 3, 10.0);
            let n = 2 * nr * h;
            let x: Vec<f64> = (0..n).map(|_| rng.random_range(-1.0..1.0)).collect();
            let (mut a, mut b) = (vec![0.0; n], vec![0.0; n]);
            let (mut t1, mut t2) = (vec![0.0; n], vec![0.0; n]);
            hess_mul(
                &structured_data(&st, nr, h, &poly, true),
                &x,
                &mut a,
                &mut t1,
                &mut t2,
            );
            hess_mul(
                &structured_data(&st, nr, h, &poly, false),
                &x,
                &mut b,
                &mut t1,
                &mut t2,
            );
            assert!(rel_diff(&a, &b) < 1e-13);
        }
    }

    #[test]
    fn band_cholesky_solves_a_band_system() {
        let mut rng = ChaCha8Rng::seed_from_u64(24);
        // Unrolled bandwidths and the generic one.
        for (n, bw) in [(30, 4), (40, 9), (7, 9), (50, 13)] {
            let mut band = Band::new(n, bw);
            let mut dense = vec![0.0; n * n];
            for j in 0..n {
                for t in 0..=bw.min(n - 1 - j) {
                    let v = if t == 0 {
                        2.0 * bw as f64
                    } else {
                        rng.random_range(-1.0..1.0)
                    };
                    band.add(j + t, j, v);
                    dense[j * n + j + t] = v;
                    dense[(j + t) * n + j] = v;
                }
            }
            let x: Vec<f64> = (0..n).map(|_| rng.random_range(-1.0..1.0)).collect();
            let mut b = vec![0.0; n];
            sym_mul(&dense, &x, &mut b, n);
            band.factor().unwrap();
            band.solve(&mut b);
            assert!(rel_diff(&b, &x) < 1e-13, "n {n} bw {bw}");
        }
    }

    #[test]
    fn infeasible_qp_is_reported_not_returned() {
        let mut rng = ChaCha8Rng::seed_from_u64(9);
        let poly = Polygon::new(8);
        let (nr, h) = (2, 4);
        let mut o = random_qp(&mut rng, nr, h, &poly, 0);
        // Speed facets demand a·u ≤ −1 for opposite normals: impossible.
        o.urow_c.iter_mut().for_each(|c| *c = 1.0);
        let qp = data(&o, nr, h, &poly);
        let mut solver = DenseQp::new(nr, h, qp.m());
        assert!(solver.solve(&qp).is_err());
    }
}
