//! The server's parts from `serve.toml`: the gate's files (hash-checked when
//! the file gives hashes) and the two policies, each LeRobot policy in a
//! Python worker of its own (`python -m aegis_reflex.worker`).

use std::path::Path;
use std::sync::{Arc, Mutex};
use std::time::Duration;

use aegis_bridge::{
    lerobot_settings, OpenpiPolicy, SharedWorker, Worker, WorkerPolicy, WorkerSpec,
};
use aegis_formats::config::{PolicyBackend, PolicyTable};
use aegis_gate::{Calibration, Probe, Reflex};
use aegis_policy::Policy;
use sha2::{Digest, Sha256};

use crate::{Dispatcher, GateParts, ServeConfig, ServeError};

/// Everything [`crate::Server::start`] takes besides the settings.
pub struct Loaded {
    /// The gate.
    pub gate: GateParts,
    /// The weak policy's thread.
    pub weak: Dispatcher,
    /// The strong policy's thread.
    pub strong: Dispatcher,
    /// What each policy reported (for the metadata).
    pub about: serde_json::Value,
}

fn sha256(path: &Path) -> Result<String, ServeError> {
    let bytes = std::fs::read(path).map_err(|e| ServeError::Io {
        path: path.to_path_buf(),
        message: e.to_string(),
    })?;
    Ok(Sha256::digest(&bytes)
        .iter()
        .map(|b| format!("{b:02x}"))
        .collect())
}

fn check_hash(path: &Path, want: &Option<String>, key: &str) -> Result<(), ServeError> {
    if let Some(want) = want {
        let got = sha256(path)?;
        if !got.eq_ignore_ascii_case(want) {
            return Err(ServeError::Gate(format!(
                "{} has SHA-256 {got}, but {key} is {want}",
                path.display()
            )));
        }
    }
    Ok(())
}

/// The gate alone: probe and thresholds read, hash-checked and checked
/// against the configuration.
pub fn gate(config: &ServeConfig, gated: bool) -> Result<GateParts, ServeError> {
    let g = &config.gate;
    let (probe_path, thresholds_path) = (config.path(&g.probe), config.path(&g.thresholds));
    check_hash(&probe_path, &g.probe_sha256, "gate.probe_sha256")?;
    check_hash(
        &thresholds_path,
        &g.thresholds_sha256,
        "gate.thresholds_sha256",
    )?;
    let probe = Probe::load(&probe_path).map_err(|e| ServeError::Gate(e.to_string()))?;
    let thresholds =
        Calibration::load(&thresholds_path).map_err(|e| ServeError::Gate(e.to_string()))?;
    let layer = g.layer.clone().unwrap_or_else(|| probe.meta().tap.clone());
    let reflex = Reflex::new(probe, thresholds, g.gate_config())
        .map_err(|e| ServeError::Gate(e.to_string()))?;
    // The stratum must have a table (or be the shared one).
    reflex
        .gate(g.stratum.as_deref())
        .map_err(|e| ServeError::Gate(e.to_string()))?;
    Ok(GateParts {
        reflex,
        stratum: g.stratum.clone(),
        layer,
        gated,
    })
}

/// The gate and both policies. `gated` false serves the weak policy alone.
pub fn load(config: &ServeConfig, gated: bool) -> Result<Loaded, ServeError> {
    let gate = gate(config, gated)?;
    let mut about = serde_json::Map::new();
    let mut dispatchers = Vec::new();
    // Both policies load at once: each LeRobot worker spends its start in its
    // own process (imports, the model's build).
    let (weak, strong) = std::thread::scope(|s| {
        let weak = s.spawn(|| policy(config, "weak", &config.policies.weak));
        let strong = policy(config, "strong", &config.policies.strong);
        (
            weak.join().expect("loading the weak policy panicked"),
            strong,
        )
    });
    for (role, started) in [("weak", weak), ("strong", strong)] {
        let (policy, worker, info) = started?;
        if role == "weak"
            && gated
            && !policy.layers().is_empty()
            && !policy.layers().contains(&gate.layer)
        {
            return Err(ServeError::Policy {
                role: role.into(),
                message: format!(
                    "the probe reads `{}`, which the weak policy does not have (gate.layer overrides the probe's tap)",
                    gate.layer
                ),
            });
        }
        if policy.chunk_len() < config.gate.chunk {
            return Err(ServeError::Policy {
                role: role.into(),
                message: format!(
                    "it hands over chunks of {} actions, fewer than gate.chunk = {}",
                    policy.chunk_len(),
                    config.gate.chunk
                ),
            });
        }
        about.insert(role.into(), info);
        let layer = (role == "weak" && gated).then(|| gate.layer.clone());
        dispatchers.push(Dispatcher::start(
            role,
            policy,
            layer,
            config.server.max_batch,
            worker,
        ));
    }
    let strong = dispatchers.pop().expect("two roles");
    let weak = dispatchers.pop().expect("two roles");
    Ok(Loaded {
        gate,
        weak,
        strong,
        about: serde_json::Value::Object(about),
    })
}

type Started = (
    Box<dyn Policy + Send>,
    Option<SharedWorker>,
    serde_json::Value,
);

fn policy(config: &ServeConfig, role: &str, t: &PolicyTable) -> Result<Started, ServeError> {
    let fail = |message: String| ServeError::Policy {
        role: role.into(),
        message,
    };
    let w = &config.workers;
    match t.backend {
        PolicyBackend::Lerobot => {
            // A local directory is read relative to the config file; a hub id as written.
            let local = config.path(&t.path);
            let path = if local.is_dir() {
                local.to_string_lossy().into_owned()
            } else {
                t.path.clone()
            };
            let log_dir = config.path(&config.server.log_dir);
            std::fs::create_dir_all(&log_dir)
                .map_err(|e| fail(format!("{}: {e}", log_dir.display())))?;
            let spec = WorkerSpec {
                name: format!("the {role} policy's worker"),
                python: aegis_bridge::worker_python(&w.python),
                args: vec!["-m".into(), "aegis_reflex.worker".into()],
                env: vec![
                    ("PYTHONUNBUFFERED".into(), "1".into()),
                    (
                        "AEGIS_TORCH_THREADS".into(),
                        std::env::var("AEGIS_TORCH_THREADS").unwrap_or_else(|_| "1".into()),
                    ),
                ],
                log: log_dir.join(format!("{role}.log")),
                timeout: Duration::from_secs_f64(w.timeout_s),
                startup_timeout: Duration::from_secs_f64(w.startup_timeout_s),
            };
            let worker: SharedWorker = Arc::new(Mutex::new(
                Worker::start(spec).map_err(|e| fail(e.to_string()))?,
            ));
            let settings = lerobot_settings(&path, &t.device, t.random_weights, t.n_action_steps);
            let policy = WorkerPolicy::load(Arc::clone(&worker), role, settings)
                .map_err(|e| fail(e.to_string()))?;
            let info = policy.info().about.clone();
            Ok((Box::new(policy), Some(worker), info))
        }
        PolicyBackend::Openpi => {
            let chunk = if t.n_action_steps > 0 {
                t.n_action_steps
            } else {
                config.gate.chunk
            };
            let upstream =
                Upstream::connect(role, &t.url, chunk, Duration::from_secs_f64(w.timeout_s))
                    .map_err(fail)?;
            let info = serde_json::json!({
                "openpi_server": t.url,
                "metadata": upstream.metadata.clone(),
            });
            Ok((Box::new(upstream), None, info))
        }
        PolicyBackend::Embedded => Err(fail("the embedded backend is not served".into())),
    }
}

/// An openpi server the user runs, reconnected after a failed call: openpi's
/// server closes the connection after an error, and one client's bad moment
/// must not end the strong policy for every later one.
pub struct Upstream {
    role: String,
    url: String,
    chunk: usize,
    timeout: Duration,
    metadata: serde_json::Value,
    connection: Option<OpenpiPolicy>,
}

impl Upstream {
    /// Connects once now, so that a wrong address fails at start.
    pub fn connect(
        role: &str,
        url: &str,
        chunk: usize,
        timeout: Duration,
    ) -> Result<Upstream, String> {
        let connection =
            OpenpiPolicy::connect(role, url, chunk, aegis_bridge::LIBERO_ACTION_DIM, timeout)
                .map_err(|e| e.to_string())?;
        Ok(Upstream {
            role: role.into(),
            url: url.into(),
            chunk,
            timeout,
            metadata: aegis_bridge::wire::to_json(connection.metadata()),
            connection: Some(connection),
        })
    }
}

impl Policy for Upstream {
    fn id(&self) -> &str {
        &self.role
    }
    fn chunk_len(&self) -> usize {
        self.chunk
    }
    fn layers(&self) -> Vec<String> {
        Vec::new()
    }
    fn reset(&mut self) {}
    fn infer(
        &mut self,
        observation: &aegis_world::Observation,
        noise: &mut aegis_streams::Stream,
        tap: Option<&mut (dyn aegis_policy::Tap + '_)>,
    ) -> Result<aegis_policy::Chunk, aegis_policy::PolicyError> {
        let connection = match &mut self.connection {
            Some(c) => c,
            None => self.connection.insert(
                OpenpiPolicy::connect(
                    &self.role,
                    &self.url,
                    self.chunk,
                    aegis_bridge::LIBERO_ACTION_DIM,
                    self.timeout,
                )
                .map_err(|e| aegis_policy::PolicyError::Backend(e.to_string()))?,
            ),
        };
        let out = connection.infer(observation, noise, tap);
        if out.is_err() {
            self.connection = None;
        }
        out
    }
}
