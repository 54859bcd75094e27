//! Issue 17, teams of more than two robots on a bar, through the whole
//! pipeline in lockstep: the shipped `bar-3` scenario (the integrated
//! course with three robots) and a team of `MAX_ROBOTS` robots, asserting
//! on `summary.json` and the trace: completion, collisions, triggers,
//! perception, and that every robot is commanded and stays on the bar.

use tandem_tests::{run_lockstep, temp_dir};

fn kinds(summary: &serde_json::Value) -> Vec<String> {
    summary["triggers"]
        .as_array()
        .unwrap()
        .iter()
        .map(|t| t["kind"].as_str().unwrap().to_string())
        .collect()
}

fn rmse(summary: &serde_json::Value) -> f64 {
    summary["perception"]["rmse_m"].as_f64().unwrap()
}

/// The largest deviation of any robot from its place on the bar between
/// the end robots (evenly spaced), over the trace, metres.
fn worst_off_bar(frames: &[serde_json::Value]) -> f64 {
    let mut worst = 0.0f64;
    for f in frames {
        let r: Vec<[f64; 2]> = f["robots"]
            .as_array()
            .unwrap()
            .iter()
            .map(|p| [p[0].as_f64().unwrap(), p[1].as_f64().unwrap()])
            .collect();
        let (a, b, n) = (r[0], r[r.len() - 1], r.len());
        for (i, p) in r.iter().enumerate() {
            let s = i as f64 / (n - 1) as f64;
            let q = [a[0] + s * (b[0] - a[0]), a[1] + s * (b[1] - a[1])];
            worst = worst.max((p[0] - q[0]).hypot(p[1] - q[1]));
        }
    }
    worst
}

#[test]
fn three_robots_on_a_bar_complete_the_integrated_course() {
    let (s3, frames) = run_lockstep("bar-3", &["--scenario", "bar-3"], 7, &[]);
    assert_eq!(s3["task_completed"], true, "{s3}");
    assert_eq!(s3["collisions"], 0, "{s3}");
    assert_eq!(s3["person_contact_frames"]["at_fault"], 0, "{s3}");
    assert_eq!(kinds(&s3), ["D_cost", "D_prog", "D_gap"], "{s3}");
    assert_eq!(s3["perception"]["ghost_picks"], 0, "{s3}");
    assert!(frames
        .iter()
        .all(|f| f["robots"].as_array().unwrap().len() == 3));
    assert!(frames
        .iter()
        .all(|f| f["command"].as_array().unwrap().len() == 3));
    assert!(worst_off_bar(&frames) < 1e-6, "{}", worst_off_bar(&frames));
    // Three ranges on one line: the two-robot method on their fusion.
    assert!(rmse(&s3) < 0.35, "{s3}");
}

#[test]
fn a_team_of_max_robots_runs_the_whole_pipeline() {
    let n = tandem_pipeline::MAX_ROBOTS;
    let dir = temp_dir("max-robots");
    let file = dir.join("max.toml");
    let nominal = include_str!("../../scenarios/nominal.toml");
    let team = format!("[team]\nrobots = {n}\nbar_length_m = 3.0\nrobot_radius_m = 0.25");
    std::fs::write(&file, nominal.replacen("[team]", &team, 1)).unwrap();
    let (s, frames) = run_lockstep(
        "max-robots",
        &["--scenario-file", file.to_str().unwrap()],
        3,
        &[],
    );
    let _ = std::fs::remove_dir_all(&dir);
    assert_eq!(s["task_completed"], true, "{s}");
    assert_eq!(s["collisions"], 0, "{s}");
    assert!(kinds(&s).is_empty(), "nominal: {s}");
    assert_eq!(s["command_stale"], 0, "{s}");
    assert!(frames
        .iter()
        .all(|f| f["command"].as_array().unwrap().len() == n));
    // Every robot is driven (not only the planner's two end robots).
    let moved = |i: usize| {
        let p = |f: &serde_json::Value| f["robots"][i][0].as_f64().unwrap();
        p(frames.last().unwrap()) - p(&frames[0])
    };
    assert!((0..n).all(|i| moved(i) > 20.0), "{s}");
    assert!(worst_off_bar(&frames) < 1e-6);
    assert!(rmse(&s) < 0.2, "{s}");
}
