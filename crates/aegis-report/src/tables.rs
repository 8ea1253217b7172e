//! The tables of SPEC §7, built from `summary.json`.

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
    ]
}

/// Every table the summary supports, in report order.
pub fn build_tables(s: &Value) -> Vec<Table> {
    let columns = |names: &[&str]| names.iter().map(|n| n.to_string()).collect::<Vec<_>>();
    let mut rows: Vec<Vec<String>> = s["primary"]
        .as_array()
        .into_iter()
        .flatten()
        .map(|c| contrast_row(c, "p_holm"))
        .collect();
    rows.extend(s["secondary"].as_array().into_iter().flatten().map(|c| {
        let mut r = contrast_row(c, "p_bh");
        r[0] = format!("{} (secondary, BH)", r[0]);
        r
    }));
    let confirm = Table {
        name: "confirm-rtr".into(),
        caption: format!(
            "Recovered-task rate on the {} A-failing cells: one-sided exact tests (primary family Holm-adjusted, secondary BH), \
             RTR difference B − other with a paired bootstrap 95% CI over whole cells; won = adjusted p below its level (Holm 0.05, BH 0.10) and CI > 0",
            int(&s["n_a_fail"])
        ),
        columns: columns(&["contrast", "test", "B wins", "other wins", "p", "mid-P", "adjusted p", "RTR diff", "95% CI", "won"]),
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
    vec![confirm, harm, strata, kill, deviations]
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
