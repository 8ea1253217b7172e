//! The analysis on hand-built cell tables whose every count is known.

use aegis_analysis::probe_auc::{auroc_summary, AurocConfig, ScoreTable, StepScore};
use aegis_analysis::stats::{benjamini_hochberg, holm, mcnemar_greater};
use aegis_analysis::summary::{
    ContrastTest, MarginalInterval, PrimaryContrast, Robustness, RobustnessRedrawn, Stratification,
    Verdict,
};
use aegis_analysis::{analyze, AnalysisConfig, Arm, Cell, CellAnalysis, CellTable, Stratum};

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
        planned_strong_steps: None,
        unspent_success: None,
        unspent_failure: None,
        unspent_horizon: None,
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

fn contrast<'a>(s: &'a CellAnalysis, name: &str) -> &'a PrimaryContrast {
    s.primary.iter().find(|c| c.name == name).unwrap()
}

fn redrawn(s: &CellAnalysis) -> &RobustnessRedrawn {
    match &s.robustness {
        Robustness::Redrawn(r) => r,
        other => panic!("no replicate redraws: {other:?}"),
    }
}

#[test]
fn counts_rtr_and_the_primary_family() {
    let s = analyze(&CellTable::new(table()).unwrap(), &small_boot()).unwrap();
    assert_eq!(s.n_cells, 60);
    assert_eq!(s.n_a_fail, 40);
    let b = &s.arms["B"];
    assert_eq!((b.recovered, b.preserved, b.disrupted), (24, 18, 2));
    assert_eq!(b.rtr, Some(24.0 / 40.0));
    assert_eq!(b.net, 22);
    assert_eq!(s.arms["C"].recovered, 11);

    // B>A is the net benefit over all 60 cells: 24 recovered against 2 disrupted.
    let ba = contrast(&s, "B>A");
    assert_eq!(
        (ba.test, ba.b_wins, ba.other_wins, ba.n_pairs),
        (ContrastTest::Mcnemar, Some(24), Some(2), 60)
    );
    assert_eq!(ba.p, mcnemar_greater(24, 2).p);
    assert!((ba.diff.unwrap() - 22.0 / 60.0).abs() < 1e-12);
    // The paper's sign test on the 40 A-failing cells, beside the family.
    let paper = &s.paper_sign_test;
    assert_eq!(
        (paper.test, paper.recovered, paper.n_pairs),
        (ContrastTest::Binomial, Some(24), 40)
    );
    let p = paper.p.unwrap();
    assert!((p - 0.5f64.powi(24)).abs() < 1e-12 * p, "{p}");
    // B vs C on the A-failing pool: B-only = 6..24 (18) minus none; C-only = 30..35 (5).
    let bc = contrast(&s, "B>C");
    assert_eq!((bc.b_wins, bc.other_wins), (Some(18), Some(5)));
    assert_eq!(bc.p, mcnemar_greater(18, 5).p);
    assert_eq!(bc.mid_p, mcnemar_greater(18, 5).mid_p);
    assert!((bc.diff.unwrap() - 13.0 / 40.0).abs() < 1e-12);
    let bd = contrast(&s, "B>D");
    assert_eq!((bd.b_wins, bd.other_wins), (Some(14), Some(0)));
    // Holm over the three, in input order.
    let ps: Vec<f64> = ["B>A", "B>C", "B>D"]
        .iter()
        .map(|n| contrast(&s, n).p)
        .collect();
    let adjusted = holm(&ps);
    for (n, want) in ["B>A", "B>C", "B>D"].iter().zip(adjusted) {
        let c = contrast(&s, n);
        assert_eq!(c.p_holm, want);
        let [lo, hi] = c.ci.unwrap();
        let diff = c.diff.unwrap();
        assert!(lo <= diff && diff <= hi, "{n}: {lo} {diff} {hi}");
        // The exact test alone decides.
        assert_eq!(c.won, want < 0.05);
    }
    assert!(contrast(&s, "B>C").won);
}

#[test]
fn duty_cycle_cost_and_k3() {
    let s = analyze(&CellTable::new(table()).unwrap(), &small_boot()).unwrap();
    assert_eq!(s.arms["B"].duty_cycle, Some(0.3));
    assert_eq!(s.arms["A"].duty_cycle, Some(0.0));
    let cost = s.cost_relative_to_always_strong.unwrap();
    assert!((cost - (0.45 + 0.3 * 4.14) / 4.14).abs() < 1e-12);
    assert_eq!(s.kill.k3.triggered, Some(false));
}

#[test]
fn strata_are_terciles_of_a_when_absent_and_that_is_a_deviation() {
    let s = analyze(&CellTable::new(table()).unwrap(), &small_boot()).unwrap();
    assert_eq!(s.deviations.len(), 1);
    // 3 tasks → one per stratum; each holds 20 cells.
    for st in ["easy", "medium", "hard"] {
        assert_eq!(s.strata[st].n_cells, 20, "{st}");
    }
    // Floors: with ~13 A-failing cells per stratum no contrast reaches 20 discordant pairs.
    for st in ["easy", "medium", "hard"] {
        assert!(!s.strata[st].floor_met);
        for c in &s.strata[st].primary {
            assert!(c.verdict.contains("not a within-stratum confirmation"));
        }
    }
    assert!(s
        .power_note
        .iter()
        .any(|n| n.starts_with("UNDERPOWERED: 40 A-failing")));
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
    assert!(s.deviations.is_empty());
    assert_eq!(s.strata["hard"].n_a_fail, 30);
    assert_eq!(s.strata["medium"].n_cells, 0);
    // In the hard stratum B vs A has 24 discordant pairs: the floor is met for that contrast.
    let hard_ba = &s.strata["hard"].primary[0];
    assert_eq!((hard_ba.name.as_str(), hard_ba.floor_met), ("B>A", true));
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
    assert_ne!(contrast(&seed0, "B>C").ci, contrast(&seed7, "B>C").ci);
}

#[test]
fn no_a_failing_cells_leaves_rtr_undefined_with_a_warning() {
    let cells: Vec<Cell> = (0..10)
        .flat_map(|i| [cell("t", i, Arm::A, true), cell("t", i, Arm::B, true)])
        .collect();
    let s = analyze(&CellTable::new(cells).unwrap(), &small_boot()).unwrap();
    assert_eq!(s.n_a_fail, 0);
    assert_eq!(s.arms["B"].rtr, None);
    assert!(s.warnings[0].contains("no A-failing cells"));
    // Zero discordant pairs: p = 1.
    assert_eq!(contrast(&s, "B>A").p, 1.0);
}

#[test]
fn missing_arms_are_listed_and_duplicates_refused() {
    let mut cells = table();
    cells.retain(|c| !(c.arm == Arm::D && c.seed < 3));
    let s = analyze(&CellTable::new(cells).unwrap(), &small_boot()).unwrap();
    assert_eq!(s.missing_cells["D"].len(), 3);
    assert!(s
        .warnings
        .iter()
        .any(|w| w.starts_with("arm D is missing for 3 of 60")));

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
    assert_eq!(s.kill.k2.triggered, None);
    assert_eq!(s.kill.k2.verdict, Verdict::NotEvaluated);
    assert!(s.kill.k2.why.contains("needs arms B, C and D"));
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
    // A second draw of B on every cell that always fails. A and C have no
    // draw 1 to pair it with, so every redraw pairs on draw 0: the gap is the
    // headline's, 18 − 5 B-wins over 40 A-failing cells, on every redraw (an
    // independent pick per arm once drew B's unpaired failures half the time).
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
    let r = &redrawn(&s).contrasts["B>C"];
    assert_eq!(r.redraws, 200);
    assert!((r.median - 13.0 / 40.0).abs() < 1e-12, "{}", r.median);
    assert_eq!(r.min, r.median);
    assert_eq!(redrawn(&s).unaligned_cells, 60);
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
    let early = auroc.early_window.as_ref().unwrap();
    assert_eq!(early.auroc, Some(1.0));
    assert_eq!(early.n_episodes, 40);
    assert_eq!(k1.triggered, Some(false));
    let last = &auroc.by_fraction[9];
    assert_eq!(last.fraction, 1.0);
    assert!(
        last.auroc.unwrap() < 0.5,
        "all-steps mean favours successes here"
    );
}

#[test]
fn one_class_only_is_reported_not_fatal_and_labels_must_agree() {
    let rows: Vec<StepScore> = (0..5).map(|ep| step("a", ep, true, 0.1, 0.5)).collect();
    let (auroc, k1) = auroc_summary(&rows.iter().collect(), &AurocConfig::default()).unwrap();
    let early = auroc.early_window.as_ref().unwrap();
    assert!(early.why.as_deref().unwrap().contains("both classes"));
    assert_eq!(early.delong_ci, None);
    assert_eq!(early.n_failed, 5);
    assert_eq!(k1.triggered, None);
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
    let names: Vec<&str> = s.primary.iter().map(|c| c.name.as_str()).collect();
    assert_eq!(names, ["B>A", "B>C", "B>D"]);
    let bd = contrast(&s, "B>D");
    assert_eq!((bd.tested, bd.p, bd.won), (false, 1.0, false));
    let ps = [contrast(&s, "B>A").p, contrast(&s, "B>C").p, 1.0];
    assert_eq!(contrast(&s, "B>C").p_holm, holm(&ps)[1]);
}

#[test]
fn below_the_floor_a_stratum_reports_no_interval() {
    let s = analyze(&CellTable::new(table()).unwrap(), &small_boot()).unwrap();
    let mut below = 0;
    for st in ["easy", "medium", "hard"] {
        for c in &s.strata[st].primary {
            if !c.floor_met {
                below += 1;
                assert_eq!(c.ci, None, "{st} {}", c.name);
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
    let cost = s.cost_relative_to_always_strong.unwrap();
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
    assert!(!contrast(&s, "B>C").won);
    let medium_bc = &s.strata["medium"].primary[1];
    assert_eq!(
        (medium_bc.name.as_str(), medium_bc.floor_met),
        ("B>C", true)
    );
    assert_eq!(s.kill.k2.triggered, Some(true), "{}", s.kill.k2.why);
    // The secondary contrast against helm, which wins 35 : 25 here.
    let helm = &s.secondary[0];
    assert_eq!((helm.b_wins, helm.other_wins), (25, 35));
    assert!(helm.p > 0.5 && helm.p_other_greater < 0.5);
    let two = helm.p_two_sided;
    assert!((two - 2.0 * helm.p_other_greater).abs() < 1e-12);
    // BH runs over the secondary contrasts present: helm alone here.
    assert_eq!(helm.p_bh, benjamini_hochberg(&[helm.p])[0]);
}

#[test]
fn small_cells_quote_clopper_pearson() {
    let cells: Vec<Cell> = (0..30)
        .flat_map(|i| [cell("t", i, Arm::A, i < 3), cell("t", i, Arm::B, i < 15)])
        .collect();
    let s = analyze(&CellTable::new(cells).unwrap(), &small_boot()).unwrap();
    assert_eq!(
        s.arms["A"].marginal_interval,
        MarginalInterval::ClopperPearson
    );
    assert_eq!(s.arms["B"].marginal_interval, MarginalInterval::Wilson);
}

/// A grid of three strata with 60 A-failing cells each, where B recovers 30
/// per stratum (B>A meets the floor in every stratum and holds overall), while
/// C and D recover the same cells as B except that B alone wins `w` cells and
/// C (or D) alone wins `w` others: no gain over C or D anywhere.
fn k2_grid(w: i64) -> Vec<Cell> {
    let mut cells = Vec::new();
    for (k, st) in Stratum::ALL.into_iter().enumerate() {
        for i in 0..60i64 {
            let seed = k as i64 * 100 + i;
            let b = i < 30;
            let control = (b && i >= w) || (30..30 + w).contains(&i);
            for (arm, ok) in [
                (Arm::A, false),
                (Arm::B, b),
                (Arm::C, control),
                (Arm::D, control),
            ] {
                let mut c = cell(st.as_str(), seed, arm, ok);
                c.stratum = Some(st);
                cells.push(c);
            }
        }
    }
    cells
}

/// K2 is judged on B>C and B>D only. Below the floor in every stratum (5 + 5
/// discordant pairs) survival is not shown, so K2 triggers and says
/// UNDERPOWERED; counting B>A, as the stratified check once did, would have
/// called the gain "survived" and left K2 untriggered.
#[test]
fn k2_ignores_b_over_a_and_calls_an_unmet_floor_underpowered() {
    let s = analyze(&CellTable::new(k2_grid(5)).unwrap(), &small_boot()).unwrap();
    assert!(contrast(&s, "B>A").won);
    assert!(!contrast(&s, "B>C").won);
    assert!(!contrast(&s, "B>D").won);
    for st in ["easy", "medium", "hard"] {
        let list = &s.strata[st].primary;
        let by = |n: &str| list.iter().find(|c| c.name == n).unwrap();
        assert!(by("B>A").floor_met, "{st}");
        assert!(by("B>A").diff.unwrap() > 0.0, "{st}");
        for n in ["B>C", "B>D"] {
            assert!(!by(n).floor_met, "{st} {n}");
            assert_eq!(by(n).diff, Some(0.0), "{st} {n}");
        }
    }
    let k2 = &s.kill.k2;
    assert_eq!(k2.triggered, Some(true), "{}", k2.why);
    assert_eq!(k2.verdict, Verdict::Triggered);
    assert_eq!(k2.stratification, Some(Stratification::NotShown));
    let why = &k2.why;
    assert!(
        why.contains("UNDERPOWERED") && why.contains("no stratum meets"),
        "{why}"
    );
}

/// At the floor (10 + 10 discordant pairs per stratum) with no gain, the gain
/// does not survive stratification and K2 triggers.
#[test]
fn k2_triggers_at_the_floor_with_no_gain_over_c_and_d() {
    let s = analyze(&CellTable::new(k2_grid(10)).unwrap(), &small_boot()).unwrap();
    assert!(contrast(&s, "B>A").won);
    for st in ["easy", "medium", "hard"] {
        for c in &s.strata[st].primary {
            assert!(c.floor_met, "{st} {}", c.name);
        }
    }
    let k2 = &s.kill.k2;
    assert_eq!(k2.triggered, Some(true), "{}", k2.why);
    assert_eq!(k2.stratification, Some(Stratification::DoesNotSurvive));
    assert!(
        k2.why.contains("B>C hard 10:10 Holm p 1.000: not won"),
        "{}",
        k2.why
    );
}

/// An inverted probe (failures score low) has an early-window DeLong CI wholly
/// below 0.5: K1 triggers, as it does when the CI includes 0.5.
#[test]
fn k1_triggers_on_an_inverted_probe() {
    let rows: Vec<StepScore> = (0..40)
        .flat_map(|ep| {
            let failed = ep % 2 == 0;
            let score = if failed { 0.2 } else { 0.8 } + ep as f64 * 1e-3;
            (0..3).map(move |k| step(["a", "b"][ep % 2], ep, failed, k as f64 / 10.0, score))
        })
        .collect();
    let cfg = AurocConfig {
        cluster_boot: 50,
        ..AurocConfig::default()
    };
    let (auroc, k1) = auroc_summary(&rows.iter().collect::<ScoreTable>(), &cfg).unwrap();
    let [_, hi] = auroc.early_window.unwrap().delong_ci.unwrap();
    assert!(hi < 0.5, "CI upper end {hi}");
    assert_eq!(k1.triggered, Some(true), "{}", k1.why);
    assert_eq!(k1.verdict, Verdict::Triggered);
    assert!(k1.why.contains("wholly below 0.5"));
    // A probe no better than chance also triggers.
    let flat: Vec<StepScore> = (0..40)
        .map(|ep| step(["a", "b"][ep % 2], ep, ep % 2 == 0, 0.1, 0.5))
        .collect();
    let (_, k1) = auroc_summary(&flat.iter().collect::<ScoreTable>(), &cfg).unwrap();
    assert_eq!(k1.triggered, Some(true), "{}", k1.why);
}

/// Cells 0..30 carry two draws, cells 30..40 three. Within each draw index A,
/// B, C and D succeed or fail together, and the outcome differs between draws.
fn crn_grid() -> Vec<Cell> {
    let mut cells = Vec::new();
    for i in 0..40i64 {
        let draws = if i < 30 { 2 } else { 3 };
        for d in 0..draws {
            let ok = match d {
                0 => i % 2 == 0,
                1 => i % 3 != 0,
                _ => i % 5 == 1,
            };
            for arm in [Arm::A, Arm::B, Arm::C, Arm::D] {
                let mut c = cell(["t0", "t1"][(i % 2) as usize], i, arm, ok);
                c.draw = d;
                c.origin = format!("{}#{d}", c.origin);
                cells.push(c);
            }
        }
    }
    cells
}

/// Each redraw picks one draw index per cell for every arm of it, so B is
/// paired with A's own draw: the B−A gap is exactly 0 on every redraw (as are
/// B−C and B−D). Independent picks per arm would pair A's failing draw with
/// B's succeeding one and give positive gaps.
#[test]
fn replicate_robustness_keeps_the_crn_pairing() {
    let s = analyze(&CellTable::new(crn_grid()).unwrap(), &small_boot()).unwrap();
    let r = redrawn(&s);
    assert_eq!(r.unaligned_cells, 0);
    assert_eq!(r.note, None);
    for name in ["B>A", "B>C", "B>D"] {
        let c = &r.contrasts[name];
        assert_eq!(c.redraws, 200, "{name}");
        assert_eq!(c.median, 0.0, "{name}");
        assert_eq!(c.min, 0.0, "{name}");
        assert_eq!(c.interval, [0.0, 0.0], "{name}");
        assert_eq!(c.share_positive, 0.0, "{name}");
    }
}

/// A cell whose arms carry different draw indices (B re-rolled as draw 2 by a
/// merge) is counted and labelled, and redrawn per contrast from the indices
/// its arms share: B's draw 0 against A's draw 0, so B>A's gap stays exactly
/// 0 (independent picks per arm once paired A's failing draw with B's
/// succeeding re-roll).
#[test]
fn unaligned_cells_are_counted_labelled_and_still_paired() {
    let mut cells = crn_grid();
    for c in cells.iter_mut() {
        if c.arm == Arm::B && c.seed < 3 && c.draw == 1 {
            c.draw = 2;
        }
    }
    let s = analyze(&CellTable::new(cells).unwrap(), &small_boot()).unwrap();
    let r = redrawn(&s);
    assert_eq!(r.unaligned_cells, 3);
    assert!(r.note.as_deref().unwrap().starts_with("3 cell(s)"));
    for name in ["B>A", "B>C", "B>D"] {
        let c = &r.contrasts[name];
        assert_eq!(
            (c.min, c.median, c.share_positive),
            (0.0, 0.0, 0.0),
            "{name}: {c:?}"
        );
        assert_eq!(c.interval, [0.0, 0.0], "{name}");
    }
}

/// Only C lacks draw 1 (on every cell). A and B succeed or fail together
/// within each draw, so the true B−A gap is 0 on every redraw; redrawing the
/// cells C leaves unaligned independently per arm gave B−A a median gap of
/// 0.333. Pairing per contrast keeps it at 0.
#[test]
fn a_draw_one_arm_lacks_does_not_unpair_the_others() {
    let mut cells = Vec::new();
    for i in 0..30i64 {
        for d in 0..2u32 {
            let ok = if d == 0 { i % 2 == 0 } else { i % 2 == 1 };
            for arm in [Arm::A, Arm::B, Arm::C, Arm::D] {
                if arm == Arm::C && d == 1 {
                    continue;
                }
                let mut c = cell("t", i, arm, ok);
                c.draw = d;
                cells.push(c);
            }
        }
    }
    let s = analyze(&CellTable::new(cells).unwrap(), &small_boot()).unwrap();
    let r = redrawn(&s);
    assert_eq!(r.unaligned_cells, 30);
    let ba = &r.contrasts["B>A"];
    assert_eq!(
        (ba.min, ba.median, ba.share_positive),
        (0.0, 0.0, 0.0),
        "{ba:?}"
    );
    // B>C pairs on draw 0, the only one C has: B and C agree there.
    let bc = &r.contrasts["B>C"];
    assert_eq!((bc.min, bc.median), (0.0, 0.0), "{bc:?}");
}

/// The headline pairs each cell's arms on the lowest draw they all carry: C
/// with draw 1 only, against A and B at draw 0, is refused, naming the cell,
/// where pairing each arm's lowest draw gave B>C 0:120 with no warning.
#[test]
fn a_cell_whose_arms_share_no_draw_is_refused() {
    let mut cells = Vec::new();
    for i in 0..120i64 {
        cells.push(cell("t", i, Arm::A, false));
        cells.push(cell("t", i, Arm::B, false));
        let mut c = cell("t", i, Arm::C, true);
        c.draw = 1;
        cells.push(c);
    }
    let err = analyze(&CellTable::new(cells.clone()).unwrap(), &small_boot())
        .unwrap_err()
        .to_string();
    assert!(
        err.contains("share no draw index") && err.contains("seed 0"),
        "{err}"
    );
    // With C's draw 0 present too, the lowest common draw is 0 and C's draw 1
    // is left to the robustness redraws.
    for i in 0..120i64 {
        cells.push(cell("t", i, Arm::C, false));
    }
    let s = analyze(&CellTable::new(cells).unwrap(), &small_boot()).unwrap();
    let bc = contrast(&s, "B>C");
    assert_eq!((bc.b_wins, bc.other_wins), (Some(0), Some(0)));
}

#[test]
fn the_paper_sign_test_and_b_over_a_are_untested_without_b() {
    let cells: Vec<Cell> = (0..6)
        .flat_map(|i| [cell("t", i, Arm::A, i < 2), cell("t", i, Arm::C, true)])
        .collect();
    let s = analyze(&CellTable::new(cells).unwrap(), &small_boot()).unwrap();
    assert!(!s.paper_sign_test.tested);
    assert_eq!(s.paper_sign_test.p, None);
    let ba = contrast(&s, "B>A");
    assert!(!ba.tested && !ba.won);
}

/// A B that recovers 6 of A's failures and disrupts 60 of A's successes wins
/// nothing against A: the primary B>A is the net benefit over all cells. The
/// paper's sign test on A's failing pool, which cannot fail, still "passes"
/// (6 recoveries, p = 2⁻⁶), and it is reported outside the family.
#[test]
fn a_b_that_disrupts_more_than_it_recovers_wins_nothing_against_a() {
    let mut cells = Vec::new();
    for i in 0..200i64 {
        let a = i >= 100; // A fails on 0..100, succeeds on 100..200
        let b = if a { i >= 160 } else { i < 6 }; // disrupts 100..160, recovers 0..6
        cells.push(cell("t", i, Arm::A, a));
        cells.push(cell("t", i, Arm::B, b));
        cells.push(cell("t", i, Arm::C, a));
        cells.push(cell("t", i, Arm::D, a));
    }
    let s = analyze(&CellTable::new(cells).unwrap(), &small_boot()).unwrap();
    let ba = contrast(&s, "B>A");
    assert_eq!(
        (ba.b_wins, ba.other_wins, ba.n_pairs),
        (Some(6), Some(60), 200)
    );
    assert!(ba.p > 0.999, "{}", ba.p);
    assert!(!ba.won);
    assert!(ba.diff.unwrap() < 0.0);
    let paper = &s.paper_sign_test;
    assert_eq!((paper.recovered, paper.n_pairs), (Some(6), 100));
    assert!((paper.p.unwrap() - 0.5f64.powi(6)).abs() < 1e-12);
}

/// "Won" is the exact test's verdict alone: at 18:8 (one-sided exact p =
/// 0.038, and Holm keeps it, since B>A and B>D are far smaller here) the
/// verdict is the same for all 30 bootstrap seeds, although the interval's
/// lower end moves with the seed (it sits near 0 at 18:8).
#[test]
fn won_does_not_depend_on_the_bootstrap_seed() {
    let mut cells = Vec::new();
    for i in 0..60i64 {
        // A fails everywhere; B and A never disagree otherwise.
        cells.push(cell("t", i, Arm::A, false));
        let b = i < 18 || (26..40).contains(&i);
        let c = (18..26).contains(&i) || (26..40).contains(&i);
        cells.push(cell("t", i, Arm::B, b));
        cells.push(cell("t", i, Arm::C, c));
        cells.push(cell("t", i, Arm::D, false));
    }
    let table = CellTable::new(cells).unwrap();
    let mut verdicts = std::collections::BTreeSet::new();
    let mut lows = std::collections::BTreeSet::new();
    for seed in 0..30 {
        let cfg = AnalysisConfig {
            seed,
            boot: 400,
            ..small_boot()
        };
        let s = analyze(&table, &cfg).unwrap();
        let bc = contrast(&s, "B>C");
        assert_eq!((bc.b_wins, bc.other_wins), (Some(18), Some(8)));
        verdicts.insert(bc.won);
        lows.insert(bc.ci.unwrap()[0].to_bits());
        assert_eq!(bc.won, bc.p_holm < cfg.fwer);
    }
    assert_eq!(
        verdicts.len(),
        1,
        "the verdict moved with the bootstrap seed"
    );
    assert!(lows.len() > 1, "the interval should move with the seed");
}

/// K2 is not defeated by noise: a stratum at 11:10 for B>C (p ≈ 0.5) meets the
/// floor but does not keep the gain alive while B>C and B>D are both lost.
#[test]
fn an_eleven_to_ten_stratum_does_not_keep_the_gain_alive() {
    let mut cells = Vec::new();
    for i in 0..60i64 {
        let mut push = |arm, ok| {
            let mut c = cell("t", i, arm, ok);
            c.stratum = Some(Stratum::Medium);
            cells.push(c);
        };
        push(Arm::A, false);
        // B wins 11, C wins 10, D wins 10, on disjoint cells.
        push(Arm::B, i < 11);
        push(Arm::C, (11..21).contains(&i));
        push(Arm::D, (21..31).contains(&i));
    }
    let s = analyze(&CellTable::new(cells).unwrap(), &small_boot()).unwrap();
    let bc = &s.strata["medium"].primary[1];
    assert_eq!(
        (bc.name.as_str(), bc.b_wins, bc.other_wins),
        ("B>C", 11, 10)
    );
    assert!(bc.floor_met && bc.diff.unwrap() > 0.0);
    assert!(!contrast(&s, "B>C").won && !contrast(&s, "B>D").won);
    assert_eq!(
        s.kill.k2.stratification,
        Some(Stratification::DoesNotSurvive),
        "{}",
        s.kill.k2.why
    );
    assert_eq!(s.kill.k2.triggered, Some(true), "{}", s.kill.k2.why);
}

/// The budget label reads both pools: C spends B's strong steps on A's
/// failures (ratio 1.0) but 0.8 of them over all cells, which is not matched.
#[test]
fn a_ratio_off_over_all_cells_is_not_budget_matched() {
    let mut cells = Vec::new();
    for i in 0..100i64 {
        let a = i >= 50;
        cells.push(cell("t", i, Arm::A, a));
        let mut b = cell("t", i, Arm::B, i < 20 || a);
        b.strong_steps = Some(30);
        cells.push(b);
        let mut c = cell("t", i, Arm::C, i < 10 || a);
        // 30 on the A-failing half; on A's successes 18 where B spends 30.
        c.strong_steps = Some(if a { 18 } else { 30 });
        cells.push(c);
        cells.push(cell("t", i, Arm::D, a));
    }
    let s = analyze(&CellTable::new(cells).unwrap(), &small_boot()).unwrap();
    let bc = contrast(&s, "B>C");
    assert_eq!(bc.budget.ratio_a_fail, Some(1.0));
    assert!((bc.budget.ratio_all.unwrap() - 0.8).abs() < 1e-12);
    assert!(!bc.budget.matched);
    assert!(!s.budget.arms["C"].matched);
}

/// C spends 27 strong steps where B spends 30 (ratio 0.9), D spends B's 30.
/// With the default tolerance [0.95, 1.05] B>D is budget-matched and B>C is
/// not; widening the tolerance to [0.85, 1.05] matches both.
#[test]
fn budget_parity_ratios_and_the_tolerance() {
    let mut cells = table();
    for c in cells.iter_mut().filter(|c| c.arm == Arm::C) {
        c.strong_steps = Some(27);
        c.planned_strong_steps = Some(30);
        c.unspent_success = Some(if c.success { 2 } else { 0 });
        c.unspent_failure = Some(1);
        c.unspent_horizon = Some(0);
    }
    let s = analyze(&CellTable::new(cells.clone()).unwrap(), &small_boot()).unwrap();
    let bc = &contrast(&s, "B>C").budget;
    assert!((bc.ratio_a_fail.unwrap() - 0.9).abs() < 1e-12, "{bc:?}");
    assert!((bc.ratio_all.unwrap() - 0.9).abs() < 1e-12, "{bc:?}");
    assert_eq!(bc.tolerance, [0.95, 1.05]);
    assert!(!bc.matched);
    let bd = &contrast(&s, "B>D").budget;
    assert_eq!((bd.ratio_a_fail, bd.matched), (Some(1.0), true));
    // A is weak-only: ratio 0, not matched, and said to be so by design.
    let ba = &contrast(&s, "B>A").budget;
    assert_eq!((ba.ratio_a_fail, ba.matched), (Some(0.0), false));
    assert!(ba.note.as_deref().unwrap().contains("weak-only"));
    // The top-level block: sums beside B's, and the unspent steps by cause.
    let c = &s.budget.arms["C"];
    assert_eq!(
        (
            c.a_fail.n_cells,
            c.a_fail.strong_steps,
            c.a_fail.b_strong_steps
        ),
        (40, Some(40 * 27), Some(40 * 30))
    );
    assert_eq!(c.all.strong_steps, Some(60 * 27));
    assert_eq!(c.all.planned_strong_steps, Some(60 * 30));
    // C succeeds on 11 A-failing cells and on all 20 A-successes.
    assert_eq!(c.a_fail.unspent.success, Some(2 * 11));
    assert_eq!(c.all.unspent.success, Some(2 * 31));
    assert_eq!(c.all.unspent.failure, Some(60));
    assert_eq!(c.all.unspent.horizon, Some(0));
    // D's table leaves the columns empty: unknown, not zero.
    let d = &s.budget.arms["D"];
    assert_eq!(d.all.unspent.success, None);
    assert_eq!(d.all.planned_strong_steps, None);
    assert!(!s.budget.arms.contains_key("B"));
    assert_eq!(s.settings.parity_tolerance, [0.95, 1.05]);

    let wide = AnalysisConfig {
        parity_tolerance: (0.85, 1.05),
        ..small_boot()
    };
    let s = analyze(&CellTable::new(cells).unwrap(), &wide).unwrap();
    assert!(contrast(&s, "B>C").budget.matched);
    assert_eq!(s.budget.tolerance, [0.85, 1.05]);
}

/// An unknown strong-step count or a B that spent nothing leaves the ratio
/// undefined, and an undefined ratio is not budget-matched.
#[test]
fn an_undefined_ratio_is_not_budget_matched() {
    let mut cells = table();
    cells
        .iter_mut()
        .filter(|c| c.arm == Arm::C && c.seed == 4)
        .for_each(|c| c.strong_steps = None);
    cells
        .iter_mut()
        .filter(|c| c.arm == Arm::B)
        .for_each(|c| c.strong_steps = Some(0));
    let s = analyze(&CellTable::new(cells).unwrap(), &small_boot()).unwrap();
    for name in ["B>C", "B>D"] {
        let b = &contrast(&s, name).budget;
        assert_eq!((b.ratio_a_fail, b.matched), (None, false), "{name}");
    }
    assert_eq!(s.budget.arms["C"].all.strong_steps, None);
}

#[test]
fn the_parity_tolerance_is_validated_naming_the_value() {
    for tol in [
        (1.02, 1.05),
        (0.95, 0.99),
        (0.0, 1.05),
        (f64::NAN, 1.05),
        (0.95, f64::INFINITY),
    ] {
        let cfg = AnalysisConfig {
            parity_tolerance: tol,
            ..small_boot()
        };
        let err = analyze(&CellTable::new(table()).unwrap(), &cfg)
            .unwrap_err()
            .to_string();
        assert!(
            err.contains("parity tolerance") && err.contains(&format!("[{}, {}]", tol.0, tol.1)),
            "{err}"
        );
    }
}

#[test]
fn the_streamed_trajectory_strip_equals_the_one_read_whole() {
    use aegis_analysis::tables::{read_cells, read_traces, Source};
    let dir = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../../examples/analyze");
    let (cells, _) = read_cells(&dir.join("cells.csv"), 0.1).unwrap();
    let table = CellTable::new(cells).unwrap();
    let path = dir.join("traces.csv");
    let whole = aegis_analysis::traces::strip(&table, &read_traces(&path).unwrap(), 12);
    let streamed = aegis_analysis::traces::strip_streamed(&table, Source::File(&path), 12).unwrap();
    assert_eq!(whole, streamed);
    assert!(!streamed.episodes.is_empty());
    assert!(streamed.episodes.iter().all(|e| !e.step.is_empty()));
    // A bad row is an error naming the file, as when the table is read whole.
    let mut text = std::fs::read_to_string(&path).unwrap();
    text.push_str("spatial_07,0,A,x,0.1,0,0\n");
    let name = std::path::Path::new("bad-traces.csv");
    let err = aegis_analysis::traces::strip_streamed(
        &table,
        Source::Bytes {
            name,
            bytes: text.as_bytes(),
        },
        12,
    )
    .unwrap_err()
    .to_string();
    assert!(err.contains("bad-traces.csv"), "{err}");
}
