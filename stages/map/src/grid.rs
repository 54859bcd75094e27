//! Occupancy grid of a map inflated by a footprint, and A* on it.
//!
//! Used for the redirect and role-reversal routes (DESIGN section 6) and
//! for the person's route in the sim. Cells store their clearance, so a
//! search can prefer routes away from obstacles (risk-aware) instead of
//! hugging the inflated boundary.

use crate::{Map, Vec2};

#[derive(Debug, thiserror::Error, PartialEq)]
pub enum GridError {
    #[error("grid resolution must be positive and finite, got {0}")]
    BadResolution(f64),
    #[error("grid would have {0} cells, more than the limit of 4 million")]
    TooLarge(usize),
}

/// Regular grid over the map's workspace; each cell holds the map's signed
/// clearance at its centre minus the inflation radius.
#[derive(Clone, Debug)]
pub struct OccupancyGrid {
    pub origin: Vec2,
    pub resolution: f64,
    pub width: usize,
    pub height: usize,
    /// Clearance minus inflation per cell, row-major (`y * width + x`);
    /// a cell is free when its value is `>= 0`.
    pub margin: Vec<f64>,
}

/// A grid cell, (column, row).
pub type Cell = (usize, usize);

/// One move of the 8-connected grid.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Step {
    pub to: Cell,
    pub diagonal: bool,
    /// The two cells a diagonal move passes between (for corner cutting).
    pub corners: [Cell; 2],
    /// Length in cells: 1 or √2.
    pub length: f64,
}

/// The 8-connected neighbours of `cell` inside a `width` × `height` grid:
/// the four straight moves, then the four diagonals (A* breaks ties by
/// this order, so every caller walks the same one).
pub fn neighbours8(cell: Cell, width: usize, height: usize) -> impl Iterator<Item = Step> {
    const MOVES: [(i64, i64); 8] = [
        (-1, 0),
        (1, 0),
        (0, -1),
        (0, 1),
        (-1, -1),
        (-1, 1),
        (1, -1),
        (1, 1),
    ];
    let (x, y) = cell;
    MOVES.into_iter().filter_map(move |(dx, dy)| {
        let (nx, ny) = (x as i64 + dx, y as i64 + dy);
        if nx < 0 || ny < 0 || nx >= width as i64 || ny >= height as i64 {
            return None;
        }
        let to = (nx as usize, ny as usize);
        let diagonal = dx != 0 && dy != 0;
        Some(Step {
            to,
            diagonal,
            corners: [(to.0, y), (x, to.1)],
            length: if diagonal {
                std::f64::consts::SQRT_2
            } else {
                1.0
            },
        })
    })
}

impl OccupancyGrid {
    /// Rasterises `map` with cells of `resolution` metres, inflating every
    /// obstacle and wall by `inflation` metres.
    pub fn new(map: &Map, resolution: f64, inflation: f64) -> Result<Self, GridError> {
        if !(resolution.is_finite() && resolution > 0.0) {
            return Err(GridError::BadResolution(resolution));
        }
        let width = ((map.max[0] - map.min[0]) / resolution).ceil().max(1.0) as usize;
        let height = ((map.max[1] - map.min[1]) / resolution).ceil().max(1.0) as usize;
        let cells = width.saturating_mul(height);
        if cells > 4_000_000 {
            return Err(GridError::TooLarge(cells));
        }
        let origin = Vec2::new(map.min[0], map.min[1]);
        let mut margin = Vec::with_capacity(cells);
        for y in 0..height {
            for x in 0..width {
                let c = origin
                    + Vec2::new((x as f64 + 0.5) * resolution, (y as f64 + 0.5) * resolution);
                margin.push(map.distance(c) - inflation);
            }
        }
        Ok(Self {
            origin,
            resolution,
            width,
            height,
            margin,
        })
    }

    pub fn cell_of(&self, p: Vec2) -> Option<Cell> {
        let q = (p - self.origin) / self.resolution;
        if q.x < 0.0 || q.y < 0.0 || !q.x.is_finite() || !q.y.is_finite() {
            return None;
        }
        let (x, y) = (q.x as usize, q.y as usize);
        (x < self.width && y < self.height).then_some((x, y))
    }

    pub fn center_of(&self, (x, y): Cell) -> Vec2 {
        self.origin
            + Vec2::new(
                (x as f64 + 0.5) * self.resolution,
                (y as f64 + 0.5) * self.resolution,
            )
    }

    pub fn margin_at(&self, (x, y): Cell) -> f64 {
        self.margin[y * self.width + x]
    }

    pub fn is_free(&self, c: Cell) -> bool {
        self.margin_at(c) >= 0.0
    }

    /// The moves A* makes from `c`: to a free neighbour, diagonally only
    /// between two free cells (no corner cutting).
    pub fn free_moves(&self, c: Cell) -> impl Iterator<Item = Step> + '_ {
        neighbours8(c, self.width, self.height).filter(move |s| {
            self.is_free(s.to)
                && (!s.diagonal || (self.is_free(s.corners[0]) && self.is_free(s.corners[1])))
        })
    }

    /// Nearest free cell to `p` within `max_radius` metres (breadth by rings).
    pub fn nearest_free(&self, p: Vec2, max_radius: f64) -> Option<Cell> {
        let clamped = Vec2::new(
            p.x.clamp(
                self.origin.x,
                self.origin.x + self.width as f64 * self.resolution - 1e-9,
            ),
            p.y.clamp(
                self.origin.y,
                self.origin.y + self.height as f64 * self.resolution - 1e-9,
            ),
        );
        let c0 = self.cell_of(clamped)?;
        if self.is_free(c0) {
            return Some(c0);
        }
        let rings = (max_radius / self.resolution).ceil() as i64;
        let mut best: Option<(f64, Cell)> = None;
        for r in 1..=rings {
            for dy in -r..=r {
                for dx in -r..=r {
                    if dx.abs() != r && dy.abs() != r {
                        continue;
                    }
                    let (x, y) = (c0.0 as i64 + dx, c0.1 as i64 + dy);
                    if x < 0 || y < 0 || x >= self.width as i64 || y >= self.height as i64 {
                        continue;
                    }
                    let c = (x as usize, y as usize);
                    if self.is_free(c) {
                        let d = (self.center_of(c) - p).norm();
                        if best.is_none_or(|(bd, _)| d < bd) {
                            best = Some((d, c));
                        }
                    }
                }
            }
            if best.is_some() {
                break;
            }
        }
        best.map(|(_, c)| c)
    }

    /// A* from `start` to `goal` over free cells (8-connected, no corner
    /// cutting). `clearance_weight` adds `weight * max(0, 1 - margin /
    /// preferred)` per metre travelled, so routes keep away from obstacles
    /// when there is room. Returns the smoothed path in metres, starting at
    /// `start` and ending at `goal`, or `None` when no route exists.
    pub fn astar(
        &self,
        start: Vec2,
        goal: Vec2,
        clearance_weight: f64,
        preferred_margin: f64,
    ) -> Option<Vec<Vec2>> {
        let s = self.nearest_free(start, 1.0)?;
        let g = self.nearest_free(goal, 1.0)?;
        let scale = 1000.0;
        let res = self.resolution;
        let penalty = |c: Cell| -> f64 {
            if preferred_margin <= 0.0 {
                return 0.0;
            }
            clearance_weight * (1.0 - self.margin_at(c) / preferred_margin).max(0.0)
        };
        let (cells, _cost) = pathfinding::prelude::astar(
            &s,
            |&(x, y)| {
                let mut out: Vec<(Cell, u64)> = Vec::with_capacity(8);
                for step in self.free_moves((x, y)) {
                    let n = step.to;
                    out.push((n, ((step.length * res * (1.0 + penalty(n))) * scale) as u64));
                }
                out
            },
            |&(x, y)| {
                let d = ((x as f64 - g.0 as f64).powi(2) + (y as f64 - g.1 as f64).powi(2)).sqrt();
                (d * res * scale) as u64
            },
            |&c| c == g,
        )?;
        let mut raw: Vec<Vec2> = Vec::with_capacity(cells.len() + 2);
        raw.push(start);
        raw.extend(
            cells
                .iter()
                .skip(1)
                .take(cells.len().saturating_sub(2))
                .map(|&c| self.center_of(c)),
        );
        raw.push(goal);
        Some(self.shortcut(&raw))
    }

    /// True when the straight segment `a`-`b` stays on free cells.
    pub fn segment_free(&self, a: Vec2, b: Vec2) -> bool {
        let steps = ((b - a).norm() / (self.resolution * 0.5)).ceil().max(1.0) as usize;
        (0..=steps).all(|i| {
            let p = a + (b - a) * (i as f64 / steps as f64);
            self.cell_of(p).is_some_and(|c| self.is_free(c))
        })
    }

    /// Greedy line-of-sight smoothing; keeps endpoints even when they sit
    /// in an inflated cell (the route starts where the team is).
    fn shortcut(&self, raw: &[Vec2]) -> Vec<Vec2> {
        if raw.len() <= 2 {
            return raw.to_vec();
        }
        let mut out = vec![raw[0]];
        let mut i = 0;
        while i < raw.len() - 1 {
            let mut j = raw.len() - 1;
            while j > i + 1 && !self.segment_free(raw[i], raw[j]) {
                j -= 1;
            }
            out.push(raw[j]);
            i = j;
        }
        out
    }
}

/// Total length of a polyline.
pub fn path_length(path: &[Vec2]) -> f64 {
    path.windows(2).map(|w| (w[1] - w[0]).norm()).sum()
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::Shape;

    fn wall_with_door(door_half_width: f64) -> Map {
        let mut m = Map::open([0.0, 0.0], [10.0, 10.0]);
        let y = 5.0;
        let left = 5.0 - door_half_width;
        let right = 5.0 + door_half_width;
        m.obstacles.push(Shape::Box {
            center: Vec2::new(left / 2.0, y),
            half_extents: Vec2::new(left / 2.0, 0.2),
            angle: 0.0,
        });
        m.obstacles.push(Shape::Box {
            center: Vec2::new((right + 10.0) / 2.0, y),
            half_extents: Vec2::new((10.0 - right) / 2.0, 0.2),
            angle: 0.0,
        });
        m
    }

    #[test]
    fn astar_finds_the_door_and_stays_clear() {
        let m = wall_with_door(1.0);
        let g = OccupancyGrid::new(&m, 0.1, 0.5).unwrap();
        let path = g
            .astar(Vec2::new(2.0, 2.0), Vec2::new(8.0, 8.0), 1.0, 0.5)
            .unwrap();
        for w in path.windows(2) {
            assert!(g.segment_free(w[0], w[1]));
        }
        // Must cross y = 5 through the door.
        let crosses: Vec<f64> = path
            .windows(2)
            .filter(|w| (w[0].y - 5.0) * (w[1].y - 5.0) <= 0.0)
            .map(|w| w[0].x + (5.0 - w[0].y) / (w[1].y - w[0].y) * (w[1].x - w[0].x))
            .collect();
        assert_eq!(crosses.len(), 1);
        assert!((crosses[0] - 5.0).abs() < 0.5, "crossed at {}", crosses[0]);
    }

    #[test]
    fn astar_refuses_a_door_narrower_than_the_footprint() {
        let m = wall_with_door(0.4);
        let g = OccupancyGrid::new(&m, 0.1, 0.6).unwrap();
        assert!(g
            .astar(Vec2::new(2.0, 2.0), Vec2::new(8.0, 8.0), 0.0, 0.0)
            .is_none());
    }

    #[test]
    fn bad_resolution_is_an_error() {
        let m = Map::open([0.0, 0.0], [1.0, 1.0]);
        assert!(OccupancyGrid::new(&m, 0.0, 0.1).is_err());
        assert!(OccupancyGrid::new(&m, f64::NAN, 0.1).is_err());
    }
}
