//! Seeded walks through the whole [`Perception`] with a tiny range
//! simulator: true 3D range (Δz = 0.6 m) plus N(0, σ²), optional NLOS bias.
//! The sim-driver's UWB model lives elsewhere; this crate must not use it.

use crate::*;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rand_distr::Normal;

const DT: f64 = 0.02;
const W: f64 = 1.2;
const FOLLOW: f64 = 1.5;

/// One step of a walk: the person's true position and the team.
#[derive(Clone, Debug)]
struct Frame {
    t: f64,
    truth: Vec2,
    anchors: Vec<Vec2>,
    v_front: Vec2,
    p_mid: Vec2,
}

fn rot(v: Vec2, a: f64) -> Vec2 {
    let (s, c) = a.sin_cos();
    Vec2::new(c * v.x - s * v.y, s * v.x + c * v.y)
}

fn wrap(a: f64) -> f64 {
    (a + std::f64::consts::PI).rem_euclid(std::f64::consts::TAU) - std::f64::consts::PI
}

/// The person walks the polyline at `speed`. The team (a bar of width `W`
/// across its direction of travel) reacts with a delay: it steers its
/// centre towards `FOLLOW` m behind where the person was `REACTION_S` ago,
/// along the person's walking direction then, and turns its heading
/// towards its own direction of travel at a limited rate. At a sharp turn
/// or a U-turn the person therefore walks past the team, close to and
/// across the robots' line.
fn walk(
    start: Vec2,
    waypoints: &[Vec2],
    speed: f64,
    n_robots: usize,
    turn_rate: f64,
) -> Vec<Frame> {
    const REACTION_S: f64 = 1.0;
    let delay = (REACTION_S / DT) as usize;
    let mut p = start;
    let mut heading_h = 0.0f64;
    let mut history: Vec<(Vec2, f64)> = Vec::new();
    let mut c = start - Vec2::new(FOLLOW, 0.0);
    let mut psi = 0.0f64;
    let mut frames = Vec::new();
    let mut t = 0.0;
    for &wp in waypoints {
        while (wp - p).norm() > speed * DT {
            let dir = (wp - p).normalize();
            p += dir * speed * DT;
            heading_h += wrap(dir.y.atan2(dir.x) - heading_h) * (DT / 0.3);
            history.push((p, heading_h));
            let (p_then, h_then) = history[history.len().saturating_sub(delay + 1)];
            let goal = p_then - Vec2::new(h_then.cos(), h_then.sin()) * FOLLOW;
            let mut v = (goal - c) * 1.0;
            if v.norm() > 1.1 {
                v = v.normalize() * 1.1;
            }
            c += v * DT;
            if v.norm() > 0.2 {
                let want = v.y.atan2(v.x);
                psi += wrap(want - psi).clamp(-turn_rate * DT, turn_rate * DT);
            }
            let front = Vec2::new(psi.cos(), psi.sin());
            let across = rot(front, std::f64::consts::FRAC_PI_2) * (W / 2.0);
            // The planner keeps the robots R_total = 1 m from the person:
            // the team backs away when the person walks past it.
            for end in [c + across, c - across] {
                let gap = end - p;
                if gap.norm() < 1.0 {
                    c += gap.normalize() * (1.0 - gap.norm());
                }
            }
            let anchors = match n_robots {
                2 => vec![c + across, c - across],
                3 => vec![c + across, c - across, c - front * 0.6],
                _ => vec![
                    c + across,
                    c - across,
                    c + across - front * 0.8,
                    c - across - front * 0.8,
                ],
            };
            t += DT;
            frames.push(Frame {
                t,
                truth: p,
                anchors,
                v_front: front,
                p_mid: c,
            });
        }
    }
    frames
}

/// The `perception` scenario's route (scenarios/perception.toml).
fn scenario_route() -> (Vec2, Vec<Vec2>) {
    let wps = [
        [34.0, 4.0],
        [36.0, 14.0],
        [30.0, 26.0],
        [8.0, 26.0],
        [5.0, 14.0],
        [14.0, 9.0],
        [28.0, 20.0],
        [36.0, 27.0],
    ];
    (
        Vec2::new(3.5, 4.0),
        wps.iter().map(|w| Vec2::new(w[0], w[1])).collect(),
    )
}

/// A second route with sharp turns and two U-turns, for passes close to
/// (and across) the robots' line.
fn sharp_route() -> (Vec2, Vec<Vec2>) {
    let wps = [
        [20.0, 0.0],
        [8.0, 6.0],
        [25.0, 10.0],
        [25.0, 25.0],
        [10.0, 15.0],
        [30.0, 15.0],
    ];
    (
        Vec2::new(1.5, 0.0),
        wps.iter().map(|w| Vec2::new(w[0], w[1])).collect(),
    )
}

#[derive(Clone, Debug, Default)]
struct Score {
    steps: usize,
    failures: usize,
    ghost_picks: usize,
    sq_err: f64,
    sq_raw_err: f64,
    n_raw: usize,
    max_err: f64,
    min_line_dist: f64,
}

impl Score {
    fn rmse(&self) -> f64 {
        (self.sq_err / self.steps as f64).sqrt()
    }
}

/// Runs `method` over `frames`; `nlos`: (robot, probability, bias).
fn run(frames: &[Frame], cfg: Config, seed: u64, nlos: Option<(usize, f64, f64)>) -> Score {
    let n = frames[0].anchors.len();
    let sigma = cfg.sigma_m;
    let mut per = Perception::new(cfg, n).unwrap();
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let noise = Normal::new(0.0, sigma).unwrap();
    let mut ranges = Vec::with_capacity(n);
    let mut s = Score {
        min_line_dist: f64::INFINITY,
        ..Score::default()
    };
    for (k, f) in frames.iter().enumerate() {
        ranges.clear();
        for (i, a) in f.anchors.iter().enumerate() {
            let mut d = ((f.truth - a).norm_squared() + 0.36).sqrt() + rng.sample(noise);
            if let Some((robot, p, bias)) = nlos {
                if robot == i && rng.random::<f64>() < p {
                    d += bias;
                }
            }
            ranges.push(RangeMeasurement {
                robot_id: i as u32,
                anchor: *a,
                range_3d_m: d,
            });
        }
        let e = per.update(f.t, k as u64, &ranges, f.v_front, f.p_mid);
        assert!(e
            .position
            .iter()
            .chain(e.velocity.iter())
            .all(|v| v.is_finite()));
        // Signed distance from the robots' line, positive in front.
        s.min_line_dist = s.min_line_dist.min((f.truth - f.p_mid).dot(&f.v_front));
        s.steps += 1;
        match e.chosen {
            None => s.failures += 1,
            Some(i) => {
                let raw = e.candidates[i];
                s.sq_raw_err += (raw - f.truth).norm_squared();
                s.n_raw += 1;
                if e.n_candidates == 2 {
                    let other = e.candidates[1 - i];
                    if (other - f.truth).norm() < (raw - f.truth).norm() {
                        s.ghost_picks += 1;
                    }
                }
            }
        }
        if e.initialised {
            let err = (e.position - f.truth).norm();
            s.sq_err += err * err;
            s.max_err = s.max_err.max(err);
        }
    }
    s
}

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
    // velocity-only 10 ghosts, 0.161 m; front-vector-only 0 ghosts. U-turns,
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

/// Two U-turns: the person walks back past the team.
fn uturn_route() -> (Vec2, Vec<Vec2>) {
    let wps = [
        [20.0, 0.0],
        [20.0, 2.0],
        [2.0, 2.0],
        [2.0, 4.5],
        [22.0, 4.5],
        [22.0, 20.0],
        [5.0, 20.0],
    ];
    (
        Vec2::new(1.5, 0.0),
        wps.iter().map(|w| Vec2::new(w[0], w[1])).collect(),
    )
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
