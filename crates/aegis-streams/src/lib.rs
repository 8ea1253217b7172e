//! Keyed, counter-based random streams (design §4.1).
//!
//! Every random draw in AEGIS comes from a [`Stream`]: Philox 4x32-10 (Salmon et
//! al., SC'11) over a 64-bit key and a 128-bit counter. A stream is named by the
//! *meaning* of its draws — a purpose plus the identifying fields, e.g.
//! `env(task, seed)` or `policy(task, seed, policy_id, chunk, sample)` — never by
//! time, thread or call order. Two arms that ask for the same name get the same
//! numbers, which is what makes the factorial a common-random-number design.
//!
//! ```
//! use aegis_streams::{StreamKey, Stream};
//! use rand_core::RngCore;
//!
//! // The weak policy's flow-matching noise for chunk 7 of (task 3, seed 42):
//! let key = StreamKey::policy("spatial_03", 42, "weak", 7, 0);
//! let mut a: Stream = key.stream();
//! let mut b = StreamKey::policy("spatial_03", 42, "weak", 7, 0).stream();
//! assert_eq!(a.next_u64(), b.next_u64());
//!
//! // A different field gives an unrelated stream.
//! let mut c = StreamKey::policy("spatial_03", 42, "weak", 8, 0).stream();
//! assert_ne!(a.next_u64(), c.next_u64());
//! ```
//!
//! The block function is [`rand_philox::philox4x32_10`], checked here against the
//! published Random123 known-answer vectors. The key derivation (how a name
//! becomes a Philox key and counter) is ours and is documented on [`StreamKey`].

mod key;
mod stream;

pub use key::StreamKey;
pub use stream::Stream;

/// The Philox 4x32-10 block function: four output words for a 128-bit counter
/// and a 64-bit key. Re-exported so that other crates never need a second copy.
pub use rand_philox::philox4x32_10;
