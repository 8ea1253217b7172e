//! Statistics with known-answer tests against scipy / statsmodels / sklearn
//! (vectors and the script that made them: `tests/data/known_answers.*`).

mod auroc;
mod exact;
mod intervals;
mod multiplicity;

pub use auroc::{auroc, delong, Delong};
pub use exact::{binomial_greater, mcnemar_greater, TailP};
pub use intervals::{clopper_pearson, newcombe_difference, wilson, Interval, Z_95};
pub use multiplicity::{benjamini_hochberg, holm};
