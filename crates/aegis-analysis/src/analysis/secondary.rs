//! The secondary family under BH (design §6), on the A-failing pool where the
//! arms ran: B against helm and against second_strong, and the fairness of
//! the controls, the placebo against C and against D (K0 reads those).

use std::collections::BTreeMap;

use super::budget::Parity;
use super::primary::{contrast, contrast_of, Contrast};
use super::{AnalysisConfig, Outcomes};
use crate::cells::Arm;
use crate::stats::{benjamini_hochberg, mcnemar_greater};
use crate::summary::SecondaryContrast;

/// The secondary contrasts whose arms ran, on the pooled A-failing cells: B
/// against helm and second_strong, then the placebo against C and D.
pub(super) fn tested(o: &Outcomes, pool: &[usize], cfg: &AnalysisConfig) -> Vec<Contrast> {
    let mut out: Vec<Contrast> = [Arm::Helm, Arm::SecondStrong]
        .into_iter()
        .filter_map(|other| contrast(o, pool, other, cfg, "pooled"))
        .collect();
    out.extend(
        [Arm::C, Arm::D]
            .into_iter()
            .filter_map(|other| contrast_of(o, pool, Arm::Placebo, other, cfg, "pooled")),
    );
    out
}

/// The secondary family under BH: the `tested` contrasts, with the other
/// direction's and the two-sided p-values, and budget parity.
pub(super) fn secondary(
    tested: &[Contrast],
    parities: &BTreeMap<Arm, Parity>,
    cfg: &AnalysisConfig,
) -> Vec<SecondaryContrast> {
    let family_bh: Vec<f64> = tested.iter().map(|c| c.p).collect();
    let p_bh = benjamini_hochberg(&family_bh);
    let contrasts = tested
        .iter()
        .zip(&p_bh)
        .map(|(c, &p_bh)| {
            // B is not expected to beat the stronger references: report how
            // surprising the observed split is in either direction too.
            let reverse = mcnemar_greater(c.pairs.other_wins, c.pairs.b_wins).p;
            SecondaryContrast {
                b_wins: c.pairs.b_wins,
                budget: parities[&c.other].contrast(),
                ci: c.ci,
                diff: super::finite(c.diff),
                mid_p: c.mid_p,
                n_pairs: c.pairs.n,
                name: c.name.clone(),
                other_wins: c.pairs.other_wins,
                p: c.p,
                p_bh,
                p_other_greater: reverse,
                p_two_sided: (2.0 * c.p.min(reverse)).min(1.0),
                test: c.test,
                tested: true,
                won: p_bh < cfg.fdr,
            }
        })
        .collect();
    contrasts
}
