//! The Mehrotra predictor–corrector primal-dual interior point on
//! `min ½ xᵀ H x + gᵀ x  s.t.  A x + s = b, s ≥ 0`, over any
//! [`KktOperator`]: each iteration factors `K = H + Aᵀ (Z S⁻¹) A` once and
//! solves with it twice (affine predictor, then centring corrector).
//! Allocates nothing once the row capacity is reached.

use super::operator::KktOperator;
use super::vector::{affine_gap, dot, inf_norm, max_abs, step_to_boundary};
use super::QpError;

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
pub(super) const MAX_SCALING: f64 = 1e14;

/// Iterates and residuals of the interior point, preallocated.
pub struct InteriorPoint {
    n: usize,
    /// Solution x and row multipliers z ≥ 0 after a successful solve.
    pub x: Vec<f64>,
    pub z: Vec<f64>,
    s: Vec<f64>,
    dx: Vec<f64>,
    ds: Vec<f64>,
    dz: Vec<f64>,
    /// `r_d = H x + g + Aᵀ z`.
    rd: Vec<f64>,
    /// `r_p = A x + s − b`.
    rp: Vec<f64>,
    /// Target complementarity of the current direction.
    rc: Vec<f64>,
    /// `S⁻¹(rc + Z r_p)`, then `A x` while the residuals are evaluated.
    tm: Vec<f64>,
    a_dx: Vec<f64>,
    b: Vec<f64>,
    inv_s: Vec<f64>,
    /// Row scalings `min(z/s, MAX_SCALING)` of the factorisation.
    d: Vec<f64>,
    tn: Vec<f64>,
    pub max_iterations: usize,
    pub tolerance: f64,
    /// A bound on ‖x‖∞ that every feasible point of the QP obeys (the
    /// SQP's: the speed rows keep each velocity within `v_max`, so a step
    /// is within `v_max + ‖u‖∞`), or infinity. With a finite bound each
    /// iteration tests the multipliers as a Farkas certificate
    /// ([`InteriorPoint::certifies_infeasible`]) and stops with
    /// [`QpError::Infeasible`] as soon as they are one.
    pub step_bound: f64,
}

impl InteriorPoint {
    pub fn new(n: usize, m_capacity: usize) -> Self {
        let vm = || Vec::with_capacity(m_capacity);
        Self {
            n,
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
            a_dx: vm(),
            b: vm(),
            inv_s: vm(),
            d: vm(),
            tn: vec![0.0; n],
            max_iterations: 50,
            tolerance: 1e-9,
            step_bound: f64::INFINITY,
        }
    }

    /// Solves the QP of `kkt`, the rows' multipliers started from `z_warm`
    /// (rows past its end start cold at 1); on success `x` holds the
    /// solution and `z` the multipliers. Returns the number of iterations.
    pub fn solve<K: KktOperator>(
        &mut self,
        kkt: &mut K,
        z_warm: &[f64],
    ) -> Result<u32, (QpError, u32)> {
        assert_eq!(kkt.n(), self.n, "QP size differs from the workspace");
        let m = kkt.m();
        let rhs_inf = self.start(kkt, z_warm);
        let g_inf = kkt.gradient().iter().fold(0.0f64, |a, &g| a.max(g.abs()));
        let tol = self.tolerance;
        let mut it = 0u32;
        self.residuals(kkt);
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
                self.residuals(kkt);
                fresh = true;
                continue;
            }
            if !primal_ok && self.certifies_infeasible(kkt) {
                return Err((QpError::Infeasible, it));
            }
            if it as usize >= self.max_iterations {
                return Err((QpError::MaxIterations, it));
            }
            let z_inf = max_abs(&self.z);
            if z_inf > 1e12 || x_inf > 1e6 {
                return Err((QpError::Diverged, it));
            }
            it += 1;
            self.predictor_corrector(kkt, mu).map_err(|e| (e, it))?;
            fresh = false;
        }
    }

    /// Whether the multipliers z ≥ 0 prove that no x with ‖x‖∞ ≤
    /// `step_bound` satisfies `A x ≤ b`: any such x gives
    /// `zᵀb ≥ zᵀA x ≥ −‖Aᵀz‖₁ ‖x‖∞`, so `‖Aᵀz‖₁ · step_bound < −zᵀb`
    /// rules every one out (Farkas' lemma on the box). Asked for half of
    /// that, a margin for rounding. On an infeasible QP the interior point
    /// stalls with the primal residual stuck and z growing along such a
    /// certificate; it is one well before the iteration cap (after 13-19
    /// iterations against the cap of 50 on the product's infeasible
    /// subproblems, `stages/planner/TUNING.md`).
    fn certifies_infeasible<K: KktOperator>(&mut self, kkt: &mut K) -> bool {
        if !self.step_bound.is_finite() {
            return false;
        }
        let zb = dot(&self.z, &self.b);
        if zb >= 0.0 {
            return false;
        }
        // `tn` is scratch here: `residuals` overwrites it before reading.
        kkt.at_mul(&self.z, &mut self.tn);
        let atz_l1: f64 = self.tn.iter().map(|v| v.abs()).sum();
        atz_l1 * self.step_bound < -0.5 * zb
    }

    /// Sizes the row vectors for `kkt`'s m rows and sets the starting
    /// point: x = 0, slacks at the rows' right-hand sides (floored),
    /// multipliers from `z_warm`. Returns ‖b‖∞.
    fn start<K: KktOperator>(&mut self, kkt: &K, z_warm: &[f64]) -> f64 {
        let m = kkt.m();
        for v in [
            &mut self.z,
            &mut self.s,
            &mut self.ds,
            &mut self.dz,
            &mut self.rp,
            &mut self.rc,
            &mut self.tm,
            &mut self.a_dx,
            &mut self.b,
            &mut self.inv_s,
            &mut self.d,
        ] {
            v.clear();
            v.resize(m, 0.0);
        }
        self.x.iter_mut().for_each(|v| *v = 0.0);
        let mut rhs_inf = 0.0f64;
        for r in 0..m {
            let b = kkt.rhs(r);
            self.b[r] = b;
            rhs_inf = rhs_inf.max(b.abs());
            self.s[r] = b.max(S_FLOOR);
            self.z[r] = z_warm.get(r).map_or(1.0, |&z| z.max(Z_FLOOR));
        }
        rhs_inf
    }

    /// One Mehrotra iteration at complementarity `mu`: factor K once,
    /// solve for the affine predictor and the centring corrector, step to
    /// 0.99 of the boundary; the linear residuals are scaled, not
    /// re-evaluated.
    fn predictor_corrector<K: KktOperator>(&mut self, kkt: &mut K, mu: f64) -> Result<(), QpError> {
        let (n, m) = (self.n, kkt.m());
        for r in 0..m {
            self.inv_s[r] = 1.0 / self.s[r];
            self.d[r] = (self.z[r] * self.inv_s[r]).min(MAX_SCALING);
        }
        kkt.factor(&self.d)?;

        // Predictor (affine scaling): target s∘z = 0.
        for r in 0..m {
            self.rc[r] = -self.s[r] * self.z[r];
        }
        self.direction(kkt);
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
        self.direction(kkt);
        let alpha = (0.99 * self.max_step()).min(1.0);
        for j in 0..n {
            self.x[j] += alpha * self.dx[j];
        }
        // The first two KKT blocks are linear, so a Newton step of
        // length α scales their residuals by (1 − α) exactly (up to
        // rounding); re-evaluating them is only needed to confirm. A row
        // at the cap moves its residual by α (A dx + ds + r_p) instead.
        let keep = 1.0 - alpha;
        self.rd.iter_mut().for_each(|v| *v *= keep);
        for r in 0..m {
            self.rp[r] = if self.d[r] >= MAX_SCALING {
                self.rp[r] + alpha * (self.a_dx[r] + self.ds[r])
            } else {
                self.rp[r] * keep
            };
            self.s[r] = (self.s[r] + alpha * self.ds[r]).max(1e-300);
            self.z[r] = (self.z[r] + alpha * self.dz[r]).max(1e-300);
        }
        Ok(())
    }

    /// r_d = Hx + g + Aᵀz, r_p = Ax + s − b.
    fn residuals<K: KktOperator>(&mut self, kkt: &mut K) {
        let n = self.n;
        kkt.hess_mul(&self.x, &mut self.rd);
        kkt.at_mul(&self.z, &mut self.tn);
        let g = kkt.gradient();
        for j in 0..n {
            self.rd[j] += g[j] + self.tn[j];
        }
        kkt.a_mul(&self.x, &mut self.tm);
        for r in 0..self.rp.len() {
            self.rp[r] = self.tm[r] + self.s[r] - self.b[r];
        }
    }

    /// Newton direction for the current `rc` (target complementarity):
    /// K dx = −r_d − Aᵀ S⁻¹(rc + Z r_p); ds = −r_p − A dx; dz = S⁻¹(rc − Z ds).
    fn direction<K: KktOperator>(&mut self, kkt: &mut K) {
        let m = self.s.len();
        for r in 0..m {
            self.tm[r] = if self.d[r] >= MAX_SCALING {
                self.rc[r] * self.inv_s[r] + self.d[r] * self.rp[r]
            } else {
                (self.rc[r] + self.z[r] * self.rp[r]) * self.inv_s[r]
            };
        }
        kkt.solve(&self.rd, &self.tm, &mut self.dx, &mut self.a_dx);
        for r in 0..m {
            if self.d[r] >= MAX_SCALING {
                // K holds this row at the cap, not at z/s: dz from the cap
                // keeps H dx + Aᵀ dz = −r_d exact, ds then keeps the
                // complementarity target, and the row's primal residual
                // is carried exactly in `step` (A dx + ds ≠ −r_p here).
                self.dz[r] = self.tm[r] + self.d[r] * self.a_dx[r];
                self.ds[r] = (self.rc[r] - self.s[r] * self.dz[r]) / self.z[r];
            } else {
                self.ds[r] = -self.rp[r] - self.a_dx[r];
                self.dz[r] = (self.rc[r] - self.z[r] * self.ds[r]) * self.inv_s[r];
            }
        }
    }

    /// Largest α ≤ 1 keeping s + α ds ≥ 0 and z + α dz ≥ 0.
    fn max_step(&self) -> f64 {
        step_to_boundary(&self.s, &self.ds).min(step_to_boundary(&self.z, &self.dz))
    }
}
