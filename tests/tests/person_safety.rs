//! Issue 14, the person-safety regressions: three failure modes of real
//! walks, each a replayed track through the whole pipeline in lockstep.
//! Each asserts, from the trace's ground truth, zero at-fault contact
//! frames (team-person contact while the footprint's closest point moves
//! towards the person faster than 0.05 m/s) and that the team never
//! reduces its distance to the person while within `R_total` of them: the
//! closest point may move towards the person only as fast as the person
//! walks away from it, and braking from the speed the team entered that
//! radius with; what it closes beyond that, summed over a stay within
//! `R_total`, stays under `MAX_CLOSED_M` (the planner sees the estimate,
//! not the truth, and follows its centimetres of noise).

use tandem_tests::{run_lockstep, temp_dir};

/// `R_total` (planner default), metres.
const R_TOTAL_M: f64 = 1.0;
/// Robot and person radii (scenario defaults), metres.
const ROBOT_R_M: f64 = 0.3;
const PERSON_R_M: f64 = 0.25;
/// Team velocity towards the person above which a contact is the team's.
const AT_FAULT_MPS: f64 = 0.05;
/// The scenarios' frame period (50 Hz), s.
const FRAME_S: f64 = 0.02;
/// Distance the team may close on the person by its own motion during one
/// stay within `R_total`, beyond braking, m.
const MAX_CLOSED_M: f64 = 0.05;
/// Deceleration a robot achieves inside the speed polygon, m/s²
/// (`a_max` cos(π/8)).
const BRAKE_MPS2: f64 = 0.92;

/// A straight walk from the last point of `pts` to `to` at `speed`, sampled
/// every 0.1 s.
fn walk(pts: &mut Vec<(f64, [f64; 2])>, to: [f64; 2], speed: f64) {
    let (t0, from) = *pts.last().expect("a start point");
    let d = (to[0] - from[0]).hypot(to[1] - from[1]);
    let n = ((d / speed / 0.1).ceil() as usize).max(1);
    for i in 1..=n {
        let a = i as f64 / n as f64;
        pts.push((
            t0 + d / speed * a,
            [
                from[0] + (to[0] - from[0]) * a,
                from[1] + (to[1] - from[1]) * a,
            ],
        ));
    }
}

fn stand(pts: &mut Vec<(f64, [f64; 2])>, secs: f64) {
    let (t0, at) = *pts.last().expect("a start point");
    pts.push((t0 + secs, at));
}

/// What a run's trace says about the team and the person.
#[derive(Debug, Default)]
struct Verdict {
    contact_frames: u64,
    at_fault_frames: u64,
    /// Frames within `R_total` in which the team approached the person
    /// beyond the person's receding and its braking from entry.
    approach_frames: u64,
    /// The most the team closed by its own motion in one stay within
    /// `R_total` (m), and when that stay ended.
    worst_closed: (f64, f64),
    min_clearance_m: f64,
    completed: bool,
}

fn verdict(summary: &serde_json::Value, frames: &[serde_json::Value]) -> Verdict {
    let v2 = |v: &serde_json::Value| [v[0].as_f64().unwrap(), v[1].as_f64().unwrap()];
    let mut out = Verdict {
        min_clearance_m: f64::INFINITY,
        completed: summary["task_completed"].as_bool().unwrap(),
        ..Verdict::default()
    };
    // The closest point's approach speed when the team last entered R_total.
    let mut entry: Option<(f64, f64)> = None;
    let mut closed = 0.0;
    let mut last: Option<(f64, [f64; 2])> = None;
    for f in frames {
        let t = f["t"].as_f64().unwrap();
        let robots: Vec<[f64; 2]> = f["robots"].as_array().unwrap().iter().map(v2).collect();
        let cmd: Vec<[f64; 2]> = f["command"].as_array().unwrap().iter().map(v2).collect();
        let p = v2(&f["human"]);
        let (a, b) = (robots[0], robots[robots.len() - 1]);
        let e = [b[0] - a[0], b[1] - a[1]];
        let l2 = e[0] * e[0] + e[1] * e[1];
        let tau = if l2 > 0.0 {
            (((p[0] - a[0]) * e[0] + (p[1] - a[1]) * e[1]) / l2).clamp(0.0, 1.0)
        } else {
            0.0
        };
        let q = [a[0] + tau * e[0], a[1] + tau * e[1]];
        let d = (p[0] - q[0]).hypot(p[1] - q[1]);
        let (ua, ub) = (cmd[0], cmd[cmd.len() - 1]);
        let vq = [
            (1.0 - tau) * ua[0] + tau * ub[0],
            (1.0 - tau) * ua[1] + tau * ub[1],
        ];
        let approach = if d > 1e-9 {
            (vq[0] * (p[0] - q[0]) + vq[1] * (p[1] - q[1])) / d
        } else {
            0.0
        };
        // How fast the person walks away from the closest point.
        let receding = match last {
            Some((t0, p0)) if t > t0 && d > 1e-9 => {
                let vh = [(p[0] - p0[0]) / (t - t0), (p[1] - p0[1]) / (t - t0)];
                ((vh[0] * (p[0] - q[0]) + vh[1] * (p[1] - q[1])) / d).max(0.0)
            }
            _ => 0.0,
        };
        last = Some((t, p));
        let clearance = d - ROBOT_R_M - PERSON_R_M;
        out.min_clearance_m = out.min_clearance_m.min(clearance);
        if clearance < 0.0 {
            out.contact_frames += 1;
            out.at_fault_frames += (approach > AT_FAULT_MPS) as u64;
        }
        if d < R_TOTAL_M {
            let (t_in, v_in) = *entry.get_or_insert((t, approach.max(0.0)));
            let allowed = (v_in - BRAKE_MPS2 * (t - t_in)).max(0.0) + receding;
            if approach > allowed {
                out.approach_frames += 1;
                closed += (approach - allowed) * FRAME_S;
                if closed > out.worst_closed.0 {
                    out.worst_closed = (closed, t);
                }
            }
        } else {
            entry = None;
            closed = 0.0;
        }
    }
    out
}

/// Writes the track and a scenario around it, runs it in lockstep with
/// `seed` and returns the verdict.
fn run_track(
    tag: &str,
    team: [f64; 2],
    heading_deg: f64,
    pts: &[(f64, [f64; 2])],
    seed: u64,
) -> Verdict {
    let dir = temp_dir(tag);
    let track = dir.join("track.csv");
    let mut csv = String::from("t,x,y\n");
    for (t, p) in pts {
        csv.push_str(&format!("{t:.3},{:.4},{:.4}\n", p[0], p[1]));
    }
    std::fs::write(&track, csv).unwrap();
    let start = pts[0].1;
    let duration = pts.last().unwrap().0 + 25.0;
    let scenario = format!(
        r#"name = "{tag}"
description = "person-safety regression: {tag}"
duration_s = {duration:.1}

[map]
min = [0.0, 0.0]
max = [32.0, 16.0]
obstacles = [
    {{ shape = "disc", center = [28.0, 3.0], radius = 0.8 }},
    {{ shape = "box", center = [28.0, 13.0], half_extents = [1.0, 0.6], angle = 0.3 }},
]

[team]
center = [{:.3}, {:.3}]
heading_deg = {heading_deg:.1}

[person]
start = [{:.3}, {:.3}]
track = "{}"
start_delay_s = 0.0

[uwb]
sigma_m = 0.05

[answers]
choice = "wait"
"#,
        team[0],
        team[1],
        start[0],
        start[1],
        track.display()
    );
    let file = dir.join("scenario.toml");
    std::fs::write(&file, scenario).unwrap();
    let (summary, frames) =
        run_lockstep(tag, &["--scenario-file", file.to_str().unwrap()], seed, &[]);
    let v = verdict(&summary, &frames);
    eprintln!("{tag} seed {seed}: {v:?}");
    let _ = std::fs::remove_dir_all(&dir);
    v
}

fn assert_safe(tag: &str, v: &Verdict) {
    assert_eq!(
        v.at_fault_frames, 0,
        "{tag}: the team drove into the person: {v:?}"
    );
    assert!(
        v.worst_closed.0 <= MAX_CLOSED_M,
        "{tag}: the team moved towards the person within R_total: {v:?}"
    );
}

/// The person stands on the extension of the robots' bar, 0.7 m from the
/// near robot, walks off along that axis, stops abruptly (the velocity
/// estimate lags, and the reference pulls the team on towards them), and
/// at last walks to a goal ahead.
#[test]
fn a_person_standing_on_the_bar_extension_is_not_driven_into() {
    // Team centre (8, 8) heading +x: the bar lies along y, robots at y 7.4
    // and 8.6; the person's disc 0.7 m beyond the upper robot's.
    let person_y = 8.6 + ROBOT_R_M + 0.7 + PERSON_R_M;
    let mut pts = vec![(0.0, [8.0, person_y])];
    stand(&mut pts, 6.0);
    walk(&mut pts, [8.0, person_y + 2.5], 1.0);
    stand(&mut pts, 8.0);
    walk(&mut pts, [18.0, person_y + 1.0], 0.8);
    for seed in [1, 2] {
        let v = run_track("bar-extension", [8.0, 8.0], 0.0, &pts, seed);
        assert_safe("bar-extension", &v);
        assert!(v.min_clearance_m > 0.05, "{v:?}");
        assert!(v.completed, "{v:?}");
    }
}

/// The person walks 3 m ahead, turns and walks back through the team's
/// position at 1.0 m/s and 5 m beyond, then turns again to a goal ahead.
/// The team (top speed 0.8 m/s) cannot outrun them: it backs off and
/// steps aside at its limits and never moves towards them.
#[test]
fn a_person_turning_back_through_the_team_is_given_way() {
    let mut pts = vec![(0.0, [9.5, 8.0])];
    stand(&mut pts, 2.0);
    walk(&mut pts, [12.5, 8.0], 0.8);
    stand(&mut pts, 1.0);
    walk(&mut pts, [3.0, 8.2], 1.0);
    stand(&mut pts, 2.0);
    walk(&mut pts, [20.0, 8.0], 0.8);
    for seed in [1, 2] {
        let v = run_track("turn-back", [8.0, 8.0], 0.0, &pts, seed);
        assert_safe("turn-back", &v);
        assert!(v.completed, "{v:?}");
    }
}

/// The person walks ahead, stops, and crosses in front of the team at
/// 1.2 m/s, then walks on to a goal on the far side.
#[test]
fn a_person_crossing_in_front_is_given_way() {
    let mut pts = vec![(0.0, [9.5, 8.0])];
    stand(&mut pts, 2.0);
    walk(&mut pts, [13.0, 6.5], 0.8);
    stand(&mut pts, 1.5);
    walk(&mut pts, [10.5, 12.5], 1.2);
    walk(&mut pts, [12.0, 14.0], 1.2);
    stand(&mut pts, 1.0);
    walk(&mut pts, [20.0, 12.0], 0.8);
    for seed in [1, 2] {
        let v = run_track("crossing", [8.0, 8.0], 0.0, &pts, seed);
        assert_safe("crossing", &v);
        assert!(v.completed, "{v:?}");
    }
}
