//! The protocol through the binary: `aegis run` end to end, the phases one by
//! one, and a main factorial killed with SIGKILL and restarted.

use std::path::Path;
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

/// The small grid the real-Slurm check runs too (two tasks, three seeds, few
/// resamples): `.ci/run` keeps this test's uninterrupted run
/// (`AEGIS_KEEP_PROTOCOL_RUN`) and compares the Slurm chain with it.
const CONFIG: &str = include_str!("../deploy/slurm/check/small.toml");

/// The binary, with the user-level seed ledger off: the tests' plans must
/// not meet each other's (or the user's) in `~/.local/share/aegis`.
fn aegis(args: &[&str]) -> std::process::Output {
    aegis_ledger(args, Path::new("off"))
}

/// The binary with `AEGIS_USER_LEDGER` set to `ledger`.
fn aegis_ledger(args: &[&str], ledger: &Path) -> std::process::Output {
    Command::new(env!("CARGO_BIN_EXE_aegis"))
        .args(args)
        .env("RAYON_NUM_THREADS", "1")
        .env("AEGIS_USER_LEDGER", ledger)
        .output()
        .expect("aegis runs")
}

fn ok(args: &[&str]) {
    let out = aegis(args);
    assert!(
        out.status.success(),
        "aegis {args:?} failed:\n{}",
        String::from_utf8_lossy(&out.stderr)
    );
}

fn copy_dir(from: &Path, to: &Path) {
    std::fs::create_dir_all(to).unwrap();
    for e in std::fs::read_dir(from).unwrap().flatten() {
        let dest = to.join(e.file_name());
        if e.file_type().unwrap().is_dir() {
            copy_dir(&e.path(), &dest);
        } else {
            std::fs::copy(e.path(), dest).unwrap();
        }
    }
}

fn npz_files(dir: &Path) -> Vec<(String, Vec<u8>)> {
    let mut v: Vec<(String, Vec<u8>)> = std::fs::read_dir(dir)
        .unwrap()
        .flatten()
        .map(|e| {
            (
                e.file_name().to_string_lossy().to_string(),
                std::fs::read(e.path()).unwrap(),
            )
        })
        .collect();
    v.sort();
    v
}

/// Every file under `dir` with its modification time.
fn modified_times(dir: &Path) -> Vec<(std::path::PathBuf, std::time::SystemTime)> {
    let mut out = Vec::new();
    let mut todo = vec![dir.to_path_buf()];
    while let Some(d) = todo.pop() {
        for e in std::fs::read_dir(&d).unwrap().flatten() {
            let meta = e.metadata().unwrap();
            if meta.is_dir() {
                todo.push(e.path());
            } else {
                out.push((e.path(), meta.modified().unwrap()));
            }
        }
    }
    out.sort();
    out
}

#[test]
fn a_run_killed_mid_phase_resumes_to_the_same_logs_as_an_uninterrupted_one() {
    let tmp = tempfile::tempdir().unwrap();
    let config = tmp.path().join("aegis.toml");
    std::fs::write(&config, CONFIG).unwrap();
    let (cfg, full, killed) = (
        config.to_str().unwrap(),
        tmp.path().join("full"),
        tmp.path().join("killed"),
    );
    let (full_s, killed_s) = (full.to_str().unwrap(), killed.to_str().unwrap());

    // The uninterrupted reference, every phase and the report.
    // With --json, standard output is one JSON document, even though the
    // analysis runs inside (its headline goes to standard error).
    let first = aegis(&["run", "--run", full_s, "--config", cfg, "--quiet", "--json"]);
    assert!(
        first.status.success(),
        "{}",
        String::from_utf8_lossy(&first.stderr)
    );
    let doc: serde_json::Value = serde_json::from_slice(&first.stdout)
        .unwrap_or_else(|e| panic!("{e}: {}", String::from_utf8_lossy(&first.stdout)));
    assert!(
        doc["summary"]["arms"]["A"]["n"].as_u64().unwrap() > 0,
        "{doc}"
    );
    for f in [
        "report/summary.json",
        "report/report.html",
        "main/cells.csv",
        "main/cells.parquet",
        "main/scores.csv",
        "prereg.toml",
    ] {
        assert!(full.join(f).is_file(), "{f} missing");
    }

    // Run again on the finished directory, not quiet: every phase is done, and
    // the probe's line is printed once (after its phase), not again in the summary.
    let summary_before = std::fs::metadata(full.join("report/summary.json"))
        .unwrap()
        .modified()
        .unwrap();
    let files_before = modified_times(&full);
    let rerun = Instant::now();
    let again = aegis(&["run", "--run", full_s]);
    let rerun = rerun.elapsed();
    assert!(again.status.success());
    // A finished run does no work: no file is written (the probe is not
    // rebuilt, the thresholds are not recalibrated), and it returns at once.
    let files_after = modified_times(&full);
    let changed: Vec<_> = files_after
        .iter()
        .filter(|f| !files_before.contains(f))
        .map(|(p, _)| p.strip_prefix(&full).unwrap().display().to_string())
        .collect();
    assert!(
        changed.is_empty() && files_after.len() == files_before.len(),
        "a finished run rewrote or added files: {changed:?}"
    );
    assert!(
        rerun < Duration::from_secs(5),
        "a finished run took {rerun:?}"
    );
    let log = String::from_utf8_lossy(&again.stderr);
    assert_eq!(log.matches("probe: test-split").count(), 1, "{log}");
    // It says the run is complete and leaves the report alone; the summary
    // table is a result, on standard output, in aligned columns.
    assert!(log.contains("the run is complete"), "{log}");
    let after = std::fs::metadata(full.join("report/summary.json"))
        .unwrap()
        .modified()
        .unwrap();
    assert_eq!(summary_before, after, "the report was rewritten");
    let table = String::from_utf8_lossy(&again.stdout);
    let header = table
        .lines()
        .find(|l| l.starts_with("arm "))
        .unwrap_or_else(|| panic!("no summary table on stdout: {table}"));
    let rows: Vec<&str> = table
        .lines()
        .filter(|l| l.starts_with("A ") || l.starts_with("B "))
        .collect();
    assert_eq!(rows.len(), 2, "{table}");
    for row in rows {
        assert_eq!(row.len(), header.len(), "misaligned:\n{header}\n{row}");
    }
    // Not on a terminal, the phases print plain progress lines.
    assert!(log.contains("main: ") && log.contains("episodes"), "{log}");
    // --json: one JSON document on stdout.
    let json = aegis(&["run", "--run", full_s, "--json", "--quiet"]);
    let doc: serde_json::Value = serde_json::from_slice(&json.stdout)
        .unwrap_or_else(|e| panic!("{e}: {}", String::from_utf8_lossy(&json.stdout)));
    assert!(
        doc["summary"]["arms"]["B"]["n"].as_u64().unwrap() > 0,
        "{doc}"
    );
    assert!(doc["report"].as_str().unwrap().ends_with("report.html"));

    // The phases one by one; the main factorial refuses to start unfrozen.
    ok(&["pilot", "--run", killed_s, "--config", cfg, "--quiet"]);
    ok(&["collect", "--run", killed_s, "--quiet"]);
    ok(&["probe", "train", "--run", killed_s, "--quiet"]);
    ok(&["calibrate", "--run", killed_s]);
    let early = aegis(&["main", "--run", killed_s]);
    assert!(!early.status.success());
    let msg = String::from_utf8_lossy(&early.stderr);
    assert!(
        msg.contains("prereg.toml") && msg.contains("prereg freeze"),
        "{msg}"
    );
    // The user-level seed ledger: a run in another directory, with another
    // plan on the same seeds, is refused although its own ledger is empty.
    let elsewhere = tmp.path().join("elsewhere").join("copy");
    copy_dir(&killed, &elsewhere);
    let user = tmp.path().join("user-ledger.jsonl");
    let frozen = aegis_ledger(&["prereg", "freeze", "--run", killed_s], &user);
    assert!(frozen.status.success());
    assert!(String::from_utf8_lossy(&frozen.stderr).contains(user.to_str().unwrap()));
    let entry: serde_json::Value =
        serde_json::from_str(std::fs::read_to_string(&user).unwrap().trim()).unwrap();
    assert!(
        entry["software"].as_str().unwrap().starts_with("aegis "),
        "{entry}"
    );
    let cfg2 = elsewhere.join("aegis.toml");
    let text = std::fs::read_to_string(&cfg2).unwrap();
    std::fs::write(&cfg2, text.replace("boot = 100", "boot = 103")).unwrap();
    let copy_s = elsewhere.to_str().unwrap();
    let refused = aegis_ledger(&["prereg", "freeze", "--run", copy_s], &user);
    let msg = String::from_utf8_lossy(&refused.stderr);
    assert!(!refused.status.success(), "{msg}");
    let first_plan = entry["plan_sha256"].as_str().unwrap();
    assert!(
        msg.contains(user.to_str().unwrap())
            && msg.contains(&first_plan[..12])
            && msg.contains("--accept-seed-reuse"),
        "{msg}"
    );
    // With the user-level ledger off, only the run's own (empty) one is read.
    let own_only = aegis(&["prereg", "freeze", "--run", copy_s]);
    assert!(own_only.status.success());
    assert!(String::from_utf8_lossy(&own_only.stderr).contains("AEGIS_USER_LEDGER=off"));
    ok(&["prereg", "freeze", "--run", killed_s]);
    // Another configuration is refused in a started run.
    let other = tmp.path().join("other.toml");
    std::fs::write(&other, CONFIG.replace("boot = 100", "boot = 101")).unwrap();
    let refused = aegis(&[
        "main",
        "--run",
        killed_s,
        "--config",
        other.to_str().unwrap(),
    ]);
    assert!(String::from_utf8_lossy(&refused.stderr).contains("another configuration"));

    // Kill the main factorial once some episodes are on disk.
    let episodes = killed.join("main/episodes");
    let mut child = Command::new(env!("CARGO_BIN_EXE_aegis"))
        .args(["main", "--run", killed_s, "--threads", "2", "--quiet"])
        .env("RAYON_NUM_THREADS", "1")
        .env("AEGIS_USER_LEDGER", "off")
        .stdout(Stdio::null())
        .stderr(Stdio::null())
        .spawn()
        .unwrap();
    let started = Instant::now();
    loop {
        let n = std::fs::read_dir(&episodes)
            .map(|d| {
                d.flatten()
                    .filter(|e| e.file_name().to_string_lossy().ends_with(".npz"))
                    .count()
            })
            .unwrap_or(0);
        if n >= 5 {
            break;
        }
        assert!(
            started.elapsed() < Duration::from_secs(300),
            "no episodes appeared"
        );
        std::thread::sleep(Duration::from_millis(20));
    }
    child.kill().unwrap(); // SIGKILL
    child.wait().unwrap();
    let partial = npz_files(&episodes).len();
    assert!(
        partial < 6 * 9,
        "the run finished before it was killed ({partial} files)"
    );

    ok(&["main", "--run", killed_s, "--quiet"]);
    let got = npz_files(&episodes);
    assert!(
        got.iter().all(|(n, _)| !n.starts_with('.')),
        "a temporary file survived"
    );
    assert_eq!(
        got.len(),
        6 * 9,
        "one log per cell and arm, none duplicated"
    );
    assert!(
        got == npz_files(&full.join("main/episodes")),
        "the resumed logs differ"
    );
    assert_eq!(
        std::fs::read(killed.join("main/cells.csv")).unwrap(),
        std::fs::read(full.join("main/cells.csv")).unwrap()
    );

    // The Slurm chain of deploy/, run locally on two shards, merges to the same logs.
    let slurm = tmp.path().join("slurm");
    let out = Command::new("bash")
        .arg(concat!(
            env!("CARGO_MANIFEST_DIR"),
            "/deploy/slurm/local.sh"
        ))
        .args([slurm.to_str().unwrap(), "2", cfg])
        .env("AEGIS", env!("CARGO_BIN_EXE_aegis"))
        .env("RAYON_NUM_THREADS", "1")
        .env("AEGIS_USER_LEDGER", "off")
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    assert!(slurm.join("shards/1/main/episodes").is_dir());
    assert!(npz_files(&slurm.join("main/episodes")) == npz_files(&full.join("main/episodes")));
    for table in ["main/cells.csv", "main/cells.parquet", "main/scores.csv"] {
        assert_eq!(
            std::fs::read(slurm.join(table)).unwrap(),
            std::fs::read(full.join(table)).unwrap(),
            "{table}"
        );
    }
    assert!(slurm.join("report/summary.json").is_file());

    // Kept for the real-Slurm check of .ci/run (deploy/slurm/check/run.sh's reference).
    if let Some(keep) = std::env::var_os("AEGIS_KEEP_PROTOCOL_RUN") {
        let keep = Path::new(&keep);
        let _ = std::fs::remove_dir_all(keep);
        std::fs::create_dir_all(keep.parent().unwrap()).unwrap();
        let copied = Command::new("cp")
            .arg("-a")
            .arg(&full)
            .arg(keep)
            .status()
            .unwrap();
        assert!(copied.success(), "copying the run to {}", keep.display());
    }
}

#[test]
fn a_bad_configuration_is_refused_naming_the_file_and_field() {
    let tmp = tempfile::tempdir().unwrap();
    let config = tmp.path().join("bad.toml");
    std::fs::write(&config, "[gate]\nhold = 0\n").unwrap();
    let run = tmp.path().join("r");
    let out = aegis(&[
        "pilot",
        "--run",
        run.to_str().unwrap(),
        "--config",
        config.to_str().unwrap(),
    ]);
    assert!(!out.status.success());
    let msg = String::from_utf8_lossy(&out.stderr);
    assert!(
        msg.contains("bad.toml") && msg.contains("gate.hold"),
        "{msg}"
    );
    let out = aegis(&["main", "--run", run.to_str().unwrap(), "--shard", "3/2"]);
    assert!(String::from_utf8_lossy(&out.stderr).contains("3/2"));
    // An OS error is named once, not once more as the error's source.
    let out = aegis(&[
        "pilot",
        "--run",
        run.to_str().unwrap(),
        "--config",
        tmp.path().to_str().unwrap(),
    ]);
    assert!(!out.status.success());
    let msg = String::from_utf8_lossy(&out.stderr);
    assert_eq!(msg.matches("(os error").count(), 1, "{msg}");
    assert_eq!(msg.lines().count(), 1, "{msg}");
    // A demo directory of other settings names the demo's own flag, not --config.
    let demo = tmp.path().join("demo");
    std::fs::create_dir_all(demo.join("run")).unwrap();
    std::fs::write(demo.join("run/aegis.toml"), "[grid]\nseeds = 3\n").unwrap();
    let out = aegis(&["demo", "--out", demo.to_str().unwrap(), "--seeds", "5"]);
    let msg = String::from_utf8_lossy(&out.stderr);
    assert!(!out.status.success());
    assert!(
        msg.contains("another configuration")
            && msg.contains("--seeds")
            && !msg.contains("--config"),
        "{msg}"
    );
}
