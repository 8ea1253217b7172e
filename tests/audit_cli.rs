//! `aegis audit` on the paper's own tables (the documented worked example), on
//! a consistent table, and on malformed input.

use std::process::{Command, Output};

fn audit(path: &str, cwd: &std::path::Path) -> Output {
    Command::new(env!("CARGO_BIN_EXE_aegis"))
        .current_dir(cwd)
        .args(["audit", "--table", path])
        .output()
        .unwrap()
}

#[test]
fn the_papers_tables_show_the_documented_contradictions() {
    let root = std::path::Path::new(env!("CARGO_MANIFEST_DIR"));
    let out = audit("examples/audit/paper_table.toml", root);
    assert_eq!(out.status.code(), Some(3));
    let stdout = String::from_utf8_lossy(&out.stdout);
    let found: Vec<&str> = stdout
        .lines()
        .filter(|l| l.contains("CONTRADICTION"))
        .collect();
    assert_eq!(found.len(), 4, "{stdout}");
    assert!(stdout.contains("B>C: discordant 65:23 gives a net 42 but recoveries 65 − 30 = 35"));
    assert!(stdout.contains(
        "B>A: printed Holm-adjusted p 5.200e-11 but recomputing from the counts gives 8.132e-20"
    ));
    // The documented example output is exactly what the command prints.
    let doc = std::fs::read_to_string(root.join("docs/audit.md")).unwrap();
    assert!(
        doc.contains(stdout.trim()),
        "docs/audit.md is out of date with the command's output"
    );
}

#[test]
fn a_consistent_table_passes() {
    let dir = tempfile::tempdir().unwrap();
    // 40 cells, A fails on 30; B recovers 20 (12 alone, 8 with C), C recovers 10 (2 alone).
    let toml = r#"
[table]
n_cells = 40
n_a_fail = 30
[arms.A]
success = 10
recovered = 0
preserved = 10
disrupted = 0
[arms.B]
success = 28
recovered = 20
preserved = 8
disrupted = 2
rtr = 0.667
[arms.C]
success = 20
recovered = 10
preserved = 10
disrupted = 0
[[contrasts]]
name = "B>A"
other = "A"
b_wins = 20
other_wins = 0
[[contrasts]]
name = "B>C"
other = "C"
b_wins = 12
other_wins = 2
diff = 0.333
"#;
    std::fs::write(dir.path().join("t.toml"), toml).unwrap();
    let out = audit("t.toml", dir.path());
    assert_eq!(
        out.status.code(),
        Some(0),
        "{}",
        String::from_utf8_lossy(&out.stdout)
    );
    assert!(String::from_utf8_lossy(&out.stdout).contains(", 0 contradictions"));
}

#[test]
fn malformed_tables_are_one_line_errors_naming_the_file() {
    let dir = tempfile::tempdir().unwrap();
    for (name, text, needle) in [
        (
            "typo.toml",
            "[table]\nn_cells = 10\nn_a_fail = 5\nn_afail = 3\n",
            "n_afail",
        ),
        ("missing.toml", "[table]\nn_cells = 10\n", "n_a_fail"),
        ("bad.toml", "[table\n", "bad.toml"),
        // An unknown arm would drop every check that reads the arm it stands for.
        (
            "arm.toml",
            "[table]\nn_cells = 10\nn_a_fail = 5\n[arms.B]\nsuccess = 4\n[arms.Q]\nsuccess = 2\n",
            "[arms.Q]: unknown arm \"Q\"",
        ),
        (
            "noarms.toml",
            "[table]\nn_cells = 10\nn_a_fail = 5\n",
            "lists no arms",
        ),
        (
            "other.toml",
            "[table]\nn_cells = 10\nn_a_fail = 5\n[arms.B]\nsuccess = 4\n\
             [[contrasts]]\nname = \"B>Q\"\nother = \"Q\"\nb_wins = 1\nother_wins = 0\n",
            "contrast B>Q: other = \"Q\" is not an arm",
        ),
    ] {
        std::fs::write(dir.path().join(name), text).unwrap();
        let out = audit(name, dir.path());
        assert_eq!(out.status.code(), Some(1));
        let stderr = String::from_utf8_lossy(&out.stderr);
        assert_eq!(stderr.lines().count(), 1, "{stderr}");
        assert!(stderr.contains(name) && stderr.contains(needle), "{stderr}");
    }
}
