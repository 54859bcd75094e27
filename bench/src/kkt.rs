//! `tandem-bench kkt`: the interior point's KKT factorisation, the
//! hand-written band Cholesky against faer's dense and sparse Cholesky
//! (`[planner] kkt_factor`). Two tables, both pinned to one core and
//! timed on this thread's CPU clock:
//! - the kernel: one factorisation and two solves (predictor and
//!   corrector share a factor) of an SPD band of `K_y`'s shape, n = 2NH
//!   and lower bandwidth 4N + 1 (H = 20), for N = 2, 3 and 4 robots;
//! - the product: every solve of lockstep recordings replayed as
//!   `solver --recordings` does, once per factorisation, with its CPU time
//!   against the first factorisation's and its cost against that solve's.

use crate::recorded::{pct, pin_to_one_core, replay, stats, RecordedStats, Solve};
use anyhow::{Context, Result};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::Serialize;
use std::path::PathBuf;
use tandem_launcher::output::JsonArgs;
use tandem_pipeline::process::thread_cpu_ns;
use tandem_planner::qp::{BandSystem, KktFactor};

#[derive(clap::Args, Debug)]
pub struct KktArgs {
    #[command(flatten)]
    pub json: JsonArgs,
    /// Lockstep recordings (`recording.mcap` of `tandem run --clock
    /// lockstep`) to replay once per factorisation; without them only the
    /// kernel table is made.
    #[arg(long, num_args = 1..)]
    pub recordings: Vec<PathBuf>,
    /// Factorisations to compare, the first being the reference:
    /// `band`, `faer-dense`, `faer-simplicial`, `faer-supernodal`.
    #[arg(long, num_args = 1.., value_delimiter = ',', default_values = ["band", "faer-dense", "faer-simplicial", "faer-supernodal"])]
    pub factors: Vec<String>,
    /// Timed batches per shape and factorisation in the kernel table.
    #[arg(long, default_value_t = 300)]
    pub batches: usize,
}

/// The kernel time of one factorisation on one shape.
#[derive(Clone, Debug, Serialize)]
pub struct KernelRow {
    pub robots: usize,
    pub n: usize,
    pub bandwidth: usize,
    pub factor: String,
    /// What faer chose (`faer sparse simplicial`, ...).
    pub method: &'static str,
    /// CPU per factorisation + two solves, µs: median and p99 over batches
    /// (each batch's mean), and the median over the first factor's.
    pub p50_us: f64,
    pub p99_us: f64,
    pub ratio_to_first: f64,
}

/// One factorisation over the replayed recordings.
#[derive(Clone, Debug, Serialize)]
pub struct ProductRow {
    pub factor: String,
    pub method: &'static str,
    pub stats: RecordedStats,
    /// Total planner CPU over all solves against the first factorisation's.
    pub total_cpu_ratio: f64,
    /// Median over solves of this solve's CPU / the first's on the same frame.
    pub median_solve_ratio: f64,
    /// Extra CPU per interior-point iteration against the first
    /// factorisation (its total CPU difference over its QP iterations), µs.
    pub extra_us_per_qp_iteration: f64,
    /// |cost − first's cost| / first's cost per frame: p99 and max, and the
    /// share of frames within 1e-6.
    pub cost_rel_diff_p99: f64,
    pub cost_rel_diff_max: f64,
    pub cost_within_1e6: f64,
}

#[derive(Clone, Debug, Serialize)]
pub struct KktReport {
    pub kernel: Vec<KernelRow>,
    pub recordings: Vec<PathBuf>,
    pub product: Vec<ProductRow>,
}

fn parse_factor(s: &str) -> Result<KktFactor> {
    serde_json::from_value(serde_json::Value::String(s.to_string())).with_context(|| {
        format!("--factors: unknown factorisation {s:?} (band, faer-dense, faer-simplicial, faer-supernodal)")
    })
}

/// An SPD band with `K_y`'s scale: a diagonal of 1-10 and off-diagonals
/// small enough for diagonal dominance.
fn template(n: usize, bw: usize, rng: &mut ChaCha8Rng) -> Vec<f64> {
    let mut b = BandSystem::hand_written(n, bw);
    for j in 0..n {
        b.add(j, j, rng.random_range(1.0..10.0) + bw as f64);
        for t in 1..=bw.min(n - 1 - j) {
            b.add(j + t, j, rng.random_range(-0.5..0.5));
        }
    }
    b.data_mut().to_vec()
}

/// CPU per factorisation + two solves, µs: each batch's mean, sorted.
fn time_kernel(
    kind: KktFactor,
    n: usize,
    bw: usize,
    batches: usize,
) -> Result<(Vec<f64>, &'static str)> {
    const PER_BATCH: usize = 50;
    let mut rng = ChaCha8Rng::seed_from_u64(7);
    let a = template(n, bw, &mut rng);
    let rhs: Vec<f64> = (0..n).map(|_| rng.random_range(-1.0..1.0)).collect();
    let mut sys = BandSystem::new(kind, n, bw).context("faer's symbolic analysis")?;
    let mut x = rhs.clone();
    let once = |sys: &mut BandSystem, x: &mut Vec<f64>| -> Result<()> {
        sys.data_mut().copy_from_slice(&a);
        sys.factor().context("factorising the kernel band")?;
        x.copy_from_slice(&rhs);
        sys.solve(x);
        sys.solve(x);
        Ok(())
    };
    for _ in 0..PER_BATCH * 10 {
        once(&mut sys, &mut x)?;
    }
    let mut out = Vec::with_capacity(batches);
    for _ in 0..batches {
        let t0 = thread_cpu_ns();
        for _ in 0..PER_BATCH {
            once(&mut sys, &mut x)?;
        }
        out.push((thread_cpu_ns() - t0) as f64 / PER_BATCH as f64 / 1000.0);
    }
    out.sort_by(f64::total_cmp);
    Ok((out, sys.name()))
}

fn kernel(factors: &[KktFactor], names: &[String], batches: usize) -> Result<Vec<KernelRow>> {
    let mut rows = Vec::new();
    for robots in [2, 3, 4] {
        let (n, bw) = (2 * robots * 20, 4 * robots + 1);
        let mut first = None;
        for (kind, name) in factors.iter().zip(names) {
            let (t, method) = time_kernel(*kind, n, bw, batches.max(1))?;
            let p50 = pct(&t, 0.5);
            let base = *first.get_or_insert(p50);
            rows.push(KernelRow {
                robots,
                n,
                bandwidth: bw,
                factor: name.clone(),
                method,
                p50_us: p50,
                p99_us: pct(&t, 0.99),
                ratio_to_first: p50 / base,
            });
        }
    }
    Ok(rows)
}

fn product(factors: &[KktFactor], names: &[String], files: &[PathBuf]) -> Result<Vec<ProductRow>> {
    let mut runs: Vec<(Vec<Solve>, &'static str)> = Vec::new();
    for kind in factors {
        let mut solves = Vec::new();
        for f in files {
            let r = replay(f, None, &|c| c.kkt_factor = *kind)?;
            tracing::info!("{kind:?}: {}: {} solves", r.label, r.solves.len());
            solves.extend(r.solves);
        }
        // What factors it does not depend on the band's shape.
        let method = BandSystem::new(*kind, 80, 9)
            .context("faer's symbolic analysis")?
            .name();
        runs.push((solves, method));
    }
    let first = &runs[0].0;
    let total = |s: &[Solve]| s.iter().map(|x| x.cpu_ns as f64).sum::<f64>();
    let mut rows = Vec::new();
    for ((solves, method), name) in runs.iter().zip(names) {
        let pairs = || solves.iter().zip(first.iter());
        let mut ratio: Vec<f64> = pairs()
            .map(|(a, b)| a.cpu_ns as f64 / (b.cpu_ns as f64).max(1.0))
            .collect();
        ratio.sort_by(f64::total_cmp);
        let mut cost: Vec<f64> = pairs()
            .map(|(a, b)| {
                (a.status.cost.total - b.status.cost.total).abs()
                    / b.status.cost.total.abs().max(1e-9)
            })
            .collect();
        cost.sort_by(f64::total_cmp);
        let qp_iterations: f64 = solves.iter().map(|s| s.status.qp_iterations as f64).sum();
        let nc = cost.len().max(1) as f64;
        rows.push(ProductRow {
            factor: name.clone(),
            method,
            stats: stats(name, &solves.iter().collect::<Vec<_>>()),
            total_cpu_ratio: total(solves) / total(first).max(1.0),
            median_solve_ratio: pct(&ratio, 0.5),
            extra_us_per_qp_iteration: (total(solves) - total(first))
                / qp_iterations.max(1.0)
                / 1000.0,
            cost_rel_diff_p99: pct(&cost, 0.99),
            cost_rel_diff_max: cost.last().copied().unwrap_or(0.0),
            cost_within_1e6: cost.iter().filter(|d| **d <= 1e-6).count() as f64 / nc,
        });
    }
    Ok(rows)
}

pub fn run(args: &KktArgs) -> Result<()> {
    let factors: Vec<KktFactor> = args
        .factors
        .iter()
        .map(|s| parse_factor(s))
        .collect::<Result<_>>()?;
    pin_to_one_core();
    let report = KktReport {
        kernel: kernel(&factors, &args.factors, args.batches)?,
        recordings: args.recordings.clone(),
        product: if args.recordings.is_empty() {
            Vec::new()
        } else {
            product(&factors, &args.factors, &args.recordings)?
        },
    };
    args.json
        .emit(&report, || println!("{}", markdown(&report)))
}

pub fn markdown(r: &KktReport) -> String {
    let mut s = String::from(
        "### KKT kernel: one factorisation + two solves of an SPD band of K_y's shape (H = 20; pinned, CPU time)\n\n\
         | robots | n | bandwidth | factorisation | method | p50 µs | p99 µs | p50 / first |\n\
         |---|---|---|---|---|---|---|---|\n",
    );
    for k in &r.kernel {
        s.push_str(&format!(
            "| {} | {} | {} | {} | {} | {:.2} | {:.2} | {:.2}x |\n",
            k.robots, k.n, k.bandwidth, k.factor, k.method, k.p50_us, k.p99_us, k.ratio_to_first
        ));
    }
    if r.product.is_empty() {
        return s;
    }
    s.push_str(&format!(
        "\n### The planner on {} recorded product runs, once per factorisation (pinned, CPU time per solve)\n\n\
         | factorisation | method | solves | p50 µs | p99 µs | p99.9 µs | max µs | total CPU / first | median solve / first | extra µs per IPM iteration | QP it mean | converged | fallback | failure | cost vs first: p99 / max rel. diff | within 1e-6 |\n\
         |---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|\n",
        r.recordings.len()
    ));
    for p in &r.product {
        let x = &p.stats;
        s.push_str(&format!(
            "| {} | {} | {} | {:.0} | {:.0} | {:.0} | {:.0} | {:.2}x | {:.2}x | {:.2} | {:.1} | {:.2} % | {:.2} % | {:.2} % | {:.1e} / {:.1e} | {:.1} % |\n",
            p.factor,
            p.method,
            x.solves,
            x.cpu_p50_us,
            x.cpu_p99_us,
            x.cpu_p999_us,
            x.cpu_max_us,
            p.total_cpu_ratio,
            p.median_solve_ratio,
            p.extra_us_per_qp_iteration,
            x.mean_qp_iterations,
            100.0 * x.converged,
            100.0 * x.fallback,
            100.0 * x.failure,
            p.cost_rel_diff_p99,
            p.cost_rel_diff_max,
            100.0 * p.cost_within_1e6,
        ));
    }
    s
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn every_factor_name_parses_and_a_wrong_one_is_named() {
        for s in ["band", "faer-dense", "faer-simplicial", "faer-supernodal"] {
            parse_factor(s).unwrap();
        }
        let e = parse_factor("cholmod").unwrap_err();
        assert!(format!("{e:#}").contains("cholmod"));
    }

    #[test]
    fn the_kernel_table_has_a_row_per_shape_and_factorisation() {
        let names: Vec<String> = ["band", "faer-supernodal"].map(String::from).to_vec();
        let factors: Vec<KktFactor> = names.iter().map(|s| parse_factor(s).unwrap()).collect();
        let rows = kernel(&factors, &names, 2).unwrap();
        assert_eq!(rows.len(), 6);
        assert_eq!((rows[0].n, rows[0].bandwidth), (80, 9));
        assert_eq!((rows[5].n, rows[5].bandwidth), (160, 17));
        assert!(rows.iter().all(|r| r.p50_us > 0.0));
        assert_eq!(rows[0].ratio_to_first, 1.0);
        assert!(markdown(&KktReport {
            kernel: rows,
            recordings: vec![],
            product: vec![]
        })
        .contains("| 4 | 160 | 17 | faer-supernodal | faer sparse supernodal |"));
    }
}
