//! Turning a stream's name into a Philox key and counter block.

use crate::{philox4x32_10, Stream};

/// Fixed key of the absorbing permutation ("AEGI", "S-v1" in ASCII).
const ABSORB_KEY: [u32; 2] = [0x4145_4749, 0x532d_7631];
/// Initial absorbing state ("aegis-streams-v1" in ASCII).
const ABSORB_IV: [u32; 4] = [0x6165_6769, 0x732d_7374, 0x7265_616d, 0x732d_7631];

const TAG_PURPOSE: u64 = 1;
const TAG_STR: u64 = 2;
const TAG_U64: u64 = 3;
const TAG_I64: u64 = 4;

/// The name of a random stream: a purpose and the fields that identify it.
///
/// # Derivation (stable across versions; changing it changes every experiment)
///
/// The name is encoded as a sequence of 64-bit words — for each field a tag word
/// (purpose, string, u64, i64), then for strings the byte length and the bytes in
/// little-endian 8-byte words (zero-padded), for integers the value — and
/// absorbed into a 128-bit state `s` (initially `ABSORB_IV`) one word `w` at a
/// time: `s ← philox4x32_10([s0 ^ lo(w), s1 ^ hi(w), s2, s3], ABSORB_KEY)`.
/// Philox with a fixed key is a permutation of 128-bit blocks, so this is a
/// CBC-style chain with 64 bits of capacity; the tags and lengths make the
/// encoding prefix-free, so distinct names give distinct inputs. The final state
/// gives the stream's key `(s0, s1)` and the high counter words `(s2, s3)`;
/// block `i` of the stream is `philox4x32_10([lo(i), hi(i), s2, s3], (s0, s1))`.
///
/// This is hand-written because no crate derives Philox keys from structured
/// names; it is a few lines over the block function.
#[derive(Clone, Debug, PartialEq, Eq, Hash)]
pub struct StreamKey {
    state: [u32; 4],
}

impl StreamKey {
    /// Starts a name with its purpose (`"env"`, `"policy"`, `"arm"`, …).
    pub fn new(purpose: &str) -> Self {
        let key = StreamKey { state: ABSORB_IV };
        key.absorb(TAG_PURPOSE).absorb_bytes(purpose.as_bytes())
    }

    /// Appends a string field (a task name, a policy id, an arm).
    #[must_use]
    pub fn with_str(self, field: &str) -> Self {
        self.absorb(TAG_STR).absorb_bytes(field.as_bytes())
    }

    /// Appends an unsigned integer field (a seed, a chunk index, a sample index).
    #[must_use]
    pub fn with_u64(self, field: u64) -> Self {
        self.absorb(TAG_U64).absorb(field)
    }

    /// Appends a signed integer field.
    #[must_use]
    pub fn with_i64(self, field: i64) -> Self {
        self.absorb(TAG_I64).absorb(field as u64)
    }

    /// `env(task, seed)`: scene layout, initial state, physics noise.
    pub fn env(task: &str, seed: u64) -> Self {
        StreamKey::new("env").with_str(task).with_u64(seed)
    }

    /// `policy(task, seed, policy_id, chunk, sample)`: flow-matching noise of one
    /// policy call. The weak policy's noise at chunk `c` is the same in every arm.
    pub fn policy(task: &str, seed: u64, policy_id: &str, chunk: u64, sample: u64) -> Self {
        StreamKey::new("policy")
            .with_str(task)
            .with_u64(seed)
            .with_str(policy_id)
            .with_u64(chunk)
            .with_u64(sample)
    }

    /// `arm(task, seed, arm)`: an arm's own draws (C/D fire times, HELM replans).
    pub fn arm(task: &str, seed: u64, arm: &str) -> Self {
        StreamKey::new("arm")
            .with_str(task)
            .with_u64(seed)
            .with_str(arm)
    }

    /// The Philox key of this stream.
    pub fn philox_key(&self) -> [u32; 2] {
        [self.state[0], self.state[1]]
    }

    /// The two high counter words of this stream (the low two count blocks).
    pub fn counter_high(&self) -> [u32; 2] {
        [self.state[2], self.state[3]]
    }

    /// Opens the stream at its first block.
    pub fn stream(&self) -> Stream {
        Stream::from_parts(self.philox_key(), self.counter_high())
    }

    fn absorb(mut self, word: u64) -> Self {
        let s = self.state;
        self.state = philox4x32_10(
            [s[0] ^ word as u32, s[1] ^ (word >> 32) as u32, s[2], s[3]],
            ABSORB_KEY,
        );
        self
    }

    fn absorb_bytes(self, bytes: &[u8]) -> Self {
        let mut key = self.absorb(bytes.len() as u64);
        for chunk in bytes.chunks(8) {
            let mut word = [0u8; 8];
            word[..chunk.len()].copy_from_slice(chunk);
            key = key.absorb(u64::from_le_bytes(word));
        }
        key
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn field_boundaries_are_part_of_the_name() {
        // "ab" + "c" must not collide with "a" + "bc", nor a string with an integer.
        let a = StreamKey::new("p").with_str("ab").with_str("c");
        let b = StreamKey::new("p").with_str("a").with_str("bc");
        assert_ne!(a, b);
        let c = StreamKey::new("p").with_u64(0);
        let d = StreamKey::new("p").with_str("");
        assert_ne!(c, d);
        let e = StreamKey::new("p").with_u64(5);
        let f = StreamKey::new("p").with_i64(5);
        assert_ne!(e, f);
    }

    #[test]
    fn zero_padding_does_not_alias_explicit_zero_bytes() {
        let a = StreamKey::new("p").with_str("x");
        let b = StreamKey::new("p").with_str("x\0");
        assert_ne!(a, b);
    }

    #[test]
    fn purposes_separate_otherwise_equal_fields() {
        assert_ne!(StreamKey::env("t", 1), StreamKey::arm("t", 1, ""));
        assert_ne!(
            StreamKey::new("env").with_str("t").with_u64(1).philox_key(),
            StreamKey::new("arm").with_str("t").with_u64(1).philox_key()
        );
    }

    /// Pins the derivation: if this changes, every recorded experiment changes.
    #[test]
    fn derivation_is_frozen() {
        let key = StreamKey::env("spatial_00", 0);
        let mut first = key.stream();
        let words: Vec<u32> = (0..4).map(|_| first.next_word()).collect();
        assert_eq!(words, FROZEN_ENV_SPATIAL00_SEED0.to_vec());
    }

    const FROZEN_ENV_SPATIAL00_SEED0: [u32; 4] =
        [0xc1f3_a905, 0x4366_b2e2, 0x8a93_ec74, 0xb700_8fb4];
}
