//! The loop every stage process runs: wait for the input's wake-up (or its
//! deadline), hand the newest valid sample to the stage, stamp, record
//! latencies, publish `Health`, obey the launcher's `Control` requests, and
//! on SIGINT/SIGTERM write the histograms and stop.

use crate::clock::{monotonic_ns, ClockMode};
use crate::ipc::{In, IpcError, Out, RunContext, Svc};
use crate::latency::{LatencySet, PercentileTable};
use crate::messages::{
    Control, Header, Health, Message, Percentiles, StageId, CONTROL_STOP, CONTROL_TAKEOVER,
};
use iceoryx2::prelude::*;
use serde::{Deserialize, Serialize};
use std::path::PathBuf;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;
use std::time::{Duration, Instant};

/// How a stage waits for its input (issue 7 benches them against each other).
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize, clap::ValueEnum)]
#[serde(rename_all = "kebab-case")]
pub enum WaitStrategy {
    /// Sleep in an iceoryx2 WaitSet until the input's event fires (default).
    Block,
    /// Poll for `spin_us` after each cycle, then block.
    SpinThenBlock,
    /// Poll the subscriber in a loop: lowest latency, one core busy.
    BusyPoll,
}

/// Moves the calling thread back to the normal scheduler.
pub fn normal_scheduler() {
    let param = libc::sched_param { sched_priority: 0 };
    // SAFETY: plain syscall on the calling thread with a valid parameter.
    unsafe { libc::sched_setscheduler(0, libc::SCHED_OTHER, &param) };
}

/// Scheduling of a stage process in a realtime run.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
enum RtLevel {
    /// The normal scheduler (lockstep, `rt_priority = 0`, busy-poll, or
    /// `SCHED_FIFO` refused).
    Normal,
    /// `SCHED_FIFO` one below the pipeline: a shadow warming up preempts
    /// compilers and test harnesses but never an active stage.
    Shadow,
    /// `SCHED_FIFO` at `rt_priority`.
    Active,
}

/// Applies the scheduling an (active or shadow) process of this run gets.
/// Busy-polling processes stay normal: at `SCHED_FIFO` they would hold a
/// whole core.
/// A process that stays normal also drops the `SCHED_FIFO` it may have
/// inherited from a realtime launcher: a busy-polling process left at the
/// launcher's priority holds its core against every other stage (a run
/// with `wait = "busy-poll"` then never got its first frame out).
fn rt_level(args: &StageArgs, stage: StageId, active: bool) -> RtLevel {
    if args.rt_priority == 0 || args.clock != ClockMode::Realtime {
        normal_scheduler();
        return RtLevel::Normal;
    }
    if args.wait == WaitStrategy::BusyPoll {
        tracing::info!(
            stage = stage.name(),
            "busy-poll: the normal scheduler (rt_priority ignored)"
        );
        normal_scheduler();
        return RtLevel::Normal;
    }
    let (priority, level) = if active {
        (args.rt_priority, RtLevel::Active)
    } else {
        (args.rt_priority.saturating_sub(1).max(1), RtLevel::Shadow)
    };
    match realtime_priority(priority) {
        Ok(()) => level,
        Err(e) => {
            tracing::warn!(
                stage = stage.name(),
                "SCHED_FIFO priority {priority} refused ({e}); running under the normal scheduler"
            );
            RtLevel::Normal
        }
    }
}

/// Common command line of every stage process; the launcher fills it.
#[derive(Clone, Debug, clap::Args)]
pub struct StageArgs {
    /// Run id (iceoryx2 namespace) to join.
    #[arg(long, default_value = "default")]
    pub run_id: String,
    /// Pipeline rate in Hz (sets the input deadline).
    #[arg(long, default_value_t = 50.0)]
    pub rate: f64,
    /// Clock of the run.
    #[arg(long, value_enum, default_value_t = ClockMode::Realtime)]
    pub clock: ClockMode,
    /// Where to write histograms and stats at shutdown.
    #[arg(long)]
    pub out: Option<PathBuf>,
    /// Generation of this process (a swap replacement gets a higher one).
    #[arg(long, default_value_t = 0)]
    pub epoch: u32,
    /// Start in shadow mode (compute, publish nothing consumers act on)
    /// until the launcher hands over.
    #[arg(long)]
    pub shadow: bool,
    /// Wait strategy.
    #[arg(long, value_enum, default_value_t = WaitStrategy::Block)]
    pub wait: WaitStrategy,
    /// Spin time for `spin-then-block`, microseconds.
    #[arg(long, default_value_t = 200)]
    pub spin_us: u64,
    /// Input deadline in periods.
    #[arg(long, default_value_t = 1.5)]
    pub deadline_periods: f64,
    /// Compute budget in periods.
    #[arg(long, default_value_t = 0.5)]
    pub budget_periods: f64,
    /// `SCHED_FIFO` priority (1–99) of an active process in a realtime run;
    /// 0 keeps the normal scheduler. See [`realtime_priority`].
    #[arg(long, default_value_t = 0)]
    pub rt_priority: u8,
}

/// Moves the calling thread to `SCHED_FIFO` at `priority` (1–99).
///
/// On a shared 2-core machine the stage processes otherwise queue behind
/// compilers and test harnesses for whole scheduler slices (several ms),
/// which is what made commands miss their period. Fails (and the caller
/// carries on under the normal scheduler) without `CAP_SYS_NICE` or an
/// `RLIMIT_RTPRIO` allowance. The kernel's RT throttling
/// (`sched_rt_runtime_us`, 95 % by default) still leaves the other
/// processes a share if a stage spins.
pub fn realtime_priority(priority: u8) -> Result<(), String> {
    if !(1..=99).contains(&priority) {
        return Err(format!("priority {priority} is outside 1..=99"));
    }
    let param = libc::sched_param {
        sched_priority: i32::from(priority),
    };
    // SAFETY: plain syscall on the calling thread with a valid parameter.
    let rc = unsafe { libc::sched_setscheduler(0, libc::SCHED_FIFO, &param) };
    if rc == 0 {
        Ok(())
    } else {
        Err(std::io::Error::last_os_error().to_string())
    }
}

impl StageArgs {
    pub fn period(&self) -> Duration {
        Duration::from_secs_f64(1.0 / self.rate.clamp(0.1, 10_000.0))
    }

    /// The wall-clock input deadline. In lockstep the sim paces the run, so
    /// only a real stall (1 s without input) counts.
    pub fn input_deadline(&self) -> Duration {
        match self.clock {
            ClockMode::Realtime => self.period().mul_f64(self.deadline_periods.max(0.1)),
            ClockMode::Lockstep => Duration::from_secs(1),
        }
    }
}

/// What happened, for the stage to react to.
pub enum Event<'a, T> {
    /// The newest valid input sample.
    Input(&'a T),
    /// Nothing arrived within the input deadline (counted and reported on
    /// `Health`); the stage keeps running.
    DeadlineMissed,
}

/// Why an input sample was dropped before reaching the stage.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Dropped {
    /// From an older epoch than one already seen (a replaced process).
    StaleEpoch,
    /// Same epoch, sequence number not increasing.
    SeqNotIncreasing,
}

/// Counters a stage reports.
#[derive(Clone, Debug, Default, Serialize, Deserialize)]
pub struct StageStats {
    pub cycles: u64,
    pub deadline_misses: u64,
    pub budget_overruns: u64,
    /// Samples rejected by the stage (bad content) plus dropped by the
    /// runtime (stale epoch, seq going backwards).
    pub rejected: u64,
    /// Inputs overwritten before the stage could read them.
    pub skipped: u64,
}

/// Everything a stage process writes at shutdown (`DIR/stages/<name>.json`).
#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct StageReport {
    pub stage: String,
    pub pid: u32,
    pub epoch: u32,
    pub stats: StageStats,
    pub latency_ns: Vec<(String, PercentileTable)>,
}

/// Tracks the newest epoch and seq of one input so swaps and replays cannot
/// feed a stage old or out-of-order samples.
#[derive(Clone, Copy, Debug, Default)]
pub struct SeqGuard {
    epoch: u32,
    seq: Option<u64>,
}

impl SeqGuard {
    pub fn accept(&mut self, h: &Header) -> Result<(), Dropped> {
        if h.epoch < self.epoch {
            return Err(Dropped::StaleEpoch);
        }
        if h.epoch == self.epoch {
            if let Some(s) = self.seq {
                if h.seq <= s {
                    return Err(Dropped::SeqNotIncreasing);
                }
            }
        }
        self.epoch = h.epoch;
        self.seq = Some(h.seq);
        Ok(())
    }

    pub fn last_seq(&self) -> Option<u64> {
        self.seq
    }
}

/// Installs SIGINT/SIGTERM handlers that set one flag.
pub fn stop_flag() -> Arc<AtomicBool> {
    let flag = Arc::new(AtomicBool::new(false));
    for sig in [signal_hook::consts::SIGINT, signal_hook::consts::SIGTERM] {
        // Registration only fails for forbidden signals; these two are not.
        let _ = signal_hook::flag::register(sig, Arc::clone(&flag));
    }
    flag
}

/// Indices into the stage's latency set.
const HOP: usize = 0;
const COMPUTE: usize = 1;
const FROM_ORIGIN: usize = 2;

/// One stage process's runtime.
pub struct Runtime {
    pub ctx: RunContext,
    pub node: Node<Svc>,
    pub stage: StageId,
    pub args: StageArgs,
    pub stats: StageStats,
    pub latency: LatencySet,
    epoch: u32,
    active: bool,
    /// Frame from which a pending takeover applies (`Some` while pending).
    takeover_from: Option<(u64, bool)>,
    /// The scheduling this process obtained.
    rt_level: RtLevel,
    stop: Arc<AtomicBool>,
    health: Out<Health>,
    control: In<Control>,
    health_every: Duration,
    last_health: Instant,
    cycles_at_last_health: u64,
    detail: (u64, u64),
    in_ns: u64,
    pid: u32,
}

/// Per-cycle view the stage's closure gets.
pub struct Cycle<'a> {
    rt: &'a mut Runtime,
}

impl Cycle<'_> {
    /// False in shadow mode: compute, but do not publish.
    pub fn active(&self) -> bool {
        self.rt.active
    }

    pub fn epoch(&self) -> u32 {
        self.rt.epoch
    }

    pub fn stage(&self) -> StageId {
        self.rt.stage
    }

    /// Header for an output derived from `input`, stamped now as this
    /// stage's out time; records hop, compute and origin latencies.
    pub fn stamp_out(&mut self, input: &Header) -> Header {
        let now = monotonic_ns();
        let mut h = Header::derived(input, self.rt.stage, self.rt.epoch);
        let upstream_out = input
            .stamps
            .get(input.publisher as usize)
            .map(|s| s.out_ns)
            .unwrap_or(0);
        h.stamps[self.rt.stage as usize] = crate::messages::Stamp {
            in_ns: self.rt.in_ns,
            out_ns: now,
        };
        if upstream_out > 0 && self.rt.in_ns >= upstream_out {
            self.rt
                .latency
                .get_mut(HOP)
                .record_ns(self.rt.in_ns - upstream_out);
        }
        self.rt
            .latency
            .get_mut(COMPUTE)
            .record_ns(now.saturating_sub(self.rt.in_ns));
        if input.t_origin_ns > 0 {
            self.rt
                .latency
                .get_mut(FROM_ORIGIN)
                .record_ns(now.saturating_sub(input.t_origin_ns));
        }
        if now.saturating_sub(self.rt.in_ns)
            > self
                .rt
                .args
                .period()
                .mul_f64(self.rt.args.budget_periods)
                .as_nanos() as u64
        {
            self.rt.stats.budget_overruns += 1;
        }
        h
    }

    /// Counts a sample the stage rejected for its content.
    pub fn reject(&mut self) {
        self.rt.stats.rejected += 1;
    }

    /// Stage-specific numbers for `Health::detail`.
    pub fn set_detail(&mut self, a: u64, b: u64) {
        self.rt.detail = (a, b);
    }

    /// Asks the loop to end after this cycle.
    pub fn stop(&mut self) {
        self.rt.stop.store(true, Ordering::Relaxed);
    }
}

impl Runtime {
    pub fn new(stage: StageId, args: StageArgs) -> Result<Self, IpcError> {
        // Before any iceoryx2 resource is opened: a process that holds one
        // of iceoryx2's locks while starved by normal-priority work would
        // stall the prioritised pipeline (priority inversion).
        let rt_level = rt_level(&args, stage, !args.shadow);
        let ctx = RunContext::new(&args.run_id)?;
        let pid = std::process::id();
        let suffix = if args.shadow || args.epoch > 0 {
            format!("e{}-{pid}", args.epoch)
        } else {
            String::new()
        };
        let node = ctx.node(stage, &suffix)?;
        let health = Out::<Health>::new(&node)?;
        let control = In::<Control>::new(&node)?;
        let rt = Self {
            ctx,
            node,
            stage,
            epoch: args.epoch,
            active: !args.shadow,
            takeover_from: None,
            stop: stop_flag(),
            health,
            control,
            health_every: Duration::from_millis(250),
            last_health: Instant::now(),
            cycles_at_last_health: 0,
            detail: (0, 0),
            in_ns: 0,
            pid,
            stats: StageStats::default(),
            latency: LatencySet::new(&[
                &format!("{}.hop", stage.name()),
                &format!("{}.compute", stage.name()),
                &format!("{}.from_origin", stage.name()),
            ]),
            rt_level,
            args,
        };
        Ok(rt)
    }

    /// At takeover a shadow moves up to the pipeline's priority.
    fn raise_rt_priority(&mut self) {
        if self.rt_level == RtLevel::Shadow {
            self.rt_level = rt_level(&self.args, self.stage, true);
        }
    }

    pub fn stopping(&self) -> bool {
        self.stop.load(Ordering::Relaxed)
    }

    pub fn active(&self) -> bool {
        self.active
    }

    pub fn epoch(&self) -> u32 {
        self.epoch
    }

    /// Stage-specific numbers for `Health::detail` (for processes that run
    /// their own loop, like the sim-driver).
    pub fn set_detail(&mut self, a: u64, b: u64) {
        self.detail = (a, b);
    }

    /// Handles pending `Control` requests (for processes with their own loop).
    pub fn poll_control_requests(&mut self) {
        self.poll_control();
    }

    /// Runs until SIGINT/SIGTERM or a `Control` stop. `f` sees every newest
    /// valid input sample and every missed deadline.
    pub fn run<T: Message>(
        &mut self,
        input: &In<T>,
        mut f: impl FnMut(&mut Cycle<'_>, Event<'_, T>),
    ) -> Result<(), IpcError> {
        let deadline = self.args.input_deadline();
        let mut guard = SeqGuard::default();
        let mut last_input = Instant::now();
        let waitset = WaitSetBuilder::new()
            .signal_handling_mode(SignalHandlingMode::Disabled)
            .create::<Svc>()
            .map_err(|e| IpcError::Port(format!("waitset: {e:?}")))?;
        let attachment = waitset
            .attach_deadline(input.listener(), deadline)
            .map_err(|e| IpcError::Port(format!("attach '{}': {e:?}", T::SERVICE)))?;
        while !self.stopping() {
            let (got_event, missed) =
                self.wait_for_input(input, &waitset, &attachment, last_input)?;
            input.drain_events();
            self.poll_control();

            if got_event || input_pending(input)? {
                let mut newest = None;
                while let Some(sample) = input.receive()? {
                    match guard.accept(Message::header(sample.payload())) {
                        Ok(()) => {
                            if newest.is_some() {
                                self.stats.skipped += 1;
                            }
                            newest = Some(sample);
                        }
                        Err(_) => self.stats.rejected += 1,
                    }
                }
                if let Some(sample) = newest {
                    self.in_ns = monotonic_ns();
                    last_input = Instant::now();
                    self.apply_takeover(Message::header(sample.payload()).seq);
                    self.stats.cycles += 1;
                    let mut cycle = Cycle { rt: self };
                    f(&mut cycle, Event::Input(sample.payload()));
                    if self.retire_after_handover(Message::header(sample.payload()).seq) {
                        break;
                    }
                }
            } else if guard.last_seq().is_some() && (missed || last_input.elapsed() > deadline) {
                // Deadlines are monitored from the first sample on: a stage
                // waiting for the run to start is not late.
                self.stats.deadline_misses += 1;
                last_input = Instant::now();
                let mut cycle = Cycle { rt: self };
                f(&mut cycle, Event::DeadlineMissed);
            }
            self.maybe_publish_health()?;
        }
        self.publish_health()?;
        self.write_report();
        Ok(())
    }

    /// Waits for input by the configured strategy: whether an input event
    /// came, and whether the input deadline passed (`last_input` is when
    /// the last input, or the last missed deadline, was handled).
    fn wait_for_input<T: Message>(
        &self,
        input: &In<T>,
        waitset: &WaitSet<Svc>,
        attachment: &WaitSetGuard<Svc>,
        last_input: Instant,
    ) -> Result<(bool, bool), IpcError> {
        let (mut got_event, mut missed) = (false, false);
        match self.args.wait {
            WaitStrategy::Block => {
                self.block(waitset, attachment, &mut got_event, &mut missed)?;
            }
            WaitStrategy::SpinThenBlock | WaitStrategy::BusyPoll => {
                let spin_until = Instant::now() + Duration::from_micros(self.args.spin_us);
                loop {
                    if input_pending(input)? {
                        got_event = true;
                        break;
                    }
                    if self.args.wait == WaitStrategy::SpinThenBlock && Instant::now() > spin_until
                    {
                        self.block(waitset, attachment, &mut got_event, &mut missed)?;
                        break;
                    }
                    if last_input.elapsed() > self.args.input_deadline() {
                        missed = true;
                        break;
                    }
                    std::hint::spin_loop();
                }
            }
        }
        Ok((got_event, missed))
    }

    fn block(
        &self,
        waitset: &WaitSet<Svc>,
        attachment: &WaitSetGuard<Svc>,
        got_event: &mut bool,
        missed: &mut bool,
    ) -> Result<(), IpcError> {
        waitset
            .wait_and_process_once_with_timeout(
                |id| {
                    if id.has_event_from(attachment) {
                        *got_event = true;
                    } else if id.has_missed_deadline(attachment) {
                        *missed = true;
                    }
                    CallbackProgression::Continue
                },
                // Bounded so the stop flag is seen even if events never come.
                Duration::from_millis(100),
            )
            .map(|_| ())
            .map_err(|e| IpcError::Port(format!("wait: {e:?}")))
    }

    /// Reads launcher requests addressed to this stage.
    fn poll_control(&mut self) {
        while let Ok(Some(c)) = self.control.receive() {
            let c = *c.payload();
            if c.stage != self.stage as u32 {
                continue;
            }
            match c.action {
                CONTROL_STOP if c.pid == self.pid || c.pid == 0 => {
                    self.stop.store(true, Ordering::Relaxed);
                }
                CONTROL_TAKEOVER => {
                    // The named process becomes active from `from_seq`, every
                    // other process of this stage retires there.
                    let me = c.pid == self.pid;
                    if me {
                        self.epoch = c.epoch;
                    }
                    self.takeover_from = Some((c.from_seq, me));
                }
                _ => {}
            }
        }
    }

    fn apply_takeover(&mut self, seq: u64) {
        if let Some((from, me)) = self.takeover_from {
            if me && seq >= from {
                self.active = true;
                self.takeover_from = None;
                self.raise_rt_priority();
            } else if !me && seq >= from {
                self.active = false;
            }
        }
    }

    /// The replaced process leaves once the handover frame has passed.
    fn retire_after_handover(&mut self, seq: u64) -> bool {
        matches!(self.takeover_from, Some((from, false)) if seq >= from)
    }

    pub fn maybe_publish_health(&mut self) -> Result<(), IpcError> {
        if self.last_health.elapsed() >= self.health_every {
            self.publish_health()?;
        }
        Ok(())
    }

    pub fn publish_health(&mut self) -> Result<(), IpcError> {
        let dt = self.last_health.elapsed().as_secs_f64().max(1e-9);
        let rate = (self.stats.cycles - self.cycles_at_last_health) as f64 / dt;
        self.last_health = Instant::now();
        self.cycles_at_last_health = self.stats.cycles;
        let compute = self.latency.items[COMPUTE].table();
        let stats = self.stats.clone();
        let (stage, pid, epoch, shadow, detail) = (
            self.stage as u32,
            self.pid,
            self.epoch,
            !self.active as u32,
            self.detail,
        );
        self.health.publish(|h| {
            h.header = Header {
                t_origin_ns: monotonic_ns(),
                publisher: stage,
                epoch,
                ..Header::default()
            };
            h.stage = stage;
            h.pid = pid;
            h.epoch = epoch;
            h.shadow = shadow;
            h.cycles = stats.cycles;
            h.deadline_misses = stats.deadline_misses;
            h.budget_overruns = stats.budget_overruns;
            h.rejected = stats.rejected;
            h.rate_hz = rate;
            h.compute = Percentiles {
                count: compute.count,
                p50: compute.p50,
                p99: compute.p99,
                p999: compute.p999,
                max: compute.max,
            };
            h.detail = detail.0;
            h.detail2 = detail.1;
        })
    }

    /// Writes `DIR/stages/<stage>[-e<epoch>-<pid>].json` and `.hlog`.
    pub fn write_report(&self) {
        let Some(dir) = &self.args.out else { return };
        let stem = if self.epoch > 0 || self.args.shadow {
            format!("{}-e{}-{}", self.stage.name(), self.epoch, self.pid)
        } else {
            self.stage.name().to_string()
        };
        write_stage_report(
            dir,
            &stem,
            self.stage,
            self.pid,
            self.epoch,
            &self.stats,
            &self.latency,
        );
    }
}

/// Writes a process's stats and histograms under `dir/stages/`; failures
/// are logged as errors (a report must never crash a stopping stage).
pub fn write_stage_report(
    dir: &std::path::Path,
    stem: &str,
    stage: StageId,
    pid: u32,
    epoch: u32,
    stats: &StageStats,
    latency: &LatencySet,
) {
    let dir = dir.join("stages");
    if let Err(e) = std::fs::create_dir_all(&dir) {
        tracing::error!(stage = stage.name(), "cannot create {}: {e}", dir.display());
        return;
    }
    let report = StageReport {
        stage: stage.name().to_string(),
        pid,
        epoch,
        stats: stats.clone(),
        latency_ns: latency.tables(),
    };
    let json = dir.join(format!("{stem}.json"));
    match serde_json::to_vec_pretty(&report) {
        Ok(bytes) => {
            if let Err(e) = std::fs::write(&json, bytes) {
                tracing::error!(stage = stage.name(), "writing {}: {e}", json.display());
            }
        }
        Err(e) => tracing::error!(stage = stage.name(), "encoding report: {e}"),
    }
    if let Err(e) = latency.write_hlog(&dir.join(format!("{stem}.hlog"))) {
        tracing::error!(stage = stage.name(), "{e}");
    }
}

fn input_pending<T: Message>(input: &In<T>) -> Result<bool, IpcError> {
    input.has_samples()
}

#[cfg(test)]
mod tests {
    use super::*;

    fn h(epoch: u32, seq: u64) -> Header {
        Header {
            epoch,
            seq,
            ..Header::default()
        }
    }

    #[test]
    fn seq_guard_drops_old_epochs_and_backward_seq() {
        let mut g = SeqGuard::default();
        assert!(g.accept(&h(0, 1)).is_ok());
        assert!(g.accept(&h(0, 2)).is_ok());
        assert_eq!(g.accept(&h(0, 2)), Err(Dropped::SeqNotIncreasing));
        assert_eq!(g.accept(&h(0, 1)), Err(Dropped::SeqNotIncreasing));
        // A replacement with a higher epoch may continue at any seq...
        assert!(g.accept(&h(1, 3)).is_ok());
        // ...after which the old epoch is ignored.
        assert_eq!(g.accept(&h(0, 4)), Err(Dropped::StaleEpoch));
        assert_eq!(g.last_seq(), Some(3));
    }
}
