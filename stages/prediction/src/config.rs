//! Configuration of the prediction stage (DESIGN section 4). Every key is
//! documented, with its default and the reason for it, in `README.md`.

use serde::{Deserialize, Serialize};

/// Largest particle count the stage supports (DESIGN section 4, bench range).
pub const MAX_PARTICLES: usize = 4096;
/// Longest forecast horizon in steps.
pub const MAX_HORIZON: usize = 40;

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct Config {
    /// Number of particles M (1..=4096).
    pub particles: usize,
    /// Forecast horizon H in steps (1..=40).
    pub horizon: usize,
    /// Forecast step, seconds (the MPC model step).
    pub dt_s: f64,
    /// Radius of the person's disc; the map is inflated by it, metres.
    pub human_radius_m: f64,
    /// Velocity random walk of the filter's motion model, m/s per sqrt(s):
    /// the velocity diffuses by this times sqrt(dt).
    pub velocity_noise: f64,
    /// Velocity random walk of the forecast, m/s per sqrt(s).
    pub forecast_velocity_noise: f64,
    /// Obstacle-avoidance look-ahead: a particle may approach the inflated
    /// map no faster than its clearance divided by this time; the rest of
    /// its velocity is turned along the boundary. 0 disables steering (pure
    /// sliding). Seconds.
    pub avoid_time_s: f64,
    /// Speed cap of every particle, m/s (a brisk walk to a jog).
    pub max_speed_mps: f64,
    /// A fix further from the last good state than this speed times the
    /// elapsed time (plus `jump_sigmas` standard deviations) is rejected, m/s.
    pub max_jump_speed_mps: f64,
    /// Allowance of the jump test in standard deviations of the fix and of
    /// the last good state.
    pub jump_sigmas: f64,
    /// Resample when the effective sample size drops under this fraction of M.
    pub resample_ess_fraction: f64,
    /// Spread of the initial velocities around the fix's velocity, m/s.
    pub init_velocity_std_mps: f64,
    /// Floor added to the fix's standard deviation on each axis, metres
    /// (keeps the likelihood finite when perception reports a tiny covariance).
    pub min_fix_std_m: f64,
    /// When no particle lies within this squared Mahalanobis distance of an
    /// accepted fix, the cloud has lost the person: re-initialise from the fix.
    pub reinit_mahalanobis_sq: f64,
    /// Longest stretch of time one update or forecast lead-in will
    /// propagate; a longer gap is propagated this long only, seconds.
    pub max_predict_s: f64,
    /// Cell size of the precomputed clearance grid, metres.
    pub grid_resolution_m: f64,
}

impl Default for Config {
    fn default() -> Self {
        Self {
            particles: 256,
            horizon: 20,
            dt_s: 0.1,
            human_radius_m: 0.25,
            velocity_noise: 0.2,
            forecast_velocity_noise: 0.3,
            avoid_time_s: 2.0,
            max_speed_mps: 2.5,
            max_jump_speed_mps: 3.0,
            jump_sigmas: 3.0,
            resample_ess_fraction: 0.5,
            init_velocity_std_mps: 0.3,
            min_fix_std_m: 0.01,
            reinit_mahalanobis_sq: 25.0,
            max_predict_s: 10.0,
            grid_resolution_m: 0.1,
        }
    }
}

pub use tandem_map::config::ConfigError;
use tandem_map::config::{check, non_negative, positive};

/// The rules of the two counts (they name `MAX_PARTICLES`, `MAX_HORIZON`).
pub const PARTICLES_RULE: &str = "must be in 1..=4096 (MAX_PARTICLES)";
pub const HORIZON_RULE: &str = "must be in 1..=40 (MAX_HORIZON)";

impl Config {
    pub fn validate(&self) -> Result<(), ConfigError> {
        check(
            "particles",
            self.particles as f64,
            (1..=MAX_PARTICLES).contains(&self.particles),
            PARTICLES_RULE,
        )?;
        check(
            "horizon",
            self.horizon as f64,
            (1..=MAX_HORIZON).contains(&self.horizon),
            HORIZON_RULE,
        )?;
        let positive_keys = [
            ("dt_s", self.dt_s),
            ("max_speed_mps", self.max_speed_mps),
            ("max_jump_speed_mps", self.max_jump_speed_mps),
            ("resample_ess_fraction", self.resample_ess_fraction),
            ("min_fix_std_m", self.min_fix_std_m),
            ("reinit_mahalanobis_sq", self.reinit_mahalanobis_sq),
            ("max_predict_s", self.max_predict_s),
            ("grid_resolution_m", self.grid_resolution_m),
        ];
        for (key, value) in positive_keys {
            positive(key, value)?;
        }
        let non_negative_keys = [
            ("human_radius_m", self.human_radius_m),
            ("velocity_noise", self.velocity_noise),
            ("forecast_velocity_noise", self.forecast_velocity_noise),
            ("avoid_time_s", self.avoid_time_s),
            ("jump_sigmas", self.jump_sigmas),
            ("init_velocity_std_mps", self.init_velocity_std_mps),
        ];
        for (key, value) in non_negative_keys {
            non_negative(key, value)?;
        }
        let bounded = [
            ("dt_s", self.dt_s, 1.0),
            ("resample_ess_fraction", self.resample_ess_fraction, 1.0),
            ("max_speed_mps", self.max_speed_mps, 10.0),
            ("human_radius_m", self.human_radius_m, 2.0),
        ];
        for (key, value, max) in bounded {
            check(
                key,
                value,
                value <= max,
                "must be within its documented range",
            )?;
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn defaults_are_valid_and_read_from_toml() {
        Config::default().validate().unwrap();
        let c: Config = toml::from_str("particles = 1024\nhorizon = 40").unwrap();
        assert_eq!(c.particles, 1024);
        assert_eq!(c.horizon, 40);
        assert_eq!(c.dt_s, 0.1);
        c.validate().unwrap();
        assert!(toml::from_str::<Config>("particle = 3").is_err());
    }

    #[test]
    fn bad_values_are_rejected() {
        let c = Config {
            particles: 5000,
            ..Config::default()
        };
        assert!(matches!(
            c.validate(),
            Err(ConfigError { key: "particles", value, .. }) if value == 5000.0
        ));
        let c = Config {
            horizon: 0,
            ..Config::default()
        };
        assert!(matches!(
            c.validate(),
            Err(ConfigError { key: "horizon", .. })
        ));
        assert!(PARTICLES_RULE.contains(&format!("1..={MAX_PARTICLES} ")));
        assert!(HORIZON_RULE.contains(&format!("1..={MAX_HORIZON} ")));
        let c = Config {
            dt_s: f64::NAN,
            ..Config::default()
        };
        assert!(matches!(c.validate(), Err(ConfigError { key: "dt_s", .. })));
        let c = Config {
            velocity_noise: -0.1,
            ..Config::default()
        };
        assert!(matches!(
            c.validate(),
            Err(ConfigError {
                key: "velocity_noise",
                ..
            })
        ));
    }
}
