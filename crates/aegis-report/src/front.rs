//! The report's front matter: what was run, the verdict table, the kill
//! criteria one line each, a glossary, and one-sentence takeaways computed
//! from the numbers.

use aegis_analysis::cells::Arm;
use aegis_analysis::summary::{PlanStatus, Setup, KILL_DEFINITIONS};
use aegis_analysis::Summary;

use crate::table::Table;
use crate::tables::kill_criteria;

/// The setup paragraph: world, policies with their weight hashes, grid, plan,
/// α and the number of cells, in sentences.
pub(crate) fn setup_paragraph(s: &Summary) -> Vec<String> {
    let mut out = Vec::new();
    match &s.setup {
        Some(setup) => out.extend(setup_sentences(setup, s)),
        None => out.push(format!(
            "Analysed from the cell table {} alone: no plan recorded the world, the policies or the grid.",
            s.inputs.cells
        )),
    }
    let plan = match (&s.plan.sha256, s.plan.status) {
        (Some(h), status) => format!(
            "Pre-registration plan SHA-256 {} ({}).",
            short(h),
            match status {
                PlanStatus::Matches => "matches the hash recorded when it was frozen",
                PlanStatus::ChangedAccepted =>
                    "changed since it was frozen; accepted as a deviation",
                PlanStatus::NotRecorded => "no hash was recorded with the run",
                PlanStatus::NoPlanGiven => "no plan given",
            }
        ),
        (None, _) => "No pre-registration plan was checked.".into(),
    };
    out.push(format!(
        "{} cells (task × seed), {} of them A-failing; {} rows in all. {plan}",
        s.n_cells, s.n_a_fail, s.n_rows
    ));
    out
}

fn short(hash: &str) -> &str {
    &hash[..hash.len().min(12)]
}

fn setup_sentences(setup: &Setup, s: &Summary) -> Vec<String> {
    let mut out = Vec::new();
    let world = setup.world.as_deref().unwrap_or("unrecorded");
    out.push(match world {
        "embedded" => "World: the embedded default, a rapier3d physics tabletop with ten LIBERO-Spatial-style \
                       tasks and small behaviour-cloned policies; not LIBERO."
            .into(),
        other => format!("World: {other}."),
    });
    if !setup.policies.is_empty() {
        let roles: Vec<String> = ["weak", "strong", "second_strong"]
            .iter()
            .filter_map(|role| {
                setup.policies.get(*role).map(|p| {
                    format!(
                        "{role} {} (weights SHA-256 {})",
                        p.source,
                        short(&p.weights_sha256)
                    )
                })
            })
            .collect();
        out.push(format!("Policies: {}.", roles.join("; ")));
    }
    let seeds = setup
        .main_seeds
        .map_or("unrecorded seeds".into(), |[a, b]| {
            format!(
                "main seeds {a}..{b} ({} per task, half-open)",
                b.saturating_sub(a)
            )
        });
    out.push(format!(
        "Grid: {} tasks × {seeds}; arms {}; headline α = {}.",
        setup.tasks.len(),
        if setup.arms.is_empty() {
            s.arms.keys().cloned().collect::<Vec<_>>().join(", ")
        } else {
            setup.arms.join(", ")
        },
        setup.alpha.map_or("unrecorded".into(), |a| format!("{a}"))
    ));
    if let (Some(p), Some(t)) = (&setup.probe_sha256, &setup.thresholds_sha256) {
        out.push(format!(
            "Probe SHA-256 {}, thresholds SHA-256 {}.",
            short(p),
            short(t)
        ));
    }
    out
}

/// The glossary: the arms and the terms the report uses. The arms' and the
/// kill criteria's entries are the analysis's own definitions
/// ([`Arm::describe`], [`KILL_DEFINITIONS`]), so the glossary cannot say what
/// the tables do not.
pub(crate) fn glossary() -> Vec<(&'static str, String)> {
    let mut out: Vec<(&'static str, String)> = Arm::ALL
        .iter()
        .map(|a| (a.as_str(), a.describe().to_string()))
        .collect();
    for (term, meaning) in [
        ("RTR", "recovered-task rate: Pr[arm succeeds | A fails on that (task, seed)], on the A-failing pool."),
        ("A-failing pool", "the cells (task, seed) where A failed; RTR and the primary family are computed on it."),
        ("duty cycle", "the share of executed steps run by the strong policy."),
        ("budget-matched", "a control whose strong steps over B's, on the A-failing pool and over all cells, both lie in the pre-registered parity tolerance; measured, not assumed (budget table)."),
        ("compute units", "per chunk, the policies' parameter counts in billions by default (weak 0.45, strong 4.14; a probe read is free)."),
    ] {
        out.push((term, meaning.to_string()));
    }
    for (k, meaning) in KILL_DEFINITIONS {
        out.push((k, format!("kill criterion: {meaning}")));
    }
    out
}

/// The verdict table: one row per primary contrast (and the net benefit):
/// wins:losses, Holm p, RTR difference with its CI, verdict.
pub(crate) fn verdict_table(s: &Summary) -> Table {
    let sci = |p: f64| format!("{p:.2e}");
    let mut rows = Vec::new();
    for c in &s.primary {
        if !c.tested {
            rows.push(vec![
                c.name.clone(),
                "—".into(),
                "—".into(),
                "—".into(),
                format!(
                    "not tested{}",
                    c.why
                        .as_deref()
                        .map_or(String::new(), |w| format!(" ({w})"))
                ),
            ]);
            continue;
        }
        let counts = match (c.b_wins, c.other_wins) {
            (Some(b), Some(o)) => format!("{b}:{o}"),
            _ => "—".into(),
        };
        let diff = match (c.diff, c.ci) {
            (Some(d), Some([lo, hi])) => format!("{d:+.3} [{lo:+.3}, {hi:+.3}]"),
            (Some(d), None) => format!("{d:+.3}"),
            _ => "—".into(),
        };
        let mut verdict = if c.won { "won" } else { "not won" }.to_string();
        if !c.budget.matched {
            verdict.push_str(&match &c.budget.note {
                Some(note) => format!(" (not budget-matched by design: {note})"),
                None => format!(
                    ", not budget-matched (its strong steps are {})",
                    budget_ratios(&c.budget)
                ),
            });
        }
        let name = if c.name == "B>A" {
            format!("B>A (net benefit, all {} cells)", c.n_pairs)
        } else {
            c.name.clone()
        };
        rows.push(vec![name, counts, sci(c.p_holm), diff, verdict]);
    }
    Table {
        name: "verdict".into(),
        caption: "The primary family (Holm): B's wins against the other arm's on the A-failing pool (for B>A, \
                  its net benefit: cells B recovered against cells B disrupted, over all cells), the adjusted p, \
                  and B's RTR minus the other's (for B>A, B's success rate minus A's) with its paired-bootstrap 95% CI; \
                  won = the Holm p below the family's level, the test alone"
            .into(),
        columns: ["contrast", "wins:losses", "Holm p", "RTR difference [95% CI]", "verdict"]
            .map(String::from)
            .to_vec(),
        rows,
    }
}

/// One line per kill criterion. K2's says so when only a contrast that is not
/// budget-matched keeps it from triggering.
pub(crate) fn kill_lines(s: &Summary) -> Vec<String> {
    kill_criteria(&s.kill)
        .into_iter()
        .map(|(k, v)| {
            let t = match v.triggered {
                Some(true) => "TRIGGERED",
                Some(false) => "not triggered",
                None => "not evaluated",
            };
            let mut line = format!("{k} {t}: {}", v.why);
            if k == "K2" && v.triggered == Some(false) {
                if let Some(note) = k2_rests_on_unmatched(s, v) {
                    line.push_str(&format!("; {note}"));
                }
            }
            line
        })
        .collect()
}

/// When K2 is not triggered only because B>C or B>D was won, and every won one
/// of them is not budget-matched: the sentence that says so.
fn k2_rests_on_unmatched(
    s: &Summary,
    k2: &aegis_analysis::summary::KillCriterion,
) -> Option<String> {
    use aegis_analysis::summary::Stratification;
    if k2.stratification == Some(Stratification::Survives) {
        return None;
    }
    let won: Vec<&aegis_analysis::summary::PrimaryContrast> = s
        .primary
        .iter()
        .filter(|c| (c.name == "B>C" || c.name == "B>D") && c.won)
        .collect();
    if won.is_empty() || won.iter().any(|c| c.budget.matched) {
        return None;
    }
    let names: Vec<String> = won
        .iter()
        .map(|c| format!("{} (strong steps {})", c.name, budget_ratios(&c.budget)))
        .collect();
    Some(format!(
        "it is not triggered only because {} was won, and that contrast is not budget-matched",
        names.join(" and ")
    ))
}

/// Plain sentences under the verdict table for what a reader must not miss:
/// a control B did not beat, said in words.
pub(crate) fn verdict_notes(s: &Summary) -> Vec<String> {
    let mut out = Vec::new();
    for (name, what) in [
        ("B>D", "a random trigger (D)"),
        ("B>C", "a blind schedule (C)"),
    ] {
        let Some(c) = s.primary.iter().find(|c| c.name == name && c.tested) else {
            continue;
        };
        if c.won {
            continue;
        }
        let (Some(b), Some(o)) = (c.b_wins, c.other_wins) else {
            continue;
        };
        let budget = if c.budget.matched {
            "at the same budget".to_string()
        } else {
            format!(
                "at a budget that is not matched (its strong steps are {})",
                budget_ratios(&c.budget)
            )
        };
        out.push(if b <= o {
            format!(
                "{name} is not won: on the A-failing cells where they differ, B won {b} and {what} \
                 won {o}. The probe's timing did no better than {what} {budget}."
            )
        } else {
            format!(
                "{name} is not won: B won {b} to {o} on the A-failing cells where they differ, \
                 which the pre-registered test (Holm p {:.3}) does not tell apart from chance; \
                 the probe's timing is not shown to beat {what} {budget}.",
                c.p_holm
            )
        });
    }
    out
}

/// A one-sentence takeaway for a figure, computed from the summary; `None`
/// when the figure's numbers say it themselves (its caption).
pub(crate) fn figure_takeaway(s: &Summary, figure: &str) -> Option<String> {
    let rtr = |arm: &str| s.arms.get(arm).and_then(|a| a.rtr);
    match figure {
        "rtr-bars" => {
            let b = rtr("B")?;
            let others: Vec<String> = ["C", "D", "always_strong"]
                .iter()
                .filter_map(|a| rtr(a).map(|r| format!("{a} {r:.2}")))
                .collect();
            Some(format!(
                "B recovers {:.0}% of the {} A-failing cells{}.",
                100.0 * b,
                s.n_a_fail,
                if others.is_empty() {
                    String::new()
                } else {
                    format!(" (RTR {b:.2}; {})", others.join(", "))
                }
            ))
        }
        "cost-wedge" | "recovery-compute" => s.cost_relative_to_always_strong.map(|c| {
            format!(
                "B costs {:.0}% of always-strong's compute per step.",
                100.0 * c
            )
        }),
        "forest" => {
            let tasks = &s.per_task;
            let recovered = tasks.iter().filter(|t| t.recovered > 0).count();
            (!tasks.is_empty()).then(|| {
                format!(
                    "B recovers at least one A-failure in {recovered} of {} tasks.",
                    tasks.len()
                )
            })
        }
        "roc" => {
            let a = s.auroc.as_ref()?;
            let e = a.early_window.as_ref()?;
            let auc = e.auroc?;
            let best_other = a
                .signals
                .iter()
                .filter(|(name, _)| **name != a.signal)
                .filter_map(|(name, sig)| sig.early_window.auroc.map(|v| (name, v)))
                .max_by(|x, y| x.1.total_cmp(&y.1));
            Some(match best_other {
                Some((name, v)) => format!(
                    "The {} signal separates failing from successful episodes early (AUROC {auc:.2}), {} the best complementary signal, {name} ({v:.2}).",
                    a.signal,
                    if auc > v { "above" } else { "not above" }
                ),
                None => format!("The {} signal's early-window AUROC is {auc:.2}.", a.signal),
            })
        }
        "auroc-fraction" => {
            let a = s.auroc.as_ref()?;
            let best = a
                .by_fraction
                .iter()
                .filter_map(|f| f.auroc.map(|v| (f.fraction, v)))
                .max_by(|x, y| x.1.total_cmp(&y.1))?;
            Some(format!(
                "The probe reads failure best at t/T = {:.2} (AUROC {:.2}).",
                best.0, best.1
            ))
        }
        "strata" => {
            let met = s.strata.values().filter(|st| st.floor_met).count();
            Some(format!(
                "{met} of the {} strata meet the discordant-pair floor; the others are reported as exact p-values only.",
                s.strata.len()
            ))
        }
        "alpha-sweep" => {
            let points = s.alpha_sweep.as_ref()?;
            let (lo, hi) = (points.first()?, points.last()?);
            Some(format!(
                "From α = {} to α = {}, B's recovery goes from {} to {} and its duty cycle from {} to {}.",
                lo.alpha,
                hi.alpha,
                lo.rtr.map_or("—".into(), |r| format!("{r:.2}")),
                hi.rtr.map_or("—".into(), |r| format!("{r:.2}")),
                lo.duty_cycle.map_or("—".into(), |r| format!("{r:.2}")),
                hi.duty_cycle.map_or("—".into(), |r| format!("{r:.2}")),
            ))
        }
        "timing-budget" => s.timing_budget.as_ref().map(|t| t.takeaway.clone()),
        "trajectory-strip" => s.trajectory_strip.as_ref().map(|t| {
            format!(
                "{} traced episodes, each a row of its per-step risk scores.",
                t.episodes.len()
            )
        }),
        _ => None,
    }
}

/// "0.812 of B's on the A-failing pool and 0.904 over all cells": the two
/// strong-step ratios a contrast's budget label is decided from.
pub(crate) fn budget_ratios(b: &aegis_analysis::summary::ContrastBudget) -> String {
    let r = |v: Option<f64>| v.map_or("an undefined fraction".into(), |r| format!("{r:.3}"));
    format!(
        "{} of B's on the A-failing pool and {} over all cells",
        r(b.ratio_a_fail),
        r(b.ratio_all)
    )
}

#[cfg(test)]
mod tests {
    use super::*;

    fn demo() -> Summary {
        let path = concat!(
            env!("CARGO_MANIFEST_DIR"),
            "/tests/fixtures/demo-summary.json"
        );
        Summary::from_json_str(&std::fs::read_to_string(path).unwrap()).unwrap()
    }

    #[test]
    fn an_untested_contrast_says_so_and_never_null_or_p_1() {
        let mut s = demo();
        let d = &mut s.primary[2];
        (d.tested, d.why) = (false, Some("arm D did not run".into()));
        let t = verdict_table(&s);
        let row = &t.rows[2];
        assert_eq!(row[0], "B>D");
        assert_eq!(row[1..4], ["—", "—", "—"]);
        assert_eq!(row[4], "not tested (arm D did not run)");
        assert!(!t.rows.iter().flatten().any(|c| c.contains("null")));
    }

    #[test]
    fn the_verdict_table_reads_counts_p_and_intervals() {
        let s = demo();
        let t = verdict_table(&s);
        let b_a = &t.rows[0];
        let c = &s.primary[0];
        assert_eq!(
            b_a[1],
            format!("{}:{}", c.b_wins.unwrap(), c.other_wins.unwrap())
        );
        assert!(b_a[3].contains('[') && b_a[3].contains(']'), "{b_a:?}");
        assert!(b_a[4].starts_with("won") || b_a[4].starts_with("not won"));
    }

    #[test]
    fn the_setup_names_the_embedded_world_and_a_missing_plan() {
        let mut s = demo();
        s.setup = None;
        let text = setup_paragraph(&s).join(" ");
        assert!(text.contains("no plan recorded the world"), "{text}");
        s.setup = Some(Setup {
            world: Some("embedded".into()),
            tasks: (0..10).collect(),
            main_seeds: Some([1000, 1020]),
            alpha: Some(0.1),
            ..Setup::default()
        });
        let text = setup_paragraph(&s).join(" ");
        assert!(
            text.contains("not LIBERO")
                && text.contains("10 tasks × main seeds 1000..1020 (20 per task"),
            "{text}"
        );
    }

    #[test]
    fn every_figure_of_the_demo_has_a_takeaway_from_its_numbers() {
        let s = demo();
        for figure in [
            "rtr-bars",
            "recovery-compute",
            "forest",
            "strata",
            "roc",
            "auroc-fraction",
            "cost-wedge",
        ] {
            let t = figure_takeaway(&s, figure).unwrap_or_else(|| panic!("{figure}: no takeaway"));
            assert!(
                t.ends_with('.') && t.chars().any(|c| c.is_ascii_digit()),
                "{figure}: {t}"
            );
        }
        if s.alpha_sweep.is_some() {
            assert!(figure_takeaway(&s, "alpha-sweep").is_some());
        }
        let timing = figure_takeaway(&s, "timing-budget").expect("the demo sweeps its controls");
        assert!(
            timing.contains("duty cycles") && timing.ends_with('.'),
            "{timing}"
        );
        if s.trajectory_strip.is_some() {
            assert!(figure_takeaway(&s, "trajectory-strip").is_some());
        }
    }

    #[test]
    fn the_glossary_says_what_the_protocol_does() {
        let terms: std::collections::BTreeMap<&str, String> = glossary().into_iter().collect();
        for arm in Arm::ALL {
            assert_eq!(terms[arm.as_str()], arm.describe(), "{arm}");
        }
        // helm replans with the weak policy; safe halts; neither runs the strong policy.
        assert!(
            terms["helm"].contains("the weak policy replans"),
            "{}",
            terms["helm"]
        );
        assert!(!terms["helm"].contains("re-run with the strong"));
        assert!(
            terms["safe"].contains("halts the episode"),
            "{}",
            terms["safe"]
        );
        // C and D are not called budget-matched: that is measured, per contrast.
        for arm in ["C", "D"] {
            assert!(
                terms[arm].contains("is measured in the budget table"),
                "{arm}"
            );
            assert!(!terms[arm].contains("(budget-matched)"), "{arm}");
        }
        // The kill criteria are the kill table's.
        for (k, meaning) in KILL_DEFINITIONS {
            assert_eq!(terms[k], format!("kill criterion: {meaning}"));
        }
        assert!(terms["K4"].contains("prior-art"), "{}", terms["K4"]);
    }
}
