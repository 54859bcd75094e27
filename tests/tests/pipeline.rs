//! The whole pipeline through `tandem run`: reproducibility in lockstep,
//! `tandem status` on a live run, and clear errors for bad files.

use std::time::{Duration, Instant};
use tandem_launcher::contract::RunStatus;
use tandem_tests::{heavy, json, ran_to_end, run_id, tandem, temp_dir, Proc};

/// Everything but wall-clock figures.
fn without_timing(mut v: serde_json::Value) -> serde_json::Value {
    if let Some(o) = v.as_object_mut() {
        // Wall-clock and CPU-time figures.
        for k in [
            "e2e_latency_us",
            "tick_lateness_us",
            "sim_driver_cpu_percent",
            "tick_loop_cpu_percent",
        ] {
            o.remove(k);
        }
        if let Some(p) = o.get_mut("planner").and_then(|p| p.as_object_mut()) {
            p.remove("solve_us");
        }
    }
    v
}

#[test]
fn two_lockstep_runs_of_one_seed_are_identical() {
    let _serial = heavy();
    let mut worlds = Vec::new();
    let mut traces = Vec::new();
    for i in 0..2 {
        let dir = temp_dir(&format!("det{i}"));
        let out = tandem(&[
            "run",
            "--scenario",
            "nominal",
            "--clock",
            "lockstep",
            "--duration",
            "8",
            "--seed",
            "3",
            "--quiet",
            "--no-plots",
            "--out",
            dir.to_str().unwrap(),
            "--run-id",
            &run_id("det"),
        ]);
        assert!(
            ran_to_end(&out.status),
            "run {i} failed: {}",
            String::from_utf8_lossy(&out.stderr)
        );
        worlds.push(without_timing(json(&dir.join("world.json"))));
        let mut t = json(&dir.join("trace.json"));
        for f in t["frames"].as_array_mut().unwrap() {
            let f = f.as_object_mut().unwrap();
            // Wall-clock figures.
            f.remove("solve_us");
            f.remove("command_latency_us");
        }
        traces.push(t);
        let s = json(&dir.join("summary.json"));
        assert_eq!(s["cycles"], 400, "8 s at 50 Hz: frames 0..400");
    }
    assert_eq!(worlds[0], worlds[1], "summaries differ");
    assert!(traces[0] == traces[1], "trajectories differ");
    // The team moved: the test would pass vacuously on a dead pipeline.
    let frames = traces[0]["frames"].as_array().unwrap();
    let c0 = frames[0]["center"][0].as_f64().unwrap();
    let c1 = frames.last().unwrap()["center"][0].as_f64().unwrap();
    assert!(c1 - c0 > 2.0, "the team moved only {} m", c1 - c0);
}

/// A realtime `nominal` run of `duration` seconds into `dir`.
fn realtime_nominal(run: &str, dir: &std::path::Path, duration: &str, extra: &[&str]) -> Proc {
    let mut args = vec![
        "run",
        "--scenario",
        "nominal",
        "--clock",
        "realtime",
        "--duration",
        duration,
        "--quiet",
        "--no-plots",
        "--out",
        dir.to_str().unwrap(),
        "--run-id",
        run,
    ];
    args.extend_from_slice(extra);
    Proc::spawn("tandem", &args)
}

/// `tandem status` of `run` once every stage cycled more than 10 times
/// (at most 30 s).
fn wait_until_every_stage_cycles(run: &str) -> RunStatus {
    let t0 = Instant::now();
    loop {
        std::thread::sleep(Duration::from_millis(200));
        let out = tandem(&["status", "--run-id", run, "--json"]);
        if out.status.success() {
            let v: RunStatus = serde_json::from_slice(&out.stdout).unwrap();
            if v.stages.iter().all(|s| s.cycles > 10) {
                return v;
            }
        }
        assert!(
            t0.elapsed() < Duration::from_secs(30),
            "status never showed all stages cycling"
        );
    }
}

#[test]
fn status_lists_every_running_stage() {
    let _serial = heavy();
    let run = run_id("status");
    let dir = temp_dir("status");
    let mut child = realtime_nominal(&run, &dir, "8", &[]);
    let reply = wait_until_every_stage_cycles(&run);
    let names: Vec<&str> = reply.stages.iter().map(|s| s.stage.as_str()).collect();
    assert_eq!(names, ["perception", "prediction", "planner", "supervisor"]);
    for s in &reply.stages {
        assert!(s.pid.is_some_and(|p| p > 0));
        assert!(s.rate_hz > 0.0);
    }
    // The table form works too.
    let out = tandem(&["status", "--run-id", &run]);
    assert!(String::from_utf8_lossy(&out.stdout).contains("| planner |"));
    assert!(child.wait_secs(60.0).is_some_and(|s| ran_to_end(&s)));
    // The realtime clock accounts for every tick it woke for, and for its
    // CPU: the tick loop's thread is part of the whole process.
    let summary: serde_json::Value =
        serde_json::from_slice(&std::fs::read(dir.join("summary.json")).unwrap()).unwrap();
    let cycles = summary["cycles"].as_u64().unwrap();
    assert!(cycles >= 8 * 50 - 1, "{cycles} cycles in 8 s at 50 Hz");
    assert_eq!(summary["tick_lateness_us"]["count"].as_u64(), Some(cycles));
    let process = summary["sim_driver_cpu_percent"].as_f64().unwrap();
    let tick_loop = summary["tick_loop_cpu_percent"].as_f64().unwrap();
    assert!(
        tick_loop > 0.0 && tick_loop <= process,
        "{tick_loop} of {process} %"
    );
}

#[test]
fn a_busy_polling_realtime_run_runs_its_stages_under_the_normal_scheduler() {
    // The launcher of a realtime run is SCHED_FIFO and its children inherit
    // that; busy-polling stages keep spinning, so each must drop to the
    // normal scheduler or two of them hold both cores and the sim-driver
    // never gets a frame out.
    let _serial = heavy();
    let dir = temp_dir("busy-poll");
    let cfg = dir.join("busy-poll.toml");
    std::fs::write(&cfg, "[pipeline]\nwait = \"busy-poll\"\n").unwrap();
    let run = run_id("busy-poll");
    let mut child = realtime_nominal(
        &run,
        &dir,
        "4",
        &["--no-record", "--config", cfg.to_str().unwrap()],
    );
    let policies: Vec<(String, i32)> = wait_until_every_stage_cycles(&run)
        .stages
        .iter()
        .map(|s| {
            // SAFETY: a plain query of a running child's policy.
            let p = unsafe { libc::sched_getscheduler(s.pid.unwrap() as i32) };
            (s.stage.clone(), p)
        })
        .collect();
    for (stage, policy) in &policies {
        assert_eq!(
            *policy,
            libc::SCHED_OTHER,
            "{stage} runs under policy {policy}"
        );
    }
    let st = child.wait_secs(60.0).expect("the run ends");
    assert!(ran_to_end(&st), "{st:?}");
    let summary = json(&dir.join("summary.json"));
    let cycles = summary["cycles"].as_u64().unwrap();
    assert!(cycles >= 4 * 50 - 1, "{cycles} cycles in 4 s at 50 Hz");
}

#[test]
fn malformed_config_and_scenario_files_name_file_line_and_key() {
    let _serial = heavy();
    let dir = temp_dir("badfiles");
    let cfg = dir.join("bad-config.toml");
    std::fs::write(
        &cfg,
        "[pipeline]\nrate_hz = 50.0\n\n[planner]\nhorizonn = 20\n",
    )
    .unwrap();
    let out = tandem(&["run", "--config", cfg.to_str().unwrap(), "--duration", "1"]);
    assert!(!out.status.success());
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(
        err.contains("bad-config.toml") && err.contains("line 5") && err.contains("horizonn"),
        "{err}"
    );

    let scn = dir.join("bad-scenario.toml");
    std::fs::write(
        &scn,
        "name = \"x\"\nduration_s = 10.0\n[map]\nmin = [0.0, 0.0]\nmax = [10.0, \"ten\"]\n",
    )
    .unwrap();
    let out = tandem(&["run", "--scenario-file", scn.to_str().unwrap()]);
    assert!(!out.status.success());
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(
        err.contains("bad-scenario.toml") && err.contains("line 5"),
        "{err}"
    );

    let out = tandem(&["run", "--scenario", "no-such-scenario"]);
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(!out.status.success() && err.contains("narrow-gap"), "{err}");
}
