//! The formation footprint the sim-driver checks and the planner keeps
//! clear: the carried object grown by the robot radius.
//!
//! A rigid body in the plane is fixed by two of its points, so every point
//! of the team is an affine function of two points `a`, `b`: with
//! `e = b − a` and `e⊥` = `e` turned by +90°, the point at body coordinates
//! `(s, t)` is `a + s e + t e⊥` and moves at `v_a + s dv + t dv⊥`
//! (`dv = v_b − v_a`), exactly for a rigid motion.
//!
//! The object's **core** is the rectangle `s ∈ [0, 1]`, `t ∈ [−τ, τ]`
//! between the ends `a`, `b` of its long axis; the footprint is the core
//! grown by the robot radius `r` (a capsule for a bar, `τ = 0`; a rounded
//! rectangle for a table). The robots sit on the core's boundary (a bar's
//! robots on its axis, a table's at its corners or along its edges), so the
//! footprint holds their discs, and the carried object is taken to overhang
//! its robots' centres by their radius, as the bar always was.
//!
//! Object-frame layouts (`[x, y]` in metres) put the object's centre at the
//! origin, `x` across the direction of travel (towards the left, a bar's
//! robot 0 at `x = −L/2`) and `y` along it (forward).

use crate::Vec2;

/// Body coordinates `(s, t)` of `p` in the frame of `a`, `b`
/// (`p = a + s e + t e⊥`); `(0, 0)` when `a` and `b` coincide.
pub fn body_coordinates(a: Vec2, b: Vec2, p: Vec2) -> [f64; 2] {
    let e = b - a;
    let l2 = e.norm_squared();
    if l2.is_nan() || l2 <= 1e-12 {
        return [0.0, 0.0];
    }
    let d = p - a;
    [d.dot(&e) / l2, e.perp(&d) / l2]
}

/// The point at body coordinates `coords` of the frame `a`, `b`.
pub fn body_point(a: Vec2, b: Vec2, coords: [f64; 2]) -> Vec2 {
    let e = b - a;
    a + e * coords[0] + Vec2::new(-e.y, e.x) * coords[1]
}

/// The velocity of the body point at `coords` when `a` and `b` move at
/// `v_a` and `v_b`.
pub fn point_velocity(coords: [f64; 2], v_a: Vec2, v_b: Vec2) -> Vec2 {
    let dv = v_b - v_a;
    v_a + dv * coords[0] + Vec2::new(-dv.y, dv.x) * coords[1]
}

/// What a change of the body point at `coords` does to `a` and `b`: a
/// function `f(p)` of that point with gradient `g` has gradients
/// `((1 − s) g − t g⊥', s g + t g⊥')` with respect to `a` and `b`
/// (`g⊥'` = `g` turned by −90°): the chain rule through
/// `p = a + s e + t e⊥`.
pub fn split_gradient(coords: [f64; 2], g: Vec2) -> (Vec2, Vec2) {
    let [s, t] = coords;
    let g_turned = Vec2::new(g.y, -g.x);
    (g * (1.0 - s) - g_turned * t, g * s + g_turned * t)
}

/// The core point nearest `p` and its body coordinates: the rectangle
/// `s ∈ [0, 1]`, `t ∈ [−half_depth, half_depth]` of the frame `a`, `b`
/// (its axes are orthogonal and equally scaled, so clamping each
/// coordinate finds it). With `half_depth = 0` this is the point of the
/// segment `a`–`b` nearest `p`.
pub fn closest_on_core(a: Vec2, b: Vec2, half_depth: f64, p: Vec2) -> ([f64; 2], Vec2) {
    let e = b - a;
    let l2 = e.norm_squared();
    if l2.is_nan() || l2 <= 1e-18 {
        return ([0.0, 0.0], a);
    }
    let d = p - a;
    let s = (d.dot(&e) / l2).clamp(0.0, 1.0);
    if half_depth == 0.0 {
        return ([s, 0.0], a + e * s);
    }
    let t = (e.perp(&d) / l2).clamp(-half_depth, half_depth);
    ([s, t], body_point(a, b, [s, t]))
}

/// Where `p` lies inside the core: the outward unit normal of the nearest
/// side and how deep `p` is behind it (metres, ≥ 0); `None` when `p` is
/// outside or the core has no area.
pub fn inside_core(a: Vec2, b: Vec2, half_depth: f64, p: Vec2) -> Option<(Vec2, f64)> {
    let e = b - a;
    let l = e.norm();
    if half_depth <= 0.0 || l.is_nan() || l <= 1e-9 {
        return None;
    }
    let [s, t] = body_coordinates(a, b, p);
    if !(0.0..=1.0).contains(&s) || !(-half_depth..=half_depth).contains(&t) {
        return None;
    }
    let (u, n) = (e / l, Vec2::new(-e.y, e.x) / l);
    [
        (s * l, -u),
        ((1.0 - s) * l, u),
        ((t + half_depth) * l, -n),
        ((half_depth - t) * l, n),
    ]
    .into_iter()
    .min_by(|x, y| x.0.total_cmp(&y.0))
    .map(|(depth, normal)| (normal, depth))
}

/// The core as an oriented rectangle: centre, half extents (along `e`,
/// along `e⊥`) and the angle of `e`, radians.
pub fn core_rectangle(a: Vec2, b: Vec2, half_depth: f64) -> (Vec2, Vec2, f64) {
    let e = b - a;
    let l = e.norm();
    (
        (a + b) / 2.0,
        Vec2::new(l / 2.0, half_depth * l),
        e.y.atan2(e.x),
    )
}

/// Corner `j` (0..4) of the core, with its body coordinates: `(0, −τ)`,
/// `(1, −τ)`, `(0, τ)`, `(1, τ)`; for a bar corners 0 and 1 are `a`, `b`.
pub fn core_corner(a: Vec2, b: Vec2, half_depth: f64, j: usize) -> ([f64; 2], Vec2) {
    let s = (j & 1) as f64;
    let t = if j & 2 == 0 { -half_depth } else { half_depth };
    if t == 0.0 {
        return ([s, 0.0], if j & 1 == 0 { a } else { b });
    }
    ([s, t], body_point(a, b, [s, t]))
}

/// The team's footprint: where the core's axis ends lie against robots 0
/// and N−1, the core's half depth and the robot radius.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Footprint {
    /// Body coordinates of the axis ends against robot 0 and robot N−1.
    ends: [[f64; 2]; 2],
    /// Half depth of the core as a fraction of the axis length (0: bar).
    pub half_depth: f64,
    pub radius: f64,
}

impl Footprint {
    /// A bar whose ends are the first and the last robot.
    pub fn bar(radius: f64) -> Self {
        Self {
            ends: [[0.0, 0.0], [1.0, 0.0]],
            half_depth: 0.0,
            radius,
        }
    }

    /// The footprint of an object of `length` (across) by `depth` (along
    /// travel; 0 for a bar) carried by robots at `layout` (object frame,
    /// see the module docs). With fewer than two robots, or robot 0 and
    /// robot N−1 at one point, the footprint is robot 0's disc.
    pub fn of_layout(layout: &[[f64; 2]], length: f64, depth: f64, radius: f64) -> Self {
        // Any fixed placement of the object frame will do: heading along
        // +x, the object frame's x (left) along +y.
        let world = |q: [f64; 2]| Vec2::new(q[1], q[0]);
        let (Some(&first), Some(&last)) = (layout.first(), layout.last()) else {
            return Self::point(radius);
        };
        let (p0, pl) = (world(first), world(last));
        if (pl - p0).norm() < 1e-9 || length.is_nan() || length <= 0.0 {
            return Self::point(radius);
        }
        let (a, b) = (world([-length / 2.0, 0.0]), world([length / 2.0, 0.0]));
        let ends = [body_coordinates(p0, pl, a), body_coordinates(p0, pl, b)];
        let bar_like = |c: [f64; 2], s: f64| (c[0] - s).abs() < 1e-12 && c[1].abs() < 1e-12;
        Self {
            ends: if bar_like(ends[0], 0.0) && bar_like(ends[1], 1.0) {
                [[0.0, 0.0], [1.0, 0.0]]
            } else {
                ends
            },
            half_depth: (depth.max(0.0) / 2.0) / length,
            radius,
        }
    }

    fn point(radius: f64) -> Self {
        Self {
            ends: [[0.0, 0.0], [0.0, 0.0]],
            half_depth: 0.0,
            radius,
        }
    }

    /// The first and the last robot are the axis ends (a bar).
    pub fn ends_are_robots(&self) -> bool {
        self.ends == [[0.0, 0.0], [1.0, 0.0]]
    }

    /// The ends `a`, `b` of the core's axis when robot 0 is at `first` and
    /// robot N−1 at `last` (exactly those two points for a bar).
    pub fn axis(&self, first: Vec2, last: Vec2) -> (Vec2, Vec2) {
        if self.ends_are_robots() {
            return (first, last);
        }
        (
            body_point(first, last, self.ends[0]),
            body_point(first, last, self.ends[1]),
        )
    }

    /// The axis ends' velocities when robot 0 and robot N−1 move at
    /// `v_first` and `v_last`.
    pub fn axis_velocity(&self, v_first: Vec2, v_last: Vec2) -> (Vec2, Vec2) {
        if self.ends_are_robots() {
            return (v_first, v_last);
        }
        (
            point_velocity(self.ends[0], v_first, v_last),
            point_velocity(self.ends[1], v_first, v_last),
        )
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn close(a: Vec2, b: Vec2) -> bool {
        (a - b).norm() < 1e-12
    }

    #[test]
    fn coordinates_rebuild_the_point_and_its_rigid_velocity() {
        let (a, b) = (Vec2::new(1.0, 2.0), Vec2::new(2.5, 1.0));
        let p = Vec2::new(-0.3, 4.0);
        assert!(close(body_point(a, b, body_coordinates(a, b, p)), p));
        assert_eq!(body_coordinates(a, a, p), [0.0, 0.0]);
        // A rigid motion: centre velocity c, yaw rate w about the origin.
        let (c, w) = (Vec2::new(0.3, -0.2), 0.7);
        let rigid = |p: Vec2| c + Vec2::new(-p.y, p.x) * w;
        let v = point_velocity(body_coordinates(a, b, p), rigid(a), rigid(b));
        assert!(close(v, rigid(p)));
    }

    #[test]
    fn the_split_gradient_is_the_chain_rule() {
        let (a, b) = (Vec2::new(0.2, -0.1), Vec2::new(1.1, 0.6));
        let coords = [0.3, -0.4];
        let target = Vec2::new(0.5, 2.0);
        let f = |a: Vec2, b: Vec2| (body_point(a, b, coords) - target).norm();
        let p = body_point(a, b, coords);
        let g = (p - target) / (p - target).norm();
        let (ga, gb) = split_gradient(coords, g);
        let h = 1e-6;
        for (axis, unit) in [Vec2::new(h, 0.0), Vec2::new(0.0, h)]
            .into_iter()
            .enumerate()
        {
            let fa = (f(a + unit, b) - f(a - unit, b)) / (2.0 * h);
            let fb = (f(a, b + unit) - f(a, b - unit)) / (2.0 * h);
            assert!((fa - ga[axis]).abs() < 1e-6 && (fb - gb[axis]).abs() < 1e-6);
        }
    }

    #[test]
    fn the_core_point_nearest_is_on_the_rectangle() {
        // Axis along +x from (0,0) to (2,0), half depth 0.25 (0.5 m).
        let (a, b) = (Vec2::zeros(), Vec2::new(2.0, 0.0));
        let (c, q) = closest_on_core(a, b, 0.25, Vec2::new(3.0, 2.0));
        assert_eq!(c, [1.0, 0.25]);
        assert!(close(q, Vec2::new(2.0, 0.5)));
        let (_, q) = closest_on_core(a, b, 0.25, Vec2::new(1.0, -2.0));
        assert!(close(q, Vec2::new(1.0, -0.5)));
        let (_, q) = closest_on_core(a, b, 0.0, Vec2::new(1.0, -2.0));
        assert!(close(q, Vec2::new(1.0, 0.0)));
        let (n, depth) = inside_core(a, b, 0.25, Vec2::new(1.5, 0.4)).unwrap();
        assert!(close(n, Vec2::new(0.0, 1.0)) && (depth - 0.1).abs() < 1e-12);
        assert!(inside_core(a, b, 0.25, Vec2::new(1.5, 0.6)).is_none());
        assert!(inside_core(a, b, 0.0, Vec2::new(1.0, 0.0)).is_none());
        let (center, half, angle) = core_rectangle(a, b, 0.25);
        assert!(close(center, Vec2::new(1.0, 0.0)) && close(half, Vec2::new(1.0, 0.5)));
        assert_eq!(angle, 0.0);
        assert!(close(core_corner(a, b, 0.25, 3).1, Vec2::new(2.0, 0.5)));
        assert_eq!(core_corner(a, b, 0.0, 1).1, b);
    }

    #[test]
    fn a_table_footprint_finds_its_axis_from_two_robots() {
        // A 1.2 x 0.8 table, robots at the corners: front right, front
        // left, back left, back right.
        let layout = [[-0.6, 0.4], [0.6, 0.4], [0.6, -0.4], [-0.6, -0.4]];
        let fp = Footprint::of_layout(&layout, 1.2, 0.8, 0.3);
        assert!(!fp.ends_are_robots());
        assert!((fp.half_depth - 0.4 / 1.2).abs() < 1e-12);
        // The team heading north (+y), centred at (5, 5): left is −x.
        let place = |q: [f64; 2]| Vec2::new(5.0 - q[0], 5.0 + q[1]);
        let (a, b) = fp.axis(place(layout[0]), place(layout[3]));
        assert!(close(a, Vec2::new(5.6, 5.0)) && close(b, Vec2::new(4.4, 5.0)));
        // Every robot on the core's boundary, inside the footprint.
        for q in layout {
            let (_, p) = closest_on_core(a, b, fp.half_depth, place(q));
            assert!(close(p, place(q)));
        }
        // The bar: the ends are robots 0 and N−1, bit for bit.
        let bar = Footprint::of_layout(&[[-0.6, 0.0], [0.0, 0.0], [0.6, 0.0]], 1.2, 0.0, 0.3);
        assert!(bar.ends_are_robots() && bar.half_depth == 0.0);
        let (p, q) = (Vec2::new(0.1, 0.2), Vec2::new(0.3, 1.7));
        assert_eq!(bar.axis(p, q), (p, q));
        assert_eq!(
            Footprint::of_layout(&[[0.0, 0.0]], 1.2, 0.0, 0.3).axis(p, p),
            (p, p)
        );
    }
}
