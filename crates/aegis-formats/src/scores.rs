//! The calibration score table that `aegis calibrate` reads: the step-score
//! table of design §10.2 (`episode,fraction,score[,stratum][,label][,signal][,task]`),
//! read once here for the command line and the Python package alike.

use aegis_analysis::tables::{CsvTable, Source};
use aegis_gate::CalibrationScore;

use crate::error::{FormatError, Result};

/// The usable rows of a score table and what was skipped.
#[derive(Clone, Debug, PartialEq)]
pub struct CalibrationRows {
    /// Scores of successful steps of the chosen signal.
    pub scores: Vec<CalibrationScore>,
    /// Rows of failed episodes (`label` 1), skipped.
    pub skipped_failed: usize,
    /// Rows of other signals, skipped.
    pub skipped_signal: usize,
}

impl CalibrationRows {
    /// The `source` entry `aegis calibrate` writes beside the tables: the
    /// score file (`name`), the signal, and the rows used and skipped.
    pub fn source_json(&self, name: &str, signal: &str) -> serde_json::Value {
        serde_json::json!({
            "scores": name,
            "signal": signal,
            "rows_used": self.scores.len(),
            "rows_skipped_failed": self.skipped_failed,
            "rows_skipped_other_signal": self.skipped_signal,
        })
    }
}

/// Reads a calibration score table. Rows with `label` 1 (failed episodes) and
/// rows whose `signal` is not `signal` are skipped and counted; fractions must
/// lie in [0, 1] and scores be finite f32 values; `stratum` "shared" is
/// reserved. Episode ids are prefixed by `task/` when a `task` column exists
/// (ids repeat across tasks in design §10.2 tables). Errors name the file,
/// line, column and value.
pub fn read_calibration_scores<'a>(
    source: impl Into<Source<'a>>,
    signal: &str,
) -> Result<CalibrationRows> {
    let source = source.into();
    let table = CsvTable::read(source)?;
    let episode = table.require("episode")?;
    let fraction = table.require("fraction")?;
    let score = table.require("score")?;
    let stratum = table.optional("stratum");
    let task = table.optional("task");
    let label = table.optional("label");
    let signal_col = table.optional("signal");
    let mut out = CalibrationRows {
        scores: Vec::with_capacity(table.len()),
        skipped_failed: 0,
        skipped_signal: 0,
    };
    for row in table.rows() {
        if let Some(c) = signal_col {
            if row.text(c) != signal {
                out.skipped_signal += 1;
                continue;
            }
        }
        if let Some(c) = label {
            match row.text(c) {
                "0" => {}
                "1" => {
                    out.skipped_failed += 1;
                    continue;
                }
                _ => return Err(row.error(c, "a label is 0 (success) or 1 (failure)").into()),
            }
        }
        let f = row.float(fraction)?;
        if !(0.0..=1.0).contains(&f) {
            return Err(row.error(fraction, "a fraction t/T lies in [0, 1]").into());
        }
        let s = row.float(score)?;
        if !s.is_finite() {
            return Err(row.error(score, "calibration scores must be finite").into());
        }
        let s32 = s as f32;
        if !s32.is_finite() {
            return Err(row.error(score, "out of f32 range").into());
        }
        let ep = row.text(episode);
        if ep.is_empty() {
            return Err(row.error(episode, "an episode id is required").into());
        }
        let stratum_name = stratum.map(|c| row.text(c)).filter(|s| !s.is_empty());
        if let (Some(c), Some(aegis_gate::conformal::SHARED)) = (stratum, stratum_name) {
            return Err(row
                .error(
                    c,
                    "\"shared\" is reserved for the table fitted on every score",
                )
                .into());
        }
        out.scores.push(CalibrationScore {
            episode: match task {
                Some(c) => format!("{}/{ep}", row.text(c)),
                None => ep.to_string(),
            },
            fraction: f,
            score: s32,
            stratum: stratum_name.map(str::to_string),
        });
    }
    if out.scores.is_empty() {
        return Err(FormatError::Corrupt {
            path: source.path().to_path_buf(),
            message: format!(
                "no usable rows ({} rows of failed episodes, {} of other signals skipped)",
                out.skipped_failed, out.skipped_signal
            ),
        });
    }
    Ok(out)
}
