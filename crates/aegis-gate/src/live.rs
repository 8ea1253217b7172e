//! The live-feature guard (design §2): refuse a probe build whose tapped feature
//! does not vary over steps.
//!
//! The paper's first implementation hooked a cached tensor that never changed
//! during a rollout and got AUROC 0.50. A live tap varies from chunk to chunk
//! within an episode; a dead one does not. The check: within each episode, the
//! per-dimension (population) standard deviation over its chunks, averaged over
//! dimensions and then over episodes, must exceed `relative_floor × mean |h|`.

use crate::error::{GateError, Result};

/// The default relative floor: 1e-3 of the feature's mean absolute value.
pub const DEFAULT_RELATIVE_FLOOR: f64 = 1e-3;

/// What the guard measured.
#[derive(Clone, Debug, PartialEq)]
pub struct LiveReport {
    /// Mean over episodes of the mean over dimensions of the std over steps.
    pub mean_std: f64,
    /// Mean absolute value of every feature entry.
    pub mean_abs: f64,
    /// The absolute floor `relative_floor × mean_abs`.
    pub floor: f64,
    /// Episodes with at least two chunks (the others cannot show variation).
    pub episodes_used: usize,
}

/// Checks that a tap is live.
///
/// `episodes` holds one row-major `[chunks × d]` matrix of pooled features per
/// episode. Errors: a non-finite entry (naming episode, chunk and dimension), a
/// ragged matrix, no episode with two chunks, or a dead tap ([`GateError::DeadTap`],
/// naming the tap).
pub fn check_live_feature(
    tap: &str,
    d: usize,
    episodes: &[&[f32]],
    relative_floor: f64,
) -> Result<LiveReport> {
    if !(relative_floor.is_finite() && relative_floor >= 0.0) {
        return Err(crate::error::invalid(
            "live_feature_floor",
            relative_floor,
            "must be a finite number >= 0",
        ));
    }
    if d == 0 {
        return Err(crate::error::invalid(
            "d",
            d,
            "the feature dimension must be at least 1",
        ));
    }
    let mut abs_sum = 0.0f64;
    let mut abs_count = 0usize;
    let mut std_sum = 0.0f64;
    let mut episodes_used = 0usize;
    let mut mean = vec![0.0f64; d];
    let mut m2 = vec![0.0f64; d];
    for (e, rows) in episodes.iter().enumerate() {
        if rows.len() % d != 0 {
            return Err(GateError::DimensionMismatch {
                what: format!("features of episode {e} (length not a multiple of d)"),
                expected: d,
                got: rows.len() % d,
            });
        }
        if let Some(i) = rows.iter().position(|v| !v.is_finite()) {
            return Err(GateError::Calibration(format!(
                "tap {tap}: non-finite feature {} in episode {e}, chunk {}, dimension {}",
                rows[i],
                i / d,
                i % d
            )));
        }
        abs_sum += rows.iter().map(|v| v.abs() as f64).sum::<f64>();
        abs_count += rows.len();
        let n = rows.len() / d;
        if n < 2 {
            continue;
        }
        // Welford per dimension, in f64.
        mean.fill(0.0);
        m2.fill(0.0);
        for (k, row) in rows.chunks_exact(d).enumerate() {
            for j in 0..d {
                let x = row[j] as f64;
                let delta = x - mean[j];
                mean[j] += delta / (k + 1) as f64;
                m2[j] += delta * (x - mean[j]);
            }
        }
        std_sum += m2.iter().map(|v| (v / n as f64).sqrt()).sum::<f64>() / d as f64;
        episodes_used += 1;
    }
    if episodes_used == 0 {
        return Err(GateError::Calibration(format!(
            "tap {tap}: no episode has two or more chunks, so variation over steps cannot be checked"
        )));
    }
    let mean_std = std_sum / episodes_used as f64;
    let mean_abs = abs_sum / abs_count as f64;
    let floor = relative_floor * mean_abs;
    if mean_std > floor {
        Ok(LiveReport {
            mean_std,
            mean_abs,
            floor,
            episodes_used,
        })
    } else {
        Err(GateError::DeadTap {
            tap: tap.to_string(),
            mean_std,
            floor,
            relative_floor,
            mean_abs,
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_cached_feature_is_refused_with_the_tap_named() {
        // Differs between episodes (a new scene) but is constant within each.
        let e0 = [0.5f32, -1.0, 0.5, -1.0, 0.5, -1.0];
        let e1 = [0.7f32, -0.2, 0.7, -0.2, 0.7, -0.2];
        let err = check_live_feature("vision.encoder.out", 2, &[&e0, &e1], DEFAULT_RELATIVE_FLOOR)
            .unwrap_err();
        assert!(matches!(&err, GateError::DeadTap { tap, .. } if tap == "vision.encoder.out"));
        assert!(err.to_string().contains("vision.encoder.out"));
    }

    #[test]
    fn a_live_feature_passes_with_its_measurements() {
        let e0 = [0.0f32, 1.0, 2.0, 3.0];
        let r = check_live_feature("expert.o_proj", 1, &[&e0], DEFAULT_RELATIVE_FLOOR).unwrap();
        // Population std of 0,1,2,3 is sqrt(1.25).
        assert!((r.mean_std - 1.25f64.sqrt()).abs() < 1e-12);
        assert!((r.mean_abs - 1.5).abs() < 1e-12);
        assert_eq!(r.episodes_used, 1);
    }

    #[test]
    fn the_floor_is_relative_to_the_feature_scale() {
        // Variation of 1e-4 on values near 1: dead at 1e-3, live at 1e-5.
        let e0 = [1.0f32, 1.0002];
        assert!(check_live_feature("t", 1, &[&e0], 1e-3).is_err());
        assert!(check_live_feature("t", 1, &[&e0], 1e-5).is_ok());
    }

    #[test]
    fn all_zero_features_are_dead() {
        let e0 = [0.0f32; 8];
        assert!(matches!(
            check_live_feature("t", 2, &[&e0], DEFAULT_RELATIVE_FLOOR),
            Err(GateError::DeadTap { .. })
        ));
    }

    #[test]
    fn nan_features_name_episode_chunk_and_dimension() {
        let e0 = [0.0f32, 1.0, 2.0, f32::NAN];
        let err = check_live_feature("t", 2, &[&e0], 1e-3)
            .unwrap_err()
            .to_string();
        assert!(err.contains("episode 0, chunk 1, dimension 1"), "{err}");
    }
}
