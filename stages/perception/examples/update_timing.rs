//! ns per `Perception::update` for 2 and 4 robots on a seeded walk (clean
//! and with one NLOS anchor). A measurement, not a test: run with
//! `cargo run --release -p tandem-perception --example update_timing`.

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rand_distr::Normal;
use std::time::Instant;
use tandem_perception::{Config, Perception, RangeMeasurement, Vec2};

fn main() {
    for (n, nlos) in [(2usize, 0.0), (3, 0.1), (4, 0.0), (4, 0.1)] {
        let mut per = Perception::new(Config::default(), n).unwrap();
        let mut rng = ChaCha8Rng::seed_from_u64(1);
        let noise = Normal::new(0.0, 0.05).unwrap();
        let steps = 200_000u64;
        let mut ranges = Vec::with_capacity(n);
        let mut total_ns = 0u128;
        let mut worst_ns = 0u128;
        let mut samples = Vec::with_capacity(steps as usize);
        for k in 0..steps {
            let t = k as f64 * 0.02;
            // Person on a slow circle 1.5 m ahead of a team moving along x.
            let c = Vec2::new(0.5 * t, 0.0);
            let p = c + Vec2::new(0.6 * (0.3 * t).sin(), 1.5 + 0.3 * (0.2 * t).cos());
            let anchors = [
                c + Vec2::new(-0.6, 0.0),
                c + Vec2::new(0.6, 0.0),
                c + Vec2::new(-0.6, -0.8),
                c + Vec2::new(0.6, -0.8),
            ];
            ranges.clear();
            for (i, a) in anchors.iter().take(n).enumerate() {
                let mut d = ((p - a).norm_squared() + 0.36).sqrt() + rng.sample(noise);
                if i == n - 1 && rng.random::<f64>() < nlos {
                    d += 0.3;
                }
                ranges.push(RangeMeasurement {
                    robot_id: i as u32,
                    anchor: *a,
                    range_3d_m: d,
                });
            }
            let t0 = Instant::now();
            let e = per.update(t, k, &ranges, Vec2::new(0.0, 1.0), c);
            let ns = t0.elapsed().as_nanos();
            std::hint::black_box(e);
            total_ns += ns;
            worst_ns = worst_ns.max(ns);
            samples.push(ns);
        }
        samples.sort_unstable();
        let pct = |q: f64| samples[((samples.len() - 1) as f64 * q) as usize];
        println!(
            "| {n} robots, NLOS p = {nlos} | mean {} ns | p50 {} ns | p99 {} ns | max {} ns |",
            total_ns / steps as u128,
            pct(0.5),
            pct(0.99),
            worst_ns
        );
    }
}
