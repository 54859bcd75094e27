//! Quick timing of the planner in closed loop (not a test, no assertions):
//! a person walks through a field of obstacles, the team follows; the
//! planner runs at 50 Hz on one core. Prints solve-time percentiles,
//! iterations, converged and fallback fractions.
//!
//! `cargo run --release -p tandem-planner --example solve_timing -- [M] [OBSTACLES] [CYCLES] [H] [ROBOTS]`

use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use tandem_planner::synthetic::{ClosedLoop, FieldSpec};
use tandem_planner::{Config, Map, Planner, SolveStatus};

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

/// The command line: `[M] [OBSTACLES] [CYCLES] [H] [ROBOTS]`.
struct Args {
    m: usize,
    n_obs: usize,
    cycles: usize,
    h: usize,
    n_robots: usize,
}

impl Args {
    fn parse() -> Self {
        let args: Vec<usize> = std::env::args()
            .skip(1)
            .filter_map(|a| a.parse().ok())
            .collect();
        Self {
            m: *args.first().unwrap_or(&256),
            n_obs: *args.get(1).unwrap_or(&8),
            cycles: *args.get(2).unwrap_or(&3000),
            h: *args.get(3).unwrap_or(&20),
            n_robots: *args.get(4).unwrap_or(&2),
        }
    }
}

/// The default configuration with the overrides of `SIDES`, `FACET`,
/// `QPTOL`, `PRED` and `KKT` from the environment.
fn config_from_env() -> Config {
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
    cfg
}

/// Every measured solve's times and iterations, and the counts of how
/// the solves ended.
#[derive(Default)]
struct Samples {
    times: Vec<u64>,
    cpu: Vec<u64>,
    qp_per_solve: Vec<u32>,
    conv: usize,
    fb: usize,
    fail: usize,
    iters: u64,
    qp_iters: u64,
    n: usize,
}

impl Samples {
    fn record(&mut self, st: &SolveStatus, cpu_us: u64) {
        self.times.push(st.solve_us);
        self.cpu.push(cpu_us);
        self.n += 1;
        self.conv += st.converged as usize;
        self.fb += st.fallback_used as usize;
        self.fail += st.failure.is_some() as usize;
        self.iters += st.sqp_iterations as u64;
        self.qp_iters += st.qp_iterations as u64;
        self.qp_per_solve.push(st.qp_iterations);
    }
}

/// Seed `seed`'s share (a fifth) of the `cycles` closed-loop solves; all
/// but the first six (the warm-up) are recorded. `HIST` prints every solve's
/// iterations and time, `SHOW` every unconverged status, to stderr.
fn run_seed(seed: u64, args: &Args, rate_dt: f64, samples: &mut Samples) {
    let rng = ChaCha8Rng::seed_from_u64(seed);
    let mut planner = Planner::new(config_from_env(), args.n_robots, args.h).unwrap();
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
        args.n_obs,
        args.n_robots,
        args.h,
        args.m,
        rate_dt,
    );
    for c in 0..args.cycles / 5 {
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
            samples.record(&st, (c1 - c0) / 1000);
        }
        let u0 = out.u0.clone();
        lp.advance(&u0);
    }
}

/// The Markdown table of percentiles, fractions and mean iterations.
fn print_table(args: &Args, s: &mut Samples) {
    let Args {
        m,
        n_obs,
        h,
        n_robots,
        ..
    } = *args;
    let n = s.n;
    s.times.sort_unstable();
    s.cpu.sort_unstable();
    s.qp_per_solve.sort_unstable();
    let (times, cpu, qp_per_solve) = (&s.times, &s.cpu, &s.qp_per_solve);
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
        100.0 * s.conv as f64 / n as f64,
        100.0 * s.fb as f64 / n as f64,
        100.0 * s.fail as f64 / n as f64,
        s.iters as f64 / n as f64,
        s.qp_iters as f64 / n as f64,
        qp_p99,
        qp_per_solve[qp_per_solve.len() - 1]
    );
}

fn main() {
    let args = Args::parse();
    let rate_dt = 0.02;
    let mut samples = Samples::default();
    for seed in 0..5u64 {
        run_seed(seed, &args, rate_dt, &mut samples);
    }
    print_table(&args, &mut samples);
}
