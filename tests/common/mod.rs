//! Helpers shared by the CLI tests.

use std::path::Path;
use std::process::{Command, Output};

/// Runs the `aegis` binary with `args` in `cwd`.
#[allow(dead_code)] // not every test file uses every helper
pub fn aegis(args: &[&str], cwd: &Path) -> Output {
    Command::new(env!("CARGO_BIN_EXE_aegis"))
        .current_dir(cwd)
        .args(args)
        .output()
        .expect("runs aegis")
}

/// Asserts a failure whose stderr is one line mentioning every `needle`.
#[allow(dead_code)]
pub fn assert_one_line_error(out: &Output, needles: &[&str]) {
    assert!(!out.status.success(), "expected failure, got success");
    let stderr = String::from_utf8_lossy(&out.stderr);
    let lines: Vec<_> = stderr.lines().collect();
    assert_eq!(lines.len(), 1, "expected one line, got: {stderr}");
    for n in needles {
        assert!(lines[0].contains(n), "{n:?} not in: {}", lines[0]);
    }
}
