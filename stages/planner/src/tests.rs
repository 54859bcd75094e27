//! Planner behaviour tests (issue 4 "must show"): solver agreement,
//! constraint satisfaction, closed-loop obstacle passing, emergent caution,
//! narrow gap, boxed-in failure path, JSON round trip, warm start, modes.

use super::*;
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, Normal};
use std::time::Instant;

const H: usize = 20;

/// An owned scene a test steps in closed loop.
struct Scene {
    t: f64,
    positions: Vec<Vec2>,
    u_prev: Vec<Vec2>,
    human: Vec2,
    human_vel: Vec2,
    /// Particle spread: σ(k) = sigma0 + sigma_growth · (k+1).
    sigma0: f64,
    sigma_growth: f64,
    m: usize,
    tube: Vec<[f32; 2]>,
    mean: Vec<[f32; 2]>,
    obstacles: Vec<Obstacle>,
    map: Map,
    mode: Mode,
    rng: ChaCha8Rng,
}

impl Scene {
    /// Two robots with the bar across the +x direction, centred at `com`.
    fn new(com: Vec2, human: Vec2, human_vel: Vec2, seed: u64) -> Self {
        Self {
            t: 0.0,
            positions: vec![com - Vec2::new(0.0, 0.6), com + Vec2::new(0.0, 0.6)],
            u_prev: vec![Vec2::zeros(); 2],
            human,
            human_vel,
            sigma0: 0.05,
            sigma_growth: 0.01,
            m: 128,
            tube: Vec::new(),
            mean: Vec::new(),
            obstacles: Vec::new(),
            map: Map::open([-50.0, -50.0], [50.0, 50.0]),
            mode: Mode::Follow,
            rng: ChaCha8Rng::seed_from_u64(seed),
        }
    }

    /// Forecast: constant velocity with Gaussian spread growing along the
    /// horizon (what the prediction stage's tube looks like in open space).
    fn forecast(&mut self) {
        let dt = 0.1;
        self.tube.clear();
        self.mean.clear();
        for k in 0..H {
            let c = self.human + self.human_vel * (dt * (k + 1) as f64);
            let sd = self.sigma0 + self.sigma_growth * (k + 1) as f64;
            let nrm = Normal::new(0.0, sd).unwrap();
            let mut sum = Vec2::zeros();
            for _ in 0..self.m {
                let p = c + Vec2::new(nrm.sample(&mut self.rng), nrm.sample(&mut self.rng));
                sum += p;
                self.tube.push([p.x as f32, p.y as f32]);
            }
            let mean = sum / self.m as f64;
            self.mean.push([mean.x as f32, mean.y as f32]);
        }
    }

    fn input(&self) -> PlanInput<'_> {
        PlanInput {
            t_sim: self.t,
            positions: &self.positions,
            velocities: &self.u_prev,
            u_prev: &self.u_prev,
            tube: &self.tube,
            m: self.m,
            mean: &self.mean,
            human_position: self.human,
            human_velocity: self.human_vel,
            obstacles: &self.obstacles,
            map: &self.map,
            mode: &self.mode,
            deadline: None,
        }
    }

    /// Plans and applies the first command for one model step.
    fn step(&mut self, planner: &mut Planner) -> PlanOutput {
        self.forecast();
        self.step_planned(planner)
    }

    /// As [`Scene::step`] with the current forecast.
    fn step_planned(&mut self, planner: &mut Planner) -> PlanOutput {
        let out = planner.plan(&self.input()).expect("valid input").clone();
        for i in 0..self.positions.len() {
            self.positions[i] += out.u0[i] * 0.1;
            self.u_prev[i] = out.u0[i];
        }
        self.t += 0.1;
        self.human += self.human_vel * 0.1;
        for o in &mut self.obstacles {
            let v = o.velocity();
            match o {
                Obstacle::Disc { center, .. } | Obstacle::Box { center, .. } => *center += v * 0.1,
            }
        }
        out
    }

    fn com(&self) -> Vec2 {
        (self.positions[0] + self.positions[1]) / 2.0
    }

    /// Smallest signed distance between the capsule now and any obstacle
    /// (input obstacles and map shapes).
    fn clearance(&self) -> f64 {
        let (a, b) = (self.positions[0], self.positions[1]);
        self.obstacles
            .iter()
            .cloned()
            .chain(self.map.obstacles.iter().map(Obstacle::from_shape))
            .map(|o| independent_smd(a, b, 0.3, &o, o.center_at(0.0)))
            .fold(f64::INFINITY, f64::min)
    }
}

/// Capsule–obstacle distance computed without the planner's smd code:
/// closed form for discs, parry directly for boxes.
fn independent_smd(a: Vec2, b: Vec2, r: f64, o: &Obstacle, c: Vec2) -> f64 {
    match o {
        Obstacle::Disc { radius, .. } => {
            let e = b - a;
            let t = ((c - a).dot(&e) / e.norm_squared().max(1e-18)).clamp(0.0, 1.0);
            (a + e * t - c).norm() - r - radius
        }
        Obstacle::Box {
            half_extents,
            angle,
            ..
        } => {
            use parry2d_f64::math::{Pose, Rotation, Vector};
            use parry2d_f64::shape::{Capsule, Cuboid};
            let cap = Capsule::new(Vector::new(a.x, a.y), Vector::new(b.x, b.y), r);
            let cub = Cuboid::new(Vector::new(half_extents.x, half_extents.y));
            let pose = Pose::from_parts(Vector::new(c.x, c.y), Rotation::new(*angle));
            parry2d_f64::query::contact(&Pose::IDENTITY, &cap, &pose, &cub, 100.0)
                .unwrap()
                .map_or(100.0, |c| c.dist)
        }
    }
}

/// A fixed instance: team behind a walking person, a static disc, a box and
/// a disc moving across, all within reach of the horizon.
fn fixed_instance(seed: u64, m: usize) -> Instance {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let nrm = Normal::new(0.0, 1.0).unwrap();
    let human = Vec2::new(2.0, 0.2);
    let hv = Vec2::new(0.9, 0.1);
    let particles = (0..H)
        .map(|k| {
            let c = human + hv * (0.1 * (k + 1) as f64);
            let sd = 0.1 + 0.03 * (k + 1) as f64;
            (0..m)
                .map(|_| {
                    [
                        c.x + sd * nrm.sample(&mut rng),
                        c.y + sd * nrm.sample(&mut rng),
                    ]
                })
                .collect()
        })
        .collect();
    let reference = (0..H)
        .map(|k| {
            let c = human + hv * (0.1 * (k + 1) as f64);
            [c.x - 1.5, c.y]
        })
        .collect();
    Instance {
        dt: 0.1,
        horizon: H,
        robot_radius: 0.3,
        half_depth: 0.0,
        v_max: 0.8,
        a_max: 1.0,
        positions: vec![[0.0, -0.6], [0.0, 0.6]],
        u_prev: vec![[0.5, 0.0], [0.5, 0.0]],
        reference,
        formation_offset: vec![[0.0, 1.2]; H],
        particles,
        obstacles: vec![
            Obstacle::Disc {
                center: Vec2::new(1.4, 1.25),
                radius: 0.3,
                velocity: Vec2::zeros(),
            },
            Obstacle::Box {
                center: Vec2::new(1.2, -1.4),
                half_extents: Vec2::new(0.6, 0.25),
                angle: 0.3,
                velocity: Vec2::zeros(),
            },
            Obstacle::Disc {
                center: Vec2::new(2.2, -2.5),
                radius: 0.25,
                velocity: Vec2::new(0.0, 0.6),
            },
        ],
        weights: InstanceWeights {
            w_u: 0.05,
            w_rate: 0.5,
            w_e: 1.0,
            w_f: 5.0,
            q_risk: 20.0,
            r_total: 1.0,
            hinge_eps: 0.05,
        },
        solution: None,
    }
}

/// Tolerances far below the production ones, for optimality comparisons.
/// The footprint risk's Hessian is projected onto the PSD cone where the
/// bar's rotation has negative curvature, so the SQP converges linearly
/// (about ×0.1 per iteration) in the last digits; 1e-7 is reached without
/// the interior point running into its own precision limit.
fn tight_config() -> Config {
    let mut cfg = Config::default();
    cfg.tolerances.kkt = 1e-7;
    cfg.tolerances.feasibility = 1e-8;
    cfg.tolerances.step = 1e-9;
    cfg.tolerances.predicted_reduction = 1e-14;
    cfg.tolerances.qp = 1e-9;
    cfg.sqp_max_iterations = 60;
    cfg
}

#[test]
fn sqp_optimum_matches_the_clarabel_subproblem_sqp() {
    let cfg = tight_config();
    for seed in [1, 2, 3] {
        let inst = fixed_instance(seed, 64);
        let dense = solve_instance(&cfg, &inst, QpBackend::Dense).unwrap();
        let clar = solve_instance(&cfg, &inst, QpBackend::Clarabel).unwrap();
        assert!(
            dense.status.converged && !dense.status.fallback_used,
            "{:?}",
            dense.status
        );
        assert!(clar.status.converged, "{:?}", clar.status);
        assert!(dense.status.active_rows > 0, "obstacles must be in play");
        let (a, b) = (dense.status.cost.total, clar.status.cost.total);
        let rel = (a - b).abs() / a.abs().max(1e-12);
        eprintln!(
            "seed {seed}: relative cost difference {rel:e}, SQP it {} / {}",
            dense.status.sqp_iterations, clar.status.sqp_iterations
        );
        assert!(
            rel < 1e-6,
            "seed {seed}: dense {a} vs clarabel {b} (rel {rel:e})"
        );
        assert!(dense.status.cost.risk > 0.0, "the risk term is active");
    }
}

/// Checks every constraint of `inst` at `u` (H × N × 2) to `tol`.
fn assert_feasible(inst: &Instance, u: &[Vec<[f64; 2]>], margin: f64, tol: f64) {
    let n = inst.n_robots();
    let mut pos: Vec<Vec2> = inst
        .positions
        .iter()
        .map(|p| Vec2::new(p[0], p[1]))
        .collect();
    let mut prev: Vec<Vec2> = inst.u_prev.iter().map(|p| Vec2::new(p[0], p[1])).collect();
    for k in 0..inst.horizon {
        for i in 0..n {
            let uk = Vec2::new(u[k][i][0], u[k][i][1]);
            assert!(
                uk.norm() <= inst.v_max + tol,
                "speed at k {k} robot {i}: {}",
                uk.norm()
            );
            let acc = (uk - prev[i]).norm();
            assert!(
                acc <= inst.a_max * inst.dt + tol,
                "accel at k {k} robot {i}: {acc}"
            );
            prev[i] = uk;
            pos[i] += uk * inst.dt;
        }
        let t = inst.dt * (k + 1) as f64;
        for o in &inst.obstacles {
            let d = independent_smd(pos[0], pos[n - 1], inst.robot_radius, o, o.center_at(t));
            assert!(d >= margin - tol, "obstacle {o:?} at k {k}: smd {d}");
        }
    }
}

#[test]
fn all_constraints_hold_at_the_solution_to_a_millimetre() {
    let cfg = Config::default();
    for seed in 10..16 {
        let mut inst = fixed_instance(seed, 128);
        // Vary the start so different constraints bind.
        inst.u_prev = vec![
            [
                0.8 * (seed as f64 * 0.7).cos(),
                0.8 * (seed as f64 * 0.7).sin()
            ];
            2
        ];
        let r = solve_instance(&cfg, &inst, QpBackend::Dense).unwrap();
        assert!(r.status.failure.is_none(), "seed {seed}: {:?}", r.status);
        assert!(r.status.max_violation <= 1e-3);
        assert_feasible(&inst, &r.solution.u, cfg.obstacle_margin_m, 1e-3);
    }
}

#[test]
fn every_kkt_factor_plans_the_same_pass_of_a_disc() {
    // A closed loop past a disc, once per factorisation of K_y: faer's
    // factorisations solve the same QPs as the band, so the plans agree to
    // rounding (the loop feeds each plan back as the next warm start).
    let run = |kind: crate::qp::KktFactor| {
        let cfg = Config {
            kkt_factor: kind,
            ..Config::default()
        };
        let mut planner = Planner::new(cfg, 2, H).unwrap();
        let mut scene = Scene::new(Vec2::new(0.0, 0.0), Vec2::new(40.0, 0.0), Vec2::zeros(), 3);
        scene.m = 16;
        scene.mode = Mode::Track {
            path: vec![Vec2::new(0.0, 0.0), Vec2::new(10.0, 0.0)],
        };
        scene.obstacles.push(Obstacle::Disc {
            center: Vec2::new(4.0, 0.8),
            radius: 0.4,
            velocity: Vec2::zeros(),
        });
        let mut qp_iterations = 0;
        for _ in 0..80 {
            let out = scene.step(&mut planner);
            assert!(out.status.failure.is_none(), "{kind:?}: {:?}", out.status);
            qp_iterations += out.status.qp_iterations;
        }
        (
            planner.kkt_factor_name(),
            scene.positions.clone(),
            qp_iterations,
        )
    };
    let (name, band, band_its) = run(crate::qp::KktFactor::Band);
    assert_eq!(name, "band");
    assert!(
        band[0].x > 4.0,
        "the band's team did not pass the disc: {band:?}"
    );
    for kind in [
        crate::qp::KktFactor::FaerDense,
        crate::qp::KktFactor::FaerSimplicial,
        crate::qp::KktFactor::FaerSupernodal,
    ] {
        let (name, faer, its) = run(kind);
        assert!(name.starts_with("faer"), "{kind:?} is factored by {name}");
        let gap = band
            .iter()
            .zip(&faer)
            .map(|(a, b)| (a - b).norm())
            .fold(0.0, f64::max);
        assert!(gap < 1e-6, "{name}: {gap} m from the band's team after 8 s");
        assert_eq!(its, band_its, "{name}: interior-point iterations");
    }
}

#[test]
fn formation_slows_and_passes_a_disc_obstacle_without_touching_it() {
    let cfg = Config::default();
    let mut planner = Planner::new(cfg.clone(), 2, H).unwrap();
    let mut scene = Scene::new(Vec2::new(0.0, 0.0), Vec2::new(40.0, 0.0), Vec2::zeros(), 1);
    scene.m = 16;
    scene.mode = Mode::Track {
        path: vec![Vec2::new(0.0, 0.0), Vec2::new(14.0, 0.0)],
    };
    // Slightly off the path so the formation has a side to pass on.
    scene.obstacles.push(Obstacle::Disc {
        center: Vec2::new(6.0, 0.8),
        radius: 0.4,
        velocity: Vec2::zeros(),
    });
    let mut min_clear = f64::INFINITY;
    let (mut cruise, mut near) = (0.0f64, f64::INFINITY);
    for _ in 0..260 {
        let out = scene.step(&mut planner);
        assert!(out.status.failure.is_none(), "{:?}", out.status);
        min_clear = min_clear.min(scene.clearance());
        let vx = (out.u0[0].x + out.u0[1].x) / 2.0;
        let x = scene.com().x;
        if (2.0..3.5).contains(&x) {
            cruise = cruise.max(vx);
        }
        if (4.5..6.0).contains(&x) {
            near = near.min(vx);
        }
    }
    assert!(min_clear >= 0.0, "capsule touched the disc: {min_clear}");
    assert!(scene.com().x > 9.0, "did not pass: com {:?}", scene.com());
    assert!(cruise > 0.5, "cruise {cruise}");
    assert!(
        near < 0.9 * cruise,
        "no slow-down: near {near} vs cruise {cruise}"
    );
}

#[test]
fn wider_particle_cloud_keeps_the_team_farther_from_the_person() {
    // Emergent caution (paper 2.3.2): same mean, wider cloud. The person
    // walks slowly enough (0.4 m/s) to be followed at `D_safe`, where the
    // risk term, not the follow distance, sets how close the team comes.
    let mean_distance = |sigma0: f64, growth: f64| {
        let mut planner = Planner::new(Config::default(), 2, H).unwrap();
        let mut scene = Scene::new(
            Vec2::new(0.0, 0.0),
            Vec2::new(1.6, 0.0),
            Vec2::new(0.4, 0.0),
            5,
        );
        scene.u_prev = vec![Vec2::new(0.4, 0.0); 2];
        scene.sigma0 = sigma0;
        scene.sigma_growth = growth;
        scene.m = 256;
        let mut total = 0.0;
        let steps = 40;
        for _ in 0..steps {
            scene.step(&mut planner);
            total += (scene.human - scene.com()).norm();
        }
        total / steps as f64
    };
    let narrow = mean_distance(0.05, 0.005);
    let wide = mean_distance(0.3, 0.03);
    assert!(
        wide > narrow + 0.1,
        "narrow {narrow:.3} m vs wide {wide:.3} m"
    );
}

#[test]
fn gap_narrower_than_the_formation_is_not_driven_through() {
    let mut planner = Planner::new(Config::default(), 2, H).unwrap();
    let mut scene = Scene::new(
        Vec2::new(0.0, 0.0),
        Vec2::new(1.5, 0.0),
        Vec2::new(0.7, 0.0),
        9,
    );
    scene.m = 64;
    // A wall at x = 4 with a 0.5 m gap: narrower than the capsule (0.6 m)
    // in any orientation. The person walks through it.
    let wall = |y0: f64, y1: f64| tandem_map::Shape::Box {
        center: Vec2::new(4.0, (y0 + y1) / 2.0),
        half_extents: Vec2::new(0.1, (y1 - y0) / 2.0),
        angle: 0.0,
    };
    scene.map.obstacles.push(wall(-20.0, -0.25));
    scene.map.obstacles.push(wall(0.25, 20.0));
    let mut failures = 0;
    for _ in 0..150 {
        let out = scene.step(&mut planner);
        failures += out.status.failure.is_some() as usize;
        assert!(
            scene.clearance() >= -1e-3,
            "capsule entered the wall: {}",
            scene.clearance()
        );
        for p in &scene.positions {
            assert!(
                p.x < 4.0 - 0.1 - 0.3 + 1e-3,
                "robot at {p:?} is through the gap"
            );
        }
    }
    assert!(scene.human.x > 8.0, "the person went through");
    assert!(
        scene.com().x > 2.5,
        "the team still followed up to the wall: {:?}",
        scene.com()
    );
    // Standing off a gap it cannot pass is a feasible plan, not a failure
    // (0 of 150 on this build).
    assert!(failures <= 3, "{failures} of 150 solves failed");
}

#[test]
fn boxed_in_formation_is_proven_infeasible_then_brakes_without_nan() {
    let mut planner = Planner::new(Config::default(), 2, H).unwrap();
    let mut scene = Scene::new(Vec2::new(0.0, 0.0), Vec2::new(3.0, 0.0), Vec2::zeros(), 3);
    scene.u_prev = vec![Vec2::new(0.8, 0.0); 2];
    // Walls tight around the formation; the front one 5 cm ahead of the
    // capsule while it drives at 0.8 m/s: braking needs 0.32 m.
    let b = |c: Vec2, h: Vec2| Obstacle::Box {
        center: c,
        half_extents: h,
        angle: 0.0,
        velocity: Vec2::zeros(),
    };
    scene.obstacles = vec![
        b(Vec2::new(0.35 + 0.1, 0.0), Vec2::new(0.1, 2.0)),
        b(Vec2::new(-0.45, 0.0), Vec2::new(0.1, 2.0)),
        b(Vec2::new(0.0, 1.0), Vec2::new(2.0, 0.05)),
        b(Vec2::new(0.0, -1.0), Vec2::new(2.0, 0.05)),
    ];
    scene.forecast();
    let out = planner.plan(&scene.input()).unwrap();
    let st = out.status;
    // The interior point's certificate proves the subproblem infeasible
    // (11 interior-point iterations over both attempts on this build),
    // so no attempt reaches the iteration cap or the Clarabel fallback.
    assert_eq!(st.failure, Some(Failure::QpFailed), "{st:?}");
    assert!(!st.fallback_used, "{st:?}");
    assert!(
        (st.qp_iterations as usize) < Config::default().qp_max_iterations,
        "{st:?}"
    );
    for (u0, up) in out.u0.iter().zip(&scene.u_prev) {
        assert!(u0.x.is_finite() && u0.y.is_finite());
        assert!(
            (u0 - Vec2::new(0.7, 0.0)).norm() < 1e-12,
            "braking at a_max: {u0:?} from {up:?}"
        );
    }
    assert!(out
        .u
        .iter()
        .chain(&out.com)
        .all(|v| v.x.is_finite() && v.y.is_finite()));
    assert!(
        out.u[(H - 1) * 2].norm() == 0.0,
        "the braking plan ends at rest"
    );
    assert!(st.cost.total.is_finite());
}

#[test]
fn instance_json_round_trip_and_reproducible_solve() {
    let mut planner = Planner::new(Config::default(), 2, H).unwrap();
    let mut scene = Scene::new(
        Vec2::new(0.0, 0.0),
        Vec2::new(1.8, 0.0),
        Vec2::new(0.8, 0.0),
        4,
    );
    scene.obstacles.push(Obstacle::Box {
        center: Vec2::new(1.5, 1.6),
        half_extents: Vec2::new(0.5, 0.3),
        angle: 0.2,
        velocity: Vec2::new(0.0, -0.2),
    });
    scene.forecast();
    planner.plan(&scene.input()).unwrap();
    let inst = planner.export_instance(&scene.tube, scene.m);
    assert_eq!(inst.particles.len(), H);
    assert_eq!(inst.particles[0].len(), scene.m);
    let text = inst.to_json();
    let back = Instance::from_json(&text).unwrap();
    assert_eq!(back, inst);
    // The schema's keys, exactly.
    let v: serde_json::Value = serde_json::from_str(&text).unwrap();
    let keys: Vec<&str> = v.as_object().unwrap().keys().map(|k| k.as_str()).collect();
    for k in [
        "dt",
        "horizon",
        "robot_radius",
        "v_max",
        "a_max",
        "positions",
        "u_prev",
        "reference",
        "formation_offset",
        "particles",
        "obstacles",
        "weights",
        "solution",
    ] {
        assert!(keys.contains(&k), "missing {k}");
    }
    assert_eq!(v["obstacles"][0]["shape"], "box");
    // Solve the loaded instance, store the solution, round trip again.
    let mut solved = back.clone();
    let r = planner.solve_instance(&back, QpBackend::Dense).unwrap();
    assert!(r.status.failure.is_none());
    solved.solution = Some(r.solution.clone());
    let again = Instance::from_json(&solved.to_json()).unwrap();
    assert_eq!(again.solution.as_ref().unwrap().u, r.solution.u);
    // Same instance, same answer.
    let r2 = planner.solve_instance(&again, QpBackend::Dense).unwrap();
    assert_eq!(r2.solution.u, r.solution.u);
    // Bad files are errors.
    assert!(Instance::from_json("{\"dt\": 0.1}").is_err());
    let mut broken = inst.clone();
    broken.reference.pop();
    assert!(matches!(
        Instance::from_json(&broken.to_json()),
        Err(InstanceError::Dimension { .. })
    ));
}

#[test]
fn warm_start_hands_over_to_a_replacement_planner() {
    let mut a = Planner::new(Config::default(), 2, H).unwrap();
    let mut scene = Scene::new(
        Vec2::new(0.0, 0.0),
        Vec2::new(1.6, 0.0),
        Vec2::new(0.4, 0.0),
        6,
    );
    for _ in 0..5 {
        scene.step(&mut a);
    }
    let ws = a.export_warm_start().unwrap();
    let ws: WarmStart = serde_json::from_str(&serde_json::to_string(&ws).unwrap()).unwrap();
    let mut b = Planner::new(Config::default(), 2, H).unwrap();
    b.import_warm_start(&ws).unwrap();
    scene.forecast();
    let oa = a.plan(&scene.input()).unwrap().clone();
    let ob = b.plan(&scene.input()).unwrap().clone();
    // The replacement has the plan but not the interior point's warm
    // multipliers (solver state, not handed over), so its first QP starts
    // cold: the same plan to the solver's accuracy, not bit for bit.
    let diff =
        oa.u.iter()
            .zip(&ob.u)
            .map(|(a, b)| (a - b).norm())
            .fold(0.0f64, f64::max);
    assert!(diff < 1e-6, "commands differ by {diff:e} m/s");
    assert!(oa.status.converged && ob.status.converged);
    assert_eq!(oa.status.sqp_iterations, ob.status.sqp_iterations);
    let bad = WarmStart {
        horizon: 10,
        ..ws.clone()
    };
    assert!(b.import_warm_start(&bad).is_err());
}

#[test]
fn the_last_solves_multipliers_start_the_next_qp_and_cold_solves_ignore_them() {
    // Planner `a` runs the closed loop past a disc and keeps its
    // multipliers between cycles; every cycle a fresh planner `b` gets a's
    // warm start (the plan only), so it solves the same problem with its
    // first QP started cold.
    let cfg = Config::default();
    let mut a = Planner::new(cfg.clone(), 2, H).unwrap();
    let mut scene = Scene::new(Vec2::new(0.0, 0.0), Vec2::new(40.0, 0.0), Vec2::zeros(), 3);
    scene.m = 16;
    scene.mode = Mode::Track {
        path: vec![Vec2::new(0.0, 0.0), Vec2::new(14.0, 0.0)],
    };
    scene.obstacles.push(Obstacle::Disc {
        center: Vec2::new(3.0, 0.8),
        radius: 0.4,
        velocity: Vec2::zeros(),
    });
    let (mut qp_a, mut qp_b, mut worst, mut worst_cost) = (0u32, 0u32, 0.0f64, 0.0f64);
    for _ in 0..60 {
        scene.forecast();
        let mut b = Planner::new(cfg.clone(), 2, H).unwrap();
        if let Some(ws) = a.export_warm_start() {
            b.import_warm_start(&ws).unwrap();
        }
        let ob = b.plan(&scene.input()).unwrap().clone();
        let oa = scene.step_planned(&mut a);
        assert!(oa.status.converged && ob.status.converged);
        qp_a += oa.status.qp_iterations;
        qp_b += ob.status.qp_iterations;
        for (u, v) in oa.u.iter().zip(&ob.u) {
            worst = worst.max((u - v).norm());
        }
        let (ca, cb) = (oa.status.cost.total, ob.status.cost.total);
        worst_cost = worst_cost.max((ca - cb).abs() / ca.abs().max(1.0));
    }
    eprintln!(
        "QP iterations: warm multipliers {qp_a}, cold {qp_b}; plans differ by {worst:e} m/s, \
         cost by {worst_cost:e} (relative)"
    );
    // Both stop within the SQP's tolerances of the same optimum.
    assert!(worst < 1e-3, "plans differ by {worst:e} m/s");
    assert!(worst_cost < 1e-6, "costs differ by {worst_cost:e}");
    assert!(qp_a * 10 < qp_b * 9, "warm {qp_a} vs cold {qp_b}");
    // A cold solve (an instance's re-solve) does not depend on history.
    let inst = a.export_instance(&scene.tube, scene.m);
    let after_loop = a.solve_instance(&inst, QpBackend::Dense).unwrap();
    let fresh = solve_instance(&cfg, &inst, QpBackend::Dense).unwrap();
    assert_eq!(after_loop.solution.u, fresh.solution.u);
}

#[test]
fn warm_started_closed_loop_converges_in_few_iterations() {
    let mut planner = Planner::new(Config::default(), 2, H).unwrap();
    let mut scene = Scene::new(
        Vec2::new(0.0, 0.0),
        Vec2::new(1.6, 0.0),
        Vec2::new(0.8, 0.0),
        8,
    );
    scene.obstacles.push(Obstacle::Disc {
        center: Vec2::new(4.0, 1.6),
        radius: 0.4,
        velocity: Vec2::zeros(),
    });
    let (mut converged, mut iters) = (0, 0);
    let cycles = 60;
    for _ in 0..cycles {
        let out = scene.step(&mut planner);
        converged += out.status.converged as u32;
        iters += out.status.sqp_iterations;
        assert!(out.status.failure.is_none());
    }
    assert!(
        converged >= cycles * 95 / 100,
        "converged {converged}/{cycles}"
    );
    assert!(
        (iters as f64 / cycles as f64) < 6.0,
        "mean iterations {}",
        iters as f64 / cycles as f64
    );
}

#[test]
fn bad_input_is_an_error_not_a_panic() {
    let mut planner = Planner::new(Config::default(), 2, H).unwrap();
    let mut scene = Scene::new(
        Vec2::new(0.0, 0.0),
        Vec2::new(1.6, 0.0),
        Vec2::new(0.8, 0.0),
        2,
    );
    scene.forecast();
    scene.positions[1].x = f64::NAN;
    assert!(matches!(
        planner.plan(&scene.input()),
        Err(PlanError::NotFinite("positions"))
    ));
    scene.positions[1].x = 0.0;
    scene.tube.pop();
    assert!(matches!(
        planner.plan(&scene.input()),
        Err(PlanError::Dimension { .. })
    ));
    scene.forecast();
    scene.tube[3][0] = f32::INFINITY;
    assert!(planner.plan(&scene.input()).is_err());
    assert!(Planner::new(Config::default(), 0, H).is_err());
    let mut cfg = Config::default();
    cfg.v_max_mps = -1.0;
    assert!(matches!(Planner::new(cfg, 2, H), Err(PlanError::Config(_))));
}

#[test]
fn wait_mode_rendezvous_stops_short_of_the_person() {
    let mut planner = Planner::new(Config::default(), 2, H).unwrap();
    let mut scene = Scene::new(Vec2::new(0.0, 0.0), Vec2::new(5.0, 0.0), Vec2::zeros(), 12);
    scene.mode = Mode::Wait {
        target: Vec2::new(5.0, 0.0),
    };
    for _ in 0..120 {
        let out = scene.step(&mut planner);
        assert!(out.status.failure.is_none());
    }
    let d = (scene.com() - scene.human).norm();
    // Rendezvous at D_safe = 1.5 m; the risk term (R_total = 1 m) keeps it
    // from closing further.
    assert!((1.2..1.8).contains(&d), "stopped at {d} m");
    assert!(scene.u_prev.iter().all(|u| u.norm() < 0.05));
}

#[test]
fn lead_mode_progresses_along_the_path_with_the_person_following() {
    let mut planner = Planner::new(Config::default(), 2, H).unwrap();
    let mut scene = Scene::new(
        Vec2::new(0.0, 0.0),
        Vec2::new(-1.6, 0.0),
        Vec2::new(0.5, 0.0),
        13,
    );
    scene.mode = Mode::Lead {
        path: vec![
            Vec2::new(0.0, 0.0),
            Vec2::new(4.0, 0.0),
            Vec2::new(4.0, 6.0),
        ],
    };
    for _ in 0..80 {
        scene.step(&mut planner);
    }
    assert!(scene.com().x > 3.0, "{:?}", scene.com());
    assert!(
        (scene.com() - scene.human).norm() >= 1.0 - 0.1,
        "kept the risk distance"
    );
}

#[test]
fn baseline_keeps_the_hard_distance_from_the_constant_velocity_prediction() {
    let cfg = Config {
        controller: Controller::Baseline,
        ..Config::default()
    };
    let mut planner = Planner::new(cfg, 2, H).unwrap();
    let mut scene = Scene::new(
        Vec2::new(0.0, 0.0),
        Vec2::new(1.3, 0.0),
        Vec2::new(0.3, 0.0),
        14,
    );
    scene.u_prev = vec![Vec2::new(0.6, 0.0); 2];
    scene.forecast();
    let out = planner.plan(&scene.input()).unwrap();
    assert!(out.status.failure.is_none(), "{:?}", out.status);
    assert_eq!(out.status.cost.risk, 0.0);
    for k in 0..H {
        let cv = scene.human + scene.human_vel * (0.1 * (k + 1) as f64);
        assert!(
            (out.com[k] - cv).norm() >= 1.0 - 1e-3,
            "k {k}: {}",
            (out.com[k] - cv).norm()
        );
    }
}

/// Counts the heap allocations of the calling thread (tests run in
/// parallel threads, so a global count would see the others).
#[global_allocator]
static GLOBAL: tandem_testkit::alloc::Counting = tandem_testkit::alloc::Counting;
use tandem_testkit::alloc as alloc_count;

#[test]
fn plan_allocates_nothing_once_warm() {
    let before_new = alloc_count::count();
    let mut planner = Planner::new(Config::default(), 2, H).unwrap();
    assert!(
        alloc_count::count() > before_new,
        "the counter sees construction"
    );
    let mut scene = Scene::new(
        Vec2::new(0.0, 0.0),
        Vec2::new(1.6, 0.0),
        Vec2::new(0.8, 0.0),
        21,
    );
    scene.obstacles.push(Obstacle::Disc {
        center: Vec2::new(3.0, 1.7),
        radius: 0.4,
        velocity: Vec2::zeros(),
    });
    scene.obstacles.push(Obstacle::Box {
        center: Vec2::new(4.0, -1.8),
        half_extents: Vec2::new(0.5, 0.3),
        angle: 0.3,
        velocity: Vec2::new(0.0, 0.1),
    });
    scene.map.obstacles.push(tandem_map::Shape::Disc {
        center: Vec2::new(6.0, 2.0),
        radius: 0.5,
    });
    for _ in 0..10 {
        scene.step(&mut planner);
    }
    let mut allocations = 0;
    let mut fallbacks = 0;
    for _ in 0..30 {
        scene.forecast();
        let before = alloc_count::count();
        let out = planner.plan(&scene.input()).unwrap();
        allocations += alloc_count::count() - before;
        fallbacks += out.status.fallback_used as u32;
        let u0 = out.u0.clone();
        for (p, u) in scene.positions.iter_mut().zip(&u0) {
            *p += u * 0.1;
        }
        scene.u_prev.copy_from_slice(&u0);
        scene.human += scene.human_vel * 0.1;
        scene.t += 0.1;
    }
    assert_eq!(fallbacks, 0, "the Clarabel fallback allocates by design");
    assert_eq!(
        allocations, 0,
        "plan() allocated {allocations} times in 30 warm cycles"
    );
}

#[test]
fn three_robots_hold_the_bar_and_follow() {
    let mut planner = Planner::new(Config::default(), 3, H).unwrap();
    let mut scene = Scene::new(
        Vec2::new(0.0, 0.0),
        Vec2::new(1.6, 0.0),
        Vec2::new(0.6, 0.0),
        22,
    );
    scene.positions = vec![
        Vec2::new(0.0, -0.6),
        Vec2::new(0.0, 0.0),
        Vec2::new(0.0, 0.6),
    ];
    scene.u_prev = vec![Vec2::zeros(); 3];
    for _ in 0..60 {
        let out = scene.step(&mut planner);
        assert!(out.status.failure.is_none(), "{:?}", out.status);
        assert_eq!(out.u0.len(), 3);
    }
    let p = &scene.positions;
    // The middle robot stays midway, the bar keeps its length.
    assert!((p[1] - (p[0] + p[2]) / 2.0).norm() < 0.05, "{p:?}");
    assert!(((p[2] - p[0]).norm() - 1.2).abs() < 0.05, "{p:?}");
    // It followed: the person walked 3.6 m.
    assert!(scene.com().x > 2.5 && (scene.human - scene.com()).norm() < 2.2);
}

/// A disc (radius 1 m) drives at 0.8 m/s straight at a formation standing
/// still 0.4 m from it, with the person 6 m behind: braking would leave
/// the team in its path; the planner backs it away, and in closed loop the
/// capsule never touches the disc.
#[test]
fn a_disc_driving_at_the_standing_formation_is_fled_not_braked_for() {
    let mut planner = Planner::new(Config::default(), 2, H).unwrap();
    let mut scene = Scene::new(Vec2::new(0.0, 0.0), Vec2::new(-6.0, 0.0), Vec2::zeros(), 7);
    // 0.4 m from the robots and closing at 0.8 m/s: the robots, at rest
    // and limited to 1 m/s², keep 8 cm at best by fleeing at once.
    scene.obstacles = vec![Obstacle::Disc {
        center: Vec2::new(1.7, 0.0),
        radius: 1.0,
        velocity: Vec2::new(-0.8, 0.0),
    }];
    let mut min_clearance = f64::INFINITY;
    let mut recoveries = 0;
    for _ in 0..60 {
        let out = scene.step(&mut planner);
        assert!(out.u0.iter().all(|u| u.x.is_finite() && u.y.is_finite()));
        recoveries += out.status.recovery as usize;
        min_clearance = min_clearance.min(scene.clearance());
    }
    assert!(
        min_clearance > 0.0,
        "the capsule touched the disc: clearance {min_clearance} m"
    );
    // 6 s at 0.8 m/s: the disc came 4.8 m, the formation gave way.
    assert!(
        scene.com().x < -0.5 || scene.com().y.abs() > 0.5,
        "the formation stayed in the disc's path at {}",
        scene.com()
    );
    // The SQP keeps this one feasible by itself (no recovery needed); the
    // margin test below goes through the recovery path.
    let _ = recoveries;
}

/// A formation that starts 1.5 cm inside its 2 cm obstacle margin of a wall
/// (at 1 m/s² the first step moves it 1 cm, so the solve is infeasible) moves out
/// instead of braking there for ever, and plans feasibly again.
#[test]
fn a_formation_starting_inside_its_margin_moves_out_and_recovers() {
    let cfg = Config::default();
    let margin = cfg.obstacle_margin_m;
    let mut planner = Planner::new(cfg, 2, H).unwrap();
    // Person ahead (+x) beside the wall's end, so following pulls along it.
    let mut scene = Scene::new(Vec2::new(0.0, 0.0), Vec2::new(3.0, -2.0), Vec2::zeros(), 8);
    // Wall face 5 mm from the robot discs.
    let face = 0.3 + margin - 0.015;
    scene.obstacles = vec![Obstacle::Box {
        center: Vec2::new(face + 0.5, 0.0),
        half_extents: Vec2::new(0.5, 3.0),
        angle: 0.0,
        velocity: Vec2::zeros(),
    }];
    let first = scene.step(&mut planner);
    assert!(first.status.failed(), "{:?}", first.status);
    assert!(first.status.recovery, "{:?}", first.status);
    assert!(
        first.u0.iter().any(|u| u.norm() > 1e-6),
        "the formation brakes where it stands"
    );
    let mut feasible_again = false;
    for _ in 0..20 {
        let out = scene.step(&mut planner);
        feasible_again |= !out.status.failed();
        assert!(scene.clearance() > 0.0, "contact: {}", scene.clearance());
    }
    assert!(feasible_again, "never planned feasibly again");
    assert!(scene.clearance() >= margin - 1e-3, "{}", scene.clearance());
}

/// The person walks at the standing formation along its bar's axis (they
/// reach a robot end first, 0.9 m from the centre the risk term measures):
/// the team gives way and its footprint never touches the person's 0.25 m
/// disc. (Risk and the `person_keepout_m` disc both act here; in this
/// open-space case the risk term alone already suffices.)
#[test]
fn a_person_walking_at_a_robot_end_is_never_touched() {
    let mut planner = Planner::new(Config::default(), 2, H).unwrap();
    let mut scene = Scene::new(
        Vec2::new(0.0, 0.0),
        Vec2::new(0.0, 3.5),
        Vec2::new(0.0, -0.7),
        9,
    );
    let mut closest = f64::INFINITY;
    for _ in 0..80 {
        let out = scene.step(&mut planner);
        assert!(out.u0.iter().all(|u| u.x.is_finite() && u.y.is_finite()));
        let (a, b) = (scene.positions[0], scene.positions[1]);
        let e = b - a;
        let t = ((scene.human - a).dot(&e) / e.norm_squared()).clamp(0.0, 1.0);
        closest = closest.min((a + e * t - scene.human).norm() - 0.3 - 0.25);
    }
    assert!(
        closest > 0.0,
        "the footprint touched the person: {closest} m"
    );
}

/// A deadline an hour ahead on the machine's clock, read against an
/// injected clock two hours ahead: the solve is out of time from its start
/// however fast the machine is.
fn past_deadline() -> Option<Deadline> {
    let in_an_hour = Instant::now() + std::time::Duration::from_secs(3600);
    Some(Deadline::new(
        in_an_hour,
        in_an_hour,
        Clock::from_fn(|| Instant::now() + std::time::Duration::from_secs(7200)),
    ))
}

#[test]
fn a_solve_out_of_time_keeps_a_feasible_plan_and_else_brakes() {
    // Realtime deadline passed before the first QP: the planner returns its
    // warm start (the last plan, shifted) if it satisfies the constraints,
    // and else fails into braking; no QP runs, so the command stays on time.
    let cfg = Config::default();
    let a_step = cfg.a_max_mps2 * 0.1 + 1e-9;
    let mut planner = Planner::new(cfg, 2, H).unwrap();
    let mut scene = Scene::new(Vec2::new(0.0, 0.0), Vec2::new(8.0, 0.0), Vec2::zeros(), 3);
    for _ in 0..5 {
        scene.step(&mut planner);
    }
    let moving = scene.u_prev.clone();
    assert!(moving.iter().all(|u| u.x > 0.2), "{moving:?}");
    scene.forecast();
    let mut input = scene.input();
    input.deadline = past_deadline();
    let out = planner.plan(&input).unwrap().clone();
    let st = &out.status;
    assert!(st.out_of_time && st.failure.is_none(), "{st:?}");
    assert_eq!((st.sqp_iterations, st.qp_iterations), (0, 0));
    for (u, v) in out.u0.iter().zip(&moving) {
        assert!(
            (u - v).norm() <= a_step,
            "the kept plan jumps: {u:?} after {v:?}"
        );
    }

    // A disc appears across the path: the kept plan would drive into it.
    let com = scene.com();
    scene.obstacles.push(Obstacle::Disc {
        center: com + Vec2::new(1.0, 0.0),
        radius: 0.3,
        velocity: Vec2::zeros(),
    });
    let mut input = scene.input();
    input.deadline = past_deadline();
    let out = planner.plan(&input).unwrap().clone();
    let st = &out.status;
    assert!(st.out_of_time && st.failed() && !st.recovery, "{st:?}");
    assert_eq!(st.qp_iterations, 0);
    for (u, v) in out.u0.iter().zip(&moving) {
        assert!(u.norm() < v.norm(), "not braking: {u:?} after {v:?}");
        assert!(
            (u - v).norm() <= a_step,
            "braked harder than a_max: {u:?} after {v:?}"
        );
    }

    // With time left the same scene is planned around the disc.
    let mut input = scene.input();
    let later = Instant::now() + std::time::Duration::from_secs(5);
    input.deadline = Some(Deadline::new(later, later, Clock::MONOTONIC));
    let st = planner.plan(&input).unwrap().status;
    assert!(
        !st.out_of_time && st.failure.is_none() && st.qp_iterations > 0,
        "{st:?}"
    );
}

/// A person who turns round and walks back at the team while the solve is
/// out of time: the failure path drives the back-off from them (a
/// recovery, drivable), not braking, which would leave the team standing
/// in their way.
#[test]
fn a_failed_solve_backs_off_from_a_person_walking_at_the_team() {
    let cfg = Config::default();
    let a_step = cfg.a_max_mps2 * 0.1 + 1e-9;
    let mut planner = Planner::new(cfg.clone(), 2, H).unwrap();
    let mut scene = Scene::new(
        Vec2::new(0.0, 0.0),
        Vec2::new(2.6, 0.0),
        Vec2::new(0.7, 0.0),
        5,
    );
    for _ in 0..15 {
        scene.step(&mut planner);
    }
    let moving = scene.u_prev.clone();
    assert!(moving.iter().all(|u| u.x > 0.3), "{moving:?}");
    // The person turns round 1.0 m ahead of the bar.
    scene.human = Vec2::new(scene.positions[0].x + 1.0, scene.com().y);
    scene.human_vel = Vec2::new(-0.7, 0.0);
    scene.forecast();
    let mut input = scene.input();
    input.deadline = past_deadline();
    let out = planner.plan(&input).unwrap().clone();
    let st = &out.status;
    assert!(
        st.out_of_time && st.failed() && st.recovery && st.drivable(),
        "{st:?}"
    );
    for (u, v) in out.u0.iter().zip(&moving) {
        assert!(
            u.x < v.x,
            "not slowing down towards the person: {u:?} after {v:?}"
        );
        assert!(
            (u - v).norm() <= a_step,
            "harder than a_max: {u:?} after {v:?}"
        );
    }
    // By the end of the horizon the team backs off (braking would stand).
    for u in &out.u[(H - 1) * 2..] {
        assert!(u.x < -0.3, "not backing off: {u:?}");
    }
}

/// Footprint distance from the segment `a`–`b` (axis) to `p`, and the
/// closest point's parameter.
fn axis_distance(a: Vec2, b: Vec2, p: Vec2) -> (f64, f64) {
    let e = b - a;
    let t = ((p - a).dot(&e) / e.norm_squared().max(1e-18)).clamp(0.0, 1.0);
    ((a + e * t - p).norm(), t)
}

/// Issue 14: over a few hundred random scenes with the person near the
/// team (standing or walking, in any direction, with references that pull
/// the team at or through them), a converged plan keeps the whole
/// footprint outside `person_keepout_m` of the person's forecast at every
/// step of the horizon, and never brings the footprint's axis nearer to
/// them (where they will be, approaching at their approach speed capped
/// at 0.9 of the team's top speed, or walking away) than `R_total`, or than it is
/// now when it is nearer already, less what the gap still closes while the
/// team brakes and backs off as fast as they approach (a person walking
/// away may be followed, not closed in on; one walking at the team is
/// given way to).
#[test]
fn a_converged_plan_keeps_the_person_keep_out_and_gives_way_at_every_step() {
    let cfg = Config::default();
    let mut rng = ChaCha8Rng::seed_from_u64(14);
    let (mut converged, mut near, mut scenes, mut relaxed) = (0, 0, 0, 0);
    let mut s = 0u64;
    while scenes < 300 {
        s += 1;
        let mut planner = Planner::new(cfg.clone(), 2, H).unwrap();
        let Some(mut team) = PersonByTeam::draw(&cfg, &mut rng, s) else {
            continue;
        };
        scenes += 1;
        team.scene.forecast();
        let out = planner.plan(&team.scene.input()).unwrap().clone();
        if !out.status.converged {
            continue;
        }
        converged += 1;
        relaxed += out.status.person_relaxed as usize;
        let give_way = GiveWay::of(&cfg, &team);
        if give_way.d0 < cfg.r_total_m {
            near += 1;
        }
        assert_keeps_out_and_gives_way_at_every_step(&cfg, s, &team, &give_way, &out, &planner);
    }
    assert!(
        converged * 10 >= scenes * 8,
        "only {converged} of {scenes} scenes converged"
    );
    assert!(
        relaxed * 5 <= converged,
        "{relaxed} of {converged} converged plans relaxed the person's discs"
    );
    assert!(
        near >= 60,
        "only {near} scenes had the person within R_total"
    );
}

/// Uniform in `[lo, hi)`.
fn uniform(rng: &mut ChaCha8Rng, lo: f64, hi: f64) -> f64 {
    lo + (hi - lo) * rand::Rng::random::<f64>(rng)
}

/// A scene of the keep-out test: the team's axis from `-bar` to `bar`,
/// both robots moving at `v0`, and the person at `person`.
struct PersonByTeam {
    scene: Scene,
    bar: Vec2,
    v0: Vec2,
    person: Vec2,
}

impl PersonByTeam {
    /// Scene `s` drawn from `rng`; `None` when the person would start
    /// within the keep-out of the axis (the velocity and mode are then not
    /// drawn).
    fn draw(cfg: &Config, rng: &mut ChaCha8Rng, s: u64) -> Option<Self> {
        let (r, margin, keep) = (
            cfg.robot_radius_m,
            cfg.obstacle_margin_m,
            cfg.person_keepout_m,
        );
        let theta = uniform(rng, 0.0, std::f64::consts::TAU);
        let bar = Vec2::new(theta.cos(), theta.sin()) * 0.6;
        let mut scene = Scene::new(Vec2::zeros(), Vec2::zeros(), Vec2::zeros(), s);
        scene.positions = vec![-bar, bar];
        let v0 = Vec2::new(uniform(rng, -0.6, 0.6), uniform(rng, -0.6, 0.6));
        scene.u_prev = vec![v0; 2];
        // The person somewhere around the footprint, 0.05-1.4 m outside the
        // keep-out, often on the bar's extension.
        let along = uniform(rng, -1.0, 1.0);
        let phi = uniform(rng, 0.0, std::f64::consts::TAU);
        let far = if s % 4 < 2 { 0.3 } else { 1.4 };
        let dist = keep + r + margin + uniform(rng, 0.03, far);
        let base = if along.abs() > 0.6 {
            bar * along.signum()
        } else {
            bar * along
        };
        let person = base + Vec2::new(phi.cos(), phi.sin()) * dist;
        if axis_distance(-bar, bar, person).0 < keep + r + margin + 0.02 {
            return None;
        }
        scene.human = person;
        scene.human_vel = if s.is_multiple_of(2) {
            Vec2::zeros()
        } else {
            let psi = uniform(rng, 0.0, std::f64::consts::TAU);
            Vec2::new(psi.cos(), psi.sin()) * uniform(rng, 0.2, 1.2)
        };
        // References that pull the team at the person, through them, or
        // the normal follow.
        scene.mode = match s % 3 {
            0 => Mode::Follow,
            1 => Mode::Track {
                path: vec![Vec2::zeros(), person * 2.0],
            },
            _ => Mode::Wait {
                target: person * 1.8,
            },
        };
        Some(Self {
            scene,
            bar,
            v0,
            person,
        })
    }
}

/// What a plan must give way to: the axis's distance to the person now
/// (`d0`), the velocity of the give-way disc and the distance the gap
/// still closes while the team brakes.
struct GiveWay {
    d0: f64,
    disc_vel: Vec2,
    braking: f64,
}

impl GiveWay {
    fn of(cfg: &Config, team: &PersonByTeam) -> Self {
        let dv =
            cfg.a_max_mps2 * cfg.dt_s * (std::f64::consts::PI / cfg.polygon_sides as f64).cos();
        let (bar, person, human_vel) = (team.bar, team.person, team.scene.human_vel);
        let (d0, tau) = axis_distance(-bar, bar, person);
        let towards = (person - (-bar + bar * 2.0 * tau)) / d0;
        // The give-way disc moves at the person's approach (capped at 0.9
        // of the team's inscribed top speed) or with a receding person; the
        // gap closes while the team brakes until it backs off as fast.
        let cap = 0.9 * cfg.v_max_mps * (std::f64::consts::PI / 8.0).cos();
        let approach = (-human_vel.dot(&towards)).max(0.0);
        let disc_vel = if approach > 0.0 {
            towards * -approach.min(cap)
        } else {
            human_vel
        };
        let mut v = team.v0.dot(&towards).max(0.0) + approach.min(cap);
        let mut braking = 0.0;
        while v > 0.0 {
            v -= dv;
            braking += v.max(0.0) * cfg.dt_s;
        }
        Self {
            d0,
            disc_vel,
            braking,
        }
    }
}

/// Steps the plan `out` of scene `s` through the horizon: the footprint
/// stays outside the keep-out of the person's forecast (unless the plan
/// relaxed the person's discs) and no nearer to the give-way disc than its
/// floor.
fn assert_keeps_out_and_gives_way_at_every_step(
    cfg: &Config,
    s: u64,
    team: &PersonByTeam,
    give_way: &GiveWay,
    out: &PlanOutput,
    planner: &Planner,
) {
    let (r, margin, keep) = (
        cfg.robot_radius_m,
        cfg.obstacle_margin_m,
        cfg.person_keepout_m,
    );
    let (person, d0, braking) = (team.person, give_way.d0, give_way.braking);
    let mut p = team.scene.positions.clone();
    for k in 0..H {
        for i in 0..2 {
            p[i] += out.u[k * 2 + i] * cfg.dt_s;
        }
        let forecast = person + team.scene.human_vel * (cfg.dt_s * (k + 1) as f64);
        let (d, _) = axis_distance(p[0], p[1], forecast);
        // A relaxed plan (the person walks in faster than the team can
        // back off) keeps the person where they are now, no nearer than
        // the footprint is: checked by the give-way floor below.
        assert!(
            out.status.person_relaxed || d - r >= keep + margin - 2e-3,
            "scene {s}, step {k}: footprint {:.3} m from the person's forecast (keep-out {keep})",
            d - r
        );
        let hold = person + give_way.disc_vel * (cfg.dt_s * (k + 1) as f64);
        let (d, _) = axis_distance(p[0], p[1], hold);
        // The give-way disc joins within 0.3 m (braked) of R_total.
        let floor = if d0 - braking <= cfg.r_total_m + 0.3 {
            cfg.r_total_m.min(d0 - braking - 0.005)
        } else {
            0.0
        };
        assert!(
            d >= floor - 2e-3,
            "scene {s}, step {k}: moved towards the person: {d:.3} m after {d0:.3} m (floor {floor:.3} m); {:?} {:?}",
                out.status,
                planner.problem.obstacles.last()
            );
    }
}

/// eq. (7) literally, `Q_risk/M · Σ φ(R² − d²)`, on a small particle set,
/// from the centre (`a == b`); and measured to the footprint, a person
/// beside a robot end costs what a person as far in front of the centre
/// costs.
#[test]
fn risk_is_eq_7_and_is_measured_from_the_footprint() {
    let eps = 0.05;
    let c = Vec2::new(1.0, 2.0);
    let particles = [[1.5f32, 2.0], [1.0, 2.9], [3.0, 2.0], [0.2, 1.7]];
    let expected: f64 = particles
        .iter()
        .map(|p| {
            let d2 = (c.x - p[0] as f64).powi(2) + (c.y - p[1] as f64).powi(2);
            linearisation::hinge(1.0 - d2, eps).0
        })
        .sum();
    let v = linearisation::risk_value(c, c, 0.0, &particles, 1.0, eps);
    assert!((v - expected).abs() < 1e-12, "{v} vs {expected}");
    // 0.75 (z = 1 − 0.25), 0.19 (z = 1 − 0.81), 0, and 0.27 (z = 1 − 0.73):
    // the hinge is linear beyond eps, so φ(z) = z − eps/2 each.
    let literal = (0.75 - 0.025) + (0.19 - 0.025) + (0.27 - 0.025);
    assert!((v - literal).abs() < 1e-6, "{v} vs {literal}");

    let (a, b) = (Vec2::new(0.0, -0.6), Vec2::new(0.0, 0.6));
    let in_front = [[0.7f32, 0.0]];
    let beside_end = [[0.0f32, 1.3]];
    let f = linearisation::risk_value(a, b, 0.0, &in_front, 1.0, eps);
    let e = linearisation::risk_value(a, b, 0.0, &beside_end, 1.0, eps);
    assert!(f > 0.4 && (f - e).abs() < 1e-6, "front {f}, end {e}");
    // From the centre alone the end's person would be 1.3 m away: no risk.
    let com = Vec2::zeros();
    assert_eq!(
        linearisation::risk_value(com, com, 0.0, &beside_end, 1.0, eps),
        0.0
    );
}

/// A person walking at the team's middle faster than it can back off (or
/// already with their centre within a robot radius of the axis) is let
/// past: the back-off steps along the bar, away from the end nearer to
/// them, perpendicular to the line to them; a slower one is backed away
/// from along that line.
#[test]
fn a_person_walking_through_the_team_is_stepped_aside_from() {
    let cfg = Config::default();
    let robots = [Vec2::new(0.0, -0.6), Vec2::new(0.0, 0.6)];
    let still = [Vec2::zeros(); 2];
    let back_off = |person: Vec2, velocity: Vec2| {
        PersonNearby::of(&cfg, &robots, &still, person, velocity)
            .and_then(|near| near.back_off(&cfg))
    };
    // Fast, 0.5 m from the axis near the upper robot: step down.
    let fast = back_off(Vec2::new(0.5, 0.35), Vec2::new(-1.0, 0.0)).unwrap();
    assert!(fast.x.abs() < 1e-9 && fast.y < -0.5, "{fast:?}");
    // Slow at the same place: back straight off.
    let slow = back_off(Vec2::new(0.5, 0.35), Vec2::new(-0.3, 0.0)).unwrap();
    assert!((slow - Vec2::new(-0.3, 0.0)).norm() < 1e-9, "{slow:?}");
    // Slow but 0.2 m from the axis near the lower robot: step up.
    let deep = back_off(Vec2::new(0.2, -0.3), Vec2::new(-0.3, 0.0)).unwrap();
    assert!(deep.x.abs() < 1e-9 && deep.y > 0.25, "{deep:?}");
    // Beyond a robot end the line to them is well defined: back off.
    let end = back_off(Vec2::new(0.0, 1.2), Vec2::new(0.0, -1.0)).unwrap();
    assert!(end.x.abs() < 1e-9 && end.y < -0.5, "{end:?}");
}

/// The planner's reported `cost.risk` is eq. (7) literally on its own plan:
/// `Q_risk/M · Σ_k Σ_i φ_ε(R_total² − d_i(k)²)` over the horizon, with
/// `d_i(k)` the distance from particle i to the footprint's axis at step
/// k+1, recomputed here from the returned velocities without the
/// planner's cost code.
#[test]
fn reported_risk_cost_is_q_risk_over_m_times_the_hinge_sum_on_the_plan() {
    let cfg = Config::default();
    let (q_risk, r_total, eps, dt) = (cfg.weights.q_risk, cfg.r_total_m, cfg.hinge_eps, cfg.dt_s);
    let mut planner = Planner::new(cfg, 2, H).unwrap();
    let mut scene = Scene::new(Vec2::zeros(), Vec2::new(1.0, 0.0), Vec2::zeros(), 3);
    // M = 4 standing particles: ahead of the centre, ahead and to the side,
    // beside a robot end (0.8 m from it, 1.4 m from the centre), far away.
    let particles = [[0.95f32, 0.0], [0.9, 0.45], [0.0, 1.4], [4.0, 0.0]];
    let m = particles.len();
    scene.m = m;
    scene.tube = (0..H).flat_map(|_| particles).collect();
    scene.mean = vec![[1.0, 0.0]; H];
    let start = scene.positions.clone();
    let out = scene.step_planned(&mut planner);
    assert!(out.status.failure.is_none(), "{:?}", out.status);
    let phi = |z: f64| match z {
        z if z <= 0.0 => 0.0,
        z if z < eps => z * z / (2.0 * eps),
        z => z - eps / 2.0,
    };
    let axis_distance_sq = |a: Vec2, b: Vec2, p: Vec2| {
        let e = b - a;
        let tau = ((p - a).dot(&e) / e.norm_squared()).clamp(0.0, 1.0);
        (a + e * tau - p).norm_squared()
    };
    let mut pos = start;
    let mut hinge_sum = 0.0;
    let mut inside = [false; 4];
    for k in 0..H {
        for (i, p) in pos.iter_mut().enumerate() {
            *p += out.u[k * 2 + i] * dt;
        }
        for (i, q) in particles.iter().enumerate() {
            let q = Vec2::new(q[0] as f64, q[1] as f64);
            let z = r_total * r_total - axis_distance_sq(pos[0], pos[1], q);
            inside[i] |= z > 0.0;
            hinge_sum += phi(z);
        }
    }
    // Three particles within R_total of the footprint, the far one never.
    assert_eq!(inside, [true, true, true, false]);
    let expected = q_risk / m as f64 * hinge_sum;
    let reported = out.status.cost.risk;
    assert!(expected > 1.0, "risk {expected}");
    assert!(
        (reported - expected).abs() <= 1e-9 * expected,
        "reported {reported} vs Q_risk/M · Σφ = {expected}"
    );
}
