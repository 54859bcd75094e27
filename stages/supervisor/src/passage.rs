//! `J_passage`: passages narrower than the formation on the path ahead.
//!
//! The paper's high-effort deadlock (4.2.1) is a passage the person walks
//! through but the formation, a rigid bar carried across the direction of
//! travel, cannot: "the controller's objective to maintain formation
//! integrity is in direct conflict with its collision avoidance". The
//! planner only sees this once its 2 s horizon reaches the wall, and then
//! its cost signal (tracking grows as the team stops) is the one a dropped
//! box gives. The alert the paper sends is "High-Effort Maneuver *Ahead*",
//! so the supervisor adds to the cost it judges the cost-to-go of the path
//! the team is asked to follow: along the person's path from the team to
//! the person (the breadcrumbs) and on along the person's velocity, the
//! free width across the direction of travel is sampled, and
//!
//! ```text
//! J_passage = w_passage · max_s max(0, W_form − width(s))²
//! ```
//!
//! with `W_form` = bar length + 2 robot radii. Samples inside an obstacle
//! do not count: a path that runs *through* an obstacle (one that appeared
//! on it, paper 4.2.2) is blocked, not narrow, and is `D_prog`'s case.

use crate::reference::PersonPath;
use crate::Vec2;
use tandem_map::Map;

/// A sample closer than this to an obstacle is inside it (blocked path).
const INSIDE_M: f64 = 0.05;
/// Sphere tracing stops this close to a surface.
const HIT_M: f64 = 1e-3;
const MAX_MARCH_STEPS: usize = 64;

/// Free distance from `p` along the unit direction `n` until an obstacle
/// or wall, at most `max` (sphere tracing on the map's signed distance).
pub(crate) fn free_run(map: &Map, p: Vec2, n: Vec2, max: f64) -> f64 {
    let mut t = 0.0;
    for _ in 0..MAX_MARCH_STEPS {
        let d = map.distance(p + n * t);
        if d <= HIT_M {
            return t;
        }
        t += d;
        if t >= max {
            return max;
        }
    }
    t.min(max)
}

/// True when the ray from `p` along the unit direction `n` meets an
/// obstacle or wall within `max` (sphere tracing; a march that runs out of
/// steps, grazing a surface, is no hit).
fn hits(map: &Map, p: Vec2, n: Vec2, max: f64) -> bool {
    let mut t = 0.0;
    for _ in 0..MAX_MARCH_STEPS {
        let d = map.distance(p + n * t);
        if d <= HIT_M {
            return true;
        }
        t += d;
        if t >= max {
            return false;
        }
    }
    false
}

/// The team is blocked: the straight line from the formation centre
/// towards the person, or the person's path from the team on (the
/// breadcrumbs ahead of the team, then the person), enters an obstacle
/// within `look_m` of the centre. The person walked that path, so an
/// obstacle on it appeared after they passed (a dropped box).
pub(crate) fn blocked(
    map: &Map,
    path: &PersonPath,
    center: Vec2,
    person: Vec2,
    look_m: f64,
    sample_m: f64,
) -> bool {
    if look_m <= 0.0 {
        return false;
    }
    let d = person - center;
    let sep = d.norm();
    if sep > 1e-9 && hits(map, center, d / sep, look_m.min(sep)) {
        return true;
    }
    let mut walked = 0.0;
    let mut prev = center;
    let inside = |a: Vec2, b: Vec2, walked: &mut f64| -> bool {
        let ab = b - a;
        let len = ab.norm();
        if len < 1e-9 {
            return false;
        }
        let mut s = 0.0;
        while s <= len && *walked + s <= look_m {
            if map.distance(a + ab * (s / len)) < 0.0 {
                return true;
            }
            s += sample_m;
        }
        *walked += len;
        false
    };
    if let Some(s_team) = path.arc_length_of(center) {
        for (c, s) in path.crumbs() {
            if walked > look_m {
                return false;
            }
            if s > s_team {
                if inside(prev, c, &mut walked) {
                    return true;
                }
                prev = c;
            }
        }
    }
    walked <= look_m && inside(prev, person, &mut walked)
}

/// Width deficit `max(0, w_form − width)` at `p` for travel along `dir`
/// (unit); 0 inside an obstacle.
pub(crate) fn width_deficit(map: &Map, p: Vec2, dir: Vec2, w_form: f64) -> f64 {
    if map.distance(p) < INSIDE_M {
        return 0.0;
    }
    let n = Vec2::new(-dir.y, dir.x);
    let width = free_run(map, p, n, w_form) + free_run(map, p, -n, w_form);
    (w_form - width).max(0.0)
}

/// What the search looks at.
#[derive(Clone, Copy, Debug)]
pub(crate) struct PassageQuery {
    pub formation_center: Vec2,
    pub person: Vec2,
    /// Unit walking direction, or `None` when the person stands.
    pub person_heading: Option<Vec2>,
    pub look_ahead_m: f64,
    pub sample_m: f64,
    /// Formation width across the direction of travel, metres.
    pub w_form: f64,
}

/// Largest width deficit along the team → person path (the breadcrumbs
/// ahead of the team) and `look_ahead_m` beyond the person.
pub(crate) fn max_deficit(map: &Map, path: &PersonPath, q: &PassageQuery) -> f64 {
    let s_team = path.arc_length_of(q.formation_center);
    let mut worst = 0.0f64;
    let mut prev = q.formation_center;
    let mut carry = 0.0;
    let leg = |a: Vec2, b: Vec2, carry: &mut f64, worst: &mut f64| {
        let ab = b - a;
        let len = ab.norm();
        if len < 1e-9 {
            return;
        }
        let dir = ab / len;
        let mut s = *carry;
        while s <= len {
            *worst = worst.max(width_deficit(map, a + dir * s, dir, q.w_form));
            s += q.sample_m;
        }
        *carry = s - len;
    };
    if let Some(s_team) = s_team {
        for (c, s) in path.crumbs() {
            if s > s_team {
                leg(prev, c, &mut carry, &mut worst);
                prev = c;
            }
        }
    }
    leg(prev, q.person, &mut carry, &mut worst);
    if let Some(h) = q.person_heading {
        leg(
            q.person,
            q.person + h * q.look_ahead_m,
            &mut carry,
            &mut worst,
        );
    }
    worst
}

#[cfg(test)]
mod tests {
    use super::*;
    use tandem_map::Shape;

    /// The narrow-gap wall: x = 20, y from 3 to 13, a 0.55 m gap at y = 8.
    fn gap_map() -> Map {
        let mut m = Map::open([0.0, 0.0], [40.0, 16.0]);
        m.obstacles = vec![
            Shape::Box {
                center: Vec2::new(20.0, 5.3625),
                half_extents: Vec2::new(0.25, 2.3625),
                angle: 0.0,
            },
            Shape::Box {
                center: Vec2::new(20.0, 10.6375),
                half_extents: Vec2::new(0.25, 2.3625),
                angle: 0.0,
            },
        ];
        m
    }

    fn walked(points: &[Vec2]) -> PersonPath {
        let mut p = PersonPath::new(0.25, 512);
        for w in points.windows(2) {
            for i in 0..=100 {
                p.observe(w[0] + (w[1] - w[0]) * (i as f64 / 100.0));
            }
        }
        p
    }

    fn query(team: Vec2, person: Vec2) -> PassageQuery {
        PassageQuery {
            formation_center: team,
            person,
            person_heading: Some(Vec2::new(1.0, 0.0)),
            look_ahead_m: 3.0,
            sample_m: 0.2,
            w_form: 1.8,
        }
    }

    #[test]
    fn width_in_the_gap_is_the_gap_and_open_space_has_none() {
        let m = gap_map();
        let x = Vec2::new(1.0, 0.0);
        assert!((width_deficit(&m, Vec2::new(20.0, 8.0), x, 1.8) - (1.8 - 0.55)).abs() < 1e-2);
        assert_eq!(width_deficit(&m, Vec2::new(10.0, 8.0), x, 1.8), 0.0);
        // Along the wall face (one side open): no passage.
        assert_eq!(width_deficit(&m, Vec2::new(19.5, 8.0), x, 1.8), 0.0);
        // Inside the wall: blocked, not narrow.
        assert_eq!(width_deficit(&m, Vec2::new(20.0, 6.0), x, 1.8), 0.0);
    }

    #[test]
    fn the_gap_is_seen_ahead_of_the_person_and_behind_them() {
        let m = gap_map();
        // Person 2.5 m before the wall: the look-ahead reaches the gap.
        let path = walked(&[Vec2::new(3.5, 8.0), Vec2::new(17.3, 8.0)]);
        let d = max_deficit(
            &m,
            &path,
            &query(Vec2::new(15.2, 8.0), Vec2::new(17.3, 8.0)),
        );
        assert!(d > 1.2, "deficit {d}");
        // Person 4 m before it: not yet.
        let path = walked(&[Vec2::new(3.5, 8.0), Vec2::new(15.5, 8.0)]);
        let d = max_deficit(
            &m,
            &path,
            &query(Vec2::new(13.4, 8.0), Vec2::new(15.5, 8.0)),
        );
        assert_eq!(d, 0.0);
        // Person through it, team still before the wall: on the breadcrumbs.
        let path = walked(&[Vec2::new(3.5, 8.0), Vec2::new(22.0, 8.0)]);
        let d = max_deficit(
            &m,
            &path,
            &query(Vec2::new(19.2, 8.0), Vec2::new(22.0, 8.0)),
        );
        assert!(d > 1.2, "deficit {d}");
        // Team past the wall: behind it, no longer ahead.
        let path = walked(&[Vec2::new(3.5, 8.0), Vec2::new(25.0, 8.0)]);
        let d = max_deficit(
            &m,
            &path,
            &query(Vec2::new(22.5, 8.0), Vec2::new(25.0, 8.0)),
        );
        assert_eq!(d, 0.0);
    }

    #[test]
    fn a_box_on_the_line_or_the_path_ahead_blocks_the_team() {
        let mut m = Map::open([0.0, 0.0], [40.0, 16.0]);
        m.obstacles = vec![Shape::Box {
            center: Vec2::new(10.8, 8.0),
            half_extents: Vec2::new(0.3, 3.0),
            angle: 0.0,
        }];
        let path = walked(&[Vec2::new(3.5, 8.0), Vec2::new(14.0, 8.0)]);
        // Team 0.9 m before the box's face, the person 3.4 m past it.
        assert!(blocked(
            &m,
            &path,
            Vec2::new(9.6, 8.0),
            Vec2::new(14.0, 8.0),
            2.0,
            0.2
        ));
        // The same 2.5 m before it: the box is beyond the look distance.
        assert!(!blocked(
            &m,
            &path,
            Vec2::new(8.0, 8.0),
            Vec2::new(14.0, 8.0),
            2.0,
            0.2
        ));
        // Disabled.
        assert!(!blocked(
            &m,
            &path,
            Vec2::new(9.6, 8.0),
            Vec2::new(14.0, 8.0),
            0.0,
            0.2
        ));
        // Open space, a person walking beside a wall: not blocked.
        let open = Map::open([0.0, 0.0], [40.0, 16.0]);
        let path = walked(&[Vec2::new(3.5, 0.5), Vec2::new(14.0, 0.5)]);
        assert!(!blocked(
            &open,
            &path,
            Vec2::new(12.0, 0.5),
            Vec2::new(14.0, 0.5),
            2.0,
            0.2
        ));
        // The person walked through where the box landed, then turned
        // back beside it: the straight line to them is clear, the path
        // from the team on runs through the box.
        let path = walked(&[
            Vec2::new(3.5, 8.0),
            Vec2::new(11.5, 8.0),
            Vec2::new(11.5, 12.0),
            Vec2::new(10.0, 12.0),
        ]);
        let (team, person) = (Vec2::new(9.8, 8.0), Vec2::new(10.0, 12.0));
        assert!(!hits(&m, team, (person - team).normalize(), 2.0));
        assert!(blocked(&m, &path, team, person, 2.0, 0.2));
    }

    #[test]
    fn a_box_dropped_on_the_path_blocks_it_but_is_no_passage() {
        let mut m = Map::open([0.0, 0.0], [40.0, 16.0]);
        m.obstacles = vec![Shape::Box {
            center: Vec2::new(10.8, 8.0),
            half_extents: Vec2::new(0.3, 3.0),
            angle: 0.0,
        }];
        let path = walked(&[Vec2::new(3.5, 8.0), Vec2::new(12.5, 8.0)]);
        let d = max_deficit(&m, &path, &query(Vec2::new(9.8, 8.0), Vec2::new(12.5, 8.0)));
        assert_eq!(d, 0.0);
    }
}
