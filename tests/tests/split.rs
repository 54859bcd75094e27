//! Split runs (issue 21): the sim-driver and perception in one network
//! namespace, prediction, planner and supervisor in another, joined by a
//! veth pair the test makes (root needed; CI runs as root). Each side is
//! its own `tandem run --hosts FILE --host NAME`, as on two machines.

use std::path::{Path, PathBuf};
use std::process::Command;
use std::time::{Duration, Instant};
use tandem_tests::{bin, heavy, json, temp_dir, trigger_kinds, Proc};

/// Two network namespaces `a` (10.77.0.1) and `b` (10.77.0.2) joined by
/// a veth pair; removed on drop. Each namespace has its own routing, so
/// two tests' pairs do not meet.
struct Link {
    a: String,
    b: String,
    veth_a: String,
}

fn ip(args: &[&str]) {
    let out = Command::new("ip")
        .args(args)
        .output()
        .expect("running ip (iproute2)");
    assert!(
        out.status.success(),
        "ip {}: {} (these tests make network namespaces: run them as root)",
        args.join(" "),
        String::from_utf8_lossy(&out.stderr).trim()
    );
}

impl Link {
    fn new(tag: &str) -> Link {
        let id = format!("{}{tag}", std::process::id() % 100_000);
        let l = Link {
            a: format!("tdm{id}a"),
            b: format!("tdm{id}b"),
            veth_a: format!("tv{id}a"),
        };
        let veth_b = format!("tv{id}b");
        ip(&["netns", "add", &l.a]);
        ip(&["netns", "add", &l.b]);
        ip(&[
            "link", "add", &l.veth_a, "type", "veth", "peer", "name", &veth_b,
        ]);
        ip(&["link", "set", &l.veth_a, "netns", &l.a]);
        ip(&["link", "set", &veth_b, "netns", &l.b]);
        ip(&["-n", &l.a, "addr", "add", "10.77.0.1/24", "dev", &l.veth_a]);
        ip(&["-n", &l.b, "addr", "add", "10.77.0.2/24", "dev", &veth_b]);
        for (ns, dev) in [(&l.a, &l.veth_a), (&l.b, &veth_b)] {
            ip(&["-n", ns, "link", "set", "lo", "up"]);
            ip(&["-n", ns, "link", "set", dev, "up"]);
        }
        l
    }

    /// Brings namespace a's end of the link down or up.
    fn set(&self, up: bool) {
        let state = if up { "up" } else { "down" };
        ip(&["-n", &self.a, "link", "set", &self.veth_a, state]);
    }

    /// `tandem run --hosts FILE --host NAME ARGS` inside namespace `ns`.
    fn tandem_run(&self, ns: &str, hosts: &Path, host: &str, out: &Path, args: &[&str]) -> Proc {
        let tandem = bin("tandem");
        let mut a = vec![
            "netns".to_string(),
            "exec".into(),
            ns.into(),
            tandem.display().to_string(),
            "run".into(),
            "--hosts".into(),
            hosts.display().to_string(),
            "--host".into(),
            host.into(),
            "--quiet".into(),
            "--no-plots".into(),
            "--out".into(),
            out.display().to_string(),
        ];
        a.extend(args.iter().map(|s| s.to_string()));
        let child = Command::new("ip")
            .args(&a)
            .stdin(std::process::Stdio::null())
            .spawn()
            .expect("ip netns exec tandem run");
        Proc(child)
    }
}

impl Drop for Link {
    fn drop(&mut self) {
        // The veth pair goes with its namespaces.
        for ns in [&self.a, &self.b] {
            let _ = Command::new("ip").args(["netns", "del", ns]).status();
        }
    }
}

/// The hosts file of these tests: run `run`, host a (sim-driver and
/// perception) listens on `endpoint`, host b (the rest) connects.
fn hosts_file(dir: &Path, run: &str, endpoint: &str, peer_wait_s: f64) -> PathBuf {
    let path = dir.join("hosts.toml");
    std::fs::write(
        &path,
        format!(
            r#"run = "{run}"
peer_wait_s = {peer_wait_s}
[[host]]
name = "a"
stages = ["sim-driver", "perception"]
listen = ["{endpoint}"]
[[host]]
name = "b"
stages = ["prediction", "planner", "supervisor"]
connect = ["{endpoint}"]
"#
        ),
    )
    .unwrap();
    path
}

/// The link's endpoint on host a.
const ON_THE_LINK: &str = "tcp/10.77.0.1:7447";

/// Starts host b, then host a, and waits for both to end.
struct Split {
    link: Link,
    dir: PathBuf,
    hosts: PathBuf,
    run: String,
}

impl Split {
    fn new(tag: &str) -> Split {
        let dir = temp_dir(tag);
        let run = format!("s{}{tag}", std::process::id() % 100_000);
        let hosts = hosts_file(&dir, &run, ON_THE_LINK, 60.0);
        Split {
            link: Link::new(tag),
            dir,
            hosts,
            run,
        }
    }

    fn out(&self, host: &str) -> PathBuf {
        self.dir.join(host)
    }

    fn start(&self, args: &[&str]) -> (Proc, Proc) {
        let b = self
            .link
            .tandem_run(&self.link.b, &self.hosts, "b", &self.out("b"), args);
        let a = self
            .link
            .tandem_run(&self.link.a, &self.hosts, "a", &self.out("a"), args);
        (a, b)
    }
}

fn wait(mut p: Proc, secs: f64, what: &str) -> std::process::ExitStatus {
    let st = p
        .wait_secs(secs)
        .unwrap_or_else(|| panic!("{what} did not end"));
    drop(p);
    st
}

#[test]
fn the_integrated_scenario_completes_split_over_a_veth_link_in_lockstep_as_on_one_host() {
    let _serial = heavy();
    let s = Split::new("ls");
    let (a, b) = s.start(&["--clock", "lockstep"]);
    let st_a = wait(a, 240.0, "host a");
    let st_b = wait(b, 30.0, "host b");
    assert_eq!(
        st_a.code(),
        Some(0),
        "host a: the task must complete, 0 collisions"
    );
    assert_eq!(st_b.code(), Some(0), "host b");
    let summary = json(&s.out("a").join("summary.json"));
    assert_eq!(summary["task_completed"], true);
    assert_eq!(summary["collisions"], 0);
    assert_eq!(trigger_kinds(&summary), ["D_cost", "D_prog", "D_gap"]);
    // The same run on one host, frame for frame: a sample never overtakes
    // one its producer sent before it, so the lockstep chain sees what it
    // sees on one host.
    let one = s.dir.join("one");
    let out = Command::new(bin("tandem"))
        .args([
            "run",
            "--clock",
            "lockstep",
            "--quiet",
            "--no-plots",
            "--no-record",
        ])
        .args(["--out", one.to_str().unwrap()])
        .output()
        .unwrap();
    assert_eq!(out.status.code(), Some(0));
    let one = json(&one.join("summary.json"));
    for key in ["triggers", "choices", "cycles", "completion_time_s"] {
        assert_eq!(summary[key], one[key], "{key}");
    }
    assert_eq!(summary["perception"]["rmse_m"], one["perception"]["rmse_m"]);
    assert_eq!(summary["planner"]["fallbacks"], one["planner"]["fallbacks"]);
    let cycles = summary["cycles"].as_u64().unwrap();
    let bridge = &summary["bridge"];
    assert_eq!(bridge["peers"]["b"]["compatible"], true);
    // Every frame's command came over the link, and no frame waited in
    // vain for it.
    assert_eq!(
        bridge["services"]["command"]["samples"].as_u64(),
        Some(cycles)
    );
    assert_eq!(summary["command_stale"], 0);
    assert_eq!(summary["recording"]["lost"], 0);
    // The forecast crosses with its used particles only (M = 256, H = 20:
    // 41 kB, not the 1.3 MB of a full tube).
    let fc = &bridge["services"]["forecast"];
    let per_sample = fc["bytes"].as_f64().unwrap() / fc["samples"].as_f64().unwrap();
    assert!(per_sample < 50_000.0, "{per_sample} bytes per forecast");
    let host_b = json(&s.out("b").join("host-b.json"));
    assert_eq!(host_b["bridge"]["ended_by_peer"], true);
    assert_eq!(
        host_b["stages"],
        serde_json::json!(["prediction", "planner", "supervisor"])
    );
    assert!(host_b["events"]
        .as_array()
        .unwrap()
        .iter()
        .all(|e| !e["what"].as_str().unwrap().contains("died")));
}

/// The sim time of host a's run, once it runs.
fn sim_time(run_a: &str) -> Option<f64> {
    let out = Command::new(bin("tandem"))
        .args(["status", "--run-id", run_a, "--json"])
        .output()
        .ok()?;
    let v: serde_json::Value = serde_json::from_slice(&out.stdout).ok()?;
    v["t_sim"].as_f64()
}

#[test]
fn a_cut_link_brakes_the_robots_and_the_split_run_recovers_in_realtime() {
    let _serial = heavy();
    let s = Split::new("rt");
    let (a, b) = s.start(&["--clock", "realtime"]);
    let run_a = format!("{}-a", s.run);
    let t0 = Instant::now();
    // While the team follows the person, 2 s without the link.
    while sim_time(&run_a).is_none_or(|t| t < 30.0) {
        assert!(
            t0.elapsed() < Duration::from_secs(120),
            "host a's run did not get to 30 s"
        );
        std::thread::sleep(Duration::from_millis(50));
    }
    let t_cut = sim_time(&run_a).unwrap();
    s.link.set(false);
    std::thread::sleep(Duration::from_secs(2));
    s.link.set(true);
    let st_a = wait(a, 400.0, "host a");
    let st_b = wait(b, 30.0, "host b");
    assert_eq!(
        st_a.code(),
        Some(0),
        "host a: the task must complete after the cut"
    );
    assert_eq!(st_b.code(), Some(0), "host b");
    let summary = json(&s.out("a").join("summary.json"));
    assert_eq!(summary["collisions"], 0);
    // Nothing lost from the recording: every sample that reached host a
    // is in it, and host a's own services have no gap. Host b's services
    // lack the frames it never computed while the link was down (their
    // stages take the newest input once it is back).
    let rec = json(&s.out("a").join("recorder.json"));
    for (service, c) in rec["channels"].as_object().unwrap() {
        assert_eq!(c["writer_drops"], 0, "{service}");
        let gaps = c["seq_gaps"].as_u64().unwrap();
        if ["sensor_frame", "human_fix", "human_choice", "health"].contains(&service.as_str()) {
            assert_eq!(gaps, 0, "{service}");
        } else {
            assert!(gaps <= 150, "{service}: {gaps} frames missing");
        }
    }
    let peer = &summary["bridge"]["peers"]["b"];
    assert!(peer["link_losses"].as_u64().unwrap() >= 1, "{peer}");
    assert!(peer["longest_silence_s"].as_f64().unwrap() >= 1.5, "{peer}");

    let frames = json(&s.out("a").join("trace.json"))["frames"]
        .as_array()
        .unwrap()
        .clone();
    let t = |f: &serde_json::Value| f["t"].as_f64().unwrap();
    // The first frame after the cut without a usable command: the robots
    // brake from there (the command timeout is 2 periods, 40 ms).
    let braked = frames
        .iter()
        .position(|f| t(f) >= t_cut && f["command_age"].is_null())
        .expect("the robots braked during the cut");
    let t_brake = t(&frames[braked]);
    // Seen: the last fresh command at the cut, braking 2 frames later.
    // The bound adds what `tandem status` and `ip` take to the timeout.
    assert!(
        t_brake < t_cut + 0.3,
        "braked at {t_brake} s, cut at {t_cut} s"
    );
    let speed = |i: usize| {
        let (p, q) = (&frames[i - 1]["center"], &frames[i]["center"]);
        let d = |k: usize| q[k].as_f64().unwrap() - p[k].as_f64().unwrap();
        d(0).hypot(d(1)) / (t(&frames[i]) - t(&frames[i - 1]))
    };
    // Braked at 1 m/s² from at most 1 m/s: at rest within 1.1 s.
    let v0 = speed(braked);
    let rest = frames
        .iter()
        .position(|f| t(f) >= t_brake + v0 / 1.0 + 0.1)
        .unwrap();
    for (i, f) in frames.iter().enumerate().skip(rest).take(25) {
        assert_eq!(f["command_age"], serde_json::Value::Null, "{}", t(f));
        assert!(speed(i) < 0.02, "moving at {} m/s at {} s", speed(i), t(f));
    }
    // While the link was down no command older than the timeout was applied.
    for f in frames.iter().filter(|f| t(f) > t_cut && t(f) < t_cut + 3.0) {
        assert!(f["command_age"].as_u64().is_none_or(|a| a < 2), "{f}");
    }
    // The person was told, at once, with nothing to answer, and again
    // when the link was back.
    let link: Vec<(&str, f64)> = summary["alerts"]
        .as_array()
        .unwrap()
        .iter()
        .filter(|a| a["kind"].as_str().unwrap().starts_with("link"))
        .map(|a| (a["kind"].as_str().unwrap(), a["t_s"].as_f64().unwrap()))
        .collect();
    assert_eq!(link.len(), 2, "{}", summary["alerts"]);
    assert_eq!((link[0].0, link[1].0), ("link_lost", "link_back"));
    // The link timeout is 250 ms, the hellos come every 50 ms.
    assert!(link[0].1 >= t_cut && link[0].1 < t_cut + 0.6, "{link:?}");
    assert!(
        link[1].1 > t_cut + 1.5 && link[1].1 < t_cut + 6.0,
        "{link:?}"
    );
    assert_eq!(summary["choices"].as_array().unwrap().len(), 3);
    assert_eq!(trigger_kinds(&summary), ["D_cost", "D_prog", "D_gap"]);
    // And the commands came back.
    assert!(frames
        .iter()
        .any(|f| t(f) > t_cut + 2.0 && t(f) < t_cut + 8.0 && f["command_age"] == 0));
}

#[test]
fn a_host_whose_peer_never_answers_fails_with_the_peer_named() {
    let _serial = heavy();
    let dir = temp_dir("nopeer");
    let run = format!("np{}", std::process::id() % 100_000);
    // Nobody listens there, and nobody runs host b.
    let hosts = hosts_file(&dir, &run, "tcp/127.0.0.1:17449", 3.0);
    let out = Command::new(bin("tandem"))
        .args([
            "run",
            "--hosts",
            hosts.to_str().unwrap(),
            "--host",
            "a",
            "--quiet",
        ])
        .args([
            "--no-plots",
            "--clock",
            "lockstep",
            "--out",
            dir.join("a").to_str().unwrap(),
        ])
        .output()
        .unwrap();
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(!out.status.success());
    assert!(err.contains("host 'b' did not answer within 3 s"), "{err}");
    // Nothing of the run is left running.
    let left = Command::new("pgrep")
        .args(["-f", "--", &format!("--run-id {run}-a")])
        .output()
        .unwrap();
    assert!(
        left.stdout.is_empty(),
        "{}",
        String::from_utf8_lossy(&left.stdout)
    );
}

#[test]
fn a_hosts_file_with_a_stage_on_two_hosts_is_refused() {
    let dir = temp_dir("dup");
    let hosts = hosts_file(&dir, "dup", ON_THE_LINK, 60.0)
        .display()
        .to_string();
    let text = std::fs::read_to_string(&hosts)
        .unwrap()
        .replace("[\"prediction\",", "[\"perception\", \"prediction\",");
    std::fs::write(&hosts, text).unwrap();
    let out = Command::new(bin("tandem"))
        .args(["run", "--hosts", &hosts, "--host", "a", "--quiet"])
        .output()
        .unwrap();
    assert_eq!(
        out.status.code(),
        Some(tandem_launcher::exit::ExitCode::BadInput.code())
    );
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(
        err.contains("stage 'perception' is on host 'a' and on host 'b'"),
        "{err}"
    );
}
