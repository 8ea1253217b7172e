//! Confidence intervals for proportions (95%, two-sided).

use statrs::distribution::{Beta, ContinuousCDF};

/// The standard normal 97.5% quantile.
pub const Z_95: f64 = 1.959_963_984_540_054;

/// A closed interval `[lo, hi]`.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Interval {
    /// Lower end.
    pub lo: f64,
    /// Upper end.
    pub hi: f64,
}

/// Wilson score interval for `k` of `n`; `None` when `n = 0`.
pub fn wilson(k: u64, n: u64) -> Option<Interval> {
    if n == 0 || k > n {
        return None;
    }
    let (k, n) = (k as f64, n as f64);
    let z2 = Z_95 * Z_95;
    let centre = (k + z2 / 2.0) / (n + z2);
    let half = Z_95 * (k * (n - k) / n + z2 / 4.0).sqrt() / (n + z2);
    Some(Interval {
        lo: (centre - half).max(0.0),
        hi: (centre + half).min(1.0),
    })
}

/// Clopper–Pearson exact interval for `k` of `n` (beta quantiles); `None` when `n = 0`.
pub fn clopper_pearson(k: u64, n: u64) -> Option<Interval> {
    if n == 0 || k > n {
        return None;
    }
    let alpha = 0.05;
    let lo = if k == 0 {
        0.0
    } else {
        Beta::new(k as f64, (n - k + 1) as f64)
            .expect("positive shape parameters")
            .inverse_cdf(alpha / 2.0)
    };
    let hi = if k == n {
        1.0
    } else {
        Beta::new((k + 1) as f64, (n - k) as f64)
            .expect("positive shape parameters")
            .inverse_cdf(1.0 - alpha / 2.0)
    };
    Some(Interval { lo, hi })
}

/// Newcombe's hybrid score interval (1998, method 10) for the difference
/// `k1/n1 − k2/n2` of two independent proportions, from their Wilson intervals.
pub fn newcombe_difference(k1: u64, n1: u64, k2: u64, n2: u64) -> Option<Interval> {
    let a = wilson(k1, n1)?;
    let b = wilson(k2, n2)?;
    let (p1, p2) = (k1 as f64 / n1 as f64, k2 as f64 / n2 as f64);
    let d = p1 - p2;
    Some(Interval {
        lo: d - ((p1 - a.lo).powi(2) + (b.hi - p2).powi(2)).sqrt(),
        hi: d + ((a.hi - p1).powi(2) + (p2 - b.lo).powi(2)).sqrt(),
    })
}
