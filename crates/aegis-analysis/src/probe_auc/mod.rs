//! The probe precondition (design §6): early-window AUROC over episodes with a
//! DeLong interval and a task-cluster bootstrap, and AUROC as a function of
//! the read fraction — for every signal in the step-score table.
//!
//! The parts: the step-score table ([`ScoreTable`], in `table`), the
//! episodes of one signal (`episodes`), the task-cluster bootstrap
//! (`cluster`) and one signal's curves (`signal`); this module holds the
//! settings and joins the signals into the `auroc` block and K1.

use std::collections::BTreeMap;

use crate::analysis::verdict;
use crate::error::Result;
use crate::summary::{Auroc, EarlyWindow, KillCriterion, SignalAuroc};
use signal::signal_summary;

mod cluster;
mod episodes;
mod signal;
mod table;
#[cfg(test)]
mod tests;

pub use table::{ScoreRow, ScoreTable, StepScore};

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
    // K1 reads the task-cluster interval: episodes of one task share its
    // scenes and its policy's habits, so DeLong's interval, which treats
    // episodes as independent, is too narrow for the verdict (it is reported
    // beside it).
    let k1 = match primary.as_ref().map(|p| &p.early_window) {
        Some(
            e @ EarlyWindow {
                cluster_ci: Some([lo, hi]),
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
            let delong = e
                .delong_ci
                .map_or(String::new(), |[a, b]| format!("; DeLong [{a:.4}, {b:.4}], beside it"));
            KillCriterion {
                stratification: None,
                triggered: Some(triggered),
                verdict: verdict(Some(triggered)),
                why: format!(
                    "early-window AUROC {:.4}, task-cluster bootstrap 95% CI [{lo:.4}, {hi:.4}] over {} tasks, {position}{delong} (kill unless the cluster CI lies wholly above 0.5)",
                    e.auroc.unwrap_or(f64::NAN),
                    e.n_tasks.unwrap_or(0)
                ),
            }
        }
        Some(
            e @ EarlyWindow {
                auroc: Some(auc), ..
            },
        ) => KillCriterion {
            stratification: None,
            triggered: None,
            verdict: verdict(None),
            why: format!(
                "early-window AUROC {auc:.4}, but its task-cluster interval is undefined ({} task(s); \
                 it needs two): K1 is judged on that interval, not on DeLong's, which treats \
                 episodes of one task as independent",
                e.n_tasks.unwrap_or(0)
            ),
        },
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
