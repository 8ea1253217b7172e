//! How a phase reports progress, and how it runs (`RunOptions`).

use super::*;

/// Reports progress; the binary draws a bar, tests stay silent.
pub trait Progress: Sync {
    /// A phase starts with `total` episodes (`per_cell` per cell) of which `done` are already complete.
    fn start(&self, phase: &str, total: usize, done: usize, per_cell: usize);
    /// One more episode finished.
    fn episode(&self);
    /// A message (a re-run corrupt file, a skipped product).
    fn note(&self, message: &str);
    /// The phase ended.
    fn finish(&self, phase: &str);
}

/// No output.
pub struct Silent;

impl Progress for Silent {
    fn start(&self, _: &str, _: usize, _: usize, _: usize) {}
    fn episode(&self) {}
    fn note(&self, _: &str) {}
    fn finish(&self, _: &str) {}
}

/// How a phase runs.
#[derive(Clone, Copy, Debug)]
pub struct RunOptions {
    /// The shard of the grid this process owns.
    pub shard: Shard,
    /// Worker threads (results do not depend on it).
    pub threads: usize,
    /// The draw (a re-roll of every cell with fresh policy noise).
    pub draw: u64,
    /// Stop after this many new episodes (for tests of interrupted runs); `None`: all.
    pub stop_after: Option<usize>,
    /// Run the arms of a cell on one thread and share their policy passes on
    /// bit-identical observations (logs do not depend on it).
    pub share_prefixes: bool,
    /// Lockstep lanes per worker thread: episodes in flight together, their
    /// policy passes batched (logs do not depend on it). `None`: the weak
    /// policy's preferred batch; `Some(1)`: one episode at a time.
    pub batch: Option<usize>,
}

impl Default for RunOptions {
    fn default() -> Self {
        RunOptions {
            shard: Shard::ALL,
            threads: std::thread::available_parallelism().map_or(1, |n| n.get()),
            draw: 0,
            stop_after: None,
            share_prefixes: true,
            batch: None,
        }
    }
}
