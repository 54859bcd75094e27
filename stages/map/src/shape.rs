//! Obstacle shapes with closed-form signed distances of a point, and the
//! exact distance of a segment (parry's shape queries).

use crate::{Clearance, Vec2};
use serde::{Deserialize, Serialize};

/// A static obstacle. Serialised with a `shape` tag, e.g.
/// `{ shape = "disc", center = [5.0, 3.0], radius = 1.0 }`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(tag = "shape", rename_all = "lowercase", deny_unknown_fields)]
pub enum Shape {
    Disc {
        center: Vec2,
        radius: f64,
    },
    /// Rectangle of half sizes `half_extents`, rotated by `angle` radians.
    Box {
        center: Vec2,
        half_extents: Vec2,
        #[serde(default)]
        angle: f64,
    },
    /// Simple polygon (convex or not), vertices in either winding order.
    Polygon {
        vertices: Vec<Vec2>,
    },
}

#[derive(Debug, thiserror::Error, PartialEq)]
pub enum ShapeError {
    #[error("a value is not finite")]
    NotFinite,
    #[error("radius or half extent must be positive")]
    NonPositiveSize,
    #[error("a polygon needs at least 3 vertices")]
    TooFewVertices,
}

impl Shape {
    pub fn validate(&self) -> Result<(), ShapeError> {
        let finite = |v: &Vec2| v.x.is_finite() && v.y.is_finite();
        match self {
            Shape::Disc { center, radius } => {
                if !finite(center) || !radius.is_finite() {
                    return Err(ShapeError::NotFinite);
                }
                if *radius <= 0.0 {
                    return Err(ShapeError::NonPositiveSize);
                }
            }
            Shape::Box {
                center,
                half_extents,
                angle,
            } => {
                if !finite(center) || !finite(half_extents) || !angle.is_finite() {
                    return Err(ShapeError::NotFinite);
                }
                if half_extents.x <= 0.0 || half_extents.y <= 0.0 {
                    return Err(ShapeError::NonPositiveSize);
                }
            }
            Shape::Polygon { vertices } => {
                if vertices.len() < 3 {
                    return Err(ShapeError::TooFewVertices);
                }
                if !vertices.iter().all(finite) {
                    return Err(ShapeError::NotFinite);
                }
            }
        }
        Ok(())
    }

    /// Signed distance from `p` to the shape's surface (negative inside).
    pub fn distance(&self, p: Vec2) -> f64 {
        match self {
            Shape::Disc { center, radius } => (p - center).norm() - radius,
            _ => self.clearance(p).distance,
        }
    }

    /// Distance from the segment `a`–`b` to the shape, 0 when they touch or
    /// overlap (exact: closed form for a disc, parry's distance query for a
    /// box and for each edge of a polygon, an endpoint inside the polygon
    /// being overlap). Allocates nothing.
    pub fn segment_distance(&self, a: Vec2, b: Vec2) -> f64 {
        use parry2d_f64::math::{Pose, Rotation, Vector};
        use parry2d_f64::shape::{Cuboid, Segment};
        let segment = Segment::new(Vector::new(a.x, a.y), Vector::new(b.x, b.y));
        let query = |pose: &Pose, shape: &dyn parry2d_f64::shape::Shape| {
            // Every pair here is supported; were one not, count it as touching.
            parry2d_f64::query::distance(&Pose::IDENTITY, &segment, pose, shape)
                .map_or(0.0, |d| d.distance.max(0.0))
        };
        match self {
            Shape::Disc { center, radius } => {
                let e = b - a;
                let t = ((center - a).dot(&e) / e.norm_squared().max(1e-300)).clamp(0.0, 1.0);
                ((a + e * t - center).norm() - radius).max(0.0)
            }
            Shape::Box {
                center,
                half_extents,
                angle,
            } => {
                let pose = Pose::from_parts(Vector::new(center.x, center.y), Rotation::new(*angle));
                query(
                    &pose,
                    &Cuboid::new(Vector::new(half_extents.x, half_extents.y)),
                )
            }
            Shape::Polygon { vertices } => {
                if self.distance(a) <= 0.0 {
                    return 0.0;
                }
                // The boundary edge by edge (no allocation: the sim-driver
                // asks every frame).
                least_over_edges(vertices, |edge| query(&Pose::IDENTITY, edge))
            }
        }
    }

    /// Distance from the oriented rectangle (`center`, `half_extents`,
    /// `angle`) to the shape, 0 when they touch or overlap: parry's
    /// distance query for a disc and a box; for a polygon each edge against
    /// the rectangle, with a vertex inside the rectangle or the rectangle's
    /// centre inside the polygon being overlap. Allocates nothing.
    pub fn rect_distance(&self, center: Vec2, half_extents: Vec2, angle: f64) -> f64 {
        use parry2d_f64::math::{Pose, Rotation, Vector};
        use parry2d_f64::shape::{Ball, Cuboid};
        let rect = Cuboid::new(Vector::new(half_extents.x, half_extents.y));
        let pose = Pose::from_parts(Vector::new(center.x, center.y), Rotation::new(angle));
        let query = |other_pose: &Pose, other: &dyn parry2d_f64::shape::Shape| {
            // Every pair here is supported; were one not, count it as touching.
            parry2d_f64::query::distance(&pose, &rect, other_pose, other)
                .map_or(0.0, |d| d.distance.max(0.0))
        };
        match self {
            Shape::Disc { center: c, radius } => query(
                &Pose::from_parts(Vector::new(c.x, c.y), Rotation::IDENTITY),
                &Ball::new(*radius),
            ),
            Shape::Box {
                center: c,
                half_extents: h,
                angle: a,
            } => query(
                &Pose::from_parts(Vector::new(c.x, c.y), Rotation::new(*a)),
                &Cuboid::new(Vector::new(h.x, h.y)),
            ),
            Shape::Polygon { vertices } => {
                let (sn, cs) = angle.sin_cos();
                let d = vertices[0] - center;
                let local = Vec2::new(cs * d.x + sn * d.y, -sn * d.x + cs * d.y);
                if self.distance(center) <= 0.0
                    || (local.x.abs() <= half_extents.x && local.y.abs() <= half_extents.y)
                {
                    return 0.0;
                }
                least_over_edges(vertices, |edge| query(&Pose::IDENTITY, edge))
            }
        }
    }

    /// Signed distance and its unit gradient (outward normal).
    pub fn clearance(&self, p: Vec2) -> Clearance {
        match self {
            Shape::Disc { center, radius } => {
                let d = p - center;
                let n = d.norm();
                let normal = if n > 1e-12 {
                    d / n
                } else {
                    Vec2::new(1.0, 0.0)
                };
                Clearance {
                    distance: n - radius,
                    normal,
                }
            }
            Shape::Box {
                center,
                half_extents,
                angle,
            } => box_clearance(p, *center, *half_extents, *angle),
            Shape::Polygon { vertices } => polygon_clearance(p, vertices),
        }
    }

    /// Centre of the shape's bounding box.
    pub fn center(&self) -> Vec2 {
        match self {
            Shape::Disc { center, .. } | Shape::Box { center, .. } => *center,
            Shape::Polygon { vertices } => {
                let (lo, hi) = self.aabb();
                let _ = vertices;
                (lo + hi) / 2.0
            }
        }
    }

    /// Axis-aligned bounding box `(min, max)`.
    pub fn aabb(&self) -> (Vec2, Vec2) {
        match self {
            Shape::Disc { center, radius } => {
                let r = Vec2::new(*radius, *radius);
                (center - r, center + r)
            }
            Shape::Box {
                center,
                half_extents,
                angle,
            } => {
                let (s, c) = angle.sin_cos();
                let ex = (c * half_extents.x).abs() + (s * half_extents.y).abs();
                let ey = (s * half_extents.x).abs() + (c * half_extents.y).abs();
                let e = Vec2::new(ex, ey);
                (center - e, center + e)
            }
            Shape::Polygon { vertices } => {
                let mut lo = Vec2::new(f64::INFINITY, f64::INFINITY);
                let mut hi = -lo;
                for v in vertices {
                    lo = lo.inf(v);
                    hi = hi.sup(v);
                }
                (lo, hi)
            }
        }
    }

    /// The same shape moved by `offset`.
    pub fn translated(&self, offset: Vec2) -> Shape {
        match self {
            Shape::Disc { center, radius } => Shape::Disc {
                center: center + offset,
                radius: *radius,
            },
            Shape::Box {
                center,
                half_extents,
                angle,
            } => Shape::Box {
                center: center + offset,
                half_extents: *half_extents,
                angle: *angle,
            },
            Shape::Polygon { vertices } => Shape::Polygon {
                vertices: vertices.iter().map(|v| v + offset).collect(),
            },
        }
    }
}

fn box_clearance(p: Vec2, center: Vec2, half: Vec2, angle: f64) -> Clearance {
    let (s, c) = angle.sin_cos();
    let d = p - center;
    // Into the box frame.
    let q = Vec2::new(c * d.x + s * d.y, -s * d.x + c * d.y);
    let a = Vec2::new(q.x.abs() - half.x, q.y.abs() - half.y);
    let (distance, local) = if a.x > 0.0 || a.y > 0.0 {
        let out = Vec2::new(a.x.max(0.0), a.y.max(0.0));
        let n = out.norm();
        (n, Vec2::new(out.x * q.x.signum(), out.y * q.y.signum()) / n)
    } else if a.x > a.y {
        (a.x, Vec2::new(q.x.signum(), 0.0))
    } else {
        (a.y, Vec2::new(0.0, q.y.signum()))
    };
    let normal = Vec2::new(c * local.x - s * local.y, s * local.x + c * local.y);
    Clearance { distance, normal }
}

fn polygon_clearance(p: Vec2, vertices: &[Vec2]) -> Clearance {
    let mut best_sq = f64::INFINITY;
    let mut best_vec = Vec2::new(1.0, 0.0);
    let mut inside = false;
    let n = vertices.len();
    for i in 0..n {
        let a = vertices[i];
        let b = vertices[(i + 1) % n];
        let e = b - a;
        let t = ((p - a).dot(&e) / e.norm_squared().max(1e-300)).clamp(0.0, 1.0);
        let v = p - (a + e * t);
        let dsq = v.norm_squared();
        if dsq < best_sq {
            best_sq = dsq;
            best_vec = v;
        }
        // Crossing-number test.
        if (a.y > p.y) != (b.y > p.y) && p.x < a.x + (p.y - a.y) / (b.y - a.y) * e.x {
            inside = !inside;
        }
    }
    let d = best_sq.sqrt();
    let dir = if d > 1e-12 {
        best_vec / d
    } else {
        Vec2::new(1.0, 0.0)
    };
    if inside {
        Clearance {
            distance: -d,
            normal: -dir,
        }
    } else {
        Clearance {
            distance: d,
            normal: dir,
        }
    }
}

/// The least of `f` over a polygon's edges (as parry segments).
fn least_over_edges(vertices: &[Vec2], f: impl Fn(&parry2d_f64::shape::Segment) -> f64) -> f64 {
    use parry2d_f64::math::Vector;
    let v = |i: usize| Vector::new(vertices[i].x, vertices[i].y);
    (0..vertices.len())
        .map(|i| {
            f(&parry2d_f64::shape::Segment::new(
                v(i),
                v((i + 1) % vertices.len()),
            ))
        })
        .fold(f64::INFINITY, f64::min)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn finite_difference(s: &Shape, p: Vec2) -> Vec2 {
        let h = 1e-6;
        let dx =
            (s.distance(p + Vec2::new(h, 0.0)) - s.distance(p - Vec2::new(h, 0.0))) / (2.0 * h);
        let dy =
            (s.distance(p + Vec2::new(0.0, h)) - s.distance(p - Vec2::new(0.0, h))) / (2.0 * h);
        Vec2::new(dx, dy)
    }

    /// A disc, a rotated box and a polygon that is not convex.
    fn test_shapes() -> [Shape; 3] {
        [
            Shape::Disc {
                center: Vec2::new(1.0, 2.0),
                radius: 0.5,
            },
            Shape::Box {
                center: Vec2::new(0.0, 0.0),
                half_extents: Vec2::new(1.0, 0.4),
                angle: 0.6,
            },
            Shape::Polygon {
                vertices: vec![
                    Vec2::new(0.0, 0.0),
                    Vec2::new(2.0, 0.0),
                    Vec2::new(2.0, 2.0),
                    Vec2::new(1.0, 0.8),
                    Vec2::new(0.0, 2.0),
                ],
            },
        ]
    }

    #[test]
    fn a_segment_distance_is_the_least_point_distance_along_it() {
        let shapes = test_shapes();
        let segments = [
            (Vec2::new(-3.0, 3.0), Vec2::new(3.0, 3.5)),
            (Vec2::new(2.0, 2.0), Vec2::new(2.5, 1.5)),
            (Vec2::new(-2.0, -1.0), Vec2::new(2.5, 4.0)),
            (Vec2::new(0.2, 0.2), Vec2::new(0.5, 0.5)),
        ];
        for s in &shapes {
            for &(a, b) in &segments {
                // Sampled every 0.1 mm: the least point distance, 0 inside.
                let sampled = (0..=100_000)
                    .map(|i| s.distance(a + (b - a) * (i as f64 / 1e5)).max(0.0))
                    .fold(f64::INFINITY, f64::min);
                let exact = s.segment_distance(a, b);
                assert!(
                    (exact - sampled).abs() < 1e-4,
                    "{s:?} {a:?}-{b:?}: {exact} vs {sampled}"
                );
            }
        }
    }

    #[test]
    fn a_rectangle_distance_is_the_least_point_distance_over_it() {
        let shapes = test_shapes();
        // (centre, half extents, angle): apart, touching, around a shape,
        // inside a polygon's notch, and a small shape under a large one.
        let rects = [
            (Vec2::new(3.5, 3.0), Vec2::new(0.6, 0.4), 0.3),
            (Vec2::new(1.0, 1.4), Vec2::new(0.2, 0.1), -0.7),
            (Vec2::new(0.5, 0.5), Vec2::new(3.0, 3.0), 0.0),
            (Vec2::new(-2.0, -1.5), Vec2::new(0.5, 0.25), 1.1),
        ];
        for s in &shapes {
            for &(c, h, angle) in &rects {
                let (sn, cs) = f64::sin_cos(angle);
                let n = 400;
                let mut sampled = f64::INFINITY;
                for i in 0..=n {
                    for j in 0..=n {
                        let x = h.x * (2.0 * i as f64 / n as f64 - 1.0);
                        let y = h.y * (2.0 * j as f64 / n as f64 - 1.0);
                        let p = c + Vec2::new(cs * x - sn * y, sn * x + cs * y);
                        sampled = sampled.min(s.distance(p).max(0.0));
                    }
                }
                let exact = s.rect_distance(c, h, angle);
                // The grid's spacing bounds the sampled figure's error.
                assert!(
                    exact <= sampled + 1e-9 && sampled - exact < 0.02,
                    "{s:?} {c:?} {h:?}: {exact} vs {sampled}"
                );
            }
        }
    }

    #[test]
    fn normals_are_distance_gradients() {
        let shapes = test_shapes();
        let points = [
            Vec2::new(2.3, -0.7),
            Vec2::new(0.1, 0.05),
            Vec2::new(1.3, 3.1),
            Vec2::new(-1.3, 0.9),
            Vec2::new(1.4, 0.3),
        ];
        for s in &shapes {
            for &p in &points {
                let c = s.clearance(p);
                let g = finite_difference(s, p);
                assert!(
                    (c.normal - g).norm() < 1e-5,
                    "{s:?} at {p:?}: {:?} vs {g:?}",
                    c.normal
                );
            }
        }
    }

    #[test]
    fn box_distance_is_exact() {
        let s = Shape::Box {
            center: Vec2::new(0.0, 0.0),
            half_extents: Vec2::new(1.0, 0.5),
            angle: std::f64::consts::FRAC_PI_2,
        };
        // Rotated 90 degrees: extends 0.5 in x and 1.0 in y.
        assert!((s.distance(Vec2::new(1.5, 0.0)) - 1.0).abs() < 1e-12);
        assert!((s.distance(Vec2::new(0.0, 1.5)) - 0.5).abs() < 1e-12);
        assert!((s.distance(Vec2::new(0.0, 0.0)) + 0.5).abs() < 1e-12);
    }

    #[test]
    fn polygon_sign_follows_inside() {
        let s = Shape::Polygon {
            vertices: vec![
                Vec2::new(0.0, 0.0),
                Vec2::new(0.0, 2.0),
                Vec2::new(2.0, 0.0),
            ],
        };
        assert!(s.distance(Vec2::new(0.3, 0.3)) < 0.0);
        assert!(s.distance(Vec2::new(1.5, 1.5)) > 0.0);
    }
}
