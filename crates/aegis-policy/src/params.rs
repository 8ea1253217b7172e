//! Parameters: created from keyed streams, saved and loaded as safetensors.
//!
//! candle's own initialisers draw from a thread-local generator, which would
//! make training depend on the process. Here every tensor is drawn from the
//! stream keyed by `(policy, parameter name)`, so a model's initial weights
//! depend only on its name and seed.

use std::collections::BTreeMap;

use aegis_streams::StreamKey;
use candle_core::{DType, Device, Tensor, Var};

use crate::PolicyError;

/// How a new parameter starts.
#[derive(Clone, Copy, Debug)]
pub enum Init {
    /// Uniform in `±1/√fan_in` (PyTorch's default for linear layers).
    Uniform {
        /// Inputs per output.
        fan_in: usize,
    },
    /// A constant.
    Const(f32),
    /// Normal with this standard deviation.
    Normal(f32),
}

/// A named set of trainable tensors.
pub struct Store {
    key: StreamKey,
    vars: BTreeMap<String, Var>,
    loaded: bool,
}

impl Store {
    /// An empty store whose new parameters draw from streams under `key`.
    pub fn new(key: StreamKey) -> Store {
        Store {
            key,
            vars: BTreeMap::new(),
            loaded: false,
        }
    }

    /// A store holding the tensors of a safetensors file; every parameter a
    /// model asks for must be there with the right shape.
    pub fn from_safetensors(bytes: &[u8]) -> Result<Store, PolicyError> {
        let tensors = candle_core::safetensors::load_buffer(bytes, &Device::Cpu)?;
        let mut vars = BTreeMap::new();
        for (name, t) in tensors {
            if t.dtype() != DType::F32 {
                return Err(PolicyError::Format(format!(
                    "tensor {name} is {:?}; policy weights are f32",
                    t.dtype()
                )));
            }
            vars.insert(name, Var::from_tensor(&t)?);
        }
        Ok(Store {
            key: StreamKey::new("loaded"),
            vars,
            loaded: true,
        })
    }

    /// The parameter `name` of `shape`: the stored one, or a new one drawn by `init`.
    pub fn get(&mut self, name: &str, shape: &[usize], init: Init) -> Result<Tensor, PolicyError> {
        if let Some(v) = self.vars.get(name) {
            if v.dims() != shape {
                return Err(PolicyError::Format(format!(
                    "tensor {name} has shape {:?}, the model expects {shape:?}",
                    v.dims()
                )));
            }
            return Ok(v.as_tensor().clone());
        }
        if self.loaded {
            return Err(PolicyError::Format(format!(
                "tensor {name} (shape {shape:?}) is missing from the weights file"
            )));
        }
        let n: usize = shape.iter().product();
        let mut s = self.key.clone().with_str(name).stream();
        let values: Vec<f32> = match init {
            Init::Uniform { fan_in } => {
                let bound = 1.0 / (fan_in as f64).sqrt();
                (0..n)
                    .map(|_| (bound * (2.0 * s.next_open01() - 1.0)) as f32)
                    .collect()
            }
            Init::Const(c) => vec![c; n],
            Init::Normal(sd) => (0..n).map(|_| sd * s.next_normal() as f32).collect(),
        };
        let var = Var::from_tensor(&Tensor::from_vec(values, shape, &Device::Cpu)?)?;
        let t = var.as_tensor().clone();
        self.vars.insert(name.to_string(), var);
        Ok(t)
    }

    /// Every trainable tensor, in name order.
    pub fn vars(&self) -> Vec<Var> {
        self.vars.values().cloned().collect()
    }

    /// Number of scalars.
    pub fn count(&self) -> usize {
        self.vars.values().map(|v| v.elem_count()).sum()
    }

    /// Serialises every tensor as safetensors.
    pub fn to_safetensors(&self) -> Result<Vec<u8>, PolicyError> {
        let tensors: Vec<(String, Tensor)> = self
            .vars
            .iter()
            .map(|(k, v)| (k.clone(), v.as_tensor().clone()))
            .collect();
        safetensors::serialize(tensors, None)
            .map_err(|e| PolicyError::Format(format!("serialising weights: {e}")))
    }
}

/// A linear layer `y = x Wᵀ + b` whose parameters are `{name}.weight` and `{name}.bias`.
pub fn linear(
    store: &mut Store,
    name: &str,
    inputs: usize,
    outputs: usize,
) -> Result<candle_nn::Linear, PolicyError> {
    let init = Init::Uniform { fan_in: inputs };
    let w = store.get(&format!("{name}.weight"), &[outputs, inputs], init)?;
    let b = store.get(&format!("{name}.bias"), &[outputs], init)?;
    Ok(candle_nn::Linear::new(w, Some(b)))
}

/// A layer norm whose parameters are `{name}.weight` and `{name}.bias`.
pub fn layer_norm(
    store: &mut Store,
    name: &str,
    width: usize,
) -> Result<candle_nn::LayerNorm, PolicyError> {
    let w = store.get(&format!("{name}.weight"), &[width], Init::Const(1.0))?;
    let b = store.get(&format!("{name}.bias"), &[width], Init::Const(0.0))?;
    Ok(candle_nn::LayerNorm::new(w, b, 1e-5))
}

/// How a forward pass forms the matrix products of its linear layers.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Products {
    /// candle's own: a batch folds into the rows of one product. Fast for
    /// training, but the product's shape picks gemm's kernel (a single row
    /// takes a matrix-vector kernel, up to 256 outputs a horizontal one, more
    /// the tiled one), so a row's bits depend on how many rows share it.
    Folded,
    /// One product per batch item, each of the shape that item has at batch
    /// 1, so an item's output bits never depend on its batch: lockstep
    /// batching of episodes stays bit-identical to running them one by one.
    PerItem,
}

/// `y = x Wᵀ + b` over the last dimension of `x` (`B × k` or `B × m × k`),
/// with its products formed as `products` says.
pub fn apply(
    layer: &candle_nn::Linear,
    x: &Tensor,
    products: Products,
) -> Result<Tensor, candle_core::Error> {
    linear_then(layer, x, products, false)
}

/// `GELU(x Wᵀ + b)` (tanh form), as [`apply`] forms the product. Training
/// (`Folded`) takes candle's ops, which record the gradient; inference
/// (`PerItem`) adds the bias and takes the GELU of [`crate::gelu`] in one
/// pass over the product, with the same bits as candle's `broadcast_add`
/// and `gelu` one after the other.
pub fn apply_gelu(
    layer: &candle_nn::Linear,
    x: &Tensor,
    products: Products,
) -> Result<Tensor, candle_core::Error> {
    linear_then(layer, x, products, true)
}

fn linear_then(
    layer: &candle_nn::Linear,
    x: &Tensor,
    products: Products,
    gelu: bool,
) -> Result<Tensor, candle_core::Error> {
    use candle_nn::Module;
    if products == Products::Folded {
        let y = layer.forward(x)?;
        return if gelu { y.gelu() } else { Ok(y) };
    }
    let y = product(layer.weight(), x)?;
    // The product is a fresh tensor of its own, so the bias (and the GELU)
    // go into its storage in place, as one pass: candle's `broadcast_add`
    // and `gelu` would each allocate an output and make one more pass (the
    // add element by element through a closure).
    match layer.bias() {
        Some(bias) => {
            y.inplace_op2(bias, &BiasThen { gelu })?;
            Ok(y)
        }
        None if gelu => crate::gelu::gelu(&y),
        None => Ok(y),
    }
}

/// `x Wᵀ` for `x` of `B × k` or `B × m × k`, with per-item products.
fn product(w: &Tensor, x: &Tensor) -> Result<Tensor, candle_core::Error> {
    let dims = x.dims().to_vec();
    let (b, k) = (dims[0], dims[dims.len() - 1]);
    let m = x.elem_count() / (b * k).max(1);
    let n = w.dim(0)?;
    let mut out = dims;
    let last = out.len() - 1;
    out[last] = n;
    if tiled_alone(m, n, k) {
        // Already gemm's tiled kernel with one pass over k for one item:
        // every output is the same chain of multiply-adds over k wherever its
        // row sits, so the batch may share one product, of all `B·m` rows,
        // as candle_nn's `Linear` forms it.
        return x
            .contiguous()?
            .reshape((b * m, k))?
            .matmul(&w.t()?)?
            .reshape(out);
    }
    // candle runs a broadcast weight against a batch of items laid out back to
    // back as one product of `B·m` rows. One spare row per item breaks that
    // layout (an item's stride is no longer `m·k`), and candle then runs one
    // product of `m` rows per item: the product batch 1 runs.
    let spare = Tensor::zeros((b, 1, k), x.dtype(), x.device())?;
    let spaced = Tensor::cat(&[&x.reshape((b, m, k))?, &spare], 1)?.narrow(1, 0, m)?;
    spaced.matmul(&w.broadcast_left(b)?.t()?)?.reshape(out)
}

/// Adds a bias along the last dimension of a product, in place, then takes
/// the GELU if asked: every element gets `y + b` (one IEEE add, as candle's
/// `broadcast_add`) and then the lanes' GELU, which is candle's `gelu`
/// bit for bit (tests/gelu.rs).
struct BiasThen {
    gelu: bool,
}

impl candle_core::InplaceOp2 for BiasThen {
    fn name(&self) -> &'static str {
        "aegis-bias"
    }

    fn cpu_fwd(
        &self,
        storage: &mut candle_core::CpuStorage,
        layout: &candle_core::Layout,
        bias: &candle_core::CpuStorage,
        bias_layout: &candle_core::Layout,
    ) -> Result<(), candle_core::Error> {
        let (candle_core::CpuStorage::F32(y), Some((y_start, y_end))) =
            (storage, layout.contiguous_offsets())
        else {
            return Err(candle_core::Error::Msg(
                "bias: the product is not a contiguous f32 tensor".into(),
            ));
        };
        let y = &mut y[y_start..y_end];
        let (candle_core::CpuStorage::F32(bias), Some((start, end))) =
            (bias, bias_layout.contiguous_offsets())
        else {
            return Err(candle_core::Error::Msg(
                "bias: not a contiguous f32 vector".into(),
            ));
        };
        let bias = &bias[start..end];
        let width = layout.dims().last().copied().unwrap_or(0);
        if bias.len() != width || width == 0 {
            return Err(candle_core::Error::Msg(format!(
                "bias: {} values for rows of {width}",
                bias.len()
            )));
        }
        for row in y.chunks_exact_mut(width) {
            for (v, b) in row.iter_mut().zip(bias) {
                *v += *b;
            }
        }
        if self.gelu {
            crate::gelu::gelu_in_place(y);
        }
        Ok(())
    }
}

/// Whether gemm (0.19, candle's CPU matrix product) runs an `m × k` by
/// `k × n` product of a linear layer with its tiled kernel and a single
/// block over `k`, whatever rows are added. Its dispatch, by shape: a
/// horizontal kernel while `m·n ≤ 256`, a vector kernel for `k ≤ 2` or a
/// single row or column, otherwise the tiled kernel, whose depth block is
/// all of `k` up to 512. Only the tiled kernel with one depth block computes
/// a row's outputs the same way at any row count; every other shape runs
/// once per item. tests/batch_invariance.rs checks the outcome bit for bit.
fn tiled_alone(m: usize, n: usize, k: usize) -> bool {
    m >= 2 && n >= 2 && k > 2 && m * n > 256 && k <= 512
}
