//! The trained policies that ship with AEGIS, embedded in the binary so the
//! demo needs no training and no files. `aegis world train` rebuilds them from
//! their recipes; docs/policies.md records which rebuilds were checked byte
//! for byte.

use crate::recipes::Recipe;
use crate::{saved, Policy, PolicyError};

const WEAK: (&[u8], &str) = (
    include_bytes!("../weights/weak/model.safetensors"),
    include_str!("../weights/weak/config.json"),
);
const STRONG: (&[u8], &str) = (
    include_bytes!("../weights/strong/model.safetensors"),
    include_str!("../weights/strong/config.json"),
);
const SECOND_STRONG: (&[u8], &str) = (
    include_bytes!("../weights/second_strong/model.safetensors"),
    include_str!("../weights/second_strong/config.json"),
);

/// The weights and config text of a shipped policy.
pub fn files(recipe: Recipe) -> (&'static [u8], &'static str) {
    match recipe {
        Recipe::Weak => WEAK,
        Recipe::Strong => STRONG,
        Recipe::SecondStrong => SECOND_STRONG,
    }
}

/// A shipped policy, ready to act.
pub fn load(recipe: Recipe) -> Result<Box<dyn Policy + Send>, PolicyError> {
    let (weights, config) = files(recipe);
    saved::from_bytes(weights, config, &format!("shipped {}", recipe.id()))
}
