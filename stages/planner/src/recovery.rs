//! Recovery plans, driven when the SQP's plan is rejected: braking at
//! `a_max`, backing off from a person walking at the team, and a rigid
//! escape from obstacles that leave no feasible plan. `Planner::plan`
//! compares them with the rejected plan by their constraint violation.

use crate::linearisation::{part_value, Linearisation};
use crate::problem::{var, Problem};
use tandem_map::Vec2;

/// Back-off plan: every robot's velocity moves from its last one towards
/// `target` by at most `a` m/s² (a person walking at the team: `target`
/// backs the team off as fast as they approach). Fills `u[k*N + i]`.
pub fn back_off_plan(
    u_prev: &[Vec2],
    target: Vec2,
    a: f64,
    dt: f64,
    horizon: usize,
    u: &mut [Vec2],
) {
    let n = u_prev.len();
    let dv = a * dt;
    for i in 0..n {
        let mut v = if u_prev[i].iter().all(|c| c.is_finite()) {
            u_prev[i]
        } else {
            Vec2::zeros()
        };
        for k in 0..horizon {
            let d = target - v;
            v = if d.norm() > dv {
                v + d * (dv / d.norm())
            } else {
                target
            };
            u[k * n + i] = v;
        }
    }
}

/// Braking plan: every robot decelerates at `a_max` along its last
/// velocity until it stands. Fills `u[k*N + i]` for the whole horizon.
pub fn braking_plan(u_prev: &[Vec2], a_max: f64, dt: f64, horizon: usize, u: &mut [Vec2]) {
    let n = u_prev.len();
    let dv = a_max * dt;
    for i in 0..n {
        let mut v = if u_prev[i].iter().all(|c| c.is_finite()) {
            u_prev[i]
        } else {
            Vec2::zeros()
        };
        for k in 0..horizon {
            let speed = v.norm();
            v = if speed > dv {
                v * ((speed - dv) / speed)
            } else {
                Vec2::zeros()
            };
            u[k * n + i] = v;
        }
    }
}

/// A rigid escape manoeuvre for when no feasible plan exists (a moving
/// obstacle driving into the formation, an obstacle that appeared on
/// it): at every step each robot accelerates (at most `a_max`, up to
/// `v_max`, both shrunk by `inscribed` to stay inside the polygon
/// facets) towards `v_max` along the sum of the outward normals of the
/// candidate obstacles whose footprint clearance at that step is under
/// `band` metres, each weighted by how far inside the band it is. With
/// nothing within the band it brakes. Writes the plan into `u` (SQP
/// layout) and its positions into `lin.pos`; the candidates are the last
/// solve's (`lin.candidates`). Allocates nothing.
pub fn escape_plan(
    lin: &mut Linearisation,
    prob: &Problem,
    band: f64,
    inscribed: f64,
    u: &mut [f64],
) {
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
                (lin.pos[(k - 1) * n + i], Vec2::new(u[j], u[j + 1]))
            };
            lin.pos[k * n + i] = p + v * prob.dt;
        }
        let mut away = Vec2::zeros();
        for &o in &lin.candidates {
            if let Some((c, ga, gb)) = part_value(prob, &lin.pos, o, k, 0) {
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
                (lin.pos[(k - 1) * n + i], Vec2::new(u[jm], u[jm + 1]))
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
            lin.pos[k * n + i] = p + v * prob.dt;
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn back_off_ramps_at_a_towards_the_target_and_holds_it() {
        let up = [Vec2::new(0.6, 0.0), Vec2::new(0.6, 0.1)];
        let target = Vec2::new(-0.5, 0.0);
        let mut u = vec![Vec2::zeros(); 2 * 20];
        back_off_plan(&up, target, 1.0, 0.1, 20, &mut u);
        assert!((u[0] - Vec2::new(0.5, 0.0)).norm() < 1e-12);
        for i in 0..2 {
            let mut prev = up[i];
            for k in 0..20 {
                assert!((u[k * 2 + i] - prev).norm() <= 0.1 + 1e-12);
                prev = u[k * 2 + i];
            }
            assert!((prev - target).norm() < 1e-12);
        }
    }

    #[test]
    fn braking_decelerates_at_a_max_to_zero() {
        let up = [Vec2::new(0.8, 0.0), Vec2::new(0.0, -0.25)];
        let mut u = vec![Vec2::zeros(); 2 * 10];
        braking_plan(&up, 1.0, 0.1, 10, &mut u);
        assert!((u[0].x - 0.7).abs() < 1e-12);
        assert!((u[2].x - 0.6).abs() < 1e-12);
        assert!((u[1].y + 0.15).abs() < 1e-12);
        assert_eq!(u[2 * 3 + 1], Vec2::zeros());
        assert_eq!(u[2 * 9], Vec2::zeros());
        let mut u = vec![Vec2::zeros(); 2];
        braking_plan(&[Vec2::new(f64::NAN, 0.0)], 1.0, 0.1, 2, &mut u);
        assert!(u.iter().all(|v| v.x.is_finite() && v.y.is_finite()));
    }
}
