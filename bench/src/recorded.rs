//! `tandem-bench solver --recordings FILE...`: the planner on the product's
//! own distribution. A lockstep recording (`recording.mcap` of a
//! `tandem run --clock lockstep`) holds every frame's `SensorFrame`,
//! `Forecast` and `Directive`; this replays them through the planner
//! library in frame order, with the inputs the planner stage builds
//! (`tandem_stages::stage::planner::PlanFrame`) and the warm start carried
//! from frame to frame as in the run. Each `plan()` is timed on this
//! thread's CPU clock (and the wall clock), pinned to one core, and checked
//! against the recorded `Command`: a replay that reproduces the run's
//! commands bit for bit solved the very problems the product solved.
//!
//! Lockstep runs plan with iteration caps only (no deadline), so the times
//! here are what each solve needs, not what a realtime budget let it have.

use anyhow::{bail, Context, Result};
use serde::Serialize;
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use tandem_map::Map;
use tandem_pipeline::clock::monotonic_ns;
use tandem_pipeline::process::thread_cpu_ns;
use tandem_pipeline::*;
use tandem_planner::{Controller, PlanOutput, Planner, SolveStatus};
use tandem_recorder::channels::decode;
use tandem_recorder::Recording;
use tandem_stages::stage::planner::PlanFrame;
use tandem_stages::TandemConfig;

/// One replayed solve.
#[derive(Clone, Debug)]
pub struct Solve {
    /// The frame's sim time, seconds.
    pub t_sim: f64,
    pub cpu_ns: u64,
    pub wall_ns: u64,
    pub status: SolveStatus,
}

/// The solves of one recording and how faithfully they reproduced it.
pub struct Replayed {
    /// `scenario seed N` from the recording's metadata.
    pub label: String,
    pub solves: Vec<Solve>,
    /// Frames whose command (kind and velocities, bit for bit) equals the
    /// recorded one, of the frames that have a recorded command.
    pub identical: usize,
    pub compared: usize,
    /// Per solve with a recorded status: |cost − recorded cost| / recorded
    /// cost (0 when the replay reproduces the run).
    pub cost_rel_diff: Vec<f64>,
}

/// A lockstep recording with the planner configuration and map it ran
/// on (`planner_cfg` replacing the recorded `[planner]`), the
/// configuration then passed through `edit`.
fn open(
    path: &Path,
    planner_cfg: Option<&tandem_planner::Config>,
    edit: &dyn Fn(&mut tandem_planner::Config),
) -> Result<(Recording, tandem_planner::Config, Map)> {
    let rec = Recording::open(path).with_context(|| format!("reading {}", path.display()))?;
    let meta = |k: &str| rec.metadata.get(k).cloned().unwrap_or_default();
    if meta("clock") != "lockstep" {
        bail!(
            "{}: a {} recording; only a lockstep recording holds every frame \
             (record one with `tandem run --clock lockstep`)",
            path.display(),
            meta("clock")
        );
    }
    let text = |name: &str| {
        rec.attachment_text(name)
            .with_context(|| format!("{}: no {name} attached", path.display()))
    };
    let mut cfg = match planner_cfg {
        Some(c) => c.clone(),
        None => TandemConfig::parse(&text("config.toml")?, "config.toml (recorded)")?.planner,
    };
    if meta("baseline") == "true" {
        cfg.controller = Controller::Baseline;
    }
    edit(&mut cfg);
    let map: Map = toml::from_str(&text("map.toml")?).context("map.toml (recorded)")?;
    Ok((rec, cfg, map))
}

/// The plan's command equals the recorded one bit for bit.
fn same_command(c: &Command, plan: &PlanOutput, frame: &PlanFrame) -> bool {
    let drive = plan.status.drivable();
    let same_kind = c.kind == if drive { COMMAND_DRIVE } else { COMMAND_BRAKE };
    let mut velocity = [[0.0; 2]; MAX_ROBOTS];
    frame.commands(&plan.u0, &mut velocity);
    let n = (c.n_robots as usize).min(MAX_ROBOTS);
    same_kind
        && (!drive
            || velocity[..n]
                .iter()
                .zip(&c.velocity[..n])
                .all(|(a, b)| a[0].to_bits() == b[0].to_bits() && a[1].to_bits() == b[1].to_bits()))
}

/// Replays the planner's inputs of a lockstep recording, with the
/// recorded planner configuration or `planner_cfg` instead, passed
/// through `edit`.
pub fn replay(
    path: &Path,
    planner_cfg: Option<&tandem_planner::Config>,
    edit: &dyn Fn(&mut tandem_planner::Config),
) -> Result<Replayed> {
    let (rec, cfg, map) = open(path, planner_cfg, edit)?;
    let meta = |k: &str| rec.metadata.get(k).cloned().unwrap_or_default();
    let frames = by_seq::<SensorFrame>(&rec)?;
    let directives = by_seq::<Directive>(&rec)?;
    let commands = by_seq::<Command>(&rec)?;
    let statuses = by_seq::<PlannerStatus>(&rec)?;
    let mut plan_frame = PlanFrame::new(&cfg);
    let mut planner: Option<(usize, Planner)> = None;
    let mut out = Replayed {
        label: format!("{} seed {}", meta("scenario"), meta("seed")),
        solves: Vec::with_capacity(frames.len()),
        identical: 0,
        compared: 0,
        cost_rel_diff: Vec::new(),
    };
    let mut next_directive = directives.range(..).peekable();
    for m in rec.raw(Forecast::SERVICE) {
        let forecast = decode::<Forecast>(&m.data)?;
        let k = forecast.header.seq;
        let Some(frame) = frames.get(&k) else {
            continue;
        };
        // The directives the stage had seen: those of earlier frames.
        while let Some((_, d)) = next_directive.next_if(|(s, _)| **s < k) {
            plan_frame.directive(d);
        }
        let n = PlanFrame::planned_robots(frame);
        if planner.as_ref().is_none_or(|(pn, _)| *pn != n) {
            planner = Some((n, Planner::new(cfg.clone(), n, cfg.horizon)?));
        }
        let (_, p) = planner.as_mut().expect("made above");
        let Some(input) = plan_frame.input(frame, &forecast, &map, None) else {
            continue;
        };
        let (cpu0, wall0) = (thread_cpu_ns(), monotonic_ns());
        let result = p.plan(&input);
        let (cpu1, wall1) = (thread_cpu_ns(), monotonic_ns());
        let Ok(plan) = result else {
            continue; // rejected input: the stage brakes, nothing solved
        };
        if let Some(c) = commands.get(&k) {
            out.compared += 1;
            out.identical += same_command(c, plan, &plan_frame) as usize;
        }
        if let Some(st) = statuses.get(&k) {
            let d = (plan.status.cost.total - st.cost_total).abs() / st.cost_total.abs().max(1e-9);
            out.cost_rel_diff.push(d);
        }
        out.solves.push(Solve {
            t_sim: forecast.header.t_sim,
            cpu_ns: cpu1 - cpu0,
            wall_ns: wall1 - wall0,
            status: plan.status,
        });
    }
    Ok(out)
}

/// A channel's samples by frame seq (the last one of a seq wins).
fn by_seq<T: tandem_recorder::Recorded>(rec: &Recording) -> Result<BTreeMap<u64, Box<T>>> {
    Ok(rec
        .samples::<T>()?
        .into_iter()
        .map(|s| (s.header().seq, s))
        .collect())
}

/// The planner's figures over a set of solves, with the tail split by
/// what made it.
#[derive(Clone, Debug, Default, Serialize)]
pub struct RecordedStats {
    pub label: String,
    pub solves: usize,
    pub cpu_p50_us: f64,
    pub cpu_p99_us: f64,
    pub cpu_p999_us: f64,
    pub cpu_max_us: f64,
    pub wall_p99_us: f64,
    pub converged: f64,
    pub fallback: f64,
    pub failure: f64,
    pub mean_sqp_iterations: f64,
    pub p99_sqp_iterations: u32,
    pub mean_qp_iterations: f64,
    pub p99_qp_iterations: u32,
    /// Of the solves above the CPU p99: the share that used Clarabel, that
    /// failed, and their mean SQP / QP iterations and active rows.
    pub tail_fallback: f64,
    pub tail_failure: f64,
    pub tail_mean_sqp_iterations: f64,
    pub tail_mean_qp_iterations: f64,
    pub tail_mean_active_rows: f64,
    /// Mean active rows over all solves.
    pub mean_active_rows: f64,
}

/// Nearest-rank percentile of sorted values.
pub fn pct<T: Copy + Default>(sorted: &[T], q: f64) -> T {
    if sorted.is_empty() {
        return T::default();
    }
    let i = ((sorted.len() as f64 * q).ceil() as usize).clamp(1, sorted.len()) - 1;
    sorted[i]
}

pub fn stats(label: &str, solves: &[&Solve]) -> RecordedStats {
    let n = solves.len().max(1) as f64;
    let mut cpu: Vec<u64> = solves.iter().map(|s| s.cpu_ns).collect();
    cpu.sort_unstable();
    let mut wall: Vec<u64> = solves.iter().map(|s| s.wall_ns).collect();
    wall.sort_unstable();
    let mut sqp: Vec<u32> = solves.iter().map(|s| s.status.sqp_iterations).collect();
    sqp.sort_unstable();
    let mut qp: Vec<u32> = solves.iter().map(|s| s.status.qp_iterations).collect();
    qp.sort_unstable();
    let p99 = pct(&cpu, 0.99);
    let tail: Vec<&&Solve> = solves.iter().filter(|s| s.cpu_ns > p99).collect();
    let tn = tail.len().max(1) as f64;
    let share = |f: &dyn Fn(&Solve) -> bool, of: &[&&Solve], d: f64| {
        of.iter().filter(|s| f(s)).count() as f64 / d
    };
    let mean = |f: &dyn Fn(&Solve) -> f64, of: &[&&Solve], d: f64| {
        of.iter().map(|s| f(s)).sum::<f64>() / d
    };
    let all: Vec<&&Solve> = solves.iter().collect();
    let us = |ns: u64| ns as f64 / 1000.0;
    RecordedStats {
        label: label.to_string(),
        solves: solves.len(),
        cpu_p50_us: us(pct(&cpu, 0.5)),
        cpu_p99_us: us(p99),
        cpu_p999_us: us(pct(&cpu, 0.999)),
        cpu_max_us: us(cpu.last().copied().unwrap_or(0)),
        wall_p99_us: us(pct(&wall, 0.99)),
        converged: share(&|s| s.status.converged, &all, n),
        fallback: share(&|s| s.status.fallback_used, &all, n),
        failure: share(&|s| s.status.failed(), &all, n),
        mean_sqp_iterations: mean(&|s| s.status.sqp_iterations as f64, &all, n),
        p99_sqp_iterations: pct(&sqp, 0.99),
        mean_qp_iterations: mean(&|s| s.status.qp_iterations as f64, &all, n),
        p99_qp_iterations: pct(&qp, 0.99),
        tail_fallback: share(&|s| s.status.fallback_used, &tail, tn),
        tail_failure: share(&|s| s.status.failed(), &tail, tn),
        tail_mean_sqp_iterations: mean(&|s| s.status.sqp_iterations as f64, &tail, tn),
        tail_mean_qp_iterations: mean(&|s| s.status.qp_iterations as f64, &tail, tn),
        tail_mean_active_rows: mean(&|s| s.status.active_rows as f64, &tail, tn),
        mean_active_rows: mean(&|s| s.status.active_rows as f64, &all, n),
    }
}

/// The recorded-instance report: one row per recording, one per scenario
/// (its seeds pooled) and the pool of all.
#[derive(Clone, Debug, Serialize)]
pub struct RecordedReport {
    pub files: Vec<PathBuf>,
    /// The planner configuration given instead of the recorded one.
    pub config: Option<PathBuf>,
    /// Relative cost difference to the recorded solves: mean, p99, max,
    /// and the share within 1 % (all 0 / 1.0 on the recorded config).
    pub cost_rel_diff_mean: f64,
    pub cost_rel_diff_p99: f64,
    pub cost_rel_diff_max: f64,
    pub cost_within_1_percent: f64,
    /// Commands reproduced bit for bit, of those compared.
    pub identical: usize,
    pub compared: usize,
    pub rows: Vec<RecordedStats>,
    pub target: &'static str,
}

pub const TARGET: &str = "pinned, CPU time: p99 <= 1 ms, p99.9 <= 2 ms, max <= 5 ms, \
     >= 99 % converged, <= 0.5 % fallback, <= 0.1 % failures";

/// Writes one CSV line per solve (`--solves-csv`), to look into the tail.
fn write_csv(path: &Path, runs: &[Replayed]) -> Result<()> {
    let mut out = String::from(
        "recording,t_sim_s,cpu_us,wall_us,sqp_iterations,qp_iterations,active_rows,\
         converged,fallback,failed,out_of_time,person_relaxed,cost,kkt_residual,max_violation\n",
    );
    for r in runs {
        for x in &r.solves {
            let st = &x.status;
            out.push_str(&format!(
                "{},{:.2},{:.1},{:.1},{},{},{},{},{},{},{},{},{:.6},{:.3e},{:.3e}\n",
                r.label,
                x.t_sim,
                x.cpu_ns as f64 / 1000.0,
                x.wall_ns as f64 / 1000.0,
                st.sqp_iterations,
                st.qp_iterations,
                st.active_rows,
                st.converged as u8,
                st.fallback_used as u8,
                st.failed() as u8,
                st.out_of_time as u8,
                st.person_relaxed as u8,
                st.cost.total,
                st.kkt_residual,
                st.max_violation,
            ));
        }
    }
    std::fs::write(path, out).with_context(|| format!("writing {}", path.display()))
}

pub fn run(files: &[PathBuf], csv: Option<&Path>, config: Option<&Path>) -> Result<RecordedReport> {
    let planner_cfg = match config {
        Some(p) => Some(
            TandemConfig::from_file(p)
                .with_context(|| format!("reading {}", p.display()))?
                .planner,
        ),
        None => None,
    };
    let mut runs = Vec::new();
    for f in files {
        let r = replay(f, planner_cfg.as_ref(), &|_| {})?;
        tracing::info!(
            "{}: {} solves, {} of {} commands reproduced",
            r.label,
            r.solves.len(),
            r.identical,
            r.compared
        );
        runs.push(r);
    }
    if let Some(p) = csv {
        write_csv(p, &runs)?;
    }
    let mut rows: Vec<RecordedStats> = runs
        .iter()
        .map(|r| stats(&r.label, &r.solves.iter().collect::<Vec<_>>()))
        .collect();
    let mut by_scenario: BTreeMap<String, Vec<&Solve>> = BTreeMap::new();
    for r in &runs {
        let scenario = r.label.split(" seed ").next().unwrap_or("").to_string();
        by_scenario.entry(scenario).or_default().extend(&r.solves);
    }
    if runs.len() > 1 {
        for (scenario, solves) in &by_scenario {
            rows.push(stats(&format!("{scenario} (pooled)"), solves));
        }
        let all: Vec<&Solve> = runs.iter().flat_map(|r| &r.solves).collect();
        rows.push(stats("all (pooled)", &all));
    }
    let mut diffs: Vec<f64> = runs
        .iter()
        .flat_map(|r| r.cost_rel_diff.iter().copied())
        .collect();
    diffs.sort_by(f64::total_cmp);
    let nd = diffs.len().max(1) as f64;
    Ok(RecordedReport {
        files: files.to_vec(),
        config: config.map(Path::to_path_buf),
        cost_rel_diff_mean: diffs.iter().sum::<f64>() / nd,
        cost_rel_diff_p99: pct(&diffs, 0.99),
        cost_rel_diff_max: diffs.last().copied().unwrap_or(0.0),
        cost_within_1_percent: diffs.iter().filter(|d| **d <= 0.01).count() as f64 / nd,
        identical: runs.iter().map(|r| r.identical).sum(),
        compared: runs.iter().map(|r| r.compared).sum(),
        rows,
        target: TARGET,
    })
}

pub fn markdown(r: &RecordedReport) -> String {
    let mut s = format!(
        "### The planner on recorded product instances ({} recordings; {} of {} commands reproduced bit for bit)\n\n",
        r.files.len(),
        r.identical,
        r.compared
    );
    s.push_str(
        "| instances | solves | CPU p50 µs | p99 µs | p99.9 µs | max µs | wall p99 µs | converged | fallback | failure | SQP it mean / p99 | QP it mean / p99 | active rows |\n\
         |---|---|---|---|---|---|---|---|---|---|---|---|---|\n",
    );
    for x in &r.rows {
        s.push_str(&format!(
            "| {} | {} | {:.0} | {:.0} | {:.0} | {:.0} | {:.0} | {:.2} % | {:.2} % | {:.2} % | {:.2} / {} | {:.1} / {} | {:.1} |\n",
            x.label,
            x.solves,
            x.cpu_p50_us,
            x.cpu_p99_us,
            x.cpu_p999_us,
            x.cpu_max_us,
            x.wall_p99_us,
            100.0 * x.converged,
            100.0 * x.fallback,
            100.0 * x.failure,
            x.mean_sqp_iterations,
            x.p99_sqp_iterations,
            x.mean_qp_iterations,
            x.p99_qp_iterations,
            x.mean_active_rows,
        ));
    }
    s.push_str(
        "\nThe tail: solves above each row's CPU p99.\n\n\
         | instances | tail solves use Clarabel | fail | SQP it | QP it | active rows |\n|---|---|---|---|---|---|\n",
    );
    for x in &r.rows {
        s.push_str(&format!(
            "| {} | {:.0} % | {:.0} % | {:.2} | {:.1} | {:.1} |\n",
            x.label,
            100.0 * x.tail_fallback,
            100.0 * x.tail_failure,
            x.tail_mean_sqp_iterations,
            x.tail_mean_qp_iterations,
            x.tail_mean_active_rows,
        ));
    }
    if let Some(c) = &r.config {
        s.push_str(&format!(
            "\nPlanner configuration of {} instead of the recorded one: cost against the recorded \
             solves, relative difference mean {:.2e}, p99 {:.2e}, max {:.2e}; {:.1} % of solves within 1 %.\n",
            c.display(),
            r.cost_rel_diff_mean,
            r.cost_rel_diff_p99,
            r.cost_rel_diff_max,
            100.0 * r.cost_within_1_percent
        ));
    }
    s.push_str(&format!("\nTarget: {}.\n", r.target));
    s
}

/// Pins this thread to the last core it may run on (as `taskset -c 1`
/// does on two cores), so one solve is not moved between cores; a refusal
/// is logged and the bench runs unpinned.
pub fn pin_to_one_core() {
    // SAFETY: cpu_set_t is plain data; the calls read and write sets we own.
    unsafe {
        let mut set: libc::cpu_set_t = std::mem::zeroed();
        if libc::sched_getaffinity(0, std::mem::size_of::<libc::cpu_set_t>(), &mut set) != 0 {
            tracing::warn!("sched_getaffinity failed: running unpinned");
            return;
        }
        let Some(cpu) = (0..libc::CPU_SETSIZE as usize)
            .rev()
            .find(|&c| libc::CPU_ISSET(c, &set))
        else {
            return;
        };
        let mut one: libc::cpu_set_t = std::mem::zeroed();
        libc::CPU_SET(cpu, &mut one);
        if libc::sched_setaffinity(0, std::mem::size_of::<libc::cpu_set_t>(), &one) != 0 {
            tracing::warn!("could not pin to CPU {cpu}: running unpinned");
        } else {
            tracing::info!("pinned to CPU {cpu}");
        }
    }
}
