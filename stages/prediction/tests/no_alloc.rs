//! `update` and `forecast_into` allocate nothing after construction: a
//! counting global allocator watches a run of updates and forecasts.

use std::alloc::{GlobalAlloc, Layout, System};
use std::cell::Cell;
use std::sync::atomic::{AtomicUsize, Ordering};
use tandem_prediction::{
    Config, ConstantVelocity, Fix, FixStatus, HumanPredictor, Map, MovingDisc, Predictor, Vec2,
};

struct Counting;

static ALLOCATIONS: AtomicUsize = AtomicUsize::new(0);

thread_local! {
    // Only the test's own thread is counted: the test harness allocates on
    // its threads at any time.
    static COUNTING: Cell<bool> = const { Cell::new(false) };
}

unsafe impl GlobalAlloc for Counting {
    unsafe fn alloc(&self, layout: Layout) -> *mut u8 {
        if COUNTING.with(|c| c.get()) {
            ALLOCATIONS.fetch_add(1, Ordering::Relaxed);
        }
        unsafe { System.alloc(layout) }
    }
    unsafe fn dealloc(&self, ptr: *mut u8, layout: Layout) {
        unsafe { System.dealloc(ptr, layout) }
    }
}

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
    let before = ALLOCATIONS.load(Ordering::Relaxed);
    COUNTING.with(|c| c.set(true));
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
    COUNTING.with(|c| c.set(false));
    ALLOCATIONS.load(Ordering::Relaxed) - before
}

#[test]
fn update_and_forecast_do_not_allocate() {
    // The counter sees an allocation on this thread.
    let before = ALLOCATIONS.load(Ordering::Relaxed);
    COUNTING.with(|c| c.set(true));
    let probe = std::hint::black_box(vec![1u8; 16]);
    COUNTING.with(|c| c.set(false));
    assert_eq!(ALLOCATIONS.load(Ordering::Relaxed) - before, 1);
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
