//! `tandem-bench e2e`: the whole pipeline (sim-driver and every stage as
//! separate processes, started by the `tandem` launcher) on the realtime
//! clock, at several rates, idle and under a background CPU load, for the
//! S-MPC and the baseline configuration.
//!
//! Every number comes from the run's own outputs: `summary.json` (deadline
//! misses, late/stale commands, restarts) and `stages/*.json` + `*.hlog`
//! (percentile tables and histograms, nanoseconds). Latencies there are
//! measured from the frame's scheduled tick (`t_origin_ns`), not from when
//! the frame actually went out, so a late tick counts (no coordinated
//! omission). CPU per process: the bench polls `/proc/<pid>/stat` of the
//! launcher and all its descendants every 100 ms.

use crate::child::SelfCommand;
use crate::load::{Load, LoadReport, LoadSpec};
use crate::report::{self, percentile_cells, CpuTracker, ProcCpu};
use anyhow::{bail, Context, Result};
use hdrhistogram::Histogram;
use serde::{Deserialize, Serialize};
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::process::Stdio;
use std::time::{Duration, Instant};
use tandem_launcher::output::JsonArgs;
use tandem_launcher::progress::Progress;
use tandem_pipeline::latency::{Latency, LatencySet, PercentileTable};
use tandem_pipeline::runtime::StageReport;

#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize, clap::ValueEnum)]
#[serde(rename_all = "kebab-case")]
pub enum Controller {
    /// Stochastic MPC with the supervisor.
    Smpc,
    /// Deterministic MPC, no supervisor (`tandem run --baseline`).
    Baseline,
}

#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize, clap::ValueEnum)]
#[serde(rename_all = "kebab-case")]
pub enum LoadCase {
    Idle,
    /// With the background load of `load.rs` on every core.
    Loaded,
}

impl Controller {
    fn name(self) -> &'static str {
        match self {
            Controller::Smpc => "smpc",
            Controller::Baseline => "baseline",
        }
    }
}

impl LoadCase {
    fn name(self) -> &'static str {
        match self {
            LoadCase::Idle => "idle",
            LoadCase::Loaded => "loaded",
        }
    }
}

#[derive(clap::Args, Debug, Clone)]
pub struct E2eArgs {
    /// Pipeline rates, Hz (`--rates 100 200` or `--rates 100,200`).
    #[arg(long, num_args = 1.., value_delimiter = ',', default_values = ["50", "100", "200"])]
    pub rates: Vec<f64>,
    /// Seconds per run. A run also ends 2 s after the scenario's task is
    /// completed (`integrated`: about 108 s), whichever comes first.
    #[arg(long, default_value_t = 20.0)]
    pub duration: f64,
    #[arg(long, value_enum, num_args = 1.., value_delimiter = ',', default_values = ["idle", "loaded"])]
    pub loads: Vec<LoadCase>,
    #[arg(long, value_enum, num_args = 1.., value_delimiter = ',', default_values = ["smpc", "baseline"])]
    pub controllers: Vec<Controller>,
    #[arg(long, default_value = "integrated")]
    pub scenario: String,
    #[arg(long, default_value_t = 1)]
    pub seed: u64,
    /// Background load processes (pinned one per core).
    #[arg(long, default_value_t = 2)]
    pub load_procs: usize,
    /// Busy fraction of each load period.
    #[arg(long, default_value_t = 0.5)]
    pub load_duty: f64,
    #[arg(long, default_value_t = 10.0)]
    pub load_period_ms: f64,
    /// The `tandem` launcher (default: beside this binary, then PATH).
    #[arg(long)]
    pub tandem: Option<PathBuf>,
    #[command(flatten)]
    pub json: JsonArgs,
    /// Folder for the runs, merged HdrHistogram logs and plots.
    #[arg(long, default_value = "bench-out/e2e")]
    pub out: PathBuf,
    #[arg(long)]
    pub no_plots: bool,
}

/// One stage's hop (upstream publish → this stage's receive) and compute
/// (receive → publish).
#[derive(Clone, Debug, Default, Serialize, Deserialize)]
pub struct StageLatency {
    pub stage: String,
    pub hop_ns: PercentileTable,
    pub compute_ns: PercentileTable,
    /// Scheduled tick → this stage's publish (what the pipeline up to and
    /// including this stage costs, the sim-driver's step included).
    pub from_origin_ns: PercentileTable,
    pub deadline_misses: u64,
    pub budget_overruns: u64,
    /// Inputs overwritten before the stage read them.
    pub skipped: u64,
}

#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct E2eRun {
    pub controller: Controller,
    pub load: LoadCase,
    pub rate_hz: f64,
    pub period_us: f64,
    pub duration_s: f64,
    pub run_dir: PathBuf,
    pub cycles: u64,
    /// Sensor frame's scheduled tick → command received by the sim-driver.
    pub e2e_ns: PercentileTable,
    /// Period minus e2e p99.9, µs (negative: the budget is overrun).
    pub budget_left_us: f64,
    pub stages: Vec<StageLatency>,
    /// Per stage, from summary.json (`sim-driver`: commands late).
    pub deadline_misses: BTreeMap<String, u64>,
    pub command_late: u64,
    /// Ticks at which the robots braked on a stale command.
    pub command_stale: u64,
    pub restarts: BTreeMap<String, u32>,
    pub planner_solves: u64,
    pub cpu: Vec<ProcCpu>,
    /// How late the sim-driver woke for its ticks (its tick timer).
    #[serde(default)]
    pub tick_lateness_ns: PercentileTable,
    /// The sim-driver's tick loop thread alone, percent of one core (the
    /// process's figure in `cpu` includes its machine stall probe).
    #[serde(default)]
    pub tick_loop_cpu_percent: f64,
    pub load_cpu_percent: Vec<f64>,
    pub wall_time_s: f64,
    pub hlog: PathBuf,
    pub png: Option<PathBuf>,
}

#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct E2eSettings {
    pub scenario: String,
    pub seed: u64,
    pub duration_s: f64,
    pub load: LoadSpec,
    pub cpus: usize,
    /// `/proc/loadavg` before and after (other work on the machine).
    pub loadavg_before: String,
    pub loadavg_after: String,
    /// Where the launcher and stage binaries every run used were frozen.
    pub binaries: String,
}

#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct E2eReport {
    pub settings: E2eSettings,
    pub runs: Vec<E2eRun>,
    /// Configurations whose run failed, with the reason; the others are
    /// still reported.
    pub failures: Vec<E2eFailure>,
}

#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct E2eFailure {
    pub controller: Controller,
    pub load: LoadCase,
    pub rate_hz: f64,
    pub error: String,
}

const STAGE_ORDER: [&str; 4] = ["perception", "prediction", "planner", "supervisor"];

/// A `tandem run` that ended by itself, whatever became of the task.
fn ran_to_end(status: &std::process::ExitStatus) -> bool {
    use tandem_launcher::exit::ExitCode;
    [
        ExitCode::Success,
        ExitCode::NotCompleted,
        ExitCode::Collision,
    ]
    .iter()
    .any(|c| status.code() == Some(c.code()))
}

/// `tandem-bench e2e`.
pub fn run(a: &E2eArgs, cmd: &SelfCommand) -> Result<E2eReport> {
    let load = checked_load(a)?;
    let tandem = match &a.tandem {
        Some(p) => p.clone(),
        None => tandem_pipeline::process::find_binary("tandem").context(
            "the e2e bench runs the `tandem` launcher; build it with \
             `cargo build --release -p tandem-sim -p tandem-launcher -p tandem-stages`",
        )?,
    };
    std::fs::create_dir_all(&a.out)?;
    let out = std::fs::canonicalize(&a.out)?;
    let snapshot = out.join("bin");
    let tandem = snapshot_binaries(&tandem, &snapshot)?;
    let loadavg_before = report::loadavg();
    let (runs, failures) = run_every_case(a, cmd, &tandem, &out, &load);
    let rep = E2eReport {
        settings: E2eSettings {
            scenario: a.scenario.clone(),
            seed: a.seed,
            duration_s: a.duration,
            load,
            cpus: crate::load::online_cpus(),
            loadavg_before,
            loadavg_after: report::loadavg(),
            binaries: snapshot.display().to_string(),
        },
        runs,
        failures,
    };
    a.json.write_file(&rep)?;
    Ok(rep)
}

/// Checks the duration and rates; the background load they ask for.
fn checked_load(a: &E2eArgs) -> Result<LoadSpec> {
    if !(a.duration.is_finite() && a.duration > 0.0) {
        bail!("--duration must be positive, got {}", a.duration);
    }
    if let Some(r) = a.rates.iter().find(|r| !(r.is_finite() && **r > 0.0)) {
        bail!("--rates: {r} is not a positive rate");
    }
    let load = LoadSpec {
        procs: a.load_procs,
        duty: a.load_duty,
        period_ms: a.load_period_ms,
    };
    load.validate()?;
    Ok(load)
}

/// Every controller × load × rate, one run each; a failed run is reported
/// and the others still run.
fn run_every_case(
    a: &E2eArgs,
    cmd: &SelfCommand,
    tandem: &Path,
    out: &Path,
    load: &LoadSpec,
) -> (Vec<E2eRun>, Vec<E2eFailure>) {
    let mut runs = Vec::new();
    let mut failures = Vec::new();
    let mut index = 0;
    let bar = Progress::bar((a.controllers.len() * a.loads.len() * a.rates.len()) as u64);
    for &controller in &a.controllers {
        for &case in &a.loads {
            for &rate in &a.rates {
                index += 1;
                bar.set_message(format!(
                    "{} {} {rate} Hz, {} s",
                    controller.name(),
                    case.name(),
                    a.duration
                ));
                let result = one_run(a, cmd, tandem, out, load, controller, case, rate, index);
                bar.inc(1);
                match result {
                    Ok(r) => {
                        tracing::info!(
                            "e2e: {} {} {rate} Hz: e2e p50 {} µs, p99.9 {} µs, misses {:?}",
                            controller.name(),
                            case.name(),
                            report::us(r.e2e_ns.p50),
                            report::us(r.e2e_ns.p999),
                            r.deadline_misses
                        );
                        runs.push(r);
                    }
                    Err(e) => {
                        tracing::error!(
                            "e2e: {} {} {rate} Hz failed: {e:#}",
                            controller.name(),
                            case.name()
                        );
                        failures.push(E2eFailure {
                            controller,
                            load: case,
                            rate_hz: rate,
                            error: format!("{e:#}"),
                        });
                    }
                }
            }
        }
    }
    (runs, failures)
}

#[allow(clippy::too_many_arguments)]
fn one_run(
    a: &E2eArgs,
    cmd: &SelfCommand,
    tandem: &Path,
    out: &Path,
    load_spec: &LoadSpec,
    controller: Controller,
    case: LoadCase,
    rate: f64,
    index: usize,
) -> Result<E2eRun> {
    let name = format!("{}-{}-{}hz", controller.name(), case.name(), rate);
    let run_dir = out.join(&name);
    // Stale stage reports of an earlier bench in the same folder would be
    // merged into this run's numbers.
    if run_dir.exists() {
        std::fs::remove_dir_all(&run_dir)
            .with_context(|| format!("clearing {}", run_dir.display()))?;
    }
    let log_path = out.join(format!("{name}.log"));
    let log = std::fs::File::create(&log_path)?;
    let run_id = format!("be{}-{index}", std::process::id());
    let load = match case {
        LoadCase::Idle => None,
        LoadCase::Loaded => {
            let l = Load::start(cmd, load_spec, a.duration + 300.0)?;
            // Let the spinners reach their duty cycle before the run.
            std::thread::sleep(Duration::from_millis(300));
            Some(l)
        }
    };
    let args = tandem_run_args(a, controller, rate, &run_dir, &run_id);
    let t0 = Instant::now();
    let mut child = std::process::Command::new(tandem)
        .args(&args)
        .stdin(Stdio::null())
        .stdout(log.try_clone()?)
        .stderr(log)
        .spawn()
        .with_context(|| format!("starting {}", tandem.display()))?;
    let mut cpu = CpuTracker::new(child.id());
    let limit = Duration::from_secs_f64(a.duration + 120.0);
    let (status, stopped) = wait_within(&mut child, &mut cpu, t0, limit)?;
    let wall_time_s = t0.elapsed().as_secs_f64();
    let load_report = load.map(Load::stop).unwrap_or_default();
    let left = kill_leftovers(&cpu.pids(), &run_id);
    tandem_pipeline::process::remove_run_leftovers(&run_id);
    if !left.is_empty() {
        tracing::warn!(
            "e2e: the launcher left {} process(es) of run {run_id} running; stopped pids {left:?}",
            left.len()
        );
    }
    // `tandem run` says how the task went in its exit code; a run that
    // ended on its --duration without completing it is still a whole run.
    if !ran_to_end(&status) || stopped {
        return Err(run_failed(status, stopped, &log_path));
    }
    collect(
        a,
        &run_dir,
        &name,
        controller,
        case,
        rate,
        cpu.summary(),
        load_report,
        wall_time_s,
    )
}

/// The `tandem run` command line of one case: realtime, quiet, no plots.
fn tandem_run_args(
    a: &E2eArgs,
    controller: Controller,
    rate: f64,
    run_dir: &Path,
    run_id: &str,
) -> Vec<String> {
    let mut args: Vec<String> = vec![
        "run".into(),
        "--scenario".into(),
        a.scenario.clone(),
        "--clock".into(),
        "realtime".into(),
        "--rate".into(),
        rate.to_string(),
        "--duration".into(),
        a.duration.to_string(),
        "--seed".into(),
        a.seed.to_string(),
        "--out".into(),
        run_dir.display().to_string(),
        "--run-id".into(),
        run_id.to_string(),
        "--quiet".into(),
        "--no-plots".into(),
    ];
    if controller == Controller::Baseline {
        args.push("--baseline".into());
    }
    args
}

/// Waits for the launcher while sampling its CPU; past `limit` it gets
/// SIGTERM, and 15 s later SIGKILL. The exit status, and whether it had to
/// be stopped.
fn wait_within(
    child: &mut std::process::Child,
    cpu: &mut CpuTracker,
    t0: Instant,
    limit: Duration,
) -> Result<(std::process::ExitStatus, bool)> {
    let mut terminated_at: Option<Instant> = None;
    let status = loop {
        cpu.poll();
        if let Some(st) = child.try_wait()? {
            break st;
        }
        if t0.elapsed() > limit && terminated_at.is_none() {
            // SAFETY: signal to the launcher we started and have not reaped.
            unsafe { libc::kill(child.id() as i32, libc::SIGTERM) };
            terminated_at = Some(Instant::now());
        }
        if terminated_at.is_some_and(|t| t.elapsed() > Duration::from_secs(15)) {
            let _ = child.kill();
        }
        std::thread::sleep(Duration::from_millis(100));
    };
    Ok((status, terminated_at.is_some()))
}

/// The error of a failed run, with the last lines of its log.
fn run_failed(status: std::process::ExitStatus, stopped: bool, log_path: &Path) -> anyhow::Error {
    let tail = std::fs::read_to_string(log_path).unwrap_or_default();
    let tail: Vec<&str> = tail.lines().rev().take(20).collect();
    anyhow::anyhow!(
        "tandem run failed ({status}{}); last lines of {}:\n{}",
        if stopped {
            ", stopped after the time limit"
        } else {
            ""
        },
        log_path.display(),
        tail.into_iter().rev().collect::<Vec<_>>().join("\n")
    )
}

/// Executables one run starts: the launcher finds the others beside itself.
const BINARIES: [&str; 7] = [
    "tandem",
    "sim-driver",
    "tandem-perception",
    "tandem-prediction",
    "tandem-planner",
    "tandem-supervisor",
    "tandem-recorder",
];

/// Freezes the launcher and the stage binaries beside it into `dir`
/// (hard links, else copies), so every run of one bench uses the same
/// build even while the tree is rebuilt; returns the frozen launcher.
fn snapshot_binaries(tandem: &Path, dir: &Path) -> Result<PathBuf> {
    let src = tandem.parent().context("launcher path has no folder")?;
    if dir.exists() {
        std::fs::remove_dir_all(dir)?;
    }
    std::fs::create_dir_all(dir)?;
    for name in BINARIES {
        let from = if name == "tandem" {
            tandem.to_path_buf()
        } else {
            src.join(name)
        };
        let to = dir.join(name);
        if std::fs::hard_link(&from, &to).is_err() {
            std::fs::copy(&from, &to)
                .with_context(|| format!("copying {} to {}", from.display(), to.display()))?;
        }
    }
    Ok(dir.join("tandem"))
}

/// `tandem-bench e2e` on the command line: tables on stdout; an error
/// (exit 1) after the tables when a configuration failed.
pub fn cli(a: &E2eArgs) -> Result<()> {
    let r = run(a, &SelfCommand::current()?)?;
    a.json.print(&r, || println!("{}", markdown(&r)))?;
    if !r.failures.is_empty() {
        bail!("{} of the e2e runs failed (listed above)", r.failures.len());
    }
    Ok(())
}

/// Stops processes of run `run_id` among `pids` (descendants of the
/// launcher we started) that are still alive after it exited, e.g. stages
/// started before another stage failed at start-up. A pid is only signalled
/// while its command line still names the run, so a reused pid is safe.
fn kill_leftovers(pids: &[u32], run_id: &str) -> Vec<u32> {
    let of_run = |pid: u32| {
        std::fs::read(format!("/proc/{pid}/cmdline"))
            .map(|c| c.split(|&b| b == 0).any(|arg| arg == run_id.as_bytes()))
            .unwrap_or(false)
    };
    let left: Vec<u32> = pids.iter().copied().filter(|&p| of_run(p)).collect();
    for &p in &left {
        // SAFETY: plain signal to a descendant of ours, checked just above.
        unsafe { libc::kill(p as i32, libc::SIGTERM) };
    }
    let t0 = Instant::now();
    while left.iter().any(|&p| of_run(p)) && t0.elapsed() < Duration::from_secs(3) {
        std::thread::sleep(Duration::from_millis(20));
    }
    for &p in left.iter().filter(|&&p| of_run(p)) {
        // SAFETY: as above; it ignored SIGTERM.
        unsafe { libc::kill(p as i32, libc::SIGKILL) };
    }
    left
}

/// Reads one finished run's outputs into an `E2eRun`, writes its merged
/// HdrHistogram log and percentile plot.
#[allow(clippy::too_many_arguments)]
fn collect(
    a: &E2eArgs,
    run_dir: &Path,
    name: &str,
    controller: Controller,
    case: LoadCase,
    rate: f64,
    cpu: Vec<ProcCpu>,
    load: LoadReport,
    wall_time_s: f64,
) -> Result<E2eRun> {
    // Read as plain JSON, only the fields used: the launcher that wrote it
    // may be a newer or older build than this bench.
    let summary: serde_json::Value = serde_json::from_slice(
        &std::fs::read(run_dir.join("summary.json")).context("reading summary.json")?,
    )
    .context("parsing summary.json")?;
    let number = |path: &[&str]| summary_count(&summary, path);
    let deadline_misses: BTreeMap<String, u64> =
        serde_json::from_value(summary_field(&summary, &["deadline_misses"])?.clone())?;
    let restarts: BTreeMap<String, u32> =
        serde_json::from_value(summary_field(&summary, &["restarts"])?.clone())?;
    let (reports, hlogs) = read_stage_outputs(&run_dir.join("stages"))?;
    let e2e_ns = reports
        .iter()
        .filter(|r| r.stage == "sim-driver")
        .filter_map(|r| table(r, "e2e"))
        .max_by_key(|t| t.count)
        .context("no sim-driver report with an e2e histogram")?;
    let (tick_lateness_ns, tick_loop_cpu_percent) = sim_driver_clock(&reports, &summary);
    let stages = stage_latencies(&reports, &deadline_misses);
    let set = merged_latencies(hlogs);
    let hlog = a.out.join(format!("e2e-{name}.hlog"));
    set.write_hlog(&hlog)?;
    let png = if a.no_plots {
        None
    } else {
        let p = a.out.join(format!("e2e-{name}.png"));
        let title = format!(
            "{} {} {rate} Hz, {} s, from the scheduled tick",
            controller.name(),
            case.name(),
            a.duration
        );
        plot_latencies(&p, &title, &set)?;
        Some(p)
    };
    let period_us = 1e6 / rate;
    Ok(E2eRun {
        controller,
        load: case,
        rate_hz: rate,
        period_us,
        duration_s: a.duration,
        run_dir: run_dir.to_path_buf(),
        cycles: number(&["cycles"])?,
        budget_left_us: period_us - e2e_ns.p999 as f64 / 1000.0,
        e2e_ns,
        stages,
        deadline_misses,
        command_late: number(&["command_late"])?,
        command_stale: number(&["command_stale"])?,
        restarts,
        planner_solves: number(&["planner", "solves"])?,
        cpu,
        tick_lateness_ns,
        tick_loop_cpu_percent,
        load_cpu_percent: load.cpu_percent,
        wall_time_s,
        hlog,
        png,
    })
}

/// The sim-driver's tick lateness (from its report) and its tick loop's
/// CPU share (from `summary.json`; NaN from a launcher without it).
fn sim_driver_clock(
    reports: &[StageReport],
    summary: &serde_json::Value,
) -> (PercentileTable, f64) {
    let lateness = reports
        .iter()
        .filter(|r| r.stage == "sim-driver")
        .find_map(|r| table(r, "tick.lateness"))
        .unwrap_or_default();
    let cpu = summary
        .get("tick_loop_cpu_percent")
        .and_then(|v| v.as_f64())
        .unwrap_or(f64::NAN);
    (lateness, cpu)
}

/// The value at `path` (object keys) in `summary.json`.
fn summary_field<'a>(
    summary: &'a serde_json::Value,
    path: &[&str],
) -> Result<&'a serde_json::Value> {
    path.iter()
        .try_fold(summary, |v, k| v.get(k))
        .with_context(|| format!("summary.json has no {}", path.join(".")))
}

/// The count at `path` in `summary.json`.
fn summary_count(summary: &serde_json::Value, path: &[&str]) -> Result<u64> {
    summary_field(summary, path)?
        .as_u64()
        .with_context(|| format!("summary.json: {} is not a count", path.join(".")))
}

/// Histograms with their names, as an HdrHistogram log holds them.
type NamedHistograms = Vec<(String, Histogram<u64>)>;

/// Every process's report (`*.json`) and histograms (`*.hlog`) in a run's
/// `stages/` folder, in file-name order.
fn read_stage_outputs(stages_dir: &Path) -> Result<(Vec<StageReport>, NamedHistograms)> {
    let mut reports: Vec<StageReport> = Vec::new();
    let mut hlogs: NamedHistograms = Vec::new();
    let mut files: Vec<PathBuf> = std::fs::read_dir(stages_dir)
        .with_context(|| format!("reading {}", stages_dir.display()))?
        .flatten()
        .map(|e| e.path())
        .collect();
    files.sort();
    for f in &files {
        match f.extension().and_then(|x| x.to_str()) {
            Some("json") => reports.push(
                serde_json::from_slice(&std::fs::read(f)?)
                    .with_context(|| format!("parsing {}", f.display()))?,
            ),
            Some("hlog") => hlogs.extend(
                tandem_pipeline::latency::read_hlog(&std::fs::read(f)?)
                    .map_err(|e| anyhow::anyhow!("{}: {e}", f.display()))?,
            ),
            _ => {}
        }
    }
    Ok((reports, hlogs))
}

/// The percentile table named `n` of one report.
fn table(r: &StageReport, n: &str) -> Option<PercentileTable> {
    r.latency_ns
        .iter()
        .find(|(k, _)| k == n)
        .map(|(_, t)| t.clone())
}

/// Hop, compute and since-tick tables of each stage that reported, in
/// pipeline order.
fn stage_latencies(
    reports: &[StageReport],
    deadline_misses: &BTreeMap<String, u64>,
) -> Vec<StageLatency> {
    let mut stages = Vec::new();
    for stage in STAGE_ORDER {
        // A restarted or swapped stage leaves several reports: keep the
        // one that ran longest, as the launcher's summary does.
        let Some(r) = reports
            .iter()
            .filter(|r| r.stage == stage)
            .max_by_key(|r| r.stats.cycles)
        else {
            continue;
        };
        stages.push(StageLatency {
            stage: stage.to_string(),
            hop_ns: table(r, &format!("{stage}.hop")).unwrap_or_default(),
            compute_ns: table(r, &format!("{stage}.compute")).unwrap_or_default(),
            from_origin_ns: table(r, &format!("{stage}.from_origin")).unwrap_or_default(),
            deadline_misses: deadline_misses.get(stage).copied().unwrap_or(0),
            budget_overruns: r.stats.budget_overruns,
            skipped: r.stats.skipped,
        });
    }
    stages
}

/// The run's merged log: e2e, then each stage's hop and compute; of each
/// name the largest histogram (the longest-running process of a stage).
fn merged_latencies(hlogs: NamedHistograms) -> LatencySet {
    let mut merged: BTreeMap<String, Histogram<u64>> = BTreeMap::new();
    for (n, h) in hlogs {
        let keep = n == "e2e" || n.ends_with(".hop") || n.ends_with(".compute");
        if keep && merged.get(&n).is_none_or(|m| m.len() < h.len()) {
            merged.insert(n, h);
        }
    }
    let mut set = LatencySet::new(&[]);
    let mut ordered: Vec<String> = vec!["e2e".into()];
    for s in STAGE_ORDER {
        ordered.push(format!("{s}.hop"));
        ordered.push(format!("{s}.compute"));
    }
    for n in &ordered {
        if let Some(h) = merged.get(n) {
            set.items.push(Latency {
                name: n.clone(),
                hist: h.clone(),
            });
        }
    }
    set
}

fn plot_latencies(path: &Path, title: &str, set: &LatencySet) -> Result<()> {
    let curves: Vec<(String, &Histogram<u64>)> = set
        .items
        .iter()
        .map(|l| (l.name.clone(), &l.hist))
        .collect();
    report::percentile_png(path, title, &curves)?;
    Ok(())
}

/// Markdown tables of `tandem-bench e2e`: the settings, then one table per
/// section (end to end, per stage, CPU) and the failed runs.
pub fn markdown(r: &E2eReport) -> String {
    let mut o = String::new();
    push_settings(&mut o, &r.settings);
    push_e2e_table(&mut o, &r.runs);
    push_stage_table(&mut o, &r.runs);
    push_cpu_table(&mut o, &r.runs);
    push_clock_table(&mut o, &r.runs);
    push_failures(&mut o, &r.failures);
    o
}

fn push_settings(o: &mut String, s: &E2eSettings) {
    o.push_str(&format!(
        "### End to end, sensor frame → command (scenario `{}`, realtime clock, {} s per run, {} cores)\n\n\
         Latencies are measured from the frame's scheduled tick (`t_origin_ns`), not from \
         when the frame went out, so a late tick counts (no coordinated omission). Budget \
         left = period − e2e p99.9. Loaded: {} processes, each pinned to a core, busy {:.0} % \
         of every {} ms. Deadline misses: a stage's input deadline (1.5 periods) passed \
         without input; `sim-driver` counts ticks whose previous command had not arrived. \
         Load average before / after: {} / {}.\n\n",
        s.scenario,
        s.duration_s,
        s.cpus,
        s.load.procs,
        s.load.duty * 100.0,
        s.load.period_ms,
        s.loadavg_before,
        s.loadavg_after
    ));
}

fn push_e2e_table(o: &mut String, runs: &[E2eRun]) {
    o.push_str(
        "| controller | load | rate Hz | cycles | e2e p50 µs | p99 µs | p99.9 µs | p99.99 µs | max µs | budget left µs | deadline misses | commands late / stale |\n\
         |---|---|---|---|---|---|---|---|---|---|---|---|\n",
    );
    for run in runs {
        let misses: Vec<String> = run
            .deadline_misses
            .iter()
            .map(|(k, v)| format!("{k} {v}"))
            .collect();
        o.push_str(&format!(
            "| {} | {} | {} | {} | {} | {:.0} | {} | {} / {} |\n",
            run.controller.name(),
            run.load.name(),
            run.rate_hz,
            run.cycles,
            percentile_cells(&run.e2e_ns),
            run.budget_left_us,
            misses.join(", "),
            run.command_late,
            run.command_stale
        ));
    }
}

fn push_stage_table(o: &mut String, runs: &[E2eRun]) {
    o.push_str(
        "\n### Per stage: hop (upstream publish → receive) and compute (receive → publish)\n\n\
         `since tick`: scheduled tick → this stage's publish; for perception, minus its hop \
         and compute, it is the sim-driver's own step before the frame goes out.\n\n\
         | controller | load | rate Hz | stage | hop p50 µs | p99 | p99.9 | p99.99 | max | compute p50 µs | p99 | p99.9 | p99.99 | max | since tick p50 µs | p99.9 µs | misses | budget overruns |\n\
         |---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|\n",
    );
    for run in runs {
        for st in &run.stages {
            o.push_str(&format!(
                "| {} | {} | {} | {} | {} | {} | {} | {} | {} | {} |\n",
                run.controller.name(),
                run.load.name(),
                run.rate_hz,
                st.stage,
                percentile_cells(&st.hop_ns),
                percentile_cells(&st.compute_ns),
                report::us(st.from_origin_ns.p50),
                report::us(st.from_origin_ns.p999),
                st.deadline_misses,
                st.budget_overruns
            ));
        }
    }
}

fn push_clock_table(o: &mut String, runs: &[E2eRun]) {
    o.push_str(
        "\n### The sim-driver's clock (tick timer wake-up after the scheduled tick; tick loop CPU)\n\n\
         | controller | load | rate Hz | ticks | lateness p50 µs | p99 µs | p99.9 µs | max µs | tick loop CPU % |\n\
         |---|---|---|---|---|---|---|---|---|\n",
    );
    for run in runs {
        let t = &run.tick_lateness_ns;
        let us = |ns: u64| format!("{:.0}", ns as f64 / 1000.0);
        o.push_str(&format!(
            "| {} | {} | {} | {} | {} | {} | {} | {} | {:.1} |\n",
            run.controller.name(),
            run.load.name(),
            run.rate_hz,
            t.count,
            us(t.p50),
            us(t.p99),
            us(t.p999),
            us(t.max),
            run.tick_loop_cpu_percent
        ));
    }
}

fn push_cpu_table(o: &mut String, runs: &[E2eRun]) {
    o.push_str(
        "\n### CPU per process (percent of one core over the run; /proc/<pid>/stat)\n\n\
         | controller | load | rate Hz | sim-driver | perception | prediction | planner | supervisor | launcher | load (each) |\n\
         |---|---|---|---|---|---|---|---|---|---|\n",
    );
    for run in runs {
        let of = |n: &str| {
            run.cpu
                .iter()
                .find(|p| p.name == n)
                .map(|p| format!("{:.1}", p.cpu_percent))
                .unwrap_or_else(|| "-".into())
        };
        let load: Vec<String> = run
            .load_cpu_percent
            .iter()
            .map(|c| format!("{c:.0}"))
            .collect();
        o.push_str(&format!(
            "| {} | {} | {} | {} | {} | {} | {} | {} | {} | {} |\n",
            run.controller.name(),
            run.load.name(),
            run.rate_hz,
            of("sim-driver"),
            of("tandem-perception"),
            of("tandem-prediction"),
            of("tandem-planner"),
            of("tandem-supervisor"),
            of("tandem"),
            if load.is_empty() {
                "-".to_string()
            } else {
                load.join(", ")
            }
        ));
    }
}

fn push_failures(o: &mut String, failures: &[E2eFailure]) {
    if !failures.is_empty() {
        o.push_str("\n### Failed runs\n\n");
        for f in failures {
            let first = f.error.lines().next().unwrap_or("");
            o.push_str(&format!(
                "- {} {} {} Hz: {first}\n",
                f.controller.name(),
                f.load.name(),
                f.rate_hz
            ));
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A 3 s run at 50 Hz of both controllers under load, through the real
    /// `tandem` launcher (built beside this test binary).
    #[test]
    fn a_short_e2e_bench_reads_every_stage_and_its_json_has_every_table_field() {
        let out =
            std::env::temp_dir().join(format!("tandem-bench-e2e-test-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&out);
        let json = out.join("e2e.json");
        let a = E2eArgs {
            rates: vec![50.0],
            duration: 3.0,
            loads: vec![LoadCase::Loaded],
            controllers: vec![Controller::Smpc, Controller::Baseline],
            scenario: "integrated".into(),
            seed: 1,
            load_procs: 2,
            load_duty: 0.3,
            load_period_ms: 10.0,
            tandem: None,
            json: JsonArgs {
                json: false,
                json_out: Some(json.clone()),
            },
            out: out.clone(),
            no_plots: false,
        };
        let rep = run(&a, &SelfCommand::for_tests()).unwrap();
        assert!(rep.failures.is_empty(), "{:?}", rep.failures);
        assert_eq!(rep.runs.len(), 2);
        // Every run used the frozen binaries.
        for name in BINARIES {
            assert!(out.join("bin").join(name).is_file(), "{name}");
        }
        for run in &rep.runs {
            assert_run_read_every_stage(run);
        }
        let table = markdown(&rep);
        assert!(table.contains("| smpc | loaded | 50 |"), "{table}");
        assert!(table.contains("| baseline | loaded | 50 |"), "{table}");
        let v: serde_json::Value = serde_json::from_slice(&std::fs::read(&json).unwrap()).unwrap();
        for run in v["runs"].as_array().unwrap() {
            assert_json_run_has_every_table_field(run);
        }
        let parsed: E2eReport = serde_json::from_value(v).unwrap();
        assert_eq!(parsed.runs.len(), 2);
        std::fs::remove_dir_all(&out).unwrap();
    }

    /// One run of the short bench: enough frames, every stage's tables,
    /// the CPU of every process, the load, the merged log and the plot.
    fn assert_run_read_every_stage(run: &E2eRun) {
        // 3 s at 50 Hz: about 150 frames, each with a command.
        assert!(run.cycles >= 100, "{}", run.cycles);
        assert!(run.e2e_ns.count >= 50, "{:?}", run.e2e_ns);
        assert!(report::monotonic(&run.e2e_ns));
        let want: &[&str] = match run.controller {
            Controller::Smpc => &STAGE_ORDER,
            Controller::Baseline => &["perception", "prediction", "planner"],
        };
        let got: Vec<&str> = run.stages.iter().map(|s| s.stage.as_str()).collect();
        assert_eq!(got, want);
        for st in &run.stages {
            assert!(st.compute_ns.count > 0, "{st:?}");
            assert!(report::monotonic(&st.compute_ns) && report::monotonic(&st.hop_ns));
        }
        for exe in [
            "sim-driver",
            "tandem-perception",
            "tandem-planner",
            "tandem",
        ] {
            let p = run.cpu.iter().find(|p| p.name == exe);
            assert!(p.is_some_and(|p| p.cpu_s >= 0.0), "{exe}: {:?}", run.cpu);
        }
        assert!(run.cpu.iter().any(|p| p.cpu_s > 0.0));
        assert_eq!(run.load_cpu_percent.len(), 2);
        assert!(run.load_cpu_percent.iter().all(|&c| c > 0.0));
        let back = tandem_pipeline::latency::read_hlog(&std::fs::read(&run.hlog).unwrap()).unwrap();
        assert_eq!(back[0].0, "e2e");
        assert_eq!(back[0].1.len(), run.e2e_ns.count);
        assert!(std::fs::metadata(run.png.as_ref().unwrap()).unwrap().len() > 1000);
    }

    /// The JSON of one run has every field the tables print.
    fn assert_json_run_has_every_table_field(run: &serde_json::Value) {
        for key in [
            "rate_hz",
            "period_us",
            "cycles",
            "budget_left_us",
            "command_late",
            "command_stale",
        ] {
            assert!(run[key].is_number(), "{key}");
        }
        assert!(run["controller"].is_string() && run["load"].is_string());
        for key in ["count", "p50", "p99", "p999", "p9999", "max"] {
            assert!(run["e2e_ns"][key].is_u64(), "{key}");
        }
        assert!(run["deadline_misses"]["sim-driver"].is_u64());
        for st in run["stages"].as_array().unwrap() {
            assert!(st["stage"].is_string());
            for t in ["hop_ns", "compute_ns", "from_origin_ns"] {
                for key in ["p50", "p99", "p999", "p9999", "max"] {
                    assert!(st[t][key].is_u64(), "{t}.{key}");
                }
            }
            assert!(st["deadline_misses"].is_u64() && st["budget_overruns"].is_u64());
        }
        for p in run["cpu"].as_array().unwrap() {
            assert!(p["name"].is_string() && p["cpu_percent"].is_number());
        }
    }
}
