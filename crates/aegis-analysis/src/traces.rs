//! Per-step traces (design §8's `signal_trace`, `source_is_strong` and
//! `handoff_steps`, one row per step) and the episodes the report's
//! trajectory strip shows.

use std::collections::BTreeMap;

use crate::cells::{Arm, CellTable};
use crate::summary::{StripEpisode, TrajectoryStrip};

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

/// Chooses up to `rows` episodes for the strip: pairs of A and B on cells
/// where A failed and B recovered (what the controller does), then B episodes
/// that fired and still failed (misses), then B successes that never fired.
pub fn strip(table: &CellTable, traces: &[TraceStep], rows: usize) -> TrajectoryStrip {
    let mut by_episode: BTreeMap<(String, i64, Arm), Vec<&TraceStep>> = BTreeMap::new();
    for t in traces {
        by_episode
            .entry((t.task.clone(), t.seed, t.arm))
            .or_default()
            .push(t);
    }
    let success = |task: &str, seed: i64, arm: Arm| {
        table
            .by_key
            .get(&(task.to_string(), seed))
            .and_then(|m| m.get(&arm))
            .and_then(|d| d.values().next())
            .map(|c| c.success)
    };
    let has =
        |task: &str, seed: i64, arm: Arm| by_episode.contains_key(&(task.to_string(), seed, arm));
    let fired = |task: &str, seed: i64| {
        by_episode
            .get(&(task.to_string(), seed, Arm::B))
            .is_some_and(|v| v.iter().any(|s| s.fire))
    };
    let keys: Vec<(String, i64)> = by_episode
        .keys()
        .filter(|k| k.2 == Arm::B)
        .map(|k| (k.0.clone(), k.1))
        .collect();
    let mut chosen: Vec<(String, i64, Arm)> = Vec::new();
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
    let episodes: Vec<StripEpisode> = chosen
        .iter()
        .map(|(task, seed, arm)| {
            let mut steps = by_episode[&(task.clone(), *seed, *arm)].clone();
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
                success: success(task, *seed, *arm),
                task: task.clone(),
            }
        })
        .collect();
    TrajectoryStrip {
        episodes,
        episodes_with_traces: by_episode.len() as u64,
    }
}
