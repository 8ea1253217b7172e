//! The pre-registered analysis of design §6 over a cell table: RTR on the
//! A-failing pool, the primary family under Holm (B>A as the net benefit over
//! all cells), secondary contrasts under BH, the paper's sign test, budget parity, strata with their floors, harm accounting,
//! duty cycle, kill criteria K2–K3 (K1 needs scores: see
//! [`crate::probe_auc`]), replicate robustness and internal consistency checks.
//!
//! [`analyze`] returns a [`CellAnalysis`]: every part of [`crate::Summary`]
//! that the cell table alone decides, each as its typed struct of
//! [`crate::summary`]. One file per concept builds its part: `marginals`
//! (per-arm marginals, RTR, harm, per-task recovery), `primary` (the primary
//! family and the paired bootstrap, whose binomial tables are in `binomial`),
//! `secondary` (helm and second_strong under BH), `budget`,
//! `strata`, `kill` (K0, K2–K4), `robustness` and `consistency`.

use std::collections::BTreeMap;

use serde::{Deserialize, Serialize};

use crate::cells::{Arm, Cell, CellKey, CellTable};
use crate::error::{AnalysisError, Result};
use crate::summary::{
    ArmSummary, Budget, ConsistencyCheck, Costs, Deviation, KillCriterion, PaperSignTest,
    PrimaryContrast, Robustness, SecondaryContrast, Settings, StratumSummary, TaskRecovery,
    Verdict,
};

mod binomial;
mod budget;
mod consistency;
mod kill;
mod marginals;
mod primary;
mod robustness;
mod secondary;
mod strata;
mod timing;

pub use primary::mcnemar_power;
pub use timing::timing_budget;

/// Settings of the analysis; the defaults are the pre-registered values.
///
/// It is also the `[analysis]` table of `aegis.toml` (serde, in this field
/// order: the order is part of every recorded configuration hash). `costs` is
/// not a key of that table: a run takes its compute units from `[costs]`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct AnalysisConfig {
    /// Paired-bootstrap resamples per contrast (and per stratum). Default 10,000.
    pub boot: usize,
    /// Replicate-robustness redraws. Default 2,000.
    pub redraws: usize,
    /// Task-cluster bootstrap resamples of the AUROC intervals
    /// ([`crate::probe_auc::AurocConfig::cluster_boot`]). Default 2,000.
    pub cluster_boot: usize,
    /// Seed of every resampling stream.
    pub seed: u64,
    /// Family-wise α of the primary family (Holm). Default 0.05.
    pub fwer: f64,
    /// FDR of the secondary family (BH). Default 0.10.
    pub fdr: f64,
    /// Discordant pairs per primary contrast per stratum. Default 20.
    pub floor_discordant: u64,
    /// A-failing pairs (hard floor). Default 250.
    pub floor_a_fail: usize,
    /// Episodes per headline arm (A, B, C, D). Default 700.
    pub floor_episodes: usize,
    /// Effect size for the power note: an RTR gap of 10 percentage points.
    pub power_effect: f64,
    /// `(lo, hi)`: a contrast of B against X is budget-matched when X's strong
    /// steps over B's on the A-failing pool and over all cells both lie in
    /// `[lo, hi]`. Default
    /// (0.95, 1.05).
    pub parity_tolerance: (f64, f64),
    /// `(C_w, C_probe, C_s)` compute units per step for the cost ratio; not
    /// read from or written to `[analysis]`.
    #[serde(skip)]
    pub costs: (f64, f64, f64),
}

impl Default for AnalysisConfig {
    fn default() -> Self {
        AnalysisConfig {
            boot: 10_000,
            redraws: 2_000,
            cluster_boot: crate::probe_auc::AurocConfig::default().cluster_boot,
            seed: 0,
            fwer: 0.05,
            fdr: 0.10,
            floor_discordant: 20,
            floor_a_fail: 250,
            floor_episodes: 700,
            power_effect: 0.10,
            parity_tolerance: (0.95, 1.05),
            costs: (0.45, 0.0, 4.14),
        }
    }
}

/// The most resamples (`boot`, `cluster_boot`, `redraws`) an analysis takes:
/// a hundred times the defaults, a few megabytes per statistic.
pub const MAX_RESAMPLES: usize = 1_000_000;

impl AnalysisConfig {
    /// Checks every setting; the error names the bad value. [`analyze`]
    /// calls it first.
    pub fn validate(&self) -> Result<()> {
        let bad = |what: &str| AnalysisError::InvalidInput {
            statistic: "analysis settings",
            reason: what.to_string(),
        };
        if self.boot == 0 {
            return Err(bad("--boot must be at least 1"));
        }
        for (flag, n) in [
            ("--boot", self.boot),
            ("--cluster-boot", self.cluster_boot),
            ("--redraws", self.redraws),
        ] {
            if n > MAX_RESAMPLES {
                return Err(bad(&format!(
                    "{flag} {n}: at most {MAX_RESAMPLES} resamples (each statistic keeps one value per \
                     resample; the defaults are 10000, 2000 and 2000)"
                )));
            }
        }
        let open_unit = |v: f64| v > 0.0 && v < 1.0;
        if !open_unit(self.fwer) || !open_unit(self.fdr) {
            return Err(bad("the FWER and FDR levels must lie in (0, 1)"));
        }
        let (cw, cp, cs) = self.costs;
        if !(cw.is_finite()
            && cp.is_finite()
            && cs.is_finite()
            && cw >= 0.0
            && cp >= 0.0
            && cs > 0.0)
        {
            return Err(bad("compute units are finite, >= 0, and C_s > 0"));
        }
        if !open_unit(self.power_effect) {
            return Err(bad("the power effect must lie in (0, 1)"));
        }
        let (lo, hi) = self.parity_tolerance;
        if !(lo.is_finite() && hi.is_finite() && lo > 0.0 && lo <= 1.0 && hi >= 1.0) {
            return Err(bad(&format!(
                "the parity tolerance [{lo}, {hi}] must be finite with 0 < lo <= 1 <= hi"
            )));
        }
        Ok(())
    }

    /// The `settings` block of the summary.
    pub fn settings(&self) -> Settings {
        let (weak, probe, strong) = self.costs;
        Settings {
            boot: self.boot as u64,
            costs: Costs {
                probe,
                strong,
                weak,
            },
            fdr: self.fdr,
            floor_a_fail: self.floor_a_fail as u64,
            floor_discordant: self.floor_discordant,
            floor_episodes: self.floor_episodes as u64,
            fwer: self.fwer,
            parity_tolerance: [self.parity_tolerance.0, self.parity_tolerance.1],
            power_effect: self.power_effect,
            redraws: self.redraws as u64,
            seed: self.seed,
        }
    }
}

/// The kill criteria the cell table decides (K1 needs the step-score table:
/// see [`crate::probe_auc::auroc_summary`]).
#[derive(Clone, Debug, PartialEq)]
pub struct CellKill {
    /// K2: B's gain must survive stratification, or B must beat C or D.
    pub k2: KillCriterion,
    /// K3: B's duty cycle must not exceed 0.5.
    pub k3: KillCriterion,
    /// K4: a prior-art check, entered by hand (never computed).
    pub k4: KillCriterion,
    /// K0: the controls are unfair when the placebo beats C or D.
    pub k0: KillCriterion,
}

/// Every part of the summary that the cell table decides, as [`analyze`]
/// returns it; [`crate::Summary::assemble`] adds the rest (the probe
/// precondition and K1, the α sweep, the trajectory strip, the plan, the
/// plan's deviations and the inputs). Each field is the [`crate::Summary`]
/// field of the same name.
#[derive(Clone, Debug, PartialEq)]
pub struct CellAnalysis {
    /// Pairing units (task, seed) in the cell table.
    pub n_cells: u64,
    /// Rows of the cell table.
    pub n_rows: u64,
    /// Pairing units where A ran and failed.
    pub n_a_fail: u64,
    /// Per-arm marginals, RTR and harm, keyed by arm name.
    pub arms: BTreeMap<String, ArmSummary>,
    /// The primary family B>A, B>C, B>D under Holm, in that order.
    pub primary: Vec<PrimaryContrast>,
    /// The secondary contrasts under BH (only those whose arm ran).
    pub secondary: Vec<SecondaryContrast>,
    /// The primary contrasts within each difficulty stratum.
    pub strata: BTreeMap<String, StratumSummary>,
    /// K0, K2, K3 and K4.
    pub kill: CellKill,
    /// Budget parity.
    pub budget: Budget,
    /// The paper's B>A, the sign test on A's failing pool (beside the family).
    pub paper_sign_test: PaperSignTest,
    /// B's compute per step over always-strong's; `None` when B's duty cycle is unknown.
    pub cost_relative_to_always_strong: Option<f64>,
    /// Power and floor notes in words.
    pub power_note: Vec<String>,
    /// B's recovery per task on that task's A-failing cells.
    pub per_task: Vec<TaskRecovery>,
    /// Replicate robustness.
    pub robustness: Robustness,
    /// Cross-table identities, each checked.
    pub consistency: Vec<ConsistencyCheck>,
    /// Deviations the analysis itself records (strata computed from the table).
    pub deviations: Vec<Deviation>,
    /// Warnings about the input in words.
    pub warnings: Vec<String>,
    /// Cells where an arm has no row, keyed by arm name.
    pub missing_cells: BTreeMap<String, Vec<String>>,
    /// The settings used.
    pub settings: Settings,
}

/// One draw chosen per (cell, arm): success by pairing unit, `None` where absent.
struct Outcomes {
    keys: Vec<CellKey>,
    success: BTreeMap<Arm, Vec<Option<bool>>>,
}

impl Outcomes {
    /// The headline draw of each (cell, arm) ([`first_draw`]).
    fn first_draws(table: &CellTable) -> Outcomes {
        let keys: Vec<CellKey> = table.by_key.keys().cloned().collect();
        let mut success = BTreeMap::new();
        for arm in table.arms() {
            let v = table
                .by_key
                .values()
                .map(|arms| first_draw(arms, arm).map(|c| c.success))
                .collect();
            success.insert(arm, v);
        }
        Outcomes { keys, success }
    }

    fn get(&self, arm: Arm, i: usize) -> Option<bool> {
        self.success.get(&arm).and_then(|v| v[i])
    }

    fn has(&self, arm: Arm) -> bool {
        self.success.contains_key(&arm)
    }

    /// Cells where A ran and failed.
    fn a_fail_pool(&self) -> Vec<usize> {
        (0..self.keys.len())
            .filter(|&i| self.get(Arm::A, i) == Some(false))
            .collect()
    }
}

/// Paired counts of B against another arm on a pool.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
struct Pairs {
    n: u64,
    b_wins: u64,
    other_wins: u64,
    both: u64,
}

/// The paired counts of `b` against `other` on the cells of `pool` where
/// both ran, and those cells' outcomes `(b, other)`.
fn pairs(o: &Outcomes, pool: &[usize], b: Arm, other: Arm) -> (Pairs, Vec<(bool, bool)>) {
    let mut p = Pairs::default();
    let mut outcomes = Vec::new();
    for &i in pool {
        if let (Some(sb), Some(so)) = (o.get(b, i), o.get(other, i)) {
            p.n += 1;
            match (sb, so) {
                (true, false) => p.b_wins += 1,
                (false, true) => p.other_wins += 1,
                (true, true) => p.both += 1,
                (false, false) => {}
            }
            outcomes.push((sb, so));
        }
    }
    (p, outcomes)
}

/// The draw index the headline analysis reads on one pairing unit: the
/// lowest index that every arm present there carries, so that each arm's
/// episode is CRN-paired with the others'. `None` when the arms share no
/// index ([`check_common_draws`] refuses such a table first).
fn common_draw(m: &BTreeMap<Arm, BTreeMap<u32, Box<Cell>>>) -> Option<u32> {
    let mut sets = m.values().filter(|d| !d.is_empty());
    let first = sets.next()?;
    let rest: Vec<_> = sets.collect();
    first
        .keys()
        .copied()
        .find(|k| rest.iter().all(|d| d.contains_key(k)))
}

/// The headline episode of `arm` on one pairing unit: its draw at the
/// cell's common index ([`common_draw`]), never another arm's unpaired draw.
fn first_draw(m: &BTreeMap<Arm, BTreeMap<u32, Box<Cell>>>, arm: Arm) -> Option<&Cell> {
    let k = common_draw(m)?;
    m.get(&arm).and_then(|d| d.get(&k)).map(|c| &**c)
}

/// Refuses a table with a pairing unit whose arms share no draw index: the
/// headline would compare episodes that are not CRN-paired (for example C
/// re-rolled as draw 1 only, against A and B at draw 0).
fn check_common_draws(table: &CellTable) -> Result<()> {
    for ((task, seed), m) in &table.by_key {
        if common_draw(m).is_none() {
            let draws: Vec<String> = m
                .iter()
                .map(|(arm, d)| {
                    format!(
                        "{arm} {{{}}}",
                        d.keys().map(u32::to_string).collect::<Vec<_>>().join(", ")
                    )
                })
                .collect();
            return Err(AnalysisError::InvalidInput {
                statistic: "cell table",
                reason: format!(
                    "task {task:?} seed {seed}: the arms share no draw index ({}), so no \
                     episodes of that cell are paired; run the missing draws or drop the unpaired rows",
                    draws.join("; ")
                ),
            });
        }
    }
    Ok(())
}

/// Pairing units where `arm` ran.
fn arms_n(table: &CellTable, arm: Arm) -> u64 {
    table
        .by_key
        .values()
        .filter(|m| m.contains_key(&arm))
        .count() as u64
}

/// A number as the summary holds it: `None` for NaN and the infinities
/// (which JSON cannot write).
fn finite(v: f64) -> Option<f64> {
    v.is_finite().then_some(v)
}

/// Runs the analysis: every part of `summary.json` that the cell table
/// decides (without the `auroc` block and K1, which need the step-score
/// table, and without the run's α sweep, strip, plan and inputs; see
/// [`crate::Summary::assemble`]).
pub fn analyze(table: &CellTable, cfg: &AnalysisConfig) -> Result<CellAnalysis> {
    cfg.validate()?;
    let arms = table.arms();
    if !arms.contains(&Arm::A) {
        return Err(AnalysisError::Undefined {
            statistic: "RTR",
            reason: format!(
                "the cell table has no arm A (weak-only); arms present: {}",
                arms.iter()
                    .map(|a| a.as_str())
                    .collect::<Vec<_>>()
                    .join(", ")
            ),
        });
    }
    check_common_draws(table)?;
    let o = Outcomes::first_draws(table);
    // Each arm's budget against B, computed once for the contrasts and the budget block.
    let parities = budget::parities(table, &o, cfg);
    let pool = o.a_fail_pool();
    let mut warnings: Vec<String> = Vec::new();
    let mut deviations: Vec<Deviation> = Vec::new();
    if pool.is_empty() {
        warnings.push("no A-failing cells: RTR and every primary contrast are undefined".into());
    }
    let missing_cells = marginals::missing_cells(&o, &arms, &mut warnings);
    let arm_summaries = marginals::arms(table, &o, &arms);

    let all: Vec<usize> = (0..o.keys.len()).collect();
    let primary_tested = primary::tested(&o, &all, &pool, cfg);
    warnings.extend(primary::absent_arm_warnings(&arms));
    let primary = primary::primary(&primary_tested, &parities, cfg);

    let secondary_tested = secondary::tested(&o, &pool, cfg);
    let secondary = secondary::secondary(&secondary_tested, &parities, cfg);
    let paper_sign_test = primary::paper_sign_test(&o, &pool);
    let budget = budget::budget(&arms, &parities, cfg);

    let stratum_of = strata::assign(table, &mut deviations)?;
    let strata = strata::strata(&o, &pool, &stratum_of, cfg);
    let power_note = power_note(table, pool.len(), &strata, &primary, cfg);

    let b_duty = arm_summaries
        .get(Arm::B.as_str())
        .and_then(|b| b.duty_cycle);
    let kill = kill::kill(&arms, &primary, &secondary, &strata, b_duty, cfg);
    let per_task = marginals::per_task(&o, &pool);

    // Cost relative to always-strong.
    let (cw, cp, cs) = cfg.costs;
    let cost = b_duty.and_then(|r| finite((cw + cp + r * cs) / cs));

    let robustness = robustness::robustness(table, cfg);
    let consistency = consistency::consistency(&arm_summaries, &primary_tested, &secondary_tested)?;

    Ok(CellAnalysis {
        n_cells: o.keys.len() as u64,
        n_rows: table.rows as u64,
        n_a_fail: pool.len() as u64,
        arms: arm_summaries,
        primary,
        secondary,
        strata,
        kill,
        budget,
        paper_sign_test,
        cost_relative_to_always_strong: cost,
        power_note,
        per_task,
        robustness,
        consistency,
        deviations,
        warnings,
        missing_cells,
        settings: cfg.settings(),
    })
}

/// The floors and the power of each tested primary contrast, in words.
fn power_note(
    table: &CellTable,
    n_a_fail: usize,
    strata: &BTreeMap<String, StratumSummary>,
    primary: &[PrimaryContrast],
    cfg: &AnalysisConfig,
) -> Vec<String> {
    let mut note = Vec::new();
    if n_a_fail < cfg.floor_a_fail {
        note.push(format!(
            "UNDERPOWERED: {n_a_fail} A-failing pairs < the hard floor {}",
            cfg.floor_a_fail
        ));
    }
    for arm in [Arm::A, Arm::B, Arm::C, Arm::D] {
        let n = arms_n(table, arm) as usize;
        if n < cfg.floor_episodes {
            note.push(format!(
                "UNDERPOWERED: arm {arm} has {n} episodes < {}",
                cfg.floor_episodes
            ));
        }
    }
    for s in crate::cells::Stratum::ALL {
        let stratum = &strata[s.as_str()];
        if stratum.n_cells == 0 {
            note.push(format!("stratum {}: no cells", s.as_str()));
        } else if !stratum.floor_met {
            note.push(format!(
                "UNDERPOWERED: stratum {} misses the {}-discordant-pair floor for at least one primary contrast",
                s.as_str(),
                cfg.floor_discordant
            ));
        }
    }
    for c in primary {
        if let Some(power) = c.power {
            note.push(format!(
                "{}: McNemar power {:.2} for a {:.0} pp RTR shift at one-sided α = {} with {} pairs (Connor 1987 approximation)",
                c.name,
                power,
                cfg.power_effect * 100.0,
                cfg.fwer,
                c.n_pairs
            ));
        }
    }
    note
}

/// A kill criterion's verdict: [`Verdict::Triggered`],
/// [`Verdict::NotTriggered`], or [`Verdict::NotEvaluated`] when the input
/// cannot decide it.
pub fn verdict(triggered: Option<bool>) -> Verdict {
    match triggered {
        Some(true) => Verdict::Triggered,
        Some(false) => Verdict::NotTriggered,
        None => Verdict::NotEvaluated,
    }
}
