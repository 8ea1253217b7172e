//! The backends a run drives, chosen in `aegis.toml`: the world (`[world]`)
//! and each policy role (`[policies.ROLE]`). One [`World`] and one set of
//! [`Actors`] per runner thread.

use std::path::{Path, PathBuf};
use std::sync::{Arc, Mutex};
use std::time::Duration;

use aegis_bridge::wire::map;
use aegis_bridge::{SharedWorker, Worker, WorkerEnv, WorkerPolicy, WorkerSpec};
use aegis_policy::recipes::Recipe;
use aegis_policy::Policy;
use rmpv::Value;

use crate::config::{CostSettings, PolicyBackend, PolicySpec, PolicyTable, WorldBackend};
use crate::episode::Actors;
use crate::error::{Result, RunnerError};
use crate::protocol::{sha256_file, RunDir};

mod world;
pub use world::{World, WorldSnapshot};

/// The file under `RUN/workers/` recording each loaded model's parameter count.
pub const PARAMETERS_FILE: &str = "parameters.json";

/// What one runner thread drives: its world, its three policies, and the
/// Python worker behind any of them (restarted when it fails).
pub struct Backends {
    /// The environment.
    pub world: World,
    /// The policies.
    pub actors: Actors,
    /// The thread's worker, when a backend lives in Python.
    pub worker: Option<SharedWorker>,
    /// The compute units this thread's episodes are charged: `[costs]`, or
    /// the loaded models' parameter counts under `costs.from_parameters`.
    pub costs: CostSettings,
    /// What loading found worth saying: the units taken from parameter
    /// counts, or a loaded model whose count disagrees with its role's
    /// `[costs]` units by more than 5%.
    pub notes: Vec<String>,
    /// What the worker's world and policies reported about themselves
    /// (simulator and library versions, devices; an openpi server's
    /// metadata): `{"world": …, "policies": {role: …}}`, empty with no worker
    /// or server. Kept in `run.json`'s `stack`.
    pub stack: serde_json::Map<String, serde_json::Value>,
}

/// One runner thread's policies, loaded without any world by
/// [`RunDir::policies`]: the three roles and the Python worker behind any of
/// them.
pub struct Policies {
    /// The policies.
    pub actors: Actors,
    /// The worker the LeRobot roles live in, when any does.
    pub worker: Option<SharedWorker>,
    /// The compute units this thread's episodes are charged (as [`Backends::costs`]).
    pub costs: CostSettings,
    /// What loading found worth saying (as [`Backends::notes`]).
    pub notes: Vec<String>,
    /// What the worker's policies and an openpi server reported about
    /// themselves, per role; empty with neither.
    pub about: serde_json::Map<String, serde_json::Value>,
}

impl Backends {
    /// Whether the thread's worker process failed (died, hung or answered
    /// garbage) and must be restarted; an exception it reported is not a failure.
    pub fn worker_failed(&self) -> bool {
        self.worker
            .as_ref()
            .is_some_and(|w| lock_worker(w).failed().is_some())
    }

    /// Restarts the thread's worker (a fresh process; the environment and
    /// the policies are opened and loaded again). `false` when there is none.
    pub fn restart(&self) -> Result<bool> {
        match &self.worker {
            Some(w) => {
                lock_worker(w).restart()?;
                Ok(true)
            }
            None => Ok(false),
        }
    }
}

fn lock_worker(w: &SharedWorker) -> std::sync::MutexGuard<'_, Worker> {
    w.lock().unwrap_or_else(|p| p.into_inner())
}

pub use aegis_bridge::worker_python;

impl RunDir {
    /// Whether any backend of this run lives in a Python worker.
    pub fn needs_worker(&self) -> bool {
        self.config.world.backend != WorldBackend::Embedded || self.policies_need_worker()
    }

    /// Whether any policy role of this run lives in a Python worker (LeRobot).
    fn policies_need_worker(&self) -> bool {
        self.config
            .policies
            .roles()
            .iter()
            .any(|(_, p)| p.backend() == PolicyBackend::Lerobot)
    }

    /// A Python worker named `name`, logging to `RUN/workers/<log>.log`.
    fn start_worker(&self, name: String, log: String) -> Result<SharedWorker> {
        let w = &self.config.workers;
        let spec = WorkerSpec {
            name,
            python: worker_python(&w.python),
            args: vec!["-m".into(), "aegis_reflex.worker".into()],
            env: vec![
                ("PYTHONUNBUFFERED".into(), "1".into()),
                (
                    "AEGIS_TORCH_THREADS".into(),
                    std::env::var("AEGIS_TORCH_THREADS").unwrap_or_else(|_| "1".into()),
                ),
            ],
            log: self.root.join("workers").join(format!("{log}.log")),
            timeout: Duration::from_secs_f64(w.timeout_s),
            startup_timeout: Duration::from_secs_f64(w.startup_timeout_s),
        };
        Ok(Arc::new(Mutex::new(Worker::start(spec)?)))
    }

    /// The LIBERO world in `worker`, its task list checked against the catalogue.
    fn libero_world(&self, worker: SharedWorker) -> Result<WorkerEnv> {
        let w = &self.config.world;
        let settings = map(vec![
            ("backend", Value::from("libero")),
            ("suite", Value::from(w.suite.as_str())),
            ("resolution", Value::from(w.resolution as u64)),
            // Policies read images only at chunk boundaries.
            ("render_every", Value::from(self.config.gate.chunk as u64)),
        ]);
        let env = WorkerEnv::open(worker, settings, w.max_steps)?;
        let live: Vec<(String, String)> = env
            .info()
            .tasks
            .iter()
            .map(|t| (t.0.clone(), t.1.clone()))
            .collect();
        self.catalog.check(&live)?;
        Ok(env)
    }

    /// How many worlds one runner thread drives: `[workers] worlds` for a
    /// world in workers, one otherwise (the embedded world batches with `--batch`).
    pub fn worker_worlds(&self) -> usize {
        match self.config.world.backend {
            WorldBackend::Embedded => 1,
            WorldBackend::Libero => self.config.workers.worlds.max(1),
        }
    }

    /// World `lane` (0, 1, …) of runner thread `index`: a fresh embedded
    /// tabletop, or a LIBERO world in a worker. The first (lane 0) opens in
    /// `shared`, the worker of the thread's policies, when they have one, and
    /// otherwise in a worker of its own under the same name (`worker <index>`,
    /// logging to `RUN/workers/worker-<index>.log`); each other lane in a
    /// world-only worker of its own (`worker <index>.<lane>`,
    /// `RUN/workers/worker-<index>-<lane>.log`).
    pub fn world(&self, index: usize, lane: usize, shared: Option<&SharedWorker>) -> Result<World> {
        match self.config.world.backend {
            WorldBackend::Embedded => Ok(World::lane()),
            WorldBackend::Libero => {
                let worker = match (lane, shared) {
                    (0, Some(w)) => w.clone(),
                    (0, None) => {
                        self.start_worker(format!("worker {index}"), format!("worker-{index}"))?
                    }
                    _ => self.start_worker(
                        format!("worker {index}.{lane}"),
                        format!("worker-{index}-{lane}"),
                    )?,
                };
                Ok(World::Worker(Box::new(self.libero_world(worker)?)))
            }
        }
    }

    /// The policies of runner thread `index`, and the worker they live in
    /// when a role is LeRobot's (`worker <index>`); no world is opened.
    pub fn policies(&self, index: usize) -> Result<Policies> {
        let worker = if self.policies_need_worker() {
            Some(self.start_worker(format!("worker {index}"), format!("worker-{index}"))?)
        } else {
            None
        };
        let mut about = serde_json::Map::new();
        let p = &self.config.policies;
        let w = worker.as_ref();
        let actors = Actors {
            weak: self.policy("weak", &p.weak, Recipe::Weak, w, &mut about)?,
            strong: self.policy("strong", &p.strong, Recipe::Strong, w, &mut about)?,
            second: self.policy(
                "second_strong",
                &p.second_strong,
                Recipe::SecondStrong,
                w,
                &mut about,
            )?,
        };
        let counts = [
            ("weak", actors.weak.parameters()),
            ("strong", actors.strong.parameters()),
            ("second_strong", actors.second.parameters()),
        ];
        let (costs, notes) = self.resolve_costs(index, &counts)?;
        Ok(Policies {
            actors,
            worker,
            costs,
            notes,
            about,
        })
    }

    /// The policies and the first world of runner thread `index`
    /// ([`Self::policies`], then [`Self::world`] lane 0 in their worker).
    pub fn backends(&self, index: usize) -> Result<Backends> {
        let policies = self.policies(index)?;
        let world = self.world(index, 0, policies.worker.as_ref())?;
        let mut stack = serde_json::Map::new();
        if let World::Worker(env) = &world {
            stack.insert("world".into(), env.info().about.clone());
        }
        if !policies.about.is_empty() {
            stack.insert("policies".into(), serde_json::Value::Object(policies.about));
        }
        // The thread's worker: the policies', which lane 0's world shares,
        // or lane 0's world's own.
        let worker = policies.worker.or_else(|| world.worker().cloned());
        Ok(Backends {
            world,
            actors: policies.actors,
            worker,
            costs: policies.costs,
            notes: policies.notes,
            stack,
        })
    }

    /// `[costs]` with each openpi role's `compute_units` where given: the
    /// compute units when they do not come from parameter counts.
    fn configured_costs(&self) -> CostSettings {
        let mut costs = self.config.costs.clone();
        for (role, spec) in self.config.policies.roles() {
            if let PolicySpec::Table(t) = spec {
                if t.backend == PolicyBackend::Openpi && t.compute_units > 0.0 {
                    costs.set_role(role, t.compute_units);
                }
            }
        }
        costs
    }

    /// The compute units of this run: [`Self::configured_costs`], or under
    /// `costs.from_parameters` the units the loaded models' parameter counts
    /// gave, as recorded in `workers/parameters.json`.
    pub fn costs(&self) -> Result<CostSettings> {
        let mut costs = self.configured_costs();
        if !costs.from_parameters {
            return Ok(costs);
        }
        let path = self.root.join("workers").join(PARAMETERS_FILE);
        if !path.exists() {
            // The pilot records the counts when it loads the models; a run
            // whose episodes were all present loaded none, so load them now
            // (the policies only: no world is opened to count parameters).
            self.policies(0)?;
        }
        let text = std::fs::read_to_string(&path).map_err(|e| RunnerError::io(&path, e))?;
        let record: serde_json::Value =
            serde_json::from_str(&text).map_err(|e| RunnerError::corrupt(&path, e.to_string()))?;
        for role in ["weak", "strong", "second_strong"] {
            let units = record[role]["units"].as_f64().ok_or_else(|| {
                RunnerError::corrupt(&path, format!("{role}.units is missing or not a number"))
            })?;
            if !(units.is_finite() && units >= 0.0) {
                return Err(RunnerError::corrupt(
                    &path,
                    format!("{role}.units is {units}; compute units are finite and >= 0"),
                ));
            }
            costs.set_role(role, units);
        }
        Ok(costs)
    }

    /// The compute units of one thread from its loaded models' parameter
    /// counts (`None`: an openpi server, which cannot count them). On thread
    /// 0 it records every count beside its role's `[costs]` units in
    /// `workers/parameters.json`: for every role under `costs.from_parameters`,
    /// else for the models a worker loaded.
    fn resolve_costs(
        &self,
        index: usize,
        counts: &[(&str, Option<u64>)],
    ) -> Result<(CostSettings, Vec<String>)> {
        let mut costs = self.configured_costs();
        let from_parameters = costs.from_parameters;
        let mut notes = Vec::new();
        let mut record = serde_json::Map::new();
        let mut used = Vec::new();
        for &(role, parameters) in counts {
            let written = self.config.costs.role(role);
            let Some(parameters) = parameters else {
                if from_parameters {
                    let units = costs.role(role);
                    used.push(format!("{role} {units} (policies.{role}.compute_units)"));
                    record.insert(
                        role.into(),
                        serde_json::json!({"parameters": null, "costs_units": written,
                                           "units": units, "units_from": format!("policies.{role}.compute_units")}),
                    );
                }
                continue;
            };
            let billions = parameters as f64 / 1e9;
            let from_worker = self.role_backend(role) == PolicyBackend::Lerobot;
            if !from_parameters && !from_worker {
                continue;
            }
            let agrees = written > 0.0 && (billions / written - 1.0).abs() <= 0.05;
            if from_parameters {
                costs.set_role(role, billions);
                used.push(format!("{role} {billions} ({parameters} parameters)"));
            } else if !agrees {
                notes.push(format!(
                    "policies.{role}: the loaded model has {parameters} parameters ({billions:.4} B), \
                     but costs.{role} is {written}; compute units are billions of parameters, \
                     and the analysis uses costs.{role} as pre-registered (costs.from_parameters = true \
                     takes them from the models)"
                ));
            }
            record.insert(
                role.into(),
                serde_json::json!({"parameters": parameters, "billions": billions,
                                   "costs_units": written, "within_5_percent": agrees,
                                   "units": costs.role(role),
                                   "units_from": if from_parameters { "parameters" } else { "costs" }}),
            );
        }
        if from_parameters {
            notes.push(format!(
                "compute units from the loaded models' parameter counts (costs.from_parameters), in billions: {}",
                used.join(", ")
            ));
        }
        let record = serde_json::Value::Object(record);
        let path = self.root.join("workers").join(PARAMETERS_FILE);
        if from_parameters && path.exists() {
            // The units are frozen with the first count: a model that changed
            // since would charge other units than the plan's.
            let text = std::fs::read_to_string(&path).map_err(|e| RunnerError::io(&path, e))?;
            let before: serde_json::Value = serde_json::from_str(&text)
                .map_err(|e| RunnerError::corrupt(&path, e.to_string()))?;
            if before != record {
                return Err(RunnerError::Mismatch(format!(
                    "{}: the loaded models' parameter counts ({}) differ from those recorded \
                     when the run began; under costs.from_parameters they are the run's compute \
                     units. A changed model needs a new run directory (before the plan is frozen, \
                     deleting the file re-counts)",
                    path.display(),
                    used.join(", ")
                )));
            }
        } else if index == 0 && record.as_object().is_some_and(|r| !r.is_empty()) {
            let text = serde_json::to_string_pretty(&record).expect("JSON serialises") + "\n";
            let dir = self.root.join("workers");
            std::fs::create_dir_all(&dir).map_err(|e| RunnerError::io(&dir, e))?;
            aegis_fs::write_atomic(&path, text.as_bytes())?;
        }
        Ok((costs, notes))
    }

    fn role_backend(&self, role: &str) -> PolicyBackend {
        self.config
            .policies
            .roles()
            .into_iter()
            .find(|(r, _)| *r == role)
            .map_or(PolicyBackend::Embedded, |(_, spec)| spec.backend())
    }

    fn policy(
        &self,
        role: &str,
        spec: &PolicySpec,
        recipe: Recipe,
        worker: Option<&SharedWorker>,
        about: &mut serde_json::Map<String, serde_json::Value>,
    ) -> Result<Box<dyn Policy + Send>> {
        if let Some(path) = spec.embedded_path() {
            return Ok(if path == "shipped" {
                aegis_policy::shipped::load(recipe)?
            } else {
                aegis_policy::saved::load(Path::new(path))?
            });
        }
        let PolicySpec::Table(t) = spec else {
            unreachable!("an embedded spec has a path")
        };
        match t.backend {
            PolicyBackend::Lerobot => {
                let worker = worker.expect("a LeRobot policy has a worker").clone();
                let settings = aegis_bridge::lerobot_settings(
                    &t.path,
                    &t.device,
                    t.random_weights,
                    t.n_action_steps,
                );
                let policy = WorkerPolicy::load(worker, role, settings)?;
                about.insert(role.into(), policy.info().about.clone());
                let p = policy.info().chunk_len;
                if p < self.config.gate.chunk {
                    return Err(RunnerError::Order(format!(
                        "policies.{role}: {} hands over chunks of {p} actions, fewer than gate.chunk = {}",
                        t.path, self.config.gate.chunk
                    )));
                }
                Ok(Box::new(policy))
            }
            PolicyBackend::Openpi => {
                let chunk = if t.n_action_steps > 0 {
                    t.n_action_steps
                } else {
                    self.config.gate.chunk
                };
                // A thread's worlds' passes go out on `connections` connections at once.
                let policy = aegis_bridge::OpenpiPool::connect(
                    role,
                    &t.url,
                    chunk,
                    aegis_bridge::LIBERO_ACTION_DIM,
                    Duration::from_secs_f64(self.config.workers.timeout_s),
                    t.connections,
                )?;
                about.insert(
                    role.into(),
                    serde_json::json!({
                        "openpi_server": t.url,
                        "connections": policy.len(),
                        "metadata": aegis_bridge::wire::to_json(policy.metadata()),
                    }),
                );
                Ok(Box::new(policy))
            }
            PolicyBackend::Embedded => unreachable!("handled above"),
        }
    }
}

/// The weights hash recorded for a policy that runs outside this process:
/// a LeRobot policy's `model.safetensors` (a local directory, or the hub id's
/// snapshot in the Hugging Face cache), `random:` and the hash of its
/// `config.json` for random weights, and `remote` for an openpi server, whose
/// checkpoint the client cannot see.
pub(crate) fn worker_weights_hash(run: &RunDir, role: &str) -> Result<String> {
    let spec = run
        .config
        .policies
        .roles()
        .into_iter()
        .find(|(r, _)| *r == role)
        .map(|(_, s)| s.clone())
        .ok_or_else(|| RunnerError::Order(format!("no policy role {role}")))?;
    let PolicySpec::Table(t) = spec else {
        return Err(RunnerError::Order(format!(
            "policies.{role} is an embedded policy"
        )));
    };
    match t.backend {
        crate::config::PolicyBackend::Openpi => Ok(format!("remote ({})", t.url)),
        _ => {
            let dir = pretrained_dir(&t).ok_or_else(|| {
                RunnerError::Order(format!(
                    "policies.{role}.path: {:?} is neither a directory nor a model in the Hugging Face cache ({}); \
                     download it first (`hf download {}`) or give a local directory",
                    t.path,
                    hub_cache().display(),
                    t.path
                ))
            })?;
            if t.random_weights {
                Ok(format!("random:{}", sha256_file(&dir.join("config.json"))?))
            } else {
                sha256_file(&dir.join("model.safetensors"))
            }
        }
    }
}

/// The Hugging Face hub cache: `HF_HUB_CACHE`, `HF_HOME/hub`, or `~/.cache/huggingface/hub`.
fn hub_cache() -> PathBuf {
    if let Some(p) = std::env::var_os("HF_HUB_CACHE") {
        return PathBuf::from(p);
    }
    if let Some(p) = std::env::var_os("HF_HOME") {
        return PathBuf::from(p).join("hub");
    }
    let home = std::env::var_os("HOME").unwrap_or_default();
    PathBuf::from(home).join(".cache/huggingface/hub")
}

/// A LeRobot policy's directory: `path` itself, or the snapshot of hub id
/// `path` that the cache's `refs/main` names.
fn pretrained_dir(t: &PolicyTable) -> Option<PathBuf> {
    let local = PathBuf::from(&t.path);
    if local.is_dir() {
        return Some(local);
    }
    let repo = hub_cache().join(format!("models--{}", t.path.replace('/', "--")));
    let rev = std::fs::read_to_string(repo.join("refs/main")).ok()?;
    let snap = repo.join("snapshots").join(rev.trim());
    snap.is_dir().then_some(snap)
}
