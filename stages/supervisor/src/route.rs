//! Routes for Redirect (paper 3.3.2) and role reversal (3.3.3): A* on the
//! map inflated by the formation's footprint.
//!
//! The footprint is a capsule: the bar of length `w` between the robot
//! centres, radius `r`. The grid inflates every obstacle and wall by the
//! capsule's circumscribed radius `w/2 + r` plus `route_margin_m` (which
//! covers the grid's discretisation: a point of a route lies within
//! `resolution * sqrt(2)/2` of a free cell's centre). So every point of a
//! route has clearance of at least `w/2 + r`: the formation fits there in
//! every orientation, in particular with its bar across the direction of
//! travel, as the planner's formation term holds it, and it may rotate
//! anywhere along the route. This is conservative: a gap that only the
//! lengthwise capsule (width `2r`) could pass is refused, because passing it
//! would need the planner to turn the bar against its formation term; the
//! route goes around instead.

use crate::config::{LeadRoute, RouteConfig};
use crate::Vec2;
use tandem_map::{GridError, Map, OccupancyGrid, Shape};

#[derive(Clone, Copy, Debug, PartialEq, thiserror::Error)]
pub enum RouteError {
    #[error("goal is not finite or outside the map")]
    GoalOutsideMap,
    #[error("goal is inside an obstacle for the formation")]
    GoalBlocked,
    #[error("no free cell near the formation")]
    StartBlocked,
    #[error("no route for the formation")]
    NoRoute,
}

/// The static map (plus obstacles sensed at run time) and its inflated grid.
#[derive(Clone, Debug)]
pub struct Router {
    cfg: RouteConfig,
    base: Map,
    extra: Vec<Shape>,
    map: Map,
    grid: OccupancyGrid,
    dirty: bool,
}

impl Router {
    pub fn new(cfg: &RouteConfig, map: Map) -> Result<Self, GridError> {
        let grid = OccupancyGrid::new(&map, cfg.grid_resolution_m, cfg.inflation_m())?;
        Ok(Self {
            cfg: cfg.clone(),
            base: map.clone(),
            extra: Vec::new(),
            map,
            grid,
            dirty: false,
        })
    }

    /// The map routes are planned on (static map plus extra obstacles).
    pub fn map(&self) -> &Map {
        &self.map
    }

    pub fn inflation_m(&self) -> f64 {
        self.cfg.inflation_m()
    }

    /// The map with the latest extra obstacles applied (rebuilds the grid
    /// only when they changed).
    pub fn current_map(&mut self) -> &Map {
        self.refresh();
        &self.map
    }

    /// Replaces the obstacles added at run time (e.g. a dropped obstacle
    /// seen in the `SensorFrame`). Cheap when unchanged; the grid is rebuilt
    /// lazily at the next route.
    pub fn set_extra_obstacles(&mut self, extra: &[Shape]) {
        if self.extra.as_slice() != extra {
            self.extra.clear();
            self.extra.extend_from_slice(extra);
            self.dirty = true;
        }
    }

    fn refresh(&mut self) {
        if self.dirty {
            self.map = self.base.with_obstacles(self.extra.iter().cloned());
            // Same resolution and bounds as at construction, so this cannot fail.
            if let Ok(g) = OccupancyGrid::new(
                &self.map,
                self.cfg.grid_resolution_m,
                self.cfg.inflation_m(),
            ) {
                self.grid = g;
            }
            self.dirty = false;
        }
    }

    fn inside_map(&self, p: Vec2) -> bool {
        p.x.is_finite()
            && p.y.is_finite()
            && p.x >= self.map.min[0]
            && p.x <= self.map.max[0]
            && p.y >= self.map.min[1]
            && p.y <= self.map.max[1]
    }

    /// True when the segment keeps at least the robot radius from everything.
    fn segment_clear(&self, a: Vec2, b: Vec2, clearance: f64) -> bool {
        let steps = ((b - a).norm() / (0.5 * self.cfg.grid_resolution_m))
            .ceil()
            .max(1.0) as usize;
        (0..=steps).all(|i| self.map.distance(a + (b - a) * (i as f64 / steps as f64)) >= clearance)
    }

    /// A* from `from` to `goal` on `grid` with the given clearance weight. A
    /// start inside the inflated map (the team stuck at a gap) begins at the
    /// nearest free cell within `start_snap_m`; a goal inside it is kept
    /// (the person asked for it) when the formation's robots fit there and
    /// the last leg stays a robot radius clear.
    fn plan(
        &self,
        grid: &OccupancyGrid,
        from: Vec2,
        goal: Vec2,
        weight: f64,
    ) -> Result<Vec<Vec2>, RouteError> {
        if !self.inside_map(goal) {
            return Err(RouteError::GoalOutsideMap);
        }
        let r = self.cfg.robot_radius_m;
        if self.map.distance(goal) < r {
            return Err(RouteError::GoalBlocked);
        }
        let start = self.start_point(grid, from)?;
        let goal_cell = grid
            .nearest_free(goal, 1.0)
            .ok_or(RouteError::GoalBlocked)?;
        if !cell_free(grid, goal) && !self.segment_clear(grid.center_of(goal_cell), goal, r) {
            return Err(RouteError::GoalBlocked);
        }
        let mut path = grid
            .astar(start, goal, weight, self.cfg.preferred_margin_m)
            .ok_or(RouteError::NoRoute)?;
        if start != from {
            path.insert(0, from);
        }
        Ok(path)
    }

    /// Where a route from `from` starts on `grid`: `from` itself when free,
    /// else the nearest free cell within `start_snap_m`.
    fn start_point(&self, grid: &OccupancyGrid, from: Vec2) -> Result<Vec2, RouteError> {
        if !(from.x.is_finite() && from.y.is_finite()) {
            return Err(RouteError::StartBlocked);
        }
        if cell_free(grid, from) {
            return Ok(from);
        }
        grid.nearest_free(from, self.cfg.start_snap_m)
            .map(|c| grid.center_of(c))
            .ok_or(RouteError::StartBlocked)
    }

    /// Redirect: a route from the formation centre to the person's goal.
    pub fn redirect(&mut self, from: Vec2, goal: Vec2) -> Result<Vec<Vec2>, RouteError> {
        self.refresh();
        self.plan(&self.grid, from, goal, self.cfg.redirect_clearance_weight)
    }

    /// Role reversal: a risk-aware route (clearance-weighted A*) from the
    /// formation centre to the person's `goal` if given, else to a free point
    /// beyond the person: `lead_ahead_m` along `heading`, else nearer or
    /// farther along it, else the nearest free cell around those points. The
    /// person is first an obstacle of radius `lead_person_radius_m` (so the
    /// team overtakes them with the same clearance as any obstacle, beyond
    /// `R_total`); when that leaves no route (the person stands in a
    /// corridor), the route ignores the person and the planner's risk term
    /// keeps the distance.
    pub fn lead(
        &mut self,
        from: Vec2,
        person: Vec2,
        heading: Vec2,
        goal: Option<Vec2>,
    ) -> Result<Vec<Vec2>, RouteError> {
        self.refresh();
        let with_person = self.grid_with_person(person);
        let mut last = RouteError::NoRoute;
        for grid in [&with_person, &self.grid] {
            match self.lead_on(grid, from, person, heading, goal) {
                Ok(p) => return Ok(p),
                Err(e) => last = e,
            }
        }
        Err(last)
    }

    fn lead_on(
        &self,
        grid: &OccupancyGrid,
        from: Vec2,
        person: Vec2,
        heading: Vec2,
        goal: Option<Vec2>,
    ) -> Result<Vec<Vec2>, RouteError> {
        let w = self.cfg.lead_clearance_weight;
        if let Some(g) = goal {
            return self.plan(grid, from, g, w);
        }
        // One flood fill, then one A* to the first reachable candidate,
        // instead of an A* search exhausting the map per candidate.
        let start = self.start_point(grid, from)?;
        let reach = reachable(grid, start);
        let reachable_at = |p: Vec2| {
            grid.cell_of(p)
                .is_some_and(|(x, y)| reach[y * grid.width + x])
        };
        let a = self.cfg.lead_ahead_m;
        for snap in [false, true] {
            for ahead in [a, 0.5 * a, 1.5 * a, 2.0 * a, 0.0] {
                let mut target = person + heading * ahead;
                if !self.inside_map(target) {
                    continue;
                }
                if !cell_free(grid, target) {
                    if !snap {
                        continue;
                    }
                    match grid.nearest_free(target, 1.0) {
                        Some(c) => target = grid.center_of(c),
                        None => continue,
                    }
                }
                if reachable_at(target) {
                    return match self.cfg.lead_route {
                        LeadRoute::Map => self.plan(grid, from, target, w),
                        LeadRoute::Horizon => Ok(vec![from, target]),
                    };
                }
            }
        }
        Err(RouteError::NoRoute)
    }

    /// The route grid with the person as a disc obstacle.
    fn grid_with_person(&self, person: Vec2) -> OccupancyGrid {
        let mut g = self.grid.clone();
        let r_p = self.cfg.lead_person_radius_m;
        let inflation = self.cfg.inflation_m();
        // Cells whose margin (or clearance penalty) the disc can change.
        let reach = r_p + inflation + self.cfg.preferred_margin_m + g.resolution;
        let n = (reach / g.resolution).ceil() as i64;
        let Some((cx, cy)) = g.cell_of(person) else {
            return g;
        };
        for dy in -n..=n {
            for dx in -n..=n {
                let (x, y) = (cx as i64 + dx, cy as i64 + dy);
                if x < 0 || y < 0 || x >= g.width as i64 || y >= g.height as i64 {
                    continue;
                }
                let (x, y) = (x as usize, y as usize);
                let m = (g.center_of((x, y)) - person).norm() - r_p - inflation;
                let i = y * g.width + x;
                g.margin[i] = g.margin[i].min(m);
            }
        }
        g
    }
}

fn cell_free(grid: &OccupancyGrid, p: Vec2) -> bool {
    grid.cell_of(p).is_some_and(|c| grid.is_free(c))
}

/// Free cells reachable from `start` with the moves `OccupancyGrid::astar`
/// makes (8-connected, no corner cutting), row-major.
fn reachable(grid: &OccupancyGrid, start: Vec2) -> Vec<bool> {
    let (w, h) = (grid.width, grid.height);
    let mut seen = vec![false; w * h];
    let Some(s) = grid.cell_of(start).filter(|&c| grid.is_free(c)) else {
        return seen;
    };
    let mut queue = std::collections::VecDeque::new();
    seen[s.1 * w + s.0] = true;
    queue.push_back(s);
    while let Some(c) = queue.pop_front() {
        for step in grid.free_moves(c) {
            let (nx, ny) = step.to;
            if !seen[ny * w + nx] {
                seen[ny * w + nx] = true;
                queue.push_back(step.to);
            }
        }
    }
    seen
}

#[cfg(test)]
pub(crate) mod tests {
    use super::*;

    /// A 20 x 12 m room split by a wall at x = 10 with a narrow gap at
    /// y = 3 (width `narrow`) and, optionally, a wide opening at y = 10.
    pub(crate) fn gap_map(narrow: f64, wide: Option<f64>) -> Map {
        let mut m = Map::open([0.0, 0.0], [20.0, 12.0]);
        let t = 0.2;
        let mut cuts = vec![(3.0 - narrow / 2.0, 3.0 + narrow / 2.0)];
        if let Some(w) = wide {
            cuts.push((10.0 - w / 2.0, 10.0 + w / 2.0));
        }
        let mut y0 = 0.0;
        for (a, b) in cuts.into_iter().chain(std::iter::once((12.0, 12.0))) {
            if a > y0 {
                m.obstacles.push(Shape::Box {
                    center: Vec2::new(10.0, 0.5 * (y0 + a)),
                    half_extents: Vec2::new(t, 0.5 * (a - y0)),
                    angle: 0.0,
                });
            }
            y0 = b;
        }
        m
    }

    /// Minimum map clearance sampled along a route.
    pub(crate) fn min_clearance(map: &Map, path: &[Vec2]) -> f64 {
        path.windows(2)
            .flat_map(|w| (0..=50).map(move |i| w[0] + (w[1] - w[0]) * (i as f64 / 50.0)))
            .map(|p| map.distance(p))
            .fold(f64::INFINITY, f64::min)
    }

    /// The y at which a route crosses the wall line x = 10.
    pub(crate) fn wall_crossings(path: &[Vec2]) -> Vec<f64> {
        path.windows(2)
            .filter(|w| (w[0].x - 10.0) * (w[1].x - 10.0) <= 0.0 && w[0].x != w[1].x)
            .map(|w| w[0].y + (10.0 - w[0].x) / (w[1].x - w[0].x) * (w[1].y - w[0].y))
            .collect()
    }

    #[test]
    fn redirect_goes_around_a_gap_too_narrow_for_the_formation() {
        let cfg = RouteConfig::default();
        // 1.2 m: the person (0.5 m) passes, the formation across its bar (1.8 m) does not.
        let mut r = Router::new(&cfg, gap_map(1.2, Some(3.0))).unwrap();
        let from = Vec2::new(7.0, 3.0);
        let goal = Vec2::new(14.0, 3.0);
        let path = r.redirect(from, goal).unwrap();
        assert_eq!(path[0], from);
        assert_eq!(*path.last().unwrap(), goal);
        let cross = wall_crossings(&path);
        assert_eq!(cross.len(), 1, "{path:?}");
        assert!((cross[0] - 10.0).abs() < 1.0, "crossed at y = {}", cross[0]);
        // Clearance for the capsule in any orientation: w/2 + r = 0.9 m.
        let c = min_clearance(r.map(), &path);
        assert!(c >= 0.9 - 1e-9, "clearance {c}");
    }

    #[test]
    fn a_wide_enough_gap_is_used() {
        let cfg = RouteConfig::default();
        // 2.4 m > 2 x inflation (2 m): passable with the bar across.
        let mut r = Router::new(&cfg, gap_map(2.4, Some(3.0))).unwrap();
        let path = r
            .redirect(Vec2::new(7.0, 3.0), Vec2::new(14.0, 3.0))
            .unwrap();
        let cross = wall_crossings(&path);
        assert_eq!(cross.len(), 1);
        assert!((cross[0] - 3.0).abs() < 0.3, "crossed at y = {}", cross[0]);
        assert!(min_clearance(r.map(), &path) >= 0.9 - 1e-9);
    }

    #[test]
    fn no_route_when_only_the_narrow_gap_exists() {
        let cfg = RouteConfig::default();
        let mut r = Router::new(&cfg, gap_map(1.2, None)).unwrap();
        assert_eq!(
            r.redirect(Vec2::new(7.0, 3.0), Vec2::new(14.0, 3.0)),
            Err(RouteError::NoRoute)
        );
        assert_eq!(
            r.redirect(Vec2::new(7.0, 3.0), Vec2::new(30.0, 3.0)),
            Err(RouteError::GoalOutsideMap)
        );
        assert_eq!(
            r.redirect(Vec2::new(7.0, 3.0), Vec2::new(f64::NAN, 3.0)),
            Err(RouteError::GoalOutsideMap)
        );
        assert_eq!(
            r.redirect(Vec2::new(7.0, 3.0), Vec2::new(10.0, 6.0)),
            Err(RouteError::GoalBlocked)
        );
    }

    #[test]
    fn lead_goes_beyond_the_person_around_the_narrow_gap() {
        let cfg = RouteConfig::default();
        let mut r = Router::new(&cfg, gap_map(1.0, Some(3.0))).unwrap();
        // Team stuck at the gap entrance (inside the inflated zone), person through it.
        let from = Vec2::new(9.2, 3.0);
        let person = Vec2::new(12.0, 3.0);
        let heading = Vec2::new(1.0, 0.0);
        let path = r.lead(from, person, heading, None).unwrap();
        assert_eq!(path[0], from);
        let end = *path.last().unwrap();
        assert!(
            (end - (person + heading * cfg.lead_ahead_m)).norm() < 1e-9,
            "end {end:?}"
        );
        let cross = wall_crossings(&path);
        assert_eq!(cross.len(), 1, "{path:?}");
        assert!((cross[0] - 10.0).abs() < 1.0);
        // All but the first leg (out of the tight spot) keep the capsule clear.
        assert!(min_clearance(r.map(), &path[1..]) >= 0.9 - 1e-9);
    }

    #[test]
    fn lead_overtakes_the_person_with_clearance() {
        let cfg = RouteConfig::default();
        let mut r = Router::new(&cfg, Map::open([0.0, 0.0], [20.0, 12.0])).unwrap();
        // Team 2 m behind the person on the line of travel.
        let person = Vec2::new(8.0, 6.0);
        let path = r
            .lead(Vec2::new(6.0, 6.0), person, Vec2::new(1.0, 0.0), None)
            .unwrap();
        let end = *path.last().unwrap();
        assert!((end - Vec2::new(10.0, 6.0)).norm() < 1e-9);
        // The route passes the person at the obstacle clearance (1.25 m), not through them.
        let closest = path
            .windows(2)
            .flat_map(|w| (0..=50).map(move |i| w[0] + (w[1] - w[0]) * (i as f64 / 50.0)))
            .map(|p| (p - person).norm())
            .fold(f64::INFINITY, f64::min);
        let keep = cfg.lead_person_radius_m + cfg.inflation_m() - cfg.route_margin_m;
        assert!(closest >= keep, "closest {closest}");
        assert!(path.len() > 2, "{path:?}");
        // In a corridor too narrow to pass the person, the route ignores them.
        let mut m = Map::open([0.0, 0.0], [20.0, 12.0]);
        for y in [4.4, 7.6] {
            m.obstacles.push(Shape::Box {
                center: Vec2::new(10.0, y),
                half_extents: Vec2::new(10.0, 0.2),
                angle: 0.0,
            });
        }
        let mut r = Router::new(&cfg, m).unwrap();
        let path = r
            .lead(Vec2::new(6.0, 6.0), person, Vec2::new(1.0, 0.0), None)
            .unwrap();
        assert!((*path.last().unwrap() - Vec2::new(10.0, 6.0)).norm() < 1e-9);
        assert_eq!(path.len(), 2, "{path:?}");
    }

    #[test]
    fn extra_obstacles_change_the_route() {
        let cfg = RouteConfig::default();
        let mut r = Router::new(&cfg, Map::open([0.0, 0.0], [20.0, 12.0])).unwrap();
        let from = Vec2::new(3.0, 6.0);
        let goal = Vec2::new(17.0, 6.0);
        assert_eq!(r.redirect(from, goal).unwrap().len(), 2);
        r.set_extra_obstacles(&[Shape::Disc {
            center: Vec2::new(10.0, 6.0),
            radius: 1.5,
        }]);
        let path = r.redirect(from, goal).unwrap();
        assert!(path.len() > 2);
        assert!(min_clearance(r.map(), &path) >= 0.9 - 1e-9);
    }
}
