//! Cost, gradient, Gauss–Newton Hessian and linearised constraints of the
//! OCP at an iterate `ū` (DESIGN section 5).
//!
//! Every cost term except effort and rate depends on positions only, and the
//! position at step k+1 is `p0 + dt Σ_{j≤k} u(j)`. A position-space block
//! `W_k` therefore enters the condensed Hessian as
//! `H[(j,·),(l,·)] += dt² Σ_{k ≥ max(j,l)} W_k`, which [`scatter_suffix`]
//! computes with suffix sums in O(H² (2N)²) instead of forming the dense
//! integration matrix.

use crate::problem::{integrate, var, Obstacle, Problem, Tube};
pub use crate::qp::{scatter_suffix, RowId, URow};
use crate::smd::{capsule_smd, corner_smd, end_disc_smd};
use crate::status::CostTerms;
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

/// Constraint parts per (obstacle, step): capsule, end a, end b, four box
/// corners.
pub const PARTS: usize = 7;

/// `margin − smd` of one row and its gradient with respect to the positions
/// of robot 0 and robot N−1 at step k+1; `None` for a part a shape lacks.
fn part_value(
    prob: &Problem,
    pos: &[Vec2],
    o: usize,
    k: usize,
    part: u8,
) -> Option<(f64, Vec2, Vec2)> {
    let n = prob.n_robots;
    part_value_at(prob, pos[k * n], pos[k * n + n - 1], o, k, part)
}

/// [`part_value`] with the end robots at `a` and `b`.
fn part_value_at(
    prob: &Problem,
    a: Vec2,
    b: Vec2,
    o: usize,
    k: usize,
    part: u8,
) -> Option<(f64, Vec2, Vec2)> {
    let obs = &prob.obstacles[o];
    let center = obs.center_at(prob.dt * (k + 1) as f64);
    match part {
        0 => {
            let s = capsule_smd(a, b, prob.robot_radius, obs, center);
            Some((prob.margin - s.distance, -s.grad_a, -s.grad_b))
        }
        1 => end_disc_smd(a, prob.robot_radius, obs, center)
            .map(|(d, nrm)| (prob.margin - d, -nrm, Vec2::zeros())),
        2 => end_disc_smd(b, prob.robot_radius, obs, center)
            .map(|(d, nrm)| (prob.margin - d, Vec2::zeros(), -nrm)),
        _ => corner_smd(a, b, prob.robot_radius, obs, center, (part - 3) as usize)
            .map(|s| (prob.margin - s.distance, -s.grad_a, -s.grad_b)),
    }
}

/// Step of the central differences of the analytic smd gradient that give
/// a row's curvature, m.
const CURVATURE_FD_M: f64 = 1e-6;

/// Rows with a smaller multiplier add no curvature (inactive).
const CURVATURE_MIN_MULTIPLIER: f64 = 1e-6;

/// A finite-difference curvature larger than this (1/m) straddles a kink of
/// the smd (closest point jumping between features) and is dropped.
const CURVATURE_MAX: f64 = 50.0;

/// Hessian of row `(o, k, part)`'s value `margin − smd` with respect to
/// `[a; b]` (row-major 4 × 4), by central differences of the analytic
/// gradient. For a convex obstacle smd is convex in each end, so this is
/// negative semidefinite: the tangential curvature that lets SQP slide the
/// capsule round an obstacle. `None` at a kink or for a missing part.
fn part_hessian(
    prob: &Problem,
    a: Vec2,
    b: Vec2,
    o: usize,
    k: usize,
    part: u8,
) -> Option<[f64; 16]> {
    let h = CURVATURE_FD_M;
    let mut m = [0.0; 16];
    for col in 0..4 {
        let mut e = [Vec2::zeros(); 2];
        e[col / 2][col % 2] = h;
        let (_, ga_p, gb_p) = part_value_at(prob, a + e[0], b + e[1], o, k, part)?;
        let (_, ga_m, gb_m) = part_value_at(prob, a - e[0], b - e[1], o, k, part)?;
        let d = [ga_p - ga_m, gb_p - gb_m];
        for row in 0..4 {
            m[row * 4 + col] = d[row / 2][row % 2] / (2.0 * h);
        }
    }
    for r in 0..4 {
        for c in 0..r {
            let v = 0.5 * (m[r * 4 + c] + m[c * 4 + r]);
            m[r * 4 + c] = v;
            m[c * 4 + r] = v;
        }
    }
    if m.iter().any(|v| !v.is_finite() || v.abs() > CURVATURE_MAX) {
        return None;
    }
    Some(m)
}

/// Projects the symmetric row-major `q × q` matrix `m` onto the PSD cone
/// (cyclic Jacobi eigen-decomposition, negative eigenvalues set to zero).
/// `v` is q × q scratch.
pub fn project_psd(m: &mut [f64], v: &mut [f64], q: usize) {
    v.iter_mut().for_each(|x| *x = 0.0);
    for i in 0..q {
        v[i * q + i] = 1.0;
    }
    let norm: f64 = m.iter().map(|x| x * x).sum::<f64>().sqrt();
    if norm == 0.0 {
        return;
    }
    for _sweep in 0..30 {
        let mut off = 0.0;
        for i in 0..q {
            for j in 0..i {
                off += m[i * q + j] * m[i * q + j];
            }
        }
        if off.sqrt() <= 1e-14 * norm {
            break;
        }
        for p in 0..q {
            for r in p + 1..q {
                let apr = m[p * q + r];
                if apr.abs() <= 1e-300 {
                    continue;
                }
                let theta = (m[r * q + r] - m[p * q + p]) / (2.0 * apr);
                let t = theta.signum() / (theta.abs() + (theta * theta + 1.0).sqrt());
                let t = if theta == 0.0 { 1.0 } else { t };
                let c = 1.0 / (t * t + 1.0).sqrt();
                let s = t * c;
                // m ← Jᵀ m J with the rotation in the (p, r) plane.
                for k in 0..q {
                    let mkp = m[k * q + p];
                    let mkr = m[k * q + r];
                    m[k * q + p] = c * mkp - s * mkr;
                    m[k * q + r] = s * mkp + c * mkr;
                }
                for k in 0..q {
                    let mpk = m[p * q + k];
                    let mrk = m[r * q + k];
                    m[p * q + k] = c * mpk - s * mrk;
                    m[r * q + k] = s * mpk + c * mrk;
                }
                for k in 0..q {
                    let vkp = v[k * q + p];
                    let vkr = v[k * q + r];
                    v[k * q + p] = c * vkp - s * vkr;
                    v[k * q + r] = s * vkp + c * vkr;
                }
            }
        }
    }
    // m ← V diag(max(λ, 0)) Vᵀ; the eigenvalues sit on m's diagonal.
    let mut lam = [0.0f64; 2 * MAX_CURVATURE_ROBOTS];
    for i in 0..q {
        lam[i] = m[i * q + i].max(0.0);
    }
    for i in 0..q {
        for j in 0..q {
            let mut acc = 0.0;
            for e in 0..q {
                acc += v[i * q + e] * lam[e] * v[j * q + e];
            }
            m[i * q + j] = acc;
        }
    }
}

/// Teams up to this size get the constraint curvature (the projection's
/// eigenvalues live on the stack).
pub const MAX_CURVATURE_ROBOTS: usize = 8;

pub const HUMAN: usize = usize::MAX;

/// The inscribed regular polygon replacing the speed and acceleration
/// discs: `a_f · v ≤ limit · cos(π/S)` for S facet normals keeps `|v| ≤
/// limit` exactly and keeps the QP linear, so our QP and Clarabel solve the
/// same problem. Each step's polygon is rotated (once per solve, from the
/// warm start) to put a vertex on the current velocity (or velocity change):
/// along the direction of travel the limit is then exact, and it is
/// conservative by at most `1 − cos(π/S)` (7.6 % at S = 8) only for sharp
/// turns within one solve.
#[derive(Clone, Debug)]
pub struct Polygon {
    pub normals: Vec<Vec2>,
    pub inscribed: f64,
}

impl Polygon {
    pub fn new(sides: usize) -> Self {
        let s = sides as f64;
        let normals = (0..sides)
            .map(|f| {
                let th = 2.0 * std::f64::consts::PI * (f as f64 + 0.5) / s;
                Vec2::new(th.cos(), th.sin())
            })
            .collect();
        Self {
            normals,
            inscribed: (std::f64::consts::PI / s).cos(),
        }
    }
}

/// Workspace and result of one linearisation.
pub struct Linearisation {
    pub n_robots: usize,
    pub horizon: usize,
    /// Positions `pos[k*N + i]` at step k+1.
    pub pos: Vec<Vec2>,
    pub terms: CostTerms,
    /// Effort and rate gradient (the u-space part).
    pub grad_u: Vec<f64>,
    /// Position-space gradient `grad_p[k*N + i]`.
    pub grad_p: Vec<Vec2>,
    /// Condensed gradient.
    pub grad: Vec<f64>,
    /// Per step: com-space Hessian block `[xx, xy, yy]` (tracking).
    pub com_blocks: Vec<[f64; 3]>,
    /// Per step: the risk's Hessian on the end robots `[a; b]`, row-major
    /// 4 × 4, projected onto the PSD cone.
    pub risk_blocks: Vec<f64>,
    /// Condensed Gauss–Newton Hessian, n × n column-major (symmetric);
    /// built only with `dense_hessian` (the SQP's banded QP reads the parts,
    /// `formation` and `blocks`, instead).
    pub hessian: Vec<f64>,
    pub dense_hessian: bool,
    /// Every facet's value `c ≤ 0`: speed facets, then acceleration facets.
    pub c_u: Vec<f64>,
    /// Facet rows in the QP, in insertion order, and their values.
    pub urows: Vec<URow>,
    pub urow_c: Vec<f64>,
    urow_slot: Vec<u32>,
    /// Position rows in insertion order.
    pub rows: Vec<RowId>,
    pub row_c: Vec<f64>,
    /// `2N` coefficients per row: ∂c/∂p(k+1, i).
    pub row_coef: Vec<f64>,
    /// Row index for pair `o*H + k` (obstacles) or `n_obs*H + k` (human).
    pair_row: Vec<u32>,
    /// Obstacles that survive coarse pruning for this solve.
    pub candidates: Vec<usize>,
    /// Polygon orientation (cos, sin) per speed block then per accel block.
    orient: Vec<Vec2>,
    suffix: Vec<f64>,
    /// Per step: the position-space Hessian block beyond formation (com
    /// blocks spread to the robots, plus the obstacle rows' curvature
    /// weighted by their multipliers, the sum with formation projected onto
    /// the PSD cone), row-major `2N × 2N`. The Clarabel fallback reads it.
    pub blocks: Vec<f64>,
    /// Formation block (row-major `2N × 2N`) of the current weights; the
    /// condensed Hessian is effort and rate plus `formation + blocks[k]`
    /// at every step (`qp::HessianParts`).
    pub formation: Vec<f64>,
    /// Per step: whether a curvature term was added (projection needed).
    curved: Vec<bool>,
    eig: Vec<f64>,
}

const NO_ROW: u32 = u32::MAX;

impl Linearisation {
    pub fn new(n_robots: usize, horizon: usize, obstacle_capacity: usize, sides: usize) -> Self {
        let n = 2 * n_robots * horizon;
        let q = 2 * n_robots;
        let row_cap = (PARTS * obstacle_capacity + 1) * horizon;
        Self {
            n_robots,
            horizon,
            pos: vec![Vec2::zeros(); n_robots * horizon],
            terms: CostTerms::default(),
            grad_u: vec![0.0; n],
            grad_p: vec![Vec2::zeros(); n_robots * horizon],
            grad: vec![0.0; n],
            com_blocks: vec![[0.0; 3]; horizon],
            risk_blocks: vec![0.0; 16 * horizon],
            hessian: vec![0.0; n * n],
            dense_hessian: true,
            c_u: vec![0.0; 2 * sides * n_robots * horizon],
            urows: Vec::with_capacity(2 * sides * n_robots * horizon),
            urow_c: Vec::with_capacity(2 * sides * n_robots * horizon),
            urow_slot: vec![NO_ROW; 2 * sides * n_robots * horizon],
            rows: Vec::with_capacity(row_cap),
            row_c: Vec::with_capacity(row_cap),
            row_coef: Vec::with_capacity(row_cap * q),
            pair_row: Vec::with_capacity(row_cap),
            candidates: Vec::with_capacity(obstacle_capacity),
            orient: vec![Vec2::new(1.0, 0.0); 2 * n_robots * horizon],
            suffix: vec![0.0; horizon * q * q],
            blocks: vec![0.0; horizon * q * q],
            formation: vec![0.0; q * q],
            curved: vec![false; horizon],
            eig: vec![0.0; (q * q).max(16)],
        }
    }

    /// Starts a solve from the warm start `u`: clears the row sets, orients
    /// the polygons and prunes obstacles that cannot come within
    /// `activation` of the formation during the horizon.
    pub fn begin(&mut self, prob: &Problem, activation: f64, u: &[f64]) {
        let nb = prob.n_robots * prob.horizon;
        for b in 0..nb {
            let j = 2 * b;
            let uk = Vec2::new(u[j], u[j + 1]);
            let um = if b >= prob.n_robots {
                Vec2::new(u[j - 2 * prob.n_robots], u[j + 1 - 2 * prob.n_robots])
            } else {
                prob.u_prev[b]
            };
            let orient = |v: Vec2, scale: f64| {
                let l = v.norm();
                if l > 0.05 * scale && l.is_finite() {
                    v / l
                } else {
                    Vec2::new(1.0, 0.0)
                }
            };
            self.orient[b] = orient(uk, prob.v_max);
            self.orient[nb + b] = orient(uk - um, prob.a_max * prob.dt);
        }
        self.rows.clear();
        self.row_c.clear();
        self.urows.clear();
        self.urow_c.clear();
        self.urow_slot.iter_mut().for_each(|s| *s = NO_ROW);
        self.row_coef.clear();
        self.pair_row.clear();
        let slots = (PARTS * prob.obstacles.len() + 1) * prob.horizon;
        self.pair_row.resize(slots, NO_ROW);
        self.candidates.clear();
        let n = prob.n_robots;
        let t = prob.dt * prob.horizon as f64;
        let (a, b) = (prob.p0[0], prob.p0[n - 1]);
        for (o, obs) in prob.obstacles.iter().enumerate() {
            // smd is 1-Lipschitz in each end robot's and the obstacle's
            // position, so it cannot shrink faster than (v_max + |v_o|):
            // an exact prune, also for long wall boxes.
            let gap = capsule_smd(a, b, prob.robot_radius, obs, obs.center_at(0.0)).distance;
            let reach = (prob.v_max + obs.velocity().norm()) * t;
            if gap - reach <= activation {
                self.candidates.push(o);
            }
        }
    }

    pub fn n_rows(&self) -> usize {
        self.rows.len()
    }

    /// Slots of the position rows (obstacle parts per step, then the
    /// human row per step): a row's identity across solves.
    pub fn row_slots(prob: &Problem) -> usize {
        (PARTS * prob.obstacles.len() + 1) * prob.horizon
    }

    /// The slot of row `id` moved to step `k` (see
    /// [`Linearisation::row_slots`]).
    pub fn row_slot(prob: &Problem, id: &RowId, k: usize) -> usize {
        let h = prob.horizon;
        if id.o == HUMAN {
            PARTS * prob.obstacles.len() * h + k
        } else {
            (id.o * h + k) * PARTS + id.part as usize
        }
    }

    /// Index in `c_u` (speed facets, then acceleration facets) of facet row
    /// `row` moved to step `k`: its identity across solves.
    pub fn facet_index(prob: &Problem, sides: usize, row: &URow, k: usize) -> usize {
        let n = prob.n_robots;
        let base = (k * n + row.i as usize) * sides + row.f as usize;
        base + if row.accel {
            sides * n * prob.horizon
        } else {
            0
        }
    }

    /// Facet normal `f` of polygon `p` (speed blocks first, then accel).
    #[inline]
    fn normal(&self, polygon: &Polygon, p: usize, f: usize) -> Vec2 {
        let (c, s) = (self.orient[p].x, self.orient[p].y);
        let a = polygon.normals[f];
        Vec2::new(c * a.x - s * a.y, s * a.x + c * a.y)
    }

    /// Rows of the QP: facet rows then position rows.
    pub fn n_qp_rows(&self) -> usize {
        self.urows.len() + self.rows.len()
    }

    /// Adds facets near activity to the QP's facet rows and refreshes the
    /// values of those already in (`c_u` must be current).
    /// A facet joins once `c > −facet_activation · limit`. Leaving far
    /// facets out shrinks the QP, but a facet the step then violates joins
    /// only at the next iterate, which costs SQP iterations; at 2.0 every
    /// facet of a feasible iterate is in.
    pub fn update_urows(&mut self, prob: &Problem, polygon: &Polygon, facet_activation: f64) {
        let n = prob.n_robots;
        let sides = polygon.normals.len();
        let ms = sides * n * prob.horizon;
        let v_lim = prob.v_max * polygon.inscribed;
        let a_lim = prob.a_max * prob.dt * polygon.inscribed;
        for idx in 0..self.c_u.len() {
            let c = self.c_u[idx];
            let slot = self.urow_slot[idx];
            if slot != NO_ROW {
                self.urow_c[slot as usize] = c;
                continue;
            }
            let accel = idx >= ms;
            let limit = if accel { a_lim } else { v_lim };
            if c > -facet_activation * limit {
                let local = idx - if accel { ms } else { 0 };
                let block = local / sides;
                self.urow_slot[idx] = self.urows.len() as u32;
                let p = block + if accel { n * prob.horizon } else { 0 };
                let a = self.normal(polygon, p, local % sides);
                self.urows
                    .push(URow::new(block / n, block % n, local % sides, accel, n, a));
                self.urow_c.push(c);
            }
        }
    }

    /// Facet screening: adds every facet that the step `u + delta` violates
    /// by more than `tol` but that is not in the QP yet (its row value is
    /// taken at `u`). Returns whether any was added, so the caller re-solves
    /// and a pruned facet can never be overrun by a long step.
    pub fn screen_facets(
        &mut self,
        prob: &Problem,
        polygon: &Polygon,
        u: &[f64],
        delta: &[f64],
        tol: f64,
    ) -> bool {
        let n = prob.n_robots;
        let h = prob.horizon;
        let sides = polygon.normals.len();
        let ms = sides * n * h;
        let nb = n * h;
        let v_lim = prob.v_max * polygon.inscribed;
        let a_lim = prob.a_max * prob.dt * polygon.inscribed;
        let mut added = false;
        for k in 0..h {
            for i in 0..n {
                let j = var(n, k, i);
                let t = |x: usize| u[x] + delta[x];
                let uk = Vec2::new(t(j), t(j + 1));
                let um = if k == 0 {
                    prob.u_prev[i]
                } else {
                    Vec2::new(t(j - 2 * n), t(j + 1 - 2 * n))
                };
                let base = (k * n + i) * sides;
                for f in 0..sides {
                    for (accel, p, v, lim) in [
                        (false, k * n + i, uk, v_lim),
                        (true, nb + k * n + i, uk - um, a_lim),
                    ] {
                        let idx = base + f + if accel { ms } else { 0 };
                        if self.urow_slot[idx] != NO_ROW {
                            continue;
                        }
                        let a = self.normal(polygon, p, f);
                        if a.dot(&v) - lim > tol {
                            self.urow_slot[idx] = self.urows.len() as u32;
                            self.urows.push(URow::new(k, i, f, accel, n, a));
                            self.urow_c.push(self.c_u[idx]);
                            added = true;
                        }
                    }
                }
            }
        }
        added
    }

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

    #[allow(clippy::too_many_arguments)]
    /// Full linearisation at `u`: cost, gradients, Hessian, constraint rows.
    /// Pairs closer than `activation` join the row set (rows only grow
    /// during one solve, so multipliers keep their meaning).
    pub fn linearise(
        &mut self,
        prob: &Problem,
        tube: Tube<'_>,
        u: &[f64],
        h_const: &[f64],
        polygon: &Polygon,
        activation: f64,
        facet_activation: f64,
        lambda_rows: &[f64],
    ) {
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
        let q = 2 * n;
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

        // Condensed gradient: g = g_u + Sᵀ g_p.
        for i in 0..n {
            let mut acc = Vec2::zeros();
            for k in (0..h).rev() {
                acc += self.grad_p[k * n + i];
                let j = var(n, k, i);
                self.grad[j] = self.grad_u[j] + prob.dt * acc.x;
                self.grad[j + 1] = self.grad_u[j + 1] + prob.dt * acc.y;
            }
        }

        // Position blocks: com blocks spread to every robot pair with weight
        // 1/N² (p_com is the mean position), the risk's 4 × 4 block on the
        // end robots, plus the rows' curvature; the condensed Hessian is the
        // constant part plus their suffix sums.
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
        formation_block_into(n, w.w_f, &mut self.formation);
        self.add_constraint_curvature(prob, lambda_rows);
        if self.dense_hessian {
            self.hessian.copy_from_slice(h_const);
            scatter_suffix(
                &mut self.hessian,
                &self.blocks,
                &mut self.suffix,
                n,
                h,
                prob.dt,
            );
        }

        self.constraint_values_u(prob, u, polygon);
        self.update_urows(prob, polygon, facet_activation);
        self.update_rows(prob, activation, true);
    }

    /// Lagrangian Hessian of the obstacle rows: `Σ_r λ_r ∇²c_r` on the end
    /// robots' positions (rows of the previous QP with their multipliers
    /// `lambda_rows`). Gauss–Newton alone leaves out this (negative,
    /// tangential) curvature, and a formation pinned against an obstacle
    /// with the reference behind it then creeps round it over many SQP
    /// iterations. Each affected step's block, with formation, is
    /// projected onto the PSD cone so the QP stays convex.
    fn add_constraint_curvature(&mut self, prob: &Problem, lambda_rows: &[f64]) {
        let n = prob.n_robots;
        let q = 2 * n;
        if !(2..=MAX_CURVATURE_ROBOTS).contains(&n) {
            return;
        }
        self.curved.iter_mut().for_each(|c| *c = false);
        for (r, &lam) in lambda_rows.iter().enumerate().take(self.rows.len()) {
            let id = self.rows[r];
            // The interior point leaves λ ~ μ/s > 0 on every inactive row;
            // and a box's capsule row is the least of its end and corner
            // rows, which carry its curvature (and need no parry query).
            if lam <= CURVATURE_MIN_MULTIPLIER
                || id.o == HUMAN
                || (id.part == 0 && matches!(prob.obstacles[id.o], Obstacle::Box { .. }))
            {
                continue;
            }
            let k = id.k;
            let (a, b) = (self.pos[k * n], self.pos[k * n + n - 1]);
            let Some(hs) = part_hessian(prob, a, b, id.o, k, id.part) else {
                continue;
            };
            self.curved[k] = true;
            let blk = &mut self.blocks[k * q * q..(k + 1) * q * q];
            // [a; b] are the coordinates 0, 1 and q−2, q−1.
            let map = [0, 1, q - 2, q - 1];
            for (ri, &gr) in map.iter().enumerate() {
                for (ci, &gc) in map.iter().enumerate() {
                    blk[gr * q + gc] += lam * hs[ri * 4 + ci];
                }
            }
        }
        if !self.curved.iter().any(|&c| c) {
            return;
        }
        for k in 0..prob.horizon {
            if !self.curved[k] {
                continue;
            }
            let blk = &mut self.blocks[k * q * q..(k + 1) * q * q];
            for (b, f) in blk.iter_mut().zip(&self.formation) {
                *b += f;
            }
            project_psd(blk, &mut self.eig, q);
            for (b, f) in blk.iter_mut().zip(&self.formation) {
                *b -= f;
            }
        }
    }

    /// Values of the speed and acceleration facet rows at `u`.
    pub fn constraint_values_u(&mut self, prob: &Problem, u: &[f64], polygon: &Polygon) {
        let n = prob.n_robots;
        let h = prob.horizon;
        let sides = polygon.normals.len();
        let ms = sides * n * h;
        let v_lim = prob.v_max * polygon.inscribed;
        let a_lim = prob.a_max * prob.dt * polygon.inscribed;
        for k in 0..h {
            for i in 0..n {
                let j = var(n, k, i);
                let uk = Vec2::new(u[j], u[j + 1]);
                let um = if k == 0 {
                    prob.u_prev[i]
                } else {
                    Vec2::new(u[j - 2 * n], u[j - 2 * n + 1])
                };
                let base = (k * n + i) * sides;
                let nb = n * h;
                for f in 0..sides {
                    let a = self.normal(polygon, k * n + i, f);
                    self.c_u[base + f] = a.dot(&uk) - v_lim;
                    let a = self.normal(polygon, nb + k * n + i, f);
                    self.c_u[ms + base + f] = a.dot(&(uk - um)) - a_lim;
                }
            }
        }
    }

    /// Re-evaluates position rows at `self.pos` (which must be current).
    /// With `grow`, candidate pairs nearer than `activation` join the set.
    pub fn update_rows(&mut self, prob: &Problem, activation: f64, grow: bool) {
        let n = prob.n_robots;
        let h = prob.horizon;
        let q = 2 * n;
        let n_obs = prob.obstacles.len();
        for ci in 0..self.candidates.len() {
            let o = self.candidates[ci];
            for k in 0..h {
                for part in 0..PARTS as u8 {
                    let slot = (o * h + k) * PARTS + part as usize;
                    let row = self.pair_row[slot];
                    if row == NO_ROW && !grow {
                        continue;
                    }
                    let Some((c, ga, gb)) = part_value(prob, &self.pos, o, k, part) else {
                        break;
                    };
                    if row == NO_ROW && prob.margin - c >= activation {
                        continue;
                    }
                    let r = self.slot_row(slot, RowId { o, k, part }, q);
                    self.row_c[r] = c;
                    let coef = &mut self.row_coef[r * q..(r + 1) * q];
                    coef.iter_mut().for_each(|c| *c = 0.0);
                    coef[0] += ga.x;
                    coef[1] += ga.y;
                    coef[q - 2] += gb.x;
                    coef[q - 1] += gb.y;
                }
            }
        }
        if prob.hard_human_constraint {
            let inv_n = 1.0 / n as f64;
            for k in 0..h {
                let slot = PARTS * n_obs * h + k;
                let com = com_of(&self.pos[k * n..(k + 1) * n]);
                let v = com - prob.human_cv[k];
                let d = v.norm();
                let row = self.pair_row[slot];
                if row == NO_ROW && (!grow || d - prob.weights.r_total >= activation) {
                    continue;
                }
                let dir = if d > 1e-9 { v / d } else { Vec2::new(1.0, 0.0) };
                let r = self.slot_row(
                    slot,
                    RowId {
                        o: HUMAN,
                        k,
                        part: 0,
                    },
                    q,
                );
                self.row_c[r] = prob.weights.r_total - d;
                let coef = &mut self.row_coef[r * q..(r + 1) * q];
                for i in 0..n {
                    coef[2 * i] = -dir.x * inv_n;
                    coef[2 * i + 1] = -dir.y * inv_n;
                }
            }
        }
    }

    fn slot_row(&mut self, slot: usize, id: RowId, q: usize) -> usize {
        let row = self.pair_row[slot];
        if row != NO_ROW {
            return row as usize;
        }
        let r = self.rows.len();
        self.pair_row[slot] = r as u32;
        self.rows.push(id);
        self.row_c.push(0.0);
        self.row_coef.extend(std::iter::repeat_n(0.0, q));
        r
    }

    /// Largest violation over u-rows and position rows currently stored.
    pub fn max_violation(&self) -> f64 {
        self.c_u
            .iter()
            .chain(self.row_c.iter())
            .fold(0.0f64, |m, &c| m.max(c))
    }

    /// l1 sum of violations (the merit function's penalty part).
    pub fn l1_violation(&self) -> f64 {
        self.c_u
            .iter()
            .chain(self.row_c.iter())
            .map(|&c| c.max(0.0))
            .sum()
    }

    /// l1 violation at a trial point `u` with integrated positions `pos`,
    /// over the facet rows and the current row set (the merit's penalty).
    pub fn l1_violation_at(
        &self,
        prob: &Problem,
        polygon: &Polygon,
        u: &[f64],
        pos: &[Vec2],
    ) -> f64 {
        let n = prob.n_robots;
        let v_lim = prob.v_max * polygon.inscribed;
        let a_lim = prob.a_max * prob.dt * polygon.inscribed;
        let mut total = 0.0;
        for k in 0..prob.horizon {
            for i in 0..n {
                let j = var(n, k, i);
                let uk = Vec2::new(u[j], u[j + 1]);
                let um = if k == 0 {
                    prob.u_prev[i]
                } else {
                    Vec2::new(u[j - 2 * n], u[j - 2 * n + 1])
                };
                let nb = n * prob.horizon;
                for f in 0..polygon.normals.len() {
                    let a = self.normal(polygon, k * n + i, f);
                    let b = self.normal(polygon, nb + k * n + i, f);
                    total += (a.dot(&uk) - v_lim).max(0.0) + (b.dot(&(uk - um)) - a_lim).max(0.0);
                }
            }
        }
        for id in &self.rows {
            let k = id.k;
            let c = if id.o == HUMAN {
                prob.weights.r_total - (com_of(&pos[k * n..(k + 1) * n]) - prob.human_cv[k]).norm()
            } else {
                part_value(prob, pos, id.o, k, id.part).map_or(0.0, |v| v.0)
            };
            total += c.max(0.0);
        }
        total
    }

    /// A rigid escape manoeuvre for when no feasible plan exists (a moving
    /// obstacle driving into the formation, an obstacle that appeared on
    /// it): at every step each robot accelerates (at most `a_max`, up to
    /// `v_max`, both shrunk by `inscribed` to stay inside the polygon
    /// facets) towards `v_max` along the sum of the outward normals of the
    /// candidate obstacles whose footprint clearance at that step is under
    /// `band` metres, each weighted by how far inside the band it is. With
    /// nothing within the band it brakes. Writes the plan into `u` (SQP
    /// layout) and its positions into `self.pos`. Allocates nothing.
    pub fn escape_plan(&mut self, prob: &Problem, band: f64, inscribed: f64, u: &mut [f64]) {
        let n = prob.n_robots;
        let v_lim = prob.v_max * inscribed;
        let dv = prob.a_max * prob.dt * inscribed;
        for k in 0..prob.horizon {
            // Coast one step to see the obstacles where they will be.
            for i in 0..n {
                let (p, v) = if k == 0 {
                    (prob.p0[i], prob.u_prev[i])
                } else {
                    let j = var(n, k - 1, i);
                    (self.pos[(k - 1) * n + i], Vec2::new(u[j], u[j + 1]))
                };
                self.pos[k * n + i] = p + v * prob.dt;
            }
            let mut away = Vec2::zeros();
            for &o in &self.candidates {
                if let Some((c, ga, gb)) = part_value(prob, &self.pos, o, k, 0) {
                    let w = (c + band).max(0.0);
                    away -= (ga + gb) * w;
                }
            }
            let v_des = if away.norm() > 1e-9 {
                away * (v_lim / away.norm())
            } else {
                Vec2::zeros()
            };
            for i in 0..n {
                let j = var(n, k, i);
                let (p, v) = if k == 0 {
                    (prob.p0[i], prob.u_prev[i])
                } else {
                    let jm = var(n, k - 1, i);
                    (self.pos[(k - 1) * n + i], Vec2::new(u[jm], u[jm + 1]))
                };
                let dvel = v_des - v;
                let step = if dvel.norm() > dv {
                    dvel * (dv / dvel.norm())
                } else {
                    dvel
                };
                let v = v + step;
                u[j] = v.x;
                u[j + 1] = v.y;
                self.pos[k * n + i] = p + v * prob.dt;
            }
        }
    }

    /// Sum of the violations over every step, candidate obstacle pair,
    /// the human constraint and the speed/acceleration facets (`c_u`), at
    /// the positions in `pos`: how badly a rejected plan breaks the
    /// constraints, to compare it with braking.
    /// Returns the sum and the largest single violation.
    pub fn total_violation_all(&self, prob: &Problem) -> (f64, f64) {
        let n = prob.n_robots;
        let mut total: f64 = self.c_u.iter().map(|&c| c.max(0.0)).sum();
        let mut worst = self.c_u.iter().fold(0.0f64, |m, &c| m.max(c));
        for &o in &self.candidates {
            for k in 0..prob.horizon {
                if let Some((c, _, _)) = part_value(prob, &self.pos, o, k, 0) {
                    total += c.max(0.0);
                    worst = worst.max(c);
                }
            }
        }
        if prob.hard_human_constraint {
            for k in 0..prob.horizon {
                let com = com_of(&self.pos[k * n..(k + 1) * n]);
                let c = prob.weights.r_total - (com - prob.human_cv[k]).norm();
                total += c.max(0.0);
                worst = worst.max(c);
            }
        }
        (total, worst)
    }

    /// Largest violation over every candidate obstacle pair and the human
    /// constraint, row set or not (for accepting a plan).
    pub fn max_violation_all(&self, prob: &Problem) -> f64 {
        let n = prob.n_robots;
        let mut worst = self.c_u.iter().fold(0.0f64, |m, &c| m.max(c));
        for &o in &self.candidates {
            for k in 0..prob.horizon {
                // The capsule row bounds the end rows: it alone decides.
                if let Some((c, _, _)) = part_value(prob, &self.pos, o, k, 0) {
                    worst = worst.max(c);
                }
            }
        }
        if prob.hard_human_constraint {
            for k in 0..prob.horizon {
                let com = com_of(&self.pos[k * n..(k + 1) * n]);
                worst = worst.max(prob.weights.r_total - (com - prob.human_cv[k]).norm());
            }
        }
        worst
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

/// The segment's bounding box grown by `r`: a particle outside it is
/// farther than `r` from the segment (the cheap test that lets most of a
/// cloud ahead of the team skip the distance).
#[inline]
fn grown_box(a: Vec2, b: Vec2, r: f64) -> (f64, f64, f64, f64) {
    (
        a.x.min(b.x) - r,
        a.x.max(b.x) + r,
        a.y.min(b.y) - r,
        a.y.max(b.y) + r,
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
/// the distance from particle i to the footprint's axis, the segment
/// between the end robots `a` and `b` (DESIGN section 5). The paper's
/// `d_i = |p_com − p_h^(i)|` leaves a person beside a robot end ~0.9 m from
/// the centre and barely inside `R_total`; measured to the segment, a robot
/// end approaching the person costs what the centre approaching costs.
/// `a == b` is the paper's centre form.
pub fn risk_value(a: Vec2, b: Vec2, particles: &[[f32; 2]], r_total: f64, eps: f64) -> f64 {
    let r2 = r_total * r_total;
    let e = b - a;
    let inv_l2 = inv_len2(e);
    let (x0, x1, y0, y1) = grown_box(a, b, r_total);
    let mut v = 0.0;
    for p in particles {
        let (px, py) = (p[0] as f64, p[1] as f64);
        if px < x0 || px > x1 || py < y0 || py > y1 {
            continue;
        }
        let tau = segment_tau(a, e, inv_l2, px, py);
        let dx = a.x + tau * e.x - px;
        let dy = a.y + tau * e.y - py;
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
pub fn risk_derivatives(
    a: Vec2,
    b: Vec2,
    particles: &[[f32; 2]],
    r_total: f64,
    eps: f64,
) -> RiskDerivatives {
    let r2 = r_total * r_total;
    let e = b - a;
    let inv_l2 = inv_len2(e);
    let mut v = 0.0;
    let (mut ga, mut gb) = (Vec2::zeros(), Vec2::zeros());
    // [xx, xy, yy] sums weighted by (1−τ)², τ(1−τ), τ².
    let mut s = [[0.0f64; 3]; 3];
    let (x0, x1, y0, y1) = grown_box(a, b, r_total);
    for p in particles {
        let (px, py) = (p[0] as f64, p[1] as f64);
        if px < x0 || px > x1 || py < y0 || py > y1 {
            continue;
        }
        let tau = segment_tau(a, e, inv_l2, px, py);
        let dx = a.x + tau * e.x - px;
        let dy = a.y + tau * e.y - py;
        let z = r2 - dx * dx - dy * dy;
        if z <= 0.0 {
            continue;
        }
        let (f, f1, f2) = hinge(z, eps);
        v += f;
        let g = Vec2::new(-2.0 * f1 * dx, -2.0 * f1 * dy);
        ga += g * (1.0 - tau);
        gb += g * tau;
        let h = [
            4.0 * f2 * dx * dx - 2.0 * f1,
            4.0 * f2 * dx * dy,
            4.0 * f2 * dy * dy - 2.0 * f1,
        ];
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

#[cfg(test)]
mod tests {
    use super::*;
    use crate::problem::CostWeights;
    use rand::{Rng, SeedableRng};
    use rand_chacha::ChaCha8Rng;

    #[test]
    fn hinge_is_c1_and_matches_the_literal_hinge_beyond_eps() {
        let eps = 0.05;
        let (a, da, _) = hinge(eps - 1e-9, eps);
        let (b, db, _) = hinge(eps + 1e-9, eps);
        assert!((a - b).abs() < 1e-8 && (da - db).abs() < 1e-6);
        assert_eq!(hinge(-0.3, eps), (0.0, 0.0, 0.0));
        assert!((hinge(0.7, eps).0 - (0.7 - eps / 2.0)).abs() < 1e-15);
    }

    #[test]
    fn clip_psd_keeps_psd_and_drops_negative_curvature() {
        assert_eq!(clip_psd([2.0, 0.0, 1.0]), [2.0, 0.0, 1.0]);
        assert_eq!(clip_psd([-2.0, 0.0, -1.0]), [0.0, 0.0, 0.0]);
        let c = clip_psd([1.0, 0.0, -3.0]);
        assert!((c[0] - 1.0).abs() < 1e-12 && c[1].abs() < 1e-12 && c[2].abs() < 1e-12);
        let c = clip_psd([0.5, 2.0, -1.0]);
        let det = c[0] * c[2] - c[1] * c[1];
        assert!(det.abs() < 1e-9 && c[0] >= 0.0 && c[2] >= 0.0);
    }

    #[test]
    fn project_psd_keeps_psd_blocks_and_clips_negative_eigenvalues() {
        let mut rng = ChaCha8Rng::seed_from_u64(3);
        let q = 4;
        let mut v = vec![0.0; q * q];
        for trial in 0..50 {
            let mut m = vec![0.0; q * q];
            for i in 0..q {
                for j in 0..=i {
                    let x = rng.random_range(-2.0..2.0);
                    m[i * q + j] = x;
                    m[j * q + i] = x;
                }
            }
            if trial % 2 == 0 {
                // Make it PSD: mᵀm.
                let mut p = vec![0.0; q * q];
                for i in 0..q {
                    for j in 0..q {
                        p[i * q + j] = (0..q).map(|e| m[e * q + i] * m[e * q + j]).sum();
                    }
                }
                m = p;
            }
            let orig = m.clone();
            project_psd(&mut m, &mut v, q);
            // PSD: xᵀ m x ≥ 0 for random x; and no change for PSD input.
            for _ in 0..20 {
                let x: Vec<f64> = (0..q).map(|_| rng.random_range(-1.0..1.0)).collect();
                let quad: f64 = (0..q)
                    .flat_map(|i| (0..q).map(move |j| (i, j)))
                    .map(|(i, j)| x[i] * m[i * q + j] * x[j])
                    .sum();
                assert!(quad > -1e-9, "trial {trial}: {quad}");
            }
            if trial % 2 == 0 {
                for (a, b) in m.iter().zip(&orig) {
                    assert!((a - b).abs() < 1e-9);
                }
            }
        }
    }

    #[test]
    fn disc_row_curvature_is_the_tangential_curvature_of_the_distance() {
        // End contact (closest point at robot 0): smd = |a − c| − r − ro,
        // so ∇²_a (margin − smd) = −(I − n nᵀ)/|a − c| and b takes none.
        let mut p = Problem::new(2, 1, 1);
        p.obstacles.push(Obstacle::Disc {
            center: Vec2::new(-1.0, 0.0),
            radius: 0.3,
            velocity: Vec2::zeros(),
        });
        let (a, b) = (Vec2::new(0.0, 0.0), Vec2::new(1.2, 0.0));
        let hs = part_hessian(&p, a, b, 0, 0, 0).unwrap();
        // n = (1, 0), |a − c| = 1: only the a_y a_y entry, −1.
        for (e, &v) in hs.iter().enumerate() {
            let want = if e == 5 { -1.0 } else { 0.0 };
            assert!((v - want).abs() < 1e-4, "entry {e}: {v}");
        }
    }

    fn random_problem(rng: &mut ChaCha8Rng, n: usize, h: usize) -> (Problem, Vec<[f32; 2]>, usize) {
        let mut p = Problem::new(n, h, 4);
        p.dt = 0.1;
        for i in 0..n {
            p.p0[i] = Vec2::new(rng.random_range(-1.0..1.0), i as f64 * 1.2);
            p.u_prev[i] = Vec2::new(rng.random_range(-0.5..0.5), rng.random_range(-0.5..0.5));
        }
        for k in 0..h {
            p.reference[k] = Vec2::new(0.1 * k as f64, 0.6);
            p.formation_offset[k] = Vec2::new(0.0, 1.2);
        }
        p.weights = CostWeights {
            w_u: 0.1,
            w_rate: 0.7,
            w_track: 1.3,
            w_f: 4.0,
            q_risk: 20.0,
            r_total: 1.0,
            hinge_eps: 0.05,
        };
        let m = 32;
        let tube = (0..h * m)
            .map(|_| {
                [
                    rng.random_range(0.3..2.0) as f32,
                    rng.random_range(-0.2..1.4) as f32,
                ]
            })
            .collect();
        p.obstacles.push(Obstacle::Disc {
            center: Vec2::new(1.5, -0.8),
            radius: 0.3,
            velocity: Vec2::new(0.0, 0.2),
        });
        (p, tube, m)
    }

    #[test]
    fn gradient_matches_finite_differences_of_the_cost() {
        let mut rng = ChaCha8Rng::seed_from_u64(7);
        for n in [2, 3] {
            let h = 6;
            let (prob, tube, m) = random_problem(&mut rng, n, h);
            let tube = Tube { data: &tube, m };
            let nv = prob.n_vars();
            let u: Vec<f64> = (0..nv).map(|_| rng.random_range(-0.5..0.5)).collect();
            let hc = constant_hessian(&prob);
            let mut lin = Linearisation::new(n, h, 4, 8);
            lin.begin(&prob, 1.0, &u);
            lin.linearise(&prob, tube, &u, &hc, &Polygon::new(8), 1.0, 2.0, &[]);
            let mut pos = vec![Vec2::zeros(); n * h];
            let base = Linearisation::cost(&prob, tube, &u, &mut pos);
            assert!((base.total - lin.terms.total).abs() < 1e-12);
            for j in 0..nv {
                let mut up = u.clone();
                let mut um = u.clone();
                up[j] += 1e-6;
                um[j] -= 1e-6;
                let fd = (Linearisation::cost(&prob, tube, &up, &mut pos).total
                    - Linearisation::cost(&prob, tube, &um, &mut pos).total)
                    / 2e-6;
                assert!(
                    (fd - lin.grad[j]).abs() < 1e-4 * (1.0 + fd.abs()),
                    "n {n} var {j}: fd {fd} vs {}",
                    lin.grad[j]
                );
            }
        }
    }

    #[test]
    fn hessian_parts_add_up_to_the_condensed_hessian() {
        // The banded QP reads the parts, the dense QP and Clarabel's
        // residuals the condensed matrix: both must be the same H, also with
        // the obstacle rows' curvature and more than two robots.
        use crate::qp::hess_mul;
        let mut rng = ChaCha8Rng::seed_from_u64(13);
        for n in [2, 3] {
            let h = 6;
            let (mut prob, tube, m) = random_problem(&mut rng, n, h);
            // A disc the formation sits next to, so its rows are active.
            prob.obstacles[0] = Obstacle::Disc {
                center: prob.p0[0] + Vec2::new(0.2, -0.6),
                radius: 0.2,
                velocity: Vec2::zeros(),
            };
            let tube = Tube { data: &tube, m };
            let nv = prob.n_vars();
            let u: Vec<f64> = (0..nv).map(|_| rng.random_range(-0.5..0.5)).collect();
            let hc = constant_hessian(&prob);
            let poly = Polygon::new(8);
            let mut lin = Linearisation::new(n, h, 4, 8);
            lin.begin(&prob, 2.0, &u);
            lin.linearise(&prob, tube, &u, &hc, &poly, 2.0, 2.0, &[]);
            assert!(lin.n_rows() > 0);
            let lambda = vec![0.5; lin.n_rows()];
            lin.linearise(&prob, tube, &u, &hc, &poly, 2.0, 2.0, &lambda);
            assert!(lin.curved.iter().any(|&c| c), "curvature should be added");
            let qp = crate::sqp::Sqp::qp_data(&lin, &prob);
            let (mut col, mut t1, mut t2) = (vec![0.0; nv], vec![0.0; nv], vec![0.0; nv]);
            for j in 0..nv {
                let mut e = vec![0.0; nv];
                e[j] = 1.0;
                hess_mul(&qp, &e, &mut col, &mut t1, &mut t2);
                for i in 0..nv {
                    let want = lin.hessian[j * nv + i];
                    assert!((col[i] - want).abs() < 1e-12 * (1.0 + want.abs()));
                }
            }
        }
    }

    #[test]
    fn footprint_risk_derivatives_match_finite_differences() {
        // Particles in front of the bar, beside both ends and behind it:
        // the gradient is exact everywhere. The Hessian holds τ, so it is
        // exact for particles beside the ends (τ clamped), checked on a
        // second cloud beyond the ends.
        let mut rng = ChaCha8Rng::seed_from_u64(7);
        let particles: Vec<[f32; 2]> = (0..200)
            .map(|_| {
                [
                    rng.random_range(-1.2..1.2f32),
                    rng.random_range(-1.6..1.6f32),
                ]
            })
            .collect();
        let a = Vec2::new(0.05, -0.6);
        let b = Vec2::new(-0.1, 0.62);
        let x0 = [a.x, a.y, b.x, b.y];
        let eval = |x: &[f64; 4]| {
            risk_derivatives(
                Vec2::new(x[0], x[1]),
                Vec2::new(x[2], x[3]),
                &particles,
                1.0,
                0.05,
            )
        };
        let r = eval(&x0);
        let h = 1e-6;
        for j in 0..4 {
            let (mut xp, mut xm) = (x0, x0);
            xp[j] += h;
            xm[j] -= h;
            let (rp, rm) = (eval(&xp), eval(&xm));
            let fd = (rp.value - rm.value) / (2.0 * h);
            let g = [r.grad_a.x, r.grad_a.y, r.grad_b.x, r.grad_b.y][j];
            assert!(
                (fd - g).abs() < 1e-5 * (1.0 + g.abs()),
                "grad {j}: {g} vs {fd}"
            );
        }
        let ends: Vec<[f32; 2]> = particles
            .iter()
            .map(|p| [p[0] * 0.5, p[1].signum() * (1.5 + p[1].abs() * 0.3)])
            .collect();
        let eval_ends = |x: &[f64; 4]| {
            risk_derivatives(
                Vec2::new(x[0], x[1]),
                Vec2::new(x[2], x[3]),
                &ends,
                1.0,
                0.05,
            )
        };
        let r = eval_ends(&x0);
        assert!(r.value > 0.0);
        for j in 0..4 {
            let (mut xp, mut xm) = (x0, x0);
            xp[j] += h;
            xm[j] -= h;
            let (rp, rm) = (eval_ends(&xp), eval_ends(&xm));
            let gp = [rp.grad_a.x, rp.grad_a.y, rp.grad_b.x, rp.grad_b.y];
            let gm = [rm.grad_a.x, rm.grad_a.y, rm.grad_b.x, rm.grad_b.y];
            for i in 0..4 {
                let fd = (gp[i] - gm[i]) / (2.0 * h);
                let an = r.hessian[i * 4 + j];
                assert!(
                    (fd - an).abs() < 1e-3 * (1.0 + an.abs()),
                    "hessian ({i}, {j}): {an} vs {fd}"
                );
            }
        }
        // a == b is the centre form of the paper.
        let c = Vec2::new(0.1, 0.2);
        assert!(
            (risk_value(c, c, &particles, 1.0, 0.05) - eval(&[c.x, c.y, c.x, c.y]).value).abs()
                < 1e-9
        );
    }

    #[test]
    fn hessian_without_risk_is_exact() {
        // With q_risk = 0 the cost is quadratic: H·e_j must equal the
        // gradient difference along e_j.
        let mut rng = ChaCha8Rng::seed_from_u64(11);
        let (mut prob, tube, m) = random_problem(&mut rng, 3, 5);
        prob.weights.q_risk = 0.0;
        let tube = Tube { data: &tube, m };
        let nv = prob.n_vars();
        let u: Vec<f64> = (0..nv).map(|_| rng.random_range(-0.5..0.5)).collect();
        let hc = constant_hessian(&prob);
        let poly = Polygon::new(8);
        let mut lin = Linearisation::new(3, 5, 4, 8);
        lin.begin(&prob, 1.0, &u);
        lin.linearise(&prob, tube, &u, &hc, &poly, 1.0, 2.0, &[]);
        let g0 = lin.grad.clone();
        let hm = lin.hessian.clone();
        for j in 0..nv {
            let mut up = u.clone();
            up[j] += 1.0;
            lin.linearise(&prob, tube, &up, &hc, &poly, 1.0, 2.0, &[]);
            for i in 0..nv {
                assert!((lin.grad[i] - g0[i] - hm[j * nv + i]).abs() < 1e-9);
            }
        }
    }
}
