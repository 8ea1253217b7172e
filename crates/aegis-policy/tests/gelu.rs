//! The lane GELU against candle's and the platform's `tanhf`.
//!
//! On glibc (whose `float` tanh is fdlibm's) the lanes must give `f32::tanh`'s
//! bits exactly, and so candle's `gelu`'s: that is what keeps the shipped
//! policies' actions, and every log, what they were before the lanes. Elsewhere
//! the platform's `tanhf` may round differently, so these comparisons run on
//! glibc only; the lanes themselves give the same bits on every target.

#[cfg(all(target_os = "linux", target_env = "gnu"))]
mod common;

#[cfg(all(target_os = "linux", target_env = "gnu"))]
mod glibc {
    use aegis_policy::gelu::{gelu, gelu_in_place, tanh_in_place};
    use candle_core::{Device, Tensor};

    use crate::common::{assert_none, Mismatch};

    fn differences(xs: &[f32]) -> Vec<Mismatch> {
        crate::common::differences(xs, tanh_in_place, f32::tanh)
    }

    fn mismatches(start: u64, stride: u64) -> Vec<Mismatch> {
        crate::common::mismatches(start, stride, tanh_in_place, f32::tanh)
    }

    #[test]
    fn tanh_matches_glibc_on_a_sample_of_every_range() {
        // Every 4099th bit pattern (a prime stride, so every exponent and
        // mantissa pattern is hit): about a million inputs of both signs.
        assert_none(&mismatches(0, 4099));
    }

    #[test]
    fn tanh_matches_glibc_at_the_branch_boundaries() {
        // Around each threshold of tanhf and expm1f (in |x|): 2⁻⁵⁵, 2⁻²⁶,
        // ln2/4, 1.5·ln2/2, 1, 27·ln2/2, 22, and each k = round(2|x|/ln2).
        let mut xs: Vec<f32> = vec![
            2f32.powi(-55),
            2f32.powi(-26),
            0.173_286_8,
            0.519_860_4,
            1.0,
        ];
        xs.extend([9.357_2, 22.0]);
        xs.extend((1..=64).map(|k| (k as f32 + 0.5) * std::f32::consts::LN_2 / 2.0));
        let mut probe = Vec::new();
        for x in xs {
            let b = x.to_bits() as i64;
            for d in -300..=300 {
                let v = f32::from_bits((b + d) as u32);
                probe.push(v);
                probe.push(-v);
            }
        }
        let bad = differences(&probe);
        assert!(bad.is_empty(), "{bad:?}");
    }

    #[test]
    #[ignore = "all 2^32 inputs: about 2 minutes in release"]
    fn tanh_matches_glibc_on_every_input() {
        assert_none(&mismatches(0, 1));
    }

    #[test]
    fn gelu_equals_candles_bit_for_bit() {
        let mut s = aegis_streams::StreamKey::new("gelu-test").stream();
        let v: Vec<f32> = (0..4099).map(|_| (4.0 * s.next_normal()) as f32).collect();
        let t = Tensor::from_vec(v.clone(), (4099,), &Device::Cpu).unwrap();
        let want = t.gelu().unwrap().to_vec1::<f32>().unwrap();
        let got = gelu(&t).unwrap().to_vec1::<f32>().unwrap();
        let mut inplace = v.clone();
        gelu_in_place(&mut inplace);
        for i in 0..v.len() {
            assert_eq!(want[i].to_bits(), got[i].to_bits(), "gelu({:e})", v[i]);
            assert_eq!(want[i].to_bits(), inplace[i].to_bits(), "gelu({:e})", v[i]);
        }
        // A strided view (a transpose) reads its elements in layout order.
        let m = Tensor::from_vec(v[..4096].to_vec(), (64, 64), &Device::Cpu)
            .unwrap()
            .t()
            .unwrap();
        let want = m
            .gelu()
            .unwrap()
            .flatten_all()
            .unwrap()
            .to_vec1::<f32>()
            .unwrap();
        let got = gelu(&m)
            .unwrap()
            .flatten_all()
            .unwrap()
            .to_vec1::<f32>()
            .unwrap();
        assert_eq!(want, got);
    }
}
