//! Parameters: created from keyed streams, saved and loaded as safetensors.
//!
//! candle's own initialisers draw from a thread-local generator, which would
//! make training depend on the process. Here every tensor is drawn from the
//! stream keyed by `(policy, parameter name)`, so a model's initial weights
//! depend only on its name and seed.

use std::collections::BTreeMap;

use aegis_streams::StreamKey;
use candle_core::{CpuStorage, DType, Device, Layout, Shape, Tensor, Var};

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
/// pass over the product's own buffer, with the same bits as candle's
/// `broadcast_add` and `gelu` one after the other.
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
    let x = x.contiguous()?;
    let op = Dense { gelu };
    match layer.bias() {
        Some(bias) => x.apply_op3_no_bwd(layer.weight(), bias, &op),
        None => x.apply_op2_no_bwd(layer.weight(), &op),
    }
}

/// A linear layer's inference, `x Wᵀ + b` and then the GELU if asked, as one
/// op over its own output: the products per item (or one for the batch,
/// where [`tiled_alone`] allows), the bias added in place, the lanes' GELU
/// over the same buffer.
///
/// It calls gemm, candle's CPU matrix product, directly and with the
/// arguments candle passes for these layouts: the products keep their bits,
/// and the batch needs no spare row to keep candle from folding it, nor an
/// output zeroed before gemm writes all of it. Every element then gets
/// `y + b` (one IEEE add, as candle's `broadcast_add`) and the lanes' GELU,
/// which is candle's `gelu` bit for bit (tests/gelu.rs).
struct Dense {
    gelu: bool,
}

impl Dense {
    fn forward(
        &self,
        x: (&CpuStorage, &Layout),
        w: (&CpuStorage, &Layout),
        bias: Option<(&CpuStorage, &Layout)>,
    ) -> Result<(CpuStorage, Shape), candle_core::Error> {
        let dims = x.1.dims();
        let (n, k) = match w.1.dims() {
            [n, k] => (*n, *k),
            other => return Err(msg(format!("dense: a weight of shape {other:?}"))),
        };
        let (b, m) = match dims {
            [b, middle @ .., _] => (*b, middle.iter().product::<usize>()),
            _ => return Err(msg(format!("dense: an input of shape {dims:?}"))),
        };
        if dims.last() != Some(&k) {
            return Err(msg(format!(
                "dense: an input of shape {dims:?} for a weight of {n} × {k}"
            )));
        }
        let weights = Weights {
            w: f32_slice(w, "the weight")?,
            wt: None,
            bias: bias.map(|b| f32_slice(b, "the bias")).transpose()?,
            n,
            k,
        };
        let y = dense(f32_slice(x, "the input")?, b, m, &weights, self.gelu)?;
        let mut out = dims.to_vec();
        *out.last_mut().expect("at least two dimensions") = n;
        Ok((CpuStorage::F32(y), Shape::from(out)))
    }
}

/// A linear layer's parameters as slices: `w` is `n × k` (outputs by
/// inputs, row-major), `bias` has `n` values.
pub(crate) struct Weights<'a> {
    pub(crate) w: &'a [f32],
    /// The same weight transposed (`k × n`, row-major), if kept: where the
    /// product takes the tiled kernel, gemm then reads each depth's `n`
    /// outputs' weights side by side instead of gathering them `k` apart.
    /// The tiled kernel computes every output as the same chain of
    /// multiply-adds whatever the strides (`tiled_alone`), so the bits are
    /// the same; elsewhere `w` goes in as candle passes it.
    pub(crate) wt: Option<&'a [f32]>,
    pub(crate) bias: Option<&'a [f32]>,
    pub(crate) n: usize,
    pub(crate) k: usize,
}

/// [`Dense`]'s arithmetic on slices: `x` holds `b` items of `m` rows of `k`
/// inputs; the result, `b·m` rows of `n`, has the bits candle's matmul and
/// `broadcast_add` (and `gelu`, if asked) give each item alone.
pub(crate) fn dense(
    x: &[f32],
    b: usize,
    m: usize,
    layer: &Weights<'_>,
    gelu: bool,
) -> Result<Vec<f32>, candle_core::Error> {
    let (n, k) = (layer.n, layer.k);
    if x.len() != b * m * k || layer.w.len() != n * k {
        return Err(msg(format!(
            "dense: {} inputs for {b} × {m} rows of {k}, or {} weights for {n} × {k}",
            x.len(),
            layer.w.len()
        )));
    }
    let len = b * m * n;
    // Already gemm's tiled kernel with one pass over k for one item:
    // every output is the same chain of multiply-adds over k wherever its
    // row sits, so the batch may share one product of all `B·m` rows.
    // Otherwise one product of `m` rows per item: the product batch 1 runs.
    let tiled = tiled_alone(m, n, k);
    let (calls, rows) = if tiled { (1, b * m) } else { (b, m) };
    // The weight as gemm reads it: element (c, j) at `c·rs + j·cs`.
    let (w, w_cs, w_rs) = match layer.wt {
        Some(wt) if tiled && wt.len() == n * k => (wt, 1, n),
        _ => (layer.w, k, 1),
    };
    let mut y: Vec<f32> = Vec::with_capacity(len);
    if len > 0 {
        let dst = y.spare_capacity_mut().as_mut_ptr().cast::<f32>();
        for call in 0..calls {
            // SAFETY: `x` holds `calls·rows` rows of `k` (its length is
            // `b·m·k`, checked above), the weight `n · k` values in either
            // layout (`wt`'s length checked where it is used), and `dst`
            // has room for `calls·rows·n` values. gemm writes every one of
            // its `rows × n` values (zeros where `k` is 0).
            unsafe {
                product(
                    (rows, n, k),
                    (dst.add(call * rows * n), n),
                    (x.as_ptr().add(call * rows * k), k),
                    (w.as_ptr(), w_cs, w_rs),
                );
            }
        }
        // SAFETY: gemm wrote all `len` values just above.
        unsafe { y.set_len(len) };
    }
    if let Some(bias) = layer.bias {
        if bias.len() != n {
            return Err(msg(format!(
                "dense: a bias of {} values for {n} outputs",
                bias.len()
            )));
        }
        if n > 0 {
            for row in y.chunks_exact_mut(n) {
                for (v, b) in row.iter_mut().zip(bias) {
                    *v += *b;
                }
            }
        }
    }
    if gelu {
        crate::gelu::gelu_in_place(&mut y);
    }
    Ok(y)
}

fn msg(text: String) -> candle_core::Error {
    candle_core::Error::Msg(text)
}

/// The `f32` values of a contiguous CPU tensor.
fn f32_slice<'a>(
    (storage, layout): (&'a CpuStorage, &Layout),
    what: &str,
) -> Result<&'a [f32], candle_core::Error> {
    match (storage, layout.contiguous_offsets()) {
        (CpuStorage::F32(data), Some((start, end))) => Ok(&data[start..end]),
        (CpuStorage::F32(_), None) => Err(msg(format!("dense: {what} is not contiguous"))),
        _ => Err(msg(format!("dense: {what} is not f32"))),
    }
}

impl candle_core::CustomOp2 for Dense {
    fn name(&self) -> &'static str {
        "aegis-dense"
    }

    fn cpu_fwd(
        &self,
        x: &CpuStorage,
        x_layout: &Layout,
        w: &CpuStorage,
        w_layout: &Layout,
    ) -> Result<(CpuStorage, Shape), candle_core::Error> {
        self.forward((x, x_layout), (w, w_layout), None)
    }
}

impl candle_core::CustomOp3 for Dense {
    fn name(&self) -> &'static str {
        "aegis-dense"
    }

    fn cpu_fwd(
        &self,
        x: &CpuStorage,
        x_layout: &Layout,
        w: &CpuStorage,
        w_layout: &Layout,
        bias: &CpuStorage,
        bias_layout: &Layout,
    ) -> Result<(CpuStorage, Shape), candle_core::Error> {
        self.forward((x, x_layout), (w, w_layout), Some((bias, bias_layout)))
    }
}

/// `dst = lhs · rhs` through gemm 0.19 as candle's matmul calls it: `m × n`
/// outputs over `k`, `dst` and `lhs` row-major with rows `dst_rs` and
/// `lhs_rs` apart, `rhs` element `(c, j)` at `c·rhs_rs + j·rhs_cs` (a
/// weight, `n × k` row-major, is `(k, 1)`). Nothing is read from `dst`
/// (candle's `read_dst` false) and no threads are started (candle's
/// `Parallelism::None` under `RAYON_NUM_THREADS=1`; the runner's threads run
/// one product each).
///
/// # Safety
///
/// The three pointers must address every element those strides name, and
/// `dst` must be valid for writes of all `m × n` of them.
pub(crate) unsafe fn product(
    (m, n, k): (usize, usize, usize),
    (dst, dst_rs): (*mut f32, usize),
    (lhs, lhs_rs): (*const f32, usize),
    (rhs, rhs_cs, rhs_rs): (*const f32, usize, usize),
) {
    gemm::gemm(
        m,
        n,
        k,
        dst,
        1,
        dst_rs as isize,
        false,
        lhs,
        1,
        lhs_rs as isize,
        rhs,
        rhs_cs as isize,
        rhs_rs as isize,
        0.0,
        1.0,
        false,
        false,
        false,
        gemm::Parallelism::None,
    );
}

/// Whether gemm (0.19, candle's CPU matrix product) runs an `m × k` by
/// `k × n` product of a linear layer with its tiled kernel and a single
/// block over `k`, whatever rows are added. Its dispatch, by shape: a
/// horizontal kernel while `m·n ≤ 256`, a vector kernel for `k ≤ 2` or a
/// single row or column, otherwise the tiled kernel, whose depth block is
/// all of `k` up to 512. Only the tiled kernel with one depth block computes
/// a row's outputs the same way at any row count; every other shape runs
/// once per item. tests/batch_invariance.rs checks the outcome bit for bit.
pub(crate) fn tiled_alone(m: usize, n: usize, k: usize) -> bool {
    m >= 2 && n >= 2 && k > 2 && m * n > 256 && k <= 512
}
