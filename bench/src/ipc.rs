//! `tandem-bench ipc`: one hop, and a chain of four hops, of tandem's stage
//! runtime against a bare iceoryx2 publisher/subscriber + event pair, with
//! the same payloads, the same wait strategy, in the same run, in
//! alternating rounds.
//!
//! - ours: the sender calls `Out<T>::publish` (loan, write in place, send,
//!   notify); each receiver is a separate process running
//!   `tandem_pipeline::Runtime::run` (WaitSet with deadline, wake, receive,
//!   `SeqGuard`, stamp via `Cycle::stamp_out`), forwarding with
//!   `Out<T>::publish` in a chain.
//! - bare: the same steps written directly against iceoryx2 with the same
//!   service settings as tandem's (ipc.rs `settings_of`), the same WaitSet
//!   and deadline, and the same spin/poll loops.
//!
//! Latency of a hop = CLOCK_MONOTONIC when the receiver has the sample
//! (after `receive`) minus CLOCK_MONOTONIC taken by the sender just before
//! it loans; for the chain, the last receiver's time minus the source's
//! stamp. Both stamps are `tandem_pipeline::monotonic_ns`, one clock for
//! every process. The sender paces samples every `interval_us`, so each
//! receiver is asleep (or spinning) when its input comes, as in the
//! pipeline. Each sample carries in its data a flag (warm-up, measured,
//! stop), the round number (a new receiver can see the previous round's
//! last sample through the service history) and the sequence number in its
//! last byte, checked on arrival, so a payload must arrive whole.
//!
//! The CPU cost of a wait strategy is the receiving processes' own
//! user+system time (getrusage) from the first measured sample to the stop,
//! per second of wall time: 100 % is one core.

use crate::child::SelfCommand;
use crate::report::{self, new_histogram, percentile_cells};
use anyhow::{anyhow, bail, Context, Result};
use hdrhistogram::Histogram;
use iceoryx2::port::notifier::Notifier;
use iceoryx2::port::publisher::Publisher;
use iceoryx2::port::subscriber::Subscriber;
use iceoryx2::prelude::*;
use serde::{Deserialize, Serialize};
use std::path::{Path, PathBuf};
use std::process::{Child, Stdio};
use std::time::{Duration, Instant};
use tandem_launcher::output::JsonArgs;
use tandem_launcher::progress::Progress;
use tandem_pipeline::clock::sleep_until_ns;
use tandem_pipeline::ipc::Svc;
use tandem_pipeline::latency::{Latency, LatencySet, PercentileTable};
use tandem_pipeline::runtime::{Event, Runtime, StageArgs, WaitStrategy};
use tandem_pipeline::{
    monotonic_ns, ClockMode, Forecast, Header, In, Message, Out, RunContext, StageId, Stamp,
};

/// Every bench payload carries tandem's `Header` (144 B) first, as every
/// tandem sample does; "small" adds 64 B of data.
pub const SMALL_DATA: usize = 64;
/// Data bytes of the 4 KiB payload (4096 B in all).
pub const PAGE_DATA: usize = 4096 - core::mem::size_of::<Header>();
/// Data bytes of the forecast-sized payload (exactly `size_of::<Forecast>()`).
pub const FORECAST_DATA: usize = core::mem::size_of::<Forecast>() - core::mem::size_of::<Header>();
/// Longest chain the payload types have services for.
pub const MAX_HOPS: usize = 4;

const FLAG_WARMUP: u8 = 1;
const FLAG_MEASURE: u8 = 2;
const FLAG_STOP: u8 = 3;

/// A bench payload: a tandem message with a byte array after its header.
pub trait Payload: Message {
    fn data(&self) -> &[u8];
    fn data_mut(&mut self) -> &mut [u8];
}

/// A payload type generic over its hop: `X<i>` travels on service i, so a
/// chain has one service (and one wake-up event) per hop.
macro_rules! payload {
    ($ty:ident, $type_name:literal, $len:expr, $services:expr) => {
        #[repr(C)]
        #[derive(Clone, Copy, Debug, ZeroCopySend)]
        #[type_name($type_name)]
        pub struct $ty<const HOP: usize> {
            pub header: Header,
            pub data: [u8; $len],
        }

        // SAFETY: `#[repr(C)]`, a `Header` (plain numbers) and bytes: every
        // bit pattern is valid.
        unsafe impl<const HOP: usize> Message for $ty<HOP> {
            const SERVICE: &'static str = $services[HOP];
            fn header(&self) -> &Header {
                &self.header
            }
            fn header_mut(&mut self) -> &mut Header {
                &mut self.header
            }
        }

        impl<const HOP: usize> Payload for $ty<HOP> {
            fn data(&self) -> &[u8] {
                &self.data
            }
            fn data_mut(&mut self) -> &mut [u8] {
                &mut self.data
            }
        }
    };
}

payload!(
    Small,
    "tandem::bench::Small::v1",
    SMALL_DATA,
    [
        "bench/small/0",
        "bench/small/1",
        "bench/small/2",
        "bench/small/3",
        "bench/small/4"
    ]
);
payload!(
    Page,
    "tandem::bench::Page::v1",
    PAGE_DATA,
    [
        "bench/page/0",
        "bench/page/1",
        "bench/page/2",
        "bench/page/3",
        "bench/page/4"
    ]
);
payload!(
    Big,
    "tandem::bench::Forecast::v1",
    FORECAST_DATA,
    [
        "bench/forecast/0",
        "bench/forecast/1",
        "bench/forecast/2",
        "bench/forecast/3",
        "bench/forecast/4"
    ]
);

#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize, clap::ValueEnum)]
#[serde(rename_all = "kebab-case")]
pub enum PayloadKind {
    /// Header + 64 B (208 B).
    Small,
    /// 4 KiB.
    Page,
    /// The size of a full `Forecast` (1.3 MB).
    Forecast,
}

impl PayloadKind {
    pub fn name(self) -> &'static str {
        match self {
            PayloadKind::Small => "small",
            PayloadKind::Page => "page",
            PayloadKind::Forecast => "forecast",
        }
    }

    pub fn bytes(self) -> usize {
        match self {
            PayloadKind::Small => core::mem::size_of::<Small<0>>(),
            PayloadKind::Page => core::mem::size_of::<Page<0>>(),
            PayloadKind::Forecast => core::mem::size_of::<Big<0>>(),
        }
    }

    fn label(self) -> String {
        match self {
            PayloadKind::Small => format!("{} B", self.bytes()),
            PayloadKind::Page => "4 KiB".to_string(),
            PayloadKind::Forecast => format!("{:.2} MB (Forecast)", self.bytes() as f64 / 1e6),
        }
    }
}

/// Which side of the comparison a process belongs to.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize, clap::ValueEnum)]
#[serde(rename_all = "kebab-case")]
pub enum Impl {
    /// tandem's stage runtime.
    Ours,
    /// iceoryx2 directly.
    Bare,
}

impl Impl {
    fn name(self) -> &'static str {
        match self {
            Impl::Ours => "ours",
            Impl::Bare => "bare",
        }
    }
}

pub fn wait_name(w: WaitStrategy) -> &'static str {
    match w {
        WaitStrategy::Block => "block",
        WaitStrategy::SpinThenBlock => "spin-then-block",
        WaitStrategy::BusyPoll => "busy-poll",
    }
}

// ---------------------------------------------------------------- peers --

/// Arguments of one receiving process (`tandem-bench child ipc-peer`).
#[derive(clap::Args, Debug, Clone)]
pub struct PeerArgs {
    #[arg(long)]
    pub run_id: String,
    #[arg(long, value_enum)]
    pub imp: Impl,
    #[arg(long, value_enum)]
    pub payload: PayloadKind,
    /// Receives on service `hop`, forwards on `hop + 1` unless `--last`.
    #[arg(long)]
    pub hop: usize,
    #[arg(long)]
    pub last: bool,
    #[arg(long)]
    pub round: u8,
    #[arg(long, value_enum)]
    pub wait: WaitStrategy,
    #[arg(long, default_value_t = 200)]
    pub spin_us: u64,
    /// Written once every port exists.
    #[arg(long)]
    pub ready: PathBuf,
    /// Stem of the results: `<stem>.json` and `<stem>.hlog`.
    #[arg(long)]
    pub result: PathBuf,
}

/// What a receiver measured (`<stem>.json`; histograms in `<stem>.hlog`).
#[derive(Clone, Debug, Default, Serialize, Deserialize)]
pub struct PeerResult {
    pub measured: u64,
    pub corrupt: u64,
    pub cpu_ns: u64,
    pub wall_ns: u64,
}

/// The receiving side's bookkeeping, shared by ours and bare.
struct Recorder {
    round: u8,
    /// Inbound hop, and time since the source stamped.
    hists: LatencySet,
    result: PeerResult,
    window_start: Option<(u64, u64)>,
}

impl Recorder {
    fn new(round: u8) -> Self {
        Self {
            round,
            hists: LatencySet::new(&["hop", "origin"]),
            result: PeerResult::default(),
            window_start: None,
        }
    }

    /// Records a sample received at `in_ns`; returns its flag, or `None`
    /// for a sample of another round.
    fn on_sample<M: Payload>(&mut self, m: &M, in_ns: u64) -> Option<u8> {
        let d = m.data();
        if d[1] != self.round {
            return None;
        }
        let h = m.header();
        match d[0] {
            FLAG_MEASURE => {
                if self.window_start.is_none() {
                    self.window_start = Some((report::self_cpu_ns(), monotonic_ns()));
                }
                let sent = h.stamp(StageId::Aux).out_ns;
                self.hists.get_mut(0).record_ns(in_ns.saturating_sub(sent));
                self.hists
                    .get_mut(1)
                    .record_ns(in_ns.saturating_sub(h.t_origin_ns));
                if d[d.len() - 1] != h.seq as u8 {
                    self.result.corrupt += 1;
                }
                self.result.measured += 1;
            }
            FLAG_STOP => {
                if let Some((cpu0, wall0)) = self.window_start {
                    self.result.cpu_ns = report::self_cpu_ns().saturating_sub(cpu0);
                    self.result.wall_ns = monotonic_ns().saturating_sub(wall0);
                }
            }
            _ => {}
        }
        Some(d[0])
    }

    fn write(&self, stem: &Path) -> Result<()> {
        self.hists.write_hlog(&stem.with_extension("hlog"))?;
        std::fs::write(
            stem.with_extension("json"),
            serde_json::to_vec(&self.result)?,
        )?;
        Ok(())
    }
}

fn write_ready(path: &Path) -> Result<()> {
    let tmp = path.with_extension("tmp");
    std::fs::write(&tmp, std::process::id().to_string())?;
    std::fs::rename(&tmp, path)?;
    Ok(())
}

/// Copies flag, round and check byte, so a forwarded sample is measured
/// like the one received.
fn forward_data(from: &[u8], to: &mut [u8]) {
    let n = to.len();
    to[0] = from[0];
    to[1] = from[1];
    to[n - 1] = from[from.len() - 1];
}

macro_rules! by_hop {
    ($f:ident, $ty:ident, $a:expr) => {
        match $a.hop {
            0 => $f::<$ty<0>, $ty<1>>($a),
            1 => $f::<$ty<1>, $ty<2>>($a),
            2 => $f::<$ty<2>, $ty<3>>($a),
            3 => $f::<$ty<3>, $ty<4>>($a),
            h => Err(anyhow!("hop {h} is beyond the longest chain ({MAX_HOPS})")),
        }
    };
}

/// Entry of a receiving process.
pub fn run_peer(a: &PeerArgs) -> Result<()> {
    match (a.imp, a.payload) {
        (Impl::Ours, PayloadKind::Small) => by_hop!(ours_peer, Small, a),
        (Impl::Ours, PayloadKind::Page) => by_hop!(ours_peer, Page, a),
        (Impl::Ours, PayloadKind::Forecast) => by_hop!(ours_peer, Big, a),
        (Impl::Bare, PayloadKind::Small) => by_hop!(bare_peer, Small, a),
        (Impl::Bare, PayloadKind::Page) => by_hop!(bare_peer, Page, a),
        (Impl::Bare, PayloadKind::Forecast) => by_hop!(bare_peer, Big, a),
    }
}

/// A stage process of tandem's runtime, reduced to stamping and forwarding.
fn ours_peer<I: Payload, O: Payload>(a: &PeerArgs) -> Result<()> {
    let args = StageArgs {
        run_id: a.run_id.clone(),
        // 1 Hz: a 1.5 s input deadline, never reached while samples flow.
        rate: 1.0,
        clock: ClockMode::Realtime,
        out: None,
        epoch: 0,
        shadow: false,
        wait: a.wait,
        spin_us: a.spin_us,
        deadline_periods: 1.5,
        budget_periods: 0.5,
        // The bare iceoryx2 chain it is compared with runs unprioritised.
        rt_priority: 0,
    };
    let mut rt = Runtime::new(StageId::Aux, args)?;
    let input = In::<I>::new(&rt.node)?;
    let output = if a.last {
        None
    } else {
        Some(Out::<O>::new(&rt.node)?)
    };
    write_ready(&a.ready)?;
    let mut rec = Recorder::new(a.round);
    let mut failed = None;
    rt.run(&input, |cycle, ev| {
        let Event::Input(m) = ev else { return };
        let h = cycle.stamp_out(m.header());
        let Some(flag) = rec.on_sample(m, h.stamp(StageId::Aux).in_ns) else {
            return;
        };
        if let Some(out) = &output {
            let r = out.publish(|o| {
                *o.header_mut() = h;
                forward_data(m.data(), o.data_mut());
            });
            if let Err(e) = r {
                failed = Some(e);
                cycle.stop();
            }
        }
        if flag == FLAG_STOP {
            cycle.stop();
        }
    })?;
    if let Some(e) = failed {
        return Err(e.into());
    }
    rec.write(&a.result)
}

/// The same settings tandem opens every ordinary service with.
fn bare_pubsub<T: Payload>(
    node: &Node<Svc>,
) -> Result<iceoryx2::service::port_factory::publish_subscribe::PortFactory<Svc, T, ()>> {
    let name = ServiceName::new(&format!("bare/{}", T::SERVICE))
        .map_err(|e| anyhow!("service name: {e:?}"))?;
    node.service_builder(&name)
        .publish_subscribe::<T>()
        .max_publishers(4)
        .max_subscribers(16)
        .subscriber_max_buffer_size(4)
        .history_size(1)
        .subscriber_max_borrowed_samples(2)
        .enable_safe_overflow(true)
        .max_nodes(32)
        .open_or_create()
        .map_err(|e| anyhow!("bare service {}: {e:?}", T::SERVICE))
}

fn bare_event<T: Payload>(
    node: &Node<Svc>,
) -> Result<iceoryx2::service::port_factory::event::PortFactory<Svc>> {
    let name = ServiceName::new(&format!("bare/{}.wake", T::SERVICE))
        .map_err(|e| anyhow!("service name: {e:?}"))?;
    node.service_builder(&name)
        .event()
        .max_notifiers(8)
        .max_listeners(16)
        .max_nodes(32)
        .open_or_create()
        .map_err(|e| anyhow!("bare event {}: {e:?}", T::SERVICE))
}

/// A bare iceoryx2 sender: loan, write in place, send, notify.
struct BareOut<T: Payload> {
    publisher: Publisher<Svc, T, ()>,
    notifier: Notifier<Svc>,
}

impl<T: Payload> BareOut<T> {
    fn new(node: &Node<Svc>) -> Result<Self> {
        let publisher = bare_pubsub::<T>(node)?
            .publisher_builder()
            .max_loaned_samples(2)
            .create()
            .map_err(|e| anyhow!("publisher: {e:?}"))?;
        let notifier = bare_event::<T>(node)?
            .notifier_builder()
            .create()
            .map_err(|e| anyhow!("notifier: {e:?}"))?;
        Ok(Self {
            publisher,
            notifier,
        })
    }

    fn publish(&self, write: impl FnOnce(&mut T)) -> Result<()> {
        let mut sample = self
            .publisher
            .loan_uninit()
            .map_err(|e| anyhow!("loan: {e:?}"))?;
        // SAFETY: as in tandem's `Out::publish`: `T` is plain numbers and
        // the chunk only ever held `T`s in zero-filled shared memory.
        let payload = unsafe { &mut *sample.payload_mut().as_mut_ptr() };
        write(payload);
        let sample = unsafe { sample.assume_init() };
        sample.send().map_err(|e| anyhow!("send: {e:?}"))?;
        self.notifier
            .notify()
            .map_err(|e| anyhow!("notify: {e:?}"))?;
        Ok(())
    }
}

/// The same receive loop written against iceoryx2 directly.
fn bare_peer<I: Payload, O: Payload>(a: &PeerArgs) -> Result<()> {
    let ctx = RunContext::new(&a.run_id)?;
    let node = ctx.node(StageId::Aux, "bare")?;
    let subscriber = bare_pubsub::<I>(&node)?
        .subscriber_builder()
        .create()
        .map_err(|e| anyhow!("subscriber: {e:?}"))?;
    let listener = bare_event::<I>(&node)?
        .listener_builder()
        .create()
        .map_err(|e| anyhow!("listener: {e:?}"))?;
    let output = if a.last {
        None
    } else {
        Some(BareOut::<O>::new(&node)?)
    };
    let waitset = WaitSetBuilder::new()
        .signal_handling_mode(SignalHandlingMode::Disabled)
        .create::<Svc>()
        .map_err(|e| anyhow!("waitset: {e:?}"))?;
    let _attachment = waitset
        .attach_deadline(&listener, Duration::from_millis(1500))
        .map_err(|e| anyhow!("attach: {e:?}"))?;
    write_ready(&a.ready)?;
    let mut rec = Recorder::new(a.round);
    loop {
        bare_wait(a, &waitset, &subscriber)?;
        let _ = listener.try_wait(|_| {});
        let mut newest = None;
        while let Some(s) = subscriber
            .receive()
            .map_err(|e| anyhow!("receive: {e:?}"))?
        {
            newest = Some(s);
        }
        let Some(sample) = newest else { continue };
        let in_ns = monotonic_ns();
        let m = sample.payload();
        let Some(flag) = rec.on_sample(m, in_ns) else {
            continue;
        };
        if let Some(out) = &output {
            let mut h = Header::derived(m.header(), StageId::Aux, 0);
            h.stamps[StageId::Aux as usize] = Stamp {
                in_ns,
                out_ns: monotonic_ns(),
            };
            out.publish(|o| {
                *o.header_mut() = h;
                forward_data(m.data(), o.data_mut());
            })?;
        }
        if flag == FLAG_STOP {
            break;
        }
    }
    rec.write(&a.result)
}

/// Returns once a sample may be there, waiting as `a.wait` says: on the
/// waitset, spinning on `has_samples` (then the waitset after
/// `a.spin_us`), or spinning only.
fn bare_wait<I: Payload>(
    a: &PeerArgs,
    waitset: &WaitSet<Svc>,
    subscriber: &Subscriber<Svc, I, ()>,
) -> Result<()> {
    let block = || {
        waitset
            .wait_and_process_once_with_timeout(
                |_| CallbackProgression::Continue,
                Duration::from_millis(100),
            )
            .map(|_| ())
            .map_err(|e| anyhow!("wait: {e:?}"))
    };
    let has_samples = || {
        subscriber
            .has_samples()
            .map_err(|e| anyhow!("has_samples: {e:?}"))
    };
    match a.wait {
        WaitStrategy::Block => block()?,
        WaitStrategy::SpinThenBlock | WaitStrategy::BusyPoll => {
            let spin_until = Instant::now() + Duration::from_micros(a.spin_us);
            loop {
                if has_samples()? {
                    break;
                }
                if a.wait == WaitStrategy::SpinThenBlock && Instant::now() > spin_until {
                    block()?;
                    break;
                }
                std::hint::spin_loop();
            }
        }
    }
    Ok(())
}

// --------------------------------------------------------------- source --

/// The bench process's sending end of one implementation.
trait Source {
    /// Stamps, then loans, writes, sends and notifies one sample.
    fn send(&self, seq: u64, flag: u8, round: u8) -> Result<()>;
}

fn fill<M: Payload>(m: &mut M, seq: u64, t0: u64, flag: u8, round: u8) {
    let mut h = Header {
        seq,
        t_origin_ns: t0,
        publisher: StageId::Aux as u32,
        ..Header::default()
    };
    h.stamps[StageId::Aux as usize].out_ns = t0;
    *m.header_mut() = h;
    let d = m.data_mut();
    let n = d.len();
    d[0] = flag;
    d[1] = round;
    d[n - 1] = seq as u8;
}

struct OursSource<M: Payload>(Out<M>);

impl<M: Payload> Source for OursSource<M> {
    fn send(&self, seq: u64, flag: u8, round: u8) -> Result<()> {
        let t0 = monotonic_ns();
        self.0.publish(|m| fill(m, seq, t0, flag, round))?;
        Ok(())
    }
}

struct BareSource<M: Payload>(BareOut<M>);

impl<M: Payload> Source for BareSource<M> {
    fn send(&self, seq: u64, flag: u8, round: u8) -> Result<()> {
        let t0 = monotonic_ns();
        self.0.publish(|m| fill(m, seq, t0, flag, round))
    }
}

// ---------------------------------------------------------------- bench --

#[derive(clap::Args, Debug, Clone)]
pub struct IpcArgs {
    /// Measured samples per implementation and configuration.
    #[arg(long, default_value_t = 4000)]
    pub samples: u64,
    /// Alternating rounds the samples are split into (ours, bare, bare,
    /// ours, ...), each with fresh receiving processes.
    #[arg(long, default_value_t = 10)]
    pub rounds: u32,
    /// Unmeasured samples at the start of every round (page faults of fresh
    /// shared memory, first wake-ups).
    #[arg(long, default_value_t = 100)]
    pub warmup: u64,
    /// Time between two samples, microseconds.
    #[arg(long, default_value_t = 1000)]
    pub interval_us: u64,
    /// Spin time of `spin-then-block`, microseconds (the runtime default).
    #[arg(long, default_value_t = 200)]
    pub spin_us: u64,
    #[arg(long, value_enum, num_args = 1.., value_delimiter = ',', default_values = ["small", "page", "forecast"])]
    pub payloads: Vec<PayloadKind>,
    #[arg(long, value_enum, num_args = 1.., value_delimiter = ',', default_values = ["block", "spin-then-block", "busy-poll"])]
    pub waits: Vec<WaitStrategy>,
    /// Chain lengths (1 to 4 hops).
    #[arg(long, num_args = 1.., value_delimiter = ',', default_values = ["1", "4"])]
    pub hops: Vec<usize>,
    #[command(flatten)]
    pub json: JsonArgs,
    /// Folder for HdrHistogram logs and percentile plots.
    #[arg(long, default_value = "bench-out/ipc")]
    pub out: PathBuf,
    /// Skip the PNG plots.
    #[arg(long)]
    pub no_plots: bool,
}

impl IpcArgs {
    fn validate(&self) -> Result<()> {
        if self.samples == 0 || self.rounds == 0 {
            bail!("--samples and --rounds must be at least 1");
        }
        if self.rounds > 200 {
            bail!("--rounds must be at most 200");
        }
        if let Some(h) = self.hops.iter().find(|&&h| h == 0 || h > MAX_HOPS) {
            bail!("--hops {h}: chains of 1 to {MAX_HOPS} hops");
        }
        if self.interval_us == 0 || self.interval_us > 1_000_000 {
            bail!("--interval-us must be 1..=1000000");
        }
        Ok(())
    }
}

/// One implementation's numbers in one configuration.
#[derive(Clone, Debug, Default, Serialize, Deserialize)]
pub struct Side {
    /// Source stamp to last receiver, nanoseconds.
    pub latency_ns: PercentileTable,
    pub sent: u64,
    /// Samples whose check byte did not match (must be 0).
    pub corrupt: u64,
    /// CPU of all receiving processes per wall second, percent of a core.
    pub receiver_cpu_percent: f64,
}

#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct IpcConfig {
    pub hops: usize,
    pub payload: PayloadKind,
    pub payload_bytes: usize,
    pub wait: String,
    pub ours: Side,
    pub bare: Side,
    /// ours / bare (`None` when bare got no sample).
    pub ratio_p50: Option<f64>,
    pub ratio_p99: Option<f64>,
    pub hlog: PathBuf,
    pub png: Option<PathBuf>,
}

#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct IpcSettings {
    pub samples: u64,
    pub rounds: u32,
    pub warmup: u64,
    pub interval_us: u64,
    pub spin_us: u64,
    pub cpus: usize,
    /// `/proc/loadavg` before and after (other work on the machine).
    pub loadavg_before: String,
    pub loadavg_after: String,
}

#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct IpcReport {
    pub settings: IpcSettings,
    pub configs: Vec<IpcConfig>,
}

/// What one round of one implementation gave.
struct RoundResult {
    hist: Histogram<u64>,
    corrupt: u64,
    cpu_percent: f64,
}

struct Peer {
    child: Child,
    ready: PathBuf,
    result: PathBuf,
}

/// `tandem-bench ipc`.
pub fn run(a: &IpcArgs, cmd: &SelfCommand) -> Result<IpcReport> {
    a.validate()?;
    std::fs::create_dir_all(&a.out).with_context(|| format!("creating {}", a.out.display()))?;
    let scratch = std::env::temp_dir().join(format!(
        "tandem-bench-ipc-{}-{}",
        std::process::id(),
        monotonic_ns()
    ));
    std::fs::create_dir_all(&scratch)?;
    let loadavg_before = report::loadavg();
    let mut configs = Vec::new();
    let mut index = 0;
    let bar = Progress::bar((a.hops.len() * a.payloads.len() * a.waits.len()) as u64);
    for &hops in &a.hops {
        for &payload in &a.payloads {
            for &wait in &a.waits {
                index += 1;
                bar.set_message(format!(
                    "{hops} hop(s), {}, {}",
                    payload.name(),
                    wait_name(wait)
                ));
                // One iceoryx2 namespace per configuration: nothing of an
                // earlier one is seen (RunContext prefixes every file).
                let run_id = format!("bi{}-{index}", std::process::id());
                let r = match payload {
                    PayloadKind::Small => {
                        measure::<Small<0>>(a, cmd, &run_id, &scratch, hops, payload, wait)
                    }
                    PayloadKind::Page => {
                        measure::<Page<0>>(a, cmd, &run_id, &scratch, hops, payload, wait)
                    }
                    PayloadKind::Forecast => {
                        measure::<Big<0>>(a, cmd, &run_id, &scratch, hops, payload, wait)
                    }
                };
                tandem_pipeline::process::remove_run_leftovers(&run_id);
                let c = r.with_context(|| {
                    format!("{hops} hop(s), {}, {}", payload.name(), wait_name(wait))
                })?;
                bar.inc(1);
                tracing::info!(
                    "ipc: {} hop(s) {} {}: ours p50 {} µs, bare p50 {} µs",
                    hops,
                    payload.name(),
                    wait_name(wait),
                    report::us(c.ours.latency_ns.p50),
                    report::us(c.bare.latency_ns.p50)
                );
                configs.push(c);
            }
        }
    }
    let _ = std::fs::remove_dir_all(&scratch);
    let rep = IpcReport {
        settings: IpcSettings {
            samples: a.samples,
            rounds: a.rounds,
            warmup: a.warmup,
            interval_us: a.interval_us,
            spin_us: a.spin_us,
            cpus: crate::load::online_cpus(),
            loadavg_before,
            loadavg_after: report::loadavg(),
        },
        configs,
    };
    a.json.write_file(&rep)?;
    Ok(rep)
}

#[allow(clippy::too_many_arguments)]
fn measure<M: Payload>(
    a: &IpcArgs,
    cmd: &SelfCommand,
    run_id: &str,
    scratch: &Path,
    hops: usize,
    payload: PayloadKind,
    wait: WaitStrategy,
) -> Result<IpcConfig> {
    let ctx = RunContext::new(run_id)?;
    let node = ctx.node(StageId::Aux, "bench-source")?;
    let ours = OursSource(Out::<M>::new(&node)?);
    let bare = BareSource(BareOut::<M>::new(&node)?);
    let mut tally = Tally::new();
    let per_round = a.samples.div_ceil(a.rounds as u64);
    let mut seq = 0u64;
    for round in 0..a.rounds {
        let order = if round % 2 == 0 {
            [Impl::Ours, Impl::Bare]
        } else {
            [Impl::Bare, Impl::Ours]
        };
        for imp in order {
            let source: &dyn Source = match imp {
                Impl::Ours => &ours,
                Impl::Bare => &bare,
            };
            let spec = RoundSpec {
                run_id,
                imp,
                payload,
                hops,
                round: round as u8,
                wait,
            };
            let r = one_round(a, cmd, scratch, &spec, source, per_round, &mut seq)?;
            tally.record(imp, r)?;
        }
    }
    let stem = format!("ipc-{hops}hop-{}-{}", payload.name(), wait_name(wait));
    let hlog = a.out.join(format!("{stem}.hlog"));
    tally.write_hlog(&hlog)?;
    let png = if a.no_plots {
        None
    } else {
        let p = a.out.join(format!("{stem}.png"));
        let title = format!(
            "{hops} hop(s), {}, {} (interval {} µs)",
            payload.label(),
            wait_name(wait),
            a.interval_us
        );
        tally.plot(&p, &title)?;
        Some(p)
    };
    let sent = per_round * a.rounds as u64;
    let (o, b) = (tally.side(Impl::Ours, sent), tally.side(Impl::Bare, sent));
    let ratio = |x: u64, y: u64| (y > 0).then(|| x as f64 / y as f64);
    Ok(IpcConfig {
        hops,
        payload,
        payload_bytes: payload.bytes(),
        wait: wait_name(wait).to_string(),
        ratio_p50: ratio(o.latency_ns.p50, b.latency_ns.p50),
        ratio_p99: ratio(o.latency_ns.p99, b.latency_ns.p99),
        ours: o,
        bare: b,
        hlog,
        png,
    })
}

/// One configuration's rounds so far, per implementation (indexed by
/// `Impl as usize`): the merged latency histogram, corrupt samples and
/// each round's receiver CPU.
struct Tally {
    hist: [Histogram<u64>; 2],
    corrupt: [u64; 2],
    cpu: [Vec<f64>; 2],
}

impl Tally {
    fn new() -> Self {
        Self {
            hist: [new_histogram(), new_histogram()],
            corrupt: [0; 2],
            cpu: [Vec::new(), Vec::new()],
        }
    }

    fn record(&mut self, imp: Impl, r: RoundResult) -> Result<()> {
        let i = imp as usize;
        self.hist[i]
            .add(&r.hist)
            .map_err(|e| anyhow!("merging: {e:?}"))?;
        self.corrupt[i] += r.corrupt;
        self.cpu[i].push(r.cpu_percent);
        Ok(())
    }

    /// Both histograms as one HdrHistogram log, ours first.
    fn write_hlog(&self, path: &Path) -> Result<()> {
        let mut set = LatencySet::new(&[]);
        for (i, imp) in [Impl::Ours, Impl::Bare].into_iter().enumerate() {
            set.items.push(Latency {
                name: imp.name().to_string(),
                hist: self.hist[i].clone(),
            });
        }
        set.write_hlog(path)?;
        Ok(())
    }

    fn plot(&self, path: &Path, title: &str) -> Result<()> {
        report::percentile_png(
            path,
            title,
            &[
                ("ours (stage runtime)".to_string(), &self.hist[0]),
                ("bare iceoryx2".to_string(), &self.hist[1]),
            ],
        )
    }

    fn side(&self, imp: Impl, sent: u64) -> Side {
        let i = imp as usize;
        Side {
            latency_ns: PercentileTable::of(&self.hist[i]),
            sent,
            corrupt: self.corrupt[i],
            receiver_cpu_percent: self.cpu[i].iter().sum::<f64>() / self.cpu[i].len().max(1) as f64,
        }
    }
}

struct RoundSpec<'a> {
    run_id: &'a str,
    imp: Impl,
    payload: PayloadKind,
    hops: usize,
    round: u8,
    wait: WaitStrategy,
}

fn one_round(
    a: &IpcArgs,
    cmd: &SelfCommand,
    scratch: &Path,
    s: &RoundSpec,
    source: &dyn Source,
    samples: u64,
    seq: &mut u64,
) -> Result<RoundResult> {
    let mut peers = Vec::new();
    for hop in 0..s.hops {
        peers.push(start_peer(a, cmd, scratch, s, hop)?);
    }
    let outcome = drive(a, s, source, samples, seq, &mut peers);
    // Whatever happened, no peer outlives its round.
    for p in &mut peers {
        if p.child.try_wait().ok().flatten().is_none() {
            let _ = p.child.kill();
            let _ = p.child.wait();
        }
    }
    outcome?;
    round_result(&peers)
}

/// Starts the peer process of hop `hop` (the last one forwards nothing).
fn start_peer(
    a: &IpcArgs,
    cmd: &SelfCommand,
    scratch: &Path,
    s: &RoundSpec,
    hop: usize,
) -> Result<Peer> {
    let tag = format!("{}-{}-{}", s.imp.name(), s.round, hop);
    let ready = scratch.join(format!("ready-{tag}"));
    let result = scratch.join(format!("peer-{tag}"));
    let _ = std::fs::remove_file(&ready);
    let mut args: Vec<String> = [
        "ipc-peer",
        "--run-id",
        s.run_id,
        "--imp",
        s.imp.name(),
        "--payload",
        s.payload.name(),
        "--hop",
        &hop.to_string(),
        "--round",
        &s.round.to_string(),
        "--wait",
        wait_name(s.wait),
        "--spin-us",
        &a.spin_us.to_string(),
    ]
    .iter()
    .map(|x| x.to_string())
    .collect();
    args.extend([
        "--ready".to_string(),
        ready.display().to_string(),
        "--result".to_string(),
        result.display().to_string(),
    ]);
    if hop + 1 == s.hops {
        args.push("--last".into());
    }
    let child = cmd
        .command(&args)
        .stdin(Stdio::null())
        .stdout(Stdio::null())
        .spawn()
        .context("starting an ipc peer")?;
    Ok(Peer {
        child,
        ready,
        result,
    })
}

/// The round's numbers from the peers' result files: the summed receiver
/// CPU and corrupt samples of every hop, and the last hop's histogram.
fn round_result(peers: &[Peer]) -> Result<RoundResult> {
    let mut cpu_percent = 0.0;
    let mut corrupt = 0;
    for p in peers {
        let r: PeerResult = serde_json::from_slice(
            &std::fs::read(p.result.with_extension("json")).context("peer result")?,
        )?;
        if r.wall_ns > 0 {
            cpu_percent += 100.0 * r.cpu_ns as f64 / r.wall_ns as f64;
        }
        corrupt += r.corrupt;
    }
    let last = peers.last().context("no peers")?;
    let hists = tandem_pipeline::latency::read_hlog(
        &std::fs::read(last.result.with_extension("hlog")).context("peer histograms")?,
    )
    .map_err(|e| anyhow!("peer histograms: {e}"))?;
    let hist = hists
        .into_iter()
        .find(|(n, _)| n == "origin")
        .map(|(_, h)| h)
        .context("no 'origin' histogram")?;
    Ok(RoundResult {
        hist,
        corrupt,
        cpu_percent,
    })
}

/// Waits for the peers' ports, sends warm-up, measured and stop samples,
/// and waits for the peers to exit.
fn drive(
    a: &IpcArgs,
    s: &RoundSpec,
    source: &dyn Source,
    samples: u64,
    seq: &mut u64,
    peers: &mut [Peer],
) -> Result<()> {
    let t0 = Instant::now();
    while !peers.iter().all(|p| p.ready.exists()) {
        check_alive(peers)?;
        if t0.elapsed() > Duration::from_secs(30) {
            bail!("ipc peers not ready within 30 s");
        }
        std::thread::sleep(Duration::from_millis(1));
    }
    let interval = a.interval_us * 1000;
    let mut next = monotonic_ns() + interval;
    for i in 0..a.warmup + samples {
        sleep_until_ns(next);
        next += interval;
        *seq += 1;
        let flag = if i < a.warmup {
            FLAG_WARMUP
        } else {
            FLAG_MEASURE
        };
        source.send(*seq, flag, s.round)?;
    }
    // The stop sample is the newest, so a receiver taking the newest
    // always sees it; it is repeated in case a chain dropped one.
    let t_stop = Instant::now();
    loop {
        sleep_until_ns(next);
        next += interval.max(20_000_000);
        *seq += 1;
        source.send(*seq, FLAG_STOP, s.round)?;
        let mut all_done = true;
        for p in peers.iter_mut() {
            match p.child.try_wait()? {
                Some(st) if !st.success() => bail!("an ipc peer failed: {st}"),
                Some(_) => {}
                None => all_done = false,
            }
        }
        if all_done {
            return Ok(());
        }
        if t_stop.elapsed() > Duration::from_secs(15) {
            bail!("ipc peers did not stop within 15 s");
        }
    }
}

fn check_alive(peers: &mut [Peer]) -> Result<()> {
    for p in peers.iter_mut() {
        if let Some(st) = p.child.try_wait()? {
            bail!("an ipc peer exited before it was ready: {st}");
        }
    }
    Ok(())
}

// --------------------------------------------------------------- output --

/// The two Markdown tables of `tandem-bench ipc`.
pub fn markdown(r: &IpcReport) -> String {
    let s = &r.settings;
    let mut o = String::new();
    o.push_str(&format!(
        "### Stage runtime hop against bare iceoryx2\n\n\
         One sample every {} µs, {} measured samples per implementation and \
         configuration in {} alternating rounds (fresh receiving processes each, \
         {} warm-up samples), {} cores. Latency: CLOCK_MONOTONIC at the sender \
         before the loan to the last receiver after its receive. Receiver CPU: \
         user+system time of all receiving processes per wall second (100 % = one \
         core). spin-then-block spins {} µs after each cycle. Load average before / \
         after: {} / {}.\n\n",
        s.interval_us,
        s.samples,
        s.rounds,
        s.warmup,
        s.cpus,
        s.spin_us,
        s.loadavg_before,
        s.loadavg_after
    ));
    o.push_str(
        "| hops | payload | wait | impl | samples | p50 µs | p99 µs | p99.9 µs | p99.99 µs | max µs | receiver CPU % | ours/bare p50 | ours/bare p99 |\n\
         |---|---|---|---|---|---|---|---|---|---|---|---|---|\n",
    );
    for c in &r.configs {
        for (name, side) in [("ours", &c.ours), ("bare", &c.bare)] {
            let ratios = if name == "ours" {
                let f = |r: Option<f64>| r.map(|r| format!("{r:.2}")).unwrap_or_else(|| "-".into());
                format!("{} | {}", f(c.ratio_p50), f(c.ratio_p99))
            } else {
                " | ".to_string()
            };
            o.push_str(&format!(
                "| {} | {} | {} | {} | {} | {} | {:.1} | {} |\n",
                c.hops,
                c.payload.label(),
                c.wait,
                name,
                side.latency_ns.count,
                percentile_cells(&side.latency_ns),
                side.receiver_cpu_percent,
                ratios
            ));
        }
    }
    o.push_str(
        "\n### Wait strategies: latency against CPU\n\n\
         | hops | payload | wait | ours p50 µs | ours p99 µs | ours p99.9 µs | ours CPU % | bare p50 µs | bare p99 µs | bare p99.9 µs | bare CPU % |\n\
         |---|---|---|---|---|---|---|---|---|---|---|\n",
    );
    let mut sorted: Vec<&IpcConfig> = r.configs.iter().collect();
    sorted.sort_by_key(|c| (c.hops, c.payload as u8));
    for c in sorted {
        o.push_str(&format!(
            "| {} | {} | {} | {} | {} | {} | {:.1} | {} | {} | {} | {:.1} |\n",
            c.hops,
            c.payload.label(),
            c.wait,
            report::us(c.ours.latency_ns.p50),
            report::us(c.ours.latency_ns.p99),
            report::us(c.ours.latency_ns.p999),
            c.ours.receiver_cpu_percent,
            report::us(c.bare.latency_ns.p50),
            report::us(c.bare.latency_ns.p99),
            report::us(c.bare.latency_ns.p999),
            c.bare.receiver_cpu_percent,
        ));
    }
    o
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn payload_sizes_match_the_issue() {
        assert_eq!(PayloadKind::Small.bytes(), 144 + 64);
        assert_eq!(PayloadKind::Page.bytes(), 4096);
        assert_eq!(
            PayloadKind::Forecast.bytes(),
            core::mem::size_of::<Forecast>()
        );
        assert_eq!(<Small<2> as Message>::SERVICE, "bench/small/2");
        assert_eq!(<Big<4> as Message>::SERVICE, "bench/forecast/4");
    }

    /// A short run of every configuration: ~200 measured samples each.
    #[test]
    fn a_short_ipc_bench_fills_every_histogram_and_its_json_has_every_table_field() {
        let out =
            std::env::temp_dir().join(format!("tandem-bench-ipc-test-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&out);
        let json = out.join("ipc.json");
        let a = IpcArgs {
            samples: 200,
            rounds: 2,
            warmup: 30,
            interval_us: 300,
            spin_us: 200,
            payloads: vec![PayloadKind::Small, PayloadKind::Page, PayloadKind::Forecast],
            waits: vec![
                WaitStrategy::Block,
                WaitStrategy::SpinThenBlock,
                WaitStrategy::BusyPoll,
            ],
            hops: vec![1, 4],
            json: JsonArgs {
                json: false,
                json_out: Some(json.clone()),
            },
            out: out.clone(),
            no_plots: false,
        };
        let rep = run(&a, &SelfCommand::for_tests()).unwrap();
        assert_eq!(rep.configs.len(), 2 * 3 * 3);
        for c in &rep.configs {
            assert_config_filled(c);
        }
        // The CPU column shows the cost of spinning: a busy-polling
        // receiver uses more CPU than a blocked one.
        let cpu = |w: &str| {
            rep.configs
                .iter()
                .find(|c| c.hops == 1 && c.payload == PayloadKind::Small && c.wait == w)
                .unwrap()
                .ours
                .receiver_cpu_percent
        };
        assert!(
            cpu("busy-poll") > 2.0 * cpu("block"),
            "{} vs {}",
            cpu("busy-poll"),
            cpu("block")
        );

        let table = markdown(&rep);
        assert_eq!(table.matches("| ours |").count(), rep.configs.len());
        let v: serde_json::Value = serde_json::from_slice(&std::fs::read(&json).unwrap()).unwrap();
        assert_json_has_every_table_field(&v, rep.configs.len());
        let parsed: IpcReport = serde_json::from_value(v).unwrap();
        assert_eq!(parsed.configs.len(), rep.configs.len());
        std::fs::remove_dir_all(&out).unwrap();
    }

    /// One configuration of the short bench: both histograms filled and
    /// monotonic, nothing corrupt, the log and the plot written.
    fn assert_config_filled(c: &IpcConfig) {
        for side in [&c.ours, &c.bare] {
            let t = &side.latency_ns;
            // Filled: samples can be overwritten when a receiver is
            // late (newest wins), never all of them.
            assert!(t.count > 0 && t.count <= 200, "{c:?}");
            assert!(report::monotonic(t), "{c:?}");
            assert_eq!(side.corrupt, 0, "{c:?}");
            assert!(side.receiver_cpu_percent.is_finite() && side.receiver_cpu_percent >= 0.0);
        }
        let back = tandem_pipeline::latency::read_hlog(&std::fs::read(&c.hlog).unwrap()).unwrap();
        let names: Vec<&str> = back.iter().map(|(n, _)| n.as_str()).collect();
        assert_eq!(names, ["ours", "bare"]);
        assert_eq!(back[0].1.len(), c.ours.latency_ns.count);
        assert!(std::fs::metadata(c.png.as_ref().unwrap()).unwrap().len() > 1000);
    }

    /// The JSON has the settings and, for each of `n` configurations, every
    /// field the table prints.
    fn assert_json_has_every_table_field(v: &serde_json::Value, n: usize) {
        for key in [
            "samples",
            "rounds",
            "warmup",
            "interval_us",
            "spin_us",
            "cpus",
        ] {
            assert!(v["settings"][key].is_number(), "{key}");
        }
        let configs = v["configs"].as_array().unwrap();
        assert_eq!(configs.len(), n);
        for c in configs {
            for key in ["hops", "payload_bytes", "ratio_p50", "ratio_p99"] {
                assert!(c[key].is_number(), "{key}: {c}");
            }
            assert!(c["payload"].is_string() && c["wait"].is_string());
            for side in ["ours", "bare"] {
                for key in ["count", "p50", "p99", "p999", "p9999", "max"] {
                    assert!(c[side]["latency_ns"][key].is_u64(), "{side}.{key}");
                }
                assert!(c[side]["receiver_cpu_percent"].is_number());
            }
        }
    }
}
