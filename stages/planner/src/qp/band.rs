//! A banded Cholesky factorisation for the condensed KKT matrix `K_y`
//! (lower bandwidth `2q + 1`, q = 2N): about n (bw+1)²/2 flops instead of
//! the dense n³/3, in a preallocated band, with fixed-length kernels for
//! the bandwidths of one to four robots.

use super::QpError;

/// Dynamic regularisation of the Cholesky factorisations (this band and
/// faer's dense one): a pivot at or below `REG_EPS` is replaced by
/// `REG_DELTA` (faer's convention).
pub(super) const REG_DELTA: f64 = 1e-10;
pub(super) const REG_EPS: f64 = 1e-14;

/// Adds the symmetric 2×2 `b` as the off-diagonal block at rows `r, r+1`,
/// columns `c, c+1` (`c < r`) of a lower band with column stride `ld`.
#[inline]
pub(super) fn add_band_block(band: &mut [f64], ld: usize, r: usize, c: usize, b: [f64; 3]) {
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

    /// Lower bandwidth.
    #[inline]
    pub fn bw(&self) -> usize {
        self.bw
    }

    /// The storage (the matrix, or after [`Band::factor`] its factor).
    #[inline]
    pub fn data(&self) -> &[f64] {
        &self.data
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
