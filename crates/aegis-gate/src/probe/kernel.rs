//! The probe's forward pass: packed weights and a runtime-dispatched kernel.
//!
//! Hand-written because the runtime gate must not pull in an NN framework for
//! one `[d → 256 → 1]` read, and a general GEMM crate re-packs its operands on
//! every call (720×256 floats per decision). Here the weights are packed once,
//! at construction, into blocks of [`BLOCK`] hidden units so that a block's
//! accumulators live in vector registers for the whole pass over the input.
//!
//! Every product is a fused multiply-add (`f32::mul_add`) and every sum runs in a
//! fixed order, so the AVX-512, AVX2 and portable paths give bit-identical
//! scores: the ISA a machine happens to have never changes a logged trace. The
//! portable path uses the same code without FMA hardware, where `mul_add` is a
//! (slow, exact) library call; every x86-64 CPU since 2013 and every aarch64 CPU
//! takes a fast path.

/// Hidden units per register block.
pub(crate) const BLOCK: usize = 64;
/// Lanes of the linear probe's dot product.
const LANES: usize = 16;

/// The instruction set the kernel runs on, chosen once at construction.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Isa {
    /// x86-64 with AVX-512F and FMA.
    Avx512,
    /// x86-64 with AVX2 and FMA.
    Avx2Fma,
    /// Anything else: the same arithmetic, scalar or as the compiler sees fit.
    Portable,
}

impl Isa {
    /// The best instruction set this CPU supports.
    pub fn detect() -> Isa {
        #[cfg(target_arch = "x86_64")]
        {
            if std::arch::is_x86_feature_detected!("avx512f")
                && std::arch::is_x86_feature_detected!("avx2")
                && std::arch::is_x86_feature_detected!("fma")
            {
                return Isa::Avx512;
            }
            if std::arch::is_x86_feature_detected!("avx2")
                && std::arch::is_x86_feature_detected!("fma")
            {
                return Isa::Avx2Fma;
            }
        }
        Isa::Portable
    }

    /// Whether this CPU can run `self` (so tests can force each path).
    pub fn is_supported(self) -> bool {
        match self {
            Isa::Portable => true,
            Isa::Avx2Fma => matches!(Isa::detect(), Isa::Avx2Fma | Isa::Avx512),
            Isa::Avx512 => Isa::detect() == Isa::Avx512,
        }
    }
}

/// The standardisation to fold into the first layer: `mean` and `1/std`.
pub(crate) struct Fold {
    pub(crate) mean: Vec<f32>,
    pub(crate) inv_std: Vec<f32>,
}

/// Weights laid out for the kernel, with the feature standardisation folded in:
/// `W1·((x − m)/s) + b1 = W1' x + b1'` with `W1'[j,i] = W1[j,i]/s_i` and
/// `b1' = b1 − W1' m` (the latter summed in f64 once, at construction).
#[derive(Clone, Debug)]
pub(crate) enum Packed {
    Mlp {
        d: usize,
        blocks: usize,
        /// `[blocks][d][BLOCK]`: unit `b·BLOCK + j` reads input `i` at `(b·d + i)·BLOCK + j`.
        w1: Vec<f32>,
        /// `[blocks·BLOCK]`, zero-padded.
        b1: Vec<f32>,
        /// `[blocks·BLOCK]`, zero-padded (so padded units contribute nothing).
        w2: Vec<f32>,
        b2: f32,
    },
    Linear {
        /// `[d]` rounded up to a multiple of `LANES`, zero-padded.
        w: Vec<f32>,
        b: f32,
    },
}

impl Packed {
    /// `fc1` is `[hidden × d]` row-major (PyTorch's `Linear.weight` layout).
    pub(crate) fn mlp(
        d: usize,
        fc1: &[f32],
        b1: &[f32],
        fc2: &[f32],
        b2: f32,
        fold: &Fold,
    ) -> Packed {
        let (hidden, mean, inv_std) = (b1.len(), &fold.mean, &fold.inv_std);
        let blocks = hidden.div_ceil(BLOCK);
        let mut w1 = vec![0.0f32; blocks * d * BLOCK];
        let mut bias = vec![0.0f32; blocks * BLOCK];
        let mut w2 = vec![0.0f32; blocks * BLOCK];
        for unit in 0..hidden {
            let (b, j) = (unit / BLOCK, unit % BLOCK);
            let row = &fc1[unit * d..(unit + 1) * d];
            let mut shift = 0.0f64;
            for i in 0..d {
                let w = row[i] * inv_std[i];
                w1[(b * d + i) * BLOCK + j] = w;
                shift += w as f64 * mean[i] as f64;
            }
            bias[unit] = (b1[unit] as f64 - shift) as f32;
            w2[unit] = fc2[unit];
        }
        Packed::Mlp {
            d,
            blocks,
            w1,
            b1: bias,
            w2,
            b2,
        }
    }

    pub(crate) fn linear(weight: &[f32], bias: f32, fold: &Fold) -> Packed {
        let (d, mean, inv_std) = (weight.len(), &fold.mean, &fold.inv_std);
        let mut w = vec![0.0f32; d.div_ceil(LANES) * LANES];
        let mut shift = 0.0f64;
        for i in 0..d {
            w[i] = weight[i] * inv_std[i];
            shift += w[i] as f64 * mean[i] as f64;
        }
        Packed::Linear {
            w,
            b: (bias as f64 - shift) as f32,
        }
    }

    /// The logit for one finite feature vector of the right length.
    #[inline]
    pub(crate) fn logit(&self, isa: Isa, x: &[f32]) -> f32 {
        match isa {
            #[cfg(target_arch = "x86_64")]
            // SAFETY: `isa` comes from `Isa::detect` (or a checked `is_supported`),
            // so the CPU has the features the called function is compiled for.
            Isa::Avx512 => unsafe { logit_avx512(self, x) },
            #[cfg(target_arch = "x86_64")]
            // SAFETY: as above.
            Isa::Avx2Fma => unsafe { logit_avx2(self, x) },
            _ => logit_generic(self, x),
        }
    }
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx512f,avx2,fma")]
fn logit_avx512(p: &Packed, x: &[f32]) -> f32 {
    logit_generic(p, x)
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2,fma")]
fn logit_avx2(p: &Packed, x: &[f32]) -> f32 {
    logit_generic(p, x)
}

#[inline(always)]
fn logit_generic(p: &Packed, x: &[f32]) -> f32 {
    match p {
        Packed::Mlp {
            d,
            blocks,
            w1,
            b1,
            w2,
            b2,
        } => {
            let x = &x[..*d];
            let mut out = [0.0f32; BLOCK];
            for b in 0..*blocks {
                let block_w = &w1[b * d * BLOCK..(b + 1) * d * BLOCK];
                let mut acc = [0.0f32; BLOCK];
                acc.copy_from_slice(&b1[b * BLOCK..(b + 1) * BLOCK]);
                for (xi, row) in x.iter().zip(block_w.chunks_exact(BLOCK)) {
                    let row: &[f32; BLOCK] = row.try_into().expect("chunks_exact gives BLOCK");
                    for j in 0..BLOCK {
                        acc[j] = row[j].mul_add(*xi, acc[j]);
                    }
                }
                let w2 = &w2[b * BLOCK..(b + 1) * BLOCK];
                for j in 0..BLOCK {
                    out[j] = acc[j].max(0.0).mul_add(w2[j], out[j]);
                }
            }
            tree_sum(&out) + b2
        }
        Packed::Linear { w, b } => {
            let mut lanes = [0.0f32; LANES];
            let mut chunks = x.chunks_exact(LANES);
            let mut weights = w.chunks_exact(LANES);
            for (xc, wc) in (&mut chunks).zip(&mut weights) {
                for l in 0..LANES {
                    lanes[l] = wc[l].mul_add(xc[l], lanes[l]);
                }
            }
            // The ragged tail: weights are zero-padded, inputs are not.
            if let Some(wc) = weights.next() {
                for (l, xi) in chunks.remainder().iter().enumerate() {
                    lanes[l] = wc[l].mul_add(*xi, lanes[l]);
                }
            }
            tree_sum(&lanes) + b
        }
    }
}

/// Pairwise sum in a fixed order (halving), identical on every path.
#[inline(always)]
fn tree_sum<const N: usize>(v: &[f32; N]) -> f32 {
    let mut buf = *v;
    let mut n = N;
    while n > 1 {
        let half = n / 2;
        for i in 0..half {
            buf[i] += buf[i + half];
        }
        if n % 2 == 1 {
            buf[0] += buf[n - 1];
        }
        n = half;
    }
    buf[0]
}
