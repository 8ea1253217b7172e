//! Every statistic against an independent implementation. The vectors are in
//! `tests/data/known_answers.json`, written by `tests/data/known_answers.py`
//! with Python 3.11.7, scipy 1.17.1, statsmodels 0.15.0, numpy 2.4.6,
//! scikit-learn 1.9.1, confidenceinterval 1.0.5 and MLstatkit 0.1.91 (the
//! JSON's `generator` block records them; rerun the script to regenerate).
//!
//! - binomial / McNemar one-sided p: `scipy.stats.binomtest(k, n, 0.5, alternative="greater")`;
//!   mid-P: `binom.sf(k, n, .5) + .5 * binom.pmf(k, n, .5)`.
//! - Holm / BH: `statsmodels.stats.multitest.multipletests(p, method="holm" | "fdr_bh")`.
//! - Wilson / Clopper–Pearson: `statsmodels.stats.proportion.proportion_confint(k, n, 0.05, "wilson" | "beta")`.
//! - Newcombe: `confint_proportions_2indep(k1, n1, k2, n2, method="newcomb", compare="diff")`.
//! - AUROC: `sklearn.metrics.roc_auc_score`; DeLong variance: `confidenceinterval.roc_auc_score(…,
//!   method="delong")` (float32 inside, so compared at 1e-9); DeLong CI: MLstatkit's (float64, clipped).
//! - B>A (the net benefit) of `analyze` on a known table: `binomtest` as above, with
//!   the generating snippet and the values inline beside the test.

use aegis_analysis::stats::*;
use aegis_analysis::{analyze, AnalysisConfig, Arm, Cell, CellTable};
use serde_json::Value;

/// Relative-or-absolute tolerance for float64 reference values.
const TOLERANCE: f64 = 1e-10;
/// confidenceinterval computes DeLong's components in float32.
const FLOAT32_REFERENCE_TOLERANCE: f64 = 1e-9;

fn data() -> Value {
    serde_json::from_str(include_str!("data/known_answers.json")).expect("valid JSON")
}

fn close(got: f64, want: f64, tol: f64) -> bool {
    (got - want).abs() <= tol * want.abs().max(1.0)
}

fn f(v: &Value, key: &str) -> f64 {
    v[key]
        .as_f64()
        .unwrap_or_else(|| panic!("{key} missing in {v}"))
}

fn u(v: &Value, key: &str) -> u64 {
    v[key]
        .as_u64()
        .unwrap_or_else(|| panic!("{key} missing in {v}"))
}

fn floats(v: &Value) -> Vec<f64> {
    v.as_array()
        .expect("array")
        .iter()
        .map(|x| x.as_f64().expect("number"))
        .collect()
}

fn cases(section: &str) -> Vec<Value> {
    let d = data();
    let list = d[section]
        .as_array()
        .unwrap_or_else(|| panic!("section {section} missing"))
        .clone();
    assert!(!list.is_empty(), "section {section} is empty");
    list
}

#[test]
fn binomial_sign_test_and_mid_p() {
    for c in cases("binomial_greater") {
        let got = binomial_greater(u(&c, "k"), u(&c, "n")).unwrap();
        assert!(
            close(got.p, f(&c, "p_value"), TOLERANCE),
            "{c}: p {}",
            got.p
        );
        assert!(
            close(got.mid_p, f(&c, "mid_p"), TOLERANCE),
            "{c}: mid-P {}",
            got.mid_p
        );
    }
    assert!(binomial_greater(3, 2).is_err());
}

#[test]
fn mcnemar_exact_and_mid_p_including_zero_discordant_pairs() {
    for c in cases("mcnemar_greater") {
        let got = mcnemar_greater(u(&c, "b"), u(&c, "c"));
        assert!(
            close(got.p, f(&c, "p_value"), TOLERANCE),
            "{c}: p {}",
            got.p
        );
        assert!(
            close(got.mid_p, f(&c, "mid_p"), TOLERANCE),
            "{c}: mid-P {}",
            got.mid_p
        );
    }
    assert_eq!(mcnemar_greater(0, 0), TailP { p: 1.0, mid_p: 1.0 });
}

#[test]
fn holm_and_benjamini_hochberg() {
    for (section, adjust) in [
        ("holm", holm as fn(&[f64]) -> Vec<f64>),
        ("bh", benjamini_hochberg),
    ] {
        for c in cases(section) {
            let got = adjust(&floats(&c["p"]));
            let want = floats(&c["adjusted"]);
            assert_eq!(got.len(), want.len());
            for (g, w) in got.iter().zip(&want) {
                assert!(close(*g, *w, TOLERANCE), "{section} {c}: {got:?}");
            }
        }
    }
}

#[test]
fn wilson_and_clopper_pearson() {
    for (section, interval) in [
        ("wilson", wilson as fn(u64, u64) -> Option<Interval>),
        ("clopper_pearson", clopper_pearson),
    ] {
        for c in cases(section) {
            let got = interval(u(&c, "k"), u(&c, "n")).unwrap();
            assert!(
                close(got.lo, f(&c, "lo"), TOLERANCE),
                "{section} {c}: {got:?}"
            );
            assert!(
                close(got.hi, f(&c, "hi"), TOLERANCE),
                "{section} {c}: {got:?}"
            );
        }
    }
    assert!(wilson(0, 0).is_none() && clopper_pearson(0, 0).is_none());
}

#[test]
fn newcombe_difference_of_proportions() {
    for c in cases("newcombe_diff") {
        let got = newcombe_difference(u(&c, "k1"), u(&c, "n1"), u(&c, "k2"), u(&c, "n2")).unwrap();
        assert!(close(got.lo, f(&c, "lo"), TOLERANCE), "{c}: {got:?}");
        assert!(close(got.hi, f(&c, "hi"), TOLERANCE), "{c}: {got:?}");
    }
}

#[test]
fn auroc_with_ties_and_delong() {
    for c in cases("auroc") {
        let labels: Vec<bool> = c["labels"]
            .as_array()
            .unwrap()
            .iter()
            .map(|l| l.as_u64() == Some(1))
            .collect();
        let scores = floats(&c["scores"]);
        let name = c["name"].as_str().unwrap_or("?");
        let a = auroc(&labels, &scores).unwrap();
        assert!(close(a, f(&c, "auroc"), TOLERANCE), "{name}: auroc {a}");
        let d = delong(&labels, &scores).unwrap();
        assert!(close(d.auroc, a, 1e-15), "{name}");
        assert!(
            close(d.variance, f(&c, "delong_var"), TOLERANCE),
            "{name}: var {}",
            d.variance
        );
        assert!(
            close(
                d.variance,
                f(&c, "package_var"),
                FLOAT32_REFERENCE_TOLERANCE
            ),
            "{name}: var {} vs confidenceinterval",
            d.variance
        );
        let ml = floats(&c["mlstatkit_ci"]);
        assert!(
            close(d.ci.lo, ml[0], TOLERANCE) && close(d.ci.hi, ml[1], TOLERANCE),
            "{name}: {:?} vs MLstatkit {ml:?}",
            d.ci
        );
        assert!(
            close(d.ci.lo, f(&c, "delong_lo"), TOLERANCE)
                && close(d.ci.hi, f(&c, "delong_hi"), TOLERANCE)
        );
    }
}

/// One row of a cell table with only the required columns.
fn table_cell(seed: i64, arm: Arm, success: bool) -> Cell {
    Cell {
        task: "t".into(),
        seed,
        arm,
        draw: 0,
        success,
        steps: None,
        horizon: None,
        strong_steps: None,
        fires: None,
        planned_strong_steps: None,
        unspent_success: None,
        unspent_failure: None,
        unspent_horizon: None,
        halted: false,
        stratum: None,
        host: None,
        compute: None,
        alpha: None,
        origin: format!("test:{seed}/{arm}"),
    }
}

/// B>A, the net benefit, against scipy 1.17.1 (`pip install scipy`):
///
/// ```python
/// from scipy.stats import binomtest, binom
/// binomtest(37, 58, 0.5, alternative="greater").pvalue  # 0.023970162035833492
/// binom.sf(37, 58, 0.5) + 0.5 * binom.pmf(37, 58, 0.5)  # 0.01817158997852695
/// ```
///
/// on 120 cells: A fails on 60, of which B recovers 37; A succeeds on 60, of
/// which B disrupts 21. The paper's sign test on the 60 A-failing cells:
/// `binomtest(37, 37, 0.5, alternative="greater").pvalue` = 0.5³⁷.
#[test]
fn b_over_a_is_the_exact_mcnemar_of_recovered_against_disrupted() {
    let cells: Vec<Cell> = (0..120i64)
        .flat_map(|i| {
            let a = i >= 60;
            let b = if a { i >= 81 } else { i < 37 };
            [table_cell(i, Arm::A, a), table_cell(i, Arm::B, b)]
        })
        .collect();
    let cfg = AnalysisConfig {
        boot: 200,
        ..AnalysisConfig::default()
    };
    let s = analyze(&CellTable::new(cells).unwrap(), &cfg).unwrap();
    let n = &s.primary[0];
    assert_eq!(n.name, "B>A");
    assert_eq!(
        (n.b_wins, n.other_wins, n.n_pairs),
        (Some(37), Some(21), 120)
    );
    let (p, mid_p) = (0.023970162035833492, 0.01817158997852695);
    assert!((n.p - p).abs() < 1e-12 * p, "{n:?}");
    assert!((n.mid_p - mid_p).abs() < 1e-12 * mid_p, "{n:?}");
    // C and D are absent: they enter Holm with p = 1, so B>A's Holm p is 3p.
    assert!((n.p_holm - 3.0 * p).abs() < 1e-12);
    assert!(!n.won);
    let paper = &s.paper_sign_test;
    assert_eq!((paper.recovered, paper.n_pairs), (Some(37), 60));
    assert!((paper.p.unwrap() - 0.5f64.powi(37)).abs() < 1e-24);
}
