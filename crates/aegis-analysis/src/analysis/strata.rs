//! Difficulty strata (design §5.3): each pairing unit's stratum, from the
//! table or from terciles of A's per-task success, and the primary contrasts
//! within each stratum with their discordant-pair floors (design §5.2).

use std::collections::BTreeMap;

use super::primary::{contrast, pool_of, Contrast, PRIMARY_ARMS};
use super::{finite, AnalysisConfig, Outcomes};
use crate::cells::{Arm, CellTable, Stratum};
use crate::error::{AnalysisError, Result};
use crate::summary::{Deviation, StratumContrast, StratumSummary};

/// Assigns each pairing unit a stratum: from the table's `stratum` column, or
/// (recorded as a deviation) from terciles of A's per-task success.
pub(super) fn assign(
    table: &CellTable,
    deviations: &mut Vec<Deviation>,
) -> Result<Vec<Option<Stratum>>> {
    let mut from_column = Vec::with_capacity(table.by_key.len());
    let mut any = false;
    let mut missing = false;
    for (key, arms) in &table.by_key {
        let mut found: Option<(Stratum, &str)> = None;
        for cell in arms.values().flat_map(|d| d.values()) {
            match (cell.stratum, found) {
                (Some(s), None) => found = Some((s, &cell.origin)),
                (Some(s), Some((f, origin))) if s != f => {
                    return Err(AnalysisError::InvalidInput {
                        statistic: "cell table",
                        reason: format!(
                            "{}: task {:?} seed {} is stratum {} here but {} at {origin}",
                            cell.origin,
                            key.0,
                            key.1,
                            s.as_str(),
                            f.as_str()
                        ),
                    })
                }
                _ => {}
            }
        }
        any |= found.is_some();
        missing |= found.is_none();
        from_column.push(found.map(|(s, _)| s));
    }
    if any && !missing {
        return Ok(from_column);
    }
    if any && missing {
        return Err(AnalysisError::InvalidInput {
            statistic: "cell table",
            reason: "the stratum column is filled for some cells and empty for others".into(),
        });
    }
    // Terciles of A's per-task success, by the pilot's rule (`Stratum::tercile`).
    let mut per_task: BTreeMap<&str, (u64, u64)> = BTreeMap::new();
    for ((task, _), arms) in &table.by_key {
        if let Some(c) = super::first_draw(arms, Arm::A) {
            let e = per_task.entry(task.as_str()).or_default();
            e.0 += c.success as u64;
            e.1 += 1;
        }
    }
    let mut tasks: Vec<(&str, f64)> = per_task
        .iter()
        .map(|(t, (s, n))| (*t, *s as f64 / *n as f64))
        .collect();
    tasks.sort_by(|a, b| b.1.total_cmp(&a.1).then(a.0.cmp(b.0)));
    let assign: BTreeMap<&str, Stratum> = tasks
        .iter()
        .enumerate()
        .map(|(rank, (t, _))| (*t, Stratum::tercile(rank, tasks.len())))
        .collect();
    deviations.push(Deviation {
        effect: "strata are estimated from the same episodes they stratify".into(),
        source: None,
        what: "difficulty strata computed from this table's arm A (terciles of per-task success), not frozen from a pilot".into(),
        why: "the cell table has no stratum column".into(),
    });
    Ok(table
        .by_key
        .keys()
        .map(|(t, _)| assign.get(t.as_str()).copied())
        .collect())
}

/// The primary contrasts within each stratum, keyed by stratum name (all
/// three, in a map): B>A on the stratum's cells, B>C and B>D on its share of
/// the A-failing `pool`.
pub(super) fn strata(
    o: &Outcomes,
    pool: &[usize],
    stratum_of: &[Option<Stratum>],
    cfg: &AnalysisConfig,
) -> BTreeMap<String, StratumSummary> {
    let mut out = BTreeMap::new();
    for s in Stratum::ALL {
        let spool: Vec<usize> = pool
            .iter()
            .copied()
            .filter(|&i| stratum_of[i] == Some(s))
            .collect();
        let scells: Vec<usize> = (0..o.keys.len())
            .filter(|&i| stratum_of[i] == Some(s))
            .collect();
        let contrasts: Vec<Contrast> = PRIMARY_ARMS
            .into_iter()
            .filter_map(|other| {
                contrast(o, pool_of(other, &scells, &spool), other, cfg, s.as_str())
            })
            .collect();
        let primary: Vec<StratumContrast> = contrasts
            .iter()
            .map(|c| within(c, cfg.floor_discordant))
            .collect();
        out.insert(
            s.as_str().into(),
            StratumSummary {
                floor_met: !primary.is_empty() && primary.iter().all(|c| c.floor_met),
                n_a_fail: spool.len() as u64,
                n_cells: stratum_of.iter().filter(|x| **x == Some(s)).count() as u64,
                primary,
            },
        );
    }
    out
}

/// One contrast within a stratum, judged against the discordant-pair floor.
fn within(c: &Contrast, floor_discordant: u64) -> StratumContrast {
    let met = c.pairs.b_wins + c.pairs.other_wins >= floor_discordant;
    StratumContrast {
        b_wins: c.pairs.b_wins,
        // Below the floor only exact / mid-P are reported (design §5.2).
        ci: if met { c.ci } else { None },
        diff: finite(c.diff),
        floor_met: met,
        mid_p: c.mid_p,
        n_pairs: c.pairs.n,
        name: c.name.clone(),
        other_wins: c.pairs.other_wins,
        p: c.p,
        test: c.test,
        tested: true,
        verdict: if !met {
            "below the discordant-pair floor: exact / mid-P only, not a within-stratum confirmation"
        } else if c.diff > 0.0 {
            "gain > 0 within the stratum"
        } else {
            "no gain within the stratum"
        }
        .into(),
    }
}
