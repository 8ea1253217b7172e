//! Exact one-sided tests on counts.

use statrs::distribution::{Binomial, Discrete, DiscreteCDF};

use crate::error::{AnalysisError, Result};

/// A one-sided exact p-value and its mid-P companion.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct TailP {
    /// `P(X ≥ k)` under the null.
    pub p: f64,
    /// `P(X > k) + ½·P(X = k)`: less conservative, reported beside `p`.
    pub mid_p: f64,
}

/// The exact one-sided sign test: `k` successes of `n` against `p₀ = ½`,
/// alternative "more than half". With `n = 0` there is no evidence either way
/// and both p-values are 1 (by convention; `P(X ≥ 0) = 1`). Errors when `k > n`.
pub fn binomial_greater(k: u64, n: u64) -> Result<TailP> {
    if k > n {
        return Err(AnalysisError::InvalidInput {
            statistic: "binomial test",
            reason: format!("{k} successes out of {n} trials"),
        });
    }
    if n == 0 {
        return Ok(TailP { p: 1.0, mid_p: 1.0 });
    }
    let dist = Binomial::new(0.5, n).expect("p = 0.5 is a valid probability");
    let above = dist.sf(k); // P(X > k)
    let at = dist.pmf(k);
    Ok(TailP {
        p: (above + at).min(1.0),
        mid_p: (above + 0.5 * at).min(1.0),
    })
}

/// The exact one-sided McNemar test on the discordant pairs: `b` pairs where
/// the first arm succeeded and the other failed, `c` the reverse; alternative
/// "the first arm wins more". Equal to [`binomial_greater`]`(b, b + c)`; zero
/// discordant pairs give p = 1.
pub fn mcnemar_greater(b: u64, c: u64) -> TailP {
    binomial_greater(b, b + c).expect("b <= b + c")
}
