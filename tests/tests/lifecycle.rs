//! A run's processes live and die with it: none outlives a killed
//! launcher, the robots are braked to rest when the pipeline is gone, and
//! a clean run leaves nothing in shared memory (issue 20).

use std::path::Path;
use std::time::{Duration, Instant};
use tandem_launcher::contract::RunStatus;
use tandem_tests::{heavy, json, run_id, tandem, temp_dir, Proc};

/// Whether `pid` is a live process (a zombie waiting to be reaped by
/// whoever inherited it counts as dead: it runs no code).
fn alive(pid: u32) -> bool {
    match std::fs::read_to_string(format!("/proc/{pid}/stat")) {
        Ok(stat) => {
            let state = stat
                .rsplit(')')
                .next()
                .and_then(|rest| rest.split_whitespace().next());
            !matches!(state, Some("Z" | "X"))
        }
        Err(_) => false,
    }
}

/// Files in `/dev/shm` of the run `id` (iceoryx2's resources carry the
/// run's prefix `tandem_<id>_`).
fn shm_files_of(id: &str) -> Vec<String> {
    let prefix = format!("tandem_{id}_");
    std::fs::read_dir("/dev/shm")
        .map(|d| {
            d.filter_map(|e| e.ok())
                .map(|e| e.file_name().to_string_lossy().into_owned())
                .filter(|n| n.contains(&prefix))
                .collect()
        })
        .unwrap_or_default()
}

/// The pids of `pid`'s children.
fn children_of(pid: u32) -> Vec<u32> {
    let tasks = std::fs::read_dir(format!("/proc/{pid}/task")).expect("the launcher's tasks");
    tasks
        .filter_map(|t| t.ok())
        .filter_map(|t| std::fs::read_to_string(t.path().join("children")).ok())
        .flat_map(|c| {
            c.split_whitespace()
                .filter_map(|p| p.parse().ok())
                .collect::<Vec<u32>>()
        })
        .collect()
}

/// The run's status once every process is cycling.
fn wait_until_cycling(run: &str) -> RunStatus {
    let t0 = Instant::now();
    loop {
        std::thread::sleep(Duration::from_millis(200));
        let out = tandem(&["status", "--run-id", run, "--json"]);
        if out.status.success() {
            let v: RunStatus = serde_json::from_slice(&out.stdout).expect("status JSON");
            if v.stages.iter().all(|s| s.cycles > 25 && s.pid.is_some()) && v.t_sim > 2.0 {
                return v;
            }
        }
        assert!(
            t0.elapsed() < Duration::from_secs(60),
            "the run did not start"
        );
    }
}

#[test]
fn no_process_outlives_a_killed_launcher_and_the_robots_are_braked_to_rest() {
    let _serial = heavy();
    let run = run_id("orphans");
    let dir = temp_dir("orphans");
    let launcher = Proc::spawn(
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
    let status = wait_until_cycling(&run);
    let pids = children_of(launcher.pid() as u32);
    // The four stages `status` lists, the sim-driver and the recorder.
    assert!(
        status
            .stages
            .iter()
            .all(|s| s.pid.is_some_and(|p| pids.contains(&p)))
            && pids.len() == status.stages.len() + 2,
        "children {pids:?}, stages {:?}",
        status.stages
    );
    launcher.signal(libc::SIGKILL);
    std::thread::sleep(Duration::from_secs(1));
    let left: Vec<_> = pids.iter().filter(|p| alive(**p)).collect();
    assert!(
        left.is_empty(),
        "still running 1 s after the launcher died: {left:?}"
    );
    drop(launcher);

    // The sim-driver braked the team to rest before it left.
    let trace = json(&dir.join("trace.json"));
    let frames = trace["frames"].as_array().expect("trace frames");
    assert!(frames.len() > 50, "{} frames", frames.len());
    let braked = &trace["brake_to_rest"];
    let f = |k: &str| {
        braked[k]
            .as_f64()
            .unwrap_or_else(|| panic!("{k}: {braked}"))
    };
    assert!(
        f("speed_before_mps") > 0.1 && f("speed_after_mps") < 1e-9,
        "not braked to rest: {braked}"
    );
    assert!(
        f("rest_t") >= f("from_t") && braked["contact"] == false,
        "{braked}"
    );
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn a_clean_run_leaves_nothing_in_shared_memory() {
    let _serial = heavy();
    let run = run_id("shm");
    let dir = temp_dir("shm");
    let out = tandem(&[
        "run",
        "--scenario",
        "nominal",
        "--clock",
        "lockstep",
        "--quiet",
        "--no-plots",
        "--out",
        dir.to_str().unwrap(),
        "--run-id",
        &run,
    ]);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    assert!(Path::new(&dir.join("summary.json")).exists());
    let left = shm_files_of(&run);
    assert!(left.is_empty(), "left in /dev/shm: {left:?}");
    let _ = std::fs::remove_dir_all(&dir);
}
