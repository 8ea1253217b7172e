//! The α sweep (design §3.2): B's recovery and overhead at each calibration
//! level, for the overhead/recovery curve. Descriptive, never a contrast (the
//! contrasts of the controls swept beside B are `analysis::timing`'s).

use std::collections::BTreeMap;

use crate::cells::{Arm, Cell, CellTable};
use crate::error::{AnalysisError, Result};
use crate::stats::wilson;
use crate::summary::SweepPoint;

/// The arms a cell table may carry at an α other than the headline one.
pub const SWEPT: [Arm; 4] = [Arm::B, Arm::C, Arm::D, Arm::Placebo];

/// One point per α: B's RTR on the headline A-failing pool and its duty cycle.
/// `headline_alpha` labels the headline table's own B; `sweep` holds the B
/// rows run at other levels, with the controls matched to them (C, D, the
/// placebo), which this curve leaves out (any other arm there is an error).
/// Points are ascending in α.
pub fn alpha_sweep(
    headline: &CellTable,
    headline_alpha: f64,
    sweep: &[Cell],
) -> Result<Vec<SweepPoint>> {
    if let Some(c) = sweep.iter().find(|c| !SWEPT.contains(&c.arm)) {
        return Err(AnalysisError::InvalidInput {
            statistic: "α sweep",
            reason: format!(
                "{}: only B and the controls matched to it (C, D, placebo) are swept over α, \
                 but this row is arm {} at α {:?}",
                c.origin,
                c.arm,
                c.alpha.unwrap_or(f64::NAN)
            ),
        });
    }
    let sweep: Vec<Cell> = sweep.iter().filter(|c| c.arm == Arm::B).cloned().collect();
    let sweep = &sweep[..];
    let a_failed = |task: &str, seed: i64| -> Option<bool> {
        headline
            .by_key
            .get(&(task.to_string(), seed))
            .and_then(|m| m.get(&Arm::A))
            .and_then(|d| d.values().next())
            .map(|c| !c.success)
    };
    let mut seen: BTreeMap<(&str, i64, u32, u64), &str> = BTreeMap::new();
    for c in sweep {
        let key = (
            c.task.as_str(),
            c.seed,
            c.draw,
            c.alpha.unwrap_or(f64::NAN).to_bits(),
        );
        if let Some(first) = seen.insert(key, c.origin.as_str()) {
            return Err(AnalysisError::InvalidInput {
                statistic: "α sweep",
                reason: format!(
                    "{}: duplicate row for task {:?}, seed {}, arm B, draw {}, α {:?} (first at {first})",
                    c.origin, c.task, c.seed, c.draw, c.alpha
                ),
            });
        }
    }
    let mut by_alpha: BTreeMap<u64, Vec<&Cell>> = BTreeMap::new();
    for c in sweep {
        let a = c.alpha.expect("sweep rows carry an alpha");
        by_alpha.entry(a.to_bits()).or_default().push(c);
    }
    let headline_b: Vec<&Cell> = headline
        .by_key
        .values()
        .filter_map(|m| {
            m.get(&Arm::B)
                .and_then(|d| d.values().next())
                .map(Box::as_ref)
        })
        .collect();
    by_alpha
        .entry(headline_alpha.to_bits())
        .or_insert(headline_b);
    let mut points = Vec::new();
    for (bits, cells) in by_alpha {
        let alpha = f64::from_bits(bits);
        let (mut n, mut recovered) = (0u64, 0u64);
        let (mut steps, mut strong, mut complete) = (0u64, 0u64, true);
        for c in &cells {
            if a_failed(&c.task, c.seed) == Some(true) {
                n += 1;
                recovered += c.success as u64;
            }
            match (c.steps, c.strong_steps) {
                (Some(s), Some(k)) => {
                    steps += s;
                    strong += k;
                }
                _ => complete = false,
            }
        }
        points.push(SweepPoint {
            alpha,
            duty_cycle: (complete && steps > 0).then(|| strong as f64 / steps as f64),
            episodes: cells.len() as u64,
            headline: alpha == headline_alpha,
            n_a_fail: n,
            recovered,
            rtr: (n > 0).then(|| recovered as f64 / n as f64),
            rtr_wilson: wilson(recovered, n).map(|i| [i.lo, i.hi]),
        });
    }
    Ok(points)
}
