//! The typed, versioned shape of `summary.json`, the file `aegis analyze`
//! writes: every number of the pre-registered analysis (design §6) that the
//! report and any downstream reader uses — per-arm marginals and RTR, the
//! primary family under Holm, the secondary family under BH, the net benefit,
//! budget parity, strata with their floors, the kill criteria K1–K4, replicate
//! robustness, consistency checks, the probe precondition (AUROC), the α
//! sweep, the trajectory strip, and the plan, deviations and inputs of the run.
//!
//! The analysis builds these types directly: [`crate::analyze`] returns the
//! parts the cell table decides, and [`Summary::assemble`] joins them with
//! the run's other parts ([`RunParts`]). `serde_json::to_value(&summary)` is
//! what `summary.json` holds, and [`Summary::from_json_str`] reads it back to
//! the identical value (same keys, same nulls, same numbers). A JSON `null`
//! is an `Option` without `skip_serializing_if`; a key that is sometimes
//! absent is an `Option` with `#[serde(default, skip_serializing_if =
//! "Option::is_none")]`. Numbers that can be NaN or infinite are
//! `Option<f64>`, `None` (`null`) for those values.
//!
//! `schema_version` ([`SCHEMA_VERSION`]) is bumped on any breaking change to
//! these types (a key removed, renamed, retyped or made nullable); readers
//! check it first ([`Summary::from_json_str`]). `docs/summary.schema.json` is
//! generated from these types (schemars); do not edit it by hand.
//!
//! No field is an untyped `serde_json::Value`: every sub-object has fixed keys
//! or is a string-keyed map (`BTreeMap`) of typed values.

use std::collections::BTreeMap;

use schemars::JsonSchema;
use serde::{Deserialize, Serialize};

/// The version of the `summary.json` shape these types describe; bumped on any breaking change.
pub const SCHEMA_VERSION: u32 = 1;

/// A closed interval `[lo, hi]` (a 95% confidence or percentile interval unless stated otherwise).
pub type Bounds = [f64; 2];

/// The whole of `summary.json`: the pre-registered analysis of one rollout set.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize, JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct Summary {
    /// Version of this shape (`SCHEMA_VERSION`, now 1); a reader refuses any other.
    pub schema_version: u32,
    /// B's recovery and duty cycle at each calibration level α, ascending in α; null when the cell table has no rows at another α.
    pub alpha_sweep: Option<Vec<SweepPoint>>,
    /// Per-arm marginals, RTR and harm, keyed by arm name (`A`, `B`, `C`, `D`, `always_strong`, `helm`, `safe`, `second_strong`); only arms present in the cell table.
    pub arms: BTreeMap<String, ArmSummary>,
    /// The probe precondition: early-window AUROC and AUROC by read fraction; null when no step-score table was given.
    pub auroc: Option<Auroc>,
    /// Budget parity: each arm's strong steps against B's.
    pub budget: Budget,
    /// Cross-table identities, each checked (a failed one aborts the analysis, so every `ok` written is true).
    pub consistency: Vec<ConsistencyCheck>,
    /// B's compute per step over always-strong's, `(C_w + C_probe + ρ_B·C_s) / C_s`; null when B's duty cycle is unknown.
    pub cost_relative_to_always_strong: Option<f64>,
    /// Deviations from the pre-registered plan, in the order they were recorded.
    pub deviations: Vec<Deviation>,
    /// The input files of the run.
    pub inputs: Inputs,
    /// The kill criteria K1–K4.
    pub kill: Kill,
    /// Cells (`task/seed`) where an arm has no row, keyed by arm name; only arms missing somewhere appear.
    pub missing_cells: BTreeMap<String, Vec<String>>,
    /// Pairing units (cells) where A ran and failed: the pool of RTR and the primary family.
    pub n_a_fail: u64,
    /// Pairing units (task, seed) in the headline cell table.
    pub n_cells: u64,
    /// Rows of the headline cell table (every arm and draw).
    pub n_rows: u64,
    /// B's net benefit over A on every cell where both ran (secondary family).
    pub net_benefit: NetBenefit,
    /// B's recovery per task on that task's A-failing cells (forest plot), ordered by task name.
    pub per_task: Vec<TaskRecovery>,
    /// The pre-registration plan that was checked, if any.
    pub plan: Plan,
    /// Power and floor notes in words (UNDERPOWERED flags, McNemar power per primary contrast).
    pub power_note: Vec<String>,
    /// The primary family B>A, B>C, B>D under Holm, in that order; a contrast whose arm is absent is listed as untested.
    pub primary: Vec<PrimaryContrast>,
    /// Replicate robustness over redraws of one draw per cell.
    pub robustness: Robustness,
    /// The secondary contrasts B>helm and B>second_strong under BH (only those whose arm ran).
    pub secondary: Vec<SecondaryContrast>,
    /// The analysis settings used.
    pub settings: Settings,
    /// The primary contrasts within each difficulty stratum, keyed by stratum (`easy`, `medium`, `hard`; always all three).
    pub strata: BTreeMap<String, StratumSummary>,
    /// Episodes with per-step traces for the report's trajectory strip; null when no traces table was given.
    pub trajectory_strip: Option<TrajectoryStrip>,
    /// Warnings about the input in words (missing arms, no A-failing cells, …).
    pub warnings: Vec<String>,
}

/// The parts of a [`Summary`] that the cell table alone cannot fill, for
/// [`Summary::assemble`].
#[derive(Clone, Debug, PartialEq)]
pub struct RunParts {
    /// The probe precondition ([`crate::probe_auc::auroc_summary`]); `None` without a step-score table.
    pub auroc: Option<Auroc>,
    /// K1, from the step-score table (not evaluated without one).
    pub k1: KillCriterion,
    /// The α sweep ([`crate::sweep::alpha_sweep`]); `None` without rows at another α.
    pub alpha_sweep: Option<Vec<SweepPoint>>,
    /// The trajectory strip ([`crate::traces::strip`]); `None` without a traces table.
    pub trajectory_strip: Option<TrajectoryStrip>,
    /// The pre-registration plan that was checked.
    pub plan: Plan,
    /// Deviations recorded outside the cell analysis (the plan's own and the
    /// plan check's), listed after the analysis's own.
    pub deviations: Vec<Deviation>,
    /// The input files of the run.
    pub inputs: Inputs,
}

impl Summary {
    /// The whole summary from the cell analysis ([`crate::analyze`]) and the
    /// parts of the run it cannot fill, at [`SCHEMA_VERSION`].
    pub fn assemble(cells: crate::analysis::CellAnalysis, run: RunParts) -> Summary {
        let mut deviations = cells.deviations;
        deviations.extend(run.deviations);
        Summary {
            schema_version: SCHEMA_VERSION,
            alpha_sweep: run.alpha_sweep,
            arms: cells.arms,
            auroc: run.auroc,
            budget: cells.budget,
            consistency: cells.consistency,
            cost_relative_to_always_strong: cells.cost_relative_to_always_strong,
            deviations,
            inputs: run.inputs,
            kill: Kill {
                k1: run.k1,
                k2: cells.kill.k2,
                k3: cells.kill.k3,
                k4: cells.kill.k4,
            },
            missing_cells: cells.missing_cells,
            n_a_fail: cells.n_a_fail,
            n_cells: cells.n_cells,
            n_rows: cells.n_rows,
            net_benefit: cells.net_benefit,
            per_task: cells.per_task,
            plan: run.plan,
            power_note: cells.power_note,
            primary: cells.primary,
            robustness: cells.robustness,
            secondary: cells.secondary,
            settings: cells.settings,
            strata: cells.strata,
            trajectory_strip: run.trajectory_strip,
            warnings: cells.warnings,
        }
    }

    /// Parses `summary.json`: checks `schema_version` first (a missing or
    /// different version is an error naming the found and expected
    /// versions), then deserialises the whole file.
    pub fn from_json_str(text: &str) -> Result<Summary, serde_json::Error> {
        use serde::de::Error as _;
        let value: serde_json::Value = serde_json::from_str(text)?;
        let Some(object) = value.as_object() else {
            return Err(serde_json::Error::custom(format!(
                "summary.json must be a JSON object with schema_version {SCHEMA_VERSION}, found a non-object value"
            )));
        };
        match object.get("schema_version") {
            None => {
                return Err(serde_json::Error::custom(format!(
                    "summary.json has no schema_version; expected schema_version {SCHEMA_VERSION} \
                     (the file predates versioning or is not a summary)"
                )))
            }
            Some(found) if found.as_u64() != Some(u64::from(SCHEMA_VERSION)) => {
                return Err(serde_json::Error::custom(format!(
                    "summary.json has schema_version {found}; this build reads schema_version {SCHEMA_VERSION}"
                )))
            }
            Some(_) => {}
        }
        // Parsed again from the text so that errors carry a line and column.
        serde_json::from_str(text)
    }

    /// The JSON Schema (draft 2020-12) of `summary.json`, generated from these
    /// types; `docs/summary.schema.json` is this value, pretty-printed.
    pub fn json_schema() -> serde_json::Value {
        serde_json::to_value(schemars::schema_for!(Summary)).expect("a schema serialises")
    }
}

/// Which exact test a contrast uses.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize, JsonSchema)]
pub enum ContrastTest {
    /// The exact one-sided sign test (B>A on A's failing pool, where A never wins).
    #[serde(rename = "binomial")]
    Binomial,
    /// The exact one-sided McNemar test on the discordant pairs.
    #[serde(rename = "mcnemar")]
    Mcnemar,
}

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

/// The top-level budget-parity block.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize, JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct Budget {
    /// Each arm other than B against B, keyed by arm name; empty when B is absent.
    pub arms: BTreeMap<String, ArmBudget>,
    /// How the sums are taken, in words.
    pub basis: String,
    /// `[lo, hi]`: budget-matched when the A-failing strong-step ratio lies inside, 0 < lo ≤ 1 ≤ hi.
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
    /// Whether `ratio_a_fail` lies within the tolerance.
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
    /// Whether `ratio_a_fail` lies within the tolerance.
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

/// One internal-consistency identity.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize, JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct ConsistencyCheck {
    /// The identity checked, in words.
    pub check: String,
    /// Whether it held.
    pub ok: bool,
}

/// Where a deviation was recorded, when not by the analysis itself.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize, JsonSchema)]
pub enum DeviationSource {
    /// A `[[deviations]]` table of the frozen plan.
    #[serde(rename = "plan")]
    Plan,
}

/// One deviation from the pre-registered plan.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize, JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct Deviation {
    /// Its effect on the analysis, in words.
    pub effect: String,
    /// `plan` for deviations recorded in the plan's `[[deviations]]`; absent for those the analysis records.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub source: Option<DeviationSource>,
    /// What deviated, in words.
    pub what: String,
    /// Why, in words.
    pub why: String,
}

/// The input files of the run, as given on the command line.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize, JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct Inputs {
    /// Path of the cell table.
    pub cells: String,
    /// Path of the step-score table; null when none was given.
    pub scores: Option<String>,
}

/// The kill criteria of the pre-registration.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize, JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct Kill {
    /// K1: the probe's early-window DeLong CI must lie wholly above 0.5.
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

/// B's net benefit over A: recovered against disrupted cells over every cell where both ran (exact one-sided McNemar, in the BH family).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize, JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct NetBenefit {
    /// Cells where A succeeded and B failed; null when untested.
    pub disrupted: Option<u64>,
    /// Mid-P companion of `p`, in [0, 1]; null when untested.
    pub mid_p: Option<f64>,
    /// Cells where A and B both ran (0 when untested).
    pub n_cells: u64,
    /// Exact one-sided p-value, in [0, 1]; null when untested.
    pub p: Option<f64>,
    /// BH-adjusted p-value within the secondary family, in [0, 1]; null when untested.
    pub p_bh: Option<f64>,
    /// Cells where A failed and B succeeded; null when untested.
    pub recovered: Option<u64>,
    /// The test (always McNemar).
    pub test: ContrastTest,
    /// Whether the test ran (false when arm B is absent).
    pub tested: bool,
    /// Why it was not tested (present only then).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub why: Option<String>,
    /// Whether `p_bh` is below the FDR level (false when untested).
    pub won: bool,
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

/// How the plan's hash compared with the one recorded when it was frozen.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize, JsonSchema)]
pub enum PlanStatus {
    /// `aegis analyze` ran without `--plan`.
    #[serde(rename = "no plan given")]
    NoPlanGiven,
    /// No recorded hash was found (neither `--plan-sha256` nor `plan.sha256`).
    #[serde(rename = "not recorded")]
    NotRecorded,
    /// The plan's SHA-256 equals the recorded one.
    #[serde(rename = "matches")]
    Matches,
    /// The plan changed since it was frozen, accepted with `--accept-plan-change`.
    #[serde(rename = "changed (accepted)")]
    ChangedAccepted,
}

/// The pre-registration plan the analysis was checked against.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize, JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct Plan {
    /// Path of the plan file; null without `--plan`.
    pub path: Option<String>,
    /// SHA-256 of the plan file, 64 lowercase hex digits; null without `--plan`.
    pub sha256: Option<String>,
    /// How the hash compared with the recorded one.
    pub status: PlanStatus,
}

/// One contrast of the primary family (B>A, B>C, B>D under Holm); an untested one has null counts, p-values of 1, no `power` and a `why`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize, JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct PrimaryContrast {
    /// A-failing cells where B succeeded and the other arm failed; null when untested.
    pub b_wins: Option<u64>,
    /// Budget parity of B against the other arm.
    pub budget: ContrastBudget,
    /// Paired-bootstrap percentile 95% interval of `diff`, in [-1, 1]; null when untested or no pairs.
    pub ci: Option<Bounds>,
    /// RTR difference `(b_wins − other_wins) / n_pairs`, in [-1, 1]; null when untested or no pairs.
    pub diff: Option<f64>,
    /// Mid-P companion of `p`, in [0, 1] (1 when untested).
    pub mid_p: f64,
    /// A-failing cells where B and the other arm both ran (0 when untested).
    pub n_pairs: u64,
    /// `B>A`, `B>C` or `B>D`.
    pub name: String,
    /// A-failing cells where the other arm succeeded and B failed (0 for B>A); null when untested.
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
    /// Whether `p_holm` < FWER and the interval lies above 0 (false when untested).
    pub won: bool,
}

/// One contrast of the secondary family (B>helm, B>second_strong under BH); only tested contrasts are listed.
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
    /// `B>helm` or `B>second_strong`.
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
    /// Whether `p_bh` < FDR and the interval lies above 0.
    pub won: bool,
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

/// Replicate robustness: redrawn when some cell carries several draws, otherwise a note that there was nothing to redraw.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize, JsonSchema)]
#[serde(untagged)]
pub enum Robustness {
    /// Cells carry replicate draws: the primary gaps over redraws.
    Redrawn(RobustnessRedrawn),
    /// No cell carries more than one draw: nothing was redrawn.
    NoReplicates(RobustnessNoReplicates),
}

/// The primary gaps over redraws of one draw index per cell.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize, JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct RobustnessRedrawn {
    /// Distribution of each primary gap over the redraws, keyed by contrast (`B>A`, `B>C`, `B>D`; those with a non-empty pool).
    pub contrasts: BTreeMap<String, RobustContrast>,
    /// What was redrawn independently per arm (cells whose draws do not line up); null when every cell lines up.
    pub note: Option<String>,
    /// How draws are paired across arms, in words.
    pub pairing: String,
    /// Redraws configured.
    pub redraws: u64,
    /// Cells whose arms carry different draw indices (redrawn independently per arm).
    pub unaligned_cells: u64,
}

/// The robustness block when no cell carries replicate draws.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize, JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct RobustnessNoReplicates {
    /// Always 0: nothing was redrawn.
    pub redraws: u64,
    /// Cells whose arms carry different draw indices.
    pub unaligned_cells: u64,
    /// Why nothing was redrawn, in words.
    pub why: String,
}

/// One primary gap (RTR difference on the redrawn A-failing pool) over the redraws.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize, JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct RobustContrast {
    /// A 20-bin histogram of the gaps, for the report's figure.
    pub histogram: Histogram,
    /// The 2.5% and 97.5% quantiles of the gap, in [-1, 1].
    pub interval: Bounds,
    /// The median gap, in [-1, 1].
    pub median: f64,
    /// The smallest gap, in [-1, 1].
    pub min: f64,
    /// Redraws with a non-empty pool (those the distribution is over).
    pub redraws: u64,
    /// Share of redraws with a positive gap, in [0, 1].
    pub share_positive: f64,
}

/// Equal-width bins starting at `lo`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize, JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct Histogram {
    /// Redraws per bin (20 bins; the last includes the maximum).
    pub counts: Vec<u64>,
    /// Left edge of the first bin (the smallest gap).
    pub lo: f64,
    /// Bin width, > 0 (1 when every gap is equal).
    pub width: f64,
}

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

/// B's recovery and duty cycle at one calibration level α.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize, JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct SweepPoint {
    /// The calibration level α, in (0, 1).
    pub alpha: f64,
    /// B's strong steps over all steps at this α, in [0, 1]; null when a row lacks steps/strong_steps or there are no steps.
    pub duty_cycle: Option<f64>,
    /// B episodes at this α.
    pub episodes: u64,
    /// Whether this is the headline α (the headline table's own B).
    pub headline: bool,
    /// Of those, episodes on a cell where A (headline) failed.
    pub n_a_fail: u64,
    /// Of those, episodes B succeeded on.
    pub recovered: u64,
    /// `recovered / n_a_fail`, in [0, 1]; null when no A-failing episode.
    pub rtr: Option<f64>,
    /// Wilson 95% interval of the RTR, in [0, 1]; null when no A-failing episode.
    pub rtr_wilson: Option<Bounds>,
}

/// The report's trajectory strip.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize, JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct TrajectoryStrip {
    /// Up to 12 chosen episodes: A/B pairs where B recovered, then B misses, then clean B successes.
    pub episodes: Vec<StripEpisode>,
    /// Distinct (task, seed, arm) episodes in the traces table.
    pub episodes_with_traces: u64,
}

/// One episode's per-step trace; `step`, `score` and `strong` are parallel arrays in step order.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize, JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct StripEpisode {
    /// Arm name (`A` or `B`).
    pub arm: String,
    /// Step indices at which the gate fired (weak → strong), ascending.
    pub fire: Vec<u64>,
    /// The signal at each step; null for a fault (non-finite score).
    pub score: Vec<Option<f64>>,
    /// Seed.
    pub seed: i64,
    /// Step index `t` of each traced step, ascending.
    pub step: Vec<u64>,
    /// 1 where the strong policy produced the step's action, else 0.
    pub strong: Vec<u8>,
    /// Whether the episode succeeded (its first draw in the cell table); null when the cell table has no such episode.
    pub success: Option<bool>,
    /// Task.
    pub task: String,
}
