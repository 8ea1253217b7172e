//! The secondary family under BH (design §6): B against helm and against
//! second_strong on the A-failing pool (where those arms ran), and the net
//! benefit of B over A on every cell (where B ran).

use std::collections::BTreeMap;

use super::budget::Parity;
use super::primary::{contrast, Contrast};
use super::{AnalysisConfig, Outcomes};
use crate::cells::Arm;
use crate::stats::{benjamini_hochberg, mcnemar_greater};
use crate::summary::{ContrastTest, NetBenefit, SecondaryContrast};

/// The secondary contrasts whose arms (and B) ran, on the pooled A-failing cells.
pub(super) fn tested(o: &Outcomes, pool: &[usize], cfg: &AnalysisConfig) -> Vec<Contrast> {
    [Arm::Helm, Arm::SecondStrong]
        .into_iter()
        .filter_map(|other| contrast(o, pool, other, cfg, "pooled"))
        .collect()
}

/// The net benefit's counts and exact test.
struct NetCounts {
    n: u64,
    /// A failed and B succeeded.
    recovered: u64,
    /// A succeeded and B failed.
    disrupted: u64,
    p: f64,
    mid_p: f64,
}

/// "B helps more cells than it harms": the exact one-sided McNemar test of
/// B-recovered against B-disrupted cells over every cell where A and B ran
/// (not only A's failing pool, on which B>A cannot fail). `None` without B.
fn net_counts(o: &Outcomes) -> Option<NetCounts> {
    if !o.has(Arm::B) {
        return None;
    }
    let (mut n, mut recovered, mut disrupted) = (0u64, 0u64, 0u64);
    for i in 0..o.keys.len() {
        if let (Some(a), Some(b)) = (o.get(Arm::A, i), o.get(Arm::B, i)) {
            n += 1;
            recovered += (!a && b) as u64;
            disrupted += (a && !b) as u64;
        }
    }
    let tail = mcnemar_greater(recovered, disrupted);
    Some(NetCounts {
        n,
        recovered,
        disrupted,
        p: tail.p,
        mid_p: tail.mid_p,
    })
}

/// The secondary family under BH: the `tested` contrasts (with the other
/// direction's and the two-sided p-values, and budget parity) and the net
/// benefit, which is untested without B.
pub(super) fn secondary(
    tested: &[Contrast],
    o: &Outcomes,
    parities: &BTreeMap<Arm, Parity>,
    cfg: &AnalysisConfig,
) -> (Vec<SecondaryContrast>, NetBenefit) {
    let net = net_counts(o);
    let mut family_bh: Vec<f64> = tested.iter().map(|c| c.p).collect();
    family_bh.extend(net.as_ref().map(|n| n.p));
    let p_bh = benjamini_hochberg(&family_bh);
    let net_benefit = match net {
        Some(n) => {
            let p_bh = p_bh[tested.len()];
            NetBenefit {
                disrupted: Some(n.disrupted),
                mid_p: Some(n.mid_p),
                n_cells: n.n,
                p: Some(n.p),
                p_bh: Some(p_bh),
                recovered: Some(n.recovered),
                test: ContrastTest::Mcnemar,
                tested: true,
                why: None,
                won: p_bh < cfg.fdr,
            }
        }
        None => NetBenefit {
            disrupted: None,
            mid_p: None,
            n_cells: 0,
            p: None,
            p_bh: None,
            recovered: None,
            test: ContrastTest::Mcnemar,
            tested: false,
            why: Some("arm B is absent from the cell table".into()),
            won: false,
        },
    };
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
                won: p_bh < cfg.fdr && c.ci.is_some_and(|[lo, _]| lo > 0.0),
            }
        })
        .collect();
    (contrasts, net_benefit)
}
