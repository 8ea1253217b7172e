//! The contrast families: the primary family under Holm (B>A as the net
//! benefit over all cells), the secondary family under BH, the paper's sign
//! test beside them, and the primary contrasts within each difficulty stratum.

use schemars::JsonSchema;
use serde::{Deserialize, Serialize};

use super::{Bounds, ContrastBudget};

/// Which exact test a contrast uses.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize, JsonSchema)]
pub enum ContrastTest {
    /// The exact one-sided sign test (the paper's B>A on A's failing pool, where A never wins).
    #[serde(rename = "binomial")]
    Binomial,
    /// The exact one-sided McNemar test on the discordant pairs.
    #[serde(rename = "mcnemar")]
    Mcnemar,
}

/// One contrast of the primary family (B>A, B>C, B>D under Holm); an untested one has null counts, p-values of 1, no `power` and a `why`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize, JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct PrimaryContrast {
    /// Cells of the contrast's pool where B succeeded and the other arm failed (for B>A: cells B recovered); null when untested.
    pub b_wins: Option<u64>,
    /// Budget parity of B against the other arm.
    pub budget: ContrastBudget,
    /// Paired-bootstrap percentile 95% interval of `diff`, in [-1, 1]; null when untested or no pairs.
    pub ci: Option<Bounds>,
    /// `(b_wins − other_wins) / n_pairs`, in [-1, 1]: the RTR difference for B>C and B>D, the success-rate difference over all cells for B>A; null when untested or no pairs.
    pub diff: Option<f64>,
    /// Mid-P companion of `p`, in [0, 1] (1 when untested).
    pub mid_p: f64,
    /// Cells of the pool where B and the other arm both ran: every cell for B>A (its net benefit), the A-failing cells for B>C and B>D (0 when untested).
    pub n_pairs: u64,
    /// `B>A`, `B>C` or `B>D`.
    pub name: String,
    /// Cells of the pool where the other arm succeeded and B failed (for B>A: cells B disrupted); null when untested.
    pub other_wins: Option<u64>,
    /// Exact one-sided p-value, in [0, 1] (1 when untested).
    pub p: f64,
    /// Holm-adjusted p-value over the family of three, in [0, 1] (1 when untested).
    pub p_holm: f64,
    /// McNemar power (Connor 1987) for the pre-registered RTR effect at one-sided α = FWER, in [0, 1] (absent when untested).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub power: Option<f64>,
    /// The exact test used.
    pub test: ContrastTest,
    /// Whether the contrast was tested (false when its arm, or B, is absent).
    pub tested: bool,
    /// Why it was not tested (present only then).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub why: Option<String>,
    /// Whether `p_holm` < FWER, the exact test alone (false when untested); the interval is reported beside it.
    pub won: bool,
}

/// One contrast of the secondary family under BH (B>helm, B>second_strong, and the fairness of the controls, placebo>C and placebo>D); only tested contrasts are listed. `b_wins` counts the first arm's wins (B's, or the placebo's).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize, JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct SecondaryContrast {
    /// A-failing cells where B succeeded and the other arm failed.
    pub b_wins: u64,
    /// Budget parity of B against the other arm.
    pub budget: ContrastBudget,
    /// Paired-bootstrap percentile 95% interval of `diff`, in [-1, 1]; null when no pairs.
    pub ci: Option<Bounds>,
    /// RTR difference `(b_wins − other_wins) / n_pairs`, in [-1, 1]; null when no pairs.
    pub diff: Option<f64>,
    /// Mid-P companion of `p`, in [0, 1].
    pub mid_p: f64,
    /// A-failing cells where B and the other arm both ran.
    pub n_pairs: u64,
    /// `B>helm`, `B>second_strong`, `placebo>C` or `placebo>D`.
    pub name: String,
    /// A-failing cells where the other arm succeeded and B failed.
    pub other_wins: u64,
    /// Exact one-sided p-value (B better), in [0, 1].
    pub p: f64,
    /// BH-adjusted p-value within the secondary family, in [0, 1].
    pub p_bh: f64,
    /// Exact one-sided p-value the other way (the other arm better), in [0, 1].
    pub p_other_greater: f64,
    /// Two-sided p-value, twice the smaller one-sided one capped at 1, in [0, 1].
    pub p_two_sided: f64,
    /// The exact test used (McNemar).
    pub test: ContrastTest,
    /// Always true: untested secondary contrasts are not listed.
    pub tested: bool,
    /// Whether `p_bh` < FDR, the exact test alone; the interval is reported beside it.
    pub won: bool,
}

/// The paper's B>A: the exact one-sided sign test of B's recoveries on A's failing pool. It is not in any family: B is A until its first fire, so A wins no cell of that pool and the test cannot fail. The primary B>A is the net benefit over all cells.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize, JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct PaperSignTest {
    /// Mid-P companion of `p`, in [0, 1]; null when untested.
    pub mid_p: Option<f64>,
    /// A-failing cells where B ran (0 when untested).
    pub n_pairs: u64,
    /// Exact one-sided sign-test p-value, in [0, 1]; null when untested.
    pub p: Option<f64>,
    /// A-failing cells where B succeeded; null when untested.
    pub recovered: Option<u64>,
    /// The test (always the sign test, `binomial`).
    pub test: ContrastTest,
    /// Whether the test ran (false when arm B is absent).
    pub tested: bool,
    /// Why it was not tested (present only then).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub why: Option<String>,
}

/// One primary contrast within a stratum; only contrasts whose arms ran are listed.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize, JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct StratumContrast {
    /// The stratum's A-failing cells where B succeeded and the other arm failed.
    pub b_wins: u64,
    /// Paired-bootstrap percentile 95% interval of `diff`, in [-1, 1]; null when no pairs or below the discordant-pair floor.
    pub ci: Option<Bounds>,
    /// RTR difference within the stratum, in [-1, 1]; null when no pairs.
    pub diff: Option<f64>,
    /// Whether the discordant pairs (b_wins + other_wins) reach the floor.
    pub floor_met: bool,
    /// Mid-P companion of `p`, in [0, 1].
    pub mid_p: f64,
    /// The stratum's A-failing cells where B and the other arm both ran.
    pub n_pairs: u64,
    /// `B>A`, `B>C` or `B>D`.
    pub name: String,
    /// The stratum's A-failing cells where the other arm succeeded and B failed.
    pub other_wins: u64,
    /// Exact one-sided p-value, in [0, 1].
    pub p: f64,
    /// The exact test used.
    pub test: ContrastTest,
    /// Always true: untested contrasts are not listed.
    pub tested: bool,
    /// The within-stratum verdict in words (below the floor / gain > 0 / no gain).
    pub verdict: String,
}

/// One difficulty stratum.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize, JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct StratumSummary {
    /// Whether every listed contrast meets the discordant-pair floor (false when none is listed).
    pub floor_met: bool,
    /// The stratum's A-failing cells.
    pub n_a_fail: u64,
    /// The stratum's cells.
    pub n_cells: u64,
    /// The primary contrasts within the stratum, in the order B>A, B>C, B>D.
    pub primary: Vec<StratumContrast>,
}
