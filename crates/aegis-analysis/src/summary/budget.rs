//! Budget parity: each arm's strong steps against B's, top-level and per
//! contrast.

use std::collections::BTreeMap;

use schemars::JsonSchema;
use serde::{Deserialize, Serialize};

use super::Bounds;

/// The top-level budget-parity block.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize, JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct Budget {
    /// Each arm other than B against B, keyed by arm name; empty when B is absent.
    pub arms: BTreeMap<String, ArmBudget>,
    /// How the sums are taken, in words.
    pub basis: String,
    /// `[lo, hi]`: budget-matched when the strong-step ratios on the A-failing pool and over all cells both lie inside, 0 < lo ≤ 1 ≤ hi.
    pub tolerance: Bounds,
}

/// One arm's strong-step budget against B's.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize, JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct ArmBudget {
    /// Sums over the A-failing cells where the arm and B both ran.
    pub a_fail: BudgetSums,
    /// Sums over every cell where the arm and B both ran.
    pub all: BudgetSums,
    /// Whether `ratio_a_fail` and `ratio_all` both lie within the tolerance.
    pub matched: bool,
    /// Why the arm cannot match B's strong steps by design (A, helm, safe, always_strong); null otherwise.
    pub note: Option<String>,
    /// The arm's strong steps over B's on the A-failing pool; null when B spent none or a sum is unknown.
    pub ratio_a_fail: Option<f64>,
    /// The arm's strong steps over B's on all cells; null when B spent none or a sum is unknown.
    pub ratio_all: Option<f64>,
}

/// Strong-step sums of an arm beside B's over a set of cells (first draw of each); a sum is null when any cell leaves its column empty.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize, JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct BudgetSums {
    /// B's strong steps over these cells; null when unknown.
    pub b_strong_steps: Option<u64>,
    /// Cells where both the arm and B ran.
    pub n_cells: u64,
    /// Strong steps of the arm's plan over these cells; null when unknown or no cells.
    pub planned_strong_steps: Option<u64>,
    /// `strong_steps / b_strong_steps`; null when B spent none or a sum is unknown.
    pub ratio: Option<f64>,
    /// The arm's strong steps over these cells; null when unknown.
    pub strong_steps: Option<u64>,
    /// Planned strong steps that did not run, by cause.
    pub unspent: Unspent,
}

/// Planned strong steps not run, by why the episode ended; each null when unknown or no cells.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize, JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct Unspent {
    /// Not run because the episode ended by a terminal failure.
    pub failure: Option<u64>,
    /// Not run because the episode was cut by the horizon T.
    pub horizon: Option<u64>,
    /// Not run because the episode ended by success.
    pub success: Option<u64>,
}

/// The `budget` entry of one contrast of B against another arm.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize, JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct ContrastBudget {
    /// Whether `ratio_a_fail` and `ratio_all` both lie within the tolerance.
    pub matched: bool,
    /// Why the arm cannot match B's strong steps by design; null otherwise.
    pub note: Option<String>,
    /// The other arm's strong steps over B's on the A-failing pool; null when B spent none or a sum is unknown.
    pub ratio_a_fail: Option<f64>,
    /// The other arm's strong steps over B's on all cells; null when B spent none or a sum is unknown.
    pub ratio_all: Option<f64>,
    /// `[lo, hi]` parity tolerance, 0 < lo ≤ 1 ≤ hi.
    pub tolerance: Bounds,
}
