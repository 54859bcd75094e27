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
fn perception_walk_with_two_robots_has_no_failures_and_no_ghost_picks() {
    let (start, wps) = scenario_route();
    let frames = walk(start, &wps, 1.0, 2, 0.6);
    let ours = run(&frames, cfg(Method::RegionTwoPhase), 1, None);
    // 127 m, 6359 steps; seen: RMSE 0.078 m, raw candidate RMSE 0.22 m.
    assert_eq!(ours.steps, frames.len());
    assert!(frames.len() as f64 * DT > 120.0);
    assert_eq!(ours.failures, 0);
    assert_eq!(ours.ghost_picks, 0);
    assert!(ours.rmse() < 0.1, "rmse {}", ours.rmse());
    assert!(ours.max_err < 0.4, "max error {}", ours.max_err);
}

#[test]
fn near_the_robots_line_ours_has_no_failures_or_ghost_picks_and_the_baselines_do() {
    let mut walked = 0.0;
    let mut min_line = f64::INFINITY;
    let (mut base_failures, mut velocity_ghosts) = (0, 0);
    for (route, seed) in [(sharp_route(), 2), (uturn_route(), 3)] {
        let (start, wps) = route;
        let frames = walk(start, &wps, 1.0, 2, 0.6);
        walked += frames.len() as f64 * DT;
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
        assert!(ours.rmse() < 0.15, "rmse {}", ours.rmse());
        assert!(ours.rmse() < base.rmse());
        min_line = min_line.min(ours.min_line_dist);
        base_failures += base.failures;
        velocity_ghosts += velocity.ghost_picks;
    }
    // Seen: sharp turns, 102 m, person to 0.37 m behind the robots' line:
    // ours 0 / 0 / 0.099 m; circle 217 failures, 85 ghosts, 0.248 m;
    // velocity-only 5 ghosts, 0.122 m; front-vector-only 0 ghosts. U-turns,
    // 93 m: ours 0 / 0 / 0.094 m; circle 84 failures, 0.120 m.
    assert!(walked > 190.0, "walked {walked} m");
    assert!(min_line < 0.0, "the walks must cross the robots' line");
    assert!(
        base_failures > 100,
        "circle baseline failures {base_failures}"
    );
    assert!(velocity_ghosts > 0);
}

#[test]
fn three_robots_with_one_nlos_anchor_stay_within_1_5x_of_the_clean_rmse() {
    let (start, wps) = scenario_route();
    let frames = walk(start, &wps, 1.0, 3, 0.6);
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
        &walk(start, &wps, 1.0, 2, 0.6),
        cfg(Method::RegionTwoPhase),
        7,
        None,
    );
    let frames = walk(start, &wps, 1.0, 4, 0.6);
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
            let frames = walk(start, &wps, 1.0, n, 0.6);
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
