//! One signal's precondition curves: the early-window AUROC with its DeLong
//! and task-cluster intervals and ROC curve, and the AUROC at each read
//! fraction.

use super::cluster::{cluster_ci, TaskPairs};
use super::episodes::{episodes_of, read_all};
use super::{AurocConfig, ScoreTable, READ_FRACTIONS};
use crate::error::Result;
use crate::stats::{auroc, delong};
use crate::summary::{EarlyWindow, FractionAuroc, SignalAuroc};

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

pub(super) fn signal_summary(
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
