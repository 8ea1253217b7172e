//! The analysis settings used and the compute costs per step.

use schemars::JsonSchema;
use serde::{Deserialize, Serialize};

use super::Bounds;

/// The analysis settings used (the pre-registered defaults unless the plan or command line set them).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize, JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct Settings {
    /// Paired-bootstrap resamples per contrast and stratum, ≥ 1.
    pub boot: u64,
    /// Compute units per step for the cost ratio.
    pub costs: Costs,
    /// FDR level of the secondary family (BH), in (0, 1).
    pub fdr: f64,
    /// Hard floor of A-failing pairs.
    pub floor_a_fail: u64,
    /// Discordant pairs per primary contrast per stratum.
    pub floor_discordant: u64,
    /// Episodes per headline arm (A, B, C, D).
    pub floor_episodes: u64,
    /// Family-wise α of the primary family (Holm), in (0, 1).
    pub fwer: f64,
    /// `[lo, hi]` budget-parity tolerance, 0 < lo ≤ 1 ≤ hi.
    pub parity_tolerance: Bounds,
    /// RTR effect for the power note, in (0, 1) (0.10 = 10 percentage points).
    pub power_effect: f64,
    /// Replicate-robustness redraws.
    pub redraws: u64,
    /// Seed of every resampling stream.
    pub seed: u64,
}

/// Compute units per step of each component.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize, JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct Costs {
    /// C_probe: one probe read, ≥ 0.
    pub probe: f64,
    /// C_s: one strong-policy step, > 0.
    pub strong: f64,
    /// C_w: one weak-policy step, ≥ 0.
    pub weak: f64,
}
