//! `update` and `forecast_into` allocate nothing after construction: a
//! counting global allocator watches a run of updates and forecasts.

use tandem_prediction::{
    Config, ConstantVelocity, Fix, FixStatus, HumanPredictor, Map, MovingDisc, Predictor, Vec2,
};
use tandem_testkit::alloc::{count, Counting};

#[global_allocator]
static GLOBAL: Counting = Counting;

fn run<P: HumanPredictor>(pred: &mut P) -> usize {
    let (m, h) = (pred.particles_per_step(), pred.horizon());
    let mut tube = vec![[0.0f32; 2]; m * h];
    let mut mean = vec![[0.0f32; 2]; h];
    let mut cov = vec![[0.0f32; 3]; h];
    let moving = [MovingDisc {
        center: Vec2::new(4.0, 3.5),
        radius: 0.4,
        velocity: Vec2::new(0.0, -0.8),
    }];
    let before = count();
    for i in 0..300 {
        let t = i as f64 * 0.02;
        let status = if (100..150).contains(&i) {
            FixStatus::Lost
        } else {
            FixStatus::Ok
        };
        let jitter = if i == 200 { 5.0 } else { 0.0 };
        let fix = Fix {
            position: Vec2::new(1.0 + t, 3.0 + jitter),
            velocity: Vec2::new(1.0, 0.0),
            cov: [[0.0025, 0.0], [0.0, 0.0025]],
            status,
        };
        pred.update(t, &fix);
        if i % 5 == 0 {
            pred.forecast_into(t, &moving, &mut tube, &mut mean, &mut cov)
                .unwrap();
        }
    }
    (count() - before) as usize
}

#[test]
fn update_and_forecast_do_not_allocate() {
    // The counter sees an allocation on this thread.
    let before = count();
    let probe = std::hint::black_box(vec![1u8; 16]);
    assert_eq!(count() - before, 1);
    drop(probe);

    let mut map = Map::open([0.0, 0.0], [10.0, 6.0]);
    map.obstacles.push(tandem_map::Shape::Disc {
        center: Vec2::new(6.0, 3.0),
        radius: 0.8,
    });
    let mut pred = Predictor::new(Config::default(), map, 1).unwrap();
    assert_eq!(run(&mut pred), 0);
    assert!(pred.counters().resamples > 0 && pred.counters().rejected_jump > 0);
    let mut cv = ConstantVelocity::new(Config::default()).unwrap();
    assert_eq!(run(&mut cv), 0);
}
