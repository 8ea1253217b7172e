//! The task-cluster bootstrap: Mann–Whitney counts split by task pair
//! ([`TaskPairs`]), from which the AUROC and its percentile interval over
//! resamples of whole tasks follow.

use super::AurocConfig;
use crate::resample::{percentile_interval, stream};

/// Percentile CI of the AUROC over resamples of whole tasks; resamples with
/// one class only are skipped (and counted).
///
/// A resample is a multiset of tasks, so its Mann–Whitney count is a weighted
/// sum over task pairs: `U = Σ_t Σ_u w_t w_u M[t][u]`, where `M[t][u]` counts
/// (positive of task t, negative of task u) pairs ordered correctly (ties ½)
/// and `w` are the task multiplicities. `M` is built once in one sorted pass;
/// each resample then costs `O(tasks²)`, not a pass over the episodes.
pub(super) fn cluster_ci(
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
pub(super) struct TaskPairs {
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
    pub(super) fn new(
        labels: &[bool],
        scores: &[f64],
        tasks: &[usize],
        n_tasks: usize,
    ) -> TaskPairs {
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
    /// are exact, so this is the midrank AUROC of [`auroc`](crate::stats::auroc) bit for bit.
    pub(super) fn auroc(&self) -> Option<f64> {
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
    pub(super) fn bootstrap(&self, cfg: &AurocConfig, purpose: &str) -> (Option<[f64; 2]>, usize) {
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
