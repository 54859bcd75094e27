//! Signed minimum distance (eq. 8) between the formation footprint, a
//! capsule of radius r between the end robots' centres `a` and `b`, and an
//! obstacle, with its gradient with respect to `a` and `b`.
//!
//! The gradient with respect to a rigid shift of the capsule is the contact
//! normal (parry: `−normal1`); the closest point sits at `a + τ (b − a)` on
//! the segment, so by the envelope theorem `a` receives `(1 − τ)` of it and
//! `b` receives `τ`. Discs use a closed form (~3 ns against ~80 ns for a
//! parry query, notes/solver-crates.md); boxes use `parry2d_f64::query::contact`.

use crate::problem::Obstacle;
use parry2d_f64::math::{Pose, Rotation, Vector};
use parry2d_f64::shape::{Capsule, Cuboid};
use tandem_map::Vec2;

/// Distance (m, negative when overlapping) and gradients.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Smd {
    pub distance: f64,
    /// ∂distance/∂a.
    pub grad_a: Vec2,
    /// ∂distance/∂b.
    pub grad_b: Vec2,
}

/// Beyond this parry reports no contact; we then return the distance between
/// bounding discs, which is a lower bound no larger than the truth.
const PREDICTION_M: f64 = 1e3;

fn closest_on_segment(a: Vec2, b: Vec2, p: Vec2) -> (f64, Vec2) {
    let e = b - a;
    let l2 = e.norm_squared();
    let tau = if l2 > 1e-18 {
        ((p - a).dot(&e) / l2).clamp(0.0, 1.0)
    } else {
        0.0
    };
    (tau, a + e * tau)
}

/// Signed distance between the capsule (a, b, radius) and `obstacle` whose
/// centre is at `center` (already predicted forward).
pub fn capsule_smd(a: Vec2, b: Vec2, radius: f64, obstacle: &Obstacle, center: Vec2) -> Smd {
    match obstacle {
        Obstacle::Disc { radius: ro, .. } => {
            let (tau, q) = closest_on_segment(a, b, center);
            let v = q - center;
            let n = v.norm();
            let dir = if n > 1e-12 {
                v / n
            } else {
                // Centre on the segment: push out sideways.
                let e = b - a;
                let l = e.norm();
                if l > 1e-12 {
                    Vec2::new(-e.y, e.x) / l
                } else {
                    Vec2::new(1.0, 0.0)
                }
            };
            Smd {
                distance: n - radius - ro,
                grad_a: dir * (1.0 - tau),
                grad_b: dir * tau,
            }
        }
        Obstacle::Box {
            half_extents,
            angle,
            ..
        } => {
            let capsule = Capsule::new(Vector::new(a.x, a.y), Vector::new(b.x, b.y), radius);
            let cuboid = Cuboid::new(Vector::new(half_extents.x, half_extents.y));
            let pose2 = Pose::from_parts(Vector::new(center.x, center.y), Rotation::new(*angle));
            match parry2d_f64::query::contact(
                &Pose::IDENTITY,
                &capsule,
                &pose2,
                &cuboid,
                PREDICTION_M,
            ) {
                Ok(Some(c)) => {
                    let n1 = Vec2::new(c.normal1.x, c.normal1.y);
                    // Point of the segment behind the contact point.
                    let on_segment = Vec2::new(c.point1.x, c.point1.y) - n1 * radius;
                    let (tau, _) = closest_on_segment(a, b, on_segment);
                    Smd {
                        distance: c.dist,
                        grad_a: -n1 * (1.0 - tau),
                        grad_b: -n1 * tau,
                    }
                }
                _ => {
                    let (tau, q) = closest_on_segment(a, b, center);
                    let v = q - center;
                    let n = v.norm().max(1e-12);
                    let dir = v / n;
                    Smd {
                        distance: n - radius - half_extents.norm(),
                        grad_a: dir * (1.0 - tau),
                        grad_b: dir * tau,
                    }
                }
            }
        }
    }
}

/// Signed distance between the disc of `radius` at `p` (one end of the
/// capsule) and a box obstacle centred at `center`: the end robots' own
/// rows for boxes. When the bar lies parallel to a box face the capsule's
/// closest point jumps between its two ends from one iterate to the next;
/// with both ends constrained on their own the QP sees both and the SQP
/// does not oscillate. Closed form (point–box distance of `tandem_map`).
pub fn end_disc_smd(
    p: Vec2,
    radius: f64,
    obstacle: &Obstacle,
    center: Vec2,
) -> Option<(f64, Vec2)> {
    match obstacle {
        Obstacle::Box {
            half_extents,
            angle,
            ..
        } => {
            let shape = tandem_map::Shape::Box {
                center,
                half_extents: *half_extents,
                angle: *angle,
            };
            let c = shape.clearance(p);
            Some((c.distance - radius, c.normal))
        }
        Obstacle::Disc { .. } => None,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn fd(a: Vec2, b: Vec2, r: f64, o: &Obstacle) -> (Vec2, Vec2) {
        let c = o.center_at(0.0);
        let h = 1e-6;
        let d = |a: Vec2, b: Vec2| capsule_smd(a, b, r, o, c).distance;
        let ex = Vec2::new(h, 0.0);
        let ey = Vec2::new(0.0, h);
        let ga = Vec2::new(
            (d(a + ex, b) - d(a - ex, b)) / (2.0 * h),
            (d(a + ey, b) - d(a - ey, b)) / (2.0 * h),
        );
        let gb = Vec2::new(
            (d(a, b + ex) - d(a, b - ex)) / (2.0 * h),
            (d(a, b + ey) - d(a, b - ey)) / (2.0 * h),
        );
        (ga, gb)
    }

    #[test]
    fn gradients_match_finite_differences_for_discs_and_boxes() {
        let obstacles = [
            Obstacle::Disc {
                center: Vec2::new(1.0, 1.5),
                radius: 0.4,
                velocity: Vec2::zeros(),
            },
            Obstacle::Box {
                center: Vec2::new(0.7, 1.6),
                half_extents: Vec2::new(0.5, 0.3),
                angle: 0.4,
                velocity: Vec2::zeros(),
            },
        ];
        let caps = [
            (Vec2::new(0.0, 0.0), Vec2::new(1.2, 0.1)),
            (Vec2::new(-0.5, 0.8), Vec2::new(0.4, 0.2)),
            (Vec2::new(1.9, 1.0), Vec2::new(2.2, 2.1)),
        ];
        for o in &obstacles {
            for &(a, b) in &caps {
                let s = capsule_smd(a, b, 0.3, o, o.center_at(0.0));
                let (ga, gb) = fd(a, b, 0.3, o);
                assert!(
                    (s.grad_a - ga).norm() < 1e-4,
                    "{o:?} {a:?} {b:?}: {:?} vs {ga:?}",
                    s.grad_a
                );
                assert!(
                    (s.grad_b - gb).norm() < 1e-4,
                    "{o:?} {a:?} {b:?}: {:?} vs {gb:?}",
                    s.grad_b
                );
            }
        }
    }

    #[test]
    fn distances_are_exact_and_signed() {
        let disc = Obstacle::Disc {
            center: Vec2::new(0.6, 1.0),
            radius: 0.2,
            velocity: Vec2::zeros(),
        };
        let s = capsule_smd(
            Vec2::zeros(),
            Vec2::new(1.2, 0.0),
            0.3,
            &disc,
            disc.center_at(0.0),
        );
        assert!((s.distance - 0.5).abs() < 1e-12);
        let cuboid = Obstacle::Box {
            center: Vec2::new(0.6, 0.5),
            half_extents: Vec2::new(1.0, 0.1),
            angle: 0.0,
            velocity: Vec2::zeros(),
        };
        let s = capsule_smd(
            Vec2::zeros(),
            Vec2::new(1.2, 0.0),
            0.3,
            &cuboid,
            cuboid.center_at(0.0),
        );
        assert!((s.distance - 0.1).abs() < 1e-9, "{}", s.distance);
        let s = capsule_smd(
            Vec2::new(0.0, 0.4),
            Vec2::new(1.2, 0.4),
            0.3,
            &cuboid,
            cuboid.center_at(0.0),
        );
        assert!((s.distance + 0.3).abs() < 1e-9, "{}", s.distance);
    }
}
