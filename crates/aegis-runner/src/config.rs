//! `aegis.toml`, whose format and checks live in `aegis-formats`, and the
//! limits of the backend this crate runs it on: the embedded world's suite and
//! the shipped policies.

pub use aegis_formats::config::*;

/// The embedded backend's limits: the suite's tasks, the policies' chunk
/// length and their weights file.
pub fn embedded() -> Backend {
    Backend {
        tasks: aegis_world::suite::Suite::libero_spatial().tasks().len(),
        chunk: aegis_policy::recipes::CHUNK,
        weights_file: aegis_policy::saved::WEIGHTS,
    }
}

/// Reads `path` and checks it against the embedded backend.
pub fn load(path: &std::path::Path) -> crate::Result<RunConfig> {
    Ok(RunConfig::load(path, &embedded())?)
}
