//! Split-conformal, time-varying thresholds (design §3.2).
//!
//! Calibration scores are the steps of successful weak-only trajectories,
//! binned by trajectory fraction `f = t/T` into `B` bins. In a bin with `n`
//! scores the firing threshold `upper` is the `⌈(1−α)(n+1)⌉`-th smallest score,
//! and `+∞` (never fire) when that rank exceeds `n` — never the maximum, which
//! would fire on a fraction `1/(n+1) > α` of new successful steps. The
//! de-escalation threshold `lower` is the `⌈q_low(n+1)⌉`-th smallest (+∞
//! likewise), capped at `upper`.
//!
//! One table is fitted on all scores ("shared"), and one per difficulty stratum
//! whose every bin holds at least `n_min` scores; other strata use the shared
//! table, with the reason recorded, and their coverage is marginal only.
//!
//! This module holds the rank and binning rules; the threshold table
//! (`table`), the calibrator and its inputs (`calibrator`), the fitted
//! calibration (`calibration`) and the JSON form (`json`) are its parts,
//! re-exported here.

use std::num::NonZeroUsize;

mod calibration;
mod calibrator;
mod json;
mod table;

pub use calibration::{Calibration, FalseTriggerRate, StratumCalibration, StratumSource};
pub use calibrator::{default_n_min, CalibrationConfig, CalibrationScore, Calibrator};
pub use json::{f32_json, threshold_from_json, threshold_json, Thresholds, INF_JSON};
pub use table::ThresholdTable;

/// Fractions within this of a bin edge belong to the upper bin, so that `t/T`
/// computed in floating point bins exactly like the integer rule `⌊tB/T⌋`.
const EDGE_TOLERANCE: f64 = 1e-9;

/// `⌈level·(n+1)⌉` (at least 1), robust to `level·(n+1)` landing one ulp above an integer
/// (e.g. `(1 − 0.3)·10`).
pub fn conformal_rank(level: f64, n: usize) -> usize {
    ceil_robust(level * (n as f64 + 1.0)).max(1)
}

/// `⌈x⌉` for `x ≥ 0`, treating values within a relative 1e-9 above an integer
/// as that integer (products like `0.2·T` or `(1−α)(n+1)` carry binary
/// rounding error; the rules they implement are about exact decimals).
pub fn ceil_robust(x: f64) -> usize {
    (x - EDGE_TOLERANCE * x.abs().max(1.0)).ceil().max(0.0) as usize
}

/// The `rank`-th smallest of `sorted` (1-based; rank 0 is read as 1), or `+∞`
/// when `rank > n`.
pub fn order_statistic(sorted: &[f32], rank: usize) -> f32 {
    match rank.max(1) {
        r if r > sorted.len() => f32::INFINITY,
        r => sorted[r - 1],
    }
}

/// The most bins a table may have (a larger value is a typo, not a design).
pub const MAX_BINS: usize = 10_000;

/// The stratum name reserved for the table fitted on every score.
pub const SHARED: &str = "shared";

/// The bin of a trajectory fraction: `min(⌊f·B⌋, B−1)`. `B` is non-zero by type,
/// so there is always a bin.
pub fn bin_of_fraction(fraction: f64, bins: NonZeroUsize) -> usize {
    let bins = bins.get();
    (((fraction * bins as f64) + EDGE_TOLERANCE).floor().max(0.0) as usize).min(bins - 1)
}

/// The bin of step `t` of an episode with horizon `T`, in exact integer
/// arithmetic. A step at or past `T` (or any step when `T = 0`) is in the last bin.
pub fn bin_of_step(step: usize, horizon: usize, bins: NonZeroUsize) -> usize {
    let last = bins.get() - 1;
    if step >= horizon {
        return last;
    }
    ((step as u128 * bins.get() as u128 / horizon as u128) as usize).min(last)
}

#[cfg(test)]
mod tests;
