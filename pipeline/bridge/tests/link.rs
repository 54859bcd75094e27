//! One bridge against a bare Zenoh peer playing the other host: what it
//! republishes, what it refuses, what it sends.

use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;
use std::time::{Duration, Instant};
use tandem_bridge::wire::{self, WireHeader};
use tandem_bridge::{link, BridgeOptions, Hosts};
use tandem_pipeline::messages::*;
use tandem_pipeline::{In, Out, RunContext};
use zenoh::Wait;

fn free_port() -> u16 {
    std::net::TcpListener::bind("127.0.0.1:0")
        .unwrap()
        .local_addr()
        .unwrap()
        .port()
}

/// A `SensorFrame` of frame `seq` as the other host's bridge would send
/// it, claiming layout `version`.
fn frame_on_the_wire(seq: u64, version: u32) -> Vec<u8> {
    let mut f = *zeroed_box::<SensorFrame>();
    f.header.seq = seq;
    f.n_robots = 2;
    // SAFETY: a `Message` is plain numbers.
    let bytes = unsafe {
        core::slice::from_raw_parts(
            (&f as *const SensorFrame).cast::<u8>(),
            core::mem::size_of::<SensorFrame>(),
        )
    };
    let mut buf = Vec::new();
    let h = WireHeader {
        layout_version: version,
        type_size: bytes.len() as u32,
        payload_len: bytes.len() as u32,
        sent_ns: tandem_pipeline::monotonic_ns(),
    };
    wire::encode(&h, bytes, &mut buf);
    buf
}

#[test]
fn a_bridge_republishes_its_runs_samples_and_refuses_the_rest() {
    let port = free_port();
    let run = format!("lk{}", std::process::id() % 100_000);
    let hosts = Hosts::parse(
        &format!(
            r#"
run = "{run}"
[[host]]
name = "a"
stages = ["sim-driver", "perception"]
listen = ["tcp/127.0.0.1:{port}"]
[[host]]
name = "b"
stages = ["prediction", "planner", "supervisor"]
connect = ["tcp/127.0.0.1:{port}"]
"#
        ),
        "test",
    )
    .unwrap();
    // Host a: a bare Zenoh peer.
    let mut cfg = zenoh::Config::default();
    cfg.insert_json5("mode", "\"peer\"").unwrap();
    cfg.insert_json5("scouting/multicast/enabled", "false")
        .unwrap();
    cfg.insert_json5("listen/endpoints", &format!("[\"tcp/127.0.0.1:{port}\"]"))
        .unwrap();
    let a = zenoh::open(cfg).wait().unwrap();
    let commands = a
        .declare_subscriber(format!("tandem/{run}/command"))
        .wait()
        .unwrap();

    // Host b: the bridge, and a stage's ports in its namespace.
    let ctx = RunContext::new(&hosts.local_run_id("b")).unwrap();
    let node = ctx.node(StageId::Aux, "test").unwrap();
    let frames = In::<SensorFrame>::new(&node).unwrap();
    let command_out = Out::<Command>::new(&node).unwrap();
    let stop = Arc::new(AtomicBool::new(false));
    let opts = BridgeOptions {
        hosts: hosts.clone(),
        host: "b".into(),
        out: None,
        link_timeout: Duration::from_millis(500),
    };
    let bridge = {
        let stop = Arc::clone(&stop);
        std::thread::spawn(move || link::run(&opts, stop))
    };

    // Until the bridge is connected, host a says hello and sends frame 1.
    let t0 = Instant::now();
    let got = loop {
        let hello = serde_json::json!({"host": "a", "layout_version": LAYOUT_VERSION, "t_ns": 1});
        a.put(
            format!("tandem/{run}/_bridge/hello/a"),
            serde_json::to_vec(&hello).unwrap(),
        )
        .wait()
        .unwrap();
        a.put(
            format!("tandem/{run}/sensor_frame"),
            frame_on_the_wire(1, LAYOUT_VERSION),
        )
        .wait()
        .unwrap();
        std::thread::sleep(Duration::from_millis(50));
        if let Some(s) = frames.receive().unwrap() {
            break s.payload().header.seq;
        }
        assert!(
            t0.elapsed() < Duration::from_secs(20),
            "the bridge never connected"
        );
    };
    assert_eq!(got, 1);
    while frames.receive().unwrap().is_some() {}

    // Another run's key, another layout, and a service b produces itself.
    a.put(
        format!("tandem/other{run}/sensor_frame"),
        frame_on_the_wire(2, LAYOUT_VERSION),
    )
    .wait()
    .unwrap();
    a.put(
        format!("tandem/{run}/sensor_frame"),
        frame_on_the_wire(3, LAYOUT_VERSION + 1),
    )
    .wait()
    .unwrap();
    a.put(
        format!("tandem/{run}/command"),
        frame_on_the_wire(4, LAYOUT_VERSION),
    )
    .wait()
    .unwrap();
    // Then a good frame, which comes through after them.
    a.put(
        format!("tandem/{run}/sensor_frame"),
        frame_on_the_wire(5, LAYOUT_VERSION),
    )
    .wait()
    .unwrap();
    let t0 = Instant::now();
    let mut seen = Vec::new();
    while !seen.contains(&5) && t0.elapsed() < Duration::from_secs(5) {
        while let Some(s) = frames.receive().unwrap() {
            seen.push(s.payload().header.seq);
        }
        std::thread::sleep(Duration::from_millis(10));
    }
    assert_eq!(
        seen,
        vec![5],
        "only frame 5 is this run's and of this layout"
    );

    // Out: a command published on b reaches host a, bytes intact.
    command_out
        .publish(|c| {
            c.header.seq = 77;
            c.n_robots = 2;
            c.velocity[1] = [0.25, -0.5];
        })
        .unwrap();
    // (Host a's own put on `command` above reaches its subscriber too.)
    let c: Command = loop {
        let s = commands
            .recv_timeout(Duration::from_secs(5))
            .unwrap()
            .expect("the command crossed");
        let bytes = s.payload().to_bytes();
        if let Ok((h, payload)) = wire::decode(&bytes, core::mem::size_of::<Command>()) {
            assert_eq!(h.layout_version, LAYOUT_VERSION);
            // SAFETY: decode checked the size; a `Command` is plain numbers.
            break unsafe { core::ptr::read_unaligned(payload.as_ptr().cast()) };
        }
    };
    assert_eq!((c.header.seq, c.velocity[1]), (77, [0.25, -0.5]));

    // A hello of another layout: host a is refused from then on.
    let hello = serde_json::json!({"host": "a", "layout_version": LAYOUT_VERSION + 1, "t_ns": 2});
    a.put(
        format!("tandem/{run}/_bridge/hello/a"),
        serde_json::to_vec(&hello).unwrap(),
    )
    .wait()
    .unwrap();
    std::thread::sleep(Duration::from_millis(300));
    stop.store(true, Ordering::Relaxed);
    let r = bridge.join().unwrap().unwrap();
    let refusal = r.incompatible_peer().expect("host a refused");
    assert!(
        refusal.contains(&format!("layout v{}", LAYOUT_VERSION + 1)),
        "{refusal}"
    );
    let fr = &r.services["sensor_frame"];
    assert!(fr.samples >= 2 && fr.refused == 1, "{fr:?}");
    assert_eq!(r.services["(produced here)"].refused, 1);
    assert_eq!(r.services["command"].samples, 1);
    assert!(r.peers["a"].seen && !r.peers["a"].compatible);
}
