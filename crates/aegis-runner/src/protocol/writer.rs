//! A phase's log writer: one thread makes the runner threads' finished
//! episodes durable, so that no runner thread waits on the disk.
//!
//! Each episode's NPZ is flushed to disk before its rename, which costs
//! milliseconds per file. Done on the runner threads, that wait was where
//! the paper-size main factorial lost a tenth of its two cores
//! (BENCHMARKS.md, "The logs written off the runner threads"). The runner
//! threads now serialise a log and queue its bytes; this thread writes what
//! is queued in batches, flushing each file and then the directory once per
//! batch. The queue is bounded, so a slow disk holds the runner threads back
//! instead of filling memory. An episode counts as done (the progress bar,
//! a resumed run) only once its file is on disk: a kill loses at most the
//! queued episodes, which the resumed run runs again to the same bits.

use std::path::PathBuf;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::mpsc::{Receiver, SyncSender, TryRecvError};

use super::Progress;
use crate::error::{Result, RunnerError};

/// Finished episodes a runner thread may queue ahead of the disk.
const QUEUE: usize = 64;
/// Files written per directory flush at most.
const BATCH: usize = 32;

/// One finished episode's log: where it goes and its bytes.
pub(super) struct Finished {
    pub(super) path: PathBuf,
    pub(super) bytes: Vec<u8>,
}

/// The runner threads' side of the queue; clone it once per thread.
#[derive(Clone)]
pub(super) struct LogQueue(SyncSender<Finished>);

impl LogQueue {
    /// Queues a log for the writer; blocks while the queue is full.
    pub(super) fn send(&self, log: Finished) -> Result<()> {
        // A failed send hands the log back: the error takes its path from it.
        self.0.send(log).map_err(|unsent| {
            RunnerError::io(
                unsent.0.path,
                std::io::Error::other("the log writer stopped before this log was queued"),
            )
        })
    }
}

/// A queue and the writer's end of it.
pub(super) fn queue() -> (LogQueue, Receiver<Finished>) {
    let (tx, rx) = std::sync::mpsc::sync_channel(QUEUE);
    (LogQueue(tx), rx)
}

/// Writes every queued log until all senders are gone; each file written
/// counts one episode on `progress`. On the first failed write it sets
/// `stop` (the runner threads take no new jobs), drops what is still
/// queued unwritten, and returns that error once the senders are gone.
pub(super) fn write_queued(
    logs: Receiver<Finished>,
    stop: &AtomicBool,
    progress: &dyn Progress,
) -> Result<()> {
    let mut failed: Option<RunnerError> = None;
    while let Ok(first) = logs.recv() {
        let mut batch = vec![first];
        while batch.len() < BATCH {
            match logs.try_recv() {
                Ok(log) => batch.push(log),
                Err(TryRecvError::Empty | TryRecvError::Disconnected) => break,
            }
        }
        if failed.is_some() {
            continue;
        }
        let files = batch.iter().map(|f| (f.path.as_path(), f.bytes.as_slice()));
        match aegis_fs::write_atomic_all(files) {
            Ok(()) => batch.iter().for_each(|_| progress.episode()),
            Err(e) => {
                stop.store(true, Ordering::SeqCst);
                failed = Some(e.into());
            }
        }
    }
    failed.map_or(Ok(()), Err)
}

#[cfg(test)]
mod tests {
    use std::sync::atomic::AtomicUsize;

    use super::*;

    #[derive(Default)]
    struct Count(AtomicUsize);

    impl Progress for Count {
        fn start(&self, _: &str, _: usize, _: usize, _: usize) {}
        fn episode(&self) {
            self.0.fetch_add(1, Ordering::SeqCst);
        }
        fn note(&self, _: &str) {}
        fn finish(&self, _: &str) {}
    }

    fn log(path: PathBuf, bytes: &[u8]) -> Finished {
        Finished {
            path,
            bytes: bytes.to_vec(),
        }
    }

    #[test]
    fn every_queued_log_is_written_and_counted() {
        let dir = tempfile::tempdir().unwrap();
        let (tx, rx) = queue();
        let (stop, count) = (AtomicBool::new(false), Count::default());
        std::thread::scope(|s| {
            let writer = s.spawn(|| write_queued(rx, &stop, &count));
            for t in 0..3 {
                let tx = tx.clone();
                let dir = dir.path();
                s.spawn(move || {
                    for i in 0..100 {
                        let name = format!("t{t}_{i}.npz");
                        tx.send(log(dir.join(name), &[t as u8; 300])).unwrap();
                    }
                });
            }
            drop(tx);
            writer.join().unwrap().unwrap();
        });
        assert_eq!(count.0.load(Ordering::SeqCst), 300);
        assert!(!stop.load(Ordering::SeqCst));
        let names: Vec<_> = std::fs::read_dir(dir.path()).unwrap().collect();
        assert_eq!(names.len(), 300);
        assert_eq!(
            std::fs::read(dir.path().join("t2_99.npz")).unwrap(),
            [2u8; 300]
        );
    }

    #[test]
    fn a_failed_write_stops_the_phase_and_is_returned_without_blocking_senders() {
        let dir = tempfile::tempdir().unwrap();
        let missing = dir.path().join("no-such-dir");
        let (tx, rx) = queue();
        let (stop, count) = (AtomicBool::new(false), Count::default());
        let err = std::thread::scope(|s| {
            let writer = s.spawn(|| write_queued(rx, &stop, &count));
            tx.send(log(missing.join("a.npz"), b"x")).unwrap();
            // Far more than the queue holds: the writer keeps draining after
            // its failure, so none of these sends blocks for ever.
            for i in 0..(4 * QUEUE) {
                tx.send(log(dir.path().join(format!("{i}.npz")), b"y"))
                    .unwrap();
            }
            drop(tx);
            writer.join().unwrap().unwrap_err()
        });
        assert!(stop.load(Ordering::SeqCst));
        assert!(err.to_string().contains("no-such-dir"), "{err}");
        assert_eq!(count.0.load(Ordering::SeqCst), 0);
    }
}
