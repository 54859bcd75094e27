//! Quick timing of the planner in closed loop (not a test, no assertions):
//! a person walks through a field of obstacles, the team follows; the
//! planner runs at 50 Hz on one core. Prints solve-time percentiles,
//! iterations, converged and fallback fractions.
//!
//! `cargo run --release -p tandem-planner --example solve_timing -- [M] [OBSTACLES] [CYCLES] [H] [ROBOTS]`

use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use tandem_planner::synthetic::{ClosedLoop, FieldSpec};
use tandem_planner::{Config, Map, Planner};

/// Nanoseconds this thread has run on a CPU: unlike wall time it does not
/// count time the shared machine gave to other processes.
fn cpu_ns() -> u64 {
    let mut ts = libc::timespec {
        tv_sec: 0,
        tv_nsec: 0,
    };
    // SAFETY: clock_gettime writes into the timespec we own.
    unsafe { libc::clock_gettime(libc::CLOCK_THREAD_CPUTIME_ID, &mut ts) };
    ts.tv_sec as u64 * 1_000_000_000 + ts.tv_nsec as u64
}

fn main() {
    let args: Vec<usize> = std::env::args()
        .skip(1)
        .filter_map(|a| a.parse().ok())
        .collect();
    let m = *args.first().unwrap_or(&256);
    let n_obs = *args.get(1).unwrap_or(&8);
    let cycles = *args.get(2).unwrap_or(&3000);
    let h = *args.get(3).unwrap_or(&20);
    let n_robots = *args.get(4).unwrap_or(&2);
    let rate_dt = 0.02;
    let mut times = Vec::new();
    let mut cpu = Vec::new();
    let mut qp_per_solve = Vec::new();
    let (mut conv, mut fb, mut fail, mut iters, mut qp_iters, mut n) = (0, 0, 0, 0u64, 0u64, 0);
    for seed in 0..5u64 {
        let rng = ChaCha8Rng::seed_from_u64(seed);
        let mut cfg = Config::default();
        if let Some(s) = std::env::var("SIDES").ok().and_then(|v| v.parse().ok()) {
            cfg.polygon_sides = s;
        }
        if let Some(f) = std::env::var("FACET").ok().and_then(|v| v.parse().ok()) {
            cfg.facet_activation = f;
        }
        if let Some(t) = std::env::var("QPTOL").ok().and_then(|v| v.parse().ok()) {
            cfg.tolerances.qp = t;
        }
        if let Some(t) = std::env::var("PRED").ok().and_then(|v| v.parse().ok()) {
            cfg.tolerances.predicted_reduction = t;
        }
        if let Some(t) = std::env::var("KKT").ok().and_then(|v| v.parse().ok()) {
            cfg.tolerances.kkt = t;
        }
        let mut planner = Planner::new(cfg, n_robots, h).unwrap();
        let field = FieldSpec {
            first_x_m: 4.0,
            spacing_m: 3.0,
            jitter_x_m: 0.5,
            row_y_m: 2.6,
            jitter_y_m: 0.3,
        };
        let mut lp = ClosedLoop::new(
            rng,
            Map::open([-5.0, -6.0], [60.0, 6.0]),
            &field,
            n_obs,
            n_robots,
            h,
            m,
            rate_dt,
        );
        for c in 0..cycles / 5 {
            let input = lp.input();
            let c0 = cpu_ns();
            let out = planner.plan(&input).unwrap();
            let c1 = cpu_ns();
            let st = out.status;
            if std::env::var("HIST").is_ok() {
                eprintln!(
                    "H {} {} {} {}",
                    st.sqp_iterations, st.qp_iterations, st.active_rows, st.solve_us
                );
            }
            if !st.converged && std::env::var("SHOW").is_ok() {
                eprintln!("{st:?}");
            }
            if c > 5 {
                times.push(st.solve_us);
                cpu.push((c1 - c0) / 1000);
                n += 1;
                conv += st.converged as usize;
                fb += st.fallback_used as usize;
                fail += st.failure.is_some() as usize;
                iters += st.sqp_iterations as u64;
                qp_iters += st.qp_iterations as u64;
                qp_per_solve.push(st.qp_iterations);
            }
            let u0 = out.u0.clone();
            lp.advance(&u0);
        }
    }
    times.sort_unstable();
    cpu.sort_unstable();
    qp_per_solve.sort_unstable();
    let qp_p99 =
        qp_per_solve[((qp_per_solve.len() as f64 * 0.99) as usize).min(qp_per_solve.len() - 1)];
    let pct = |p: f64| times[((times.len() as f64 * p) as usize).min(times.len() - 1)];
    let cpct = |p: f64| cpu[((cpu.len() as f64 * p) as usize).min(cpu.len() - 1)];
    println!("| M | obstacles | H | robots | solves | wall p50 / p90 / p99 / max µs | CPU p50 / p90 / p99 / max µs | converged | fallback | failure | SQP it | QP it | QP it p99 / max per solve |");
    println!("|---|---|---|---|---|---|---|---|---|---|---|---|---|");
    println!(
        "| {m} | {n_obs} | {h} | {n_robots} | {n} | {} / {} / {} / {} | {} / {} / {} / {} | {:.1} % | {:.1} % | {:.1} % | {:.2} | {:.1} | {} / {} |",
        pct(0.5),
        pct(0.9),
        pct(0.99),
        times[times.len() - 1],
        cpct(0.5),
        cpct(0.9),
        cpct(0.99),
        cpu[cpu.len() - 1],
        100.0 * conv as f64 / n as f64,
        100.0 * fb as f64 / n as f64,
        100.0 * fail as f64 / n as f64,
        iters as f64 / n as f64,
        qp_iters as f64 / n as f64,
        qp_p99,
        qp_per_solve[qp_per_solve.len() - 1]
    );
}
