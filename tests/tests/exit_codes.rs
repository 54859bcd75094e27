//! `tandem run`'s exit code, one test per class of the README's table
//! (`tandem_launcher::exit::ExitCode`): completed, not completed,
//! collision, interrupted, bad input, internal error; and `--version` and
//! `--json` the same on every binary and command.

use std::path::Path;
use std::time::{Duration, Instant};
use tandem_launcher::exit::ExitCode;
use tandem_tests::{bin, heavy, json, run_id, tandem, temp_dir, Proc};

/// `tandem run` of a scenario in lockstep into `dir`, with `extra`
/// arguments.
fn lockstep(dir: &Path, scenario: &[&str], extra: &[&str]) -> std::process::Output {
    let id = run_id("exit");
    let mut args = vec!["run"];
    args.extend_from_slice(scenario);
    args.extend_from_slice(&["--clock", "lockstep", "--quiet", "--no-plots"]);
    args.extend_from_slice(&["--out", dir.to_str().unwrap(), "--run-id", &id]);
    args.extend_from_slice(extra);
    tandem(&args)
}

fn code(out: &std::process::Output) -> Option<i32> {
    out.status.code()
}

fn stderr(out: &std::process::Output) -> String {
    String::from_utf8_lossy(&out.stderr).into_owned()
}

#[test]
fn a_completed_run_without_collision_exits_0_and_json_is_the_summary() {
    let _serial = heavy();
    let dir = temp_dir("exit-ok");
    let out = lockstep(&dir, &["--scenario", "nominal"], &["--json"]);
    assert_eq!(
        code(&out),
        Some(ExitCode::Success.code()),
        "{}",
        stderr(&out)
    );
    // --json: stdout is the summary and nothing else.
    let printed: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    assert_eq!(printed["task_completed"], true);
    assert_eq!(printed["collisions"], 0);
    assert_eq!(printed, json(&dir.join("summary.json")));
}

#[test]
fn a_run_that_ends_before_the_task_is_done_exits_not_completed() {
    let _serial = heavy();
    let dir = temp_dir("exit-short");
    // Five sim seconds of a 49 s walk: the task cannot complete.
    let out = lockstep(&dir, &["--scenario", "nominal"], &["--duration", "5"]);
    assert_eq!(
        code(&out),
        Some(ExitCode::NotCompleted.code()),
        "{}",
        stderr(&out)
    );
    let s = json(&dir.join("summary.json"));
    assert_eq!(s["task_completed"], false);
    assert_eq!(s["collisions"], 0);
}

#[test]
fn a_run_with_a_collision_exits_collision() {
    let _serial = heavy();
    let dir = temp_dir("exit-collision");
    // `nominal` with a disc dropped onto the middle of the bar at 1 s:
    // the team is inside it before it can do anything.
    let nominal = std::fs::read_to_string(
        Path::new(env!("CARGO_MANIFEST_DIR")).join("../scenarios/nominal.toml"),
    )
    .unwrap();
    let scenario = dir.join("dropped-on-the-team.toml");
    std::fs::write(
        &scenario,
        nominal.replace("name = \"nominal\"", "name = \"dropped-on-the-team\"")
            + "\n[[events]]\nkind = \"appear\"\nat_s = 1.0\n\
               obstacle = { shape = \"disc\", center = [2.0, 8.0], radius = 0.6 }\n",
    )
    .unwrap();
    let out = lockstep(
        &dir.join("run"),
        &["--scenario-file", scenario.to_str().unwrap()],
        &["--duration", "4"],
    );
    assert_eq!(
        code(&out),
        Some(ExitCode::Collision.code()),
        "{}",
        stderr(&out)
    );
    let s = json(&dir.join("run/summary.json"));
    assert!(s["collisions"].as_u64().unwrap() > 0, "{s}");
}

#[test]
fn sigint_to_a_realtime_run_exits_interrupted_with_its_partial_summary() {
    let _serial = heavy();
    let dir = temp_dir("exit-int");
    let run = run_id("int");
    let mut p = Proc::spawn(
        "tandem",
        &[
            "run",
            "--scenario",
            "nominal",
            "--clock",
            "realtime",
            "--quiet",
            "--no-plots",
            "--out",
            dir.to_str().unwrap(),
            "--run-id",
            &run,
        ],
    );
    // Interrupt once the run answers on its control socket and the
    // simulation is under way.
    let t0 = Instant::now();
    loop {
        let out = tandem(&["status", "--run-id", &run, "--json"]);
        if out.status.success() {
            let st: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
            if st["frame"].as_u64().unwrap_or(0) > 25 {
                break;
            }
        }
        assert!(
            t0.elapsed() < Duration::from_secs(60),
            "the run never started"
        );
        std::thread::sleep(Duration::from_millis(100));
    }
    p.signal(libc::SIGINT);
    let st = p.wait_secs(60.0).expect("the launcher did not stop");
    assert_eq!(st.code(), Some(ExitCode::Interrupted.code()), "{st:?}");
    let s = json(&dir.join("summary.json"));
    assert_eq!(s["interrupted"], true);
    assert_eq!(s["task_completed"], false);
}

#[test]
fn bad_input_exits_bad_input_and_says_what_is_wrong() {
    let dir = temp_dir("exit-bad");
    let bad = ExitCode::BadInput.code();

    let scenario = dir.join("bad-scenario.toml");
    std::fs::write(&scenario, "name = \"x\"\nduration_s = \"long\"\n").unwrap();
    let out = tandem(&["run", "--scenario-file", scenario.to_str().unwrap()]);
    assert_eq!(code(&out), Some(bad), "{}", stderr(&out));
    assert!(
        stderr(&out).contains("bad-scenario.toml"),
        "{}",
        stderr(&out)
    );

    let config = dir.join("bad-config.toml");
    std::fs::write(&config, "[planner]\nhorizonn = 20\n").unwrap();
    let out = tandem(&["run", "--config", config.to_str().unwrap()]);
    assert_eq!(code(&out), Some(bad), "{}", stderr(&out));
    let out = tandem(&["config", "check", config.to_str().unwrap()]);
    assert_eq!(code(&out), Some(bad), "{}", stderr(&out));

    let out = tandem(&["run", "--scenario", "no-such-scenario"]);
    assert_eq!(code(&out), Some(bad), "{}", stderr(&out));
    let out = tandem(&["run", "--duration", "-3"]);
    assert_eq!(code(&out), Some(bad), "{}", stderr(&out));
    // clap's own usage errors use the same code.
    let out = tandem(&["run", "--rate", "fast"]);
    assert_eq!(code(&out), Some(bad), "{}", stderr(&out));
    let out = tandem(&["soak", "--duration", "10 fortnights"]);
    assert_eq!(code(&out), Some(bad), "{}", stderr(&out));
}

#[test]
fn an_internal_failure_exits_internal() {
    // The output folder cannot be made (a file is in the way): neither
    // the input's fault nor the run's outcome.
    let dir = temp_dir("exit-internal");
    let blocker = dir.join("a-file");
    std::fs::write(&blocker, "").unwrap();
    let out = tandem(&[
        "run",
        "--scenario",
        "nominal",
        "--clock",
        "lockstep",
        "--quiet",
        "--out",
        blocker.join("run").to_str().unwrap(),
    ]);
    assert_eq!(
        code(&out),
        Some(ExitCode::Internal.code()),
        "{}",
        stderr(&out)
    );
    assert!(stderr(&out).contains("ERROR"), "{}", stderr(&out));
}

#[test]
fn every_binary_has_version() {
    for name in [
        "tandem",
        "tandem-hmi",
        "tandem-perception",
        "tandem-prediction",
        "tandem-planner",
        "tandem-supervisor",
        "sim-driver",
        "tandem-trace-diff",
    ] {
        let out = std::process::Command::new(bin(name))
            .arg("--version")
            .output()
            .unwrap();
        let text = String::from_utf8_lossy(&out.stdout);
        assert!(out.status.success(), "{name} --version: {out:?}");
        assert!(
            text.contains(env!("CARGO_PKG_VERSION")),
            "{name} --version printed {text}"
        );
    }
}
