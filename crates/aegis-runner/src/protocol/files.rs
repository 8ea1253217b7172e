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
