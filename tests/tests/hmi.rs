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
