//! The shipped example files are reproducible: the generator still writes them
//! byte for byte, and `aegis calibrate` still turns them into the shipped table.

#[path = "../examples/replay/generate.rs"]
mod generate;

use std::path::Path;
use std::process::Command;

fn committed(name: &str) -> String {
    let path = Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("examples/replay")
        .join(name);
    std::fs::read_to_string(&path).unwrap_or_else(|e| panic!("{}: {e}", path.display()))
}

#[test]
fn generator_reproduces_the_committed_inputs() {
    assert_eq!(generate::calibration_csv(), committed("calibration.csv"));
    assert_eq!(generate::trace_csv(), committed("trace.csv"));
}

#[test]
fn calibrate_reproduces_the_committed_thresholds() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("thresholds.json");
    let status = Command::new(env!("CARGO_BIN_EXE_aegis"))
        .current_dir(env!("CARGO_MANIFEST_DIR"))
        .args([
            "calibrate",
            "--scores",
            "examples/replay/calibration.csv",
            "--out",
        ])
        .arg(&out)
        .output()
        .unwrap();
    assert!(
        status.status.success(),
        "{}",
        String::from_utf8_lossy(&status.stderr)
    );
    assert_eq!(
        std::fs::read_to_string(&out).unwrap(),
        committed("thresholds.json")
    );
}

#[path = "../examples/analyze/generate.rs"]
mod analyze_generate;

#[test]
fn generator_reproduces_the_committed_analysis_example() {
    let t = analyze_generate::tables(20);
    let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("examples/analyze");
    assert_eq!(
        t.cells,
        std::fs::read_to_string(dir.join("cells.csv")).unwrap()
    );
    assert_eq!(
        t.scores,
        std::fs::read_to_string(dir.join("scores.csv")).unwrap()
    );
    assert_eq!(
        t.traces,
        std::fs::read_to_string(dir.join("traces.csv")).unwrap()
    );
}
