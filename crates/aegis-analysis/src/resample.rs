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

/// The 2.5% and 97.5% quantiles of `values` (reordered in place), equal to
/// [`quantile_sorted`] of the sorted values: only the four order statistics
/// the two interpolations read are selected, in linear time, instead of
/// sorting all of them.
pub fn percentile_interval(values: &mut [f64]) -> [f64; 2] {
    assert!(!values.is_empty(), "quantile of an empty sample");
    [
        quantile_by_selection(values, 0.025),
        quantile_by_selection(values, 0.975),
    ]
}

/// [`quantile_sorted`] without sorting: order statistic `lo` by selection,
/// then `lo + 1` as the smallest of the part above it.
fn quantile_by_selection(values: &mut [f64], q: f64) -> f64 {
    let n = values.len();
    let h = (n - 1) as f64 * q;
    let lo = h.floor() as usize;
    let (_, low, above) = values.select_nth_unstable_by(lo, f64::total_cmp);
    let low = *low;
    let high = above.iter().copied().min_by(f64::total_cmp).unwrap_or(low);
    low + (h - lo as f64) * (high - low)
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

    /// Selection gives exactly the interpolated quantiles of the sorted values,
    /// ties and all.
    #[test]
    fn percentile_interval_by_selection_equals_sorting() {
        let mut s = stream(7, "t");
        for n in [1usize, 2, 3, 7, 40, 41, 1000, 10_001] {
            // Few distinct values, as bootstrap differences have.
            let values: Vec<f64> = (0..n)
                .map(|_| (s.next_below_u32(23) as f64 - 11.0) / 37.0)
                .collect();
            let mut sorted = values.clone();
            sorted.sort_by(f64::total_cmp);
            let want = [
                quantile_sorted(&sorted, 0.025),
                quantile_sorted(&sorted, 0.975),
            ];
            let mut work = values.clone();
            assert_eq!(percentile_interval(&mut work), want, "n = {n}");
        }
    }
}
