//! # aegis-bridge: the runner's bridge to the field's Python stacks
//!
//! A [`Worker`] is a child process running the project's Python package
//! (`python -m aegis_reflex.worker`), owned by the runner: framed msgpack over
//! the child's stdin and stdout ([`wire`]), a version handshake, a timeout on
//! every call, stderr to a log file, and a restart that replays the setup
//! calls. Behind the runner's interfaces: [`WorkerEnv`] is an
//! [`aegis_world::Environment`] (LIBERO in MuJoCo), [`WorkerPolicy`] an
//! [`aegis_policy::Policy`] (a LeRobot policy, its sampling noise drawn here
//! from the keyed streams and its tapped layer's captures sent back whole, so
//! that pooling happens in Rust with the gate's pooler). [`OpenpiPolicy`] is
//! a client of an openpi policy server the user started (websocket, msgpack).

mod env;
mod openpi;
mod policy;
mod process;

use std::path::Path;
use std::sync::{Arc, Mutex};

/// The wire format (its own crate, `aegis-wire`, so that the worker frames can be fuzzed alone).
pub use aegis_wire as wire;
pub use aegis_wire::answers::PolicyInfo;
pub use env::{EnvInfo, WorkerEnv, WorkerSnapshot};
pub use openpi::{OpenpiPolicy, OpenpiPool};
pub use policy::{lerobot_settings, WorkerPolicy};
pub use process::{worker_python, Worker, WorkerSpec};

/// LIBERO's action: the end-effector delta (6) and the gripper (1), as openpi's
/// LIBERO policies answer it.
pub const LIBERO_ACTION_DIM: usize = 7;

/// A worker shared by the environment and the policies of one runner thread.
pub type SharedWorker = Arc<Mutex<Worker>>;

/// Errors of the bridge; each names the worker and the call.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum BridgeError {
    /// The process could not be started.
    #[error("{worker}: could not start {message}")]
    Start {
        /// The worker.
        worker: String,
        /// The command and the OS error.
        message: String,
    },
    /// The handshake failed.
    #[error("{worker}: {message}")]
    Protocol {
        /// The worker.
        worker: String,
        /// What it said.
        message: String,
    },
    /// The process ended during a call.
    #[error("{worker} died during `{call}`: {message}")]
    Died {
        /// The worker.
        worker: String,
        /// The call.
        call: String,
        /// Exit status and the end of its log.
        message: String,
    },
    /// No answer within the timeout.
    #[error("{worker} hung in `{call}`: {message}")]
    Hung {
        /// The worker.
        worker: String,
        /// The call.
        call: String,
        /// The timeout and the end of its log.
        message: String,
    },
    /// An answer that is not a frame of this protocol.
    #[error("{worker} answered `{call}` with garbage: {message}")]
    Garbage {
        /// The worker.
        worker: String,
        /// The call.
        call: String,
        /// What arrived.
        message: String,
    },
    /// The worker raised an exception.
    #[error("{worker}: `{call}` raised {kind}: {message}\n{traceback}")]
    Remote {
        /// The worker.
        worker: String,
        /// The call.
        call: String,
        /// The exception's type.
        kind: String,
        /// Its message.
        message: String,
        /// Its Python traceback.
        traceback: String,
    },
    /// A call on a worker that failed before.
    #[error("{worker}: cannot make `{call}`: {message}")]
    Failed {
        /// The worker.
        worker: String,
        /// The call.
        call: String,
        /// Why.
        message: String,
    },
    /// A well-formed answer with the wrong content.
    #[error("{worker}: `{call}` answered {message}")]
    Answer {
        /// The worker.
        worker: String,
        /// The call.
        call: String,
        /// What is wrong with it.
        message: String,
    },
    /// The wire format.
    #[error("{0}")]
    Wire(#[from] wire::WireError),
    /// A file (the log).
    #[error("{path}: {io}")]
    Io {
        /// The file.
        path: String,
        /// What went wrong.
        io: std::io::Error,
    },
}

impl BridgeError {
    fn io(path: &Path, io: std::io::Error) -> BridgeError {
        BridgeError::Io {
            path: path.display().to_string(),
            io,
        }
    }
}

/// Locks the shared worker (a panic on another thread holding it leaves it usable).
pub(crate) fn lock(w: &SharedWorker) -> std::sync::MutexGuard<'_, Worker> {
    w.lock().unwrap_or_else(|p| p.into_inner())
}
