//! How each shipped policy is made: its demonstrations, its network and its
//! optimisation. Demonstration seeds (1000 and up) are disjoint from the
//! evaluation seeds the docs use (0 and up) and from the runner's phases.

use crate::demos::DemoSpec;
use crate::flow::FlowConfig;
use crate::regress::RegressConfig;
use crate::train::{TauSampling, TrainConfig};

/// The three learned policies of the embedded world.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Recipe {
    /// Small, few clean demonstrations, no recovery data: its errors compound.
    Weak,
    /// Larger, more demonstrations plus perturbation-recovery data.
    Strong,
    /// A different family (chunk regression) on the strong policy's data.
    SecondStrong,
}

/// The network of a recipe.
#[derive(Clone, Debug, PartialEq)]
pub enum Network {
    /// A flow-matching transformer.
    Flow(FlowConfig),
    /// A chunk-regression MLP.
    Regress(RegressConfig),
}

/// Actions per predicted chunk, `P`.
pub const CHUNK: usize = 16;
/// Actions executed per chunk, `H`.
pub const EXECUTE: usize = 10;

impl Recipe {
    /// The identifier used in stream keys, logs and file names.
    pub fn id(self) -> &'static str {
        match self {
            Recipe::Weak => "weak",
            Recipe::Strong => "strong",
            Recipe::SecondStrong => "second_strong",
        }
    }

    /// Parses `weak`, `strong` or `second_strong`.
    pub fn parse(text: &str) -> Option<Recipe> {
        [Recipe::Weak, Recipe::Strong, Recipe::SecondStrong]
            .into_iter()
            .find(|r| r.id() == text)
    }

    /// The demonstrations; `quick` keeps two tasks and a few seeds.
    pub fn demos(self, quick: bool) -> DemoSpec {
        let (tasks, seeds, noise, stride) = match self {
            Recipe::Weak => ((0..10).collect(), 1000..1030, vec![0.0], 1),
            Recipe::Strong | Recipe::SecondStrong => {
                ((0..10).collect(), 2000..2060, vec![0.0, 0.25, 0.4], 2)
            }
        };
        if quick {
            return DemoSpec {
                tasks: vec![2, 7],
                seeds: seeds.start..seeds.start + 3,
                noise: noise[..1].to_vec(),
                chunk: CHUNK,
                stride: 2,
            };
        }
        DemoSpec {
            tasks,
            seeds,
            noise,
            chunk: CHUNK,
            stride,
        }
    }

    /// The network, before its input statistics are filled from the data.
    pub fn network(self) -> Network {
        let flow = |d_model, layers, heads, obs_tokens, encoder_layers| FlowConfig {
            id: self.id().into(),
            d_model,
            layers,
            heads,
            obs_tokens,
            encoder_layers,
            chunk: CHUNK,
            action_dim: 4,
            input_dim: 0,
            integration_steps: 10,
            seed: 0,
            input_mean: Vec::new(),
            input_std: Vec::new(),
        };
        match self {
            Recipe::Weak => Network::Flow(flow(48, 1, 2, 2, 2)),
            Recipe::Strong => Network::Flow(flow(64, 2, 4, 4, 3)),
            Recipe::SecondStrong => Network::Regress(RegressConfig {
                id: self.id().into(),
                hidden: vec![256, 256, 256],
                chunk: CHUNK,
                action_dim: 4,
                input_dim: 0,
                seed: 0,
                input_mean: Vec::new(),
                input_std: Vec::new(),
            }),
        }
    }

    /// The optimisation; `quick` runs a few hundred steps.
    pub fn training(self, quick: bool) -> TrainConfig {
        let (steps, batch, lr) = match self {
            Recipe::Weak => (3600, 128, 2e-3),
            Recipe::Strong => (6000, 128, 1e-3),
            Recipe::SecondStrong => (4000, 256, 1e-3),
        };
        TrainConfig {
            steps: if quick { 300 } else { steps },
            batch: if quick { 64 } else { batch },
            lr,
            weight_decay: 1e-4,
            seed: 0,
            // `TauSampling::NoisyStart` was tried for the strong policy and did
            // worse (52 of 100 episodes against 64; docs/policies.md).
            tau: TauSampling::Uniform,
        }
    }
}
