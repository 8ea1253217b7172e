//! The kill criteria K0–K4 and their verdicts.

use schemars::JsonSchema;
use serde::{Deserialize, Serialize};

/// The kill criteria of the pre-registration.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize, JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct Kill {
    /// K0: the controls are unfair when the placebo gate beats C or D.
    #[serde(rename = "K0")]
    pub k0: KillCriterion,
    /// K1: the probe's early-window task-cluster CI must lie wholly above 0.5.
    #[serde(rename = "K1")]
    pub k1: KillCriterion,
    /// K2: B's gain must survive stratification, or B must beat C or D.
    #[serde(rename = "K2")]
    pub k2: KillCriterion,
    /// K3: B's duty cycle must not exceed 0.5.
    #[serde(rename = "K3")]
    pub k3: KillCriterion,
    /// K4: a prior-art check, entered by hand (never computed).
    #[serde(rename = "K4")]
    pub k4: KillCriterion,
}

/// A kill criterion's verdict in words.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize, JsonSchema)]
pub enum Verdict {
    /// The criterion fired: the project is killed on it.
    #[serde(rename = "TRIGGERED")]
    Triggered,
    /// The criterion was evaluated and did not fire.
    #[serde(rename = "not triggered")]
    NotTriggered,
    /// The input cannot decide the criterion.
    #[serde(rename = "not evaluated")]
    NotEvaluated,
    /// Decided by hand outside the analysis (K4).
    #[serde(rename = "manual entry")]
    ManualEntry,
}

/// Whether B's gain survives stratification (K2).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize, JsonSchema)]
pub enum Stratification {
    /// No stratum meets the discordant-pair floor for B>C or B>D.
    #[serde(rename = "not shown")]
    NotShown,
    /// Every B>C and B>D stratum meeting the floor shows a gain.
    #[serde(rename = "survives")]
    Survives,
    /// Some B>C or B>D stratum meeting the floor shows no gain.
    #[serde(rename = "does not survive")]
    DoesNotSurvive,
}

/// One kill criterion's outcome.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize, JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct KillCriterion {
    /// K2 only, when evaluated: whether the gain survives stratification.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub stratification: Option<Stratification>,
    /// Whether the criterion fired; null when not evaluated (and always for K4).
    pub triggered: Option<bool>,
    /// The verdict in words.
    pub verdict: Verdict,
    /// The evidence or the reason it was not evaluated, in words.
    pub why: String,
}

/// What each kill criterion kills on, in the order `summary.json` lists them:
/// the report's glossary and its kill table read these.
pub const KILL_DEFINITIONS: [(&str, &str); 5] = [
    (
        "K0",
        "the controls are unfair: the placebo gate, which fires at about B's rate on another \
         cell's scores and knows nothing of the episode, beats the blind (C) or the random-trigger \
         (D) control (placebo>C or placebo>D won under BH).",
    ),
    (
        "K1",
        "the probe's early-window AUROC interval (task-cluster bootstrap, 95%) does not lie \
         wholly above 0.5.",
    ),
    (
        "K2",
        "the gain survives neither stratification (B>C and B>D won by their exact tests, under \
         Holm, in every stratum that meets the discordant-pair floor) nor the blind (C) and \
         random-trigger (D) controls.",
    ),
    ("K3", "B's duty cycle exceeds 50%."),
    (
        "K4",
        "a manual prior-art check, entered by hand: never computed from the logs.",
    ),
];
