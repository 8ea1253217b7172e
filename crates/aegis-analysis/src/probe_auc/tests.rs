use super::cluster::{cluster_ci, TaskPairs};
use super::AurocConfig;
use crate::resample::stream;
use crate::stats::auroc;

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
