//! Position-space terms carried to the velocity step δ: the position at
//! step k+1 is `p0 + dt Σ_{j≤k} u(j)`, so the condensed gradient is
//! `g_u + dt Lᵀ g_p` and a position-space block `W_k` enters the condensed
//! Hessian as `H[(j,·),(l,·)] += dt² Σ_{k ≥ max(j,l)} W_k`, which
//! `qp::scatter_suffix` computes with suffix sums in O(H² (2N)²) instead of
//! forming the dense integration matrix. The banded QP reads the blocks
//! themselves (`qp::HessianParts`).

use super::Linearisation;
use crate::problem::{var, Problem};
use crate::qp::scatter_suffix;
use tandem_map::Vec2;

impl Linearisation {
    /// Condensed gradient: g = g_u + Sᵀ g_p.
    pub(super) fn condense_gradient(&mut self, prob: &Problem) {
        let n = prob.n_robots;
        let h = prob.horizon;
        for i in 0..n {
            let mut acc = Vec2::zeros();
            for k in (0..h).rev() {
                acc += self.grad_p[k * n + i];
                let j = var(n, k, i);
                self.grad[j] = self.grad_u[j] + prob.dt * acc.x;
                self.grad[j + 1] = self.grad_u[j + 1] + prob.dt * acc.y;
            }
        }
    }

    /// Position blocks: com blocks spread to every robot pair with weight
    /// 1/N² (p_com is the mean position), the risk's 4 × 4 block on the
    /// end robots; the rows' curvature is added after them
    /// (`add_constraint_curvature`). Also the formation block of the
    /// current weights.
    pub(super) fn position_blocks(&mut self, prob: &Problem) {
        let n = prob.n_robots;
        let h = prob.horizon;
        let inv_n = 1.0 / n as f64;
        let q = 2 * n;
        let s = inv_n * inv_n;
        let ends = [0, n - 1];
        for k in 0..h {
            let b = self.com_blocks[k];
            let blk = &mut self.blocks[k * q * q..(k + 1) * q * q];
            for a in 0..n {
                for bb in 0..n {
                    blk[(2 * a) * q + 2 * bb] = b[0] * s;
                    blk[(2 * a) * q + 2 * bb + 1] = b[1] * s;
                    blk[(2 * a + 1) * q + 2 * bb] = b[1] * s;
                    blk[(2 * a + 1) * q + 2 * bb + 1] = b[2] * s;
                }
            }
            let rb = &self.risk_blocks[k * 16..(k + 1) * 16];
            for (ri, &ra) in ends.iter().enumerate() {
                for (ci, &ca) in ends.iter().enumerate() {
                    for x in 0..2 {
                        for y in 0..2 {
                            blk[(2 * ra + x) * q + 2 * ca + y] += rb[(2 * ri + x) * 4 + 2 * ci + y];
                        }
                    }
                }
            }
        }
        formation_block_into(n, prob.weights.w_f, &mut self.formation);
    }
}

/// Constant part of the condensed Hessian: effort, rate and formation.
pub fn constant_hessian(prob: &Problem) -> Vec<f64> {
    let n = prob.n_robots;
    let h = prob.horizon;
    let nv = prob.n_vars();
    let w = prob.weights;
    let mut m = vec![0.0; nv * nv];
    let at = |r: usize, c: usize| c * nv + r;
    for k in 0..h {
        for i in 0..n {
            let j = var(n, k, i);
            for d in 0..2 {
                m[at(j + d, j + d)] += 2.0 * w.w_u + 2.0 * w.w_rate;
                if k > 0 {
                    let jm = j - 2 * n + d;
                    m[at(jm, jm)] += 2.0 * w.w_rate;
                    m[at(j + d, jm)] -= 2.0 * w.w_rate;
                    m[at(jm, j + d)] -= 2.0 * w.w_rate;
                }
            }
        }
    }
    let q = 2 * n;
    let mut blocks = vec![0.0; h * q * q];
    let form = formation_block(n, w.w_f);
    for k in 0..h {
        blocks[k * q * q..(k + 1) * q * q].copy_from_slice(&form);
    }
    let mut suffix = vec![0.0; h * q * q];
    scatter_suffix(&mut m, &blocks, &mut suffix, n, h, prob.dt);
    m
}

/// Position-space Hessian of the formation term (row-major q × q).
pub fn formation_block(n: usize, w_f: f64) -> Vec<f64> {
    let mut b = vec![0.0; 4 * n * n];
    formation_block_into(n, w_f, &mut b);
    b
}

/// [`formation_block`] into `b` (`2N × 2N`), without allocating.
pub fn formation_block_into(n: usize, w_f: f64, b: &mut [f64]) {
    let q = 2 * n;
    b.iter_mut().for_each(|x| *x = 0.0);
    if n < 2 {
        return;
    }
    // The offset fraction i/(N−1) only shifts the gradient, not the Hessian.
    for i in 1..n {
        for d in 0..2 {
            let (ii, i0) = (2 * i + d, d);
            b[ii * q + ii] += 2.0 * w_f;
            b[i0 * q + i0] += 2.0 * w_f;
            b[ii * q + i0] -= 2.0 * w_f;
            b[i0 * q + ii] -= 2.0 * w_f;
        }
    }
}
