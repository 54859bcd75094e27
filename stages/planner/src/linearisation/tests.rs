//! The linearisation's tests: hinge and PSD projections, row curvature,
//! gradient and Hessian against finite differences and the dense matrix.

use super::curvature::part_hessian;
use super::*;
use crate::problem::{CostWeights, Obstacle};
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
    // the gradient is exact everywhere. The Hessian holds the closest
    // point's body coordinates, so it is exact where they are clamped:
    // beside a bar's ends, beside a table's corners (second cloud). The
    // same for the bar (half depth 0) and a table of its length.
    for half_depth in [0.0, 1.0 / 3.0] {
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
        let eval = |x: &[f64; 4], particles: &[[f32; 2]]| {
            risk_derivatives(
                Vec2::new(x[0], x[1]),
                Vec2::new(x[2], x[3]),
                half_depth,
                particles,
                1.0,
                0.05,
            )
        };
        let r = eval(&x0, &particles);
        assert!(r.value > 0.0);
        let h = 1e-6;
        for j in 0..4 {
            let (mut xp, mut xm) = (x0, x0);
            xp[j] += h;
            xm[j] -= h;
            let (rp, rm) = (eval(&xp, &particles), eval(&xm, &particles));
            let fd = (rp.value - rm.value) / (2.0 * h);
            let g = [r.grad_a.x, r.grad_a.y, r.grad_b.x, r.grad_b.y][j];
            assert!(
                (fd - g).abs() < 1e-5 * (1.0 + g.abs()),
                "half depth {half_depth}, grad {j}: {g} vs {fd}"
            );
        }
        // Beyond the ends (and, for the table, beyond its sides too).
        let side = if half_depth > 0.0 { 0.8 } else { 0.0 };
        let ends: Vec<[f32; 2]> = particles
            .iter()
            .map(|p| {
                [
                    if side > 0.0 {
                        p[0].signum() * (side + p[0].abs() * 0.1)
                    } else {
                        p[0] * 0.5
                    },
                    p[1].signum() * (1.5 + p[1].abs() * 0.3),
                ]
            })
            .collect();
        let r = eval(&x0, &ends);
        assert!(r.value > 0.0, "half depth {half_depth}");
        for j in 0..4 {
            let (mut xp, mut xm) = (x0, x0);
            xp[j] += h;
            xm[j] -= h;
            let (rp, rm) = (eval(&xp, &ends), eval(&xm, &ends));
            let gp = [rp.grad_a.x, rp.grad_a.y, rp.grad_b.x, rp.grad_b.y];
            let gm = [rm.grad_a.x, rm.grad_a.y, rm.grad_b.x, rm.grad_b.y];
            for i in 0..4 {
                let fd = (gp[i] - gm[i]) / (2.0 * h);
                let an = r.hessian[i * 4 + j];
                assert!(
                    (fd - an).abs() < 1e-3 * (1.0 + an.abs()),
                    "half depth {half_depth}, hessian ({i}, {j}): {an} vs {fd}"
                );
            }
        }
        // The value is the derivatives' value.
        let v = risk_value(a, b, half_depth, &particles, 1.0, 0.05);
        assert!((v - eval(&x0, &particles).value).abs() < 1e-9);
    }
    // a == b is the centre form of the paper.
    let c = Vec2::new(0.1, 0.2);
    let particles = [[0.3f32, 0.1], [0.9, -0.2]];
    let at_c = risk_derivatives(c, c, 0.0, &particles, 1.0, 0.05).value;
    assert!((risk_value(c, c, 0.0, &particles, 1.0, 0.05) - at_c).abs() < 1e-9);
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
