//! Seeded resampling helpers: percentile intervals and bootstrap index draws.

use aegis_streams::{Stream, StreamKey};

/// The `q`-quantile of `sorted` by linear interpolation between order
/// statistics (numpy's default `method="linear"`, Hyndman–Fan type 7).
pub fn quantile_sorted(sorted: &[f64], q: f64) -> f64 {
    assert!(!sorted.is_empty(), "quantile of an empty sample");
    let h = (sorted.len() - 1) as f64 * q;
    let lo = h.floor() as usize;
    let hi = (lo + 1).min(sorted.len() - 1);
    sorted[lo] + (h - lo as f64) * (sorted[hi] - sorted[lo])
}

/// The 2.5% and 97.5% quantiles of `values` (sorted in place).
pub fn percentile_interval(values: &mut [f64]) -> [f64; 2] {
    values.sort_by(f64::total_cmp);
    [
        quantile_sorted(values, 0.025),
        quantile_sorted(values, 0.975),
    ]
}

/// The stream for one resampling purpose of one analysis seed.
pub fn stream(seed: u64, purpose: &str) -> Stream {
    StreamKey::new("analysis")
        .with_u64(seed)
        .with_str(purpose)
        .stream()
}

#[cfg(test)]
mod tests {
    use super::*;

    /// numpy 2.4.6: `np.quantile([1, 2, 4, 8, 16], [0.025, 0.3, 0.975])`
    /// → `[1.1, 2.4, 15.2]`; `np.quantile([5.0], 0.5)` → `5.0`.
    #[test]
    fn quantiles_match_numpy_linear() {
        let v = [1.0, 2.0, 4.0, 8.0, 16.0];
        for (q, want) in [(0.025, 1.1), (0.3, 2.4), (0.975, 15.2)] {
            assert!((quantile_sorted(&v, q) - want).abs() < 1e-12, "q={q}");
        }
        assert_eq!(quantile_sorted(&[5.0], 0.5), 5.0);
    }
}
