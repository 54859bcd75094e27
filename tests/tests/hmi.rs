//! `tandem-hmi` driven through a real terminal (tmux): the real supervisor
//! raises an alert, the wearable shows it, key presses send a redirect
//! with its goal, and the supervisor acts on it (a Track directive to the goal).

use std::process::Command as Cmd;
use std::time::{Duration, Instant};
use tandem_pipeline::ipc::RunContext;
use tandem_pipeline::process::alive_nodes;
use tandem_pipeline::*;
use tandem_tests::{bin, run_id, Proc};

struct Tmux(String);

impl Tmux {
    fn start(session: &str, command: &str) -> Tmux {
        let ok = Cmd::new("tmux")
            .args([
                "new-session",
                "-d",
                "-s",
                session,
                "-x",
                "120",
                "-y",
                "40",
                command,
            ])
            .status()
            .expect("tmux");
        assert!(ok.success(), "tmux new-session failed");
        Tmux(session.to_string())
    }

    fn screen(&self) -> String {
        let out = Cmd::new("tmux")
            .args(["capture-pane", "-p", "-t", &self.0])
            .output()
            .expect("tmux");
        String::from_utf8_lossy(&out.stdout).to_string()
    }

    fn keys(&self, keys: &[&str]) {
        let mut args = vec!["send-keys", "-t", &self.0];
        args.extend_from_slice(keys);
        assert!(Cmd::new("tmux").args(&args).status().unwrap().success());
    }
}

impl Drop for Tmux {
    fn drop(&mut self) {
        let _ = Cmd::new("tmux")
            .args(["kill-session", "-t", &self.0])
            .status();
    }
}

#[test]
fn an_alert_shows_on_the_wearable_and_a_key_press_reaches_the_supervisor() {
    if Cmd::new("tmux").arg("-V").output().is_err() {
        panic!("tmux is required for this test (apt-get install tmux)");
    }
    let run = run_id("hmi");
    let ctx = RunContext::new(&run).unwrap();
    let _sup = Proc::spawn(
        "tandem-supervisor",
        &["--run-id", &run, "--rate", "50", "--clock", "realtime"],
    );
    let hmi_cmd = format!("{} --run-id {run}", bin("tandem-hmi").display());
    let tmux = Tmux::start(&format!("tandem-{run}"), &hmi_cmd);
    let t0 = Instant::now();
    while !alive_nodes(&ctx)
        .iter()
        .any(|(n, _)| n == "tandem/supervisor")
    {
        assert!(
            t0.elapsed() < Duration::from_secs(20),
            "supervisor did not start"
        );
        std::thread::sleep(Duration::from_millis(10));
    }
    let node = ctx.node(StageId::Aux, "test").unwrap();
    let ports = SupervisorPorts::open(&node);
    std::thread::sleep(Duration::from_millis(300));
    let seen = drive_until_the_redirect_is_tracked(&ports, &tmux);
    assert!(
        seen.saw_alert_on_screen,
        "the wearable never showed the alert:\n{}",
        tmux.screen()
    );
    let c = seen
        .choice_seen
        .expect("no HumanChoice was sent after the key press");
    assert_eq!(c.choice, CHOICE_REDIRECT);
    assert_eq!(c.goal, [6.0, 0.0]);
    assert_eq!(c.alert_id, 1, "the choice answers the first episode");
    assert!(
        seen.waited,
        "the supervisor did not track the redirect goal after the choice"
    );
}

/// The test's side of the supervisor: what the sim, perception and the
/// planner would publish to it, and what it publishes.
struct SupervisorPorts {
    frames: Out<SensorFrame>,
    fixes: Out<HumanFix>,
    status: Out<PlannerStatus>,
    directives: In<Directive>,
    choices: In<HumanChoice>,
}

impl SupervisorPorts {
    fn open(node: &StageNode) -> Self {
        Self {
            frames: Out::<SensorFrame>::new(node).unwrap(),
            fixes: Out::<HumanFix>::new(node).unwrap(),
            status: Out::<PlannerStatus>::new(node).unwrap(),
            directives: In::<Directive>::new(node).unwrap(),
            choices: In::<HumanChoice>::new(node).unwrap(),
        }
    }

    /// Cycle `k`'s inputs: the team standing still, the person 2.5 m in
    /// front of it, and a planner that keeps failing.
    fn publish_cycle(&self, k: u64) {
        let header = Header {
            seq: k,
            t_sim: k as f64 * 0.02,
            t_origin_ns: monotonic_ns(),
            ..Header::default()
        };
        self.frames
            .publish(|f| {
                f.header = header;
                f.n_robots = 2;
                f.n_ranges = 0;
                f.n_obstacles = 0;
                f.robots[0] = RobotState {
                    position: [0.0, -0.6],
                    velocity: [0.0, 0.0],
                };
                f.robots[1] = RobotState {
                    position: [0.0, 0.6],
                    velocity: [0.0, 0.0],
                };
                f.front = [1.0, 0.0];
            })
            .unwrap();
        self.fixes
            .publish(|x| {
                x.header = header;
                x.status = FIX_OK;
                x.position = [2.5, 0.0];
                x.velocity = [0.0, 0.0];
                x.cov = [0.01, 0.0, 0.01];
            })
            .unwrap();
        // The planner keeps failing: evidence for D_cost.
        self.status
            .publish(|s| {
                *s = PlannerStatus {
                    header,
                    failure: 1,
                    cost_total: 1e4,
                    ..PlannerStatus::default()
                };
            })
            .unwrap();
    }
}

/// What the test saw of the episode.
struct Seen {
    saw_alert_on_screen: bool,
    /// The last choice the wearable sent.
    choice_seen: Option<HumanChoice>,
    /// The supervisor sent a Track directive to the redirect goal.
    waited: bool,
}

/// Feeds the supervisor at 50 Hz for at most 40 s: once the wearable
/// shows the alert, answers it with a redirect to (6, 0) by key presses,
/// and stops when the supervisor tracks that goal.
fn drive_until_the_redirect_is_tracked(ports: &SupervisorPorts, tmux: &Tmux) -> Seen {
    let mut k = 0u64;
    let mut sent_key = false;
    let mut saw_alert_on_screen = false;
    let mut choice_seen = None;
    let mut waited = false;
    let t0 = Instant::now();
    while t0.elapsed() < Duration::from_secs(40) && !waited {
        ports.publish_cycle(k);
        k += 1;
        std::thread::sleep(Duration::from_millis(20));
        if !saw_alert_on_screen && k.is_multiple_of(10) {
            let screen = tmux.screen();
            if screen.contains("Warning: High-Effort Maneuver Ahead") {
                saw_alert_on_screen = true;
            }
        }
        if saw_alert_on_screen && !sent_key {
            tmux.keys(&["r", "Enter"]);
            std::thread::sleep(Duration::from_millis(200));
            tmux.keys(&["6 0", "Enter"]);
            sent_key = true;
        }
        while let Some(c) = ports.choices.receive().unwrap() {
            choice_seen = Some(*c.payload());
        }
        while let Some(d) = ports.directives.receive().unwrap() {
            if tracks_the_redirect_goal(d.payload()) {
                waited = true;
            }
        }
    }
    Seen {
        saw_alert_on_screen,
        choice_seen,
        waited,
    }
}

/// Only the person's redirect makes a Track directive (a timeout would
/// give Wait); its path ends at the goal (6, 0).
fn tracks_the_redirect_goal(d: &Directive) -> bool {
    let end = d.path[(d.n_path as usize).clamp(1, MAX_PATH) - 1];
    d.mode == MODE_TRACK && (end[0] - 6.0).abs() < 1e-6 && end[1].abs() < 1e-6
}

/// `fast-human` with the scripted person's answers off: the answers are
/// left to whoever holds the wearable.
fn wearable_scenario(dir: &std::path::Path) -> std::path::PathBuf {
    let src = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../scenarios/fast-human.toml");
    let text = std::fs::read_to_string(&src).expect("scenarios/fast-human.toml");
    assert!(
        text.contains("\n[answers]\n"),
        "fast-human has an [answers] table"
    );
    let text = text.replace("\n[answers]\n", "\n[answers]\nrespond = false\n");
    let path = dir.join("fast-human-wearable.toml");
    std::fs::write(&path, text).unwrap();
    path
}

/// The product as a person would use it: a realtime `fast-human` run
/// whose scripted person does not answer, the wearable in a terminal
/// (tmux). The person answers the `D_gap` alert with `w`: the simulated
/// person stops where they are, the team rejoins them, the task completes,
/// and `summary.json` has the choice with source `wearable`.
#[test]
fn answering_wait_on_the_wearable_stops_the_person_until_the_team_rejoins() {
    let _one = tandem_tests::heavy();
    let dir = tandem_tests::temp_dir("wearable-wait");
    let scenario = wearable_scenario(&dir);
    let run = run_id("wwait");
    let out = dir.join("run");
    let mut launcher = Proc::spawn(
        "tandem",
        &[
            "run",
            "--scenario-file",
            scenario.to_str().unwrap(),
            "--seed",
            "1",
            "--quiet",
            "--no-plots",
            "--no-record",
            "--out",
            out.to_str().unwrap(),
            "--run-id",
            &run,
        ],
    );
    let hmi_cmd = format!("{} --run-id {run}", bin("tandem-hmi").display());
    let tmux = Tmux::start(&format!("tandem-{run}"), &hmi_cmd);
    // Answer the first alert as soon as the wearable shows it.
    let t0 = Instant::now();
    let mut answered = false;
    while !answered && t0.elapsed() < Duration::from_secs(150) {
        std::thread::sleep(Duration::from_millis(200));
        if tmux
            .screen()
            .contains("Warning: High-Effort Maneuver Ahead")
        {
            tmux.keys(&["w", "Enter"]);
            answered = true;
        }
    }
    assert!(answered, "no alert on the wearable:\n{}", tmux.screen());
    let st = launcher.wait_secs(240.0).expect("the run did not end");
    assert!(tandem_tests::ran_to_end(&st), "{st:?}");

    let s = tandem_tests::json(&out.join("summary.json"));
    // The first alert was answered on the wearable; a later one (the
    // person speeds up twice) nobody answered, so its timeout default.
    let choices = s["choices"].as_array().unwrap();
    assert!(!choices.is_empty());
    let c = &choices[0];
    assert_eq!(c["choice"], "wait");
    assert_eq!(c["source"], "wearable");
    for later in &choices[1..] {
        assert_eq!(later["source"], "timeout", "{later}");
    }
    let response = c["response_s"].as_f64().unwrap();
    assert!(response > 0.0 && response < 10.0, "{response}");
    assert_eq!(s["task_completed"], true, "{s}");
    assert_eq!(s["collisions"], 0);
    let trace = tandem_tests::json(&out.join("trace.json"));
    let frames = trace["frames"].as_array().unwrap();
    person_stood_until_the_team_rejoined(frames, c["t_s"].as_f64().unwrap());
    let _ = std::fs::remove_dir_all(&dir);
}

/// From the wearable's answer until the supervisor is back to following,
/// the simulated person stands (moves less than the supervisor's
/// `wait_retarget_m`, 1 m), and the team ends the wait within 2.5 m
/// (`rejoin_distance_m`) of them, plus a margin for the hold.
fn person_stood_until_the_team_rejoined(frames: &[serde_json::Value], t_choice: f64) {
    let xy = |f: &serde_json::Value, k: &str| {
        let p = f[k].as_array().unwrap();
        (p[0].as_f64().unwrap(), p[1].as_f64().unwrap())
    };
    let after: Vec<&serde_json::Value> = frames
        .iter()
        .filter(|f| f["t"].as_f64().unwrap() >= t_choice + 0.1)
        .collect();
    let resumed = after
        .iter()
        .position(|f| f["state"] == 0)
        .expect("the supervisor never returned to following after the wait");
    assert!(resumed > 50, "the wait ended after {resumed} frames");
    let (x0, y0) = xy(after[0], "human");
    for f in &after[..resumed] {
        let (x, y) = xy(f, "human");
        let moved = ((x - x0).powi(2) + (y - y0).powi(2)).sqrt();
        assert!(
            moved < 1.0,
            "the person walked {moved:.2} m during the wait at t = {}",
            f["t"]
        );
    }
    let (hx, hy) = xy(after[resumed], "human");
    let (cx, cy) = xy(after[resumed], "center");
    let gap = ((hx - cx).powi(2) + (hy - cy).powi(2)).sqrt();
    assert!(
        gap < 3.5,
        "the team ended the wait {gap:.2} m from the person"
    );
}

/// Nobody answers (no wearable, no scripted person): after the answer
/// timeout the supervisor executes its default, wait; the simulated person,
/// told so by the wearable, stands until the team rejoins, and the choice
/// is recorded with source `timeout`.
#[test]
fn with_no_answer_the_timeout_default_is_followed_and_recorded() {
    let dir = tandem_tests::temp_dir("wearable-timeout");
    let scenario = wearable_scenario(&dir);
    let (s, frames) = tandem_tests::run_lockstep(
        "timeout",
        &["--scenario-file", scenario.to_str().unwrap()],
        1,
        &["--no-record"],
    );
    let choices = s["choices"].as_array().unwrap();
    assert_eq!(choices.len(), 1, "{choices:?}");
    let c = &choices[0];
    assert_eq!(
        (c["choice"].as_str(), c["source"].as_str()),
        (Some("wait"), Some("timeout"))
    );
    // The supervisor's answer_timeout_s (10 s), to the frame.
    let response = c["response_s"].as_f64().unwrap();
    assert!((response - 10.0).abs() < 0.1, "{response}");
    assert_eq!(s["task_completed"], true, "{s}");
    assert_eq!(s["collisions"], 0);
    person_stood_until_the_team_rejoined(&frames, c["t_s"].as_f64().unwrap());
    let _ = std::fs::remove_dir_all(&dir);
}
