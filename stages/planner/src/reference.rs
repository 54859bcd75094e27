//! Reference generation for the supervisor's modes (DESIGN sections 5 and
//! 6, paper 3.3): `p_ref(k)` and the desired bar offset for every step.

use crate::config::Config;
use serde::{Deserialize, Serialize};
use tandem_map::{polyline_projection, Vec2};

/// What the supervisor's `Directive` asks of the planner.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
#[serde(tag = "mode", rename_all = "lowercase")]
pub enum Mode {
    /// Follow the person at `d_safe_m` behind the forecast mean (default),
    /// or farther when a walker's speed needs it (`follow_distance`).
    #[default]
    Follow,
    /// The person stopped: a rendezvous term towards their last position
    /// replaces tracking (weight `w_rendezvous`); risk stays on (paper 3.3.1).
    Wait { target: Vec2 },
    /// Redirect: follow a given reference path (e.g. A* to the person's new
    /// goal) at `track_speed_mps` (paper 3.3.2).
    Track { path: Vec<Vec2> },
    /// Role reversal: lead along the path at `lead_speed_mps`, slowing when
    /// the person falls more than `lead_max_gap_m` behind; the person follows,
    /// so risk still applies (paper 3.3.3).
    Lead { path: Vec<Vec2> },
}

/// State the reference depends on.
pub struct ReferenceInput<'a> {
    /// Formation centre now.
    pub com: Vec2,
    /// Robot N−1 minus robot 0 now.
    pub bar: Vec2,
    pub human_position: Vec2,
    pub human_velocity: Vec2,
    /// Predicted human position at steps 1..=H (forecast mean, or the
    /// constant-velocity prediction for the baseline).
    pub prediction: &'a [Vec2],
}

pub(crate) fn unit_or(v: Vec2, fallback: Vec2) -> Vec2 {
    let n = v.norm();
    if n > 1e-9 {
        v / n
    } else {
        fallback
    }
}

/// Bar offset of length `w` across `dir`, on the side of the current bar so
/// the formation never flips by 180°.
fn across(dir: Vec2, bar: Vec2, w: f64) -> Vec2 {
    let perp = Vec2::new(-dir.y, dir.x);
    if perp.dot(&bar) >= 0.0 {
        perp * w
    } else {
        -perp * w
    }
}

/// Rate at which the desired bar turns over the horizon in follow mode,
/// rad/s: at half the top speed, robots 0.6 m from the centre turn the
/// bar at 0.67 rad/s (90° in 2.4 s). A person who turns a corner turns the
/// desired bar at once; asking for all of it from the next step makes the
/// formation term jump by ~100 for the seconds the team needs to turn, as
/// a stuck team's would.
fn bar_turn_rate(cfg: &Config) -> f64 {
    0.5 * cfg.v_max_mps / (0.5 * cfg.bar_length_m).max(1e-3)
}

/// `desired` (a bar offset), turned back towards the current bar's
/// direction so that it is at most `max_angle` from it.
fn turn_at_most(desired: Vec2, bar_dir: Vec2, max_angle: f64) -> Vec2 {
    let w = desired.norm();
    let cross = bar_dir.x * desired.y - bar_dir.y * desired.x;
    let angle = cross.atan2(bar_dir.dot(&desired));
    if angle.abs() <= max_angle {
        return desired;
    }
    let a = max_angle.copysign(angle);
    let (sin, cos) = a.sin_cos();
    Vec2::new(
        bar_dir.x * cos - bar_dir.y * sin,
        bar_dir.x * sin + bar_dir.y * cos,
    ) * w
}

/// A predicted displacement (person → forecast mean) shorter than this
/// gives no direction of travel, m: a standing person's forecast mean
/// wanders by several centimetres, and a direction read from that noise
/// swings `p_ref` round the person (and drags the team along its own bar
/// towards them).
const MIN_CHORD_M: f64 = 0.3;
/// A person whose velocity is within acos(this) (60°) of the direction to
/// the formation walks towards it.
const APPROACH_COS: f64 = 0.5;
/// Below this estimated speed the person stands (m/s); a standing person's
/// velocity estimate jitters up to about this.
const STAND_SPEED_MPS: f64 = 0.1;
/// From this speed on the person walks (m/s); between the two the
/// direction of travel blends from "as seen from the team" to "where they
/// walk", so `p_ref` never jumps as they start or stop.
const WALK_SPEED_MPS: f64 = 0.35;

/// How long the team takes to start backing off from a person who turned
/// round, s: in the `perception` walk's hairpins perception's velocity
/// estimate crosses zero 0.2–0.3 s after the person turns on the spot, and
/// the plan starts braking in the next cycle.
const TURN_REACTION_S: f64 = 0.3;

/// The follow distance for a person walking at `speed`: `D_safe`, or more
/// when that is too close to give way if they turn round. A person who
/// turns on the spot and walks back at their speed closes on the team
/// (still following at that speed) at twice it; the team needs the
/// reaction time at that speed, then brakes at the polygon's acceleration
/// limit until it backs off as fast (`(2v)² / 2a`), and must still keep
/// the person's hard keep-out (`person_keepout_m` plus the robot radius and
/// margin, from the footprint's axis). A person faster than the team can
/// back off is counted at that speed: more distance does not help against
/// them (the keep-out and the give-way disc bound how close they come).
pub fn follow_distance(cfg: &Config, speed: f64) -> f64 {
    let inscribed = (std::f64::consts::PI / cfg.polygon_sides.max(3) as f64).cos();
    let v = speed.clamp(0.0, cfg.v_max_mps * inscribed);
    let closing = 2.0 * v;
    let keep = cfg.person_keepout_m + cfg.robot_radius_m + cfg.obstacle_margin_m;
    let give_way =
        keep + closing * TURN_REACTION_S + closing * closing / (2.0 * cfg.a_max_mps2 * inscribed);
    if cfg.person_keepout_m > 0.0 {
        cfg.d_safe_m.max(give_way)
    } else {
        cfg.d_safe_m
    }
}

/// Fills `reference` and `offset` (H each) for `mode` and returns the
/// tracking weight to use (`w_e`, or `w_rendezvous` in wait mode).
pub fn fill_reference(
    cfg: &Config,
    mode: &Mode,
    input: &ReferenceInput<'_>,
    reference: &mut [Vec2],
    offset: &mut [Vec2],
) -> f64 {
    let h = reference.len();
    let w = cfg.bar_length_m;
    let bar_dir = unit_or(input.bar, Vec2::new(0.0, 1.0));
    match mode {
        Mode::Follow => {
            fill_follow(cfg, input, reference, offset);
            cfg.weights.w_e
        }
        Mode::Wait { target } => {
            // Rendezvous: stand D_safe short of the person's last position
            // (a table's front edge), bar held as it is.
            let dir = unit_or(*target - input.com, Vec2::new(-bar_dir.y, bar_dir.x));
            let stand = *target - dir * (cfg.d_safe_m + cfg.object_depth_m / 2.0);
            for k in 0..h {
                reference[k] = stand;
                offset[k] = bar_dir * w;
            }
            cfg.weights.w_rendezvous
        }
        Mode::Track { path } => {
            follow_path(
                path,
                input.com,
                input.bar,
                cfg.track_speed_mps,
                cfg.dt_s,
                w,
                reference,
                offset,
            );
            cfg.weights.w_e
        }
        Mode::Lead { path } => {
            // The gap is measured along the guide path: how far the person
            // is behind the team's projection, plus how far off the path
            // they stand. A person already ahead on the path (they walked
            // through a gap the team cannot take and wait beyond it) does
            // not hold the team back; the straight-line distance would,
            // since the path goes around the obstacle.
            let gap = lead_gap(path, input.com, input.human_position);
            let slow = (1.0 - (gap - cfg.lead_max_gap_m) / cfg.lead_max_gap_m).clamp(0.0, 1.0);
            follow_path(
                path,
                input.com,
                input.bar,
                cfg.lead_speed_mps * slow,
                cfg.dt_s,
                w,
                reference,
                offset,
            );
            cfg.weights.w_e
        }
    }
}

/// Follow mode's reference: the person's forecast mean set back along
/// their direction of travel (a standing person: along the line from the
/// team), with the bar across that direction, turned at most at the
/// polygon's rate.
fn fill_follow(
    cfg: &Config,
    input: &ReferenceInput<'_>,
    reference: &mut [Vec2],
    offset: &mut [Vec2],
) {
    let h = reference.len();
    let w = cfg.bar_length_m;
    let bar_dir = unit_or(input.bar, Vec2::new(0.0, 1.0));
    // p_ref(k) = mean(k) − D_safe · (direction of travel at k), set
    // back further along the line from the team for a fast walker
    // (`follow_distance`). The
    // direction is the chord from the person's position to mean(k)
    // where that chord is long enough to mean something, else their
    // velocity; not the step mean(k) − mean(k−1), whose few cm of
    // jitter on a 9 cm step would swing the bar by tens of degrees
    // every cycle. For a standing person it is the direction from
    // the team to them: the team keeps `D_safe` on its own side.
    let speed = input.human_velocity.norm();
    // A person walking back towards the team (a hairpin): the
    // set-back point along their travel lies beyond them, and
    // tracking it drives the team through them. Treat them as
    // standing: the team keeps `D_safe` on its own side and gives way.
    let to_team = input.com - input.human_position;
    let towards_team = input.human_velocity.dot(&to_team) > APPROACH_COS * speed * to_team.norm();
    let walking = if towards_team {
        0.0
    } else {
        ((speed - STAND_SPEED_MPS) / (WALK_SPEED_MPS - STAND_SPEED_MPS)).clamp(0.0, 1.0)
    };
    let seen = unit_or(
        input.human_position - input.com,
        Vec2::new(-bar_dir.y, bar_dir.x),
    );
    let heading = unit_or(input.human_velocity, seen);
    let d_follow = follow_distance(cfg, speed);
    let half_depth_m = cfg.object_depth_m / 2.0;
    let turn_rate = bar_turn_rate(cfg);
    for k in 0..h {
        let m = input.prediction[k];
        let standing = unit_or(m - input.com, seen);
        let chord = m - input.human_position;
        let travel = if chord.norm() > MIN_CHORD_M {
            chord / chord.norm()
        } else {
            heading
        };
        let dir = unit_or(travel * walking + standing * (1.0 - walking), standing);
        // `D_safe` along the direction of travel (paper 3.3); the
        // extra room to give way along the line from the team, so
        // that a person turning a corner does not pull the
        // reference round it (behind a wall the team just passed).
        // A table's centre sits half its depth behind its front edge.
        reference[k] =
            m - dir * (cfg.d_safe_m + half_depth_m) - standing * (d_follow - cfg.d_safe_m);
        offset[k] = turn_at_most(
            across(dir, input.bar, w),
            bar_dir,
            turn_rate * cfg.dt_s * (k + 1) as f64,
        );
    }
}

/// Role reversal's gap between the leading team at `com` and the person,
/// metres: the person's arc-length lag behind the team along `path`
/// (zero when they are ahead) combined with their distance off the path.
fn lead_gap(path: &[Vec2], com: Vec2, person: Vec2) -> f64 {
    if path.len() < 2 {
        return (person - com).norm();
    }
    let (s_team, _) = polyline_projection(path, com);
    let (s_person, off) = polyline_projection(path, person);
    (s_team - s_person).max(0.0).hypot(off)
}

/// References advancing along `path` from the projection of `com` at
/// `speed`, clamped at the path's end; the bar is held across the tangent.
#[allow(clippy::too_many_arguments)]
fn follow_path(
    path: &[Vec2],
    com: Vec2,
    bar: Vec2,
    speed: f64,
    dt: f64,
    w: f64,
    reference: &mut [Vec2],
    offset: &mut [Vec2],
) {
    let bar_dir = unit_or(bar, Vec2::new(0.0, 1.0));
    if path.is_empty() {
        for k in 0..reference.len() {
            reference[k] = com;
            offset[k] = bar_dir * w;
        }
        return;
    }
    if path.len() == 1 {
        let dir = unit_or(path[0] - com, Vec2::new(-bar_dir.y, bar_dir.x));
        for k in 0..reference.len() {
            reference[k] = path[0];
            offset[k] = across(dir, bar, w);
        }
        return;
    }
    let (s0, _) = polyline_projection(path, com);
    for k in 0..reference.len() {
        let (p, tangent) = point_at(path, s0 + speed * dt * (k + 1) as f64);
        reference[k] = p;
        offset[k] = across(tangent, bar, w);
    }
}

/// Point and unit tangent at arc length `s` (clamped to the path).
fn point_at(path: &[Vec2], s: f64) -> (Vec2, Vec2) {
    let mut acc = 0.0;
    let mut last_dir = Vec2::new(1.0, 0.0);
    for seg in path.windows(2) {
        let e = seg[1] - seg[0];
        let l = e.norm();
        if l < 1e-12 {
            continue;
        }
        last_dir = e / l;
        if acc + l >= s {
            let t = ((s - acc) / l).clamp(0.0, 1.0);
            return (seg[0] + e * t, last_dir);
        }
        acc += l;
    }
    (*path.last().expect("non-empty path"), last_dir)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn input(pred: &[Vec2], vel: Vec2) -> ReferenceInput<'_> {
        ReferenceInput {
            com: Vec2::new(0.0, 0.0),
            bar: Vec2::new(0.0, 1.2),
            human_position: Vec2::new(2.0, 0.0),
            human_velocity: vel,
            prediction: pred,
        }
    }

    #[test]
    fn follow_sets_back_by_d_safe_along_travel_with_the_bar_across() {
        let cfg = Config::default();
        let pred: Vec<Vec2> = (1..=20)
            .map(|k| Vec2::new(2.0 + 0.1 * k as f64, 0.0))
            .collect();
        let (mut r, mut o) = (vec![Vec2::zeros(); 20], vec![Vec2::zeros(); 20]);
        let w = fill_reference(
            &cfg,
            &Mode::Follow,
            &input(&pred, Vec2::new(1.0, 0.0)),
            &mut r,
            &mut o,
        );
        assert_eq!(w, cfg.weights.w_e);
        for k in 0..20 {
            let d = follow_distance(&cfg, 1.0);
            assert!((r[k] - (pred[k] - Vec2::new(d, 0.0))).norm() < 1e-12);
            assert!((o[k] - Vec2::new(0.0, 1.2)).norm() < 1e-12);
        }
    }

    /// A team following at `follow_distance` behind a person who turns on
    /// the spot and walks back at the same speed keeps the keep-out, when it
    /// reacts within `TURN_REACTION_S` and then brakes and backs off at the
    /// polygon's limits; slow walkers are followed at `D_safe`.
    #[test]
    fn follow_distance_leaves_room_to_give_way_to_a_person_who_turns_round() {
        let cfg = Config::default();
        assert_eq!(follow_distance(&cfg, 0.0), cfg.d_safe_m);
        assert_eq!(follow_distance(&cfg, 0.4), cfg.d_safe_m);
        let inscribed = (std::f64::consts::PI / cfg.polygon_sides as f64).cos();
        let keep = cfg.person_keepout_m + cfg.robot_radius_m + cfg.obstacle_margin_m;
        for speed in [0.5, 0.6, 0.7] {
            let d0 = follow_distance(&cfg, speed);
            assert!(d0 > cfg.d_safe_m, "{speed} m/s: {d0}");
            // 1-D: the gap, the team's velocity towards the person.
            let (mut gap, mut v_team, dt) = (d0, speed, 1e-3);
            let mut t = 0.0;
            let mut min_gap = gap;
            while t < 10.0 {
                if t >= TURN_REACTION_S {
                    v_team = (v_team - cfg.a_max_mps2 * inscribed * dt).max(-speed);
                }
                gap -= (v_team + speed) * dt;
                min_gap = min_gap.min(gap);
                t += dt;
            }
            assert!(min_gap >= keep - 1e-2, "{speed} m/s: {min_gap} < {keep}");
            assert!(min_gap <= keep + 0.05, "{speed} m/s: {min_gap} (too far)");
        }
        let mut off = cfg.clone();
        off.person_keepout_m = 0.0;
        assert_eq!(follow_distance(&off, 0.7), cfg.d_safe_m);
    }

    #[test]
    fn standing_person_is_approached_to_d_safe_from_our_side() {
        let cfg = Config::default();
        let pred = vec![Vec2::new(2.0, 0.0); 20];
        let (mut r, mut o) = (vec![Vec2::zeros(); 20], vec![Vec2::zeros(); 20]);
        fill_reference(
            &cfg,
            &Mode::Follow,
            &input(&pred, Vec2::zeros()),
            &mut r,
            &mut o,
        );
        assert!((r[19] - Vec2::new(0.5, 0.0)).norm() < 1e-12);
        let w = fill_reference(
            &cfg,
            &Mode::Wait {
                target: Vec2::new(4.0, 0.0),
            },
            &input(&pred, Vec2::zeros()),
            &mut r,
            &mut o,
        );
        assert_eq!(w, cfg.weights.w_rendezvous);
        assert!((r[0] - Vec2::new(2.5, 0.0)).norm() < 1e-12);
    }

    #[test]
    fn a_person_walking_back_at_the_team_is_given_way_not_driven_through() {
        let cfg = Config::default();
        // The team at the origin, the person 2 m ahead walking back at it.
        let pred: Vec<Vec2> = (1..=20)
            .map(|k| Vec2::new(2.0 - 0.07 * k as f64, 0.0))
            .collect();
        let (mut r, mut o) = (vec![Vec2::zeros(); 20], vec![Vec2::zeros(); 20]);
        fill_reference(
            &cfg,
            &Mode::Follow,
            &input(&pred, Vec2::new(-0.7, 0.0)),
            &mut r,
            &mut o,
        );
        for k in 0..20 {
            // The follow distance short of the person on the team's side:
            // never beyond them.
            let d = follow_distance(&cfg, 0.7);
            assert!(
                (r[k] - (pred[k] - Vec2::new(d, 0.0))).norm() < 1e-12,
                "step {k}: {}",
                r[k]
            );
        }
        // The last step backs the team off (the person is 0.6 m from the start).
        assert!(r[19].x < 0.0, "{}", r[19]);
    }

    #[test]
    fn a_standing_persons_jittery_forecast_keeps_the_reference_on_our_side() {
        // Issue 14: a standing person whose forecast mean wanders by up to
        // 8 cm and whose velocity estimate jitters at 0.08 m/s: the
        // reference stays D_safe from them on the line from the team, and
        // never swings round them.
        let cfg = Config::default();
        let mut seed = 7u64;
        let mut jitter = || {
            seed = seed
                .wrapping_mul(6364136223846793005)
                .wrapping_add(1442695040888963407);
            ((seed >> 33) as f64 / (1u64 << 31) as f64 - 0.5) * 0.16
        };
        let pred: Vec<Vec2> = (0..20)
            .map(|_| Vec2::new(2.0 + jitter(), jitter()))
            .collect();
        let (mut r, mut o) = (vec![Vec2::zeros(); 20], vec![Vec2::zeros(); 20]);
        for vel in [Vec2::new(0.08, 0.0), Vec2::new(0.0, -0.08), Vec2::zeros()] {
            fill_reference(&cfg, &Mode::Follow, &input(&pred, vel), &mut r, &mut o);
            for k in 0..20 {
                let expect = pred[k] - (pred[k] / pred[k].norm()) * 1.5;
                assert!(
                    (r[k] - expect).norm() < 1e-9,
                    "step {k}: {} vs {expect}",
                    r[k]
                );
                assert!(
                    r[k].x < 0.7,
                    "step {k}: reference beside the person {}",
                    r[k]
                );
            }
        }
    }

    #[test]
    fn track_advances_along_the_path_and_lead_waits_for_the_person() {
        let cfg = Config::default();
        let path = vec![
            Vec2::new(0.0, 0.0),
            Vec2::new(1.0, 0.0),
            Vec2::new(1.0, 5.0),
        ];
        let pred = vec![Vec2::zeros(); 20];
        let (mut r, mut o) = (vec![Vec2::zeros(); 20], vec![Vec2::zeros(); 20]);
        fill_reference(
            &cfg,
            &Mode::Track { path: path.clone() },
            &input(&pred, Vec2::zeros()),
            &mut r,
            &mut o,
        );
        assert!((r[0] - Vec2::new(0.06, 0.0)).norm() < 1e-12);
        // 20 steps at 0.6 m/s = 1.2 m: 0.2 m up the second leg.
        assert!((r[19] - Vec2::new(1.0, 0.2)).norm() < 1e-9);
        assert!((o[19].norm() - 1.2).abs() < 1e-12 && o[19].y.abs() < 1e-12);
        let mut far = input(&pred, Vec2::zeros());
        far.human_position = Vec2::new(-7.0, 0.0);
        fill_reference(
            &cfg,
            &Mode::Lead { path: path.clone() },
            &far,
            &mut r,
            &mut o,
        );
        assert!(
            r[19].norm() < 1e-12,
            "leader stops when the person is 7 m behind"
        );
        // The person waits 4.1 m away in a straight line (which would slow
        // the team to 63%) but beyond the path's corner, ahead of the team
        // along it: the team leads on at full speed.
        far.human_position = Vec2::new(1.0, 4.0);
        fill_reference(&cfg, &Mode::Lead { path }, &far, &mut r, &mut o);
        assert!(
            (r[19] - Vec2::new(1.0, 0.2)).norm() < 1e-9,
            "leader goes on at full speed: {}",
            r[19]
        );
    }
}
