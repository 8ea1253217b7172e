//! `exp` for inference's softmax, in SIMD lanes where the CPU has FMA.
//!
//! candle's softmax calls the platform's scalar `expf` once per element; at
//! the embedded policies' sizes that was 3.3% of the paper-size main
//! factorial's samples (BENCHMARKS.md, "The field on slices"). No well-kept
//! crate computes `expf` in lanes with fixed bits, so, as [`crate::gelu`]
//! does for `tanhf`, this module is written by hand to one rule: *the same
//! bits as before*.
//!
//! [`exp_in_place`] evaluates glibc's `expf` (since 2.28: a 32-entry table
//! of `2^(i/32)` and a cubic, in double precision) as its FMA build runs it
//! (`__expf_fma`, which glibc picks on CPUs with FMA and AVX2): the same
//! constants, and a fused multiply-add exactly where that build has one, on
//! eight lanes at once. A block with an argument of magnitude 88 or more, or
//! NaN, takes `f32::exp` for each element: there glibc leaves the table for
//! its overflow and underflow paths. On glibc with FMA the results equal
//! `f32::exp`'s for every input (`tests/exp.rs`, the ignored exhaustive
//! test; run on glibc 2.36). A CPU without FMA or AVX2 takes `f32::exp` for
//! every element, as before.

/// Lanes per block.
const L: usize = 8;

/// `32/ln 2`, the table's scale.
const INV_LN2_N: f64 = f64::from_bits(0x4047_1547_652b_82fe);
/// `1.5·2⁵²`: adding it rounds to an integer in the low bits.
const SHIFT: f64 = f64::from_bits(0x4338_0000_0000_0000);
/// The cubic's coefficients, scaled for the table's step.
const C0: f64 = f64::from_bits(0x3ebc_6af8_4b91_2394);
const C1: f64 = f64::from_bits(0x3f2e_bfce_50fa_c4f3);
const C2: f64 = f64::from_bits(0x3f96_2e42_ff0c_52d6);
/// `2^(i/32)`'s bits less `i << 47`, for `i` in `0..32`: glibc's
/// `__exp2f_data.tab`.
const TABLE: [u64; 32] = [
    0x3ff0_0000_0000_0000,
    0x3fef_d9b0_d315_8574,
    0x3fef_b558_6cf9_890f,
    0x3fef_9301_d012_5b51,
    0x3fef_72b8_3c7d_517b,
    0x3fef_5487_3168_b9aa,
    0x3fef_387a_6e75_6238,
    0x3fef_1e9d_f51f_dee1,
    0x3fef_06fe_0a31_b715,
    0x3fee_f1a7_373a_a9cb,
    0x3fee_dea6_4c12_3422,
    0x3fee_ce08_6061_892d,
    0x3fee_bfda_d536_2a27,
    0x3fee_b42b_569d_4f82,
    0x3fee_ab07_dd48_5429,
    0x3fee_a47e_b03a_5585,
    0x3fee_a09e_667f_3bcd,
    0x3fee_9f75_e8ec_5f74,
    0x3fee_a114_73eb_0187,
    0x3fee_a589_994c_ce13,
    0x3fee_ace5_422a_a0db,
    0x3fee_b737_b0cd_c5e5,
    0x3fee_c491_82a3_f090,
    0x3fee_d503_b23e_255d,
    0x3fee_e89f_995a_d3ad,
    0x3fee_ff76_f2fb_5e47,
    0x3fef_199b_dd85_529c,
    0x3fef_3720_dcef_9069,
    0x3fef_5818_dcfb_a487,
    0x3fef_7c97_337b_9b5f,
    0x3fef_a4af_a2a4_90da,
    0x3fef_d076_5b6e_4540,
];

/// Whether glibc's table path serves `x`: `|x| < 88` (its top twelve bits,
/// sign aside, at most those of 80), NaN excluded.
#[inline(always)]
fn in_table_range(x: f32) -> bool {
    (x.to_bits() >> 20) & 0x7ff <= 0x42a
}

/// glibc's `__expf_fma` on its table path, one lane.
#[inline(always)]
fn exp_lane(x: f32) -> f32 {
    let xd = x as f64;
    let shifted = INV_LN2_N.mul_add(xd, SHIFT);
    let ki = shifted.to_bits();
    let kd = shifted - SHIFT;
    let r = INV_LN2_N.mul_add(xd, -kd);
    let s = f64::from_bits(TABLE[(ki & 31) as usize].wrapping_add(ki << 47));
    let z = C0.mul_add(r, C1);
    let r2 = r * r;
    let y = r.mul_add(C2, 1.0);
    (z.mul_add(r2, y) * s) as f32
}

/// `exp` of every element: glibc's bits where the CPU has FMA and AVX2,
/// `f32::exp` elsewhere.
pub fn exp_in_place(xs: &mut [f32]) {
    #[cfg(target_arch = "x86_64")]
    if std::arch::is_x86_feature_detected!("avx2") && std::arch::is_x86_feature_detected!("fma") {
        // SAFETY: the CPU has AVX2 and FMA, checked just above.
        unsafe { exp_fma(xs) };
        return;
    }
    for x in xs {
        *x = x.exp();
    }
}

// Compiled with FMA, so `mul_add` is one instruction; without it `mul_add`
// would be a call to the C library's `fma`, correct but slow.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2,fma")]
fn exp_fma(xs: &mut [f32]) {
    let mut blocks = xs.chunks_exact_mut(L);
    for block in &mut blocks {
        if block.iter().all(|x| in_table_range(*x)) {
            let mut v = [0f32; L];
            v.copy_from_slice(block);
            for (out, x) in block.iter_mut().zip(v) {
                *out = exp_lane(x);
            }
        } else {
            for x in block.iter_mut() {
                *x = x.exp();
            }
        }
    }
    for x in blocks.into_remainder() {
        *x = if in_table_range(*x) {
            exp_lane(*x)
        } else {
            x.exp()
        };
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
            1.0,
            f32::NEG_INFINITY,
            f32::INFINITY,
            f32::NAN,
            -200.0,
            87.9,
            89.0,
        ];
        exp_in_place(&mut v);
        assert_eq!(v[0], 1.0);
        assert_eq!(v[1], 1.0);
        assert_eq!(v[2], std::f32::consts::E);
        assert_eq!(v[3], 0.0);
        assert_eq!(v[4], f32::INFINITY);
        assert!(v[5].is_nan());
        assert_eq!(v[6], 0.0);
        assert!(v[7].is_finite() && v[7] > 1e38);
        assert_eq!(v[8], f32::INFINITY);
    }
}
