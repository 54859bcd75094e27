//! Recording, replay and the live Foxglove view (issue 20, items 1-3): a
//! lockstep run's `recording.mcap` read back with the mcap reader, every
//! channel with the count its summary implies; `tandem replay` of it
//! reproducing the run bit for bit; bad recordings and a busy --live port
//! refused with clear errors; a real WebSocket client receiving the scene.

use std::io::Write;
use std::path::{Path, PathBuf};
use tandem_pipeline::*;
use tandem_recorder::Recording;
use tandem_tests::*;

/// A lockstep run of `scenario` recorded into `dir/run`; returns the run
/// folder.
fn recorded_run(dir: &Path, scenario: &str, seconds: &str) -> PathBuf {
    let out_dir = dir.join("run");
    let id = run_id("rec");
    let args = [
        "run",
        "--scenario",
        scenario,
        "--clock",
        "lockstep",
        "--seed",
        "1",
        "--duration",
        seconds,
        "--quiet",
        "--no-plots",
        "--out",
        out_dir.to_str().unwrap(),
        "--run-id",
        &id,
    ];
    let out = tandem(&args);
    assert!(
        ran_to_end(&out.status),
        "tandem {args:?} failed: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    out_dir
}

fn replay(args: &[&str]) -> std::process::Output {
    let mut a = vec!["replay"];
    a.extend_from_slice(args);
    tandem(&a)
}

/// One channel's comparison in a `replay.json`.
fn channel(report: &serde_json::Value, name: &str) -> serde_json::Value {
    report["channels"]
        .as_array()
        .expect("replay.json channels")
        .iter()
        .find(|c| c["channel"] == name)
        .unwrap_or_else(|| panic!("no {name} channel in {report}"))
        .clone()
}

fn no_panic(o: &std::process::Output) {
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(!err.contains("panicked"), "{err}");
}

#[test]
fn a_lockstep_recording_has_every_channel_and_replays_bit_for_bit() {
    let _one = heavy();
    let dir = temp_dir("record");
    let run = recorded_run(&dir, "nominal", "6");
    let summary = json(&run.join("summary.json"));
    let cycles = summary["cycles"].as_u64().expect("cycles") as usize;
    assert!(cycles > 100, "{cycles}");
    let rec = Recording::open(&run.join("recording.mcap")).expect("a readable recording");
    assert_eq!(rec.metadata["layout_version"], LAYOUT_VERSION.to_string());
    assert_eq!(rec.metadata["clock"], "lockstep");
    for a in ["config.toml", "map.toml", "scenario.toml"] {
        assert!(rec.attachments.contains_key(a), "{a}");
    }
    let count = |svc: &str| rec.raw(svc).len();
    // In lockstep every frame is answered by every stage, and the
    // sim-driver waits for the recorder's mark: nothing is lost.
    for svc in [
        SensorFrame::SERVICE,
        HumanFix::SERVICE,
        Forecast::SERVICE,
        Command::SERVICE,
        PlannerStatus::SERVICE,
        Directive::SERVICE,
    ] {
        assert_eq!(count(svc), cycles, "{svc}: {} of {cycles}", count(svc));
    }
    let n_triggers = summary["triggers"].as_array().map_or(0, Vec::len);
    let n_choices = summary["choices"].as_array().map_or(0, Vec::len);
    assert_eq!(count(Alert::SERVICE), n_triggers);
    assert_eq!(count(HumanChoice::SERVICE), n_choices);
    assert!(count(Health::SERVICE) > 0);
    // Every channel exists in the file, even those without messages here.
    let report = json(&run.join("recorder.json"));
    for s in tandem_recorder::channels::services() {
        assert!(report["channels"][s.service].is_object(), "{}", s.service);
        assert_eq!(
            report["channels"][s.service]["seq_gaps"], 0,
            "{}",
            s.service
        );
    }
    assert!(rec
        .topics
        .contains_key(tandem_recorder::channels::SCENE_TOPIC));
    // Samples decode to what the summary says: the last frame's seq.
    let frames = rec.samples::<SensorFrame>().unwrap();
    assert_eq!(frames.last().unwrap().header.seq as usize, cycles - 1);

    let file = run.join("recording.mcap");
    let o = replay(&[file.to_str().unwrap()]);
    let stdout = String::from_utf8_lossy(&o.stdout);
    assert!(
        o.status.success(),
        "{stdout}\n{}",
        String::from_utf8_lossy(&o.stderr)
    );
    assert!(stdout.contains("identical"), "{stdout}");
    let r = json(&run.join("replay-pipeline/replay.json"));
    assert_eq!(r["identical"], true);
    let cmd = channel(&r, "command");
    assert_eq!(cmd["replayed"].as_u64().unwrap() as usize, cycles);

    let _ = std::fs::remove_dir_all(&dir);
}

/// Each stage replayed alone reproduces its recorded outputs, over a
/// stretch of `integrated` with an alert, the person's answer and a role
/// reversal's guide path (the supervisor's and planner's inputs change
/// mode there).
#[test]
fn one_stage_alone_replays_bit_for_bit() {
    let _one = heavy();
    let dir = temp_dir("stage");
    let run = recorded_run(&dir, "integrated", "50");
    let file = run.join("recording.mcap");
    let rec = Recording::open(&file).unwrap();
    assert!(!rec.raw(Alert::SERVICE).is_empty(), "no alert in 50 s");
    assert!(
        !rec.raw(HumanChoice::SERVICE).is_empty(),
        "no choice in 50 s"
    );
    for stage in ["perception", "prediction", "planner", "supervisor"] {
        let o = replay(&[file.to_str().unwrap(), "--stage", stage]);
        assert!(
            o.status.success(),
            "{stage}: {}\n{}",
            String::from_utf8_lossy(&o.stdout),
            String::from_utf8_lossy(&o.stderr)
        );
        let r = json(&run.join(format!("replay-{stage}/replay.json")));
        assert_eq!(r["identical"], true, "{stage}");
        assert_eq!(r["timeouts"], 0, "{stage}");
        for c in r["channels"].as_array().unwrap() {
            assert_eq!(c["recorded"], c["replayed"], "{stage}: {c}");
        }
    }
    // The solver bench replays the same inputs through the planner library
    // and solves exactly what the planner stage solved: every recorded
    // command comes out bit for bit.
    let o = std::process::Command::new(bin("tandem-bench"))
        .args(["solver", "--json", "--recordings", file.to_str().unwrap()])
        .output()
        .unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let r: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
    let commands = rec.raw(Command::SERVICE).len() as u64;
    assert!(commands >= 2400, "{commands} commands in 50 s at 50 Hz");
    assert_eq!(r["compared"].as_u64(), Some(commands), "{r}");
    assert_eq!(r["identical"], r["compared"], "{r}");
    assert_eq!(r["rows"][0]["solves"].as_u64(), Some(commands), "{r}");
    assert_eq!(r["cost_rel_diff_max"].as_f64(), Some(0.0), "{r}");
    // Another planner configuration on the same inputs: the commands part
    // from the recording, and the cost difference is measured.
    let cfg = dir.join("fewer-iterations.toml");
    let default = tandem(&["config", "print-default"]);
    let text = String::from_utf8_lossy(&default.stdout)
        .replace("sqp_max_iterations = 15", "sqp_max_iterations = 1");
    assert!(text.contains("sqp_max_iterations = 1\n"), "{text}");
    std::fs::write(&cfg, text).unwrap();
    let o = std::process::Command::new(bin("tandem-bench"))
        .args(["solver", "--json", "--recordings", file.to_str().unwrap()])
        .args(["--config", cfg.to_str().unwrap()])
        .output()
        .unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let r: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
    assert!(r["identical"].as_u64() < r["compared"].as_u64(), "{r}");
    assert!(r["cost_rel_diff_max"].as_f64().unwrap() > 0.0, "{r}");
    let _ = std::fs::remove_dir_all(&dir);
}

/// The regression use: the same recording replayed with one planner
/// weight changed (`--config`) differs from the recording, from the first
/// frame the weight matters on, and the replay exits 5 (`Differs`); a
/// malformed replacement config is bad input (exit 2).
#[test]
fn a_changed_parameter_makes_the_replay_differ() {
    let _one = heavy();
    let dir = temp_dir("whatif");
    let run = recorded_run(&dir, "nominal", "3");
    let file = run.join("recording.mcap");
    let config = std::fs::read_to_string(run.join("config.toml")).unwrap();
    assert!(config.contains("q_risk = 20.0"), "{config}");
    let changed = dir.join("changed.toml");
    std::fs::write(&changed, config.replace("q_risk = 20.0", "q_risk = 60.0")).unwrap();
    let o = replay(&[
        file.to_str().unwrap(),
        "--stage",
        "planner",
        "--config",
        changed.to_str().unwrap(),
    ]);
    no_panic(&o);
    assert_eq!(
        o.status.code(),
        Some(5),
        "{}",
        String::from_utf8_lossy(&o.stderr)
    );
    let r = json(&run.join("replay-planner/replay.json"));
    assert_eq!(r["identical"], false);
    let cmd = channel(&r, "command");
    assert!(cmd["differing"].as_u64().unwrap() > 0, "{cmd}");
    assert_eq!(cmd["recorded"], cmd["replayed"]);

    let broken = dir.join("broken.toml");
    std::fs::write(&broken, "[planner\nq_risk = ").unwrap();
    let o = replay(&[file.to_str().unwrap(), "--config", broken.to_str().unwrap()]);
    no_panic(&o);
    assert_eq!(
        o.status.code(),
        Some(2),
        "{}",
        String::from_utf8_lossy(&o.stderr)
    );
    assert!(String::from_utf8_lossy(&o.stderr).contains("broken.toml"));
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn bad_recordings_are_refused_with_a_clear_error() {
    let _one = heavy();
    let dir = temp_dir("badrec");
    let run = recorded_run(&dir, "nominal", "1");
    let good = std::fs::read(run.join("recording.mcap")).unwrap();

    let truncated = dir.join("truncated.mcap");
    std::fs::write(&truncated, &good[..good.len() / 2]).unwrap();
    let o = replay(&[truncated.to_str().unwrap()]);
    assert!(!o.status.success());
    no_panic(&o);
    assert!(
        String::from_utf8_lossy(&o.stderr).contains("not a complete MCAP file"),
        "{}",
        String::from_utf8_lossy(&o.stderr)
    );

    let foreign = dir.join("foreign.mcap");
    {
        let mut w = mcap::Writer::new(std::io::BufWriter::new(
            std::fs::File::create(&foreign).unwrap(),
        ))
        .unwrap();
        let ch = w
            .add_channel(0, "/chatter", "json", &Default::default())
            .unwrap();
        w.write_to_known_channel(
            &mcap::records::MessageHeader {
                channel_id: ch,
                sequence: 0,
                log_time: 0,
                publish_time: 0,
            },
            br#"{"hello": 1}"#,
        )
        .unwrap();
        w.finish().unwrap();
    }
    let o = replay(&[foreign.to_str().unwrap()]);
    assert!(!o.status.success());
    no_panic(&o);
    assert!(
        String::from_utf8_lossy(&o.stderr).contains("not a tandem recording"),
        "{}",
        String::from_utf8_lossy(&o.stderr)
    );

    // The same recording with its metadata saying another layout version:
    // the metadata record (outside the chunks, no CRC) patched in a copy.
    let needle = [
        b"layout_version".as_slice(),
        &[1, 0, 0, 0],
        LAYOUT_VERSION.to_string().as_bytes(),
    ]
    .concat();
    let at = good
        .windows(needle.len())
        .position(|w| w == needle.as_slice())
        .expect("layout_version in the metadata");
    let mut other = good.clone();
    *other.get_mut(at + needle.len() - 1).unwrap() = b'9';
    let patched = dir.join("other-layout.mcap");
    std::fs::File::create(&patched)
        .unwrap()
        .write_all(&other)
        .unwrap();
    let o = replay(&[patched.to_str().unwrap()]);
    assert!(!o.status.success());
    no_panic(&o);
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(err.contains("layout version 9"), "{err}");
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn a_busy_live_port_fails_the_run_before_it_starts() {
    let _one = heavy();
    let dir = temp_dir("busyport");
    let busy = std::net::TcpListener::bind("127.0.0.1:0").unwrap();
    let port = busy.local_addr().unwrap().port().to_string();
    let out_dir = dir.join("run");
    let o = tandem(&[
        "run",
        "--scenario",
        "nominal",
        "--clock",
        "lockstep",
        "--duration",
        "1",
        "--quiet",
        "--no-plots",
        "--live",
        &port,
        "--out",
        out_dir.to_str().unwrap(),
        "--run-id",
        &run_id("busy"),
    ]);
    assert!(!o.status.success());
    no_panic(&o);
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(err.contains("is not free"), "{err}");
    assert!(!out_dir.join("summary.json").exists());
    let _ = std::fs::remove_dir_all(&dir);
}

type LiveSocket = tungstenite::WebSocket<tungstenite::stream::MaybeTlsStream<std::net::TcpStream>>;

/// Connects to the live view as a Foxglove client would (subprotocol
/// `foxglove.sdk.v1`), retrying for 20 s while the run starts.
fn connect_live(port: u16) -> LiveSocket {
    use tungstenite::client::IntoClientRequest;
    let url = format!("ws://127.0.0.1:{port}");
    let t0 = std::time::Instant::now();
    loop {
        let mut req = url.as_str().into_client_request().unwrap();
        req.headers_mut()
            .insert("Sec-WebSocket-Protocol", "foxglove.sdk.v1".parse().unwrap());
        match tungstenite::connect(req) {
            Ok((ws, resp)) => {
                assert_eq!(resp.headers()["Sec-WebSocket-Protocol"], "foxglove.sdk.v1");
                return ws;
            }
            Err(_) if t0.elapsed().as_secs() < 20 => {
                std::thread::sleep(std::time::Duration::from_millis(100))
            }
            Err(e) => panic!("no live view on {url}: {e}"),
        }
    }
}

/// Subscribes to `/scene` once it is advertised and waits (40 s at most)
/// for one of its messages; returns whether the channel was advertised and
/// whether a message came.
fn receive_scene(ws: &mut LiveSocket) -> (bool, bool) {
    use tungstenite::Message as Ws;
    let t0 = std::time::Instant::now();
    let mut advertised = false;
    while t0.elapsed().as_secs() < 40 {
        match ws.read().expect("websocket read") {
            Ws::Text(t) => {
                let v: serde_json::Value = serde_json::from_str(&t).unwrap();
                if v["op"] != "advertise" || advertised {
                    continue;
                }
                let channels = v["channels"].as_array().unwrap();
                if let Some(c) = channels.iter().find(|c| c["topic"] == "/scene") {
                    assert_eq!(c["schemaName"], "foxglove.SceneUpdate");
                    advertised = true;
                    let sub = serde_json::json!({"op": "subscribe",
                        "subscriptions": [{"id": 7, "channelId": c["id"]}]});
                    ws.send(Ws::Text(sub.to_string().into())).unwrap();
                }
            }
            // Message data: opcode 1, subscription id (u32 LE), log time,
            // payload.
            Ws::Binary(b)
                if b.first() == Some(&1) && b.len() > 13 && b[1..5] == 7u32.to_le_bytes() =>
            {
                return (advertised, true);
            }
            _ => {}
        }
    }
    (advertised, false)
}

#[test]
fn a_websocket_client_receives_the_live_scene() {
    let _one = heavy();
    let dir = temp_dir("live");
    let port = std::net::TcpListener::bind("127.0.0.1:0")
        .unwrap()
        .local_addr()
        .unwrap()
        .port();
    let out_dir = dir.join("run");
    let id = run_id("live");
    let port_s = port.to_string();
    let mut run = Proc::spawn(
        "tandem",
        &[
            "run",
            "--scenario",
            "nominal",
            "--clock",
            "realtime",
            "--duration",
            "30",
            "--quiet",
            "--no-plots",
            "--live",
            &port_s,
            "--out",
            out_dir.to_str().unwrap(),
            "--run-id",
            &id,
        ],
    );
    let mut ws = connect_live(port);
    let (advertised, got_scene) = receive_scene(&mut ws);
    assert!(advertised, "no /scene channel advertised");
    assert!(got_scene, "no scene message within 40 s");
    let _ = ws.close(None);
    run.signal(libc::SIGINT);
    assert!(
        run.wait_secs(30.0).is_some(),
        "the run did not stop on SIGINT"
    );
    let _ = std::fs::remove_dir_all(&dir);
}

/// The pid of the run's recorder: the launcher's child named
/// `tandem-recorder`.
fn recorder_of(launcher: i32) -> Option<i32> {
    let tasks = std::fs::read_dir(format!("/proc/{launcher}/task")).ok()?;
    tasks
        .filter_map(|t| t.ok())
        .filter_map(|t| std::fs::read_to_string(t.path().join("children")).ok())
        .flat_map(|c| {
            c.split_whitespace()
                .filter_map(|p| p.parse::<i32>().ok())
                .collect::<Vec<_>>()
        })
        .find(|p| {
            std::fs::read_to_string(format!("/proc/{p}/comm"))
                .is_ok_and(|c| c.trim() == "tandem-recorder")
        })
}

/// The recorder is off the command path: killed during a lockstep run, the
/// run goes on to its end (the sim-driver stops waiting for its marks) and
/// says the recorder was lost; the stages see nothing of it.
#[test]
fn a_killed_recorder_does_not_disturb_the_run() {
    let _one = heavy();
    let dir = temp_dir("killrec");
    let out_dir = dir.join("run");
    let id = run_id("killrec");
    let mut run = Proc::spawn(
        "tandem",
        &[
            "run",
            "--scenario",
            "integrated",
            "--clock",
            "lockstep",
            "--seed",
            "1",
            "--duration",
            "60",
            "--quiet",
            "--no-plots",
            "--out",
            out_dir.to_str().unwrap(),
            "--run-id",
            &id,
        ],
    );
    let t0 = std::time::Instant::now();
    let pid = loop {
        if let Some(p) = recorder_of(run.pid()) {
            break p;
        }
        assert!(t0.elapsed().as_secs() < 30, "no recorder started");
        std::thread::sleep(std::time::Duration::from_millis(50));
    };
    // Let frames flow, then kill it mid-run.
    std::thread::sleep(std::time::Duration::from_millis(1500));
    unsafe { libc::kill(pid, libc::SIGKILL) };
    let st = run.wait_secs(120.0).expect("the run did not end");
    assert!(ran_to_end(&st), "{st:?}");
    let s = json(&out_dir.join("summary.json"));
    assert!(
        s["sim_time_s"].as_f64().unwrap() >= 59.0,
        "the run ended early: {}",
        s["sim_time_s"]
    );
    let lost = s["events"]
        .as_array()
        .unwrap()
        .iter()
        .any(|e| e.to_string().contains("recorder_lost"));
    assert!(lost, "no recorder_lost event: {}", s["events"]);
    assert_eq!(s["collisions"], 0);
    // No stage missed a deadline, no command was late or stale.
    for (stage, misses) in s["deadline_misses"].as_object().unwrap() {
        assert_eq!(misses, 0, "{stage}");
    }
    assert_eq!(s["command_stale"], 0);
    assert!(s.get("recording").is_none());
    let _ = std::fs::remove_dir_all(&dir);
}
