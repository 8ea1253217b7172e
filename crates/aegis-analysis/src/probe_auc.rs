//! The probe precondition (design §6): early-window AUROC over episodes with a
//! DeLong interval and a task-cluster bootstrap, and AUROC as a function of
//! the read fraction — for every signal in the step-score table.

use std::collections::{BTreeMap, HashMap};
use std::sync::Arc;

use crate::analysis::verdict;
use crate::error::{AnalysisError, Result};
use crate::resample::{percentile_interval, stream};
use crate::stats::{auroc, delong};
use crate::summary::{Auroc, EarlyWindow, FractionAuroc, KillCriterion, SignalAuroc};

/// One row of the step-score table (design §10.2), owned. Tables are held
/// by column in a [`ScoreTable`]; this is the row type for building one.
#[derive(Clone, Debug, PartialEq)]
pub struct StepScore {
    /// Task.
    pub task: Arc<str>,
    /// Episode id within the task.
    pub episode: Arc<str>,
    /// 1 = the episode failed.
    pub label: bool,
    /// `t/T ∈ [0, 1]`.
    pub fraction: f64,
    /// The signal's value at this boundary (finite).
    pub score: f64,
    /// Which signal (`probe`, `chunk_delta`, …).
    pub signal: Arc<str>,
    /// The row's line in its file, for messages (the caller names the file).
    pub line: u64,
}

/// One row of the step-score table, borrowed from the reader's buffer.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct ScoreRow<'a> {
    /// Task.
    pub task: &'a str,
    /// Episode id within the task.
    pub episode: &'a str,
    /// 1 = the episode failed.
    pub label: bool,
    /// `t/T ∈ [0, 1]`.
    pub fraction: f64,
    /// The signal's value at this boundary (finite).
    pub score: f64,
    /// Which signal.
    pub signal: &'a str,
    /// The row's line in its file, for messages.
    pub line: u64,
}

/// The step-score table by column. A table repeats each task, episode and
/// signal name on thousands of rows, so names are stored once and rows hold
/// their indices; consecutive rows usually share all three names, so a name
/// equal to one of the column's two most recent names skips the lookup.
#[derive(Clone, Debug, Default)]
pub struct ScoreTable {
    names: Vec<Box<str>>,
    index: HashMap<Box<str>, u32>,
    recent: [[u32; 2]; 3],
    task: Vec<u32>,
    episode: Vec<u32>,
    signal: Vec<u32>,
    label: Vec<bool>,
    fraction: Vec<f64>,
    score: Vec<f64>,
    line: Vec<u64>,
}

impl ScoreTable {
    /// An empty table.
    pub fn new() -> ScoreTable {
        ScoreTable::default()
    }

    /// An empty table with room for `rows` rows.
    pub fn with_capacity(rows: usize) -> ScoreTable {
        ScoreTable {
            task: Vec::with_capacity(rows),
            episode: Vec::with_capacity(rows),
            signal: Vec::with_capacity(rows),
            label: Vec::with_capacity(rows),
            fraction: Vec::with_capacity(rows),
            score: Vec::with_capacity(rows),
            line: Vec::with_capacity(rows),
            ..ScoreTable::default()
        }
    }

    /// Number of rows.
    pub fn len(&self) -> usize {
        self.label.len()
    }

    /// Whether the table has no rows.
    pub fn is_empty(&self) -> bool {
        self.label.is_empty()
    }

    fn name_id(&mut self, column: usize, text: &str) -> u32 {
        // The two most recent names of this column: rows of one episode repeat
        // its task and episode, and signals often alternate row by row.
        let [recent, before] = self.recent[column];
        for id in [recent, before] {
            if self.names.get(id as usize).is_some_and(|n| &**n == text) {
                if id == before {
                    self.recent[column] = [before, recent];
                }
                return id;
            }
        }
        let id = match self.index.get(text) {
            Some(&id) => id,
            None => {
                let id = self.names.len() as u32;
                self.names.push(text.into());
                self.index.insert(text.into(), id);
                id
            }
        };
        self.recent[column] = [id, recent];
        id
    }

    /// Appends a row.
    pub fn push(&mut self, row: ScoreRow<'_>) {
        let task = self.name_id(0, row.task);
        let episode = self.name_id(1, row.episode);
        let signal = self.name_id(2, row.signal);
        self.task.push(task);
        self.episode.push(episode);
        self.signal.push(signal);
        self.label.push(row.label);
        self.fraction.push(row.fraction);
        self.score.push(row.score);
        self.line.push(row.line);
    }
}

impl<'a> FromIterator<&'a StepScore> for ScoreTable {
    fn from_iter<I: IntoIterator<Item = &'a StepScore>>(rows: I) -> ScoreTable {
        let mut table = ScoreTable::new();
        for r in rows {
            table.push(ScoreRow {
                task: &r.task,
                episode: &r.episode,
                label: r.label,
                fraction: r.fraction,
                score: r.score,
                signal: &r.signal,
                line: r.line,
            });
        }
        table
    }
}

/// Settings of the precondition analysis.
#[derive(Clone, Debug, PartialEq)]
pub struct AurocConfig {
    /// The early window: steps with `t ≤ early_window·T`. Default 0.30.
    pub early_window: f64,
    /// Task-cluster bootstrap resamples. Default 2,000.
    pub cluster_boot: usize,
    /// Seed of the resampling stream.
    pub seed: u64,
    /// The signal the kill criterion K1 reads. Default `probe`.
    pub primary_signal: String,
}

impl Default for AurocConfig {
    fn default() -> Self {
        AurocConfig {
            early_window: 0.30,
            cluster_boot: 2_000,
            seed: 0,
            primary_signal: "probe".into(),
        }
    }
}

/// Read fractions of the AUROC-vs-fraction curve.
pub const READ_FRACTIONS: [f64; 10] = [0.1, 0.2, 0.3, 0.4, 0.5, 0.6, 0.7, 0.8, 0.9, 1.0];
const EDGE: f64 = 1e-9;

/// The episodes of one signal, their steps stored back to back: episode `e`
/// owns `steps[start..start + len]` and `prefix[start + e..start + e + len + 1]`.
struct Episodes {
    list: Vec<Episode>,
    /// (fraction, score), sorted by fraction within each episode.
    steps: Vec<(f64, f64)>,
    /// Per episode: `0` then the running sums of its scores in step order.
    prefix: Vec<f64>,
    /// Distinct tasks.
    n_tasks: usize,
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
fn episodes_of(t: &ScoreTable, rows: &[u32]) -> Result<Episodes> {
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

fn read_all(episodes: &Episodes, f: f64) -> (Vec<bool>, Vec<f64>, Vec<usize>) {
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

/// Percentile CI of the AUROC over resamples of whole tasks; resamples with
/// one class only are skipped (and counted).
///
/// A resample is a multiset of tasks, so its Mann–Whitney count is a weighted
/// sum over task pairs: `U = Σ_t Σ_u w_t w_u M[t][u]`, where `M[t][u]` counts
/// (positive of task t, negative of task u) pairs ordered correctly (ties ½)
/// and `w` are the task multiplicities. `M` is built once in one sorted pass;
/// each resample then costs `O(tasks²)`, not a pass over the episodes.
fn cluster_ci(
    labels: &[bool],
    scores: &[f64],
    tasks: &[usize],
    n_tasks: usize,
    cfg: &AurocConfig,
    purpose: &str,
) -> (Option<[f64; 2]>, usize) {
    TaskPairs::new(labels, scores, tasks, n_tasks).bootstrap(cfg, purpose)
}

/// The Mann–Whitney counts of one reading split by (positive's task,
/// negative's task), from one sorted pass.
struct TaskPairs {
    /// Distinct tasks present, sorted.
    present: Vec<usize>,
    t: usize,
    /// `2·M[t][u]`, row = positive's task: integers (a tie counts 1 of 2),
    /// so sums are exact and the final division gives the same bits as the
    /// half-integer floating-point sums would.
    pairs2: Vec<u64>,
    pos_count: Vec<u64>,
    neg_count: Vec<u64>,
}

impl TaskPairs {
    fn new(labels: &[bool], scores: &[f64], tasks: &[usize], n_tasks: usize) -> TaskPairs {
        let mut present: Vec<usize> = tasks.to_vec();
        present.sort_unstable();
        present.dedup();
        let t = n_tasks;
        // Within a run of tied scores the order is moot: every sum below is
        // of whole and half counts, exact in any order.
        let mut sorted: Vec<(f64, usize)> = scores.iter().copied().zip(0..).collect();
        sorted.sort_unstable_by(|a, b| a.0.total_cmp(&b.0));
        let mut pairs2 = vec![0u64; t * t];
        let mut neg_below = vec![0u64; t];
        let mut neg_here = vec![0u64; t];
        let (mut pos_count, mut neg_count) = (vec![0u64; t], vec![0u64; t]);
        let mut start = 0;
        while start < sorted.len() {
            let mut end = start + 1;
            while end < sorted.len() && sorted[end].0 == sorted[start].0 {
                end += 1;
            }
            neg_here.fill(0);
            for &(_, i) in &sorted[start..end] {
                if !labels[i] {
                    neg_here[tasks[i]] += 1;
                    neg_count[tasks[i]] += 1;
                }
            }
            for &(_, i) in &sorted[start..end] {
                if labels[i] {
                    let row = &mut pairs2[tasks[i] * t..(tasks[i] + 1) * t];
                    for u in 0..t {
                        row[u] += 2 * neg_below[u] + neg_here[u];
                    }
                    pos_count[tasks[i]] += 1;
                }
            }
            for u in 0..t {
                neg_below[u] += neg_here[u];
            }
            start = end;
        }
        TaskPairs {
            present,
            t,
            pairs2,
            pos_count,
            neg_count,
        }
    }

    /// The reading's AUROC (ties ½), `None` with one class only. The counts
    /// are exact, so this is the midrank AUROC of [`auroc`] bit for bit.
    fn auroc(&self) -> Option<f64> {
        let positives: u64 = self.pos_count.iter().sum();
        let negatives: u64 = self.neg_count.iter().sum();
        if positives == 0 || negatives == 0 {
            return None;
        }
        let u2: u64 = self.pairs2.iter().sum();
        Some(u2 as f64 * 0.5 / (positives as f64 * negatives as f64))
    }

    /// Percentile CI over task resamples, and how many resamples had one
    /// class only.
    fn bootstrap(&self, cfg: &AurocConfig, purpose: &str) -> (Option<[f64; 2]>, usize) {
        let (present, t) = (&self.present, self.t);
        let (pairs2, pos_count, neg_count) = (&self.pairs2, &self.pos_count, &self.neg_count);
        // Resampling one task can only return the estimate itself: no interval.
        if present.len() < 2 {
            return (None, 0);
        }
        let mut s = stream(cfg.seed, purpose);
        let mut weight = vec![0u64; t];
        let mut drawn: Vec<usize> = Vec::with_capacity(t);
        let mut values = Vec::with_capacity(cfg.cluster_boot);
        let mut skipped = 0;
        for _ in 0..cfg.cluster_boot {
            weight.fill(0);
            for _ in 0..present.len() {
                weight[present[s.next_below_u32(present.len() as u32) as usize]] += 1;
            }
            let positives: u64 = (0..t).map(|k| weight[k] * pos_count[k]).sum();
            let negatives: u64 = (0..t).map(|k| weight[k] * neg_count[k]).sum();
            if positives == 0 || negatives == 0 {
                skipped += 1;
                continue;
            }
            // Only drawn tasks contribute: the pairs of their rows and columns.
            drawn.clear();
            drawn.extend((0..t).filter(|&k| weight[k] != 0));
            let mut u2: u64 = 0;
            for &a in &drawn {
                let row = &pairs2[a * t..(a + 1) * t];
                let inner: u64 = drawn.iter().map(|&b| weight[b] * row[b]).sum();
                u2 += weight[a] * inner;
            }
            let u_stat = u2 as f64 * 0.5;
            let (positives, negatives) = (positives as f64, negatives as f64);
            values.push(u_stat / (positives * negatives));
        }
        if values.is_empty() {
            return (None, skipped);
        }
        (Some(percentile_interval(&mut values)), skipped)
    }
}

/// The empirical ROC curve `[fpr, tpr]`, one point per distinct threshold,
/// from (0, 0) to (1, 1).
fn roc_points(labels: &[bool], scores: &[f64]) -> Vec<[f64; 2]> {
    let mut order: Vec<usize> = (0..scores.len()).collect();
    order.sort_by(|&a, &b| scores[b].total_cmp(&scores[a]));
    let pos = labels.iter().filter(|l| **l).count() as f64;
    let neg = labels.len() as f64 - pos;
    let (mut tp, mut fp) = (0.0, 0.0);
    let mut points = vec![[0.0, 0.0]];
    for (k, &i) in order.iter().enumerate() {
        if labels[i] {
            tp += 1.0;
        } else {
            fp += 1.0;
        }
        let last_of_tie = k + 1 == order.len() || scores[order[k + 1]] != scores[i];
        if last_of_tie {
            points.push([fp / neg, tp / pos]);
        }
    }
    points
}

/// A number as the summary holds it: `None` for NaN and the infinities.
fn finite(v: f64) -> Option<f64> {
    v.is_finite().then_some(v)
}

fn signal_summary(
    t: &ScoreTable,
    rows: &[u32],
    cfg: &AurocConfig,
    signal: &str,
) -> Result<SignalAuroc> {
    let episodes = episodes_of(t, rows)?;
    let n_tasks = episodes.n_tasks;
    let (labels, scores, tasks) = read_all(&episodes, cfg.early_window);
    let early_window = match delong(&labels, &scores) {
        Ok(d) => {
            let (ci, skipped) = cluster_ci(
                &labels,
                &scores,
                &tasks,
                n_tasks,
                cfg,
                &format!("auroc/{signal}/early"),
            );
            EarlyWindow {
                auroc: finite(d.auroc),
                cluster_ci: ci,
                cluster_resamples_skipped: Some(skipped as u64),
                delong_ci: Some([d.ci.lo, d.ci.hi]),
                delong_variance: finite(d.variance),
                n_episodes: labels.len() as u64,
                n_failed: d.positives as u64,
                n_tasks: Some(n_tasks as u64),
                roc: Some(roc_points(&labels, &scores)),
                why: None,
            }
        }
        Err(e) => EarlyWindow {
            auroc: None,
            cluster_ci: None,
            cluster_resamples_skipped: None,
            delong_ci: None,
            delong_variance: None,
            n_episodes: labels.len() as u64,
            n_failed: labels.iter().filter(|l| **l).count() as u64,
            n_tasks: None,
            roc: None,
            why: Some(e.to_string()),
        },
    };
    let by_fraction: Vec<FractionAuroc> = READ_FRACTIONS
        .iter()
        .map(|&f| {
            let (labels, scores, tasks) = read_all(&episodes, f);
            // One sorted pass gives the AUROC and the bootstrap's counts;
            // `auroc` runs only to explain a reading that has none.
            let pairs = TaskPairs::new(&labels, &scores, &tasks, n_tasks);
            let value = match pairs
                .auroc()
                .filter(|_| scores.iter().all(|x| x.is_finite()))
            {
                Some(a) => Ok(a),
                None => auroc(&labels, &scores),
            };
            match value {
                Ok(a) => {
                    let (ci, _) = pairs.bootstrap(cfg, &format!("auroc/{signal}/{f}"));
                    FractionAuroc {
                        auroc: finite(a),
                        cluster_ci: ci,
                        fraction: f,
                        n_episodes: Some(labels.len() as u64),
                        why: None,
                    }
                }
                Err(e) => FractionAuroc {
                    auroc: None,
                    cluster_ci: None,
                    fraction: f,
                    n_episodes: None,
                    why: Some(e.to_string()),
                },
            }
        })
        .collect();
    Ok(SignalAuroc {
        by_fraction,
        early_window,
        exploratory: None,
    })
}

/// The `auroc` block of `summary.json` and the K1 verdict. The primary
/// signal's curves are at the top level; every signal is under `signals`.
pub fn auroc_summary(scores: &ScoreTable, cfg: &AurocConfig) -> Result<(Auroc, KillCriterion)> {
    let mut by_signal: BTreeMap<&str, Vec<u32>> = BTreeMap::new();
    let mut per_id: Vec<Vec<u32>> = vec![Vec::new(); scores.names.len()];
    for (r, &id) in scores.signal.iter().enumerate() {
        per_id[id as usize].push(r as u32);
    }
    for (id, rows) in per_id.into_iter().enumerate() {
        if !rows.is_empty() {
            by_signal.insert(&scores.names[id], rows);
        }
    }
    // Signals are independent (each has its own keyed streams): one thread
    // each, up to the cores available; the result does not depend on how many.
    let jobs: Vec<(&str, &Vec<u32>)> = by_signal.iter().map(|(k, v)| (*k, v)).collect();
    let threads = std::thread::available_parallelism()
        .map_or(1, |n| n.get())
        .clamp(1, jobs.len().max(1));
    let per_thread = jobs.len().div_ceil(threads).max(1);
    let results: Vec<Result<SignalAuroc>> = std::thread::scope(|scope| {
        let handles: Vec<_> = jobs
            .chunks(per_thread)
            .map(|chunk| {
                scope.spawn(move || {
                    chunk
                        .iter()
                        .map(|(name, rows)| signal_summary(scores, rows, cfg, name))
                        .collect::<Vec<_>>()
                })
            })
            .collect();
        handles
            .into_iter()
            .flat_map(|h| h.join().expect("an AUROC thread panicked"))
            .collect()
    });
    let mut signals = BTreeMap::new();
    for ((name, _), v) in jobs.iter().zip(results) {
        let mut v = v?;
        if *name != cfg.primary_signal && *name != "probe" && name.starts_with("fused") {
            v.exploratory = Some(true);
        }
        signals.insert(name.to_string(), v);
    }
    let primary = signals.get(&cfg.primary_signal).cloned();
    let k1 = match primary.as_ref().map(|p| &p.early_window) {
        Some(
            e @ EarlyWindow {
                delong_ci: Some([lo, hi]),
                ..
            },
        ) => {
            let (lo, hi) = (*lo, *hi);
            // The probe must be shown better than chance: a CI that includes
            // 0.5 or lies below it (an inverted probe) both kill.
            let triggered = lo.is_nan() || lo <= 0.5;
            let position = if lo > 0.5 {
                "wholly above 0.5"
            } else if hi < 0.5 {
                "wholly below 0.5: the probe ranks successes as riskier than failures"
            } else {
                "includes 0.5"
            };
            KillCriterion {
                stratification: None,
                triggered: Some(triggered),
                verdict: verdict(Some(triggered)),
                why: format!(
                    "early-window AUROC {:.4}, DeLong 95% CI [{lo:.4}, {hi:.4}], {position} (kill unless the CI lies wholly above 0.5)",
                    e.auroc.unwrap_or(f64::NAN)
                ),
            }
        }
        Some(e) => KillCriterion {
            stratification: None,
            triggered: None,
            verdict: verdict(None),
            why: format!(
                "early-window AUROC undefined: {}",
                e.why.as_deref().unwrap_or("?")
            ),
        },
        None => KillCriterion {
            stratification: None,
            triggered: None,
            verdict: verdict(None),
            why: format!(
                "no rows of signal {:?} in the step-score table",
                cfg.primary_signal
            ),
        },
    };
    let (by_fraction, early_window) = match primary {
        Some(p) => (p.by_fraction, Some(p.early_window)),
        None => (Vec::new(), None),
    };
    let out = Auroc {
        by_fraction,
        early_window,
        early_window_fraction: cfg.early_window,
        signal: cfg.primary_signal.clone(),
        signals,
    };
    Ok((out, k1))
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The task-pair counts give the midrank AUROC bit for bit, ties included.
    #[test]
    fn task_pair_auroc_is_the_midrank_auroc() {
        let mut s = stream(11, "pairs");
        for n in [2usize, 5, 40, 700] {
            let labels: Vec<bool> = (0..n)
                .map(|i| i % 3 == 0 || s.next_below_u32(4) == 0)
                .collect();
            // Coarse scores: many ties.
            let scores: Vec<f64> = (0..n).map(|_| s.next_below_u32(9) as f64 / 8.0).collect();
            let tasks: Vec<usize> = (0..n).map(|_| s.next_below_u32(6) as usize).collect();
            let from_pairs = TaskPairs::new(&labels, &scores, &tasks, 6).auroc();
            match auroc(&labels, &scores) {
                Ok(want) => assert_eq!(
                    from_pairs.map(f64::to_bits),
                    Some(want.to_bits()),
                    "n = {n}"
                ),
                Err(_) => assert_eq!(from_pairs, None, "n = {n}"),
            }
        }
    }

    /// The one-pass weighted AUROC equals the sorted Mann–Whitney AUROC of the
    /// explicitly duplicated resample.
    #[test]
    fn weighted_pass_equals_auroc_of_the_duplicated_multiset() {
        let labels = [true, false, true, false, false, true, true, false];
        let scores = [0.9, 0.5, 0.5, 0.1, 0.5, 0.3, 0.7, 0.2];
        let tasks = [0, 0, 1, 1, 2, 2, 3, 3];
        let cfg = AurocConfig {
            cluster_boot: 1,
            seed: 3,
            ..AurocConfig::default()
        };
        // Reproduce the single resample's draws.
        let mut s = stream(cfg.seed, "t");
        let mut weight = [0u32; 4];
        for _ in 0..4 {
            weight[s.next_below_u32(4) as usize] += 1;
        }
        let (mut l, mut x) = (Vec::new(), Vec::new());
        for i in 0..8 {
            for _ in 0..weight[tasks[i]] {
                l.push(labels[i]);
                x.push(scores[i]);
            }
        }
        let (ci, skipped) = cluster_ci(&labels, &scores, &tasks, 4, &cfg, "t");
        match auroc(&l, &x) {
            Ok(want) => {
                let [lo, hi] = ci.unwrap();
                assert!(
                    (lo - want).abs() < 1e-12 && (hi - want).abs() < 1e-12,
                    "{lo} {hi} vs {want}"
                );
            }
            Err(_) => assert_eq!(skipped, 1),
        }
    }
}
