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

use crate::config::RouteConfig;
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

    fn cell_free(&self, p: Vec2) -> bool {
        self.grid.cell_of(p).is_some_and(|c| self.grid.is_free(c))
    }

    /// A* from `from` to `goal` with the given clearance weight. A start
    /// inside the inflated map (the team stuck at a gap) begins at the
    /// nearest free cell within `start_snap_m`; a goal inside it is kept
    /// (the person asked for it) when the formation's robots fit there and
    /// the last leg stays a robot radius clear.
    fn plan(&mut self, from: Vec2, goal: Vec2, weight: f64) -> Result<Vec<Vec2>, RouteError> {
        if !self.inside_map(goal) {
            return Err(RouteError::GoalOutsideMap);
        }
        if !(from.x.is_finite() && from.y.is_finite()) {
            return Err(RouteError::StartBlocked);
        }
        let r = self.cfg.robot_radius_m;
        if self.map.distance(goal) < r {
            return Err(RouteError::GoalBlocked);
        }
        let start_cell = self
            .grid
            .nearest_free(from, self.cfg.start_snap_m)
            .ok_or(RouteError::StartBlocked)?;
        let start = if self.cell_free(from) {
            from
        } else {
            self.grid.center_of(start_cell)
        };
        let goal_cell = self
            .grid
            .nearest_free(goal, 1.0)
            .ok_or(RouteError::GoalBlocked)?;
        if !self.cell_free(goal) && !self.segment_clear(self.grid.center_of(goal_cell), goal, r) {
            return Err(RouteError::GoalBlocked);
        }
        let mut path = self
            .grid
            .astar(start, goal, weight, self.cfg.preferred_margin_m)
            .ok_or(RouteError::NoRoute)?;
        if start != from {
            path.insert(0, from);
        }
        Ok(path)
    }

    /// Redirect: a route from the formation centre to the person's goal.
    pub fn redirect(&mut self, from: Vec2, goal: Vec2) -> Result<Vec<Vec2>, RouteError> {
        self.refresh();
        self.plan(from, goal, self.cfg.redirect_clearance_weight)
    }

    /// Role reversal: a risk-aware route (clearance-weighted A*) from the
    /// formation centre to the person's `goal` if given, else to a free point
    /// beyond the person: `lead_ahead_m` along `heading`, else nearer or
    /// farther along it, else the nearest free cell around those points.
    pub fn lead(
        &mut self,
        from: Vec2,
        person: Vec2,
        heading: Vec2,
        goal: Option<Vec2>,
    ) -> Result<Vec<Vec2>, RouteError> {
        self.refresh();
        let w = self.cfg.lead_clearance_weight;
        if let Some(g) = goal {
            return self.plan(from, g, w);
        }
        let a = self.cfg.lead_ahead_m;
        let mut last = RouteError::NoRoute;
        for snap in [false, true] {
            for ahead in [a, 0.5 * a, 1.5 * a, 2.0 * a, 0.0] {
                let mut target = person + heading * ahead;
                if !self.inside_map(target) {
                    continue;
                }
                if !self.cell_free(target) {
                    if !snap {
                        continue;
                    }
                    match self.grid.nearest_free(target, 1.0) {
                        Some(c) => target = self.grid.center_of(c),
                        None => continue,
                    }
                }
                match self.plan(from, target, w) {
                    Ok(p) => return Ok(p),
                    Err(e) => last = e,
                }
            }
        }
        Err(last)
    }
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
