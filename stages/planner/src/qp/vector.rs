//! Vector kernels of the interior point: norms, dot products and the step
//! to the boundary of the positive orthant.
//!
//! The reductions run four lanes: a single accumulator chains every
//! element's add or max on the one before (latency-bound, and `f64::max`
//! folds do not vectorise); with four the loop vectorises.

/// Max |v|, NaN if any entry is NaN (`f64::max` would hide it).
pub fn inf_norm(v: &[f64]) -> f64 {
    // x · 0 is NaN exactly for NaN and ±∞ entries.
    let mut poison = [0.0f64; 4];
    let chunks = v.chunks_exact(4);
    let rest = chunks.remainder();
    for c in chunks {
        for l in 0..4 {
            poison[l] += c[l] * 0.0;
        }
    }
    let tail: f64 = rest.iter().map(|x| x * 0.0).sum();
    let m = max_abs(v);
    if (poison.iter().sum::<f64>() + tail).is_nan() && v.iter().any(|x| x.is_nan()) {
        f64::NAN
    } else {
        m
    }
}

/// Max |v| (NaN entries ignored).
pub fn max_abs(v: &[f64]) -> f64 {
    let mut acc = [0.0f64; 4];
    let chunks = v.chunks_exact(4);
    let rest = chunks.remainder();
    for c in chunks {
        for l in 0..4 {
            acc[l] = acc[l].max(c[l].abs());
        }
    }
    let m = rest.iter().fold(0.0f64, |a, x| a.max(x.abs()));
    acc[0].max(acc[1]).max(acc[2].max(acc[3])).max(m)
}

/// aᵀb.
pub fn dot(a: &[f64], b: &[f64]) -> f64 {
    let mut acc = [0.0f64; 4];
    let (ca, cb) = (a.chunks_exact(4), b.chunks_exact(4));
    let tail: f64 = ca
        .remainder()
        .iter()
        .zip(cb.remainder())
        .map(|(x, y)| x * y)
        .sum();
    for (x, y) in ca.zip(cb) {
        for l in 0..4 {
            acc[l] += x[l] * y[l];
        }
    }
    (acc[0] + acc[1]) + (acc[2] + acc[3]) + tail
}

/// (s + α ds)ᵀ(z + α dz).
pub fn affine_gap(s: &[f64], ds: &[f64], z: &[f64], dz: &[f64], alpha: f64) -> f64 {
    let mut acc = [0.0f64; 4];
    let n4 = s.len() / 4 * 4;
    for r in (0..n4).step_by(4) {
        for l in 0..4 {
            let i = r + l;
            acc[l] += (s[i] + alpha * ds[i]) * (z[i] + alpha * dz[i]);
        }
    }
    let tail: f64 = (n4..s.len())
        .map(|i| (s[i] + alpha * ds[i]) * (z[i] + alpha * dz[i]))
        .sum();
    (acc[0] + acc[1]) + (acc[2] + acc[3]) + tail
}

/// Largest α ≤ 1 keeping v + α dv ≥ 0: min of −v/dv over dv < 0.
pub fn step_to_boundary(v: &[f64], dv: &[f64]) -> f64 {
    let ratio = |x: f64, d: f64| if d < 0.0 { -x / d } else { f64::INFINITY };
    let mut acc = [1.0f64; 4];
    let (cv, cd) = (v.chunks_exact(4), dv.chunks_exact(4));
    let tail = cv
        .remainder()
        .iter()
        .zip(cd.remainder())
        .fold(1.0f64, |a, (&x, &d)| a.min(ratio(x, d)));
    for (x, d) in cv.zip(cd) {
        for l in 0..4 {
            acc[l] = acc[l].min(ratio(x[l], d[l]));
        }
    }
    acc[0].min(acc[1]).min(acc[2].min(acc[3])).min(tail)
}
