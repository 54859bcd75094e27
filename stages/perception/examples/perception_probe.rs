//! A fingerprint of `Perception::update`'s output: the seeded walks of
//! `walks` (2 and 4 robots, three routes, the turn-back and translating-bar
//! walks), clean and with NLOS, all four methods, plus a stream of
//! garbage input, hashed with FNV-1a over every estimate's bits (position,
//! velocity, covariance, candidates, status, pick, counts, bound) and the
//! cumulative counters. A refactor that must not change behaviour prints
//! the same hash before and after:
//! `cargo run --release -p tandem-perception --example perception_probe`.

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rand_distr::Normal;
use tandem_perception::walks::{self, Frame, Leg, RangeModel};
use tandem_perception::{Config, Estimate, Method, Perception, RangeMeasurement, Vec2};

/// FNV-1a, 64 bit.
struct Fnv(u64);

impl Fnv {
    fn new() -> Self {
        Self(0xcbf2_9ce4_8422_2325)
    }

    fn u64(&mut self, v: u64) {
        for b in v.to_le_bytes() {
            self.0 ^= u64::from(b);
            self.0 = self.0.wrapping_mul(0x0000_0100_0000_01b3);
        }
    }

    fn f64(&mut self, v: f64) {
        self.u64(v.to_bits());
    }

    fn vec2(&mut self, v: Vec2) {
        self.f64(v.x);
        self.f64(v.y);
    }

    fn estimate(&mut self, e: &Estimate) {
        self.f64(e.t_sim);
        self.u64(e.seq);
        self.u64(e.status as u64);
        self.u64(e.initialised as u64);
        self.vec2(e.position);
        self.vec2(e.velocity);
        e.covariance.iter().for_each(|&c| self.f64(c));
        e.candidates.iter().for_each(|&c| self.vec2(c));
        self.u64(e.n_candidates as u64);
        self.u64(e.chosen.map_or(u64::MAX, |i| i as u64));
        self.u64(e.pick as u64);
        self.u64(e.merged as u64);
        match e.raw {
            Some(r) => self.vec2(r),
            None => self.u64(u64::MAX),
        }
        self.u64(u64::from(e.ranges_valid));
        self.u64(u64::from(e.ranges_used));
        self.u64(u64::from(e.used_mask));
        let r = e.ranges_rejected;
        for c in [
            r.non_finite,
            r.negative,
            r.zero,
            r.too_long,
            r.unknown_robot,
            r.duplicate_robot,
            r.bad_anchor,
            r.residual,
        ] {
            self.u64(c);
        }
        self.u64(e.rejected_update.map_or(u64::MAX, |r| r as u64));
        self.f64(e.crb_m);
        self.f64(e.coast_s);
    }

    fn counters(&mut self, per: &Perception) {
        let r = per.range_rejects();
        for c in [
            r.non_finite,
            r.negative,
            r.zero,
            r.too_long,
            r.unknown_robot,
            r.duplicate_robot,
            r.bad_anchor,
            r.residual,
        ] {
            self.u64(c);
        }
        let u = per.update_rejects();
        for c in [
            u.non_finite_time,
            u.duplicate_seq,
            u.out_of_order_seq,
            u.time_backwards,
            u.bad_formation,
        ] {
            self.u64(c);
        }
        self.u64(per.side_flips());
        self.u64(per.side_in_doubt() as u64);
        self.f64(per.sigma_m());
        self.f64(per.measured_sigma_m());
    }
}

/// The ranges of `walks::evaluate` (same draws in the same order), each
/// step's estimate hashed. Returns the number of updates.
fn run(h: &mut Fnv, frames: &[Frame], cfg: Config, model: &RangeModel, seed: u64) -> u64 {
    let n = frames[0].anchors.len();
    let mut per = Perception::new(cfg, n).expect("valid config");
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let noise = Normal::new(0.0, model.sigma_m).expect("sigma > 0");
    let mut ranges = Vec::with_capacity(n);
    for (k, f) in frames.iter().enumerate() {
        model.draw(f, &mut rng, noise, &mut ranges);
        let e = per.update(f.t, k as u64, &ranges, f.v_front, f.p_mid);
        h.estimate(&e);
    }
    h.counters(&per);
    frames.len() as u64
}

/// Random, partly invalid input (as the crate's garbage test).
fn garbage(h: &mut Fnv, seed: u64) -> u64 {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let mut per = Perception::new(Config::default(), 4).unwrap();
    let pick = |rng: &mut ChaCha8Rng| match rng.random_range(0..8) {
        0 => f64::NAN,
        1 => f64::INFINITY,
        2 => -rng.random_range(0.0..10.0),
        3 => 0.0,
        4 => 1.0e12,
        _ => rng.random_range(0.0..8.0),
    };
    let mut t = 0.0;
    let steps = 5000u64;
    for seq in 0..steps {
        t += rng.random_range(-0.01..0.05);
        let n = rng.random_range(0..6);
        let ranges: Vec<_> = (0..n)
            .map(|_| RangeMeasurement {
                robot_id: rng.random_range(0..6),
                anchor: Vec2::new(pick(&mut rng) - 4.0, pick(&mut rng) - 4.0),
                range_3d_m: pick(&mut rng),
            })
            .collect();
        let v = Vec2::new(pick(&mut rng), pick(&mut rng));
        let e = per.update(t, seq ^ rng.random_range(0..2), &ranges, v, Vec2::zeros());
        h.estimate(&e);
    }
    h.counters(&per);
    steps
}

/// The walks hashed: every route with 2 and 4 robots, the turn-back, a
/// person standing, and the translating bar at three offsets.
fn walk_sets() -> Vec<(String, Vec<Frame>)> {
    let mut sets: Vec<(String, Vec<Frame>)> = Vec::new();
    for n in [2usize, 4] {
        for (name, start, wps) in walks::routes() {
            sets.push((
                format!("{name}/{n}"),
                walks::walk(start, &wps, walks::SPEED, n, 0.6),
            ));
        }
    }
    let (start, legs) = walks::turn_back_legs(1.0);
    sets.push((
        "turn-back/2".into(),
        walks::walk_legs(start, &legs, walks::SPEED, 2, 0.6),
    ));
    let stand = [Leg::To(Vec2::new(1.8, 1.0)), Leg::Stand(20.0)];
    sets.push((
        "stand/2".into(),
        walks::walk_legs(Vec2::new(1.8, 3.0), &stand, walks::SPEED, 2, 0.6),
    ));
    for off in [0.1, 0.25, 0.5] {
        sets.push((
            format!("translating-bar {off}/2"),
            walks::translating_bar_frames(off),
        ));
    }
    sets
}

/// One walk under every range model and method, then ours with the
/// fixed σ and with the rules that are off by default, into `hs`.
/// Returns the number of updates.
fn hash_walk(hs: &mut Fnv, frames: &[Frame]) -> u64 {
    let models = [
        ("clean 0.05", RangeModel::clean(0.05)),
        ("nlos 0.05 10%", RangeModel::nlos(0.05, 0.1)),
        ("nlos 0.10 5%", RangeModel::nlos(0.1, 0.05)),
    ];
    let methods = [
        Method::RegionTwoPhase,
        Method::CircleIntersection,
        Method::FrontVectorOnly,
        Method::VelocityOnly,
    ];
    let mut n_set = 0;
    for (_, model) in &models {
        for method in methods {
            // The baselines once per model, ours on three seeds.
            let seeds: &[u64] = if method == Method::RegionTwoPhase {
                &[1, 2, 3]
            } else {
                &[1]
            };
            for &seed in seeds {
                let cfg = Config {
                    method,
                    ..Config::default()
                };
                n_set += run(hs, frames, cfg, model, seed);
            }
        }
    }
    // Ours with the fixed σ and with the rules that are off by default.
    let extra = [
        Config {
            sigma_from_ranges: false,
            ..Config::default()
        },
        Config {
            front_side_sigmas: 1.0,
            behind_to_reinit_s: 1.0,
            ..Config::default()
        },
    ];
    for cfg in extra {
        n_set += run(hs, frames, cfg, &models[2].1, 4);
    }
    n_set
}

fn main() {
    let mut h = Fnv::new();
    let mut updates = 0u64;
    for (name, frames) in &walk_sets() {
        let mut hs = Fnv::new();
        let n_set = hash_walk(&mut hs, frames);
        println!("{name:>24}: {n_set:>8} updates, {:016x}", hs.0);
        h.u64(hs.0);
        updates += n_set;
    }
    for seed in [99, 100] {
        let mut hs = Fnv::new();
        let n_set = garbage(&mut hs, seed);
        println!(
            "{:>24}: {n_set:>8} updates, {:016x}",
            format!("garbage {seed}"),
            hs.0
        );
        h.u64(hs.0);
        updates += n_set;
    }
    println!("total: {updates} updates, hash {:016x}", h.0);
}
