//! Percentiles of samples in memory (errors, iteration counts, timings in
//! benches); latency histograms use hdrhistogram instead.

/// The `q`-quantile (0 ≤ q ≤ 1) of `sorted` (ascending) by the nearest-rank
/// rule: the smallest sample with at least a fraction `q` of the samples at
/// or below it. NaN for no sample.
pub fn percentile_sorted(sorted: &[f64], q: f64) -> f64 {
    if sorted.is_empty() {
        return f64::NAN;
    }
    let n = sorted.len();
    let rank = (q.clamp(0.0, 1.0) * n as f64).ceil() as usize;
    sorted[rank.clamp(1, n) - 1]
}

/// Sorts `samples` in place (NaN last) and returns its `q`-quantile
/// (`percentile_sorted`).
pub fn percentile(samples: &mut [f64], q: f64) -> f64 {
    samples.sort_by(f64::total_cmp);
    percentile_sorted(samples, q)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn nearest_rank_percentiles() {
        let mut v: Vec<f64> = (1..=100).rev().map(f64::from).collect();
        assert_eq!(percentile(&mut v, 0.95), 95.0);
        assert_eq!(percentile_sorted(&v, 0.5), 50.0);
        assert_eq!(percentile_sorted(&v, 0.0), 1.0);
        assert_eq!(percentile_sorted(&v, 1.0), 100.0);
        assert_eq!(percentile_sorted(&[3.0], 0.99), 3.0);
        assert!(percentile_sorted(&[], 0.5).is_nan());
        // 20 samples: p95 is the 19th.
        let w: Vec<f64> = (1..=20).map(f64::from).collect();
        assert_eq!(percentile_sorted(&w, 0.95), 19.0);
    }
}
