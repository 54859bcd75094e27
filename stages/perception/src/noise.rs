//! The range noise the ranges themselves show (README step 0). A person
//! and a team move smoothly: over one 50 Hz step the range changes by
//! less than a millimetre of curvature (acceleration 1 m/s² × dt² =
//! 0.4 mm), so the second difference of one robot's successive ranges is
//! the noise, `r_k − 2 r_{k−1} + r_{k−2} ~ N(0, 6σ²)`. Its median (robust
//! to the NLOS share: a biased range is a one-sided outlier) is tracked
//! recursively per sample, so the estimate costs O(1) and no memory.
//!
//! Why: the stage's annuli, NLOS test and update weights are in units of
//! σ. Configured at 0.05 m and fed ranges with σ = 0.1 m (a real tag, or a
//! scenario's `[uwb] sigma_m` the stage is not told about) the 3σ annuli
//! are 1.5 true σ wide and the update trusts the ranges twice as much as
//! it should: the pipeline's narrow-gap run at σ = 0.1 m locked onto the
//! mirror (README, measurements).

/// Three successive ranges of one robot count only when both gaps are at
/// most this long, seconds: beyond it the motion's curvature (a·dt²: 1 cm
/// at 0.1 s) is no longer small against the noise.
pub const MAX_GAP_S: f64 = 0.1;

/// Median of |N(0, 1)|.
const HALF_NORMAL_MEDIAN: f64 = 0.674_489_750_196_081_7;

/// Log-step of the recursive median per sample. Time constant ≈ 1/(0.86 η)
/// samples (580: 5.8 s with two robots at 50 Hz; a doubling of σ is
/// followed in 3.5 s). Its spread in the steady state, measured over 10
/// seeds × 30 s of white noise (successive second differences are
/// correlated, −2/3): 0.005 → std 7 %, extremes −20/+28 %; 0.002 → 4.5 %,
/// −11/+12 %; 0.001 → 3 %, −8/+7 %.
pub const MEDIAN_STEP: f64 = 0.002;

/// A second difference beyond this many σ (the current estimate) is an
/// outlier: it counts once (above the median), its two neighbours, which
/// share its middle range, not at all. An NLOS range (a one-sided bias) is
/// in three successive second differences (×1, −2, 1 /√6), so 10 % NLOS
/// would otherwise put 30 % of the samples above the median and move it by
/// +57 %. Gaussian noise loses ~0.5 % of its samples, from both sides of
/// the median. Counting the outlier itself keeps an estimate far too low
/// rising (every sample an outlier).
pub const OUTLIER_SIGMAS: f64 = 3.0;

/// Per robot: the last two ranges and their times, and the last second
/// difference, not yet counted (its successor decides).
#[derive(Clone, Copy, Debug, Default)]
struct History {
    n: u8,
    t: [f64; 2],
    r: [f64; 2],
    pending: Option<f64>,
    /// The second difference before `pending` was an outlier.
    prev_outlier: bool,
}

/// Online estimate of the σ of one 3D range, metres.
#[derive(Clone, Debug)]
pub struct RangeNoise {
    hist: Vec<History>,
    /// Running median of the normalised |second difference| (≈ 0.674 σ).
    median: f64,
    samples: u64,
}

impl RangeNoise {
    /// `sigma0`: the starting estimate (the configured σ), metres.
    pub fn new(n_robots: usize, sigma0: f64) -> Self {
        Self {
            hist: vec![History::default(); n_robots],
            median: sigma0 * HALF_NORMAL_MEDIAN,
            samples: 0,
        }
    }

    /// The current estimate of σ, metres.
    pub fn sigma(&self) -> f64 {
        self.median / HALF_NORMAL_MEDIAN
    }

    /// Second differences seen so far.
    pub fn samples(&self) -> u64 {
        self.samples
    }

    /// One valid range of robot `id` at time `t`. Ids out of range and
    /// non-finite input are ignored.
    pub fn observe(&mut self, id: usize, t: f64, range_m: f64) {
        let Some(h) = self.hist.get_mut(id) else {
            return;
        };
        if !(t.is_finite() && range_m.is_finite()) {
            return;
        }
        let last = h.t[(h.n.max(1) - 1) as usize];
        if h.n >= 1 && !(t > last && t - last <= MAX_GAP_S) {
            // A gap (or time not moving on): start this robot afresh.
            h.n = 0;
            h.pending = None;
            h.prev_outlier = false;
        }
        if h.n == 2 {
            let (dt0, dt1) = (h.t[1] - h.t[0], t - h.t[1]);
            // Predicted from the last two by a straight line in time; the
            // residual's variance is σ²(1 + (1 + ρ)² + ρ²), ρ = dt1/dt0
            // (6σ² at equal steps).
            let rho = dt1 / dt0;
            let z = (range_m - h.r[1] - rho * (h.r[1] - h.r[0]))
                / (1.0 + (1.0 + rho).powi(2) + rho * rho).sqrt();
            if z.is_finite() {
                let limit = OUTLIER_SIGMAS * self.median / HALF_NORMAL_MEDIAN;
                let outlier = |v: f64| v.abs() > limit;
                if let Some(zp) = h.pending {
                    // Stochastic approximation of the median of |z|: in the
                    // steady state as many samples lie above as below. An
                    // outlier votes (up) once; its neighbours do not vote.
                    let vote = if outlier(zp) {
                        Some(1.0)
                    } else if h.prev_outlier || outlier(z) {
                        None
                    } else if zp.abs() > self.median {
                        Some(1.0)
                    } else {
                        Some(-1.0)
                    };
                    if let Some(up) = vote {
                        self.median *= (MEDIAN_STEP * up).exp();
                        self.samples += 1;
                    }
                    h.prev_outlier = outlier(zp);
                }
                h.pending = Some(z);
            }
        }
        if h.n == 2 {
            h.t[0] = h.t[1];
            h.r[0] = h.r[1];
            h.t[1] = t;
            h.r[1] = range_m;
        } else {
            h.t[h.n as usize] = t;
            h.r[h.n as usize] = range_m;
            h.n += 1;
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::{Rng, SeedableRng};
    use rand_chacha::ChaCha8Rng;
    use rand_distr::Normal;

    /// Two robots at 50 Hz ranging a person who walks a circle around
    /// them (a curved, accelerating range), σ and an NLOS share `p`
    /// (+0.2–0.5 m); the estimate after `secs` seconds.
    fn estimate(sigma: f64, p: f64, secs: f64, start: f64, seed: u64) -> f64 {
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let noise = Normal::new(0.0, sigma).unwrap();
        let mut est = RangeNoise::new(2, start);
        let n = (secs / 0.02) as usize;
        for k in 0..n {
            let t = k as f64 * 0.02;
            let person = tandem_map::Vec2::new(2.0 * (0.35 * t).cos(), 2.0 * (0.35 * t).sin());
            for (id, a) in [-0.6, 0.6].into_iter().enumerate() {
                let d = ((person.x - a).powi(2) + person.y.powi(2) + 0.36).sqrt();
                let mut r = d + rng.sample(noise);
                if rng.random::<f64>() < p {
                    r += rng.random_range(0.2..0.5);
                }
                est.observe(id, t, r);
            }
        }
        est.sigma()
    }

    #[test]
    fn finds_the_noise_of_the_ranges_from_either_side() {
        for (sigma, p) in [
            (0.02, 0.0),
            (0.05, 0.0),
            (0.05, 0.1),
            (0.1, 0.0),
            (0.1, 0.05),
            (0.2, 0.05),
        ] {
            for (start, seed) in [(0.05, 1), (0.5, 2)] {
                let s = estimate(sigma, p, 30.0, start, seed);
                eprintln!("sigma {sigma} nlos {p} from {start}: {s:.4}");
                // Seen: −2/+14 % of σ without NLOS; with NLOS +3/+10 % (5 %)
                // and +29/+36 % (10 %, σ = 0.05 m: the bias is 4–10 σ): each
                // biased range still counts once above the median.
                let (lo, hi) = if p > 0.0 { (0.95, 1.45) } else { (0.9, 1.2) };
                assert!(
                    (lo..hi).contains(&(s / sigma)),
                    "sigma {sigma} nlos {p} from {start}: {s}"
                );
            }
        }
    }

    #[test]
    fn gaps_restart_a_robot_and_bad_input_is_ignored() {
        let mut est = RangeNoise::new(1, 0.05);
        est.observe(0, 0.0, 1.0);
        est.observe(0, 0.02, 1.0);
        // 0.5 s later: a gap, not a 1 m jump of noise.
        est.observe(0, 0.52, 2.0);
        est.observe(0, 0.54, 2.0);
        assert_eq!(est.samples(), 0);
        est.observe(0, 0.56, f64::NAN);
        est.observe(3, 0.56, 1.0);
        est.observe(0, 0.54, 2.0);
        assert_eq!(est.samples(), 0);
        est.observe(0, 0.56, 2.0);
        est.observe(0, 0.58, 2.0);
        // The first second difference waits for its successor.
        assert_eq!(est.samples(), 0);
        est.observe(0, 0.60, 2.0);
        assert_eq!(est.samples(), 1);
        assert!(est.sigma().is_finite() && est.sigma() > 0.0);
    }
}
