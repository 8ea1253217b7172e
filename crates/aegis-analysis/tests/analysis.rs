//! The analysis on hand-built cell tables whose every count is known.

use aegis_analysis::probe_auc::{auroc_summary, AurocConfig, ScoreTable, StepScore};
use aegis_analysis::stats::{holm, mcnemar_greater};
use aegis_analysis::{analyze, AnalysisConfig, Arm, Cell, CellTable, Stratum};
use serde_json::Value;

fn cell(task: &str, seed: i64, arm: Arm, success: bool) -> Cell {
    Cell {
        task: task.into(),
        seed,
        arm,
        draw: 0,
        success,
        steps: Some(100),
        horizon: Some(280),
        strong_steps: Some(if matches!(arm, Arm::B | Arm::C | Arm::D) {
            30
        } else {
            0
        }),
        fires: Some(1),
        halted: false,
        stratum: None,
        host: None,
        compute: None,
        alpha: None,
        origin: format!("test:{task}/{seed}/{arm}"),
    }
}

/// 60 cells over 3 tasks. A fails on the first 40 seeds (by cell index). On
/// those, B recovers indices 0..24, C recovers 0..6 and 30..34 (5 C-wins),
/// D recovers 0..10. On A's 20 successes, B disrupts 2, C and D none.
fn table() -> Vec<Cell> {
    let mut cells = Vec::new();
    for i in 0..60i64 {
        let task = ["t0", "t1", "t2"][(i % 3) as usize];
        let a_fails = i < 40;
        cells.push(cell(task, i, Arm::A, !a_fails));
        let (b, c, d) = if a_fails {
            (i < 24, i < 6 || (30..35).contains(&i), i < 10)
        } else {
            (i >= 42, true, true)
        };
        cells.push(cell(task, i, Arm::B, b));
        cells.push(cell(task, i, Arm::C, c));
        cells.push(cell(task, i, Arm::D, d));
    }
    cells
}

fn small_boot() -> AnalysisConfig {
    AnalysisConfig {
        boot: 2000,
        redraws: 200,
        ..AnalysisConfig::default()
    }
}

fn contrast<'a>(s: &'a Value, name: &str) -> &'a Value {
    s["primary"]
        .as_array()
        .unwrap()
        .iter()
        .find(|c| c["name"] == name)
        .unwrap()
}

#[test]
fn counts_rtr_and_the_primary_family() {
    let s = analyze(&CellTable::new(table()).unwrap(), &small_boot()).unwrap();
    assert_eq!(s["n_cells"], 60);
    assert_eq!(s["n_a_fail"], 40);
    let b = &s["arms"]["B"];
    assert_eq!(
        (
            b["recovered"].as_u64(),
            b["preserved"].as_u64(),
            b["disrupted"].as_u64()
        ),
        (Some(24), Some(18), Some(2))
    );
    assert_eq!(b["rtr"], 24.0 / 40.0);
    assert_eq!(b["net"], 22);
    assert_eq!(s["arms"]["C"]["recovered"], 11);

    let ba = contrast(&s, "B>A");
    assert_eq!(
        (
            ba["test"].as_str(),
            ba["b_wins"].as_u64(),
            ba["other_wins"].as_u64()
        ),
        (Some("binomial"), Some(24), Some(0))
    );
    let p = ba["p"].as_f64().unwrap();
    assert!((p - 0.5f64.powi(24)).abs() < 1e-12 * p, "{p}");
    // B vs C on the A-failing pool: B-only = 6..24 (18) minus none; C-only = 30..35 (5).
    let bc = contrast(&s, "B>C");
    assert_eq!(
        (bc["b_wins"].as_u64(), bc["other_wins"].as_u64()),
        (Some(18), Some(5))
    );
    assert_eq!(bc["p"], mcnemar_greater(18, 5).p);
    assert_eq!(bc["mid_p"], mcnemar_greater(18, 5).mid_p);
    assert!((bc["diff"].as_f64().unwrap() - 13.0 / 40.0).abs() < 1e-12);
    let bd = contrast(&s, "B>D");
    assert_eq!(
        (bd["b_wins"].as_u64(), bd["other_wins"].as_u64()),
        (Some(14), Some(0))
    );
    // Holm over the three, in input order.
    let ps: Vec<f64> = ["B>A", "B>C", "B>D"]
        .iter()
        .map(|n| contrast(&s, n)["p"].as_f64().unwrap())
        .collect();
    let adjusted = holm(&ps);
    for (n, want) in ["B>A", "B>C", "B>D"].iter().zip(adjusted) {
        assert_eq!(contrast(&s, n)["p_holm"], want);
        let c = contrast(&s, n);
        let ci = c["ci"].as_array().unwrap();
        let (lo, hi) = (ci[0].as_f64().unwrap(), ci[1].as_f64().unwrap());
        let diff = c["diff"].as_f64().unwrap();
        assert!(lo <= diff && diff <= hi, "{n}: {lo} {diff} {hi}");
        assert_eq!(c["won"], want < 0.05 && lo > 0.0);
    }
    assert_eq!(contrast(&s, "B>C")["won"], true);
}

#[test]
fn duty_cycle_cost_and_k3() {
    let s = analyze(&CellTable::new(table()).unwrap(), &small_boot()).unwrap();
    assert_eq!(s["arms"]["B"]["duty_cycle"], 0.3);
    assert_eq!(s["arms"]["A"]["duty_cycle"], 0.0);
    let cost = s["cost_relative_to_always_strong"].as_f64().unwrap();
    assert!((cost - (0.45 + 0.3 * 4.14) / 4.14).abs() < 1e-12);
    assert_eq!(s["kill"]["K3"]["triggered"], false);
}

#[test]
fn strata_are_terciles_of_a_when_absent_and_that_is_a_deviation() {
    let s = analyze(&CellTable::new(table()).unwrap(), &small_boot()).unwrap();
    assert_eq!(s["deviations"].as_array().unwrap().len(), 1);
    // 3 tasks → one per stratum; each holds 20 cells.
    for st in ["easy", "medium", "hard"] {
        assert_eq!(s["strata"][st]["n_cells"], 20, "{st}");
    }
    // Floors: with ~13 A-failing cells per stratum no contrast reaches 20 discordant pairs.
    for st in ["easy", "medium", "hard"] {
        assert_eq!(s["strata"][st]["floor_met"], false);
        for c in s["strata"][st]["primary"].as_array().unwrap() {
            assert!(c["verdict"]
                .as_str()
                .unwrap()
                .contains("not a within-stratum confirmation"));
        }
    }
    assert!(s["power_note"].as_array().unwrap().iter().any(|n| n
        .as_str()
        .unwrap()
        .starts_with("UNDERPOWERED: 40 A-failing")));
}

#[test]
fn a_stratum_column_is_used_as_given() {
    let mut cells = table();
    for c in &mut cells {
        c.stratum = Some(if c.seed < 30 {
            Stratum::Hard
        } else {
            Stratum::Easy
        });
    }
    let s = analyze(&CellTable::new(cells).unwrap(), &small_boot()).unwrap();
    assert!(s["deviations"].as_array().unwrap().is_empty());
    assert_eq!(s["strata"]["hard"]["n_a_fail"], 30);
    assert_eq!(s["strata"]["medium"]["n_cells"], 0);
    // In the hard stratum B vs A has 24 discordant pairs: the floor is met for that contrast.
    let hard_ba = &s["strata"]["hard"]["primary"][0];
    assert_eq!(
        (hard_ba["name"].as_str(), hard_ba["floor_met"].as_bool()),
        (Some("B>A"), Some(true))
    );
}

#[test]
fn the_bootstrap_is_seeded_and_reproducible() {
    let t = CellTable::new(table()).unwrap();
    let a = analyze(&t, &small_boot()).unwrap();
    let b = analyze(&t, &small_boot()).unwrap();
    assert_eq!(a, b);
    // With few resamples the interpolated percentiles fall between grid points,
    // so a different seed visibly moves them.
    let few = AnalysisConfig {
        boot: 25,
        ..small_boot()
    };
    let seed0 = analyze(&t, &few).unwrap();
    let seed7 = analyze(&t, &AnalysisConfig { seed: 7, ..few }).unwrap();
    assert_ne!(contrast(&seed0, "B>C")["ci"], contrast(&seed7, "B>C")["ci"]);
}

#[test]
fn no_a_failing_cells_leaves_rtr_undefined_with_a_warning() {
    let cells: Vec<Cell> = (0..10)
        .flat_map(|i| [cell("t", i, Arm::A, true), cell("t", i, Arm::B, true)])
        .collect();
    let s = analyze(&CellTable::new(cells).unwrap(), &small_boot()).unwrap();
    assert_eq!(s["n_a_fail"], 0);
    assert_eq!(s["arms"]["B"]["rtr"], Value::Null);
    assert!(s["warnings"][0]
        .as_str()
        .unwrap()
        .contains("no A-failing cells"));
    // Zero discordant pairs: p = 1.
    assert_eq!(contrast(&s, "B>A")["p"], 1.0);
}

#[test]
fn missing_arms_are_listed_and_duplicates_refused() {
    let mut cells = table();
    cells.retain(|c| !(c.arm == Arm::D && c.seed < 3));
    let s = analyze(&CellTable::new(cells).unwrap(), &small_boot()).unwrap();
    assert_eq!(s["missing_cells"]["D"].as_array().unwrap().len(), 3);
    assert!(s["warnings"].as_array().unwrap().iter().any(|w| w
        .as_str()
        .unwrap()
        .starts_with("arm D is missing for 3 of 60")));

    let mut dup = table();
    dup.push(cell("t0", 0, Arm::B, true));
    let err = CellTable::new(dup).unwrap_err().to_string();
    assert!(
        err.contains("duplicate row") && err.contains("seed 0") && err.contains("arm B"),
        "{err}"
    );
    assert!(Arm::parse("E")
        .unwrap_err()
        .to_string()
        .contains("valid: A, B, C, D, always_strong"));
}

#[test]
fn k2_needs_the_control_arms() {
    let cells: Vec<Cell> = (0..10)
        .flat_map(|i| {
            [
                cell("t", i, Arm::A, false),
                cell("t", i, Arm::B, i % 2 == 0),
            ]
        })
        .collect();
    let s = analyze(&CellTable::new(cells).unwrap(), &small_boot()).unwrap();
    assert_eq!(s["kill"]["K2"]["triggered"], Value::Null);
    assert!(s["kill"]["K2"]["why"]
        .as_str()
        .unwrap()
        .contains("needs arms B, C and D"));
}

#[test]
fn no_arm_a_is_an_error() {
    let cells: Vec<Cell> = (0..4).map(|i| cell("t", i, Arm::B, true)).collect();
    let err = analyze(&CellTable::new(cells).unwrap(), &small_boot())
        .unwrap_err()
        .to_string();
    assert!(err.contains("no arm A"), "{err}");
}

#[test]
fn replicate_robustness_redraws_one_draw_per_cell() {
    let mut cells = table();
    // A second draw of B on every cell that always fails: gaps shrink on redraws.
    let extra: Vec<Cell> = cells
        .iter()
        .filter(|c| c.arm == Arm::B)
        .map(|c| Cell {
            draw: 1,
            success: false,
            origin: format!("{}#1", c.origin),
            ..c.clone()
        })
        .collect();
    cells.extend(extra);
    let s = analyze(&CellTable::new(cells).unwrap(), &small_boot()).unwrap();
    let r = &s["robustness"]["contrasts"]["B>C"];
    assert_eq!(r["redraws"], 200);
    let median = r["median"].as_f64().unwrap();
    // With half of B's draws failing, B's RTR gap over C is about 24/2/40 − 11/40 ≈ 0.025.
    assert!(median < 13.0 / 40.0 && median > -0.2, "{median}");
    assert!(r["min"].as_f64().unwrap() <= median);
}

fn step(task: &str, ep: usize, label: bool, fraction: f64, score: f64) -> StepScore {
    StepScore {
        task: task.into(),
        episode: ep.to_string().into(),
        label,
        fraction,
        score,
        signal: "probe".into(),
        line: ep as u64 + 2,
    }
}

#[test]
fn early_window_auroc_reads_only_early_steps() {
    // Failed episodes score high early, successes low; late steps are reversed,
    // so an all-steps AUROC would be worse than the early-window one.
    let mut rows = Vec::new();
    for ep in 0..40 {
        let failed = ep % 2 == 0;
        let task = ["a", "b", "c", "d"][ep % 4];
        for k in 0..10 {
            let f = k as f64 / 10.0;
            let early = if failed { 0.8 } else { 0.2 } + (ep as f64) * 1e-3;
            let late = if failed { 0.1 } else { 0.9 };
            rows.push(step(
                task,
                ep,
                failed,
                f,
                if f <= 0.3 { early } else { late },
            ));
        }
    }
    let (auroc, k1) = auroc_summary(
        &rows.iter().collect::<ScoreTable>(),
        &AurocConfig {
            cluster_boot: 300,
            ..AurocConfig::default()
        },
    )
    .unwrap();
    assert_eq!(auroc["early_window"]["auroc"], 1.0);
    assert_eq!(auroc["early_window"]["n_episodes"], 40);
    assert_eq!(k1["triggered"], false);
    let last = &auroc["by_fraction"][9];
    assert_eq!(last["fraction"], 1.0);
    assert!(
        last["auroc"].as_f64().unwrap() < 0.5,
        "all-steps mean favours successes here"
    );
}

#[test]
fn one_class_only_is_reported_not_fatal_and_labels_must_agree() {
    let rows: Vec<StepScore> = (0..5).map(|ep| step("a", ep, true, 0.1, 0.5)).collect();
    let (auroc, k1) = auroc_summary(&rows.iter().collect(), &AurocConfig::default()).unwrap();
    assert!(auroc["early_window"]["why"]
        .as_str()
        .unwrap()
        .contains("both classes"));
    assert!(auroc["early_window"]["delong_ci"].is_null());
    assert_eq!(auroc["early_window"]["n_failed"], 5);
    assert_eq!(k1["triggered"], Value::Null);
    let bad = [step("a", 1, true, 0.1, 0.5), step("a", 1, false, 0.2, 0.5)];
    let err = auroc_summary(&bad.iter().collect(), &AurocConfig::default())
        .unwrap_err()
        .to_string();
    assert!(
        err.contains("line 3: episode \"1\" of task \"a\" has label 0 here but 1 at line 3"),
        "{err}"
    );
}

/// The power note's formula (Connor 1987, one-sided normal approximation, with
/// the discordant proportion floored at δ), evaluated by scipy 1.17.1:
///
/// ```python
/// from scipy.stats import norm; import numpy as np
/// psi2 = max(psi, d); z = norm.ppf(1 - a)
/// norm.cdf((d * np.sqrt(n) - z * np.sqrt(psi2)) / np.sqrt(psi2 - d * d))
/// ```
#[test]
fn mcnemar_power_matches_scipy() {
    use aegis_analysis::analysis::mcnemar_power;
    let cases = [
        (250, 0.3, 0.1, 0.05, 0.8967284584779317),
        (400, 0.25, 0.1, 0.05, 0.9918852054678875),
        (100, 0.5, 0.1, 0.05, 0.4078878281831766),
        (700, 0.2, 0.1, 0.0166667, 0.9999491379478896),
        (30, 0.05, 0.1, 0.05, 0.5366167757048231),
    ];
    for (n, psi, d, a, want) in cases {
        let got = mcnemar_power(n, psi, d, a);
        assert!(
            (got - want).abs() < 1e-9,
            "n={n} psi={psi}: {got} vs {want}"
        );
    }
}

#[test]
fn holm_always_runs_over_the_three_primary_contrasts() {
    let mut cells = table();
    cells.retain(|c| c.arm != Arm::D);
    let s = analyze(&CellTable::new(cells).unwrap(), &small_boot()).unwrap();
    let names: Vec<&str> = s["primary"]
        .as_array()
        .unwrap()
        .iter()
        .map(|c| c["name"].as_str().unwrap())
        .collect();
    assert_eq!(names, ["B>A", "B>C", "B>D"]);
    let bd = contrast(&s, "B>D");
    assert_eq!(
        (
            bd["tested"].as_bool(),
            bd["p"].as_f64(),
            bd["won"].as_bool()
        ),
        (Some(false), Some(1.0), Some(false))
    );
    let ps = [
        contrast(&s, "B>A")["p"].as_f64().unwrap(),
        contrast(&s, "B>C")["p"].as_f64().unwrap(),
        1.0,
    ];
    assert_eq!(contrast(&s, "B>C")["p_holm"], holm(&ps)[1]);
}

#[test]
fn below_the_floor_a_stratum_reports_no_interval() {
    let s = analyze(&CellTable::new(table()).unwrap(), &small_boot()).unwrap();
    let mut below = 0;
    for st in ["easy", "medium", "hard"] {
        for c in s["strata"][st]["primary"].as_array().unwrap() {
            if c["floor_met"] == false {
                below += 1;
                assert_eq!(c["ci"], Value::Null, "{st} {}", c["name"]);
            }
        }
    }
    assert!(below > 0);
}

#[test]
fn costs_are_settings_and_enter_the_cost_ratio() {
    let cfg = AnalysisConfig {
        costs: (1.0, 0.5, 10.0),
        ..small_boot()
    };
    let s = analyze(&CellTable::new(table()).unwrap(), &cfg).unwrap();
    let cost = s["cost_relative_to_always_strong"].as_f64().unwrap();
    assert!((cost - (1.0 + 0.5 + 0.3 * 10.0) / 10.0).abs() < 1e-12);
    let zero_strong = AnalysisConfig {
        costs: (1.0, 0.0, 0.0),
        ..small_boot()
    };
    assert!(analyze(&CellTable::new(table()).unwrap(), &zero_strong).is_err());
}

/// 100 A-failing cells in one stratum. B and C (and D) each recover 25 cells
/// the other does not, so every contrast meets the floor with no gain: the
/// gain neither survives stratification nor beats C or D, and K2 fires.
#[test]
fn k2_fires_when_the_gain_is_a_difficulty_thermometer() {
    let mut cells = Vec::new();
    for i in 0..100i64 {
        let mut push = |arm, ok| {
            let mut c = cell("t", i, arm, ok);
            c.stratum = Some(Stratum::Medium);
            cells.push(c);
        };
        push(Arm::A, false);
        push(Arm::B, i < 25);
        push(Arm::C, (25..50).contains(&i));
        push(Arm::D, (25..50).contains(&i));
        push(Arm::Helm, (25..60).contains(&i));
    }
    let s = analyze(&CellTable::new(cells).unwrap(), &small_boot()).unwrap();
    assert_eq!(contrast(&s, "B>C")["won"], false);
    let medium_bc = &s["strata"]["medium"]["primary"][1];
    assert_eq!(
        (medium_bc["name"].as_str(), medium_bc["floor_met"].as_bool()),
        (Some("B>C"), Some(true))
    );
    assert_eq!(
        s["kill"]["K2"]["triggered"], true,
        "{}",
        s["kill"]["K2"]["why"]
    );
    // The secondary contrast against helm, which wins 35 : 25 here.
    let helm = &s["secondary"][0];
    assert_eq!(
        (helm["b_wins"].as_u64(), helm["other_wins"].as_u64()),
        (Some(25), Some(35))
    );
    assert!(helm["p"].as_f64().unwrap() > 0.5 && helm["p_other_greater"].as_f64().unwrap() < 0.5);
    let two = helm["p_two_sided"].as_f64().unwrap();
    assert!((two - 2.0 * helm["p_other_greater"].as_f64().unwrap()).abs() < 1e-12);
    assert_eq!(
        helm["p_bh"], helm["p"],
        "one secondary contrast: BH leaves p alone"
    );
}

#[test]
fn small_cells_quote_clopper_pearson() {
    let cells: Vec<Cell> = (0..30)
        .flat_map(|i| [cell("t", i, Arm::A, i < 3), cell("t", i, Arm::B, i < 15)])
        .collect();
    let s = analyze(&CellTable::new(cells).unwrap(), &small_boot()).unwrap();
    assert_eq!(s["arms"]["A"]["marginal_interval"], "clopper_pearson");
    assert_eq!(s["arms"]["B"]["marginal_interval"], "wilson");
}
