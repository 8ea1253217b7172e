//! The lane `exp` against glibc's `expf`.
//!
//! Where the CPU has FMA and AVX2, glibc runs its FMA build of `expf`, which
//! the lanes reproduce: they must give `f32::exp`'s bits exactly, which keeps
//! inference's softmax, and every log, what it was through candle's. Other
//! C libraries round differently, and other CPUs take `f32::exp` itself, so
//! these comparisons run on glibc with FMA only.

#[cfg(all(target_os = "linux", target_env = "gnu", target_arch = "x86_64"))]
mod common;

#[cfg(all(target_os = "linux", target_env = "gnu", target_arch = "x86_64"))]
mod glibc {
    use aegis_policy::exp::exp_in_place;

    use crate::common::{assert_none, Mismatch};

    fn has_fma() -> bool {
        std::arch::is_x86_feature_detected!("avx2") && std::arch::is_x86_feature_detected!("fma")
    }

    fn mismatches(start: u64, stride: u64) -> Vec<Mismatch> {
        crate::common::mismatches(start, stride, exp_in_place, f32::exp)
    }

    #[test]
    fn exp_matches_glibc_on_a_sample_of_every_range() {
        if !has_fma() {
            return;
        }
        // Every 4099th bit pattern, both signs, every exponent.
        assert_none(&mismatches(0, 4099));
    }

    #[test]
    fn exp_matches_glibc_on_softmax_arguments() {
        if !has_fma() {
            return;
        }
        // Softmax takes exp(v − max) ≤ 1: every non-positive float from −0
        // down to −88.02 (the table path's end), then the blocks past it.
        let first = (-0.0f32).to_bits() as u64;
        let last = (-90.0f32).to_bits() as u64;
        let mut xs: Vec<f32> = (first..=last)
            .step_by(7)
            .map(|b| f32::from_bits(b as u32))
            .collect();
        // A block that mixes the table path and glibc's underflow path.
        xs.extend([-1.0, -87.9, -88.1, -100.0, -103.5, -104.0, -0.5, -2.0, -3.0]);
        let mut ours = xs.clone();
        exp_in_place(&mut ours);
        for (x, y) in xs.iter().zip(&ours) {
            assert_eq!(x.exp().to_bits(), y.to_bits(), "exp({x:e})");
        }
    }

    #[test]
    #[ignore = "all 2^32 inputs: about a minute in release"]
    fn exp_matches_glibc_on_every_input() {
        if !has_fma() {
            return;
        }
        assert_none(&mismatches(0, 1));
    }
}
