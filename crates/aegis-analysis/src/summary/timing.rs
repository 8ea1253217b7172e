//! Timing against budget: B, its matched controls and the placebo at every
//! calibration level α where they ran.

use std::collections::BTreeMap;

use schemars::JsonSchema;
use serde::{Deserialize, Serialize};

use super::{Bounds, ContrastBudget};

/// Timing against budget (design §3.2): does the probe's timing beat the
/// controls at the same budget, and at which budgets? One point per α at which
/// B's controls ran, each control matched to that α's B.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize, JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct TimingBudget {
    /// The always-strong arm on the headline A-failing pool, beside the curve; null when it did not run.
    pub always_strong: Option<TimingReference>,
    /// How the contrasts are tested: the headline α in its pre-registered families, the other levels as one exploratory BH family.
    pub family: String,
    /// One point per α, ascending in α.
    pub points: Vec<TimingPoint>,
    /// One sentence computed from the points: at which of B's duty cycles the interval of each timing advantage lies above 0.
    pub takeaway: String,
}

/// An arm's recovery on the headline A-failing pool and its duty cycle.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize, JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct TimingReference {
    /// The arm's strong steps over all its steps, in [0, 1]; null when a row lacks them.
    pub duty_cycle: Option<f64>,
    /// A-failing cells where the arm ran.
    pub n_a_fail: u64,
    /// The arm's recovered-task rate on those cells, in [0, 1]; null when none.
    pub rtr: Option<f64>,
}

/// B and its controls at one calibration level α.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize, JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct TimingPoint {
    /// The calibration level α, in (0, 1).
    pub alpha: f64,
    /// B's strong steps over all its steps at this α, in [0, 1]: the budget every control at this α is matched to; null when a row lacks them.
    pub b_duty_cycle: Option<f64>,
    /// The contrasts at this α: `B>C`, `B>D`, `placebo>C`, `placebo>D`, those whose arms ran.
    pub contrasts: Vec<TimingContrast>,
    /// Whether this is the headline α (its contrasts are the confirmatory ones of the primary and secondary families).
    pub headline: bool,
    /// Cells where A (headline) ran and failed: the pool of every RTR here.
    pub n_a_fail: u64,
    /// Each control's budget parity against this α's B (`C`, `D`, `placebo`; those that ran): its strong steps over B's, with the "not budget-matched" label when outside the tolerance.
    pub parity: BTreeMap<String, ContrastBudget>,
    /// Each arm's recovered-task rate on that pool (`B`, `C`, `D`, `placebo`; those that ran), in [0, 1]; null for an arm with no A-failing cell.
    pub rtr: BTreeMap<String, Option<f64>>,
}

/// One contrast at one α: the timing advantage `RTR(first) − RTR(other)`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize, JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct TimingContrast {
    /// `Holm, primary family` or `BH, secondary family` at the headline α; `BH, exploratory α sweep` elsewhere.
    pub adjustment: String,
    /// A-failing cells where the first arm succeeded and the other failed.
    pub b_wins: u64,
    /// Budget parity of the control against this α's B (for a placebo contrast: of the other arm).
    pub budget: ContrastBudget,
    /// Paired-bootstrap percentile 95% interval of `diff`, in [-1, 1]; null when no pairs.
    pub ci: Option<Bounds>,
    /// Whether the contrast is confirmatory (the headline α) rather than exploratory.
    pub confirmatory: bool,
    /// `(b_wins − other_wins) / n_pairs`: the RTR difference, the timing advantage, in [-1, 1]; null when no pairs.
    pub diff: Option<f64>,
    /// A-failing cells where both arms ran.
    pub n_pairs: u64,
    /// `B>C`, `B>D`, `placebo>C` or `placebo>D`.
    pub name: String,
    /// A-failing cells where the other arm succeeded and the first failed.
    pub other_wins: u64,
    /// Exact one-sided McNemar p-value, in [0, 1].
    pub p: f64,
    /// `p` adjusted as `adjustment` says, in [0, 1].
    pub p_adjusted: f64,
    /// Whether `p_adjusted` is below its level (FWER for Holm, FDR for BH), the exact test alone.
    pub won: bool,
}
