//! ARCHITECTURE.md's dependency table, checked against every manifest: each
//! crate's `[dependencies]` are exactly its row's list, a workspace crate uses
//! only crates listed above it, and the runtime gate links no workspace crate
//! but `aegis-fs`, so a deployer pulls in no simulator, runner or report.

use std::collections::BTreeSet;

const ROOT: &str = env!("CARGO_MANIFEST_DIR");

/// One row of the table: the crate, its manifest directory, its listed dependencies.
struct Row {
    name: String,
    path: String,
    deps: BTreeSet<String>,
}

/// Backticked words of a table cell.
fn ticked(cell: &str) -> Vec<String> {
    cell.split('`')
        .skip(1)
        .step_by(2)
        .map(str::to_string)
        .collect()
}

fn table() -> Vec<Row> {
    let doc = std::fs::read_to_string(format!("{ROOT}/ARCHITECTURE.md")).unwrap();
    let rows: Vec<Row> = doc
        .lines()
        .filter(|l| l.starts_with("| `"))
        .map(|l| {
            let cells: Vec<&str> = l.trim_matches('|').split(" | ").collect();
            assert_eq!(cells.len(), 4, "a table row has four cells: {l}");
            // What follows a ';' is commentary ("never `aegis-report`").
            let listed = cells[3].split(';').next().unwrap();
            Row {
                name: ticked(cells[0])[0].clone(),
                path: ticked(cells[1])[0].trim_end_matches('/').to_string(),
                deps: ticked(listed).into_iter().collect(),
            }
        })
        .collect();
    assert!(rows.len() >= 10, "ARCHITECTURE.md's table lost rows");
    rows
}

fn manifest(dir: &str) -> toml::Table {
    let path = if dir == "src" {
        format!("{ROOT}/Cargo.toml")
    } else {
        format!("{ROOT}/{dir}/Cargo.toml")
    };
    let text = std::fs::read_to_string(&path).unwrap_or_else(|e| panic!("{path}: {e}"));
    text.parse().unwrap_or_else(|e| panic!("{path}: {e}"))
}

fn dependencies(dir: &str) -> BTreeSet<String> {
    manifest(dir)
        .get("dependencies")
        .and_then(|d| d.as_table())
        .map(|d| d.keys().cloned().collect())
        .unwrap_or_default()
}

#[test]
fn every_crate_depends_on_exactly_what_its_row_lists() {
    for row in table() {
        let actual = dependencies(&row.path);
        assert_eq!(
            actual, row.deps,
            "{}: Cargo.toml's [dependencies] (left) differ from ARCHITECTURE.md's row (right)",
            row.name
        );
    }
}

#[test]
fn every_workspace_member_has_a_row() {
    let workspace = manifest("src");
    let members: BTreeSet<String> = workspace["workspace"]["members"]
        .as_array()
        .unwrap()
        .iter()
        .map(|m| match m.as_str().unwrap() {
            "." => "src".to_string(),
            m => m.to_string(),
        })
        .collect();
    let rows: BTreeSet<String> = table().into_iter().map(|r| r.path).collect();
    assert_eq!(members, rows);
}

#[test]
fn workspace_crates_depend_only_on_crates_above_them() {
    let rows = table();
    let names: Vec<&str> = rows.iter().map(|r| r.name.as_str()).collect();
    for (i, row) in rows.iter().enumerate() {
        for dep in row.deps.iter().filter(|d| d.starts_with("aegis")) {
            let at = names.iter().position(|n| n == dep);
            assert!(
                at.is_some_and(|j| j < i),
                "{} depends on {dep}, which is not listed above it",
                row.name
            );
        }
    }
}

#[test]
fn the_gate_links_no_simulator_runner_or_report() {
    let gate: Vec<String> = dependencies("crates/aegis-gate")
        .into_iter()
        .filter(|d| d.starts_with("aegis"))
        .collect();
    assert_eq!(gate, ["aegis-fs"]);
    let runner = dependencies("crates/aegis-runner");
    assert!(!runner.contains("aegis-report"), "{runner:?}");
}

/// The workspace crates `dir`'s crate links, directly or through another, with
/// every external crate they name.
fn closure(dir: &str) -> BTreeSet<String> {
    let rows = table();
    let path_of = |name: &str| rows.iter().find(|r| r.name == name).map(|r| r.path.clone());
    let mut seen = BTreeSet::new();
    let mut todo = vec![dir.to_string()];
    while let Some(d) = todo.pop() {
        for dep in dependencies(&d) {
            if seen.insert(dep.clone()) {
                if let Some(p) = path_of(&dep) {
                    todo.push(p);
                }
            }
        }
    }
    seen
}

#[test]
fn the_python_extension_links_no_runner_simulator_policy_bridge_or_parquet() {
    // What the wheel compiles decides how long `pip install ./python` takes.
    let linked = closure("python");
    for heavy in [
        "aegis-runner",
        "aegis-world",
        "aegis-policy",
        "aegis-bridge",
        "rapier3d",
        "parquet",
        "tungstenite",
    ] {
        assert!(
            !linked.contains(heavy),
            "the Python extension links {heavy}: {linked:?}"
        );
    }
    assert!(linked.contains("aegis-probe"), "{linked:?}");
}
