//! Probe files: weights as safetensors, everything else in a JSON sidecar.
//!
//! `probe.safetensors` holds F32 tensors named as PyTorch would (`fc1.weight`
//! `[hidden, d]`, `fc1.bias`, `fc2.weight` `[1, hidden]`, `fc2.bias` `[1]`, or
//! `linear.weight` `[1, d]`, `linear.bias` `[1]`; plus `normaliser.mean` and
//! `normaliser.std` `[d]` when standardised). `probe.json` beside it holds the
//! format version, kind, d, hidden width, tap name, pooling mode and normaliser
//! kind. A probe trained in PyTorch can be exported with
//! `safetensors.torch.save_file` and a hand-written sidecar.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use safetensors::tensor::{Dtype, SafeTensors, TensorView};
use serde::{Deserialize, Serialize};

use super::{Normaliser, Probe, ProbeMeta, ProbeParams};
use crate::error::{GateError, Result};
use crate::pooling::PoolingMode;
use aegis_fs::write_atomic;

/// The sidecar's `format` value.
pub const PROBE_FORMAT: &str = "aegis-probe";
/// The sidecar version this build reads and writes.
pub const PROBE_VERSION: u32 = 1;

#[derive(Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
struct Sidecar {
    format: String,
    version: u32,
    kind: String,
    d: usize,
    #[serde(default)]
    hidden: usize,
    #[serde(default = "relu")]
    hidden_activation: String,
    #[serde(default = "sigmoid")]
    output: String,
    tap: String,
    pooling: PoolingMode,
    normaliser: String,
    weights: String,
    #[serde(default, skip_serializing_if = "serde_json::Map::is_empty")]
    extra: serde_json::Map<String, serde_json::Value>,
}

fn relu() -> String {
    "relu".into()
}
fn sigmoid() -> String {
    "sigmoid".into()
}

impl Probe {
    /// Writes `path` (safetensors) and its sidecar `path` with extension `.json`,
    /// each atomically (temporary file, then rename).
    pub fn save(&self, path: impl AsRef<Path>) -> Result<()> {
        let path = path.as_ref();
        if path.extension().is_some_and(|e| e == "json") {
            return Err(file_error(
                path,
                "give the weights path (e.g. probe.safetensors); the .json sidecar is written beside it".into(),
            ));
        }
        let mut tensors: BTreeMap<&str, (Vec<usize>, Vec<u8>)> = BTreeMap::new();
        let d = self.dim();
        let mut put = |name: &'static str, shape: Vec<usize>, values: &[f32]| {
            let bytes = values.iter().flat_map(|v| v.to_le_bytes()).collect();
            tensors.insert(name, (shape, bytes));
        };
        match self.params() {
            ProbeParams::Mlp {
                fc1_weight,
                fc1_bias,
                fc2_weight,
                fc2_bias,
            } => {
                let h = fc1_bias.len();
                put("fc1.weight", vec![h, d], fc1_weight);
                put("fc1.bias", vec![h], fc1_bias);
                put("fc2.weight", vec![1, h], fc2_weight);
                put("fc2.bias", vec![1], std::slice::from_ref(fc2_bias));
            }
            ProbeParams::Linear { weight, bias } => {
                put("linear.weight", vec![1, d], weight);
                put("linear.bias", vec![1], std::slice::from_ref(bias));
            }
        }
        if let Some(n) = self.normaliser() {
            put("normaliser.mean", vec![d], &n.mean);
            put("normaliser.std", vec![d], &n.std);
        }
        let views: Vec<(&str, TensorView<'_>)> = tensors
            .iter()
            .map(|(name, (shape, bytes))| {
                let view = TensorView::new(Dtype::F32, shape.clone(), bytes)
                    .expect("sizes agree by construction");
                (*name, view)
            })
            .collect();
        let bytes =
            safetensors::serialize(views, None).map_err(|e| file_error(path, e.to_string()))?;
        let weights = path
            .file_name()
            .ok_or_else(|| file_error(path, "not a file name".into()))?
            .to_string_lossy()
            .into_owned();
        let sidecar = Sidecar {
            format: PROBE_FORMAT.into(),
            version: PROBE_VERSION,
            kind: self.params().kind().into(),
            d,
            hidden: self.params().hidden(),
            hidden_activation: relu(),
            output: sigmoid(),
            tap: self.meta().tap.clone(),
            pooling: self.meta().pooling,
            normaliser: if self.normaliser().is_some() {
                "standardize"
            } else {
                "none"
            }
            .into(),
            weights,
            extra: self.meta().extra.clone(),
        };
        let json = serde_json::to_vec_pretty(&sidecar).expect("sidecar serialises");
        write_atomic(path, &bytes)?;
        Ok(write_atomic(&sidecar_path(path), &json)?)
    }

    /// Reads a probe from its safetensors file or its JSON sidecar (either path).
    /// Every shape, dtype and weight is checked: a wrong `d`, a missing or extra
    /// tensor, or a NaN weight is an error naming the file, never a panic later.
    pub fn load(path: impl AsRef<Path>) -> Result<Probe> {
        let path = path.as_ref();
        let json_path = if path.extension().is_some_and(|e| e == "json") {
            path.to_path_buf()
        } else {
            sidecar_path(path)
        };
        let text = std::fs::read(&json_path).map_err(|io| GateError::Io {
            path: json_path.clone(),
            io,
        })?;
        let sidecar = parse_sidecar(&json_path, &text)?;
        let weights_path = json_path.with_file_name(&sidecar.weights);
        let bytes = std::fs::read(&weights_path).map_err(|io| GateError::Io {
            path: weights_path.clone(),
            io,
        })?;
        build(&json_path, sidecar, &weights_path, &bytes)
    }

    /// A probe from its sidecar's JSON and its safetensors bytes, checked as
    /// [`Probe::load`] checks files (the sidecar's `weights` name is not
    /// followed); errors name `<sidecar>` and `<weights>`.
    pub fn from_bytes(sidecar_json: &[u8], weights: &[u8]) -> Result<Probe> {
        let (json_path, weights_path) = (Path::new("<sidecar>"), Path::new("<weights>"));
        let sidecar = parse_sidecar(json_path, sidecar_json)?;
        build(json_path, sidecar, weights_path, weights)
    }
}

/// Reads a sidecar and checks its format, version and activations.
fn parse_sidecar(json_path: &Path, text: &[u8]) -> Result<Sidecar> {
    let sidecar: Sidecar = serde_json::from_slice(text)
        .map_err(|e| file_error(json_path, format!("bad sidecar: {e}")))?;
    if sidecar.format != PROBE_FORMAT {
        return Err(file_error(
            json_path,
            format!("format is {:?}, expected {PROBE_FORMAT:?}", sidecar.format),
        ));
    }
    if sidecar.version != PROBE_VERSION {
        return Err(file_error(
            json_path,
            format!(
                "version {} is not supported (this build reads {PROBE_VERSION})",
                sidecar.version
            ),
        ));
    }
    if sidecar.hidden_activation != "relu" || sidecar.output != "sigmoid" {
        return Err(file_error(
            json_path,
            format!(
                "activations {:?}/{:?} are not supported (relu/sigmoid)",
                sidecar.hidden_activation, sidecar.output
            ),
        ));
    }
    Ok(sidecar)
}

/// Checks every tensor of `bytes` against the sidecar and builds the probe.
fn build(json_path: &Path, sidecar: Sidecar, weights_path: &Path, bytes: &[u8]) -> Result<Probe> {
    let st = SafeTensors::deserialize(bytes)
        .map_err(|e| file_error(weights_path, format!("not a safetensors file: {e}")))?;
    let reader = Reader {
        path: weights_path,
        st: &st,
    };
    let d = sidecar.d;
    let h = sidecar.hidden;
    let mut expected: Vec<&str> = Vec::new();
    let params = match sidecar.kind.as_str() {
        "mlp" => {
            expected.extend(["fc1.weight", "fc1.bias", "fc2.weight", "fc2.bias"]);
            ProbeParams::Mlp {
                fc1_weight: reader.get("fc1.weight", &[h, d])?,
                fc1_bias: reader.get("fc1.bias", &[h])?,
                fc2_weight: reader.get("fc2.weight", &[1, h])?,
                fc2_bias: reader.get("fc2.bias", &[1])?[0],
            }
        }
        "linear" => {
            expected.extend(["linear.weight", "linear.bias"]);
            ProbeParams::Linear {
                weight: reader.get("linear.weight", &[1, d])?,
                bias: reader.get("linear.bias", &[1])?[0],
            }
        }
        other => {
            return Err(file_error(
                json_path,
                format!("kind {other:?} is not a probe kind (mlp, linear)"),
            ))
        }
    };
    let normaliser = match sidecar.normaliser.as_str() {
        "standardize" => {
            expected.extend(["normaliser.mean", "normaliser.std"]);
            Some(Normaliser {
                mean: reader.get("normaliser.mean", &[d])?,
                std: reader.get("normaliser.std", &[d])?,
            })
        }
        "none" => None,
        other => {
            return Err(file_error(
                json_path,
                format!("normaliser {other:?} is not known (standardize, none)"),
            ))
        }
    };
    if let Some(extra) = st.names().into_iter().find(|n| !expected.contains(n)) {
        return Err(file_error(
            weights_path,
            format!("unexpected tensor {extra:?} for a {} probe", sidecar.kind),
        ));
    }
    let meta = ProbeMeta {
        tap: sidecar.tap,
        pooling: sidecar.pooling,
        extra: sidecar.extra,
    };
    Probe::new(d, params, normaliser, meta).map_err(|e| file_error(weights_path, e.to_string()))
}

struct Reader<'a, 'data> {
    path: &'a Path,
    st: &'a SafeTensors<'data>,
}

impl Reader<'_, '_> {
    fn get(&self, name: &str, shape: &[usize]) -> Result<Vec<f32>> {
        let view = self
            .st
            .tensor(name)
            .map_err(|_| file_error(self.path, format!("missing tensor {name:?}")))?;
        if view.dtype() != Dtype::F32 {
            return Err(file_error(
                self.path,
                format!("tensor {name:?} has dtype {:?}, expected F32", view.dtype()),
            ));
        }
        if view.shape() != shape {
            return Err(file_error(
                self.path,
                format!(
                    "tensor {name:?} has shape {:?}, the sidecar implies {shape:?}",
                    view.shape()
                ),
            ));
        }
        let values: Vec<f32> = view
            .data()
            .chunks_exact(4)
            .map(|b| f32::from_le_bytes([b[0], b[1], b[2], b[3]]))
            .collect();
        if let Some((i, v)) = values.iter().enumerate().find(|(_, v)| !v.is_finite()) {
            return Err(file_error(
                self.path,
                format!("tensor {name:?} holds non-finite value {v} at flat index {i}"),
            ));
        }
        Ok(values)
    }
}

/// The sidecar of a weights file: same name, extension `.json`.
pub fn sidecar_path(weights: &Path) -> PathBuf {
    weights.with_extension("json")
}

fn file_error(path: &Path, reason: String) -> GateError {
    GateError::ProbeFile {
        path: path.to_path_buf(),
        reason,
    }
}
