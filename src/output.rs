//! Writing results: JSON files atomically, numbers for people.

use std::path::Path;

use anyhow::Result;
use serde_json::Value;

/// Writes pretty JSON to `path` atomically, or to standard output for `-`.
pub fn write_json(path: &Path, value: &Value) -> Result<()> {
    let mut text = serde_json::to_string_pretty(value)?;
    text.push('\n');
    if path == Path::new("-") {
        print!("{text}");
        return Ok(());
    }
    aegis_fs::write_atomic(path, text.as_bytes())?;
    eprintln!("wrote {}", path.display());
    Ok(())
}

/// Checks, before any work, that `path` can take an output file: not a
/// directory, in a directory that exists (`-`, standard output, always can).
pub fn check_output_path(path: &Path) -> Result<()> {
    if path == Path::new("-") {
        return Ok(());
    }
    if path.is_dir() {
        anyhow::bail!(
            "{}: is a directory; give a file name for the output",
            path.display()
        );
    }
    let parent = match path.parent() {
        Some(p) if !p.as_os_str().is_empty() => p,
        _ => Path::new("."),
    };
    if !parent.is_dir() {
        anyhow::bail!(
            "{}: the directory {} does not exist",
            path.display(),
            parent.display()
        );
    }
    Ok(())
}

/// A threshold for a terminal: `inf` for +∞.
pub fn fmt_threshold(v: f32) -> String {
    if v.is_infinite() {
        if v > 0.0 { "inf" } else { "-inf" }.to_string()
    } else {
        format!("{v:.4}")
    }
}

/// A score as JSON: a number, or `"nan"`, `"inf"`, `"-inf"` (JSON has no such numbers).
pub fn score_json(v: f32) -> Value {
    if v.is_nan() {
        Value::String("nan".into())
    } else {
        aegis_gate::conformal::threshold_json(v)
    }
}
