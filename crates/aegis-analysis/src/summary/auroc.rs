//! The probe precondition block: early-window AUROC and AUROC by read
//! fraction, for the primary signal and every other signal.

use std::collections::BTreeMap;

use schemars::JsonSchema;
use serde::{Deserialize, Serialize};

use super::Bounds;

/// The probe precondition block: the primary signal's curves at the top level, every signal under `signals`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize, JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct Auroc {
    /// The primary signal's AUROC at each read fraction 0.1, 0.2, …, 1.0 (empty when the signal has no rows).
    pub by_fraction: Vec<FractionAuroc>,
    /// The primary signal's early-window AUROC; null when the step-score table has no rows of that signal.
    pub early_window: Option<EarlyWindow>,
    /// The early window: steps with `t ≤ early_window_fraction · T`, in [0, 1] (default 0.30).
    pub early_window_fraction: f64,
    /// The primary signal, the one K1 reads (`probe`).
    pub signal: String,
    /// Every signal of the step-score table, keyed by signal name (`probe`, `chunk_delta`, …).
    pub signals: BTreeMap<String, SignalAuroc>,
}

/// One signal's precondition curves.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize, JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct SignalAuroc {
    /// AUROC at each read fraction 0.1, 0.2, …, 1.0.
    pub by_fraction: Vec<FractionAuroc>,
    /// Early-window AUROC with its DeLong and task-cluster intervals.
    pub early_window: EarlyWindow,
    /// Present (true) on fused signals other than the primary one: exploratory, outside the pre-registration.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub exploratory: Option<bool>,
}

/// The early-window AUROC of one signal; when it is undefined (one class only) `auroc`, `delong_ci` and `cluster_ci` are null, `why` says why and the DeLong-only keys are absent.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize, JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct EarlyWindow {
    /// AUROC of the mean early-window score for failure (ties ½), in [0, 1]; null when undefined.
    pub auroc: Option<f64>,
    /// Task-cluster bootstrap percentile 95% interval, in [0, 1]; null when undefined or fewer than two tasks.
    pub cluster_ci: Option<Bounds>,
    /// Cluster resamples skipped for holding one class only (absent when the AUROC is undefined).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub cluster_resamples_skipped: Option<u64>,
    /// DeLong normal 95% interval clipped to [0, 1]; null when undefined.
    pub delong_ci: Option<Bounds>,
    /// DeLong variance of the AUROC, ≥ 0 (absent when the AUROC is undefined).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub delong_variance: Option<f64>,
    /// Episodes with at least one step in the window.
    pub n_episodes: u64,
    /// Of those, episodes that failed (label 1).
    pub n_failed: u64,
    /// Distinct tasks among the signal's episodes (absent when the AUROC is undefined).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub n_tasks: Option<u64>,
    /// Empirical ROC curve as `[fpr, tpr]` points from (0, 0) to (1, 1), one per distinct threshold (absent when undefined).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub roc: Option<Vec<[f64; 2]>>,
    /// Why the AUROC is undefined (present only then).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub why: Option<String>,
}

/// The AUROC of one signal reading the steps up to one fraction `t/T` of the episode.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize, JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct FractionAuroc {
    /// AUROC at this read fraction, in [0, 1]; null when undefined.
    pub auroc: Option<f64>,
    /// Task-cluster bootstrap percentile 95% interval, in [0, 1]; null when undefined or fewer than two tasks.
    pub cluster_ci: Option<Bounds>,
    /// The read fraction `t/T`, in (0, 1].
    pub fraction: f64,
    /// Episodes with at least one step read (absent when the AUROC is undefined).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub n_episodes: Option<u64>,
    /// Why the AUROC is undefined (present only then).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub why: Option<String>,
}
