//! The probe's forward pass: packed weights and a runtime-dispatched kernel.
//!
//! Hand-written because the runtime gate must not pull in an NN framework for
//! one `[d → 256 → 1]` read, and a general GEMM crate re-packs its operands on
//! every call (720×256 floats per decision). Here the weights are packed once,
//! at construction, into blocks of hidden units so that a block's
//! accumulators live in vector registers for the whole pass over the input.
//!
//! Every product is a fused multiply-add (`f32::mul_add`) and every sum runs in a
//! fixed order, so the AVX-512, AVX2 and portable paths give bit-identical
//! scores: the ISA a machine happens to have never changes a logged trace. The
//! portable path uses the same code without FMA hardware, where `mul_add` is a
//! (slow, exact) library call; every x86-64 CPU since 2013 and every aarch64 CPU
//! takes a fast path.

/// Lanes of the output accumulators: hidden unit `j` adds into lane `j mod 16`
/// (in increasing `j`), whatever the register block, so every path sums the
/// second layer in the same order.
const LANES: usize = 16;
/// Hidden units per register block on AVX-512: 16 zmm accumulators (of 32),
/// enough independent FMA chains to hide the FMA latency, and the input is
/// read once for the whole hidden layer of 256 (measured in BENCHMARKS.md:
/// 128 was ~5% slower).
const BLOCK_AVX512: usize = 256;
/// Hidden units per register block on AVX2 and the portable path: 8 ymm accumulators.
const BLOCK_NARROW: usize = 64;
/// Cache-line alignment of the packed weights, so that no 512-bit load splits a line.
const ALIGN_BYTES: usize = 64;

/// The instruction set the kernel runs on, chosen once at construction.
///
/// A name only: nothing public runs code for it, so safe code cannot execute
/// AVX-512 on a CPU that lacks it. [`Probe::with_isa`](crate::Probe::with_isa)
/// refuses an unsupported one.
///
/// ```compile_fail
/// // There is no way to run a closure for an unchecked instruction set.
/// aegis_gate::Isa::Avx512.run(|| ());
/// ```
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
    /// Hidden units per register block on this path.
    fn block(self) -> usize {
        match self {
            Isa::Avx512 => BLOCK_AVX512,
            Isa::Avx2Fma | Isa::Portable => BLOCK_NARROW,
        }
    }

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

/// An instruction set checked against this CPU: the only way into the
/// `target_feature` code. It has no public constructor, so safe code cannot run
/// AVX-512 on a CPU without it (`Isa` itself is only a name).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub(crate) struct Supported(Isa);

impl Supported {
    /// The best instruction set of this CPU.
    pub(crate) fn detect() -> Supported {
        Supported(Isa::detect())
    }

    /// `isa` if this CPU can run it.
    pub(crate) fn check(isa: Isa) -> Option<Supported> {
        isa.is_supported().then_some(Supported(isa))
    }

    /// The instruction set's name.
    pub(crate) fn isa(self) -> Isa {
        self.0
    }

    /// Runs `f` compiled for this instruction set: the closure is inlined into a
    /// function with the matching `target_feature`s, so its loops vectorise with
    /// the wider registers. Element-wise code gives the same bits on every path.
    #[inline(always)]
    pub(crate) fn run<R>(self, f: impl FnOnce() -> R) -> R {
        match self.0 {
            #[cfg(target_arch = "x86_64")]
            // SAFETY: a `Supported` is only built by `detect` or by `check`
            // after `is_supported`, so the CPU has these features.
            Isa::Avx512 => unsafe { run_avx512(f) },
            #[cfg(target_arch = "x86_64")]
            // SAFETY: as above.
            Isa::Avx2Fma => unsafe { run_avx2(f) },
            _ => f(),
        }
    }
}

/// The standardisation to fold into the first layer: `mean` and `1/std`.
pub(crate) struct Fold {
    pub(crate) mean: Vec<f32>,
    pub(crate) inv_std: Vec<f32>,
}

/// A zero-filled `f32` buffer whose visible part starts on a cache line.
#[derive(Debug)]
pub(crate) struct AlignedBuf {
    storage: Vec<f32>,
    offset: usize,
    len: usize,
}

impl Clone for AlignedBuf {
    /// A fresh allocation, re-aligned (copying the offset would lose the alignment).
    fn clone(&self) -> Self {
        let mut copy = AlignedBuf::zeros(self.len);
        copy.as_mut_slice().copy_from_slice(self.as_slice());
        copy
    }
}

impl AlignedBuf {
    fn zeros(len: usize) -> AlignedBuf {
        let storage = vec![0.0f32; len + ALIGN_BYTES / 4];
        let offset = storage.as_ptr().align_offset(ALIGN_BYTES);
        AlignedBuf {
            storage,
            offset,
            len,
        }
    }

    /// Whether every packed value is finite.
    pub(crate) fn all_finite(&self) -> bool {
        all_finite(self.as_slice())
    }

    #[inline(always)]
    fn as_slice(&self) -> &[f32] {
        &self.storage[self.offset..self.offset + self.len]
    }

    fn as_mut_slice(&mut self) -> &mut [f32] {
        &mut self.storage[self.offset..self.offset + self.len]
    }
}

/// Weights laid out for the kernel, with the feature standardisation folded in:
/// `W1·((x − m)/s) + b1 = W1' x + b1'` with `W1'[j,i] = W1[j,i]/s_i` and
/// `b1' = b1 − W1' m` (the latter summed in f64 once, at construction).
#[derive(Clone, Debug)]
pub(crate) enum Packed {
    Mlp {
        d: usize,
        blocks: usize,
        /// `[blocks][d][block]`: unit `b·block + j` reads input `i` at `(b·d + i)·block + j`.
        w1: AlignedBuf,
        /// `[blocks·block]`, zero-padded.
        b1: Vec<f32>,
        /// `[blocks·block]`, zero-padded (so padded units contribute nothing).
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
    /// Whether the folded weights are all finite (a tiny `std` can overflow them).
    pub(crate) fn is_finite(&self) -> bool {
        match self {
            Packed::Mlp { w1, b1, w2, b2, .. } => {
                w1.all_finite() && all_finite(b1) && all_finite(w2) && b2.is_finite()
            }
            Packed::Linear { w, b } => all_finite(w) && b.is_finite(),
        }
    }

    /// `fc1` is `[hidden × d]` row-major (PyTorch's `Linear.weight` layout),
    /// packed in register blocks of the width `isa` computes in.
    pub(crate) fn mlp(
        isa: Isa,
        d: usize,
        fc1: &[f32],
        b1: &[f32],
        fc2: &[f32],
        b2: f32,
        fold: &Fold,
    ) -> Packed {
        let (hidden, mean, inv_std) = (b1.len(), &fold.mean, &fold.inv_std);
        let block = isa.block();
        let blocks = hidden.div_ceil(block);
        let mut w1 = AlignedBuf::zeros(blocks * d * block);
        let packed = w1.as_mut_slice();
        let mut bias = vec![0.0f32; blocks * block];
        let mut w2 = vec![0.0f32; blocks * block];
        for unit in 0..hidden {
            let (b, j) = (unit / block, unit % block);
            let row = &fc1[unit * d..(unit + 1) * d];
            let mut shift = 0.0f64;
            for i in 0..d {
                let w = row[i] * inv_std[i];
                packed[(b * d + i) * block + j] = w;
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

    /// The logit for one feature vector of the right length; NaN when any
    /// input is non-finite.
    #[inline]
    pub(crate) fn logit(&self, isa: Supported, x: &[f32]) -> f32 {
        match isa.isa() {
            #[cfg(target_arch = "x86_64")]
            // SAFETY: a `Supported` has been checked against this CPU, so it
            // has the features the called function is compiled for.
            Isa::Avx512 => unsafe { logit_avx512(self, x) },
            #[cfg(target_arch = "x86_64")]
            // SAFETY: as above.
            Isa::Avx2Fma => unsafe { logit_avx2(self, x) },
            _ => logit_generic::<BLOCK_NARROW>(self, x),
        }
    }
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx512f,avx2,fma")]
fn run_avx512<R>(f: impl FnOnce() -> R) -> R {
    f()
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2,fma")]
fn run_avx2<R>(f: impl FnOnce() -> R) -> R {
    f()
}

/// Whether every entry is finite, as a branch-free reduction that vectorises.
#[inline(always)]
pub(crate) fn all_finite(x: &[f32]) -> bool {
    const EXPONENT: u32 = 0x7f80_0000;
    x.iter().fold(0u32, |bad, v| {
        bad | u32::from(v.to_bits() & EXPONENT == EXPONENT)
    }) == 0
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx512f,avx2,fma")]
fn logit_avx512(p: &Packed, x: &[f32]) -> f32 {
    logit_generic::<BLOCK_AVX512>(p, x)
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2,fma")]
fn logit_avx2(p: &Packed, x: &[f32]) -> f32 {
    logit_generic::<BLOCK_NARROW>(p, x)
}

/// The forward pass; `BLOCK` must be the width the weights were packed with.
#[inline(always)]
fn logit_generic<const BLOCK: usize>(p: &Packed, x: &[f32]) -> f32 {
    if !all_finite(x) {
        return f32::NAN;
    }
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
            let w1 = w1.as_slice();
            let mut out = [0.0f32; LANES];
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
                for (acc, w2) in acc.chunks_exact(LANES).zip(w2.chunks_exact(LANES)) {
                    for l in 0..LANES {
                        // ReLU that keeps a NaN (an overflowed unit) visible: `max`
                        // would turn it into 0 and a finite, wrong score.
                        let h = if acc[l] > 0.0 { acc[l] } else { acc[l] * 0.0 };
                        out[l] = h.mul_add(w2[l], out[l]);
                    }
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
