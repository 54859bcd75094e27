//! The paper's scenario behaviours (issue 8 "Must show", paper section 4),
//! each through `tandem run` in lockstep with a fixed seed, asserting on
//! `summary.json`: completion, triggers and their order, the person's
//! choice, collisions, separation.

use tandem_tests::run_lockstep;

/// `R_total` (planner default, DESIGN section 5), metres.
const R_TOTAL_M: f64 = 1.0;
/// `D_max` (supervisor default), metres.
const D_MAX_M: f64 = 4.0;

/// Runs `scenario` in lockstep and returns its summary.
fn run(scenario: &str, seed: u64, extra: &[&str]) -> serde_json::Value {
    run_with_end(scenario, seed, extra).0
}

/// Runs `scenario` in lockstep; its summary and the formation centre in
/// the last frame of its trace.
fn run_with_end(scenario: &str, seed: u64, extra: &[&str]) -> (serde_json::Value, [f64; 2]) {
    let (s, frames) = run_with_frames(scenario, seed, extra);
    let c = &frames.last().unwrap()["center"];
    (s, [c[0].as_f64().unwrap(), c[1].as_f64().unwrap()])
}

/// Runs `scenario` in lockstep; its summary and its trace frames.
fn run_with_frames(
    scenario: &str,
    seed: u64,
    extra: &[&str],
) -> (serde_json::Value, Vec<serde_json::Value>) {
    run_lockstep(
        &format!("sc-{scenario}"),
        &["--scenario", scenario],
        seed,
        extra,
    )
}

/// Sim time at which the formation first comes to a complete stop after
/// `after_s`: its centre moves less than 0.05 m/s for 0.5 s on end.
fn first_complete_stop(frames: &[serde_json::Value], after_s: f64) -> Option<f64> {
    let at = |f: &serde_json::Value| {
        (
            f["t"].as_f64().unwrap(),
            f["center"][0].as_f64().unwrap(),
            f["center"][1].as_f64().unwrap(),
        )
    };
    let mut still_since: Option<f64> = None;
    for w in frames.windows(2) {
        let ((t0, x0, y0), (t1, x1, y1)) = (at(&w[0]), at(&w[1]));
        if t1 <= after_s {
            continue;
        }
        let v = (x1 - x0).hypot(y1 - y0) / (t1 - t0);
        if v < 0.05 {
            let since = *still_since.get_or_insert(t0);
            if t1 - since >= 0.5 {
                return Some(since);
            }
        } else {
            still_since = None;
        }
    }
    None
}

fn triggers(s: &serde_json::Value) -> Vec<(String, f64)> {
    s["triggers"]
        .as_array()
        .unwrap()
        .iter()
        .map(|t| {
            (
                t["kind"].as_str().unwrap().to_string(),
                t["t_s"].as_f64().unwrap(),
            )
        })
        .collect()
}

fn choices(s: &serde_json::Value) -> Vec<String> {
    s["choices"]
        .as_array()
        .unwrap()
        .iter()
        .map(|c| c["choice"].as_str().unwrap().to_string())
        .collect()
}

fn f(s: &serde_json::Value, key: &str) -> f64 {
    s[key]
        .as_f64()
        .unwrap_or_else(|| panic!("{key} missing: {s}"))
}

fn completed(s: &serde_json::Value) -> bool {
    s["task_completed"].as_bool().unwrap()
}

fn assert_no_contact(s: &serde_json::Value) {
    assert_eq!(
        s["collisions"], 0,
        "contact frames [robot-obstacle, bar-obstacle, team-person, robot-robot]: {}",
        s["contact_frames"]
    );
}

#[test]
fn nominal_completes_without_trigger_or_collision() {
    let s = run("nominal", 1, &[]);
    assert!(completed(&s), "not completed: {s}");
    assert!(triggers(&s).is_empty(), "false alarm: {:?}", triggers(&s));
    assert_no_contact(&s);
    let d = f(&s, "min_human_distance_m");
    assert!(
        d >= R_TOTAL_M - 0.1,
        "the team came within {d} m of the person (R_total {R_TOTAL_M} m)"
    );
}

/// Paper 4.2.2, baseline: it drives up to the dropped box and stops there.
#[test]
fn dropped_obstacle_baseline_stops_behind_the_box() {
    // The box drops at 14 s; 40 s leave it 25 s to find a way.
    let s = run("dropped-obstacle", 1, &["--baseline", "--duration", "40"]);
    assert!(!completed(&s));
    assert_eq!(s["stuck"], true, "{s}");
    assert!(f(&s, "time_stuck_s") > 15.0, "{s}");
    assert!(f(&s, "max_separation_m") > 10.0, "{s}");
    assert_no_contact(&s);
}

/// Paper 4.2.2, ours: stagnation (`D_prog`, not `D_cost`: the stop costs
/// little effort), the person's redirect takes the team around, completes.
#[test]
fn dropped_obstacle_raises_d_prog_and_redirect_completes() {
    let s = run("dropped-obstacle", 1, &[]);
    let t = triggers(&s);
    assert!(!t.is_empty(), "no trigger: {s}");
    assert_eq!(t[0].0, "D_prog", "first trigger: {t:?}");
    assert!(
        t[0].1 > 14.0 && t[0].1 < 25.0,
        "D_prog at {} s, the box drops at 14 s",
        t[0].1
    );
    assert_eq!(s["alerts"][0]["text"], "Alert: Planner Stagnation Detected");
    assert_eq!(choices(&s).first().map(String::as_str), Some("redirect"));
    assert!(completed(&s), "not completed: {s}");
    assert_no_contact(&s);
}

/// Paper 4.2.3, baseline: no failsafe, it falls ever farther behind the
/// hurrying person while the moving disc holds it back.
#[test]
fn fast_human_baseline_falls_behind() {
    let s = run("fast-human", 1, &["--baseline", "--duration", "35"]);
    assert!(triggers(&s).is_empty());
    let gap = f(&s, "max_separation_m");
    assert!(
        gap > 2.0 * D_MAX_M,
        "max separation {gap} m, D_max {D_MAX_M} m"
    );
}

/// Paper 4.2.1, baseline: it stops at the entrance of the 0.55 m gap in
/// the wall at x = 20 and stays there.
#[test]
fn narrow_gap_baseline_ends_stuck_at_the_gap() {
    let (s, end) = run_with_end("narrow-gap", 1, &["--baseline", "--duration", "50"]);
    assert!(!completed(&s));
    assert_eq!(s["stuck"], true, "{s}");
    assert!(
        (18.5..20.0).contains(&end[0]) && (end[1] - 8.0).abs() < 1.0,
        "the team ended at {end:?}, not at the gap (20, 8)"
    );
    assert_no_contact(&s);
}

/// Paper 4.2.3, ours: the team, at its top speed behind the hurrying
/// person, falls behind; `D_gap` fires, the person waits, the team rejoins
/// (the episode ends on "team rejoined"), and the task completes without
/// contact.
#[test]
fn fast_human_raises_d_gap_and_wait_rejoins() {
    let s = run("fast-human", 1, &[]);
    let t = triggers(&s);
    assert!(!t.is_empty(), "no trigger: {s}");
    assert_eq!(t[0].0, "D_gap", "first trigger: {t:?}");
    // The person speeds up at 10 s.
    assert!(t[0].1 > 10.0 && t[0].1 < 30.0, "D_gap at {} s", t[0].1);
    assert_eq!(
        s["alerts"][0]["text"],
        "Warning: High-Effort Maneuver Ahead"
    );
    assert_eq!(choices(&s).first().map(String::as_str), Some("wait"));
    assert!(completed(&s), "not completed: {s}");
    assert_no_contact(&s);
    // The wait closed the gap: the team ends near the person again.
    let end = f(&s, "final_separation_m");
    assert!(end < D_MAX_M, "final separation {end} m");
}

/// Paper 4.2.1, ours: `D_cost` fires before the team comes to a complete
/// stop (the gap ahead is narrower than the formation: `J_passage`), the
/// scripted role reversal leads the team around the wall and the task
/// completes without contact with obstacles.
#[test]
fn narrow_gap_raises_d_cost_before_the_stop_and_role_reversal_completes() {
    let (s, frames) = run_with_frames("narrow-gap", 1, &[]);
    let t = triggers(&s);
    assert_eq!(
        t.first().map(|t| t.0.as_str()),
        Some("D_cost"),
        "first trigger: {t:?}"
    );
    // The person starts walking at 2 s; the team is still moving then.
    let stop = first_complete_stop(&frames, 3.0);
    assert!(
        stop.is_none_or(|stop| t[0].1 < stop),
        "D_cost at {} s, the team stopped at {stop:?} s",
        t[0].1
    );
    assert_eq!(
        choices(&s).first().map(String::as_str),
        Some("role-reversal")
    );
    assert!(completed(&s), "not completed: {s}");
    let c = &s["contact_frames"];
    assert_eq!(c[0], 0, "robot-obstacle contact: {c}");
    assert_eq!(c[1], 0, "bar-obstacle contact: {c}");
}

/// Paper 4.3: the cluttered hall with every kind of event. The three
/// episodes of paper 4.2 come in its order, each with its trigger and the
/// scripted answer: the gap in the wall (`D_cost` → role reversal, before
/// the box drops at 88 s), the dropped box (`D_prog` → redirect), and the
/// person hurrying on in the open hall from 160 s (`D_gap` → wait). The
/// task completes without contact.
#[test]
fn integrated_raises_all_three_triggers_in_the_papers_order() {
    let s = run("integrated", 1, &[]);
    let t = triggers(&s);
    let kinds: Vec<&str> = t.iter().map(|(k, _)| k.as_str()).collect();
    assert_eq!(kinds, ["D_cost", "D_prog", "D_gap"], "triggers {t:?}");
    assert!(t[0].1 > 30.0 && t[0].1 < 88.0, "D_cost at {} s", t[0].1);
    assert!(t[1].1 > 88.0 && t[1].1 < 108.0, "D_prog at {} s", t[1].1);
    assert!(t[2].1 > 160.0 && t[2].1 < 175.0, "D_gap at {} s", t[2].1);
    assert_eq!(choices(&s), ["role-reversal", "redirect", "wait"]);
    assert!(completed(&s), "not completed: {s}");
    assert_no_contact(&s);
}

/// Paper 4.3, baseline: with no supervisor it stops at the wall's gap and
/// never gets through, far behind the person.
#[test]
fn integrated_baseline_ends_stuck_at_the_wall() {
    let (s, end) = run_with_end("integrated", 1, &["--baseline", "--duration", "90"]);
    assert!(!completed(&s));
    assert_eq!(s["stuck"], true, "{s}");
    assert!(
        end[0] < 30.0,
        "the team got past the wall at x = 30: {end:?}"
    );
    assert!(f(&s, "max_separation_m") > 10.0, "{s}");
    assert_no_contact(&s);
}
