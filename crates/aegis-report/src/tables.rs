//! The tables of design §7, built from `summary.json`.

use std::path::Path;

use serde_json::Value;

use crate::{ReportError, Result, Table};

/// A p-value for people: four decimals, or scientific below 0.001.
fn p(v: &Value) -> String {
    match v.as_f64() {
        Some(x) if x < 1e-3 => format!("{x:.2e}"),
        Some(x) => format!("{x:.4}"),
        None => "—".into(),
    }
}

fn num(v: &Value, digits: usize) -> String {
    v.as_f64()
        .map_or_else(|| "—".into(), |x| format!("{x:.digits$}"))
}

fn int(v: &Value) -> String {
    v.as_i64().map_or_else(|| "—".into(), |x| x.to_string())
}

fn interval(v: &Value, digits: usize) -> String {
    match (
        v.get(0).and_then(Value::as_f64),
        v.get(1).and_then(Value::as_f64),
    ) {
        (Some(lo), Some(hi)) => format!("[{lo:.digits$}, {hi:.digits$}]"),
        _ => "—".into(),
    }
}

fn yes_no(v: &Value) -> String {
    match v.as_bool() {
        Some(true) => "yes".into(),
        Some(false) => "no".into(),
        None => "—".into(),
    }
}

/// A ratio of strong steps, or `undefined`.
fn ratio(v: &Value) -> String {
    v.as_f64()
        .map_or_else(|| "undefined".into(), |x| format!("{x:.3}"))
}

/// Whether a contrast (or an arm against B) is budget-matched, in words: the
/// `budget` entry of `summary.json` (`—` when the summary predates it).
pub(crate) fn budget_label(b: &Value) -> String {
    match b["matched"].as_bool() {
        None => "—".into(),
        Some(true) => format!("matched (ratio {})", ratio(&b["ratio_a_fail"])),
        // An arm that cannot spend B's strong steps by design (A is the
        // weak-only floor): not matched, and not a defect.
        Some(false) if b["note"].is_string() => format!(
            "not budget-matched ({})",
            b["note"].as_str().unwrap_or_default()
        ),
        Some(false) => format!("not budget-matched (ratio {})", ratio(&b["ratio_a_fail"])),
    }
}

fn contrast_row(c: &Value, adjusted_key: &str) -> Vec<String> {
    vec![
        c["name"].as_str().unwrap_or("?").to_string(),
        c["test"].as_str().unwrap_or("?").to_string(),
        int(&c["b_wins"]),
        int(&c["other_wins"]),
        p(&c["p"]),
        p(&c["mid_p"]),
        p(&c[adjusted_key]),
        num(&c["diff"], 3),
        interval(&c["ci"], 3),
        yes_no(&c["won"]),
        budget_label(&c["budget"]),
    ]
}

/// The net benefit's row of the confirm-rtr table: over all cells, B-recovered
/// against B-disrupted cells (secondary family, BH).
fn net_benefit_row(n: &Value) -> Vec<String> {
    vec![
        format!(
            "net benefit B vs A (all {} cells, secondary, BH)",
            int(&n["n_cells"])
        ),
        n["test"].as_str().unwrap_or("mcnemar").to_string(),
        int(&n["recovered"]),
        int(&n["disrupted"]),
        p(&n["p"]),
        p(&n["mid_p"]),
        p(&n["p_bh"]),
        "—".into(),
        "—".into(),
        yes_no(&n["won"]),
        "—".into(),
    ]
}

/// `a_fail / all` of one key of the two budget pools.
fn pools(a: &Value, key: &[&str]) -> String {
    let get = |pool: &str| {
        key.iter()
            .fold(&a[pool], |v, k| &v[*k])
            .as_u64()
            .map_or_else(|| "—".into(), |x| x.to_string())
    };
    format!("{} / {}", get("a_fail"), get("all"))
}

/// The budget-parity table: strong steps per arm beside B's.
fn budget_table(s: &Value) -> Table {
    let b = &s["budget"];
    let rows = b["arms"]
        .as_object()
        .into_iter()
        .flatten()
        .map(|(arm, a)| {
            vec![
                arm.clone(),
                int(&a["a_fail"]["n_cells"]),
                int(&a["a_fail"]["strong_steps"]),
                int(&a["a_fail"]["b_strong_steps"]),
                ratio(&a["ratio_a_fail"]),
                int(&a["all"]["n_cells"]),
                int(&a["all"]["strong_steps"]),
                int(&a["all"]["b_strong_steps"]),
                ratio(&a["ratio_all"]),
                pools(a, &["planned_strong_steps"]),
                pools(a, &["unspent", "success"]),
                pools(a, &["unspent", "failure"]),
                pools(a, &["unspent", "horizon"]),
                budget_label(a),
            ]
        })
        .collect();
    Table {
        name: "budget".into(),
        caption: format!(
            "Budget parity: each arm's strong steps beside B's over the cells where both ran (first draw of each), \
             on the A-failing pool and on all cells, and their ratio; planned and unspent strong steps (not run because the \
             episode ended by success, by a terminal failure, or was cut by T) as A-failing / all, — where the cell table \
             does not record them; budget-matched = the A-failing ratio lies in the pre-registered tolerance {}",
            interval(&b["tolerance"], 2)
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
pub fn build_tables(s: &Value) -> Vec<Table> {
    let columns = |names: &[&str]| names.iter().map(|n| n.to_string()).collect::<Vec<_>>();
    let mut rows: Vec<Vec<String>> = Vec::new();
    for c in s["primary"].as_array().into_iter().flatten() {
        rows.push(contrast_row(c, "p_holm"));
        // The net benefit beside B>A, which cannot fail on A's failing pool.
        if c["name"] == "B>A" && s["net_benefit"]["tested"] == true {
            rows.push(net_benefit_row(&s["net_benefit"]));
        }
    }
    rows.extend(s["secondary"].as_array().into_iter().flatten().map(|c| {
        let mut r = contrast_row(c, "p_bh");
        r[0] = format!("{} (secondary, BH)", r[0]);
        r
    }));
    let confirm = Table {
        name: "confirm-rtr".into(),
        caption: format!(
            "Recovered-task rate on the {} A-failing cells: one-sided exact tests (primary family Holm-adjusted, secondary BH), \
             RTR difference B − other with a paired bootstrap 95% CI over whole cells; won = adjusted p below its level (Holm 0.05, BH 0.10) and CI > 0. \
             The net benefit counts, over all cells, A-failures B recovered (B wins) against A-successes B disrupted (other wins); it is won on its BH p alone. \
             budget: whether the other arm's strong steps over B's on the A-failing pool lie in the pre-registered tolerance; \
             a contrast outside it is tested all the same but is not budget-matched",
            int(&s["n_a_fail"])
        ),
        columns: columns(&["contrast", "test", "B wins", "other wins", "p", "mid-P", "adjusted p", "RTR diff", "95% CI", "won", "budget"]),
        rows,
    };

    let harm_rows: Vec<Vec<String>> = s["arms"]
        .as_object()
        .into_iter()
        .flatten()
        .map(|(arm, a)| {
            vec![
                arm.clone(),
                int(&a["n"]),
                num(&a["marginal"], 3),
                // Clopper–Pearson for small cells, Wilson otherwise (the analysis names which).
                if a["marginal_interval"] == "clopper_pearson" {
                    format!("{} CP", interval(&a["clopper_pearson"], 3))
                } else {
                    interval(&a["wilson"], 3)
                },
                int(&a["recovered"]),
                num(&a["rtr"], 3),
                interval(&a["rtr_wilson"], 3),
                int(&a["preserved"]),
                int(&a["disrupted"]),
                num(&a["recover_disrupt"], 2),
                int(&a["net"]),
                num(&a["duty_cycle"], 3),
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
    for (name, st) in s["strata"].as_object().into_iter().flatten() {
        for c in st["primary"].as_array().into_iter().flatten() {
            strata_rows.push(vec![
                name.clone(),
                c["name"].as_str().unwrap_or("?").to_string(),
                int(&st["n_a_fail"]),
                int(&c["b_wins"]),
                int(&c["other_wins"]),
                p(&c["p"]),
                p(&c["mid_p"]),
                num(&c["diff"], 3),
                interval(&c["ci"], 3),
                yes_no(&c["floor_met"]),
            ]);
        }
    }
    let strata = Table {
        name: "strata".into(),
        caption: "Within-stratum contrasts; below the discordant-pair floor only exact / mid-P are reported, \
                  never as within-stratum confirmation"
            .into(),
        columns: columns(&["stratum", "contrast", "A-failing", "B wins", "other wins", "p", "mid-P", "RTR diff", "95% CI", "floor met"]),
        rows: strata_rows,
    };

    let kill = Table {
        name: "kill".into(),
        caption: "Kill criteria (pre-registered): triggered, and why".into(),
        columns: columns(&["criterion", "triggered", "why"]),
        rows: s["kill"]
            .as_object()
            .into_iter()
            .flatten()
            .map(|(k, v)| {
                vec![
                    k.clone(),
                    yes_no(&v["triggered"]),
                    v["why"].as_str().unwrap_or("").to_string(),
                ]
            })
            .collect(),
    };

    let deviations = Table {
        name: "deviations".into(),
        caption: "Deviations from the pre-registration: what, why, effect".into(),
        columns: columns(&["what", "why", "effect"]),
        rows: s["deviations"]
            .as_array()
            .into_iter()
            .flatten()
            .map(|d| {
                ["what", "why", "effect"]
                    .iter()
                    .map(|k| d[*k].as_str().unwrap_or("").to_string())
                    .collect()
            })
            .collect(),
    };
    let mut out = vec![confirm, harm];
    if s["budget"]["arms"].is_object() {
        out.push(budget_table(s));
    }
    out.extend([strata, kill, deviations]);
    out
}

/// Writes every table as `NAME.csv`, `NAME.md` and `NAME.tex` into `dir`.
pub fn write_tables(s: &Value, dir: &Path) -> Result<()> {
    for t in build_tables(s) {
        for (ext, text) in [
            ("csv", t.to_csv()),
            ("md", t.to_markdown()),
            ("tex", t.to_latex()),
        ] {
            let path = dir.join(format!("{}.{ext}", t.name));
            std::fs::write(&path, text).map_err(|source| ReportError::Io { path, source })?;
        }
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;
    use serde_json::json;

    fn names(s: &Value) -> Vec<String> {
        build_tables(s).into_iter().map(|t| t.name).collect()
    }

    /// A summary written before budget parity existed still renders: no
    /// budget table, and "—" in the confirm-rtr budget column.
    #[test]
    fn a_summary_without_budget_parity_still_renders() {
        let s = json!({"primary": [{"name": "B>C", "won": true}], "arms": {}, "strata": {}, "kill": {}});
        assert_eq!(
            names(&s),
            ["confirm-rtr", "harm", "strata", "kill", "deviations"]
        );
        let confirm = &build_tables(&s)[0];
        assert_eq!(confirm.columns.last().unwrap(), "budget");
        assert_eq!(confirm.rows[0].last().unwrap(), "—");
    }

    #[test]
    fn budget_labels_name_the_reason() {
        let matched = json!({"matched": true, "ratio_a_fail": 0.991});
        assert_eq!(budget_label(&matched), "matched (ratio 0.991)");
        let short = json!({"matched": false, "ratio_a_fail": 0.86});
        assert_eq!(budget_label(&short), "not budget-matched (ratio 0.860)");
        let undefined = json!({"matched": false, "ratio_a_fail": null});
        assert_eq!(
            budget_label(&undefined),
            "not budget-matched (ratio undefined)"
        );
        let floor = json!({"matched": false, "ratio_a_fail": 0.0, "note": "weak-only floor"});
        assert_eq!(budget_label(&floor), "not budget-matched (weak-only floor)");
    }

    #[test]
    fn the_budget_table_and_the_net_benefit_row() {
        let s = json!({
            "primary": [{"name": "B>A", "won": true}, {"name": "B>C", "won": false}],
            "net_benefit": {"tested": true, "test": "mcnemar", "n_cells": 120, "recovered": 37,
                            "disrupted": 21, "p": 0.024, "mid_p": 0.018, "p_bh": 0.024, "won": true},
            "budget": {"tolerance": [0.95, 1.05], "arms": {"C": {
                "a_fail": {"n_cells": 40, "strong_steps": 1080, "b_strong_steps": 1200, "planned_strong_steps": 1200,
                           "unspent": {"success": 22, "failure": null, "horizon": 0}},
                "all": {"n_cells": 60, "strong_steps": 1620, "b_strong_steps": 1800, "planned_strong_steps": 1800,
                        "unspent": {"success": 62, "failure": null, "horizon": 0}},
                "ratio_a_fail": 0.9, "ratio_all": 0.9, "matched": false, "note": null}}},
        });
        assert_eq!(
            names(&s),
            [
                "confirm-rtr",
                "harm",
                "budget",
                "strata",
                "kill",
                "deviations"
            ]
        );
        let tables = build_tables(&s);
        let names_in_order: Vec<&str> = tables[0].rows.iter().map(|r| r[0].as_str()).collect();
        assert_eq!(
            names_in_order,
            [
                "B>A",
                "net benefit B vs A (all 120 cells, secondary, BH)",
                "B>C"
            ]
        );
        assert_eq!(tables[0].rows[1][2..5], ["37", "21", "0.0240"]);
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
                "not budget-matched (ratio 0.900)"
            ]
        );
        assert!(budget.caption.contains("[0.95, 1.05]"));
    }
}
