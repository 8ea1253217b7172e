//! AUROC with ties, and DeLong's variance.
//!
//! Written by hand: no maintained Rust crate computes DeLong's variance. The
//! midrank formulation follows Sun & Xu (2014), "Fast implementation of
//! DeLong's algorithm", IEEE Signal Processing Letters 21(11).

use crate::error::{AnalysisError, Result};
use crate::stats::intervals::{Interval, Z_95};

/// AUROC, its DeLong variance and the normal 95% interval clipped to [0, 1].
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Delong {
    /// Area under the ROC curve (ties count ½).
    pub auroc: f64,
    /// DeLong's variance estimate of the AUROC.
    pub variance: f64,
    /// `auroc ± z·√variance`, clipped to [0, 1].
    pub ci: Interval,
    /// Positives (label true) and negatives.
    pub positives: usize,
    /// Negatives.
    pub negatives: usize,
}

/// Midranks (1-based, ties share the mean rank) of `values`.
fn midranks(values: &[f64]) -> Vec<f64> {
    // Sorting (value, index) pairs in place is faster than sorting indices
    // through the values; tied values share one rank, so their order is moot.
    let mut order: Vec<(f64, usize)> = values.iter().copied().zip(0..).collect();
    order.sort_unstable_by(|a, b| a.0.total_cmp(&b.0));
    let mut ranks = vec![0.0; values.len()];
    let mut i = 0;
    while i < order.len() {
        let mut j = i;
        while j + 1 < order.len() && order[j + 1].0 == order[i].0 {
            j += 1;
        }
        let rank = (i + j) as f64 / 2.0 + 1.0;
        for &(_, o) in &order[i..=j] {
            ranks[o] = rank;
        }
        i = j + 1;
    }
    ranks
}

fn split(labels: &[bool], scores: &[f64]) -> Result<(Vec<f64>, Vec<f64>)> {
    if labels.len() != scores.len() {
        return Err(AnalysisError::InvalidInput {
            statistic: "AUROC",
            reason: format!("{} labels but {} scores", labels.len(), scores.len()),
        });
    }
    if let Some(i) = scores.iter().position(|s| !s.is_finite()) {
        return Err(AnalysisError::InvalidInput {
            statistic: "AUROC",
            reason: format!("score {} at index {i} is not finite", scores[i]),
        });
    }
    let pos: Vec<f64> = labels
        .iter()
        .zip(scores)
        .filter(|(l, _)| **l)
        .map(|(_, s)| *s)
        .collect();
    let neg: Vec<f64> = labels
        .iter()
        .zip(scores)
        .filter(|(l, _)| !**l)
        .map(|(_, s)| *s)
        .collect();
    if pos.is_empty() || neg.is_empty() {
        return Err(AnalysisError::Undefined {
            statistic: "AUROC",
            reason: format!(
                "needs both classes, got {} positive and {} negative episodes",
                pos.len(),
                neg.len()
            ),
        });
    }
    Ok((pos, neg))
}

/// AUROC of `scores` for `labels` (true = positive, e.g. the episode failed),
/// higher scores meaning more positive; ties count ½ (Mann–Whitney).
pub fn auroc(labels: &[bool], scores: &[f64]) -> Result<f64> {
    let (pos, neg) = split(labels, scores)?;
    let (m, n) = (pos.len() as f64, neg.len() as f64);
    let all: Vec<f64> = pos.iter().chain(&neg).copied().collect();
    let ranks = midranks(&all);
    let rank_sum: f64 = ranks[..pos.len()].iter().sum();
    Ok((rank_sum - m * (m + 1.0) / 2.0) / (m * n))
}

/// AUROC with DeLong's variance and 95% interval.
pub fn delong(labels: &[bool], scores: &[f64]) -> Result<Delong> {
    let (pos, neg) = split(labels, scores)?;
    let (m, n) = (pos.len(), neg.len());
    let all: Vec<f64> = pos.iter().chain(&neg).copied().collect();
    let combined = midranks(&all);
    let within_pos = midranks(&pos);
    let within_neg = midranks(&neg);
    let auc = (combined[..m].iter().sum::<f64>() - (m * (m + 1)) as f64 / 2.0) / (m * n) as f64;
    // Structural components: V10 for positives, V01 for negatives.
    let v10: Vec<f64> = (0..m)
        .map(|i| (combined[i] - within_pos[i]) / n as f64)
        .collect();
    let v01: Vec<f64> = (0..n)
        .map(|j| 1.0 - (combined[m + j] - within_neg[j]) / m as f64)
        .collect();
    let variance = sample_variance(&v10) / m as f64 + sample_variance(&v01) / n as f64;
    let half = Z_95 * variance.sqrt();
    Ok(Delong {
        auroc: auc,
        variance,
        ci: Interval {
            lo: (auc - half).max(0.0),
            hi: (auc + half).min(1.0),
        },
        positives: m,
        negatives: n,
    })
}

/// Unbiased sample variance; 0 for fewer than two values.
fn sample_variance(v: &[f64]) -> f64 {
    if v.len() < 2 {
        return 0.0;
    }
    let mean = v.iter().sum::<f64>() / v.len() as f64;
    v.iter().map(|x| (x - mean).powi(2)).sum::<f64>() / (v.len() - 1) as f64
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn midranks_share_ties() {
        assert_eq!(midranks(&[3.0, 1.0, 3.0, 2.0]), vec![3.5, 1.0, 3.5, 2.0]);
    }

    #[test]
    fn one_class_is_undefined_with_counts() {
        let err = auroc(&[true, true], &[0.1, 0.2]).unwrap_err().to_string();
        assert!(err.contains("2 positive and 0 negative"), "{err}");
    }
}
