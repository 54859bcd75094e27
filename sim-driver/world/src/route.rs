//! The person's route: a roadmap from the Voronoi partition of the free
//! space (cells equidistant from two different obstacles, i.e. the
//! clearance-maximising ridges), A* on it between waypoints, smoothed, and
//! string-pulled: a walker cuts the ridge's curves wherever the straight
//! line still keeps their comfort clearance, as people do in open space.
//! The robots never see this route.

use crate::Vec2;
use tandem_map::{neighbours8, Map};

/// Clearance a walker keeps from obstacles and walls beyond their own
/// radius where the map allows it, metres. Pedestrians keep about half a
/// metre from walls and columns; where the roadmap's ridge itself has less
/// (a gap), the route keeps the ridge's clearance.
pub const PERSON_CLEARANCE_M: f64 = 0.5;

/// A leg goes straight, though closer to an obstacle than
/// `PERSON_CLEARANCE_M`, when the roadmap's way round is more than this
/// many times as long and the person fits: people squeeze through a gap
/// they fit rather than walk round a long wall.
pub const MAX_DETOUR_FACTOR: f64 = 2.0;

/// Sampling step of segment clearance checks, metres.
const SEGMENT_STEP_M: f64 = 0.05;

/// The smallest distance to an obstacle or wall along the segment `a`-`b`.
pub fn segment_clearance(map: &Map, a: Vec2, b: Vec2) -> f64 {
    let steps = ((b - a).norm() / SEGMENT_STEP_M).ceil().max(1.0) as usize;
    (0..=steps)
        .map(|i| map.distance(a + (b - a) * (i as f64 / steps as f64)))
        .fold(f64::INFINITY, f64::min)
}

/// Length of a polyline, metres.
fn length(pts: &[Vec2]) -> f64 {
    pts.windows(2).map(|w| (w[1] - w[0]).norm()).sum()
}

/// The person's way from `from` to `to` (both included): straight when
/// the line keeps `radius + PERSON_CLEARANCE_M` from everything; else the
/// roadmap's A* path, string-pulled; straight after all when the person
/// fits along the line and the roadmap's way is over `MAX_DETOUR_FACTOR`
/// times as long (or there is none).
pub fn leg(map: &Map, roadmap: &Roadmap, radius: f64, from: Vec2, to: Vec2) -> Vec<Vec2> {
    let direct = segment_clearance(map, from, to);
    if direct >= radius + PERSON_CLEARANCE_M {
        return vec![from, to];
    }
    match roadmap.path(from, to) {
        Some(p) if direct < radius || length(&p) <= MAX_DETOUR_FACTOR * (to - from).norm() => {
            pull_string(map, &p, radius + PERSON_CLEARANCE_M)
        }
        _ => vec![from, to],
    }
}

/// Shortcuts `pts`: from each kept point, straight to the farthest point
/// the segment to which keeps `min(comfort, the clearance of the points it
/// replaces)`, so a cut never comes closer to an obstacle than the ridge
/// did, nor closer than `comfort` where the ridge was farther.
pub fn pull_string(map: &Map, pts: &[Vec2], comfort: f64) -> Vec<Vec2> {
    let Some(&first) = pts.first() else {
        return Vec::new();
    };
    let clear: Vec<f64> = pts.iter().map(|p| map.distance(*p)).collect();
    let mut out = vec![first];
    let mut i = 0;
    while i + 1 < pts.len() {
        let mut j = i + 1;
        let mut floor = clear[i].min(clear[j]);
        while j + 1 < pts.len() {
            let f = floor.min(clear[j + 1]);
            if segment_clearance(map, pts[i], pts[j + 1]) < f.min(comfort) - 1e-3 {
                break;
            }
            floor = f;
            j += 1;
        }
        out.push(pts[j]);
        i = j;
    }
    out
}

/// Grid-based generalised Voronoi roadmap of a map.
pub struct Roadmap {
    origin: Vec2,
    res: f64,
    w: usize,
    h: usize,
    /// Clearance minus the person's radius (free when >= 0).
    margin: Vec<f64>,
    /// True on Voronoi ridges.
    ridge: Vec<bool>,
}

/// Index of the nearest obstacle (walls are -1..-4) and its distance.
fn nearest_feature(map: &Map, p: Vec2) -> (i64, f64) {
    let walls = [
        p.x - map.min[0],
        map.max[0] - p.x,
        p.y - map.min[1],
        map.max[1] - p.y,
    ];
    let mut best = (-1i64, walls[0]);
    for (i, d) in walls.iter().enumerate().skip(1) {
        if *d < best.1 {
            best = (-(i as i64) - 1, *d);
        }
    }
    for (i, s) in map.obstacles.iter().enumerate() {
        let d = s.distance(p);
        if d < best.1 {
            best = (i as i64, d);
        }
    }
    best
}

impl Roadmap {
    pub fn new(map: &Map, resolution: f64, person_radius: f64) -> Self {
        let w = ((map.max[0] - map.min[0]) / resolution).ceil() as usize;
        let h = ((map.max[1] - map.min[1]) / resolution).ceil() as usize;
        let origin = Vec2::new(map.min[0], map.min[1]);
        let mut label = vec![0i64; w * h];
        let mut margin = vec![0.0; w * h];
        for y in 0..h {
            for x in 0..w {
                let c = origin
                    + Vec2::new((x as f64 + 0.5) * resolution, (y as f64 + 0.5) * resolution);
                let (l, d) = nearest_feature(map, c);
                label[y * w + x] = l;
                margin[y * w + x] = d - person_radius;
            }
        }
        let mut ridge = vec![false; w * h];
        for y in 0..h {
            for x in 0..w {
                let i = y * w + x;
                if margin[i] < 0.0 {
                    continue;
                }
                let l = label[i];
                let differs = (x + 1 < w && label[i + 1] != l) || (y + 1 < h && label[i + w] != l);
                ridge[i] = differs;
            }
        }
        Self {
            origin,
            res: resolution,
            w,
            h,
            margin,
            ridge,
        }
    }

    fn cell(&self, p: Vec2) -> (usize, usize) {
        let q = (p - self.origin) / self.res;
        (
            (q.x.max(0.0) as usize).min(self.w - 1),
            (q.y.max(0.0) as usize).min(self.h - 1),
        )
    }

    fn center(&self, (x, y): (usize, usize)) -> Vec2 {
        self.origin + Vec2::new((x as f64 + 0.5) * self.res, (y as f64 + 0.5) * self.res)
    }

    fn free(&self, (x, y): (usize, usize)) -> bool {
        self.margin[y * self.w + x] >= 0.0
    }

    /// A* from `a` to `b`: moving along ridges costs the path length,
    /// elsewhere five times as much, so the route joins the nearest ridge
    /// and follows it (clearance-maximising) wherever the map allows.
    pub fn path(&self, a: Vec2, b: Vec2) -> Option<Vec<Vec2>> {
        let (s, g) = (self.cell(a), self.cell(b));
        let scale = 1000.0;
        let (cells, _) = pathfinding::prelude::astar(
            &s,
            |&(x, y)| {
                let mut out = Vec::with_capacity(8);
                for step in neighbours8((x, y), self.w, self.h) {
                    let n = step.to;
                    if !self.free(n) && n != g {
                        continue;
                    }
                    let len = step.length * self.res;
                    let factor = if self.ridge[n.1 * self.w + n.0] {
                        1.0
                    } else {
                        5.0
                    };
                    out.push((n, (len * factor * scale) as u64));
                }
                out
            },
            |&(x, y)| {
                let d = ((x as f64 - g.0 as f64).powi(2) + (y as f64 - g.1 as f64).powi(2)).sqrt();
                (d * self.res * scale) as u64
            },
            |&c| c == g,
        )?;
        let mut pts: Vec<Vec2> = Vec::with_capacity(cells.len());
        pts.push(a);
        pts.extend(
            cells
                .iter()
                .skip(1)
                .take(cells.len().saturating_sub(2))
                .map(|&c| self.center(c)),
        );
        pts.push(b);
        Some(smooth(&pts, 4))
    }
}

/// Moving-average smoothing that keeps the endpoints, then thins points
/// closer than 0.2 m.
pub fn smooth(pts: &[Vec2], passes: usize) -> Vec<Vec2> {
    let mut p = pts.to_vec();
    for _ in 0..passes {
        if p.len() < 3 {
            break;
        }
        let mut q = p.clone();
        for i in 1..p.len() - 1 {
            q[i] = (p[i - 1] + p[i] * 2.0 + p[i + 1]) / 4.0;
        }
        p = q;
    }
    let mut out = vec![p[0]];
    for &v in &p[1..] {
        if (v - *out.last().expect("non-empty")).norm() >= 0.2 {
            out.push(v);
        }
    }
    if out.last() != p.last() {
        out.push(*p.last().expect("non-empty"));
    }
    out
}

/// A polyline with arc-length lookup.
#[derive(Clone, Debug)]
pub struct Polyline {
    pub points: Vec<Vec2>,
    cum: Vec<f64>,
}

impl Polyline {
    pub fn new(points: Vec<Vec2>) -> Self {
        let mut cum = Vec::with_capacity(points.len());
        let mut s = 0.0;
        for (i, p) in points.iter().enumerate() {
            if i > 0 {
                s += (p - points[i - 1]).norm();
            }
            cum.push(s);
        }
        Self { points, cum }
    }

    pub fn length(&self) -> f64 {
        self.cum.last().copied().unwrap_or(0.0)
    }

    /// Point and unit direction at arc length `s` (clamped).
    pub fn at(&self, s: f64) -> (Vec2, Vec2) {
        let n = self.points.len();
        if n == 1 {
            return (self.points[0], Vec2::new(1.0, 0.0));
        }
        let s = s.clamp(0.0, self.length());
        let i = match self.cum.binary_search_by(|c| c.total_cmp(&s)) {
            Ok(i) => i.min(n - 2),
            Err(i) => i.saturating_sub(1).min(n - 2),
        };
        let (a, b) = (self.points[i], self.points[i + 1]);
        let seg = (b - a).norm();
        let dir = if seg > 1e-12 {
            (b - a) / seg
        } else {
            Vec2::new(1.0, 0.0)
        };
        let t = if seg > 1e-12 {
            (s - self.cum[i]) / seg
        } else {
            0.0
        };
        (a + (b - a) * t, dir)
    }

    /// Arc length of the point of the polyline nearest to `p`.
    pub fn project(&self, p: Vec2) -> f64 {
        self.project_between(p, 0.0, f64::INFINITY)
    }

    /// Arc length of the point nearest to `p` among those with arc length
    /// in `[lo, hi]` (for tracking progress along a path that passes near
    /// itself, e.g. around both sides of a wall).
    pub fn project_between(&self, p: Vec2, lo: f64, hi: f64) -> f64 {
        let mut best = (f64::INFINITY, lo.clamp(0.0, self.length()));
        for i in 0..self.points.len().saturating_sub(1) {
            let (a, b) = (self.points[i], self.points[i + 1]);
            let e = b - a;
            let len = e.norm();
            let (s0, s1) = (self.cum[i], self.cum[i] + len);
            if s1 < lo || s0 > hi || len < 1e-12 {
                continue;
            }
            let t_hi = ((hi - s0) / len).min(1.0);
            // Rounding can put `lo` a hair past this segment's end.
            let t_lo = ((lo - s0) / len).max(0.0).min(t_hi);
            let t = ((p - a).dot(&e) / (len * len)).clamp(t_lo, t_hi);
            let d = (a + e * t - p).norm();
            if d < best.0 {
                best = (d, s0 + t * len);
            }
        }
        best.1
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use tandem_map::Shape;

    #[test]
    fn roadmap_route_keeps_clear_of_obstacles() {
        let mut m = Map::open([0.0, 0.0], [20.0, 10.0]);
        m.obstacles.push(Shape::Disc {
            center: Vec2::new(10.0, 5.0),
            radius: 2.0,
        });
        let r = Roadmap::new(&m, 0.1, 0.25);
        let path = r.path(Vec2::new(2.0, 5.0), Vec2::new(18.0, 5.0)).unwrap();
        let min_clear = path
            .iter()
            .map(|p| m.distance(*p))
            .fold(f64::INFINITY, f64::min);
        // The ridge between the disc and the walls is 1.5 m from both.
        assert!(
            min_clear > 1.0,
            "route passes {min_clear} m from an obstacle"
        );
    }

    #[test]
    fn projection_between_bounds_at_a_segment_end_does_not_panic() {
        // `lo` exactly at a segment's end: (lo − s0) / len rounds to just
        // over 1 for some lengths. Sweep many.
        let mut x = 0.37_f64;
        for _ in 0..20_000 {
            x = (x * 7.31 + 0.113).fract();
            let (a, b) = (Vec2::new(10.0 * x, 3.0), Vec2::new(40.0 * x + 1.0, 5.0 * x));
            let p = Polyline::new(vec![Vec2::zeros(), a, b, b + Vec2::new(0.0, 1.0)]);
            let lo = p.cum[2];
            let s = p.project_between(b + Vec2::new(1.0, 0.5), lo, lo + 0.75);
            assert!(
                s >= lo - 1e-9 && s <= lo + 0.75 + 1e-9,
                "{s} outside [{lo}, +0.75]"
            );
        }
    }

    #[test]
    fn polyline_lookup_and_projection_agree() {
        let p = Polyline::new(vec![
            Vec2::new(0.0, 0.0),
            Vec2::new(3.0, 0.0),
            Vec2::new(3.0, 4.0),
        ]);
        assert!((p.length() - 7.0).abs() < 1e-12);
        let (q, d) = p.at(5.0);
        assert!((q - Vec2::new(3.0, 2.0)).norm() < 1e-12);
        assert!((d - Vec2::new(0.0, 1.0)).norm() < 1e-12);
        assert!((p.project(Vec2::new(3.5, 2.0)) - 5.0).abs() < 1e-12);
    }
}
