//! What an episode machine asks for and what it is answered: the policy
//! passes of a boundary, world steps, rewinds, and the finished log.

use aegis_gate::PoolingMode;
use aegis_policy::{Chunk, Policy};
use aegis_streams::Stream;
use aegis_world::Observation;

use super::fork::Stepped;
use super::memo::PassKey;
use super::Actors;
use crate::error::{Result, RunnerError};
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

/// The policies an episode's passes are served from: the protocol's three
/// ([`Actors`]), or the one or two of an episode outside it ([`Pair`]).
pub trait Roles {
    /// The policy of `role`; the error names a role this set has none of.
    fn policy(&mut self, role: Role) -> Result<&mut dyn Policy>;
    /// Their ids, chunk length and layers.
    fn facts(&self) -> PolicyFacts;
    /// Resets every policy for a new episode.
    fn reset(&mut self);
}

impl Roles for Actors {
    fn policy(&mut self, role: Role) -> Result<&mut dyn Policy> {
        Ok(self.of(role))
    }

    fn facts(&self) -> PolicyFacts {
        PolicyFacts::of(self)
    }

    fn reset(&mut self) {
        self.weak.reset();
        self.strong.reset();
        self.second.reset();
    }
}

/// An episode outside the protocol (`aegis world eval`, `aegis world study`):
/// the policy that acts, in the weak policy's place (its passes keyed by its
/// own id), and the policy that may take over, in the strong one's.
pub struct Pair<'p> {
    /// The policy that starts.
    pub primary: &'p mut dyn Policy,
    /// The policy a [`super::Control::Takeover`] hands over to.
    pub backup: Option<&'p mut dyn Policy>,
}

impl Roles for Pair<'_> {
    fn policy(&mut self, role: Role) -> Result<&mut dyn Policy> {
        match (role, self.backup.as_deref_mut()) {
            (Role::Weak, _) => Ok(&mut *self.primary),
            (Role::Strong, Some(b)) => Ok(b),
            (role, _) => Err(RunnerError::Order(format!(
                "the episode asked for the {role:?} policy; this one runs {} alone",
                self.primary.id()
            ))),
        }
    }

    fn facts(&self) -> PolicyFacts {
        PolicyFacts {
            weak: self.primary.id().to_string(),
            strong: self
                .backup
                .as_ref()
                .map(|b| b.id().to_string())
                .unwrap_or_default(),
            second: String::new(),
            weak_chunk: self.primary.chunk_len(),
            weak_layers: self.primary.layers(),
        }
    }

    fn reset(&mut self) {
        self.primary.reset();
        if let Some(b) = self.backup.as_deref_mut() {
            b.reset();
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
