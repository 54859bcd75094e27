//! The carried object is rigid, so the whole team moves as one body, and a
//! rigid body in the plane is fixed by two of its points: every robot's
//! position and velocity is an affine function of the two control robots'
//! (the first and the last, the ends of the bar). The planner plans the two
//! control robots (the formation term holds their distance, the footprint
//! capsule runs between them); the robots between them are given the
//! velocity of their point of the body. For a rigid motion of the control
//! points this is exact: with `e = p_b − p_a`, a robot at body coordinates
//! `(s, t)` (`p = p_a + s e + t e⊥`) moves at
//! `v = v_a + s (v_b − v_a) + t (v_b − v_a)⊥`. Being a convex combination
//! for a robot on the bar (`t = 0`, `0 ≤ s ≤ 1`), its speed and acceleration
//! are within the limits the control robots keep.

pub use tandem_map::footprint::{body_coordinates, point_velocity};

/// The points the planner plans for a team of `n` robots (1 or 2: the
/// ends of the footprint core's axis, `tandem_map::Footprint::axis`; for
/// a bar the end robots themselves).
pub fn control_robots(n: usize) -> usize {
    n.min(2)
}

#[cfg(test)]
mod tests {
    use super::*;
    use tandem_map::Vec2;

    #[test]
    fn robots_between_the_ends_stay_within_the_ends_speed() {
        let (a, b) = (Vec2::new(0.0, -0.9), Vec2::new(0.0, 0.9));
        let (va, vb) = (Vec2::new(0.8, 0.0), Vec2::new(-0.8, 0.0));
        for s in [0.0, 0.25, 0.5, 1.0] {
            let p = a + (b - a) * s;
            let v = point_velocity(body_coordinates(a, b, p), va, vb);
            assert!(v.norm() <= 0.8 + 1e-12);
        }
        assert_eq!(control_robots(1), 1);
        assert_eq!(control_robots(4), 2);
    }
}
