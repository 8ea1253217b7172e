//! Records the commit the runner is built from (`AEGIS_GIT_COMMIT`), for the
//! software line of a frozen plan: a plan frozen by one build and run by
//! another is refused. Outside a git checkout (a source archive) nothing is
//! recorded and the plan says so. A build with uncommitted changes carries
//! its base commit.

use std::path::Path;
use std::process::Command;

fn git(args: &[&str]) -> Option<String> {
    let out = Command::new("git").args(args).output().ok()?;
    out.status
        .success()
        .then(|| String::from_utf8_lossy(&out.stdout).trim().to_string())
        .filter(|s| !s.is_empty())
}

fn main() {
    println!("cargo:rerun-if-changed=build.rs");
    let Some(commit) = git(&["rev-parse", "HEAD"]) else {
        return;
    };
    println!("cargo:rustc-env=AEGIS_GIT_COMMIT={commit}");
    // Build again when HEAD moves: HEAD itself, the branch it names, and
    // the packed refs a branch may live in.
    if let Some(dir) = git(&["rev-parse", "--absolute-git-dir"]) {
        let dir = Path::new(&dir);
        let mut watch = vec![dir.join("HEAD"), dir.join("packed-refs")];
        if let Some(branch) = git(&["symbolic-ref", "-q", "HEAD"]) {
            watch.push(dir.join(branch));
        }
        // Only files that exist: cargo re-runs a script on every build for a missing one.
        for path in watch.iter().filter(|p| p.is_file()) {
            println!("cargo:rerun-if-changed={}", path.display());
        }
    }
}
