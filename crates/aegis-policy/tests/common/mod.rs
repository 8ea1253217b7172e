//! Comparing a lane function with the platform's scalar one, bit for bit.

#![allow(dead_code)]

/// A mismatch: the input, the scalar result, the lanes' result.
pub type Mismatch = (f32, f32, f32);

/// The inputs of `xs` where `lanes` (in place) and `scalar` differ; NaN
/// matches NaN.
pub fn differences(
    xs: &[f32],
    lanes: impl Fn(&mut [f32]),
    scalar: impl Fn(f32) -> f32,
) -> Vec<Mismatch> {
    let mut ours = xs.to_vec();
    lanes(&mut ours);
    xs.iter()
        .zip(&ours)
        .map(|(x, y)| (*x, scalar(*x), *y))
        .filter(|(_, want, y)| want.to_bits() != y.to_bits() && !(want.is_nan() && y.is_nan()))
        .collect()
}

/// [`differences`] on every input bit pattern `start, start + stride, ...`.
pub fn mismatches(
    start: u64,
    stride: u64,
    lanes: impl Fn(&mut [f32]),
    scalar: impl Fn(f32) -> f32,
) -> Vec<Mismatch> {
    let mut bad = Vec::new();
    let mut buf = Vec::with_capacity(1 << 16);
    let mut bits = start;
    while bits < 1 << 32 {
        buf.clear();
        while bits < 1 << 32 && buf.len() < 1 << 16 {
            buf.push(f32::from_bits(bits as u32));
            bits += stride;
        }
        bad.extend(differences(&buf, &lanes, &scalar));
    }
    bad
}

/// Fails with the count and the first few mismatches.
pub fn assert_none(bad: &[Mismatch]) {
    let first = &bad[..bad.len().min(5)];
    assert!(bad.is_empty(), "{} mismatches, first {first:?}", bad.len());
}
