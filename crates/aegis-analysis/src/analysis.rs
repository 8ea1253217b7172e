//! The pre-registered analysis of design §6 over a cell table: RTR on the
//! A-failing pool, the primary family under Holm, secondary contrasts under BH,
//! the net benefit, budget parity, strata with their floors, harm accounting,
//! duty cycle, kill criteria K2–K3 (K1 needs scores: see
//! [`crate::probe_auc`]), replicate robustness and internal consistency checks.

use std::collections::BTreeMap;

use serde_json::{json, Value};

use crate::cells::{Arm, Cell, CellKey, CellTable, Stratum};
use crate::error::{AnalysisError, Result};
use crate::resample::{percentile_interval, quantile_sorted, stream};
use crate::stats::{
    benjamini_hochberg, clopper_pearson, holm, mcnemar_greater, newcombe_difference, wilson,
};

/// Settings of the analysis; the defaults are the pre-registered values.
#[derive(Clone, Debug, PartialEq)]
pub struct AnalysisConfig {
    /// Paired-bootstrap resamples per contrast (and per stratum). Default 10,000.
    pub boot: usize,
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
    /// Replicate-robustness redraws. Default 2,000.
    pub redraws: usize,
    /// Effect size for the power note: an RTR gap of 10 percentage points.
    pub power_effect: f64,
    /// `(C_w, C_probe, C_s)` compute units per step for the cost ratio.
    pub costs: (f64, f64, f64),
    /// `(lo, hi)`: a contrast of B against X is budget-matched when X's strong
    /// steps over B's on the A-failing pool lie in `[lo, hi]`. Default
    /// (0.95, 1.05).
    pub parity_tolerance: (f64, f64),
}

impl Default for AnalysisConfig {
    fn default() -> Self {
        AnalysisConfig {
            boot: 10_000,
            seed: 0,
            fwer: 0.05,
            fdr: 0.10,
            floor_discordant: 20,
            floor_a_fail: 250,
            floor_episodes: 700,
            redraws: 2_000,
            power_effect: 0.10,
            costs: (0.45, 0.0, 4.14),
            parity_tolerance: (0.95, 1.05),
        }
    }
}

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
}

/// One draw chosen per (cell, arm): success by pairing unit, `None` where absent.
struct Outcomes {
    keys: Vec<CellKey>,
    success: BTreeMap<Arm, Vec<Option<bool>>>,
}

impl Outcomes {
    fn get(&self, arm: Arm, i: usize) -> Option<bool> {
        self.success.get(&arm).and_then(|v| v[i])
    }

    /// Cells where A ran and failed.
    fn a_fail_pool(&self) -> Vec<usize> {
        (0..self.keys.len())
            .filter(|&i| self.get(Arm::A, i) == Some(false))
            .collect()
    }
}

fn primary_outcomes(table: &CellTable) -> Outcomes {
    let keys: Vec<CellKey> = table.by_key.keys().cloned().collect();
    let mut success = BTreeMap::new();
    for arm in table.arms() {
        let v = table
            .by_key
            .values()
            .map(|arms| {
                arms.get(&arm)
                    .and_then(|draws| draws.values().next())
                    .map(|c| c.success)
            })
            .collect();
        success.insert(arm, v);
    }
    Outcomes { keys, success }
}

/// Paired counts of B against another arm on a pool.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
struct Pairs {
    n: u64,
    b_wins: u64,
    other_wins: u64,
    both: u64,
}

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

/// The net benefit of B over A on all cells where both ran.
#[derive(Clone, Copy, Debug, PartialEq)]
struct NetBenefit {
    n: u64,
    /// A failed and B succeeded.
    recovered: u64,
    /// A succeeded and B failed.
    disrupted: u64,
    p: f64,
    mid_p: f64,
}

/// "B helps more cells than it harms": the exact one-sided McNemar test of
/// B-recovered against B-disrupted cells over every cell where A and B ran
/// (not only A's failing pool, on which B>A cannot fail). `None` without B.
fn net_benefit(o: &Outcomes) -> Option<NetBenefit> {
    if !o.success.contains_key(&Arm::B) {
        return None;
    }
    let (mut n, mut recovered, mut disrupted) = (0u64, 0u64, 0u64);
    for i in 0..o.keys.len() {
        if let (Some(a), Some(b)) = (o.get(Arm::A, i), o.get(Arm::B, i)) {
            n += 1;
            recovered += (!a && b) as u64;
            disrupted += (a && !b) as u64;
        }
    }
    let tail = mcnemar_greater(recovered, disrupted);
    Some(NetBenefit {
        n,
        recovered,
        disrupted,
        p: tail.p,
        mid_p: tail.mid_p,
    })
}

/// Percentile CI of the paired RTR difference, resampling whole cells.
///
/// A resample of `n` cells with replacement only matters through how many of
/// them are B-wins (+1), other-wins (−1) or ties (0), and those counts are
/// multinomial. Each resample therefore draws `k₊ ~ Binomial(n, n₊/n)` and
/// `k₋ ~ Binomial(n − k₊, n₋/(n − n₊))` — exactly the law of the `n`-draw
/// resample, in two draws instead of `n`.
fn bootstrap_diff(
    paired: &[(bool, bool)],
    resamples: usize,
    seed: u64,
    purpose: &str,
) -> Option<[f64; 2]> {
    let mut diffs = bootstrap_draws(paired, resamples, seed, purpose)?;
    Some(percentile_interval(&mut diffs))
}

/// The resampled RTR differences of [`bootstrap_diff`].
fn bootstrap_draws(
    paired: &[(bool, bool)],
    resamples: usize,
    seed: u64,
    purpose: &str,
) -> Option<Vec<f64>> {
    if paired.is_empty() {
        return None;
    }
    let n = paired.len();
    let plus = paired.iter().filter(|(b, o)| *b && !*o).count();
    let minus = paired.iter().filter(|(b, o)| !*b && *o).count();
    let p_plus = plus as f64 / n as f64;
    let q = if n == plus {
        0.0
    } else {
        minus as f64 / (n - plus) as f64
    };
    // Inverse-CDF tables of Binomial(n, p₊) and of Binomial(m, q) for every
    // m = n − k₊ that can occur: two uniform draws and two binary searches per
    // resample, where a general binomial sampler would do more work each time.
    // The second tables are built on first use: k₊ stays within a few
    // standard deviations of its mean, so only a few dozen are ever needed.
    let first = BinomialTable::new(n, p_plus);
    let mut second: Vec<Option<BinomialTable>> = (0..=n).map(|_| None).collect();
    let mut s = stream(seed, purpose);
    let diffs = (0..resamples)
        .map(|_| {
            let k_plus = first.sample(s.next_open01());
            let m = n - k_plus;
            let table = second[m].get_or_insert_with(|| BinomialTable::new(m, q));
            let k_minus = table.sample(s.next_open01());
            (k_plus as f64 - k_minus as f64) / n as f64
        })
        .collect();
    Some(diffs)
}

/// The CDF of a binomial distribution, for sampling by inversion, with a
/// guide table (Chen and Asau 1974): `guide[j]` is the smallest `k` with
/// `CDF(k) ≥ j/G`, so a draw starts its scan there and takes about one step
/// instead of a binary search. The result is the same `k` either way.
struct BinomialTable {
    cdf: Vec<f64>,
    guide: Vec<u32>,
}

impl BinomialTable {
    /// Probabilities computed from the mode outward by the pmf ratio
    /// recurrence, then normalised, so large `m` cannot underflow them.
    fn new(m: usize, p: f64) -> BinomialTable {
        let cdf = if p <= 0.0 || m == 0 {
            vec![1.0]
        } else if p >= 1.0 {
            let mut cdf = vec![0.0; m + 1];
            cdf[m] = 1.0;
            cdf
        } else {
            let mode = (((m + 1) as f64 * p).floor() as usize).min(m);
            let ratio = p / (1.0 - p);
            let mut pmf = vec![0.0f64; m + 1];
            pmf[mode] = 1.0;
            for k in mode..m {
                pmf[k + 1] = pmf[k] * (m - k) as f64 / (k + 1) as f64 * ratio;
            }
            for k in (0..mode).rev() {
                pmf[k] = pmf[k + 1] * (k + 1) as f64 / (m - k) as f64 / ratio;
            }
            let total: f64 = pmf.iter().sum();
            let mut acc = 0.0;
            pmf.iter()
                .map(|v| {
                    acc += v / total;
                    acc
                })
                .collect()
        };
        let slots = cdf.len();
        let mut guide = Vec::with_capacity(slots);
        let mut k = 0;
        for j in 0..slots {
            let u = j as f64 / slots as f64;
            while k + 1 < slots && cdf[k] < u {
                k += 1;
            }
            guide.push(k as u32);
        }
        BinomialTable { cdf, guide }
    }

    /// The smallest k with CDF(k) ≥ u, for u in (0, 1) (the last k if
    /// rounding left CDF(m) below u).
    fn sample(&self, u: f64) -> usize {
        let slots = self.cdf.len();
        // guide[j] ≤ the answer for every u ≥ j/slots; the backward scan
        // covers a product u·slots that rounded up to the next integer.
        let mut k = self.guide[((u * slots as f64) as usize).min(slots - 1)] as usize;
        while k + 1 < slots && self.cdf[k] < u {
            k += 1;
        }
        while k > 0 && self.cdf[k - 1] >= u {
            k -= 1;
        }
        k
    }
}

fn interval_json(i: Option<[f64; 2]>) -> Value {
    i.map_or(Value::Null, |[lo, hi]| json!([lo, hi]))
}

/// McNemar power (one-sided normal approximation, Connor 1987) for an RTR gap
/// `delta` with `n` pairs and discordant proportion `psi`.
pub fn mcnemar_power(n: u64, psi: f64, delta: f64, alpha: f64) -> f64 {
    use statrs::distribution::{ContinuousCDF, Normal};
    let normal = Normal::standard();
    let psi = psi.max(delta); // at least |δ| of the pairs must be discordant
    let z = normal.inverse_cdf(1.0 - alpha);
    let num = delta * (n as f64).sqrt() - z * psi.sqrt();
    let den = (psi - delta * delta).sqrt();
    if den <= 0.0 {
        return if num > 0.0 { 1.0 } else { 0.0 };
    }
    normal.cdf(num / den)
}

struct Contrast {
    name: String,
    other: Arm,
    test: &'static str,
    pairs: Pairs,
    p: f64,
    mid_p: f64,
    diff: f64,
    ci: Option<[f64; 2]>,
}

fn contrast(
    o: &Outcomes,
    pool: &[usize],
    other: Arm,
    cfg: &AnalysisConfig,
    tag: &str,
) -> Option<Contrast> {
    if !o.success.contains_key(&other) || !o.success.contains_key(&Arm::B) {
        return None;
    }
    let (mut p, paired) = pairs(o, pool, Arm::B, other);
    let test = if other == Arm::A {
        "binomial"
    } else {
        "mcnemar"
    };
    if other == Arm::A {
        // On A's own failing pool A never wins: the sign test on B's recoveries.
        debug_assert_eq!(p.other_wins, 0);
        p.other_wins = 0;
    }
    let tail = mcnemar_greater(p.b_wins, p.other_wins);
    let diff = if p.n == 0 {
        f64::NAN
    } else {
        (p.b_wins as f64 - p.other_wins as f64) / p.n as f64
    };
    Some(Contrast {
        name: format!("B>{}", other.as_str()),
        other,
        test,
        pairs: p,
        p: tail.p,
        mid_p: tail.mid_p,
        diff,
        ci: bootstrap_diff(
            &paired,
            cfg.boot,
            cfg.seed,
            &format!("{tag}/B>{}", other.as_str()),
        ),
    })
}

fn num_or_null(v: f64) -> Value {
    if v.is_finite() {
        json!(v)
    } else {
        Value::Null
    }
}

fn contrast_json(c: &Contrast) -> Value {
    json!({
        "name": c.name,
        "test": c.test,
        "tested": true,
        "b_wins": c.pairs.b_wins,
        "other_wins": c.pairs.other_wins,
        "n_pairs": c.pairs.n,
        "p": c.p,
        "mid_p": c.mid_p,
        "diff": num_or_null(c.diff),
        "ci": interval_json(c.ci),
    })
}

/// The first draw of `arm` on one pairing unit, as the headline analysis uses.
fn first_draw(m: &BTreeMap<Arm, BTreeMap<u32, Box<Cell>>>, arm: Arm) -> Option<&Cell> {
    m.get(&arm).and_then(|d| d.values().next()).map(|c| &**c)
}

/// Adds `v` to a sum that stays known only while every term is.
fn add_known(sum: &mut Option<u64>, v: Option<u64>) {
    *sum = sum.zip(v).map(|(a, b)| a + b);
}

/// An arm's strong steps beside B's over the cells where both ran (first draw
/// of each), with its planned and unspent steps. A sum is `None` when any of
/// its cells leaves the column empty.
#[derive(Clone, Copy, Debug, PartialEq)]
struct BudgetSums {
    n: u64,
    strong: Option<u64>,
    b_strong: Option<u64>,
    planned: Option<u64>,
    /// Unspent by cause: ended by success, by a terminal failure, cut by T.
    unspent: [Option<u64>; 3],
}

impl BudgetSums {
    fn over(table: &CellTable, o: &Outcomes, arm: Arm, a_fail_only: bool) -> BudgetSums {
        let mut acc = BudgetSums {
            n: 0,
            strong: Some(0),
            b_strong: Some(0),
            planned: Some(0),
            unspent: [Some(0); 3],
        };
        for (i, m) in table.by_key.values().enumerate() {
            if a_fail_only && o.get(Arm::A, i) != Some(false) {
                continue;
            }
            let (Some(x), Some(b)) = (first_draw(m, arm), first_draw(m, Arm::B)) else {
                continue;
            };
            acc.n += 1;
            add_known(&mut acc.strong, x.strong_steps);
            add_known(&mut acc.b_strong, b.strong_steps);
            add_known(&mut acc.planned, x.planned_strong_steps);
            for (sum, v) in acc.unspent.iter_mut().zip([
                x.unspent_success,
                x.unspent_failure,
                x.unspent_horizon,
            ]) {
                add_known(sum, v);
            }
        }
        if acc.n == 0 {
            // Nothing to sum: no cell where both ran.
            acc.planned = None;
            acc.unspent = [None; 3];
        }
        acc
    }

    /// X's strong steps over B's; `None` when B spent nothing or a sum is unknown.
    fn ratio(&self) -> Option<f64> {
        match (self.strong, self.b_strong) {
            (Some(x), Some(b)) if b > 0 => Some(x as f64 / b as f64),
            _ => None,
        }
    }

    fn json(&self) -> Value {
        json!({
            "n_cells": self.n,
            "strong_steps": self.strong,
            "b_strong_steps": self.b_strong,
            "ratio": self.ratio(),
            "planned_strong_steps": self.planned,
            "unspent": {
                "success": self.unspent[0],
                "failure": self.unspent[1],
                "horizon": self.unspent[2],
            },
        })
    }
}

/// Budget parity of B against `other` (design §4): the strong-step ratios on
/// the A-failing pool and on all cells, the tolerance, and whether the
/// A-failing ratio lies inside it.
struct Budget {
    a_fail: BudgetSums,
    all: BudgetSums,
    tolerance: (f64, f64),
    other: Arm,
}

impl Budget {
    fn new(table: &CellTable, o: &Outcomes, other: Arm, cfg: &AnalysisConfig) -> Budget {
        Budget {
            a_fail: BudgetSums::over(table, o, other, true),
            all: BudgetSums::over(table, o, other, false),
            tolerance: cfg.parity_tolerance,
            other,
        }
    }

    fn matched(&self) -> bool {
        let (lo, hi) = self.tolerance;
        self.a_fail.ratio().is_some_and(|r| lo <= r && r <= hi)
    }

    /// Why an arm cannot match B's strong steps, where that is by design.
    fn note(&self) -> Value {
        match self.other {
            Arm::A => json!("weak-only floor"),
            Arm::Helm => json!("no strong steps: HELM replans with the weak policy"),
            Arm::Safe => json!("no strong steps: SAFE halts on a fire"),
            Arm::AlwaysStrong => json!("strong throughout: the ceiling"),
            _ => Value::Null,
        }
    }

    /// The `budget` entry of a contrast.
    fn contrast_json(&self) -> Value {
        json!({
            "ratio_a_fail": self.a_fail.ratio(),
            "ratio_all": self.all.ratio(),
            "tolerance": [self.tolerance.0, self.tolerance.1],
            "matched": self.matched(),
            "note": self.note(),
        })
    }

    /// The arm's entry of the top-level `budget` block.
    fn arm_json(&self) -> Value {
        json!({
            "a_fail": self.a_fail.json(),
            "all": self.all.json(),
            "ratio_a_fail": self.a_fail.ratio(),
            "ratio_all": self.all.ratio(),
            "matched": self.matched(),
            "note": self.note(),
        })
    }
}

/// Assigns each pairing unit a stratum: from the table's `stratum` column, or
/// (recorded as a deviation) from terciles of A's per-task success.
fn strata(table: &CellTable, deviations: &mut Vec<Value>) -> Result<Vec<Option<Stratum>>> {
    let mut from_column = Vec::with_capacity(table.by_key.len());
    let mut any = false;
    let mut missing = false;
    for (key, arms) in &table.by_key {
        let mut found: Option<(Stratum, &str)> = None;
        for cell in arms.values().flat_map(|d| d.values()) {
            match (cell.stratum, found) {
                (Some(s), None) => found = Some((s, &cell.origin)),
                (Some(s), Some((f, origin))) if s != f => {
                    return Err(AnalysisError::InvalidInput {
                        statistic: "cell table",
                        reason: format!(
                            "{}: task {:?} seed {} is stratum {} here but {} at {origin}",
                            cell.origin,
                            key.0,
                            key.1,
                            s.as_str(),
                            f.as_str()
                        ),
                    })
                }
                _ => {}
            }
        }
        any |= found.is_some();
        missing |= found.is_none();
        from_column.push(found.map(|(s, _)| s));
    }
    if any && !missing {
        return Ok(from_column);
    }
    if any && missing {
        return Err(AnalysisError::InvalidInput {
            statistic: "cell table",
            reason: "the stratum column is filled for some cells and empty for others".into(),
        });
    }
    // Terciles of A's per-task success: top third easy, bottom third hard.
    let mut per_task: BTreeMap<&str, (u64, u64)> = BTreeMap::new();
    for ((task, _), arms) in &table.by_key {
        if let Some(c) = arms.get(&Arm::A).and_then(|d| d.values().next()) {
            let e = per_task.entry(task.as_str()).or_default();
            e.0 += c.success as u64;
            e.1 += 1;
        }
    }
    let mut tasks: Vec<(&str, f64)> = per_task
        .iter()
        .map(|(t, (s, n))| (*t, *s as f64 / *n as f64))
        .collect();
    tasks.sort_by(|a, b| b.1.total_cmp(&a.1).then(a.0.cmp(b.0)));
    let third = (tasks.len() as f64 / 3.0).round() as usize;
    let assign: BTreeMap<&str, Stratum> = tasks
        .iter()
        .enumerate()
        .map(|(rank, (t, _))| {
            let s = if rank < third {
                Stratum::Easy
            } else if rank >= tasks.len() - third {
                Stratum::Hard
            } else {
                Stratum::Medium
            };
            (*t, s)
        })
        .collect();
    deviations.push(json!({
        "what": "difficulty strata computed from this table's arm A (terciles of per-task success), not frozen from a pilot",
        "why": "the cell table has no stratum column",
        "effect": "strata are estimated from the same episodes they stratify",
    }));
    Ok(table
        .by_key
        .keys()
        .map(|(t, _)| assign.get(t.as_str()).copied())
        .collect())
}

/// Runs the analysis and returns `summary.json`'s value (without the `auroc`
/// block and K1, which need the step-score table; the caller merges them).
pub fn analyze(table: &CellTable, cfg: &AnalysisConfig) -> Result<Value> {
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
    let o = primary_outcomes(table);
    // Each arm's budget against B, computed once for the contrasts and the budget block.
    let budgets: BTreeMap<Arm, Budget> = Arm::ALL
        .into_iter()
        .filter(|a| *a != Arm::B)
        .map(|a| (a, Budget::new(table, &o, a, cfg)))
        .collect();
    let pool = o.a_fail_pool();
    let mut warnings: Vec<String> = Vec::new();
    let mut deviations: Vec<Value> = Vec::new();
    let n_a_fail = pool.len();
    if n_a_fail == 0 {
        warnings.push("no A-failing cells: RTR and every primary contrast are undefined".into());
    }
    // Arms missing for some cells.
    let mut missing = serde_json::Map::new();
    for &arm in &arms {
        let absent: Vec<String> = (0..o.keys.len())
            .filter(|&i| o.get(arm, i).is_none())
            .map(|i| format!("{}/{}", o.keys[i].0, o.keys[i].1))
            .collect();
        if !absent.is_empty() {
            warnings.push(format!(
                "arm {arm} is missing for {} of {} cells (first: {})",
                absent.len(),
                o.keys.len(),
                absent[..absent.len().min(5)].join(", ")
            ));
            missing.insert(arm.as_str().into(), json!(absent));
        }
    }

    // Per-arm marginals, RTR and harm.
    let mut arms_json = serde_json::Map::new();
    let mut duty: BTreeMap<Arm, Option<f64>> = BTreeMap::new();
    for &arm in &arms {
        let primary_cells: Vec<_> = table
            .by_key
            .values()
            .filter_map(|m| m.get(&arm).and_then(|d| d.values().next()))
            .collect();
        let n = primary_cells.len() as u64;
        let success = primary_cells.iter().filter(|c| c.success).count() as u64;
        let (mut recovered, mut preserved, mut disrupted) = (0u64, 0u64, 0u64);
        let mut pool_n = 0u64;
        for i in 0..o.keys.len() {
            match (o.get(Arm::A, i), o.get(arm, i)) {
                (Some(false), Some(x)) => {
                    pool_n += 1;
                    recovered += x as u64;
                }
                (Some(true), Some(true)) => preserved += 1,
                (Some(true), Some(false)) => disrupted += 1,
                _ => {}
            }
        }
        let steps: Option<u64> = primary_cells.iter().map(|c| c.steps).sum();
        let strong: Option<u64> = primary_cells.iter().map(|c| c.strong_steps).sum();
        let rho = match (steps, strong) {
            (Some(s), Some(k)) if s > 0 => Some(k as f64 / s as f64),
            _ => None,
        };
        duty.insert(arm, rho);
        let fires: Option<u64> = primary_cells.iter().map(|c| c.fires).sum();
        let small = success.min(n - success) < 5;
        let a_n = arms_n(table, Arm::A);
        let a_s = arms_success(table, Arm::A);
        arms_json.insert(
            arm.as_str().into(),
            json!({
                "n": n,
                "success": success,
                "marginal": if n == 0 { Value::Null } else { json!(success as f64 / n as f64) },
                "wilson": wilson(success, n).map_or(Value::Null, |i| json!([i.lo, i.hi])),
                "clopper_pearson": clopper_pearson(success, n).map_or(Value::Null, |i| json!([i.lo, i.hi])),
                "marginal_interval": if small { "clopper_pearson" } else { "wilson" },
                "diff_vs_a": if arm == Arm::A || n == 0 || a_n == 0 { Value::Null } else { json!({
                    "diff": success as f64 / n as f64 - a_s as f64 / a_n as f64,
                    "newcombe": newcombe_difference(success, n, a_s, a_n).map(|i| json!([i.lo, i.hi])),
                })},
                "n_a_fail_paired": pool_n,
                "recovered": recovered,
                "rtr": if pool_n == 0 { Value::Null } else { json!(recovered as f64 / pool_n as f64) },
                "rtr_wilson": wilson(recovered, pool_n).map_or(Value::Null, |i| json!([i.lo, i.hi])),
                "preserved": preserved,
                "disrupted": disrupted,
                "recover_disrupt": if disrupted == 0 { Value::Null } else { json!(recovered as f64 / disrupted as f64) },
                "net": recovered as i64 - disrupted as i64,
                "duty_cycle": rho.map_or(Value::Null, |r| json!(r)),
                "fires": fires,
                "halted": primary_cells.iter().filter(|c| c.halted).count(),
                "compute": primary_cells.iter().map(|c| c.compute).sum::<Option<f64>>(),
            }),
        );
    }

    // Primary family: B > A, B > C, B > D under Holm.
    let primary: Vec<Contrast> = [Arm::A, Arm::C, Arm::D]
        .into_iter()
        .filter_map(|other| contrast(&o, &pool, other, cfg, "pooled"))
        .collect();
    for needed in [Arm::B, Arm::C, Arm::D] {
        if !arms.contains(&needed) {
            warnings.push(format!(
                "arm {needed} is absent: its primary contrast is not tested"
            ));
        }
    }
    // Holm runs over the pre-registered family of exactly three; an untested
    // contrast (its arm is absent) enters with p = 1, so the family never shrinks.
    let untested: Vec<Arm> = [Arm::A, Arm::C, Arm::D]
        .into_iter()
        .filter(|other| !primary.iter().any(|c| c.other == *other))
        .collect();
    let mut family_p: Vec<f64> = primary.iter().map(|c| c.p).collect();
    family_p.extend(untested.iter().map(|_| 1.0));
    let p_holm = holm(&family_p);
    let mut won: BTreeMap<Arm, bool> = BTreeMap::new();
    let mut primary_json: Vec<Value> = primary
        .iter()
        .zip(&p_holm)
        .map(|(c, ph)| {
            let w = *ph < cfg.fwer && c.ci.is_some_and(|[lo, _]| lo > 0.0);
            won.insert(c.other, w);
            let mut v = contrast_json(c);
            v["p_holm"] = json!(ph);
            v["won"] = json!(w);
            v["budget"] = budgets[&c.other].contrast_json();
            v["power"] = json!(mcnemar_power(
                c.pairs.n,
                if c.pairs.n == 0 {
                    0.0
                } else {
                    (c.pairs.b_wins + c.pairs.other_wins) as f64 / c.pairs.n as f64
                },
                cfg.power_effect,
                cfg.fwer,
            ));
            v
        })
        .collect();
    for other in &untested {
        primary_json.push(json!({
            "name": format!("B>{}", other.as_str()),
            "test": if *other == Arm::A { "binomial" } else { "mcnemar" },
            "tested": false,
            "why": format!("arm {other} (or B) is absent from the cell table"),
            "b_wins": Value::Null, "other_wins": Value::Null, "n_pairs": 0,
            "p": 1.0, "mid_p": 1.0, "p_holm": 1.0, "diff": Value::Null, "ci": Value::Null, "won": false,
            "budget": budgets[other].contrast_json(),
        }));
    }
    // Report order: B>A, B>C, B>D.
    primary_json.sort_by_key(|c| ["B>A", "B>C", "B>D"].iter().position(|n| c["name"] == *n));

    // Secondary family under BH: B vs helm, B vs second_strong (where those
    // arms ran) and the net benefit of B over A on all cells (where B ran).
    let secondary: Vec<Contrast> = [Arm::Helm, Arm::SecondStrong]
        .into_iter()
        .filter_map(|other| contrast(&o, &pool, other, cfg, "pooled"))
        .collect();
    let net = net_benefit(&o);
    let mut family_bh: Vec<f64> = secondary.iter().map(|c| c.p).collect();
    family_bh.extend(net.map(|n| n.p));
    let p_bh = benjamini_hochberg(&family_bh);
    let net_benefit_json = match net {
        Some(n) => {
            let pb = p_bh[secondary.len()];
            json!({
                "tested": true,
                "test": "mcnemar",
                "n_cells": n.n,
                "recovered": n.recovered,
                "disrupted": n.disrupted,
                "p": n.p,
                "mid_p": n.mid_p,
                "p_bh": pb,
                "won": pb < cfg.fdr,
            })
        }
        None => json!({
            "tested": false,
            "why": "arm B is absent from the cell table",
            "test": "mcnemar",
            "n_cells": 0,
            "recovered": Value::Null,
            "disrupted": Value::Null,
            "p": Value::Null,
            "mid_p": Value::Null,
            "p_bh": Value::Null,
            "won": false,
        }),
    };
    let secondary_json: Vec<Value> = secondary
        .iter()
        .zip(&p_bh)
        .map(|(c, pb)| {
            let mut v = contrast_json(c);
            v["p_bh"] = json!(pb);
            // B is not expected to beat the stronger references: report how
            // surprising the observed split is in either direction too.
            let reverse = mcnemar_greater(c.pairs.other_wins, c.pairs.b_wins).p;
            v["p_other_greater"] = json!(reverse);
            v["p_two_sided"] = json!((2.0 * c.p.min(reverse)).min(1.0));
            v["won"] = json!(*pb < cfg.fdr && c.ci.is_some_and(|[lo, _]| lo > 0.0));
            v["budget"] = budgets[&c.other].contrast_json();
            v
        })
        .collect();
    let budget_json = {
        let mut per_arm = serde_json::Map::new();
        if arms.contains(&Arm::B) {
            for &arm in arms.iter().filter(|a| **a != Arm::B) {
                per_arm.insert(arm.as_str().into(), budgets[&arm].arm_json());
            }
        }
        json!({
            "tolerance": [cfg.parity_tolerance.0, cfg.parity_tolerance.1],
            "basis": "strong steps of each arm over B's, summed over the cells where both ran (first draw of each), on the A-failing pool and on all cells",
            "arms": per_arm,
        })
    };

    // Strata.
    let stratum_of = strata(table, &mut deviations)?;
    let mut strata_json = serde_json::Map::new();
    let mut survives: Vec<(Stratum, Arm, bool)> = Vec::new();
    let mut any_stratum_met = false;
    for s in Stratum::ALL {
        let spool: Vec<usize> = pool
            .iter()
            .copied()
            .filter(|&i| stratum_of[i] == Some(s))
            .collect();
        let contrasts: Vec<Contrast> = [Arm::A, Arm::C, Arm::D]
            .into_iter()
            .filter_map(|other| contrast(&o, &spool, other, cfg, s.as_str()))
            .collect();
        let mut floor_met_all = !contrasts.is_empty();
        let list: Vec<Value> = contrasts
            .iter()
            .map(|c| {
                let discordant = c.pairs.b_wins + c.pairs.other_wins;
                let met = discordant >= cfg.floor_discordant;
                floor_met_all &= met;
                // K2's stratification rule, on B>C and B>D only (B>A gains
                // on A's failing pool by construction): every one of them
                // that meets the floor in a stratum must show a gain there.
                if met && matches!(c.other, Arm::C | Arm::D) {
                    any_stratum_met = true;
                    survives.push((s, c.other, c.diff > 0.0));
                }
                let mut v = contrast_json(c);
                v["floor_met"] = json!(met);
                if !met {
                    // Below the floor only exact / mid-P are reported (design §5.2).
                    v["ci"] = Value::Null;
                }
                v["verdict"] = json!(if !met {
                    "below the discordant-pair floor: exact / mid-P only, not a within-stratum confirmation"
                } else if c.diff > 0.0 {
                    "gain > 0 within the stratum"
                } else {
                    "no gain within the stratum"
                });
                v
            })
            .collect();
        let n_cells = stratum_of.iter().filter(|x| **x == Some(s)).count();
        strata_json.insert(
            s.as_str().into(),
            json!({
                "n_cells": n_cells,
                "n_a_fail": spool.len(),
                "primary": list,
                "floor_met": floor_met_all,
            }),
        );
    }

    // Floors and power note.
    let mut power_note = Vec::new();
    if n_a_fail < cfg.floor_a_fail {
        power_note.push(format!(
            "UNDERPOWERED: {n_a_fail} A-failing pairs < the hard floor {}",
            cfg.floor_a_fail
        ));
    }
    for arm in [Arm::A, Arm::B, Arm::C, Arm::D] {
        let n = arms_n(table, arm) as usize;
        if n < cfg.floor_episodes {
            power_note.push(format!(
                "UNDERPOWERED: arm {arm} has {n} episodes < {}",
                cfg.floor_episodes
            ));
        }
    }
    for s in Stratum::ALL {
        if strata_json[s.as_str()]["n_cells"] == 0 {
            power_note.push(format!("stratum {}: no cells", s.as_str()));
        } else if strata_json[s.as_str()]["floor_met"] == false {
            power_note.push(format!(
                "UNDERPOWERED: stratum {} misses the {}-discordant-pair floor for at least one primary contrast",
                s.as_str(),
                cfg.floor_discordant
            ));
        }
    }

    for c in &primary_json {
        if let Some(power) = c["power"].as_f64() {
            power_note.push(format!(
                "{}: McNemar power {:.2} for a {:.0} pp RTR shift at one-sided α = {} with {} pairs (Connor 1987 approximation)",
                c["name"].as_str().unwrap_or("?"),
                power,
                cfg.power_effect * 100.0,
                cfg.fwer,
                c["n_pairs"]
            ));
        }
    }

    // Kill criteria K2, K3 (K1 needs scores).
    let beats_c = won.get(&Arm::C).copied().unwrap_or(false);
    let beats_d = won.get(&Arm::D).copied().unwrap_or(false);
    // Survival is shown only when some B>C or B>D stratum meets the floor.
    let stratified = any_stratum_met && survives.iter().all(|(_, _, gain)| *gain);
    let k2 = !stratified && !beats_c && !beats_d;
    let b_duty = duty.get(&Arm::B).copied().flatten();
    let stratification = if !any_stratum_met {
        format!(
            "not shown, UNDERPOWERED: no stratum meets the {}-discordant-pair floor for B>C or B>D",
            cfg.floor_discordant
        )
    } else {
        let listed: Vec<String> = survives
            .iter()
            .map(|(st, arm, gain)| {
                format!(
                    "B>{arm} {}: {}",
                    st.as_str(),
                    if *gain { "gain" } else { "no gain" }
                )
            })
            .collect();
        format!(
            "{} (B>C and B>D where they meet the floor: {})",
            if stratified {
                "survives"
            } else {
                "does not survive"
            },
            listed.join(", ")
        )
    };
    let kill = json!({
        "K2": if arms.contains(&Arm::B) && arms.contains(&Arm::C) && arms.contains(&Arm::D) {
            json!({
                "triggered": k2,
                "verdict": verdict(Some(k2)),
                "stratification": if !any_stratum_met { "not shown" } else if stratified { "survives" } else { "does not survive" },
                "why": format!(
                    "gain across strata: {stratification}; B>C won: {beats_c}, B>D won: {beats_d} \
                     (kill when the gain survives none of the three)"
                ),
            })
        } else {
            json!({"triggered": Value::Null, "verdict": verdict(None), "why": "needs arms B, C and D in the cell table"})
        },
        "K3": match b_duty {
            Some(r) => json!({"triggered": r > 0.5, "verdict": verdict(Some(r > 0.5)), "why": format!("B's duty cycle is {r:.4} (kill above 0.5)")}),
            None => json!({"triggered": Value::Null, "verdict": verdict(None), "why": "the cell table has no steps/strong_steps for arm B"}),
        },
        "K4": {"triggered": Value::Null, "verdict": "manual entry", "why": "manual entry: a prior-art check, not computable from logs"},
    });

    // Per task: B's recovered-task rate on that task's A-failing cells (forest plot).
    let mut per_task: BTreeMap<&str, (u64, u64)> = BTreeMap::new();
    for &i in &pool {
        if let Some(b) = o.get(Arm::B, i) {
            let e = per_task.entry(o.keys[i].0.as_str()).or_default();
            e.0 += b as u64;
            e.1 += 1;
        }
    }
    let per_task_json: Vec<Value> = per_task
        .iter()
        .map(|(task, (rec, n))| {
            json!({
                "task": task,
                "n_a_fail": n,
                "recovered": rec,
                "rtr": *rec as f64 / *n as f64,
                "wilson": wilson(*rec, *n).map(|i| json!([i.lo, i.hi])),
            })
        })
        .collect();

    // Cost relative to always-strong.
    let (cw, cp, cs) = cfg.costs;
    let cost = b_duty.map(|r| (cw + cp + r * cs) / cs);

    // Robustness over replicate draws.
    let robustness = if table.has_replicates() {
        robustness(table, cfg)?
    } else {
        json!({
            "redraws": 0,
            "unaligned_cells": aligned_cells(table).iter().filter(|a| !**a).count(),
            "why": "no cell carries more than one draw",
        })
    };

    // Consistency across the tables.
    let consistency = consistency(&arms_json, &primary, &secondary)?;

    Ok(json!({
        "n_cells": o.keys.len(),
        "n_rows": table.rows,
        "n_a_fail": n_a_fail,
        "arms": arms_json,
        "primary": primary_json,
        "secondary": secondary_json,
        "strata": strata_json,
        "kill": kill,
        "budget": budget_json,
        "net_benefit": net_benefit_json,
        "cost_relative_to_always_strong": cost,
        "power_note": power_note,
        "per_task": per_task_json,
        "robustness": robustness,
        "consistency": consistency,
        "deviations": deviations,
        "warnings": warnings,
        "missing_cells": missing,
        "settings": {
            "boot": cfg.boot, "seed": cfg.seed, "fwer": cfg.fwer, "fdr": cfg.fdr,
            "floor_discordant": cfg.floor_discordant, "floor_a_fail": cfg.floor_a_fail,
            "floor_episodes": cfg.floor_episodes, "redraws": cfg.redraws,
            "power_effect": cfg.power_effect,
            "costs": {"weak": cw, "probe": cp, "strong": cs},
            "parity_tolerance": [cfg.parity_tolerance.0, cfg.parity_tolerance.1],
        },
    }))
}

/// A kill criterion's verdict in words: `TRIGGERED`, `not triggered`, or
/// `not evaluated` when the input cannot decide it.
pub fn verdict(triggered: Option<bool>) -> &'static str {
    match triggered {
        Some(true) => "TRIGGERED",
        Some(false) => "not triggered",
        None => "not evaluated",
    }
}

fn arms_n(table: &CellTable, arm: Arm) -> u64 {
    table
        .by_key
        .values()
        .filter(|m| m.contains_key(&arm))
        .count() as u64
}

fn arms_success(table: &CellTable, arm: Arm) -> u64 {
    table
        .by_key
        .values()
        .filter_map(|m| m.get(&arm).and_then(|d| d.values().next()))
        .filter(|c| c.success)
        .count() as u64
}

/// The arms a robustness redraw picks draws of.
const ROBUST_ARMS: [Arm; 4] = [Arm::A, Arm::B, Arm::C, Arm::D];

/// Per pairing unit: whether the arms of [`ROBUST_ARMS`] that ran on it carry
/// the same set of draw indices ("line up"), so that one draw index picked for
/// the cell names a CRN-paired episode of every arm.
fn aligned_cells(table: &CellTable) -> Vec<bool> {
    table
        .by_key
        .values()
        .map(|m| {
            let mut sets = ROBUST_ARMS
                .iter()
                .filter_map(|a| m.get(a))
                .filter(|d| !d.is_empty());
            match sets.next() {
                None => true,
                Some(first) => sets.all(|d| d.keys().eq(first.keys())),
            }
        })
        .collect()
}

/// The draw choices of one redraw that every arm of a cell shares.
struct SharedPicks {
    /// One bit per cell: set picks the second of two draws (aligned cells only
    /// read it; one-draw cells ignore it).
    word: Vec<u64>,
    /// Aligned cells with more than two draws: the number of draws.
    many: Vec<u32>,
    /// This redraw's position among the draws of each cell of `many`.
    pick: Vec<u32>,
}

impl SharedPicks {
    fn new(words: usize, many: Vec<u32>) -> SharedPicks {
        let pick = vec![0; many.len()];
        SharedPicks {
            word: vec![0; words],
            many,
            pick,
        }
    }

    fn redraw(&mut self, s: &mut aegis_streams::Stream) {
        for w in &mut self.word {
            *w = rand_core::RngCore::next_u64(s);
        }
        for (p, &m) in self.pick.iter_mut().zip(&self.many) {
            *p = s.next_below_u32(m);
        }
    }
}

/// One arm's draws over the pairing units, as bit planes of 64 cells a word:
/// a redraw picks every two-draw cell's draw with one random bit, so a redraw
/// of 700 cells costs eleven random words and a few word operations instead of
/// a branch per cell. The bit comes from the word shared by every arm of the
/// cell ([`SharedPicks`]) where the cell's draws line up, and from a word of
/// this arm's own where they do not.
struct DrawPlanes {
    /// Bit set where the arm ran on the cell.
    present: Vec<u64>,
    /// Success of draw 0 (of the only draw, for one-draw cells).
    first: Vec<u64>,
    /// Success of draw 1 (equal to `first` for one-draw cells).
    second: Vec<u64>,
    /// Two-draw cells whose draws do not line up: picked independently.
    own: Vec<u64>,
    /// Aligned cells with more than two draws: (cell, index into the shared
    /// picks, the draws' successes).
    many_shared: Vec<(usize, usize, Vec<bool>)>,
    /// Unaligned cells with more than two draws: (cell, the draws' successes).
    many_own: Vec<(usize, Vec<bool>)>,
}

impl DrawPlanes {
    /// `shared_index[i]` is cell `i`'s position in the shared many-draw picks.
    fn new(
        table: &CellTable,
        arm: Arm,
        aligned: &[bool],
        shared_index: &[Option<usize>],
    ) -> DrawPlanes {
        let words = table.by_key.len().div_ceil(64);
        let mut planes = DrawPlanes {
            present: vec![0; words],
            first: vec![0; words],
            second: vec![0; words],
            own: vec![0; words],
            many_shared: Vec::new(),
            many_own: Vec::new(),
        };
        for (i, m) in table.by_key.values().enumerate() {
            let Some(draws) = m.get(&arm).filter(|d| !d.is_empty()) else {
                continue;
            };
            let (w, bit) = (i / 64, 1u64 << (i % 64));
            planes.present[w] |= bit;
            let s: Vec<bool> = draws.values().map(|c| c.success).collect();
            match (s.len(), aligned[i]) {
                (1 | 2, _) => {
                    if s[0] {
                        planes.first[w] |= bit;
                    }
                    if s[s.len() - 1] {
                        planes.second[w] |= bit;
                    }
                    if s.len() == 2 && !aligned[i] {
                        planes.own[w] |= bit;
                    }
                }
                (_, true) => planes.many_shared.push((
                    i,
                    shared_index[i].expect("an aligned many-draw cell has a shared pick"),
                    s,
                )),
                (_, false) => planes.many_own.push((i, s)),
            }
        }
        planes
    }

    /// Successes of one redraw (bits outside `present` are 0).
    fn redraw(&self, s: &mut aegis_streams::Stream, shared: &SharedPicks, out: &mut [u64]) {
        for (w, o) in out.iter_mut().enumerate() {
            let mut r = shared.word[w];
            if self.own[w] != 0 {
                r = (r & !self.own[w]) | (rand_core::RngCore::next_u64(s) & self.own[w]);
            }
            *o = (r & self.second[w]) | (!r & self.first[w]);
        }
        let mut set = |i: usize, ok: bool| {
            let (w, bit) = (i / 64, 1u64 << (i % 64));
            if ok {
                out[w] |= bit;
            } else {
                out[w] &= !bit;
            }
        };
        for (i, k, d) in &self.many_shared {
            set(*i, d[shared.pick[*k] as usize]);
        }
        for (i, d) in &self.many_own {
            set(*i, d[s.next_below_u32(d.len() as u32) as usize]);
        }
    }
}

/// Redraws one available draw index per cell, shared by every arm of the cell
/// where their draws line up (so the CRN pairing holds), independently per arm
/// where they do not, and rebuilds the primary gaps: A's draw fixes the
/// A-failing pool, then B's and the other arm's draws on it.
fn robustness(table: &CellTable, cfg: &AnalysisConfig) -> Result<Value> {
    let arms = table.arms();
    let aligned = aligned_cells(table);
    let unaligned = aligned.iter().filter(|a| !**a).count();
    // Aligned cells with more than two draws share one drawn position.
    let mut many = Vec::new();
    let shared_index: Vec<Option<usize>> = table
        .by_key
        .values()
        .zip(&aligned)
        .map(|(m, &al)| {
            let n = ROBUST_ARMS
                .iter()
                .filter_map(|a| m.get(a))
                .map(|d| d.len())
                .max()
                .unwrap_or(0);
            (al && n > 2).then(|| {
                many.push(n as u32);
                many.len() - 1
            })
        })
        .collect();
    let planes = |arm| DrawPlanes::new(table, arm, &aligned, &shared_index);
    let a = planes(Arm::A);
    let b = planes(Arm::B);
    let others: Vec<(Arm, DrawPlanes)> = [Arm::A, Arm::C, Arm::D]
        .into_iter()
        .filter(|arm| arms.contains(arm) && arms.contains(&Arm::B))
        .map(|arm| (arm, planes(arm)))
        .collect();
    let words = a.present.len();
    let mut shared = SharedPicks::new(words, many);
    let mut s = stream(cfg.seed, "robustness");
    let mut gaps: BTreeMap<Arm, Vec<f64>> = BTreeMap::new();
    let (mut a_won, mut pool, mut b_won, mut o_won) = (
        vec![0u64; words],
        vec![0u64; words],
        vec![0u64; words],
        vec![0u64; words],
    );
    for _ in 0..cfg.redraws {
        shared.redraw(&mut s);
        a.redraw(&mut s, &shared, &mut a_won);
        for w in 0..words {
            // The A-failing pool, restricted to cells where B ran.
            pool[w] = a.present[w] & !a_won[w] & b.present[w];
        }
        // One draw of B per cell per redraw, shared by every contrast.
        b.redraw(&mut s, &shared, &mut b_won);
        for (other, planes) in &others {
            let (mut n, mut net) = (0i64, 0i64);
            if *other == Arm::A {
                // A never wins on its own failing pool.
                for w in 0..words {
                    n += pool[w].count_ones() as i64;
                    net += (pool[w] & b_won[w]).count_ones() as i64;
                }
            } else {
                planes.redraw(&mut s, &shared, &mut o_won);
                for w in 0..words {
                    let both = pool[w] & planes.present[w];
                    n += both.count_ones() as i64;
                    net += (both & b_won[w]).count_ones() as i64
                        - (both & o_won[w]).count_ones() as i64;
                }
            }
            if n > 0 {
                gaps.entry(*other).or_default().push(net as f64 / n as f64);
            }
        }
    }
    let mut out = serde_json::Map::new();
    for (other, mut g) in gaps {
        g.sort_by(f64::total_cmp);
        let share = g.iter().filter(|x| **x > 0.0).count() as f64 / g.len() as f64;
        // A 20-bin histogram for the report's distribution figure.
        let (lo, hi) = (g[0], g[g.len() - 1]);
        let width = if hi > lo { (hi - lo) / 20.0 } else { 1.0 };
        let mut counts = vec![0usize; 20];
        for x in &g {
            counts[(((x - lo) / width) as usize).min(19)] += 1;
        }
        out.insert(
            format!("B>{}", other.as_str()),
            json!({
                "median": quantile_sorted(&g, 0.5),
                "interval": [quantile_sorted(&g, 0.025), quantile_sorted(&g, 0.975)],
                "min": g[0],
                "share_positive": share,
                "redraws": g.len(),
                "histogram": {"lo": lo, "width": width, "counts": counts},
            }),
        );
    }
    Ok(json!({
        "redraws": cfg.redraws,
        "pairing": "one draw index per cell, shared by the arms A, B, C and D of the cell (CRN pairing kept)",
        "unaligned_cells": unaligned,
        "note": pairing_note(unaligned),
        "contrasts": out,
    }))
}

/// What the robustness block says about cells whose draws do not line up.
fn pairing_note(unaligned: usize) -> Value {
    if unaligned == 0 {
        Value::Null
    } else {
        json!(format!(
            "{unaligned} cell(s) whose arms carry different draw indices (e.g. a merge re-roll of one arm) \
             were redrawn independently per arm: their CRN pairing is not kept"
        ))
    }
}

/// Cross-table identities; a failure is a bug in this analysis, so it errors.
fn consistency(
    arms: &serde_json::Map<String, Value>,
    primary: &[Contrast],
    secondary: &[Contrast],
) -> Result<Value> {
    let mut checks = Vec::new();
    let get = |arm: Arm, key: &str| arms.get(arm.as_str()).and_then(|a| a[key].as_u64());
    for c in primary.iter().chain(secondary) {
        let (Some(b_rec), Some(o_rec)) = (get(Arm::B, "recovered"), get(c.other, "recovered"))
        else {
            continue;
        };
        // Only comparable when both arms cover the same A-failing cells.
        if get(Arm::B, "n_a_fail_paired") != Some(c.pairs.n)
            || get(c.other, "n_a_fail_paired") != Some(c.pairs.n)
        {
            continue;
        }
        let both_from_b = b_rec as i64 - c.pairs.b_wins as i64;
        let ok = both_from_b == c.pairs.both as i64
            && o_rec == c.pairs.both + c.pairs.other_wins
            && both_from_b >= 0;
        checks.push(json!({
            "check": format!("{}: B recovered − B wins = both recover = {} recovered − {} wins", c.name, c.other, c.other),
            "ok": ok,
        }));
        if !ok {
            return Err(AnalysisError::InvalidInput {
                statistic: "consistency",
                reason: format!(
                    "internal tables disagree for {}: this is a bug in the analysis",
                    c.name
                ),
            });
        }
    }
    for (name, a) in arms {
        let (Some(rec), Some(pre), Some(dis)) = (
            a["recovered"].as_u64(),
            a["preserved"].as_u64(),
            a["disrupted"].as_u64(),
        ) else {
            continue;
        };
        let a_fail_plus_succ = a["n_a_fail_paired"].as_u64().unwrap_or(0) + pre + dis;
        let ok = rec <= a["n_a_fail_paired"].as_u64().unwrap_or(0)
            && a_fail_plus_succ <= a["n"].as_u64().unwrap_or(0);
        checks.push(json!({"check": format!("{name}: recovered ≤ paired A-failing; pool + preserved + disrupted ≤ n"), "ok": ok}));
    }
    Ok(json!(checks))
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The guide-table draw is the binary-search inversion, draw for draw.
    #[test]
    fn guided_binomial_inversion_equals_binary_search() {
        let mut s = stream(5, "guide");
        for (m, p) in [
            (1, 0.5),
            (7, 0.01),
            (40, 0.3),
            (700, 0.19),
            (700, 0.999),
            (3, 1.0),
            (9, 0.0),
        ] {
            let t = BinomialTable::new(m, p);
            let mut us: Vec<f64> = (0..20_000).map(|_| s.next_open01()).collect();
            // The table's own CDF values and their neighbours, where ties bite.
            for &c in &t.cdf {
                us.extend(
                    [c, c.next_down(), c.next_up()]
                        .into_iter()
                        .filter(|u| *u > 0.0 && *u < 1.0),
                );
            }
            for u in us {
                let want = t.cdf.partition_point(|c| *c < u).min(t.cdf.len() - 1);
                assert_eq!(t.sample(u), want, "m = {m}, p = {p}, u = {u}");
            }
        }
    }

    /// The two-binomial draw has the law of resampling n cells with
    /// replacement: the resampled difference has mean p₊ − p₋ and variance
    /// [(p₊ + p₋) − (p₊ − p₋)²] / n. Checked over 200,000 draws, and against an
    /// explicit index bootstrap's mean.
    #[test]
    fn multinomial_bootstrap_matches_the_index_bootstrap_moments() {
        const DRAWS: usize = 200_000;
        // 40 cells: 18 B-wins, 5 other-wins, 17 ties.
        let mut paired = vec![(true, false); 18];
        paired.extend(vec![(false, true); 5]);
        paired.extend(vec![(true, true); 9]);
        paired.extend(vec![(false, false); 8]);
        let d = bootstrap_draws(&paired, DRAWS, 1, "moments").unwrap();
        let n = paired.len() as f64;
        let (pp, pm) = (18.0 / n, 5.0 / n);
        let mean = d.iter().sum::<f64>() / DRAWS as f64;
        let var = d.iter().map(|x| (x - mean).powi(2)).sum::<f64>() / (DRAWS - 1) as f64;
        let want_var = ((pp + pm) - (pp - pm).powi(2)) / n;
        assert!((mean - (pp - pm)).abs() < 5e-4, "mean {mean}");
        assert!(
            (var - want_var).abs() < 0.02 * want_var,
            "variance {var} vs {want_var}"
        );
        let mut s = stream(2, "index");
        let idx: Vec<f64> = (0..DRAWS / 10)
            .map(|_| {
                (0..paired.len())
                    .map(|_| {
                        let (b, o) = paired[s.next_below_u32(paired.len() as u32) as usize];
                        b as i64 - o as i64
                    })
                    .sum::<i64>() as f64
                    / n
            })
            .collect();
        let idx_mean = idx.iter().sum::<f64>() / idx.len() as f64;
        let idx_var =
            idx.iter().map(|x| (x - idx_mean).powi(2)).sum::<f64>() / (idx.len() - 1) as f64;
        assert!((idx_mean - mean).abs() < 2e-3, "{idx_mean} vs {mean}");
        assert!((idx_var - var).abs() < 0.05 * var, "{idx_var} vs {var}");
    }
}
