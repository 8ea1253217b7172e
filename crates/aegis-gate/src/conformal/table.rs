//! The per-bin threshold table: its checked constructor and the fit of one
//! table to binned scores.

use std::num::NonZeroUsize;

use super::{conformal_rank, order_statistic};
use crate::error::{invalid, GateError, Result};

/// Per-bin thresholds. Built only by [`ThresholdTable::new`] or a calibration,
/// so every table has at least one bin, three vectors of one length, no NaN
/// and `lower ≤ upper`.
///
/// ```compile_fail
/// // A table cannot be built field by field (a short `lower` would panic in the gate).
/// let t = aegis_gate::ThresholdTable { upper: vec![0.5, 0.6], lower: vec![0.1], n: vec![1, 1] };
/// ```
#[derive(Clone, Debug, PartialEq)]
pub struct ThresholdTable {
    /// Fire when `s ≥ upper[b]`.
    pub(super) upper: Vec<f32>,
    /// De-escalation counts chunks with `s < lower[b]`; `lower[b] ≤ upper[b]`.
    pub(super) lower: Vec<f32>,
    /// Calibration scores per bin.
    pub(super) n: Vec<usize>,
}

impl ThresholdTable {
    /// Number of bins (at least one).
    pub fn bins(&self) -> usize {
        self.upper.len()
    }

    /// Number of bins, as the type the binning functions take.
    pub fn bins_nonzero(&self) -> NonZeroUsize {
        NonZeroUsize::new(self.upper.len()).expect("a table has at least one bin by construction")
    }

    /// Fire when `s ≥ upper[b]`; `+∞` where a bin cannot fire.
    pub fn upper(&self) -> &[f32] {
        &self.upper
    }

    /// De-escalation counts chunks with `s < lower[b]`.
    pub fn lower(&self) -> &[f32] {
        &self.lower
    }

    /// Calibration scores per bin.
    pub fn n(&self) -> &[usize] {
        &self.n
    }

    /// A table from explicit thresholds (e.g. read from a file); checks lengths,
    /// NaNs and `lower ≤ upper`.
    pub fn new(upper: Vec<f32>, lower: Vec<f32>, n: Vec<usize>) -> Result<ThresholdTable> {
        if upper.is_empty() {
            return Err(invalid("bins", 0, "a threshold table has at least one bin"));
        }
        if lower.len() != upper.len() || n.len() != upper.len() {
            return Err(GateError::DimensionMismatch {
                what: "threshold table (upper, lower, n)".into(),
                expected: upper.len(),
                got: if lower.len() != upper.len() {
                    lower.len()
                } else {
                    n.len()
                },
            });
        }
        for (b, (u, l)) in upper.iter().zip(&lower).enumerate() {
            if u.is_nan() || l.is_nan() {
                return Err(invalid(
                    "threshold",
                    "NaN",
                    format!("bin {b}: thresholds are numbers or +inf"),
                ));
            }
            if l > u {
                return Err(invalid(
                    "lower",
                    l,
                    format!("bin {b}: the de-escalation threshold must not exceed upper = {u}"),
                ));
            }
        }
        Ok(ThresholdTable { upper, lower, n })
    }

    /// Fits a table to scores already assigned to bins.
    pub(super) fn fit(alpha: f64, q_low: f64, mut by_bin: Vec<Vec<f32>>) -> ThresholdTable {
        let mut upper = Vec::with_capacity(by_bin.len());
        let mut lower = Vec::with_capacity(by_bin.len());
        let mut n = Vec::with_capacity(by_bin.len());
        for scores in &mut by_bin {
            scores.sort_by(f32::total_cmp);
            let u = order_statistic(scores, conformal_rank(1.0 - alpha, scores.len()));
            let l = order_statistic(scores, conformal_rank(q_low, scores.len()));
            upper.push(u);
            lower.push(l.min(u));
            n.push(scores.len());
        }
        ThresholdTable { upper, lower, n }
    }
}
