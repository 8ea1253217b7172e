//! Split-conformal, time-varying thresholds (design §3.2).
//!
//! Calibration scores are the steps of successful weak-only trajectories,
//! binned by trajectory fraction `f = t/T` into `B` bins. In a bin with `n`
//! scores the firing threshold `upper` is the `⌈(1−α)(n+1)⌉`-th smallest score,
//! and `+∞` (never fire) when that rank exceeds `n` — never the maximum, which
//! would fire on a fraction `1/(n+1) > α` of new successful steps. The
//! de-escalation threshold `lower` is the `⌈q_low(n+1)⌉`-th smallest (+∞
//! likewise), capped at `upper`.
//!
//! One table is fitted on all scores ("shared"), and one per difficulty stratum
//! whose every bin holds at least `n_min` scores; other strata use the shared
//! table, with the reason recorded, and their coverage is marginal only.

use std::collections::{BTreeMap, BTreeSet};
use std::num::NonZeroUsize;

use serde_json::{json, Map, Value};

use crate::error::{invalid, GateError, Result};

/// How `+∞` is written in threshold JSON.
pub const INF_JSON: &str = "inf";

/// Fractions within this of a bin edge belong to the upper bin, so that `t/T`
/// computed in floating point bins exactly like the integer rule `⌊tB/T⌋`.
const EDGE_TOLERANCE: f64 = 1e-9;

/// `⌈level·(n+1)⌉` (at least 1), robust to `level·(n+1)` landing one ulp above an integer
/// (e.g. `(1 − 0.3)·10`).
pub fn conformal_rank(level: f64, n: usize) -> usize {
    ceil_robust(level * (n as f64 + 1.0)).max(1)
}

/// `⌈x⌉` for `x ≥ 0`, treating values within a relative 1e-9 above an integer
/// as that integer (products like `0.2·T` or `(1−α)(n+1)` carry binary
/// rounding error; the rules they implement are about exact decimals).
pub fn ceil_robust(x: f64) -> usize {
    (x - EDGE_TOLERANCE * x.abs().max(1.0)).ceil().max(0.0) as usize
}

/// The `rank`-th smallest of `sorted` (1-based; rank 0 is read as 1), or `+∞`
/// when `rank > n`.
pub fn order_statistic(sorted: &[f32], rank: usize) -> f32 {
    match rank.max(1) {
        r if r > sorted.len() => f32::INFINITY,
        r => sorted[r - 1],
    }
}

/// The most bins a table may have (a larger value is a typo, not a design).
pub const MAX_BINS: usize = 10_000;

/// The stratum name reserved for the table fitted on every score.
pub const SHARED: &str = "shared";

/// The bin of a trajectory fraction: `min(⌊f·B⌋, B−1)`. `B` is non-zero by type,
/// so there is always a bin.
pub fn bin_of_fraction(fraction: f64, bins: NonZeroUsize) -> usize {
    let bins = bins.get();
    (((fraction * bins as f64) + EDGE_TOLERANCE).floor().max(0.0) as usize).min(bins - 1)
}

/// The bin of step `t` of an episode with horizon `T`, in exact integer
/// arithmetic. A step at or past `T` (or any step when `T = 0`) is in the last bin.
pub fn bin_of_step(step: usize, horizon: usize, bins: NonZeroUsize) -> usize {
    let last = bins.get() - 1;
    if step >= horizon {
        return last;
    }
    ((step as u128 * bins.get() as u128 / horizon as u128) as usize).min(last)
}

/// Calibration settings; [`Calibrator::new`] checks them.
#[derive(Clone, Debug, PartialEq)]
pub struct CalibrationConfig {
    /// Target per-step false-trigger rate α ∈ (0, 1). Default 0.10.
    pub alpha: f64,
    /// Number of trajectory-fraction bins `B ≥ 1`. Default 10.
    pub bins: usize,
    /// De-escalation quantile level `q_low ∈ (0, 1)`. Default 0.5.
    pub q_low: f64,
    /// Scores every bin of a stratum needs for its own table; default `⌈1/α⌉·2`.
    pub n_min: Option<usize>,
}

impl Default for CalibrationConfig {
    fn default() -> Self {
        CalibrationConfig {
            alpha: 0.10,
            bins: 10,
            q_low: 0.5,
            n_min: None,
        }
    }
}

/// One calibration score: a step of a successful calibration trajectory.
#[derive(Clone, Debug, PartialEq)]
pub struct CalibrationScore {
    /// The trajectory it came from.
    pub episode: String,
    /// Trajectory fraction `t/T ∈ [0, 1]`.
    pub fraction: f64,
    /// The finite score.
    pub score: f32,
    /// Difficulty stratum, if known.
    pub stratum: Option<String>,
}

/// Per-bin thresholds. Built only by [`ThresholdTable::new`] or a calibration,
/// so every table has at least one bin, three vectors of one length, no NaN
/// and `lower ≤ upper`.
///
/// ```compile_fail
/// // A table cannot be built field by field (a short `lower` would panic in the gate).
/// let t = aegis_gate::ThresholdTable { upper: vec![0.5, 0.6], lower: vec![0.1], n: vec![1, 1] };
/// ```
#[derive(Clone, Debug, PartialEq)]
pub struct ThresholdTable {
    /// Fire when `s ≥ upper[b]`.
    upper: Vec<f32>,
    /// De-escalation counts chunks with `s < lower[b]`; `lower[b] ≤ upper[b]`.
    lower: Vec<f32>,
    /// Calibration scores per bin.
    n: Vec<usize>,
}

impl ThresholdTable {
    /// Number of bins (at least one).
    pub fn bins(&self) -> usize {
        self.upper.len()
    }

    /// Number of bins, as the type the binning functions take.
    pub fn bins_nonzero(&self) -> NonZeroUsize {
        NonZeroUsize::new(self.upper.len()).expect("a table has at least one bin by construction")
    }

    /// Fire when `s ≥ upper[b]`; `+∞` where a bin cannot fire.
    pub fn upper(&self) -> &[f32] {
        &self.upper
    }

    /// De-escalation counts chunks with `s < lower[b]`.
    pub fn lower(&self) -> &[f32] {
        &self.lower
    }

    /// Calibration scores per bin.
    pub fn n(&self) -> &[usize] {
        &self.n
    }

    /// A table from explicit thresholds (e.g. read from a file); checks lengths,
    /// NaNs and `lower ≤ upper`.
    pub fn new(upper: Vec<f32>, lower: Vec<f32>, n: Vec<usize>) -> Result<ThresholdTable> {
        if upper.is_empty() {
            return Err(invalid("bins", 0, "a threshold table has at least one bin"));
        }
        if lower.len() != upper.len() || n.len() != upper.len() {
            return Err(GateError::DimensionMismatch {
                what: "threshold table (upper, lower, n)".into(),
                expected: upper.len(),
                got: if lower.len() != upper.len() {
                    lower.len()
                } else {
                    n.len()
                },
            });
        }
        for (b, (u, l)) in upper.iter().zip(&lower).enumerate() {
            if u.is_nan() || l.is_nan() {
                return Err(invalid(
                    "threshold",
                    "NaN",
                    format!("bin {b}: thresholds are numbers or +inf"),
                ));
            }
            if l > u {
                return Err(invalid(
                    "lower",
                    l,
                    format!("bin {b}: the de-escalation threshold must not exceed upper = {u}"),
                ));
            }
        }
        Ok(ThresholdTable { upper, lower, n })
    }

    /// Fits a table to scores already assigned to bins.
    fn fit(alpha: f64, q_low: f64, mut by_bin: Vec<Vec<f32>>) -> ThresholdTable {
        let mut upper = Vec::with_capacity(by_bin.len());
        let mut lower = Vec::with_capacity(by_bin.len());
        let mut n = Vec::with_capacity(by_bin.len());
        for scores in &mut by_bin {
            scores.sort_by(f32::total_cmp);
            let u = order_statistic(scores, conformal_rank(1.0 - alpha, scores.len()));
            let l = order_statistic(scores, conformal_rank(q_low, scores.len()));
            upper.push(u);
            lower.push(l.min(u));
            n.push(scores.len());
        }
        ThresholdTable { upper, lower, n }
    }

    fn to_json(&self) -> Value {
        json!({
            "upper": self.upper.iter().map(|v| threshold_json(*v)).collect::<Vec<_>>(),
            "lower": self.lower.iter().map(|v| threshold_json(*v)).collect::<Vec<_>>(),
            "n": self.n,
        })
    }

    fn from_json(name: &str, v: &Value) -> Result<ThresholdTable> {
        let field = |key: &str| {
            v.get(key).and_then(Value::as_array).ok_or_else(|| {
                GateError::Calibration(format!("table {name:?}: missing array {key:?}"))
            })
        };
        let parse = |key: &str| -> Result<Vec<f32>> {
            field(key)?
                .iter()
                .enumerate()
                .map(|(b, x)| {
                    threshold_from_json(x).ok_or_else(|| {
                        GateError::Calibration(format!(
                            "table {name:?}: {key}[{b}] = {x} is not a number or \"inf\""
                        ))
                    })
                })
                .collect()
        };
        let n = field("n")?
            .iter()
            .enumerate()
            .map(|(b, x)| {
                x.as_u64().map(|n| n as usize).ok_or_else(|| {
                    GateError::Calibration(format!("table {name:?}: n[{b}] = {x} is not a count"))
                })
            })
            .collect::<Result<Vec<_>>>()?;
        ThresholdTable::new(parse("upper")?, parse("lower")?, n)
            .map_err(|e| GateError::Calibration(format!("table {name:?}: {e}")))
    }
}

/// Writes a threshold as a JSON number, or `"inf"` for `+∞`.
pub fn threshold_json(v: f32) -> Value {
    if v == f32::INFINITY {
        Value::String(INF_JSON.into())
    } else if v == f32::NEG_INFINITY {
        Value::String(format!("-{INF_JSON}"))
    } else {
        f32_json(v)
    }
}

/// A finite `f32` as the shortest decimal that reads back to the same `f32`
/// (`0.1`, not `0.10000000149011612`).
pub fn f32_json(v: f32) -> Value {
    let shortest: f64 = v.to_string().parse().expect("an f32 prints as a number");
    serde_json::Number::from_f64(shortest).map_or(Value::Null, Value::Number)
}

/// Reads a threshold written by [`threshold_json`] (also `"+inf"`, `"Infinity"`).
pub fn threshold_from_json(v: &Value) -> Option<f32> {
    match v {
        Value::Number(n) => n.as_f64().map(|x| x as f32),
        Value::String(s) => match s.to_ascii_lowercase().as_str() {
            "inf" | "+inf" | "infinity" | "+infinity" => Some(f32::INFINITY),
            "-inf" | "-infinity" => Some(f32::NEG_INFINITY),
            _ => None,
        },
        _ => None,
    }
}

/// Where a stratum's thresholds come from.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum StratumSource {
    /// Fitted on the stratum's own scores (conditional coverage).
    Own,
    /// The shared table (marginal coverage only).
    Shared,
}

impl StratumSource {
    /// `"own"` or `"shared"`.
    pub fn as_str(self) -> &'static str {
        match self {
            StratumSource::Own => "own",
            StratumSource::Shared => "shared",
        }
    }
}

/// A stratum's table and why it was chosen.
#[derive(Clone, Debug, PartialEq)]
pub struct StratumCalibration {
    /// Own or shared.
    pub source: StratumSource,
    /// Why (always set for `Shared`).
    pub reason: String,
    /// The table the gate uses for this stratum.
    pub table: ThresholdTable,
    /// The stratum's own scores per bin (whatever the source).
    pub own_n: Vec<usize>,
}

/// Checked settings that fit tables.
#[derive(Clone, Debug)]
pub struct Calibrator {
    config: CalibrationConfig,
    n_min: usize,
}

impl Calibrator {
    /// Checks α ∈ (0,1), B ≥ 1, q_low ∈ (0,1), n_min ≥ 1.
    pub fn new(config: CalibrationConfig) -> Result<Calibrator> {
        if !(config.alpha > 0.0 && config.alpha < 1.0) {
            return Err(invalid("alpha", config.alpha, "must lie in (0, 1)"));
        }
        if config.bins == 0 || config.bins > MAX_BINS {
            return Err(invalid(
                "bins",
                config.bins,
                format!("must lie in 1..={MAX_BINS}"),
            ));
        }
        if !(config.q_low > 0.0 && config.q_low < 1.0) {
            return Err(invalid("q_low", config.q_low, "must lie in (0, 1)"));
        }
        let n_min = match config.n_min {
            Some(0) => return Err(invalid("n_min", 0, "must be at least 1")),
            Some(n) => n,
            None => default_n_min(config.alpha),
        };
        Ok(Calibrator { config, n_min })
    }

    /// The minimum per-bin count for a stratum's own table.
    pub fn n_min(&self) -> usize {
        self.n_min
    }

    /// Fits the shared table and every stratum's table.
    pub fn calibrate(&self, scores: &[CalibrationScore]) -> Result<Calibration> {
        if scores.is_empty() {
            return Err(GateError::Calibration("no calibration scores".into()));
        }
        for (i, s) in scores.iter().enumerate() {
            check_score(i, s)?;
            if s.stratum.as_deref() == Some(SHARED) {
                return Err(GateError::Calibration(format!(
                    "score {i} (episode {}): {SHARED:?} is reserved for the table fitted on every score; \
                     rename the stratum",
                    s.episode
                )));
            }
        }
        let c = &self.config;
        let bins = NonZeroUsize::new(c.bins).expect("Calibrator::new checks bins >= 1");
        let bins_of = |subset: &mut dyn Iterator<Item = &CalibrationScore>| {
            let mut by_bin = vec![Vec::new(); c.bins];
            for s in subset {
                by_bin[bin_of_fraction(s.fraction, bins)].push(s.score);
            }
            by_bin
        };
        let shared = ThresholdTable::fit(c.alpha, c.q_low, bins_of(&mut scores.iter()));
        let names: BTreeSet<&str> = scores.iter().filter_map(|s| s.stratum.as_deref()).collect();
        let mut strata = BTreeMap::new();
        for name in names {
            let by_bin = bins_of(&mut scores.iter().filter(|s| s.stratum.as_deref() == Some(name)));
            let own_n: Vec<usize> = by_bin.iter().map(Vec::len).collect();
            let thin = own_n.iter().enumerate().find(|(_, n)| **n < self.n_min);
            let entry = match thin {
                None => StratumCalibration {
                    source: StratumSource::Own,
                    reason: format!(
                        "own table: every bin holds >= n_min = {} scores",
                        self.n_min
                    ),
                    table: ThresholdTable::fit(c.alpha, c.q_low, by_bin),
                    own_n,
                },
                Some((b, n)) => StratumCalibration {
                    source: StratumSource::Shared,
                    reason: format!(
                        "shared (marginal coverage only): bin {b} holds {n} scores < n_min = {}",
                        self.n_min
                    ),
                    table: shared.clone(),
                    own_n,
                },
            };
            strata.insert(name.to_string(), entry);
        }
        let episodes: BTreeSet<&str> = scores.iter().map(|s| s.episode.as_str()).collect();
        Ok(Calibration {
            alpha: c.alpha,
            q_low: c.q_low,
            n_min: self.n_min,
            shared,
            strata,
            n_scores: scores.len(),
            n_episodes: episodes.len(),
        })
    }
}

/// `⌈1/α⌉·2`.
pub fn default_n_min(alpha: f64) -> usize {
    ceil_robust(1.0 / alpha).saturating_mul(2)
}

fn check_score(i: usize, s: &CalibrationScore) -> Result<()> {
    if !(s.fraction.is_finite() && (0.0..=1.0).contains(&s.fraction)) {
        return Err(GateError::Calibration(format!(
            "score {i} (episode {}): fraction {} is outside [0, 1]",
            s.episode, s.fraction
        )));
    }
    if !s.score.is_finite() {
        return Err(GateError::Calibration(format!(
            "score {i} (episode {}): score {} is not finite; calibration needs finite scores",
            s.episode, s.score
        )));
    }
    Ok(())
}

/// The realised false-trigger rate on held-out successful steps.
#[derive(Clone, Debug, PartialEq)]
pub struct FalseTriggerRate {
    /// Held-out steps scored.
    pub steps: usize,
    /// Steps with `s ≥ upper[b]` (raw triggers, before guard and cap).
    pub triggers: usize,
    /// `triggers / steps`.
    pub rate: f64,
    /// Steps per bin.
    pub steps_by_bin: Vec<usize>,
    /// Triggers per bin.
    pub triggers_by_bin: Vec<usize>,
}

/// Fitted thresholds: the shared table and one entry per stratum.
/// Built only by [`Calibrator::calibrate`] or [`Calibration::from_json`], so
/// every stratum's table has the shared table's number of bins.
#[derive(Clone, Debug, PartialEq)]
pub struct Calibration {
    alpha: f64,
    q_low: f64,
    n_min: usize,
    shared: ThresholdTable,
    strata: BTreeMap<String, StratumCalibration>,
    n_scores: usize,
    n_episodes: usize,
}

impl Calibration {
    /// Number of bins.
    pub fn bins(&self) -> usize {
        self.shared.bins()
    }

    /// α used.
    pub fn alpha(&self) -> f64 {
        self.alpha
    }

    /// q_low used.
    pub fn q_low(&self) -> f64 {
        self.q_low
    }

    /// The per-bin minimum for a stratum's own table.
    pub fn n_min(&self) -> usize {
        self.n_min
    }

    /// The table fitted on every score.
    pub fn shared(&self) -> &ThresholdTable {
        &self.shared
    }

    /// Per-stratum tables, by name.
    pub fn strata(&self) -> &BTreeMap<String, StratumCalibration> {
        &self.strata
    }

    /// Scores used.
    pub fn n_scores(&self) -> usize {
        self.n_scores
    }

    /// Distinct episodes among them.
    pub fn n_episodes(&self) -> usize {
        self.n_episodes
    }

    /// The table for a stratum (its own or the shared one), or the shared table
    /// for `None`. An unknown stratum is an error listing the known ones.
    pub fn table_for(&self, stratum: Option<&str>) -> Result<&ThresholdTable> {
        match stratum {
            None | Some(SHARED) => Ok(&self.shared),
            Some(name) => self.strata.get(name).map(|s| &s.table).ok_or_else(|| {
                let known: Vec<&str> = self.strata.keys().map(String::as_str).collect();
                GateError::Calibration(format!(
                    "no stratum {name:?} in the thresholds (known: shared{}{})",
                    if known.is_empty() { "" } else { ", " },
                    known.join(", ")
                ))
            }),
        }
    }

    /// Raw trigger rate of each held-out successful step against its stratum's
    /// table (the shared one when it has none). Never the nominal α.
    pub fn false_trigger_rate(&self, heldout: &[CalibrationScore]) -> Result<FalseTriggerRate> {
        let bins = self.shared.bins_nonzero();
        let mut steps_by_bin = vec![0; bins.get()];
        let mut triggers_by_bin = vec![0; bins.get()];
        for (i, s) in heldout.iter().enumerate() {
            check_score(i, s)?;
            let table = match s.stratum.as_deref() {
                Some(name) if self.strata.contains_key(name) => &self.strata[name].table,
                _ => &self.shared,
            };
            let b = bin_of_fraction(s.fraction, bins);
            steps_by_bin[b] += 1;
            if s.score >= table.upper[b] {
                triggers_by_bin[b] += 1;
            }
        }
        let steps: usize = steps_by_bin.iter().sum();
        let triggers: usize = triggers_by_bin.iter().sum();
        Ok(FalseTriggerRate {
            steps,
            triggers,
            rate: if steps == 0 {
                f64::NAN
            } else {
                triggers as f64 / steps as f64
            },
            steps_by_bin,
            triggers_by_bin,
        })
    }

    /// The JSON form of design §10.3 (`alpha`, `bins`, `q_low`, `tables`,
    /// `stratum_source`), plus `n_min`, `stratum_reason`, `n_scores`, `n_episodes`.
    pub fn to_json(&self) -> Value {
        let mut tables = Map::new();
        tables.insert(SHARED.into(), self.shared.to_json());
        let mut source = Map::new();
        let mut reason = Map::new();
        let mut own_n = Map::new();
        for (name, s) in &self.strata {
            tables.insert(name.clone(), s.table.to_json());
            source.insert(name.clone(), json!(s.source.as_str()));
            reason.insert(name.clone(), json!(s.reason));
            own_n.insert(name.clone(), json!(s.own_n));
        }
        json!({
            "alpha": self.alpha,
            "bins": self.bins(),
            "q_low": self.q_low,
            "n_min": self.n_min,
            "tables": tables,
            "stratum_source": source,
            "stratum_reason": reason,
            "stratum_own_n": own_n,
            "n_scores": self.n_scores,
            "n_episodes": self.n_episodes,
        })
    }

    /// Reads the JSON form; only `alpha`, `bins`, `q_low` and `tables.shared` are
    /// required, so hand-written tables work.
    pub fn from_json(v: &Value) -> Result<Calibration> {
        let num = |key: &str| {
            v.get(key)
                .and_then(Value::as_f64)
                .ok_or_else(|| GateError::Calibration(format!("missing number {key:?}")))
        };
        let alpha = num("alpha")?;
        let q_low = num("q_low")?;
        let bins = v
            .get("bins")
            .and_then(Value::as_u64)
            .ok_or_else(|| GateError::Calibration("missing count \"bins\"".into()))?
            as usize;
        let tables = v
            .get("tables")
            .and_then(Value::as_object)
            .ok_or_else(|| GateError::Calibration("missing object \"tables\"".into()))?;
        let shared = ThresholdTable::from_json(
            "shared",
            tables
                .get("shared")
                .ok_or_else(|| GateError::Calibration("missing table \"shared\"".into()))?,
        )?;
        let check_bins = |name: &str, t: &ThresholdTable| {
            if t.bins() == bins {
                Ok(())
            } else {
                Err(GateError::Calibration(format!(
                    "table {name:?} has {} bins but \"bins\" is {bins}",
                    t.bins()
                )))
            }
        };
        check_bins("shared", &shared)?;
        let source = v.get("stratum_source").and_then(Value::as_object);
        let reason = v.get("stratum_reason").and_then(Value::as_object);
        let own_n = v.get("stratum_own_n").and_then(Value::as_object);
        let mut strata = BTreeMap::new();
        for (name, t) in tables.iter().filter(|(name, _)| name.as_str() != "shared") {
            let table = ThresholdTable::from_json(name, t)?;
            check_bins(name, &table)?;
            let src = match source.and_then(|s| s.get(name)).and_then(Value::as_str) {
                Some("shared") => StratumSource::Shared,
                Some("own") | None => StratumSource::Own,
                Some(other) => {
                    return Err(GateError::Calibration(format!(
                        "stratum_source {name:?} = {other:?} (expected \"own\" or \"shared\")"
                    )))
                }
            };
            strata.insert(
                name.clone(),
                StratumCalibration {
                    source: src,
                    reason: reason
                        .and_then(|r| r.get(name))
                        .and_then(Value::as_str)
                        .unwrap_or_default()
                        .to_string(),
                    own_n: own_n
                        .and_then(|o| o.get(name))
                        .and_then(Value::as_array)
                        .map(|a| {
                            a.iter()
                                .filter_map(Value::as_u64)
                                .map(|n| n as usize)
                                .collect()
                        })
                        .unwrap_or_else(|| table.n.clone()),
                    table,
                },
            );
        }
        let count = |key: &str| v.get(key).and_then(Value::as_u64).map(|n| n as usize);
        Ok(Calibration {
            alpha,
            q_low,
            n_min: count("n_min").unwrap_or_else(|| default_n_min(alpha)),
            n_scores: count("n_scores").unwrap_or_else(|| shared.n.iter().sum()),
            n_episodes: count("n_episodes").unwrap_or(0),
            shared,
            strata,
        })
    }
}

#[cfg(test)]
mod tests;
