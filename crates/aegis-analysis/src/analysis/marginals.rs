//! Per-arm marginals, the recovered-task rate (RTR) on A's failing pool and
//! harm accounting (first draw of each cell), B's recovery per task, and the
//! cells where an arm has no row.

use std::collections::BTreeMap;

use super::{arms_n, finite, Outcomes};
use crate::cells::{Arm, CellTable};
use crate::stats::{clopper_pearson, newcombe_difference, wilson};
use crate::summary::{ArmSummary, DiffVsA, MarginalInterval, TaskRecovery};

/// Cells (`task/seed`) where an arm of `arms` has no row, keyed by arm name
/// (only arms missing somewhere); each such arm adds a warning.
pub(super) fn missing_cells(
    o: &Outcomes,
    arms: &[Arm],
    warnings: &mut Vec<String>,
) -> BTreeMap<String, Vec<String>> {
    let mut missing = BTreeMap::new();
    for &arm in arms {
        let absent: Vec<String> = (0..o.keys.len())
            .filter(|&i| o.get(arm, i).is_none())
            .map(|i| format!("{}/{}", o.keys[i].0, o.keys[i].1))
            .collect();
        if !absent.is_empty() {
            warnings.push(format!(
                "arm {arm} is missing for {} of {} cells (first: {})",
                absent.len(),
                o.keys.len(),
                absent[..absent.len().min(5)].join(", ")
            ));
            missing.insert(arm.as_str().into(), absent);
        }
    }
    missing
}

/// Cells where `arm`'s first draw succeeded.
fn arms_success(table: &CellTable, arm: Arm) -> u64 {
    table
        .by_key
        .values()
        .filter_map(|m| super::first_draw(m, arm))
        .filter(|c| c.success)
        .count() as u64
}

/// Each arm's marginals, RTR, harm, duty cycle and cost, keyed by arm name.
pub(super) fn arms(table: &CellTable, o: &Outcomes, arms: &[Arm]) -> BTreeMap<String, ArmSummary> {
    let a_n = arms_n(table, Arm::A);
    let a_s = arms_success(table, Arm::A);
    let mut out = BTreeMap::new();
    for &arm in arms {
        let primary_cells: Vec<_> = table
            .by_key
            .values()
            .filter_map(|m| super::first_draw(m, arm))
            .collect();
        let n = primary_cells.len() as u64;
        let success = primary_cells.iter().filter(|c| c.success).count() as u64;
        let (mut recovered, mut preserved, mut disrupted) = (0u64, 0u64, 0u64);
        let mut pool_n = 0u64;
        for i in 0..o.keys.len() {
            match (o.get(Arm::A, i), o.get(arm, i)) {
                (Some(false), Some(x)) => {
                    pool_n += 1;
                    recovered += x as u64;
                }
                (Some(true), Some(true)) => preserved += 1,
                (Some(true), Some(false)) => disrupted += 1,
                _ => {}
            }
        }
        let steps: Option<u64> = primary_cells.iter().map(|c| c.steps).sum();
        let strong: Option<u64> = primary_cells.iter().map(|c| c.strong_steps).sum();
        let rho = match (steps, strong) {
            (Some(s), Some(k)) if s > 0 => Some(k as f64 / s as f64),
            _ => None,
        };
        let small = success.min(n - success) < 5;
        let rate = |k: u64, n: u64| (n > 0).then(|| k as f64 / n as f64);
        let summary = ArmSummary {
            clopper_pearson: clopper_pearson(success, n).map(|i| [i.lo, i.hi]),
            compute: primary_cells
                .iter()
                .map(|c| c.compute)
                .sum::<Option<f64>>()
                .and_then(finite),
            diff_vs_a: if arm == Arm::A || n == 0 || a_n == 0 {
                None
            } else {
                Some(DiffVsA {
                    diff: success as f64 / n as f64 - a_s as f64 / a_n as f64,
                    newcombe: newcombe_difference(success, n, a_s, a_n).map(|i| [i.lo, i.hi]),
                })
            },
            disrupted,
            duty_cycle: rho.and_then(finite),
            fires: primary_cells.iter().map(|c| c.fires).sum(),
            halted: primary_cells.iter().filter(|c| c.halted).count() as u64,
            marginal: rate(success, n),
            marginal_interval: if small {
                MarginalInterval::ClopperPearson
            } else {
                MarginalInterval::Wilson
            },
            n,
            n_a_fail_paired: pool_n,
            net: recovered as i64 - disrupted as i64,
            preserved,
            recover_disrupt: rate(recovered, disrupted),
            recovered,
            rtr: rate(recovered, pool_n),
            rtr_wilson: wilson(recovered, pool_n).map(|i| [i.lo, i.hi]),
            success,
            wilson: wilson(success, n).map(|i| [i.lo, i.hi]),
        };
        out.insert(arm.as_str().into(), summary);
    }
    out
}

/// B's recovered-task rate on each task's A-failing cells (forest plot),
/// ordered by task name.
pub(super) fn per_task(o: &Outcomes, pool: &[usize]) -> Vec<TaskRecovery> {
    let mut per_task: BTreeMap<&str, (u64, u64)> = BTreeMap::new();
    for &i in pool {
        if let Some(b) = o.get(Arm::B, i) {
            let e = per_task.entry(o.keys[i].0.as_str()).or_default();
            e.0 += b as u64;
            e.1 += 1;
        }
    }
    per_task
        .iter()
        .map(|(task, &(recovered, n))| TaskRecovery {
            n_a_fail: n,
            recovered,
            rtr: recovered as f64 / n as f64,
            task: task.to_string(),
            wilson: wilson(recovered, n).map(|i| [i.lo, i.hi]),
        })
        .collect()
}
