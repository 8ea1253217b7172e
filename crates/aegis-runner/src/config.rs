//! `aegis.toml`, whose format and checks live in `aegis-formats`, and the
//! limits of the backends this crate runs it on: the embedded world's suite and
//! the shipped policies, or LIBERO-Spatial with policies in workers.

pub use aegis_formats::config::*;
use aegis_world::Catalog;

/// The embedded backend's limits: the suite's tasks, the policies' chunk
/// length and their weights file.
pub fn embedded() -> Backend {
    Backend {
        tasks: aegis_world::suite::Suite::libero_spatial().tasks().len(),
        chunk: aegis_policy::recipes::CHUNK,
        weights_file: aegis_policy::saved::WEIGHTS,
    }
}

/// The limits of the backend `config` names. For LIBERO the policies' chunk
/// length is known only once their worker has loaded them (it is checked
/// then); here `gate.chunk` is bounded by the benchmark's horizon.
pub fn limits(config: &RunConfig) -> Backend {
    match config.world.backend {
        WorldBackend::Embedded => embedded(),
        WorldBackend::Libero => Backend {
            tasks: Catalog::libero_spatial().tasks().len(),
            chunk: aegis_world::catalog::LIBERO_SPATIAL_HORIZON,
            weights_file: aegis_policy::saved::WEIGHTS,
        },
    }
}

/// The task list of the world `config` names.
pub fn catalog(config: &RunConfig) -> Catalog {
    match config.world.backend {
        WorldBackend::Embedded => Catalog::embedded(),
        WorldBackend::Libero => Catalog::libero_spatial(),
    }
}

/// The episode length the run uses on `task`: the benchmark's horizon, or
/// `world.max_steps` when that is set and shorter.
pub fn horizon(config: &RunConfig, task: &aegis_world::TaskEntry) -> usize {
    match config.world.max_steps {
        0 => task.horizon,
        cap => cap.min(task.horizon),
    }
}

/// Reads `path` and checks it against the backend it names.
pub fn load(path: &std::path::Path) -> crate::Result<RunConfig> {
    Ok(RunConfig::load_for(path, limits)?)
}
