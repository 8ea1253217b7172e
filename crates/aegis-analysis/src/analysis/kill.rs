//! The kill criteria the cell table decides (design §6): K2 (the gain must
//! survive stratification, each stratum by its exact test, or B must beat C
//! or D), K3 (B's duty cycle) and
//! K4 (a manual entry). K1 reads the step-score table: see
//! [`crate::probe_auc::auroc_summary`].

use std::collections::BTreeMap;

use super::{verdict, AnalysisConfig, CellKill};
use crate::cells::{Arm, Stratum};
use crate::summary::{
    KillCriterion, PrimaryContrast, SecondaryContrast, Stratification, StratumContrast,
    StratumSummary, Verdict,
};

/// K0 from the placebo's contrasts, K2 from the primary family and the
/// strata, K3 from B's duty cycle, and K4.
pub(super) fn kill(
    arms: &[Arm],
    primary: &[PrimaryContrast],
    secondary: &[SecondaryContrast],
    strata: &BTreeMap<String, StratumSummary>,
    b_duty: Option<f64>,
    cfg: &AnalysisConfig,
) -> CellKill {
    let k2 = if [Arm::B, Arm::C, Arm::D].iter().all(|a| arms.contains(a)) {
        k2(primary, strata, cfg)
    } else {
        KillCriterion {
            stratification: None,
            triggered: None,
            verdict: verdict(None),
            why: "needs arms B, C and D in the cell table".into(),
        }
    };
    let k3 = match b_duty {
        Some(r) => KillCriterion {
            stratification: None,
            triggered: Some(r > 0.5),
            verdict: verdict(Some(r > 0.5)),
            why: format!("B's duty cycle is {r:.4} (kill above 0.5)"),
        },
        None => KillCriterion {
            stratification: None,
            triggered: None,
            verdict: verdict(None),
            why: "the cell table has no steps/strong_steps for arm B".into(),
        },
    };
    let k4 = KillCriterion {
        stratification: None,
        triggered: None,
        verdict: Verdict::ManualEntry,
        why: "manual entry: a prior-art check, not computable from logs".into(),
    };
    CellKill {
        k0: k0(arms, secondary),
        k2,
        k3,
        k4,
    }
}

/// K0, the fairness of the controls: triggered when the placebo gate (B's
/// gate on another cell's scores) beats C or D under BH. A placebo carries
/// no information about the episode, so a control it beats is one that B
/// could beat without timing anything.
fn k0(arms: &[Arm], secondary: &[SecondaryContrast]) -> KillCriterion {
    if !arms.contains(&Arm::Placebo) || !(arms.contains(&Arm::C) || arms.contains(&Arm::D)) {
        return KillCriterion {
            stratification: None,
            triggered: None,
            verdict: verdict(None),
            why: "needs the placebo arm and C or D in the cell table".into(),
        };
    }
    let listed: Vec<&SecondaryContrast> = secondary
        .iter()
        .filter(|c| c.name == "placebo>C" || c.name == "placebo>D")
        .collect();
    let won: Vec<&str> = listed
        .iter()
        .filter(|c| c.won)
        .map(|c| c.name.as_str())
        .collect();
    let triggered = !won.is_empty();
    let counts: Vec<String> = listed
        .iter()
        .map(|c| {
            format!(
                "{} {}:{} BH p {:.3}{}",
                c.name,
                c.b_wins,
                c.other_wins,
                c.p_bh,
                if c.won { " won" } else { "" }
            )
        })
        .collect();
    KillCriterion {
        stratification: None,
        triggered: Some(triggered),
        verdict: verdict(Some(triggered)),
        why: format!(
            "{} ({}; kill when the placebo beats C or D: then B could beat that control \
             without timing anything)",
            if triggered {
                format!("the controls are unfair: {} won", won.join(" and "))
            } else {
                "the placebo beats neither control".to_string()
            },
            counts.join(", ")
        ),
    }
}

/// K2, with arms B, C and D present: triggered when the gain survives none
/// of stratification, B>C and B>D.
fn k2(
    primary: &[PrimaryContrast],
    strata: &BTreeMap<String, StratumSummary>,
    cfg: &AnalysisConfig,
) -> KillCriterion {
    let won = |name: &str| primary.iter().any(|c| c.name == name && c.won);
    let (beats_c, beats_d) = (won("B>C"), won("B>D"));
    // K2's stratification rule, on B>C and B>D only (the controls of the
    // timing claim): every one of them that meets the discordant-pair floor in
    // a stratum must be won there by its exact one-sided McNemar test, under
    // Holm over those judged stratum contrasts. A positive point estimate is
    // not enough: an 11:10 stratum is noise, not a surviving gain.
    let judged: Vec<(Stratum, &StratumContrast)> = Stratum::ALL
        .into_iter()
        .flat_map(|s| {
            strata[s.as_str()]
                .primary
                .iter()
                .filter(|c| c.floor_met && (c.name == "B>C" || c.name == "B>D"))
                .map(move |c| (s, c))
        })
        .collect();
    let p_holm = crate::stats::holm(&judged.iter().map(|(_, c)| c.p).collect::<Vec<_>>());
    let gain = |i: usize| p_holm[i] < cfg.fwer;
    // Survival is shown only when some B>C or B>D stratum meets the floor.
    let any_stratum_met = !judged.is_empty();
    let stratified = any_stratum_met && (0..judged.len()).all(gain);
    let triggered = !stratified && !beats_c && !beats_d;
    let stratification = if !any_stratum_met {
        format!(
            "not shown, UNDERPOWERED: no stratum meets the {}-discordant-pair floor for B>C or B>D",
            cfg.floor_discordant
        )
    } else {
        let listed: Vec<String> = judged
            .iter()
            .enumerate()
            .map(|(i, (s, c))| {
                format!(
                    "{} {} {}:{} Holm p {:.3}: {}",
                    c.name,
                    s.as_str(),
                    c.b_wins,
                    c.other_wins,
                    p_holm[i],
                    if gain(i) { "won" } else { "not won" }
                )
            })
            .collect();
        format!(
            "{} (B>C and B>D where they meet the floor, each by its exact test under Holm over those {}: {})",
            if stratified {
                "survives"
            } else {
                "does not survive"
            },
            judged.len(),
            listed.join(", ")
        )
    };
    KillCriterion {
        stratification: Some(if !any_stratum_met {
            Stratification::NotShown
        } else if stratified {
            Stratification::Survives
        } else {
            Stratification::DoesNotSurvive
        }),
        triggered: Some(triggered),
        verdict: verdict(Some(triggered)),
        why: format!(
            "gain across strata: {stratification}; B>C won: {beats_c}, B>D won: {beats_d} \
             (kill when the gain survives none of the three)"
        ),
    }
}
