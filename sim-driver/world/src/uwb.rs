//! The UWB sensor model of DESIGN section 2: a tag on the person at 1.0 m,
//! anchors on the robots at 0.4 m, 3D range plus Gaussian noise, optional
//! positive NLOS bias and dropouts.

use crate::Vec2;
use rand::Rng;
use rand_distr::{Distribution, Normal};
use serde::{Deserialize, Serialize};

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct UwbConfig {
    /// Range noise standard deviation, metres.
    pub sigma_m: f64,
    /// Tag height on the person, metres.
    pub tag_height_m: f64,
    /// Anchor height on the robots, metres.
    pub anchor_height_m: f64,
    /// Probability that a range is non-line-of-sight (biased).
    pub nlos_prob: f64,
    /// NLOS bias drawn uniformly from this interval, metres (positive).
    pub nlos_bias_m: [f64; 2],
    /// Probability that a range is missing this frame.
    pub dropout_prob: f64,
    /// Robot ids whose anchor alone is affected by NLOS (empty = all).
    pub nlos_robots: Vec<u32>,
}

impl Default for UwbConfig {
    fn default() -> Self {
        Self {
            sigma_m: 0.05,
            tag_height_m: 1.0,
            anchor_height_m: 0.4,
            nlos_prob: 0.0,
            nlos_bias_m: [0.2, 0.5],
            dropout_prob: 0.0,
            nlos_robots: Vec::new(),
        }
    }
}

#[derive(Debug, thiserror::Error, PartialEq)]
pub enum UwbConfigError {
    #[error("uwb.sigma_m must be finite and >= 0, got {0}")]
    Sigma(f64),
    #[error("uwb.{0} must be a probability in [0, 1]")]
    Probability(&'static str),
    #[error("uwb.nlos_bias_m must be an interval [lo, hi] with 0 <= lo <= hi")]
    Bias,
    #[error("uwb heights must be finite")]
    Heights,
}

impl UwbConfig {
    pub fn validate(&self) -> Result<(), UwbConfigError> {
        if !(self.sigma_m.is_finite() && self.sigma_m >= 0.0) {
            return Err(UwbConfigError::Sigma(self.sigma_m));
        }
        let p = |v: f64| (0.0..=1.0).contains(&v);
        if !p(self.nlos_prob) {
            return Err(UwbConfigError::Probability("nlos_prob"));
        }
        if !p(self.dropout_prob) {
            return Err(UwbConfigError::Probability("dropout_prob"));
        }
        let [lo, hi] = self.nlos_bias_m;
        if !(lo.is_finite() && hi.is_finite() && lo >= 0.0 && hi >= lo) {
            return Err(UwbConfigError::Bias);
        }
        if !(self.tag_height_m.is_finite() && self.anchor_height_m.is_finite()) {
            return Err(UwbConfigError::Heights);
        }
        Ok(())
    }

    /// Height difference Δz between tag and anchors.
    pub fn dz(&self) -> f64 {
        self.tag_height_m - self.anchor_height_m
    }
}

/// One simulated range: `None` is a dropout.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Range {
    pub range_m: f64,
    /// True when an NLOS bias was added (ground truth, for evaluation).
    pub nlos: bool,
}

pub struct UwbModel {
    cfg: UwbConfig,
    noise: Normal<f64>,
}

impl UwbModel {
    pub fn new(cfg: UwbConfig) -> Result<Self, UwbConfigError> {
        cfg.validate()?;
        let noise =
            Normal::new(0.0, cfg.sigma_m).map_err(|_| UwbConfigError::Sigma(cfg.sigma_m))?;
        Ok(Self { cfg, noise })
    }

    pub fn config(&self) -> &UwbConfig {
        &self.cfg
    }

    /// The noise-free 3D range.
    pub fn true_range(&self, tag: Vec2, anchor: Vec2) -> f64 {
        let dz = self.cfg.dz();
        ((tag - anchor).norm_squared() + dz * dz).sqrt()
    }

    /// A measured range from the anchor on robot `robot_id` at `anchor`.
    pub fn measure(
        &self,
        rng: &mut impl Rng,
        robot_id: u32,
        tag: Vec2,
        anchor: Vec2,
    ) -> Option<Range> {
        if self.cfg.dropout_prob > 0.0 && rng.random::<f64>() < self.cfg.dropout_prob {
            return None;
        }
        let mut r = self.true_range(tag, anchor) + self.noise.sample(rng);
        let eligible = self.cfg.nlos_robots.is_empty() || self.cfg.nlos_robots.contains(&robot_id);
        let mut nlos = false;
        if eligible && self.cfg.nlos_prob > 0.0 && rng.random::<f64>() < self.cfg.nlos_prob {
            let [lo, hi] = self.cfg.nlos_bias_m;
            r += if hi > lo {
                rng.random_range(lo..hi)
            } else {
                lo
            };
            nlos = true;
        }
        Some(Range {
            range_m: r.max(0.0),
            nlos,
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::SeedableRng;
    use rand_chacha::ChaCha8Rng;

    #[test]
    fn ranges_are_unbiased_3d_with_the_configured_spread() {
        let m = UwbModel::new(UwbConfig::default()).unwrap();
        let mut rng = ChaCha8Rng::seed_from_u64(1);
        let (tag, anchor) = (Vec2::new(3.0, 4.0), Vec2::new(0.0, 0.0));
        let truth = (25.0f64 + 0.36).sqrt();
        let n = 20_000;
        let xs: Vec<f64> = (0..n)
            .map(|_| m.measure(&mut rng, 0, tag, anchor).unwrap().range_m)
            .collect();
        let mean = xs.iter().sum::<f64>() / n as f64;
        let sd = (xs.iter().map(|x| (x - mean).powi(2)).sum::<f64>() / n as f64).sqrt();
        assert!((mean - truth).abs() < 0.002, "mean {mean} vs {truth}");
        assert!((sd - 0.05).abs() < 0.002, "sd {sd}");
    }

    #[test]
    fn nlos_adds_a_positive_bias_and_dropouts_drop() {
        let cfg = UwbConfig {
            sigma_m: 0.0,
            nlos_prob: 1.0,
            nlos_bias_m: [0.3, 0.3],
            ..UwbConfig::default()
        };
        let m = UwbModel::new(cfg).unwrap();
        let mut rng = ChaCha8Rng::seed_from_u64(2);
        let r = m
            .measure(&mut rng, 0, Vec2::new(1.0, 0.0), Vec2::zeros())
            .unwrap();
        assert!(r.nlos);
        assert!((r.range_m - (1.0f64 + 0.36).sqrt() - 0.3).abs() < 1e-12);
        let m = UwbModel::new(UwbConfig {
            dropout_prob: 1.0,
            ..UwbConfig::default()
        })
        .unwrap();
        assert!(m
            .measure(&mut rng, 0, Vec2::zeros(), Vec2::zeros())
            .is_none());
    }

    #[test]
    fn bad_configs_are_refused() {
        for cfg in [
            UwbConfig {
                sigma_m: -1.0,
                ..UwbConfig::default()
            },
            UwbConfig {
                nlos_prob: 1.5,
                ..UwbConfig::default()
            },
            UwbConfig {
                nlos_bias_m: [0.5, 0.2],
                ..UwbConfig::default()
            },
            UwbConfig {
                sigma_m: f64::NAN,
                ..UwbConfig::default()
            },
        ] {
            assert!(UwbModel::new(cfg).is_err());
        }
    }
}
