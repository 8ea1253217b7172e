//! The `aegis calibrate` and `aegis gate replay` commands, driven as a user would.

mod common;

use common::{aegis, assert_one_line_error};
use std::path::{Path, PathBuf};
use std::process::Output;

use serde_json::Value;

fn write(dir: &Path, name: &str, text: &str) -> PathBuf {
    let p = dir.join(name);
    std::fs::write(&p, text).unwrap();
    p
}

fn calibration_rows() -> String {
    let mut s = String::from("episode,fraction,score\n");
    for e in 0..10 {
        for c in 0..10 {
            s.push_str(&format!(
                "e{e},{},{}\n",
                c as f64 / 10.0,
                (e * 10 + c) as f64 / 100.0
            ));
        }
    }
    s
}

fn thresholds(dir: &Path) -> PathBuf {
    let scores = write(dir, "s.csv", &calibration_rows());
    let out = dir.join("t.json");
    let r = aegis(
        &[
            "calibrate",
            "--scores",
            scores.to_str().unwrap(),
            "--bins",
            "2",
            "--out",
            out.to_str().unwrap(),
        ],
        dir,
    );
    assert!(r.status.success(), "{}", String::from_utf8_lossy(&r.stderr));
    out
}

fn read_json(p: &Path) -> Value {
    serde_json::from_slice(&std::fs::read(p).unwrap()).unwrap()
}

#[test]
fn calibrate_writes_the_documented_keys() {
    let dir = tempfile::tempdir().unwrap();
    let t = read_json(&thresholds(dir.path()));
    for key in ["alpha", "bins", "q_low", "tables", "stratum_source"] {
        assert!(t.get(key).is_some(), "missing {key}");
    }
    let shared = &t["tables"]["shared"];
    // Bin 0 holds fractions 0.0–0.4 → 50 scores; ⌈0.9·51⌉ = 46th smallest.
    assert_eq!(shared["n"], serde_json::json!([50, 50]));
    assert_eq!(shared["upper"].as_array().unwrap().len(), 2);
}

#[test]
fn calibrate_rejects_malformed_csvs_naming_file_line_and_value() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    let cases: &[(&str, &str, &[&str])] = &[
        (
            "missing.csv",
            "episode,score\ne0,0.5\n",
            &["missing.csv", "line 1", "\"fraction\""],
        ),
        (
            "text.csv",
            "episode,fraction,score\ne0,0.5,0.1\ne0,0.6,abc\n",
            &["text.csv", "line 3", "\"abc\"", "not a number"],
        ),
        (
            "nan.csv",
            "episode,fraction,score\ne0,0.5,NaN\n",
            &["nan.csv", "line 2", "\"NaN\"", "finite"],
        ),
        (
            "inf.csv",
            "episode,fraction,score\ne0,0.5,inf\n",
            &["inf.csv", "line 2", "\"inf\""],
        ),
        (
            "frac.csv",
            "episode,fraction,score\ne0,1.2,0.1\n",
            &["frac.csv", "line 2", "\"1.2\"", "[0, 1]"],
        ),
        (
            "neg.csv",
            "episode,fraction,score\ne0,-0.1,0.1\n",
            &["neg.csv", "line 2", "\"-0.1\""],
        ),
        (
            "ragged.csv",
            "episode,fraction,score\ne0,0.1\n",
            &["ragged.csv", "line 2", "2 fields"],
        ),
        (
            "label.csv",
            "episode,fraction,score,label\ne0,0.1,0.2,yes\n",
            &["label.csv", "line 2", "\"yes\""],
        ),
        ("empty.csv", "", &["empty.csv"]),
        (
            "noscore.csv",
            "episode,fraction\ne0,0.5\n",
            &["noscore.csv", "line 1", "\"score\""],
        ),
        (
            "noepisode.csv",
            "fraction,score\n0.5,0.1\n",
            &["noepisode.csv", "line 1", "\"episode\""],
        ),
        (
            "fracnan.csv",
            "episode,fraction,score\ne0,half,0.1\n",
            &["fracnan.csv", "line 2", "\"half\"", "not a number"],
        ),
        (
            "shared.csv",
            "episode,fraction,score,stratum\ne0,0.5,0.1,shared\n",
            &["shared.csv", "line 2", "\"shared\"", "reserved"],
        ),
        (
            "hash.csv",
            "episode,fraction,score\n#1,0.5,zz\n",
            &["hash.csv", "line 2", "\"zz\""],
        ),
        (
            "header.csv",
            "episode,fraction,score\n",
            &["header.csv", "no usable rows"],
        ),
    ];
    for (name, text, needles) in cases {
        let p = write(d, name, text);
        let out = aegis(
            &[
                "calibrate",
                "--scores",
                p.to_str().unwrap(),
                "--out",
                "t.json",
            ],
            d,
        );
        assert_one_line_error(&out, needles);
    }
    assert!(!d.join("t.json").exists(), "a failed run writes no output");
}

#[test]
fn calibrate_rejects_bad_settings() {
    let dir = tempfile::tempdir().unwrap();
    let p = write(dir.path(), "s.csv", &calibration_rows());
    let out = aegis(
        &[
            "calibrate",
            "--scores",
            p.to_str().unwrap(),
            "--alpha",
            "1.5",
            "--out",
            "t.json",
        ],
        dir.path(),
    );
    assert_one_line_error(&out, &["alpha", "1.5"]);
}

#[test]
fn calibrate_skips_failed_episodes_and_other_signals() {
    let dir = tempfile::tempdir().unwrap();
    let mut text = String::from("task,episode,label,fraction,score,signal\n");
    for c in 0..20 {
        text.push_str(&format!("t,ok,0,0.5,{},probe\n", c as f64 / 20.0));
        text.push_str("t,bad,1,0.5,0.99,probe\n");
        text.push_str("t,ok,0,0.5,5.0,chunk_delta\n");
    }
    let p = write(dir.path(), "scores.csv", &text);
    let out = dir.path().join("t.json");
    let r = aegis(
        &[
            "calibrate",
            "--scores",
            p.to_str().unwrap(),
            "--bins",
            "1",
            "--out",
            out.to_str().unwrap(),
        ],
        dir.path(),
    );
    assert!(r.status.success(), "{}", String::from_utf8_lossy(&r.stderr));
    let t = read_json(&out);
    assert_eq!(t["tables"]["shared"]["n"], serde_json::json!([20]));
    assert_eq!(t["source"]["rows_skipped_failed"], 20);
    assert_eq!(t["source"]["rows_skipped_other_signal"], 20);
}

#[test]
fn calibrate_reports_the_heldout_false_trigger_rate() {
    let dir = tempfile::tempdir().unwrap();
    let p = write(dir.path(), "s.csv", &calibration_rows());
    let h = write(
        dir.path(),
        "h.csv",
        "episode,fraction,score\nh,0.1,0.99\nh,0.2,0.0\nh,0.3,0.0\nh,0.9,0.0\n",
    );
    let out = dir.path().join("t.json");
    let r = aegis(
        &[
            "calibrate",
            "--scores",
            p.to_str().unwrap(),
            "--heldout",
            h.to_str().unwrap(),
            "--out",
            out.to_str().unwrap(),
        ],
        dir.path(),
    );
    assert!(r.status.success(), "{}", String::from_utf8_lossy(&r.stderr));
    let t = read_json(&out);
    assert_eq!(t["heldout_false_trigger"]["steps"], 4);
    assert_eq!(t["heldout_false_trigger"]["triggers"], 1);
}

fn replay(dir: &Path, trace: &str, extra: &[&str]) -> (Output, PathBuf) {
    let t = thresholds(dir);
    let r = write(dir, "r.csv", trace);
    let out = dir.join("d.json");
    let mut args = vec![
        "gate",
        "replay",
        "--thresholds",
        t.to_str().unwrap(),
        "--trace",
        r.to_str().unwrap(),
        "--horizon",
        "100",
        "--out",
        out.to_str().unwrap(),
    ];
    args.extend_from_slice(extra);
    (aegis(&args, dir), out)
}

#[test]
fn replay_writes_the_documented_decisions() {
    let dir = tempfile::tempdir().unwrap();
    let trace = "step,score\n0,0.1\n10,0.1\n20,0.1\n30,0.1\n40,0.1\n50,2.0\n60,0.0\n70,0.0\n80,0.0\n90,0.0\n";
    let (r, out) = replay(dir.path(), trace, &[]);
    assert!(r.status.success(), "{}", String::from_utf8_lossy(&r.stderr));
    let d = read_json(&out);
    for key in ["decisions", "fires", "strong_steps", "t_min", "k_max"] {
        assert!(d.get(key).is_some(), "missing {key}");
    }
    assert_eq!(
        (d["t_min"].as_u64(), d["k_max"].as_u64()),
        (Some(20), Some(5))
    );
    let decisions = d["decisions"].as_array().unwrap();
    assert_eq!(decisions.len(), 10);
    for dec in decisions {
        for key in ["step", "score", "upper", "lower", "mode", "event"] {
            assert!(dec.get(key).is_some(), "decision missing {key}");
        }
    }
    assert_eq!(decisions[5]["event"], "fire");
    assert_eq!(decisions[8]["event"], "deescalate");
    assert_eq!(d["fires"], 1);
    assert_eq!(d["strong_steps"], 30);
    // 0.45 · 10 chunks + 4.14 · 3 strong chunks, printed as a person would write it.
    assert_eq!(d["compute"].to_string(), "16.92");
}

#[test]
fn replay_treats_nan_and_inf_scores_as_logged_faults() {
    let dir = tempfile::tempdir().unwrap();
    let trace = "step,score\n0,nan\n10,0.1\n20,-inf\n30,inf\n40,0.1\n";
    let (r, out) = replay(dir.path(), trace, &[]);
    assert!(r.status.success(), "{}", String::from_utf8_lossy(&r.stderr));
    let d = read_json(&out);
    assert_eq!(
        d["faults"],
        serde_json::json!([{"step": 0, "score": "nan"}, {"step": 20, "score": "-inf"}, {"step": 30, "score": "inf"}])
    );
    // Step 0 is before t_min = 20, so it cannot fire; step 20 (−∞, a fault) fires as +∞.
    assert_eq!(d["decisions"][0]["event"], Value::Null);
    assert_eq!(d["decisions"][2]["event"], "fire");
    assert_eq!(d["complete"], false);
}

#[test]
fn replay_halt_policy_stops_at_the_fault() {
    let dir = tempfile::tempdir().unwrap();
    let (r, out) = replay(
        dir.path(),
        "step,score\n0,0.1\n10,nan\n",
        &["--fault-policy", "halt"],
    );
    assert!(r.status.success(), "{}", String::from_utf8_lossy(&r.stderr));
    let d = read_json(&out);
    assert_eq!(d["halted"], true);
    assert_eq!(d["decisions"][1]["event"], "halt");
    let (r, _) = replay(
        dir.path(),
        "step,score\n0,0.1\n10,nan\n20,0.1\n",
        &["--fault-policy", "halt"],
    );
    assert_one_line_error(&r, &["r.csv", "line 4", "halted"]);
}

#[test]
fn replay_rejects_malformed_traces_naming_file_line_and_value() {
    let dir = tempfile::tempdir().unwrap();
    let cases: &[(&str, &[&str])] = &[
        (
            "step,score\n0,0.1\n15,0.2\n",
            &["r.csv", "line 3", "\"15\"", "step 10"],
        ),
        (
            "step,score\n0,0.1\n20,0.2\n",
            &["line 3", "\"20\"", "step 10"],
        ),
        ("step,score\n10,0.1\n", &["line 2", "\"10\"", "step 0"]),
        (
            "step,score\n0,0.1\n10,high\n",
            &["line 3", "\"high\"", "not a number"],
        ),
        ("step,score\n0,\n", &["line 2", "\"score\""]),
        ("step,score\n-10,0.1\n", &["line 2", "\"-10\""]),
        (
            "step,value\n0,0.1\n",
            &["line 1", "\"score\"", "step, value"],
        ),
        ("step,score\n", &["no rows"]),
        ("step,score\n0,1e39\n", &["line 2", "\"1e39\"", "f32 range"]),
    ];
    for (trace, needles) in cases {
        let (r, _) = replay(dir.path(), trace, &[]);
        assert_one_line_error(&r, needles);
    }
    let mut long = String::from("step,score\n");
    for c in 0..11 {
        long.push_str(&format!("{},0.1\n", c * 10));
    }
    let (r, _) = replay(dir.path(), &long, &[]);
    assert_one_line_error(&r, &["line 12", "\"100\"", "horizon 100"]);
}

#[test]
fn replay_output_is_byte_identical_across_runs() {
    let dir = tempfile::tempdir().unwrap();
    let trace = "step,score\n0,0.1\n10,0.5\n20,0.9\n30,nan\n40,0.0\n50,0.0\n60,0.0\n70,0.95\n";
    let (r, out) = replay(dir.path(), trace, &[]);
    assert!(r.status.success());
    let first = std::fs::read(&out).unwrap();
    let (r, out) = replay(dir.path(), trace, &[]);
    assert!(r.status.success());
    assert_eq!(first, std::fs::read(&out).unwrap());
}

#[test]
fn replay_rejects_bad_thresholds_and_unknown_strata() {
    let dir = tempfile::tempdir().unwrap();
    let (r, _) = replay(dir.path(), "step,score\n0,0.1\n", &["--stratum", "hard"]);
    assert_one_line_error(&r, &["t.json", "\"hard\"", "known: shared"]);
    let bad = write(dir.path(), "bad.json", "{\"alpha\": 0.1}");
    let tr = write(dir.path(), "r.csv", "step,score\n0,0.1\n");
    let out = aegis(
        &[
            "gate",
            "replay",
            "--thresholds",
            bad.to_str().unwrap(),
            "--trace",
            tr.to_str().unwrap(),
            "--horizon",
            "100",
            "--out",
            "d.json",
        ],
        dir.path(),
    );
    assert_one_line_error(&out, &["bad.json", "q_low"]);
    let (r, _) = replay(dir.path(), "step,score\n0,0.1\n", &["--chunk", "0"]);
    assert_one_line_error(&r, &["chunk", "0"]);
    // A negative horizon is a bad value, not an unknown flag.
    let out = aegis(
        &[
            "gate",
            "replay",
            "--thresholds",
            "t.json",
            "--trace",
            "r.csv",
            "--horizon",
            "-5",
        ],
        dir.path(),
    );
    assert_eq!(out.status.code(), Some(2));
    let text = String::from_utf8_lossy(&out.stderr);
    assert!(
        text.contains("'-5'")
            && text.contains("--horizon")
            && !text.contains("unexpected argument"),
        "{text}"
    );
}

#[test]
fn every_command_explains_itself() {
    let dir = tempfile::tempdir().unwrap();
    for args in [
        &["--help"][..],
        &["calibrate", "--help"],
        &["gate", "replay", "--help"],
    ] {
        let out = aegis(args, dir.path());
        assert!(out.status.success());
        let text = String::from_utf8_lossy(&out.stdout);
        assert!(text.contains("Usage"), "{text}");
    }
    let text = String::from_utf8_lossy(&aegis(&["gate", "replay", "--help"], dir.path()).stdout)
        .to_string();
    assert!(
        text.contains("--horizon") && text.contains("fault"),
        "{text}"
    );
}

#[test]
fn world_list_prints_the_ten_tasks_as_text_and_json() {
    let dir = tempfile::tempdir().unwrap();
    let out = aegis(&["world", "list", "--json"], dir.path());
    assert!(out.status.success());
    let tasks: Value = serde_json::from_slice(&out.stdout).unwrap();
    let tasks = tasks.as_array().unwrap();
    assert_eq!(tasks.len(), 10);
    for (i, t) in tasks.iter().enumerate() {
        assert_eq!(t["id"], i);
        assert_eq!(t["horizon"], 280);
        assert!(t["instruction"]
            .as_str()
            .unwrap()
            .starts_with("pick up the black bowl "));
    }
    let text = String::from_utf8(aegis(&["world", "list"], dir.path()).stdout).unwrap();
    assert!(text.contains("pick up the black bowl on the cookie box and place it on the plate"));
}

#[test]
fn a_closed_pipe_ends_the_command_quietly() {
    // `aegis world list --json | head -c 0`: the reader is gone before the
    // first write, so the write meets a closed pipe every time.
    use std::process::Stdio;
    for _ in 0..3 {
        let mut child = std::process::Command::new(env!("CARGO_BIN_EXE_aegis"))
            .args(["world", "list", "--json"])
            .stdout(Stdio::piped())
            .stderr(Stdio::piped())
            .spawn()
            .unwrap();
        drop(child.stdout.take());
        let out = child.wait_with_output().unwrap();
        let stderr = String::from_utf8_lossy(&out.stderr);
        assert!(!stderr.contains("panicked"), "{stderr}");
        assert_ne!(out.status.code(), Some(101), "{stderr}");
        #[cfg(unix)]
        {
            use std::os::unix::process::ExitStatusExt;
            assert!(
                out.status.success() || out.status.signal() == Some(libc::SIGPIPE),
                "{:?}: {stderr}",
                out.status
            );
        }
    }
}

#[test]
fn calibrate_warns_when_the_gate_could_never_fire() {
    let dir = tempfile::tempdir().unwrap();
    let one = write(dir.path(), "one.csv", "episode,fraction,score\n0,0.5,0.3\n");
    let out = dir.path().join("t.json");
    let r = aegis(
        &[
            "calibrate",
            "--scores",
            one.to_str().unwrap(),
            "--out",
            out.to_str().unwrap(),
        ],
        dir.path(),
    );
    assert!(r.status.success());
    let stderr = String::from_utf8_lossy(&r.stderr);
    assert!(
        stderr.contains("warning: every upper threshold is +inf") && stderr.contains("never fire"),
        "{stderr}"
    );
    // Enough scores in every bin: no warning.
    let scores = write(dir.path(), "s2.csv", &calibration_rows());
    let r = aegis(
        &[
            "calibrate",
            "--scores",
            scores.to_str().unwrap(),
            "--bins",
            "2",
            "--out",
            "t2.json",
        ],
        dir.path(),
    );
    assert!(!String::from_utf8_lossy(&r.stderr).contains("warning"));
}

#[test]
fn a_bad_output_path_is_refused_before_any_work() {
    let dir = tempfile::tempdir().unwrap();
    // The score file does not exist either: the output path is checked first.
    let missing = dir.path().join("missing.csv");
    let missing = missing.to_str().unwrap();
    let out = aegis(
        &[
            "calibrate",
            "--scores",
            missing,
            "--out",
            "no/such/dir/t.json",
        ],
        dir.path(),
    );
    assert_one_line_error(&out, &["no/such/dir/t.json", "does not exist"]);
    let out = aegis(
        &["calibrate", "--scores", missing, "--out", "."],
        dir.path(),
    );
    assert_one_line_error(&out, &["is a directory"]);
    let t = thresholds(dir.path());
    let out = aegis(
        &[
            "gate",
            "replay",
            "--thresholds",
            t.to_str().unwrap(),
            "--trace",
            missing,
            "--horizon",
            "280",
            "--out",
            "nowhere/d.json",
        ],
        dir.path(),
    );
    assert_one_line_error(&out, &["nowhere/d.json", "does not exist"]);
}

#[test]
fn world_list_of_the_libero_configurations_shows_the_official_tasks_and_the_episode_cap() {
    let dir = tempfile::tempdir().unwrap();
    let root = Path::new(env!("CARGO_MANIFEST_DIR"));
    for (config, cap) in [
        ("examples/libero/smoke.toml", 40),
        ("examples/libero/paper.toml", 280),
    ] {
        let path = root.join(config);
        let out = aegis(
            &[
                "world",
                "list",
                "--config",
                path.to_str().unwrap(),
                "--json",
            ],
            dir.path(),
        );
        assert!(
            out.status.success(),
            "{}",
            String::from_utf8_lossy(&out.stderr)
        );
        let tasks: Value = serde_json::from_slice(&out.stdout).unwrap();
        let tasks = tasks.as_array().unwrap();
        assert_eq!(tasks.len(), 10, "{config}");
        assert_eq!(
            tasks[3]["name"],
            "pick_up_the_black_bowl_on_the_cookie_box_and_place_it_on_the_plate"
        );
        assert_eq!(
            tasks[4]["instruction"],
            "pick up the black bowl in the top drawer of the wooden cabinet and place it on the plate"
        );
        for t in tasks {
            assert_eq!(t["horizon"], 280, "{config}: the benchmark's horizon");
            assert_eq!(t["episode_steps"], cap, "{config}: the run's episode cap");
            assert!(t.get("relation").is_none());
        }
    }
    // A bad backend table is an error naming the field and the file.
    let bad = dir.path().join("bad.toml");
    std::fs::write(
        &bad,
        "[world]\nbackend = \"libero\"\n[policies.weak]\nbackend = \"lerobot\"\n",
    )
    .unwrap();
    let out = aegis(
        &["world", "list", "--config", bad.to_str().unwrap()],
        dir.path(),
    );
    assert!(!out.status.success());
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(
        err.contains("bad.toml") && err.contains("policies.weak.path"),
        "{err}"
    );
}
