//! The cost of eq. (5) and eq. (7) at an iterate: effort, rate, tracking,
//! formation and the footprint risk over the particles, with the gradient
//! (u-space and position-space parts) and the Gauss–Newton Hessian blocks
//! (tracking per step, the risk's 4 × 4 on the end robots, PSD-projected).

use super::curvature::project_psd;
use super::Linearisation;
use crate::problem::{integrate, var, Problem, Tube};
use crate::status::CostTerms;
use tandem_map::footprint::{closest_on_core, split_gradient};
use tandem_map::Vec2;

/// The C¹ smoothed hinge `φ_ε` and its first two derivatives.
///
/// The paper's `max(0, z)` has a kink at z = 0: a Newton-type method whose
/// iterate sits near the kink with many particles at distance ≈ R_total sees
/// the gradient jump between iterations and cycles (IPOPT failed on 47 of 60
/// solves, notes/solver-crates.md). `φ_ε` is 0 for z ≤ 0, `z²/(2ε)` on
/// (0, ε) and `z − ε/2` beyond: continuous slope, bounded curvature `1/ε`.
#[inline]
pub fn hinge(z: f64, eps: f64) -> (f64, f64, f64) {
    if z <= 0.0 {
        (0.0, 0.0, 0.0)
    } else if z < eps {
        (z * z / (2.0 * eps), z / eps, 1.0 / eps)
    } else {
        (z - eps / 2.0, 1.0, 0.0)
    }
}

/// Projects a symmetric 2×2 `[a b; b c]` onto the PSD cone (eigenvalues
/// clipped at zero): the Gauss–Newton treatment of the risk term, whose exact
/// Hessian `φ'' 4 d dᵀ − 2 φ' I` is indefinite inside the radius.
pub fn clip_psd(m: [f64; 3]) -> [f64; 3] {
    let [a, b, c] = m;
    let half_tr = 0.5 * (a + c);
    let r = (0.25 * (a - c) * (a - c) + b * b).sqrt();
    let (l1, l2) = (half_tr + r, half_tr - r);
    if l2 >= 0.0 {
        return m;
    }
    if l1 <= 0.0 {
        return [0.0; 3];
    }
    // Keep the positive eigenpair only.
    let v = if b.abs() > 1e-300 {
        Vec2::new(l1 - c, b)
    } else if a >= c {
        Vec2::new(1.0, 0.0)
    } else {
        Vec2::new(0.0, 1.0)
    };
    let v = v / v.norm();
    [l1 * v.x * v.x, l1 * v.x * v.y, l1 * v.y * v.y]
}

impl Linearisation {
    /// Cost terms at `u` (value only, for the line search). `pos` is scratch.
    pub fn cost(prob: &Problem, tube: Tube<'_>, u: &[f64], pos: &mut [Vec2]) -> CostTerms {
        integrate(prob, u, pos);
        let mut t = CostTerms::default();
        let n = prob.n_robots;
        let w = &prob.weights;
        for k in 0..prob.horizon {
            for i in 0..n {
                let j = var(n, k, i);
                let uk = Vec2::new(u[j], u[j + 1]);
                let um = if k == 0 {
                    prob.u_prev[i]
                } else {
                    Vec2::new(u[j - 2 * n], u[j - 2 * n + 1])
                };
                t.effort += w.w_u * uk.norm_squared();
                t.rate += w.w_rate * (uk - um).norm_squared();
            }
            let p = &pos[k * n..(k + 1) * n];
            let com = com_of(p);
            t.tracking += w.w_track * (com - prob.reference[k]).norm_squared();
            t.formation += w.w_f * formation_error_sq(p, prob.formation_offset[k]);
            if w.q_risk > 0.0 && tube.m > 0 {
                t.risk += risk_value(
                    p[0],
                    p[n - 1],
                    prob.half_depth,
                    &tube.data[k * tube.m..(k + 1) * tube.m],
                    w.r_total,
                    w.hinge_eps,
                ) * w.q_risk
                    / tube.m as f64;
            }
        }
        t.total = t.effort + t.rate + t.tracking + t.formation + t.risk;
        t
    }

    /// Cost terms, gradients `grad_u` and `grad_p` and the tracking and
    /// risk Hessian blocks at `u`; leaves the positions in `pos`.
    pub(super) fn cost_and_gradients(&mut self, prob: &Problem, tube: Tube<'_>, u: &[f64]) {
        let n = prob.n_robots;
        let h = prob.horizon;
        let w = prob.weights;
        integrate(prob, u, &mut self.pos);
        let mut t = CostTerms::default();
        self.grad_u.iter_mut().for_each(|g| *g = 0.0);
        for k in 0..h {
            for i in 0..n {
                let j = var(n, k, i);
                let uk = Vec2::new(u[j], u[j + 1]);
                let um = if k == 0 {
                    prob.u_prev[i]
                } else {
                    Vec2::new(u[j - 2 * n], u[j - 2 * n + 1])
                };
                t.effort += w.w_u * uk.norm_squared();
                let d = uk - um;
                t.rate += w.w_rate * d.norm_squared();
                let ge = uk * (2.0 * w.w_u) + d * (2.0 * w.w_rate);
                self.grad_u[j] += ge.x;
                self.grad_u[j + 1] += ge.y;
                if k > 0 {
                    self.grad_u[j - 2 * n] -= 2.0 * w.w_rate * d.x;
                    self.grad_u[j - 2 * n + 1] -= 2.0 * w.w_rate * d.y;
                }
            }
        }
        let inv_n = 1.0 / n as f64;
        for k in 0..h {
            let p = &self.pos[k * n..(k + 1) * n];
            let com = com_of(p);
            let e = com - prob.reference[k];
            t.tracking += w.w_track * e.norm_squared();
            let g_com = e * (2.0 * w.w_track);
            self.com_blocks[k] = [2.0 * w.w_track, 0.0, 2.0 * w.w_track];
            t.formation += w.w_f * formation_error_sq(p, prob.formation_offset[k]);
            for i in 0..n {
                self.grad_p[k * n + i] = g_com * inv_n;
            }
            let off = prob.formation_offset[k];
            for i in 1..n {
                let ei = p[i] - p[0] - off * (i as f64 / (n - 1) as f64);
                self.grad_p[k * n + i] += ei * (2.0 * w.w_f);
                self.grad_p[k * n] -= ei * (2.0 * w.w_f);
            }
            self.risk_blocks[k * 16..(k + 1) * 16].fill(0.0);
            if w.q_risk > 0.0 && tube.m > 0 {
                let scale = w.q_risk / tube.m as f64;
                let r = risk_derivatives(
                    p[0],
                    p[n - 1],
                    prob.half_depth,
                    &tube.data[k * tube.m..(k + 1) * tube.m],
                    w.r_total,
                    w.hinge_eps,
                );
                t.risk += r.value * scale;
                self.grad_p[k * n] += r.grad_a * scale;
                self.grad_p[k * n + n - 1] += r.grad_b * scale;
                if r.value > 0.0 {
                    let blk = &mut self.risk_blocks[k * 16..(k + 1) * 16];
                    for (d, s) in blk.iter_mut().zip(r.hessian) {
                        *d = s * scale;
                    }
                    project_psd(blk, &mut self.eig[..16], 4);
                }
            }
        }
        t.total = t.effort + t.rate + t.tracking + t.formation + t.risk;
        self.terms = t;
    }
}

pub fn com_of(p: &[Vec2]) -> Vec2 {
    p.iter().sum::<Vec2>() / p.len() as f64
}

/// `Σ_{i≥1} |p_i − p_0 − (i/(N−1)) offset|²`: the robots spread evenly along
/// the bar; for two robots this is `|p_1 − p_0 − offset|²`.
pub fn formation_error_sq(p: &[Vec2], offset: Vec2) -> f64 {
    let n = p.len();
    (1..n)
        .map(|i| (p[i] - p[0] - offset * (i as f64 / (n - 1) as f64)).norm_squared())
        .sum()
}

/// Closest point parameter `τ ∈ [0, 1]` of `p` on the segment `a + τ e`
/// (`inv_l2 = 1/|e|²`, 0 for a degenerate segment).
#[inline]
fn segment_tau(a: Vec2, e: Vec2, inv_l2: f64, px: f64, py: f64) -> f64 {
    (((px - a.x) * e.x + (py - a.y) * e.y) * inv_l2).clamp(0.0, 1.0)
}

/// The core's bounding box grown by `r`: a particle outside it is farther
/// than `r` from the core (the cheap test that lets most of a cloud ahead
/// of the team skip the distance).
#[inline]
fn grown_box(a: Vec2, b: Vec2, half_depth: f64, r: f64) -> (f64, f64, f64, f64) {
    let e = b - a;
    let side = Vec2::new(-e.y, e.x) * half_depth;
    let (sx, sy) = (side.x.abs(), side.y.abs());
    (
        a.x.min(b.x) - sx - r,
        a.x.max(b.x) + sx + r,
        a.y.min(b.y) - sy - r,
        a.y.max(b.y) + sy + r,
    )
}

#[inline]
fn inv_len2(e: Vec2) -> f64 {
    let l2 = e.norm_squared();
    if l2 > 1e-18 {
        1.0 / l2
    } else {
        0.0
    }
}

/// eq. (7) without the `Q_risk/M` factor: `Σ_i φ_ε(R² − d_i²)`, with `d_i`
/// the distance from particle i to the footprint's core: the segment
/// between the end robots `a` and `b` for a bar, the rectangle of half
/// depth `half_depth` (a fraction of `|b − a|`, `tandem_map::footprint`)
/// for a table (DESIGN section 5). The paper's `d_i = |p_com − p_h^(i)|`
/// leaves a person beside a robot end ~0.9 m from the centre and barely
/// inside `R_total`; measured to the core, a robot end approaching the
/// person costs what the centre approaching costs. `a == b` is the paper's
/// centre form.
pub fn risk_value(
    a: Vec2,
    b: Vec2,
    half_depth: f64,
    particles: &[[f32; 2]],
    r_total: f64,
    eps: f64,
) -> f64 {
    let r2 = r_total * r_total;
    let e = b - a;
    let inv_l2 = inv_len2(e);
    let (x0, x1, y0, y1) = grown_box(a, b, half_depth, r_total);
    let mut v = 0.0;
    for p in particles {
        let (px, py) = (p[0] as f64, p[1] as f64);
        if px < x0 || px > x1 || py < y0 || py > y1 {
            continue;
        }
        let (dx, dy) = if half_depth == 0.0 {
            let tau = segment_tau(a, e, inv_l2, px, py);
            (a.x + tau * e.x - px, a.y + tau * e.y - py)
        } else {
            let ([_, _], q) = closest_on_core(a, b, half_depth, Vec2::new(px, py));
            (q.x - px, q.y - py)
        };
        v += hinge(r2 - dx * dx - dy * dy, eps).0;
    }
    v
}

/// Value, gradients and Gauss–Newton Hessian of [`risk_value`] with
/// respect to the end robots `a` and `b`.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct RiskDerivatives {
    pub value: f64,
    pub grad_a: Vec2,
    pub grad_b: Vec2,
    /// Row-major 4 × 4 over `[a; b]`, not yet projected onto the PSD cone.
    pub hessian: [f64; 16],
}

/// [`risk_value`] with its derivatives. Particle i's closest point is
/// `q_i = a + τ_i (b − a)` and `d_i = q_i − p_i`; by the envelope theorem
/// the gradient is exact with `τ_i` held: `∇_a d² = 2 (1 − τ) d`,
/// `∇_b d² = 2 τ d`. The Hessian holds `τ_i` too (Gauss–Newton in τ: exact
/// for particles beside an end, where τ is clamped): the per-particle
/// `H_i = 4 φ'' d dᵀ − 2 φ' I` in `q` maps to `[a; b]` as
/// `[(1−τ)² H, τ(1−τ) H; τ(1−τ) H, τ² H]`. The exact Hessian (τ moving with
/// the robots) cost more per solve at M = 256 and converged no faster.
/// With a table's core the closest point `q_i = a + s e + t e⊥` holds both
/// body coordinates, and the Jacobians `J_a = (1 − s) I − t R`,
/// `J_b = s I + t R` (`R` the +90° turn) carry the gradient and the
/// Hessian blocks `J_xᵀ H_i J_y` over.
pub fn risk_derivatives(
    a: Vec2,
    b: Vec2,
    half_depth: f64,
    particles: &[[f32; 2]],
    r_total: f64,
    eps: f64,
) -> RiskDerivatives {
    if half_depth != 0.0 {
        return core_risk_derivatives(a, b, half_depth, particles, r_total, eps);
    }
    let r2 = r_total * r_total;
    let e = b - a;
    let inv_l2 = inv_len2(e);
    let mut v = 0.0;
    let (mut ga, mut gb) = (Vec2::zeros(), Vec2::zeros());
    // [xx, xy, yy] sums weighted by (1−τ)², τ(1−τ), τ².
    let mut s = [[0.0f64; 3]; 3];
    let (x0, x1, y0, y1) = grown_box(a, b, 0.0, r_total);
    for p in particles {
        let (px, py) = (p[0] as f64, p[1] as f64);
        if px < x0 || px > x1 || py < y0 || py > y1 {
            continue;
        }
        let tau = segment_tau(a, e, inv_l2, px, py);
        let dx = a.x + tau * e.x - px;
        let dy = a.y + tau * e.y - py;
        let Some((f, g, h)) = particle_term(dx, dy, r2, eps) else {
            continue;
        };
        v += f;
        ga += g * (1.0 - tau);
        gb += g * tau;
        let w = [(1.0 - tau) * (1.0 - tau), tau * (1.0 - tau), tau * tau];
        for (sj, wj) in s.iter_mut().zip(w) {
            sj[0] += wj * h[0];
            sj[1] += wj * h[1];
            sj[2] += wj * h[2];
        }
    }
    let mut hessian = [0.0; 16];
    for (bi, bj, sk) in [(0, 0, 0), (0, 1, 1), (1, 0, 1), (1, 1, 2)] {
        let m = s[sk];
        let (r, c) = (2 * bi, 2 * bj);
        hessian[r * 4 + c] = m[0];
        hessian[r * 4 + c + 1] = m[1];
        hessian[(r + 1) * 4 + c] = m[1];
        hessian[(r + 1) * 4 + c + 1] = m[2];
    }
    RiskDerivatives {
        value: v,
        grad_a: ga,
        grad_b: gb,
        hessian,
    }
}

/// One particle's term of eq. (7) at `d = q − p` (`q` its closest core
/// point): `φ_ε(R² − |d|²)`, its gradient with respect to `q` and its
/// Gauss–Newton Hessian in `q` (`[xx, xy, yy]` of `4 φ'' d dᵀ − 2 φ' I`);
/// `None` beyond `R_total`.
#[inline]
fn particle_term(dx: f64, dy: f64, r2: f64, eps: f64) -> Option<(f64, Vec2, [f64; 3])> {
    let z = r2 - dx * dx - dy * dy;
    if z <= 0.0 {
        return None;
    }
    let (f, f1, f2) = hinge(z, eps);
    let g = Vec2::new(-2.0 * f1 * dx, -2.0 * f1 * dy);
    let h = [
        4.0 * f2 * dx * dx - 2.0 * f1,
        4.0 * f2 * dx * dy,
        4.0 * f2 * dy * dy - 2.0 * f1,
    ];
    Some((f, g, h))
}

/// [`risk_derivatives`] for a core with depth (a table).
fn core_risk_derivatives(
    a: Vec2,
    b: Vec2,
    half_depth: f64,
    particles: &[[f32; 2]],
    r_total: f64,
    eps: f64,
) -> RiskDerivatives {
    let r2 = r_total * r_total;
    let mut v = 0.0;
    let (mut ga, mut gb) = (Vec2::zeros(), Vec2::zeros());
    let mut hessian = [0.0; 16];
    let (x0, x1, y0, y1) = grown_box(a, b, half_depth, r_total);
    for p in particles {
        let (px, py) = (p[0] as f64, p[1] as f64);
        if px < x0 || px > x1 || py < y0 || py > y1 {
            continue;
        }
        let (coords, q) = closest_on_core(a, b, half_depth, Vec2::new(px, py));
        let Some((f, g, h)) = particle_term(q.x - px, q.y - py, r2, eps) else {
            continue;
        };
        v += f;
        let (g_a, g_b) = split_gradient(coords, g);
        ga += g_a;
        gb += g_b;
        let h = [[h[0], h[1]], [h[1], h[2]]];
        let [s, t] = coords;
        // J_a, J_b as row-major 2 × 2.
        let jac = [[[1.0 - s, t], [-t, 1.0 - s]], [[s, -t], [t, s]]];
        for (bi, ji) in jac.iter().enumerate() {
            for (bj, jj) in jac.iter().enumerate() {
                // (J_iᵀ H J_j)[r][c] = Σ_k Σ_l J_i[k][r] H[k][l] J_j[l][c].
                for r in 0..2 {
                    for c in 0..2 {
                        let mut m = 0.0;
                        for k in 0..2 {
                            for l in 0..2 {
                                m += ji[k][r] * h[k][l] * jj[l][c];
                            }
                        }
                        hessian[(2 * bi + r) * 4 + 2 * bj + c] += m;
                    }
                }
            }
        }
    }
    RiskDerivatives {
        value: v,
        grad_a: ga,
        grad_b: gb,
        hessian,
    }
}
