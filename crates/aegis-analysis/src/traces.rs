//! Per-step traces (design §8's `signal_trace`, `source_is_strong` and
//! `handoff_steps`, one row per step) and the episodes the report's
//! trajectory strip shows.

use std::collections::BTreeMap;

use crate::cells::{Arm, CellTable};
use crate::error::Result;
use crate::summary::{StripEpisode, TrajectoryStrip};
use crate::tables::{stream_traces, Source};

/// One executed step of one episode.
#[derive(Clone, Debug, PartialEq)]
pub struct TraceStep {
    /// Task.
    pub task: String,
    /// Seed.
    pub seed: i64,
    /// Arm.
    pub arm: Arm,
    /// Step index `t`.
    pub step: u64,
    /// The signal at this step (the chunk's score; NaN for a fault).
    pub score: f64,
    /// Whether the strong policy produced this step's action.
    pub strong: bool,
    /// Whether the gate fired (weak → strong) at this step.
    pub fire: bool,
}

/// An episode: task, seed, arm.
type Key = (String, i64, Arm);

/// Chooses up to `rows` episodes for the strip: pairs of A and B on cells
/// where A failed and B recovered (what the controller does), then B episodes
/// that fired and still failed (misses), then B successes that never fired.
pub fn strip(table: &CellTable, traces: &[TraceStep], rows: usize) -> TrajectoryStrip {
    let mut fired: BTreeMap<Key, bool> = BTreeMap::new();
    for t in traces {
        *fired.entry((t.task.clone(), t.seed, t.arm)).or_default() |= t.fire;
    }
    let chosen = choose(table, &fired, rows);
    let mut steps: BTreeMap<Key, Vec<TraceStep>> =
        chosen.iter().map(|k| (k.clone(), Vec::new())).collect();
    for t in traces {
        if let Some(v) = steps.get_mut(&(t.task.clone(), t.seed, t.arm)) {
            v.push(t.clone());
        }
    }
    build(table, &chosen, steps, fired.len())
}

/// [`strip`] on a traces table read twice, row by row, never held whole: the
/// first pass learns which episodes exist and whether B fired in each, the
/// second keeps the rows of the chosen episodes only. Memory grows with the
/// number of episodes, not of steps.
pub fn strip_streamed(
    table: &CellTable,
    source: Source<'_>,
    rows: usize,
) -> Result<TrajectoryStrip> {
    let mut fired: BTreeMap<Key, bool> = BTreeMap::new();
    stream_traces(source, |t| {
        let fire = t.fire;
        *fired.entry((t.task, t.seed, t.arm)).or_default() |= fire;
        Ok(())
    })?;
    let chosen = choose(table, &fired, rows);
    let mut steps: BTreeMap<Key, Vec<TraceStep>> =
        chosen.iter().map(|k| (k.clone(), Vec::new())).collect();
    stream_traces(source, |t| {
        if let Some(v) = steps.get_mut(&(t.task.clone(), t.seed, t.arm)) {
            v.push(t);
        }
        Ok(())
    })?;
    Ok(build(table, &chosen, steps, fired.len()))
}

fn success(table: &CellTable, task: &str, seed: i64, arm: Arm) -> Option<bool> {
    table
        .by_key
        .get(&(task.to_string(), seed))
        .and_then(|m| m.get(&arm))
        .and_then(|d| d.values().next())
        .map(|c| c.success)
}

/// The strip's episodes, from each traced episode and whether it fired.
fn choose(table: &CellTable, fired_in: &BTreeMap<Key, bool>, rows: usize) -> Vec<Key> {
    let success = |task: &str, seed: i64, arm: Arm| success(table, task, seed, arm);
    let has =
        |task: &str, seed: i64, arm: Arm| fired_in.contains_key(&(task.to_string(), seed, arm));
    let fired = |task: &str, seed: i64| {
        fired_in
            .get(&(task.to_string(), seed, Arm::B))
            .copied()
            .unwrap_or(false)
    };
    let keys: Vec<(String, i64)> = fired_in
        .keys()
        .filter(|k| k.2 == Arm::B)
        .map(|k| (k.0.clone(), k.1))
        .collect();
    let mut chosen: Vec<Key> = Vec::new();
    let recovered: Vec<&(String, i64)> = keys
        .iter()
        .filter(|(t, s)| {
            success(t, *s, Arm::A) == Some(false)
                && success(t, *s, Arm::B) == Some(true)
                && has(t, *s, Arm::A)
        })
        .collect();
    for (t, s) in recovered.iter().take(rows / 4) {
        chosen.push((t.clone(), *s, Arm::A));
        chosen.push((t.clone(), *s, Arm::B));
    }
    let misses = keys
        .iter()
        .filter(|(t, s)| fired(t, *s) && success(t, *s, Arm::B) == Some(false));
    let clean = keys
        .iter()
        .filter(|(t, s)| !fired(t, *s) && success(t, *s, Arm::B) == Some(true));
    for (t, s) in misses.take(rows / 4) {
        chosen.push((t.clone(), *s, Arm::B));
    }
    for (t, s) in clean.take(rows.saturating_sub(chosen.len())) {
        chosen.push((t.clone(), *s, Arm::B));
    }
    chosen.truncate(rows);
    chosen
}

fn build(
    table: &CellTable,
    chosen: &[Key],
    steps: BTreeMap<Key, Vec<TraceStep>>,
    episodes_with_traces: usize,
) -> TrajectoryStrip {
    let episodes: Vec<StripEpisode> = chosen
        .iter()
        .map(|key| {
            let (task, seed, arm) = key;
            // An episode may be chosen twice (a recovered cell whose B never fired
            // is also a clean success), so its steps are copied, not moved.
            let mut steps = steps.get(key).cloned().unwrap_or_default();
            steps.sort_by_key(|s| s.step);
            StripEpisode {
                arm: arm.as_str().into(),
                fire: steps.iter().filter(|s| s.fire).map(|s| s.step).collect(),
                score: steps
                    .iter()
                    .map(|s| s.score.is_finite().then_some(s.score))
                    .collect(),
                seed: *seed,
                step: steps.iter().map(|s| s.step).collect(),
                strong: steps.iter().map(|s| s.strong as u8).collect(),
                success: success(table, task, *seed, *arm),
                task: task.clone(),
            }
        })
        .collect();
    TrajectoryStrip {
        episodes,
        episodes_with_traces: episodes_with_traces as u64,
    }
}
