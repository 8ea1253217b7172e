//! The tables of design §7, built from the typed `summary.json`.

use std::path::Path;

use aegis_analysis::summary::{
    ArmBudget, Bounds, BudgetSums, ContrastBudget, ContrastTest, Kill, KillCriterion,
    MarginalInterval, PaperSignTest, PrimaryContrast, SecondaryContrast,
};
use aegis_analysis::Summary;

use crate::{ReportError, Result, Table};

/// A p-value for people: four decimals, or scientific below 0.001.
fn p(v: impl Into<Option<f64>>) -> String {
    match v.into() {
        Some(x) if x < 1e-3 => format!("{x:.2e}"),
        Some(x) => format!("{x:.4}"),
        None => "—".into(),
    }
}

fn num(v: Option<f64>, digits: usize) -> String {
    v.map_or_else(|| "—".into(), |x| format!("{x:.digits$}"))
}

/// A count, or `—` when it is unknown (null in the summary).
fn count(v: Option<u64>) -> String {
    v.map_or_else(|| "—".into(), |x| x.to_string())
}

fn interval(v: Option<Bounds>, digits: usize) -> String {
    match v {
        Some([lo, hi]) => format!("[{lo:.digits$}, {hi:.digits$}]"),
        None => "—".into(),
    }
}

fn yes_no(v: impl Into<Option<bool>>) -> String {
    match v.into() {
        Some(true) => "yes".into(),
        Some(false) => "no".into(),
        None => "—".into(),
    }
}

/// A ratio of strong steps, or `undefined`.
fn ratio(v: Option<f64>) -> String {
    v.map_or_else(|| "undefined".into(), |x| format!("{x:.3}"))
}

/// The test's name as `summary.json` writes it.
fn test_name(t: ContrastTest) -> &'static str {
    match t {
        ContrastTest::Binomial => "binomial",
        ContrastTest::Mcnemar => "mcnemar",
    }
}

/// The kill criteria in the order `summary.json` lists them.
pub(crate) fn kill_criteria(k: &Kill) -> [(&'static str, &KillCriterion); 5] {
    [
        ("K0", &k.k0),
        ("K1", &k.k1),
        ("K2", &k.k2),
        ("K3", &k.k3),
        ("K4", &k.k4),
    ]
}

/// Whether a contrast (or an arm against B) is budget-matched, in words,
/// from the `matched`, `note` and `ratio_a_fail` of its `budget` entry.
/// The budget label from both ratios it is decided from: the A-failing pool's
/// and all cells'.
pub(crate) fn budget_label(
    matched: bool,
    note: Option<&str>,
    ratio_a_fail: Option<f64>,
    ratio_all: Option<f64>,
) -> String {
    let ratios = format!(
        "ratio {} A-failing, {} all cells",
        ratio(ratio_a_fail),
        ratio(ratio_all)
    );
    match (matched, note) {
        (true, _) => format!("matched ({ratios})"),
        // An arm that cannot spend B's strong steps by design (A is the
        // weak-only floor): not matched, and not a defect.
        (false, Some(note)) => format!("not budget-matched ({note})"),
        (false, None) => format!("not budget-matched ({ratios})"),
    }
}

fn contrast_budget_label(b: &ContrastBudget) -> String {
    budget_label(b.matched, b.note.as_deref(), b.ratio_a_fail, b.ratio_all)
}

fn arm_budget_label(b: &ArmBudget) -> String {
    budget_label(b.matched, b.note.as_deref(), b.ratio_a_fail, b.ratio_all)
}

/// One row of the confirm-rtr table: a primary (Holm) or secondary (BH) contrast.
struct ContrastRow<'a> {
    name: &'a str,
    test: ContrastTest,
    b_wins: Option<u64>,
    other_wins: Option<u64>,
    p: f64,
    mid_p: f64,
    /// Holm-adjusted for the primary family, BH-adjusted for the secondary.
    adjusted: f64,
    diff: Option<f64>,
    ci: Option<Bounds>,
    won: bool,
    budget: &'a ContrastBudget,
    /// False for a primary contrast whose arm did not run.
    tested: bool,
}

impl<'a> From<&'a PrimaryContrast> for ContrastRow<'a> {
    fn from(c: &'a PrimaryContrast) -> Self {
        ContrastRow {
            name: &c.name,
            test: c.test,
            b_wins: c.b_wins,
            other_wins: c.other_wins,
            p: c.p,
            mid_p: c.mid_p,
            adjusted: c.p_holm,
            diff: c.diff,
            ci: c.ci,
            won: c.won,
            budget: &c.budget,
            tested: c.tested,
        }
    }
}

impl<'a> From<&'a SecondaryContrast> for ContrastRow<'a> {
    fn from(c: &'a SecondaryContrast) -> Self {
        ContrastRow {
            name: &c.name,
            test: c.test,
            b_wins: Some(c.b_wins),
            other_wins: Some(c.other_wins),
            p: c.p,
            mid_p: c.mid_p,
            adjusted: c.p_bh,
            diff: c.diff,
            ci: c.ci,
            won: c.won,
            budget: &c.budget,
            tested: true,
        }
    }
}

impl ContrastRow<'_> {
    fn cells(&self) -> Vec<String> {
        if !self.tested {
            let mut row = vec![self.name.to_string(), test_name(self.test).to_string()];
            row.extend(std::iter::repeat_n("—".to_string(), 7));
            row.push("not tested".into());
            row.push("—".into());
            return row;
        }
        vec![
            self.name.to_string(),
            test_name(self.test).to_string(),
            count(self.b_wins),
            count(self.other_wins),
            p(self.p),
            p(self.mid_p),
            p(self.adjusted),
            num(self.diff, 3),
            interval(self.ci, 3),
            yes_no(self.won),
            contrast_budget_label(self.budget),
        ]
    }
}

/// The paper's B>A beside the family: the sign test of B's recoveries on A's
/// failing pool, which cannot fail (A wins none of its own failures).
fn paper_sign_test_row(t: &PaperSignTest) -> Vec<String> {
    vec![
        format!(
            "B>A as the paper tests it (sign test on the {} A-failing cells; cannot fail, not in the family)",
            t.n_pairs
        ),
        test_name(t.test).to_string(),
        count(t.recovered),
        "0".into(),
        p(t.p),
        p(t.mid_p),
        "—".into(),
        "—".into(),
        "—".into(),
        "—".into(),
        "—".into(),
    ]
}

/// `a_fail / all` of one sum of the two budget pools.
fn pools(a: &ArmBudget, get: impl Fn(&BudgetSums) -> Option<u64>) -> String {
    format!("{} / {}", count(get(&a.a_fail)), count(get(&a.all)))
}

/// The budget-parity table: strong steps per arm beside B's.
fn budget_table(s: &Summary) -> Table {
    let b = &s.budget;
    let rows = b
        .arms
        .iter()
        .map(|(arm, a)| {
            vec![
                arm.clone(),
                a.a_fail.n_cells.to_string(),
                count(a.a_fail.strong_steps),
                count(a.a_fail.b_strong_steps),
                ratio(a.ratio_a_fail),
                a.all.n_cells.to_string(),
                count(a.all.strong_steps),
                count(a.all.b_strong_steps),
                ratio(a.ratio_all),
                pools(a, |p| p.planned_strong_steps),
                pools(a, |p| p.unspent.success),
                pools(a, |p| p.unspent.failure),
                pools(a, |p| p.unspent.horizon),
                arm_budget_label(a),
            ]
        })
        .collect();
    Table {
        name: "budget".into(),
        caption: format!(
            "Budget parity: each arm's strong steps beside B's over the cells where both ran (first draw of each), \
             on the A-failing pool and on all cells, and their ratio; planned and unspent strong steps (not run because the \
             episode ended by success, by a terminal failure, or was cut by T) as A-failing / all, — where the cell table \
             does not record them; budget-matched = the A-failing and the all-cell ratios both lie in the pre-registered tolerance {}",
            interval(Some(b.tolerance), 2)
        ),
        columns: [
            "arm",
            "A-failing cells",
            "strong (A-failing)",
            "B strong (A-failing)",
            "ratio (A-failing)",
            "cells",
            "strong (all)",
            "B strong (all)",
            "ratio (all)",
            "planned",
            "unspent: success",
            "unspent: failure",
            "unspent: horizon",
            "budget",
        ]
        .iter()
        .map(|c| c.to_string())
        .collect(),
        rows,
    }
}

/// Every table the summary supports, in report order.
pub fn build_tables(s: &Summary) -> Vec<Table> {
    let columns = |names: &[&str]| names.iter().map(|n| n.to_string()).collect::<Vec<_>>();
    let mut rows: Vec<Vec<String>> = Vec::new();
    for c in &s.primary {
        let mut row = ContrastRow::from(c).cells();
        if c.name == "B>A" {
            row[0] = format!("B>A (net benefit, all {} cells)", c.n_pairs);
        }
        rows.push(row);
        // The paper's B>A beside the family's, which it replaces.
        if c.name == "B>A" && s.paper_sign_test.tested {
            rows.push(paper_sign_test_row(&s.paper_sign_test));
        }
    }
    rows.extend(s.secondary.iter().map(|c| {
        let mut r = ContrastRow::from(c).cells();
        r[0] = if c.name.starts_with("placebo>") {
            format!("{} (fairness of the controls, secondary, BH)", r[0])
        } else {
            format!("{} (secondary, BH)", r[0])
        };
        r
    }));
    let confirm = Table {
        name: "confirm-rtr".into(),
        caption: format!(
            "Recovered-task rate on the {} A-failing cells: one-sided exact McNemar tests (primary family Holm-adjusted, secondary BH), \
             RTR difference B − other with a paired bootstrap 95% CI over whole cells; won = adjusted p below its level (Holm {}, BH {}), \
             decided by the test alone, with the interval beside it. \
             B>A is B's net benefit over all cells: A-failures B recovered (B wins) against A-successes B disrupted (other wins), \
             and its difference is B's success rate minus A's; the paper's sign test on A's failing pool follows it, outside the family, \
             since B is A until its first fire and that test cannot fail. \
             budget: whether the other arm's strong steps over B's, on the A-failing pool and over all cells, both lie in the pre-registered tolerance; \
             a contrast outside it is tested all the same but is not budget-matched",
            s.n_a_fail, s.settings.fwer, s.settings.fdr
        ),
        columns: columns(&["contrast", "test", "B wins", "other wins", "p", "mid-P", "adjusted p", "RTR diff", "95% CI", "won", "budget"]),
        rows,
    };

    let harm_rows: Vec<Vec<String>> = s
        .arms
        .iter()
        .map(|(arm, a)| {
            vec![
                arm.clone(),
                a.n.to_string(),
                num(a.marginal, 3),
                // Clopper–Pearson for small cells, Wilson otherwise (the analysis names which).
                match a.marginal_interval {
                    MarginalInterval::ClopperPearson => {
                        format!("{} CP", interval(a.clopper_pearson, 3))
                    }
                    MarginalInterval::Wilson => interval(a.wilson, 3),
                },
                a.recovered.to_string(),
                num(a.rtr, 3),
                interval(a.rtr_wilson, 3),
                a.preserved.to_string(),
                a.disrupted.to_string(),
                num(a.recover_disrupt, 2),
                a.net.to_string(),
                num(a.duty_cycle, 3),
            ]
        })
        .collect();
    let harm = Table {
        name: "harm".into(),
        caption: "Per arm against A: marginal success (Wilson 95%; CP marks Clopper–Pearson for small cells), A-failures recovered (RTR, Wilson 95%), \
                  A-successes preserved and disrupted, recover:disrupt, net, and the step-weighted strong duty cycle"
            .into(),
        columns: columns(&[
            "arm", "n", "success", "95% CI", "recovered", "RTR", "RTR Wilson 95%", "preserved", "disrupted",
            "recover:disrupt", "net", "duty cycle",
        ]),
        rows: harm_rows,
    };

    let mut strata_rows = Vec::new();
    // Easy, medium, hard, then any other name in its own order.
    let rank = |n: &str| {
        ["easy", "medium", "hard"]
            .iter()
            .position(|k| *k == n)
            .unwrap_or(3)
    };
    let mut ordered: Vec<_> = s.strata.iter().collect();
    ordered.sort_by_key(|(name, _)| rank(name));
    for (name, st) in ordered {
        for c in &st.primary {
            strata_rows.push(vec![
                name.clone(),
                c.name.clone(),
                st.n_a_fail.to_string(),
                c.b_wins.to_string(),
                c.other_wins.to_string(),
                p(c.p),
                p(c.mid_p),
                num(c.diff, 3),
                interval(c.ci, 3),
                yes_no(c.floor_met),
            ]);
        }
    }
    let strata = Table {
        name: "strata".into(),
        caption: "Within-stratum contrasts; below the discordant-pair floor only exact / mid-P are reported, \
                  never as within-stratum confirmation (on a small grid such as the demo's, strata below the \
                  floor, flagged UNDERPOWERED in the power note, are expected)"
            .into(),
        columns: columns(&["stratum", "contrast", "A-failing", "B wins", "other wins", "p", "mid-P", "RTR diff", "95% CI", "floor met"]),
        rows: strata_rows,
    };

    let kill = Table {
        name: "kill".into(),
        caption: "Kill criteria (pre-registered): triggered, and why".into(),
        columns: columns(&["criterion", "triggered", "why"]),
        rows: kill_criteria(&s.kill)
            .into_iter()
            .map(|(k, v)| vec![k.to_string(), yes_no(v.triggered), v.why.clone()])
            .collect(),
    };

    let deviations = Table {
        name: "deviations".into(),
        caption: "Deviations from the pre-registration: what, why, effect".into(),
        columns: columns(&["what", "why", "effect"]),
        rows: if s.deviations.is_empty() {
            vec![vec!["none".into(), String::new(), String::new()]]
        } else {
            s.deviations
                .iter()
                .map(|d| vec![d.what.clone(), d.why.clone(), d.effect.clone()])
                .collect()
        },
    };
    let mut tables = vec![confirm, harm, budget_table(s), strata, kill, deviations];
    tables.extend(timing_table(s));
    tables
}

/// Timing against budget: every contrast of B's controls and the placebo at
/// each α where they ran, against B's duty cycle there.
fn timing_table(s: &Summary) -> Option<Table> {
    let t = s.timing_budget.as_ref()?;
    let mut rows = Vec::new();
    for point in &t.points {
        let alpha = if point.headline {
            format!("{} (headline)", point.alpha)
        } else {
            point.alpha.to_string()
        };
        for c in &point.contrasts {
            rows.push(vec![
                alpha.clone(),
                num(point.b_duty_cycle, 3),
                c.name.clone(),
                point.n_a_fail.to_string(),
                format!("{}:{}", c.b_wins, c.other_wins),
                num(c.diff, 3),
                interval(c.ci, 3),
                p(c.p),
                format!("{} ({})", p(c.p_adjusted), c.adjustment),
                match (c.won, c.confirmatory) {
                    (true, true) => "won".into(),
                    (true, false) => "won (exploratory)".into(),
                    (false, _) => "not won".into(),
                },
                contrast_budget_label(&c.budget),
            ]);
        }
    }
    let reference = match &t.always_strong {
        Some(a) => format!(
            " Always-strong, the ceiling: RTR {} at duty cycle {}.",
            num(a.rtr, 3),
            num(a.duty_cycle, 3)
        ),
        None => String::new(),
    };
    Some(Table {
        name: "timing-budget".into(),
        caption: format!(
            "Timing against budget: at each α, B against C and D, and the placebo against both, \
             each control matched to that α's B; ρ_B is B's strong duty cycle there. wins = cells \
             of the A-failing pool where the first arm succeeded and the other failed, and the \
             reverse; RTR diff = the timing advantage with its paired bootstrap 95% CI. {}.{reference} {}",
            t.family, t.takeaway
        ),
        columns: ["α", "ρ_B", "contrast", "A-failing", "wins", "RTR diff", "95% CI", "p", "adjusted p", "won", "budget"]
            .iter()
            .map(|c| c.to_string())
            .collect(),
        rows,
    })
}

/// Writes every table as `NAME.csv`, `NAME.md` and `NAME.tex` into `dir`.
pub fn write_tables(s: &Summary, dir: &Path) -> Result<()> {
    for t in build_tables(s) {
        for (ext, text) in [
            ("csv", t.to_csv()),
            ("md", t.to_markdown()),
            ("tex", t.to_latex()),
        ] {
            let path = dir.join(format!("{}.{ext}", t.name));
            std::fs::write(&path, text).map_err(|io| ReportError::Io { path, io })?;
        }
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use aegis_analysis::summary::Unspent;

    use super::*;

    fn demo() -> Summary {
        Summary::from_json_str(include_str!("../tests/fixtures/demo-summary.json"))
            .expect("the demo summary parses")
    }

    /// The tables of a summary with a deviation and controls swept over α, in report order.
    const EVERY_TABLE: [&str; 7] = [
        "confirm-rtr",
        "harm",
        "budget",
        "strata",
        "kill",
        "deviations",
        "timing-budget",
    ];

    /// One row per contrast and α, the headline α marked, the adjustment and
    /// the budget label named; no table without controls at another α.
    #[test]
    fn the_timing_table_has_a_row_per_contrast_and_alpha() {
        let mut s = demo();
        let t = s
            .timing_budget
            .clone()
            .expect("the demo sweeps its controls");
        let tables = build_tables(&s);
        let table = tables.iter().find(|t| t.name == "timing-budget").unwrap();
        let contrasts: usize = t.points.iter().map(|p| p.contrasts.len()).sum();
        assert_eq!(table.rows.len(), contrasts);
        assert!(contrasts >= 8, "{contrasts}");
        let headline: Vec<&Vec<String>> = table
            .rows
            .iter()
            .filter(|r| r[0].ends_with("(headline)"))
            .collect();
        assert_eq!(headline.len(), 4);
        assert!(
            headline[0][8].contains("Holm, primary family"),
            "{:?}",
            headline[0]
        );
        let swept = table
            .rows
            .iter()
            .find(|r| !r[0].ends_with("(headline)"))
            .unwrap();
        assert!(swept[8].contains("BH, exploratory α sweep"), "{swept:?}");
        assert!(table.caption.contains(&t.takeaway));
        for r in &table.rows {
            assert!(
                r[10].starts_with("matched") || r[10].starts_with("not budget-matched"),
                "{r:?}"
            );
        }
        s.timing_budget = None;
        assert!(!names(&s).iter().any(|n| n == "timing-budget"));
    }

    fn names(s: &Summary) -> Vec<String> {
        build_tables(s).into_iter().map(|t| t.name).collect()
    }

    /// An untested contrast (its arm absent) and an empty budget block still
    /// render: "—" for the counts and the interval, and a budget table with no rows.
    #[test]
    fn an_untested_contrast_and_an_empty_budget_still_render() {
        let mut s = demo();
        s.budget.arms.clear();
        s.secondary.clear();
        s.paper_sign_test.tested = false;
        let d = &mut s.primary[2];
        assert_eq!(d.name, "B>D");
        (d.b_wins, d.other_wins, d.diff, d.ci) = (None, None, None, None);
        (d.tested, d.won) = (false, false);
        assert_eq!(names(&s), EVERY_TABLE);
        let tables = build_tables(&s);
        let confirm = &tables[0];
        assert_eq!(confirm.columns.last().unwrap(), "budget");
        assert_eq!(confirm.rows.len(), 3);
        assert_eq!(confirm.rows[2][..4], ["B>D", "mcnemar", "—", "—"]);
        assert_eq!(confirm.rows[2][7..10], ["—", "—", "not tested"]);
        // Never p = 1 for a contrast that was not run.
        assert_eq!(confirm.rows[2][4..7], ["—", "—", "—"]);
        assert!(tables[2].rows.is_empty());
    }

    #[test]
    fn strata_run_easy_medium_hard_and_no_deviations_say_none() {
        let mut s = demo();
        s.deviations.clear();
        let tables = build_tables(&s);
        let strata = tables.iter().find(|t| t.name == "strata").unwrap();
        let mut order: Vec<&str> = strata.rows.iter().map(|r| r[0].as_str()).collect();
        order.dedup();
        assert_eq!(order, ["easy", "medium", "hard"]);
        let deviations = tables.iter().find(|t| t.name == "deviations").unwrap();
        assert_eq!(deviations.rows, [["none", "", ""]]);
    }

    #[test]
    fn budget_labels_name_the_reason() {
        assert_eq!(
            budget_label(true, None, Some(0.991), Some(1.01)),
            "matched (ratio 0.991 A-failing, 1.010 all cells)"
        );
        assert_eq!(
            budget_label(false, None, Some(0.99), Some(0.80)),
            "not budget-matched (ratio 0.990 A-failing, 0.800 all cells)"
        );
        assert_eq!(
            budget_label(false, None, None, None),
            "not budget-matched (ratio undefined A-failing, undefined all cells)"
        );
        assert_eq!(
            budget_label(false, Some("weak-only floor"), Some(0.0), Some(0.0)),
            "not budget-matched (weak-only floor)"
        );
    }

    #[test]
    fn the_budget_table_and_the_paper_sign_test_row() {
        let mut s = demo();
        s.primary.truncate(2);
        assert_eq!(s.primary[1].name, "B>C");
        s.secondary.clear();
        s.primary[0].n_pairs = 120;
        s.paper_sign_test = PaperSignTest {
            mid_p: Some(0.018),
            n_pairs: 40,
            p: Some(0.024),
            recovered: Some(37),
            test: ContrastTest::Binomial,
            tested: true,
            why: None,
        };
        let sums = |n_cells, strong_steps, b_strong_steps, success| BudgetSums {
            b_strong_steps: Some(b_strong_steps),
            n_cells,
            planned_strong_steps: Some(b_strong_steps),
            ratio: Some(0.9),
            strong_steps: Some(strong_steps),
            unspent: Unspent {
                failure: None,
                horizon: Some(0),
                success: Some(success),
            },
        };
        s.budget.tolerance = [0.95, 1.05];
        s.budget.arms = [(
            "C".to_string(),
            ArmBudget {
                a_fail: sums(40, 1080, 1200, 22),
                all: sums(60, 1620, 1800, 62),
                matched: false,
                note: None,
                ratio_a_fail: Some(0.9),
                ratio_all: Some(0.9),
            },
        )]
        .into();
        assert_eq!(names(&s), EVERY_TABLE);
        let tables = build_tables(&s);
        let names_in_order: Vec<&str> = tables[0].rows.iter().map(|r| r[0].as_str()).collect();
        assert_eq!(
            names_in_order,
            [
                "B>A (net benefit, all 120 cells)",
                "B>A as the paper tests it (sign test on the 40 A-failing cells; cannot fail, not in the family)",
                "B>C"
            ]
        );
        assert_eq!(tables[0].rows[1][1..5], ["binomial", "37", "0", "0.0240"]);
        let budget = &tables[2];
        assert_eq!(budget.columns.len(), budget.rows[0].len());
        assert_eq!(
            budget.rows[0],
            [
                "C",
                "40",
                "1080",
                "1200",
                "0.900",
                "60",
                "1620",
                "1800",
                "0.900",
                "1200 / 1800",
                "22 / 62",
                "— / —",
                "0 / 0",
                "not budget-matched (ratio 0.900 A-failing, 0.900 all cells)"
            ]
        );
        assert!(budget.caption.contains("[0.95, 1.05]"));
    }
}
