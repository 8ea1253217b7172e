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

/// Logs read per round of [`for_each_log`]: enough to keep every thread
/// busy, few enough that memory does not grow with the grid.
const READ_ROUND: usize = 1024;

/// Threads [`for_each_log`] reads on at least. A log written minutes ago may
/// no longer be in the page cache (a host that reclaims cold pages drops it),
/// and then its reader waits on the disk: on a 2-core KVM guest (ext4 on
/// virtio) `perf` found the readers of `aegis main`'s tables waiting on
/// page reads most of the time. More readers than cores keep the disk busy.
const MIN_READERS: usize = 8;

/// Reads the logs at `paths` on `threads` threads (at least [`MIN_READERS`]),
/// maps each on the thread that read it, and hands the results to `sink` in
/// the order of `paths`: the same calls in the same order at any thread
/// count, so what `sink` makes of them does not depend on it. At most
/// [`READ_ROUND`] results are held at a time. The first error in path order
/// is returned, and nothing from that path on reaches `sink`.
pub(super) fn for_each_log<T: Send>(
    paths: &[PathBuf],
    threads: usize,
    map: impl Fn(&Path, EpisodeLog) -> Result<T> + Sync,
    sink: impl FnMut(T) -> Result<()>,
) -> Result<()> {
    read_in_rounds(paths, threads.max(MIN_READERS), READ_ROUND, map, sink)
}

/// [`for_each_log`] on `readers` threads, `round` logs at a time.
///
/// Plain scoped threads rather than [`aegis_jobs::run`]: reading a log uses
/// no rayon, so the one-thread pool each of its workers builds is not needed.
fn read_in_rounds<T: Send>(
    paths: &[PathBuf],
    readers: usize,
    round: usize,
    map: impl Fn(&Path, EpisodeLog) -> Result<T> + Sync,
    mut sink: impl FnMut(T) -> Result<()>,
) -> Result<()> {
    use std::sync::atomic::{AtomicUsize, Ordering};
    for part in paths.chunks(round.max(1)) {
        let next = AtomicUsize::new(0);
        let read_one = |reader: &mut LogReader, i: usize| -> Result<T> {
            map(&part[i], reader.read(&part[i])?)
        };
        // Each reader takes the next path until none is left or its own
        // read fails: every path before a failing one is read.
        let mut mapped: Vec<(usize, Result<T>)> = std::thread::scope(|scope| {
            let handles: Vec<_> = (0..readers.clamp(1, part.len()))
                .map(|_| {
                    scope.spawn(|| {
                        let mut reader = LogReader::new();
                        let mut mine = Vec::new();
                        loop {
                            let i = next.fetch_add(1, Ordering::Relaxed);
                            if i >= part.len() {
                                return mine;
                            }
                            let out = read_one(&mut reader, i);
                            let failed = out.is_err();
                            mine.push((i, out));
                            if failed {
                                return mine;
                            }
                        }
                    })
                })
                .collect();
            handles
                .into_iter()
                .flat_map(|h| h.join().unwrap_or_else(|p| std::panic::resume_unwind(p)))
                .collect()
        });
        mapped.sort_unstable_by_key(|(i, _)| *i);
        for (_, t) in mapped {
            sink(t?)?;
        }
    }
    Ok(())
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

    /// The seeds `read_in_rounds` hands the sink, in rounds of 16, and its outcome.
    fn seeds(paths: &[PathBuf], readers: usize) -> (Vec<u64>, Result<()>) {
        let mut seen = Vec::new();
        let out = read_in_rounds(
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
        // Three rounds of 16 and part of a fourth.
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
}
