//! The whole report from the demo `summary.json`, read through the typed
//! `Summary`: every figure and table the demo supports is written and non-empty.

use std::path::Path;

use aegis_analysis::Summary;

/// The figures the demo summary supports (it has scores, traces, an α sweep
/// with its controls and B's duty cycle, but no replicate draws).
const FIGURES: [&str; 10] = [
    "rtr-bars",
    "recovery-compute",
    "forest",
    "strata",
    "roc",
    "auroc-fraction",
    "cost-wedge",
    "trajectory-strip",
    "alpha-sweep",
    "timing-budget",
];

const TABLES: [&str; 7] = [
    "confirm-rtr",
    "harm",
    "budget",
    "strata",
    "kill",
    "deviations",
    "timing-budget",
];

fn demo() -> Summary {
    let path = Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/fixtures/demo-summary.json");
    let text = std::fs::read_to_string(&path).unwrap();
    Summary::from_json_str(&text).unwrap()
}

fn non_empty(dir: &Path, file: &str) {
    let path = dir.join(file);
    let len = std::fs::metadata(&path)
        .unwrap_or_else(|e| panic!("{}: {e}", path.display()))
        .len();
    assert!(len > 0, "{} is empty", path.display());
}

#[test]
fn the_demo_summary_renders_every_figure_and_table() {
    let dir = tempfile::tempdir().unwrap();
    aegis_report::write_report(&demo(), dir.path()).unwrap();
    for name in FIGURES {
        for ext in ["png", "svg"] {
            non_empty(dir.path(), &format!("{name}.{ext}"));
        }
    }
    for name in TABLES {
        for ext in ["csv", "md", "tex"] {
            non_empty(dir.path(), &format!("{name}.{ext}"));
        }
    }
    non_empty(dir.path(), "report.html");
    non_empty(dir.path(), "report.md");

    // No replicate draws: the robustness figure is skipped, and says why.
    assert!(!dir.path().join("robustness.png").exists());
    let html = std::fs::read_to_string(dir.path().join("report.html")).unwrap();
    assert!(html.contains("<li><b>robustness</b>: no cell carries more than one draw</li>"));
    for name in FIGURES {
        assert!(html.contains(&format!("<figure id=\"{name}\">")), "{name}");
    }
    for name in TABLES {
        assert!(html.contains(&format!("<table id=\"{name}\">")), "{name}");
    }
}

#[test]
fn the_figures_and_tables_follow_the_summary() {
    let s = demo();
    let dir = tempfile::tempdir().unwrap();
    let (figures, skipped) = aegis_report::write_figures(&s, dir.path()).unwrap();
    let names: Vec<&str> = figures.iter().map(|f| f.name.as_str()).collect();
    assert_eq!(names, FIGURES);
    assert_eq!(
        skipped.iter().map(|k| k.name.as_str()).collect::<Vec<_>>(),
        ["robustness"]
    );
    assert!(figures[0]
        .caption
        .contains(&format!("on the {} cells", s.n_a_fail)));
    let tables = aegis_report::build_tables(&s);
    assert_eq!(
        tables.iter().map(|t| t.name.as_str()).collect::<Vec<_>>(),
        TABLES
    );
    // One harm row per arm that ran, in the summary's (sorted) order.
    let arms: Vec<&str> = tables[1].rows.iter().map(|r| r[0].as_str()).collect();
    assert_eq!(arms, s.arms.keys().map(String::as_str).collect::<Vec<_>>());
}

#[test]
fn the_verdict_says_plainly_what_the_controls_showed_and_report_md_has_the_power_note() {
    // The demo, made to have B tying D 13:13 at a matched budget, and B>C won
    // but not budget-matched (0.942), so that it alone keeps K2 from
    // triggering (as an earlier demo had it).
    let mut s = demo();
    for c in &mut s.primary {
        if c.name == "B>D" {
            (c.b_wins, c.other_wins, c.won) = (Some(13), Some(13), false);
            c.budget.matched = true;
        }
        if c.name == "B>C" {
            c.won = true;
            c.budget.matched = false;
            (c.budget.ratio_a_fail, c.budget.ratio_all) = (Some(0.942), Some(0.954));
        }
    }
    s.kill.k2.triggered = Some(false);
    s.kill.k2.verdict = aegis_analysis::analysis::verdict(Some(false));
    let dir = tempfile::tempdir().unwrap();
    aegis_report::write_report(&s, dir.path()).unwrap();
    let md = std::fs::read_to_string(dir.path().join("report.md")).unwrap();
    let html = std::fs::read_to_string(dir.path().join("report.html")).unwrap();
    for text in [&md, &html] {
        assert!(
            text.contains(
                "B won 13 and a random trigger (D) won 13. The probe's timing did no better than \
                 a random trigger (D) at the same budget."
            ),
            "no plain B>D sentence"
        );
    }
    let k2 = "it is not triggered only because B>C (strong steps 0.942 of B's on the A-failing \
              pool and 0.954 over all cells) was won, and that contrast is not budget-matched";
    assert!(
        md.contains(k2),
        "the K2 line does not say what keeps it from triggering"
    );
    assert!(html.contains(&k2.replace('>', "&gt;")));
    // report.md ends with the power note that Table 4's caption refers to, as report.html does.
    assert!(!s.power_note.is_empty());
    assert!(md.contains("## Power note"));
    assert!(md.contains(&s.power_note[0]));
}

#[test]
fn a_control_off_budget_over_all_cells_is_named_with_both_ratios() {
    // The demo's D, moved off budget over all cells only: 1.064 of B's
    // strong steps there (D held to its episode's end once gave that), its
    // A-failing ratio unchanged, outside [0.95, 1.05]: not budget-matched.
    let mut s = demo();
    let bd = s.primary.iter_mut().find(|c| c.name == "B>D").unwrap();
    assert!(bd.budget.matched, "the demo's B>D was budget-matched");
    bd.budget.ratio_all = Some(1.064);
    bd.budget.matched = false;
    let bd = bd.clone();
    let dir = tempfile::tempdir().unwrap();
    aegis_report::write_report(&s, dir.path()).unwrap();
    let md = std::fs::read_to_string(dir.path().join("report.md")).unwrap();
    let both = format!(
        "of B's on the A-failing pool and {:.3} over all cells",
        bd.budget.ratio_all.unwrap()
    );
    assert!(
        md.contains(&both),
        "the B>D verdict does not name both ratios"
    );
}
