//! ARCHITECTURE.md's dependency table, checked against every manifest: each
//! crate's `[dependencies]` are exactly its row's list, a workspace crate uses
//! only crates listed above it, and the runtime gate links no workspace crate
//! but `aegis-fs`, so a deployer pulls in no simulator, runner or report.

use std::collections::BTreeSet;

/// The checkout under test. Cargo sets `CARGO_MANIFEST_DIR` when it runs the
/// test, so this is the checkout that runs it even when the binary was
/// compiled in another clone sharing the target directory (the compile-time
/// value would read that clone's files).
fn root() -> String {
    std::env::var("CARGO_MANIFEST_DIR").unwrap_or_else(|_| env!("CARGO_MANIFEST_DIR").into())
}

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
    let doc = std::fs::read_to_string(format!("{}/ARCHITECTURE.md", root())).unwrap();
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
        format!("{}/Cargo.toml", root())
    } else {
        format!("{}/{dir}/Cargo.toml", root())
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

/// The runner's `.rs` files, recursively.
fn runner_sources(dir: &std::path::Path, out: &mut Vec<std::path::PathBuf>) {
    for entry in std::fs::read_dir(dir).unwrap() {
        let path = entry.unwrap().path();
        if path.is_dir() {
            runner_sources(&path, out);
        } else if path.extension().is_some_and(|e| e == "rs") {
            out.push(path);
        }
    }
}

/// `(name, first line, lines)` of every function with a body in `text`,
/// found by counting braces from its `fn` line (the runner has no brace
/// character literals; format strings' braces come in pairs).
fn function_lengths(text: &str) -> Vec<(String, usize, usize)> {
    let lines: Vec<&str> = text.lines().collect();
    let mut out = Vec::new();
    for (i, line) in lines.iter().enumerate() {
        let t = line.trim_start();
        let Some(rest) = ["fn ", "pub fn ", "pub(crate) fn ", "pub(super) fn "]
            .iter()
            .find_map(|p| t.strip_prefix(p))
        else {
            continue;
        };
        let name: String = rest
            .chars()
            .take_while(|c| c.is_alphanumeric() || *c == '_')
            .collect();
        let (mut depth, mut opened) = (0i64, false);
        for (j, l) in lines.iter().enumerate().skip(i) {
            if !opened && l.contains(';') && !l.contains('{') {
                break; // a declaration without a body
            }
            for c in l.chars() {
                match c {
                    '{' => {
                        depth += 1;
                        opened = true;
                    }
                    '}' => depth -= 1,
                    _ => {}
                }
            }
            if opened && depth == 0 {
                out.push((name.clone(), i + 1, j - i + 1));
                break;
            }
        }
    }
    out
}

#[test]
fn no_runner_file_is_over_600_lines_and_no_runner_function_over_120() {
    let mut files = Vec::new();
    runner_sources(
        &std::path::Path::new(&root()).join("crates/aegis-runner/src"),
        &mut files,
    );
    assert!(files.len() > 20, "found {} runner files", files.len());
    let mut bad = Vec::new();
    for path in &files {
        let text = std::fs::read_to_string(path).unwrap();
        let f = path.strip_prefix(root()).unwrap_or(path);
        let n = text.lines().count();
        if n > 600 {
            bad.push(format!("{}: {n} lines", f.display()));
        }
        for (name, at, len) in function_lengths(&text) {
            if len > 120 {
                bad.push(format!("{}:{at}: fn {name} has {len} lines", f.display()));
            }
        }
    }
    assert!(bad.is_empty(), "over the runner's size limits: {bad:#?}");
    // The counter itself: a known function of known length.
    let sample = "fn a() {\n    let x = format!(\"{y}\");\n}\nfn b();\n";
    assert_eq!(function_lengths(sample), vec![("a".to_string(), 1, 3)]);
}
