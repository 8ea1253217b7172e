//! The dependency rule of ARCHITECTURE.md: the runtime gate links no other
//! workspace crate, so a deployer pulls in nothing but the gate.

#[test]
fn the_gate_crate_depends_on_no_workspace_crate() {
    let manifest = std::fs::read_to_string(concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/crates/aegis-gate/Cargo.toml"
    ))
    .unwrap();
    let mut section = String::new();
    let mut offending = Vec::new();
    for line in manifest.lines() {
        let line = line.trim();
        if line.starts_with('[') {
            section = line.to_string();
        } else if section == "[dependencies]" && line.starts_with("aegis") {
            offending.push(line.to_string());
        }
    }
    assert!(
        offending.is_empty(),
        "aegis-gate must not depend on {offending:?}"
    );
    assert!(
        manifest.contains("[dependencies]"),
        "manifest layout changed; update this test"
    );
}

/// The workspace crates named in a crate's `[dependencies]`.
fn workspace_deps(krate: &str) -> Vec<String> {
    let path = format!("{}/crates/{krate}/Cargo.toml", env!("CARGO_MANIFEST_DIR"));
    let manifest = std::fs::read_to_string(&path).unwrap();
    let mut section = String::new();
    let mut out = Vec::new();
    for line in manifest.lines() {
        let line = line.trim();
        if line.starts_with('[') {
            section = line.to_string();
        } else if section == "[dependencies]" && line.starts_with("aegis") {
            out.push(line.split(['.', ' ', '=']).next().unwrap().to_string());
        }
    }
    out
}

#[test]
fn the_runner_does_not_depend_on_the_report_and_the_libraries_keep_their_order() {
    let runner = workspace_deps("aegis-runner");
    assert!(!runner.iter().any(|d| d == "aegis-report"), "{runner:?}");
    assert!(runner.iter().any(|d| d == "aegis-gate"), "{runner:?}");
    for lower in [
        "aegis-world",
        "aegis-policy",
        "aegis-analysis",
        "aegis-report",
        "aegis-streams",
    ] {
        assert!(
            !workspace_deps(lower).iter().any(|d| d == "aegis-runner"),
            "{lower} must not depend on the runner"
        );
    }
    assert_eq!(workspace_deps("aegis-world"), ["aegis-streams"]);
}
