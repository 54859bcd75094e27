//! 3D UWB range to the planar distance the geometry works with (paper 2.1).

/// DESIGN 3.1: `r = sqrt(max(d² − Δz², 0))`.
pub fn project_range(range_3d_m: f64, dz_m: f64) -> f64 {
    (range_3d_m * range_3d_m - dz_m * dz_m).max(0.0).sqrt()
}

/// The plausible 3D shell `d ± buffer` projected to the plane: inner and
/// outer radius of the annulus. Projecting the shell (rather than adding
/// `± buffer` to the projected `r`) keeps the annulus exact when `d` is close
/// to `Δz`, where the projection stretches the noise by `d / r`.
pub fn project_shell(range_3d_m: f64, dz_m: f64, buffer_m: f64) -> (f64, f64) {
    let inner = (range_3d_m - buffer_m).max(0.0);
    (
        project_range(inner, dz_m),
        project_range(range_3d_m + buffer_m, dz_m),
    )
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn projection_removes_the_height_difference() {
        assert!((project_range(1.0, 0.6) - 0.8).abs() < 1e-12);
        assert_eq!(project_range(0.5, 0.6), 0.0);
        assert_eq!(project_range(2.0, 0.0), 2.0);
    }

    #[test]
    fn shell_brackets_the_projected_range_and_clamps_at_zero() {
        let (lo, hi) = project_shell(1.0, 0.6, 0.15);
        assert!(lo < 0.8 && hi > 0.8);
        assert!((lo - project_range(0.85, 0.6)).abs() < 1e-12);
        assert!((hi - project_range(1.15, 0.6)).abs() < 1e-12);
        let (lo, hi) = project_shell(0.65, 0.6, 0.15);
        assert_eq!(lo, 0.0);
        assert!(hi > 0.0);
    }
}
