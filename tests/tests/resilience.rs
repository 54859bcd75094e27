//! Swaps, crashes and stalls during realtime runs: the robots never drive
//! on stale commands and the pipeline keeps going (issue 6).

use std::path::{Path, PathBuf};
use std::process::Command;
use std::time::{Duration, Instant};
use tandem_launcher::contract::{EventKind, LaunchEvent, RunStatus};
use tandem_pipeline::{SupervisorState, STATE_EXECUTING_WAIT, STATE_FOLLOWING};
use tandem_supervisor::ProtocolRecord;
use tandem_tests::{bin, heavy, interrupted, json, ran_to_end, run_id, tandem, temp_dir, Proc};

/// Starts a realtime run and waits until every stage is cycling.
fn start_run(tag: &str, scenario: &str, duration: &str) -> (Proc, String, PathBuf) {
    let run = run_id(tag);
    let dir = temp_dir(tag);
    let p = Proc::spawn(
        "tandem",
        &[
            "run",
            "--scenario",
            scenario,
            "--clock",
            "realtime",
            "--duration",
            duration,
            "--quiet",
            "--no-plots",
            "--out",
            dir.to_str().unwrap(),
            "--run-id",
            &run,
        ],
    );
    let t0 = Instant::now();
    loop {
        std::thread::sleep(Duration::from_millis(200));
        let out = tandem(&["status", "--run-id", &run, "--json"]);
        if out.status.success() {
            let v: RunStatus = serde_json::from_slice(&out.stdout).unwrap();
            if v.stages.iter().all(|s| s.cycles > 25) {
                break;
            }
        }
        assert!(
            t0.elapsed() < Duration::from_secs(30),
            "run did not come up"
        );
    }
    (p, run, dir)
}

fn status(run: &str) -> RunStatus {
    let out = tandem(&["status", "--run-id", run, "--json"]);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    serde_json::from_slice(&out.stdout).expect("a RunStatus")
}

fn stage_pid(run: &str, stage: &str) -> i32 {
    let st = status(run);
    let s = st.stages.iter().find(|s| s.stage == stage).unwrap();
    s.pid.unwrap_or_else(|| panic!("{stage} is down")) as i32
}

/// Stops a run early (like Ctrl-C) and waits for its summary.
/// A finished run's summary and trace frames.
fn outputs(dir: &Path) -> (serde_json::Value, Vec<serde_json::Value>) {
    let summary = json(&dir.join("summary.json"));
    let frames = json(&dir.join("trace.json"))["frames"]
        .as_array()
        .unwrap()
        .clone();
    (summary, frames)
}

fn finish(mut p: Proc, dir: &Path) -> (serde_json::Value, Vec<serde_json::Value>) {
    p.signal(libc::SIGINT);
    let st = p.wait_secs(60.0).expect("launcher did not stop");
    if !interrupted(&st) {
        // Say why: a collision (exit 4) names its kinds and counts here.
        let why = std::fs::read(dir.join("summary.json"))
            .ok()
            .and_then(|b| serde_json::from_slice::<serde_json::Value>(&b).ok())
            .map(|s| {
                format!(
                    "collisions {}, contact frames (robot-obstacle, object-obstacle, team-person, \
                     robot-robot) {}, team-person split {}, min footprint clearance {} m, \
                     planner {}",
                    s["collisions"],
                    s["contact_frames"],
                    s["person_contact_frames"],
                    s["min_footprint_clearance_m"],
                    s["planner"]
                )
            })
            .unwrap_or_else(|| "no summary".into());
        panic!("launcher exited with {st:?}: {why}");
    }
    outputs(dir)
}

/// The launcher's events about `stage` for which `kind` holds.
fn events(
    summary: &serde_json::Value,
    stage: &str,
    kind: impl Fn(&EventKind) -> bool,
) -> Vec<LaunchEvent> {
    let all: Vec<LaunchEvent> =
        serde_json::from_value(summary["events"].clone()).expect("typed launcher events");
    all.into_iter()
        .filter(|e| e.stage == stage && kind(&e.kind))
        .collect()
}

fn shadow_started(k: &EventKind) -> bool {
    matches!(k, EventKind::ShadowStarted { .. })
}
fn swapped(k: &EventKind) -> bool {
    matches!(k, EventKind::Swapped { .. })
}
fn died(k: &EventKind) -> bool {
    matches!(k, EventKind::Died { .. })
}
fn restarted(k: &EventKind) -> bool {
    matches!(k, EventKind::Restarted { .. })
}

#[test]
fn every_stage_swapped_twenty_times_hands_over_without_a_jump() {
    let _serial = heavy();
    let (p, run, dir) = start_run("swap", "perception", "300");
    let stages = ["perception", "prediction", "planner", "supervisor"];
    swap_twenty_times_each(&run, &stages);
    let (summary, frames) = finish(p, &dir);
    let windows = swap_windows(&summary, &stages);
    let takeovers: Vec<f64> = stages
        .iter()
        .flat_map(|s| events(&summary, s, swapped))
        .filter_map(|e| match e.kind {
            EventKind::Swapped { takeover_frame, .. } => Some(takeover_frame as f64 * 0.02),
            _ => None,
        })
        .collect();
    assert_eq!(takeovers.len(), 80);
    let handover = assert_no_command_jump_in_swap_windows(&windows, &frames);
    let SwapWindowStats {
        checked,
        failure_pairs,
        late_in_windows,
        max_latency_us,
    } = handover;
    assert!(
        checked > 80 * 20,
        "only {checked} frame pairs inside swap windows"
    );
    eprintln!("frame pairs left out of the jump check (planner failure): {failure_pairs}");
    let mut durations: Vec<f64> = stages
        .iter()
        .flat_map(|s| events(&summary, s, swapped))
        .filter_map(|e| match e.kind {
            EventKind::Swapped { total_s, .. } => Some(total_s),
            _ => None,
        })
        .collect();
    durations.sort_by(f64::total_cmp);
    eprintln!(
        "swap windows: {checked} frames, {late_in_windows} late, max sensor→command latency {max_latency_us:.0} µs; \
         swap duration p50 {:.3} s, max {:.3} s; whole run: {} late, {} stale of {} frames",
        tandem_map::stats::percentile_sorted(&durations, 0.5),
        tandem_map::stats::percentile_sorted(&durations, 1.0),
        summary["command_late"],
        summary["command_stale"],
        summary["cycles"]
    );
    assert!(
        max_latency_us > 0.0,
        "the trace carries no command latencies"
    );
    assert_no_late_command_outside_machine_stalls(&summary, &frames);
}

/// `tandem swap` of each stage twenty times, one stage after the other.
fn swap_twenty_times_each(run: &str, stages: &[&str]) {
    for stage in stages {
        for i in 0..20 {
            let out = tandem(&["swap", stage, "--run-id", run]);
            assert!(
                out.status.success(),
                "swap {i} of {stage} failed: {}",
                String::from_utf8_lossy(&out.stderr)
            );
        }
    }
}

/// Each swap's window, `(stage, t0, t1)`: from starting the replacement to
/// the old one's exit, widened by 0.1 s before and 0.3 s after.
fn swap_windows<'a>(summary: &serde_json::Value, stages: &[&'a str]) -> Vec<(&'a str, f64, f64)> {
    let mut windows = Vec::new();
    for &stage in stages {
        let starts = events(summary, stage, shadow_started);
        let ends = events(summary, stage, swapped);
        assert_eq!(starts.len(), 20, "{stage}: {} swaps started", starts.len());
        assert_eq!(ends.len(), 20, "{stage}: {} swaps finished", ends.len());
        for (a, b) in starts.iter().zip(ends.iter()) {
            windows.push((stage, a.t_sim - 0.1, b.t_sim + 0.3));
        }
    }
    windows
}

/// What the swap windows' frames showed besides the jump check.
struct SwapWindowStats {
    /// Consecutive frame pairs checked for a jump.
    checked: usize,
    /// Pairs left out because the planner had failed in one of them.
    failure_pairs: usize,
    /// Frames whose command was not fresh.
    late_in_windows: usize,
    max_latency_us: f64,
}

/// Inside every swap window, consecutive commands differ by no more than
/// the planner's bound allows (pairs with a planner failure left out and
/// counted).
fn assert_no_command_jump_in_swap_windows(
    windows: &[(&str, f64, f64)],
    frames: &[serde_json::Value],
) -> SwapWindowStats {
    // The planner bounds |u0 - v| by a_max * dt_mpc (0.1 m/s) against the
    // measured velocity v, which itself moves at most a_max * dt_frame
    // (0.02 m/s) per frame: consecutive commands differ by at most
    // 2 * 0.1 + 0.02 m/s unless something jumps.
    let max_step = 0.22 + 1e-3;
    // A planner that cannot solve brakes (or drives its recovery plan):
    // the documented failure path, ramped by the robots at `a_max`, not a
    // handover artifact (the perception walk's first hairpin, at 37 s, can
    // make the planner fail while swaps go on; its failures flicker, so
    // whether one falls next to a takeover is chance). Such frames are left
    // out of the jump check and counted.
    let planner_failed =
        |f: &serde_json::Value| f["planner_flags"].as_u64().is_some_and(|x| x & 3 != 0);
    let mut failure_pairs = 0;
    let mut checked = 0;
    let mut late_in_windows = 0;
    let mut max_latency_us = 0.0f64;
    for (stage, t0, t1) in windows {
        let in_window: Vec<&serde_json::Value> = frames
            .iter()
            .filter(|f| {
                let t = f["t"].as_f64().unwrap();
                t >= *t0 && t <= *t1
            })
            .collect();
        assert!(!in_window.is_empty());
        for f in &in_window {
            if let Some(l) = f["command_latency_us"].as_f64() {
                max_latency_us = max_latency_us.max(l);
            }
        }
        for w in in_window.windows(2) {
            if w[0]["command_age"] != 0 {
                late_in_windows += 1;
            }
            if planner_failed(w[0]) || planner_failed(w[1]) {
                failure_pairs += 1;
                continue;
            }
            let (a, b) = (
                w[0]["command"].as_array().unwrap(),
                w[1]["command"].as_array().unwrap(),
            );
            for (u, v) in a.iter().zip(b) {
                let d = (u[0].as_f64().unwrap() - v[0].as_f64().unwrap())
                    .hypot(u[1].as_f64().unwrap() - v[1].as_f64().unwrap());
                assert!(
                    d <= max_step,
                    "{stage} swap: command jumped by {d} m/s at t = {}",
                    w[1]["t"]
                );
            }
            checked += 1;
        }
    }
    SwapWindowStats {
        checked,
        failure_pairs,
        late_in_windows,
        max_latency_us,
    }
}

/// Zero missed command deadlines, except where the machine itself
/// stopped: this VM halts both vCPUs for 10-26 ms now and then, even
/// idle, which no process inside meets a 20 ms deadline through. The
/// sim-driver's stall probe (SCHED_FIFO threads above every stage, one
/// per CPU) marks a late frame whose period overlapped such a stall of
/// at least a quarter period; every other late frame is the pipeline's
/// and fails the test.
fn assert_no_late_command_outside_machine_stalls(
    summary: &serde_json::Value,
    frames: &[serde_json::Value],
) {
    // From the first command on, every frame's command is counted.
    let started = frames
        .iter()
        .position(|f| !f["command_age"].is_null())
        .expect("no command arrived");
    let late: Vec<(f64, Option<f64>)> = frames[started..]
        .iter()
        .filter(|f| f["command_age"] != 0)
        .map(|f| (f["t"].as_f64().unwrap(), f["machine_stall_ms"].as_f64()))
        .collect();
    eprintln!("late frames (t, machine stall ms): {late:?}");
    eprintln!("machine stalls: {}", summary["machine_stalls"]);
    assert_eq!(
        summary["command_late"].as_u64(),
        Some(late.len() as u64),
        "the summary and the trace disagree on late commands"
    );
    if summary["machine_stalls"].is_null() {
        // Without SCHED_FIFO (no CAP_SYS_NICE) neither the stages nor the
        // probe are realtime, and lateness measures the other load: the
        // main check cannot be made. CI runs as root, where it can; a
        // developer without the capability opts out explicitly.
        assert!(
            std::env::var_os("TANDEM_TEST_NO_RT").is_some(),
            "SCHED_FIFO was refused, so late commands cannot be judged: run as root or with \
             CAP_SYS_NICE, or set TANDEM_TEST_NO_RT=1 to accept a run without this check"
        );
        eprintln!(
            "not realtime (SCHED_FIFO refused, TANDEM_TEST_NO_RT set): late commands not judged"
        );
    } else {
        let ours: Vec<f64> = late
            .iter()
            .filter(|(_, stall)| stall.is_none())
            .map(|(t, _)| *t)
            .collect();
        assert!(
            ours.is_empty(),
            "{} command(s) missed their deadline without a machine stall, at t = {ours:?}",
            ours.len()
        );
        // A frame the command seq skipped is a late frame too: so the seq
        // has no gap outside machine stalls either.
        let gaps = summary["command_seq_gaps"].as_u64().unwrap();
        let in_stalls = summary["command_late_in_machine_stall"].as_u64().unwrap();
        eprintln!("command seq gaps: {gaps}");
        assert!(
            gaps <= in_stalls,
            "{gaps} seq gaps, {in_stalls} late frames in stalls"
        );
    }
}

#[test]
fn a_killed_stage_stops_the_robots_is_restarted_and_the_task_completes() {
    let _serial = heavy();
    let (p, run, dir) = start_run("kill", "nominal", "150");
    let mut kills = Vec::new();
    for stage in ["perception", "prediction", "planner", "supervisor"] {
        let pid = stage_pid(&run, stage);
        let t = status(&run).t_sim;
        unsafe { libc::kill(pid, libc::SIGKILL) };
        kills.push((stage, t));
        std::thread::sleep(Duration::from_secs(3));
    }
    let st = {
        let mut p = p;
        let s = p.wait_secs(200.0).expect("run did not end");
        drop(p);
        s
    };
    assert!(ran_to_end(&st), "launcher exited with {st:?}");
    let summary = json(&dir.join("summary.json"));
    let frames = json(&dir.join("trace.json"))["frames"]
        .as_array()
        .unwrap()
        .clone();
    assert_eq!(
        summary["task_completed"], true,
        "task not completed after the kills"
    );
    for (stage, _) in &kills {
        let died = events(&summary, stage, died);
        let back = events(&summary, stage, restarted);
        assert_eq!(died.len(), 1, "{stage}: death not seen");
        assert_eq!(back.len(), 1, "{stage}: not restarted");
        let t_died = died[0].t_sim;
        // Valid commands again within 1 s of the death.
        let fresh_again = frames.iter().any(|f| {
            let t = f["t"].as_f64().unwrap();
            t > t_died + 0.1 && t < t_died + 1.0 && f["command_age"] == 0
        });
        if *stage != "supervisor" {
            assert!(
                fresh_again,
                "{stage}: commands not valid again within 1 s of t = {t_died}"
            );
            // While the stage was down the robots never drove on a stale
            // command: every frame either had a fresh-enough command or braked.
            for f in frames.iter().filter(|f| {
                let t = f["t"].as_f64().unwrap();
                t >= t_died && t < t_died + 1.0
            }) {
                let age = f["command_age"].as_u64();
                assert!(
                    age.is_none_or(|a| a < 2),
                    "{stage}: applied a command {age:?} frames old"
                );
            }
        }
    }
}

#[test]
fn a_stalled_planner_stops_the_robots_and_is_restarted() {
    let _serial = heavy();
    let (p, run, dir) = start_run("stall", "nominal", "150");
    std::thread::sleep(Duration::from_secs(4));
    let pid = stage_pid(&run, "planner");
    unsafe { libc::kill(pid, libc::SIGSTOP) };
    std::thread::sleep(Duration::from_secs(2));
    unsafe { libc::kill(pid, libc::SIGCONT) };
    std::thread::sleep(Duration::from_secs(3));
    let (summary, frames) = finish(p, &dir);
    let stalled = events(&summary, "planner", |k| {
        matches!(k, EventKind::Stalled { .. })
    });
    assert_eq!(
        stalled.len(),
        1,
        "stall not reported: {:?}",
        summary["events"]
    );
    assert_eq!(events(&summary, "planner", restarted).len(), 1);
    let t_stall = stalled[0].t_sim;
    // Frames during the stall: no command (braking) once the last one aged.
    let braked = frames.iter().filter(|f| {
        let t = f["t"].as_f64().unwrap();
        t > t_stall - 1.0 && t < t_stall && f["command_age"].is_null()
    });
    assert!(
        braked.count() > 20,
        "the robots did not brake during the stall"
    );
    let moving_after = frames
        .iter()
        .any(|f| f["t"].as_f64().unwrap() > t_stall + 1.0 && f["command_age"] == 0);
    assert!(moving_after, "commands did not resume after the restart");
}

#[test]
fn a_run_after_a_crashed_run_cleans_its_leftovers_and_says_so() {
    let _serial = heavy();
    let crashed = run_id("crashed");
    let dir = temp_dir("crashed");
    let mut child = spawn_in_own_process_group(&crashed, &dir);
    let t0 = Instant::now();
    while !tandem(&["status", "--run-id", &crashed, "--json"])
        .status
        .success()
    {
        assert!(
            t0.elapsed() < Duration::from_secs(30),
            "run did not come up"
        );
        std::thread::sleep(Duration::from_millis(200));
    }
    std::thread::sleep(Duration::from_secs(1));
    unsafe { libc::kill(-(child.id() as i32), libc::SIGKILL) };
    let _ = child.wait();
    let prefix = format!("tandem_{crashed}_");
    assert!(
        shm_files_with_prefix(&prefix) > 0,
        "kill -9 of the whole run left nothing behind to clean"
    );
    let out = short_lockstep_run(&temp_dir("after-crash"));
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(ran_to_end(&out.status), "{err}");
    assert!(
        err.contains(&format!(
            "cleaned stale resources of crashed run '{crashed}'"
        )),
        "no message about the cleanup: {err}"
    );
    assert_eq!(
        shm_files_with_prefix(&prefix),
        0,
        "shared-memory files of the crashed run remain"
    );
}

/// A 60 s realtime run `run` in its own process group, so it can die at
/// once.
fn spawn_in_own_process_group(run: &str, dir: &Path) -> std::process::Child {
    use std::os::unix::process::CommandExt;
    Command::new(bin("tandem"))
        .args([
            "run",
            "--scenario",
            "nominal",
            "--clock",
            "realtime",
            "--duration",
            "60",
            "--quiet",
            "--no-plots",
            "--out",
            dir.to_str().unwrap(),
            "--run-id",
            run,
        ])
        .process_group(0)
        .stderr(std::process::Stdio::null())
        .spawn()
        .unwrap()
}

/// How many files in `/dev/shm` start with `prefix`.
fn shm_files_with_prefix(prefix: &str) -> usize {
    std::fs::read_dir("/dev/shm")
        .unwrap()
        .flatten()
        .filter(|e| e.file_name().to_string_lossy().starts_with(prefix))
        .count()
}

/// A 3 s lockstep run of the nominal scenario into `dir`, to its end.
fn short_lockstep_run(dir: &Path) -> std::process::Output {
    tandem(&[
        "run",
        "--scenario",
        "nominal",
        "--clock",
        "lockstep",
        "--duration",
        "3",
        "--quiet",
        "--no-plots",
        "--out",
        dir.to_str().unwrap(),
        "--run-id",
        &run_id("after"),
    ])
}

/// How the supervisor is replaced in the middle of an episode.
#[derive(Clone, Copy, PartialEq, Debug)]
enum Replace {
    /// `tandem swap supervisor`: the shadow adopts the active process's
    /// state from its `Directive`s.
    Swap,
    /// `kill -9`: the launcher restarts it, and the new process continues
    /// from the last protocol state the old one stored.
    Kill,
}

/// The supervisor swapped while it executes a wait (fast-human: `D_gap`
/// at about 16 s, the person answers wait, the team rejoins at about
/// 28 s): the replacement adopts the episode, so there is one alert for
/// it, the wait goes on across the swap, and it ends with "team rejoined".
#[test]
fn a_supervisor_swapped_during_a_wait_continues_the_episode() {
    supervisor_replaced_during_a_wait(Replace::Swap);
}

/// The same with the supervisor killed (-9) during the wait: restarted by
/// the launcher, it continues the episode instead of starting over.
#[test]
fn a_supervisor_killed_during_a_wait_continues_the_episode_after_its_restart() {
    supervisor_replaced_during_a_wait(Replace::Kill);
}

fn supervisor_replaced_during_a_wait(how: Replace) {
    let _serial = heavy();
    let tag = if how == Replace::Swap {
        "swap-wait"
    } else {
        "kill-wait"
    };
    let (p, run, dir) = start_run(tag, "fast-human", "150");
    let t_swap = wait_until_the_team_waits(&run);
    replace_supervisor(how, &run);
    let after = status(&run);
    let st = wait_for_the_end(p);
    assert!(ran_to_end(&st), "launcher exited with {st:?}");
    let (summary, frames) = outputs(&dir);
    let records = protocol_records(&dir);
    let transitions = transitions(&records);
    let active: Vec<_> = transitions.iter().filter(|t| !t.1).collect();
    let replaced = events(
        &summary,
        "supervisor",
        if how == Replace::Swap {
            swapped
        } else {
            restarted
        },
    );
    assert_eq!(replaced.len(), 1, "{:?}", summary["events"]);
    let t_swapped = replaced[0].t_sim;
    let (t_wait, t_end) = assert_the_wait_spans_the_replacement(&frames, t_swap, t_swapped);
    let alerts = assert_one_alert_and_one_choice_in_the_episode(&summary, &active, t_end);
    let t_rejoined = assert_the_replacement_took_the_wait_over_and_ended_it(
        how,
        &records,
        &transitions,
        &active,
        t_swapped,
        t_end,
    );
    assert_eq!(summary["task_completed"], true, "task not completed");
    eprintln!(
        "{how:?} at {t_swap:.2} s (status after: {} at {:.2} s), replaced at {t_swapped:.2} s; \
         wait {t_wait:.2}..{t_end:.2} s; alerts {}; rejoined at {t_rejoined:.2} s; completed at {} s",
        after.supervisor_state.name(),
        after.t_sim,
        alerts,
        summary["completion_time_s"]
    );
}

/// Polls the run until the team has been waiting for a while (executing a
/// wait at 20 s or later); returns that time.
fn wait_until_the_team_waits(run: &str) -> f64 {
    let t0 = Instant::now();
    loop {
        let v = status(run);
        let (t, state) = (v.t_sim, v.supervisor_state);
        if state == SupervisorState::ExecutingWait && t >= 20.0 {
            break t;
        }
        assert!(
            t < 27.0 || state != SupervisorState::Following,
            "no wait to swap in: {state:?} at t = {t}"
        );
        assert!(t0.elapsed() < Duration::from_secs(90), "run too slow");
        std::thread::sleep(Duration::from_millis(100));
    }
}

fn replace_supervisor(how: Replace, run: &str) {
    match how {
        Replace::Swap => {
            let out = tandem(&["swap", "supervisor", "--run-id", run]);
            assert!(
                out.status.success(),
                "swap failed: {}",
                String::from_utf8_lossy(&out.stderr)
            );
        }
        Replace::Kill => {
            let pid = stage_pid(run, "supervisor");
            unsafe { libc::kill(pid, libc::SIGKILL) };
            std::thread::sleep(Duration::from_secs(1));
        }
    }
}

/// Waits (at most 200 s) for a run to end by itself.
fn wait_for_the_end(mut p: Proc) -> std::process::ExitStatus {
    p.wait_secs(200.0).expect("run did not end")
}

/// What every supervisor process of the run recorded of the protocol.
fn protocol_records(dir: &Path) -> Vec<ProtocolRecord> {
    std::fs::read_to_string(dir.join("protocol.jsonl"))
        .expect("protocol.jsonl")
        .lines()
        .map(|l| serde_json::from_str(l).unwrap_or_else(|e| panic!("{l}: {e}")))
        .collect()
}

/// A protocol transition: `(t_sim, shadow, episode, from, to, cause)`.
type Transition<'a> = (f64, bool, u32, &'a str, &'a str, &'a str);

/// The transitions among `records`, in their order.
fn transitions(records: &[ProtocolRecord]) -> Vec<Transition<'_>> {
    records
        .iter()
        .filter_map(|r| match r {
            ProtocolRecord::Transition {
                t_sim,
                shadow,
                episode,
                from,
                to,
                cause,
                ..
            } => Some((
                *t_sim,
                *shadow,
                *episode,
                from.as_str(),
                to.as_str(),
                cause.as_str(),
            )),
            ProtocolRecord::Resumed { .. } => None,
        })
        .collect()
}

/// The protocol state at the robots' side, frame by frame: the wait
/// (`STATE_EXECUTING_WAIT`) runs without a break from its start, across the swap, to
/// its end, and the episode is not restarted (no Following, no alert).
/// Returns the wait's start and end times.
fn assert_the_wait_spans_the_replacement(
    frames: &[serde_json::Value],
    t_swap: f64,
    t_swapped: f64,
) -> (f64, f64) {
    let state_at = |f: &serde_json::Value| f["state"].as_u64().unwrap() as u32;
    let t_of = |f: &serde_json::Value| f["t"].as_f64().unwrap();
    let start = frames
        .iter()
        .position(|f| state_at(f) == STATE_EXECUTING_WAIT)
        .expect("no wait in the trace");
    let end = start
        + frames[start..]
            .iter()
            .position(|f| state_at(f) != STATE_EXECUTING_WAIT)
            .expect("the wait never ended");
    let (t_wait, t_end) = (t_of(&frames[start]), t_of(&frames[end]));
    assert!(
        t_wait < t_swap && t_end > t_swapped,
        "the swap ({t_swap}..{t_swapped} s) is not inside the wait ({t_wait}..{t_end} s)"
    );
    assert_eq!(
        state_at(&frames[end]),
        STATE_FOLLOWING,
        "the wait ended in state {} at {t_end} s",
        state_at(&frames[end])
    );
    (t_wait, t_end)
}

/// One alert (episode 1, D_gap) and one choice before the wait ended,
/// and every alert the supervisors logged reached the person under a
/// new id (the sim drops repeated ids, so compare with the logs).
/// Returns the number of alerts of the whole run.
fn assert_one_alert_and_one_choice_in_the_episode(
    summary: &serde_json::Value,
    active: &[&Transition<'_>],
    t_end: f64,
) -> usize {
    let alerts = summary["alerts"].as_array().unwrap();
    let in_episode: Vec<&serde_json::Value> = alerts
        .iter()
        .filter(|a| a["t_s"].as_f64().unwrap() < t_end)
        .collect();
    assert_eq!(in_episode.len(), 1, "alerts: {alerts:?}");
    assert_eq!(in_episode[0]["id"], 1);
    assert_eq!(in_episode[0]["kind"], "D_gap");
    let choices = summary["choices"].as_array().unwrap();
    assert_eq!(
        choices
            .iter()
            .filter(|c| c["t_s"].as_f64().unwrap() < t_end)
            .count(),
        1,
        "choices: {choices:?}"
    );
    let raised = active.iter().filter(|t| t.4 == "alerted").count();
    assert_eq!(
        raised,
        alerts.len(),
        "alerts recorded vs delivered: {active:#?}"
    );
    let mut ids: Vec<u64> = alerts.iter().map(|a| a["id"].as_u64().unwrap()).collect();
    ids.dedup();
    assert_eq!(ids.len(), alerts.len(), "repeated alert ids: {alerts:?}");
    alerts.len()
}

/// The replacement took the wait over (the shadow adopted it, or the
/// restarted process resumed it) and its rejoin ended the wait; only a
/// restarted active process adopts. Returns the rejoin's time.
fn assert_the_replacement_took_the_wait_over_and_ended_it(
    how: Replace,
    records: &[ProtocolRecord],
    transitions: &[Transition<'_>],
    active: &[&Transition<'_>],
    t_swapped: f64,
    t_end: f64,
) -> f64 {
    let adoption = |t: &&(f64, bool, u32, &str, &str, &str)| {
        (t.2, t.3, t.4, t.5) == (1, "following", "executing_wait", "adopted")
    };
    match how {
        Replace::Swap => assert!(
            transitions.iter().any(|t| t.1 && adoption(&t)),
            "no adoption recorded by the shadow: {records:#?}"
        ),
        Replace::Kill => assert!(
            records.iter().any(|r| matches!(
                r,
                ProtocolRecord::Resumed { episode: 1, state, .. } if state == "executing_wait"
            )) && transitions.iter().any(|t| adoption(&t)),
            "no resumption recorded: {records:#?}"
        ),
    }
    let rejoined: Vec<_> = active
        .iter()
        .filter(|t| (t.2, t.3, t.4, t.5) == (1, "executing_wait", "following", "rejoined"))
        .collect();
    assert_eq!(rejoined.len(), 1, "{active:#?}");
    // ...and that is what ended the wait at the robots' side.
    let t_rejoined = rejoined[0].0;
    assert!(
        t_rejoined > t_swapped && (t_end - t_rejoined).abs() < 0.2,
        "the wait ended at {t_end} s, the replacement recorded the rejoin at {t_rejoined} s"
    );
    // An active process adopts only when it was restarted.
    assert_eq!(
        active
            .iter()
            .filter(|t| t.2 == 1 && t.5 == "adopted")
            .count(),
        usize::from(how == Replace::Kill),
        "{active:#?}"
    );
    t_rejoined
}
