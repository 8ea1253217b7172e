//! `aegis world rollout` and `aegis world eval`.

mod common;

use common::{aegis, assert_one_line_error};
use serde_json::Value;

#[test]
fn rollout_renders_a_gif_with_one_frame_per_step_and_prints_json() {
    let dir = tempfile::tempdir().unwrap();
    let out = aegis(
        &[
            "world", "rollout", "--task", "7", "--seed", "3", "--policy", "expert", "--render",
            "ep.gif", "--json",
        ],
        dir.path(),
    );
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let v: Value = serde_json::from_slice(&out.stdout).unwrap();
    for key in ["task", "seed", "policy", "success", "steps", "failure_mode"] {
        assert!(v.get(key).is_some(), "{key} missing from {v}");
    }
    assert_eq!(v["task"], 7);
    assert_eq!(v["seed"], 3);
    assert_eq!(v["success"], true);
    assert!(v["failure_mode"].is_null());
    let steps = v["steps"].as_u64().unwrap() as usize;

    let file = std::fs::File::open(dir.path().join("ep.gif")).unwrap();
    let mut options = gif::DecodeOptions::new();
    options.set_color_output(gif::ColorOutput::RGBA);
    let mut decoder = options.read_info(file).unwrap();
    let (w, h) = (decoder.width(), decoder.height());
    assert_eq!(
        (w as u32, h as u32),
        (
            aegis_world::render::WIDTH,
            aegis_world::render::HEIGHT + aegis_world::render::KEY_HEIGHT
        )
    );
    let mut frames = 0;
    let mut first = None;
    while let Some(frame) = decoder.read_next_frame().unwrap() {
        assert_eq!((frame.width, frame.height), (w, h));
        if first.is_none() {
            first = Some(frame.buffer.to_vec());
        }
        frames += 1;
    }
    // The reset, then one frame per step.
    assert_eq!(frames, steps + 1);
    // The table's colour fills the middle of the first frame's top rows.
    let px = first.unwrap();
    let at = |x: usize, y: usize| &px[4 * (y * w as usize + x)..4 * (y * w as usize + x) + 3];
    assert_eq!(at(20, 15), &[206, 172, 126]);
    // The key below the scene: light labels on the floor's colour (anti-aliased
    // text maps onto the palette's light colours), and the four swatches'
    // colours (gold ring, blue and orange gripper, green bar).
    let light = |p: &[u8]| p.iter().all(|&c| c >= 180);
    let key_top = aegis_world::render::HEIGHT as usize;
    let key: Vec<&[u8]> = (key_top..h as usize)
        .flat_map(|y| (0..w as usize).map(move |x| (x, y)))
        .map(|(x, y)| at(x, y))
        .collect();
    assert!(key.iter().any(|p| light(p)), "the key has no text");
    for colour in [
        [255u8, 210, 0],
        [40, 112, 224],
        [242, 140, 28],
        [120, 200, 120],
    ] {
        assert!(
            key.iter().any(|p| *p == colour),
            "the key has no pixel of {colour:?}"
        );
    }
    // Text fills most columns of the key's label area.
    let inked = (30..w as usize)
        .filter(|&x| (key_top..h as usize).any(|y| at(x, y) != [58, 58, 64]))
        .count();
    assert!(inked > 100, "only {inked} columns of the key carry text");
}

#[test]
fn a_noisy_rollout_reports_its_failure_and_onset() {
    let dir = tempfile::tempdir().unwrap();
    // Find a failing seed at the documented noise, through the CLI itself.
    let out = aegis(
        &[
            "world", "eval", "--seeds", "0..6", "--tasks", "2", "--noise", "0.5", "--json",
        ],
        dir.path(),
    );
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let v: Value = serde_json::from_slice(&out.stdout).unwrap();
    let failed = v["episodes"]
        .as_array()
        .unwrap()
        .iter()
        .find(|e| e["success"] == false)
        .expect("a failure among six noisy episodes")
        .clone();
    let seed = failed["seed"].to_string();
    let out = aegis(
        &[
            "world", "rollout", "--task", "2", "--seed", &seed, "--noise", "0.5", "--json",
        ],
        dir.path(),
    );
    let r: Value = serde_json::from_slice(&out.stdout).unwrap();
    assert_eq!(r["success"], false);
    assert_eq!(r["failure_mode"], failed["failure_mode"]);
    assert_eq!(r["unrecoverable_step"], failed["unrecoverable_step"]);
    assert!(r["failure_mode"].is_string());
}

#[test]
fn eval_reports_pooled_and_per_task_success_with_wilson_intervals() {
    let dir = tempfile::tempdir().unwrap();
    let run = |threads: &str| {
        let out = aegis(
            &[
                "world",
                "eval",
                "--policy",
                "expert",
                "--seeds",
                "0..4",
                "--tasks",
                "0,9",
                "--json",
                "--threads",
                threads,
            ],
            dir.path(),
        );
        assert!(
            out.status.success(),
            "{}",
            String::from_utf8_lossy(&out.stderr)
        );
        out.stdout
    };
    let one = run("1");
    assert_eq!(
        one,
        run("2"),
        "the result does not depend on the thread count"
    );
    let v: Value = serde_json::from_slice(&one).unwrap();
    assert_eq!(v["policy"], "expert");
    let pooled = &v["pooled"];
    assert_eq!(pooled["n"], 8);
    let k = pooled["success"].as_u64().unwrap();
    assert!((pooled["rate"].as_f64().unwrap() - k as f64 / 8.0).abs() < 1e-12);
    let w = pooled["wilson"].as_array().unwrap();
    assert!(w[0].as_f64().unwrap() <= w[1].as_f64().unwrap());
    let tasks = v["tasks"].as_array().unwrap();
    assert_eq!(tasks.len(), 2);
    assert_eq!(tasks[1]["task"], 9);
    for t in tasks {
        for key in ["task", "success", "n", "rate", "wilson"] {
            assert!(t.get(key).is_some(), "{key} missing from {t}");
        }
    }
}

#[test]
fn unknown_tasks_and_bad_seed_ranges_are_one_line_errors() {
    let dir = tempfile::tempdir().unwrap();
    let out = aegis(&["world", "rollout", "--task", "12"], dir.path());
    assert_one_line_error(&out, &["unknown task 12", "0..=9", "0: spatial_00"]);
    let out = aegis(&["world", "eval", "--seeds", "5..5"], dir.path());
    assert_one_line_error(&out, &["--seeds \"5..5\"", "A < B"]);
    // A negative start is a bad range, not an unknown flag.
    let out = aegis(&["world", "eval", "--seeds", "-1..2"], dir.path());
    assert_one_line_error(&out, &["--seeds \"-1..2\"", "A < B"]);
    let out = aegis(
        &["world", "eval", "--seeds", "0..2", "--tasks", "3,40"],
        dir.path(),
    );
    assert_one_line_error(&out, &["unknown task 40"]);
    let out = aegis(
        &["world", "rollout", "--task", "1", "--noise=-1"],
        dir.path(),
    );
    assert_one_line_error(&out, &["noise", "-1"]);
    // Action noise is the expert's: a learned policy's eval says so, not "expert noise".
    let out = aegis(
        &[
            "world",
            "eval",
            "--policy",
            "strong",
            "--seeds",
            "0..1",
            "--noise=-1",
        ],
        dir.path(),
    );
    assert_one_line_error(&out, &["--noise and --perturb apply to the expert only"]);
}

#[test]
fn options_that_cannot_apply_and_huge_numbers_are_one_line_errors() {
    let dir = tempfile::tempdir().unwrap();
    // A seed range past the limit is refused before anything is allocated.
    let out = aegis(
        &[
            "world",
            "eval",
            "--seeds",
            "0..18446744073709551615",
            "--tasks",
            "0",
        ],
        dir.path(),
    );
    assert_one_line_error(&out, &["18446744073709551615 seeds", "at most 1000000"]);
    // --render writes a GIF, and says so rather than writing one under another name.
    let out = aegis(
        &["world", "rollout", "--task", "0", "--render", "out.png"],
        dir.path(),
    );
    assert_one_line_error(&out, &["--render out.png", "animated GIF", ".gif"]);
    assert!(!dir.path().join("out.png").exists());
    // The expert has no weights.
    let out = aegis(
        &["world", "rollout", "--task", "0", "--weights", "some/dir"],
        dir.path(),
    );
    assert_one_line_error(&out, &["--weights some/dir", "the expert is scripted"]);
    let out = aegis(
        &["world", "eval", "--seeds", "0..1", "--weights", "some/dir"],
        dir.path(),
    );
    assert_one_line_error(&out, &["--weights some/dir", "the expert is scripted"]);
    // A huge noise is refused in a short line, not printed in 300 digits.
    let out = aegis(
        &["world", "rollout", "--task", "0", "--noise", "1e308"],
        dir.path(),
    );
    assert_one_line_error(&out, &["--noise", "[0, 10]"]);
    assert!(String::from_utf8_lossy(&out.stderr).len() < 400);
    // A negative number is a value, not an unknown flag.
    let out = aegis(
        &["world", "rollout", "--task", "0", "--perturb", "-0.5"],
        dir.path(),
    );
    assert_one_line_error(&out, &["--perturb -0.5", "[0, 1]"]);
}

#[test]
fn quick_training_writes_a_policy_that_eval_runs_identically_on_one_and_two_threads() {
    let dir = tempfile::tempdir().unwrap();
    let out = aegis(
        &[
            "world", "train", "--policy", "weak", "--quick", "--out", "weak",
        ],
        dir.path(),
    );
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    for f in ["model.safetensors", "config.json", "train.json"] {
        assert!(dir.path().join("weak").join(f).is_file(), "{f} missing");
    }
    let report: Value =
        serde_json::from_slice(&std::fs::read(dir.path().join("weak/train.json")).unwrap())
            .unwrap();
    let losses = report["training"]["losses"].as_array().unwrap();
    let first = losses[0][1].as_f64().unwrap();
    let last = report["training"]["final_loss"].as_f64().unwrap();
    assert!(last < 0.7 * first, "loss {first} -> {last}");

    let eval = |rayon: &str, threads: &str| {
        let out = std::process::Command::new(env!("CARGO_BIN_EXE_aegis"))
            .current_dir(dir.path())
            .env("RAYON_NUM_THREADS", rayon)
            .args([
                "world",
                "eval",
                "--policy",
                "weak",
                "--weights",
                "weak",
                "--seeds",
                "0..2",
                "--tasks",
                "2,7",
                "--json",
                "--threads",
                threads,
            ])
            .output()
            .unwrap();
        assert!(
            out.status.success(),
            "{}",
            String::from_utf8_lossy(&out.stderr)
        );
        out.stdout
    };
    let one = eval("1", "1");
    assert_eq!(
        one,
        eval("2", "2"),
        "1 and 2 threads give the same episodes"
    );
    let v: Value = serde_json::from_slice(&one).unwrap();
    assert_eq!(v["policy"], "weak");
    assert_eq!(v["pooled"]["n"], 4);

    // The wrong policy's directory is refused by name.
    let out = aegis(
        &[
            "world",
            "eval",
            "--policy",
            "strong",
            "--weights",
            "weak",
            "--seeds",
            "0..1",
        ],
        dir.path(),
    );
    assert_one_line_error(&out, &["holds the policy \"weak\", not \"strong\""]);
}

#[test]
fn study_reports_recoverability_and_the_early_window_probe_on_the_shipped_policies() {
    let dir = tempfile::tempdir().unwrap();
    let out = aegis(&["world", "study", "--seeds", "0..2", "--json"], dir.path());
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let v: Value = serde_json::from_slice(&out.stdout).unwrap();
    assert_eq!(v["weak"]["n"], 20);
    let failures = v["recoverability"]["failures"].as_u64().unwrap();
    assert_eq!(20 - v["weak"]["success"].as_u64().unwrap(), failures);
    assert!(v["recoverability"]["recovered"].as_u64().unwrap() <= failures);
    assert_eq!(v["recoverability"]["takeover_step"], 90);
    // Pinned (measured with this command): 5 of 20 solved, 8 of 15 failures
    // recovered, held-out AUROC 0.617 over the test chunks. The band allows for
    // another CPU's rounding, not for a change of policy, pooling or probe.
    assert_eq!(v["weak"]["success"], 5);
    assert_eq!(v["recoverability"]["recovered"], 8);
    let auroc = v["signal"]["auroc"].as_f64().unwrap();
    assert!((auroc - 0.617).abs() < 0.03, "AUROC {auroc}, pinned 0.617");
    assert_eq!(v["signal"]["layer"], "expert.layers.0.self_attn.o_proj");
    assert!(v["signal"]["live_feature"]["mean_std"].as_f64().unwrap() > 0.0);
}

#[test]
fn rollout_runs_a_learned_policy_with_one_frame_per_step_and_matches_eval() {
    let dir = tempfile::tempdir().unwrap();
    let out = aegis(
        &[
            "world", "rollout", "--task", "0", "--seed", "3", "--policy", "weak", "--render",
            "weak.gif", "--json",
        ],
        dir.path(),
    );
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let v: Value = serde_json::from_slice(&out.stdout).unwrap();
    assert_eq!(v["policy"], "weak");
    let steps = v["steps"].as_u64().unwrap() as usize;
    let file = std::fs::File::open(dir.path().join("weak.gif")).unwrap();
    let mut decoder = gif::DecodeOptions::new().read_info(file).unwrap();
    let mut frames = 0;
    while decoder.read_next_frame().unwrap().is_some() {
        frames += 1;
    }
    assert_eq!(
        frames,
        steps + 1,
        "one frame for the reset and one per step"
    );
    // The same episode as `world eval` runs it.
    let eval = aegis(
        &[
            "world", "eval", "--policy", "weak", "--seeds", "3..4", "--tasks", "0", "--json",
        ],
        dir.path(),
    );
    let e: Value = serde_json::from_slice(&eval.stdout).unwrap();
    assert_eq!(
        e["pooled"]["success"].as_u64(),
        Some(v["success"].as_bool().unwrap() as u64)
    );
    let noisy = aegis(
        &[
            "world", "rollout", "--task", "0", "--policy", "weak", "--noise", "0.1",
        ],
        dir.path(),
    );
    assert!(String::from_utf8_lossy(&noisy.stderr).contains("expert only"));
}

#[test]
#[ignore = "needs the Python environment (scripts/setup-python.sh, scripts/install-package.sh); scripts/test.sh runs it"]
fn world_check_names_each_missing_policy_file_and_run_refuses_to_start() {
    let dir = tempfile::tempdir().unwrap();
    let root = std::path::Path::new(env!("CARGO_MANIFEST_DIR"));
    // The LIBERO smoke's configuration, its models and gate in a directory that is empty.
    let missing = dir.path().join("nowhere");
    let text = std::fs::read_to_string(root.join("examples/libero/smoke.toml"))
        .unwrap()
        .replace("target/libero-smoke/", &format!("{}/", missing.display()));
    let config = dir.path().join("smoke.toml");
    std::fs::write(&config, text).unwrap();
    let python = root.join(".venv/bin/python");
    let run = |args: &[&str]| {
        std::process::Command::new(env!("CARGO_BIN_EXE_aegis"))
            .current_dir(dir.path())
            .args(args)
            .env("AEGIS_WORKER_PYTHON", &python)
            .output()
            .unwrap()
    };
    let cfg = config.to_str().unwrap();
    let out = run(&["world", "check", "--config", cfg]);
    let stdout = String::from_utf8_lossy(&out.stdout);
    assert_eq!(out.status.code(), Some(1), "{stdout}");
    let policy = format!("{}/tiny/policy", missing.display());
    for role in ["weak", "strong", "second_strong"] {
        let line = format!("policy: {policy}: config.json");
        assert!(
            stdout
                .lines()
                .any(|l| l.starts_with("MISSING") && l.contains(role) && l.ends_with(&line)),
            "{role}: {stdout}"
        );
    }
    let out = run(&["world", "check", "--config", cfg, "--json"]);
    let doc: Value = serde_json::from_slice(&out.stdout).unwrap();
    assert_eq!(doc["ok"], false, "{doc}");
    // `aegis run` makes the same check before any episode and names the files.
    let run_dir = dir.path().join("run");
    let out = run(&["run", "--config", cfg, "--run", run_dir.to_str().unwrap()]);
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(!out.status.success(), "{stderr}");
    assert!(stderr.contains("not all on this machine"), "{stderr}");
    assert!(
        stderr.contains(&format!("{policy}: config.json")),
        "{stderr}"
    );
    assert!(!run_dir.join("pilot/episodes").exists(), "{stderr}");
    // An embedded configuration has nothing to check.
    let embedded = dir.path().join("embedded.toml");
    std::fs::write(&embedded, "[grid]\nseeds = 2\n").unwrap();
    let out = run(&["world", "check", "--config", embedded.to_str().unwrap()]);
    assert!(out.status.success());
    assert!(String::from_utf8_lossy(&out.stderr).contains("nothing to check"));
}
