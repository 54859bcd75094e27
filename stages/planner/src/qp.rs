//! The project's dense convex QP solver: a Mehrotra predictor–corrector
//! primal-dual interior point on the condensed subproblem
//!
//! ```text
//! min ½ δᵀ H δ + gᵀ δ   s.t.  A δ ≤ −c
//! ```
//!
//! with `H` dense n × n (n = 2NH, 80 for two robots and H = 20). `A` is
//! never formed: speed and acceleration facet rows touch one or two 2-vector
//! blocks of δ, and obstacle rows act on positions, which are prefix sums
//! of δ; so `Aδ`, `Aᵀy` are O(m + n) and `Aᵀ D A` is a block update plus a
//! suffix-sum scatter. Each iteration factors `K = H + Aᵀ D A` with faer's
//! in-place dense Cholesky (`Par::Seq`) into preallocated memory: nothing
//! allocates per solve once the row capacity is reached.

use crate::linearisation::{scatter_suffix_lower, Polygon, RowId, URow};
use faer::dyn_stack::{MemBuffer, MemStack};
use faer::linalg::cholesky::llt;
use faer::{MatMut, MatRef, Par};

/// One QP subproblem, borrowed from the linearisation.
pub struct QpData<'a> {
    pub n_robots: usize,
    pub horizon: usize,
    pub dt: f64,
    pub polygon: &'a Polygon,
    /// n × n column-major.
    pub hessian: &'a [f64],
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
            let mut gap = 0.0;
            for r in 0..m {
                gap += self.s[r] * self.z[r];
            }
            let mu = if m > 0 { gap / m as f64 } else { 0.0 };
            let rp_inf = inf_norm(&self.rp);
            let rd_inf = inf_norm(&self.rd);
            if !(rd_inf.is_finite()
                && rp_inf.is_finite()
                && mu.is_finite()
                && inf_norm(&self.x).is_finite())
            {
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
            let z_inf = self.z.iter().fold(0.0f64, |a, &v| a.max(v));
            let x_inf = self.x.iter().fold(0.0f64, |a, &v| a.max(v.abs()));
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
            let mut gap_aff = 0.0;
            for r in 0..m {
                gap_aff +=
                    (self.s[r] + alpha_aff * self.ds[r]) * (self.z[r] + alpha_aff * self.dz[r]);
            }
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
        sym_mul(qp.hessian, &self.x, &mut self.rd, n);
        at_mul(qp, &self.z, &mut self.tn, &mut self.pos_tmp);
        for j in 0..n {
            self.rd[j] += qp.gradient[j] + self.tn[j];
        }
        a_mul(qp, &self.x, &mut self.tm, &mut self.pos_tmp);
        for r in 0..self.rp.len() {
            self.rp[r] = self.tm[r] + self.s[r] - self.b[r];
        }
    }

    /// K = H + Aᵀ diag(z/s) A, Cholesky in place.
    fn factor(&mut self, qp: &QpData<'_>) -> Result<(), QpError> {
        let n = self.n;
        let nr = self.n_robots;
        let h = self.horizon;
        self.kkt.copy_from_slice(qp.hessian);
        // Facet rows: aggregate Σ d a aᵀ per 2-block first (diagonal and
        // the (k, k−1) coupling of acceleration rows), then touch K once
        // per block.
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
            let q = 2 * nr;
            let qq = q * q;
            self.blocks.iter_mut().for_each(|b| *b = 0.0);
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
            scatter_suffix_lower(&mut self.kkt, &self.blocks, &mut self.suffix, nr, h, qp.dt);
        }
        let stack = MemStack::new(&mut self.mem);
        let reg = llt::factor::LltRegularization {
            dynamic_regularization_delta: 1e-10,
            dynamic_regularization_epsilon: 1e-14,
        };
        let kmat = MatMut::from_column_major_slice_mut(&mut self.kkt, n, n);
        llt::factor::cholesky_in_place(kmat, reg, Par::Seq, stack, Default::default())
            .map(|_| ())
            .map_err(|_| QpError::Factorisation)
    }

    /// Newton direction for the current `rc` (target complementarity):
    /// K dx = −r_d − Aᵀ S⁻¹(rc + Z r_p); ds = −r_p − A dx; dz = S⁻¹(rc − Z ds).
    fn direction(&mut self, qp: &QpData<'_>) {
        let n = self.n;
        let m = self.s.len();
        for r in 0..m {
            self.tm[r] = (self.rc[r] + self.z[r] * self.rp[r]) * self.inv_s[r];
        }
        at_mul(qp, &self.tm, &mut self.tn, &mut self.pos_tmp);
        for j in 0..n {
            self.dx[j] = -self.rd[j] - self.tn[j];
        }
        let stack = MemStack::new(&mut self.mem);
        let l = MatRef::from_column_major_slice(&self.kkt, n, n);
        let rhs = MatMut::from_column_major_slice_mut(&mut self.dx, n, 1);
        llt::solve::solve_in_place(l, rhs, Par::Seq, stack);
        a_mul(qp, &self.dx, &mut self.tm, &mut self.pos_tmp);
        for r in 0..m {
            self.ds[r] = -self.rp[r] - self.tm[r];
            self.dz[r] = (self.rc[r] - self.z[r] * self.ds[r]) * self.inv_s[r];
        }
    }

    /// Largest α ≤ 1 keeping s + α ds ≥ 0 and z + α dz ≥ 0.
    fn max_step(&self) -> f64 {
        // Branch-free so it vectorises: α ≤ −s/ds wherever ds < 0.
        let ratio = |v: &[f64], dv: &[f64]| {
            v.iter()
                .zip(dv)
                .map(|(&x, &d)| if d < 0.0 { -x / d } else { f64::INFINITY })
                .fold(1.0f64, f64::min)
        };
        ratio(&self.s, &self.ds).min(ratio(&self.z, &self.dz))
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

/// Max |v|, NaN if any entry is NaN (`f64::max` would hide it).
pub fn inf_norm(v: &[f64]) -> f64 {
    let mut m = 0.0f64;
    for &x in v {
        if x.is_nan() {
            return f64::NAN;
        }
        m = m.max(x.abs());
    }
    m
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

/// out = A x (m rows). `pos` is n scratch for the integrated positions.
pub fn a_mul(qp: &QpData<'_>, x: &[f64], out: &mut [f64], pos: &mut [f64]) {
    let nr = qp.n_robots;
    let h = qp.horizon;
    for (o, row) in out.iter_mut().zip(qp.urows) {
        let (j, jm) = (row.j as usize, row.jm as usize);
        *o = row.a.x * (x[j] + row.cm * x[jm]) + row.a.y * (x[j + 1] + row.cm * x[jm + 1]);
    }
    if qp.rows.is_empty() {
        return;
    }
    let q = 2 * nr;
    for e in 0..q {
        let mut acc = 0.0;
        for k in 0..h {
            acc += qp.dt * x[k * q + e];
            pos[k * q + e] = acc;
        }
    }
    let mu = qp.urows.len();
    for (r, id) in qp.rows.iter().enumerate() {
        let c = &qp.row_coef[r * q..(r + 1) * q];
        let p = &pos[id.k * q..(id.k + 1) * q];
        out[mu + r] = c.iter().zip(p).map(|(a, b)| a * b).sum();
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
            hessian: &o.hessian,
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
