//! The launcher behind `tandem run`: starts every stage and the sim-driver
//! as separate processes of one isolated run, watches them (exit, dead
//! node, stall), restarts a crashed or stalled stage with backoff, swaps a
//! stage on request, shows progress, and merges the outputs into
//! `summary.json`.

use crate::child_logs::ChildLogs;
use crate::contract::{ComputeUs, EventKind, LaunchEvent, Reply, Request, RunStatus, StageStatus};
use crate::progress::Progress;
use anyhow::{bail, Context, Result};
use serde::{Deserialize, Serialize};
use std::collections::BTreeMap;
use std::io::{BufRead, BufReader, Write};
use std::os::unix::net::{UnixListener, UnixStream};
use std::path::{Path, PathBuf};
use std::process::ExitStatus;
use std::sync::atomic::Ordering;
use std::time::{Duration, Instant};
use tandem_bridge::{BridgeReport, Hosts};
use tandem_pipeline::affinity::{self, CpuClaim};
use tandem_pipeline::ipc::RunContext;
use tandem_pipeline::process::{
    alive_nodes, check_shm, clean_dead_nodes, describe_exit, find_binary, remove_run_leftovers,
    RestartPolicy, Supervised, RUN_SHM_BYTES,
};
use tandem_pipeline::registry::{self, RunRecord};
use tandem_pipeline::runtime::{stop_flag, StageReport};
use tandem_pipeline::*;
use tandem_sim::metrics::{LatencySummary, WorldSummary};
use tandem_sim::scenario::Scenario;
use tandem_stages::TandemConfig;

/// Everything `tandem run` needs.
#[derive(Clone, Debug)]
pub struct RunOptions {
    pub scenario: Scenario,
    pub baseline: bool,
    pub clock: ClockMode,
    pub seed: u64,
    pub duration: Option<f64>,
    pub config: TandemConfig,
    pub out: PathBuf,
    pub run_id: String,
    /// Show a live progress line.
    pub progress: bool,
    pub plots: bool,
    /// Record every service into `recording.mcap` (the recorder process).
    pub record: bool,
    /// Serve the live Foxglove view on 127.0.0.1:PORT (the recorder process).
    pub live: Option<u16>,
    /// Overrides of stage binaries (for swaps and tests).
    pub binaries: BTreeMap<String, PathBuf>,
    /// A split run (`--hosts FILE --host NAME`): this host's part only.
    pub split: Option<SplitHost>,
}

/// This host's part of a split run.
#[derive(Clone, Debug)]
pub struct SplitHost {
    pub hosts: Hosts,
    /// The hosts file, for the bridge.
    pub file: PathBuf,
    /// This host's name in it.
    pub host: String,
}

impl SplitHost {
    /// This host runs the sim-driver (and the recorder): it ends the run
    /// and writes `summary.json`.
    pub fn primary(&self) -> bool {
        self.hosts.primary().name == self.host
    }

    fn runs(&self, stage: StageId) -> bool {
        self.hosts.host_of(stage).name == self.host
    }
}

/// What a run returns: the whole run's summary on the sim-driver's host,
/// this host's part on another host of a split run.
#[derive(Clone, Debug)]
pub enum Outcome {
    Run(Box<Summary>),
    Host(Box<HostSummary>),
}

/// `host-<name>.json`: a host of a split run without the sim-driver.
#[derive(Clone, Debug, Serialize, Deserialize, PartialEq)]
pub struct HostSummary {
    pub run: String,
    pub host: String,
    pub run_id: String,
    pub stages: Vec<String>,
    pub deadline_misses: BTreeMap<String, u64>,
    pub latency_us: BTreeMap<String, LatencySummary>,
    pub restarts: BTreeMap<String, u32>,
    pub events: Vec<LaunchEvent>,
    pub bridge: Option<BridgeReport>,
    pub wall_time_s: f64,
    pub interrupted: bool,
}

/// The complete `summary.json`.
#[derive(Clone, Debug, Serialize, Deserialize, PartialEq)]
pub struct Summary {
    pub controller: String,
    pub clock: String,
    pub rate_hz: f64,
    pub run_id: String,
    #[serde(flatten)]
    pub world: WorldSummary,
    pub deadline_misses: BTreeMap<String, u64>,
    pub latency_us: BTreeMap<String, LatencySummary>,
    pub restarts: BTreeMap<String, u32>,
    pub events: Vec<LaunchEvent>,
    pub wall_time_s: f64,
    pub realtime_factor: f64,
    /// SIGINT or SIGTERM stopped the run before its end.
    #[serde(default)]
    pub interrupted: bool,
    /// What the recorder wrote (`recorder.json` in short); absent with
    /// `--no-record` or when the recorder was lost.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub recording: Option<RecordingSummary>,
    /// Lockstep: the CPU the sim-driver and the stages ran on
    /// (`[pipeline] lockstep_pin`); absent when they ran unpinned.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub lockstep_cpu: Option<u32>,
    /// A split run: this host's bridge (peers, clock offset, traffic and
    /// the hop's latency per forwarded service).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub bridge: Option<BridgeReport>,
}

/// The recording of a run, from the recorder's `recorder.json`.
#[derive(Clone, Debug, Serialize, Deserialize, PartialEq)]
pub struct RecordingSummary {
    pub file_bytes: u64,
    /// File size per minute of sim time, MB.
    pub mb_per_sim_minute: f64,
    pub messages: u64,
    /// Samples the recorder lost (seq gaps, writer drops); 0 in lockstep.
    pub lost: u64,
    pub deadline_misses: u64,
    /// The recorder's CPU time as a share of one core over its run.
    pub cpu_share_of_core: f64,
}

/// Reads the recorder's report of a run folder, if there is one.
fn recording_summary(out: &Path, sim_time_s: f64) -> Option<RecordingSummary> {
    let bytes = std::fs::read(out.join("recorder.json")).ok()?;
    let r: tandem_recorder::record::RecorderReport = serde_json::from_slice(&bytes).ok()?;
    Some(RecordingSummary {
        file_bytes: r.file_bytes,
        mb_per_sim_minute: r.file_bytes as f64 * 1e-6 / (sim_time_s / 60.0).max(1e-9),
        messages: r.messages(),
        lost: r.lost(),
        deadline_misses: r.deadline_misses,
        cpu_share_of_core: r.cpu_share_of_core,
    })
}

const STAGES: [StageId; 4] = [
    StageId::Perception,
    StageId::Prediction,
    StageId::Planner,
    StageId::Supervisor,
];

pub fn binary_name(stage: StageId) -> String {
    match stage {
        StageId::SimDriver => "sim-driver".to_string(),
        s => format!("tandem-{}", s.name()),
    }
}

struct StageState {
    stage: StageId,
    proc: Supervised,
    last_health: Instant,
    health: Option<Health>,
}

pub struct Launcher {
    opts: RunOptions,
    ctx: RunContext,
    stages: Vec<StageState>,
    /// The process whose exit ends this host's part of the run: the
    /// sim-driver, or on a host of a split run without it, its bridge
    /// (which exits when the sim-driver's host ends the run).
    lead: Supervised,
    /// A split run's bridge on the sim-driver's host.
    bridge: Option<Supervised>,
    /// The recorder, while it runs; never restarted (it is off the command
    /// path, and a restarted one would miss what happened meanwhile).
    recorder: Option<Supervised>,
    events: Vec<LaunchEvent>,
    started: Instant,
    t_sim: f64,
    sim_k: u64,
    supervisor_state: u64,
    policy: RestartPolicy,
    /// Lockstep: the CPU the chain runs on, claimed for the run.
    cpu_claim: Option<CpuClaim>,
}

impl Launcher {
    fn log(&mut self, stage: &str, kind: EventKind) {
        self.t_sim = self.sim_k as f64 / self.opts.config.pipeline.rate_hz;
        let e = LaunchEvent {
            wall_s: self.started.elapsed().as_secs_f64(),
            t_sim: self.t_sim,
            stage: stage.to_string(),
            what: kind.to_string(),
            kind,
        };
        if e.kind.is_trouble() {
            tracing::warn!("{}: {} (sim {:.2} s)", e.stage, e.what, e.t_sim);
        } else {
            tracing::info!("{}: {} (sim {:.2} s)", e.stage, e.what, e.t_sim);
        }
        self.events.push(e);
    }
}

fn resolve(opts: &RunOptions, name: &str) -> Result<PathBuf> {
    if let Some(p) = opts.binaries.get(name) {
        return Ok(p.clone());
    }
    Ok(find_binary(name)?)
}

/// Removes what crashed earlier runs left behind and says so.
pub fn clean_stale_runs() -> Vec<String> {
    let mut said = Vec::new();
    for (rec, alive) in registry::list() {
        if alive {
            continue;
        }
        let files = remove_run_leftovers(&rec.run_id);
        let nodes = RunContext::new(&rec.run_id)
            .map(|c| clean_dead_nodes(&c))
            .unwrap_or_default();
        registry::unregister(&rec.run_id);
        said.push(format!(
            "cleaned stale resources of crashed run '{}': {} shared-memory files, {} dead nodes",
            rec.run_id,
            files.len(),
            nodes.len()
        ));
    }
    said
}

/// Runs a whole scenario and returns its summary.
/// `SCHED_FIFO` for the launcher thread during a realtime run (two below
/// `pipeline.rt_priority`, under the shadows' one below), reset on drop.
struct LauncherPriority(bool);

impl LauncherPriority {
    fn raise(opts: &RunOptions) -> Self {
        let p = opts.config.pipeline.rt_priority;
        if p == 0 || opts.clock != ClockMode::Realtime {
            return Self(false);
        }
        let prio = p.saturating_sub(2).max(1);
        match tandem_pipeline::runtime::realtime_priority(prio) {
            Ok(()) => Self(true),
            Err(e) => {
                tracing::warn!(
                    "SCHED_FIFO priority {prio} refused ({e}); stages and launcher run under the normal scheduler"
                );
                Self(false)
            }
        }
    }
}

impl Drop for LauncherPriority {
    fn drop(&mut self) {
        if self.0 {
            tandem_pipeline::runtime::normal_scheduler();
        }
    }
}

/// A run on this host alone (`opts.split` is `None`), or the sim-driver's
/// host's part of a split run: the run's summary.
pub fn run(opts: RunOptions) -> Result<Summary> {
    match run_part(opts)? {
        Outcome::Run(s) => Ok(*s),
        Outcome::Host(h) => bail!(
            "host '{}' has no sim-driver: its part of run '{}' has no run summary",
            h.host,
            h.run
        ),
    }
}

/// This host's part of a run: the whole run, or in a split run, the
/// stages (and bridge) the hosts file puts here.
pub fn run_part(mut opts: RunOptions) -> Result<Outcome> {
    if let Some(split) = &opts.split {
        split.hosts.host(&split.host)?;
        opts.run_id = split.hosts.local_run_id(&split.host);
    }
    for note in crate::team::fit_to_team(&mut opts.config, &opts.scenario.team) {
        tracing::info!("{note}");
    }
    let out = &opts.out;
    std::fs::create_dir_all(out)
        .with_context(|| format!("creating output folder {}", out.display()))?;
    let out = std::fs::canonicalize(out)?;
    prepare_machine(&opts)?;
    // The launcher itself (swap handshakes, crash and stall detection)
    // runs just below the stages' priority in a realtime run, so a loaded
    // machine delays neither; back to normal when the run ends (plots).
    let _launcher_priority = LauncherPriority::raise(&opts);
    let ctx = RunContext::new(&opts.run_id)?;
    let files = RunFiles::write(&opts, &out)?;
    let common = common_args(&opts, &out);
    let mut stages = stage_processes(&opts, &common, &files)?;
    let mut bridge = bridge_process(&opts, &out, &files)?;
    let primary = opts.split.as_ref().is_none_or(SplitHost::primary);
    let (mut lead, mut recorder) = if primary {
        (
            sim_process(&opts, &common, &files)?,
            recorder_process(&opts, &common, &files, &out)?,
        )
    } else {
        // This host ends its part when its bridge hears the end of the run.
        (bridge.take().expect("a split run has a bridge"), None)
    };
    let cpu_claim = pin_lockstep_chain(
        &opts,
        &mut stages,
        &mut lead,
        bridge.as_mut(),
        recorder.as_mut(),
    );

    registry::register(&RunRecord {
        run_id: opts.run_id.clone(),
        launcher_pid: std::process::id() as i32,
        out_dir: out.clone(),
        scenario: opts.scenario.name.clone(),
        rate_hz: opts.config.pipeline.rate_hz,
        clock: clock_name(opts.clock).to_string(),
    })?;
    let socket = registry::socket_path(&opts.run_id);
    let _ = std::fs::remove_file(&socket);
    let listener =
        UnixListener::bind(&socket).with_context(|| format!("binding {}", socket.display()))?;
    listener.set_nonblocking(true)?;

    let policy = RestartPolicy {
        max_restarts: opts.config.pipeline.max_restarts,
        ..RestartPolicy::default()
    };
    let mut l = Launcher {
        ctx,
        stages,
        lead,
        bridge,
        recorder,
        events: Vec::new(),
        started: Instant::now(),
        t_sim: 0.0,
        sim_k: 0,
        supervisor_state: 0,
        policy,
        cpu_claim,
        opts,
    };
    let result = l.supervise(&listener, &out);
    if result.is_err() {
        // Never leave a failed run's processes behind.
        l.lead.stop(Duration::from_secs(2));
        if let Some(b) = &mut l.bridge {
            b.stop(Duration::from_secs(2));
        }
        for s in &mut l.stages {
            s.proc.stop(Duration::from_secs(2));
        }
        if let Some(r) = &mut l.recorder {
            r.stop(Duration::from_secs(5));
        }
    }
    registry::unregister(&l.opts.run_id);
    // Every process of the run has exited: whatever a killed stage left in
    // shared memory goes now.
    remove_run_leftovers(&l.opts.run_id);
    result
}

/// Where lockstep runs claim their CPU (`affinity::CpuClaim`): one
/// folder for the machine, whatever `TANDEM_RUN_DIR` says, since the CPUs
/// are the machine's.
const CPU_CLAIMS_DIR: &str = "/tmp/tandem/cpus";

/// Lockstep: the chain (sim-driver and stages, and later their
/// replacements) on one claimed CPU, the recorder on the others
/// (`tandem_pipeline::affinity` says why). `None`: the run is realtime,
/// `[pipeline] lockstep_pin` is off, the machine has one CPU, or every CPU
/// is claimed by another lockstep run; the processes then run unpinned.
fn pin_lockstep_chain(
    opts: &RunOptions,
    stages: &mut [StageState],
    lead: &mut Supervised,
    bridge: Option<&mut Supervised>,
    recorder: Option<&mut Supervised>,
) -> Option<CpuClaim> {
    if opts.clock != ClockMode::Lockstep || !opts.config.pipeline.lockstep_pin {
        return None;
    }
    let allowed = match affinity::allowed_cpus() {
        Ok(c) if c.len() >= 2 => c,
        Ok(_) => return None,
        Err(e) => {
            tracing::warn!("sched_getaffinity: {e}; the lockstep chain runs unpinned");
            return None;
        }
    };
    // From the last CPU down; any order works, a run needs only one.
    let candidates: Vec<u32> = allowed.iter().rev().copied().collect();
    let claim = match CpuClaim::take(Path::new(CPU_CLAIMS_DIR), &candidates) {
        Ok(Some(c)) => c,
        Ok(None) => {
            tracing::info!("every CPU runs another lockstep run's chain: this one runs unpinned");
            return None;
        }
        Err(e) => {
            tracing::warn!(
                "claiming a CPU in {CPU_CLAIMS_DIR}: {e}; the lockstep chain runs unpinned"
            );
            return None;
        }
    };
    for s in stages.iter_mut() {
        s.proc.cpus = vec![claim.cpu];
    }
    lead.cpus = vec![claim.cpu];
    // A split run's bridge is part of the chain: frames go out and
    // commands come in through it.
    if let Some(b) = bridge {
        b.cpus = vec![claim.cpu];
    }
    if let Some(r) = recorder {
        r.cpus = allowed
            .iter()
            .copied()
            .filter(|&c| c != claim.cpu)
            .collect();
    }
    tracing::info!(
        "lockstep: {} and stages on CPU {}, the recorder on the others",
        lead.name,
        claim.cpu
    );
    Some(claim)
}

/// Before a run: stale runs cleaned, shared memory checked, the live port
/// free, and our own run id's leftovers (of a killed launcher) removed.
fn prepare_machine(opts: &RunOptions) -> Result<()> {
    for msg in clean_stale_runs() {
        tracing::info!("{msg}");
    }
    // A missing or full /dev/shm: one clear error before any stage starts.
    check_shm(std::path::Path::new("/dev/shm"), RUN_SHM_BYTES)
        .context("shared memory for the run's iceoryx2 services")?;
    if let Some(port) = opts.live {
        check_live_port(port)?;
    }
    let stale = remove_run_leftovers(&opts.run_id);
    if !stale.is_empty() {
        tracing::info!(
            "removed {} stale files of an earlier run '{}'",
            stale.len(),
            opts.run_id
        );
    }
    Ok(())
}

/// A busy `--live` port fails the run before anything starts (the
/// recorder would otherwise only log it). Port 0 asks for any free port.
fn check_live_port(port: u16) -> Result<()> {
    if port == 0 {
        return Ok(());
    }
    std::net::TcpListener::bind(("127.0.0.1", port))
        .map(drop)
        .with_context(|| format!("--live {port}: 127.0.0.1:{port} is not free; pick another port"))
}

/// The files a run's processes read, written into its folder.
struct RunFiles {
    config: PathBuf,
    map: PathBuf,
    scenario: PathBuf,
    logs: PathBuf,
}

impl RunFiles {
    fn write(opts: &RunOptions, out: &Path) -> Result<Self> {
        let files = Self {
            config: out.join("config.toml"),
            map: out.join("map.toml"),
            scenario: out.join("scenario.toml"),
            logs: out.join("logs"),
        };
        std::fs::write(&files.config, opts.config.to_toml())?;
        std::fs::write(&files.map, toml::to_string_pretty(&opts.scenario.map)?)?;
        std::fs::write(&files.scenario, toml::to_string_pretty(&opts.scenario)?)?;
        std::fs::create_dir_all(&files.logs)?;
        Ok(files)
    }

    /// The arguments of a stage process that name the files and the seed.
    fn stage_args(&self, seed: u64) -> Vec<String> {
        vec![
            "--config".into(),
            self.config.display().to_string(),
            "--map".into(),
            self.map.display().to_string(),
            "--seed".into(),
            seed.to_string(),
        ]
    }
}

fn clock_name(clock: ClockMode) -> &'static str {
    match clock {
        ClockMode::Realtime => "realtime",
        ClockMode::Lockstep => "lockstep",
    }
}

/// The runtime arguments every process of the run gets (`StageArgs`).
fn common_args(opts: &RunOptions, out: &Path) -> Vec<String> {
    runtime_args(&opts.config, &opts.run_id, opts.clock, out)
}

/// The `StageArgs` command line of a process of run `run_id` (also used by
/// `tandem replay` for its fresh pipeline).
pub fn runtime_args(
    config: &TandemConfig,
    run_id: &str,
    clock: ClockMode,
    out: &Path,
) -> Vec<String> {
    let p = &config.pipeline;
    let wait = match p.wait {
        WaitStrategy::Block => "block",
        WaitStrategy::SpinThenBlock => "spin-then-block",
        WaitStrategy::BusyPoll => "busy-poll",
    };
    [
        "--run-id",
        run_id,
        "--rate",
        &p.rate_hz.to_string(),
        "--clock",
        clock_name(clock),
        "--out",
        &out.display().to_string(),
        "--wait",
        wait,
        "--spin-us",
        &p.spin_us.to_string(),
        "--deadline-periods",
        &p.deadline_periods.to_string(),
        "--budget-periods",
        &p.budget_periods.to_string(),
        "--rt-priority",
        &p.rt_priority.to_string(),
    ]
    .iter()
    .map(|s| s.to_string())
    .collect()
}

/// The stage processes of the run (no supervisor for the baseline), not
/// started yet.
fn stage_processes(
    opts: &RunOptions,
    common: &[String],
    files: &RunFiles,
) -> Result<Vec<StageState>> {
    let mut stages = Vec::new();
    for s in STAGES {
        if s == StageId::Supervisor && opts.baseline {
            continue;
        }
        if opts.split.as_ref().is_some_and(|sp| !sp.runs(s)) {
            continue;
        }
        let path = resolve(opts, &binary_name(s))?;
        let mut args = common.to_vec();
        args.extend(files.stage_args(opts.seed));
        if s == StageId::Planner && opts.baseline {
            args.push("--baseline".into());
        }
        stages.push(StageState {
            stage: s,
            proc: Supervised::new(
                s.name(),
                path,
                args,
                Some(files.logs.join(format!("{}.log", s.name()))),
            ),
            last_health: Instant::now(),
            health: None,
        });
    }
    Ok(stages)
}

/// The recorder process of the run (not started yet), unless neither a
/// recording nor a live view was asked for. It gets the run's files as
/// attachments, so a recording alone is enough to replay the run.
fn recorder_process(
    opts: &RunOptions,
    common: &[String],
    files: &RunFiles,
    out: &Path,
) -> Result<Option<Supervised>> {
    if !opts.record && opts.live.is_none() {
        return Ok(None);
    }
    // Only --run-id, --rate, --clock and --out of the common arguments.
    let mut args: Vec<String> = common[..8].to_vec();
    if !opts.record {
        args.push("--no-file".into());
    }
    if let Some(port) = opts.live {
        args.extend(["--live".to_string(), port.to_string()]);
    }
    for f in [&files.config, &files.map, &files.scenario] {
        args.extend(["--attach".to_string(), f.display().to_string()]);
    }
    for (k, v) in [
        ("scenario", opts.scenario.name.clone()),
        ("seed", opts.seed.to_string()),
        ("baseline", opts.baseline.to_string()),
    ] {
        args.extend(["--meta".to_string(), format!("{k}={v}")]);
    }
    let _ = out;
    Ok(Some(Supervised::new(
        "recorder",
        resolve(opts, "tandem-recorder")?,
        args,
        Some(files.logs.join("recorder.log")),
    )))
}

/// A split run's bridge process (not started yet); `None` otherwise.
fn bridge_process(opts: &RunOptions, out: &Path, files: &RunFiles) -> Result<Option<Supervised>> {
    let Some(split) = &opts.split else {
        return Ok(None);
    };
    let p = &opts.config.pipeline;
    // The link is lost when the peer is silent for as long as a command
    // may be old before the robots brake.
    let link_timeout_ms = (p.command_timeout_periods as f64 * 1e3 / p.rate_hz).ceil() as u64;
    let args = vec![
        "--hosts".into(),
        split.file.display().to_string(),
        "--host".into(),
        split.host.clone(),
        "--out".into(),
        out.display().to_string(),
        "--link-timeout-ms".into(),
        link_timeout_ms.to_string(),
    ];
    Ok(Some(Supervised::new(
        "bridge",
        resolve(opts, "tandem-bridge")?,
        args,
        Some(files.logs.join("bridge.log")),
    )))
}

/// The sim-driver process of the run, not started yet.
fn sim_process(opts: &RunOptions, common: &[String], files: &RunFiles) -> Result<Supervised> {
    let p = &opts.config.pipeline;
    let mut sim_args = common.to_vec();
    sim_args.extend([
        "--scenario-file".to_string(),
        files.scenario.display().to_string(),
        "--seed".into(),
        opts.seed.to_string(),
        "--command-timeout-periods".into(),
        p.command_timeout_periods.to_string(),
        "--machine-probe-ms".into(),
        p.machine_probe_ms.to_string(),
    ]);
    if let Some(d) = opts.duration {
        sim_args.extend(["--duration".to_string(), d.to_string()]);
    }
    if !opts.baseline {
        sim_args.push("--supervisor".into());
    }
    if opts.record && opts.clock == ClockMode::Lockstep {
        sim_args.push("--await-recorder".into());
    }
    Ok(Supervised::new(
        "sim-driver",
        resolve(opts, "sim-driver")?,
        sim_args,
        Some(files.logs.join("sim-driver.log")),
    ))
}

impl Launcher {
    fn supervise(&mut self, listener: &UnixListener, out: &Path) -> Result<Outcome> {
        let node = self
            .ctx
            .node(StageId::Aux, &format!("launcher-{}", std::process::id()))?;
        let health_in = In::<Health>::new(&node)?;
        let control_out = Out::<Control>::new(&node)?;
        // Swaps hand over at a frame just ahead of the newest one.
        let frames_in = In::<SensorFrame>::new(&node)?;
        let stop = stop_flag();

        self.start_recorder();
        self.start_stages(out)?;
        // Wait a moment for every subscriber to connect before the first frame.
        std::thread::sleep(Duration::from_millis(100));
        if self.bridge.is_some() {
            self.start_bridge(out)?;
        }
        let pid = self.lead.spawn(&[])?;
        let lead = self.lead.name.clone();
        self.log(&lead, EventKind::Started { pid });
        for s in &mut self.stages {
            s.last_health = Instant::now();
        }

        let progress = self.opts.progress.then(Progress::spinner);
        let mut child_logs = ChildLogs::new(&out.join("logs"));
        let mut logs_read = Instant::now();
        let stall = Duration::from_secs_f64(self.opts.config.pipeline.stall_timeout_s);
        let mut interrupted = false;
        let lead_status = loop {
            if stop.load(Ordering::Relaxed) && !interrupted {
                interrupted = true;
                self.log("launcher", EventKind::Interrupted);
                self.lead.signal(libc::SIGTERM);
            }
            if let Some(st) = self.lead.poll_exit() {
                break st;
            }
            while let Ok(Some(h)) = health_in.receive() {
                let h = *h.payload();
                self.on_health(&h);
            }
            while let Ok(Some(f)) = frames_in.receive() {
                self.sim_k = self.sim_k.max(f.payload().header.seq);
            }
            self.t_sim = self.sim_k as f64 / self.opts.config.pipeline.rate_hz;
            self.watch_stages(stall, out)?;
            self.watch_recorder();
            while let Ok((stream, _)) = listener.accept() {
                self.serve(stream, &control_out, &health_in, &frames_in);
            }
            if let Some(pb) = &progress {
                pb.set_message(self.progress_line());
            }
            if logs_read.elapsed() > Duration::from_millis(200) {
                child_logs.forward();
                logs_read = Instant::now();
            }
            std::thread::sleep(Duration::from_millis(5));
        };
        drop(progress);
        if !lead_status.success() {
            self.log(
                &lead,
                EventKind::Exited {
                    exit: describe_exit(&lead_status),
                },
            );
        }
        self.stop_stages();
        // Stopping the sim-driver's host's bridge ends the other hosts'
        // parts of the run.
        if let Some(b) = &mut self.bridge {
            b.stop(Duration::from_secs(5));
        }
        self.stop_recorder();
        // What the children logged up to their exit.
        child_logs.forward();
        if self.opts.split.as_ref().is_some_and(|s| !s.primary()) {
            let summary = self.write_host_summary(out, interrupted)?;
            if !lead_status.success() && !interrupted {
                let log = out.join("logs").join("bridge.log");
                let tail = std::fs::read_to_string(&log).unwrap_or_default();
                bail!(
                    "the bridge exited ({}):\n{}",
                    describe_exit(&lead_status),
                    tail.trim()
                );
            }
            return Ok(Outcome::Host(Box::new(summary)));
        }
        Ok(Outcome::Run(Box::new(
            self.write_summary(out, interrupted)?,
        )))
    }

    /// The sim-driver's host of a split run: starts its bridge and waits
    /// until every other host's bridge said hello with this host's message
    /// layout (so no host misses the first frames), at most the hosts
    /// file's `peer_wait_s`.
    fn start_bridge(&mut self, out: &Path) -> Result<()> {
        let Some(split) = self.opts.split.clone() else {
            return Ok(());
        };
        let Some(b) = &mut self.bridge else {
            return Ok(());
        };
        let pid = b.spawn(&[])?;
        self.log("bridge", EventKind::Started { pid });
        let report_path = BridgeReport::path(out, &split.host);
        let t0 = Instant::now();
        let peer_wait = Duration::from_secs_f64(split.hosts.peer_wait_s);
        loop {
            let report: Option<BridgeReport> = std::fs::read(&report_path)
                .ok()
                .and_then(|b| serde_json::from_slice(&b).ok());
            if let Some(r) = &report {
                if let Some(e) = r.incompatible_peer() {
                    bail!("{e}");
                }
                if r.peers_ready() {
                    return Ok(());
                }
            }
            if let Some(st) = self.bridge.as_mut().and_then(|b| b.poll_exit()) {
                let log = out.join("logs").join("bridge.log");
                let tail = std::fs::read_to_string(&log).unwrap_or_default();
                bail!(
                    "the bridge exited during start-up ({}):\n{}",
                    describe_exit(&st),
                    tail.trim()
                );
            }
            if t0.elapsed() > peer_wait {
                let waiting: Vec<String> = split
                    .hosts
                    .hosts
                    .iter()
                    .filter(|h| h.name != split.host)
                    .filter(|h| {
                        !report
                            .as_ref()
                            .and_then(|r| r.peers.get(&h.name))
                            .is_some_and(|p| p.seen)
                    })
                    .map(|h| format!("'{}'", h.name))
                    .collect();
                bail!(
                    "host {} did not answer within {} s (endpoints {}): start `tandem run --hosts {} \
                     --host NAME` with the same scenario and config there",
                    waiting.join(", "),
                    split.hosts.peer_wait_s,
                    split
                        .hosts
                        .hosts
                        .iter()
                        .flat_map(|h| h.listen.iter())
                        .cloned()
                        .collect::<Vec<_>>()
                        .join(", "),
                    split.file.display()
                );
            }
            std::thread::sleep(Duration::from_millis(50));
        }
    }

    /// Each stage's restarts so far.
    fn restarts(&self) -> BTreeMap<String, u32> {
        self.stages
            .iter()
            .map(|s| (s.stage.name().to_string(), s.proc.restarts))
            .collect()
    }

    /// `host-<name>.json` of a host without the sim-driver: its stages'
    /// figures, restarts and events, and its bridge's report.
    fn write_host_summary(&self, out: &Path, interrupted: bool) -> Result<HostSummary> {
        let split = self.opts.split.as_ref().expect("a split run");
        let (deadline_misses, latency_us) = stage_reports(out);
        let bridge = std::fs::read(BridgeReport::path(out, &split.host))
            .ok()
            .and_then(|b| serde_json::from_slice(&b).ok());
        let summary = HostSummary {
            run: split.hosts.run.clone(),
            host: split.host.clone(),
            run_id: self.opts.run_id.clone(),
            stages: self
                .stages
                .iter()
                .map(|s| s.stage.name().to_string())
                .collect(),
            deadline_misses,
            latency_us,
            restarts: self.restarts(),
            events: self.events.clone(),
            bridge,
            wall_time_s: self.started.elapsed().as_secs_f64(),
            interrupted,
        };
        std::fs::write(
            out.join(format!("host-{}.json", split.host)),
            serde_json::to_vec_pretty(&summary)?,
        )?;
        Ok(summary)
    }

    /// Starts every stage process and waits until each one's node is up
    /// (at most 20 s; a stage that exits meanwhile fails the run with its
    /// log's tail), so that no stage misses the first frames.
    fn start_stages(&mut self, out: &Path) -> Result<()> {
        for i in 0..self.stages.len() {
            let pid = self.stages[i].proc.spawn(&[])?;
            let name = self.stages[i].stage.name().to_string();
            self.log(&name, EventKind::Started { pid });
        }
        let t0 = Instant::now();
        loop {
            let alive = alive_nodes(&self.ctx);
            let missing: Vec<&str> = self
                .stages
                .iter()
                .map(|s| s.stage.name())
                .filter(|n| !alive.iter().any(|(a, _)| a == &format!("tandem/{n}")))
                .collect();
            if missing.is_empty() {
                break;
            }
            for i in 0..self.stages.len() {
                if let Some(st) = self.stages[i].proc.poll_exit() {
                    let name = self.stages[i].stage.name();
                    let log = out.join("logs").join(format!("{name}.log"));
                    let tail = std::fs::read_to_string(&log).unwrap_or_default();
                    bail!(
                        "stage {name} exited during start-up ({}):\n{}",
                        describe_exit(&st),
                        tail.trim()
                    );
                }
            }
            if t0.elapsed() > Duration::from_secs(20) {
                bail!("stages did not come up within 20 s: {}", missing.join(", "));
            }
            std::thread::sleep(Duration::from_millis(10));
        }
        Ok(())
    }

    /// Starts the recorder and waits (at most 5 s) until it subscribed, so
    /// it sees the first frame; a recorder that fails is logged and the
    /// run goes on without it.
    fn start_recorder(&mut self) {
        let Some(r) = &mut self.recorder else { return };
        match r.spawn(&[]) {
            Ok(pid) => self.log("recorder", EventKind::Started { pid }),
            Err(e) => {
                self.recorder = None;
                self.log(
                    "recorder",
                    EventKind::RecorderLost {
                        exit: format!("could not start: {e}"),
                    },
                );
                return;
            }
        }
        let t0 = Instant::now();
        while t0.elapsed() < Duration::from_secs(5) {
            let up = alive_nodes(&self.ctx)
                .iter()
                .any(|(n, _)| n == "tandem/aux/recorder");
            if up {
                // Its node exists before its subscribers: a moment more.
                std::thread::sleep(Duration::from_millis(20));
                return;
            }
            if self.recorder.as_mut().and_then(|r| r.poll_exit()).is_some() {
                break;
            }
            std::thread::sleep(Duration::from_millis(10));
        }
        self.watch_recorder();
    }

    /// A recorder that exited is logged (with its log's last line) and
    /// dropped; the run goes on.
    fn watch_recorder(&mut self) {
        let Some(r) = &mut self.recorder else { return };
        let exit = match r.poll_exit() {
            Some(st) => describe_exit(&st),
            None if r.child.is_none() => "not running".into(),
            None => return,
        };
        let log = r.log.clone();
        self.recorder = None;
        let last = log
            .and_then(|p| std::fs::read_to_string(p).ok())
            .and_then(|t| {
                t.lines()
                    .rev()
                    .find(|l| !l.trim().is_empty())
                    .map(str::to_string)
            })
            .unwrap_or_default();
        let exit = if last.is_empty() {
            exit
        } else {
            format!("{exit}: {last}")
        };
        self.log("recorder", EventKind::RecorderLost { exit });
    }

    /// Stops the recorder after the stages, so it has their last samples;
    /// it closes the MCAP file on SIGTERM (up to 10 s for a long run).
    fn stop_recorder(&mut self) {
        self.watch_recorder();
        if let Some(mut r) = self.recorder.take() {
            if let Some(st) = r.stop(Duration::from_secs(10)) {
                if !st.success() {
                    self.log(
                        "recorder",
                        EventKind::Stopped {
                            exit: describe_exit(&st),
                        },
                    );
                }
            }
        }
    }

    /// Stops every stage process at the end of the run; an unclean exit
    /// is an event.
    fn stop_stages(&mut self) {
        for i in 0..self.stages.len() {
            let name = self.stages[i].stage.name().to_string();
            if let Some(st) = self.stages[i].proc.stop(Duration::from_secs(5)) {
                if !st.success() {
                    self.log(
                        &name,
                        EventKind::Stopped {
                            exit: describe_exit(&st),
                        },
                    );
                }
            }
        }
    }

    /// Merges the world's summary with the stages' reports into
    /// `summary.json`, and draws the plots.
    fn write_summary(&self, out: &Path, interrupted: bool) -> Result<Summary> {
        let world_path = out.join("world.json");
        let world: WorldSummary = serde_json::from_slice(
            &std::fs::read(&world_path)
                .with_context(|| format!("the sim-driver wrote no {}", world_path.display()))?,
        )?;
        let mut summary = self.merge(world, out)?;
        summary.interrupted = interrupted;
        summary.recording = recording_summary(out, summary.world.sim_time_s);
        std::fs::write(
            out.join("summary.json"),
            serde_json::to_vec_pretty(&summary)?,
        )?;
        if self.opts.plots {
            if let Err(e) = crate::plots::write_all(out, &summary) {
                tracing::warn!("plots: {e:#}");
            }
        }
        if interrupted {
            tracing::warn!("run interrupted; partial results in {}", out.display());
        }
        Ok(summary)
    }

    fn progress_line(&self) -> String {
        let state = if self.opts.baseline {
            "baseline (no supervisor)".to_string()
        } else {
            SupervisorState::from_code(self.supervisor_state)
                .name()
                .to_string()
        };
        let misses: u64 = self
            .stages
            .iter()
            .filter_map(|s| s.health.map(|h| h.deadline_misses))
            .sum();
        format!(
            "{} | sim {:>6.1} s | frame {:>6} | supervisor: {state} | deadline misses {misses}",
            self.opts.scenario.name, self.t_sim, self.sim_k
        )
    }

    fn on_health(&mut self, h: &Health) {
        let Some(stage) = StageId::from_u32(h.stage) else {
            return;
        };
        if stage == StageId::SimDriver {
            self.sim_k = self.sim_k.max(h.detail2);
            self.t_sim = self.sim_k as f64 / self.opts.config.pipeline.rate_hz;
            return;
        }
        if stage == StageId::Supervisor && h.shadow == 0 {
            self.supervisor_state = h.detail;
        }
        for s in &mut self.stages {
            if s.stage != stage {
                continue;
            }
            if s.proc.pid() == Some(h.pid) {
                s.last_health = Instant::now();
                s.health = Some(*h);
            }
        }
    }

    fn watch_stages(&mut self, stall: Duration, _out: &Path) -> Result<()> {
        for i in 0..self.stages.len() {
            let name = self.stages[i].stage.name().to_string();
            // A scheduled restart is due.
            if let Some(at) = self.stages[i].proc.restart_at {
                if Instant::now() >= at {
                    self.stages[i].proc.restart_at = None;
                    let cleaned = clean_dead_nodes(&self.ctx);
                    if !cleaned.is_empty() {
                        let names: Vec<String> = cleaned
                            .iter()
                            .map(|c| format!("{} (pid {})", c.name, c.pid))
                            .collect();
                        self.log(&name, EventKind::CleanedDeadNodes { nodes: names });
                    }
                    // A higher epoch than every process of this stage so far,
                    // so consumers accept it after a swap raised theirs.
                    self.stages[i].proc.epoch += 1;
                    let epoch = self.stages[i].proc.epoch.to_string();
                    match self.stages[i].proc.spawn(&["--epoch".into(), epoch]) {
                        Ok(pid) => {
                            self.stages[i].last_health = Instant::now();
                            let n = self.stages[i].proc.restarts;
                            self.log(&name, EventKind::Restarted { pid, restart: n });
                        }
                        Err(e) => self.log(
                            &name,
                            EventKind::RestartFailed {
                                error: format!("{e:#}"),
                            },
                        ),
                    }
                }
                continue;
            }
            if let Some(st) = self.stages[i].proc.poll_exit() {
                self.log(
                    &name,
                    EventKind::Died {
                        exit: describe_exit(&st),
                    },
                );
                match self.stages[i].proc.schedule_restart(&self.policy) {
                    Some(d) => self.log(
                        &name,
                        EventKind::RestartScheduled {
                            in_ms: d.as_millis() as u64,
                        },
                    ),
                    None => {
                        self.log(&name, EventKind::RestartBudgetExhausted);
                        self.lead.signal(libc::SIGTERM);
                    }
                }
                continue;
            }
            if self.stages[i].proc.child.is_some() && self.stages[i].last_health.elapsed() > stall {
                let ms = self.stages[i].last_health.elapsed().as_millis();
                self.log(
                    &name,
                    EventKind::Stalled {
                        no_health_ms: ms as u64,
                    },
                );
                self.stages[i].proc.signal(libc::SIGKILL);
                self.stages[i].last_health = Instant::now();
            }
        }
        Ok(())
    }

    /// Handles one request on the run's control socket: one JSON
    /// `Request` line in, one JSON `Reply` line out.
    fn serve(
        &mut self,
        stream: UnixStream,
        control: &Out<Control>,
        health: &In<Health>,
        frames: &In<SensorFrame>,
    ) {
        let _ = stream.set_nonblocking(false);
        let _ = stream.set_read_timeout(Some(Duration::from_secs(2)));
        let mut reader = BufReader::new(match stream.try_clone() {
            Ok(s) => s,
            Err(_) => return,
        });
        let mut line = String::new();
        if reader.read_line(&mut line).is_err() {
            return;
        }
        let mut w = stream;
        let reply = match serde_json::from_str::<Request>(&line) {
            Ok(Request::Status) => Reply::Status(self.status()),
            Ok(Request::Swap { stage, bin }) => {
                match self.swap(&stage, bin, control, health, frames) {
                    Ok(event) => Reply::Swapped { event },
                    Err(e) => Reply::Error {
                        message: format!("{e:#}"),
                    },
                }
            }
            Err(e) => Reply::Error {
                message: format!("bad request '{}': {e}", line.trim()),
            },
        };
        match serde_json::to_string(&reply) {
            Ok(text) => {
                let _ = writeln!(w, "{text}");
            }
            Err(e) => tracing::error!("cannot encode a control reply: {e}"),
        }
    }

    fn status(&self) -> RunStatus {
        let stages = self
            .stages
            .iter()
            .map(|s| {
                let h = s.health.unwrap_or_default();
                StageStatus {
                    stage: s.stage.name().to_string(),
                    pid: s.proc.pid(),
                    epoch: h.epoch,
                    rate_hz: h.rate_hz,
                    cycles: h.cycles,
                    deadline_misses: h.deadline_misses,
                    budget_overruns: h.budget_overruns,
                    rejected: h.rejected,
                    restarts: s.proc.restarts,
                    compute_us: ComputeUs {
                        p50: h.compute.p50 as f64 / 1000.0,
                        p99: h.compute.p99 as f64 / 1000.0,
                        p999: h.compute.p999 as f64 / 1000.0,
                        max: h.compute.max as f64 / 1000.0,
                    },
                    health_age_ms: s.last_health.elapsed().as_millis() as u64,
                }
            })
            .collect();
        RunStatus {
            run_id: self.opts.run_id.clone(),
            scenario: self.opts.scenario.name.clone(),
            t_sim: self.t_sim,
            frame: self.sim_k,
            supervisor_state: SupervisorState::from_code(self.supervisor_state),
            stages,
        }
    }

    /// Starts a shadow replacement, lets it warm up on live input, hands
    /// over at a frame every consumer agrees on, and retires the old one.
    fn swap(
        &mut self,
        stage: &str,
        bin: Option<PathBuf>,
        control: &Out<Control>,
        health: &In<Health>,
        frames: &In<SensorFrame>,
    ) -> Result<EventKind> {
        let i = self.stage_index(stage)?;
        let t_start = Instant::now();
        let sid = self.stages[i].stage;
        let old_pid = self.stages[i]
            .proc
            .pid()
            .context("the stage is not running")?;
        let (mut repl, epoch) = self.replacement(i, stage, bin)?;
        let new_pid = repl.spawn(&["--shadow".into(), "--epoch".into(), epoch.to_string()])?;
        // On two cores the shadow must not take CPU from the stages that
        // drive the robots now. Under SCHED_FIFO (the launcher's own policy
        // says so) the shadow starts at the launcher's priority and puts
        // itself one below the stages; moving it to SCHED_IDLE would starve
        // its start-up behind any other work (swaps took 1.5-5 s instead of
        // 0.65 s with two busy loops) and SCHED_OTHER before the takeover
        // would drop it below that work. Otherwise it warms up idle-class.
        let idle_warm_up = !launcher_is_realtime();
        if idle_warm_up {
            set_idle_class(new_pid, true);
        }
        self.log(
            stage,
            EventKind::ShadowStarted {
                pid: new_pid,
                epoch,
            },
        );
        self.await_warm(&mut repl, new_pid, health, frames)?;
        let warm_s = t_start.elapsed().as_secs_f64();
        let from_seq = self.takeover_frame(frames);
        if idle_warm_up {
            set_idle_class(new_pid, false);
        }
        // A lockstep chain's CPU is busy all the time: the shadow warms up
        // on any CPU and joins the chain's at the takeover.
        if let Some(claim) = &self.cpu_claim {
            repl.cpus = vec![claim.cpu];
            if let Err(e) = affinity::pin_process(new_pid, &repl.cpus) {
                tracing::warn!("pinning the new {stage} to CPU {}: {e}", claim.cpu);
            }
        }
        control.publish(|c| {
            c.header = Header::default();
            c.stage = sid as u32;
            c.action = CONTROL_TAKEOVER;
            c.pid = new_pid;
            c.epoch = epoch;
            c.from_seq = from_seq;
        })?;
        // The old process retires by itself after the handover frame.
        let old = std::mem::replace(&mut self.stages[i].proc, repl);
        let status = self.retire(old, health);
        self.stages[i].last_health = Instant::now();
        self.stages[i].health = None;
        let kind = EventKind::Swapped {
            old_pid,
            new_pid,
            epoch,
            takeover_frame: from_seq,
            warm_up_s: warm_s,
            total_s: t_start.elapsed().as_secs_f64(),
            old_exit: status.as_ref().map(describe_exit),
        };
        self.log(stage, kind.clone());
        Ok(kind)
    }

    /// The index of the stage named `stage` in this run.
    fn stage_index(&self, stage: &str) -> Result<usize> {
        let Some(i) = self.stages.iter().position(|s| s.stage.name() == stage) else {
            bail!(
                "no stage '{stage}' in this run (stages: {})",
                self.stages
                    .iter()
                    .map(|s| s.stage.name())
                    .collect::<Vec<_>>()
                    .join(", ")
            );
        };
        Ok(i)
    }

    /// The frame a swap hands over at: a few frames ahead of the newest
    /// one, so both processes get the request before that frame arrives.
    fn takeover_frame(&mut self, frames: &In<SensorFrame>) -> u64 {
        while let Ok(Some(f)) = frames.receive() {
            self.sim_k = self.sim_k.max(f.payload().header.seq);
        }
        let margin = (self.opts.config.pipeline.rate_hz * 0.1).ceil().max(3.0) as u64;
        self.sim_k + margin
    }

    /// The replacement process of stage `i` (not started) and its epoch:
    /// the same arguments, the binary `bin` or the stage's own.
    fn replacement(
        &self,
        i: usize,
        stage: &str,
        bin: Option<PathBuf>,
    ) -> Result<(Supervised, u32)> {
        let st = &self.stages[i];
        let old_epoch = st.health.map(|h| h.epoch).unwrap_or(st.proc.epoch);
        let epoch = old_epoch.max(st.proc.epoch) + 1;
        let path = bin.unwrap_or_else(|| st.proc.path.clone());
        if !path.is_file() {
            bail!("replacement binary {} does not exist", path.display());
        }
        let mut repl = Supervised::new(stage, path, st.proc.args.clone(), st.proc.log.clone());
        repl.epoch = epoch;
        Ok((repl, epoch))
    }

    /// Waits until the shadow `new_pid` reports having processed live
    /// input (25 cycles), at most 15 s.
    fn await_warm(
        &mut self,
        repl: &mut Supervised,
        new_pid: u32,
        health: &In<Health>,
        frames: &In<SensorFrame>,
    ) -> Result<()> {
        const WARM_CYCLES: u64 = 25;
        let warm_deadline = Instant::now() + Duration::from_secs(15);
        loop {
            if let Some(st) = repl.poll_exit() {
                bail!("replacement exited during warm-up: {}", describe_exit(&st));
            }
            let mut warm = false;
            while let Ok(Some(f)) = frames.receive() {
                self.sim_k = self.sim_k.max(f.payload().header.seq);
            }
            while let Ok(Some(h)) = health.receive() {
                let h = *h.payload();
                if h.pid == new_pid && h.cycles >= WARM_CYCLES {
                    warm = true;
                }
                self.on_health(&h);
            }
            if warm {
                return Ok(());
            }
            if Instant::now() > warm_deadline {
                repl.stop(Duration::from_secs(1));
                bail!("replacement did not warm up within 15 s");
            }
            std::thread::sleep(Duration::from_millis(2));
        }
    }

    /// Waits up to 5 s for the replaced process to exit after the
    /// handover (then stops it), following health meanwhile.
    fn retire(&mut self, mut old: Supervised, health: &In<Health>) -> Option<ExitStatus> {
        let t_wait = Instant::now();
        loop {
            if let Some(s) = old.poll_exit() {
                return Some(s);
            }
            if t_wait.elapsed() > Duration::from_secs(5) {
                return old.stop(Duration::from_secs(1));
            }
            while let Ok(Some(h)) = health.receive() {
                let h = *h.payload();
                self.on_health(&h);
            }
            std::thread::sleep(Duration::from_millis(1));
        }
    }

    fn merge(&self, world: WorldSummary, out: &Path) -> Result<Summary> {
        let (mut deadline_misses, mut latency_us) = stage_reports(out);
        latency_us.insert("e2e".to_string(), world.e2e_latency_us.clone());
        deadline_misses.insert("sim-driver".to_string(), world.command_late);
        let wall = self.started.elapsed().as_secs_f64();
        Ok(Summary {
            controller: if self.opts.baseline {
                "baseline"
            } else {
                "smpc"
            }
            .to_string(),
            clock: match self.opts.clock {
                ClockMode::Realtime => "realtime",
                ClockMode::Lockstep => "lockstep",
            }
            .to_string(),
            rate_hz: self.opts.config.pipeline.rate_hz,
            run_id: self.opts.run_id.clone(),
            realtime_factor: world.sim_time_s / wall.max(1e-9),
            world,
            deadline_misses,
            latency_us,
            restarts: self.restarts(),
            events: self.events.clone(),
            wall_time_s: wall,
            interrupted: false,
            recording: None,
            lockstep_cpu: self.cpu_claim.as_ref().map(|c| c.cpu),
            bridge: self.opts.split.as_ref().and_then(|sp| {
                serde_json::from_slice(&std::fs::read(BridgeReport::path(out, &sp.host)).ok()?).ok()
            }),
        })
    }
}

/// The stages' deadline misses and latency tables from their reports in
/// `out/stages` (of each stage, the process that ran longest).
fn stage_reports(out: &Path) -> (BTreeMap<String, u64>, BTreeMap<String, LatencySummary>) {
    let mut deadline_misses = BTreeMap::new();
    let mut latency_us = BTreeMap::new();
    let Ok(entries) = std::fs::read_dir(out.join("stages")) else {
        return (deadline_misses, latency_us);
    };
    let mut reports: Vec<StageReport> = entries
        .flatten()
        .filter(|e| e.path().extension().is_some_and(|x| x == "json"))
        .filter_map(|e| serde_json::from_slice(&std::fs::read(e.path()).ok()?).ok())
        .collect();
    reports.sort_by_key(|r| (r.stage.clone(), r.epoch));
    for r in reports {
        if r.stage == "sim-driver" {
            continue;
        }
        *deadline_misses.entry(r.stage.clone()).or_insert(0) += r.stats.deadline_misses;
        for (name, t) in &r.latency_ns {
            let s = LatencySummary::from_ns(t);
            let e = latency_us
                .entry(name.clone())
                .or_insert_with(LatencySummary::default);
            if s.count >= e.count {
                *e = s;
            }
        }
    }
    (deadline_misses, latency_us)
}

/// Moves a process into (or out of) the SCHED_IDLE class, which only runs
/// when a core would otherwise be idle. Best effort: leaving SCHED_IDLE
/// needs CAP_SYS_NICE (root has it); without it the replacement keeps
/// running, just at idle priority.
/// The launcher thread runs under `SCHED_FIFO` (a realtime run whose
/// stages set their own priorities).
fn launcher_is_realtime() -> bool {
    // SAFETY: plain syscall on the calling thread.
    unsafe { libc::sched_getscheduler(0) == libc::SCHED_FIFO }
}

fn set_idle_class(pid: u32, idle: bool) {
    let param = libc::sched_param { sched_priority: 0 };
    let policy = if idle {
        libc::SCHED_IDLE
    } else {
        libc::SCHED_OTHER
    };
    // SAFETY: plain syscall on a pid we spawned, with a valid param.
    unsafe { libc::sched_setscheduler(pid as libc::pid_t, policy, &param) };
}

/// Sends one request to a run's launcher and returns its reply.
pub fn request(run_id: &str, req: &Request, timeout: Duration) -> Result<Reply> {
    let path = registry::socket_path(run_id);
    let stream = UnixStream::connect(&path)
        .with_context(|| format!("connecting to run '{run_id}' at {}", path.display()))?;
    stream.set_read_timeout(Some(timeout))?;
    let mut w = stream.try_clone()?;
    writeln!(w, "{}", serde_json::to_string(req)?)?;
    let mut reader = BufReader::new(stream);
    let mut reply = String::new();
    reader.read_line(&mut reply)?;
    serde_json::from_str(&reply)
        .with_context(|| format!("run '{run_id}' replied '{}'", reply.trim()))
}
