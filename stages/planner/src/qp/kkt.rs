//! The planner's reduced KKT system `K = H + Aᵀ D A` on the condensed QP
//! ([`QpData`]): the rows' `d a aᵀ` aggregated per block, then either the
//! banded `K_y` in scaled positions and [`Band`]'s Cholesky
//! ([`Hessian::Parts`]) or the dense K and faer's ([`Hessian::Dense`]).
//! [`CondensedKkt`] is the [`KktOperator`] the interior point runs on.

use super::band::{add_band_block, REG_DELTA, REG_EPS};
use super::data::{Hessian, HessianParts, QpData};
use super::faer_factor::{BandSystem, KktFactor};
use super::operator::KktOperator;
use super::structured::{a_mul, a_mul_at, at_mul, at_mul_y, hess_mul, scatter_suffix_lower};
use super::QpError;
use faer::dyn_stack::{MemBuffer, MemStack};
use faer::linalg::cholesky::llt;
use faer::{MatMut, MatRef, Par};

/// Preallocated workspace of the KKT system for one (N, H).
pub struct KktWorkspace {
    n: usize,
    n_robots: usize,
    horizon: usize,
    /// n scratch: integrated positions, adjoint sums.
    pos: Vec<f64>,
    tn: Vec<f64>,
    kkt: Vec<f64>,
    /// Facet rows' `d a aᵀ` per 2-block, and the (k, k−1) coupling of
    /// acceleration rows.
    diag: Vec<[f64; 3]>,
    cross: Vec<[f64; 3]>,
    /// Position rows' `d c cᵀ` per step, q × q.
    blocks: Vec<f64>,
    suffix: Vec<f64>,
    mem: MemBuffer,
    /// K_y and its Cholesky factor (`[planner] kkt_factor`).
    band: BandSystem,
    /// Whether the last factorisation was the banded one.
    pub(super) banded: bool,
    /// Right-hand side, then solution, of the banded system.
    ty: Vec<f64>,
}

impl KktWorkspace {
    pub fn new(n_robots: usize, horizon: usize) -> Self {
        let n = 2 * n_robots * horizon;
        let q = 2 * n_robots;
        let req = llt::factor::cholesky_in_place_scratch::<f64>(n, Par::Seq, Default::default())
            .or(llt::solve::solve_in_place_scratch::<f64>(n, 1, Par::Seq));
        let bw = 2 * q + 1;
        Self {
            n,
            n_robots,
            horizon,
            pos: vec![0.0; n],
            tn: vec![0.0; n],
            kkt: vec![0.0; n * n],
            diag: vec![[0.0; 3]; n_robots * horizon],
            cross: vec![[0.0; 3]; n_robots * horizon],
            blocks: vec![0.0; horizon * q * q],
            suffix: vec![0.0; horizon * q * q],
            mem: MemBuffer::new(req),
            band: BandSystem::hand_written(n, bw),
            banded: false,
            ty: vec![0.0; n],
        }
    }
}

impl KktWorkspace {
    /// Factors `K_y` with `kind` from now on (allocates its storage here,
    /// once).
    pub fn set_kkt_factor(&mut self, kind: KktFactor) -> Result<(), QpError> {
        self.band = BandSystem::new(kind, self.n, self.band.bw())?;
        Ok(())
    }

    /// What factors `K_y`: `band`, `faer dense`, `faer sparse simplicial`
    /// or `faer sparse supernodal`.
    pub fn kkt_factor_name(&self) -> &'static str {
        self.band.name()
    }
}

/// The subproblem `qp` with the workspace it factors into.
pub struct CondensedKkt<'w, 'q> {
    pub ws: &'w mut KktWorkspace,
    pub qp: &'w QpData<'q>,
}

impl KktOperator for CondensedKkt<'_, '_> {
    fn n(&self) -> usize {
        self.qp.n()
    }

    fn m(&self) -> usize {
        self.qp.m()
    }

    fn gradient(&self) -> &[f64] {
        self.qp.gradient
    }

    #[inline]
    fn rhs(&self, r: usize) -> f64 {
        self.qp.rhs(r)
    }

    fn hess_mul(&mut self, x: &[f64], out: &mut [f64]) {
        hess_mul(self.qp, x, out, &mut self.ws.pos, &mut self.ws.tn);
    }

    fn a_mul(&mut self, x: &[f64], out: &mut [f64]) {
        a_mul(self.qp, x, out, &mut self.ws.pos);
    }

    fn at_mul(&mut self, y: &[f64], out: &mut [f64]) {
        at_mul(self.qp, y, out, &mut self.ws.pos);
    }

    /// Banded in y when the Hessian's parts are known, else dense.
    fn factor(&mut self, d: &[f64]) -> Result<(), QpError> {
        let (ws, qp) = (&mut *self.ws, self.qp);
        ws.scale_rows(qp, d);
        match qp.hessian {
            Hessian::Parts(parts) => {
                ws.banded = true;
                ws.factor_banded(qp, &parts)
            }
            Hessian::Dense(h) => {
                ws.banded = false;
                ws.factor_dense(qp, h)
            }
        }
    }

    fn solve(&mut self, r_d: &[f64], t: &[f64], dx: &mut [f64], a_dx: &mut [f64]) {
        let (ws, qp) = (&mut *self.ws, self.qp);
        let n = ws.n;
        if ws.banded {
            // In y: K_y y = (I − S)ᵀ rhs, dx = (I − S) y. The position rows'
            // part of (I − S)ᵀ Aᵀ is formed directly (dt c per row), not by
            // differencing suffix sums.
            let (h, q) = (ws.horizon, 2 * ws.n_robots);
            at_mul_y(qp, t, &mut ws.ty, &mut ws.tn);
            for k in 0..h {
                for e in 0..q {
                    let j = k * q + e;
                    let next = if k + 1 < h { r_d[j + q] } else { 0.0 };
                    ws.ty[j] = -(r_d[j] - next) - ws.ty[j];
                }
            }
            ws.band.solve(&mut ws.ty);
            for j in 0..n {
                let prev = if j >= q { ws.ty[j - q] } else { 0.0 };
                dx[j] = ws.ty[j] - prev;
                ws.pos[j] = qp.dt * ws.ty[j];
            }
            a_mul_at(qp, dx, &ws.pos, a_dx);
        } else {
            at_mul(qp, t, &mut ws.tn, &mut ws.pos);
            for j in 0..n {
                dx[j] = -r_d[j] - ws.tn[j];
            }
            let stack = MemStack::new(&mut ws.mem);
            let l = MatRef::from_column_major_slice(&ws.kkt, n, n);
            let rhs = MatMut::from_column_major_slice_mut(dx, n, 1);
            llt::solve::solve_in_place(l, rhs, Par::Seq, stack);
            a_mul(qp, dx, a_dx, &mut ws.pos);
        }
    }
}

impl KktWorkspace {
    /// Aggregates the rows' `d a aᵀ`: facet rows per 2-block (`diag`, and
    /// `cross` for the (k, k−1) coupling of acceleration rows), position
    /// rows per step (`blocks`, q × q).
    fn scale_rows(&mut self, qp: &QpData<'_>, d: &[f64]) {
        self.diag.iter_mut().for_each(|b| *b = [0.0; 3]);
        self.cross.iter_mut().for_each(|b| *b = [0.0; 3]);
        for (r, row) in qp.urows.iter().enumerate() {
            let d = d[r];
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
            let d = d[mu + r];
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
}

#[inline]
fn add_block(m: &mut [f64], n: usize, r: usize, c: usize, b: [f64; 3], sign: f64) {
    m[c * n + r] += sign * b[0];
    m[(c + 1) * n + r] += sign * b[1];
    m[c * n + r + 1] += sign * b[1];
    m[(c + 1) * n + r + 1] += sign * b[2];
}
