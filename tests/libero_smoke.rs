//! The whole protocol on the real benchmark, on a CPU: `aegis run --config
//! examples/libero/smoke.toml` on one seed (LIBERO-Spatial in MuJoCo, 2 tasks × 1 seed,
//! episodes capped at 40 steps, a tiny random-weight SmolVLA in every role,
//! the smoke's fixed gate), with its Python worker killed with SIGKILL in the
//! middle of the collect phase and again in the middle of the main factorial:
//! the run restarts the worker each time and ends in the full report.
//!
//! That a restarted worker reruns its episode to the same log is tested on
//! LIBERO in `crates/aegis-runner/tests/libero.rs` (a worker killed
//! mid-episode) and `crates/aegis-bridge/tests/python_worker.rs` (killed
//! mid-call); that a killed and resumed run ends in the same logs and tables
//! as an uninterrupted one is tested on the embedded world in
//! `tests/protocol_cli.rs`. A second, uninterrupted LIBERO run to compare with
//! would add about nine minutes (571 s measured for the whole grid, two threads) and test
//! nothing those do not.
//!
//! Needs the Python environment with LIBERO's verified assets
//! (scripts/setup-python.sh) and the package installed in it
//! (scripts/install-package.sh); `scripts/test.sh` runs it with
//! `--include-ignored`. About eight minutes on the 2-core development machine.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

fn root() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
}

fn python() -> PathBuf {
    match std::env::var_os("AEGIS_WORKER_PYTHON") {
        Some(p) => p.into(),
        None => root().join(".venv/bin/python"),
    }
}

fn fixture(script: &str, out: &Path) {
    let status = Command::new(python())
        .arg(root().join("python/tests/fixtures").join(script))
        .arg(out)
        .env("HF_HUB_OFFLINE", "1")
        .stdout(Stdio::null())
        .status()
        .expect("the Python environment (scripts/setup-python.sh)");
    assert!(status.success(), "{script} failed");
}

/// examples/libero/smoke.toml with the model and the gate built under `base`.
/// The gate's pinned SHA-256s are kept: the fixture must write the same bytes.
fn smoke_config(base: &Path) -> PathBuf {
    fixture("tiny_smolvla.py", &base.join("tiny"));
    fixture("smoke_gate.py", &base.join("gate"));
    let text = std::fs::read_to_string(root().join("examples/libero/smoke.toml"))
        .unwrap()
        .replace("target/libero-smoke/", &format!("{}/", base.display()))
        // One main seed: what the test checks needs one cell per task, and the
        // phases' time goes mostly to starting workers and building envs.
        .replace("seeds = 2", "seeds = 1");
    let path = base.join("smoke.toml");
    std::fs::write(&path, text).unwrap();
    path
}

fn aegis_run(config: &Path, run: &Path) -> Command {
    let mut c = Command::new(env!("CARGO_BIN_EXE_aegis"));
    // One runner thread, one worker per phase (the whole smoke grid measured
    // 603 s with one thread, 571 s with two, docs/libero.md; on one seed the
    // phases are mostly worker starts and env builds: this test took 582 s).
    // The user-level seed ledger off: a test's plan is not the user's.
    c.env("AEGIS_USER_LEDGER", "off");
    c.args(["run", "--threads", "1", "--config"])
        .arg(config)
        .arg("--run")
        .arg(run)
        .env("AEGIS_WORKER_PYTHON", python())
        .env("HF_HUB_OFFLINE", "1");
    c
}

fn count(dir: &Path) -> usize {
    std::fs::read_dir(dir).map_or(0, |d| d.flatten().count())
}

/// The live worker processes of `parent` (`python -m aegis_reflex.worker`).
fn workers(parent: u32) -> Vec<u32> {
    let mut out = Vec::new();
    for e in std::fs::read_dir("/proc").unwrap().flatten() {
        let Ok(pid) = e.file_name().to_string_lossy().parse::<u32>() else {
            continue;
        };
        let Ok(stat) = std::fs::read_to_string(e.path().join("stat")) else {
            continue;
        };
        // pid (comm) state ppid ...: the comm may hold spaces, so read after ')'.
        let ppid = stat
            .rsplit_once(')')
            .and_then(|(_, rest)| rest.split_whitespace().nth(1))
            .and_then(|p| p.parse::<u32>().ok());
        let cmdline = std::fs::read(e.path().join("cmdline")).unwrap_or_default();
        if ppid == Some(parent) && String::from_utf8_lossy(&cmdline).contains("aegis_reflex.worker")
        {
            out.push(pid);
        }
    }
    out
}

/// Every file under `dir` by relative path.
fn files(dir: &Path) -> BTreeMap<String, Vec<u8>> {
    let mut out = BTreeMap::new();
    for e in std::fs::read_dir(dir).unwrap().flatten() {
        out.insert(
            e.file_name().to_string_lossy().into_owned(),
            std::fs::read(e.path()).unwrap(),
        );
    }
    out
}

#[test]
#[ignore = "needs the LIBERO Python environment (scripts/setup-python.sh); scripts/test.sh runs it"]
fn the_smoke_run_with_its_worker_killed_twice_ends_in_the_report() {
    let base = tempfile::tempdir().unwrap();
    let config = smoke_config(base.path());

    // Killed twice: once mid-collect, once mid-main.
    let b = base.path().join("b/run");
    let mut child = aegis_run(&config, &b)
        .stdout(Stdio::null())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    let stderr_pipe = child.stderr.take().unwrap();
    let reader = std::thread::spawn(move || std::io::read_to_string(stderr_pipe).unwrap());
    let start = Instant::now();
    let mut kills = Vec::new();
    for (phase, after) in [("collect", 2), ("main", 6)] {
        let episodes = b.join(phase).join("episodes");
        loop {
            assert!(
                start.elapsed() < Duration::from_secs(1500),
                "no kill point in {phase}"
            );
            assert!(child.try_wait().unwrap().is_none(), "the run ended early");
            if count(&episodes) >= after {
                if let Some(pid) = workers(child.id()).first() {
                    let killed = Command::new("kill")
                        .args(["-KILL", &pid.to_string()])
                        .status()
                        .unwrap();
                    assert!(killed.success());
                    kills.push((phase, *pid));
                    break;
                }
            }
            std::thread::sleep(Duration::from_millis(50));
        }
    }
    let status = child.wait().unwrap();
    let stderr = reader.join().unwrap();
    assert!(status.success(), "the killed run failed:\n{stderr}");
    assert!(
        stderr.matches("restarting worker 0 and re-running").count() >= kills.len(),
        "killed {kills:?}, but the run did not say it restarted:\n{stderr}"
    );
    for f in [
        "main/cells.csv",
        "main/scores.csv",
        "main/traces.csv",
        "report/summary.json",
        "report/report.html",
        "report/confirm-rtr.md",
    ] {
        assert!(b.join(f).is_file(), "{f} is missing:\n{stderr}");
    }
    // 2 tasks × 1 seed, all nine arms, each once: a killed episode is neither lost nor doubled.
    let cells = std::fs::read_to_string(b.join("main/cells.csv")).unwrap();
    assert_eq!(cells.lines().count(), 1 + 2 * 9, "{cells}");
    for arm in aegis_formats::arm::ArmKind::ALL.map(aegis_formats::arm::ArmKind::as_str) {
        assert_eq!(
            cells.matches(&format!(",{arm},")).count(),
            2,
            "not one {arm} row per cell:\n{cells}"
        );
    }
    for (phase, episodes) in [("collect", 2 * 4), ("main", 2 * 9)] {
        let names: Vec<String> = files(&b.join(phase).join("episodes")).into_keys().collect();
        assert!(
            names.iter().all(|n| !n.starts_with('.')),
            "{phase}: a temporary file survived: {names:?}"
        );
        assert_eq!(names.len(), episodes, "{phase}/episodes: {names:?}");
    }
    // Each role's loaded parameter count beside its [costs] units (0.00125 B).
    let params: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(b.join("workers/parameters.json")).unwrap())
            .unwrap();
    for role in ["weak", "strong", "second_strong"] {
        assert_eq!(params[role]["parameters"], 1_251_552, "{params}");
        assert_eq!(params[role]["within_5_percent"], true, "{params}");
        assert_eq!(params[role]["units_from"], "parameters", "{params}");
    }
    // costs.from_parameters: the plan freezes the counted units, which the analysis reads.
    let plan = std::fs::read_to_string(b.join("prereg.toml")).unwrap();
    for line in [
        "cost_weak = 0.001251552",
        "cost_strong = 0.001251552",
        "compute_units = 0.001251552",
    ] {
        assert!(plan.contains(line), "{line} not in the plan:\n{plan}");
    }
    assert!(plan.contains("probe_source = \"pretrained: "), "{plan}");
    assert!(plan.contains("world = \"libero\""), "{plan}");
    // run.json names the stack every phase ran on: the simulator's versions
    // and each policy's library, torch and device.
    let record: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(b.join("run.json")).unwrap()).unwrap();
    for phase in ["pilot", "collect", "main"] {
        let stack = &record["stack"][phase];
        for key in ["hf_libero", "robosuite", "mujoco"] {
            assert!(stack["world"][key].is_string(), "{phase}: {key}: {record}");
        }
        for role in ["weak", "strong", "second_strong"] {
            let p = &stack["policies"][role];
            for key in ["lerobot", "torch", "device", "device_name"] {
                assert!(p[key].is_string(), "{phase}: {role}.{key}: {record}");
            }
        }
    }
    assert!(record.get("stack_superseded").is_none(), "{record}");
}
