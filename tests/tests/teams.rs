//! Issue 17, teams of more than two robots on a bar or a table, through
//! the whole pipeline in lockstep: the shipped `bar-3` and `table-4`
//! scenarios (the integrated course with three robots on a bar, four at a
//! table's corners) and teams of `MAX_ROBOTS` robots, asserting on
//! `summary.json` and the trace: completion, collisions, triggers,
//! perception against the two-robot run of the same seed, and that every
//! robot is commanded and the object stays rigid.

use tandem_tests::{run_lockstep, temp_dir, trigger_kinds as kinds};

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

/// The integrated course done as the paper's episodes want it by a team of
/// `n`: completed without collision or contact of the team's making, the
/// three triggers in order, no ghost pick, every robot in every frame and
/// commanded.
fn assert_completes_the_integrated_course(
    s: &serde_json::Value,
    frames: &[serde_json::Value],
    n: usize,
) {
    assert_eq!(s["task_completed"], true, "{s}");
    assert_eq!(s["collisions"], 0, "{s}");
    assert_eq!(s["person_contact_frames"]["at_fault"], 0, "{s}");
    assert_eq!(kinds(s), ["D_cost", "D_prog", "D_gap"], "{s}");
    assert_eq!(s["perception"]["ghost_picks"], 0, "{s}");
    assert!(frames
        .iter()
        .all(|f| f["robots"].as_array().unwrap().len() == n));
    assert!(frames
        .iter()
        .all(|f| f["command"].as_array().unwrap().len() == n));
}

#[test]
fn three_robots_on_a_bar_complete_the_integrated_course() {
    let (s3, frames) = run_lockstep("bar-3", &["--scenario", "bar-3"], 7, &[]);
    assert_completes_the_integrated_course(&s3, &frames, 3);
    assert!(worst_off_bar(&frames) < 1e-6, "{}", worst_off_bar(&frames));
    // Three ranges on one line: the two-robot method on their fusion.
    assert!(rmse(&s3) < 0.35, "{s3}");
}

/// The largest change of any distance between two robots over the trace
/// (the object is rigid), metres.
fn worst_shape_change(frames: &[serde_json::Value]) -> f64 {
    let at = |f: &serde_json::Value, i: usize| {
        let p = &f["robots"][i];
        [p[0].as_f64().unwrap(), p[1].as_f64().unwrap()]
    };
    let n = frames[0]["robots"].as_array().unwrap().len();
    let d = |f: &serde_json::Value, i: usize, j: usize| {
        let (p, q) = (at(f, i), at(f, j));
        (p[0] - q[0]).hypot(p[1] - q[1])
    };
    let mut worst = 0.0f64;
    for f in frames {
        for i in 0..n {
            for j in i + 1..n {
                worst = worst.max((d(f, i, j) - d(&frames[0], i, j)).abs());
            }
        }
    }
    worst
}

#[test]
fn four_robots_at_a_tables_corners_complete_the_integrated_course() {
    let (s4, frames) = run_lockstep("table-4", &["--scenario", "table-4"], 7, &[]);
    assert_completes_the_integrated_course(&s4, &frames, 4);
    assert!(worst_shape_change(&frames) < 1e-6);
    // Four ranges not on one line: no mirror image, and at least 30 %
    // better than the two-robot run of the same seed.
    let (s2, _) = run_lockstep("integrated-2", &["--scenario", "integrated"], 7, &[]);
    assert!(
        rmse(&s4) < 0.7 * rmse(&s2),
        "{} vs {}",
        rmse(&s4),
        rmse(&s2)
    );
}

/// `nominal` with the team `[team]` table `team` (replacing nominal's
/// centre when it names one), in lockstep: completed without collision,
/// trigger or stale command, every robot commanded. The summary and frames.
fn nominal_with_team(
    tag: &str,
    team: &str,
    n: usize,
) -> (serde_json::Value, Vec<serde_json::Value>) {
    let dir = temp_dir(tag);
    let file = dir.join(format!("{tag}.toml"));
    let mut text = include_str!("../../scenarios/nominal.toml").to_string();
    if team.contains("center") {
        text = text.replacen("center = [2.0, 8.0]\n", "", 1);
    }
    std::fs::write(
        &file,
        text.replacen("[team]", &format!("[team]\n{team}"), 1),
    )
    .unwrap();
    let (s, frames) = run_lockstep(tag, &["--scenario-file", file.to_str().unwrap()], 3, &[]);
    let _ = std::fs::remove_dir_all(&dir);
    assert_eq!(s["task_completed"], true, "{s}");
    assert_eq!(s["collisions"], 0, "{s}");
    assert!(kinds(&s).is_empty(), "nominal: {s}");
    assert_eq!(s["command_stale"], 0, "{s}");
    assert!(frames
        .iter()
        .all(|f| f["command"].as_array().unwrap().len() == n));
    (s, frames)
}

#[test]
fn a_table_of_max_robots_runs_the_whole_pipeline() {
    let n = tandem_pipeline::MAX_ROBOTS;
    // Further back than nominal's bar: the table's front edge where the
    // bar was.
    let team =
        format!("object = \"table\"\nrobots = {n}\ntable_size_m = [1.4, 0.8]\ncenter = [1.6, 8.0]");
    let (s, frames) = nominal_with_team("max-table", &team, n);
    assert!(worst_shape_change(&frames) < 1e-6);
    assert!(rmse(&s) < 0.15, "{s}");
}

#[test]
fn a_team_of_max_robots_runs_the_whole_pipeline() {
    let n = tandem_pipeline::MAX_ROBOTS;
    let team = format!("robots = {n}\nbar_length_m = 3.0\nrobot_radius_m = 0.25");
    let (s, frames) = nominal_with_team("max-robots", &team, n);
    // Every robot is driven (not only the planner's two end robots).
    let moved = |i: usize| {
        let p = |f: &serde_json::Value| f["robots"][i][0].as_f64().unwrap();
        p(frames.last().unwrap()) - p(&frames[0])
    };
    assert!((0..n).all(|i| moved(i) > 20.0), "{s}");
    assert!(worst_off_bar(&frames) < 1e-6);
    assert!(rmse(&s) < 0.2, "{s}");
}
