//! The structured operators of the condensed QP: products with `H`, `A`
//! and `Aᵀ` in O(n q + m) without forming either matrix, and the suffix-sum
//! scatter that adds `dt² Lᵀ diag(W_k) L` to a dense matrix.
//!
//! Positions are prefix sums of δ: the position step at step k+1 is
//! `dt Σ_{j≤k} δ(j)` (`dt L δ`), so a position-space block `W_k` enters
//! the condensed Hessian as `H[(j,·),(l,·)] += dt² Σ_{k ≥ max(j,l)} W_k`,
//! and `Lᵀ` is a suffix sum.

use super::data::{Hessian, QpData};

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
pub(super) fn a_mul_at(qp: &QpData<'_>, x: &[f64], pos: &[f64], out: &mut [f64]) {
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
pub(super) fn at_mul_y(qp: &QpData<'_>, y: &[f64], out: &mut [f64], f: &mut [f64]) {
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

/// Adds `dt² Σ_{k ≥ max(j,l)} W_k[a,b]` to `m[j*q + a, l*q + b]`, where
/// `blocks` holds H symmetric `q × q` position-space blocks (q = 2N).
pub fn scatter_suffix(
    m: &mut [f64],
    blocks: &[f64],
    suffix: &mut [f64],
    n_robots: usize,
    horizon: usize,
    dt: f64,
) {
    scatter_suffix_impl(m, blocks, suffix, n_robots, horizon, dt, false);
}

/// As [`scatter_suffix`] but writes only the lower triangle (j ≥ l), all a
/// Cholesky factorisation reads.
pub fn scatter_suffix_lower(
    m: &mut [f64],
    blocks: &[f64],
    suffix: &mut [f64],
    n_robots: usize,
    horizon: usize,
    dt: f64,
) {
    scatter_suffix_impl(m, blocks, suffix, n_robots, horizon, dt, true);
}

fn scatter_suffix_impl(
    m: &mut [f64],
    blocks: &[f64],
    suffix: &mut [f64],
    n_robots: usize,
    horizon: usize,
    dt: f64,
    lower_only: bool,
) {
    let q = 2 * n_robots;
    let qq = q * q;
    let nv = q * horizon;
    let dt2 = dt * dt;
    // Suffix sums, pre-scaled by dt².
    let mut acc_from = horizon;
    for k in (0..horizon).rev() {
        let (head, tail) = suffix.split_at_mut((k + 1) * qq);
        let dst = &mut head[k * qq..];
        let src = &blocks[k * qq..(k + 1) * qq];
        if acc_from == horizon {
            for e in 0..qq {
                dst[e] = dt2 * src[e];
            }
        } else {
            let next = &tail[..qq];
            for e in 0..qq {
                dst[e] = dt2 * src[e] + next[e];
            }
        }
        acc_from = k;
    }
    // Block (j, l) takes suffix[max(j, l)]; blocks are symmetric, so
    // column b of the block is row b of the suffix block (contiguous).
    for l in 0..horizon {
        let j0 = if lower_only { l } else { 0 };
        for j in j0..horizon {
            let s = &suffix[j.max(l) * qq..j.max(l) * qq + qq];
            for b in 0..q {
                let start = (l * q + b) * nv + j * q;
                let col = &mut m[start..start + q];
                let src = &s[b * q..b * q + q];
                for a in 0..q {
                    col[a] += src[a];
                }
            }
        }
    }
}
