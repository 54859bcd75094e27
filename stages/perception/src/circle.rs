//! The brittle baseline (paper 4.1.1): plain intersection of two noisy
//! circles. It has no answer when the circles do not meet.

use tandem_map::Vec2;

/// Crossing points of the circles `|p − a| = ra` and `|p − b| = rb`:
/// `[left, right]`, left on the counter-clockwise side of a → b (the same
/// convention as [`crate::region::PairRegion`]). `None` when they do not
/// meet, or the centres coincide.
pub fn circle_intersection(a: Vec2, ra: f64, b: Vec2, rb: f64) -> Option<[Vec2; 2]> {
    let delta = b - a;
    let d = delta.norm();
    if !(d > 0.0) || d > ra + rb || d < (ra - rb).abs() {
        return None;
    }
    let e = delta / d;
    let n = Vec2::new(-e.y, e.x);
    let x = (d * d + ra * ra - rb * rb) / (2.0 * d);
    let y = (ra * ra - x * x).max(0.0).sqrt();
    let foot = a + e * x;
    Some([foot + n * y, foot - n * y])
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn crossings_are_on_both_circles_and_missing_when_apart() {
        let a = Vec2::new(-0.6, 0.0);
        let b = Vec2::new(0.6, 0.0);
        let truth = Vec2::new(0.3, 1.4);
        let [l, r] = circle_intersection(a, (truth - a).norm(), b, (truth - b).norm()).unwrap();
        assert!((l - truth).norm() < 1e-12);
        assert!((r - Vec2::new(0.3, -1.4)).norm() < 1e-12);
        assert!(circle_intersection(a, 0.5, b, 0.5).is_none());
        assert!(circle_intersection(a, 3.0, b, 1.0).is_none());
        assert!(circle_intersection(a, 1.0, a, 1.0).is_none());
    }
}
