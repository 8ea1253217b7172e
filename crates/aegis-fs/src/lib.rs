//! Durable atomic file writes, shared by everything that persists an artefact:
//! probes and their sidecars, episode logs, cell tables, reports and weights.
//!
//! A reader, or a run resumed after a crash or a kill, sees either the old file
//! or the complete new one, never a prefix: the bytes go to a uniquely named
//! temporary file in the same directory (so the rename stays on one file
//! system), are flushed to disk, and the file is renamed over the target. On
//! Unix the directory is then flushed too, so the rename itself survives a
//! power loss.

use std::io::Write;
use std::path::{Path, PathBuf};

/// A failed write, naming the file it was for. The OS error is part of the
/// message and not repeated as a source, so an error chain prints it once.
#[derive(Debug, thiserror::Error)]
#[error("{}: {io}", path.display())]
pub struct WriteError {
    /// The file that was being written.
    pub path: PathBuf,
    /// What the operating system said.
    pub io: std::io::Error,
}

/// Writes `bytes` to `path` atomically and durably (see the crate docs). The
/// parent directory must exist. On error the target is unchanged and no
/// temporary file is left behind.
pub fn write_atomic(path: &Path, bytes: &[u8]) -> Result<(), WriteError> {
    let mut w = AtomicWriter::create(path)?;
    w.write(bytes)?;
    w.commit()
}

/// Whether `file_name` is a temporary file a writer of this crate left behind
/// when it was killed before its rename (`.NAME.RANDOM.tmp`). Also matches the
/// `.NAME.tmp-PID` names that earlier releases used for streamed tables, so a
/// run directory written by one of those is still swept clean.
pub fn is_temporary(file_name: &str) -> bool {
    file_name.starts_with('.') && (file_name.ends_with(".tmp") || file_name.contains(".tmp-"))
}

/// The temporary file for target `name` in `dir`. `tempfile` creates it with
/// O_EXCL under a random name, so two writers (threads or processes) never
/// share one; dropping it on an error path removes it. Its name always
/// satisfies [`is_temporary`]. It is created with mode 0666 less the process's
/// umask, as `File::create` would make the target, not tempfile's private
/// 0600: the committed file is an output for others to read.
fn temporary_for(dir: &Path, name: &std::ffi::OsStr) -> std::io::Result<tempfile::NamedTempFile> {
    let prefix = format!(".{}.", name.to_string_lossy());
    let mut builder = tempfile::Builder::new();
    builder.prefix(&prefix).suffix(".tmp");
    #[cfg(unix)]
    {
        use std::os::unix::fs::PermissionsExt;
        builder.permissions(std::fs::Permissions::from_mode(0o666));
    }
    builder.tempfile_in(dir)
}

fn split(path: &Path) -> Result<(&std::ffi::OsStr, &Path), WriteError> {
    let name = path.file_name().ok_or_else(|| WriteError {
        path: path.to_path_buf(),
        io: std::io::Error::new(std::io::ErrorKind::InvalidInput, "not a file name"),
    })?;
    let dir = match path.parent() {
        Some(p) if !p.as_os_str().is_empty() => p,
        _ => Path::new("."),
    };
    Ok((name, dir))
}

/// A file written in pieces (a table streamed row by row), then committed
/// with the same guarantees as [`write_atomic`]: until [`AtomicWriter::commit`]
/// the target is untouched, and dropping the writer removes its temporary.
pub struct AtomicWriter {
    path: PathBuf,
    dir: PathBuf,
    out: std::io::BufWriter<tempfile::NamedTempFile>,
}

impl AtomicWriter {
    /// Starts writing `path`; its parent directory must exist.
    pub fn create(path: &Path) -> Result<AtomicWriter, WriteError> {
        let (name, dir) = split(path)?;
        let tmp = temporary_for(dir, name).map_err(|io| WriteError {
            path: path.to_path_buf(),
            io,
        })?;
        Ok(AtomicWriter {
            path: path.to_path_buf(),
            dir: dir.to_path_buf(),
            out: std::io::BufWriter::new(tmp),
        })
    }

    /// Writes one line (`text` and a newline).
    pub fn line(&mut self, text: &str) -> Result<(), WriteError> {
        writeln!(self.out, "{text}").map_err(|io| self.fail(io))
    }

    /// Writes `bytes` as they are.
    pub fn write(&mut self, bytes: &[u8]) -> Result<(), WriteError> {
        self.out.write_all(bytes).map_err(|io| self.fail(io))
    }

    fn fail(&self, io: std::io::Error) -> WriteError {
        WriteError {
            path: self.path.clone(),
            io,
        }
    }

    /// Flushes everything to disk, renames the file over the target and (on
    /// Unix) flushes the directory, so the rename survives a power loss.
    ///
    /// When the target already holds exactly these bytes it is left as it is,
    /// modification time included, and the temporary is removed: re-deriving
    /// an artefact that did not change (a finished run asked to run again)
    /// changes nothing on disk.
    pub fn commit(self) -> Result<(), WriteError> {
        let path = self.path.clone();
        if let Some(dir) = self.rename()? {
            sync_dir(&dir).map_err(|io| WriteError { path, io })?;
        }
        Ok(())
    }

    /// Everything [`AtomicWriter::commit`] does but the directory's flush:
    /// the directory the file was renamed into, or `None` when the target
    /// already held these bytes and nothing was renamed.
    fn rename(self) -> Result<Option<PathBuf>, WriteError> {
        let AtomicWriter { path, dir, out } = self;
        let fail = |io| WriteError {
            path: path.clone(),
            io,
        };
        let mut tmp = out.into_inner().map_err(|e| fail(e.into_error()))?;
        if same_bytes(tmp.as_file_mut(), &path) {
            tmp.close().map_err(fail)?;
            return Ok(None);
        }
        tmp.as_file().sync_all().map_err(fail)?;
        tmp.persist(&path).map_err(|e| fail(e.error))?;
        Ok(Some(dir))
    }
}

/// Writes each `(path, bytes)` as [`write_atomic`] does, with one difference:
/// every directory is flushed once, after the renames of all its files, not
/// once per file. A batch of episode logs in one directory costs one
/// directory flush. It stops at the first error, which names its file (or,
/// for a flush, the directory); files renamed before it are complete, and
/// only their directory entries may not have reached the disk.
pub fn write_atomic_all<'a>(
    files: impl IntoIterator<Item = (&'a Path, &'a [u8])>,
) -> Result<(), WriteError> {
    let mut dirs: Vec<PathBuf> = Vec::new();
    for (path, bytes) in files {
        let mut w = AtomicWriter::create(path)?;
        w.write(bytes)?;
        if let Some(dir) = w.rename()? {
            if !dirs.contains(&dir) {
                dirs.push(dir);
            }
        }
    }
    for dir in dirs {
        sync_dir(&dir).map_err(|io| WriteError { path: dir, io })?;
    }
    Ok(())
}

/// Flushes a directory's entries (a rename in it) to disk; nothing to do
/// off Unix, where a directory cannot be opened as a file.
fn sync_dir(dir: &Path) -> std::io::Result<()> {
    #[cfg(unix)]
    std::fs::File::open(dir)?.sync_all()?;
    #[cfg(not(unix))]
    let _ = dir;
    Ok(())
}

/// Whether the file at `target` exists and holds the same bytes as `written`
/// (read from its start; the cursor is left wherever the comparison stopped).
/// Any error while comparing counts as a difference, so the write goes ahead.
fn same_bytes(written: &mut std::fs::File, target: &Path) -> bool {
    compare(written, target).unwrap_or(false)
}

fn compare(written: &mut std::fs::File, target: &Path) -> std::io::Result<bool> {
    use std::io::{Read, Seek};
    let Ok(meta) = std::fs::metadata(target) else {
        return Ok(false);
    };
    if !meta.is_file() || meta.len() != written.metadata()?.len() {
        return Ok(false);
    }
    let mut old = std::io::BufReader::new(std::fs::File::open(target)?);
    written.seek(std::io::SeekFrom::Start(0))?;
    let mut new = std::io::BufReader::new(written);
    let (mut a, mut b) = ([0u8; 8192], [0u8; 8192]);
    loop {
        let n = new.read(&mut a)?;
        if n == 0 {
            return Ok(true);
        }
        old.read_exact(&mut b[..n])?;
        if a[..n] != b[..n] {
            return Ok(false);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn names(dir: &Path) -> Vec<String> {
        let mut v: Vec<String> = std::fs::read_dir(dir)
            .unwrap()
            .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
            .collect();
        v.sort();
        v
    }

    /// The process's umask, read without changing it (Linux's /proc).
    #[cfg(target_os = "linux")]
    fn umask() -> u32 {
        let status = std::fs::read_to_string("/proc/self/status").unwrap();
        let line = status.lines().find(|l| l.starts_with("Umask:")).unwrap();
        u32::from_str_radix(line["Umask:".len()..].trim(), 8).unwrap()
    }

    #[test]
    #[cfg(target_os = "linux")]
    fn a_written_file_has_the_mode_the_umask_gives_like_file_create() {
        use std::os::unix::fs::PermissionsExt;
        let dir = tempfile::tempdir().unwrap();
        let (atomic, streamed, plain) = (
            dir.path().join("summary.json"),
            dir.path().join("cells.csv"),
            dir.path().join("plain"),
        );
        write_atomic(&atomic, b"{}").unwrap();
        let mut w = AtomicWriter::create(&streamed).unwrap();
        w.write(b"a,b\n").unwrap();
        w.commit().unwrap();
        std::fs::File::create(&plain).unwrap();
        let mode = |p: &Path| std::fs::metadata(p).unwrap().permissions().mode() & 0o777;
        assert_eq!(mode(&atomic), 0o666 & !umask());
        assert_eq!(mode(&streamed), 0o666 & !umask());
        assert_eq!(mode(&atomic), mode(&plain));
    }

    #[test]
    fn writes_and_replaces_leaving_no_temporary_file() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("cells.csv");
        write_atomic(&path, b"old").unwrap();
        write_atomic(&path, b"new contents").unwrap();
        assert_eq!(std::fs::read(&path).unwrap(), b"new contents");
        assert_eq!(names(dir.path()), vec!["cells.csv".to_string()]);
    }

    #[test]
    fn rewriting_the_same_bytes_leaves_the_file_and_its_time_alone() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("strata.json");
        write_atomic(&path, b"{\"a\": 1}").unwrap();
        let old = std::time::SystemTime::UNIX_EPOCH + std::time::Duration::from_secs(1_000_000);
        std::fs::File::options()
            .write(true)
            .open(&path)
            .unwrap()
            .set_modified(old)
            .unwrap();
        let mtime = || std::fs::metadata(&path).unwrap().modified().unwrap();
        write_atomic(&path, b"{\"a\": 1}").unwrap();
        assert_eq!(mtime(), old);
        assert_eq!(names(dir.path()), vec!["strata.json".to_string()]);
        // Same length, other bytes: replaced.
        write_atomic(&path, b"{\"a\": 2}").unwrap();
        assert_eq!(std::fs::read(&path).unwrap(), b"{\"a\": 2}");
        assert_ne!(mtime(), old);
        assert_eq!(names(dir.path()), vec!["strata.json".to_string()]);
    }

    #[test]
    fn a_failed_write_names_the_file_and_keeps_the_old_one() {
        let dir = tempfile::tempdir().unwrap();
        // The target is a directory: the rename fails after the data was written.
        let target = dir.path().join("report");
        std::fs::create_dir(&target).unwrap();
        std::fs::write(target.join("keep"), b"x").unwrap();
        let err = write_atomic(&target, b"data").unwrap_err();
        assert_eq!(err.path, target);
        assert!(
            err.to_string().starts_with(&target.display().to_string()),
            "{err}"
        );
        assert_eq!(names(dir.path()), vec!["report".to_string()]);
        assert_eq!(std::fs::read(target.join("keep")).unwrap(), b"x");
        let missing = dir.path().join("no-such-dir").join("f");
        assert!(write_atomic(&missing, b"x").is_err());
    }

    #[test]
    fn a_killed_writers_temporary_is_recognised_and_nothing_else_is() {
        let dir = tempfile::tempdir().unwrap();
        // A kill before the rename leaves the temporary on disk: keep it as a
        // kill would (no destructor runs).
        let tmp = temporary_for(dir.path(), std::ffi::OsStr::new("a__0__B__d0.npz")).unwrap();
        let (_, kept) = tmp.keep().unwrap();
        let name = kept.file_name().unwrap().to_string_lossy().into_owned();
        assert!(is_temporary(&name), "{name}");
        assert!(is_temporary(".cells.csv.tmp-4242"));
        for other in ["a__0__B__d0.npz", "cells.csv", "tmp", ".hidden", "x.tmp"] {
            assert!(!is_temporary(other), "{other}");
        }
    }

    #[test]
    fn a_streamed_file_appears_only_when_committed() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("traces.csv");
        write_atomic(&path, b"old\n").unwrap();
        let mut w = AtomicWriter::create(&path).unwrap();
        w.line("task,seed").unwrap();
        w.line("t,1").unwrap();
        assert_eq!(std::fs::read(&path).unwrap(), b"old\n");
        let during = names(dir.path());
        assert_eq!(during.len(), 2, "{during:?}");
        assert!(during.iter().any(|n| is_temporary(n)), "{during:?}");
        w.commit().unwrap();
        assert_eq!(std::fs::read(&path).unwrap(), b"task,seed\nt,1\n");
        assert_eq!(names(dir.path()), vec!["traces.csv".to_string()]);
        // Dropped uncommitted: the target stays, the temporary goes.
        let mut w = AtomicWriter::create(&path).unwrap();
        w.line("partial").unwrap();
        drop(w);
        assert_eq!(std::fs::read(&path).unwrap(), b"task,seed\nt,1\n");
        assert_eq!(names(dir.path()), vec!["traces.csv".to_string()]);
        let err = AtomicWriter::create(&dir.path().join("no-such-dir/f"))
            .err()
            .unwrap();
        assert!(err.to_string().contains("no-such-dir"), "{err}");
    }

    #[test]
    fn a_batch_writes_every_file_and_stops_at_the_first_failure() {
        let dir = tempfile::tempdir().unwrap();
        let (a, b) = (dir.path().join("a.npz"), dir.path().join("b.npz"));
        std::fs::create_dir(dir.path().join("sub")).unwrap();
        let c = dir.path().join("sub").join("c.npz");
        write_atomic(&b, b"old").unwrap();
        write_atomic_all([
            (a.as_path(), b"one".as_slice()),
            (b.as_path(), b"two".as_slice()),
            (c.as_path(), b"three".as_slice()),
        ])
        .unwrap();
        assert_eq!(std::fs::read(&a).unwrap(), b"one");
        assert_eq!(std::fs::read(&b).unwrap(), b"two");
        assert_eq!(std::fs::read(&c).unwrap(), b"three");
        assert_eq!(names(dir.path()), vec!["a.npz", "b.npz", "sub"]);
        // The second file's target is a directory: the first is written, the
        // error names the second, the third is not touched, nothing is left over.
        let (d, e) = (dir.path().join("d.npz"), dir.path().join("e.npz"));
        let err = write_atomic_all([
            (d.as_path(), b"four".as_slice()),
            (dir.path().join("sub").as_path(), b"x".as_slice()),
            (e.as_path(), b"five".as_slice()),
        ])
        .unwrap_err();
        assert_eq!(err.path, dir.path().join("sub"));
        assert_eq!(std::fs::read(&d).unwrap(), b"four");
        assert!(!e.exists());
        assert_eq!(names(dir.path()), vec!["a.npz", "b.npz", "d.npz", "sub"]);
        assert_eq!(names(&dir.path().join("sub")), vec!["c.npz"]);
    }

    #[test]
    fn concurrent_writers_to_one_file_never_collide() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("summary.json");
        std::thread::scope(|s| {
            for i in 0..8u8 {
                let path = &path;
                s.spawn(move || {
                    for _ in 0..20 {
                        write_atomic(path, &[i; 4096]).unwrap();
                    }
                });
            }
        });
        let bytes = std::fs::read(&path).unwrap();
        assert_eq!(bytes.len(), 4096);
        assert!(bytes.iter().all(|b| *b == bytes[0]), "a torn write");
        assert_eq!(names(dir.path()), vec!["summary.json".to_string()]);
    }
}
