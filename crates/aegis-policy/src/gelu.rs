//! GELU (tanh form) for inference, with tanh computed in SIMD lanes.
//!
//! candle's CPU `gelu` calls the platform's scalar `tanhf` once per element.
//! On the paper-size factorial that was half of all CPU time: `perf` put 34% in
//! glibc's `expm1f` and 14% in its `tanhf` (BENCHMARKS.md, "GELU in lanes").
//! No well-kept crate computes tanh in lanes with fixed bits: `wide`'s `tanh`
//! is its own approximation and the `libm` crate is scalar. So this module is
//! written by hand, to one rule: *the same bits as before*.
//!
//! [`gelu_in_place`] evaluates candle's formula, `0.5·v·(1 + tanh(√(2/π)·v·(1 +
//! 0.044715·v²)))`, in candle's order of operations, with tanh evaluated by
//! the algorithm of Sun's fdlibm `tanhf` and `expm1f` (the ones glibc uses for
//! `float`) on eight lanes at once. The algorithm branches on the argument's
//! range; here every lane computes every branch's result and selects its own,
//! so a lane's arithmetic is exactly the scalar routine's. Only IEEE add,
//! subtract, multiply and divide appear, each rounded once (Rust never fuses
//! them), and no float-to-integer conversion (its saturation would keep the
//! compiler from vectorising): the bits are the same on every target, with or
//! without AVX2. On glibc they equal `f32::tanh`'s for all 2³² inputs
//! (`tests/gelu.rs`, the ignored exhaustive test; run on glibc 2.36), so the
//! shipped policies act exactly as they did through candle's `gelu`. Elsewhere
//! the policies' GELU no longer depends on the host's libm.

use candle_core::{CpuStorage, CustomOp1, Layout, Shape, Tensor};

/// Lanes per block: one AVX2 register of `f32`, two SSE ones. In a prototype
/// on the AVX2 EPYC, blocks of 4 (without AVX2) and of 16 (with it) were
/// slower, and blocks of 64 or 128 no faster.
const L: usize = 8;
type V = [f32; L];
type M = [u32; L];

const LN2_HI: f32 = f32::from_bits(0x3f31_7180);
const LN2_LO: f32 = f32::from_bits(0x3717_f7d1);
const INV_LN2: f32 = f32::from_bits(0x3fb8_aa3b);
/// fdlibm's scaled coefficients of `expm1f`'s rational approximation.
const Q: [f32; 5] = [
    f32::from_bits(0xbd08_8889),
    f32::from_bits(0x3ad0_0d01),
    f32::from_bits(0xb8a6_70cd),
    f32::from_bits(0x3686_7e54),
    f32::from_bits(0xb457_edbb),
];
/// candle's constants for the tanh form of GELU: √(2/π) rounded to `f32`.
const SQRT_TWO_OVER_PI: f32 = f32::from_bits(0x3f4c_422a);
const CUBIC: f32 = 0.044_715;

#[inline(always)]
fn map(f: impl Fn(usize) -> f32) -> V {
    std::array::from_fn(f)
}

#[inline(always)]
fn mask(f: impl Fn(usize) -> bool) -> M {
    std::array::from_fn(|i| if f(i) { u32::MAX } else { 0 })
}

/// `a` where the mask is set, else `b`.
#[inline(always)]
fn select(m: &M, a: &V, b: &V) -> V {
    map(|i| f32::from_bits((m[i] & a[i].to_bits()) | (!m[i] & b[i].to_bits())))
}

/// `2^t` for integer-valued `t` in `[-126, 127]`: the integer is read from
/// the bits of `t + 127 + 2²³` and moved into the exponent field.
#[inline(always)]
fn pow2(t: &V) -> V {
    map(|i| {
        let biased = (t[i] + 127.0 + 8_388_608.0)
            .to_bits()
            .wrapping_sub(0x4b00_0000);
        f32::from_bits(biased << 23)
    })
}

/// `trunc(v)` for `|v| < 2²²`: round to nearest through `2²³`, then step back
/// toward zero where that rounded away.
#[inline(always)]
fn trunc(v: &V) -> V {
    map(|i| {
        let a = v[i].abs();
        let r = (a + 8_388_608.0) - 8_388_608.0;
        let r = if r > a { r - 1.0 } else { r };
        if v[i] < 0.0 {
            -r
        } else {
            r
        }
    })
}

/// fdlibm's `tanhf` on eight lanes.
#[inline(always)]
fn tanh_lanes(x: &V) -> V {
    let bits: M = std::array::from_fn(|i| x[i].to_bits());
    let abs_bits: M = std::array::from_fn(|i| bits[i] & 0x7fff_ffff);
    // |x|, clamped to 22 so that every lane's arithmetic stays finite; lanes
    // at or past 22 (and NaN) take their own results at the end.
    let ax: V = map(|i| {
        let a = f32::from_bits(abs_bits[i]);
        if a < 22.0 {
            a
        } else {
            22.0
        }
    });
    // tanh(|x|) is 1 − 2/(expm1(2|x|) + 2) for |x| ≥ 1, and
    // −expm1(−2|x|)/(expm1(−2|x|) + 2) below.
    let big = mask(|i| ax[i] >= 1.0);
    let two_ax: V = map(|i| 2.0 * ax[i]);
    let neg: V = map(|i| -two_ax[i]);
    let u = select(&big, &two_ax, &neg);
    let u_bits: M = std::array::from_fn(|i| two_ax[i].to_bits());

    // expm1f(u). Argument reduction: u = k·ln2 + r, with k = 0 for |u| up to
    // ln2/2, ±1 up to 1.5·ln2, and trunc(u/ln2 ± 1/2) beyond.
    let half = select(&big, &[0.5; L], &[-0.5; L]);
    let unit = select(&big, &[1.0; L], &[-1.0; L]);
    let rounded = trunc(&map(|i| INV_LN2 * u[i] + half[i]));
    let no_reduction = mask(|i| u_bits[i] <= 0x3eb1_7218);
    let near = mask(|i| u_bits[i] < 0x3f85_1592);
    let k = select(&no_reduction, &[0.0; L], &select(&near, &unit, &rounded));
    let hi: V = map(|i| u[i] - k[i] * LN2_HI);
    let lo: V = map(|i| k[i] * LN2_LO);
    let reduced: V = map(|i| hi[i] - lo[i]);
    let r = select(&no_reduction, &u, &reduced);
    let c: V = map(|i| (hi[i] - r[i]) - lo[i]);
    // The rational approximation on the primary range.
    let hfx: V = map(|i| 0.5 * r[i]);
    let hxs: V = map(|i| r[i] * hfx[i]);
    let r1: V = map(|i| {
        let h = hxs[i];
        1.0 + h * (Q[0] + h * (Q[1] + h * (Q[2] + h * (Q[3] + h * Q[4]))))
    });
    let t: V = map(|i| 3.0 - r1[i] * hfx[i]);
    let e: V = map(|i| hxs[i] * ((r1[i] - t[i]) / (6.0 - r[i] * t[i])));
    let ec: V = map(|i| (r[i] * (e[i] - c[i]) - c[i]) - hxs[i]);
    // Reconstruction, one candidate per range of k.
    let up = pow2(&k);
    let down = pow2(&map(|i| -k[i]));
    // tanh's arguments leave k = 1 out: u is 2|x| ≥ 2 (so k ≥ 3) where
    // |x| ≥ 1, and −2|x| > −2 (so −3 ≤ k ≤ 0) below. expm1f's candidate
    // for k = 1 is not computed.
    let at_zero: V = map(|i| r[i] - (r[i] * e[i] - hxs[i]));
    let at_minus_one: V = map(|i| 0.5 * (r[i] - ec[i]) - 0.5);
    let far: V = map(|i| (1.0 - (ec[i] - r[i])) * up[i] - 1.0);
    let mid: V = map(|i| ((1.0 - down[i]) - (ec[i] - r[i])) * up[i]);
    let high: V = map(|i| ((r[i] - (ec[i] + down[i])) + 1.0) * up[i]);
    let mut em1 = select(&mask(|i| k[i] >= 23.0), &high, &mid);
    em1 = select(&mask(|i| k[i] <= -2.0 || k[i] > 56.0), &far, &em1);
    em1 = select(&mask(|i| k[i] == -1.0), &at_minus_one, &em1);
    em1 = select(&mask(|i| k[i] == 0.0), &at_zero, &em1);
    // |u| < 2⁻²⁵: expm1(u) is u.
    em1 = select(&mask(|i| u_bits[i] < 0x3300_0000), &u, &em1);

    // 1 − 2/(expm1 + 2) for |x| ≥ 1, −expm1/(expm1 + 2) below: one division
    // of the lane's own numerator, the same operation on the same operands.
    let numerator = select(&big, &[2.0; L], &map(|i| -em1[i]));
    let q: V = map(|i| numerator[i] / (em1[i] + 2.0));
    let z = select(&big, &map(|i| 1.0 - q[i]), &q);
    // |x| ≥ 22: 1 − 10⁻³⁰, which rounds to 1.
    let z = select(&mask(|i| abs_bits[i] >= 0x41b0_0000), &[1.0; L], &z);
    let z: V = map(|i| f32::from_bits(z[i].to_bits() | (bits[i] & 0x8000_0000)));
    // |x| < 2⁻⁵⁵ (zero included): x·(1 + x), which is x.
    let tiny: V = map(|i| x[i] * (1.0 + x[i]));
    let z = select(&mask(|i| abs_bits[i] < 0x2400_0000), &tiny, &z);
    let nan: V = map(|i| x[i] + x[i]);
    select(&mask(|i| abs_bits[i] > 0x7f80_0000), &nan, &z)
}

/// candle's GELU on eight lanes.
#[inline(always)]
fn gelu_lanes(v: &V) -> V {
    let inner: V = map(|i| SQRT_TWO_OVER_PI * v[i] * (1.0 + CUBIC * v[i] * v[i]));
    let th = tanh_lanes(&inner);
    map(|i| 0.5 * v[i] * (1.0 + th[i]))
}

#[inline(always)]
fn each_block(xs: &mut [f32], f: impl Fn(&V) -> V) {
    let mut blocks = xs.chunks_exact_mut(L);
    for block in &mut blocks {
        let mut v = [0.0; L];
        v.copy_from_slice(block);
        block.copy_from_slice(&f(&v));
    }
    let rest = blocks.into_remainder();
    if !rest.is_empty() {
        let mut v = [0.0; L];
        v[..rest.len()].copy_from_slice(rest);
        let n = rest.len();
        rest.copy_from_slice(&f(&v)[..n]);
    }
}

/// `tanh` of every element, with fdlibm's `tanhf` bits.
pub fn tanh_in_place(xs: &mut [f32]) {
    #[cfg(target_arch = "x86_64")]
    if std::arch::is_x86_feature_detected!("avx2") {
        // SAFETY: the CPU has AVX2, checked just above.
        unsafe { tanh_avx2(xs) };
        return;
    }
    each_block(xs, tanh_lanes)
}

/// candle's tanh-form GELU of every element, with fdlibm's `tanhf` inside.
pub fn gelu_in_place(xs: &mut [f32]) {
    #[cfg(target_arch = "x86_64")]
    if std::arch::is_x86_feature_detected!("avx2") {
        // SAFETY: the CPU has AVX2, checked just above.
        unsafe { gelu_avx2(xs) };
        return;
    }
    each_block(xs, gelu_lanes)
}

// The same code compiled for AVX2, so each block of eight is one ymm register
// (the portable build uses two SSE ones). The closures are deliberate: a
// closure defined in a `target_feature` function is compiled with its
// features, while a function item passed instead stayed a separate function
// compiled without them (`perf` on the paper-size main factorial: 34% of
// the samples in it, against 18.5% compiled for AVX2).
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
#[allow(clippy::redundant_closure)]
fn tanh_avx2(xs: &mut [f32]) {
    each_block(xs, |v| tanh_lanes(v))
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
#[allow(clippy::redundant_closure)]
fn gelu_avx2(xs: &mut [f32]) {
    each_block(xs, |v| gelu_lanes(v))
}

/// The GELU of `x` (`f32`, CPU) through [`gelu_in_place`]: inference only, it
/// records no gradient.
pub fn gelu(x: &Tensor) -> candle_core::Result<Tensor> {
    // A strided view is copied out first (a no-op for the contiguous tensors
    // the policies pass), so the op reads one slice.
    x.contiguous()?.apply_op1_no_bwd(&Gelu)
}

struct Gelu;

impl CustomOp1 for Gelu {
    fn name(&self) -> &'static str {
        "aegis-gelu"
    }

    fn cpu_fwd(
        &self,
        storage: &CpuStorage,
        layout: &Layout,
    ) -> candle_core::Result<(CpuStorage, Shape)> {
        let CpuStorage::F32(data) = storage else {
            return Err(candle_core::Error::Msg(
                "gelu: not an f32 tensor; the policies' GELU is f32".into(),
            ));
        };
        let Some((start, end)) = layout.contiguous_offsets() else {
            return Err(candle_core::Error::Msg(
                "gelu: a strided tensor; `gelu` passes contiguous ones".into(),
            ));
        };
        let mut out = data[start..end].to_vec();
        gelu_in_place(&mut out);
        Ok((CpuStorage::F32(out), layout.shape().clone()))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn special_values_keep_their_meaning() {
        let mut v = [
            0.0,
            -0.0,
            f32::INFINITY,
            f32::NEG_INFINITY,
            f32::NAN,
            30.0,
            -30.0,
            1e-40,
        ];
        tanh_in_place(&mut v);
        assert_eq!(v[0].to_bits(), 0.0f32.to_bits());
        assert_eq!(v[1].to_bits(), (-0.0f32).to_bits());
        assert_eq!(v[2], 1.0);
        assert_eq!(v[3], -1.0);
        assert!(v[4].is_nan());
        assert_eq!(v[5], 1.0);
        assert_eq!(v[6], -1.0);
        assert_eq!(v[7], 1e-40);
    }

    #[test]
    fn a_short_tail_is_computed_like_a_full_block() {
        let values: Vec<f32> = (0..13).map(|i| i as f32 * 0.37 - 2.0).collect();
        let mut whole = values.clone();
        gelu_in_place(&mut whole);
        for (i, v) in values.iter().enumerate() {
            let mut one = [*v];
            gelu_in_place(&mut one);
            assert_eq!(one[0].to_bits(), whole[i].to_bits(), "element {i}");
        }
    }
}
