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
