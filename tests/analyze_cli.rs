//! `aegis analyze` driven as a user would: on the shipped example and on
//! malformed tables.

mod common;

use common::{aegis, assert_one_line_error};
use std::path::Path;
use std::process::Output;

use serde_json::Value;

/// `aegis analyze` on the shipped example with small resample counts.
fn analyze_example(out: &Path, cwd: &Path) -> Output {
    let (cells, scores) = (example("cells.csv"), example("scores.csv"));
    let args = [
        "analyze",
        "--cells",
        &cells,
        "--scores",
        &scores,
        "--boot",
        "500",
        "--cluster-boot",
        "100",
        "--out",
    ];
    let mut all: Vec<&str> = args.to_vec();
    all.push(out.to_str().unwrap());
    aegis(&all, cwd)
}

/// Reads a summary.json the binary wrote: it must parse as the typed, versioned
/// `Summary`. With `AEGIS_SUMMARY_DUMP=DIR` (set by .ci/run) a copy is kept in
/// DIR, so that every summary the tests produce is also validated against
/// docs/summary.schema.json by an independent JSON Schema validator.
fn read_summary(path: &Path) -> Value {
    let text = std::fs::read_to_string(path).unwrap();
    if let Err(e) = aegis_analysis::Summary::from_json_str(&text) {
        panic!("{}: not a valid Summary: {e}", path.display());
    }
    if let Some(dir) = std::env::var_os("AEGIS_SUMMARY_DUMP") {
        use std::sync::atomic::{AtomicUsize, Ordering};
        static N: AtomicUsize = AtomicUsize::new(0);
        let dir = Path::new(&dir);
        std::fs::create_dir_all(dir).unwrap();
        let name = format!(
            "analyze_cli-{}-{}.json",
            std::process::id(),
            N.fetch_add(1, Ordering::SeqCst)
        );
        std::fs::write(dir.join(name), &text).unwrap();
    }
    serde_json::from_str(&text).unwrap()
}

fn example(name: &str) -> String {
    format!("{}/examples/analyze/{name}", env!("CARGO_MANIFEST_DIR"))
}

#[test]
fn analyze_writes_the_documented_summary_and_tables() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("analysis");
    let r = analyze_example(&out, dir.path());
    assert!(r.status.success(), "{}", String::from_utf8_lossy(&r.stderr));
    let s: Value = read_summary(&out.join("summary.json"));
    for key in [
        "n_cells",
        "n_a_fail",
        "arms",
        "primary",
        "secondary",
        "strata",
        "auroc",
        "kill",
        "robustness",
        "budget",
        "paper_sign_test",
    ] {
        assert!(s.get(key).is_some(), "summary.json lacks {key}");
    }
    for arm in [
        "A",
        "B",
        "C",
        "D",
        "always_strong",
        "helm",
        "safe",
        "second_strong",
    ] {
        for key in [
            "n",
            "success",
            "marginal",
            "wilson",
            "recovered",
            "rtr",
            "preserved",
            "disrupted",
            "duty_cycle",
        ] {
            assert!(s["arms"][arm].get(key).is_some(), "arms.{arm} lacks {key}");
        }
    }
    let names: Vec<&str> = s["primary"]
        .as_array()
        .unwrap()
        .iter()
        .map(|c| c["name"].as_str().unwrap())
        .collect();
    assert_eq!(names, ["B>A", "B>C", "B>D"]);
    for c in s["primary"].as_array().unwrap() {
        for key in [
            "test",
            "b_wins",
            "other_wins",
            "p",
            "mid_p",
            "p_holm",
            "diff",
            "ci",
            "won",
        ] {
            assert!(c.get(key).is_some(), "{} lacks {key}", c["name"]);
        }
    }
    for c in s["secondary"].as_array().unwrap() {
        assert!(c.get("p_bh").is_some());
    }
    // Every contrast carries its budget parity; the example's C and D replay
    // B's strong steps exactly, so they are matched and A (weak-only) is not.
    for c in s["primary"]
        .as_array()
        .unwrap()
        .iter()
        .chain(s["secondary"].as_array().unwrap())
    {
        let b = &c["budget"];
        for key in ["ratio_a_fail", "ratio_all", "tolerance", "matched"] {
            assert!(b.get(key).is_some(), "{}: budget lacks {key}", c["name"]);
        }
        assert_eq!(b["tolerance"], serde_json::json!([0.95, 1.05]));
    }
    assert_eq!(s["primary"][0]["budget"]["matched"], false);
    assert_eq!(s["primary"][1]["budget"]["ratio_a_fail"], 1.0);
    assert_eq!(s["primary"][1]["budget"]["matched"], true);
    for arm in [
        "A",
        "C",
        "D",
        "always_strong",
        "helm",
        "safe",
        "second_strong",
    ] {
        let a = &s["budget"]["arms"][arm];
        for key in ["a_fail", "all", "ratio_a_fail", "ratio_all", "matched"] {
            assert!(a.get(key).is_some(), "budget.arms.{arm} lacks {key}");
        }
        // The example's cell table has no unspent columns: unknown, not zero.
        assert_eq!(a["all"]["unspent"]["success"], Value::Null, "{arm}");
    }
    // B>A is the net benefit over all cells: B's recoveries against its disruptions.
    let net = &s["primary"][0];
    assert_eq!(net["name"], "B>A");
    assert_eq!(net["test"], "mcnemar");
    assert_eq!(
        net["b_wins"], s["arms"]["B"]["recovered"],
        "every A-failure B recovers is a recovered cell"
    );
    assert_eq!(net["other_wins"], s["arms"]["B"]["disrupted"]);
    assert_eq!(net["n_pairs"], s["n_cells"]);
    // The paper's sign test beside it, on A's failing pool.
    let paper = &s["paper_sign_test"];
    for key in ["recovered", "n_pairs", "p", "mid_p", "test", "tested"] {
        assert!(paper.get(key).is_some(), "paper_sign_test lacks {key}");
    }
    assert_eq!(paper["recovered"], s["arms"]["B"]["recovered"]);
    assert_eq!(paper["test"], "binomial");
    assert_eq!(s["robustness"]["unaligned_cells"], 0);
    for st in ["easy", "medium", "hard"] {
        for key in ["n_a_fail", "primary", "floor_met"] {
            assert!(
                s["strata"][st].get(key).is_some(),
                "strata.{st} lacks {key}"
            );
        }
    }
    let early = &s["auroc"]["early_window"];
    for key in ["auroc", "delong_ci", "cluster_ci", "n_episodes"] {
        assert!(early.get(key).is_some(), "auroc.early_window lacks {key}");
    }
    assert_eq!(s["auroc"]["by_fraction"].as_array().unwrap().len(), 10);
    // Present and filled in, not just present.
    for c in s["primary"].as_array().unwrap() {
        for key in ["p", "mid_p", "p_holm", "diff", "b_wins"] {
            assert!(c[key].is_number(), "{}: {key} is {}", c["name"], c[key]);
        }
        assert!(c["ci"][0].is_number() && c["ci"][1].is_number());
    }
    assert!(s["arms"]["B"]["rtr"].is_number() && s["arms"]["B"]["wilson"][0].is_number());
    assert!(
        early["auroc"].is_number()
            && early["delong_ci"][1].is_number()
            && early["cluster_ci"][0].is_number()
    );
    // The cell table carries B at five α: the sweep has five points, one of them the headline.
    let sweep = s["alpha_sweep"].as_array().unwrap();
    assert_eq!(sweep.len(), 5);
    assert_eq!(sweep.iter().filter(|p| p["headline"] == true).count(), 1);
    assert_eq!(
        s["arms"]["B"]["n"], 200,
        "sweep rows stay out of the headline analysis"
    );
    for k in ["K1", "K2", "K3"] {
        assert!(s["kill"][k].get("triggered").is_some() && s["kill"][k].get("why").is_some());
    }
    for t in [
        "confirm-rtr",
        "harm",
        "budget",
        "strata",
        "kill",
        "deviations",
    ] {
        for ext in ["csv", "md", "tex"] {
            assert!(out.join(format!("{t}.{ext}")).exists(), "{t}.{ext} missing");
        }
    }
    // Same inputs and seed: byte-identical summary.
    let again = dir.path().join("again");
    let r = analyze_example(&again, dir.path());
    assert!(r.status.success());
    let strip = |p: &Path| {
        let mut v: Value = serde_json::from_slice(&std::fs::read(p).unwrap()).unwrap();
        v["inputs"] = Value::Null;
        v
    };
    assert_eq!(
        strip(&out.join("summary.json")),
        strip(&again.join("summary.json"))
    );
}

#[test]
fn analyze_rejects_malformed_cell_tables_naming_file_line_and_value() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    let cases: &[(&str, &str, &[&str])] = &[
        (
            "arm.csv",
            "task,seed,arm,success\nt,0,A,0\nt,0,Z,1\n",
            &["arm.csv", "line 3", "\"Z\"", "unknown arm"],
        ),
        (
            "succ.csv",
            "task,seed,arm,success\nt,0,A,yes\n",
            &["succ.csv", "line 2", "\"yes\"", "0 or 1"],
        ),
        (
            "seed.csv",
            "task,seed,arm,success\nt,x,A,0\n",
            &["seed.csv", "line 2", "\"x\"", "integer"],
        ),
        (
            "col.csv",
            "task,arm,success\nt,A,0\n",
            &["col.csv", "line 1", "\"seed\""],
        ),
        (
            "dup.csv",
            "task,seed,arm,success\nt,0,A,0\nt,0,A,1\n",
            &["dup.csv", "duplicate row", "line 3", "line 2"],
        ),
        (
            "strat.csv",
            "task,seed,arm,success,stratum\nt,0,A,0,tough\n",
            &["strat.csv", "line 2", "\"tough\""],
        ),
        (
            "steps.csv",
            "task,seed,arm,success,steps,strong_steps\nt,0,B,0,10,20\n",
            &["steps.csv", "line 2", "exceeds steps"],
        ),
        (
            "noa.csv",
            "task,seed,arm,success\nt,0,B,0\n",
            &["noa.csv", "no arm A"],
        ),
        (
            "empty.csv",
            "task,seed,arm,success\n",
            &["empty.csv", "no rows"],
        ),
        (
            "alpha.csv",
            "task,seed,arm,success,alpha\nt,0,A,0,\nt,0,B,1,1.5\n",
            &["alpha.csv", "line 3", "\"1.5\"", "(0, 1)"],
        ),
        (
            "sweepc.csv",
            "task,seed,arm,success,alpha\nt,0,A,0,\nt,0,helm,1,0.05\n",
            &["sweepc.csv", "line 3", "only B and the controls matched to it", "helm"],
        ),
        (
            "planned.csv",
            "task,seed,arm,success,planned_strong_steps\nt,0,A,0,\nt,0,C,1,-3\n",
            &["planned.csv", "line 3", "\"planned_strong_steps\"", "\"-3\"", "non-negative integer"],
        ),
        (
            "unspent.csv",
            "task,seed,arm,success,unspent_horizon\nt,0,A,0,\nt,0,C,1,x\n",
            &["unspent.csv", "line 3", "\"unspent_horizon\"", "\"x\""],
        ),
        (
            "overspent.csv",
            "task,seed,arm,success,planned_strong_steps,unspent_success,unspent_failure,unspent_horizon\n\
             t,0,A,0,,,,\nt,0,C,1,10,4,0,7\n",
            &["overspent.csv", "line 3", "\"10\"", "fewer planned strong steps than unspent"],
        ),
    ];
    for (name, text, needles) in cases {
        std::fs::write(d.join(name), text).unwrap();
        let out = aegis(
            &["analyze", "--cells", name, "--boot", "10", "--out", "o"],
            d,
        );
        assert_one_line_error(&out, needles);
    }
    std::fs::write(
        d.join("ok.csv"),
        "task,seed,arm,success\nt,0,A,0\nt,0,B,1\n",
    )
    .unwrap();
    std::fs::write(
        d.join("s.csv"),
        "task,episode,label,fraction,score\nt,0,1,0.1,nan\n",
    )
    .unwrap();
    let out = aegis(
        &[
            "analyze", "--cells", "ok.csv", "--scores", "s.csv", "--boot", "10", "--out", "o",
        ],
        d,
    );
    assert_one_line_error(&out, &["s.csv", "line 2", "\"nan\"", "finite"]);
}

#[test]
fn the_plan_hash_is_checked_and_a_change_is_refused_or_recorded() {
    use sha2::{Digest, Sha256};
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    std::fs::copy(example("cells.csv"), d.join("cells.csv")).unwrap();
    let plan = "[analysis]\nboot = 200\nseed = 3\n\n[grid]\ntasks = 10\n";
    std::fs::write(d.join("prereg.toml"), plan).unwrap();
    let hash: String = Sha256::digest(plan.as_bytes())
        .iter()
        .map(|b| format!("{b:02x}"))
        .collect();
    let run = |extra: &[&str]| {
        let mut args = vec![
            "analyze",
            "--cells",
            "cells.csv",
            "--plan",
            "prereg.toml",
            "--out",
            "o",
        ];
        args.extend_from_slice(extra);
        aegis(&args, d)
    };
    let summary = || -> Value { read_summary(&d.join("o/summary.json")) };

    // Not recorded: analysed, with a deviation.
    assert!(run(&[]).status.success());
    assert_eq!(summary()["plan"]["status"], "not recorded");
    assert_eq!(
        summary()["settings"]["boot"],
        200,
        "the plan's [analysis] table sets the settings"
    );

    // Recorded beside the cells and matching: no plan deviation.
    std::fs::write(d.join("plan.sha256"), format!("{hash}  prereg.toml\n")).unwrap();
    assert!(run(&[]).status.success());
    let s = summary();
    assert_eq!(s["plan"]["status"], "matches");
    assert!(s["deviations"]
        .as_array()
        .unwrap()
        .iter()
        .all(|x| !x["what"].as_str().unwrap().contains("plan")));

    // Changed after freezing: refused with one line, unless accepted with a reason.
    std::fs::write(
        d.join("prereg.toml"),
        plan.replace("boot = 200", "boot = 100"),
    )
    .unwrap();
    let out = run(&[]);
    assert_one_line_error(&out, &["prereg.toml", "changed since it was frozen", &hash]);
    assert!(run(&[
        "--accept-plan-change",
        "bootstrap size reduced for a smoke test"
    ])
    .status
    .success());
    let s = summary();
    assert_eq!(s["plan"]["status"], "changed (accepted)");
    assert!(s["deviations"]
        .as_array()
        .unwrap()
        .iter()
        .any(|x| x["why"] == "bootstrap size reduced for a smoke test"));

    // A typo in the plan's [analysis] table is an error, not a silent default.
    std::fs::write(d.join("prereg.toml"), "[analysis]\nbootstrap = 5\n").unwrap();
    assert_one_line_error(
        &run(&["--plan-sha256", "00"]),
        &["prereg.toml", "bootstrap"],
    );
}

/// A plan cannot certify itself: an edited plan passed with its own hash
/// (`--plan-sha256`) is not "matches" without the run's record, and against
/// the run's record it is refused. A flag that disagrees with the plan is
/// refused; one the plan does not fix is a deviation; with no plan, every
/// non-default setting is named.
#[test]
fn a_plan_is_checked_against_the_runs_record_and_its_flags() {
    use sha2::{Digest, Sha256};
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    std::fs::copy(example("cells.csv"), d.join("cells.csv")).unwrap();
    let sha = |text: &str| -> String {
        Sha256::digest(text.as_bytes())
            .iter()
            .map(|b| format!("{b:02x}"))
            .collect()
    };
    let frozen = "[analysis]\nboot = 200\nparity_tolerance = [0.95, 1.05]\n";
    let edited = frozen.replace("[0.95, 1.05]", "[0.85, 1.15]");
    std::fs::write(d.join("prereg.toml"), &edited).unwrap();
    let run = |extra: &[&str]| {
        let mut args = vec!["analyze", "--cells", "cells.csv", "--out", "o"];
        args.extend_from_slice(extra);
        aegis(&args, d)
    };
    let summary = || -> Value { read_summary(&d.join("o/summary.json")) };
    let deviations = || -> Vec<String> {
        summary()["deviations"]
            .as_array()
            .unwrap()
            .iter()
            .map(|x| format!("{} | {}", x["what"], x["effect"]))
            .collect()
    };
    let own = sha(&edited);
    // No record beside the cells: the edited plan's own hash is not a match.
    let out = run(&["--plan", "prereg.toml", "--plan-sha256", &own]);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    assert_eq!(summary()["plan"]["status"], "not recorded");
    assert!(
        deviations()
            .iter()
            .any(|x| x.contains("only the hash given on the command line")),
        "{:?}",
        deviations()
    );
    // The run recorded the frozen plan's hash: the edited plan is refused,
    // and so is a --plan-sha256 that disagrees with the record.
    std::fs::write(
        d.join("plan.sha256"),
        format!("{}  prereg.toml\n", sha(frozen)),
    )
    .unwrap();
    assert_one_line_error(
        &run(&["--plan", "prereg.toml", "--plan-sha256", &own]),
        &["--plan-sha256", "differs from the hash the run recorded"],
    );
    assert_one_line_error(
        &run(&["--plan", "prereg.toml"]),
        &["changed since it was frozen"],
    );
    // The frozen plan matches; a flag that disagrees with it is refused.
    std::fs::write(d.join("prereg.toml"), frozen).unwrap();
    assert!(run(&["--plan", "prereg.toml"]).status.success());
    assert_eq!(summary()["plan"]["status"], "matches");
    assert_one_line_error(
        &run(&["--plan", "prereg.toml", "--parity-tolerance", "0.85,1.15"]),
        &[
            "--parity-tolerance",
            "differs from the plan's parity_tolerance = [0.95, 1.05]",
        ],
    );
    assert_one_line_error(
        &run(&["--plan", "prereg.toml", "--boot", "50"]),
        &["--boot 50", "boot = 200"],
    );
    // The same value as the plan is fine; a setting the plan does not fix is a deviation.
    assert!(
        run(&["--plan", "prereg.toml", "--boot", "200", "--seed", "7"])
            .status
            .success()
    );
    assert_eq!(summary()["settings"]["seed"], 7);
    assert!(
        deviations()
            .iter()
            .any(|x| x.contains("seed = 7 from the command line")),
        "{:?}",
        deviations()
    );
    // No plan: the deviation names every non-default setting.
    assert!(run(&["--boot", "50", "--parity-tolerance", "0.85,1.15"])
        .status
        .success());
    let all = deviations().join("\n");
    assert!(
        all.contains("defaults except boot = 50, parity-tolerance = 0.85,1.15"),
        "{all}"
    );
}

/// A cell table with the runner's budget columns: C plans B's 40 strong steps
/// per cell and runs 36 (4 unspent: by success where C succeeded, cut by T
/// where it failed); D runs all 40.
fn budget_cells() -> String {
    let mut t = String::from(
        "task,seed,arm,success,steps,strong_steps,planned_strong_steps,unspent_success,unspent_failure,unspent_horizon\n",
    );
    for seed in 0..30 {
        let a_fails = seed < 20;
        let (b, c) = (seed % 3 != 0, seed % 2 == 0);
        t.push_str(&format!(
            "t{},{seed},A,{},200,0,,,,\n",
            seed % 3,
            !a_fails as u8
        ));
        t.push_str(&format!("t{},{seed},B,{},200,40,,,,\n", seed % 3, b as u8));
        t.push_str(&format!(
            "t{},{seed},C,{},200,36,40,{},0,{}\n",
            seed % 3,
            c as u8,
            if c { 4 } else { 0 },
            if c { 0 } else { 4 }
        ));
        t.push_str(&format!(
            "t{},{seed},D,{},200,40,40,0,0,0\n",
            seed % 3,
            c as u8
        ));
    }
    t
}

#[test]
fn budget_parity_is_measured_shown_and_its_tolerance_set() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    std::fs::write(d.join("cells.csv"), budget_cells()).unwrap();
    let run = |extra: &[&str]| {
        let mut args = vec![
            "analyze",
            "--cells",
            "cells.csv",
            "--boot",
            "50",
            "--out",
            "o",
        ];
        args.extend_from_slice(extra);
        aegis(&args, d)
    };
    let summary = || -> Value { read_summary(&d.join("o/summary.json")) };
    let r = run(&[]);
    assert!(r.status.success(), "{}", String::from_utf8_lossy(&r.stderr));
    let s = summary();
    let c = &s["budget"]["arms"]["C"];
    assert_eq!(c["a_fail"]["strong_steps"], 20 * 36);
    assert_eq!(c["a_fail"]["b_strong_steps"], 20 * 40);
    assert_eq!(c["all"]["planned_strong_steps"], 30 * 40);
    // C succeeds on the 15 even seeds (10 of them A-failing).
    assert_eq!(c["all"]["unspent"]["success"], 15 * 4);
    assert_eq!(c["a_fail"]["unspent"]["success"], 10 * 4);
    assert_eq!(c["all"]["unspent"]["horizon"], 15 * 4);
    assert_eq!(c["all"]["unspent"]["failure"], 0);
    assert_eq!(s["primary"][1]["name"], "B>C");
    assert_eq!(s["primary"][1]["budget"]["matched"], false);
    assert_eq!(s["primary"][2]["budget"]["matched"], true);
    // The labels reach the tables and the headline.
    let read = |name: &str| std::fs::read_to_string(d.join("o").join(name)).unwrap();
    let confirm = read("confirm-rtr.md");
    assert!(
        confirm.contains("not budget-matched (ratio 0.900 A-failing, 0.900 all cells)"),
        "{confirm}"
    );
    assert!(
        confirm.contains("not budget-matched (weak-only floor)"),
        "{confirm}"
    );
    assert!(
        confirm.contains("matched (ratio 1.000 A-failing, 1.000 all cells)"),
        "{confirm}"
    );
    assert!(
        confirm.contains("B>A (net benefit, all 30 cells)"),
        "{confirm}"
    );
    assert!(confirm.contains("B>A as the paper tests it"), "{confirm}");
    let budget = read("budget.csv");
    assert!(
        budget
            .lines()
            .any(|l| l
                .starts_with("C,20,720,800,0.900,30,1080,1200,0.900,800 / 1200,40 / 60,0 / 0,")),
        "{budget}"
    );
    assert!(read("budget.tex").contains("\\toprule"));
    let report = read("report.md");
    assert!(
        report.lines().any(|l| l.starts_with("| B>C |")
            && l.contains("not budget-matched (its strong steps are 0.900 of B's on the A-failing pool and 0.900 over all cells")),
        "{report}"
    );
    assert!(
        report.contains("B>A (net benefit, all 30 cells)"),
        "{report}"
    );

    // A wider tolerance from the command line matches C.
    assert!(run(&["--parity-tolerance", "0.85,1.1"]).status.success());
    let s = summary();
    assert_eq!(s["primary"][1]["budget"]["matched"], true);
    assert_eq!(
        s["settings"]["parity_tolerance"],
        serde_json::json!([0.85, 1.1])
    );
    let bad = run(&["--parity-tolerance", "0.9"]);
    assert!(!bad.status.success());
    assert!(String::from_utf8_lossy(&bad.stderr).contains("expected two numbers LO,HI"));
    assert_one_line_error(
        &run(&["--parity-tolerance", "1.02,1.05"]),
        &["parity tolerance [1.02, 1.05]", "0 < lo <= 1 <= hi"],
    );
}

#[test]
fn the_plan_sets_the_parity_tolerance_and_its_deviations_reach_the_summary() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    std::fs::write(d.join("cells.csv"), budget_cells()).unwrap();
    let plan = "[analysis]\nboot = 50\nparity_tolerance = [0.85, 1.1]\n\n\
                [[deviations]]\nwhat = \"main seeds 0-29 reused\"\nwhy = \"accepted: a smoke test\"\neffect = \"the confirmatory seeds are not fresh\"\n\n\
                [[deviations]]\nwhat = \"second\"\nwhy = \"w\"\neffect = \"e\"\n";
    std::fs::write(d.join("prereg.toml"), plan).unwrap();
    let run = || {
        aegis(
            &[
                "analyze",
                "--cells",
                "cells.csv",
                "--plan",
                "prereg.toml",
                "--out",
                "o",
            ],
            d,
        )
    };
    let r = run();
    assert!(r.status.success(), "{}", String::from_utf8_lossy(&r.stderr));
    let s: Value = read_summary(&d.join("o/summary.json"));
    assert_eq!(
        s["settings"]["parity_tolerance"],
        serde_json::json!([0.85, 1.1])
    );
    assert_eq!(s["primary"][1]["budget"]["matched"], true);
    let from_plan: Vec<&Value> = s["deviations"]
        .as_array()
        .unwrap()
        .iter()
        .filter(|x| x["source"] == "plan")
        .collect();
    assert_eq!(from_plan.len(), 2);
    assert_eq!(from_plan[0]["what"], "main seeds 0-29 reused");
    assert_eq!(from_plan[0]["why"], "accepted: a smoke test");
    assert_eq!(
        from_plan[0]["effect"],
        "the confirmatory seeds are not fresh"
    );
    let table = std::fs::read_to_string(d.join("o/deviations.csv")).unwrap();
    assert!(
        table.contains(
            "main seeds 0-29 reused,accepted: a smoke test,the confirmatory seeds are not fresh"
        ),
        "{table}"
    );

    for (text, needles) in [
        (
            "[analysis]\nparity_tolerance = [0.9]\n",
            &["prereg.toml", "parity_tolerance = [0.9]", "two numbers"][..],
        ),
        (
            "[analysis]\nparity_tolerance = [1.1, 1.2]\n",
            &["prereg.toml", "[1.1, 1.2]", "0 < lo <= 1 <= hi"][..],
        ),
        (
            "[[deviations]]\nwhat = \"w\"\nwhy = \"y\"\n",
            &["prereg.toml", "effect"][..],
        ),
    ] {
        std::fs::write(d.join("prereg.toml"), text).unwrap();
        assert_one_line_error(&run(), needles);
    }
}

/// The shipped example with a second draw of every cell (each arm's outcome of
/// draw 1 is draw 0's, flipped on every seventh row), so that replicate
/// robustness runs and its figure is drawn.
#[test]
fn replicate_draws_give_the_robustness_figure() {
    let dir = tempfile::tempdir().unwrap();
    let text = std::fs::read_to_string(example("cells.csv")).unwrap();
    let mut lines = text.lines();
    let header = lines.next().unwrap();
    let cols: Vec<&str> = header.split(',').collect();
    let success = cols.iter().position(|c| *c == "success").unwrap();
    let mut out = format!("{header},draw\n");
    let rows: Vec<&str> = lines.collect();
    for draw in 0..2 {
        for (i, row) in rows.iter().enumerate() {
            let mut f: Vec<String> = row.split(',').map(str::to_string).collect();
            if draw == 1 && i % 7 == 0 {
                f[success] = if f[success] == "1" {
                    "0".into()
                } else {
                    "1".into()
                };
            }
            out.push_str(&format!("{},{draw}\n", f.join(",")));
        }
    }
    let cells = dir.path().join("cells.csv");
    std::fs::write(&cells, out).unwrap();
    let o = dir.path().join("o");
    let r = aegis(
        &[
            "analyze",
            "--cells",
            cells.to_str().unwrap(),
            "--boot",
            "200",
            "--redraws",
            "50",
            "--out",
            o.to_str().unwrap(),
        ],
        dir.path(),
    );
    assert!(r.status.success(), "{}", String::from_utf8_lossy(&r.stderr));
    let s = read_summary(&o.join("summary.json"));
    assert_eq!(s["robustness"]["redraws"], 50, "{}", s["robustness"]);
    assert_eq!(s["robustness"]["unaligned_cells"], 0);
    for name in ["B>A", "B>C", "B>D"] {
        assert!(
            s["robustness"]["contrasts"][name].is_object(),
            "robustness lacks {name}: {}",
            s["robustness"]
        );
    }
    for ext in ["png", "svg"] {
        let f = o.join(format!("robustness.{ext}"));
        assert!(
            std::fs::metadata(&f).is_ok_and(|m| m.len() > 1000),
            "{} was not drawn",
            f.display()
        );
    }
}

#[test]
fn an_alpha_outside_the_unit_interval_is_refused_before_any_work() {
    let tmp = tempfile::tempdir().unwrap();
    let cells = example("cells.csv");
    for bad in ["7", "0", "1", "-0.1", "x"] {
        let flag = format!("--alpha={bad}");
        let out = aegis(
            &["analyze", "--cells", &cells, &flag, "--out", "o"],
            tmp.path(),
        );
        assert_eq!(out.status.code(), Some(2), "--alpha {bad} was accepted");
        let stderr = String::from_utf8_lossy(&out.stderr);
        assert!(
            stderr.contains("--alpha") && stderr.contains(bad),
            "{stderr}"
        );
    }
    assert!(!tmp.path().join("o").exists(), "nothing is written");
}

#[test]
fn a_headline_alpha_that_collides_with_blank_alpha_rows_is_named() {
    // The example's headline B rows leave alpha blank (run at 0.10); its sweep
    // has B at 0.05. With --alpha 0.05 both count at the headline.
    let tmp = tempfile::tempdir().unwrap();
    let cells = example("cells.csv");
    let out = aegis(
        &[
            "analyze",
            "--cells",
            &cells,
            "--alpha=0.05",
            "--boot",
            "10",
            "--out",
            "o",
        ],
        tmp.path(),
    );
    assert_one_line_error(
        &out,
        &["duplicate row", "blank alpha", "alpha 0.05", "--alpha"],
    );
}

#[test]
fn negative_and_huge_resample_counts_are_refused_naming_the_flag() {
    let tmp = tempfile::tempdir().unwrap();
    let cells = example("cells.csv");
    // `--boot -5` as two words reaches --boot's own check, not "unexpected argument".
    let out = aegis(
        &["analyze", "--cells", &cells, "--boot", "-5", "--out", "o"],
        tmp.path(),
    );
    assert_eq!(out.status.code(), Some(2));
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(
        stderr.contains("-5") && stderr.contains("--boot") && !stderr.contains("unexpected"),
        "{stderr}"
    );
    // A count that would allocate gigabytes is refused before any work.
    for flag in ["--boot", "--cluster-boot", "--redraws"] {
        let out = aegis(
            &[
                "analyze",
                "--cells",
                &cells,
                flag,
                "4000000000",
                "--out",
                "o",
            ],
            tmp.path(),
        );
        assert_one_line_error(&out, &[flag, "4000000000", "at most 1000000 resamples"]);
    }
    assert!(!tmp.path().join("o").exists(), "nothing is written");
}
