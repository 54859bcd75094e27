//! `tandem eval --tracks` end to end on a synthetic `obsmat` file (the
//! recorded data set is not part of the repository): one walk long enough,
//! one too short; both controllers in lockstep, the contact split reported.

use std::path::Path;
use std::process::Command;
use tandem_tests::{bin, heavy, ran_to_end, temp_dir};

/// Pedestrian 5 walks 3 s ahead at 1 m/s, then turns back and walks 12 m
/// back at 1.2 m/s, through where the team started; pedestrian 6 is seen
/// for 2 s only. EWAP Hotel layout: 10 frames per annotation, 0.4 s.
fn obsmat() -> String {
    let mut text = String::new();
    let mut x = 1.0;
    for k in 0..=33 {
        let t = k as f64 * 0.4;
        text += &format!("{:.7e} 5.0 {x:.7e} 0 -2.0 0 0 0\n", 1.0 + 10.0 * k as f64);
        x += if t < 3.0 { 0.4 } else { -0.48 };
    }
    for k in 0..=5 {
        text += &format!("{} 6 0 0 {} 0 0 0\n", 1 + 10 * k, 0.4 * k as f64);
    }
    text
}

/// `tandem eval --seeds 1 ARGS --tracks FILE` into `dir/runs`, the runs'
/// JSON in `dir/runs.json`.
fn eval_tracks(file: &Path, dir: &Path, args: &[&str]) -> std::process::Output {
    Command::new(bin("tandem"))
        .args(["eval", "--seeds", "1"])
        .args(args)
        .arg("--tracks")
        .arg(file)
        .arg("--out")
        .arg(dir.join("runs"))
        .arg("--json-out")
        .arg(dir.join("runs.json"))
        .output()
        .expect("running tandem")
}

#[test]
fn eval_tracks_runs_a_recorded_walk_and_splits_person_contacts() {
    let _one_at_a_time = heavy();
    let dir = temp_dir("tracks");
    let file = dir.join("synthetic_obsmat.txt");
    std::fs::write(&file, obsmat()).unwrap();
    let json = dir.join("runs.json");
    let out = eval_tracks(&file, &dir, &["--min-s", "12"]);
    let stdout = String::from_utf8_lossy(&out.stdout);
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(ran_to_end(&out.status), "{stdout}\n{stderr}");
    assert!(
        stderr.contains("skipped synthetic_obsmat-p6-f1: 2.0 s long, shorter than --min-s 12 s"),
        "{stderr}"
    );
    assert!(stdout.contains("Ran 1 walks"), "{stdout}");
    assert!(stdout.contains("at-fault / walked-into"), "{stdout}");
    let runs: Vec<serde_json::Value> =
        serde_json::from_slice(&std::fs::read(&json).unwrap()).unwrap();
    assert_eq!(runs.len(), 2);
    let mut controllers = Vec::new();
    for r in &runs {
        let ctl = r["controller"].as_str().unwrap().to_string();
        assert_eq!(r["walk"]["name"], "synthetic_obsmat-p5-f1");
        let split = &r["person_contact_frames"];
        let (at_fault, walked_into) = (
            split["at_fault"].as_u64().unwrap(),
            split["walked_into"].as_u64().unwrap(),
        );
        // The split covers every team-person contact frame of the run's
        // own summary, and the table row says the same.
        let summary: serde_json::Value = serde_json::from_slice(
            &std::fs::read(std::path::Path::new(r["out"].as_str().unwrap()).join("summary.json"))
                .unwrap(),
        )
        .unwrap();
        let total = summary["contact_frames"][2].as_u64().unwrap();
        assert_eq!(at_fault + walked_into, total, "{ctl}");
        assert_eq!(summary["person_contact_frames"], *split);
        let row = format!("| {ctl} | ");
        let line = stdout
            .lines()
            .find(|l| l.starts_with("| synthetic_obsmat-p5-f1") && l.contains(&row))
            .unwrap_or_else(|| panic!("no row for {ctl}:\n{stdout}"));
        let neither = split["neither_approaching"].as_u64().unwrap();
        assert!(neither <= walked_into);
        assert!(
            line.contains(&format!("| {at_fault} / {walked_into} ({neither}) |")),
            "{line}"
        );
        // The person walked 3 m ahead and 12 m back: the run lasted the walk.
        assert!(r["sim_time_s"].as_f64().unwrap() > 2.0 + 13.0, "{ctl}");
        if ctl == "smpc" {
            // Every alert of ours is listed with the situation at its time.
            let alerts = summary["alerts"].as_array().unwrap().len();
            let triggers = r["triggers"].as_array().unwrap();
            assert_eq!(triggers.len(), alerts);
            for t in triggers {
                assert!(t["situation"].as_str().unwrap().starts_with("sep "), "{t}");
            }
        }
        controllers.push(ctl);
    }
    controllers.sort();
    assert_eq!(controllers, ["baseline", "smpc"]);
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn eval_tracks_with_a_table_team_replays_the_walk_behind_four_robots() {
    let _one_at_a_time = heavy();
    let dir = temp_dir("tracks-team");
    let file = dir.join("synthetic_obsmat.txt");
    std::fs::write(&file, obsmat()).unwrap();
    // A team that is not a scenario is refused before anything runs.
    let out = Command::new(bin("tandem"))
        .args(["eval", "--seeds", "1", "--team", "no-such-team", "--tracks"])
        .arg(&file)
        .output()
        .expect("running tandem");
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(2), "{stderr}");
    assert!(
        stderr.contains("--team") && stderr.contains("no-such-team"),
        "{stderr}"
    );
    let json = dir.join("runs.json");
    let out = eval_tracks(&file, &dir, &["--team", "table-4"]);
    let stdout = String::from_utf8_lossy(&out.stdout);
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(ran_to_end(&out.status), "{stdout}\n{stderr}");
    let runs: Vec<serde_json::Value> =
        serde_json::from_slice(&std::fs::read(&json).unwrap()).unwrap();
    assert_eq!(runs.len(), 2);
    for r in &runs {
        let run = Path::new(r["out"].as_str().unwrap());
        let trace: serde_json::Value =
            serde_json::from_slice(&std::fs::read(run.join("trace.json")).unwrap()).unwrap();
        let frames = trace["frames"].as_array().unwrap();
        // Four robots at the corners of the 1.2 x 0.8 m table, its front
        // robots 1.5 m behind the walk's start.
        let robots = frames[0]["robots"].as_array().unwrap();
        assert_eq!(robots.len(), 4, "{}", r["controller"]);
        let front_x = robots
            .iter()
            .map(|p| p[0].as_f64().unwrap())
            .fold(f64::NEG_INFINITY, f64::max);
        let person_x = frames[0]["human"][0].as_f64().unwrap();
        assert!(
            (person_x - front_x - 1.5).abs() < 0.05,
            "{person_x} {front_x}"
        );
        if r["controller"] == "smpc" {
            // The person walks back through where the team started: ours
            // never drives into them.
            assert_eq!(r["person_contact_frames"]["at_fault"], 0, "{r}");
        }
    }
    let _ = std::fs::remove_dir_all(&dir);
}
