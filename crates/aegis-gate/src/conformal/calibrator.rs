//! Calibration settings and scores, and the [`Calibrator`] that checks the
//! settings and fits the shared table and every stratum's table.

use std::collections::{BTreeMap, BTreeSet};
use std::num::NonZeroUsize;

use super::{
    bin_of_fraction, ceil_robust, Calibration, StratumCalibration, StratumSource, ThresholdTable,
    MAX_BINS, SHARED,
};
use crate::error::{invalid, GateError, Result};

/// Calibration settings; [`Calibrator::new`] checks them.
#[derive(Clone, Debug, PartialEq)]
pub struct CalibrationConfig {
    /// Target per-step false-trigger rate α ∈ (0, 1). Default 0.10.
    pub alpha: f64,
    /// Number of trajectory-fraction bins `B ≥ 1`. Default 10.
    pub bins: usize,
    /// De-escalation quantile level `q_low ∈ (0, 1)`. Default 0.5.
    pub q_low: f64,
    /// Scores every bin of a stratum needs for its own table; default `⌈1/α⌉·2`.
    pub n_min: Option<usize>,
}

impl Default for CalibrationConfig {
    fn default() -> Self {
        CalibrationConfig {
            alpha: 0.10,
            bins: 10,
            q_low: 0.5,
            n_min: None,
        }
    }
}

/// One calibration score: a step of a successful calibration trajectory.
#[derive(Clone, Debug, PartialEq)]
pub struct CalibrationScore {
    /// The trajectory it came from.
    pub episode: String,
    /// Trajectory fraction `t/T ∈ [0, 1]`.
    pub fraction: f64,
    /// The finite score.
    pub score: f32,
    /// Difficulty stratum, if known.
    pub stratum: Option<String>,
}

/// Checked settings that fit tables.
#[derive(Clone, Debug)]
pub struct Calibrator {
    config: CalibrationConfig,
    n_min: usize,
}

impl Calibrator {
    /// Checks α ∈ (0,1), B ≥ 1, q_low ∈ (0,1), n_min ≥ 1.
    pub fn new(config: CalibrationConfig) -> Result<Calibrator> {
        if !(config.alpha > 0.0 && config.alpha < 1.0) {
            return Err(invalid("alpha", config.alpha, "must lie in (0, 1)"));
        }
        if config.bins == 0 || config.bins > MAX_BINS {
            return Err(invalid(
                "bins",
                config.bins,
                format!("must lie in 1..={MAX_BINS}"),
            ));
        }
        if !(config.q_low > 0.0 && config.q_low < 1.0) {
            return Err(invalid("q_low", config.q_low, "must lie in (0, 1)"));
        }
        let n_min = match config.n_min {
            Some(0) => return Err(invalid("n_min", 0, "must be at least 1")),
            Some(n) => n,
            None => default_n_min(config.alpha),
        };
        Ok(Calibrator { config, n_min })
    }

    /// The minimum per-bin count for a stratum's own table.
    pub fn n_min(&self) -> usize {
        self.n_min
    }

    /// Fits the shared table and every stratum's table.
    pub fn calibrate(&self, scores: &[CalibrationScore]) -> Result<Calibration> {
        if scores.is_empty() {
            return Err(GateError::Calibration("no calibration scores".into()));
        }
        for (i, s) in scores.iter().enumerate() {
            check_score(i, s)?;
            if s.stratum.as_deref() == Some(SHARED) {
                return Err(GateError::Calibration(format!(
                    "score {i} (episode {}): {SHARED:?} is reserved for the table fitted on every score; \
                     rename the stratum",
                    s.episode
                )));
            }
        }
        let c = &self.config;
        let bins = NonZeroUsize::new(c.bins).expect("Calibrator::new checks bins >= 1");
        let bins_of = |subset: &mut dyn Iterator<Item = &CalibrationScore>| {
            let mut by_bin = vec![Vec::new(); c.bins];
            for s in subset {
                by_bin[bin_of_fraction(s.fraction, bins)].push(s.score);
            }
            by_bin
        };
        let shared = ThresholdTable::fit(c.alpha, c.q_low, bins_of(&mut scores.iter()));
        let names: BTreeSet<&str> = scores.iter().filter_map(|s| s.stratum.as_deref()).collect();
        let mut strata = BTreeMap::new();
        for name in names {
            let by_bin = bins_of(&mut scores.iter().filter(|s| s.stratum.as_deref() == Some(name)));
            let own_n: Vec<usize> = by_bin.iter().map(Vec::len).collect();
            let thin = own_n.iter().enumerate().find(|(_, n)| **n < self.n_min);
            let entry = match thin {
                None => StratumCalibration {
                    source: StratumSource::Own,
                    reason: format!(
                        "own table: every bin holds >= n_min = {} scores",
                        self.n_min
                    ),
                    table: ThresholdTable::fit(c.alpha, c.q_low, by_bin),
                    own_n,
                },
                Some((b, n)) => StratumCalibration {
                    source: StratumSource::Shared,
                    reason: format!(
                        "shared (marginal coverage only): bin {b} holds {n} scores < n_min = {}",
                        self.n_min
                    ),
                    table: shared.clone(),
                    own_n,
                },
            };
            strata.insert(name.to_string(), entry);
        }
        let episodes: BTreeSet<&str> = scores.iter().map(|s| s.episode.as_str()).collect();
        Ok(Calibration {
            alpha: c.alpha,
            q_low: c.q_low,
            n_min: self.n_min,
            shared,
            strata,
            n_scores: scores.len(),
            n_episodes: episodes.len(),
        })
    }
}

/// `⌈1/α⌉·2`.
pub fn default_n_min(alpha: f64) -> usize {
    ceil_robust(1.0 / alpha).saturating_mul(2)
}

pub(super) fn check_score(i: usize, s: &CalibrationScore) -> Result<()> {
    if !(s.fraction.is_finite() && (0.0..=1.0).contains(&s.fraction)) {
        return Err(GateError::Calibration(format!(
            "score {i} (episode {}): fraction {} is outside [0, 1]",
            s.episode, s.fraction
        )));
    }
    if !s.score.is_finite() {
        return Err(GateError::Calibration(format!(
            "score {i} (episode {}): score {} is not finite; calibration needs finite scores",
            s.episode, s.score
        )));
    }
    Ok(())
}
