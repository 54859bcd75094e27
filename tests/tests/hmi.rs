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
    let frames = Out::<SensorFrame>::new(&node).unwrap();
    let fixes = Out::<HumanFix>::new(&node).unwrap();
    let status = Out::<PlannerStatus>::new(&node).unwrap();
    let directives = In::<Directive>::new(&node).unwrap();
    let choices = In::<HumanChoice>::new(&node).unwrap();
    std::thread::sleep(Duration::from_millis(300));

    let mut k = 0u64;
    let mut sent_key = false;
    let mut saw_alert_on_screen = false;
    let mut choice_seen = None;
    let mut waited = false;
    let t0 = Instant::now();
    while t0.elapsed() < Duration::from_secs(40) && !waited {
        let header = Header {
            seq: k,
            t_sim: k as f64 * 0.02,
            t_origin_ns: monotonic_ns(),
            ..Header::default()
        };
        frames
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
        fixes
            .publish(|x| {
                x.header = header;
                x.status = FIX_OK;
                x.position = [2.5, 0.0];
                x.velocity = [0.0, 0.0];
                x.cov = [0.01, 0.0, 0.01];
            })
            .unwrap();
        // The planner keeps failing: evidence for D_cost.
        status
            .publish(|s| {
                *s = PlannerStatus {
                    header,
                    failure: 1,
                    cost_total: 1e4,
                    ..PlannerStatus::default()
                };
            })
            .unwrap();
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
        while let Some(c) = choices.receive().unwrap() {
            choice_seen = Some(*c.payload());
        }
        while let Some(d) = directives.receive().unwrap() {
            let d = d.payload();
            let end = d.path[(d.n_path as usize).clamp(1, MAX_PATH) - 1];
            // Only the person's redirect makes a Track directive (a timeout
            // would give Wait).
            if d.mode == MODE_TRACK && (end[0] - 6.0).abs() < 1e-6 && end[1].abs() < 1e-6 {
                waited = true;
            }
        }
    }
    assert!(
        saw_alert_on_screen,
        "the wearable never showed the alert:\n{}",
        tmux.screen()
    );
    let c = choice_seen.expect("no HumanChoice was sent after the key press");
    assert_eq!(c.choice, CHOICE_REDIRECT);
    assert_eq!(c.goal, [6.0, 0.0]);
    assert_eq!(c.alert_id, 1, "the choice answers the first episode");
    assert!(
        waited,
        "the supervisor did not track the redirect goal after the choice"
    );
}
