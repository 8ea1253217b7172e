//! `serve.toml`: where the server listens, the gate's files and settings, and
//! the two policies behind it. Checked when read, with errors naming the file,
//! the key and the value.

use std::path::{Path, PathBuf};

use aegis_formats::config::{FaultSetting, PolicyBackend, PolicyTable, WorkerSettings};
use aegis_gate::{FaultPolicy, GateConfig};
use serde::Deserialize;

use crate::ServeError;

/// The whole file.
#[derive(Clone, Debug, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ServeConfig {
    /// Where and how the server listens.
    #[serde(default)]
    pub server: ServerSettings,
    /// The gate: probe, thresholds and the controller's settings.
    pub gate: GateSettings,
    /// `[policies.weak]` and `[policies.strong]`.
    pub policies: ServePolicies,
    /// The Python workers of LeRobot policies (as in `aegis.toml`).
    #[serde(default)]
    pub workers: WorkerSettings,
    /// The directory relative paths are read from (the file's own).
    #[serde(skip)]
    pub base: PathBuf,
}

/// `[server]`.
#[derive(Clone, Debug, Deserialize, PartialEq)]
#[serde(deny_unknown_fields, default)]
pub struct ServerSettings {
    /// The address to bind: loopback unless changed (`--host`).
    pub host: String,
    /// The port (0: any free port; the server prints the one it got).
    pub port: u16,
    /// The name of an environment variable holding an API key (empty: none).
    /// Clients then send `Authorization: Api-Key <key>`, as openpi's client does.
    pub api_key_env: String,
    /// The largest websocket message (and frame) accepted, in bytes.
    pub max_frame_bytes: usize,
    /// Connections served at once; more are refused with HTTP 503.
    pub max_connections: usize,
    /// Requests per batched policy call (1: one at a time).
    pub max_batch: usize,
    /// Seconds a connection may stay silent before the server closes it.
    pub idle_timeout_s: f64,
    /// The key of the policies' sampling noise (design §4.1 streams).
    pub seed: u64,
    /// Where the workers' logs go (relative: to the config file's directory).
    pub log_dir: String,
}

impl Default for ServerSettings {
    fn default() -> Self {
        ServerSettings {
            host: "127.0.0.1".into(),
            port: 8000,
            api_key_env: String::new(),
            max_frame_bytes: 16 << 20,
            max_connections: 16,
            max_batch: 8,
            idle_timeout_s: 300.0,
            seed: 0,
            log_dir: "serve-logs".into(),
        }
    }
}

/// `[gate]`.
#[derive(Clone, Debug, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct GateSettings {
    /// The probe (`probe.safetensors` with its JSON sidecar).
    pub probe: String,
    /// Its SHA-256, checked when given.
    #[serde(default)]
    pub probe_sha256: Option<String>,
    /// The thresholds (`thresholds.json`).
    pub thresholds: String,
    /// Their SHA-256, checked when given.
    #[serde(default)]
    pub thresholds_sha256: Option<String>,
    /// The threshold table's stratum (none: the shared table).
    #[serde(default)]
    pub stratum: Option<String>,
    /// The weak policy's tapped layer (none: the probe's own `tap`).
    #[serde(default)]
    pub layer: Option<String>,
    /// `T`: the episode length the thresholds were calibrated for.
    pub horizon: usize,
    /// `H`: actions per answer, executed by the client before its next request.
    #[serde(default = "default_chunk")]
    pub chunk: usize,
    /// `k`: minimum hold in chunks.
    #[serde(default = "default_hold")]
    pub hold: usize,
    /// `t_min = max(⌈t_min_fraction·T⌉, 2)`.
    #[serde(default = "default_t_min")]
    pub t_min_fraction: f64,
    /// `K_max = ⌈k_max_fraction·T⌉`.
    #[serde(default = "default_k_max")]
    pub k_max_fraction: f64,
    /// What a non-finite score does: `"infinite"` (fire) or `"halt"`.
    #[serde(default)]
    pub fault_policy: FaultSetting,
}

fn default_chunk() -> usize {
    10
}
fn default_hold() -> usize {
    3
}
fn default_t_min() -> f64 {
    0.20
}
fn default_k_max() -> f64 {
    0.05
}

/// `[policies]`.
#[derive(Clone, Debug, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ServePolicies {
    /// The tapped policy that answers by default: a LeRobot policy.
    pub weak: PolicyTable,
    /// The backup: a LeRobot policy or an openpi server the user runs.
    pub strong: PolicyTable,
}

impl GateSettings {
    /// The controller's configuration.
    pub fn gate_config(&self) -> GateConfig {
        GateConfig {
            chunk: self.chunk,
            hold: self.hold,
            t_min_fraction: self.t_min_fraction,
            k_max_fraction: self.k_max_fraction,
            fault_policy: match self.fault_policy {
                FaultSetting::Infinite => FaultPolicy::TreatAsInfinite,
                FaultSetting::Halt => FaultPolicy::Halt,
            },
            ..GateConfig::for_horizon(self.horizon)
        }
    }
}

impl ServeConfig {
    /// Reads and checks `path`.
    pub fn load(path: &Path) -> Result<ServeConfig, ServeError> {
        let text = std::fs::read_to_string(path).map_err(|e| ServeError::Io {
            path: path.to_path_buf(),
            message: e.to_string(),
        })?;
        let base = path.parent().unwrap_or(Path::new(".")).to_path_buf();
        ServeConfig::parse(&text, path, base)
    }

    /// Parses and checks `text` (named `name` in errors); relative paths are
    /// read from `base`.
    pub fn parse(text: &str, name: &Path, base: PathBuf) -> Result<ServeConfig, ServeError> {
        let mut c: ServeConfig = toml::from_str(text).map_err(|e| ServeError::Config {
            file: name.to_path_buf(),
            message: e.to_string(),
        })?;
        c.base = base;
        c.check().map_err(|message| ServeError::Config {
            file: name.to_path_buf(),
            message,
        })?;
        Ok(c)
    }

    /// A path of the file, relative to its directory.
    pub fn path(&self, p: &str) -> PathBuf {
        let p = Path::new(p);
        if p.is_absolute() {
            p.to_path_buf()
        } else {
            self.base.join(p)
        }
    }

    fn check(&self) -> Result<(), String> {
        let s = &self.server;
        if s.host.is_empty() {
            return Err("server.host is empty".into());
        }
        if !(1024..=256 << 20).contains(&s.max_frame_bytes) {
            return Err(format!(
                "server.max_frame_bytes = {} is outside 1024..=268435456",
                s.max_frame_bytes
            ));
        }
        if !(1..=1024).contains(&s.max_connections) {
            return Err(format!(
                "server.max_connections = {} is outside 1..=1024",
                s.max_connections
            ));
        }
        if !(1..=64).contains(&s.max_batch) {
            return Err(format!(
                "server.max_batch = {} is outside 1..=64",
                s.max_batch
            ));
        }
        if !(s.idle_timeout_s.is_finite() && s.idle_timeout_s > 0.0) {
            return Err(format!(
                "server.idle_timeout_s = {} must be a positive number of seconds",
                s.idle_timeout_s
            ));
        }
        let g = &self.gate;
        if g.chunk == 0 || g.horizon < g.chunk {
            return Err(format!(
                "gate.horizon = {} and gate.chunk = {}: the horizon must hold at least one chunk",
                g.horizon, g.chunk
            ));
        }
        for (key, v) in [
            ("gate.probe_sha256", &g.probe_sha256),
            ("gate.thresholds_sha256", &g.thresholds_sha256),
        ] {
            if let Some(h) = v {
                if h.len() != 64 || !h.bytes().all(|b| b.is_ascii_hexdigit()) {
                    return Err(format!("{key} = {h:?} is not 64 hexadecimal digits"));
                }
            }
        }
        let p = &self.policies;
        match p.weak.backend {
            PolicyBackend::Lerobot => {}
            PolicyBackend::Openpi => {
                return Err(format!(
                    "policies.weak: backend \"openpi\" ({}): an openpi server returns no \
                     activations, and the gate reads the weak policy's; serve the weak policy \
                     as backend = \"lerobot\"",
                    p.weak.url
                ))
            }
            PolicyBackend::Embedded => {
                return Err(
                    "policies.weak: backend \"embedded\": aegis serve speaks openpi's LIBERO \
                     observations, which the embedded world's policies do not read; use \
                     backend = \"lerobot\""
                        .into(),
                )
            }
        }
        if p.strong.backend == PolicyBackend::Embedded {
            return Err(
                "policies.strong: backend \"embedded\": use \"lerobot\" or \"openpi\"".into(),
            );
        }
        for (role, t) in [("weak", &p.weak), ("strong", &p.strong)] {
            match t.backend {
                PolicyBackend::Lerobot if t.path.is_empty() => {
                    return Err(format!(
                        "policies.{role}.path is empty (a pretrained directory or hub id)"
                    ))
                }
                PolicyBackend::Openpi if !t.url.starts_with("ws://") => {
                    return Err(format!(
                        "policies.{role}.url = {:?} must start with ws://",
                        t.url
                    ))
                }
                _ => {}
            }
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const GOOD: &str = r#"
[gate]
probe = "probe.safetensors"
thresholds = "thresholds.json"
horizon = 280

[policies.weak]
backend = "lerobot"
path = "weak"

[policies.strong]
backend = "openpi"
url = "ws://127.0.0.1:8001"
"#;

    fn parse(text: &str) -> Result<ServeConfig, ServeError> {
        ServeConfig::parse(text, Path::new("serve.toml"), PathBuf::from("/cfg"))
    }

    #[test]
    fn defaults_bind_loopback_and_paths_are_the_files_own() {
        let c = parse(GOOD).unwrap();
        assert_eq!(c.server, ServerSettings::default());
        assert_eq!(c.server.host, "127.0.0.1");
        assert_eq!(
            c.path("probe.safetensors"),
            Path::new("/cfg/probe.safetensors")
        );
        assert_eq!(c.path("/abs/t.json"), Path::new("/abs/t.json"));
        let g = c.gate.gate_config();
        assert_eq!((g.horizon, g.chunk, g.hold), (280, 10, 3));
    }

    #[test]
    fn bad_values_are_named() {
        for (edit, want) in [
            (
                GOOD.replace("[gate]", "[server]\nmax_batch = 0\n[gate]"),
                "server.max_batch = 0",
            ),
            (
                GOOD.replace("horizon = 280", "horizon = 5"),
                "gate.horizon = 5",
            ),
            (
                GOOD.replace("backend = \"lerobot\"", "backend = \"openpi\""),
                "returns no activations",
            ),
            (
                GOOD.replace("ws://127", "http://127"),
                "must start with ws://",
            ),
            (
                GOOD.replace("horizon = 280", "horizon = 280\nprobe_sha256 = \"abc\""),
                "gate.probe_sha256",
            ),
            (GOOD.replace("horizon = 280", "horizn = 280"), "horizn"),
        ] {
            let e = parse(&edit).unwrap_err().to_string();
            assert!(e.contains(want) && e.contains("serve.toml"), "{e}");
        }
    }
}
