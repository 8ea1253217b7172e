//! The JSON form of thresholds (design §10.3): one threshold, with `+∞` as
//! `"inf"`, a threshold table, and a whole [`Calibration`] written and read
//! back.

use std::collections::BTreeMap;

use serde_json::{json, Map, Value};

use super::{
    default_n_min, Calibration, StratumCalibration, StratumSource, ThresholdTable, SHARED,
};
use crate::error::{GateError, Result};

/// How `+∞` is written in threshold JSON.
pub const INF_JSON: &str = "inf";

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

impl ThresholdTable {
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

impl Calibration {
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
        // A stratum the calibration never saw a score of is recorded in
        // `stratum_source` as falling back to the shared table, with no table of
        // its own (`"shared (no calibration scores in this stratum)"`, as `aegis
        // calibrate --run` writes it): it is a stratum, and it gets the shared table.
        for (name, src) in source.into_iter().flatten() {
            if strata.contains_key(name) || name == SHARED {
                continue;
            }
            let text = src.as_str().unwrap_or_default();
            let Some(rest) = text.strip_prefix("shared") else {
                return Err(GateError::Calibration(format!(
                    "stratum_source {name:?} = {src}, but \"tables\" has no {name:?} table \
                     (only a stratum that falls back to the shared table may have none)"
                )));
            };
            let recorded = reason
                .and_then(|r| r.get(name))
                .and_then(Value::as_str)
                .map(str::to_string);
            let said = rest
                .trim()
                .trim_start_matches('(')
                .trim_end_matches(')')
                .trim();
            strata.insert(
                name.clone(),
                StratumCalibration {
                    source: StratumSource::Shared,
                    reason: recorded.unwrap_or_else(|| {
                        if said.is_empty() {
                            "no calibration scores in this stratum".to_string()
                        } else {
                            said.to_string()
                        }
                    }),
                    own_n: vec![0; bins],
                    table: shared.clone(),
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

/// Threshold tables as a deployer loads them: a [`Calibration`] read from the
/// JSON that `aegis calibrate` writes (`docs/formats.md`).
pub type Thresholds = Calibration;

impl Calibration {
    /// Reads a threshold file written by `aegis calibrate` (or by hand, with
    /// at least `alpha`, `bins`, `q_low` and `tables.shared`); errors name the file.
    pub fn load(path: impl AsRef<std::path::Path>) -> Result<Calibration> {
        let path = path.as_ref();
        let bytes = std::fs::read(path).map_err(|io| GateError::Io {
            path: path.to_path_buf(),
            io,
        })?;
        Calibration::from_json_bytes(path, &bytes)
    }

    /// As [`Calibration::load`], from bytes; `name` stands for the file in errors.
    pub fn from_json_bytes(name: impl AsRef<std::path::Path>, bytes: &[u8]) -> Result<Calibration> {
        let name = name.as_ref();
        let file = |reason: String| GateError::ThresholdsFile {
            path: name.to_path_buf(),
            reason,
        };
        let value: Value =
            serde_json::from_slice(bytes).map_err(|e| file(format!("not JSON: {e}")))?;
        Calibration::from_json_named(name, &value)
    }

    /// As [`Calibration::from_json`], with errors naming the file `name`.
    pub fn from_json_named(
        name: impl AsRef<std::path::Path>,
        value: &Value,
    ) -> Result<Calibration> {
        Calibration::from_json(value).map_err(|e| GateError::ThresholdsFile {
            path: name.as_ref().to_path_buf(),
            reason: match e {
                GateError::Calibration(reason) => reason,
                other => other.to_string(),
            },
        })
    }

    /// Writes [`Calibration::to_json`] as pretty JSON, atomically.
    pub fn save(&self, path: impl AsRef<std::path::Path>) -> Result<()> {
        let mut text =
            serde_json::to_string_pretty(&self.to_json()).expect("a JSON value always serialises");
        text.push('\n');
        Ok(aegis_fs::write_atomic(path.as_ref(), text.as_bytes())?)
    }
}
