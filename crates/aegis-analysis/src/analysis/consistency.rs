//! Cross-table identities between the per-arm marginals and the paired
//! contrasts; a failure is a bug in this analysis, so it errors.

use std::collections::BTreeMap;

use super::primary::Contrast;
use crate::cells::Arm;
use crate::error::{AnalysisError, Result};
use crate::summary::{ArmSummary, ConsistencyCheck};

/// Checks every identity that the tables allow: per contrast whose arms
/// cover the same A-failing cells, that the paired counts add up to the
/// arms' recoveries; per arm, that its harm counts fit within its cells.
pub(super) fn consistency(
    arms: &BTreeMap<String, ArmSummary>,
    primary: &[Contrast],
    secondary: &[Contrast],
) -> Result<Vec<ConsistencyCheck>> {
    let mut checks = Vec::new();
    let arm = |a: Arm| arms.get(a.as_str());
    for c in primary.iter().chain(secondary) {
        let (Some(b), Some(other)) = (arm(c.arm), arm(c.other)) else {
            continue;
        };
        // Only comparable when both arms cover the same A-failing cells.
        if b.n_a_fail_paired != c.pairs.n || other.n_a_fail_paired != c.pairs.n {
            continue;
        }
        let both_from_b = b.recovered as i64 - c.pairs.b_wins as i64;
        let ok = both_from_b == c.pairs.both as i64
            && other.recovered == c.pairs.both + c.pairs.other_wins
            && both_from_b >= 0;
        checks.push(ConsistencyCheck {
            check: format!(
                "{}: {} recovered − {} wins = both recover = {} recovered − {} wins",
                c.name, c.arm, c.arm, c.other, c.other
            ),
            ok,
        });
        if !ok {
            return Err(AnalysisError::InvalidInput {
                statistic: "consistency",
                reason: format!(
                    "internal tables disagree for {}: this is a bug in the analysis",
                    c.name
                ),
            });
        }
    }
    for (name, a) in arms {
        let ok = a.recovered <= a.n_a_fail_paired
            && a.n_a_fail_paired + a.preserved + a.disrupted <= a.n;
        checks.push(ConsistencyCheck {
            check: format!(
                "{name}: recovered ≤ paired A-failing; pool + preserved + disrupted ≤ n"
            ),
            ok,
        });
    }
    Ok(checks)
}
