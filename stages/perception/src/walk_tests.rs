//! Seeded walks through the whole [`Perception`] (see [`crate::walks`]).

use crate::walks::*;
use crate::*;

fn cfg(method: Method) -> Config {
    Config {
        method,
        ..Config::default()
    }
}

#[test]
fn walks_use_the_perception_scenario_route() {
    let file: toml::Value =
        toml::from_str(include_str!("../../../scenarios/perception.toml")).unwrap();
    let person = &file["person"];
    let xy = |v: &toml::Value| {
        let a = v.as_array().unwrap();
        Vec2::new(a[0].as_float().unwrap(), a[1].as_float().unwrap())
    };
    let (start, wps) = scenario_route();
    assert_eq!(xy(&person["start"]), start);
    let file_wps: Vec<Vec2> = person["waypoints"]
        .as_array()
        .unwrap()
        .iter()
        .map(xy)
        .collect();
    assert_eq!(file_wps, wps);
    assert_eq!(person["speed_mps"].as_float(), Some(SPEED));
    assert_eq!(file["uwb"]["sigma_m"].as_float(), Some(0.05));
}

#[test]
fn perception_walk_two_robots_ours_has_no_failures_or_ghosts_and_the_baseline_fails() {
    // The paper's Fig. 6c contrast, σ = 0.05 m, seed 1. The walk has two
    // hairpins where the person walks back past the team: the planner
    // never turns the bar by more than 90°, so afterwards the person is
    // behind `v_front` for minutes and, while the team turns, within 20° of
    // the robots' line, where the noisy circles often do not meet.
    let (start, wps) = scenario_route();
    let frames = walk(start, &wps, SPEED, 2, 0.6);
    let near = walks::near_line_steps(&frames, 20.0);
    let ours = run(&frames, cfg(Method::RegionTwoPhase), 1, None);
    let base = run(&frames, cfg(Method::CircleIntersection), 1, None);
    let front = run(&frames, cfg(Method::FrontVectorOnly), 1, None);
    eprintln!(
        "{} steps, {near} within 20 deg of the line, min line {:.2} m | ours f {} g {} rmse {:.3} max {:.2} | circle f {} g {} rmse {:.3} | front-only g {}",
        frames.len(), ours.min_line_dist, ours.failures, ours.ghost_picks, ours.rmse(), ours.max_err,
        base.failures, base.ghost_picks, base.rmse(), front.ghost_picks
    );
    // Seen: 10348 steps (145 m), 130 within 20°, person to 1.56 m behind
    // the line; ours 0 / 0 / 0.047 m (max 0.33 m); circle intersection 60
    // failures, 2375 ghost picks, 1.36 m; front-vector-only 2335 ghosts.
    assert!(frames.len() as f64 * DT > 200.0);
    assert!(near > 50, "the walk must pass beside the team: {near}");
    assert!(
        ours.min_line_dist < -1.0,
        "the walk must go behind the line"
    );
    assert_eq!(ours.steps, frames.len());
    assert_eq!(ours.failures, 0);
    assert_eq!(ours.ghost_picks, 0);
    assert!(ours.rmse() < 0.08, "rmse {}", ours.rmse());
    assert!(ours.max_err < 0.6, "max error {}", ours.max_err);
    assert!(
        base.failures > 20,
        "circle baseline failures {}",
        base.failures
    );
    assert!(base.rmse() > 2.0 * ours.rmse());
    assert!(
        front.ghost_picks > 100,
        "front-vector-only ghosts {}",
        front.ghost_picks
    );
}

#[test]
fn perception_walk_two_robots_has_no_ghosts_over_eight_seeds() {
    let (start, wps) = scenario_route();
    let frames = walk(start, &wps, SPEED, 2, 0.6);
    for seed in 1..=8 {
        let s = run(&frames, cfg(Method::RegionTwoPhase), seed, None);
        // Seen: 0 / 0 every seed, max error 0.41 m.
        assert_eq!((s.failures, s.ghost_picks), (0, 0), "seed {seed}");
        assert!(s.max_err < 0.6, "seed {seed}: max {}", s.max_err);
    }
}

#[test]
fn near_the_robots_line_ours_has_no_failures_or_ghost_picks_and_the_baselines_do() {
    let mut walked = 0.0;
    let mut min_line = f64::INFINITY;
    let (mut base_failures, mut front_ghosts) = (0, 0);
    for (route, seed) in [(sharp_route(), 2), (uturn_route(), 3)] {
        let (start, wps) = route;
        let frames = walk(start, &wps, SPEED, 2, 0.6);
        walked += frames.len() as f64 * DT * SPEED;
        let ours = run(&frames, cfg(Method::RegionTwoPhase), seed, None);
        let base = run(&frames, cfg(Method::CircleIntersection), seed, None);
        let front = run(&frames, cfg(Method::FrontVectorOnly), seed, None);
        let velocity = run(&frames, cfg(Method::VelocityOnly), seed, None);
        eprintln!(
            "ours f {} g {} rmse {:.3} | circle f {} g {} rmse {:.3} | front g {} rmse {:.3} | velocity g {} rmse {:.3} | line {:.2}",
            ours.failures, ours.ghost_picks, ours.rmse(), base.failures, base.ghost_picks, base.rmse(),
            front.ghost_picks, front.rmse(), velocity.ghost_picks, velocity.rmse(), ours.min_line_dist
        );
        assert_eq!(ours.failures, 0);
        assert_eq!(ours.ghost_picks, 0);
        assert!(ours.rmse() < 0.08, "rmse {}", ours.rmse());
        assert!(ours.rmse() <= base.rmse());
        min_line = min_line.min(ours.min_line_dist);
        base_failures += base.failures;
        front_ghosts += front.ghost_picks;
    }
    // Seen: sharp turns, 102 m, person to 1.56 m behind the line: ours
    // 0 / 0 / 0.048 m; circle 46 failures, 2212 ghosts; front-vector-only
    // 2166 ghosts. U-turns (the team turns with the person): all 0.
    assert!(walked > 190.0, "walked {walked} m");
    assert!(min_line < 0.0, "the walks must cross the robots' line");
    assert!(
        base_failures > 20,
        "circle baseline failures {base_failures}"
    );
    assert!(front_ghosts > 100);
}

/// A stationary team (bar on the x-axis, robots at ±0.6 m, `v_front` +y)
/// and a person who walks in along `path` at 0.7 m/s and then stands at
/// its end for `stand_s`.
fn standing_frames(path: &[Vec2], stand_s: f64) -> Vec<Frame> {
    let anchors = vec![Vec2::new(-W / 2.0, 0.0), Vec2::new(W / 2.0, 0.0)];
    let mut frames = Vec::new();
    let mut t = 0.0;
    let mut push = |p: Vec2| {
        t += DT;
        frames.push(Frame {
            t,
            truth: p,
            anchors: anchors.clone(),
            v_front: Vec2::new(0.0, 1.0),
            p_mid: Vec2::zeros(),
        });
    };
    let mut p = path[0];
    for &wp in &path[1..] {
        while (wp - p).norm() > SPEED * DT {
            p += (wp - p).normalize() * SPEED * DT;
            push(p);
        }
    }
    for _ in 0..(stand_s / DT) as usize {
        push(p);
    }
    frames
}

#[test]
fn a_person_standing_beside_a_stationary_team_keeps_its_side() {
    // The ambiguous case of a stuck team: the ranges are the same from
    // both sides of the robots' line, only the history tells. The person
    // walks in from the front and stops 1.2 m beyond robot 1, in front of
    // the line or (after crossing it) behind it, and stands for 60 s.
    let v = |x: f64, y: f64| Vec2::new(x, y);
    let cases = [
        ("behind, 5 deg", vec![v(1.8, 3.0), v(1.8, -0.15)]),
        ("behind, 10 deg", vec![v(1.8, 3.0), v(1.8, -0.3)]),
        ("behind, 20 deg", vec![v(1.8, 3.0), v(1.8, -0.6)]),
        ("front, 5 deg", vec![v(1.8, 3.0), v(1.8, 0.15)]),
        ("front, 10 deg", vec![v(1.8, 3.0), v(1.8, 0.3)]),
        ("on the line", vec![v(1.8, 3.0), v(1.8, 0.0)]),
        ("walks out along the line", vec![v(4.0, 0.3), v(1.4, 0.3)]),
    ];
    for (name, path) in cases {
        let frames = standing_frames(&path, 60.0);
        for seed in 1..=3 {
            let s = evaluate(
                &frames,
                cfg(Method::RegionTwoPhase),
                &RangeModel::clean(0.05),
                seed,
                None,
            );
            eprintln!(
                "{name} seed {seed}: f {} g {} rmse {:.3} max {:.2}",
                s.failures,
                s.ghost_picks,
                s.rmse(),
                s.max_err
            );
            // A failure here is a coasting step: the per-range NLOS test
            // flagged a clean range (seen: 1 step in 27 000).
            assert_eq!(s.ghost_picks, 0, "{name} seed {seed}");
            assert!(
                s.failures <= 2,
                "{name} seed {seed}: {} failures",
                s.failures
            );
            assert!(s.max_err < 1.0, "{name} seed {seed}: max {}", s.max_err);
        }
    }
}

#[test]
fn three_robots_with_one_nlos_anchor_stay_within_1_5x_of_the_clean_rmse() {
    let (start, wps) = scenario_route();
    let frames = walk(start, &wps, SPEED, 3, 0.6);
    let clean = run(&frames, cfg(Method::RegionTwoPhase), 5, None);
    assert_eq!(clean.failures, 0);
    for robot in [0, 2] {
        let biased = run(
            &frames,
            cfg(Method::RegionTwoPhase),
            5,
            Some((robot, 0.1, 0.5)),
        );
        let ratio = biased.rmse() / clean.rmse();
        eprintln!(
            "robot {robot}: clean {:.4} biased {:.4} ratio {ratio:.3}",
            clean.rmse(),
            biased.rmse()
        );
        assert!(ratio < 1.5, "robot {robot}: ratio {ratio}");
        assert_eq!(biased.failures, 0);
    }
    // Seen: clean 0.081 m; robot 0 biased 0.083 m (1.02x), robot 2 biased
    // 0.076 m (0.94x). Without the residual test the bias goes straight
    // into the estimate.
    let plain = run(
        &frames,
        cfg(Method::CircleIntersection),
        5,
        Some((2, 0.1, 0.5)),
    );
    assert!(plain.rmse() > clean.rmse());
}

#[test]
fn four_robots_beat_two_and_shrug_off_an_nlos_anchor() {
    let (start, wps) = scenario_route();
    let two = run(
        &walk(start, &wps, SPEED, 2, 0.6),
        cfg(Method::RegionTwoPhase),
        7,
        None,
    );
    let frames = walk(start, &wps, SPEED, 4, 0.6);
    let clean = run(&frames, cfg(Method::RegionTwoPhase), 7, None);
    let nlos = run(&frames, cfg(Method::RegionTwoPhase), 7, Some((3, 0.1, 0.3)));
    eprintln!(
        "two {:.4} four {:.4} four+nlos {:.4} ghosts {} {}",
        two.rmse(),
        clean.rmse(),
        nlos.rmse(),
        clean.ghost_picks,
        nlos.ghost_picks
    );
    // Seen (seed 7): 2 robots 0.074 m, 4 robots 0.062 m, 4 robots with one
    // anchor +0.3 m on 10% of steps 0.072 m (1.16x); no ghost picks.
    assert_eq!((clean.failures, clean.ghost_picks), (0, 0));
    assert_eq!(nlos.failures, 0);
    assert!(clean.rmse() < two.rmse());
    assert!(nlos.rmse() < 1.5 * clean.rmse());
}

#[test]
fn three_and_four_robots_have_no_failures_or_ghost_picks_up_to_sigma_0_2() {
    // The mirror ambiguity of a pair must not leak into larger teams (a
    // fall-back pair after a rejected range is not the bar, so the
    // two-robot side rules must stay off). Seen: 0 and 0 in every case.
    for n in [3usize, 4] {
        for (k, (_, start, wps)) in routes().into_iter().enumerate() {
            let frames = walk(start, &wps, SPEED, n, 0.6);
            for sigma in [0.05, 0.1, 0.2] {
                let cfg = Config {
                    sigma_m: sigma,
                    ..Config::default()
                };
                let model = RangeModel {
                    nlos_p: 0.1,
                    nlos_bias_m: 0.3,
                    ..RangeModel::clean(sigma)
                };
                let s = evaluate(&frames, cfg, &model, 100 + k as u64, None);
                assert_eq!(
                    (s.failures, s.ghost_picks),
                    (0, 0),
                    "{n} robots, route {k}, sigma {sigma}"
                );
                assert!(
                    s.max_err < 1.5,
                    "{n} robots, route {k}, sigma {sigma}: max {}",
                    s.max_err
                );
            }
        }
    }
}

#[test]
fn a_team_translating_across_its_bar_pointing_at_a_standing_person_keeps_its_side() {
    // The narrow-gap lock-in of the whole pipeline: the bar points nearly at
    // a person standing 6.5 m away while the team translates across it; the
    // mirror image moves at twice the team's speed. Two offsets, 4 seeds.
    let mut ghosts = Vec::new();
    for offset in [0.5, 1.0] {
        let frames = translating_bar_frames(offset);
        for seed in 1..=4 {
            let s = evaluate(
                &frames,
                cfg(Method::RegionTwoPhase),
                &RangeModel::clean(0.05),
                seed,
                None,
            );
            eprintln!(
                "offset {offset} seed {seed}: {} steps, f {} g {} rmse {:.3} max {:.2}",
                s.steps,
                s.failures,
                s.ghost_picks,
                s.rmse(),
                s.max_err
            );
            ghosts.push((offset, seed, s.ghost_picks));
        }
    }
    // Seen: 0 ghost picks in all 8 (RMSE 0.46-0.57 m, max < 2.3 m: the
    // person is 6.5 m out). Before the along-line fallback and the speed
    // limit: 845, 32, 23, 849 / 892, 793, 62, 40. Over seeds 1-12 seed 9
    // still locks onto the mirror at both offsets (README, known limits).
    assert!(ghosts.iter().all(|g| g.2 == 0), "{ghosts:?}");
}

#[test]
fn a_bar_turning_to_point_at_a_far_standing_person_keeps_its_side() {
    // The narrow-gap role reversal of the whole pipeline (seed 1 at
    // 36.7 s): the team turns its bar until it points at a person standing
    // 6.5 m away, 0.1 or 0.25 m off the robots' line, then translates
    // across it, the line moving away from the person. Near the line one
    // step's fix says next to nothing across it (std ~10 m at 0.25 m off),
    // so the side can come only from the track's history and the motion.
    // Bounded: never on the mirror (no ghost picks), never further from the
    // person than the person is from the line plus 1 m (a track left on the
    // line while the line moves away is that far off until the side is
    // decided; one on the mirror is twice that far).
    let mut seen = Vec::new();
    for offset in [0.1, 0.25] {
        let frames = translating_bar_frames(offset);
        assert!(walks::near_line_steps(&frames, 3.0) > 5);
        for seed in 1..=8 {
            let mut recs = Vec::new();
            let s = evaluate(
                &frames,
                cfg(Method::RegionTwoPhase),
                &RangeModel::clean(0.05),
                seed,
                Some(&mut recs),
            );
            // Largest error beyond the person's distance from the line.
            let excess = recs
                .iter()
                .zip(&frames)
                .map(|(r, f)| {
                    let e = (f.anchors[1] - f.anchors[0]).normalize();
                    (r.estimate - r.truth).norm() - e.perp(&(f.truth - f.p_mid)).abs()
                })
                .fold(f64::NEG_INFINITY, f64::max);
            eprintln!(
                "offset {offset} seed {seed}: {} steps, f {} g {} rmse {:.3} p95 {:.2} max {:.2} excess {excess:.2}",
                s.steps,
                s.failures,
                s.ghost_picks,
                s.rmse(),
                s.p95(),
                s.max_err
            );
            seen.push((offset, seed, s.ghost_picks, s.rmse(), s.max_err, excess));
        }
    }
    // Seen: 0 ghost picks in all 16, RMSE 0.17-0.91 m, max 0.53-3.40 m,
    // excess at most 0.32 m. Before (commit 1b314a1): 3 of 16 on the mirror
    // (949-958 ghost picks, RMSE 11 m, max 16.4 m, excess 10.6 m), excess
    // over 1 m in 15 of 16.
    for &(offset, seed, ghosts, rmse, max, excess) in &seen {
        assert_eq!(ghosts, 0, "offset {offset} seed {seed}");
        assert!(rmse < 1.0, "offset {offset} seed {seed}: rmse {rmse}");
        assert!(max < 5.0, "offset {offset} seed {seed}: max {max}");
        assert!(excess < 1.0, "offset {offset} seed {seed}: excess {excess}");
    }
}

#[test]
fn a_person_who_turns_back_past_the_team_under_real_uwb_noise_is_never_mirrored() {
    // Issue 14: real ranging is noisier than the stage is told (σ = 0.1 m
    // against the configured 0.05 m) and has NLOS (+0.2–0.5 m on 5 % of
    // the ranges, as the sim's `[uwb]`). The person walks ahead, stops,
    // turns back and walks past the team beside its bar (0.3–2.5 m
    // beside the line of the walk out: through the robots' line just past
    // a robot, where the ranges tell the least about the side), stops
    // behind it and walks off ahead past the other side.
    let model = RangeModel::nlos(0.10, 0.05);
    let mut seen = Vec::new();
    for offset in [0.3, 0.8, 1.5, 2.5] {
        let (start, legs) = turn_back_legs(offset);
        let frames = walk_legs(start, &legs, SPEED, 2, 0.6);
        assert!(walks::near_line_steps(&frames, 10.0) > 10);
        for seed in 1..=8 {
            let s = evaluate(&frames, cfg(Method::RegionTwoPhase), &model, seed, None);
            eprintln!(
                "offset {offset} seed {seed}: {} steps, f {} ghosts {} (distinct {}) rmse {:.3} p95 {:.3} max {:.2}",
                s.steps, s.failures, s.ghost_picks, s.distinct_ghost_picks, s.rmse(), s.p95(), s.max_err
            );
            seen.push((offset, seed, s));
        }
    }
    // Seen: no lock-in in 32 runs, RMSE 0.082-0.124 m, max 0.28-1.31 m;
    // ghost picks 0 in 31, 7 in one (offset 0.3, seed 7: the person crosses
    // the robots' line 0.6 m past robot 0 at 1 m/s, the track stays on its
    // side for 0.14 s until the side decision mirrors it). Before (the
    // stage at its configured σ, the NLOS test at 4 innovation σ, no
    // reference hold, flip margin 1): 8 of 32 runs on the mirror (924-1073
    // ghost picks, RMSE 1.55-1.75 m, max 3.1-3.3 m), ghost picks in 18.
    let total: usize = seen.iter().map(|s| s.2.distinct_ghost_picks).sum();
    assert!(total <= 10, "{total} ghost picks over {} runs", seen.len());
    for (offset, seed, s) in &seen {
        // A transient before the side decision, never a lock-in (one is
        // ~1000 picks, RMSE > 1.5 m).
        assert!(
            s.distinct_ghost_picks <= 10,
            "offset {offset} seed {seed}: {} ghost picks",
            s.distinct_ghost_picks
        );
        assert!(
            s.failures <= 2,
            "offset {offset} seed {seed}: {} failures",
            s.failures
        );
        assert!(
            s.rmse() < 0.15,
            "offset {offset} seed {seed}: rmse {}",
            s.rmse()
        );
        assert!(
            s.max_err < 2.0,
            "offset {offset} seed {seed}: max {}",
            s.max_err
        );
    }
}

#[test]
fn robots_on_one_bar_keep_the_two_robot_method_and_shrug_off_an_nlos_anchor() {
    // Two, three and four robots evenly on the bar: the ranges are on one line,
    // so the mirror ambiguity is a pair's; fused into the two-robot method
    // they give no ghost pick, and a biased end robot is dropped by its
    // disagreement with the prediction. Two robots have no spare range: a
    // biased one is dropped by the same test, at a lower cut once its robot
    // has been seen to have NLOS (`pair::nlos_update`). Seen (seeds
    // 700-702, σ = 0.05 m): RMSE 2 / 3 / 4 robots 0.046 / 0.045 / 0.042 m
    // clean; with robot 0 +0.3 m on 30 % of the steps 0.054 / 0.051 /
    // 0.045 m (two robots 0.078 m, 1.69x, at one cut for every robot).
    let (clean, biased) = clean_and_robot_0_nlos(0.05);
    let score = |n: usize, model: &RangeModel| team_score(Layout::Bar, n, model);
    let two = score(2, &clean);
    for n in [2, 3, 4] {
        let (c, b) = (score(n, &clean), score(n, &biased));
        assert_eq!((c.failures, c.ghost_picks, b.ghost_picks), (0, 0, 0), "{n}");
        // Two robots' biased walks have one step whose circles do not
        // meet, with or without the weight.
        assert!(b.failures <= usize::from(n == 2), "{n}: {}", b.failures);
        eprintln!("{n} robots: clean {:.4} biased {:.4}", c.rmse(), b.rmse());
        assert!(
            c.rmse() <= two.rmse() * 1.02,
            "{n}: {} vs {}",
            c.rmse(),
            two.rmse()
        );
        assert!(
            b.rmse() < 1.5 * c.rmse(),
            "{n}: {} vs {}",
            b.rmse(),
            c.rmse()
        );
    }
}

/// Clean ranges at `sigma`, and the same with robot 0's range +0.3 m on
/// 30 % of the steps (the bench's team table).
fn clean_and_robot_0_nlos(sigma: f64) -> (RangeModel, RangeModel) {
    let clean = RangeModel::clean(sigma);
    let biased = RangeModel {
        nlos_p: 0.3,
        nlos_bias_m: 0.3,
        nlos_robot: Some(0),
        ..clean
    };
    (clean, biased)
}

/// Ours over the three routes with `n` robots placed by `layout` (seeds
/// 700 + route).
fn team_score(layout: Layout, n: usize, model: &RangeModel) -> Score {
    let mut total = Score {
        min_line_dist: f64::INFINITY,
        ..Score::default()
    };
    for (k, (_, start, wps)) in routes().into_iter().enumerate() {
        let legs: Vec<Leg> = wps.iter().map(|&w| Leg::To(w)).collect();
        let frames = walk_layout(start, &legs, SPEED, n, layout, 0.6);
        total.absorb(&evaluate(
            &frames,
            cfg(Method::RegionTwoPhase),
            model,
            700 + k as u64,
            None,
        ));
    }
    total
}

#[test]
fn a_table_team_shrugs_off_an_nlos_front_corner() {
    // Three robots at a table (front corners, middle of the back edge) and
    // four (its corners). With the person ahead a front corner's range has
    // a redundancy of about 0.2 among three: the residual test misses most
    // of a 0.3 m bias, which moves the fix ~0.5 m sideways; the per-range
    // NLOS test against the prediction drops it. Seen (σ = 0.05 m, robot 0
    // +0.3 m on 30 % of the steps): three robots 0.045 m clean, 0.051 m
    // biased (0.142 m without the test); four 0.038 / 0.040 m.
    let (clean, biased) = clean_and_robot_0_nlos(0.05);
    for n in [3, 4] {
        let (c, b) = (
            team_score(Layout::Table, n, &clean),
            team_score(Layout::Table, n, &biased),
        );
        eprintln!("{n} robots: clean {:.4} biased {:.4}", c.rmse(), b.rmse());
        assert_eq!((c.failures, b.failures, b.ghost_picks), (0, 0, 0), "{n}");
        assert!(
            b.rmse() < 1.5 * c.rmse(),
            "{n}: {} vs {}",
            b.rmse(),
            c.rmse()
        );
    }
}

#[test]
fn only_a_robot_with_nlos_has_its_ranges_judged_at_the_lower_cut() {
    // The NLOS share per robot (`pair.rs`): robot 0 +0.3 m on 30 % of the
    // steps is found long on about a quarter of them; robot 1 and a clean
    // robot 0 stay under the 5 % that lowers the cut. Seen (the perception
    // route, seed 700, after 10 s): with NLOS robot 0 0.23-0.36, robot 1 at
    // most 0.003; clean at most 0.009 / 0.010.
    let (clean, biased) = clean_and_robot_0_nlos(0.05);
    let (_, start, wps) = routes().into_iter().next().unwrap();
    let legs: Vec<Leg> = wps.iter().map(|&w| Leg::To(w)).collect();
    let frames = walk_layout(start, &legs, SPEED, 2, Layout::Bar, 0.6);
    let max_shares = |model: &RangeModel| {
        use rand::SeedableRng;
        let mut per = Perception::new(cfg(Method::RegionTwoPhase), 2).unwrap();
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(700);
        let noise = rand_distr::Normal::new(0.0, 0.05).unwrap();
        let (mut ranges, mut max, mut min0) = (Vec::new(), [0.0f64; 2], f64::INFINITY);
        for (k, f) in frames.iter().enumerate() {
            model.draw(f, &mut rng, noise, &mut ranges);
            per.update(f.t, k as u64, &ranges, f.v_front, f.p_mid);
            if f.t > 10.0 {
                for (m, s) in max.iter_mut().zip(&per.nlos_share) {
                    *m = m.max(*s);
                }
                min0 = min0.min(per.nlos_share[0]);
            }
        }
        eprintln!("max shares {max:?}, robot 0 at least {min0:.3}");
        (max, min0)
    };
    let (clean_max, _) = max_shares(&clean);
    assert!(clean_max.iter().all(|&s| s < 0.05), "{clean_max:?}");
    let (biased_max, biased_min0) = max_shares(&biased);
    assert!(biased_max[1] < 0.05, "{biased_max:?}");
    assert!(biased_min0 > 0.05, "{biased_min0}");
}

#[test]
fn teams_of_three_and_four_never_lock_onto_a_wrong_fix_under_nlos() {
    // Every anchor NLOS (+0.2-0.5 m) at random, over seeds 1-4 of the three
    // routes: σ = 0.05 m with 10 % NLOS, and σ = 0.1 m with 5 % told
    // σ = 0.05 m (real tags). A start on a biased range used to hold a
    // track metres off for a whole walk: four robots at a table (a wrong
    // subset fix, then every consistent range judged by that track) and
    // three on a bar (a start on the robots' line whose side was then a
    // coin toss), 1.3 m RMSE and ~1380 ghost picks on one walk each.
    // Seen after: RMSE bar 2 / bar 3 / bar 4 / table 3 / table 4 0.054 /
    // 0.061 / 0.058 / 0.053 / 0.044 m (σ 0.05) and 0.089 / 0.091 / 0.080 /
    // 0.089 / 0.071 m (σ 0.1); at most 18 ghost picks per team and model,
    // 9 on one walk.
    // Last, NLOS on robot 0 only (30 %): with three on a bar the fit's
    // leverage at that end hid its biases, and a person crossing the line
    // beyond it was followed onto the mirror (748 ghost picks on one walk;
    // `collinear.rs`, `LONG_RANGE_W`).
    for (sigma, nlos_p, robot, max_rmse) in [
        (0.05, 0.1, None, 0.075),
        (0.1, 0.05, None, 0.13),
        (0.05, 0.3, Some(0), 0.075),
    ] {
        let model = RangeModel {
            nlos_p,
            nlos_bias_m: 0.2,
            nlos_bias_max_m: 0.5,
            nlos_robot: robot,
            ..RangeModel::clean(sigma)
        };
        let mut rmse: Vec<f64> = Vec::new();
        for (layout, n) in [
            (Layout::Bar, 2),
            (Layout::Bar, 3),
            (Layout::Bar, 4),
            (Layout::Table, 3),
            (Layout::Table, 4),
        ] {
            let mut total = Score {
                min_line_dist: f64::INFINITY,
                ..Score::default()
            };
            for seed in 1..=4u64 {
                for (k, (_, start, wps)) in routes().into_iter().enumerate() {
                    let legs: Vec<Leg> = wps.iter().map(|&w| Leg::To(w)).collect();
                    let frames = walk_layout(start, &legs, SPEED, n, layout, 0.6);
                    let walk = evaluate(
                        &frames,
                        cfg(Method::RegionTwoPhase),
                        &model,
                        seed * 100 + k as u64,
                        None,
                    );
                    // A lock-in is a walk on the mirror for seconds; a
                    // few ghost picks where the person crosses the line
                    // are a bar's (two robots have them too).
                    assert!(
                        walk.ghost_picks <= 10,
                        "{layout:?} {n}, σ {sigma}, route {k} seed {seed}: {} ghost picks",
                        walk.ghost_picks
                    );
                    total.absorb(&walk);
                }
            }
            let what = format!("{layout:?} {n}, σ {sigma}, NLOS {nlos_p}");
            eprintln!(
                "{what}: rmse {:.4} ghosts {}",
                total.rmse(),
                total.ghost_picks
            );
            assert!(total.rmse() < max_rmse, "{what}: RMSE {}", total.rmse());
            assert!(
                total.ghost_picks <= 25,
                "{what}: {} ghost picks",
                total.ghost_picks
            );
            rmse.push(total.rmse());
        }
        // Four robots at a table against two on a bar, where the stated σ
        // is too small: the σ the ranges show, not the stated one.
        if sigma > 0.05 {
            assert!(
                rmse[4] < 0.85 * rmse[0],
                "table 4 {} vs bar 2 {}",
                rmse[4],
                rmse[0]
            );
        }
    }
}

#[test]
fn a_track_off_along_one_robots_circle_is_not_held_there_by_the_nlos_test() {
    // The realtime default run's lock (`integrated`, 104-129 s): a track
    // that a turn had left 5 m off, on robot 0's circle, so that robot 1's
    // clean range was longer than the track predicted at every step. The
    // NLOS test (README step 7) judged robot 1 by that track, dropped its
    // range as biased and updated with robot 0's alone, which kept the
    // track on that circle for 25 s. A standing person, 8 m out in front
    // of a stationary team and 4 m along its bar; after 2 s the track is
    // moved along robot 0's circle until robot 1 is 1 m nearer to it than
    // to the person.
    let (a, b) = (Vec2::new(0.0, -0.6), Vec2::new(0.0, 0.6));
    let truth = Vec2::new(6.8, -4.2);
    let frames: Vec<Frame> = (0..(32.0 / DT) as usize)
        .map(|k| Frame {
            t: k as f64 * DT,
            truth,
            anchors: vec![a, b],
            v_front: Vec2::new(1.0, 0.0),
            p_mid: Vec2::zeros(),
        })
        .collect();
    // Along robot 0's circle towards robot 1 until robot 1's range is
    // 1 m shorter than the truth's.
    let off = (0..2000)
        .map(|i| a + rot(truth - a, i as f64 * 1e-3))
        .find(|w| (truth - b).norm() - (w - b).norm() > 1.0)
        .unwrap();
    assert!((off - truth).norm() > 3.0, "{off:?}");
    let model = RangeModel::clean(0.05);
    let noise = rand_distr::Normal::new(0.0, model.sigma_m).unwrap();
    let mut ranges = Vec::new();
    for seed in 1..=8 {
        let mut rng = <rand_chacha::ChaCha8Rng as rand::SeedableRng>::seed_from_u64(seed);
        let mut per = Perception::new(cfg(Method::RegionTwoPhase), 2).unwrap();
        let (mut far_s, mut sq_last, mut n_last) = (0.0, 0.0, 0.0);
        for (k, f) in frames.iter().enumerate() {
            if k == (2.0 / DT) as usize {
                per.kf.reset(off, &(Mat2::identity() * 0.01), 0.1);
            }
            model.draw(f, &mut rng, noise, &mut ranges);
            let e = per.update(f.t, k as u64, &ranges, f.v_front, f.p_mid);
            let err = (e.position - truth).norm();
            if f.t > 2.0 && err > 1.0 {
                far_s += DT;
            }
            if f.t > 22.0 {
                sq_last += err * err;
                n_last += 1.0;
            }
        }
        let rmse_last = (sq_last / n_last).sqrt();
        eprintln!(
            "seed {seed}: {far_s:.2} s more than 1 m off, RMSE over the last 10 s {rmse_last:.3} m"
        );
        // Seen: 1.4-3.0 s off (robot 1's NLOS share reaching 0.4), RMSE
        // 0.12-0.17 m at the end. Without the share's bound seed 4 stayed
        // off for 13.7 s.
        assert!(far_s < 8.0, "seed {seed}: {far_s} s off");
        assert!(
            rmse_last < 0.3,
            "seed {seed}: RMSE over the last 10 s {rmse_last}"
        );
    }
}
