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
