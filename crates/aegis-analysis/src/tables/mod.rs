//! The documented input tables of `aegis analyze`, read and validated: the
//! cell table (design §10.1), the step-score table (§10.2) and the per-step
//! traces of the trajectory strip. Every error names the file, the line, the
//! column and the value, and nothing is half-read: a bad row stops the read.

mod csv;

pub use self::csv::{CsvTable, Row, Source};

use crate::cells::{Arm, Cell, Stratum};
use crate::error::{AnalysisError, Result};
use crate::probe_auc::{ScoreRow, ScoreTable};
use crate::traces::TraceStep;

/// The cell table's rows: those at the headline α (or without an `alpha`)
/// and, second, the B rows of the α sweep at other levels.
pub fn read_cells<'a>(
    source: impl Into<Source<'a>>,
    headline_alpha: f64,
) -> Result<(Vec<Cell>, Vec<Cell>)> {
    let source = source.into();
    // Rows of the bench input average 49 bytes: the file's size over 40
    // reserves a little more than needed rather than growing the vector.
    let guess = source.len_hint() / 40;
    let (mut cells, mut sweep) = (Vec::with_capacity(guess), Vec::new());
    CsvTable::stream(source, columns, |c, row| {
        let cell = cell_of(c, &row)?;
        if cell
            .alpha
            .is_none_or(|a| (a - headline_alpha).abs() < 1e-12)
        {
            cells.push(cell);
        } else {
            sweep.push(cell);
        }
        Ok(())
    })?;
    if cells.is_empty() && sweep.is_empty() {
        return Err(AnalysisError::Input(format!(
            "{}: the cell table has no rows",
            source.path().display()
        )));
    }
    Ok((cells, sweep))
}

/// Column indices of the cell table: required, then optional.
struct CellColumns {
    task: usize,
    seed: usize,
    arm: usize,
    success: usize,
    draw: Option<usize>,
    steps: Option<usize>,
    horizon: Option<usize>,
    strong: Option<usize>,
    fires: Option<usize>,
    halted: Option<usize>,
    stratum: Option<usize>,
    host: Option<usize>,
    compute: Option<usize>,
    alpha: Option<usize>,
    planned: Option<usize>,
    unspent_success: Option<usize>,
    unspent_failure: Option<usize>,
    unspent_horizon: Option<usize>,
}

fn columns(t: &CsvTable) -> Result<CellColumns> {
    Ok(CellColumns {
        task: t.require("task")?,
        seed: t.require("seed")?,
        arm: t.require("arm")?,
        success: t.require("success")?,
        draw: t.optional("draw"),
        steps: t.optional("steps"),
        horizon: t.optional("horizon"),
        strong: t.optional("strong_steps"),
        fires: t.optional("fires"),
        halted: t.optional("halted"),
        stratum: t.optional("stratum"),
        host: t.optional("host"),
        compute: t.optional("compute"),
        alpha: t.optional("alpha"),
        planned: t.optional("planned_strong_steps"),
        unspent_success: t.optional("unspent_success"),
        unspent_failure: t.optional("unspent_failure"),
        unspent_horizon: t.optional("unspent_horizon"),
    })
}

/// One row of the cell table, validated.
fn cell_of(c: &CellColumns, row: &Row<'_>) -> Result<Cell> {
    let count = |col: Option<usize>| -> Result<Option<u64>> {
        match col {
            Some(col) if !row.text(col).is_empty() => Ok(Some(row.count(col)? as u64)),
            _ => Ok(None),
        }
    };
    let task_name = row.text(c.task);
    if task_name.is_empty() {
        return Err(row.error(c.task, "a task name is required"));
    }
    let arm = Arm::parse(row.text(c.arm)).map_err(|e| row.error(c.arm, &e.to_string()))?;
    let stratum = match c.stratum {
        Some(col) if !row.text(col).is_empty() => {
            Some(Stratum::parse(row.text(col)).map_err(|e| row.error(col, &e.to_string()))?)
        }
        _ => None,
    };
    let compute = match c.compute {
        Some(col) if !row.text(col).is_empty() => {
            let v = row.float(col)?;
            if !v.is_finite() || v < 0.0 {
                return Err(row.error(col, "compute units are finite and >= 0"));
            }
            Some(v)
        }
        _ => None,
    };
    let draw = count(c.draw)?.unwrap_or(0);
    let alpha = match c.alpha {
        Some(col) if !row.text(col).is_empty() => {
            let v = row.float(col)?;
            if !(v > 0.0 && v < 1.0) {
                return Err(row.error(col, "α lies in (0, 1)"));
            }
            Some(v)
        }
        _ => None,
    };
    let cell = Cell {
        task: task_name.to_string(),
        seed: row.integer(c.seed)?,
        arm,
        draw: u32::try_from(draw)
            .map_err(|_| row.error(c.draw.expect("draw column"), "too large"))?,
        success: row.flag(c.success)?,
        steps: count(c.steps)?,
        horizon: count(c.horizon)?,
        strong_steps: count(c.strong)?,
        fires: count(c.fires)?,
        planned_strong_steps: count(c.planned)?,
        unspent_success: count(c.unspent_success)?,
        unspent_failure: count(c.unspent_failure)?,
        unspent_horizon: count(c.unspent_horizon)?,
        halted: match c.halted {
            Some(col) if !row.text(col).is_empty() => row.flag(col)?,
            _ => false,
        },
        stratum,
        host: c
            .host
            .map(|col| row.text(col).to_string())
            .filter(|h| !h.is_empty()),
        compute,
        alpha,
        origin: row.origin(),
    };
    if let (Some(s), Some(k)) = (cell.steps, cell.strong_steps) {
        if k > s {
            return Err(row.error(
                c.strong.expect("strong_steps column"),
                &format!("exceeds steps = {s}"),
            ));
        }
    }
    // Unspent steps are planned steps that did not run.
    if let (Some(planned), Some(su), Some(fa), Some(ho)) = (
        cell.planned_strong_steps,
        cell.unspent_success,
        cell.unspent_failure,
        cell.unspent_horizon,
    ) {
        if su + fa + ho > planned {
            return Err(row.error(
                c.planned.expect("planned_strong_steps column"),
                &format!(
                    "fewer planned strong steps than unspent ones ({su} + {fa} + {ho} by success, failure, horizon)"
                ),
            ));
        }
    }
    Ok(cell)
}

pub fn read_traces<'a>(source: impl Into<Source<'a>>) -> Result<Vec<TraceStep>> {
    let mut out = Vec::new();
    stream_traces(source.into(), |t| {
        out.push(t);
        Ok(())
    })?;
    Ok(out)
}

/// The traces table row by row, each row checked and parsed, none kept.
pub fn stream_traces(
    source: Source<'_>,
    mut each: impl FnMut(TraceStep) -> Result<()>,
) -> Result<()> {
    CsvTable::stream(
        source,
        |t| {
            Ok((
                t.require("task")?,
                t.require("seed")?,
                t.require("arm")?,
                t.require("step")?,
                t.require("score")?,
                t.require("strong")?,
                t.require("fire")?,
            ))
        },
        |&(task, seed, arm, step, score, strong, fire), row| {
            each(TraceStep {
                task: row.text(task).to_string(),
                seed: row.integer(seed)?,
                arm: Arm::parse(row.text(arm)).map_err(|e| row.error(arm, &e.to_string()))?,
                step: row.count(step)? as u64,
                score: row.float(score)?,
                strong: row.flag(strong)?,
                fire: row.flag(fire)?,
            })
        },
    )
}

pub fn read_scores<'a>(source: impl Into<Source<'a>>) -> Result<ScoreTable> {
    let source = source.into();
    // Rows of the bench input average 43 bytes: the file's size over 40
    // reserves a little more than needed rather than growing seven columns.
    let guess = source.len_hint() / 40;
    let mut out = ScoreTable::with_capacity(guess);
    CsvTable::stream(
        source,
        |t| {
            Ok((
                t.require("task")?,
                t.require("episode")?,
                t.require("label")?,
                t.require("fraction")?,
                t.require("score")?,
                t.optional("signal"),
            ))
        },
        |&(task, episode, label, fraction, score, signal), row| {
            let f = row.float(fraction)?;
            if !(0.0..=1.0).contains(&f) {
                return Err(row.error(fraction, "a fraction t/T lies in [0, 1]"));
            }
            let s = row.float(score)?;
            if !s.is_finite() {
                return Err(row.error(score, "scores in the step-score table must be finite"));
            }
            out.push(ScoreRow {
                task: row.text(task),
                episode: row.text(episode),
                label: row.flag(label)?,
                fraction: f,
                score: s,
                signal: signal.map_or("probe", |c| row.text(c)),
                line: row.line,
            });
            Ok(())
        },
    )?;
    if out.is_empty() {
        return Err(AnalysisError::Input(format!(
            "{}: the step-score table has no rows",
            source.path().display()
        )));
    }
    Ok(out)
}
