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
    let fail = |io| WriteError {
        path: path.to_path_buf(),
        io,
    };
    let name = path.file_name().ok_or_else(|| {
        fail(std::io::Error::new(
            std::io::ErrorKind::InvalidInput,
            "not a file name",
        ))
    })?;
    let dir = match path.parent() {
        Some(p) if !p.as_os_str().is_empty() => p,
        _ => Path::new("."),
    };
    // `tempfile` creates the file with O_EXCL under a random name, so two
    // writers (threads or processes) never share a temporary file; dropping it
    // on an error path removes it.
    let mut tmp = tempfile::Builder::new()
        .prefix(&format!(".{}.", name.to_string_lossy()))
        .suffix(".tmp")
        .tempfile_in(dir)
        .map_err(fail)?;
    tmp.write_all(bytes).map_err(fail)?;
    tmp.as_file().sync_all().map_err(fail)?;
    tmp.persist(path).map_err(|e| fail(e.error))?;
    #[cfg(unix)]
    std::fs::File::open(dir)
        .and_then(|d| d.sync_all())
        .map_err(fail)?;
    Ok(())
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
