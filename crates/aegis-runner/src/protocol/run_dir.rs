//! The run directory: its configuration, record, phase folders and actors.

use super::*;

/// A run directory and its configuration.
pub struct RunDir {
    /// The directory.
    pub root: PathBuf,
    /// Its configuration.
    pub config: RunConfig,
    /// The tasks of the world the configuration names.
    pub catalog: Catalog,
}

pub(super) const CONFIG_FILE: &str = "aegis.toml";
/// The file whose lock a phase or a merge holds while it writes the run.
pub const LOCK_FILE: &str = ".aegis-lock";

/// The run directory's lock, held until dropped. The operating system
/// releases it when the holder exits, killed or not, so a killed run never
/// leaves a stale lock behind.
pub struct RunLock {
    _file: std::fs::File,
}
/// The pre-registration file.
pub const PREREG_FILE: &str = "prereg.toml";

impl RunDir {
    /// Opens (or creates) a run directory. A directory that already holds a
    /// configuration refuses a different one; `config` `None` reuses it.
    /// A given configuration is checked first (its fields are public, so it may
    /// have been built in code rather than loaded).
    pub fn open(root: &Path, config: Option<RunConfig>) -> Result<RunDir> {
        let file = root.join(CONFIG_FILE);
        if let Some(config) = &config {
            config.validate(
                &format!("the configuration given for {}", root.display()),
                &crate::config::limits(config),
            )?;
        }
        let existing = if file.is_file() {
            Some(crate::config::load(&file)?)
        } else {
            None
        };
        let config = match (existing, config) {
            (Some(old), Some(new)) if old.hash() != new.hash() => {
                return Err(RunnerError::Mismatch(format!(
                    "{}: this run was started with another configuration (SHA-256 {} here, {} given); \
                     use a new run directory, or continue this one with its recorded configuration",
                    file.display(),
                    &old.hash()[..12],
                    &new.hash()[..12]
                )))
            }
            (Some(old), _) => old,
            (None, Some(new)) => new,
            (None, None) => RunConfig::default(),
        };
        std::fs::create_dir_all(root).map_err(|e| RunnerError::io(root, e))?;
        if !file.is_file() {
            write_text(
                &file,
                &format!(
                    "# The configuration of this run, every field written out (see docs/protocol.md).\n{}",
                    config.to_toml()
                ),
            )?;
        }
        let run = RunDir {
            root: root.to_path_buf(),
            catalog: crate::config::catalog(&config),
            config,
        };
        let record = root.join("run.json");
        if !record.is_file() {
            write_json(
                &record,
                &json!({
                    "config_sha256": run.config.hash(),
                    "aegis_version": env!("CARGO_PKG_VERSION"),
                    "policies": run.policy_hashes()?,
                    "host": host_name(),
                    "os": std::env::consts::OS,
                    "arch": std::env::consts::ARCH,
                }),
            )?;
        }
        Ok(run)
    }

    /// Takes the run directory's lock for a phase that runs episodes or writes
    /// tables, so that a second process started on the same directory is
    /// refused instead of running the same episodes and sweeping the first
    /// one's temporary files. Where the file system cannot lock (some network
    /// file systems), it says so and goes on unlocked.
    pub fn lock(&self, progress: &dyn Progress) -> Result<RunLock> {
        let path = self.root.join(LOCK_FILE);
        let file = std::fs::OpenOptions::new()
            .create(true)
            .truncate(false)
            .write(true)
            .open(&path)
            .map_err(|e| RunnerError::io(&path, e))?;
        match file.try_lock() {
            Ok(()) => {}
            Err(std::fs::TryLockError::WouldBlock) => return Err(RunnerError::Busy(path)),
            Err(std::fs::TryLockError::Error(e)) => progress.note(&format!(
                "{}: cannot lock ({e}); going on unlocked, so start only one aegis process on this run directory",
                path.display()
            )),
        }
        Ok(RunLock { _file: file })
    }

    /// SHA-256 of each policy's weights, shipped or from a directory; for a
    /// policy in a worker, what the worker reported when it loaded it.
    pub(super) fn policy_hashes(&self) -> Result<Value> {
        let p = &self.config.policies;
        let mut out = serde_json::Map::new();
        for ((name, spec), recipe) in
            p.roles()
                .into_iter()
                .zip([Recipe::Weak, Recipe::Strong, Recipe::SecondStrong])
        {
            let hash = match spec.embedded_path() {
                Some("shipped") => hex(&Sha256::digest(aegis_policy::shipped::files(recipe).0)),
                Some(dir) => sha256_file(&Path::new(dir).join(aegis_policy::saved::WEIGHTS))?,
                None => crate::backend::worker_weights_hash(self, name)?,
            };
            out.insert(
                name.into(),
                json!({"source": spec.source(), "weights_sha256": hash}),
            );
        }
        Ok(Value::Object(out))
    }

    /// `<root>/<phase>`.
    pub fn phase_dir(&self, phase: &str) -> PathBuf {
        self.root.join(phase)
    }

    pub(super) fn episodes_dir(&self, phase: &str) -> PathBuf {
        self.root.join(phase).join("episodes")
    }

    pub(super) fn gate_config(&self, horizon: usize, costs: &CostSettings) -> GateConfig {
        let g = &self.config.gate;
        GateConfig {
            horizon,
            chunk: g.chunk,
            hold: g.hold,
            t_min_fraction: g.t_min_fraction,
            k_max_fraction: g.k_max_fraction,
            fault_policy: match g.fault_policy {
                FaultSetting::Infinite => FaultPolicy::TreatAsInfinite,
                FaultSetting::Halt => FaultPolicy::Halt,
            },
            costs: costs.units,
        }
    }

    /// The grid's cells in order: `(task index, seed)` for a phase's seeds.
    pub(super) fn cells(&self, first_seed: u64, seeds: u64) -> Vec<(usize, u64)> {
        let mut out = Vec::new();
        for t in self.config.tasks(&crate::config::limits(&self.config)) {
            for s in first_seed..first_seed + seeds {
                out.push((t, s));
            }
        }
        out
    }
}
