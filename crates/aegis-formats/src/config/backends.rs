//! `[world]`, `[workers]` and `[policies.ROLE]`: which environment and which
//! policies run the protocol. The embedded world and the shipped policies are
//! the defaults; a configuration that leaves these tables out writes (and
//! hashes) exactly as before they existed.

use serde::{Deserialize, Deserializer, Serialize, Serializer};

/// Which environment runs the episodes.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum WorldBackend {
    /// The embedded rapier3d tabletop (no GPU, no Python).
    #[default]
    Embedded,
    /// LIBERO in MuJoCo (robosuite), in a Python worker (`hf-libero`).
    Libero,
}

impl WorldBackend {
    /// The name in `aegis.toml`, the pre-registration and the seed ledger.
    pub fn as_str(self) -> &'static str {
        match self {
            WorldBackend::Embedded => "embedded",
            WorldBackend::Libero => "libero",
        }
    }
}

/// `[world]`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct WorldSettings {
    /// `"embedded"` (default) or `"libero"`.
    pub backend: WorldBackend,
    /// The LIBERO suite; only `libero_spatial` is supported.
    pub suite: String,
    /// Camera height and width in pixels (LIBERO; 256 as LeRobot's LIBERO env).
    pub resolution: usize,
    /// An episode cap below the benchmark's horizon, for smoke runs (0: the horizon).
    pub max_steps: usize,
}

impl Default for WorldSettings {
    fn default() -> Self {
        WorldSettings {
            backend: WorldBackend::Embedded,
            suite: "libero_spatial".into(),
            resolution: 256,
            max_steps: 0,
        }
    }
}

impl WorldSettings {
    /// Whether every field has its default (the table is then not written).
    pub fn is_default(&self) -> bool {
        *self == WorldSettings::default()
    }
}

/// `[workers]`: the Python processes the runner owns for the LIBERO world and
/// the LeRobot policies.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct WorkerSettings {
    /// The Python interpreter (empty: `$AEGIS_WORKER_PYTHON`, else `.venv/bin/python`
    /// in the current directory, else `python3`).
    pub python: String,
    /// Seconds one call may take before the worker counts as hung.
    pub timeout_s: f64,
    /// Seconds the worker may take to start and load (the first call).
    pub startup_timeout_s: f64,
    /// Restarts of a failed worker per episode before the run stops.
    pub restarts: usize,
    /// LIBERO worlds per runner thread, each in a worker process of its own
    /// beyond the first: their episodes run together, their policy passes go
    /// to the policy worker as one batched call, and their steps run in
    /// parallel. 1: one world per thread.
    pub worlds: usize,
    /// With `worlds` ≥ 2: the worlds step while the policy computes. The
    /// thread's episodes fall into two alternating groups, one stepping its
    /// worlds while the other's passes run, so each batched call carries
    /// about half the worlds. The schedule depends only on the episodes, so a
    /// run's bits depend on this setting but not on timing.
    #[serde(skip_serializing_if = "std::ops::Not::not")]
    pub overlap: bool,
}

impl Default for WorkerSettings {
    fn default() -> Self {
        WorkerSettings {
            python: String::new(),
            timeout_s: 300.0,
            startup_timeout_s: 900.0,
            restarts: 2,
            worlds: 1,
            overlap: false,
        }
    }
}

impl WorkerSettings {
    /// Whether every field has its default (the table is then not written).
    pub fn is_default(&self) -> bool {
        *self == WorkerSettings::default()
    }
}

/// What runs one policy role.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum PolicyBackend {
    /// A policy of this crate's own: shipped in the binary or a saved directory.
    Embedded,
    /// A LeRobot policy (pretrained path or hub id) in a Python worker.
    Lerobot,
    /// An openpi policy server the user started, reached as a websocket client.
    Openpi,
}

impl PolicyBackend {
    /// The name in `aegis.toml`.
    pub fn as_str(self) -> &'static str {
        match self {
            PolicyBackend::Embedded => "embedded",
            PolicyBackend::Lerobot => "lerobot",
            PolicyBackend::Openpi => "openpi",
        }
    }
}

/// `[policies.ROLE]` written as a table.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct PolicyTable {
    /// `"embedded"`, `"lerobot"` or `"openpi"`.
    pub backend: PolicyBackend,
    /// embedded: `"shipped"` or a directory; lerobot: a pretrained directory or a hub id.
    #[serde(default, skip_serializing_if = "String::is_empty")]
    pub path: String,
    /// lerobot: the torch device (`cpu`, `cuda`, `cuda:1`, `mps`).
    #[serde(default, skip_serializing_if = "String::is_empty")]
    pub device: String,
    /// lerobot: build the policy from `path`'s config with random weights
    /// (tests and benchmarks only; the pre-registration records it).
    #[serde(default, skip_serializing_if = "std::ops::Not::not")]
    pub random_weights: bool,
    /// lerobot: actions of the predicted chunk the policy hands over (0: its
    /// `n_action_steps`).
    #[serde(default, skip_serializing_if = "is_zero")]
    pub n_action_steps: usize,
    /// openpi: the server's address, `ws://host:port` (a server the user started).
    #[serde(default, skip_serializing_if = "String::is_empty")]
    pub url: String,
    /// openpi: compute units per chunk (billions of parameters), which a remote
    /// policy cannot report (0: the `[costs]` value; required under `costs.from_parameters`).
    #[serde(default, skip_serializing_if = "is_zero_f64")]
    pub compute_units: f64,
    /// openpi: connections to the server kept open, each with one request in
    /// flight (an openpi server answers a connection's requests one at a
    /// time), so a batched call of a thread's worlds runs that many at once
    /// (0: one; at most 64).
    #[serde(default, skip_serializing_if = "is_zero")]
    pub connections: usize,
}

fn is_zero(v: &usize) -> bool {
    *v == 0
}

fn is_zero_f64(v: &f64) -> bool {
    *v == 0.0
}

/// One policy role: `"shipped"`, a directory (both the embedded backend), or a table.
#[derive(Clone, Debug, PartialEq)]
pub enum PolicySpec {
    /// The embedded backend: `"shipped"` or a directory with a saved policy.
    Embedded(String),
    /// A backend table.
    Table(PolicyTable),
}

impl PolicySpec {
    /// The shipped policy of the role.
    pub fn shipped() -> PolicySpec {
        PolicySpec::Embedded("shipped".into())
    }

    /// The backend that runs it.
    pub fn backend(&self) -> PolicyBackend {
        match self {
            PolicySpec::Embedded(_) => PolicyBackend::Embedded,
            PolicySpec::Table(t) => t.backend,
        }
    }

    /// What the role's weights come from, for logs and the pre-registration:
    /// `shipped`, a directory, `lerobot:<path>` or `openpi:<url>`.
    pub fn source(&self) -> String {
        match self {
            PolicySpec::Embedded(s) => s.clone(),
            PolicySpec::Table(t) => match t.backend {
                PolicyBackend::Embedded => t.path.clone(),
                PolicyBackend::Lerobot if t.random_weights => {
                    format!("lerobot:{} (random weights)", t.path)
                }
                PolicyBackend::Lerobot => format!("lerobot:{}", t.path),
                PolicyBackend::Openpi => format!("openpi:{}", t.url),
            },
        }
    }

    /// The embedded backend's `"shipped"` or directory, when this is one.
    pub fn embedded_path(&self) -> Option<&str> {
        match self {
            PolicySpec::Embedded(s) => Some(s),
            PolicySpec::Table(t) if t.backend == PolicyBackend::Embedded => Some(&t.path),
            PolicySpec::Table(_) => None,
        }
    }
}

impl Serialize for PolicySpec {
    fn serialize<S: Serializer>(&self, s: S) -> Result<S::Ok, S::Error> {
        match self {
            PolicySpec::Embedded(p) => p.serialize(s),
            PolicySpec::Table(t) => t.serialize(s),
        }
    }
}

impl<'de> Deserialize<'de> for PolicySpec {
    fn deserialize<D: Deserializer<'de>>(d: D) -> Result<Self, D::Error> {
        // A string or a table; the table's own errors (an unknown field, a bad
        // backend name) come through with their field names.
        #[derive(Deserialize)]
        #[serde(untagged)]
        enum Repr {
            Path(String),
            Table(toml::Table),
        }
        match Repr::deserialize(d)? {
            Repr::Path(p) => Ok(PolicySpec::Embedded(p)),
            Repr::Table(t) => PolicyTable::deserialize(t)
                .map(PolicySpec::Table)
                .map_err(serde::de::Error::custom),
        }
    }
}
