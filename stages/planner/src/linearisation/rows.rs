//! The constraint rows of the QP: speed and acceleration facets of the
//! rotated velocity polygons (`c_u`, and the facet rows near activity),
//! and position rows, obstacle parts and the baseline's human distance,
//! that join once a pair comes within the activation distance; with the
//! violations the SQP, the line search and the acceptance test read.

use super::cost::com_of;
use super::{Linearisation, NO_ROW};
use crate::problem::{var, Problem};
use crate::qp::{RowId, URow};
use crate::smd::{core_corner_smd, corner_smd, footprint_smd};
use tandem_map::Vec2;

/// Constraint parts per (obstacle, step): the footprint, core corners 0
/// and 1 (a bar's end robots), the four box corners, core corners 2 and 3
/// (a table's other side).
pub const PARTS: usize = 9;

/// `margin − smd` of one row and its gradient with respect to the positions
/// of robot 0 and robot N−1 at step k+1; `None` for a part a shape lacks.
pub(crate) fn part_value(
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
pub(super) fn part_value_at(
    prob: &Problem,
    a: Vec2,
    b: Vec2,
    o: usize,
    k: usize,
    part: u8,
) -> Option<(f64, Vec2, Vec2)> {
    let obs = &prob.obstacles[o];
    let center = obs.center_at(prob.dt * (k + 1) as f64);
    let (tau, r) = (prob.half_depth, prob.robot_radius);
    let s = match part {
        0 => Some(footprint_smd(a, b, tau, r, obs, center)),
        1 | 2 => core_corner_smd(a, b, tau, r, obs, center, (part - 1) as usize),
        7 | 8 => core_corner_smd(a, b, tau, r, obs, center, (part - 5) as usize),
        _ => corner_smd(a, b, tau, r, obs, center, (part - 3) as usize),
    }?;
    Some((prob.margin - s.distance, -s.grad_a, -s.grad_b))
}

/// `RowId::o` of the baseline's human-distance rows.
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

impl Linearisation {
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
            let gap = footprint_smd(
                a,
                b,
                prob.half_depth,
                prob.robot_radius,
                obs,
                obs.center_at(0.0),
            )
            .distance;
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
    /// Sum of the violations over every step, candidate obstacle pair,
    /// the human constraint and the speed/acceleration facets (`c_u`), at
    /// the positions in `pos`: how badly a rejected plan breaks the
    /// constraints, to compare it with braking.
    /// Returns the sum and the largest single violation. Obstacles whose
    /// index is in `skip` are left out.
    pub fn total_violation_all(&self, prob: &Problem, skip: &[usize]) -> (f64, f64) {
        let n = prob.n_robots;
        let mut total: f64 = self.c_u.iter().map(|&c| c.max(0.0)).sum();
        let mut worst = self.c_u.iter().fold(0.0f64, |m, &c| m.max(c));
        for &o in self.candidates.iter().filter(|o| !skip.contains(o)) {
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
