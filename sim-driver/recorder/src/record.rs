//! The recorder process's loop: one subscriber per service, woken by the
//! services' events through one WaitSet; each sample is logged on its raw
//! channel (and the scene channel at [`SCENE_HZ`]) to the MCAP file and, with
//! `--live`, the Foxglove WebSocket server.
//!
//! Off the command path by construction: nobody waits for the recorder, and
//! every service has safe overflow on, so when the recorder falls behind
//! iceoryx2 overwrites the oldest sample in the recorder's own buffer (its
//! `Forecast` buffer holds two). Those losses show as seq gaps per channel;
//! a frame logged later than the stages' input deadline after its origin
//! stamp is a deadline miss of the recorder. Both are in `recorder.json`
//! and in the recorder's `Health` (`deadline_misses`, `detail` = gaps,
//! `detail2` = messages written).

use crate::channels::{self, Recorded, SCENE_TOPIC};
use crate::scene::SceneState;
use anyhow::{Context as _, Result};
use foxglove::{Context, McapCompression, McapWriteOptions, PartialMetadata, RawChannel};
use serde::Serialize;
use std::cell::RefCell;
use std::collections::BTreeMap;
use std::fs::File;
use std::io::BufWriter;
use std::path::PathBuf;
use std::sync::atomic::Ordering;
use std::sync::Arc;
use std::time::{Duration, Instant};
use tandem_pipeline::iceoryx2::prelude::{CallbackProgression, SignalHandlingMode, WaitSetBuilder};
use tandem_pipeline::ipc::Svc;
use tandem_pipeline::runtime::stop_flag;
use tandem_pipeline::*;

/// Scene updates per second of sim time (the raw channels get every sample).
pub const SCENE_HZ: f64 = 10.0;

/// What the recorder does.
#[derive(Clone, Debug)]
pub struct RecorderOptions {
    pub run_id: String,
    /// Run folder: `recording.mcap` and `recorder.json` go here.
    pub out: PathBuf,
    pub rate_hz: f64,
    pub clock: ClockMode,
    /// Write `recording.mcap` (off: live view only).
    pub record: bool,
    /// Serve the Foxglove WebSocket on 127.0.0.1:PORT.
    pub live: Option<u16>,
    /// Files stored as MCAP attachments (the run's config, map, scenario).
    pub attach: Vec<PathBuf>,
    /// Extra entries of the `tandem` metadata record.
    pub metadata: BTreeMap<String, String>,
}

/// Per channel: messages and bytes written, seq gaps seen.
#[derive(Clone, Debug, Default, Serialize, serde::Deserialize)]
pub struct ChannelStats {
    pub messages: u64,
    pub bytes: u64,
    /// Frames missing between two samples of a per-frame service: lost by
    /// the recorder (overflow) or never published by the stage.
    pub seq_gaps: u64,
    /// Received but dropped because the writer thread was this far behind.
    pub writer_drops: u64,
}

/// What the receiving thread hands the writer thread.
enum Write {
    Raw {
        channel: usize,
        log_time: u64,
        bytes: Vec<u8>,
    },
    Scene {
        log_time: u64,
        scene: Box<foxglove::messages::SceneUpdate>,
    },
}

/// Messages the writer may lag behind by before samples are dropped.
const WRITER_QUEUE: usize = 4096;

/// The receiving side of the writer thread: samples are copied into
/// recycled buffers and queued, so receiving never waits on compression
/// or file I/O (the writer thread does both).
struct WriterLink {
    tx: std::sync::mpsc::SyncSender<Write>,
    pool: std::sync::mpsc::Receiver<Vec<u8>>,
}

impl WriterLink {
    /// Queues a raw message; false when the queue is full (dropped).
    fn raw(&self, channel: usize, log_time: u64, bytes: &[u8]) -> bool {
        let mut buf = self.pool.try_recv().unwrap_or_default();
        buf.clear();
        buf.extend_from_slice(bytes);
        self.tx
            .try_send(Write::Raw {
                channel,
                log_time,
                bytes: buf,
            })
            .is_ok()
    }
}

/// The writer thread: logs every queued message to the sinks (MCAP file,
/// WebSocket server) and returns the buffers for reuse.
fn writer_thread(
    rx: std::sync::mpsc::Receiver<Write>,
    pool: std::sync::mpsc::Sender<Vec<u8>>,
    raw: Vec<Arc<RawChannel>>,
    scene: foxglove::Channel<foxglove::messages::SceneUpdate>,
) {
    while let Ok(w) = rx.recv() {
        match w {
            Write::Raw {
                channel,
                log_time,
                bytes,
            } => {
                raw[channel].log_with_meta(&bytes, PartialMetadata::with_log_time(log_time));
                let _ = pool.send(bytes);
            }
            Write::Scene { log_time, scene: s } => {
                scene.log_with_meta(&*s, PartialMetadata::with_log_time(log_time));
            }
        }
    }
}

/// `recorder.json`.
#[derive(Debug, Default, Serialize, serde::Deserialize)]
pub struct RecorderReport {
    pub channels: BTreeMap<String, ChannelStats>,
    pub scene_messages: u64,
    /// Frames logged later than the input deadline after their origin stamp.
    pub deadline_misses: u64,
    pub file_bytes: u64,
    pub wall_s: f64,
    /// The recorder's own CPU time (both threads), seconds, and as a share
    /// of one core over `wall_s`.
    pub cpu_s: f64,
    pub cpu_share_of_core: f64,
    pub live_port: Option<u16>,
    pub live_error: Option<String>,
}

/// One service's subscriber and raw channel.
/// Shared, not mutable: the WaitSet borrows the subscribers' listeners for
/// the whole run, so the counters sit in a `RefCell`.
struct Tap<T: Recorded> {
    input: In<T>,
    /// Index of its raw channel in the writer's table.
    channel: usize,
    counts: RefCell<Counts>,
    per_frame: bool,
}

#[derive(Default)]
struct Counts {
    stats: ChannelStats,
    /// Highest seq seen (per-frame services only).
    max_seq: Option<u64>,
}

impl<T: Recorded> Tap<T> {
    fn new(
        node: &StageNode,
        ctx: &Arc<Context>,
        raw: &mut Vec<Arc<RawChannel>>,
        per_frame: bool,
    ) -> Result<Self> {
        let info = channels::services()
            .into_iter()
            .find(|s| s.service == T::SERVICE)
            .context("service missing from the channel table")?;
        let channel = ctx
            .channel_builder(channels::raw_topic(T::SERVICE))
            .message_encoding(channels::RAW_ENCODING)
            .metadata(channels::channel_metadata(&info))
            .build_raw()
            .with_context(|| format!("channel for {}", T::SERVICE))?;
        raw.push(channel);
        Ok(Self {
            input: In::tap(node)?,
            channel: raw.len() - 1,
            counts: RefCell::default(),
            per_frame,
        })
    }

    /// Logs every waiting sample; `seen` lets the scene and the deadline
    /// count look at each one.
    fn drain(&self, newest_sim_ns: u64, w: &WriterLink, mut seen: impl FnMut(&T)) -> Result<()> {
        self.input.drain_events();
        let mut c = self.counts.borrow_mut();
        while let Some(s) = self.input.receive()? {
            let msg = s.payload();
            let bytes = channels::encode(msg);
            if !w.raw(self.channel, msg.log_time_ns(newest_sim_ns), bytes) {
                c.stats.writer_drops += 1;
            }
            c.stats.messages += 1;
            c.stats.bytes += bytes.len() as u64;
            if self.per_frame {
                let seq = msg.header().seq;
                if let Some(m) = c.max_seq {
                    c.stats.seq_gaps += seq.saturating_sub(m + 1);
                }
                c.max_seq = Some(c.max_seq.map_or(seq, |m| m.max(seq)));
            }
            seen(msg);
        }
        Ok(())
    }

    fn stats(&self) -> ChannelStats {
        self.counts.borrow().stats.clone()
    }
}

struct Taps {
    frame: Tap<SensorFrame>,
    fix: Tap<HumanFix>,
    forecast: Tap<Forecast>,
    command: Tap<Command>,
    status: Tap<PlannerStatus>,
    directive: Tap<Directive>,
    alert: Tap<Alert>,
    guide: Tap<GuidePath>,
    choice: Tap<HumanChoice>,
    health: Tap<Health>,
}

impl Taps {
    fn open(node: &StageNode, ctx: &Arc<Context>, raw: &mut Vec<Arc<RawChannel>>) -> Result<Self> {
        Ok(Self {
            frame: Tap::new(node, ctx, raw, true)?,
            fix: Tap::new(node, ctx, raw, true)?,
            forecast: Tap::new(node, ctx, raw, true)?,
            command: Tap::new(node, ctx, raw, true)?,
            status: Tap::new(node, ctx, raw, true)?,
            directive: Tap::new(node, ctx, raw, true)?,
            alert: Tap::new(node, ctx, raw, false)?,
            guide: Tap::new(node, ctx, raw, false)?,
            choice: Tap::new(node, ctx, raw, false)?,
            health: Tap::new(node, ctx, raw, false)?,
        })
    }

    fn stats(&self) -> BTreeMap<String, ChannelStats> {
        [
            (SensorFrame::SERVICE, self.frame.stats()),
            (HumanFix::SERVICE, self.fix.stats()),
            (Forecast::SERVICE, self.forecast.stats()),
            (Command::SERVICE, self.command.stats()),
            (PlannerStatus::SERVICE, self.status.stats()),
            (Directive::SERVICE, self.directive.stats()),
            (Alert::SERVICE, self.alert.stats()),
            (GuidePath::SERVICE, self.guide.stats()),
            (HumanChoice::SERVICE, self.choice.stats()),
            (Health::SERVICE, self.health.stats()),
        ]
        .into_iter()
        .map(|(k, v)| (k.to_string(), v))
        .collect()
    }
}

/// The recorder's state between wake-ups.
struct Recorder {
    scene: SceneState,
    writer: WriterLink,
    next_scene_ns: u64,
    deadline_ns: u64,
    report: RecorderReport,
}

impl Recorder {
    /// Logs everything that is waiting, frames first so the scene and the
    /// Health log time follow the newest frame.
    fn drain(&mut self, taps: &Taps) -> Result<()> {
        let (scene, deadline_ns, misses) = (
            &mut self.scene,
            self.deadline_ns,
            &mut self.report.deadline_misses,
        );
        let mut new_frame = false;
        let w = &self.writer;
        taps.frame.drain(0, w, |f| {
            scene.frame(f);
            new_frame = true;
            if monotonic_ns().saturating_sub(f.header.t_origin_ns) > deadline_ns {
                *misses += 1;
            }
        })?;
        let newest = channels::sim_ns(scene.t_sim);
        taps.fix.drain(newest, w, |f| scene.fix(f))?;
        taps.forecast.drain(newest, w, |f| scene.forecast(f))?;
        taps.command.drain(newest, w, |_| {})?;
        taps.status.drain(newest, w, |_| {})?;
        taps.directive.drain(newest, w, |_| {})?;
        taps.alert.drain(newest, w, |_| {})?;
        taps.guide.drain(newest, w, |_| {})?;
        taps.choice.drain(newest, w, |_| {})?;
        taps.health.drain(newest, w, |_| {})?;
        if new_frame && newest >= self.next_scene_ns {
            let queued = w.tx.try_send(Write::Scene {
                log_time: newest,
                scene: Box::new(scene.update()),
            });
            if queued.is_ok() {
                self.report.scene_messages += 1;
            }
            self.next_scene_ns = newest + (1e9 / SCENE_HZ) as u64;
        }
        Ok(())
    }
}

type McapFile = foxglove::McapWriterHandle<BufWriter<File>>;

/// Opens `recording.mcap` with the tandem metadata record and the run's
/// files attached.
fn open_mcap(
    ctx: &Arc<Context>,
    opts: &RecorderOptions,
    path: &std::path::Path,
) -> Result<McapFile> {
    let file = File::create(path).with_context(|| format!("creating {}", path.display()))?;
    let options = McapWriteOptions::new().compression(Some(McapCompression::Zstd));
    let h = ctx
        .mcap_writer_with_options(options)
        .create(BufWriter::new(file))
        .with_context(|| format!("starting the MCAP writer on {}", path.display()))?;
    let mut meta = opts.metadata.clone();
    meta.insert("layout_version".into(), LAYOUT_VERSION.to_string());
    meta.insert("run_id".into(), opts.run_id.clone());
    meta.insert("rate_hz".into(), opts.rate_hz.to_string());
    let clock = match opts.clock {
        ClockMode::Realtime => "realtime",
        ClockMode::Lockstep => "lockstep",
    };
    meta.insert("clock".into(), clock.into());
    meta.insert("log_time".into(), "sim time (header.t_sim), ns".into());
    meta.insert("encoding".into(), channels::RAW_ENCODING.into());
    h.write_metadata(channels::METADATA_NAME, meta)?;
    for a in &opts.attach {
        let data = std::fs::read(a).with_context(|| format!("reading {}", a.display()))?;
        let name = a
            .file_name()
            .map(|n| n.to_string_lossy().into_owned())
            .unwrap_or_default();
        h.attach(&foxglove::McapAttachment {
            log_time: 0,
            create_time: 0,
            name,
            media_type: "application/toml".into(),
            data: std::borrow::Cow::Owned(data),
        })?;
    }
    Ok(h)
}

/// Serves the live view on 127.0.0.1:`port`; a failure is reported and the
/// recording goes on without it.
fn start_live(
    ctx: &Arc<Context>,
    port: u16,
    report: &mut RecorderReport,
) -> Option<foxglove::WebSocketServerHandle> {
    match ctx
        .websocket_server()
        .name("tandem")
        .bind("127.0.0.1", port)
        .start_blocking()
    {
        Ok(s) => {
            tracing::info!("live Foxglove view on ws://127.0.0.1:{}", s.port());
            Some(s)
        }
        Err(e) => {
            let msg = format!("cannot serve the live view on 127.0.0.1:{port}: {e}");
            tracing::warn!("{msg}");
            report.live_error = Some(msg);
            None
        }
    }
}

/// The recorder's iceoryx2 side: its node, taps, marks and Health.
struct Ports {
    _node: StageNode,
    taps: Taps,
    health: Out<Health>,
    /// Lockstep: the sim-driver waits for this mark before the next frame.
    mark: Option<Out<RecorderMark>>,
}

impl Ports {
    fn open(
        opts: &RecorderOptions,
        ctx: &Arc<Context>,
        raw: &mut Vec<Arc<RawChannel>>,
    ) -> Result<Self> {
        let run = RunContext::new(&opts.run_id)?;
        let node = run.node(StageId::Aux, "recorder")?;
        let health = Out::<Health>::new(&node)?;
        let mark = match opts.clock {
            ClockMode::Lockstep => Some(Out::<RecorderMark>::new(&node)?),
            ClockMode::Realtime => None,
        };
        let taps = Taps::open(&node, ctx, raw)?;
        Ok(Self {
            _node: node,
            taps,
            health,
            mark,
        })
    }

    fn listeners(&self) -> [&tandem_pipeline::iceoryx2::port::listener::Listener<Svc>; 10] {
        let t = &self.taps;
        [
            t.frame.input.listener(),
            t.fix.input.listener(),
            t.forecast.input.listener(),
            t.command.input.listener(),
            t.status.input.listener(),
            t.directive.input.listener(),
            t.alert.input.listener(),
            t.guide.input.listener(),
            t.choice.input.listener(),
            t.health.input.listener(),
        ]
    }
}

/// Runs until SIGINT/SIGTERM; then drains, closes the file and writes
/// `recorder.json`.
pub fn run(opts: RecorderOptions) -> Result<()> {
    let t0 = Instant::now();
    let ctx = Context::new();
    let mut report = RecorderReport {
        live_port: opts.live,
        ..RecorderReport::default()
    };
    // The file and the server come first: once our node is visible the
    // launcher starts the frames, and we must be ready by then.
    let path = opts.out.join("recording.mcap");
    let mcap = match opts.record {
        true => Some(open_mcap(&ctx, &opts, &path)?),
        false => None,
    };
    let server = opts
        .live
        .and_then(|port| start_live(&ctx, port, &mut report));
    let mut raw = Vec::new();
    let ports = Ports::open(&opts, &ctx, &mut raw)?;
    let scene_channel = ctx
        .channel_builder(SCENE_TOPIC)
        .build::<foxglove::messages::SceneUpdate>();
    let (tx, rx) = std::sync::mpsc::sync_channel(WRITER_QUEUE);
    let (pool_tx, pool_rx) = std::sync::mpsc::channel();
    let writer = std::thread::Builder::new()
        .name("mcap-writer".into())
        .spawn(move || writer_thread(rx, pool_tx, raw, scene_channel))
        .context("starting the writer thread")?;
    let period = 1.0 / opts.rate_hz.clamp(0.1, 10_000.0);
    let deadline_ns = match opts.clock {
        // The stages' input deadline (1.5 periods, DESIGN section 1).
        ClockMode::Realtime => (1.5 * period * 1e9) as u64,
        // Lockstep runs as fast as it can; only a real stall counts.
        ClockMode::Lockstep => 1_000_000_000,
    };
    let mut rec = Recorder {
        scene: SceneState::default(),
        writer: WriterLink { tx, pool: pool_rx },
        next_scene_ns: 0,
        deadline_ns,
        report,
    };
    record_until_stopped(&ports, &mut rec)?;
    // The writer empties its queue, then ends.
    drop(rec.writer);
    writer
        .join()
        .map_err(|_| anyhow::anyhow!("the MCAP writer thread panicked"))?;
    if let Some(s) = server {
        s.stop().wait_blocking();
    }
    if let Some(h) = mcap {
        h.close().context("closing recording.mcap")?;
        rec.report.file_bytes = std::fs::metadata(&path).map(|m| m.len()).unwrap_or(0);
    }
    rec.report.channels = ports.taps.stats();
    rec.report.wall_s = t0.elapsed().as_secs_f64();
    rec.report.cpu_s = tandem_pipeline::process::self_cpu_ns() as f64 * 1e-9;
    rec.report.cpu_share_of_core = rec.report.cpu_s / rec.report.wall_s.max(1e-9);
    let report_path = opts.out.join("recorder.json");
    std::fs::write(&report_path, serde_json::to_vec_pretty(&rec.report)?)
        .with_context(|| format!("writing {}", report_path.display()))?;
    Ok(())
}

/// Receives until SIGINT/SIGTERM: every wake-up drains every tap, marks
/// the newest frame (lockstep) and, every 250 ms, publishes Health.
fn record_until_stopped(ports: &Ports, rec: &mut Recorder) -> Result<()> {
    let waitset = WaitSetBuilder::new()
        .signal_handling_mode(SignalHandlingMode::Disabled)
        .create::<Svc>()
        .map_err(|e| anyhow::anyhow!("waitset: {e:?}"))?;
    let mut guards = Vec::with_capacity(10);
    for l in ports.listeners() {
        guards.push(
            waitset
                .attach_notification(l)
                .map_err(|e| anyhow::anyhow!("waitset: {e:?}"))?,
        );
    }
    let stop = stop_flag();
    let mut last_health = Instant::now();
    let mut marked: Option<u64> = None;
    while !stop.load(Ordering::Relaxed) {
        // The timeout bounds how late a stop request is seen.
        let _ = waitset.wait_and_process_once_with_timeout(
            |_| CallbackProgression::Continue,
            Duration::from_millis(50),
        );
        rec.drain(&ports.taps)?;
        if let Some(out) = &ports.mark {
            publish_mark(out, &ports.taps, &mut marked)?;
        }
        if last_health.elapsed() >= Duration::from_millis(250) {
            last_health = Instant::now();
            publish_health(&ports.health, &ports.taps, rec)?;
        }
    }
    // What the stages sent just before the end.
    rec.drain(&ports.taps)?;
    publish_health(&ports.health, &ports.taps, rec)
}

/// Publishes the newest frame whose command the recorder holds, when it
/// moved on since the last mark.
fn publish_mark(out: &Out<RecorderMark>, taps: &Taps, marked: &mut Option<u64>) -> Result<()> {
    let newest = taps.command.counts.borrow().max_seq;
    if let Some(seq) = newest.filter(|&s| marked.is_none_or(|m| s > m)) {
        out.publish(|m| {
            *m = RecorderMark::default();
            m.header.seq = seq;
            m.header.t_origin_ns = monotonic_ns();
            m.header.publisher = StageId::Aux as u32;
        })?;
        *marked = Some(seq);
    }
    Ok(())
}

fn publish_health(out: &Out<Health>, taps: &Taps, rec: &Recorder) -> Result<()> {
    let all = taps.stats();
    let written = all.values().map(|s| s.messages).sum();
    let gaps = all.values().map(|s| s.seq_gaps).sum();
    let misses = rec.report.deadline_misses;
    let cycles = taps.frame.stats().messages;
    out.publish(|h| {
        *h = Health::default();
        h.header.t_origin_ns = monotonic_ns();
        h.header.publisher = StageId::Aux as u32;
        h.stage = StageId::Aux as u32;
        h.pid = std::process::id();
        h.cycles = cycles;
        h.deadline_misses = misses;
        h.detail = gaps;
        h.detail2 = written;
    })?;
    Ok(())
}

impl RecorderReport {
    /// Messages written, over all raw channels.
    pub fn messages(&self) -> u64 {
        self.channels.values().map(|c| c.messages).sum()
    }

    /// Samples lost: seq gaps of per-frame services and writer drops.
    pub fn lost(&self) -> u64 {
        self.channels
            .values()
            .map(|c| c.seq_gaps + c.writer_drops)
            .sum()
    }
}
