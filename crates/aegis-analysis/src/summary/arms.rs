//! Per-arm blocks: each arm's marginals, recovery, harm and cost
//! ([`ArmSummary`]), its difference from A, and B's recovery per task.

use schemars::JsonSchema;
use serde::{Deserialize, Serialize};

use super::Bounds;

/// Which interval is the headline one for an arm's marginal success rate.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize, JsonSchema)]
pub enum MarginalInterval {
    /// Clopper–Pearson, used when fewer than 5 successes or 5 failures.
    #[serde(rename = "clopper_pearson")]
    ClopperPearson,
    /// Wilson score interval otherwise.
    #[serde(rename = "wilson")]
    Wilson,
}

/// One arm's marginals, recovery on A's failing pool, harm and cost (first draw of each cell).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize, JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct ArmSummary {
    /// Clopper–Pearson 95% interval of the marginal success rate, in [0, 1]; null when n = 0.
    pub clopper_pearson: Option<Bounds>,
    /// Sum of the `compute` column over the arm's cells, in compute units; null when any cell leaves it empty.
    pub compute: Option<f64>,
    /// Marginal success rate minus A's; null for arm A itself or when either arm has no cells.
    pub diff_vs_a: Option<DiffVsA>,
    /// Cells where A succeeded and this arm failed (harm).
    pub disrupted: u64,
    /// Strong steps over all steps, in [0, 1]; null when steps/strong_steps are unknown or zero steps.
    pub duty_cycle: Option<f64>,
    /// Total gate fires over the arm's cells; null when any cell leaves `fires` empty.
    pub fires: Option<u64>,
    /// Cells whose episode was halted (SAFE's halt on a fire).
    pub halted: u64,
    /// Marginal success rate, in [0, 1]; null when n = 0.
    pub marginal: Option<f64>,
    /// Which of `wilson` and `clopper_pearson` the report shows for the marginal.
    pub marginal_interval: MarginalInterval,
    /// Cells where the arm ran.
    pub n: u64,
    /// A-failing cells where this arm also ran: the arm's RTR pool.
    pub n_a_fail_paired: u64,
    /// Recovered minus disrupted cells (may be negative).
    pub net: i64,
    /// Cells where A and this arm both succeeded.
    pub preserved: u64,
    /// Recovered over disrupted cells; null when none was disrupted.
    pub recover_disrupt: Option<f64>,
    /// A-failing cells this arm succeeded on.
    pub recovered: u64,
    /// Recovered-task rate `recovered / n_a_fail_paired`, in [0, 1]; null when the pool is empty.
    pub rtr: Option<f64>,
    /// Wilson 95% interval of the RTR, in [0, 1]; null when the pool is empty.
    pub rtr_wilson: Option<Bounds>,
    /// Cells where the arm succeeded.
    pub success: u64,
    /// Wilson 95% interval of the marginal success rate, in [0, 1]; null when n = 0.
    pub wilson: Option<Bounds>,
}

/// An arm's marginal success rate against A's (independent proportions).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize, JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct DiffVsA {
    /// This arm's marginal success rate minus A's, in [-1, 1].
    pub diff: f64,
    /// Newcombe's hybrid score 95% interval of the difference, in [-1, 1]; null when undefined.
    pub newcombe: Option<Bounds>,
}

/// B's recovery on one task's A-failing cells.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize, JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct TaskRecovery {
    /// The task's A-failing cells where B ran (≥ 1).
    pub n_a_fail: u64,
    /// Of those, cells B succeeded on.
    pub recovered: u64,
    /// `recovered / n_a_fail`, in [0, 1].
    pub rtr: f64,
    /// Task name.
    pub task: String,
    /// Wilson 95% interval of the RTR, in [0, 1]; null when undefined.
    pub wilson: Option<Bounds>,
}
