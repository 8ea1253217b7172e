//! The episodes of one signal: its rows grouped by (task, episode), each
//! episode's steps stored back to back with running sums, and the mean score
//! of every episode read up to a fraction of its steps.

use std::collections::HashMap;

use super::{ScoreTable, EDGE};
use crate::error::{AnalysisError, Result};

/// The episodes of one signal, their steps stored back to back: episode `e`
/// owns `steps[start..start + len]` and `prefix[start + e..start + e + len + 1]`.
pub(super) struct Episodes {
    list: Vec<Episode>,
    /// (fraction, score), sorted by fraction within each episode.
    steps: Vec<(f64, f64)>,
    /// Per episode: `0` then the running sums of its scores in step order.
    prefix: Vec<f64>,
    /// Distinct tasks.
    pub(super) n_tasks: usize,
}

struct Episode {
    task: usize,
    label: bool,
    start: usize,
    len: usize,
}

impl Episodes {
    /// Mean score of episode `i` over its steps with fraction ≤ `f`.
    fn read(&self, i: usize, f: f64) -> Option<f64> {
        let e = &self.list[i];
        let steps = &self.steps[e.start..e.start + e.len];
        let k = steps.partition_point(|(x, _)| *x <= f + EDGE);
        (k > 0).then(|| self.prefix[e.start + i + k] / k as f64)
    }
}

/// The episodes of one signal's rows (row indices into `t`), in order of
/// first appearance. Two passes: the first finds each row's episode and
/// counts, the second places the steps, so every episode's steps are one
/// run of a single array instead of a vector grown row by row.
pub(super) fn episodes_of(t: &ScoreTable, rows: &[u32]) -> Result<Episodes> {
    let mut tasks: HashMap<u32, usize> = HashMap::new();
    // Episodes in order of first appearance; the index maps a key to its slot.
    let mut index: HashMap<(u32, u32), usize> = HashMap::new();
    let mut list: Vec<Episode> = Vec::new();
    let mut first_line: Vec<u64> = Vec::new();
    let mut slots: Vec<u32> = Vec::with_capacity(rows.len());
    let mut last: Option<((u32, u32), usize)> = None;
    for &r in rows {
        let r = r as usize;
        let key = (t.task[r], t.episode[r]);
        let slot = match last {
            // Rows of one episode are usually consecutive.
            Some((k, slot)) if k == key => slot,
            _ => {
                let n_tasks = tasks.len();
                let task = *tasks.entry(key.0).or_insert(n_tasks);
                let slot = *index.entry(key).or_insert_with(|| {
                    list.push(Episode {
                        task,
                        label: t.label[r],
                        start: 0,
                        len: 0,
                    });
                    first_line.push(t.line[r]);
                    list.len() - 1
                });
                last = Some((key, slot));
                slot
            }
        };
        let e = &mut list[slot];
        if e.label != t.label[r] {
            return Err(AnalysisError::InvalidInput {
                statistic: "step-score table",
                reason: format!(
                    "line {}: episode {:?} of task {:?} has label {} here but {} at line {}",
                    t.line[r],
                    &*t.names[key.1 as usize],
                    &*t.names[key.0 as usize],
                    t.label[r] as u8,
                    e.label as u8,
                    first_line[slot]
                ),
            });
        }
        e.len += 1;
        slots.push(slot as u32);
    }
    let mut start = 0;
    for e in &mut list {
        e.start = start;
        start += e.len;
    }
    let mut fill: Vec<usize> = list.iter().map(|e| e.start).collect();
    let mut steps = vec![(0.0, 0.0); rows.len()];
    for (&r, &slot) in rows.iter().zip(&slots) {
        let at = &mut fill[slot as usize];
        steps[*at] = (t.fraction[r as usize], t.score[r as usize]);
        *at += 1;
    }
    let mut prefix = Vec::with_capacity(rows.len() + list.len());
    for e in &list {
        let run = &mut steps[e.start..e.start + e.len];
        // Rows usually come in step order: skip the sort then.
        if !run.is_sorted_by(|a, b| a.0.total_cmp(&b.0).is_le()) {
            run.sort_by(|a, b| a.0.total_cmp(&b.0));
        }
        let mut total = 0.0;
        prefix.push(0.0);
        for (_, s) in run.iter() {
            total += s;
            prefix.push(total);
        }
    }
    Ok(Episodes {
        list,
        steps,
        prefix,
        n_tasks: tasks.len(),
    })
}

pub(super) fn read_all(episodes: &Episodes, f: f64) -> (Vec<bool>, Vec<f64>, Vec<usize>) {
    let n = episodes.list.len();
    let (mut labels, mut scores, mut tasks) = (
        Vec::with_capacity(n),
        Vec::with_capacity(n),
        Vec::with_capacity(n),
    );
    for (i, e) in episodes.list.iter().enumerate() {
        if let Some(s) = episodes.read(i, f) {
            labels.push(e.label);
            scores.push(s);
            tasks.push(e.task);
        }
    }
    (labels, scores, tasks)
}
