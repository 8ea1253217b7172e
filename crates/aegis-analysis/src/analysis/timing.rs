//! Timing against budget (design §3.2): at every α where B's controls ran,
//! B against C and D, and the placebo against both, each control matched to
//! that α's B. It answers "timing or compute?": a probe's timing should
//! matter most when the budget is small, where a random trigger at the same
//! budget fires at the wrong steps.
//!
//! The headline α's contrasts are the confirmatory ones, read from the
//! primary (Holm) and secondary (BH) families as they were tested there. The
//! other levels are exploratory: one Benjamini–Hochberg family at the FDR over
//! all their contrasts, as the plan freezes it (`[estimand] timing`).

use std::collections::{BTreeMap, BTreeSet};

use super::primary::contrast_of;
use super::{budget, finite, first_draw, AnalysisConfig, CellAnalysis, Outcomes};
use crate::cells::{Arm, Cell, CellTable};
use crate::error::Result;
use crate::stats::benjamini_hochberg;
use crate::summary::{
    Bounds, ContrastBudget, TimingBudget, TimingContrast, TimingPoint, TimingReference,
};

/// The contrasts at each α, in report order: the timing advantages of B, then
/// the placebo's (a fair control is one the placebo cannot beat).
const CONTRASTS: [(Arm, Arm); 4] = [
    (Arm::B, Arm::C),
    (Arm::B, Arm::D),
    (Arm::Placebo, Arm::C),
    (Arm::Placebo, Arm::D),
];

/// The arms whose RTR each point reports.
const ARMS: [Arm; 4] = [Arm::B, Arm::C, Arm::D, Arm::Placebo];

const EXPLORATORY: &str = "BH, exploratory α sweep";

/// The timing-against-budget block: `None` unless a control (C, D or the
/// placebo) ran at an α other than the headline one. `headline` is the
/// headline cell table and `cells` its analysis; `sweep` holds the rows at
/// other levels (B and the controls matched to it).
pub fn timing_budget(
    headline: &CellTable,
    cells: &CellAnalysis,
    sweep: &[Cell],
    cfg: &AnalysisConfig,
    headline_alpha: f64,
) -> Result<Option<TimingBudget>> {
    let levels: BTreeSet<u64> = sweep
        .iter()
        .filter(|c| matches!(c.arm, Arm::C | Arm::D | Arm::Placebo))
        .filter_map(|c| c.alpha.map(f64::to_bits))
        .collect();
    if levels.is_empty() {
        return Ok(None);
    }
    // A is the same at every α: each level's pool is the headline A's failures.
    let a_rows: Vec<Cell> = headline
        .by_key
        .values()
        .filter_map(|m| m.get(&Arm::A))
        .flat_map(|draws| draws.values().map(|c| (**c).clone()))
        .collect();
    let mut points = vec![headline_point(headline, cells, cfg, headline_alpha)];
    for bits in levels {
        let alpha = f64::from_bits(bits);
        let mut rows = a_rows.clone();
        rows.extend(
            sweep
                .iter()
                .filter(|c| c.alpha.map(f64::to_bits) == Some(bits))
                .cloned(),
        );
        points.push(sweep_point(&CellTable::new(rows)?, alpha, cfg));
    }
    // One BH family over every exploratory contrast, at every swept level.
    let exploratory: Vec<f64> = points
        .iter()
        .filter(|p| !p.headline)
        .flat_map(|p| p.contrasts.iter().map(|c| c.p))
        .collect();
    let mut adjusted = benjamini_hochberg(&exploratory).into_iter();
    for point in points.iter_mut().filter(|p| !p.headline) {
        for c in &mut point.contrasts {
            c.p_adjusted = adjusted.next().expect("one adjusted p per contrast");
            c.won = c.p_adjusted < cfg.fdr;
        }
    }
    points.sort_by(|a, b| a.alpha.total_cmp(&b.alpha));
    let o = Outcomes::first_draws(headline);
    let pool = o.a_fail_pool();
    let always_strong = o.has(Arm::AlwaysStrong).then(|| {
        let (n, rtr) = rtr(&o, &pool, Arm::AlwaysStrong);
        TimingReference {
            duty_cycle: duty_cycle(headline, Arm::AlwaysStrong),
            n_a_fail: n,
            rtr,
        }
    });
    Ok(Some(TimingBudget {
        always_strong,
        family: format!(
            "At the headline α {headline_alpha}, B>C and B>D are the primary family (Holm at \
             FWER {}) and placebo>C and placebo>D the secondary one (BH at FDR {}), as tested \
             there; at every other α the contrasts are exploratory, one Benjamini-Hochberg \
             family at FDR {} over all of them",
            cfg.fwer, cfg.fdr, cfg.fdr
        ),
        takeaway: takeaway(&points),
        points,
    }))
}

/// The headline α's point, from the families as the headline analysis tested them.
fn headline_point(
    headline: &CellTable,
    cells: &CellAnalysis,
    cfg: &AnalysisConfig,
    alpha: f64,
) -> TimingPoint {
    let o = Outcomes::first_draws(headline);
    let pool = o.a_fail_pool();
    let parities = budget::parities(headline, &o, cfg);
    let mut contrasts = Vec::new();
    for (arm, other) in CONTRASTS {
        let name = format!("{}>{}", arm.as_str(), other.as_str());
        if arm == Arm::B {
            if let Some(c) = cells.primary.iter().find(|c| c.name == name && c.tested) {
                contrasts.push(TimingContrast {
                    adjustment: "Holm, primary family".into(),
                    b_wins: c.b_wins.unwrap_or(0),
                    budget: c.budget.clone(),
                    ci: c.ci,
                    confirmatory: true,
                    diff: c.diff,
                    n_pairs: c.n_pairs,
                    name,
                    other_wins: c.other_wins.unwrap_or(0),
                    p: c.p,
                    p_adjusted: c.p_holm,
                    won: c.won,
                });
            }
        } else if let Some(c) = cells.secondary.iter().find(|c| c.name == name) {
            contrasts.push(TimingContrast {
                adjustment: "BH, secondary family".into(),
                b_wins: c.b_wins,
                budget: c.budget.clone(),
                ci: c.ci,
                confirmatory: true,
                diff: c.diff,
                n_pairs: c.n_pairs,
                name,
                other_wins: c.other_wins,
                p: c.p,
                p_adjusted: c.p_bh,
                won: c.won,
            });
        }
    }
    TimingPoint {
        alpha,
        b_duty_cycle: duty_cycle(headline, Arm::B),
        contrasts,
        headline: true,
        n_a_fail: pool.len() as u64,
        parity: parity(&o, &parities),
        rtr: rtrs(&o, &pool),
    }
}

/// One swept α's point: its table is the headline A with that α's B and
/// controls. The adjusted p-values are filled in once every level is known.
fn sweep_point(table: &CellTable, alpha: f64, cfg: &AnalysisConfig) -> TimingPoint {
    let o = Outcomes::first_draws(table);
    let pool = o.a_fail_pool();
    let parities = budget::parities(table, &o, cfg);
    // Each level has its own bootstrap stream; the headline's are the families'.
    let tag = format!("timing@{alpha}");
    let contrasts = CONTRASTS
        .into_iter()
        .filter_map(|(arm, other)| contrast_of(&o, &pool, arm, other, cfg, &tag))
        .map(|c| TimingContrast {
            adjustment: EXPLORATORY.into(),
            b_wins: c.pairs.b_wins,
            budget: parities[&c.other].contrast(),
            ci: c.ci,
            confirmatory: false,
            diff: finite(c.diff),
            n_pairs: c.pairs.n,
            name: c.name,
            other_wins: c.pairs.other_wins,
            p: c.p,
            p_adjusted: c.p,
            won: false,
        })
        .collect();
    TimingPoint {
        alpha,
        b_duty_cycle: duty_cycle(table, Arm::B),
        contrasts,
        headline: false,
        n_a_fail: pool.len() as u64,
        parity: parity(&o, &parities),
        rtr: rtrs(&o, &pool),
    }
}

/// The budget parity against this α's B of each control that ran (C, D, the placebo).
fn parity(
    o: &Outcomes,
    parities: &BTreeMap<Arm, budget::Parity>,
) -> BTreeMap<String, ContrastBudget> {
    [Arm::C, Arm::D, Arm::Placebo]
        .into_iter()
        .filter(|a| o.has(*a) && o.has(Arm::B))
        .map(|a| (a.as_str().to_string(), parities[&a].contrast()))
        .collect()
}

/// The RTR of each of [`ARMS`] that ran.
fn rtrs(o: &Outcomes, pool: &[usize]) -> BTreeMap<String, Option<f64>> {
    ARMS.into_iter()
        .filter(|a| o.has(*a))
        .map(|a| (a.as_str().to_string(), rtr(o, pool, a).1))
        .collect()
}

/// `(A-failing cells where `arm` ran, its success rate there)`.
fn rtr(o: &Outcomes, pool: &[usize], arm: Arm) -> (u64, Option<f64>) {
    let outcomes: Vec<bool> = pool.iter().filter_map(|&i| o.get(arm, i)).collect();
    let n = outcomes.len() as u64;
    let k = outcomes.iter().filter(|s| **s).count() as f64;
    (n, (n > 0).then(|| k / n as f64))
}

/// `arm`'s strong steps over its steps, summed over the headline draw of every
/// cell; `None` when a row lacks either or there are no steps.
fn duty_cycle(table: &CellTable, arm: Arm) -> Option<f64> {
    let (mut steps, mut strong) = (0u64, 0u64);
    for m in table.by_key.values() {
        if let Some(c) = first_draw(m, arm) {
            steps += c.steps?;
            strong += c.strong_steps?;
        }
    }
    (steps > 0).then(|| strong as f64 / steps as f64)
}

/// The sentence that answers "at which budgets does timing beat compute?",
/// for B>D (the random trigger) and B>C (the scheduled control).
fn takeaway(points: &[TimingPoint]) -> String {
    let mut clauses = Vec::new();
    let mut any_above = false;
    for (name, control) in [
        ("B>D", "the random trigger D"),
        ("B>C", "the scheduled control C"),
    ] {
        let (mut above, mut not): (Vec<String>, Vec<String>) = (Vec::new(), Vec::new());
        for p in points {
            let Some(c) = p.contrasts.iter().find(|c| c.name == name) else {
                continue;
            };
            let rho = p.b_duty_cycle.map_or("ρ unknown".into(), percent);
            let label = if c.budget.matched {
                format!("{rho} (α = {})", p.alpha)
            } else {
                format!("{rho} (α = {}, not budget-matched)", p.alpha)
            };
            if lies_above_zero(c.ci) {
                above.push(label);
            } else {
                not.push(label);
            }
        }
        if above.is_empty() && not.is_empty() {
            continue;
        }
        any_above |= !above.is_empty();
        clauses.push(match (above.is_empty(), not.is_empty()) {
            (true, _) => format!(
                "against {control} at none of B's duty cycles ({})",
                listed(&not)
            ),
            (false, true) => format!(
                "against {control} at every duty cycle of B ({})",
                listed(&above)
            ),
            (false, false) => format!(
                "against {control} at B's duty cycles {}, and not at {}",
                listed(&above),
                listed(&not)
            ),
        });
    }
    if clauses.is_empty() {
        return "No timing contrast could be formed: B or its controls are absent at every α."
            .into();
    }
    let verdict = if any_above {
        ""
    } else {
        ": the probe's timing did no better than the controls at any budget tried"
    };
    format!(
        "The paired 95% interval of the timing advantage (RTR of B minus the control's, on the \
         A-failing pool) lies above 0 {}{verdict}.",
        clauses.join("; ")
    )
}

/// `a`, `a and b`, `a, b and c`.
fn listed(items: &[String]) -> String {
    match items {
        [] => String::new(),
        [one] => one.clone(),
        [rest @ .., last] => format!("{} and {last}", rest.join(", ")),
    }
}

/// Whether an interval lies wholly above 0.
fn lies_above_zero(ci: Option<Bounds>) -> bool {
    ci.is_some_and(|[lo, _]| lo > 0.0)
}

/// A duty cycle as a percentage: one decimal below 10%, none above.
fn percent(rho: f64) -> String {
    let p = rho * 100.0;
    if p < 10.0 {
        format!("{p:.1}%")
    } else {
        format!("{p:.0}%")
    }
}
