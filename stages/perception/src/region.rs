//! Region of plausibility for a pair of anchors (paper 2.1.1): the
//! intersection of two annuli, split into its candidate regions, each with
//! its exact area centroid and second moments.
//!
//! Why exact: when the noise-free circles meet at a shallow angle the
//! intersection is a long curved sliver; the midpoint of its corners or a
//! coarse grid is biased along the sliver, the area centroid is not.
//!
//! Method. In a frame whose x-axis is the line through the two anchors
//! (origin at their midpoint), the region is symmetric about that axis.
//! Its upper half `R⁺` is bounded by at most one arc of each of the four
//! circles (a circle meets the other annulus in a single angular interval
//! of `[0, π]`, because the distance to the other centre is monotonic in
//! the angle) plus pieces of the axis. By Green's theorem the area and the
//! first and second moments are line integrals over that boundary, and
//! every integrand we use vanishes on the axis (`y = 0, dy = 0`), so only
//! the arcs count, each in closed form. In the coordinates
//! `(ρ₁, ρ₂)` = (distances to the anchors) the upper half-plane maps
//! one-to-one onto the convex set `|ρ₁ − ρ₂| < d < ρ₁ + ρ₂`, and the
//! intersection with the rectangle of the two annuli is convex, so `R⁺` is
//! connected: two mirrored candidates, or, when the rectangle crosses the
//! boundary of that set (the region reaches the axis), one merged region.

use crate::Mat2;
use tandem_map::Vec2;

/// Plausible set of positions around one anchor: `r_in ≤ |p − center| ≤
/// r_out`, around the measured (projected) range `r_m`.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Annulus {
    pub center: Vec2,
    pub r_m: f64,
    pub r_in: f64,
    pub r_out: f64,
}

/// One candidate region.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct RegionPiece {
    /// The candidate: the region's centre in range space `(ρ_a, ρ_b)`
    /// mapped back to the plane; see [`range_space_point`]. Always inside
    /// both annuli. (For the merged region: its area centroid, on the
    /// anchors' line.)
    pub candidate: Vec2,
    /// Area centroid in the plane.
    pub area_centroid: Vec2,
    /// Covariance of a uniform distribution over the region (second
    /// central moments / area), m².
    pub covariance: Mat2,
    pub area_m2: f64,
}

/// The intersection of two annuli. `left` lies on the side of
/// `perp(b − a)` (counter-clockwise from the direction a → b), `right` is
/// its mirror image about the line through the anchors.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum PairRegion {
    /// The annuli do not intersect (or the anchors are too close to tell
    /// directions apart).
    Empty,
    /// Two mirrored candidate regions.
    Split {
        left: RegionPiece,
        right: RegionPiece,
    },
    /// One region crossing the anchors' line; its centroid is on the line.
    /// `left` and `right` are its two halves.
    Merged {
        merged: RegionPiece,
        left: RegionPiece,
        right: RegionPiece,
    },
}

/// Area and moments about the frame origin: `∫1, ∫x, ∫y, ∫x², ∫y², ∫xy`.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
struct Moments {
    a: f64,
    mx: f64,
    my: f64,
    mxx: f64,
    myy: f64,
    mxy: f64,
}

impl Moments {
    fn add_scaled(&mut self, s: f64, o: &Moments) {
        self.a += s * o.a;
        self.mx += s * o.mx;
        self.my += s * o.my;
        self.mxx += s * o.mxx;
        self.myy += s * o.myy;
        self.mxy += s * o.mxy;
    }
}

/// Green's-theorem line integrals along the counter-clockwise arc
/// `θ ∈ [t0, t1]` of the circle of radius `r` centred at `(cx, 0)`:
/// area `½∮(x dy − y dx)`, `∮x²/2 dy`, `−∮y²/2 dx`, `∮x³/3 dy`, `−∮y³/3 dx`,
/// `∮x²y/2 dy`. Each vanishes along the x-axis.
fn arc_moments(cx: f64, r: f64, t0: f64, t1: f64) -> Moments {
    let (s0, c0) = t0.sin_cos();
    let (s1, c1) = t1.sin_cos();
    let dt = t1 - t0;
    let sin2 = (2.0 * t1).sin() - (2.0 * t0).sin();
    let sin4 = (4.0 * t1).sin() - (4.0 * t0).sin();
    let f_cos = s1 - s0;
    let f_cos2 = dt / 2.0 + sin2 / 4.0;
    let f_cos3 = (s1 - s1.powi(3) / 3.0) - (s0 - s0.powi(3) / 3.0);
    let f_cos4 = 3.0 * dt / 8.0 + sin2 / 4.0 + sin4 / 32.0;
    let f_sin3 = (-c1 + c1.powi(3) / 3.0) - (-c0 + c0.powi(3) / 3.0);
    let f_sin4 = 3.0 * dt / 8.0 - sin2 / 4.0 + sin4 / 32.0;
    let f_sc = (s1 * s1 - s0 * s0) / 2.0;
    let f_sc2 = -(c1.powi(3) - c0.powi(3)) / 3.0;
    let f_sc3 = -(c1.powi(4) - c0.powi(4)) / 4.0;
    let a = cx;
    Moments {
        a: 0.5 * (a * r * f_cos + r * r * dt),
        mx: r / 2.0 * (a * a * f_cos + 2.0 * a * r * f_cos2 + r * r * f_cos3),
        my: r.powi(3) / 2.0 * f_sin3,
        mxx: r / 3.0
            * (a.powi(3) * f_cos
                + 3.0 * a * a * r * f_cos2
                + 3.0 * a * r * r * f_cos3
                + r.powi(3) * f_cos4),
        myy: r.powi(4) / 3.0 * f_sin4,
        mxy: r * r / 2.0 * (a * a * f_sc + 2.0 * a * r * f_sc2 + r * r * f_sc3),
    }
}

/// Angular interval of `[0, π]` where the circle of radius `rho`, centred
/// `dx` from the other annulus' centre along the axis, lies inside that
/// annulus `[lo, hi]`. The squared distance to the other centre,
/// `dx² + ρ² + 2 dx ρ cos θ`, is monotonic in θ, so the set is one interval.
fn arc_inside(dx: f64, rho: f64, lo: f64, hi: f64) -> Option<(f64, f64)> {
    let denom = 2.0 * dx * rho;
    let c_lo = (lo * lo - dx * dx - rho * rho) / denom;
    let c_hi = (hi * hi - dx * dx - rho * rho) / denom;
    let (cmin, cmax) = if dx > 0.0 { (c_lo, c_hi) } else { (c_hi, c_lo) };
    let (cmin, cmax) = (cmin.max(-1.0), cmax.min(1.0));
    if !(cmin < cmax) {
        return None;
    }
    Some((cmax.acos(), cmin.acos()))
}

/// The region's centre in range space, as a local point `(x, y ≥ 0)` of
/// the frame with the anchors at `x = ∓d/2`: the measured ranges
/// `(r_a, r_b)` when they satisfy the triangle inequality `|ρ_a − ρ_b| ≤ d
/// ≤ ρ_a + ρ_b` (the circles meet: the crossing point, the least-squares
/// solution of two ranges), otherwise their nearest pair on its boundary
/// (weighted by the annulus widths, kept inside the annuli), which maps to
/// the anchors' line.
///
/// Why not the area centroid of the plane region: the area element is
/// `ρ_a ρ_b / (y d) dρ_a dρ_b`, so the area centroid is pulled towards the
/// anchors' line, by 2–4 cm (0.4–0.8σ) when the circles cross at a
/// shallow angle (see the tests). Why not the centroid of the clipped
/// rectangle in range space: near the line it is pushed away from it
/// (depth into the feasible set maps to `y ∝ √depth`), up to 0.4 m off for
/// a person passing beside a robot.
pub fn range_space_point(a: &Annulus, b: &Annulus, d: f64) -> (f64, f64) {
    let (mut ra, mut rb) = (a.r_m, b.r_m);
    let (wa, wb) = ((a.r_out - a.r_in).powi(2), (b.r_out - b.r_in).powi(2));
    // Half-planes u ρ_a + v ρ_b ≤ w; for ρ ≥ 0 at most one is violated.
    for (u, v, w) in [(-1.0, -1.0, -d), (1.0, -1.0, d), (-1.0, 1.0, d)] {
        let excess: f64 = u * ra + v * rb - w;
        if excess > 0.0 {
            let k = excess / (u * u * wa + v * v * wb).max(1e-300);
            ra -= k * u * wa;
            rb -= k * v * wb;
        }
    }
    let ra = ra.clamp(a.r_in, a.r_out);
    let rb = rb.clamp(b.r_in, b.r_out);
    let x = (ra * ra - rb * rb) / (2.0 * d);
    let y = (ra * ra - (x + 0.5 * d).powi(2)).max(0.0).sqrt();
    (x, y)
}

/// Smallest area treated as a region, m² (below it the annuli only touch).
const AREA_EPS_M2: f64 = 1e-12;

/// Intersection of the annuli `a` and `b`, split into candidates
/// (paper 2.1.1 and DESIGN 3.2–3.3). `min_baseline_m`: anchors closer than
/// this give [`PairRegion::Empty`].
pub fn region_of_plausibility(a: &Annulus, b: &Annulus, min_baseline_m: f64) -> PairRegion {
    let delta = b.center - a.center;
    let d = delta.norm();
    if !(d.is_finite() && d >= min_baseline_m && d > 0.0) {
        return PairRegion::Empty;
    }
    let e = delta / d;
    let n = Vec2::new(-e.y, e.x);
    let mid = (a.center + b.center) * 0.5;
    let (xa, xb) = (-0.5 * d, 0.5 * d);

    // Outer circles bound the annulus counter-clockwise (+1), inner circles
    // clockwise (−1): the orientation Green's theorem needs.
    let arcs = [
        (xa, a.r_out, 1.0, xb, b.r_in, b.r_out),
        (xa, a.r_in, -1.0, xb, b.r_in, b.r_out),
        (xb, b.r_out, 1.0, xa, a.r_in, a.r_out),
        (xb, b.r_in, -1.0, xa, a.r_in, a.r_out),
    ];
    let mut m = Moments::default();
    for (cx, rho, sign, ox, lo, hi) in arcs {
        if rho <= 0.0 {
            continue;
        }
        if let Some((t0, t1)) = arc_inside(cx - ox, rho, lo, hi) {
            m.add_scaled(sign, &arc_moments(cx, rho, t0, t1));
        }
    }
    if !(m.a > AREA_EPS_M2) {
        return PairRegion::Empty;
    }

    let cx = m.mx / m.a;
    let cy = m.my / m.a;
    let sxx = (m.mxx / m.a - cx * cx).max(0.0);
    let syy = (m.myy / m.a - cy * cy).max(0.0);
    let sxy = m.mxy / m.a - cx * cy;
    let rot = Mat2::new(e.x, n.x, e.y, n.y);
    let (rx, ry) = range_space_point(a, b, d);
    let to_world = |(px, py): (f64, f64), (x, y): (f64, f64), cov: Mat2, area: f64| RegionPiece {
        candidate: mid + e * px + n * py,
        area_centroid: mid + e * x + n * y,
        covariance: rot * cov * rot.transpose(),
        area_m2: area,
    };
    let left = to_world((rx, ry), (cx, cy), Mat2::new(sxx, sxy, sxy, syy), m.a);
    let right = to_world((rx, -ry), (cx, -cy), Mat2::new(sxx, -sxy, -sxy, syy), m.a);

    // The region reaches the axis iff the rectangle [a_in, a_out] × [b_in,
    // b_out] of (ρ_a, ρ_b) crosses one of the images of the axis:
    // ρ_a + ρ_b = d (between the anchors), ρ_a − ρ_b = d (beyond b),
    // ρ_b − ρ_a = d (beyond a).
    let crosses = |lo: f64, hi: f64| lo < d && d < hi;
    let merged = crosses(a.r_in + b.r_in, a.r_out + b.r_out)
        || crosses(a.r_in - b.r_out, a.r_out - b.r_in)
        || crosses(b.r_in - a.r_out, b.r_out - a.r_in);
    if merged {
        // Whole region: symmetric about the axis, so ȳ = 0 and s_xy = 0.
        let full = to_world(
            (cx, 0.0),
            (cx, 0.0),
            Mat2::new(sxx, 0.0, 0.0, m.myy / m.a),
            2.0 * m.a,
        );
        PairRegion::Merged {
            merged: full,
            left,
            right,
        }
    } else {
        PairRegion::Split { left, right }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::{Rng, SeedableRng};
    use rand_chacha::ChaCha8Rng;

    fn annulus(center: Vec2, r: f64, half_width: f64) -> Annulus {
        Annulus {
            center,
            r_m: r,
            r_in: (r - half_width).max(0.0),
            r_out: r + half_width,
        }
    }

    fn inside(p: Vec2, a: &Annulus) -> bool {
        let r = (p - a.center).norm();
        r >= a.r_in && r <= a.r_out
    }

    /// Brute-force area, centroid and covariance of the whole intersection
    /// (or of one side of the line a→b) on a fine grid.
    fn grid_moments(a: &Annulus, b: &Annulus, side: f64) -> (f64, Vec2, Mat2) {
        let lo = Vec2::new(
            (a.center.x - a.r_out).max(b.center.x - b.r_out),
            (a.center.y - a.r_out).max(b.center.y - b.r_out),
        );
        let hi = Vec2::new(
            (a.center.x + a.r_out).min(b.center.x + b.r_out),
            (a.center.y + a.r_out).min(b.center.y + b.r_out),
        );
        let n_cells = 1500;
        let h = Vec2::new(
            (hi.x - lo.x) / n_cells as f64,
            (hi.y - lo.y) / n_cells as f64,
        );
        let dir = b.center - a.center;
        let (mut area, mut m1, mut m2) = (0.0, Vec2::zeros(), Mat2::zeros());
        for i in 0..n_cells {
            for j in 0..n_cells {
                let p = Vec2::new(lo.x + (i as f64 + 0.5) * h.x, lo.y + (j as f64 + 0.5) * h.y);
                let s = dir.x * (p.y - a.center.y) - dir.y * (p.x - a.center.x);
                if inside(p, a) && inside(p, b) && (side == 0.0 || s * side > 0.0) {
                    area += 1.0;
                    m1 += p;
                    m2 += p * p.transpose();
                }
            }
        }
        let c = m1 / area;
        let cov = m2 / area - c * c.transpose();
        (area * h.x * h.y, c, cov)
    }

    fn piece_close(p: &RegionPiece, area: f64, c: Vec2, cov: Mat2, tol: f64) {
        assert!(
            (p.area_m2 - area).abs() < tol * area.max(1e-3) * 5.0,
            "area {} vs grid {}",
            p.area_m2,
            area
        );
        assert!(
            (p.area_centroid - c).norm() < tol,
            "centroid {:?} vs grid {:?}",
            p.area_centroid,
            c
        );
        assert!(
            (p.covariance - cov).abs().max() < tol * 0.1 + 0.005 * cov.abs().max(),
            "cov {:?} vs grid {:?}",
            p.covariance,
            cov
        );
    }

    #[test]
    fn circles_meet_gives_two_mirrored_regions_around_the_crossings() {
        let a0 = Vec2::new(-0.6, 0.0);
        let a1 = Vec2::new(0.6, 0.0);
        let truth = Vec2::new(0.2, 1.5);
        let (a, b) = (
            annulus(a0, (truth - a0).norm(), 0.15),
            annulus(a1, (truth - a1).norm(), 0.15),
        );
        let PairRegion::Split { left, right } = region_of_plausibility(&a, &b, 0.05) else {
            panic!("expected two candidates");
        };
        // left = counter-clockwise side of a0→a1, i.e. +y.
        assert!(
            (left.candidate - truth).norm() < 1e-9,
            "{:?}",
            left.candidate
        );
        assert!((right.candidate - Vec2::new(0.2, -1.5)).norm() < 1e-9);
        assert!((left.area_centroid - truth).norm() < 0.01);
        let (area, c, cov) = grid_moments(&a, &b, 1.0);
        piece_close(&left, area, c, cov, 2e-3);
    }

    #[test]
    fn disjoint_circles_with_overlapping_annuli_give_one_merged_region() {
        // Circles of 0.55 m around anchors 1.2 m apart do not meet (the gap
        // is 0.1 m), but their ±0.15 m annuli overlap around the midpoint.
        let a = annulus(Vec2::new(-0.6, 0.0), 0.55, 0.15);
        let b = annulus(Vec2::new(0.6, 0.0), 0.55, 0.15);
        assert!(crate::circle::circle_intersection(a.center, 0.55, b.center, 0.55).is_none());
        let PairRegion::Merged { merged, .. } = region_of_plausibility(&a, &b, 0.05) else {
            panic!("expected a merged region");
        };
        assert!(merged.candidate.norm() < 1e-9, "{:?}", merged.candidate);
        let (area, c, cov) = grid_moments(&a, &b, 0.0);
        piece_close(&merged, area, c, cov, 2e-3);

        // Near-tangent case beyond the anchors (a person close to the
        // robots' line): circle a of 3.0 m around (−0.6, 0), circle b of
        // 1.75 m around (0.6, 0) fall 0.05 m short of touching.
        let a = annulus(Vec2::new(-0.6, 0.0), 3.0, 0.15);
        let b = annulus(Vec2::new(0.6, 0.0), 1.75, 0.15);
        assert!(crate::circle::circle_intersection(a.center, 3.0, b.center, 1.75).is_none());
        let PairRegion::Merged { merged, left, .. } = region_of_plausibility(&a, &b, 0.05) else {
            panic!("expected a merged region");
        };
        // On the line, inside the overlap of the annuli there ([2.25, 2.5]),
        // pulled a little towards the anchors by the crescent's bend.
        assert!(merged.candidate.y.abs() < 1e-9);
        assert!(
            (2.15..2.5).contains(&merged.candidate.x),
            "{:?}",
            merged.candidate
        );
        assert!(inside(left.candidate, &a) && inside(left.candidate, &b));
        let (area, c, cov) = grid_moments(&a, &b, 0.0);
        piece_close(&merged, area, c, cov, 2e-3);
    }

    #[test]
    fn one_circle_containing_the_other_still_gives_a_region() {
        // Circle b (1.7 m around (1.2, 0)) lies inside circle a (3.0 m around
        // the origin): 3.0 − 1.7 > 1.2. The annuli overlap near (2.95, 0).
        let a = annulus(Vec2::new(0.0, 0.0), 3.0, 0.15);
        let b = annulus(Vec2::new(1.2, 0.0), 1.7, 0.15);
        assert!(crate::circle::circle_intersection(a.center, 3.0, b.center, 1.7).is_none());
        let PairRegion::Merged {
            merged,
            left,
            right,
        } = region_of_plausibility(&a, &b, 0.05)
        else {
            panic!("expected a merged region");
        };
        // The annuli overlap on the line over [2.85, 3.05].
        assert!(
            (2.7..3.05).contains(&merged.candidate.x),
            "{:?}",
            merged.candidate
        );
        assert!(merged.candidate.y.abs() < 1e-9);
        // The circles do not meet: the range-space point is the nearest
        // plausible pair of ranges, on the line, inside both annuli.
        assert!(left.area_centroid.y > 0.0 && right.area_centroid.y < 0.0);
        assert!(left.candidate.y.abs() < 1e-9);
        assert!(inside(left.candidate, &a) && inside(left.candidate, &b));
        let (area, c, cov) = grid_moments(&a, &b, 0.0);
        piece_close(&merged, area, c, cov, 2e-3);
    }

    #[test]
    fn annuli_that_do_not_overlap_give_no_region() {
        let a = annulus(Vec2::new(0.0, 0.0), 1.0, 0.15);
        let b = annulus(Vec2::new(5.0, 0.0), 1.0, 0.15);
        assert_eq!(region_of_plausibility(&a, &b, 0.05), PairRegion::Empty);
        let c = annulus(Vec2::new(0.01, 0.0), 1.0, 0.15);
        assert_eq!(region_of_plausibility(&a, &c, 0.05), PairRegion::Empty);
    }

    #[test]
    fn moments_match_a_fine_grid_on_random_geometries() {
        let mut rng = ChaCha8Rng::seed_from_u64(7);
        let mut checked = 0;
        for _ in 0..40 {
            let a0 = Vec2::new(rng.random_range(-2.0..2.0), rng.random_range(-2.0..2.0));
            let ang: f64 = rng.random_range(0.0..std::f64::consts::TAU);
            let a1 = a0 + Vec2::new(ang.cos(), ang.sin()) * rng.random_range(0.5..2.0);
            let p = a0 + Vec2::new(rng.random_range(-4.0..4.0), rng.random_range(-4.0..4.0));
            let w = rng.random_range(0.05..0.4);
            let a = annulus(a0, (p - a0).norm() + rng.random_range(-0.2..0.2), w);
            let b = annulus(a1, (p - a1).norm() + rng.random_range(-0.2..0.2), w);
            match region_of_plausibility(&a, &b, 0.05) {
                PairRegion::Empty => {}
                PairRegion::Split { left, right } => {
                    let (area, c, cov) = grid_moments(&a, &b, 1.0);
                    piece_close(&left, area, c, cov, 3e-3);
                    let (area, c, cov) = grid_moments(&a, &b, -1.0);
                    piece_close(&right, area, c, cov, 3e-3);
                    checked += 1;
                }
                PairRegion::Merged { merged, left, .. } => {
                    let (area, c, cov) = grid_moments(&a, &b, 0.0);
                    piece_close(&merged, area, c, cov, 3e-3);
                    let (area, c, cov) = grid_moments(&a, &b, 1.0);
                    piece_close(&left, area, c, cov, 3e-3);
                    checked += 1;
                }
            }
        }
        assert!(checked >= 20, "only {checked} non-empty cases");
    }

    #[test]
    fn centroids_are_mirror_images_about_the_robots_line() {
        let mut rng = ChaCha8Rng::seed_from_u64(11);
        for _ in 0..200 {
            let a0 = Vec2::new(rng.random_range(-5.0..5.0), rng.random_range(-5.0..5.0));
            let ang: f64 = rng.random_range(0.0..std::f64::consts::TAU);
            let a1 = a0 + Vec2::new(ang.cos(), ang.sin()) * 1.2;
            let p = a0 + Vec2::new(rng.random_range(-4.0..4.0), rng.random_range(-4.0..4.0));
            let a = annulus(a0, (p - a0).norm() + rng.random_range(-0.1..0.1), 0.15);
            let b = annulus(a1, (p - a1).norm() + rng.random_range(-0.1..0.1), 0.15);
            let e = (a1 - a0).normalize();
            let mirror = |q: Vec2| {
                let rel = q - a0;
                a0 + e * (2.0 * rel.dot(&e)) - rel
            };
            let side = |q: Vec2| e.x * (q.y - a0.y) - e.y * (q.x - a0.x);
            match region_of_plausibility(&a, &b, 0.05) {
                PairRegion::Empty => {}
                PairRegion::Split { left, right } => {
                    assert!(inside(left.candidate, &a) && inside(left.candidate, &b));
                    assert!((mirror(left.candidate) - right.candidate).norm() < 1e-9);
                    assert!((mirror(left.area_centroid) - right.area_centroid).norm() < 1e-9);
                    assert!(side(left.candidate) > 0.0 && side(right.candidate) < 0.0);
                    assert!((left.area_m2 - right.area_m2).abs() < 1e-12);
                }
                PairRegion::Merged {
                    merged,
                    left,
                    right,
                } => {
                    assert!(inside(left.candidate, &a) && inside(left.candidate, &b));
                    assert!(side(merged.candidate).abs() < 1e-9);
                    assert!((mirror(left.candidate) - right.candidate).norm() < 1e-9);
                }
            }
        }
    }

    #[test]
    fn centroid_is_unbiased_where_the_circles_meet_at_a_shallow_angle() {
        // Person 4 m ahead of a 1.2 m baseline: the circles cross at 17°, the
        // region is a sliver about 1 m long. Noise-free, the centroid sits on
        // the crossing; with noise its mean error stays far below σ.
        let a0 = Vec2::new(-0.6, 0.0);
        let a1 = Vec2::new(0.6, 0.0);
        for truth in [
            Vec2::new(0.0, 4.0),
            Vec2::new(1.5, 3.5),
            Vec2::new(2.0, 3.0),
        ] {
            let (r0, r1) = ((truth - a0).norm(), (truth - a1).norm());
            let piece = |n0: f64, n1: f64| match region_of_plausibility(
                &annulus(a0, r0 + n0, 0.15),
                &annulus(a1, r1 + n1, 0.15),
                0.05,
            ) {
                PairRegion::Split { left, .. } => Some(left),
                _ => None,
            };
            let p = piece(0.0, 0.0).expect("split region");
            assert!(
                (p.candidate - truth).norm() < 1e-9,
                "{truth:?}: noise-free {p:?}"
            );
            // The area centroid is pulled towards the robots' line.
            let area_bias = (p.area_centroid - truth).norm();
            assert!(
                area_bias > 0.005,
                "{truth:?}: area-centroid bias {area_bias}"
            );
            let mut rng = ChaCha8Rng::seed_from_u64(3);
            let normal = rand_distr::Normal::new(0.0, 0.05).unwrap();
            let (mut sum, mut sum_area, mut n) = (Vec2::zeros(), Vec2::zeros(), 0.0);
            for _ in 0..4000 {
                if let Some(p) = piece(rng.sample(normal), rng.sample(normal)) {
                    sum += p.candidate - truth;
                    sum_area += p.area_centroid - truth;
                    n += 1.0;
                }
            }
            let (bias, bias_area) = (sum / n, sum_area / n);
            assert!(n > 3900.0);
            // What is left is the curvature of the two-range solution
            // itself (second order in σ), under 0.2σ.
            assert!(bias.norm() < 0.01, "{truth:?}: mean error {bias:?}");
            assert!(bias.norm() < bias_area.norm(), "{bias:?} vs {bias_area:?}");
        }
    }
}
