//! `tandem-bench solver` (issue 4, item 8): the planner's SQP on its dense
//! interior-point QP against the same SQP with every subproblem solved by
//! Clarabel, on the same instances: solve time p50/p99/max, SQP
//! iterations, converged / fallback / failure fractions, final cost; the
//! warm-started closed loop that produced the instances; and scaling in M
//! (64 → 4096), H (10 → 40), robots (2 → 6) and obstacles (0 → 16).
//!
//! Instances come from a seeded closed loop (a person weaving through a
//! field of discs and rotated boxes, a quarter of them moving, the team
//! following at 50 Hz) recorded with `Planner::export_instance`, or from
//! JSON files (`--instances DIR`); `--export DIR` writes the generated ones.
//! Instances are solved from a cold start (`u = u_prev` held), so they take
//! more iterations than the warm closed loop.

use anyhow::{bail, Context, Result};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use serde::Serialize;
use std::collections::HashMap;
use std::path::{Path, PathBuf};
use tandem_launcher::output::JsonArgs;
use tandem_launcher::progress::Progress;
use tandem_planner::synthetic::{ClosedLoop, FieldSpec};
use tandem_planner::{Config, Instance, Map, Planner, QpBackend, SolveStatus};

#[derive(clap::Args, Debug)]
pub struct SolverArgs {
    #[command(flatten)]
    pub json: JsonArgs,
    /// Solve the JSON instances in this directory (DESIGN section 5 schema)
    /// instead of generating them.
    #[arg(long)]
    pub instances: Option<PathBuf>,
    /// Replay the planner's inputs of these lockstep recordings
    /// (`recording.mcap` of `tandem run --clock lockstep`) through the
    /// planner, pinned to one core, timing each solve on the CPU clock:
    /// the product's own distribution (`recorded.rs`).
    #[arg(long, num_args = 1.., conflicts_with = "instances")]
    pub recordings: Vec<PathBuf>,
    /// With `--recordings`: also write every solve (sim time, CPU time,
    /// iterations, active rows, flags, cost) to this CSV file.
    #[arg(long, requires = "recordings")]
    pub solves_csv: Option<PathBuf>,
    /// With `--recordings`: solve with this configuration's `[planner]`
    /// instead of the recorded one, and report how far each solve's cost
    /// is from the recorded solve's (e.g. fewer SQP iterations).
    #[arg(long, requires = "recordings")]
    pub config: Option<PathBuf>,
    /// Write the generated instances (with the dense solve's solution) here.
    #[arg(long)]
    pub export: Option<PathBuf>,
    /// Seed of the generated closed loops.
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// Instances per configuration (fewer for the large ones).
    #[arg(long, default_value_t = 200)]
    pub count: usize,
    /// Skip the scaling sweep (only the M = 256, H = 20, 2 robots, 8
    /// obstacles configuration).
    #[arg(long)]
    pub no_scaling: bool,
    /// Closed-loop cycles (at 50 Hz) per recorded instance: the loop covers
    /// `count × stride / 5` cycles per seed. Longer loops meet more
    /// obstacles, hence more of the hard tail.
    #[arg(long, default_value_t = 5)]
    pub stride: usize,
    /// A smoke run: 20 instances per configuration.
    #[arg(long)]
    pub quick: bool,
}

/// One generated configuration.
#[derive(Clone, Copy, Debug, Serialize)]
struct Setup {
    m: usize,
    horizon: usize,
    robots: usize,
    obstacles: usize,
}

impl Setup {
    const NOMINAL: Setup = Setup {
        m: 256,
        horizon: 20,
        robots: 2,
        obstacles: 8,
    };

    fn name(&self) -> String {
        format!(
            "m{}_h{}_n{}_o{}",
            self.m, self.horizon, self.robots, self.obstacles
        )
    }
}

/// Statistics of one solver over a set of solves.
#[derive(Clone, Debug, Serialize)]
struct Stats {
    solver: String,
    solves: usize,
    p50_us: u64,
    p99_us: u64,
    max_us: u64,
    mean_sqp_iterations: f64,
    /// SQP iterations of the 99th-percentile and the worst solve.
    p99_sqp_iterations: u32,
    max_sqp_iterations: u32,
    mean_qp_iterations: f64,
    converged: f64,
    fallback: f64,
    failure: f64,
    mean_cost: f64,
}

fn stats(solver: &str, s: &[SolveStatus]) -> Stats {
    let mut t: Vec<u64> = s.iter().map(|s| s.solve_us).collect();
    t.sort_unstable();
    let n = s.len().max(1) as f64;
    let pct = |q: f64| {
        t.get(((t.len() as f64 * q) as usize).min(t.len().saturating_sub(1)))
            .copied()
            .unwrap_or(0)
    };
    let mut it: Vec<u32> = s.iter().map(|s| s.sqp_iterations).collect();
    it.sort_unstable();
    let it_pct = |q: f64| {
        it.get(((it.len() as f64 * q) as usize).min(it.len().saturating_sub(1)))
            .copied()
            .unwrap_or(0)
    };
    Stats {
        solver: solver.to_string(),
        solves: s.len(),
        p50_us: pct(0.5),
        p99_us: pct(0.99),
        max_us: t.last().copied().unwrap_or(0),
        mean_sqp_iterations: s.iter().map(|s| s.sqp_iterations as f64).sum::<f64>() / n,
        p99_sqp_iterations: it_pct(0.99),
        max_sqp_iterations: it.last().copied().unwrap_or(0),
        mean_qp_iterations: s.iter().map(|s| s.qp_iterations as f64).sum::<f64>() / n,
        converged: s.iter().filter(|s| s.converged).count() as f64 / n,
        fallback: s.iter().filter(|s| s.fallback_used).count() as f64 / n,
        failure: s.iter().filter(|s| s.failed()).count() as f64 / n,
        mean_cost: s.iter().map(|s| s.cost.total).sum::<f64>() / n,
    }
}

#[derive(Serialize)]
struct Row {
    label: String,
    setup: Option<Setup>,
    /// Warm-started `plan()` in the closed loop that produced the instances.
    closed_loop: Option<Stats>,
    dense: Stats,
    clarabel: Stats,
    /// Largest relative cost difference between the two solvers' answers
    /// over instances both converged on.
    max_rel_cost_diff: f64,
}

#[derive(Serialize)]
struct Report {
    rows: Vec<Row>,
    target: &'static str,
}

/// A warm closed-loop solve that took at least this many SQP iterations (or
/// the fallback) is kept as a hard instance (the p99 tail).
const HARD_ITERATIONS: u32 = 4;

/// Instances recorded from one closed loop.
struct Generated {
    /// One every `stride` cycles.
    instances: Vec<Instance>,
    /// Every cycle whose warm solve was hard (`HARD_ITERATIONS`).
    hard: Vec<Instance>,
    /// The warm `plan()` statuses of every cycle.
    statuses: Vec<SolveStatus>,
}

/// Runs the closed loop for `setup` and records one instance every
/// `stride` cycles, plus every hard cycle.
fn generate(setup: Setup, count: usize, seed: u64, stride: usize) -> Result<Generated> {
    const RATE_DT: f64 = 0.02;
    const SEEDS: u64 = 5;
    let (h, m, n) = (setup.horizon, setup.m, setup.robots);
    let per_seed = count.div_ceil(SEEDS as usize);
    let mut instances = Vec::with_capacity(count);
    let mut statuses = Vec::new();
    let mut hard = Vec::new();
    for s in 0..SEEDS {
        let rng = ChaCha8Rng::seed_from_u64(seed * 1000 + s);
        let mut planner = Planner::new(Config::default(), n, h).context("planner")?;
        let field = FieldSpec {
            first_x_m: 3.0,
            spacing_m: 1.2,
            jitter_x_m: 0.4,
            row_y_m: 2.4,
            jitter_y_m: 0.3,
        };
        let mut lp = ClosedLoop::new(
            rng,
            Map::open([-5.0, -6.0], [80.0, 6.0]),
            &field,
            setup.obstacles,
            n,
            h,
            m,
            RATE_DT,
        );
        let mut cycle = 0usize;
        let mut recorded = 0;
        while recorded < per_seed && instances.len() < count {
            let out = planner.plan(&lp.input()).context("plan")?;
            let u0 = out.u0.clone();
            // Skip the start-up transient from rest.
            if cycle >= 10 {
                statuses.push(out.status);
                if out.status.sqp_iterations >= HARD_ITERATIONS || out.status.fallback_used {
                    hard.push(planner.export_instance(&lp.tube, m));
                }
                if cycle.is_multiple_of(stride.max(1)) {
                    instances.push(planner.export_instance(&lp.tube, m));
                    recorded += 1;
                }
            }
            lp.advance(&u0);
            cycle += 1;
        }
    }
    Ok(Generated {
        instances,
        hard,
        statuses,
    })
}

/// Both solvers' statuses, their largest relative cost difference, and the
/// instances with the dense solution attached.
struct Solved {
    dense: Vec<SolveStatus>,
    clarabel: Vec<SolveStatus>,
    max_rel: f64,
    instances: Vec<Instance>,
}

/// Solves every instance with both backends; planners are reused per size.
fn solve_all(instances: &[Instance]) -> Result<Solved> {
    let mut planners: HashMap<(usize, usize), Planner> = HashMap::new();
    let (mut dense, mut clarabel) = (Vec::new(), Vec::new());
    let mut max_rel = 0.0f64;
    let mut solved = Vec::with_capacity(instances.len());
    for inst in instances {
        let key = (inst.n_robots(), inst.horizon);
        let planner = match planners.entry(key) {
            std::collections::hash_map::Entry::Occupied(e) => e.into_mut(),
            std::collections::hash_map::Entry::Vacant(e) => {
                e.insert(Planner::new(Config::default(), key.0, key.1)?)
            }
        };
        let d = planner.solve_instance(inst, QpBackend::Dense)?;
        let c = planner.solve_instance(inst, QpBackend::Clarabel)?;
        if d.status.converged && c.status.converged {
            let rel = (d.status.cost.total - c.status.cost.total).abs()
                / d.status.cost.total.abs().max(1e-12);
            max_rel = max_rel.max(rel);
        }
        dense.push(d.status);
        clarabel.push(c.status);
        let mut with = inst.clone();
        with.solution = Some(d.solution);
        solved.push(with);
    }
    Ok(Solved {
        dense,
        clarabel,
        max_rel,
        instances: solved,
    })
}

fn export(dir: &Path, name: &str, instances: &[Instance]) -> Result<()> {
    std::fs::create_dir_all(dir).with_context(|| format!("creating {}", dir.display()))?;
    for (i, inst) in instances.iter().enumerate() {
        let path = dir.join(format!("{name}_{i:04}.json"));
        std::fs::write(&path, inst.to_json())
            .with_context(|| format!("writing {}", path.display()))?;
    }
    Ok(())
}

fn load(dir: &Path) -> Result<Vec<Instance>> {
    let mut paths: Vec<PathBuf> = std::fs::read_dir(dir)
        .with_context(|| format!("reading {}", dir.display()))?
        .filter_map(|e| e.ok().map(|e| e.path()))
        .filter(|p| p.extension().is_some_and(|e| e == "json"))
        .collect();
    paths.sort();
    if paths.is_empty() {
        bail!("no .json instances in {}", dir.display());
    }
    paths
        .iter()
        .map(|p| {
            let text =
                std::fs::read_to_string(p).with_context(|| format!("reading {}", p.display()))?;
            Instance::from_json(&text).with_context(|| format!("parsing {}", p.display()))
        })
        .collect()
}

/// The sweep: the nominal configuration first, then one axis at a time.
fn setups(scaling: bool) -> Vec<Setup> {
    let nom = Setup::NOMINAL;
    let mut v = vec![nom];
    if scaling {
        for m in [64, 1024, 4096] {
            v.push(Setup { m, ..nom });
        }
        for horizon in [10, 40] {
            v.push(Setup { horizon, ..nom });
        }
        for robots in [4, 6] {
            v.push(Setup { robots, ..nom });
        }
        for obstacles in [0, 4, 16] {
            v.push(Setup { obstacles, ..nom });
        }
    }
    v
}

pub fn run(args: &SolverArgs) -> Result<()> {
    if !args.recordings.is_empty() {
        crate::recorded::pin_to_one_core();
        let report = crate::recorded::run(
            &args.recordings,
            args.solves_csv.as_deref(),
            args.config.as_deref(),
        )?;
        return args.json.emit(&report, || {
            println!("{}", crate::recorded::markdown(&report))
        });
    }
    let count = if args.quick { 20 } else { args.count.max(1) };
    let mut rows = Vec::new();
    if let Some(dir) = &args.instances {
        let instances = load(dir)?;
        let solved = solve_all(&instances)?;
        rows.push(Row {
            label: format!("{} ({} files)", dir.display(), instances.len()),
            setup: None,
            closed_loop: None,
            dense: stats("dense IPM", &solved.dense),
            clarabel: stats("Clarabel", &solved.clarabel),
            max_rel_cost_diff: solved.max_rel,
        });
    } else {
        let setups = setups(!args.no_scaling);
        let bar = Progress::bar(setups.len() as u64);
        for setup in setups {
            bar.set_message(setup.name());
            // Large problems: fewer instances (a dense n = 480 QP costs ms).
            let vars = 2 * setup.robots * setup.horizon;
            let count = if vars > 160 { count.min(40) } else { count };
            let Generated {
                instances,
                hard,
                statuses: closed,
            } = generate(setup, count, args.seed, args.stride)?;
            let solved = solve_all(&instances)?;
            if let Some(dir) = &args.export {
                export(dir, &setup.name(), &solved.instances)?;
                export(dir, &format!("hard_{}", setup.name()), &hard)?;
            }
            rows.push(Row {
                label: setup.name(),
                setup: Some(setup),
                closed_loop: Some(stats("closed loop (warm)", &closed)),
                dense: stats("dense IPM", &solved.dense),
                clarabel: stats("Clarabel", &solved.clarabel),
                max_rel_cost_diff: solved.max_rel,
            });
            bar.inc(1);
        }
    }
    let report = Report {
        rows,
        target:
            "M=256, H=20, 2 robots, 8 obstacles: p99 < 1 ms, >= 98 % converged, <= 2 % fallback",
    };
    args.json
        .emit(&report, || println!("{}", markdown(&report)))?;
    Ok(())
}

fn markdown(r: &Report) -> String {
    let mut s = String::new();
    s.push_str("| instances | solver | solves | p50 µs | p99 µs | max µs | SQP it | SQP it p99 / max | QP it | converged | fallback | failure | mean cost |\n");
    s.push_str("|---|---|---|---|---|---|---|---|---|---|---|---|---|\n");
    for row in &r.rows {
        for st in row.closed_loop.iter().chain([&row.dense, &row.clarabel]) {
            s.push_str(&format!(
                "| {} | {} | {} | {} | {} | {} | {:.2} | {} / {} | {:.1} | {:.1} % | {:.1} % | {:.1} % | {:.4} |\n",
                row.label,
                st.solver,
                st.solves,
                st.p50_us,
                st.p99_us,
                st.max_us,
                st.mean_sqp_iterations,
                st.p99_sqp_iterations,
                st.max_sqp_iterations,
                st.mean_qp_iterations,
                100.0 * st.converged,
                100.0 * st.fallback,
                100.0 * st.failure,
                st.mean_cost,
            ));
        }
    }
    s.push_str("\n| instances | max relative cost difference, dense vs Clarabel (both converged) |\n|---|---|\n");
    for row in &r.rows {
        s.push_str(&format!(
            "| {} | {:.2e} |\n",
            row.label, row.max_rel_cost_diff
        ));
    }
    s.push_str(&format!("\nTarget: {}.\n", r.target));
    s
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn generated_instances_round_trip_and_both_solvers_agree() {
        let setup = Setup {
            m: 32,
            horizon: 10,
            robots: 2,
            obstacles: 4,
        };
        let Generated {
            instances,
            statuses: closed,
            ..
        } = generate(setup, 6, 1, 5).unwrap();
        assert_eq!(instances.len(), 6);
        assert!(!closed.is_empty());
        let dir = std::env::temp_dir().join(format!("tandem-bench-solver-{}", std::process::id()));
        export(&dir, "t", &instances).unwrap();
        let loaded = load(&dir).unwrap();
        std::fs::remove_dir_all(&dir).ok();
        assert_eq!(loaded, instances);
        let Solved {
            dense,
            clarabel,
            max_rel,
            ..
        } = solve_all(&loaded).unwrap();
        assert_eq!(dense.len(), 6);
        assert!(dense.iter().all(|s| !s.failed()));
        assert!(clarabel.iter().all(|s| !s.failed()));
        assert!(
            max_rel < 1e-3,
            "dense and Clarabel SQPs disagree: {max_rel}"
        );
        let md = markdown(&Report {
            rows: vec![Row {
                label: setup.name(),
                setup: Some(setup),
                closed_loop: Some(stats("closed loop (warm)", &closed)),
                dense: stats("dense IPM", &dense),
                clarabel: stats("Clarabel", &clarabel),
                max_rel_cost_diff: max_rel,
            }],
            target: "t",
        });
        assert_eq!(
            md.lines()
                .filter(|l| l.starts_with("| m32_h10_n2_o4 | "))
                .count(),
            4
        );
    }
}
