//! The walker's local avoidance of what is not in the map the route was
//! planned on: moving obstacles and boxes that appear. A person sees an
//! obstacle coming and, over the next few seconds, bends their walk round
//! it (in front of or behind it, whichever keeps them closest to where they
//! were going), then rejoins the route. A velocity-obstacle search: every
//! candidate velocity is played forward against the obstacles' constant
//! velocities over `HORIZON_S`.

use crate::Vec2;
use tandem_map::{Map, Shape};

/// How far ahead the walker looks, seconds.
pub const HORIZON_S: f64 = 3.0;

/// Clearance the walker keeps from a moving or appeared obstacle beyond
/// their own radius, metres: people pass a moving object with about half
/// a metre to spare.
pub const PASS_CLEARANCE_M: f64 = 0.5;

/// Time step of the look-ahead, seconds.
const STEP_S: f64 = 0.1;

/// Candidate headings: the preferred one turned by up to this, degrees,
/// in `HEADING_STEP_DEG` steps each way.
const MAX_TURN_DEG: f64 = 120.0;
const HEADING_STEP_DEG: f64 = 15.0;

/// Candidate speeds as fractions of the walking speed (a person slows or
/// stops to let something pass, and never runs from it).
const SPEED_FRACTIONS: [f64; 3] = [1.0, 0.6, 0.3];

/// An obstacle the route does not know: its shape now and its velocity.
pub type Other<'a> = (&'a Shape, Vec2);

/// How far a walker at `p` keeping velocity `v` stays beyond what it owes
/// each of `others` (keeping their velocities) over the horizon, metres;
/// negative when it comes closer than that. It owes an obstacle
/// `PASS_CLEARANCE_M`, or, when it is already closer (a box dropped beside
/// them), the clearance it has now: walking away from something already
/// near, or standing beside something still, is then safe, and only
/// closing in further is not. Clearance is centre to surface minus
/// `radius`, checked from one step ahead on.
pub fn margin<'a>(
    p: Vec2,
    v: Vec2,
    radius: f64,
    others: impl Iterator<Item = Other<'a>> + Clone,
) -> f64 {
    let steps = (HORIZON_S / STEP_S).round() as usize;
    let mut worst = f64::INFINITY;
    for (shape, u) in others {
        let owed = PASS_CLEARANCE_M.min(shape.distance(p) - radius);
        for k in 1..=steps {
            let t = k as f64 * STEP_S;
            // The obstacle moved by u·t: the same as the walker by −u·t.
            let d = shape.distance(p + (v - u) * t) - radius;
            worst = worst.min(d - owed);
        }
    }
    worst
}

/// Rounding allowance of `margin`'s zero, metres: standing still beside a
/// still box keeps exactly what is owed.
const MARGIN_TOLERANCE_M: f64 = 1e-9;

/// The walker stays in the free map for the first second at `v`.
fn stays_in_map(map: &Map, p: Vec2, v: Vec2, radius: f64) -> bool {
    (1..=10).all(|k| map.is_free(p + v * (k as f64 * STEP_S), radius))
}

/// Sideways deviation from the preferred velocity costs this many times
/// as much as the same shortfall along it: a walker slows, waits or bends
/// their walk a little to let something pass rather than stepping far
/// aside.
const LATERAL_WEIGHT: f64 = 4.0;

/// The velocity to walk at: `None` when `preferred` keeps the clearance
/// `margin` asks of every obstacle over the horizon (walk on as planned,
/// or stand); else, among headings round `preferred` (all round when it
/// is zero) at fractions of `speed`, the one that keeps it and is
/// cheapest (`LATERAL_WEIGHT`), or, when none does (something is closing
/// in faster than the walker can step away), the one with the largest
/// margin.
pub fn choose<'a>(
    map: &Map,
    p: Vec2,
    preferred: Vec2,
    speed: f64,
    radius: f64,
    others: impl Iterator<Item = Other<'a>> + Clone,
) -> Option<Vec2> {
    if others.clone().next().is_none()
        || margin(p, preferred, radius, others.clone()) >= -MARGIN_TOLERANCE_M
    {
        return None;
    }
    let n = preferred.norm();
    let (along, base, max_turn) = if n > 1e-9 {
        (preferred / n, preferred.y.atan2(preferred.x), MAX_TURN_DEG)
    } else {
        (Vec2::new(1.0, 0.0), 0.0, 180.0)
    };
    let across = Vec2::new(-along.y, along.x);
    let turns = (max_turn / HEADING_STEP_DEG) as i32;
    let mut best_safe: Option<(f64, Vec2)> = None;
    let mut best_any = (f64::NEG_INFINITY, Vec2::zeros());
    let mut consider = |v: Vec2| {
        if !stays_in_map(map, p, v, radius) {
            return;
        }
        let c = margin(p, v, radius, others.clone());
        if c >= -MARGIN_TOLERANCE_M {
            let d = v - preferred;
            let cost = d.dot(&along).powi(2) + LATERAL_WEIGHT * d.dot(&across).powi(2);
            if best_safe.is_none_or(|(m, _)| cost < m) {
                best_safe = Some((cost, v));
            }
        } else if c > best_any.0 {
            best_any = (c, v);
        }
    };
    consider(Vec2::zeros());
    for f in SPEED_FRACTIONS {
        for i in -turns..=turns {
            let a = base + (i as f64 * HEADING_STEP_DEG).to_radians();
            consider(Vec2::new(a.cos(), a.sin()) * (speed * f));
        }
    }
    Some(best_safe.map_or(best_any.1, |(_, v)| v))
}

#[cfg(test)]
mod tests {
    use super::*;

    fn disc(x: f64, y: f64, r: f64) -> Shape {
        Shape::Disc {
            center: Vec2::new(x, y),
            radius: r,
        }
    }

    #[test]
    fn nothing_near_means_walk_on() {
        let map = Map::open([0.0, 0.0], [20.0, 10.0]);
        let far = disc(15.0, 9.0, 0.5);
        let others = [(&far, Vec2::new(0.0, -0.1))];
        let v = choose(
            &map,
            Vec2::new(2.0, 5.0),
            Vec2::new(1.0, 0.0),
            1.0,
            0.25,
            others.iter().copied(),
        );
        assert_eq!(v, None);
    }

    /// A walker at `p` wanting `preferred` (at `speed`) beside a disc
    /// moving at `u`, 10 s in 0.02 s steps: where they end, the least
    /// clearance they had, and whether they ever left `preferred`.
    fn walk_past(
        mut obstacle: Shape,
        u: Vec2,
        mut p: Vec2,
        preferred: Vec2,
        speed: f64,
    ) -> (Vec2, f64, bool) {
        let map = Map::open([0.0, 0.0], [20.0, 10.0]);
        let (mut closest, mut deflected, dt) = (f64::INFINITY, false, 0.02);
        for _ in 0..500 {
            let once = std::iter::once((&obstacle, u));
            let v = match choose(&map, p, preferred, speed, 0.25, once) {
                Some(v) => {
                    deflected = true;
                    v
                }
                None => preferred,
            };
            p += v * dt;
            obstacle = obstacle.translated(u * dt);
            closest = closest.min(obstacle.distance(p) - 0.25);
        }
        (p, closest, deflected)
    }

    #[test]
    fn a_disc_crossing_ahead_is_passed_with_clearance() {
        // A disc coming down across the walker's line, meeting it at x = 5.
        let (p, closest, deflected) = walk_past(
            disc(5.0, 8.0, 1.0),
            Vec2::new(0.0, -1.0),
            Vec2::new(2.0, 5.0),
            Vec2::new(1.0, 0.0),
            1.0,
        );
        assert!(deflected, "walked straight on");
        // Walking straight the walker's centre would have met the disc's.
        assert!(closest > 0.3, "came within {closest} m of the disc");
        assert!(p.x > 8.0, "stuck at {p:?}");
    }

    #[test]
    fn a_standing_walker_steps_out_of_the_way() {
        // A disc coming down onto a person standing at (5, 5).
        let (_, closest, _) = walk_past(
            disc(5.0, 8.0, 1.0),
            Vec2::new(0.0, -0.5),
            Vec2::new(5.0, 5.0),
            Vec2::zeros(),
            0.7,
        );
        assert!(closest > 0.3, "came within {closest} m of the disc");
    }

    #[test]
    fn a_box_dropped_within_the_pass_clearance_does_not_freeze_the_walker() {
        // A still box appears 0.3 m behind a walker heading on in +x, and
        // 0.3 m beside one standing: both are safe as they are.
        let map = Map::open([0.0, 0.0], [20.0, 10.0]);
        let behind = Shape::Box {
            center: Vec2::new(0.975, 5.0),
            half_extents: Vec2::new(0.475, 1.0),
            angle: 0.0,
        };
        let still = Vec2::zeros();
        let walker = Vec2::new(2.0, 5.0);
        let on = |preferred: Vec2| {
            choose(
                &map,
                walker,
                preferred,
                1.0,
                0.25,
                std::iter::once((&behind, still)),
            )
        };
        assert_eq!(on(Vec2::new(1.0, 0.0)), None, "walking away is safe");
        assert_eq!(
            on(Vec2::zeros()),
            None,
            "standing beside a still box is safe"
        );
        // Walking into it is not: the walker turns away or stops.
        let v = on(Vec2::new(-1.0, 0.0)).expect("must react");
        assert!(v.x >= -1e-9, "walks into the box: {v:?}");
        let (end, _, _) = walk_past(behind, still, walker, Vec2::new(1.0, 0.0), 1.0);
        assert!(end.x > 10.0, "frozen at {end:?}");
    }

    #[test]
    fn when_every_way_is_short_of_clearance_the_most_distant_wins() {
        let map = Map::open([0.0, 0.0], [20.0, 10.0]);
        // Already 0.2 m from a disc coming straight at the walker.
        let near = disc(3.45, 5.0, 1.0);
        let v = choose(
            &map,
            Vec2::new(2.0, 5.0),
            Vec2::new(1.0, 0.0),
            1.0,
            0.25,
            std::iter::once((&near, Vec2::new(-1.0, 0.0))),
        )
        .expect("must react");
        assert!(v.x < 0.0, "walks into the disc: {v:?}");
    }
}
