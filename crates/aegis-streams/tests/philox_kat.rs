//! Philox 4x32-10 against the published Random123 known-answer vectors
//! (Random123 1.14, `examples/kat_vectors`, lines `philox4x32 10 ...`).

use aegis_streams::{philox4x32_10, Stream, StreamKey};
use rand_core::RngCore;

#[test]
fn random123_kat_zero() {
    assert_eq!(
        philox4x32_10([0, 0, 0, 0], [0, 0]),
        [0x6627e8d5, 0xe169c58d, 0xbc57ac4c, 0x9b00dbd8]
    );
}

#[test]
fn random123_kat_all_ones() {
    assert_eq!(
        philox4x32_10([u32::MAX; 4], [u32::MAX; 2]),
        [0x408f276d, 0x41c83b0e, 0xa20bc7c6, 0x6d5451fd]
    );
}

#[test]
fn random123_kat_pi_digits() {
    assert_eq!(
        philox4x32_10(
            [0x243f6a88, 0x85a308d3, 0x13198a2e, 0x03707344],
            [0xa4093822, 0x299f31d0]
        ),
        [0xd16cfe09, 0x94fdcceb, 0x5001e420, 0x24126ea1]
    );
}

#[test]
fn stream_block_zero_is_the_block_function_at_counter_zero() {
    let mut s = Stream::from_parts([0, 0], [0, 0]);
    let words: Vec<u32> = (0..4).map(|_| s.next_u32()).collect();
    assert_eq!(words, vec![0x6627e8d5, 0xe169c58d, 0xbc57ac4c, 0x9b00dbd8]);
}

#[test]
fn stream_carries_into_the_high_block_word() {
    // Block 2^32 - 1 then block 2^32: the low counter word wraps into word 1.
    let mut s = Stream::from_parts([7, 9], [11, 13]);
    s.seek_block(u32::MAX as u64);
    let a: Vec<u32> = (0..4).map(|_| s.next_u32()).collect();
    let b: Vec<u32> = (0..4).map(|_| s.next_u32()).collect();
    assert_eq!(a, philox4x32_10([u32::MAX, 0, 11, 13], [7, 9]).to_vec());
    assert_eq!(b, philox4x32_10([0, 1, 11, 13], [7, 9]).to_vec());
}

#[test]
fn u64_joins_two_words_low_first() {
    let mut words = Stream::from_parts([1, 2], [3, 4]);
    let mut longs = Stream::from_parts([1, 2], [3, 4]);
    let lo = words.next_u32() as u64;
    let hi = words.next_u32() as u64;
    assert_eq!(longs.next_u64(), lo | (hi << 32));
}

#[test]
fn fill_bytes_matches_little_endian_words() {
    let mut a = StreamKey::env("t", 3).stream();
    let mut b = StreamKey::env("t", 3).stream();
    let mut bytes = [0u8; 16];
    a.fill_bytes(&mut bytes);
    let mut expect = Vec::new();
    for _ in 0..4 {
        expect.extend_from_slice(&b.next_u32().to_le_bytes());
    }
    assert_eq!(bytes.to_vec(), expect);
}

#[test]
fn seek_reproduces_a_later_block() {
    let mut a = StreamKey::arm("t", 1, "C").stream();
    let all: Vec<u32> = (0..40).map(|_| a.next_u32()).collect();
    let mut b = StreamKey::arm("t", 1, "C").stream();
    b.seek_block(5);
    let tail: Vec<u32> = (0..20).map(|_| b.next_u32()).collect();
    assert_eq!(&all[20..], &tail[..]);
}

#[test]
fn open01_never_hits_the_ends() {
    let mut s = StreamKey::new("t").stream();
    for _ in 0..10_000 {
        let u = s.next_open01();
        assert!(u > 0.0 && u < 1.0, "{u}");
    }
}

#[test]
fn normals_have_unit_moments() {
    // 200k draws: the standard errors of the mean and variance are ~0.0022 and ~0.0032.
    const N: usize = 200_000;
    const TOLERANCE: f64 = 0.015;
    let mut s = StreamKey::new("normal-moments").stream();
    let draws: Vec<f64> = (0..N).map(|_| s.next_normal()).collect();
    let mean = draws.iter().sum::<f64>() / N as f64;
    let var = draws.iter().map(|x| (x - mean).powi(2)).sum::<f64>() / (N - 1) as f64;
    assert!(mean.abs() < TOLERANCE, "mean {mean}");
    assert!((var - 1.0).abs() < TOLERANCE, "variance {var}");
    // Each draw consumes exactly two u64s (four words).
    let mut t = StreamKey::new("normal-moments").stream();
    t.next_normal();
    assert_eq!(t.block_position(), 1);
}

#[test]
fn below_is_in_range_and_roughly_uniform() {
    const N: usize = 60_000;
    let mut s = StreamKey::new("below").stream();
    let mut counts = [0usize; 6];
    for _ in 0..N {
        let v = s.next_below(6);
        assert!(v < 6);
        counts[v as usize] += 1;
    }
    // Each count ~ Binomial(60000, 1/6): sd ≈ 91; allow 5 sd.
    for c in counts {
        assert!((c as f64 - 10_000.0).abs() < 460.0, "{counts:?}");
    }
    assert_eq!(s.next_below(1), 0);
}

#[test]
fn below_u32_is_in_range_and_roughly_uniform() {
    let mut s = StreamKey::new("below32").stream();
    let mut counts = [0usize; 5];
    for _ in 0..50_000 {
        counts[s.next_below_u32(5) as usize] += 1;
    }
    // Each ~ Binomial(50000, 0.2): sd ≈ 89; allow 5 sd.
    for c in counts {
        assert!((c as f64 - 10_000.0).abs() < 450.0, "{counts:?}");
    }
}
