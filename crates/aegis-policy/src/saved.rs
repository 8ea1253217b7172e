//! Trained policies on disk: `model.safetensors` beside `config.json`,
//! `{"family": "flow" | "regress", "config": {…}}`. Nothing is ever loaded
//! with pickle.

use std::path::Path;

use serde_json::{json, Value};

use crate::flow::{FlowConfig, FlowPolicy};
use crate::recipes::Network;
use crate::regress::{RegressConfig, RegressPolicy};
use crate::{Policy, PolicyError};

/// The weights file's name inside a policy directory.
pub const WEIGHTS: &str = "model.safetensors";
/// The config file's name inside a policy directory.
pub const CONFIG: &str = "config.json";

/// The config file's text for a trained network.
pub fn config_json(network: &Network) -> String {
    let v = match network {
        Network::Flow(c) => json!({"family": "flow", "config": c}),
        Network::Regress(c) => json!({"family": "regress", "config": c}),
    };
    let mut text = serde_json::to_string_pretty(&v).expect("configs serialise");
    text.push('\n');
    text
}

/// A policy from its weights and config text; `origin` names them in errors.
pub fn from_bytes(
    weights: &[u8],
    config: &str,
    origin: &str,
) -> Result<Box<dyn Policy + Send>, PolicyError> {
    let fail = |m: String| PolicyError::Format(format!("{origin}: {m}"));
    let v: Value = serde_json::from_str(config).map_err(|e| fail(format!("{CONFIG}: {e}")))?;
    let inner = v["config"].to_string();
    let with_origin = |e: PolicyError| fail(e.to_string());
    match v["family"].as_str() {
        Some("flow") => {
            serde_json::from_str::<FlowConfig>(&inner)
                .map_err(|e| fail(format!("{CONFIG}: {e}")))?;
            Ok(Box::new(
                FlowPolicy::load(weights, &inner).map_err(with_origin)?,
            ))
        }
        Some("regress") => {
            serde_json::from_str::<RegressConfig>(&inner)
                .map_err(|e| fail(format!("{CONFIG}: {e}")))?;
            Ok(Box::new(
                RegressPolicy::load(weights, &inner).map_err(with_origin)?,
            ))
        }
        other => Err(fail(format!(
            "{CONFIG}: \"family\" is {other:?}; expected \"flow\" or \"regress\""
        ))),
    }
}

/// A policy from a directory holding `model.safetensors` and `config.json`.
pub fn load(dir: &Path) -> Result<Box<dyn Policy + Send>, PolicyError> {
    let read = |name: &str| {
        let path = dir.join(name);
        std::fs::read(&path).map_err(|io| PolicyError::Io {
            path: path.display().to_string(),
            io,
        })
    };
    let weights = read(WEIGHTS)?;
    let config = String::from_utf8(read(CONFIG)?)
        .map_err(|_| PolicyError::Format(format!("{}: not UTF-8", dir.join(CONFIG).display())))?;
    from_bytes(&weights, &config, &dir.display().to_string())
}
