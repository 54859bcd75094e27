//! Signed minimum distance (eq. 8) between the formation footprint, a
//! capsule of radius r between the end robots' centres `a` and `b` (a bar)
//! or the rectangle of half depth `τ |b − a|` about that axis grown by r (a
//! table, `tandem_map::footprint`), and an obstacle, with its gradient with
//! respect to `a` and `b`.
//!
//! The gradient with respect to a rigid shift of the capsule is the contact
//! normal (parry: `−normal1`); the closest point sits at `a + τ (b − a)` on
//! the segment, so by the envelope theorem `a` receives `(1 − τ)` of it and
//! `b` receives `τ`. Discs use a closed form (~3 ns against ~80 ns for a
//! parry query, notes/solver-crates.md); boxes use `parry2d_f64::query::contact`.

use crate::problem::Obstacle;
use parry2d_f64::math::{Pose, Rotation, Vector};
use parry2d_f64::shape::{Capsule, Cuboid};
use tandem_map::footprint::{
    body_coordinates, closest_on_core, core_corner, core_rectangle, inside_core, split_gradient,
};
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

/// Parameter `τ ∈ [0, 1]` and point of the segment `a`–`b` closest to `p`.
pub fn closest_on_segment(a: Vec2, b: Vec2, p: Vec2) -> (f64, Vec2) {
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

/// Signed distance between the footprint (the core of half depth
/// `half_depth` between `a` and `b`, grown by `radius`) and `obstacle`
/// centred at `center`: [`capsule_smd`] for a bar. For a table the closest
/// core point `q = a + s e + t e⊥` carries the contact normal to `a` and
/// `b` through the chain rule (`tandem_map::footprint::split_gradient`;
/// envelope theorem, as for the capsule).
pub fn footprint_smd(
    a: Vec2,
    b: Vec2,
    half_depth: f64,
    radius: f64,
    obstacle: &Obstacle,
    center: Vec2,
) -> Smd {
    if half_depth == 0.0 {
        return capsule_smd(a, b, radius, obstacle, center);
    }
    let of = |coords: [f64; 2], distance: f64, g: Vec2| {
        let (grad_a, grad_b) = split_gradient(coords, g);
        Smd {
            distance,
            grad_a,
            grad_b,
        }
    };
    match obstacle {
        Obstacle::Disc { radius: ro, .. } => {
            let (coords, q) = closest_on_core(a, b, half_depth, center);
            if let Some((normal, depth)) = inside_core(a, b, half_depth, center) {
                // Centre under the table: out through the nearest side.
                return of(coords, -depth - radius - ro, -normal);
            }
            let v = q - center;
            let n = v.norm().max(1e-12);
            of(coords, n - radius - ro, v / n)
        }
        Obstacle::Box {
            half_extents,
            angle,
            ..
        } => {
            let (c1, h1, a1) = core_rectangle(a, b, half_depth);
            let core = Cuboid::new(Vector::new(h1.x, h1.y));
            let pose1 = Pose::from_parts(Vector::new(c1.x, c1.y), Rotation::new(a1));
            let cuboid = Cuboid::new(Vector::new(half_extents.x, half_extents.y));
            let pose2 = Pose::from_parts(Vector::new(center.x, center.y), Rotation::new(*angle));
            match parry2d_f64::query::contact(&pose1, &core, &pose2, &cuboid, PREDICTION_M) {
                Ok(Some(c)) => {
                    let n1 = Vec2::new(c.normal1.x, c.normal1.y);
                    let [s, t] = body_coordinates(a, b, Vec2::new(c.point1.x, c.point1.y));
                    let coords = [s.clamp(0.0, 1.0), t.clamp(-half_depth, half_depth)];
                    of(coords, c.dist - radius, -n1)
                }
                _ => {
                    let (coords, q) = closest_on_core(a, b, half_depth, center);
                    let v = q - center;
                    let n = v.norm().max(1e-12);
                    of(coords, n - radius - half_extents.norm(), v / n)
                }
            }
        }
    }
}

/// Corner `j` (0..4) of the footprint's core as a disc of `radius` against
/// a box obstacle (`end_disc_smd`), with the gradients carried to `a` and
/// `b`; corners 0 and 1 of a bar are its end robots, corners 2 and 3 a bar
/// lacks (`None`), as a disc obstacle does.
pub fn core_corner_smd(
    a: Vec2,
    b: Vec2,
    half_depth: f64,
    radius: f64,
    obstacle: &Obstacle,
    center: Vec2,
    j: usize,
) -> Option<Smd> {
    if half_depth == 0.0 && j >= 2 {
        return None;
    }
    let (coords, p) = core_corner(a, b, half_depth, j);
    let (distance, nrm) = end_disc_smd(p, radius, obstacle, center)?;
    let (grad_a, grad_b) = if half_depth == 0.0 {
        // A bar's ends: the whole gradient on one end.
        if j == 0 {
            (nrm, Vec2::zeros())
        } else {
            (Vec2::zeros(), nrm)
        }
    } else {
        split_gradient(coords, nrm)
    };
    Some(Smd {
        distance,
        grad_a,
        grad_b,
    })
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

/// Signed distance between the capsule (a, b, radius) and corner `v` (0..4)
/// of a box obstacle centred at `center`, with its gradients; `None` for a
/// disc. Between a segment and a convex polygon that do not overlap, the
/// distance is attained at a segment end or at a polygon corner, so the
/// capsule–box smd is the minimum of the two end-disc distances and the
/// four corner–segment distances. Each of these is smooth where their
/// minimum is not: a capsule pressed against a box corner near one end
/// (the minimiser jumping between the end's face contact and the corner)
/// gave a capsule row whose linearisation the QP step violated at once,
/// and the line search failed (832 failed line searches in 5000
/// closed-loop solves of `tandem-bench solver --stride 25`).
///
/// With a table's core (`half_depth > 0`) the same holds for two convex
/// polygons: the distance is attained at a corner of one of them, so the
/// core's corners (`core_corner_smd`) and the box's corners against the
/// footprint are the rows.
pub fn corner_smd(
    a: Vec2,
    b: Vec2,
    half_depth: f64,
    radius: f64,
    obstacle: &Obstacle,
    center: Vec2,
    v: usize,
) -> Option<Smd> {
    match obstacle {
        Obstacle::Box {
            half_extents,
            angle,
            ..
        } => {
            let (sn, cs) = angle.sin_cos();
            let overlap = if half_depth == 0.0 {
                segment_crosses_box(a, b, center, *half_extents, sn, cs)
            } else {
                core_meets_box(a, b, half_depth, center, *half_extents, *angle)
            };
            if overlap {
                // Overlap: the corner rows do not bound it; the capsule
                // row (negative smd) does. Inactive here.
                return Some(Smd {
                    distance: CORNER_INACTIVE_M,
                    grad_a: Vec2::zeros(),
                    grad_b: Vec2::zeros(),
                });
            }
            let sx = if v & 1 == 0 { 1.0 } else { -1.0 };
            let sy = if v & 2 == 0 { 1.0 } else { -1.0 };
            let l = Vec2::new(sx * half_extents.x, sy * half_extents.y);
            let corner = center + Vec2::new(cs * l.x - sn * l.y, sn * l.x + cs * l.y);
            let point = Obstacle::Disc {
                center: corner,
                radius: 0.0,
                velocity: Vec2::zeros(),
            };
            Some(footprint_smd(a, b, half_depth, radius, &point, corner))
        }
        Obstacle::Disc { .. } => None,
    }
}

/// Whether the table's core (half depth `half_depth` about `a`–`b`) and
/// the box meet: separating axes of two rectangles.
fn core_meets_box(a: Vec2, b: Vec2, half_depth: f64, center: Vec2, half: Vec2, angle: f64) -> bool {
    let (c1, h1, a1) = core_rectangle(a, b, half_depth);
    let axes = |angle: f64| {
        let (sn, cs) = angle.sin_cos();
        [Vec2::new(cs, sn), Vec2::new(-sn, cs)]
    };
    let (u1, u2) = (axes(a1), axes(angle));
    let d = center - c1;
    u1.iter().chain(u2.iter()).all(|axis| {
        let reach =
            |u: &[Vec2; 2], h: Vec2| h.x * u[0].dot(axis).abs() + h.y * u[1].dot(axis).abs();
        d.dot(axis).abs() <= reach(&u1, h1) + reach(&u2, half)
    })
}

/// Distance a corner row reports while the segment overlaps the box: past
/// any activation distance, small enough not to loosen the QP's scaled
/// primal tolerance.
const CORNER_INACTIVE_M: f64 = 2.0;

/// Whether the segment a–b meets the box (centre, half extents, rotation
/// sin/cos): slab test in the box frame.
fn segment_crosses_box(a: Vec2, b: Vec2, center: Vec2, half: Vec2, sn: f64, cs: f64) -> bool {
    let local = |p: Vec2| {
        let d = p - center;
        Vec2::new(cs * d.x + sn * d.y, -sn * d.x + cs * d.y)
    };
    let (la, lb) = (local(a), local(b));
    let d = lb - la;
    let (mut t0, mut t1) = (0.0f64, 1.0f64);
    for ax in 0..2 {
        let (p, dp, h) = (la[ax], d[ax], half[ax]);
        if dp.abs() < 1e-15 {
            if p.abs() > h {
                return false;
            }
            continue;
        }
        let (mut ta, mut tb) = ((-h - p) / dp, (h - p) / dp);
        if ta > tb {
            std::mem::swap(&mut ta, &mut tb);
        }
        t0 = t0.max(ta);
        t1 = t1.min(tb);
        if t0 > t1 {
            return false;
        }
    }
    true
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

    /// A disc and a rotated box near three footprint axes.
    fn disc_box_and_axes() -> ([Obstacle; 2], [(Vec2, Vec2); 3]) {
        (
            [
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
            ],
            [
                (Vec2::new(0.0, 0.0), Vec2::new(1.2, 0.1)),
                (Vec2::new(-0.5, 0.8), Vec2::new(0.4, 0.2)),
                (Vec2::new(1.9, 1.0), Vec2::new(2.2, 2.1)),
            ],
        )
    }

    #[test]
    fn gradients_match_finite_differences_for_discs_and_boxes() {
        let (obstacles, caps) = disc_box_and_axes();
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
    fn box_smd_is_the_least_of_end_and_corner_distances() {
        let boxes = [
            Obstacle::Box {
                center: Vec2::new(0.7, 1.6),
                half_extents: Vec2::new(0.5, 0.3),
                angle: 0.4,
                velocity: Vec2::zeros(),
            },
            Obstacle::Box {
                center: Vec2::new(-0.4, 0.2),
                half_extents: Vec2::new(0.2, 0.9),
                angle: -1.1,
                velocity: Vec2::zeros(),
            },
        ];
        let caps = [
            (Vec2::new(0.0, 0.0), Vec2::new(1.2, 0.1)),
            (Vec2::new(-0.5, 2.6), Vec2::new(0.7, 2.5)),
            (Vec2::new(1.9, 1.0), Vec2::new(2.2, 2.1)),
            (Vec2::new(-1.8, -0.9), Vec2::new(-1.6, 0.3)),
        ];
        let r = 0.3;
        let h = 1e-6;
        for o in &boxes {
            let c = o.center_at(0.0);
            for &(a, b) in &caps {
                let full = capsule_smd(a, b, r, o, c).distance;
                let ends = end_disc_smd(a, r, o, c)
                    .unwrap()
                    .0
                    .min(end_disc_smd(b, r, o, c).unwrap().0);
                let corners = (0..4)
                    .map(|v| corner_smd(a, b, 0.0, r, o, c, v).unwrap().distance)
                    .fold(f64::INFINITY, f64::min);
                assert!(
                    (full - ends.min(corners)).abs() < 1e-6,
                    "{a:?} {b:?}: {full} vs {ends} / {corners}"
                );
                for v in 0..4 {
                    let s = corner_smd(a, b, 0.0, r, o, c, v).unwrap();
                    let d = |a: Vec2, b: Vec2| corner_smd(a, b, 0.0, r, o, c, v).unwrap().distance;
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
                    assert!((s.grad_a - ga).norm() < 1e-4 && (s.grad_b - gb).norm() < 1e-4);
                }
            }
        }
        // A segment through the box: corner rows stand aside (inactive).
        let o = &boxes[0];
        let c = o.center_at(0.0);
        let (a, b) = (Vec2::new(0.0, 1.6), Vec2::new(1.4, 1.6));
        assert!(capsule_smd(a, b, r, o, c).distance < 0.0);
        for v in 0..4 {
            let s = corner_smd(a, b, 0.0, r, o, c, v).unwrap();
            assert!(s.distance > 1.0 && s.grad_a == Vec2::zeros());
        }
    }

    #[test]
    fn a_tables_footprint_distance_is_exact_with_chain_rule_gradients() {
        // The shared disc and box, and a long thin box (a dropped
        // obstacle) beside a table standing across the x axis.
        let (shared, shared_axes) = disc_box_and_axes();
        let long_box = Obstacle::Box {
            center: Vec2::new(2.6, 0.2),
            half_extents: Vec2::new(0.3, 3.0),
            angle: 0.0,
            velocity: Vec2::zeros(),
        };
        let obstacles = [shared[0].clone(), shared[1].clone(), long_box];
        let axes = [
            shared_axes[0],
            shared_axes[1],
            (Vec2::new(1.5, -0.6), Vec2::new(1.6, 0.6)),
        ];
        let (tau, r) = (1.0 / 3.0, 0.3);
        let shape = |o: &Obstacle| match *o {
            Obstacle::Disc { center, radius, .. } => tandem_map::Shape::Disc { center, radius },
            Obstacle::Box {
                center,
                half_extents,
                angle,
                ..
            } => tandem_map::Shape::Box {
                center,
                half_extents,
                angle,
            },
        };
        for o in &obstacles {
            let c = o.center_at(0.0);
            for &(a, b) in &axes {
                // Sampled over the core: the least distance less r.
                let n = 300;
                let mut sampled = f64::INFINITY;
                for i in 0..=n {
                    for j in 0..=n {
                        let coords = [i as f64 / n as f64, tau * (2.0 * j as f64 / n as f64 - 1.0)];
                        let p = tandem_map::footprint::body_point(a, b, coords);
                        sampled = sampled.min(shape(o).distance(p));
                    }
                }
                let s = footprint_smd(a, b, tau, r, o, c);
                if sampled > 0.0 {
                    assert!(
                        (s.distance - (sampled - r)).abs() < 0.01,
                        "{o:?} {a:?}-{b:?}: {} vs {}",
                        s.distance,
                        sampled - r
                    );
                } else {
                    assert!(s.distance < -r + 1e-9, "{o:?} {a:?}-{b:?}: {}", s.distance);
                }
                let h = 1e-6;
                let d = |a: Vec2, b: Vec2| footprint_smd(a, b, tau, r, o, c).distance;
                for unit in [Vec2::new(h, 0.0), Vec2::new(0.0, h)] {
                    let ga = (d(a + unit, b) - d(a - unit, b)) / (2.0 * h);
                    let gb = (d(a, b + unit) - d(a, b - unit)) / (2.0 * h);
                    let k = if unit.x != 0.0 { 0 } else { 1 };
                    assert!(
                        (ga - s.grad_a[k]).abs() < 1e-4 && (gb - s.grad_b[k]).abs() < 1e-4,
                        "{o:?} {a:?}-{b:?}: {ga} {gb} vs {:?} {:?}",
                        s.grad_a,
                        s.grad_b
                    );
                }
                // The corner rows bound the footprint row from above, and
                // their least is it for a box the core does not overlap.
                if let Obstacle::Box { .. } = o {
                    let corners = (0..4)
                        .map(|j| core_corner_smd(a, b, tau, r, o, c, j).unwrap().distance)
                        .chain((0..4).map(|v| corner_smd(a, b, tau, r, o, c, v).unwrap().distance))
                        .fold(f64::INFINITY, f64::min);
                    if s.distance > -r {
                        assert!(
                            (corners - s.distance).abs() < 1e-6,
                            "{corners} vs {}",
                            s.distance
                        );
                    }
                }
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
