//! After construction, `Perception::update` allocates nothing (counted by
//! `tandem_testkit`'s allocator, on the test's own thread only).

use tandem_perception::{Config, Method, Perception, RangeMeasurement, Vec2};
use tandem_testkit::alloc::{count, Counting};

#[global_allocator]
static GLOBAL: Counting = Counting;

#[test]
fn update_does_not_allocate() {
    for method in [Method::RegionTwoPhase, Method::CircleIntersection] {
        for n in [2usize, 3, 4] {
            let cfg = Config {
                method,
                ..Config::default()
            };
            let mut per = Perception::new(cfg, n).unwrap();
            let anchors = [
                Vec2::new(-0.6, 0.0),
                Vec2::new(0.6, 0.0),
                Vec2::new(-0.6, -0.8),
                Vec2::new(0.6, -0.8),
            ];
            let mut ranges = [RangeMeasurement {
                robot_id: 0,
                anchor: Vec2::zeros(),
                range_3d_m: 1.0,
            }; 5];
            let before = count();
            for k in 0..2000u64 {
                let t = k as f64 * 0.02;
                let p = Vec2::new((0.5 * t).sin(), 1.5);
                for (i, a) in anchors.iter().enumerate().take(n) {
                    // Deterministic pseudo-noise, a biased range now and then,
                    // and a bad one (NaN, unknown robot) to exercise every path.
                    let wobble = 0.05 * ((k * 7 + i as u64 * 13) % 11) as f64 / 11.0 - 0.025;
                    let bias = if k % 10 == 3 && i == n - 1 { 0.5 } else { 0.0 };
                    ranges[i] = RangeMeasurement {
                        robot_id: i as u32,
                        anchor: *a,
                        range_3d_m: ((p - a).norm_squared() + 0.36).sqrt() + wobble + bias,
                    };
                }
                ranges[n] = RangeMeasurement {
                    robot_id: if k % 2 == 0 { 9 } else { 0 },
                    anchor: anchors[0],
                    range_3d_m: f64::NAN,
                };
                let m = if k % 50 < 45 { n + 1 } else { 1 };
                let e = per.update(t, k, &ranges[..m], Vec2::new(0.0, 1.0), Vec2::zeros());
                assert!(e.position.iter().all(|v| v.is_finite()));
            }
            let after = count();
            assert_eq!(
                after - before,
                0,
                "{method:?}, {n} robots: {} allocations",
                after - before
            );
        }
    }
}
