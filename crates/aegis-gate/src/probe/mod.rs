//! The failure probe `g(h_c)`: an MLP `[d → hidden → 1]` (ReLU, sigmoid output)
//! or a linear (logistic-regression) probe, behind one type.
//!
//! A [`Probe`] is built from [`ProbeParams`], an optional [`Normaliser`] and its
//! [`ProbeMeta`]; construction checks every shape and every weight, so scoring
//! can only fail on a wrongly sized input. Scoring is allocation-free and takes
//! `&self`, so one probe can be shared by every episode thread.

mod io;
pub(crate) mod kernel;

pub use kernel::Isa;

use kernel::{Fold, Packed, Supported};
use serde::{Deserialize, Serialize};

use crate::error::{GateError, Result};
use crate::pooling::PoolingMode;

/// Trainable parameters in PyTorch's layout (`Linear.weight` is `[out × in]`).
#[derive(Clone, Debug, PartialEq)]
pub enum ProbeParams {
    /// `[d → hidden → 1]` with ReLU between the layers.
    Mlp {
        /// `[hidden × d]`, row-major.
        fc1_weight: Vec<f32>,
        /// `[hidden]`.
        fc1_bias: Vec<f32>,
        /// `[hidden]` (the single output row).
        fc2_weight: Vec<f32>,
        /// The output bias.
        fc2_bias: f32,
    },
    /// Logistic regression `sigmoid(w·z + b)`.
    Linear {
        /// `[d]`.
        weight: Vec<f32>,
        /// The bias.
        bias: f32,
    },
}

impl ProbeParams {
    /// `"mlp"` or `"linear"`, as written in the sidecar.
    pub fn kind(&self) -> &'static str {
        match self {
            ProbeParams::Mlp { .. } => "mlp",
            ProbeParams::Linear { .. } => "linear",
        }
    }

    /// Hidden width (0 for the linear probe).
    pub fn hidden(&self) -> usize {
        match self {
            ProbeParams::Mlp { fc1_bias, .. } => fc1_bias.len(),
            ProbeParams::Linear { .. } => 0,
        }
    }
}

/// Feature standardisation `z = (x − mean) / std`, stored with the weights.
#[derive(Clone, Debug, PartialEq)]
pub struct Normaliser {
    /// Per-dimension mean, `[d]`.
    pub mean: Vec<f32>,
    /// Per-dimension standard deviation, `[d]`, every entry finite and > 0.
    pub std: Vec<f32>,
}

/// What the probe reads and how its training features were pooled.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct ProbeMeta {
    /// The tapped layer, e.g. `model.vlm_with_expert.lm_expert.layers.15.self_attn.o_proj`.
    pub tap: String,
    /// How the tap's captures were pooled into `h_c`; the runtime pooler must match.
    pub pooling: PoolingMode,
    /// Free-form provenance (training split, epochs, validation AUROC, …).
    #[serde(default, skip_serializing_if = "serde_json::Map::is_empty")]
    pub extra: serde_json::Map<String, serde_json::Value>,
}

/// A validated probe, ready to score pooled features.
///
/// ```
/// use aegis_gate::{Probe, ProbeParams, ProbeMeta, PoolingMode};
///
/// let d = 4;
/// let params = ProbeParams::Linear { weight: vec![1.0, -1.0, 0.5, 0.0], bias: 0.0 };
/// let meta = ProbeMeta { tap: "expert.layers.1.self_attn.o_proj".into(),
///                        pooling: PoolingMode::default(), extra: Default::default() };
/// let probe = Probe::new(d, params, None, meta)?;
/// let s = probe.score(&[1.0, 0.0, 0.0, 0.0])?;
/// assert!((s - 1.0 / (1.0 + (-1.0f32).exp())).abs() < 1e-6);
/// # Ok::<(), aegis_gate::GateError>(())
/// ```
#[derive(Clone, Debug)]
pub struct Probe {
    d: usize,
    params: ProbeParams,
    normaliser: Option<Normaliser>,
    meta: ProbeMeta,
    packed: Packed,
    isa: Supported,
}

impl Probe {
    /// Checks shapes and finiteness, then packs the weights for the kernel.
    pub fn new(
        d: usize,
        params: ProbeParams,
        normaliser: Option<Normaliser>,
        meta: ProbeMeta,
    ) -> Result<Probe> {
        Probe::with_isa(d, params, normaliser, meta, Isa::detect())
    }

    /// As [`Probe::new`] but on a chosen instruction set (tests use this to check
    /// that every path gives identical scores).
    pub fn with_isa(
        d: usize,
        params: ProbeParams,
        normaliser: Option<Normaliser>,
        meta: ProbeMeta,
        isa: Isa,
    ) -> Result<Probe> {
        if d == 0 {
            return Err(crate::error::invalid(
                "d",
                d,
                "the feature dimension must be at least 1",
            ));
        }
        let Some(isa) = Supported::check(isa) else {
            return Err(crate::error::invalid(
                "isa",
                format!("{isa:?}"),
                "not supported by this CPU",
            ));
        };
        match &params {
            ProbeParams::Mlp {
                fc1_weight,
                fc1_bias,
                fc2_weight,
                fc2_bias,
            } => {
                let hidden = fc1_bias.len();
                if hidden == 0 {
                    return Err(crate::error::invalid(
                        "hidden",
                        0,
                        "the MLP needs at least one hidden unit",
                    ));
                }
                check("fc1.weight", fc1_weight, hidden * d)?;
                check("fc1.bias", fc1_bias, hidden)?;
                check("fc2.weight", fc2_weight, hidden)?;
                check("fc2.bias", std::slice::from_ref(fc2_bias), 1)?;
            }
            ProbeParams::Linear { weight, bias } => {
                check("linear.weight", weight, d)?;
                check("linear.bias", std::slice::from_ref(bias), 1)?;
            }
        }
        let fold = match &normaliser {
            Some(n) => {
                check("normaliser.mean", &n.mean, d)?;
                check("normaliser.std", &n.std, d)?;
                if let Some((i, s)) = n.std.iter().enumerate().find(|(_, s)| **s <= 0.0) {
                    return Err(GateError::InvalidConfig {
                        field: "normaliser.std",
                        value: s.to_string(),
                        reason: format!("dimension {i}: a standard deviation must be > 0"),
                    });
                }
                Fold {
                    mean: n.mean.clone(),
                    inv_std: n.std.iter().map(|s| 1.0 / s).collect(),
                }
            }
            None => Fold {
                mean: vec![0.0; d],
                inv_std: vec![1.0; d],
            },
        };
        let packed = match &params {
            ProbeParams::Mlp {
                fc1_weight,
                fc1_bias,
                fc2_weight,
                fc2_bias,
            } => Packed::mlp(
                isa.isa(),
                d,
                fc1_weight,
                fc1_bias,
                fc2_weight,
                *fc2_bias,
                &fold,
            ),
            ProbeParams::Linear { weight, bias } => Packed::linear(weight, *bias, &fold),
        };
        if !packed.is_finite() {
            return Err(GateError::InvalidConfig {
                field: "normaliser.std",
                value: "too small".into(),
                reason: "folding the standardisation into the weights overflowed f32; \
                         a standard deviation is (nearly) zero"
                    .into(),
            });
        }
        Ok(Probe {
            d,
            params,
            normaliser,
            meta,
            packed,
            isa,
        })
    }

    /// Feature dimension `d`.
    pub fn dim(&self) -> usize {
        self.d
    }

    /// The trainable parameters as given.
    pub fn params(&self) -> &ProbeParams {
        &self.params
    }

    /// The feature standardisation, if any.
    pub fn normaliser(&self) -> Option<&Normaliser> {
        self.normaliser.as_ref()
    }

    /// Tap name, pooling mode and provenance.
    pub fn meta(&self) -> &ProbeMeta {
        &self.meta
    }

    /// The instruction set the forward pass runs on.
    pub fn isa(&self) -> Isa {
        self.isa.isa()
    }

    /// The pre-sigmoid logit for one pooled feature. A non-finite input gives
    /// NaN (so the gate sees a fault), never a silently clipped score.
    pub fn logit(&self, x: &[f32]) -> Result<f32> {
        if x.len() != self.d {
            return Err(GateError::DimensionMismatch {
                what: "pooled feature".into(),
                expected: self.d,
                got: x.len(),
            });
        }
        let logit = self.packed.logit(self.isa, x);
        Ok(if logit.is_finite() { logit } else { f32::NAN })
    }

    /// The failure score `g(h_c) ∈ [0, 1]` for one pooled feature (NaN on a
    /// non-finite input).
    pub fn score(&self, x: &[f32]) -> Result<f32> {
        self.logit(x).map(sigmoid)
    }

    /// Scores for a row-major batch `[n × d]`, written into `out` (`[n]`). Each
    /// row goes through the same kernel as [`Probe::score`], so offline and
    /// runtime scores are bit-identical.
    pub fn score_batch_into(&self, rows: &[f32], out: &mut [f32]) -> Result<()> {
        if !rows.len().is_multiple_of(self.d) {
            return Err(GateError::DimensionMismatch {
                what: "batch (length not a multiple of d)".into(),
                expected: self.d,
                got: rows.len() % self.d,
            });
        }
        let n = rows.len() / self.d;
        if out.len() != n {
            return Err(GateError::DimensionMismatch {
                what: "batch output".into(),
                expected: n,
                got: out.len(),
            });
        }
        for (row, slot) in rows.chunks_exact(self.d).zip(out.iter_mut()) {
            *slot = self.score(row)?;
        }
        Ok(())
    }

    /// Scores for a row-major batch `[n × d]`.
    pub fn score_batch(&self, rows: &[f32]) -> Result<Vec<f32>> {
        let mut out = vec![0.0; rows.len() / self.d.max(1)];
        self.score_batch_into(rows, &mut out)?;
        Ok(out)
    }
}

/// The logistic function, in the branch that cannot overflow.
pub fn sigmoid(z: f32) -> f32 {
    if z >= 0.0 {
        1.0 / (1.0 + (-z).exp())
    } else {
        let e = z.exp();
        e / (1.0 + e)
    }
}

fn check(name: &str, values: &[f32], expected: usize) -> Result<()> {
    if values.len() != expected {
        return Err(GateError::DimensionMismatch {
            what: format!("tensor {name}"),
            expected,
            got: values.len(),
        });
    }
    if let Some((index, value)) = values.iter().enumerate().find(|(_, v)| !v.is_finite()) {
        return Err(GateError::NonFiniteWeight {
            tensor: name.to_string(),
            index,
            value: *value,
        });
    }
    Ok(())
}

#[cfg(test)]
mod tests;
