//! The primary family: B>A, B>C and B>D, each an exact one-sided McNemar
//! test, under Holm over exactly three contrasts, each with the
//! paired-bootstrap interval of its difference and the McNemar power of the
//! power note. B>A is B's net benefit over A on every cell where both ran
//! (cells B recovered against cells B disrupted): on A's own failing pool, as
//! the paper tests it, B can only recover (B is A until its first fire), so
//! that test cannot fail; it is kept beside the family as the paper's sign
//! test ([`paper_sign_test`]). B>C and B>D are tested on A's failing pool.
//! [`contrast`] is also the test of the secondary family and of each stratum.

use std::collections::BTreeMap;

use super::binomial::BinomialTable;
use super::budget::Parity;
use super::{finite, pairs, AnalysisConfig, Outcomes, Pairs};
use crate::cells::Arm;
use crate::resample::{percentile_interval, stream};
use crate::stats::{holm, mcnemar_greater};
use crate::summary::{ContrastTest, PaperSignTest, PrimaryContrast};

/// The arms B is tested against in the primary family, in report order.
pub(super) const PRIMARY_ARMS: [Arm; 3] = [Arm::A, Arm::C, Arm::D];

/// One tested contrast of an arm (B, or the placebo) against another on a pool of cells.
pub(super) struct Contrast {
    /// `B>X` (or `placebo>X`).
    pub(super) name: String,
    /// The arm whose wins are `pairs.b_wins`: B, or the placebo.
    pub(super) arm: Arm,
    pub(super) other: Arm,
    pub(super) test: ContrastTest,
    pub(super) pairs: Pairs,
    pub(super) p: f64,
    pub(super) mid_p: f64,
    /// The RTR difference `(b_wins − other_wins) / n`; NaN without pairs.
    pub(super) diff: f64,
    pub(super) ci: Option<[f64; 2]>,
}

/// The exact test of every contrast of the families: McNemar.
pub(super) fn test_of(_other: Arm) -> ContrastTest {
    ContrastTest::Mcnemar
}

/// B against `other` on the cells of `pool` where both ran; `None` when
/// either arm is absent from the table. `tag` keys the bootstrap stream.
pub(super) fn contrast(
    o: &Outcomes,
    pool: &[usize],
    other: Arm,
    cfg: &AnalysisConfig,
    tag: &str,
) -> Option<Contrast> {
    contrast_of(o, pool, Arm::B, other, cfg, tag)
}

/// `arm` against `other` on the cells of `pool` where both ran; `None` when
/// either arm is absent from the table. `tag` keys the bootstrap stream
/// (`<tag>/B>X` for B, so B's streams are what they always were).
pub(super) fn contrast_of(
    o: &Outcomes,
    pool: &[usize],
    arm: Arm,
    other: Arm,
    cfg: &AnalysisConfig,
    tag: &str,
) -> Option<Contrast> {
    if !o.has(other) || !o.has(arm) {
        return None;
    }
    let (p, paired) = pairs(o, pool, arm, other);
    let name = format!("{}>{}", arm.as_str(), other.as_str());
    let tail = mcnemar_greater(p.b_wins, p.other_wins);
    let diff = if p.n == 0 {
        f64::NAN
    } else {
        (p.b_wins as f64 - p.other_wins as f64) / p.n as f64
    };
    Some(Contrast {
        ci: bootstrap_diff(&paired, cfg.boot, cfg.seed, &format!("{tag}/{name}")),
        name,
        arm,
        other,
        test: test_of(other),
        pairs: p,
        p: tail.p,
        mid_p: tail.mid_p,
        diff,
    })
}

/// The cells a primary contrast of B against `other` is tested on: every
/// cell of `cells` for B>A (the net benefit), the A-failing ones of them
/// (`a_fail`) otherwise.
pub(super) fn pool_of<'a>(other: Arm, cells: &'a [usize], a_fail: &'a [usize]) -> &'a [usize] {
    if other == Arm::A {
        cells
    } else {
        a_fail
    }
}

/// The primary contrasts whose arms (and B) ran: B>A over `cells`, the others
/// over the A-failing `pool`.
pub(super) fn tested(
    o: &Outcomes,
    cells: &[usize],
    pool: &[usize],
    cfg: &AnalysisConfig,
) -> Vec<Contrast> {
    PRIMARY_ARMS
        .into_iter()
        .filter_map(|other| contrast(o, pool_of(other, cells, pool), other, cfg, "pooled"))
        .collect()
}

/// The paper's B>A: the exact one-sided sign test of B's recoveries on A's
/// failing pool. Reported beside the primary family and never in it: B is A
/// until its first fire, so on that pool A cannot win and the test cannot
/// fail. `None` without B.
pub(super) fn paper_sign_test(o: &Outcomes, pool: &[usize]) -> PaperSignTest {
    if !o.has(Arm::B) {
        return PaperSignTest {
            mid_p: None,
            n_pairs: 0,
            p: None,
            recovered: None,
            test: ContrastTest::Binomial,
            tested: false,
            why: Some("arm B is absent from the cell table".into()),
        };
    }
    let (p, _) = pairs(o, pool, Arm::B, Arm::A);
    debug_assert_eq!(p.other_wins, 0, "A wins no cell of its own failing pool");
    let tail = mcnemar_greater(p.b_wins, 0);
    PaperSignTest {
        mid_p: Some(tail.mid_p),
        n_pairs: p.n,
        p: Some(tail.p),
        recovered: Some(p.b_wins),
        test: ContrastTest::Binomial,
        tested: true,
        why: None,
    }
}

/// A warning for each arm of the primary family (B included) absent from the table.
pub(super) fn absent_arm_warnings(arms: &[Arm]) -> Vec<String> {
    [Arm::B, Arm::C, Arm::D]
        .into_iter()
        .filter(|needed| !arms.contains(needed))
        .map(|needed| format!("arm {needed} is absent: its primary contrast is not tested"))
        .collect()
}

/// The primary family under Holm, in the order B>A, B>C, B>D: the `tested`
/// contrasts with their budget parity and power, and an untested entry for
/// each contrast whose arm (or B) is absent.
pub(super) fn primary(
    tested: &[Contrast],
    parities: &BTreeMap<Arm, Parity>,
    cfg: &AnalysisConfig,
) -> Vec<PrimaryContrast> {
    // Holm runs over the pre-registered family of exactly three; an untested
    // contrast (its arm is absent) enters with p = 1, so the family never shrinks.
    let untested: Vec<Arm> = PRIMARY_ARMS
        .into_iter()
        .filter(|other| !tested.iter().any(|c| c.other == *other))
        .collect();
    let mut family_p: Vec<f64> = tested.iter().map(|c| c.p).collect();
    family_p.extend(untested.iter().map(|_| 1.0));
    let p_holm = holm(&family_p);
    let mut out: Vec<PrimaryContrast> = tested
        .iter()
        .zip(&p_holm)
        .map(|(c, &p_holm)| {
            let discordant = if c.pairs.n == 0 {
                0.0
            } else {
                (c.pairs.b_wins + c.pairs.other_wins) as f64 / c.pairs.n as f64
            };
            PrimaryContrast {
                b_wins: Some(c.pairs.b_wins),
                budget: parities[&c.other].contrast(),
                ci: c.ci,
                diff: finite(c.diff),
                mid_p: c.mid_p,
                n_pairs: c.pairs.n,
                name: c.name.clone(),
                other_wins: Some(c.pairs.other_wins),
                p: c.p,
                p_holm,
                power: finite(mcnemar_power(
                    c.pairs.n,
                    discordant,
                    cfg.power_effect,
                    cfg.fwer,
                )),
                test: c.test,
                tested: true,
                why: None,
                // The exact test alone decides (the interval is reported
                // beside it): a percentile interval's end moves with the
                // bootstrap seed, a test's verdict must not.
                won: p_holm < cfg.fwer,
            }
        })
        .collect();
    out.extend(untested.iter().map(|&other| PrimaryContrast {
        b_wins: None,
        budget: parities[&other].contrast(),
        ci: None,
        diff: None,
        mid_p: 1.0,
        n_pairs: 0,
        name: format!("B>{}", other.as_str()),
        other_wins: None,
        p: 1.0,
        p_holm: 1.0,
        power: None,
        test: test_of(other),
        tested: false,
        why: Some(format!("arm {other} (or B) is absent from the cell table")),
        won: false,
    }));
    // Report order: B>A, B>C, B>D.
    out.sort_by_key(|c| ["B>A", "B>C", "B>D"].iter().position(|n| c.name == *n));
    out
}

/// McNemar power (one-sided normal approximation, Connor 1987) for an RTR gap
/// `delta` with `n` pairs and discordant proportion `psi`.
pub fn mcnemar_power(n: u64, psi: f64, delta: f64, alpha: f64) -> f64 {
    use statrs::distribution::{ContinuousCDF, Normal};
    let normal = Normal::standard();
    let psi = psi.max(delta); // at least |δ| of the pairs must be discordant
    let z = normal.inverse_cdf(1.0 - alpha);
    let num = delta * (n as f64).sqrt() - z * psi.sqrt();
    let den = (psi - delta * delta).sqrt();
    if den <= 0.0 {
        return if num > 0.0 { 1.0 } else { 0.0 };
    }
    normal.cdf(num / den)
}

/// Percentile CI of the paired RTR difference, resampling whole cells.
///
/// A resample of `n` cells with replacement only matters through how many of
/// them are B-wins (+1), other-wins (−1) or ties (0), and those counts are
/// multinomial. Each resample therefore draws `k₊ ~ Binomial(n, n₊/n)` and
/// `k₋ ~ Binomial(n − k₊, n₋/(n − n₊))` — exactly the law of the `n`-draw
/// resample, in two draws instead of `n`.
fn bootstrap_diff(
    paired: &[(bool, bool)],
    resamples: usize,
    seed: u64,
    purpose: &str,
) -> Option<[f64; 2]> {
    let mut diffs = bootstrap_draws(paired, resamples, seed, purpose)?;
    Some(percentile_interval(&mut diffs))
}

/// The resampled RTR differences of [`bootstrap_diff`].
fn bootstrap_draws(
    paired: &[(bool, bool)],
    resamples: usize,
    seed: u64,
    purpose: &str,
) -> Option<Vec<f64>> {
    if paired.is_empty() {
        return None;
    }
    let n = paired.len();
    let plus = paired.iter().filter(|(b, o)| *b && !*o).count();
    let minus = paired.iter().filter(|(b, o)| !*b && *o).count();
    let p_plus = plus as f64 / n as f64;
    let q = if n == plus {
        0.0
    } else {
        minus as f64 / (n - plus) as f64
    };
    // Inverse-CDF tables of Binomial(n, p₊) and of Binomial(m, q) for every
    // m = n − k₊ that can occur: two uniform draws and two binary searches per
    // resample, where a general binomial sampler would do more work each time.
    // The second tables are built on first use: k₊ stays within a few
    // standard deviations of its mean, so only a few dozen are ever needed.
    let first = BinomialTable::new(n, p_plus);
    let mut second: Vec<Option<BinomialTable>> = (0..=n).map(|_| None).collect();
    let mut s = stream(seed, purpose);
    let diffs = (0..resamples)
        .map(|_| {
            let k_plus = first.sample(s.next_open01());
            let m = n - k_plus;
            let table = second[m].get_or_insert_with(|| BinomialTable::new(m, q));
            let k_minus = table.sample(s.next_open01());
            (k_plus as f64 - k_minus as f64) / n as f64
        })
        .collect();
    Some(diffs)
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The two-binomial draw has the law of resampling n cells with
    /// replacement: the resampled difference has mean p₊ − p₋ and variance
    /// [(p₊ + p₋) − (p₊ − p₋)²] / n. Checked over 200,000 draws, and against an
    /// explicit index bootstrap's mean.
    #[test]
    fn multinomial_bootstrap_matches_the_index_bootstrap_moments() {
        const DRAWS: usize = 200_000;
        // 40 cells: 18 B-wins, 5 other-wins, 17 ties.
        let mut paired = vec![(true, false); 18];
        paired.extend(vec![(false, true); 5]);
        paired.extend(vec![(true, true); 9]);
        paired.extend(vec![(false, false); 8]);
        let d = bootstrap_draws(&paired, DRAWS, 1, "moments").unwrap();
        let n = paired.len() as f64;
        let (pp, pm) = (18.0 / n, 5.0 / n);
        let mean = d.iter().sum::<f64>() / DRAWS as f64;
        let var = d.iter().map(|x| (x - mean).powi(2)).sum::<f64>() / (DRAWS - 1) as f64;
        let want_var = ((pp + pm) - (pp - pm).powi(2)) / n;
        assert!((mean - (pp - pm)).abs() < 5e-4, "mean {mean}");
        assert!(
            (var - want_var).abs() < 0.02 * want_var,
            "variance {var} vs {want_var}"
        );
        let mut s = stream(2, "index");
        let idx: Vec<f64> = (0..DRAWS / 10)
            .map(|_| {
                (0..paired.len())
                    .map(|_| {
                        let (b, o) = paired[s.next_below_u32(paired.len() as u32) as usize];
                        b as i64 - o as i64
                    })
                    .sum::<i64>() as f64
                    / n
            })
            .collect();
        let idx_mean = idx.iter().sum::<f64>() / idx.len() as f64;
        let idx_var =
            idx.iter().map(|x| (x - idx_mean).powi(2)).sum::<f64>() / (idx.len() - 1) as f64;
        assert!((idx_mean - mean).abs() < 2e-3, "{idx_mean} vs {mean}");
        assert!((idx_var - var).abs() < 0.05 * var, "{idx_var} vs {var}");
    }
}
