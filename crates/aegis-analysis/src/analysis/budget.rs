//! Budget parity (design §4): each arm's strong steps against B's, on the
//! A-failing pool and on all cells, with the planned and unspent steps.

use std::collections::BTreeMap;

use super::{first_draw, AnalysisConfig, Outcomes};
use crate::cells::{Arm, CellTable};
use crate::summary::{ArmBudget, Budget, BudgetSums, ContrastBudget, Unspent};

/// Adds `v` to a sum that stays known only while every term is.
fn add_known(sum: &mut Option<u64>, v: Option<u64>) {
    *sum = sum.zip(v).map(|(a, b)| a + b);
}

/// An arm's strong steps beside B's over the cells where both ran (first draw
/// of each), with its planned and unspent steps. A sum is `None` when any of
/// its cells leaves the column empty.
#[derive(Clone, Copy, Debug, PartialEq)]
struct Sums {
    n: u64,
    strong: Option<u64>,
    b_strong: Option<u64>,
    planned: Option<u64>,
    /// Unspent by cause: ended by success, by a terminal failure, cut by T.
    unspent: [Option<u64>; 3],
}

impl Sums {
    fn over(table: &CellTable, o: &Outcomes, arm: Arm, a_fail_only: bool) -> Sums {
        let mut acc = Sums {
            n: 0,
            strong: Some(0),
            b_strong: Some(0),
            planned: Some(0),
            unspent: [Some(0); 3],
        };
        for (i, m) in table.by_key.values().enumerate() {
            if a_fail_only && o.get(Arm::A, i) != Some(false) {
                continue;
            }
            let (Some(x), Some(b)) = (first_draw(m, arm), first_draw(m, Arm::B)) else {
                continue;
            };
            acc.n += 1;
            add_known(&mut acc.strong, x.strong_steps);
            add_known(&mut acc.b_strong, b.strong_steps);
            add_known(&mut acc.planned, x.planned_strong_steps);
            for (sum, v) in acc.unspent.iter_mut().zip([
                x.unspent_success,
                x.unspent_failure,
                x.unspent_horizon,
            ]) {
                add_known(sum, v);
            }
        }
        if acc.n == 0 {
            // Nothing to sum: no cell where both ran.
            acc.planned = None;
            acc.unspent = [None; 3];
        }
        acc
    }

    /// X's strong steps over B's; `None` when B spent nothing or a sum is unknown.
    fn ratio(&self) -> Option<f64> {
        match (self.strong, self.b_strong) {
            (Some(x), Some(b)) if b > 0 => Some(x as f64 / b as f64),
            _ => None,
        }
    }

    fn summary(&self) -> BudgetSums {
        BudgetSums {
            b_strong_steps: self.b_strong,
            n_cells: self.n,
            planned_strong_steps: self.planned,
            ratio: self.ratio(),
            strong_steps: self.strong,
            unspent: Unspent {
                failure: self.unspent[1],
                horizon: self.unspent[2],
                success: self.unspent[0],
            },
        }
    }
}

/// Budget parity of B against `other` (design §4): the strong-step ratios on
/// the A-failing pool and on all cells, the tolerance, and whether both
/// ratios lie inside it.
pub(super) struct Parity {
    a_fail: Sums,
    all: Sums,
    tolerance: (f64, f64),
    other: Arm,
}

impl Parity {
    fn new(table: &CellTable, o: &Outcomes, other: Arm, cfg: &AnalysisConfig) -> Parity {
        Parity {
            a_fail: Sums::over(table, o, other, true),
            all: Sums::over(table, o, other, false),
            tolerance: cfg.parity_tolerance,
            other,
        }
    }

    /// Matched when the ratio on the A-failing pool and the ratio over all
    /// cells both lie in the tolerance: an arm that spends B's budget on A's
    /// failures but far less (or more) elsewhere is not spending B's budget.
    fn matched(&self) -> bool {
        let (lo, hi) = self.tolerance;
        let inside = |r: Option<f64>| r.is_some_and(|r| lo <= r && r <= hi);
        inside(self.a_fail.ratio()) && inside(self.all.ratio())
    }

    /// Why an arm cannot match B's strong steps, where that is by design.
    fn note(&self) -> Option<String> {
        let note = match self.other {
            Arm::A => "weak-only floor",
            Arm::Helm => "no strong steps: HELM replans with the weak policy",
            Arm::Safe => "no strong steps: SAFE halts on a fire",
            Arm::AlwaysStrong => "strong throughout: the ceiling",
            _ => return None,
        };
        Some(note.into())
    }

    /// The `budget` entry of a contrast.
    pub(super) fn contrast(&self) -> ContrastBudget {
        ContrastBudget {
            matched: self.matched(),
            note: self.note(),
            ratio_a_fail: self.a_fail.ratio(),
            ratio_all: self.all.ratio(),
            tolerance: [self.tolerance.0, self.tolerance.1],
        }
    }

    /// The arm's entry of the top-level `budget` block.
    fn arm(&self) -> ArmBudget {
        ArmBudget {
            a_fail: self.a_fail.summary(),
            all: self.all.summary(),
            matched: self.matched(),
            note: self.note(),
            ratio_a_fail: self.a_fail.ratio(),
            ratio_all: self.all.ratio(),
        }
    }
}

/// Each arm's parity against B (every arm but B, present or not).
pub(super) fn parities(
    table: &CellTable,
    o: &Outcomes,
    cfg: &AnalysisConfig,
) -> BTreeMap<Arm, Parity> {
    Arm::ALL
        .into_iter()
        .filter(|a| *a != Arm::B)
        .map(|a| (a, Parity::new(table, o, a, cfg)))
        .collect()
}

/// The top-level budget block: every present arm other than B against B
/// (none when B is absent).
pub(super) fn budget(
    arms: &[Arm],
    parities: &BTreeMap<Arm, Parity>,
    cfg: &AnalysisConfig,
) -> Budget {
    let mut per_arm = BTreeMap::new();
    if arms.contains(&Arm::B) {
        for &arm in arms.iter().filter(|a| **a != Arm::B) {
            per_arm.insert(arm.as_str().into(), parities[&arm].arm());
        }
    }
    Budget {
        arms: per_arm,
        basis: "strong steps of each arm over B's, summed over the cells where both ran (first draw of each), on the A-failing pool and on all cells".into(),
        tolerance: [cfg.parity_tolerance.0, cfg.parity_tolerance.1],
    }
}
