//! A Philox 4x32-10 stream as a `rand_core` generator.

use rand_core::{impls, RngCore};

use crate::philox4x32_10;

/// One random stream: the blocks `philox4x32_10([lo(i), hi(i), c2, c3], key)`
/// for `i = 0, 1, 2, …`, read word by word in order (word 0 of block 0 first).
///
/// `next_u64` joins two consecutive words, the first as the low half;
/// `fill_bytes` writes words little-endian. A stream has 2⁶⁴ blocks; it wraps
/// after that (no experiment draws 2⁶⁶ words from one name).
#[derive(Clone, Debug)]
pub struct Stream {
    key: [u32; 2],
    counter_high: [u32; 2],
    block: u64,
    buffer: [u32; 4],
    /// Next word of `buffer` to hand out; 4 means the buffer is spent.
    used: usize,
}

impl Stream {
    /// A stream from a raw Philox key and the two high counter words.
    /// Most callers name streams with [`crate::StreamKey`] instead.
    pub fn from_parts(key: [u32; 2], counter_high: [u32; 2]) -> Self {
        Stream {
            key,
            counter_high,
            block: 0,
            buffer: [0; 4],
            used: 4,
        }
    }

    /// Moves to the start of block `block` (four words per block).
    pub fn seek_block(&mut self, block: u64) {
        self.block = block;
        self.used = 4;
    }

    /// The index of the block the next word comes from.
    pub fn block_position(&self) -> u64 {
        if self.used == 4 {
            self.block
        } else {
            self.block.wrapping_sub(1)
        }
    }

    /// The next 32-bit word.
    pub fn next_word(&mut self) -> u32 {
        if self.used == 4 {
            let c = self.block;
            self.buffer = philox4x32_10(
                [
                    c as u32,
                    (c >> 32) as u32,
                    self.counter_high[0],
                    self.counter_high[1],
                ],
                self.key,
            );
            self.block = self.block.wrapping_add(1);
            self.used = 0;
        }
        let word = self.buffer[self.used];
        self.used += 1;
        word
    }

    /// A uniform `f64` in the open interval (0, 1): `(j + ½)·2⁻⁵²` for 52 random
    /// bits `j`, so the extremes are `2⁻⁵³` and `1 − 2⁻⁵³`, both exactly
    /// representable (safe under `ln`, never 0 or 1).
    pub fn next_open01(&mut self) -> f64 {
        let bits = self.next_u64() >> 12;
        (bits as f64 + 0.5) * (1.0 / (1u64 << 52) as f64)
    }

    /// A uniform integer in `0..n` without modulo bias (Lemire's multiply-shift
    /// with rejection). Panics if `n == 0`.
    pub fn next_below(&mut self, n: u64) -> u64 {
        assert!(n > 0, "next_below(0)");
        let mut product = (self.next_u64() as u128) * (n as u128);
        // The threshold 2^64 mod n is below n, so a low half ≥ n is accepted
        // without computing it: the division runs with probability n/2^64.
        if (product as u64) < n {
            let threshold = n.wrapping_neg() % n;
            while (product as u64) < threshold {
                product = (self.next_u64() as u128) * (n as u128);
            }
        }
        (product >> 64) as u64
    }

    /// As [`Stream::next_below`] for `n < 2³²`, from one 32-bit word (twice as
    /// fast; a different sequence from `next_below`). Panics if `n == 0`.
    pub fn next_below_u32(&mut self, n: u32) -> u32 {
        assert!(n > 0, "next_below_u32(0)");
        let mut product = (self.next_word() as u64) * (n as u64);
        // As in `next_below`: the threshold 2^32 mod n is computed only when
        // the low half falls below n.
        if (product as u32) < n {
            let threshold = n.wrapping_neg() % n;
            while (product as u32) < threshold {
                product = (self.next_word() as u64) * (n as u64);
            }
        }
        (product >> 32) as u32
    }

    /// A standard normal draw by Box–Muller from two [`Stream::next_open01`]
    /// uniforms `u, v`: `√(−2 ln u) · cos(2πv)` (the sine half is discarded so
    /// that every draw consumes exactly four words).
    pub fn next_normal(&mut self) -> f64 {
        let (u, v) = (self.next_open01(), self.next_open01());
        (-2.0 * u.ln()).sqrt() * (std::f64::consts::TAU * v).cos()
    }
}

impl RngCore for Stream {
    fn next_u32(&mut self) -> u32 {
        self.next_word()
    }

    fn next_u64(&mut self) -> u64 {
        let lo = self.next_word() as u64;
        let hi = self.next_word() as u64;
        lo | (hi << 32)
    }

    fn fill_bytes(&mut self, dst: &mut [u8]) {
        impls::fill_bytes_via_next(self, dst)
    }
}
