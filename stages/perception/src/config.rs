//! Perception configuration: one place for every default (DESIGN section 3).
//! Each key is documented in the crate's README with its reason.

use serde::{Deserialize, Serialize};

/// Most robots (anchors) one [`crate::Perception`] accepts; robot ids are
/// `0..n_robots_max` and must fit the 32-bit masks of an
/// [`crate::Estimate`].
pub const MAX_ROBOTS: usize = 32;

/// How candidates are formed and disambiguated. `RegionTwoPhase` is ours;
/// the others exist only for comparison (paper 4.1).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "snake_case")]
pub enum Method {
    /// Region of plausibility (intersection of the `r ± kσ` annuli), the
    /// two-phase filter (eq. 1 at start, eq. 2 afterwards), Gauss–Newton
    /// multilateration with residual rejection for three or more robots.
    #[default]
    RegionTwoPhase,
    /// Brittle baseline: plain intersection of the noisy circles (no
    /// estimate when they do not meet), two-phase disambiguation, plain
    /// least squares without residual rejection for three or more robots.
    CircleIntersection,
    /// Region candidates, but eq. 1 with the front vector at every step.
    FrontVectorOnly,
    /// Region candidates, but eq. 1 with the formation's instantaneous
    /// velocity (finite difference of `p_mid`) as the front vector.
    VelocityOnly,
}

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct Config {
    /// Candidate formation and disambiguation method.
    pub method: Method,
    /// Standard deviation of one 3D UWB range, metres.
    pub sigma_m: f64,
    /// Take σ from the ranges themselves where they show more noise than
    /// `sigma_m` (the median of each robot's range second differences,
    /// README step 0); `sigma_m` stays the floor.
    pub sigma_from_ranges: bool,
    /// Height of the tag above the anchors (Δz), metres.
    pub dz_m: f64,
    /// Half-width of each annulus in units of `sigma_m` (paper: 3σ).
    pub buffer_sigmas: f64,
    /// Longest plausible 3D range, metres; longer ones are rejected.
    pub max_range_m: f64,
    /// Coasting longer than this (sim time) turns `Coasting` into `Lost`.
    pub coast_to_lost_s: f64,
    /// White-acceleration power spectral density of the constant-velocity
    /// Kalman filter, m²/s³.
    pub accel_psd: f64,
    /// Standard deviation of the velocity when the filter (re)starts, m/s.
    pub init_velocity_std_mps: f64,
    /// Largest normalised range residual (Baarda w-test) accepted by the
    /// multilateration before a range is rejected as NLOS or faulty.
    pub residual_threshold: f64,
    /// Two robots: a range longer than the track's prediction allows by
    /// this many of its innovation σ is taken as biased (NLOS) and the
    /// step uses the other range alone. One-sided: NLOS only lengthens a
    /// range. README step 7.
    pub nlos_sigmas: f64,
    /// Two robots: the cut instead of `nlos_sigmas` for a robot seen to
    /// have NLOS (more than 5 % of its ranges found long over the last
    /// ~5 s). README step 7.
    pub nlos_seen_sigmas: f64,
    /// With three or more ranges, a solution whose squared Mahalanobis
    /// distance from the prediction exceeds this triggers the search for a
    /// bad range (χ², 2 degrees of freedom: 16 ≈ 99.97%).
    pub innovation_gate_chi2: f64,
    /// A second multilateration solution is kept as a candidate only if its
    /// χ² exceeds the best one by less than this.
    pub ghost_chi2_margin: f64,
    /// Baselines only (ours updates sign-free, see `across_noise_factor`):
    /// with a merged candidate, a prediction that drifted behind the
    /// robots' line by more than this many of its own standard deviations
    /// across the line is mirrored to the `v_front` side; 0 (default)
    /// disables. Off because the planner never turns the bar by more than
    /// 90°: after the person walks back past the team, the person *is*
    /// behind `v_front`, and this rule forced the ghost.
    pub front_side_sigmas: f64,
    /// With two robots, a track that stays behind the robots' line (against
    /// `v_front`) while its mirror candidate is in front for longer than
    /// this is re-initialised with eq. (1), seconds; 0 (default) disables
    /// it, for the same reason as `front_side_sigmas` (it gave thousands of
    /// ghost picks with the person beside or behind the team).
    pub behind_to_reinit_s: f64,
    /// Two ranges: factor on the variance of the measured squared distance
    /// from the robots' line (the sign-free across-line measurement of the
    /// Kalman update), on its part not shared with the along-line
    /// measurement (their regression kept; README step 8). Larger trusts
    /// the across-line distance less: too small locks onto the mirror path
    /// where the team's turn sweeps the line over the person, too large
    /// lets a person standing beside the team drift to the ghost
    /// (`TUNING.md`).
    pub across_noise_factor: f64,
    /// Two anchors closer than this give no usable pair geometry, metres.
    pub min_baseline_m: f64,
    /// Two mirrored candidates closer together than this many standard
    /// deviations of their own spread across the robots' line are one
    /// merged candidate on the line (it then measures only along the line).
    pub merge_separation_sigmas: f64,
    /// Largest speed of the tracked person, m/s: a faster filter velocity
    /// is scaled down to it; 0 disables. The scenarios' walkers reach
    /// 1.3 m/s; a cap just above that keeps a velocity picked up from the
    /// mirror's apparent motion from carrying the track off (`TUNING.md`).
    pub max_speed_mps: f64,
}

impl Default for Config {
    fn default() -> Self {
        Self {
            method: Method::RegionTwoPhase,
            sigma_m: 0.05,
            sigma_from_ranges: true,
            dz_m: 0.6,
            buffer_sigmas: 3.0,
            max_range_m: 50.0,
            coast_to_lost_s: 1.0,
            accel_psd: 1.0,
            init_velocity_std_mps: 1.5,
            residual_threshold: 4.0,
            nlos_sigmas: 2.5,
            nlos_seen_sigmas: 2.0,
            ghost_chi2_margin: 16.0,
            innovation_gate_chi2: 16.0,
            front_side_sigmas: 0.0,
            behind_to_reinit_s: 0.0,
            across_noise_factor: 4.0,
            min_baseline_m: 0.05,
            merge_separation_sigmas: 4.0,
            max_speed_mps: 1.8,
        }
    }
}

pub use tandem_map::config::ConfigError;
use tandem_map::config::{check, non_negative, positive};

/// The rule `n_robots_max` breaks (it must be in 1..=`MAX_ROBOTS`).
pub const ROBOT_COUNT_RULE: &str = "must be in 1..=32 (MAX_ROBOTS)";

impl Config {
    pub fn validate(&self) -> Result<(), ConfigError> {
        let positive_keys: [(&'static str, f64); 12] = [
            ("nlos_sigmas", self.nlos_sigmas),
            ("nlos_seen_sigmas", self.nlos_seen_sigmas),
            ("across_noise_factor", self.across_noise_factor),
            ("innovation_gate_chi2", self.innovation_gate_chi2),
            ("sigma_m", self.sigma_m),
            ("buffer_sigmas", self.buffer_sigmas),
            ("max_range_m", self.max_range_m),
            ("coast_to_lost_s", self.coast_to_lost_s),
            ("accel_psd", self.accel_psd),
            ("init_velocity_std_mps", self.init_velocity_std_mps),
            ("residual_threshold", self.residual_threshold),
            ("ghost_chi2_margin", self.ghost_chi2_margin),
        ];
        for (key, value) in positive_keys {
            positive(key, value)?;
        }
        let non_negative_keys: [(&'static str, f64); 6] = [
            ("max_speed_mps", self.max_speed_mps),
            ("front_side_sigmas", self.front_side_sigmas),
            ("behind_to_reinit_s", self.behind_to_reinit_s),
            ("dz_m", self.dz_m),
            ("min_baseline_m", self.min_baseline_m),
            ("merge_separation_sigmas", self.merge_separation_sigmas),
        ];
        for (key, value) in non_negative_keys {
            non_negative(key, value)?;
        }
        check(
            "max_range_m",
            self.max_range_m,
            self.max_range_m > self.dz_m,
            "must exceed dz_m",
        )
    }

    /// Half-width of an annulus in 3D range, metres (`kσ`).
    pub fn buffer_m(&self) -> f64 {
        self.buffer_sigmas * self.sigma_m
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn default_is_valid_and_round_trips_through_toml() {
        let cfg = Config::default();
        cfg.validate().unwrap();
        let text = toml::to_string(&cfg).unwrap();
        let back: Config = toml::from_str(&text).unwrap();
        assert_eq!(back, cfg);
        let partial: Config =
            toml::from_str("sigma_m = 0.1\nmethod = \"front_vector_only\"").unwrap();
        assert_eq!(partial.sigma_m, 0.1);
        assert_eq!(partial.method, Method::FrontVectorOnly);
        assert_eq!(partial.dz_m, 0.6);
    }

    #[test]
    fn the_robot_count_rule_names_max_robots() {
        assert!(ROBOT_COUNT_RULE.contains(&format!("1..={MAX_ROBOTS} ")));
    }

    #[test]
    fn unknown_keys_and_bad_values_are_rejected() {
        assert!(toml::from_str::<Config>("sigma = 0.1").is_err());
        let bad = Config {
            sigma_m: f64::NAN,
            ..Config::default()
        };
        assert!(matches!(
            bad.validate(),
            Err(ConfigError { key: "sigma_m", .. })
        ));
        let bad = Config {
            dz_m: -0.1,
            ..Config::default()
        };
        assert!(matches!(
            bad.validate(),
            Err(ConfigError { key: "dz_m", .. })
        ));
        let bad = Config {
            max_range_m: 0.5,
            ..Config::default()
        };
        assert!(matches!(
            bad.validate(),
            Err(ConfigError {
                key: "max_range_m",
                ..
            })
        ));
    }
}
