//! The flow expert's velocity field at inference, on plain slices.
//!
//! [`FlowModel::field`] builds the field from candle's ops, which training
//! needs for its gradient. At the policies' sizes (18 or 20 tokens of 48 or
//! 64 values) an inference step spent much of its time around the
//! arithmetic: a new tensor per op, rayon splitting each softmax and layer
//! norm into rows, a copy per transpose. `perf` on the paper-size main
//! factorial put 6.8% of the samples in softmax, 4.8% in layer norm, 4.4% in
//! the attention products and 1.7% in strided copies (BENCHMARKS.md, "The
//! field on slices").
//!
//! [`FieldPlan`] runs the same field on slices, op after op in `field`'s
//! order, and each op keeps candle's arithmetic:
//! - the products go through [`crate::params::dense`], or through gemm with
//!   the arguments candle's matmul passes for these layouts;
//! - layer norm and softmax follow candle's CPU kernels, sum by sum, with
//!   softmax's `exp` in lanes ([`crate::exp`], glibc's bits);
//! - the adds are the same IEEE adds, and the scales keep candle's `+ 0.0`.
//!
//! So the outputs, the taps and the chunks have `field`'s bits (the tests
//! below compare them). Softmax rows of 32 or more fall back to candle's own
//! op: there candle sums in SIMD lanes, in an order that depends on the CPU.
//!
//! No crate does this: candle has no fused inference path for its CPU
//! backend, and a second tensor library would have other bits.

use candle_core::{Device, Tensor};

use crate::flow::{Encoded, FlowModel};
use crate::params::{dense, product, tiled_alone, Weights};
use crate::{PolicyError, Tap};

/// Softmax rows shorter than this sum one value after another on every CPU
/// in candle (its SIMD sum handles blocks of 32).
const SEQUENTIAL_SUM: usize = 32;

/// A linear layer's parameters, copied out of its tensors.
struct Linear32 {
    w: Vec<f32>,
    /// `w` transposed (`k × n`): the layout gemm reads without gathering
    /// where a product is tiled (`params::Weights::wt`).
    wt: Vec<f32>,
    bias: Vec<f32>,
    n: usize,
    k: usize,
}

impl Linear32 {
    fn of(layer: &candle_nn::Linear) -> Result<Linear32, PolicyError> {
        let (n, k) = layer.weight().dims2()?;
        let bias = match layer.bias() {
            Some(b) => b.to_vec1::<f32>()?,
            None => {
                return Err(PolicyError::Format(
                    "a flow policy's linear layer has no bias".into(),
                ))
            }
        };
        let w = layer.weight().flatten_all()?.to_vec1::<f32>()?;
        let mut wt = vec![0f32; w.len()];
        for (j, row) in w.chunks_exact(k.max(1)).enumerate() {
            for (c, v) in row.iter().enumerate() {
                wt[c * n + j] = *v;
            }
        }
        Ok(Linear32 { w, wt, bias, n, k })
    }

    /// `b` items of `m` rows through the layer (and the GELU, if asked).
    fn apply(&self, x: &[f32], b: usize, m: usize, gelu: bool) -> Result<Vec<f32>, PolicyError> {
        let weights = Weights {
            w: &self.w,
            wt: Some(&self.wt),
            bias: Some(&self.bias),
            n: self.n,
            k: self.k,
        };
        Ok(dense(x, b, m, &weights, gelu)?)
    }
}

/// A layer norm's parameters.
struct Norm32 {
    w: Vec<f32>,
    b: Vec<f32>,
    eps: f32,
}

impl Norm32 {
    fn of(norm: &candle_nn::LayerNorm) -> Result<Norm32, PolicyError> {
        let Some(bias) = norm.bias() else {
            return Err(PolicyError::Format(
                "a flow policy's layer norm has no bias".into(),
            ));
        };
        Ok(Norm32 {
            w: norm.weight().to_vec1::<f32>()?,
            b: bias.to_vec1::<f32>()?,
            // candle_nn's LayerNorm passes its eps to the kernel as f32.
            eps: norm.eps() as f32,
        })
    }

    /// Every row of `x` normalised, as candle's fused CPU layer norm: one
    /// pass of `f32` sums of the values and their squares, then
    /// `(x − mean)·(1/√(var + eps))·w + b`.
    fn apply(&self, x: &[f32]) -> Vec<f32> {
        let d = self.w.len();
        let mut out = Vec::with_capacity(x.len());
        // Each row's two sums run in order, value after value, as candle's;
        // eight rows at a time, copied out column by column, run eight such
        // chains in the lanes of one register, so the adds wait on one
        // another eight times less. The bits are each row's own. In a last
        // block of fewer rows, the lanes without a row sum what an earlier
        // block left there, and are not used.
        let mut columns = vec![[0f32; NORM_ROWS]; d];
        for block in x.chunks(NORM_ROWS * d) {
            for (r, row) in block.chunks_exact(d).enumerate() {
                for (column, v) in columns.iter_mut().zip(row) {
                    column[r] = *v;
                }
            }
            let (mut sum, mut sum2) = ([0f32; NORM_ROWS], [0f32; NORM_ROWS]);
            for column in &columns {
                for r in 0..NORM_ROWS {
                    sum[r] += column[r];
                    sum2[r] += column[r] * column[r];
                }
            }
            for (r, row) in block.chunks_exact(d).enumerate() {
                self.normalise(row, sum[r], sum2[r], &mut out);
            }
        }
        out
    }

    /// Appends `row` normalised, from its sum and its sum of squares.
    fn normalise(&self, row: &[f32], sum: f32, sum2: f32, out: &mut Vec<f32>) {
        let d = row.len() as f32;
        let mean = sum / d;
        let var = sum2 / d - mean * mean;
        let inv_std = (var + self.eps).sqrt().recip();
        out.extend(
            row.iter()
                .zip(&self.w)
                .zip(&self.b)
                .map(|((s, a), b)| (s - mean) * inv_std * a + b),
        );
    }
}

/// Rows whose layer-norm sums run side by side.
const NORM_ROWS: usize = 8;

struct Layer32 {
    name: String,
    ln1: Norm32,
    q: Linear32,
    k: Linear32,
    v: Linear32,
    o: Linear32,
    ln2: Norm32,
    fc1: Linear32,
    fc2: Linear32,
}

/// An observation batch encoded, as slices: `B × obs_tokens × d` tokens and
/// `B × d` global conditioning.
pub(crate) struct Encoded32 {
    tokens: Vec<f32>,
    global: Vec<f32>,
}

/// A flow model's field, ready to run on slices.
pub(crate) struct FieldPlan {
    d: usize,
    heads: usize,
    obs_tokens: usize,
    chunk: usize,
    act_in: Linear32,
    pos: Vec<f32>,
    layers: Vec<Layer32>,
    ln_f: Norm32,
    head: Linear32,
    /// Whether the last layer may skip the observation tokens' rows after
    /// its attention (see [`FieldPlan::field`]).
    trim_last: bool,
}

impl FieldPlan {
    /// The plan of `model`'s field, with its parameters as they are now.
    pub(crate) fn of(model: &FlowModel) -> Result<FieldPlan, PolicyError> {
        let c = model.config();
        let layers = model
            .layers
            .iter()
            .map(|l| {
                Ok(Layer32 {
                    name: l.name.clone(),
                    ln1: Norm32::of(&l.ln1)?,
                    q: Linear32::of(&l.q)?,
                    k: Linear32::of(&l.k)?,
                    v: Linear32::of(&l.v)?,
                    o: Linear32::of(&l.o)?,
                    ln2: Norm32::of(&l.ln2)?,
                    fc1: Linear32::of(&l.fc1)?,
                    fc2: Linear32::of(&l.fc2)?,
                })
            })
            .collect::<Result<Vec<_>, PolicyError>>()?;
        // gemm computes a row of a product the same way at `tokens` rows and
        // at `chunk` rows only where both take its tiled kernel in one pass
        // over k (`params::tiled_alone`); the row-wise ops (layer norm, adds,
        // GELU) never mind.
        let (tokens, p) = (c.obs_tokens + c.chunk, c.chunk);
        let trim_last = layers.last().is_some_and(|l: &Layer32| {
            [&l.o, &l.fc1, &l.fc2]
                .iter()
                .all(|lin| tiled_alone(tokens, lin.n, lin.k) && tiled_alone(p, lin.n, lin.k))
        });
        Ok(FieldPlan {
            d: c.d_model,
            heads: c.heads,
            obs_tokens: c.obs_tokens,
            chunk: c.chunk,
            act_in: Linear32::of(&model.act_in)?,
            pos: model.pos.flatten_all()?.to_vec1::<f32>()?,
            layers,
            ln_f: Norm32::of(&model.ln_f)?,
            head: Linear32::of(&model.head)?,
            trim_last,
        })
    }

    /// The encoding's values.
    pub(crate) fn encoded(enc: &Encoded) -> Result<Encoded32, PolicyError> {
        Ok(Encoded32 {
            tokens: enc.tokens.flatten_all()?.to_vec1::<f32>()?,
            global: enc.global.flatten_all()?.to_vec1::<f32>()?,
        })
    }

    /// [`FlowModel::field`] with per-item products: the endpoints (`b × P ×
    /// A`) of the paths through `x` (`b × P × A`) at time embedding `t` (`d`
    /// values shared by the batch, or `b × d`).
    pub(crate) fn field(
        &self,
        enc: &Encoded32,
        x: &[f32],
        t: &[f32],
        b: usize,
        mut tap: Option<&mut (dyn Tap + '_)>,
    ) -> Result<Vec<f32>, PolicyError> {
        let (d, k, p) = (self.d, self.obs_tokens, self.chunk);
        let tokens = k + p;
        if enc.tokens.len() != b * k * d
            || enc.global.len() != b * d
            || (t.len() != d && t.len() != b * d)
        {
            return Err(PolicyError::Format(format!(
                "flow field: {} token values, {} global values and {} time values \
                 for a batch of {b}",
                enc.tokens.len(),
                enc.global.len(),
                t.len()
            )));
        }
        // The action tokens: (x Wᵀ + b + pos) + (t + global), candle's two
        // broadcast adds.
        let mut act = self.act_in.apply(x, b, p, false)?;
        for (i, item) in act.chunks_exact_mut(p * d).enumerate() {
            let t_row = if t.len() == d { t } else { &t[i * d..][..d] };
            let g_row = &enc.global[i * d..][..d];
            for (row, pos) in item.chunks_exact_mut(d).zip(self.pos.chunks_exact(d)) {
                for c in 0..d {
                    row[c] = (row[c] + pos[c]) + (t_row[c] + g_row[c]);
                }
            }
        }
        let mut h = Vec::with_capacity(b * tokens * d);
        for (obs, act) in enc.tokens.chunks_exact(k * d).zip(act.chunks_exact(p * d)) {
            h.extend_from_slice(obs);
            h.extend_from_slice(act);
        }
        let dh = d / self.heads;
        let mut rows = tokens;
        for (i, layer) in self.layers.iter().enumerate() {
            let a = layer.ln1.apply(&h);
            let q = layer.q.apply(&a, b, tokens, false)?;
            let kk = layer.k.apply(&a, b, tokens, false)?;
            let v = layer.v.apply(&a, b, tokens, false)?;
            let mut mixed = attention(&q, &kk, &v, b, tokens, self.heads, dh)?;
            if i + 1 == self.layers.len() && self.trim_last {
                // Past the last attention only the action tokens' rows reach
                // the output, and each of their products is the tiled one
                // at either row count: the observation rows are dropped.
                h = action_rows(&h, b, tokens, p, d);
                mixed = action_rows(&mixed, b, tokens, p, d);
                rows = p;
            }
            let o = layer.o.apply(&mixed, b, rows, false)?;
            if let Some(tap) = tap.as_deref_mut() {
                if tap.layer() == layer.name {
                    for item in o.chunks_exact(rows * d) {
                        tap.capture(p, d, &item[(rows - p) * d..]);
                    }
                }
            }
            add_in_place(&mut h, &o);
            let up = layer.fc1.apply(&layer.ln2.apply(&h), b, rows, true)?;
            add_in_place(&mut h, &layer.fc2.apply(&up, b, rows, false)?);
        }
        let tail = if rows == p {
            h
        } else {
            action_rows(&h, b, rows, p, d)
        };
        self.head.apply(&self.ln_f.apply(&tail), b, p, false)
    }
}

/// The last `p` of every item's `rows` rows of `d` values.
fn action_rows(x: &[f32], b: usize, rows: usize, p: usize, d: usize) -> Vec<f32> {
    let mut out = Vec::with_capacity(b * p * d);
    for item in x.chunks_exact(rows * d) {
        out.extend_from_slice(&item[(rows - p) * d..]);
    }
    out
}

fn add_in_place(h: &mut [f32], y: &[f32]) {
    for (a, b) in h.iter_mut().zip(y) {
        *a += *b;
    }
}

/// Multi-head self-attention of `b` items of `t` tokens, from their query,
/// key and value rows (`b × t × heads·dh` each) to the heads' mixed values
/// in the same layout.
///
/// Per item and head it is candle's sequence in `field`: the head's columns
/// made contiguous (the transpose), `q·kᵀ` as candle's matmul calls gemm for
/// a transposed right side, the scale as candle's affine op (`v·s + 0`),
/// softmax as candle's CPU kernel (max, `exp(v − max)`, a sum in order, a
/// division), `att·v`, and the result put back in place of the transpose
/// and reshape.
///
/// Where both products take gemm's tiled kernel in one pass over k
/// (`params::tiled_alone`, as for the shipped policies), gemm reads the
/// head's columns and writes its output in place, through strides: that
/// kernel computes each output as the same chain of multiply-adds whatever
/// the strides. Otherwise gemm's choice of kernel depends on the strides too,
/// so the columns are copied out and gemm gets candle's very arguments.
fn attention(
    q: &[f32],
    k: &[f32],
    v: &[f32],
    b: usize,
    t: usize,
    heads: usize,
    dh: usize,
) -> Result<Vec<f32>, PolicyError> {
    let d = heads * dh;
    let n = b * t * d;
    if q.len() != n || k.len() != n || v.len() != n {
        return Err(PolicyError::Format(format!(
            "attention: {} queries, {} keys and {} values for {b} × {t} × {d}",
            q.len(),
            k.len(),
            v.len()
        )));
    }
    let scale = (1.0 / (dh as f64).sqrt()) as f32;
    let mut s = vec![0f32; t * t];
    if tiled_alone(t, t, dh) && tiled_alone(t, dh, t) {
        // Not zeroed first: the heads' products write all of it (each head
        // its `dh` columns of every row of every item), as in `dense`.
        let mut mixed: Vec<f32> = Vec::with_capacity(n);
        let out = mixed.spare_capacity_mut().as_mut_ptr().cast::<f32>();
        for item in 0..b {
            for head in 0..heads {
                let at = item * t * d + head * dh;
                // SAFETY: from `at`, rows `r < t` of `d` and columns
                // `c < dh` lie inside item `item`'s `t × d` block of `q`,
                // `k`, `v` and `mixed` (`head·dh + dh ≤ d`); `s` holds
                // `t × t`. The right side reads `k` transposed.
                unsafe {
                    product(
                        (t, t, dh),
                        (s.as_mut_ptr(), t),
                        (q.as_ptr().add(at), d),
                        (k.as_ptr().add(at), d, 1),
                    );
                }
                softmax_rows(&mut s, t, scale)?;
                // SAFETY: as above; `mixed` has room for `n` values in the
                // layout of `v`, and gemm only writes its outputs.
                unsafe {
                    product(
                        (t, dh, t),
                        (out.add(at), d),
                        (s.as_ptr(), t),
                        (v.as_ptr().add(at), 1, d),
                    );
                }
            }
        }
        // SAFETY: the `b · heads` products above wrote every one of the `n`
        // values (gemm writes all its outputs; zeros where a depth is 0).
        unsafe { mixed.set_len(n) };
        return Ok(mixed);
    }
    let mut mixed = vec![0f32; n];
    let (mut qh, mut kh, mut vh) = (vec![0f32; t * dh], vec![0f32; t * dh], vec![0f32; t * dh]);
    let mut oh = vec![0f32; t * dh];
    for item in 0..b {
        let base = item * t * d;
        for head in 0..heads {
            let column = |src: &[f32], dst: &mut [f32]| {
                for (r, row) in dst.chunks_exact_mut(dh).enumerate() {
                    row.copy_from_slice(&src[base + r * d + head * dh..][..dh]);
                }
            };
            column(q, &mut qh);
            column(k, &mut kh);
            column(v, &mut vh);
            // SAFETY: `qh` and `kh` hold `t × dh` values, `s` has room for
            // `t × t`; the right side reads `kh` transposed (element (c, j)
            // at `j·dh + c`), as candle's matmul reads `kᵀ`.
            unsafe {
                product(
                    (t, t, dh),
                    (s.as_mut_ptr(), t),
                    (qh.as_ptr(), dh),
                    (kh.as_ptr(), dh, 1),
                );
            }
            softmax_rows(&mut s, t, scale)?;
            // SAFETY: `s` holds `t × t` values, `vh` `t × dh`, and `oh` has
            // room for `t × dh`, all row-major and contiguous.
            unsafe {
                product(
                    (t, dh, t),
                    (oh.as_mut_ptr(), dh),
                    (s.as_ptr(), t),
                    (vh.as_ptr(), 1, dh),
                );
            }
            for (r, row) in oh.chunks_exact(dh).enumerate() {
                mixed[base + r * d + head * dh..][..dh].copy_from_slice(row);
            }
        }
    }
    Ok(mixed)
}

/// The rows (of `t`) of `s` scaled by `scale`, then softmax over each.
fn softmax_rows(s: &mut [f32], t: usize, scale: f32) -> Result<(), PolicyError> {
    for v in s.iter_mut() {
        // candle's `affine(scale, 0)`: the `+ 0` turns −0 into +0.
        *v = *v * scale + 0.0;
    }
    if t >= SEQUENTIAL_SUM {
        let rows = s.len() / t;
        let out =
            candle_nn::ops::softmax_last_dim(&Tensor::from_slice(s, (rows, t), &Device::Cpu)?)?;
        s.copy_from_slice(&out.flatten_all()?.to_vec1::<f32>()?);
        return Ok(());
    }
    // candle's kernel per row: the max, exp(v − max), the sum in order, the
    // division. The exps of all rows go to the lanes together. Each row's max
    // and sum run value after value, as candle's; eight rows at a time run
    // their eight chains side by side (as `Norm32::apply`'s sums), so an add
    // does not wait on the one before it. The bits are each row's own.
    in_row_blocks(s, t, |block| {
        let mut max: [f32; NORM_ROWS] = std::array::from_fn(|r| block[r * t]);
        for j in 1..t {
            for (r, m) in max.iter_mut().enumerate() {
                *m = m.max(block[r * t + j]);
            }
        }
        for (row, m) in block.chunks_exact_mut(t).zip(max) {
            for v in row.iter_mut() {
                *v -= m;
            }
        }
    });
    crate::exp::exp_in_place(s);
    in_row_blocks(s, t, |block| {
        let mut sum = [0f32; NORM_ROWS];
        for j in 0..t {
            for (r, total) in sum.iter_mut().enumerate() {
                *total += block[r * t + j];
            }
        }
        for (row, total) in block.chunks_exact_mut(t).zip(sum) {
            for v in row.iter_mut() {
                *v /= total;
            }
        }
    });
    Ok(())
}

/// Calls `f` on each block of [`NORM_ROWS`] rows (of `t`) of `s`. A last
/// block of fewer rows goes to `f` in a copy padded with rows of zeros, and
/// only its own rows come back: `f` runs each row's chain on its own, so the
/// padding changes no bit of them.
fn in_row_blocks(s: &mut [f32], t: usize, mut f: impl FnMut(&mut [f32])) {
    let mut blocks = s.chunks_exact_mut(NORM_ROWS * t);
    for block in &mut blocks {
        f(block);
    }
    let rest = blocks.into_remainder();
    if !rest.is_empty() {
        let mut padded = vec![0f32; NORM_ROWS * t];
        padded[..rest.len()].copy_from_slice(rest);
        f(&mut padded);
        rest.copy_from_slice(&padded[..rest.len()]);
    }
}

#[cfg(test)]
mod tests {
    use aegis_streams::StreamKey;

    use super::*;
    use crate::flow::FlowConfig;
    use crate::params::{Products, Store};
    use crate::recipes::Recipe;

    /// Records every capture.
    struct Record {
        layer: String,
        seen: Vec<(usize, usize, Vec<u32>)>,
    }

    impl Tap for Record {
        fn layer(&self) -> &str {
            &self.layer
        }
        fn capture(&mut self, rows: usize, cols: usize, values: &[f32]) {
            self.seen
                .push((rows, cols, values.iter().map(|v| v.to_bits()).collect()));
        }
    }

    fn shipped(recipe: Recipe) -> FlowModel {
        let (weights, config) = crate::shipped::files(recipe);
        let v: serde_json::Value = serde_json::from_str(config).unwrap();
        let c: FlowConfig = serde_json::from_value(v["config"].clone()).unwrap();
        FlowModel::new(c, &mut Store::from_safetensors(weights).unwrap()).unwrap()
    }

    /// A model of the given shape with weights drawn from the keyed streams,
    /// layer norms included (so their scale and shift are not 1 and 0).
    fn drawn(d: usize, heads: usize, layers: usize, obs_tokens: usize, chunk: usize) -> FlowModel {
        let input_dim = 7;
        let c = FlowConfig {
            id: format!("drawn-{d}-{heads}-{obs_tokens}-{chunk}"),
            d_model: d,
            layers,
            heads,
            obs_tokens,
            encoder_layers: 1,
            chunk,
            action_dim: 3,
            input_dim,
            integration_steps: 2,
            seed: 0,
            input_mean: vec![0.0; input_dim],
            input_std: vec![1.0; input_dim],
        };
        let mut store = Store::new(StreamKey::new("field-on-slices-test"));
        FlowModel::new(c.clone(), &mut store).unwrap();
        // Redraw every parameter (norms too) from one stream, then rebuild.
        let mut s = StreamKey::new("field-on-slices-test")
            .with_str("values")
            .stream();
        for var in store.vars() {
            let n = var.elem_count();
            let values: Vec<f32> = (0..n).map(|_| 0.3 * s.next_normal() as f32).collect();
            var.set(&Tensor::from_vec(values, var.shape(), &Device::Cpu).unwrap())
                .unwrap();
        }
        FlowModel::new(c, &mut store).unwrap()
    }

    fn bits(v: &[f32]) -> Vec<u32> {
        v.iter().map(|x| x.to_bits()).collect()
    }

    /// `field` through candle's ops and through the plan, at batch `b`, with
    /// a tap on `tapped`: the endpoints and every capture, bit for bit.
    fn same_field(model: &FlowModel, b: usize, tapped: usize, tau: f32) {
        let c = model.config().clone();
        let plan = FieldPlan::of(model).unwrap();
        let mut s = StreamKey::new("field-on-slices-test")
            .with_str(&c.id)
            .with_u64(b as u64)
            .stream();
        let inputs: Vec<f32> = (0..b * c.input_dim)
            .map(|_| s.next_normal() as f32)
            .collect();
        let x: Vec<f32> = (0..b * c.chunk * c.action_dim)
            .map(|_| 2.0 * s.next_normal() as f32)
            .collect();
        let per = Products::PerItem;
        let enc = model
            .encode(&model.inputs(&inputs, b).unwrap(), per)
            .unwrap();
        let t = model
            .time_embedding(&FlowModel::time_features(&[tau]).unwrap(), per)
            .unwrap();
        let layer = model.layer_names()[tapped].clone();
        let mut theirs = Record {
            layer: layer.clone(),
            seen: Vec::new(),
        };
        let xt = Tensor::from_vec(x.clone(), (b, c.chunk, c.action_dim), &Device::Cpu).unwrap();
        let want = model
            .field(&enc, &xt, &t, per, Some(&mut theirs))
            .unwrap()
            .flatten_all()
            .unwrap()
            .to_vec1::<f32>()
            .unwrap();
        let mut ours = Record {
            layer,
            seen: Vec::new(),
        };
        let got = plan
            .field(
                &FieldPlan::encoded(&enc).unwrap(),
                &x,
                &t.flatten_all().unwrap().to_vec1::<f32>().unwrap(),
                b,
                Some(&mut ours),
            )
            .unwrap();
        assert_eq!(bits(&got), bits(&want), "{} at batch {b}: endpoints", c.id);
        assert_eq!(theirs.seen.len(), b, "{}: one capture per item", c.id);
        assert_eq!(ours.seen, theirs.seen, "{} at batch {b}: captures", c.id);
    }

    #[test]
    fn the_shipped_fields_have_candles_bits() {
        for recipe in [Recipe::Weak, Recipe::Strong] {
            let model = shipped(recipe);
            assert!(FieldPlan::of(&model).unwrap().trim_last, "{recipe:?}");
            let last = model.layer_names().len() - 1;
            for (b, tau) in [(1, 0.0), (3, 0.4), (16, 0.9)] {
                same_field(&model, b, last, tau);
            }
        }
    }

    #[test]
    fn other_shapes_have_candles_bits_too() {
        // Which attention each shape takes, so the list keeps covering both.
        let strided = |d: usize, heads: usize, k: usize, p: usize| {
            let (t, dh) = (k + p, d / heads);
            tiled_alone(t, t, dh) && tiled_alone(t, dh, t)
        };
        assert!(!strided(24, 4, 8, 32) && strided(64, 2, 8, 32) && strided(40, 2, 3, 17));
        // (d, heads, layers, obs tokens, chunk): one-wide heads (gemm's
        // vector kernels), products of at most 256 outputs (its horizontal
        // kernel), three heads, 40 tokens (the softmax through candle) with
        // the columns copied out and with gemm reading them in place, and
        // heads of 20 read in place.
        for (d, heads, layers, k, p) in [
            (8, 8, 1, 1, 3),
            (12, 3, 2, 2, 5),
            (16, 2, 1, 3, 10),
            (24, 4, 2, 8, 32),
            (64, 2, 1, 8, 32),
            (40, 2, 2, 3, 17),
        ] {
            let model = drawn(d, heads, layers, k, p);
            for b in [1, 2, 5] {
                same_field(&model, b, layers - 1, 0.3);
                same_field(&model, b, 0, 0.7);
            }
        }
    }

    #[test]
    fn softmax_rows_side_by_side_keep_candles_bits() {
        // Fewer rows than a group, one group, a group and a part, two groups
        // and a part; short rows and the policies' own (18 and 20 tokens).
        for t in [3, 18, 20] {
            for rows in [1, 7, 8, 9, 17, 19] {
                let x: Vec<f32> = (0..rows * t)
                    .map(|i| ((i * 7919) % 1013) as f32 / 37.0 - 13.0)
                    .collect();
                let mut ours = x.clone();
                softmax_rows(&mut ours, t, 0.5).unwrap();
                let scaled: Vec<f32> = x.iter().map(|v| *v * 0.5 + 0.0).collect();
                let theirs = candle_nn::ops::softmax_last_dim(
                    &Tensor::from_slice(&scaled, (rows, t), &Device::Cpu).unwrap(),
                )
                .unwrap()
                .flatten_all()
                .unwrap()
                .to_vec1::<f32>()
                .unwrap();
                let bits = |v: &[f32]| v.iter().map(|x| x.to_bits()).collect::<Vec<_>>();
                assert_eq!(bits(&ours), bits(&theirs), "{rows} rows of {t}");
            }
        }
    }

    #[test]
    fn mismatched_lengths_are_refused() {
        let model = drawn(8, 2, 1, 1, 3);
        let plan = FieldPlan::of(&model).unwrap();
        let enc = Encoded32 {
            tokens: vec![0.0; 8],
            global: vec![0.0; 8],
        };
        let err = plan.field(&enc, &[0.0; 9], &[0.0; 7], 1, None).unwrap_err();
        assert!(err.to_string().contains("7 time values"), "{err}");
    }
}
