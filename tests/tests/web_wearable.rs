//! The web wearable (`tandem hmi --web`) as a person uses it: a real run
//! whose scripted person leaves the answer to the wearable, the page in a
//! headless Chromium, a tap on Wait or on the map and Redirect, and the
//! supervisor executing that choice. Then the HTTP answers to bad input,
//! and an answer made on one wearable showing on the other (no run: the
//! test plays the supervisor's side).

mod browser;

use browser::Browser;
use serde_json::{json, Value};
use std::io::{BufRead, BufReader, Read, Write};
use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};
use tandem_pipeline::*;
use tandem_tests::{bin, heavy, json as read_json, ran_to_end, run_id, temp_dir, Proc};

/// A `tandem-hmi --web 0` and the address it serves on.
struct WebHmi {
    url: String,
    addr: String,
    _proc: Proc,
}

impl WebHmi {
    /// `command` is `tandem hmi ...` or `tandem-hmi ...` with `--web 0`;
    /// the wearable prints its address first.
    fn start(program: &str, args: &[&str]) -> WebHmi {
        let mut child = Command::new(bin(program))
            .args(args)
            .stdin(Stdio::null())
            .stdout(Stdio::piped())
            .spawn()
            .unwrap_or_else(|e| panic!("starting {program}: {e}"));
        let stdout = child.stdout.take().unwrap();
        let proc = Proc(child);
        let mut line = String::new();
        BufReader::new(stdout).read_line(&mut line).unwrap();
        let url = line
            .split_whitespace()
            .find(|w| w.starts_with("http://127.0.0.1:"))
            .unwrap_or_else(|| panic!("no address in {line:?}"))
            .to_string();
        let addr = url["http://".len()..].trim_end_matches('/').to_string();
        WebHmi {
            url,
            addr,
            _proc: proc,
        }
    }

    /// One HTTP/1.1 request; the status and the body as JSON (`null` when
    /// it is not JSON).
    fn request(&self, method: &str, path: &str, body: &str) -> (u16, Value) {
        let mut s = std::net::TcpStream::connect(&self.addr).expect("connect");
        write!(
            s,
            "{method} {path} HTTP/1.1\r\nHost: {}\r\nContent-Type: application/json\r\n\
             Content-Length: {}\r\nConnection: close\r\n\r\n{body}",
            self.addr,
            body.len()
        )
        .unwrap();
        let mut reply = String::new();
        s.read_to_string(&mut reply).unwrap();
        let status = reply
            .split_whitespace()
            .nth(1)
            .and_then(|c| c.parse().ok())
            .unwrap_or_else(|| panic!("no status in {reply:?}"));
        let body = reply.split_once("\r\n\r\n").map_or("", |(_, b)| b);
        (status, serde_json::from_str(body).unwrap_or(Value::Null))
    }

    /// Opens `/events` as a browser tab would and returns its first
    /// `view` event's data.
    fn first_event(&self) -> Value {
        let mut s = std::net::TcpStream::connect(&self.addr).expect("connect");
        s.set_read_timeout(Some(Duration::from_secs(10))).unwrap();
        write!(
            s,
            "GET /events HTTP/1.1\r\nHost: {}\r\nAccept: text/event-stream\r\n\r\n",
            self.addr
        )
        .unwrap();
        let mut lines = BufReader::new(s).lines();
        let mut event = String::new();
        loop {
            let line = lines.next().expect("the stream ended").expect("read");
            if let Some(name) = line.strip_prefix("event: ") {
                event = name.to_string();
            }
            if let (Some(data), "view") = (line.strip_prefix("data: "), event.as_str()) {
                return serde_json::from_str(data).unwrap();
            }
        }
    }

    fn post_choice(&self, body: &str) -> (u16, Value) {
        self.request("POST", "/choice", body)
    }

    fn state(&self) -> Value {
        self.request("GET", "/state", "").1
    }

    /// Waits until `/state` satisfies `ok`, at most 20 s.
    fn wait_state(&self, what: &str, ok: impl Fn(&Value) -> bool) -> Value {
        let t0 = Instant::now();
        loop {
            let s = self.state();
            if ok(&s) {
                return s;
            }
            assert!(t0.elapsed() < Duration::from_secs(20), "{what}: {s}");
            std::thread::sleep(Duration::from_millis(50));
        }
    }
}

/// A copy of a built-in scenario whose scripted person never answers, so
/// the choice is the wearable's.
fn silent_person(dir: &Path, scenario: &str) -> PathBuf {
    let text = std::fs::read_to_string(
        Path::new(env!("CARGO_MANIFEST_DIR")).join(format!("../scenarios/{scenario}.toml")),
    )
    .unwrap();
    assert!(
        text.contains("\n[answers]\n"),
        "{scenario} has no [answers]"
    );
    let file = dir.join(format!("{scenario}-silent.toml"));
    std::fs::write(
        &file,
        text.replace("\n[answers]\n", "\n[answers]\nrespond = false\n"),
    )
    .unwrap();
    file
}

/// A realtime run of `scenario` (with a silent person) for `duration_s`,
/// its folder and its run id. The answer timeout is a minute, so the
/// transition the test looks for is the page's choice and never the
/// timeout's default, however slow the machine.
struct Run {
    proc: Proc,
    id: String,
    out: PathBuf,
}

impl Run {
    fn start(dir: &Path, scenario: &str, duration_s: &str) -> Run {
        let file = silent_person(dir, scenario);
        let config = dir.join("config.toml");
        std::fs::write(&config, "[supervisor.protocol]\nanswer_timeout_s = 60.0\n").unwrap();
        let (id, out) = (run_id("web"), dir.join("run"));
        let proc = Proc(
            Command::new(bin("tandem"))
                .args(["run", "--scenario-file", file.to_str().unwrap()])
                .args(["--config", config.to_str().unwrap()])
                .args([
                    "--duration",
                    duration_s,
                    "--quiet",
                    "--no-plots",
                    "--no-record",
                ])
                .args(["--out", out.to_str().unwrap(), "--run-id", &id])
                .stdin(Stdio::null())
                .stdout(Stdio::null())
                .spawn()
                .expect("tandem run"),
        );
        let t0 = Instant::now();
        while registry::find(Some(&id)).is_err() {
            assert!(
                t0.elapsed() < Duration::from_secs(30),
                "the run did not start"
            );
            std::thread::sleep(Duration::from_millis(50));
        }
        Run { proc, id, out }
    }

    /// `tandem hmi --web 0` on this run.
    fn web_hmi(&self) -> WebHmi {
        WebHmi::start("tandem", &["hmi", "--run-id", &self.id, "--web", "0"])
    }

    fn wait_end(mut self) -> PathBuf {
        let st = self.proc.wait_secs(180.0).expect("the run did not end");
        assert!(ran_to_end(&st), "tandem run: {st:?}");
        self.out
    }
}

/// The supervisor's transitions in the run's `protocol.jsonl`.
fn transitions(out: &Path) -> Vec<Value> {
    std::fs::read_to_string(out.join("protocol.jsonl"))
        .expect("protocol.jsonl")
        .lines()
        .map(|l| serde_json::from_str(l).unwrap())
        .filter(|v: &Value| v["record"] == "transition")
        .collect()
}

/// The active supervisor went from awaiting the choice of episode 1 to
/// executing `state` because the person chose it.
fn executed_by_choice(out: &Path, state: &str) -> bool {
    transitions(out).iter().any(|t| {
        t["episode"] == 1
            && t["shadow"] == false
            && t["from"] == "awaiting_choice"
            && t["to"] == state
            && t["cause"] == "choice"
    })
}

/// Waits until the page shows an open alert (at most 90 s: the scenario's
/// alert comes about 16-25 s into the run).
fn wait_for_alert(b: &mut Browser) {
    assert!(
        b.wait_for(
            "document.getElementById('alert').className === 'open' \
             && !document.getElementById('wait').disabled",
            90
        ),
        "the page never showed an open alert: {}",
        b.text("alert")
    );
}

#[test]
fn a_tap_on_wait_is_the_choice_the_supervisor_executes() {
    let _one = heavy();
    let dir = temp_dir("web-wait");
    // fast-human: the team falls behind (D_gap) about 16 s in.
    // Chromium starts before the run, so its start costs the run no CPU.
    let mut page = Browser::start(&dir);
    let run = Run::start(&dir, "fast-human", "24");
    let hmi = run.web_hmi();
    page.navigate(&hmi.url);
    wait_for_alert(&mut page);
    assert!(page
        .text("alert-text")
        .contains("Warning: High-Effort Maneuver Ahead"));
    assert_eq!(
        page.eval("window.wearable.cues"),
        json!(1),
        "one cue for the alert"
    );
    if let Ok(d) = std::env::var("TANDEM_WEARABLE_SCREENSHOT") {
        page.screenshot(Path::new(&d));
    }
    page.click("wait");
    assert!(
        page.wait_for(
            "document.getElementById('answer').textContent.startsWith('Sent: wait')",
            20
        ),
        "the page did not confirm: {} / {}",
        page.text("answer"),
        page.text("error")
    );
    assert!(page.wait_for("document.getElementById('wait').disabled", 10));
    let out = run.wait_end();
    assert!(
        executed_by_choice(&out, "executing_wait"),
        "no wait chosen by the person in {:#?}",
        transitions(&out)
    );
    let summary = read_json(&out.join("summary.json"));
    assert_eq!(summary["alerts"][0]["id"], 1, "{}", summary["alerts"]);
    // The run records the page's answer as the person's, from the wearable.
    let c = &summary["choices"][0];
    assert_eq!(
        (
            c["alert_id"].as_u64(),
            c["choice"].as_str(),
            c["source"].as_str()
        ),
        (Some(1), Some("wait"), Some("wearable")),
        "{}",
        summary["choices"]
    );
    let _ = std::fs::remove_dir_all(&dir);
}

/// Every Track directive's path end the supervisor sent on `run`, read on
/// a thread of its own until `stop`.
fn track_goals(run: &str, stop: Arc<AtomicBool>) -> Arc<Mutex<Vec<[f64; 2]>>> {
    let goals = Arc::new(Mutex::new(Vec::new()));
    let seen = goals.clone();
    let run = run.to_string();
    std::thread::spawn(move || {
        let ctx = RunContext::new(&run).unwrap();
        let node = ctx.node(StageId::Aux, "web-test").unwrap();
        let directives = In::<Directive>::new(&node).unwrap();
        while !stop.load(Ordering::Relaxed) {
            while let Some(d) = directives.receive().unwrap() {
                let d = d.payload();
                if d.mode == MODE_TRACK {
                    let end = d.path[(d.n_path as usize).clamp(1, MAX_PATH) - 1];
                    let mut g = seen.lock().unwrap();
                    if g.last() != Some(&end) {
                        g.push(end);
                    }
                }
            }
            std::thread::sleep(Duration::from_millis(5));
        }
    });
    goals
}

/// A tap on the map where the page draws the point `xy` (metres).
fn tap_map(page: &mut Browser, xy: [f64; 2]) {
    let p = page.eval(&format!(
        "window.wearable.clientPoint({}, {})",
        xy[0], xy[1]
    ));
    page.click_at(p["x"].as_f64().unwrap(), p["y"].as_f64().unwrap());
}

#[test]
fn a_goal_tapped_on_the_map_is_where_the_supervisor_redirects_the_team() {
    let _one = heavy();
    let dir = temp_dir("web-redirect");
    // dropped-obstacle: a box drops between the person and the team at
    // 14 s; the planner stalls (D_prog). The goal: beyond the box.
    let mut page = Browser::start(&dir);
    let run = Run::start(&dir, "dropped-obstacle", "45");
    let stop = Arc::new(AtomicBool::new(false));
    let goals = track_goals(&run.id, stop.clone());
    let hmi = run.web_hmi();
    page.navigate(&hmi.url);
    wait_for_alert(&mut page);
    // A goal just outside the map (in the margin drawn around it): the
    // wearable refuses it, the page says why, the alert stays open.
    tap_map(&mut page, [-0.3, 8.0]);
    page.click("redirect");
    assert!(
        page.wait_for(
            "document.getElementById('error').textContent.includes('Not sent (422)')",
            20
        ),
        "no refusal shown: {}",
        page.text("error")
    );
    assert!(page.text("error").contains("outside the map"));
    assert!(!page
        .eval("document.getElementById('redirect').disabled")
        .as_bool()
        .unwrap());
    let want = [26.0, 8.0];
    tap_map(&mut page, want);
    let tapped = page.eval("window.wearable.goal");
    let tapped = [tapped[0].as_f64().unwrap(), tapped[1].as_f64().unwrap()];
    assert!(
        (tapped[0] - want[0]).hypot(tapped[1] - want[1]) < 0.3,
        "tapped {tapped:?} for {want:?}"
    );
    let label = page.text("redirect");
    assert!(label.starts_with("Redirect to ("), "{label}");
    page.click("redirect");
    assert!(
        page.wait_for(
            "document.getElementById('answer').textContent.startsWith('Sent: redirect to')",
            20
        ),
        "the page did not confirm: {} / {}",
        page.text("answer"),
        page.text("error")
    );
    let out = run.wait_end();
    stop.store(true, Ordering::Relaxed);
    assert!(
        executed_by_choice(&out, "executing_redirect"),
        "no redirect chosen by the person in {:#?}",
        transitions(&out)
    );
    let goals = goals.lock().unwrap().clone();
    assert!(
        goals
            .iter()
            .any(|g| (g[0] - tapped[0]).hypot(g[1] - tapped[1]) < 0.5),
        "no Track directive to {tapped:?}: {goals:?}"
    );
    let _ = std::fs::remove_dir_all(&dir);
}

/// The test's side of the supervisor: an alert and the directive that
/// goes with it, and choices as another wearable would send them.
struct Supervisor {
    alerts: Out<Alert>,
    directives: Out<Directive>,
    choices_out: Out<HumanChoice>,
    choices: In<HumanChoice>,
}

impl Supervisor {
    fn open(node: &StageNode) -> Self {
        Self {
            alerts: Out::new(node).unwrap(),
            directives: Out::new(node).unwrap(),
            choices_out: Out::new(node).unwrap(),
            choices: In::new(node).unwrap(),
        }
    }

    fn directive(&self, state: u32, episode: u32) {
        self.directives
            .publish(|d| {
                d.header = Header {
                    seq: 100,
                    t_sim: 2.0,
                    t_origin_ns: monotonic_ns(),
                    ..Header::default()
                };
                d.mode = MODE_FOLLOW;
                d.n_path = 0;
                d.state = state;
                d.episode = episode;
            })
            .unwrap();
    }

    /// Alert `id` and the supervisor awaiting its answer.
    fn raise(&self, id: u64) {
        self.alerts
            .publish(|a| {
                a.header = Header {
                    t_sim: 2.0,
                    ..Header::default()
                };
                a.id = id;
                a.trigger = TRIGGER_D_COST;
                a.choices = 0b111;
                a.set_text("Warning: High-Effort Maneuver Ahead");
            })
            .unwrap();
        self.directive(STATE_AWAITING_CHOICE, id as u32);
    }

    fn received(&self) -> Vec<HumanChoice> {
        let mut v = Vec::new();
        while let Some(c) = self.choices.receive().unwrap() {
            v.push(*c.payload());
        }
        v
    }
}

/// 40 × 16 m with a disc of radius 1 m at (10, 8).
fn test_map(dir: &Path) -> PathBuf {
    let map = dir.join("map.toml");
    std::fs::write(
        &map,
        "min = [0.0, 0.0]\nmax = [40.0, 16.0]\n\
         obstacles = [{ shape = \"disc\", center = [10.0, 8.0], radius = 1.0 }]\n",
    )
    .unwrap();
    map
}

fn wearable_without_a_run(dir: &Path, run: &str) -> WebHmi {
    let map = test_map(dir);
    WebHmi::start(
        "tandem-hmi",
        &[
            "--run-id",
            run,
            "--web",
            "0",
            "--map",
            map.to_str().unwrap(),
        ],
    )
}

fn error_of(reply: &(u16, Value)) -> (u16, &str) {
    (
        reply.0,
        reply.1["error"].as_str().unwrap_or("(no error field)"),
    )
}

#[test]
fn bad_choices_get_a_4xx_and_never_reach_the_run() {
    let dir = temp_dir("web-bad");
    let run = run_id("web-bad");
    let hmi = wearable_without_a_run(&dir, &run);
    let ctx = RunContext::new(&run).unwrap();
    let node = ctx.node(StageId::Aux, "test").unwrap();
    let sup = Supervisor::open(&node);
    let wait = r#"{"alert_id": 1, "choice": "wait"}"#;
    assert_eq!(error_of(&hmi.post_choice(wait)), (409, "no_alert"));

    sup.directive(STATE_FOLLOWING, 0);
    sup.raise(1);
    hmi.wait_state("the alert", |s| s["alert"]["id"] == 1);
    let cases = [
        ("{\"alert_id\": 1, \"choice\": ", 400, "malformed"),
        (r#"{"alert_id": 1, "choice": "jump"}"#, 400, "malformed"),
        (r#"[1, "wait"]"#, 400, "malformed"),
        (r#"{"alert_id": 2, "choice": "wait"}"#, 409, "wrong_alert"),
        (
            r#"{"alert_id": 1, "choice": "redirect"}"#,
            422,
            "missing_goal",
        ),
        (
            r#"{"alert_id": 1, "choice": "redirect", "goal": [45.0, 8.0]}"#,
            422,
            "goal_outside_map",
        ),
        (
            r#"{"alert_id": 1, "choice": "redirect", "goal": [10.3, 8.2]}"#,
            422,
            "goal_in_obstacle",
        ),
    ];
    for (body, status, error) in cases {
        let reply = hmi.post_choice(body);
        assert_eq!(error_of(&reply), (status, error), "{body}: {}", reply.1);
        assert!(!reply.1["message"].as_str().unwrap_or("").is_empty());
    }
    assert_eq!(hmi.request("GET", "/choice", "").0, 405);
    std::thread::sleep(Duration::from_millis(100));
    assert!(sup.received().is_empty(), "a refused choice went out");
    assert_eq!(hmi.state()["can_answer"], true, "the alert is still open");

    let ok = hmi.post_choice(r#"{"alert_id": 1, "choice": "redirect", "goal": [26.0, 8.0]}"#);
    assert_eq!(ok.0, 200, "{}", ok.1);
    assert_eq!(ok.1["message"], "Sent: redirect to (26.0, 8.0).");
    let t0 = Instant::now();
    let sent = loop {
        if let Some(c) = sup.received().pop() {
            break c;
        }
        assert!(t0.elapsed() < Duration::from_secs(10), "no HumanChoice");
        std::thread::sleep(Duration::from_millis(10));
    };
    assert_eq!((sent.alert_id, sent.choice), (1, CHOICE_REDIRECT));
    assert_eq!(sent.goal, [26.0, 8.0]);
    assert_eq!(sent.header.publisher, StageId::Hmi as u32);
    assert_eq!(error_of(&hmi.post_choice(wait)), (409, "already_answered"));
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn an_answer_from_another_wearable_closes_the_choice_on_this_one() {
    let dir = temp_dir("web-other");
    let run = run_id("web-other");
    let hmi = wearable_without_a_run(&dir, &run);
    let ctx = RunContext::new(&run).unwrap();
    let node = ctx.node(StageId::Aux, "test").unwrap();
    let sup = Supervisor::open(&node);
    sup.directive(STATE_FOLLOWING, 0);
    sup.raise(1);
    hmi.wait_state("the alert", |s| s["can_answer"] == true);
    // Another wearable (another tandem-hmi) answers first.
    sup.choices_out
        .publish(|c| {
            *c = HumanChoice {
                header: Header {
                    t_origin_ns: monotonic_ns(),
                    publisher: StageId::Hmi as u32,
                    ..Header::default()
                },
                alert_id: 1,
                choice: CHOICE_WAIT,
                ..HumanChoice::default()
            };
        })
        .unwrap();
    let s = hmi.wait_state("the other answer", |s| s["answer"].is_object());
    assert_eq!(s["answer"]["source"], "other_wearable");
    assert_eq!(
        s["answer"]["text"],
        "Answered: wait (from another wearable)."
    );
    assert_eq!(s["can_answer"], false);
    // Two tabs get the same view.
    for tab in [hmi.first_event(), hmi.first_event()] {
        assert_eq!(tab["answer"], s["answer"], "{tab}");
    }
    let late = hmi.post_choice(r#"{"alert_id": 1, "choice": "role_reversal"}"#);
    assert_eq!(error_of(&late), (409, "already_answered"));
    // The next episode is open again.
    sup.directive(STATE_FOLLOWING, 1);
    sup.raise(2);
    hmi.wait_state("the second alert", |s| {
        s["alert"]["id"] == 2 && s["can_answer"] == true && s["answer"].is_null()
    });
    let _ = std::fs::remove_dir_all(&dir);
}

/// A `tandem-hmi` in a tmux session (the terminal wearable), killed on drop.
struct Terminal(String);

impl Terminal {
    fn start(run: &str) -> Terminal {
        let session = format!("tandem-{run}");
        let cmd = format!("{} --run-id {run}", bin("tandem-hmi").display());
        let ok = Command::new("tmux")
            .args([
                "new-session",
                "-d",
                "-s",
                &session,
                "-x",
                "120",
                "-y",
                "40",
                &cmd,
            ])
            .status()
            .expect("tmux is required for this test (apt-get install tmux)");
        assert!(ok.success(), "tmux new-session failed");
        Terminal(session)
    }

    fn screen(&self) -> String {
        let out = Command::new("tmux")
            .args(["capture-pane", "-p", "-t", &self.0])
            .output()
            .expect("tmux");
        String::from_utf8_lossy(&out.stdout).to_string()
    }

    fn wait_for(&self, text: &str) {
        let t0 = Instant::now();
        while !self.screen().contains(text) {
            assert!(
                t0.elapsed() < Duration::from_secs(20),
                "the terminal never showed {text:?}:\n{}",
                self.screen()
            );
            std::thread::sleep(Duration::from_millis(50));
        }
    }
}

impl Drop for Terminal {
    fn drop(&mut self) {
        let _ = Command::new("tmux")
            .args(["kill-session", "-t", &self.0])
            .status();
    }
}

#[test]
fn an_answer_on_the_page_shows_on_the_terminal_wearable_too() {
    let dir = temp_dir("web-both");
    let run = run_id("web-both");
    let hmi = wearable_without_a_run(&dir, &run);
    let terminal = Terminal::start(&run);
    terminal.wait_for("waiting for the team");
    let ctx = RunContext::new(&run).unwrap();
    let node = ctx.node(StageId::Aux, "test").unwrap();
    let sup = Supervisor::open(&node);
    sup.directive(STATE_FOLLOWING, 0);
    sup.raise(1);
    terminal.wait_for("Warning: High-Effort Maneuver Ahead");
    hmi.wait_state("the alert", |s| s["can_answer"] == true);
    let ok = hmi.post_choice(r#"{"alert_id": 1, "choice": "wait"}"#);
    assert_eq!(ok.0, 200, "{}", ok.1);
    terminal.wait_for("Answered: wait (from another wearable).");
    let s = hmi.state();
    assert_eq!(s["answer"]["source"], "this_wearable", "{s}");
    let _ = std::fs::remove_dir_all(&dir);
}
