//! The shipped policies' pooled success on a fixed set of episodes, pinned,
//! through the runner's episode machine exactly as `aegis world eval` runs
//! them (`aegis_runner::eval::learned_rollout`), so that a doc number cannot
//! drift from the weights or from the episode code again.
//!
//! When a deliberate change moves these values, re-measure every number in
//! docs/policies.md and docs/protocol.md that used the policy, then update
//! the bands with the new counts printed by the failing assertion.

use aegis_policy::recipes::Recipe;
use aegis_policy::shipped;
use aegis_runner::eval::learned_rollout;
use aegis_world::Tabletop;

/// Pooled successes over tasks 0–9 × seeds 0..4 (40 episodes, H = 10), with the
/// band each must stay in: the measured count ± 3 (another CPU's kernels may
/// flip an episode or two; a changed policy moves more). Measured with this
/// test: weak 17, strong 36, second_strong 40. The documented 500-episode
/// numbers (docs/policies.md) come from `aegis world eval --seeds 0..50`.
const SUCCESS_BANDS: [(Recipe, usize, usize); 3] = [
    (Recipe::Weak, 14, 20),
    (Recipe::Strong, 33, 39),
    (Recipe::SecondStrong, 37, 40),
];

#[test]
fn each_shipped_policy_solves_its_pinned_share_of_fixed_episodes() {
    let mut env = Tabletop::new();
    let mut report = Vec::new();
    for (recipe, lo, hi) in SUCCESS_BANDS {
        let mut policy = shipped::load(recipe).unwrap();
        let mut solved = 0;
        for task in 0..10 {
            for seed in 0..4 {
                let (out, frames) =
                    learned_rollout(&mut env, policy.as_mut(), task, seed, false).unwrap();
                assert!(frames.is_empty());
                assert_eq!((out.task, out.seed), (task, seed));
                solved += usize::from(out.success);
            }
        }
        report.push(format!("{}: {solved}/40 (band {lo}..={hi})", recipe.id()));
        assert!(
            (lo..=hi).contains(&solved),
            "{}: {solved} of 40 solved, outside the pinned band {lo}..={hi}; all: {report:?}",
            recipe.id()
        );
    }
    eprintln!("{report:?}");
}
