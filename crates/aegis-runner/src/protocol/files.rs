//! Small file helpers of the run directory: JSON and text written atomically, hashes, host name.

use super::*;

pub(super) fn read_json(path: &Path) -> Result<Value> {
    let text = std::fs::read_to_string(path).map_err(|e| RunnerError::io(path, e))?;
    serde_json::from_str(&text)
        .map_err(|e| RunnerError::corrupt(path, format!("not valid JSON: {e}")))
}

pub(super) fn write_text(path: &Path, text: &str) -> Result<()> {
    if let Some(dir) = path.parent() {
        std::fs::create_dir_all(dir).map_err(|e| RunnerError::io(dir, e))?;
    }
    Ok(aegis_fs::write_atomic(path, text.as_bytes())?)
}

pub(super) fn write_json(path: &Path, v: &Value) -> Result<()> {
    write_text(
        path,
        &(serde_json::to_string_pretty(v).expect("JSON serialises") + "\n"),
    )
}

/// SHA-256 of a file, read in pieces (weights files run to gigabytes).
pub(crate) fn sha256_file(path: &Path) -> Result<String> {
    let mut file = std::fs::File::open(path).map_err(|e| RunnerError::io(path, e))?;
    let mut hasher = Sha256::new();
    std::io::copy(&mut file, &mut hasher).map_err(|e| RunnerError::io(path, e))?;
    Ok(hex(&hasher.finalize()))
}

/// An error in field `field` of the run's configuration file.
pub(super) fn config_error(run: &RunDir, field: &str, message: String) -> RunnerError {
    RunnerError::Config {
        file: run
            .root
            .join(super::run_dir::CONFIG_FILE)
            .display()
            .to_string(),
        field: field.into(),
        message,
    }
}

/// A gate file built elsewhere (`probe.pretrained`, `gate.thresholds`): it must
/// exist and, when the configuration pins one, have that SHA-256. Returns its
/// SHA-256; errors name the run's configuration and the field.
pub(super) fn pretrained_file(
    run: &RunDir,
    field: &str,
    source: &str,
    pinned: Option<&str>,
    hint: &str,
) -> Result<String> {
    let bad = |field: String, message: String| config_error(run, &field, message);
    let path = Path::new(source);
    if !path.is_file() {
        return Err(bad(field.into(), format!("{source} is not a file{hint}")));
    }
    let sha256 = sha256_file(path)?;
    if let Some(want) = pinned {
        if !want.eq_ignore_ascii_case(&sha256) {
            return Err(bad(
                format!("{field}_sha256"),
                format!("{source} has SHA-256 {sha256}, not {want}: refusing a file that is not the pinned one"),
            ));
        }
    }
    Ok(sha256)
}

/// The host name, for the run record.
pub fn host_name() -> String {
    std::env::var("HOSTNAME")
        .ok()
        .filter(|h| !h.is_empty())
        .or_else(|| {
            std::fs::read_to_string("/etc/hostname")
                .ok()
                .map(|s| s.trim().to_string())
        })
        .unwrap_or_else(|| "unknown".into())
}

/// Logs [`for_each_log`] reads ahead of the one its sink waits for: enough
/// to keep every reader busy, few enough that memory does not grow with the
/// grid.
const READ_AHEAD: usize = 1024;

/// Threads [`for_each_log`] reads on at least. A log written minutes ago may
/// no longer be in the page cache (a host that reclaims cold pages drops it),
/// and then its reader waits on the disk: on a 2-core KVM guest (ext4 on
/// virtio) `perf` found the readers of `aegis main`'s tables waiting on
/// page reads most of the time. More readers than cores keep the disk busy.
const MIN_READERS: usize = 8;

/// Reads the logs at `paths` on `threads` threads (at least [`MIN_READERS`]),
/// maps each on the thread that read it, and hands the results to `sink` in
/// the order of `paths`, on the calling thread, while the readers go on: the
/// same calls in the same order at any thread count, so what `sink` makes of
/// them does not depend on it. At most [`READ_AHEAD`] results wait for the
/// sink. The first error in path order is returned, and nothing from that
/// path on reaches `sink`.
pub(super) fn for_each_log<T: Send>(
    paths: &[PathBuf],
    threads: usize,
    map: impl Fn(&Path, EpisodeLog) -> Result<T> + Sync,
    sink: impl FnMut(T) -> Result<()>,
) -> Result<()> {
    read_in_order(paths, threads.max(MIN_READERS), READ_AHEAD, map, sink)
}

/// How far the sink of [`read_in_order`] has come, which the readers wait
/// on, and whether to read on.
#[derive(Default)]
struct Sunk {
    /// Results handed to the sink.
    count: usize,
    /// The sink is done (its error, its end or a panic): read no more.
    stop: bool,
}

type SunkGate = (std::sync::Mutex<Sunk>, std::sync::Condvar);

/// On drop (with `always`, or while its thread panics) tells every reader
/// to stop, so that no reader waits on a sink that is gone and the sink
/// does not wait on a reader that is.
struct StopReaders<'s> {
    gate: &'s SunkGate,
    always: bool,
}

impl Drop for StopReaders<'_> {
    fn drop(&mut self) {
        if self.always || std::thread::panicking() {
            let (sunk, woken) = self.gate;
            sunk.lock().unwrap_or_else(|p| p.into_inner()).stop = true;
            woken.notify_all();
        }
    }
}

/// [`for_each_log`] on `readers` threads, reading at most `ahead` logs
/// beyond the one the sink waits for.
///
/// Plain scoped threads rather than [`aegis_jobs::run`]: reading a log uses
/// no rayon, so the one-thread pool each of its workers builds is not needed.
fn read_in_order<T: Send>(
    paths: &[PathBuf],
    readers: usize,
    ahead: usize,
    map: impl Fn(&Path, EpisodeLog) -> Result<T> + Sync,
    mut sink: impl FnMut(T) -> Result<()>,
) -> Result<()> {
    use std::sync::atomic::{AtomicUsize, Ordering};
    let ahead = ahead.max(1);
    let next = AtomicUsize::new(0);
    let gate: SunkGate = Default::default();
    let (tx, rx) = std::sync::mpsc::channel::<(usize, Result<T>)>();
    let read = |tx: std::sync::mpsc::Sender<(usize, Result<T>)>| {
        let _stop = StopReaders {
            gate: &gate,
            always: false,
        };
        let mut reader = LogReader::new();
        // Each reader takes the next path until none is left or its own read
        // fails: every path before a failing one is read.
        loop {
            let i = next.fetch_add(1, Ordering::Relaxed);
            if i >= paths.len() {
                return;
            }
            let mut sunk = gate.0.lock().unwrap_or_else(|p| p.into_inner());
            while !sunk.stop && i >= sunk.count + ahead {
                sunk = gate.1.wait(sunk).unwrap_or_else(|p| p.into_inner());
            }
            if sunk.stop {
                return;
            }
            drop(sunk);
            let mut read_one = || map(&paths[i], reader.read(&paths[i])?);
            let out = read_one();
            let failed = out.is_err();
            if tx.send((i, out)).is_err() || failed {
                return;
            }
        }
    };
    std::thread::scope(|scope| {
        let handles: Vec<_> = (0..readers.clamp(1, paths.len().max(1)))
            .map(|_| {
                let tx = tx.clone();
                scope.spawn(|| read(tx))
            })
            .collect();
        // The readers hold the only senders left: `rx` ends once they have
        // all returned.
        drop(tx);
        let out = {
            let _stop = StopReaders {
                gate: &gate,
                always: true,
            };
            let mut held = std::collections::BTreeMap::new();
            let mut count = 0;
            (|| -> Result<()> {
                for (i, out) in &rx {
                    held.insert(i, out);
                    while let Some(out) = held.remove(&count) {
                        sink(out?)?;
                        count += 1;
                        gate.0.lock().unwrap_or_else(|p| p.into_inner()).count = count;
                        gate.1.notify_all();
                    }
                }
                Ok(())
            })()
        };
        // Only a reader's panic ends the readers before every log is sunk:
        // it is raised here.
        for h in handles {
            h.join().unwrap_or_else(|p| std::panic::resume_unwind(p));
        }
        out
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    /// `n` logs in `dir` whose seeds count from 0, in name order.
    fn logs(dir: &Path, n: u64) -> Vec<PathBuf> {
        (0..n)
            .map(|seed| {
                let log = EpisodeLog {
                    phase: "main".into(),
                    task: "t".into(),
                    arm: "A".into(),
                    seed,
                    horizon: 10,
                    ..EpisodeLog::default()
                };
                let path = dir.join(format!("{seed:04}.npz"));
                std::fs::write(&path, log.to_npz().unwrap()).unwrap();
                path
            })
            .collect()
    }

    /// The seeds `read_in_order` hands the sink, reading 16 ahead, and its outcome.
    fn seeds(paths: &[PathBuf], readers: usize) -> (Vec<u64>, Result<()>) {
        let mut seen = Vec::new();
        let out = read_in_order(
            paths,
            readers,
            16,
            |_, l| Ok(l.seed),
            |s| {
                seen.push(s);
                Ok(())
            },
        );
        (seen, out)
    }

    #[test]
    fn logs_reach_the_sink_in_path_order_at_any_thread_count() {
        let dir = tempfile::tempdir().unwrap();
        // Three times the 16 read ahead and part of a fourth.
        let paths = logs(dir.path(), 53);
        for readers in [1, 2, 7] {
            let (seen, out) = seeds(&paths, readers);
            out.unwrap();
            assert_eq!(seen, (0..53).collect::<Vec<_>>());
        }
    }

    #[test]
    fn the_first_unreadable_log_in_path_order_is_the_error_and_nothing_from_it_on_is_sunk() {
        let dir = tempfile::tempdir().unwrap();
        let paths = logs(dir.path(), 53);
        std::fs::write(&paths[40], b"not a log").unwrap();
        std::fs::write(&paths[45], b"not one either").unwrap();
        for readers in [1, 4] {
            let (seen, out) = seeds(&paths, readers);
            let e = out.unwrap_err();
            assert!(e.to_string().contains("0040.npz"), "{e}");
            assert_eq!(seen, (0..40).collect::<Vec<_>>());
        }
    }

    #[test]
    fn a_failing_sink_stops_the_readers_and_is_the_error() {
        let dir = tempfile::tempdir().unwrap();
        let paths = logs(dir.path(), 53);
        for readers in [1, 4] {
            let mut seen = Vec::new();
            let out = read_in_order(
                &paths,
                readers,
                4,
                |_, l| Ok(l.seed),
                |s| {
                    if s == 30 {
                        return Err(RunnerError::Order("the sink refuses seed 30".into()));
                    }
                    seen.push(s);
                    Ok(())
                },
            );
            assert!(out.unwrap_err().to_string().contains("seed 30"));
            assert_eq!(seen, (0..30).collect::<Vec<_>>());
        }
    }

    #[test]
    fn a_reader_that_panics_raises_its_panic_instead_of_hanging() {
        let dir = tempfile::tempdir().unwrap();
        let paths = logs(dir.path(), 53);
        for readers in [1, 4] {
            let caught = std::panic::catch_unwind(|| {
                read_in_order(
                    &paths,
                    readers,
                    4,
                    |_, l| {
                        assert!(l.seed != 20, "a map that panics on seed 20");
                        Ok(l.seed)
                    },
                    |_| Ok(()),
                )
            });
            let payload = caught.unwrap_err();
            let message = payload
                .downcast_ref::<&str>()
                .map(|m| m.to_string())
                .or_else(|| payload.downcast_ref::<String>().cloned())
                .unwrap_or_default();
            assert!(message.contains("seed 20"), "{message}");
        }
    }
}
