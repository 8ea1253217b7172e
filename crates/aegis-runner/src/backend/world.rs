//! The world of one runner thread: the embedded tabletop or an environment
//! in a Python worker (LIBERO), behind one [`Environment`].

use aegis_bridge::{SharedWorker, WorkerEnv};
use aegis_world::{Environment, Observation, Step, Tabletop, WorldError};

/// The environment of one runner thread.
pub enum World {
    /// The embedded tabletop.
    Embedded(Box<Tabletop>),
    /// An environment in a Python worker (LIBERO).
    Worker(Box<WorkerEnv>),
}

impl World {
    /// Whether `--batch` can run this world in several slots: each needs a
    /// world of its own, which only the embedded tabletop makes for free (a
    /// world in workers takes `[workers] worlds` instead).
    pub fn has_lanes(&self) -> bool {
        matches!(self, World::Embedded(_))
    }

    /// A fresh embedded world for a slot of the driver.
    pub fn lane() -> World {
        World::Embedded(Box::new(Tabletop::new()))
    }

    /// The worker process this world lives in, if any.
    pub fn worker(&self) -> Option<&SharedWorker> {
        match self {
            World::Embedded(_) => None,
            World::Worker(env) => Some(env.worker()),
        }
    }
}

/// A snapshot of a [`World`].
#[derive(Clone)]
pub enum WorldSnapshot {
    /// The embedded tabletop's.
    Embedded(Box<aegis_world::tabletop::Snapshot>),
    /// A worker environment's.
    Worker(aegis_bridge::WorkerSnapshot),
}

/// Calls `$call` on whichever environment the world holds.
macro_rules! each {
    ($world:expr, $env:ident => $call:expr) => {
        match $world {
            World::Embedded($env) => $call,
            World::Worker($env) => $call,
        }
    };
}

impl Environment for World {
    type Snapshot = WorldSnapshot;

    fn task_count(&self) -> usize {
        each!(self, e => e.task_count())
    }

    fn task_name(&self, task: usize) -> std::result::Result<String, WorldError> {
        each!(self, e => e.task_name(task))
    }

    fn instruction(&self, task: usize) -> std::result::Result<String, WorldError> {
        each!(self, e => e.instruction(task))
    }

    fn horizon(&self, task: usize) -> std::result::Result<usize, WorldError> {
        each!(self, e => e.horizon(task))
    }

    fn action_dim(&self) -> usize {
        each!(self, e => e.action_dim())
    }

    fn reset(&mut self, task: usize, seed: u64) -> std::result::Result<Observation, WorldError> {
        each!(self, e => e.reset(task, seed))
    }

    fn step(&mut self, action: &[f32]) -> std::result::Result<Step, WorldError> {
        each!(self, e => e.step(action))
    }

    fn snapshot(&self) -> std::result::Result<WorldSnapshot, WorldError> {
        match self {
            World::Embedded(t) => Ok(WorldSnapshot::Embedded(Box::new(t.snapshot()?))),
            World::Worker(w) => Ok(WorldSnapshot::Worker(w.snapshot()?)),
        }
    }

    fn restore(&mut self, snapshot: &WorldSnapshot) -> std::result::Result<(), WorldError> {
        match (self, snapshot) {
            (World::Embedded(t), WorldSnapshot::Embedded(s)) => t.restore(s),
            (World::Worker(w), WorldSnapshot::Worker(s)) => w.restore(s),
            _ => Err(WorldError::State(
                "a snapshot of another world backend".into(),
            )),
        }
    }
}
