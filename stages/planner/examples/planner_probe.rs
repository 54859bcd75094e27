//! Determinism probe (not a test): a few hundred seeded planner problems,
//! solved in short closed-loop episodes, hashed bit for bit. A refactor
//! that claims no behaviour change must print the same hash before and
//! after.
//!
//! Each episode draws a team of two or three robots, a person near it with
//! a particle tube, discs and boxes (some moving) around it, a mode and a
//! controller, then plans `STEPS` cycles, applying each first command. The
//! hash (FNV-1a over 64-bit words) covers every output vector, the cost
//! terms and every status field except the wall-clock solve time. The last
//! episodes re-solve their final plan as an instance with Clarabel, so the
//! fallback path is covered too.
//!
//! `cargo run --release -p tandem-planner --example planner_probe -- [EPISODES]`

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, Normal};
use tandem_planner::{
    Config, Controller, Map, Mode, Obstacle, PlanInput, PlanOutput, Planner, QpBackend,
    SolveStatus, Vec2,
};

const STEPS: usize = 8;
const H: usize = 20;
const DT: f64 = 0.1;

struct Fnv(u64);

impl Fnv {
    fn word(&mut self, w: u64) {
        for b in w.to_le_bytes() {
            self.0 ^= b as u64;
            self.0 = self.0.wrapping_mul(0x100_0000_01b3);
        }
    }
    fn f(&mut self, x: f64) {
        self.word(x.to_bits());
    }
    fn v(&mut self, v: &[Vec2]) {
        self.word(v.len() as u64);
        for p in v {
            self.f(p.x);
            self.f(p.y);
        }
    }
    fn status(&mut self, s: &SolveStatus) {
        let c = &s.cost;
        for x in [c.total, c.effort, c.rate, c.tracking, c.formation, c.risk] {
            self.f(x);
        }
        self.word(s.sqp_iterations as u64);
        self.word(s.qp_iterations as u64);
        self.word(s.converged as u64);
        self.word(s.fallback_used as u64);
        self.word(match s.failure {
            None => 0,
            Some(f) => 1 + f as u64,
        });
        self.word(s.recovery as u64);
        self.f(s.max_violation);
        self.f(s.kkt_residual);
        self.word(s.active_rows as u64);
        self.word(s.out_of_time as u64);
        self.word(s.person_relaxed as u64);
    }
    fn output(&mut self, o: &PlanOutput) {
        self.v(&o.u0);
        self.v(&o.u);
        self.v(&o.com);
        self.v(&o.reference);
        self.status(&o.status);
    }
}

fn obstacle(rng: &mut ChaCha8Rng, com: Vec2) -> Obstacle {
    let r = rng.random_range(0.8..4.0);
    let a = rng.random_range(0.0..std::f64::consts::TAU);
    let center = com + Vec2::new(r * a.cos(), r * a.sin());
    let velocity = if rng.random_bool(0.3) {
        Vec2::new(rng.random_range(-0.6..0.6), rng.random_range(-0.6..0.6))
    } else {
        Vec2::zeros()
    };
    if rng.random_bool(0.5) {
        Obstacle::Disc {
            center,
            radius: rng.random_range(0.15..0.6),
            velocity,
        }
    } else {
        Obstacle::Box {
            center,
            half_extents: Vec2::new(rng.random_range(0.1..0.7), rng.random_range(0.1..0.5)),
            angle: rng.random_range(0.0..3.0),
            velocity,
        }
    }
}

/// Solve counts over all episodes, printed with the hash.
#[derive(Default)]
struct Counts {
    solves: usize,
    failed: usize,
    fallback: usize,
    unconverged: usize,
}

/// One episode's world as it stands at the current cycle.
struct Episode {
    pos: Vec<Vec2>,
    u_prev: Vec<Vec2>,
    human: Vec2,
    hv: Vec2,
    obstacles: Vec<Obstacle>,
    mode: Mode,
    /// Particles per step of the tube.
    m: usize,
    /// Particle spread: σ(k) = sd0 + growth · (k+1).
    sd0: f64,
    growth: f64,
    t: f64,
}

impl Episode {
    /// The world of episode `seed`, drawn from `rng` (the draw order is
    /// part of the hash).
    fn draw(seed: u64, rng: &mut ChaCha8Rng, n_robots: usize) -> Self {
        let com = Vec2::new(rng.random_range(-3.0..3.0), rng.random_range(-3.0..3.0));
        let heading = rng.random_range(0.0..std::f64::consts::TAU);
        let fwd = Vec2::new(heading.cos(), heading.sin());
        let side = Vec2::new(-fwd.y, fwd.x);
        let pos: Vec<Vec2> = (0..n_robots)
            .map(|i| com + side * (-0.6 + 1.2 * i as f64 / (n_robots - 1) as f64))
            .collect();
        let u_prev: Vec<Vec2> = (0..n_robots)
            .map(|_| fwd * rng.random_range(0.0..0.6))
            .collect();
        let human = com + fwd * rng.random_range(0.9..2.5) + side * rng.random_range(-0.8..0.8);
        let hv = Vec2::new(rng.random_range(-1.0..1.0), rng.random_range(-1.0..1.0));
        let obstacles: Vec<Obstacle> = (0..rng.random_range(0..7))
            .map(|_| obstacle(rng, com))
            .collect();
        let path: Vec<Vec2> = (0..6).map(|j| com + fwd * (1.5 * j as f64)).collect();
        let mode = match seed % 5 {
            0 | 1 => Mode::Follow,
            2 => Mode::Wait {
                target: human + side * 0.5,
            },
            3 => Mode::Track { path },
            _ => Mode::Lead { path },
        };
        let m = [32, 64, 128][seed as usize % 3];
        let (sd0, growth) = (rng.random_range(0.02..0.1), rng.random_range(0.0..0.03));
        let t = rng.random_range(0.0..10.0);
        Self {
            pos,
            u_prev,
            human,
            hv,
            obstacles,
            mode,
            m,
            sd0,
            growth,
            t,
        }
    }

    /// Samples the person's constant-velocity forecast into `tube` and
    /// its per-step `mean`.
    fn forecast(&self, rng: &mut ChaCha8Rng, tube: &mut [[f32; 2]], mean: &mut [[f32; 2]]) {
        let m = self.m;
        for k in 0..H {
            let c = self.human + self.hv * (DT * (k + 1) as f64);
            let nrm = Normal::new(0.0, self.sd0 + self.growth * (k + 1) as f64).unwrap();
            let mut s = Vec2::zeros();
            for i in 0..m {
                let p = c + Vec2::new(nrm.sample(rng), nrm.sample(rng));
                s += p;
                tube[k * m + i] = [p.x as f32, p.y as f32];
            }
            let s = s / m as f64;
            mean[k] = [s.x as f32, s.y as f32];
        }
    }

    fn input<'a>(
        &'a self,
        tube: &'a [[f32; 2]],
        mean: &'a [[f32; 2]],
        map: &'a Map,
    ) -> PlanInput<'a> {
        PlanInput {
            t_sim: self.t,
            positions: &self.pos,
            velocities: &self.u_prev,
            u_prev: &self.u_prev,
            tube,
            m: self.m,
            mean,
            human_position: self.human,
            human_velocity: self.hv,
            obstacles: &self.obstacles,
            map,
            mode: &self.mode,
            deadline: None,
        }
    }

    /// One cycle on: the team applies `u0`, the person and the obstacles
    /// move at their velocities.
    fn advance(&mut self, u0: &[Vec2]) {
        for (p, u) in self.pos.iter_mut().zip(u0) {
            *p += u * DT;
        }
        self.u_prev.copy_from_slice(u0);
        self.human += self.hv * DT;
        for o in &mut self.obstacles {
            let v = o.velocity();
            match o {
                Obstacle::Disc { center, .. } | Obstacle::Box { center, .. } => *center += v * DT,
            }
        }
        self.t += DT;
    }
}

/// Episode `seed`: `STEPS` closed-loop cycles, each output hashed; every
/// eighth episode also re-solves its last plan with both QP backends.
fn run_episode(seed: u64, map: &Map, hash: &mut Fnv, counts: &mut Counts) {
    let mut rng = ChaCha8Rng::seed_from_u64(0x7a4d_e000 + seed);
    let n_robots = if seed % 4 == 3 { 3 } else { 2 };
    let mut cfg = Config::default();
    if seed % 6 == 5 {
        cfg.controller = Controller::Baseline;
    }
    let mut planner = Planner::new(cfg, n_robots, H).expect("valid config");
    let mut episode = Episode::draw(seed, &mut rng, n_robots);
    let m = episode.m;
    let mut tube = vec![[0f32; 2]; H * m];
    let mut mean = vec![[0f32; 2]; H];
    for _ in 0..STEPS {
        episode.forecast(&mut rng, &mut tube, &mut mean);
        let out = planner
            .plan(&episode.input(&tube, &mean, map))
            .expect("valid input");
        hash.output(out);
        counts.solves += 1;
        counts.failed += out.status.failed() as usize;
        counts.fallback += out.status.fallback_used as usize;
        counts.unconverged += !out.status.converged as usize;
        episode.advance(&out.u0);
    }
    if seed % 8 == 7 {
        let inst = planner.export_instance(&tube, m);
        for backend in [QpBackend::Dense, QpBackend::Clarabel] {
            let r = planner
                .solve_instance(&inst, backend)
                .expect("valid instance");
            hash.status(&r.status);
            hash.v(&planner.output().u);
            counts.solves += 1;
        }
    }
}

fn main() {
    let episodes: u64 = std::env::args()
        .nth(1)
        .and_then(|a| a.parse().ok())
        .unwrap_or(48);
    let mut hash = Fnv(0xcbf2_9ce4_8422_2325);
    let mut counts = Counts::default();
    let map = Map::open([-30.0, -30.0], [30.0, 30.0]);
    for seed in 0..episodes {
        run_episode(seed, &map, &mut hash, &mut counts);
    }
    let Counts {
        solves,
        failed,
        fallback,
        unconverged,
    } = counts;
    println!(
        "solves {solves} (failed {failed}, fallback {fallback}, unconverged {unconverged}) hash {:016x}",
        hash.0
    );
}
