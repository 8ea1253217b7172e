//! What an episode machine asks for and what it is answered: the policy
//! passes of a boundary, world steps, rewinds, and the finished log.

use aegis_gate::PoolingMode;
use aegis_policy::Chunk;
use aegis_streams::Stream;
use aegis_world::Observation;

use super::fork::Stepped;
use super::memo::PassKey;
use super::Actors;
use crate::log::EpisodeLog;

/// Which of the three policies a pass is for.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub enum Role {
    /// The weak policy.
    Weak,
    /// The strong policy.
    Strong,
    /// The second strong policy.
    Second,
}

/// What a machine knows of its policies: their ids (the noise streams'
/// keys), the weak policy's chunk length and its layers (for errors).
#[derive(Clone, Debug)]
pub struct PolicyFacts {
    /// The weak policy's id.
    pub weak: String,
    /// The strong policy's id.
    pub strong: String,
    /// The second strong policy's id.
    pub second: String,
    /// The weak policy's chunk length `P`.
    pub weak_chunk: usize,
    /// The weak policy's tappable layers.
    pub weak_layers: Vec<String>,
}

impl PolicyFacts {
    /// The facts of `actors`.
    pub fn of(actors: &Actors) -> PolicyFacts {
        PolicyFacts {
            weak: actors.weak.id().to_string(),
            strong: actors.strong.id().to_string(),
            second: actors.second.id().to_string(),
            weak_chunk: actors.weak.chunk_len(),
            weak_layers: actors.weak.layers(),
        }
    }
}

/// A policy pass an episode waits for.
pub struct PassRequest {
    /// The policy.
    pub role: Role,
    /// What it sees.
    pub observation: Observation,
    /// Its keyed noise stream for this pass.
    pub noise: Stream,
    /// The tapped layer, the executed positions and the pooling, for the
    /// weak policy's scored pass.
    pub tap: Option<(String, usize, PoolingMode)>,
    /// The key it is shared under across the cell's arms; `None`: never shared.
    pub(crate) key: Option<PassKey>,
}

/// A served pass: the chunk, and the tapped layer's pooled feature (`None`
/// when the tap captured nothing).
#[derive(Clone, Debug)]
pub struct PassResult {
    /// The chunk.
    pub chunk: Chunk,
    /// The pooled feature of a tapped pass.
    pub feature: Option<Vec<f32>>,
}

/// What a machine needs next.
pub enum Need {
    /// These passes, answered in order with [`Answer::Passes`].
    Passes(Vec<PassRequest>),
    /// These actions stepped from the episode's scene ([`Answer::Stepped`]).
    Step(Vec<Vec<f32>>),
    /// The scene at this boundary of the episode's path ([`Answer::Rewound`]).
    Rewind(usize),
    /// Nothing: the episode is over and this is its log.
    Done(Box<EpisodeLog>),
}

/// The answer to a [`Need`].
pub enum Answer {
    /// The first call: nothing asked yet.
    Start,
    /// The passes, in the order asked.
    Passes(Vec<PassResult>),
    /// The chunk's steps.
    Stepped(Stepped),
    /// The observation at the boundary rewound to.
    Rewound(Observation),
}
