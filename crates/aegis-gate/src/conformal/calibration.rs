//! Fitted thresholds: the [`Calibration`] (the shared table and one entry
//! per stratum, each with its source and reason), the table the gate uses for
//! a stratum, and the realised false-trigger rate on held-out steps.

use std::collections::BTreeMap;

use super::calibrator::check_score;
use super::{bin_of_fraction, CalibrationScore, ThresholdTable, SHARED};
use crate::error::{GateError, Result};

/// Where a stratum's thresholds come from.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum StratumSource {
    /// Fitted on the stratum's own scores (conditional coverage).
    Own,
    /// The shared table (marginal coverage only).
    Shared,
}

impl StratumSource {
    /// `"own"` or `"shared"`.
    pub fn as_str(self) -> &'static str {
        match self {
            StratumSource::Own => "own",
            StratumSource::Shared => "shared",
        }
    }
}

/// A stratum's table and why it was chosen.
#[derive(Clone, Debug, PartialEq)]
pub struct StratumCalibration {
    /// Own or shared.
    pub source: StratumSource,
    /// Why (always set for `Shared`).
    pub reason: String,
    /// The table the gate uses for this stratum.
    pub table: ThresholdTable,
    /// The stratum's own scores per bin (whatever the source).
    pub own_n: Vec<usize>,
}

/// The realised false-trigger rate on held-out successful steps.
#[derive(Clone, Debug, PartialEq)]
pub struct FalseTriggerRate {
    /// Held-out steps scored.
    pub steps: usize,
    /// Steps with `s ≥ upper[b]` (raw triggers, before guard and cap).
    pub triggers: usize,
    /// `triggers / steps`.
    pub rate: f64,
    /// Steps per bin.
    pub steps_by_bin: Vec<usize>,
    /// Triggers per bin.
    pub triggers_by_bin: Vec<usize>,
}

/// Fitted thresholds: the shared table and one entry per stratum.
/// Built only by [`Calibrator::calibrate`] or [`Calibration::from_json`], so
/// every stratum's table has the shared table's number of bins.
///
/// [`Calibrator::calibrate`]: super::Calibrator::calibrate
#[derive(Clone, Debug, PartialEq)]
pub struct Calibration {
    pub(super) alpha: f64,
    pub(super) q_low: f64,
    pub(super) n_min: usize,
    pub(super) shared: ThresholdTable,
    pub(super) strata: BTreeMap<String, StratumCalibration>,
    pub(super) n_scores: usize,
    pub(super) n_episodes: usize,
}

impl Calibration {
    /// Number of bins.
    pub fn bins(&self) -> usize {
        self.shared.bins()
    }

    /// α used.
    pub fn alpha(&self) -> f64 {
        self.alpha
    }

    /// q_low used.
    pub fn q_low(&self) -> f64 {
        self.q_low
    }

    /// The per-bin minimum for a stratum's own table.
    pub fn n_min(&self) -> usize {
        self.n_min
    }

    /// The table fitted on every score.
    pub fn shared(&self) -> &ThresholdTable {
        &self.shared
    }

    /// Per-stratum tables, by name.
    pub fn strata(&self) -> &BTreeMap<String, StratumCalibration> {
        &self.strata
    }

    /// Scores used.
    pub fn n_scores(&self) -> usize {
        self.n_scores
    }

    /// Distinct episodes among them.
    pub fn n_episodes(&self) -> usize {
        self.n_episodes
    }

    /// The table for a stratum (its own or the shared one), or the shared table
    /// for `None`. An unknown stratum is an error listing the known ones.
    pub fn table_for(&self, stratum: Option<&str>) -> Result<&ThresholdTable> {
        match stratum {
            None | Some(SHARED) => Ok(&self.shared),
            Some(name) => self.strata.get(name).map(|s| &s.table).ok_or_else(|| {
                let known: Vec<&str> = self.strata.keys().map(String::as_str).collect();
                GateError::Calibration(format!(
                    "no stratum {name:?} in the thresholds (known: shared{}{})",
                    if known.is_empty() { "" } else { ", " },
                    known.join(", ")
                ))
            }),
        }
    }

    /// Raw trigger rate of each held-out successful step against its stratum's
    /// table (the shared one when it has none). Never the nominal α.
    pub fn false_trigger_rate(&self, heldout: &[CalibrationScore]) -> Result<FalseTriggerRate> {
        let bins = self.shared.bins_nonzero();
        let mut steps_by_bin = vec![0; bins.get()];
        let mut triggers_by_bin = vec![0; bins.get()];
        for (i, s) in heldout.iter().enumerate() {
            check_score(i, s)?;
            let table = match s.stratum.as_deref() {
                Some(name) if self.strata.contains_key(name) => &self.strata[name].table,
                _ => &self.shared,
            };
            let b = bin_of_fraction(s.fraction, bins);
            steps_by_bin[b] += 1;
            if s.score >= table.upper[b] {
                triggers_by_bin[b] += 1;
            }
        }
        let steps: usize = steps_by_bin.iter().sum();
        let triggers: usize = triggers_by_bin.iter().sum();
        Ok(FalseTriggerRate {
            steps,
            triggers,
            rate: if steps == 0 {
                f64::NAN
            } else {
                triggers as f64 / steps as f64
            },
            steps_by_bin,
            triggers_by_bin,
        })
    }
}
