//! The policy passes and executed paths of one cell, shared by its arms.
//!
//! The arms of a cell run the same weak trajectory until their decisions
//! first differ. A pass is a pure function of its observation and its keyed
//! noise stream (the cell, the policy, the chunk, the replan generation and
//! the sample; SPEC §4.1), so an arm that reaches chunk `c` with an
//! observation bit-identical to one already passed takes that pass's result
//! instead of running the policy again. The check is on the observation's
//! bits, not on the arms' decisions: an arm is never handed a pass of another
//! state, and the logs are bit-identical to unshared execution. The world's
//! steps are shared the same way, through the cell's tree of executed paths
//! ([`super::Forking`]).
//!
//! One memo serves one phase of one episode slot: the probe, the tapped layer
//! and the pooling it was filled under are the phase's. It holds one cell at
//! a time and forgets it when an episode of another cell begins.

use std::collections::HashMap;

use aegis_policy::Chunk;
use aegis_world::Observation;

/// Policy passes of the episodes a [`PassMemo`] served: taken from another
/// arm of the cell, and run (the weak policy's extra `mad_k` samples of arm A
/// count as weak passes run; they are never shared).
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct PassCounts {
    /// Weak passes taken from another arm.
    pub weak_shared: u64,
    /// Weak passes run.
    pub weak_run: u64,
    /// Strong passes (first or second strong policy) taken from another arm.
    pub strong_shared: u64,
    /// Strong passes run.
    pub strong_run: u64,
    /// Control steps taken from another arm's path (restored, not stepped).
    pub steps_shared: u64,
    /// Control steps stepped.
    pub steps_run: u64,
}

impl PassCounts {
    /// Adds `other`'s counts to these.
    pub fn add(&mut self, other: &PassCounts) {
        self.weak_shared += other.weak_shared;
        self.weak_run += other.weak_run;
        self.strong_shared += other.strong_shared;
        self.strong_run += other.strong_run;
        self.steps_shared += other.steps_shared;
        self.steps_run += other.steps_run;
    }
}

/// A weak pass as kept: its chunk and its pooled feature.
#[derive(Clone, Debug)]
pub(crate) struct KeptWeak {
    pub(crate) chunk: Chunk,
    pub(crate) feature: Vec<f32>,
}

/// Which pass a memo entry is: the weak policy's `(chunk, replan generation,
/// sample)`, or a strong policy's `(id, chunk)`.
#[derive(Clone, Debug, PartialEq, Eq, Hash)]
pub(crate) enum PassKey {
    Weak(usize, u64, u64),
    Strong(String, usize),
}

/// A scene on one of the cell's executed paths.
pub(crate) struct Node {
    /// The environment's snapshot (its `Environment::Snapshot`).
    pub(crate) snapshot: Box<dyn std::any::Any + Send>,
    pub(crate) observation: Observation,
    /// Control steps the chunk into this node took.
    pub(crate) steps: usize,
    /// How the episode ended on those steps, if it did: success and failure mode.
    pub(crate) end: Option<(bool, String)>,
    /// The bits of the actions a chunk asked for from here, and the node they led to.
    pub(crate) children: Vec<(Vec<u32>, usize)>,
}

/// The passes and paths of one cell (see the module's documentation).
#[derive(Default)]
pub struct PassMemo {
    /// Whether passes and paths are shared across episodes; an unshared
    /// memo keeps one episode's path only, for HELM's rewinds.
    pub(crate) shared: bool,
    cell: Option<(usize, u64, u64)>,
    weak: Kept<KeptWeak>,
    strong: Kept<Chunk>,
    /// The cell's executed paths: node 0 is the scene after the reset, and
    /// each child the scene after one chunk's actions from its parent.
    pub(crate) nodes: Vec<Node>,
    /// The passes answered from the memo and run, since the counts were last taken.
    pub counts: PassCounts,
}

type Kept<T> = HashMap<PassKey, Vec<(Observation, T)>>;

impl PassMemo {
    /// An empty memo that shares its cell's passes and paths.
    pub fn new() -> PassMemo {
        PassMemo {
            shared: true,
            ..PassMemo::default()
        }
    }

    /// A memo that shares nothing: each episode runs every pass and step itself.
    pub fn unshared() -> PassMemo {
        PassMemo::default()
    }

    /// Forgets everything (a restarted worker, a new phase).
    pub fn clear(&mut self) {
        self.cell = None;
        self.weak.clear();
        self.strong.clear();
        self.nodes.clear();
    }

    /// Starts an episode of `cell`: a memo of another cell forgets it; an
    /// unshared memo forgets its last episode's path.
    pub(crate) fn enter(&mut self, cell: (usize, u64, u64)) {
        if !self.shared || self.cell != Some(cell) {
            self.clear();
            self.cell = Some(cell);
        }
    }

    /// The weak pass kept under `key` for these observation bits.
    pub(crate) fn weak(&mut self, key: &PassKey, obs: &Observation) -> Option<KeptWeak> {
        if !self.shared {
            return None;
        }
        let found = find(&self.weak, key, obs);
        self.counts.weak_shared += found.is_some() as u64;
        found
    }

    /// The strong pass kept under `key` for these observation bits.
    pub(crate) fn strong(&mut self, key: &PassKey, obs: &Observation) -> Option<Chunk> {
        if !self.shared {
            return None;
        }
        let found = find(&self.strong, key, obs);
        self.counts.strong_shared += found.is_some() as u64;
        found
    }

    pub(crate) fn keep_weak(&mut self, key: PassKey, obs: &Observation, pass: &KeptWeak) {
        self.counts.weak_run += 1;
        if self.shared {
            self.weak
                .entry(key)
                .or_default()
                .push((obs.clone(), pass.clone()));
        }
    }

    pub(crate) fn keep_strong(&mut self, key: PassKey, obs: &Observation, chunk: &Chunk) {
        self.counts.strong_run += 1;
        if self.shared {
            self.strong
                .entry(key)
                .or_default()
                .push((obs.clone(), chunk.clone()));
        }
    }
}

/// The pass kept under `key` for an observation with the bits of `obs`.
fn find<T: Clone>(kept: &Kept<T>, key: &PassKey, obs: &Observation) -> Option<T> {
    kept.get(key)?
        .iter()
        .find(|(o, _)| same_bits(o, obs))
        .map(|(_, p)| p.clone())
}

/// Whether two observations are the same bits (`==` on floats would take
/// `-0.0` for `0.0`, which a policy need not map to the same output).
pub(crate) fn same_bits(a: &Observation, b: &Observation) -> bool {
    let bits = |x: &[f32], y: &[f32]| {
        x.len() == y.len() && x.iter().zip(y).all(|(p, q)| p.to_bits() == q.to_bits())
    };
    a.step == b.step
        && a.instruction == b.instruction
        && bits(&a.state, &b.state)
        && bits(&a.instruction_embedding, &b.instruction_embedding)
        && a.instruction_text == b.instruction_text
        && a.state_fields == b.state_fields
        && a.images == b.images
}
