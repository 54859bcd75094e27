//! The QP's tests: the operators against dense products, the KKT
//! conditions at the solution, the banded Newton direction against the
//! dense one and a double-double reference, the band Cholesky.

use super::interior_point::MAX_SCALING;
use super::*;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use tandem_map::Vec2;

/// The facet normals of an S-gon (`linearisation::Polygon`'s).
fn polygon(sides: usize) -> Vec<Vec2> {
    let s = sides as f64;
    (0..sides)
        .map(|f| {
            let th = 2.0 * std::f64::consts::PI * (f as f64 + 0.5) / s;
            Vec2::new(th.cos(), th.sin())
        })
        .collect()
}

/// The formation term's position-space Hessian
/// (`linearisation::formation_block`'s).
fn formation_block(n: usize, w_f: f64) -> Vec<f64> {
    let q = 2 * n;
    let mut b = vec![0.0; q * q];
    for i in 1..n {
        for d in 0..2 {
            let (ii, i0) = (2 * i + d, d);
            b[ii * q + ii] += 2.0 * w_f;
            b[i0 * q + i0] += 2.0 * w_f;
            b[ii * q + i0] -= 2.0 * w_f;
            b[i0 * q + ii] -= 2.0 * w_f;
        }
    }
    b
}

struct Owned {
    hessian: Vec<f64>,
    gradient: Vec<f64>,
    urows: Vec<URow>,
    urow_c: Vec<f64>,
    rows: Vec<RowId>,
    row_c: Vec<f64>,
    row_coef: Vec<f64>,
}

fn random_qp(rng: &mut ChaCha8Rng, nr: usize, h: usize, poly: &[Vec2], n_rows: usize) -> Owned {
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
    let sides = poly.len();
    let mut urows = Vec::new();
    for accel in [false, true] {
        for k in 0..h {
            for i in 0..nr {
                for f in 0..sides {
                    urows.push(URow::new(k, i, f, accel, nr, poly[f]));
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

fn data(o: &Owned, nr: usize, h: usize) -> QpData<'_> {
    QpData {
        n_robots: nr,
        horizon: h,
        dt: 0.1,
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
    let poly = polygon(6);
    let (nr, h) = (3, 4);
    let o = random_qp(&mut rng, nr, h, &poly, 5);
    let qp = data(&o, nr, h);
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
    let poly = polygon(8);
    for (nr, h, rows) in [(2, 5, 6), (2, 20, 30), (4, 8, 12)] {
        let o = random_qp(&mut rng, nr, h, &poly, rows);
        let qp = data(&o, nr, h);
        let mut solver = DenseQp::new(nr, h, qp.m());
        let iters = solver.solve(&qp).expect("feasible QP solves");
        assert!(iters > 0 && iters < 40);
        let (n, m) = (qp.n(), qp.m());
        let mut ax = vec![0.0; m];
        let mut tmp = vec![0.0; n];
        a_mul(&qp, &solver.ipm.x, &mut ax, &mut tmp);
        let mut active = 0;
        for r in 0..m {
            assert!(ax[r] <= qp.rhs(r) + 1e-7, "row {r} violated");
            assert!(solver.ipm.z[r] >= 0.0);
            let comp = solver.ipm.z[r] * (qp.rhs(r) - ax[r]);
            assert!(comp < 1e-6, "row {r}: complementarity {comp}");
            if solver.ipm.z[r] > 1e-6 {
                active += 1;
            }
        }
        assert!(active > 0, "random instance should have active rows");
        let mut hx = vec![0.0; n];
        sym_mul(&o.hessian, &solver.ipm.x, &mut hx, n);
        let mut atz = vec![0.0; n];
        at_mul(&qp, &solver.ipm.z, &mut atz, &mut tmp);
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
    poly: &[Vec2],
    n_rows: usize,
    scale: f64,
) -> Structured {
    let mut o = random_qp(rng, nr, h, poly, n_rows);
    let (n, q) = (2 * nr * h, 2 * nr);
    let w_u = rng.random_range(0.01..0.2);
    let w_rate = rng.random_range(0.1..2.0);
    let formation = formation_block(nr, rng.random_range(1.0..10.0));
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
    scatter_suffix(&mut hess, &all, &mut suffix, nr, h, 0.1);
    o.hessian = hess;
    Structured {
        o,
        w_u,
        w_rate,
        formation,
        blocks,
    }
}

fn structured_data<'a>(st: &'a Structured, nr: usize, h: usize, banded: bool) -> QpData<'a> {
    let mut d = data(&st.o, nr, h);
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

/// An interior-point state: multipliers, slacks and residuals.
struct State {
    z: Vec<f64>,
    s: Vec<f64>,
    inv_s: Vec<f64>,
    rp: Vec<f64>,
    rc: Vec<f64>,
    rd: Vec<f64>,
}

impl State {
    /// The row scalings the interior point factors with.
    fn scaling(&self) -> Vec<f64> {
        self.z
            .iter()
            .zip(&self.inv_s)
            .map(|(z, i)| (z * i).min(MAX_SCALING))
            .collect()
    }

    /// The Newton direction `dx` with the last factorisation of `kkt`.
    fn direction(&self, kkt: &mut impl KktOperator) -> Vec<f64> {
        let t: Vec<f64> = (0..self.z.len())
            .map(|r| (self.rc[r] + self.z[r] * self.rp[r]) * self.inv_s[r])
            .collect();
        let mut dx = vec![0.0; self.rd.len()];
        let mut a_dx = vec![0.0; t.len()];
        kkt.solve(&self.rd, &t, &mut dx, &mut a_dx);
        dx
    }
}

/// An interior-point state with barrier scalings z/s spread over
/// [1e-8, 1e`log_max`] (some rows at the 1e14 cap) and random residuals.
fn random_state(qp: &QpData<'_>, rng: &mut ChaCha8Rng, log_max: f64, active: f64) -> State {
    let m = qp.m();
    let mut st = State {
        z: vec![0.0; m],
        s: vec![0.0; m],
        inv_s: vec![0.0; m],
        rp: vec![0.0; m],
        rc: vec![0.0; m],
        rd: vec![0.0; qp.n()],
    };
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
        st.s[r] = s;
        st.z[r] = z;
        st.inv_s[r] = 1.0 / s;
        st.rp[r] = rng.random_range(-1e-8..1e-8);
    }
    let mu = st.s.iter().zip(&st.z).map(|(s, z)| s * z).sum::<f64>() / m as f64;
    for r in 0..m {
        st.rc[r] = -st.s[r] * st.z[r] + 0.1 * mu;
    }
    for j in 0..qp.n() {
        st.rd[j] = rng.random_range(-1.0..1.0);
    }
    st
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
fn reference_residual(state: &State, qp: &QpData<'_>, st: &Structured, dx: &[f64]) -> Vec<f64> {
    let (nr, h, dt) = (qp.n_robots, qp.horizon, qp.dt);
    let (n, q) = (2 * nr * h, 2 * nr);
    let mut out = vec![Dd::default(); n];
    // Position rows' and blocks' contributions through positions.
    let pos = positions_of(dx, q, h, dt);
    let mut adj = block_adjoint(st, &pos, q, h);
    add_row_terms(state, qp, dx, &pos, &mut out, &mut adj);
    add_adjoint_through_positions(&mut out, &adj, q, h, dt);
    effort_and_rate_residual(state, st, &out, dx, q, h)
}

/// The positions' displacements `dt · Σ_{k' ≤ k} dx_k'`, per step and
/// coordinate.
fn positions_of(dx: &[f64], q: usize, h: usize, dt: f64) -> Vec<Dd> {
    let mut pos = vec![Dd::default(); q * h];
    for e in 0..q {
        let mut acc = Dd::default();
        for k in 0..h {
            acc = acc.add_prod(dt, dx[k * q + e]);
            pos[k * q + e] = acc;
        }
    }
    pos
}

/// `−(formation + block_k) · pos_k` per step: the position-space
/// gradient the positions' blocks contribute.
fn block_adjoint(st: &Structured, pos: &[Dd], q: usize, h: usize) -> Vec<Dd> {
    let mut adj = vec![Dd::default(); q * h];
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
    adj
}

/// Each row's `−Aᵀ(d · A dx + t)`: the input rows' straight into `out`,
/// the position rows' into the position-space `adj`.
fn add_row_terms(
    state: &State,
    qp: &QpData<'_>,
    dx: &[f64],
    pos: &[Dd],
    out: &mut [Dd],
    adj: &mut [Dd],
) {
    let q = 2 * qp.n_robots;
    let mu = qp.urows.len();
    for r in 0..qp.m() {
        let d = (state.z[r] * state.inv_s[r]).min(MAX_SCALING);
        let t = (state.rc[r] + state.z[r] * state.rp[r]) * state.inv_s[r];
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
}

/// The position-space terms back onto the inputs: step `k`'s input moves
/// every position from `k` on, so it collects `dt ·` the suffix sum.
fn add_adjoint_through_positions(out: &mut [Dd], adj: &[Dd], q: usize, h: usize, dt: f64) {
    for e in 0..q {
        let mut acc = Dd::default();
        for k in (0..h).rev() {
            acc = acc.add_dd(adj[k * q + e]);
            out[k * q + e] = out[k * q + e].add_prod(dt, acc.0).add_prod(dt, acc.1);
        }
    }
}

/// `out − r_d − (effort + rate) dx`, the rate's band coupling each step to
/// its neighbours, rounded to f64.
fn effort_and_rate_residual(
    state: &State,
    st: &Structured,
    out: &[Dd],
    dx: &[f64],
    q: usize,
    h: usize,
) -> Vec<f64> {
    let rate = 2.0 * st.w_rate;
    (0..out.len())
        .map(|j| {
            let k = j / q;
            let e = 2.0 * st.w_u + rate + if k + 1 < h { rate } else { 0.0 };
            let mut v = out[j].add(-state.rd[j]).add_prod(-e, dx[j]);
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
    seed: u64,
    log_max: f64,
    active: f64,
) -> [Vec<f64>; 3] {
    let mut out: [Vec<f64>; 3] = Default::default();
    for banded in [false, true] {
        let qp = structured_data(st, nr, h, banded);
        let mut ws = KktWorkspace::new(nr, h);
        let mut r = ChaCha8Rng::seed_from_u64(seed);
        let mut state = random_state(&qp, &mut r, log_max, active);
        let mut kkt = CondensedKkt {
            ws: &mut ws,
            qp: &qp,
        };
        kkt.factor(&state.scaling()).expect("positive definite");
        assert_eq!(kkt.ws.banded, banded);
        let dx = state.direction(&mut kkt);
        if !banded {
            let res = reference_residual(&state, &qp, st, &dx);
            state.rd.iter_mut().zip(&res).for_each(|(r, v)| *r = -v);
            state.rp.iter_mut().for_each(|v| *v = 0.0);
            state.rc.iter_mut().for_each(|v| *v = 0.0);
            let refine = state.direction(&mut kkt);
            out[2] = dx.iter().zip(&refine).map(|(a, b)| a + b).collect();
        }
        out[banded as usize] = dx;
    }
    out
}

#[test]
fn banded_newton_direction_equals_the_dense_one() {
    let mut rng = ChaCha8Rng::seed_from_u64(21);
    let poly = polygon(8);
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
            let [dense, banded, _] = directions(&st, nr, h, rng.random(), log_max, active);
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
    let poly = polygon(8);
    let (mut worst_banded, mut worst_dense) = (0.0f64, 0.0f64);
    for (nr, h, rows, log_max) in [(2, 20, 40, 8.0), (2, 20, 60, 10.0), (3, 10, 30, 10.0)] {
        for _ in 0..50 {
            let st = structured_qp(&mut rng, nr, h, &poly, rows, 10.0);
            let [dense, banded, reference] = directions(&st, nr, h, rng.random(), log_max, 0.1);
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
    let poly = polygon(8);
    for (nr, h, rows, scale) in [(2, 20, 40, 1.0), (2, 20, 60, 50.0), (3, 10, 30, 5.0)] {
        for _ in 0..4 {
            let st = structured_qp(&mut rng, nr, h, &poly, rows, scale);
            let mut out = Vec::new();
            for banded in [false, true] {
                let qp = structured_data(&st, nr, h, banded);
                let mut solver = DenseQp::new(nr, h, qp.m());
                let it = solver.solve(&qp).expect("feasible QP solves");
                out.push((solver.ipm.x.clone(), it));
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
    let poly = polygon(8);
    for (nr, h) in [(2, 20), (3, 7), (1, 5)] {
        let st = structured_qp(&mut rng, nr, h, &poly, 3, 10.0);
        let n = 2 * nr * h;
        let x: Vec<f64> = (0..n).map(|_| rng.random_range(-1.0..1.0)).collect();
        let (mut a, mut b) = (vec![0.0; n], vec![0.0; n]);
        let (mut t1, mut t2) = (vec![0.0; n], vec![0.0; n]);
        hess_mul(
            &structured_data(&st, nr, h, true),
            &x,
            &mut a,
            &mut t1,
            &mut t2,
        );
        hess_mul(
            &structured_data(&st, nr, h, false),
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
    let poly = polygon(8);
    let (nr, h) = (2, 4);
    let mut o = random_qp(&mut rng, nr, h, &poly, 0);
    // Speed facets demand a·u ≤ −1 for opposite normals: impossible.
    o.urow_c.iter_mut().for_each(|c| *c = 1.0);
    let qp = data(&o, nr, h);
    let mut solver = DenseQp::new(nr, h, qp.m());
    assert!(solver.solve(&qp).is_err());
}

/// A random QP of `random_qp`'s shape whose rows all hold at a random
/// `x0` (‖x0‖∞ ≤ 0.3) with slack up to 0.2, many of them violated at
/// x = 0: feasible, with the solution away from the start.
fn feasible_qp_away_from_zero(rng: &mut ChaCha8Rng, nr: usize, h: usize, poly: &[Vec2]) -> Owned {
    let n = 2 * nr * h;
    let mut o = random_qp(rng, nr, h, poly, 3 * h);
    let x0: Vec<f64> = (0..n).map(|_| rng.random_range(-0.3..0.3)).collect();
    let m = o.urows.len() + o.rows.len();
    let (mut ax, mut pos) = (vec![0.0; m], vec![0.0; n]);
    a_mul(&data(&o, nr, h), &x0, &mut ax, &mut pos);
    let mu = o.urows.len();
    for (r, a) in ax.iter().enumerate() {
        // A x0 ≤ −c with slack: c = −A x0 − slack.
        let c = -a - rng.random_range(0.0..0.2);
        if r < mu {
            o.urow_c[r] = c;
        } else {
            o.row_c[r - mu] = c;
        }
    }
    o
}

#[test]
fn infeasible_qps_are_certified_before_the_iteration_cap() {
    let poly = polygon(8);
    let (nr, h) = (2, 6);
    for seed in 0..20 {
        let mut rng = ChaCha8Rng::seed_from_u64(100 + seed);
        let mut o = feasible_qp_away_from_zero(&mut rng, nr, h, &poly);
        // Two position rows that cannot both hold: a·p ≤ −c and
        // −a·p ≤ −c' with c + c' > 0 (a gap of 0.05 between them).
        let q = 2 * nr;
        o.rows.push(RowId {
            o: 90,
            k: 2,
            part: 0,
        });
        o.rows.push(RowId {
            o: 91,
            k: 2,
            part: 0,
        });
        let coef: Vec<f64> = (0..q).map(|_| rng.random_range(-1.0..1.0)).collect();
        o.row_coef.extend_from_slice(&coef);
        o.row_coef.extend(coef.iter().map(|c| -c));
        o.row_c.push(0.1);
        o.row_c.push(-0.05);
        let qp = data(&o, nr, h);
        let mut solver = DenseQp::new(nr, h, qp.m());
        solver.ipm.step_bound = 10.0;
        match solver.solve(&qp) {
            Err((QpError::Infeasible, it)) => {
                assert!(
                    (it as usize) < solver.ipm.max_iterations,
                    "seed {seed}: {it} iterations"
                )
            }
            other => panic!("seed {seed}: {other:?}"),
        }
        // Without a bound there is no certificate: the cap or divergence.
        let mut plain = DenseQp::new(nr, h, qp.m());
        assert!(matches!(
            plain.solve(&qp),
            Err((QpError::MaxIterations | QpError::Diverged, _))
        ));
    }
}

#[test]
fn feasible_qps_are_never_certified_infeasible() {
    let poly = polygon(8);
    for seed in 0..100 {
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let (nr, h) = (1 + (seed as usize % 3), 4 + (seed as usize % 5));
        let o = feasible_qp_away_from_zero(&mut rng, nr, h, &poly);
        let qp = data(&o, nr, h);
        let mut free = DenseQp::new(nr, h, qp.m());
        let it_free = free
            .solve(&qp)
            .unwrap_or_else(|e| panic!("seed {seed}: {e:?}"));
        // The tightest bound that is still true: the solution's own norm.
        let mut bounded = DenseQp::new(nr, h, qp.m());
        bounded.ipm.step_bound = inf_norm(&free.ipm.x);
        let it = bounded
            .solve(&qp)
            .unwrap_or_else(|e| panic!("seed {seed}: {e:?}"));
        assert_eq!(it, it_free, "seed {seed}");
        assert_eq!(bounded.ipm.x, free.ipm.x, "seed {seed}");
    }
}

#[test]
fn rows_held_at_the_scaling_cap_still_converge() {
    // A strong pull into the rows (the gradient ×100): multipliers in
    // the thousands, so the active rows' z/s passes MAX_SCALING before the
    // gap closes, as the person's rows do in the product's subproblems.
    let poly = polygon(8);
    let mut iterations = Vec::new();
    for seed in 0..100 {
        let mut rng = ChaCha8Rng::seed_from_u64(700 + seed);
        let (nr, h) = (2, 6);
        let mut o = feasible_qp_away_from_zero(&mut rng, nr, h, &poly);
        o.gradient.iter_mut().for_each(|g| *g *= 100.0);
        let qp = data(&o, nr, h);
        let mut solver = DenseQp::new(nr, h, qp.m());
        match solver.solve(&qp) {
            Ok(it) => iterations.push(it),
            Err(e) => eprintln!("seed {seed}: {e:?}"),
        }
    }
    // 100 of 100 within 24 iterations on this build. With the capped
    // rows' direction taken from z/s while K held them at the cap, the
    // residuals drifted unseen and 18 of the 100 ran into the cap of 50.
    assert_eq!(iterations.len(), 100, "{} of 100 solved", iterations.len());
    assert!(iterations.iter().all(|&it| it <= 30), "{iterations:?}");
}
