//! Timing against budget on a synthetic cell table whose advantage is known:
//! at α = 0.05 (B's duty cycle 10%) B recovers 30 of the 60 A-failing cells
//! and C and D recover 5 each, on other cells; at the headline α = 0.1 (duty
//! 40%) B, C and D recover the same 20 cells. The curve must show an advantage
//! whose interval lies above 0 at the small budget and none at the large one.

use aegis_analysis::analysis::timing_budget;
use aegis_analysis::stats::{benjamini_hochberg, mcnemar_greater};
use aegis_analysis::{analyze, AnalysisConfig, Arm, Cell, CellTable};

const HEADLINE: f64 = 0.1;
const SMALL: f64 = 0.05;

fn cell(seed: i64, arm: Arm, success: bool, strong: u64, alpha: Option<f64>) -> Cell {
    Cell {
        task: ["t0", "t1", "t2"][(seed % 3) as usize].into(),
        seed,
        arm,
        draw: 0,
        success,
        steps: Some(100),
        horizon: Some(280),
        strong_steps: Some(strong),
        fires: Some(1),
        planned_strong_steps: None,
        unspent_success: None,
        unspent_failure: None,
        unspent_horizon: None,
        halted: false,
        stratum: None,
        host: None,
        compute: None,
        alpha,
        origin: format!("test:{seed}/{arm}@{alpha:?}"),
    }
}

/// 80 cells; A fails on seeds 0..60. Headline (ρ_B = 0.4): B, C, D and the
/// placebo recover seeds 0..20. Small budget (ρ_B = 0.1): B recovers 0..30,
/// C recovers 40..45, D 45..50, the placebo 50..55.
fn rows() -> (Vec<Cell>, Vec<Cell>) {
    let (mut headline, mut sweep) = (Vec::new(), Vec::new());
    for seed in 0..80i64 {
        let a_fails = seed < 60;
        headline.push(cell(seed, Arm::A, !a_fails, 0, None));
        for arm in [Arm::B, Arm::C, Arm::D, Arm::Placebo] {
            let success = !a_fails || seed < 20;
            headline.push(cell(seed, arm, success, 40, None));
        }
        let small = |arm: Arm| match arm {
            Arm::B => seed < 30,
            Arm::C => (40..45).contains(&seed),
            Arm::D => (45..50).contains(&seed),
            _ => (50..55).contains(&seed),
        };
        for arm in [Arm::B, Arm::C, Arm::D, Arm::Placebo] {
            let success = !a_fails || small(arm);
            sweep.push(cell(seed, arm, success, 10, Some(SMALL)));
        }
    }
    (headline, sweep)
}

fn config() -> AnalysisConfig {
    AnalysisConfig {
        boot: 2000,
        ..AnalysisConfig::default()
    }
}

#[test]
fn a_known_advantage_at_one_budget_and_none_at_another_gives_that_curve() {
    let (headline, sweep) = rows();
    let table = CellTable::new(headline).unwrap();
    let cfg = config();
    let cells = analyze(&table, &cfg).unwrap();
    let t = timing_budget(&table, &cells, &sweep, &cfg, HEADLINE)
        .unwrap()
        .expect("controls ran at another α");
    assert_eq!(t.points.len(), 2);
    let (small, head) = (&t.points[0], &t.points[1]);
    assert_eq!((small.alpha, head.alpha), (SMALL, HEADLINE));
    assert!(head.headline && !small.headline);
    assert_eq!(small.b_duty_cycle, Some(0.1));
    assert_eq!(head.b_duty_cycle, Some(0.4));
    assert_eq!((small.n_a_fail, head.n_a_fail), (60, 60));
    assert_eq!(small.rtr["B"], Some(0.5));
    assert_eq!(small.rtr["C"], Some(5.0 / 60.0));
    assert_eq!(head.rtr["D"], Some(20.0 / 60.0));

    let get = |p: &aegis_analysis::summary::TimingPoint, name: &str| {
        p.contrasts.iter().find(|c| c.name == name).unwrap().clone()
    };
    // The small budget: B wins 30 cells, the control 5, none both.
    for name in ["B>C", "B>D"] {
        let c = get(small, name);
        assert_eq!((c.b_wins, c.other_wins, c.n_pairs), (30, 5, 60), "{name}");
        assert!((c.diff.unwrap() - 25.0 / 60.0).abs() < 1e-12);
        assert!(c.ci.unwrap()[0] > 0.0, "{name}: {:?}", c.ci);
        assert_eq!(c.p, mcnemar_greater(30, 5).p);
        assert!(!c.confirmatory && c.adjustment.starts_with("BH, exploratory"));
        assert!(c.budget.matched, "{name}: {:?}", c.budget);
    }
    // The placebo: 5 wins against C's and D's 5, on different cells.
    let pc = get(small, "placebo>C");
    assert_eq!((pc.b_wins, pc.other_wins), (5, 5));
    // The exploratory family is the four contrasts of the small budget, under BH.
    let p: Vec<f64> = ["B>C", "B>D", "placebo>C", "placebo>D"]
        .iter()
        .map(|n| get(small, n).p)
        .collect();
    let bh = benjamini_hochberg(&p);
    for (name, adjusted) in ["B>C", "B>D", "placebo>C", "placebo>D"].iter().zip(bh) {
        let c = get(small, name);
        assert_eq!(c.p_adjusted, adjusted, "{name}");
        assert_eq!(c.won, adjusted < cfg.fdr, "{name}");
    }
    assert!(get(small, "B>D").won && !get(small, "placebo>D").won);
    // The headline budget: every arm recovers the same cells, so no advantage,
    // and its contrasts are the primary family's, confirmatory.
    for name in ["B>C", "B>D"] {
        let c = get(head, name);
        assert_eq!((c.b_wins, c.other_wins), (0, 0), "{name}");
        assert_eq!(c.diff, Some(0.0));
        assert!(c.confirmatory && c.adjustment.starts_with("Holm, primary"));
        let primary = cells.primary.iter().find(|p| p.name == name).unwrap();
        assert_eq!((c.p_adjusted, c.ci), (primary.p_holm, primary.ci));
        assert!(!c.won);
    }
    assert!(
        t.takeaway
            .contains("against the random trigger D at B's duty cycles 10% (α = 0.05), and not at 40% (α = 0.1)"),
        "{}",
        t.takeaway
    );
    assert!(t
        .takeaway
        .contains("; against the scheduled control C at B's duty cycles 10% (α = 0.05), and not at 40% (α = 0.1)."));
}

#[test]
fn no_controls_at_another_alpha_gives_no_curve_and_a_tie_everywhere_says_so() {
    let (headline, sweep) = rows();
    let table = CellTable::new(headline).unwrap();
    let cfg = config();
    let cells = analyze(&table, &cfg).unwrap();
    let only_b: Vec<Cell> = sweep.iter().filter(|c| c.arm == Arm::B).cloned().collect();
    assert!(timing_budget(&table, &cells, &only_b, &cfg, HEADLINE)
        .unwrap()
        .is_none());
    // At the small budget, the controls recover exactly B's cells.
    let tied: Vec<Cell> = sweep
        .iter()
        .map(|c| Cell {
            success: c.seed >= 60 || c.seed < 30,
            ..c.clone()
        })
        .collect();
    let t = timing_budget(&table, &cells, &tied, &cfg, HEADLINE)
        .unwrap()
        .unwrap();
    assert!(
        t.takeaway.contains("at none of B's duty cycles")
            && t.takeaway.ends_with(
                "the probe's timing did no better than the controls at any budget tried."
            ),
        "{}",
        t.takeaway
    );
}
