//! Every fuzz target's check (`fuzz/src/checks.rs`) on every seed of its
//! corpus (`fuzz/corpus/TARGET/`) and every saved crash
//! (`fuzz/regressions/TARGET/`): a reader that once panicked on an input is
//! checked on it at every `cargo test`, without the fuzzer.

use std::path::Path;

#[path = "../fuzz/src/checks.rs"]
#[allow(dead_code)]
mod checks;

/// The files of `dir`, sorted (none when it does not exist).
fn files(dir: &Path) -> Vec<std::path::PathBuf> {
    let mut out: Vec<_> = std::fs::read_dir(dir)
        .map(|d| d.map(|e| e.unwrap().path()).collect())
        .unwrap_or_default();
    out.retain(|p| p.is_file() && p.file_name().is_some_and(|n| n != "README.md"));
    out.sort();
    out
}

#[test]
fn every_target_has_seeds_and_survives_its_seeds_and_saved_crashes() {
    let root = Path::new(env!("CARGO_MANIFEST_DIR")).join("fuzz");
    let mut seen = 0;
    for (name, check) in checks::TARGETS {
        let seeds = files(&root.join("corpus").join(name));
        assert!(!seeds.is_empty(), "fuzz target {name} has no seed corpus");
        let target_file = root.join("fuzz_targets").join(format!("{name}.rs"));
        assert!(
            target_file.is_file(),
            "no fuzz target file {}",
            target_file.display()
        );
        for path in seeds
            .iter()
            .chain(&files(&root.join("regressions").join(name)))
        {
            let data = std::fs::read(path).unwrap();
            if let Err(e) = std::panic::catch_unwind(|| check(&data)) {
                let why = e
                    .downcast_ref::<String>()
                    .map(String::as_str)
                    .or_else(|| e.downcast_ref::<&str>().copied())
                    .unwrap_or("?");
                panic!("{name} panics on {}: {why}", path.display());
            }
            seen += 1;
        }
    }
    // Every target file is listed in TARGETS.
    for f in files(&root.join("fuzz_targets")) {
        let stem = f.file_stem().unwrap().to_str().unwrap().to_string();
        assert!(
            checks::TARGETS.iter().any(|(n, _)| *n == stem),
            "fuzz target {stem} is not in checks::TARGETS"
        );
    }
    assert!(seen >= checks::TARGETS.len());
}

#[test]
fn the_seeds_are_accepted_inputs_not_only_survivable_ones() {
    // A seed the reader refuses teaches the fuzzer little: each target's
    // first seed must read without error.
    let root = Path::new(env!("CARGO_MANIFEST_DIR")).join("fuzz/corpus");
    let first = |name: &str| std::fs::read(&files(&root.join(name))[0]).unwrap();
    fn src(bytes: &[u8]) -> aegis_analysis::tables::Source<'_> {
        aegis_analysis::tables::Source::Bytes {
            name: Path::new("seed.csv"),
            bytes,
        }
    }
    let text = |name: &str| String::from_utf8(first(name)).unwrap();
    let (cells, scores, traces) = (first("cells_csv"), first("scores_csv"), first("traces_csv"));
    aegis_analysis::tables::read_cells(src(&cells), 0.10).unwrap();
    aegis_analysis::tables::read_scores(src(&scores)).unwrap();
    aegis_analysis::tables::read_traces(src(&traces)).unwrap();
    let v: serde_json::Value = serde_json::from_slice(&first("thresholds_json")).unwrap();
    aegis_gate::Calibration::from_json(&v).unwrap();
    let p = first("probe");
    let n = u16::from_le_bytes([p[0], p[1]]) as usize;
    aegis_gate::Probe::from_bytes(&p[2..2 + n], &p[2 + n..]).unwrap();
    aegis_runner::RunConfig::parse(
        &text("config_toml"),
        "seed.toml",
        &aegis_runner::config::embedded(),
    )
    .unwrap();
    aegis_analysis::plan::Plan::from_toml_str(&text("plan_toml")).unwrap();
    aegis_analysis::audit::PublishedTable::from_toml_str(&text("audit_toml")).unwrap();
    aegis_runner::EpisodeLog::from_npz(&first("episode_npz")).unwrap();
    aegis_runner::ledger::Ledger::parse(&text("ledger_jsonl"), Path::new("seed.jsonl")).unwrap();
    aegis_analysis::Summary::from_json_str(&text("summary_json")).unwrap();
}
