//! The map every stage and the sim-driver share.
//!
//! A map is a rectangular workspace (its walls are obstacles too) holding
//! static obstacles: discs, oriented boxes and simple polygons. Every query
//! is a closed-form signed distance with its gradient, so the prediction
//! stage can slide particles along boundaries and the planner can linearise
//! clearance without a collision library. `grid` rasterises the map into an
//! occupancy grid (inflated by a footprint) for A*. `stats` holds the one
//! percentile rule every crate reports with; `config` the one configuration
//! error shape and check every stage validates with; `clock` the clock an
//! algorithm's time budget is read from (injected, never `Instant::now()`).

pub mod clock;
pub mod config;
pub mod footprint;
pub mod grid;
pub mod shape;
pub mod stats;

pub use clock::Clock;
pub use footprint::Footprint;
pub use grid::{neighbours8, Cell, GridError, OccupancyGrid, Step};
pub use shape::{Shape, ShapeError};

use serde::{Deserialize, Serialize};

/// Planar vector in metres (or metres per second).
pub type Vec2 = nalgebra::Vector2<f64>;

/// Projection of `q` onto the polyline `path` (clamped to its ends): the
/// arc length of the nearest point and the distance to it. `(0, ∞)` for an
/// empty path, `(0, |q − p0|)` for a single point. No allocation.
pub fn polyline_projection(path: &[Vec2], q: Vec2) -> (f64, f64) {
    if path.len() < 2 {
        return (0.0, path.first().map_or(f64::INFINITY, |p| (q - p).norm()));
    }
    let (mut acc, mut best_d2, mut best_s) = (0.0, f64::INFINITY, 0.0);
    for w in path.windows(2) {
        let ab = w[1] - w[0];
        let l = ab.norm();
        let u = if l > 1e-12 {
            ((q - w[0]).dot(&ab) / (l * l)).clamp(0.0, 1.0)
        } else {
            0.0
        };
        let d2 = (w[0] + ab * u - q).norm_squared();
        if d2 < best_d2 {
            best_d2 = d2;
            best_s = acc + u * l;
        }
        acc += l;
    }
    (best_s, best_d2.sqrt())
}

/// Rectangular workspace `[min, max]` plus static obstacles.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Map {
    /// Lower-left corner of the workspace, metres.
    pub min: [f64; 2],
    /// Upper-right corner of the workspace, metres.
    pub max: [f64; 2],
    /// Static obstacles.
    #[serde(default)]
    pub obstacles: Vec<Shape>,
}

/// Signed distance to the nearest surface and the unit outward normal there
/// (the gradient of the distance with respect to the query point).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Clearance {
    /// Metres; negative inside an obstacle or outside the workspace.
    pub distance: f64,
    /// Unit gradient of `distance` at the query point.
    pub normal: Vec2,
}

#[derive(Debug, thiserror::Error, PartialEq)]
pub enum MapError {
    #[error("map bounds are empty or not finite: min {min:?}, max {max:?}")]
    BadBounds { min: [f64; 2], max: [f64; 2] },
    #[error("obstacle {index}: {source}")]
    BadObstacle { index: usize, source: ShapeError },
}

impl Map {
    /// An empty workspace.
    pub fn open(min: [f64; 2], max: [f64; 2]) -> Self {
        Self {
            min,
            max,
            obstacles: Vec::new(),
        }
    }

    /// Checks bounds and every obstacle; call after loading from a file.
    pub fn validate(&self) -> Result<(), MapError> {
        let finite = self
            .min
            .iter()
            .chain(self.max.iter())
            .all(|v| v.is_finite());
        if !finite || self.max[0] <= self.min[0] || self.max[1] <= self.min[1] {
            return Err(MapError::BadBounds {
                min: self.min,
                max: self.max,
            });
        }
        for (index, s) in self.obstacles.iter().enumerate() {
            s.validate()
                .map_err(|source| MapError::BadObstacle { index, source })?;
        }
        Ok(())
    }

    /// Signed distance from `p` to the workspace walls (positive inside).
    pub fn wall_clearance(&self, p: Vec2) -> Clearance {
        let candidates = [
            (p.x - self.min[0], Vec2::new(1.0, 0.0)),
            (self.max[0] - p.x, Vec2::new(-1.0, 0.0)),
            (p.y - self.min[1], Vec2::new(0.0, 1.0)),
            (self.max[1] - p.y, Vec2::new(0.0, -1.0)),
        ];
        let (distance, normal) = candidates
            .into_iter()
            .min_by(|a, b| a.0.total_cmp(&b.0))
            .expect("four walls");
        Clearance { distance, normal }
    }

    /// Signed distance to the nearest obstacle or wall, with its gradient.
    pub fn clearance(&self, p: Vec2) -> Clearance {
        let mut best = self.wall_clearance(p);
        for s in &self.obstacles {
            let c = s.clearance(p);
            if c.distance < best.distance {
                best = c;
            }
        }
        best
    }

    /// Signed distance only (cheaper than `clearance` for polygons).
    pub fn distance(&self, p: Vec2) -> f64 {
        let mut best = self.wall_clearance(p).distance;
        for s in &self.obstacles {
            best = best.min(s.distance(p));
        }
        best
    }

    /// Distance from the segment `a`–`b` to the nearest obstacle or wall,
    /// metres (0 when it touches or overlaps one; negative only when an
    /// end is outside the walls). The walls bound a convex region, so the
    /// segment is nearest them at an end.
    pub fn segment_distance(&self, a: Vec2, b: Vec2) -> f64 {
        let mut best = self
            .wall_clearance(a)
            .distance
            .min(self.wall_clearance(b).distance);
        for s in &self.obstacles {
            best = best.min(s.segment_distance(a, b));
        }
        best
    }

    /// Distance from the oriented rectangle (`center`, `half_extents`,
    /// `angle`) to the nearest obstacle or wall, metres (0 when it touches
    /// or overlaps one; negative only when a corner is outside the walls):
    /// the walls bound a convex region, so the rectangle is nearest them at
    /// a corner.
    pub fn rect_distance(&self, center: Vec2, half_extents: Vec2, angle: f64) -> f64 {
        let (sn, cs) = angle.sin_cos();
        let mut best = f64::INFINITY;
        for (sx, sy) in [(1.0, 1.0), (-1.0, 1.0), (1.0, -1.0), (-1.0, -1.0)] {
            let (x, y) = (sx * half_extents.x, sy * half_extents.y);
            let corner = center + Vec2::new(cs * x - sn * y, sn * x + cs * y);
            best = best.min(self.wall_clearance(corner).distance);
        }
        for s in &self.obstacles {
            best = best.min(s.rect_distance(center, half_extents, angle));
        }
        best
    }

    /// True when a disc of `radius` at `p` touches nothing.
    pub fn is_free(&self, p: Vec2, radius: f64) -> bool {
        self.distance(p) >= radius
    }

    /// Moves `from` towards `to` but never into the map inflated by
    /// `radius`: the part of the step that would enter an obstacle is
    /// projected onto the obstacle's tangent (the point slides along the
    /// boundary). `from` must itself be free. Returns the new point, which
    /// is always free.
    pub fn slide(&self, from: Vec2, to: Vec2, radius: f64) -> Vec2 {
        let c = self.clearance(to);
        if c.distance >= radius {
            return to;
        }
        // Remove the normal component of the penetration, then push out.
        let push = radius - c.distance;
        let candidate = to + c.normal * push;
        if self.distance(candidate) >= radius {
            return candidate;
        }
        // Two surfaces at once (a corner): step along the better of the two
        // tangents, else stay.
        let step = to - from;
        let tangent = Vec2::new(-c.normal.y, c.normal.x);
        let along = tangent * step.dot(&tangent);
        let candidate = from + along;
        if self.distance(candidate) >= radius {
            candidate
        } else {
            from
        }
    }

    /// Map with extra obstacles appended (e.g. obstacles sensed at run time).
    pub fn with_obstacles(&self, extra: impl IntoIterator<Item = Shape>) -> Self {
        let mut m = self.clone();
        m.obstacles.extend(extra);
        m
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn polyline_projection_gives_arc_length_and_distance() {
        let path = [
            Vec2::new(0.0, 0.0),
            Vec2::new(4.0, 0.0),
            Vec2::new(4.0, 3.0),
        ];
        let (s, d) = polyline_projection(&path, Vec2::new(1.0, 0.5));
        assert!((s - 1.0).abs() < 1e-12 && (d - 0.5).abs() < 1e-12);
        let (s, d) = polyline_projection(&path, Vec2::new(4.5, 2.0));
        assert!((s - 6.0).abs() < 1e-12 && (d - 0.5).abs() < 1e-12);
        // Clamped to the ends.
        assert_eq!(polyline_projection(&path, Vec2::new(-3.0, 0.0)), (0.0, 3.0));
        let (s, d) = polyline_projection(&path, Vec2::new(4.0, 9.0));
        assert!((s - 7.0).abs() < 1e-12 && (d - 6.0).abs() < 1e-12);
        assert_eq!(
            polyline_projection(&path[..1], Vec2::new(3.0, 4.0)),
            (0.0, 5.0)
        );
        assert_eq!(
            polyline_projection(&[], Vec2::zeros()),
            (0.0, f64::INFINITY)
        );
    }

    fn room() -> Map {
        let mut m = Map::open([0.0, 0.0], [10.0, 6.0]);
        m.obstacles.push(Shape::Disc {
            center: Vec2::new(5.0, 3.0),
            radius: 1.0,
        });
        m.obstacles.push(Shape::Box {
            center: Vec2::new(8.0, 3.0),
            half_extents: Vec2::new(0.5, 1.0),
            angle: 0.0,
        });
        m
    }

    #[test]
    fn clearance_picks_the_nearest_surface() {
        let m = room();
        let c = m.clearance(Vec2::new(3.5, 3.0));
        assert!((c.distance - 0.5).abs() < 1e-12);
        assert!((c.normal - Vec2::new(-1.0, 0.0)).norm() < 1e-12);
        let c = m.clearance(Vec2::new(1.0, 0.2));
        assert!((c.distance - 0.2).abs() < 1e-12);
        assert!((c.normal - Vec2::new(0.0, 1.0)).norm() < 1e-12);
    }

    #[test]
    fn slide_never_enters_an_obstacle() {
        let m = room();
        let r = 0.25;
        let from = Vec2::new(3.6, 2.9);
        for k in 0..50 {
            let to = Vec2::new(4.5 + 0.01 * k as f64, 3.0 - 0.02 * k as f64);
            let p = m.slide(from, to, r);
            assert!(m.distance(p) >= r - 1e-9, "step {k} ended at {p:?}");
        }
    }

    #[test]
    fn slide_moves_along_a_wall() {
        let m = room();
        let p = m.slide(Vec2::new(1.0, 0.5), Vec2::new(1.5, 0.1), 0.25);
        assert!((p.y - 0.25).abs() < 1e-9);
        assert!((p.x - 1.5).abs() < 1e-9);
    }

    #[test]
    fn bad_bounds_are_rejected() {
        let m = Map::open([0.0, 0.0], [f64::NAN, 1.0]);
        assert!(matches!(m.validate(), Err(MapError::BadBounds { .. })));
        let mut m = Map::open([0.0, 0.0], [1.0, 1.0]);
        m.obstacles.push(Shape::Disc {
            center: Vec2::new(0.5, 0.5),
            radius: -1.0,
        });
        assert!(matches!(
            m.validate(),
            Err(MapError::BadObstacle { index: 0, .. })
        ));
    }

    #[test]
    fn map_reads_from_toml() {
        let text = r#"
            min = [0.0, 0.0]
            max = [10.0, 6.0]
            obstacles = [
                { shape = "disc", center = [5.0, 3.0], radius = 1.0 },
                { shape = "box", center = [8.0, 3.0], half_extents = [0.5, 1.0], angle = 0.0 },
                { shape = "polygon", vertices = [[1.0, 1.0], [2.0, 1.0], [1.5, 2.0]] },
            ]
        "#;
        let m: Map = toml::from_str(text).unwrap();
        m.validate().unwrap();
        assert_eq!(m.obstacles.len(), 3);
    }
}
