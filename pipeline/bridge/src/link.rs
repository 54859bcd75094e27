//! The running bridge: the local run's services to Zenoh and back.
//!
//! - **Out:** a WaitSet on the taps of the services this host produces;
//!   each sample goes out as `tandem/<run>/<service>` (`wire` format).
//! - **In:** one Zenoh subscriber on `tandem/<run>/*`, on its own thread
//!   with its own iceoryx2 node; each sample of a service another host
//!   produces is checked and republished locally, so the stages do not
//!   know where their input came from. A sample of this host's own
//!   services, of another layout, or damaged is refused and counted.
//! - **Peers:** every [`HELLO_PERIOD`] each bridge says hello on
//!   `tandem/<run>/_bridge/hello/<host>` (its layout version and send
//!   time); a peer answers with a pong carrying its receive time, which
//!   gives the round trip and the clock offset between the hosts. A peer
//!   silent for `link_timeout` is a lost link (logged, counted); a peer of
//!   another layout version is refused.
//! - **End:** the sim-driver's host's bridge, when stopped, tells the
//!   others on `tandem/<run>/_bridge/end`; their bridges exit with it, and
//!   so their launchers end their part of the run.
//!
//! Zenoh owns what it sends: each forwarded sample is one new buffer (the
//! only allocation per sample; iceoryx2's side is zero-copy).

use crate::hosts::Hosts;
use crate::services::{self, Sink, Tap, FORWARDED};
use anyhow::{anyhow, Context, Result};
use serde::{Deserialize, Serialize};
use std::collections::BTreeMap;
use std::path::PathBuf;
use std::sync::atomic::{AtomicBool, AtomicI64, AtomicU64, Ordering};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};
use tandem_pipeline::iceoryx2::prelude::{CallbackProgression, SignalHandlingMode, WaitSetBuilder};
use tandem_pipeline::ipc::Svc;
use tandem_pipeline::messages::{
    Alert, Header, Message, SensorFrame, StageId, LAYOUT_VERSION, TRIGGER_LINK_BACK,
    TRIGGER_LINK_LOST,
};
use tandem_pipeline::{monotonic_ns, Out, RunContext};
use zenoh::sample::Locality;
use zenoh::Wait;

/// How often a bridge says hello (and so measures the round trip).
pub const HELLO_PERIOD: Duration = Duration::from_millis(50);
/// The shortest link timeout: a few hellos may be late without the link
/// counting as lost.
pub const MIN_LINK_TIMEOUT: Duration = Duration::from_millis(250);
/// How often the report file is rewritten.
const REPORT_PERIOD: Duration = Duration::from_millis(500);

#[derive(Clone, Debug)]
pub struct BridgeOptions {
    pub hosts: Hosts,
    /// This host's name in `hosts`.
    pub host: String,
    /// Where `bridge-<host>.json` goes (rewritten while running).
    pub out: Option<PathBuf>,
    /// A peer silent this long is a lost link (at least
    /// [`MIN_LINK_TIMEOUT`]).
    pub link_timeout: Duration,
}

/// What the bridge saw of one peer.
#[derive(Clone, Debug, Default, Serialize, Deserialize, PartialEq)]
pub struct PeerReport {
    /// A hello came at least once.
    pub seen: bool,
    /// Heard within the link timeout.
    pub connected: bool,
    pub layout_version: u32,
    /// Same layout version as this host: its samples are taken.
    pub compatible: bool,
    /// The peer's CLOCK_MONOTONIC minus this host's, from the exchange
    /// with the smallest round trip, ns.
    pub clock_offset_ns: i64,
    /// That smallest round trip, µs.
    pub rtt_min_us: f64,
    /// Times the link was lost (silent for the link timeout).
    pub link_losses: u64,
    /// Longest silence of the peer, s.
    pub longest_silence_s: f64,
}

/// One forwarded service's traffic.
#[derive(Clone, Debug, Default, Serialize, Deserialize, PartialEq)]
pub struct ServiceReport {
    /// `out` (this host produces it) or `in` (republished here).
    pub direction: String,
    pub samples: u64,
    /// Bytes on the link, bridge headers included.
    pub bytes: u64,
    pub bytes_per_s: f64,
    /// Samples from the link not republished (another layout, damaged,
    /// or a service this host produces itself).
    pub refused: u64,
    /// In: send (peer's clock, corrected by the offset) to republished
    /// here, µs.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub hop_us: Option<HopSummary>,
}

#[derive(Clone, Debug, Default, Serialize, Deserialize, PartialEq)]
pub struct HopSummary {
    pub p50: f64,
    pub p99: f64,
    pub p999: f64,
    pub max: f64,
}

/// `bridge-<host>.json`.
#[derive(Clone, Debug, Default, Serialize, Deserialize, PartialEq)]
pub struct BridgeReport {
    pub run: String,
    pub host: String,
    pub layout_version: u32,
    pub peers: BTreeMap<String, PeerReport>,
    pub services: BTreeMap<String, ServiceReport>,
    /// The sim-driver's host ended the run.
    pub ended_by_peer: bool,
    pub wall_s: f64,
}

impl BridgeReport {
    /// Every peer has said hello with this host's layout.
    pub fn peers_ready(&self) -> bool {
        !self.peers.is_empty() && self.peers.values().all(|p| p.seen && p.compatible)
    }

    /// The first peer that runs another layout, as an error line.
    pub fn incompatible_peer(&self) -> Option<String> {
        self.peers
            .iter()
            .find(|(_, p)| p.seen && !p.compatible)
            .map(|(name, p)| {
                format!(
                    "host '{name}' runs tandem message layout v{}, this host v{}: build every host \
                     from one tree",
                    p.layout_version, self.layout_version
                )
            })
    }

    pub fn path(out: &std::path::Path, host: &str) -> PathBuf {
        out.join(format!("bridge-{host}.json"))
    }
}

#[derive(Serialize, Deserialize)]
struct Hello {
    host: String,
    layout_version: u32,
    t_ns: u64,
}

#[derive(Serialize, Deserialize)]
struct Pong {
    host: String,
    to: String,
    t0_ns: u64,
    t1_ns: u64,
}

fn key(run: &str, service: &str) -> String {
    format!("tandem/{run}/{service}")
}

fn zenoh_config(opts: &BridgeOptions) -> Result<zenoh::Config> {
    let me = opts.hosts.host(&opts.host)?;
    let mut c = zenoh::Config::default();
    let set = |c: &mut zenoh::Config, k: &str, v: String| {
        c.insert_json5(k, &v)
            .map_err(|e| anyhow!("zenoh setting {k} = {v}: {e}"))
    };
    set(&mut c, "mode", "\"peer\"".into())?;
    // The hosts file names every endpoint: no multicast discovery, which
    // would also join bridges of other runs on the network.
    set(&mut c, "scouting/multicast/enabled", "false".into())?;
    set(
        &mut c,
        "listen/endpoints",
        serde_json::to_string(&me.listen)?,
    )?;
    set(
        &mut c,
        "connect/endpoints",
        serde_json::to_string(&me.connect)?,
    )?;
    // A peer that is not up yet, or a link that dropped, is retried every
    // second at most (Zenoh's default backs off to 4 s).
    set(
        &mut c,
        "connect/retry",
        "{period_init_ms: 250, period_max_ms: 1000, period_increase_factor: 2}".into(),
    )?;
    Ok(c)
}

struct PeerState {
    report: PeerReport,
    last_seen: Option<Instant>,
    offset: Arc<AtomicI64>,
}

/// One incoming service's counters and hop latencies.
struct InStats {
    report: ServiceReport,
    hop_us: hdrhistogram::Histogram<u64>,
}

/// What the three threads of a bridge share: the outbound loop (main),
/// the inbound loop and the peers loop (hellos, pongs, the end, the
/// report file). Each lock is held for a counter update or a copy.
struct Shared {
    opts: BridgeOptions,
    me: String,
    primary: bool,
    link_timeout: Duration,
    started: Instant,
    outgoing: Vec<&'static str>,
    incoming: Vec<&'static str>,
    peers: Mutex<BTreeMap<String, PeerState>>,
    out_stats: Mutex<Vec<ServiceReport>>,
    in_stats: Mutex<Vec<InStats>>,
    /// Samples on one of this host's own services from another host.
    foreign: AtomicU64,
    /// The newest local `SensorFrame`'s header (the sim-driver's host):
    /// the frame a link alert belongs to.
    newest_frame: Mutex<Option<Header>>,
    ended_by_peer: AtomicBool,
    stop: Arc<AtomicBool>,
}

/// Runs the bridge until `stop` is set or the sim-driver's host ends the
/// run; returns its report (also written to `bridge-<host>.json`).
pub fn run(opts: &BridgeOptions, stop: Arc<AtomicBool>) -> Result<BridgeReport> {
    let hosts = &opts.hosts;
    let me = hosts.host(&opts.host)?.clone();
    let run = hosts.run.clone();
    let ctx = RunContext::new(&hosts.local_run_id(&me.name))?;
    let produced_here = |f: &&crate::services::Forwarded| hosts.host_of(f.producer).name == me.name;
    let outgoing: Vec<&'static str> = FORWARDED
        .iter()
        .filter(produced_here)
        .map(|f| f.service)
        .collect();
    let incoming: Vec<&'static str> = FORWARDED
        .iter()
        .filter(|f| !produced_here(f))
        .map(|f| f.service)
        .collect();
    let peers: BTreeMap<String, PeerState> = hosts
        .hosts
        .iter()
        .filter(|h| h.name != me.name)
        .map(|h| {
            let state = PeerState {
                report: PeerReport::default(),
                last_seen: None,
                offset: Arc::new(AtomicI64::new(0)),
            };
            (h.name.clone(), state)
        })
        .collect();
    // Each incoming sample is corrected by its producer's clock offset.
    let offsets: Vec<Arc<AtomicI64>> = incoming
        .iter()
        .map(|s| {
            let producer = services::forwarded(s).expect("forwarded").producer;
            Arc::clone(&peers[&hosts.host_of(producer).name].offset)
        })
        .collect();
    let shared = Arc::new(Shared {
        opts: opts.clone(),
        me: me.name.clone(),
        primary: hosts.primary().name == me.name,
        link_timeout: opts.link_timeout.max(MIN_LINK_TIMEOUT),
        started: Instant::now(),
        out_stats: Mutex::new(
            outgoing
                .iter()
                .map(|_| ServiceReport {
                    direction: "out".into(),
                    ..ServiceReport::default()
                })
                .collect(),
        ),
        in_stats: Mutex::new(
            incoming
                .iter()
                .map(|_| InStats {
                    report: ServiceReport {
                        direction: "in".into(),
                        ..ServiceReport::default()
                    },
                    hop_us: hdrhistogram::Histogram::new_with_bounds(1, 60_000_000, 3)
                        .expect("bounds"),
                })
                .collect(),
        ),
        outgoing,
        incoming,
        peers: Mutex::new(peers),
        foreign: AtomicU64::new(0),
        newest_frame: Mutex::new(None),
        ended_by_peer: AtomicBool::new(false),
        stop,
    });
    let session = zenoh::open(zenoh_config(opts)?)
        .wait()
        .map_err(|e| anyhow!("opening the Zenoh session: {e}"))?;

    let inbound = {
        let subscriber = session
            .declare_subscriber(key(&run, "*"))
            .allowed_origin(Locality::Remote)
            .wait()
            .map_err(|e| anyhow!("Zenoh subscriber: {e}"))?;
        let (ctx, shared, run) = (ctx.clone(), Arc::clone(&shared), run.clone());
        std::thread::Builder::new()
            .name("bridge-in".into())
            .spawn(move || inbound_loop(&ctx, &run, &shared, &offsets, subscriber))
            .context("starting the inbound thread")?
    };
    let peers_thread = {
        let control = session
            .declare_subscriber(key(&run, "_bridge/**"))
            .allowed_origin(Locality::Remote)
            .wait()
            .map_err(|e| anyhow!("Zenoh subscriber: {e}"))?;
        let (session, shared, run, ctx) = (
            session.clone(),
            Arc::clone(&shared),
            run.clone(),
            ctx.clone(),
        );
        std::thread::Builder::new()
            .name("bridge-peers".into())
            .spawn(move || peers_loop(&ctx, &session, &run, &shared, control))
            .context("starting the peers thread")?
    };

    let outbound = outbound_loop(&ctx, &session, &run, &shared);
    shared.stop.store(true, Ordering::Relaxed);
    let joined_in = inbound
        .join()
        .map_err(|_| anyhow!("the inbound thread panicked"));
    let joined_peers = peers_thread
        .join()
        .map_err(|_| anyhow!("the peers thread panicked"));
    outbound?;
    joined_in??;
    joined_peers??;
    let r = report(&shared);
    write_report(&shared.opts, &r);
    let _ = session.close().wait();
    Ok(r)
}

/// Local samples of this host's services out to the link, until stopped;
/// then, on the sim-driver's host, the end of the run.
fn outbound_loop(
    ctx: &RunContext,
    session: &zenoh::Session,
    run: &str,
    shared: &Shared,
) -> Result<()> {
    let node = ctx.node(StageId::Aux, &format!("bridge-{}-out", shared.me))?;
    let taps: Vec<Box<dyn Tap>> = shared
        .outgoing
        .iter()
        .map(|s| services::open_tap(&node, s))
        .collect::<Result<_, _>>()?;
    let publishers: Vec<zenoh::pubsub::Publisher<'static>> = shared
        .outgoing
        .iter()
        .map(|s| {
            session
                .declare_publisher(key(run, s))
                .congestion_control(zenoh::qos::CongestionControl::Drop)
                .allowed_destination(Locality::Remote)
                .wait()
                .map_err(|e| anyhow!("Zenoh publisher on {s}: {e}"))
        })
        .collect::<Result<_>>()?;
    let waitset = WaitSetBuilder::new()
        .signal_handling_mode(SignalHandlingMode::Disabled)
        .create::<Svc>()
        .map_err(|e| anyhow!("waitset: {e:?}"))?;
    let _guards = taps
        .iter()
        .map(|t| waitset.attach_notification(t.listener()))
        .collect::<Result<Vec<_>, _>>()
        .map_err(|e| anyhow!("waitset: {e:?}"))?;
    tracing::info!(
        "bridge of host '{}' (run '{run}'): out {}; in {}",
        shared.me,
        shared.outgoing.join(", "),
        shared.incoming.join(", ")
    );
    while !shared.stop.load(Ordering::Relaxed) {
        // The timeout bounds how late a stop is seen.
        let _ = waitset.wait_and_process_once_with_timeout(
            |_| CallbackProgression::Continue,
            Duration::from_millis(20),
        );
        for (i, tap) in taps.iter().enumerate() {
            let publisher = &publishers[i];
            let mut bytes_sent = 0u64;
            let frames = tap.service() == SensorFrame::SERVICE;
            let sent = tap.drain(&mut |bytes, header| {
                bytes_sent += bytes.len() as u64;
                if frames {
                    *shared.newest_frame.lock().expect("frame lock") = Some(*header);
                }
                if let Err(e) = publisher.put(bytes).wait() {
                    tracing::warn!("bridge: sending {}: {e}", tap.service());
                }
            });
            match sent {
                Ok(0) => {}
                Ok(n) => {
                    let mut stats = shared.out_stats.lock().expect("stats lock");
                    stats[i].samples += n as u64;
                    stats[i].bytes += bytes_sent;
                }
                Err(e) => tracing::warn!("bridge: {e}"),
            }
        }
    }
    if shared.primary {
        // Said a few times: a peer whose link just came back still hears it.
        let end_key = key(run, "_bridge/end");
        for _ in 0..3 {
            let _ = session.put(&end_key, Vec::<u8>::new()).wait();
            std::thread::sleep(Duration::from_millis(50));
        }
    }
    Ok(())
}

/// Hellos out, the peers' hellos and pongs in (link state, clock offset),
/// the end of the run, and the report file, until stopped.
fn peers_loop(
    ctx: &RunContext,
    session: &zenoh::Session,
    run: &str,
    shared: &Shared,
    control: ZenohSubscriber,
) -> Result<()> {
    let me = &shared.me;
    let mut alerts = LinkAlerts::open(ctx, shared)?;
    let hello_key = key(run, &format!("_bridge/hello/{me}"));
    let pong_key = key(run, &format!("_bridge/pong/{me}"));
    let end_key = key(run, "_bridge/end");
    let mut next_hello = Instant::now();
    let mut last_report = Instant::now();
    while !shared.stop.load(Ordering::Relaxed) {
        let now = Instant::now();
        if now >= next_hello {
            next_hello = now + HELLO_PERIOD;
            let hello = Hello {
                host: me.clone(),
                layout_version: LAYOUT_VERSION,
                t_ns: monotonic_ns(),
            };
            let _ = session.put(&hello_key, serde_json::to_vec(&hello)?).wait();
        }
        let wait = next_hello.saturating_duration_since(Instant::now());
        if let Ok(Some(s)) = control.recv_timeout(wait) {
            let k = s.key_expr().as_str();
            let bytes = s.payload().to_bytes();
            if k.contains("/_bridge/hello/") {
                if let Ok(h) = serde_json::from_slice::<Hello>(&bytes) {
                    let t1_ns = monotonic_ns();
                    let mut peers = shared.peers.lock().expect("peers lock");
                    let Some(p) = peers.get_mut(&h.host) else {
                        tracing::warn!(
                            "bridge: hello from host '{}', which the hosts file does not list",
                            h.host
                        );
                        continue;
                    };
                    let back = on_hello(me, &h, p, shared.link_timeout);
                    drop(peers);
                    if let Some(silence_s) = back {
                        alerts.link_back(&h.host, silence_s, shared);
                    }
                    let pong = Pong {
                        host: me.clone(),
                        to: h.host.clone(),
                        t0_ns: h.t_ns,
                        t1_ns,
                    };
                    let _ = session.put(&pong_key, serde_json::to_vec(&pong)?).wait();
                }
            } else if k.contains("/_bridge/pong/") {
                if let Ok(p) = serde_json::from_slice::<Pong>(&bytes) {
                    let mut peers = shared.peers.lock().expect("peers lock");
                    if let (true, Some(peer)) = (p.to == *me, peers.get_mut(&p.host)) {
                        on_pong(&p, peer);
                    }
                }
            } else if k == end_key && !shared.primary {
                tracing::info!("bridge: the sim-driver's host ended the run");
                shared.ended_by_peer.store(true, Ordering::Relaxed);
                shared.stop.store(true, Ordering::Relaxed);
            }
        }
        for (name, p) in shared.peers.lock().expect("peers lock").iter_mut() {
            if watch_link(name, p, shared.link_timeout) {
                alerts.link_lost(name, shared);
            }
        }
        if last_report.elapsed() >= REPORT_PERIOD {
            last_report = Instant::now();
            write_report(&shared.opts, &report(shared));
        }
    }
    Ok(())
}

/// A peer's hello; returns how long it was silent when this hello ends
/// a lost link.
fn on_hello(me: &str, h: &Hello, p: &mut PeerState, link_timeout: Duration) -> Option<f64> {
    let now = Instant::now();
    let mut back = None;
    if !p.report.seen {
        tracing::info!("bridge of '{me}': host '{}' is up", h.host);
    } else if let Some(silence) = p.last_seen.map(|t| now - t).filter(|s| *s > link_timeout) {
        tracing::info!(
            "bridge of '{me}': the link to host '{}' is back after {:.2} s",
            h.host,
            silence.as_secs_f64()
        );
        back = Some(silence.as_secs_f64());
    }
    if h.layout_version != LAYOUT_VERSION && (!p.report.seen || p.report.compatible) {
        tracing::error!(
            "bridge of '{me}': host '{}' runs tandem message layout v{}, this host v{LAYOUT_VERSION}: \
             its samples are refused; build every host from one tree",
            h.host,
            h.layout_version
        );
    }
    if let Some(t) = p.last_seen {
        p.report.longest_silence_s = p.report.longest_silence_s.max((now - t).as_secs_f64());
    }
    p.report.seen = true;
    p.report.connected = true;
    p.report.layout_version = h.layout_version;
    p.report.compatible = h.layout_version == LAYOUT_VERSION;
    p.last_seen = Some(now);
    back
}

/// NTP's estimate from one exchange: the peer's clock at the midpoint of
/// the round trip, minus ours.
fn on_pong(p: &Pong, peer: &mut PeerState) {
    let t3 = monotonic_ns();
    let rtt_us = t3.saturating_sub(p.t0_ns) as f64 / 1e3;
    if peer.report.rtt_min_us == 0.0 || rtt_us < peer.report.rtt_min_us {
        peer.report.rtt_min_us = rtt_us;
        let mid = (p.t0_ns as i128 + t3 as i128) / 2;
        let offset = (p.t1_ns as i128 - mid) as i64;
        peer.report.clock_offset_ns = offset;
        peer.offset.store(offset, Ordering::Relaxed);
    }
}

/// Marks a peer silent for `link_timeout` as lost; returns whether it
/// was lost just now. (`on_hello` marks it back.)
fn watch_link(name: &str, p: &mut PeerState, link_timeout: Duration) -> bool {
    if let (true, Some(t)) = (p.report.connected, p.last_seen) {
        if t.elapsed() > link_timeout {
            p.report.connected = false;
            p.report.link_losses += 1;
            tracing::warn!(
                "bridge: the link to host '{name}' is lost (silent for {:.2} s)",
                t.elapsed().as_secs_f64()
            );
            return true;
        }
    }
    false
}

/// The person's side of a lost link. On the sim-driver's host (where the
/// person's wearable is) the bridge tells the person on `alert` that the
/// link to a host of the pipeline is lost: the robots brake on their own
/// (no fresh commands), and the person hears why the team stopped, which
/// a supervisor on the other side of the link could not tell them; and
/// again when it is back. These alerts offer no choice. Their ids are
/// `LINK_ALERT_IDS` + n, apart from the supervisor's episode ids.
struct LinkAlerts {
    out: Option<Out<Alert>>,
    sent: u64,
    _node: Option<tandem_pipeline::StageNode>,
}

/// Link alerts are numbered from here.
pub const LINK_ALERT_IDS: u64 = 1 << 32;

impl LinkAlerts {
    fn open(ctx: &RunContext, shared: &Shared) -> Result<Self> {
        if !shared.primary {
            return Ok(Self {
                out: None,
                sent: 0,
                _node: None,
            });
        }
        let node = ctx.node(StageId::Aux, &format!("bridge-{}-alerts", shared.me))?;
        Ok(Self {
            out: Some(Out::<Alert>::new(&node)?),
            sent: 0,
            _node: Some(node),
        })
    }

    fn link_lost(&mut self, peer: &str, shared: &Shared) {
        let text = format!("link to host '{peer}' lost: the team brakes");
        self.send(TRIGGER_LINK_LOST, &text, shared);
    }

    fn link_back(&mut self, peer: &str, silence_s: f64, shared: &Shared) {
        let text = format!("link to host '{peer}' back after {silence_s:.1} s");
        self.send(TRIGGER_LINK_BACK, &text, shared);
    }

    fn send(&mut self, trigger: u32, text: &str, shared: &Shared) {
        let Some(out) = &self.out else { return };
        let Some(frame) = *shared.newest_frame.lock().expect("frame lock") else {
            return;
        };
        self.sent += 1;
        let id = LINK_ALERT_IDS + self.sent;
        let published = out.publish(|a| {
            a.header = Header::derived(&frame, StageId::Aux, 0);
            a.id = id;
            a.trigger = trigger;
            a.choices = 0;
            a.set_text(text);
        });
        match published {
            Ok(()) => tracing::warn!(
                "bridge: told the person (alert {id}, sim {:.2} s): {text}",
                frame.t_sim
            ),
            Err(e) => tracing::warn!("bridge: the link alert: {e}"),
        }
    }
}

fn report(shared: &Shared) -> BridgeReport {
    let wall = shared.started.elapsed().as_secs_f64();
    let mut services: BTreeMap<String, ServiceReport> = shared
        .outgoing
        .iter()
        .zip(shared.out_stats.lock().expect("stats lock").iter())
        .map(|(s, r)| (s.to_string(), r.clone()))
        .collect();
    for (s, st) in shared
        .incoming
        .iter()
        .zip(shared.in_stats.lock().expect("stats lock").iter())
    {
        let mut r = st.report.clone();
        let h = &st.hop_us;
        if !h.is_empty() {
            r.hop_us = Some(HopSummary {
                p50: h.value_at_quantile(0.5) as f64,
                p99: h.value_at_quantile(0.99) as f64,
                p999: h.value_at_quantile(0.999) as f64,
                max: h.max() as f64,
            });
        }
        services.insert(s.to_string(), r);
    }
    let foreign = shared.foreign.load(Ordering::Relaxed);
    if foreign > 0 {
        services.insert(
            "(produced here)".into(),
            ServiceReport {
                direction: "in".into(),
                refused: foreign,
                ..ServiceReport::default()
            },
        );
    }
    for r in services.values_mut() {
        r.bytes_per_s = r.bytes as f64 / wall.max(1e-9);
    }
    BridgeReport {
        run: shared.opts.hosts.run.clone(),
        host: shared.me.clone(),
        layout_version: LAYOUT_VERSION,
        peers: shared
            .peers
            .lock()
            .expect("peers lock")
            .iter()
            .map(|(n, p)| (n.clone(), p.report.clone()))
            .collect(),
        services,
        ended_by_peer: shared.ended_by_peer.load(Ordering::Relaxed),
        wall_s: wall,
    }
}

fn write_report(opts: &BridgeOptions, r: &BridgeReport) {
    let Some(out) = &opts.out else { return };
    let path = BridgeReport::path(out, &opts.host);
    let tmp = path.with_extension("json.tmp");
    let written = serde_json::to_vec_pretty(r)
        .map_err(std::io::Error::other)
        .and_then(|b| std::fs::write(&tmp, b))
        .and_then(|_| std::fs::rename(&tmp, &path));
    if let Err(e) = written {
        tracing::warn!("bridge: writing {}: {e}", path.display());
    }
}

type ZenohSubscriber =
    zenoh::pubsub::Subscriber<zenoh::handlers::FifoChannelHandler<zenoh::sample::Sample>>;

/// The inbound side: samples from the link into the local services,
/// until stopped.
fn inbound_loop(
    ctx: &RunContext,
    run: &str,
    shared: &Shared,
    offsets: &[Arc<AtomicI64>],
    subscriber: ZenohSubscriber,
) -> Result<()> {
    let host = &shared.me;
    let node = ctx.node(StageId::Aux, &format!("bridge-{host}-in"))?;
    let sinks: Vec<Box<dyn Sink>> = shared
        .incoming
        .iter()
        .map(|s| services::open_sink(&node, s))
        .collect::<Result<_, _>>()?;
    let prefix = format!("tandem/{run}/");
    let mut warned: Vec<String> = Vec::new();
    while !shared.stop.load(Ordering::Relaxed) {
        let sample = match subscriber.recv_timeout(Duration::from_millis(20)) {
            Ok(Some(s)) => s,
            Ok(None) => continue,
            Err(_) => break,
        };
        let service = sample
            .key_expr()
            .as_str()
            .strip_prefix(&prefix)
            .unwrap_or("");
        let Some(i) = shared.incoming.iter().position(|s| *s == service) else {
            // One of this host's own services from another host (a second
            // producer), or no service at all.
            shared.foreign.fetch_add(1, Ordering::Relaxed);
            if !warned.iter().any(|w| w == service) {
                tracing::warn!(
                    "bridge of '{host}': samples on '{}' refused: this host produces that \
                     service, or it is not one that crosses hosts",
                    sample.key_expr()
                );
                warned.push(service.to_string());
            }
            continue;
        };
        let bytes = sample.payload().to_bytes();
        let published = sinks[i].publish(&bytes);
        let received_ns = monotonic_ns() as i64;
        let mut stats = shared.in_stats.lock().expect("stats lock");
        let st = &mut stats[i];
        st.report.bytes += bytes.len() as u64;
        match published {
            Ok(h) => {
                st.report.samples += 1;
                let sent_here = h.sent_ns as i64 - offsets[i].load(Ordering::Relaxed);
                let hop_us = ((received_ns - sent_here).max(0) / 1000).max(1) as u64;
                let _ = st.hop_us.record(hop_us);
            }
            Err(e) => {
                st.report.refused += 1;
                if st.report.refused == 1 {
                    tracing::error!("bridge of '{host}': a sample on '{service}' refused: {e}");
                }
            }
        }
    }
    Ok(())
}
