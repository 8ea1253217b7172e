//! Binomial sampling by inversion for the paired bootstrap (see
//! `primary::bootstrap_draws`): a CDF table per binomial with a guide table,
//! so a draw is a uniform variate and about one comparison.

/// The CDF of a binomial distribution, for sampling by inversion, with a
/// guide table (Chen and Asau 1974): `guide[j]` is the smallest `k` with
/// `CDF(k) ≥ j/G`, so a draw starts its scan there and takes about one step
/// instead of a binary search. The result is the same `k` either way.
pub(super) struct BinomialTable {
    cdf: Vec<f64>,
    guide: Vec<u32>,
}

impl BinomialTable {
    /// Probabilities computed from the mode outward by the pmf ratio
    /// recurrence, then normalised, so large `m` cannot underflow them.
    pub(super) fn new(m: usize, p: f64) -> BinomialTable {
        let cdf = if p <= 0.0 || m == 0 {
            vec![1.0]
        } else if p >= 1.0 {
            let mut cdf = vec![0.0; m + 1];
            cdf[m] = 1.0;
            cdf
        } else {
            let mode = (((m + 1) as f64 * p).floor() as usize).min(m);
            let ratio = p / (1.0 - p);
            let mut pmf = vec![0.0f64; m + 1];
            pmf[mode] = 1.0;
            for k in mode..m {
                pmf[k + 1] = pmf[k] * (m - k) as f64 / (k + 1) as f64 * ratio;
            }
            for k in (0..mode).rev() {
                pmf[k] = pmf[k + 1] * (k + 1) as f64 / (m - k) as f64 / ratio;
            }
            let total: f64 = pmf.iter().sum();
            let mut acc = 0.0;
            pmf.iter()
                .map(|v| {
                    acc += v / total;
                    acc
                })
                .collect()
        };
        let slots = cdf.len();
        let mut guide = Vec::with_capacity(slots);
        let mut k = 0;
        for j in 0..slots {
            let u = j as f64 / slots as f64;
            while k + 1 < slots && cdf[k] < u {
                k += 1;
            }
            guide.push(k as u32);
        }
        BinomialTable { cdf, guide }
    }

    /// The smallest k with CDF(k) ≥ u, for u in (0, 1) (the last k if
    /// rounding left CDF(m) below u).
    pub(super) fn sample(&self, u: f64) -> usize {
        let slots = self.cdf.len();
        // guide[j] ≤ the answer for every u ≥ j/slots; the backward scan
        // covers a product u·slots that rounded up to the next integer.
        let mut k = self.guide[((u * slots as f64) as usize).min(slots - 1)] as usize;
        while k + 1 < slots && self.cdf[k] < u {
            k += 1;
        }
        while k > 0 && self.cdf[k - 1] >= u {
            k -= 1;
        }
        k
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::resample::stream;

    /// The guide-table draw is the binary-search inversion, draw for draw.
    #[test]
    fn guided_binomial_inversion_equals_binary_search() {
        let mut s = stream(5, "guide");
        for (m, p) in [
            (1, 0.5),
            (7, 0.01),
            (40, 0.3),
            (700, 0.19),
            (700, 0.999),
            (3, 1.0),
            (9, 0.0),
        ] {
            let t = BinomialTable::new(m, p);
            let mut us: Vec<f64> = (0..20_000).map(|_| s.next_open01()).collect();
            // The table's own CDF values and their neighbours, where ties bite.
            for &c in &t.cdf {
                us.extend(
                    [c, c.next_down(), c.next_up()]
                        .into_iter()
                        .filter(|u| *u > 0.0 && *u < 1.0),
                );
            }
            for u in us {
                let want = t.cdf.partition_point(|c| *c < u).min(t.cdf.len() - 1);
                assert_eq!(t.sample(u), want, "m = {m}, p = {p}, u = {u}");
            }
        }
    }
}
