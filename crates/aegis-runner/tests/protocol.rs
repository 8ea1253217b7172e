//! The protocol on a small grid of the embedded world: the arms' defining
//! properties (design §4), resuming, and sharding.
//!
//! One fixture runs pilot → collect → probe → calibrate → prereg once (at
//! α = 0.3, so that the small calibration split yields finite thresholds and
//! B fires), then the main factorial; the tests read its logs.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::sync::OnceLock;

use aegis_runner::protocol::{self, Stage};
use aegis_runner::{BReduction, EpisodeLog, RunConfig, RunDir, RunOptions, Shard, Silent};

struct Fixture {
    _dir: tempfile::TempDir,
    /// After `prereg freeze`, before the main factorial.
    frozen: PathBuf,
    /// The complete run.
    full: PathBuf,
}

fn config() -> RunConfig {
    let mut c = RunConfig::default();
    c.grid.tasks = vec![0, 1, 2, 6];
    c.grid.seeds = 5;
    c.grid.n_pilot = 2;
    c.grid.n_collect = 16;
    c.gate.alpha = 0.3;
    c.arms.alpha_sweep = vec![0.4];
    c.signals.mad_samples = 2;
    c.probe.epochs = 150;
    // 64 collect episodes: the default 7.5% test share would score the probe
    // on four of them.
    c.probe.split = [0.60, 0.10, 0.15, 0.15];
    c.analysis.boot = 200;
    c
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

fn options(threads: usize) -> RunOptions {
    RunOptions {
        threads,
        ..RunOptions::default()
    }
}

fn fixture() -> &'static Fixture {
    static F: OnceLock<Fixture> = OnceLock::new();
    F.get_or_init(|| {
        // One candle thread per worker, as the binary sets it.
        std::env::set_var("RAYON_NUM_THREADS", "1");
        let dir = tempfile::tempdir().unwrap();
        let frozen = dir.path().join("frozen");
        let run = RunDir::open(&frozen, Some(config())).unwrap();
        let o = options(2);
        protocol::pilot(&run, &o, &Silent)
            .unwrap()
            .expect("the pilot is complete");
        protocol::collect(&run, &o, &Silent).unwrap();
        protocol::probe_train(&run, &Silent).unwrap();
        protocol::calibrate(&run).unwrap();
        protocol::prereg_freeze(&run, None).unwrap();
        let full = dir.path().join("full");
        copy_dir(&frozen, &full);
        let run = RunDir::open(&full, None).unwrap();
        let out = protocol::main_phase(&run, Stage::Both, &o, &Silent).unwrap();
        assert!(out.complete);
        Fixture {
            _dir: dir,
            frozen,
            full,
        }
    })
}

/// Headline-α, draw-0 logs by (task, seed, arm).
fn logs(dir: &Path) -> BTreeMap<(String, u64, String), EpisodeLog> {
    let run = RunDir::open(dir, None).unwrap();
    protocol::main_logs(&run)
        .unwrap()
        .into_iter()
        .filter(|l| !l.sweep && l.draw == 0)
        .map(|l| ((l.task.clone(), l.seed, l.arm.clone()), l))
        .collect()
}

fn arm<'a>(
    logs: &'a BTreeMap<(String, u64, String), EpisodeLog>,
    name: &str,
) -> Vec<&'a EpisodeLog> {
    logs.values().filter(|l| l.arm == name).collect()
}

fn get<'a>(
    logs: &'a BTreeMap<(String, u64, String), EpisodeLog>,
    l: &EpisodeLog,
    arm: &str,
) -> &'a EpisodeLog {
    &logs[&(l.task.clone(), l.seed, arm.to_string())]
}

fn bits(v: &[f32]) -> Vec<u32> {
    v.iter().map(|x| x.to_bits()).collect()
}

#[test]
fn a_and_b_are_bit_identical_up_to_bs_first_fire() {
    let logs = logs(&fixture().full);
    let b = arm(&logs, "B");
    assert_eq!(b.len(), 20);
    let fired = b.iter().filter(|l| l.fires > 0).count();
    assert!(
        fired >= 3,
        "only {fired} B episodes fired; the test would say little"
    );
    for bl in b {
        let a = get(&logs, bl, "A");
        let until = bl.handoff_steps.first().map_or(bl.steps, |s| *s as usize);
        assert!(a.steps >= until.min(a.steps));
        let n = until.min(a.steps);
        assert_eq!(
            bits(&a.signal_trace[..n]),
            bits(&bl.signal_trace[..n]),
            "{} {}",
            bl.task,
            bl.seed
        );
        let nb = bl
            .boundary_steps
            .iter()
            .filter(|s| (**s as usize) <= until)
            .count()
            .min(a.boundary_steps.len());
        assert_eq!(bits(&a.probe[..nb]), bits(&bl.probe[..nb]));
        assert_eq!(bits(&a.chunk_delta[..nb]), bits(&bl.chunk_delta[..nb]));
        assert!(bl.source_is_strong[..n].iter().all(|s| !s));
        if bl.fires == 0 {
            assert_eq!((a.steps, a.success), (bl.steps, bl.success));
        } else {
            assert!(bl.source_is_strong[until], "B's fire step is a strong step");
        }
    }
}

#[test]
fn c_plans_bs_fires_and_strong_chunks_on_each_cell_at_b_like_times() {
    let logs = logs(&fixture().full);
    let cfg = config();
    let h = cfg.gate.chunk;
    let mut b_fracs = Vec::new();
    let mut c_fracs = Vec::new();
    for c in arm(&logs, "C") {
        let b = get(&logs, c, "B");
        let what = format!("{} seed {}", c.task, c.seed);
        // The plan: exactly B's fires and B's strong chunks, all within T;
        // where B's last segment ended with its episode, C's last hold is
        // completed from the hold law: it plans at least B's chunks, and
        // either returns or holds until C's episode ends.
        assert_eq!(c.planned_fires, b.fires, "{what}");
        let open = b.segment_ends.last().is_some_and(|e| *e != 0);
        if open {
            if c.fires == c.planned_fires && c.fires > 0 {
                let returned_last = c.return_steps.len() == c.fires;
                assert!(
                    returned_last || c.return_steps.len() == c.fires - 1,
                    "{what}: {c:?}"
                );
                if returned_last {
                    assert!(
                        c.planned_strong_steps >= b.strong_chunks * h,
                        "{what}: {c:?}"
                    );
                }
            }
        } else {
            assert_eq!(c.planned_strong_steps, b.strong_chunks * h, "{what}");
        }
        assert!(c.fires <= c.planned_fires, "{what}");
        assert!(!c.schedule_fallback, "{what}");
        assert_eq!(c.schedule_tries > 0, b.fires > 0, "{what}");
        // What it did not spend is accounted for by how its episode ended.
        assert_eq!(
            c.strong_steps + c.unspent_success + c.unspent_failure + c.unspent_horizon,
            c.planned_strong_steps,
            "{what}"
        );
        if c.success {
            assert_eq!(c.unspent_failure, 0, "{what}");
        } else {
            assert_eq!(c.unspent_success, 0, "{what}");
        }
        if c.steps == c.horizon && !c.success {
            assert_eq!(c.strong_steps, c.planned_strong_steps, "{what}");
        }
        // Starts at or after t_min, holds apart by at least one weak chunk.
        let t_min = ((cfg.gate.t_min_fraction * c.horizon as f64).ceil() as usize).max(2);
        for (k, t) in c.handoff_steps.iter().enumerate() {
            assert!(*t as usize >= t_min, "{what}: fire at {t} < t_min {t_min}");
            if let Some(next) = c.handoff_steps.get(k + 1) {
                let back = c.return_steps[k];
                assert!(back > *t && *next > back, "{what}: {c:?}");
            }
        }
        b_fracs.extend(b.handoff_steps.iter().map(|t| *t as f64 / b.horizon as f64));
        c_fracs.extend(c.handoff_steps.iter().map(|t| *t as f64 / c.horizon as f64));
        assert_eq!(
            c.strong_steps,
            c.source_is_strong.iter().filter(|s| **s).count()
        );
    }
    assert!(!b_fracs.is_empty());
    // Two-sample Kolmogorov–Smirnov on the fire fractions of the grid.
    let p = ks_p(&b_fracs, &c_fracs);
    assert!(p > 0.01, "C's fire times differ from B's: KS p = {p}");
}

/// C's sampler on a larger grid: every one of B's cells drawn 100 times
/// with B's own fires and strong chunks there. Each plan has exactly the
/// cell's fires and strong chunks, fits [t_min, T] without overlap or the
/// fallback, takes its starts from B's fire times on the other cells of the
/// cell's task (never from B's episode on the cell itself), and those starts,
/// pooled per task, pass a two-sample test against B's fire times on the
/// task. (The arms unit tests cover multi-fire cells on a synthetic pool, the
/// leave-one-out pools and the fallback.)
#[test]
fn c_schedules_on_bs_cells_keep_bs_budget_and_draw_from_the_other_cells() {
    let run = RunDir::open(&fixture().full, None).unwrap();
    let cfg = config();
    let b: Vec<EpisodeLog> = protocol::main_logs(&run)
        .unwrap()
        .into_iter()
        .filter(|l| l.arm == "B" && !l.sweep)
        .collect();
    let r = BReduction::from_logs(&b, 4.14).unwrap();
    let t_min = ((cfg.gate.t_min_fraction * 280.0).ceil() as usize).max(2);
    let line = aegis_runner::arms::Timeline::new(280, 10, t_min, cfg.gate.hold);
    let mut starts: BTreeMap<String, Vec<f64>> = BTreeMap::new();
    let mut checked = 0;
    for (key, cell) in r.cells.iter().filter(|(_, c)| c.fires > 0) {
        let pools = r.pools(cell);
        let others: Vec<f64> = r.fire_fractions[&cell.task]
            .iter()
            .filter(|(seed, _)| *seed != cell.seed)
            .map(|(_, f)| *f)
            .collect();
        if !others.is_empty() {
            assert_eq!(pools.fire_fractions, others, "{key}");
        }
        for i in 0..100u64 {
            let mut s = aegis_streams::StreamKey::new("c-test")
                .with_str(key)
                .with_u64(i)
                .stream();
            let c = r.c_schedule(cell, &line, &mut s).unwrap();
            assert_eq!(c.holds.len(), cell.fires, "{key}: {c:?}");
            assert_eq!(c.strong_chunks(), cell.strong_chunks, "{key}: {c:?}");
            assert!(c.fits(&line) && !c.fallback, "{key}: {c:?}");
            assert_eq!(
                c.last != aegis_runner::arms::LastHold::AsPlanned,
                cell.last_cut_short,
                "{key}"
            );
            let floor = cfg.gate.hold.min(cell.strong_chunks / cell.fires);
            assert!(c.holds.iter().all(|(_, h)| *h >= floor), "{key}: {c:?}");
            for (start, _) in &c.holds {
                let f = *start as f64 * 10.0 / 280.0;
                assert!(
                    pools.fire_fractions.iter().any(|x| (x - f).abs() < 1e-9),
                    "{key}: {f} not in the cell's pools"
                );
            }
            starts
                .entry(cell.task.clone())
                .or_default()
                .extend(c.holds.iter().map(|(s, _)| *s as f64 * 10.0 / 280.0));
            checked += 1;
        }
    }
    assert!(checked >= 500, "only {checked} schedules drawn");
    for (task, drawn) in &starts {
        let pool: Vec<f64> = r.fire_fractions[task].iter().map(|(_, f)| *f).collect();
        if pool.len() >= 5 {
            let p = ks_p(&pool, drawn);
            assert!(p > 0.01, "task {task}: KS p = {p}");
        }
    }
}

/// Asymptotic two-sample KS p-value (Kolmogorov's series), as
/// `scipy.stats.ks_2samp(method="asymp")` computes it.
fn ks_p(a: &[f64], b: &[f64]) -> f64 {
    let mut xs: Vec<f64> = a.iter().chain(b).copied().collect();
    xs.sort_by(f64::total_cmp);
    let cdf = |v: &[f64], x: f64| v.iter().filter(|y| **y <= x).count() as f64 / v.len() as f64;
    let d = xs
        .iter()
        .map(|x| (cdf(a, *x) - cdf(b, *x)).abs())
        .fold(0.0, f64::max);
    let (n, m) = (a.len() as f64, b.len() as f64);
    let en = (n * m / (n + m)).sqrt();
    let lambda = (en + 0.12 + 0.11 / en) * d;
    let mut p = 0.0;
    for k in 1..100 {
        let k = k as f64;
        p += 2.0 * (-1f64).powf(k - 1.0) * (-2.0 * k * k * lambda * lambda).exp();
    }
    p.clamp(0.0, 1.0)
}

#[test]
fn d_fires_at_bs_pooled_rate_per_eligible_boundary() {
    let logs = logs(&fixture().full);
    let b = arm(&logs, "B");
    let (bf, be): (usize, usize) = b
        .iter()
        .fold((0, 0), |(f, e), l| (f + l.fires, e + l.eligible_boundaries));
    let p = bf as f64 / be as f64;
    let d = arm(&logs, "D");
    let (df, de): (usize, usize) = d
        .iter()
        .fold((0, 0), |(f, e), l| (f + l.fires, e + l.eligible_boundaries));
    let z = (df as f64 - de as f64 * p) / (de as f64 * p * (1.0 - p)).sqrt();
    assert!(
        z.abs() < 3.5,
        "D fired {df} of {de} eligible boundaries; B's rate {p:.3} predicts {:.1} (z = {z:.2})",
        de as f64 * p
    );
}

#[test]
fn d_accounts_for_every_planned_strong_step() {
    let logs = logs(&fixture().full);
    for d in arm(&logs, "D") {
        assert_eq!(
            d.strong_steps + d.unspent_success + d.unspent_failure + d.unspent_horizon,
            d.planned_strong_steps,
            "{} {}",
            d.task,
            d.seed
        );
        assert_eq!(d.segment_ends.len(), d.segment_chunks.len());
    }
    // B's segments carry how they ended too; only its last one may be cut short.
    let mut b_cut_short = 0;
    for b in arm(&logs, "B") {
        assert_eq!(b.segment_ends.len(), b.segment_chunks.len());
        let n = b.segment_ends.len();
        assert!(b
            .segment_ends
            .iter()
            .take(n.saturating_sub(1))
            .all(|e| *e == 0));
        assert_eq!(b.planned_strong_steps, b.strong_steps);
        if let Some(last) = b.segment_ends.last().filter(|e| **e != 0) {
            b_cut_short += 1;
            let ended = if b.success {
                1
            } else if b.steps == b.horizon {
                2
            } else {
                3
            };
            assert_eq!(*last, ended, "{} {}", b.task, b.seed);
        }
    }
    assert!(
        b_cut_short > 0,
        "no B segment was cut short by its episode's end; D's joint draw is untested"
    );
}

/// The software is part of the plan: a plan frozen by another build is
/// refused by the main factorial's check, naming both builds.
#[test]
fn a_plan_frozen_by_another_build_is_refused() {
    let f = fixture();
    let tmp = tempfile::tempdir().unwrap();
    let dir = tmp.path().join("run");
    copy_dir(&f.frozen, &dir);
    let run = RunDir::open(&dir, None).unwrap();
    protocol::prereg_freeze(&run, None).unwrap();
    let plan = dir.join("prereg.toml");
    let text = std::fs::read_to_string(&plan).unwrap();
    let ours = format!("software = \"{}\"", protocol::software());
    assert!(text.contains(&ours), "{text}");
    let theirs = "software = \"aegis 0.0.9 (commit 0000000)\"";
    std::fs::write(&plan, text.replace(&ours, theirs)).unwrap();
    std::fs::write(
        dir.join("main/plan.sha256"),
        format!("{}\n", sha256_hex(&plan)),
    )
    .unwrap();
    let e = protocol::check_prereg(&run).unwrap_err().to_string();
    assert!(
        e.contains("aegis 0.0.9 (commit 0000000)") && e.contains(&protocol::software()),
        "{e}"
    );
}

#[test]
fn the_seed_ledger_refuses_a_different_plan_on_used_seeds_unless_accepted() {
    let f = fixture();
    let tmp = tempfile::tempdir().unwrap();
    // The fixture's plan, recorded in this parent's ledger.
    let first = tmp.path().join("first");
    copy_dir(&f.frozen, &first);
    let run = RunDir::open(&first, None).unwrap();
    let hash = protocol::prereg_freeze(&run, None).unwrap();
    let ledger = tmp.path().join(protocol::LEDGER_FILE);
    let text = std::fs::read_to_string(&ledger).unwrap();
    assert_eq!(text.lines().count(), 1);
    assert!(text.contains(&hash));
    // Freezing it again records nothing new.
    protocol::prereg_freeze(&run, None).unwrap();
    assert_eq!(std::fs::read_to_string(&ledger).unwrap(), text);
    // Another plan (another bootstrap size) on the same seeds, world and policies.
    let second = tmp.path().join("second");
    copy_dir(&f.frozen, &second);
    std::fs::remove_file(second.join("prereg.toml")).unwrap();
    std::fs::remove_file(second.join("main/plan.sha256")).unwrap();
    let cfg = second.join("aegis.toml");
    let c = std::fs::read_to_string(&cfg).unwrap();
    assert!(c.contains("boot = 200"));
    std::fs::write(&cfg, c.replace("boot = 200", "boot = 201")).unwrap();
    let run2 = RunDir::open(&second, None).unwrap();
    let e = protocol::prereg_freeze(&run2, None)
        .unwrap_err()
        .to_string();
    assert!(
        e.contains("--accept-seed-reuse") && e.contains(&hash[..12]),
        "{e}"
    );
    assert!(!second.join("prereg.toml").exists());
    let why = "re-analysis \"with\" a larger bootstrap";
    let hash2 = protocol::prereg_freeze(&run2, Some(why)).unwrap();
    let plan = std::fs::read_to_string(second.join("prereg.toml")).unwrap();
    let parsed: toml::Value = toml::from_str(&plan).unwrap();
    let dev = &parsed["deviations"][0];
    assert_eq!(dev["why"].as_str(), Some(why));
    assert!(dev["what"].as_str().unwrap().contains(&hash[..12]));
    // The frozen plan with its deviation passes the main phase's check.
    assert_eq!(protocol::check_prereg(&run2).unwrap(), hash2);
    let lines: Vec<serde_json::Value> = std::fs::read_to_string(&ledger)
        .unwrap()
        .lines()
        .map(|l| serde_json::from_str(l).unwrap())
        .collect();
    assert_eq!(lines.len(), 2);
    assert_eq!(lines[1]["accepted_reuse"].as_str(), Some(why));
    assert_eq!(lines[1]["plan_sha256"].as_str(), Some(hash2.as_str()));
}

#[test]
fn helm_never_exceeds_r_max_nor_bs_extra_compute() {
    let logs = logs(&fixture().full);
    let cfg = config();
    let mut rolled = 0;
    for h in arm(&logs, "helm") {
        let b = get(&logs, h, "B");
        assert!(h.fires <= cfg.arms.r_max);
        let cap = b.strong_chunks as f64 * cfg.costs.units.strong;
        assert!((h.compute_cap - cap).abs() < 1e-9);
        assert!(
            h.extra_compute <= cap + 1e-9,
            "{} {}: {} > {cap}",
            h.task,
            h.seed,
            h.extra_compute
        );
        assert_eq!(h.strong_steps, 0);
        assert!(
            (h.compute - (h.weak_chunks as f64) * (cfg.costs.units.weak + cfg.costs.units.probe))
                .abs()
                < 1e-9
        );
        rolled += h.fires;
    }
    assert!(
        rolled > 0,
        "HELM never rolled back; the test would say little"
    );
}

#[test]
fn safe_halts_at_bs_first_fire() {
    let logs = logs(&fixture().full);
    for s in arm(&logs, "safe") {
        let b = get(&logs, s, "B");
        let a = get(&logs, s, "A");
        match b.handoff_steps.first() {
            Some(t) => {
                assert!(s.halted && !s.success);
                assert_eq!(s.steps, *t as usize);
                assert_eq!(s.fires, 1);
                assert_eq!(s.strong_steps, 0);
            }
            None => {
                assert!(!s.halted);
                assert_eq!((s.success, s.steps), (a.success, a.steps));
            }
        }
    }
}

#[test]
fn the_duty_cycle_is_step_weighted() {
    let f = fixture();
    let logs = logs(&f.full);
    let run = RunDir::open(&f.full, None).unwrap();
    let s = protocol::summary(&run).unwrap();
    for name in ["B", "C", "D", "always_strong", "second_strong"] {
        let of = arm(&logs, name);
        let strong: usize = of.iter().map(|l| l.strong_steps).sum();
        let steps: usize = of.iter().map(|l| l.steps).sum();
        let got = s["arms"][name]["duty_cycle"].as_f64().unwrap();
        assert_eq!(got, strong as f64 / steps as f64, "{name}");
        for l in &of {
            assert_eq!(
                l.strong_steps,
                l.source_is_strong.iter().filter(|x| **x).count()
            );
        }
    }
    assert_eq!(s["arms"]["always_strong"]["duty_cycle"].as_f64(), Some(1.0));
    assert_eq!(s["arms"]["A"]["duty_cycle"].as_f64(), Some(0.0));
}

fn files(dir: &Path) -> BTreeMap<String, Vec<u8>> {
    let mut out = BTreeMap::new();
    for e in std::fs::read_dir(dir).unwrap().flatten() {
        out.insert(
            e.file_name().to_string_lossy().to_string(),
            std::fs::read(e.path()).unwrap(),
        );
    }
    out
}

#[test]
fn shards_merged_equal_one_unsharded_run_bit_for_bit() {
    let f = fixture();
    let tmp = tempfile::tempdir().unwrap();
    let shard_dirs: Vec<PathBuf> = (0..3).map(|i| tmp.path().join(format!("s{i}"))).collect();
    // Stage 1 on three shards, merged; stage 2 on three shards of the merge, merged.
    for (i, d) in shard_dirs.iter().enumerate() {
        copy_dir(&f.frozen, d);
        let run = RunDir::open(d, None).unwrap();
        let o = RunOptions {
            shard: Shard::new(i, 3).unwrap(),
            ..options(1)
        };
        let out = protocol::main_phase(&run, Stage::Both, &o, &Silent).unwrap();
        assert!(!out.complete, "a shard alone cannot complete the grid");
    }
    let m1 = tmp.path().join("m1");
    protocol::merge(&m1, &shard_dirs, &Silent).unwrap();
    let stage2: Vec<PathBuf> = (0..3).map(|i| tmp.path().join(format!("t{i}"))).collect();
    for (i, d) in stage2.iter().enumerate() {
        copy_dir(&m1, d);
        let run = RunDir::open(d, None).unwrap();
        let o = RunOptions {
            shard: Shard::new(i, 3).unwrap(),
            ..options(2)
        };
        protocol::main_phase(&run, Stage::Two, &o, &Silent).unwrap();
    }
    let merged = tmp.path().join("merged");
    let record = protocol::merge(&merged, &stage2, &Silent).unwrap();
    assert_eq!(record["tables_written"], true);
    assert!(record["rerolls"].as_array().unwrap().is_empty());
    let want = files(&f.full.join("main/episodes"));
    let got = files(&merged.join("main/episodes"));
    assert_eq!(
        want.keys().collect::<Vec<_>>(),
        got.keys().collect::<Vec<_>>()
    );
    assert!(
        want == got,
        "the merged episodes differ from the unsharded run's"
    );
    for table in ["cells.csv", "cells.parquet", "scores.csv", "traces.csv"] {
        assert_eq!(
            std::fs::read(f.full.join("main").join(table)).unwrap(),
            std::fs::read(merged.join("main").join(table)).unwrap(),
            "{table}"
        );
    }
    // The models' parameter counts (workers/parameters.json, which worker
    // backends write; the embedded world writes none) come along, so the
    // merged run need not load the models to count them; shards that counted
    // differently are refused.
    let params = "workers/parameters.json";
    let counts = br#"{"weak": {"parameters": 1251552, "units": 0.001251552}}"#;
    for d in &stage2 {
        std::fs::create_dir_all(d.join("workers")).unwrap();
        std::fs::write(d.join(params), counts).unwrap();
    }
    let merged2 = tmp.path().join("merged2");
    protocol::merge(&merged2, &stage2, &Silent).unwrap();
    assert_eq!(std::fs::read(merged2.join(params)).unwrap(), counts);
    std::fs::write(stage2[1].join(params), b"{}").unwrap();
    let e = protocol::merge(&tmp.path().join("merged3"), &stage2, &Silent)
        .unwrap_err()
        .to_string();
    assert!(
        e.contains("parameters.json") && e.contains("differs"),
        "{e}"
    );
}

#[test]
fn merge_refuses_shards_of_another_configuration_or_plan() {
    let f = fixture();
    let tmp = tempfile::tempdir().unwrap();
    let other = tmp.path().join("other");
    let mut c = config();
    c.analysis.boot = 300;
    RunDir::open(&other, Some(c)).unwrap();
    let e = protocol::merge(
        &tmp.path().join("m"),
        &[f.full.clone(), other.clone()],
        &Silent,
    )
    .unwrap_err()
    .to_string();
    assert!(
        e.contains("another configuration") && e.contains("other"),
        "{e}"
    );
    // Same configuration, a different frozen plan.
    let changed = tmp.path().join("changed");
    copy_dir(&f.frozen, &changed);
    let p = changed.join("prereg.toml");
    let text = std::fs::read_to_string(&p)
        .unwrap()
        .replace("boot = 200", "boot = 201");
    std::fs::write(&p, text).unwrap();
    let e = protocol::merge(
        &tmp.path().join("m2"),
        &[f.frozen.clone(), changed],
        &Silent,
    )
    .unwrap_err()
    .to_string();
    assert!(
        e.contains("prereg.toml") && e.contains("different plans"),
        "{e}"
    );
}

#[test]
fn merge_refuses_an_episode_whose_log_names_a_path_or_an_unknown_task_or_arm() {
    let f = fixture();
    let tmp = tempfile::tempdir().unwrap();
    let shard = tmp.path().join("shard");
    copy_dir(&f.full, &shard);
    let episodes = shard.join("main/episodes");
    let mut names: Vec<PathBuf> = std::fs::read_dir(&episodes)
        .unwrap()
        .flatten()
        .map(|e| e.path())
        .filter(|p| p.extension().is_some_and(|e| e == "npz"))
        .collect();
    names.sort();
    let victim = names[0].clone();
    let good = EpisodeLog::read(&victim).unwrap();
    // Each edit of the log is written under the victim's own file name, so the
    // merge reads it in place of the real episode.
    type Edit = fn(&mut EpisodeLog);
    let cases: [(&str, Edit); 3] = [
        ("not in this run's catalogue", |l| {
            l.task = "../../escaped".into()
        }),
        ("which is not one of", |l| l.arm = "../escaped".into()),
        ("does not match", |l| l.seed += 1),
    ];
    for (i, (want, edit)) in cases.into_iter().enumerate() {
        let mut l = good.clone();
        edit(&mut l);
        std::fs::write(&victim, l.to_npz().unwrap()).unwrap();
        let out = tmp.path().join(format!("m{i}"));
        let e = protocol::merge(&out, std::slice::from_ref(&shard), &Silent)
            .unwrap_err()
            .to_string();
        assert!(
            e.contains(want) && e.contains(&victim.display().to_string()),
            "{want}: {e}"
        );
    }
    let escaped: Vec<_> = walk(tmp.path())
        .into_iter()
        .filter(|p| p.to_string_lossy().contains("escaped"))
        .collect();
    assert!(escaped.is_empty(), "written outside the run: {escaped:?}");
}

fn walk(dir: &Path) -> Vec<PathBuf> {
    let mut out = Vec::new();
    for e in std::fs::read_dir(dir).unwrap().flatten() {
        let p = e.path();
        if p.is_dir() {
            out.extend(walk(&p));
        }
        out.push(p);
    }
    out
}

#[test]
fn a_changed_preregistration_stops_the_main_factorial() {
    let f = fixture();
    let tmp = tempfile::tempdir().unwrap();
    let d = tmp.path().join("r");
    copy_dir(&f.frozen, &d);
    let p = d.join("prereg.toml");
    let text = std::fs::read_to_string(&p)
        .unwrap()
        .replace("fwer = 0.05", "fwer = 0.1");
    std::fs::write(&p, text).unwrap();
    let run = RunDir::open(&d, None).unwrap();
    let e = protocol::main_phase(&run, Stage::Both, &options(1), &Silent)
        .unwrap_err()
        .to_string();
    assert!(e.contains("changed after it was frozen"), "{e}");
}

#[test]
fn a_truncated_or_corrupt_episode_is_detected_and_rerun_identically() {
    let f = fixture();
    let tmp = tempfile::tempdir().unwrap();
    let d = tmp.path().join("r");
    copy_dir(&f.full, &d);
    let episodes = d.join("main/episodes");
    let mut names: Vec<PathBuf> = std::fs::read_dir(&episodes)
        .unwrap()
        .flatten()
        .map(|e| e.path())
        .collect();
    names.sort();
    let truncated = names[3].clone();
    let bytes = std::fs::read(&truncated).unwrap();
    std::fs::write(&truncated, &bytes[..bytes.len() / 2]).unwrap();
    let flipped = names[10].clone();
    let mut b2 = std::fs::read(&flipped).unwrap();
    let at = b2.len() - 200;
    b2[at] ^= 0x55;
    std::fs::write(&flipped, &b2).unwrap();
    let removed = names[20].clone();
    std::fs::remove_file(&removed).unwrap();
    // Stray temporary files from killed writers, named as aegis-fs names
    // them (an episode log, a table) and as earlier releases named tables.
    std::fs::write(episodes.join(".x.npz.Ab3dE9.tmp"), b"partial").unwrap();
    std::fs::write(d.join("main/.cells.csv.Zq81pX.tmp"), b"partial").unwrap();
    std::fs::write(d.join("main/.traces.csv.tmp-999"), b"partial").unwrap();
    std::fs::write(
        d.join("main/cells.csv"),
        b"task,seed,arm,success\nspatial_00,0,A",
    )
    .unwrap();
    let run = RunDir::open(&d, None).unwrap();
    struct Notes(std::sync::Mutex<Vec<String>>);
    impl aegis_runner::Progress for Notes {
        fn start(&self, _: &str, _: usize, _: usize, _: usize) {}
        fn episode(&self) {}
        fn note(&self, m: &str) {
            self.0.lock().unwrap().push(m.to_string());
        }
        fn finish(&self, _: &str) {}
    }
    let notes = Notes(Default::default());
    let out = protocol::main_phase(&run, Stage::Both, &options(2), &notes).unwrap();
    assert!(out.complete);
    let notes = notes.0.into_inner().unwrap().join("\n");
    assert!(
        notes.contains(&truncated.file_name().unwrap().to_string_lossy().to_string()),
        "{notes}"
    );
    assert_eq!(files(&episodes), files(&f.full.join("main/episodes")));
    assert_eq!(
        std::fs::read(d.join("main/cells.csv")).unwrap(),
        std::fs::read(f.full.join("main/cells.csv")).unwrap()
    );
    let left: Vec<String> = std::fs::read_dir(d.join("main"))
        .unwrap()
        .flatten()
        .map(|e| e.file_name().to_string_lossy().into_owned())
        .filter(|n| n.starts_with('.'))
        .collect();
    assert!(left.is_empty(), "temporaries survived: {left:?}");
}

#[test]
fn a_log_that_cannot_be_written_fails_the_phase_naming_it_and_a_rerun_completes() {
    let f = fixture();
    let tmp = tempfile::tempdir().unwrap();
    let d = tmp.path().join("r");
    copy_dir(&f.frozen, &d);
    let mut names: Vec<String> = files(&f.full.join("main/episodes")).into_keys().collect();
    names.sort();
    // One owed log's path is taken by a directory that is not empty: its
    // rename fails on the log writer's thread, after the runner threads
    // have moved on.
    let episodes = d.join("main/episodes");
    let blocked = episodes.join(&names[names.len() / 2]);
    std::fs::create_dir_all(&blocked).unwrap();
    std::fs::write(blocked.join("keep"), b"x").unwrap();
    let run = RunDir::open(&d, None).unwrap();
    let Err(err) = protocol::main_phase(&run, Stage::Both, &options(2), &Silent) else {
        panic!("a phase whose log cannot be written succeeded");
    };
    assert!(err.to_string().contains(&names[names.len() / 2]), "{err}");
    // Whatever was written is whole, and no temporary is left behind.
    for e in std::fs::read_dir(&episodes).unwrap().flatten() {
        let name = e.file_name().to_string_lossy().into_owned();
        assert!(!name.starts_with('.'), "a temporary survived: {name}");
        if e.path() != blocked {
            EpisodeLog::read(&e.path()).unwrap();
        }
    }
    std::fs::remove_dir_all(&blocked).unwrap();
    let out = protocol::main_phase(&run, Stage::Both, &options(2), &Silent).unwrap();
    assert!(out.complete);
    assert_eq!(files(&episodes), files(&f.full.join("main/episodes")));
}

#[test]
fn a_second_process_on_one_run_directory_is_refused_until_the_first_ends() {
    let f = fixture();
    let tmp = tempfile::tempdir().unwrap();
    let d = tmp.path().join("r");
    copy_dir(&f.frozen, &d);
    // Another process's lock, as a running `aegis main` holds it (flock locks
    // belong to an open file, so one taken here conflicts within the process).
    let held = std::fs::File::create(d.join(protocol::LOCK_FILE)).unwrap();
    held.lock().unwrap();
    let run = RunDir::open(&d, None).unwrap();
    let Err(err) = protocol::main_phase(&run, Stage::Both, &options(1), &Silent) else {
        panic!("a locked run directory ran its main phase");
    };
    let msg = err.to_string();
    assert!(
        msg.contains(".aegis-lock") && msg.contains("another aegis process"),
        "{msg}"
    );
    assert!(
        npz_count(&d.join("main/episodes")) == 0,
        "a refused phase ran episodes"
    );
    let busy = protocol::collect(&run, &options(1), &Silent).err().unwrap();
    assert!(busy.to_string().contains("another aegis process"), "{busy}");
    drop(held);
    // Its holder gone, the same call goes ahead (collect is already complete).
    protocol::collect(&run, &options(1), &Silent).unwrap();
}

fn npz_count(dir: &Path) -> usize {
    std::fs::read_dir(dir).map_or(0, |d| {
        d.flatten()
            .filter(|e| e.file_name().to_string_lossy().ends_with(".npz"))
            .count()
    })
}

#[test]
fn one_and_two_threads_write_identical_logs() {
    let f = fixture();
    let tmp = tempfile::tempdir().unwrap();
    let d = tmp.path().join("r");
    copy_dir(&f.frozen, &d);
    let run = RunDir::open(&d, None).unwrap();
    protocol::main_phase(&run, Stage::Both, &options(1), &Silent).unwrap();
    assert!(files(&d.join("main/episodes")) == files(&f.full.join("main/episodes")));
    // And what is read back from them: the reductions over B, the placebo's
    // donors and the tables.
    let read_back = |dir: &Path| -> BTreeMap<String, Vec<u8>> {
        std::fs::read_dir(dir)
            .unwrap()
            .flatten()
            .filter(|e| e.path().is_file() && e.file_name() != "timing.json")
            .map(|e| {
                let name = e.file_name().to_string_lossy().to_string();
                (name, std::fs::read(e.path()).unwrap())
            })
            .collect()
    };
    let (ours, theirs) = (read_back(&d.join("main")), read_back(&f.full.join("main")));
    assert_eq!(
        ours.keys().collect::<Vec<_>>(),
        theirs.keys().collect::<Vec<_>>()
    );
    assert!(ours.len() >= 7 && ours == theirs);
}

#[test]
fn shared_prefixes_and_batched_episodes_change_no_byte_of_the_logs() {
    let f = fixture();
    // The fixture ran with the arms of each cell sharing their policy passes.
    let timing: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(f.full.join("main/timing.json")).unwrap())
            .unwrap();
    let count = |policy: &str, key: &str| timing["passes"][policy][key].as_u64().unwrap();
    for policy in ["weak", "strong", "physics"] {
        assert!(
            count(policy, "shared") > 0 && count(policy, "run") > 0,
            "{timing}"
        );
    }
    // Every control step an arm took was stepped or forked, HELM's with the
    // steps each of its rollbacks discarded (from `k` chunks before the fire).
    let full = RunDir::open(&f.full, None).unwrap();
    let (h, k) = (full.config.gate.chunk as u64, full.config.gate.hold as u64);
    let taken: u64 = protocol::main_logs(&full)
        .unwrap()
        .iter()
        .map(|l| {
            let discarded: u64 = if l.arm == "helm" {
                l.handoff_steps
                    .iter()
                    .map(|&t| t as u64 - (t as u64 / h).saturating_sub(k) * h)
                    .sum()
            } else {
                0
            };
            l.steps as u64 + discarded
        })
        .sum();
    assert_eq!(
        count("physics", "shared") + count("physics", "run"),
        taken,
        "{timing}"
    );
    // Every weak pass the arms asked for, shared or run: one per logged
    // boundary, plus arm A's extra mad_k samples and the passes HELM rolled back.
    let logs = protocol::main_logs(&RunDir::open(&f.full, None).unwrap()).unwrap();
    let boundaries: u64 = logs.iter().map(|l| l.weak_chunks as u64).sum();
    assert!(count("weak", "shared") + count("weak", "run") >= boundaries);
    let strong: u64 = logs.iter().map(|l| l.strong_chunks as u64).sum();
    assert_eq!(
        count("strong", "shared") + count("strong", "run"),
        strong,
        "{timing}"
    );
    // It ran many episodes per driver, their passes batched.
    let lockstep = &timing["lockstep"];
    assert!(
        lockstep["lanes_per_thread"].as_u64().unwrap() > 1,
        "{timing}"
    );
    assert!(lockstep["mean_batch"].as_f64().unwrap() > 1.5, "{timing}");
    // Every episode on its own, one at a time: the same bytes.
    let tmp = tempfile::tempdir().unwrap();
    let d = tmp.path().join("r");
    copy_dir(&f.frozen, &d);
    let run = RunDir::open(&d, None).unwrap();
    let o = RunOptions {
        share_prefixes: false,
        batch: Some(1),
        ..options(2)
    };
    protocol::main_phase(&run, Stage::Both, &o, &Silent).unwrap();
    assert!(files(&d.join("main/episodes")) == files(&f.full.join("main/episodes")));
    for table in ["cells.csv", "scores.csv", "traces.csv"] {
        assert_eq!(
            std::fs::read(f.full.join("main").join(table)).unwrap(),
            std::fs::read(d.join("main").join(table)).unwrap(),
            "{table}"
        );
    }
    let unshared: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(d.join("main/timing.json")).unwrap())
            .unwrap();
    assert!(unshared.get("passes").is_none(), "{unshared}");
    assert_eq!(unshared["lockstep"]["lanes_per_thread"], 1, "{unshared}");
    assert_eq!(unshared["lockstep"]["batched_calls"], 0, "{unshared}");
}

/// Each α's tables use that α's own `n_min = ⌈1/α⌉·2`, not the headline's.
#[test]
fn every_alpha_of_the_sweep_calibrates_with_its_own_n_min() {
    let f = fixture();
    let cal = f.full.join("calibrate");
    let read = |name: &str| -> serde_json::Value {
        serde_json::from_str(&std::fs::read_to_string(cal.join(name)).unwrap()).unwrap()
    };
    // The fixture's headline α is 0.3 (n_min 8) and its sweep holds 0.4 (n_min 6).
    let headline = read("thresholds.json");
    assert_eq!(headline["alpha"].as_f64(), Some(0.3));
    assert_eq!(headline["n_min"].as_u64(), Some(8));
    let swept = read("thresholds_alpha0.4.json");
    assert_eq!(swept["alpha"].as_f64(), Some(0.4));
    assert_eq!(swept["n_min"].as_u64(), Some(6));
    let c = RunConfig::default();
    assert_eq!((c.n_min_for(0.01), c.n_min_for(0.2)), (200, 10));
}

/// The fixture's probe test-split AUROC (a small split: few distinct values), as
/// measured by this test; the band allows another CPU's rounding only.
const PINNED_TEST_AUROC: f64 = 0.90;

#[test]
fn the_probe_build_reports_its_test_auroc_and_the_tables_have_the_documented_columns() {
    let f = fixture();
    let run = RunDir::open(&f.full, None).unwrap();
    let r = protocol::probe_report(&run).unwrap();
    let auc = r["test"]["early_auroc"].as_f64().unwrap();
    assert!(
        (auc - PINNED_TEST_AUROC).abs() < 0.03,
        "AUROC {auc}, pinned {PINNED_TEST_AUROC}: split {}, test {}",
        r["split"],
        r["test"]
    );
    assert!(r["test"]["delong_ci"][0].as_f64().unwrap() <= auc);
    assert!(
        r["live_feature"]["mean_std"].as_f64().unwrap()
            > r["live_feature"]["floor"].as_f64().unwrap()
    );
    // The run record names the configuration, the frozen plan, the policies' weights and the host.
    let record: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(f.full.join("run.json")).unwrap()).unwrap();
    let plan = std::fs::read_to_string(f.full.join("main/plan.sha256")).unwrap();
    assert_eq!(record["plan_sha256"].as_str(), Some(plan.trim()));
    assert_eq!(
        record["config_sha256"].as_str(),
        Some(config().hash().as_str())
    );
    assert_eq!(
        record["policies"]["weak"]["weights_sha256"]
            .as_str()
            .map(str::len),
        Some(64)
    );
    assert!(record["host"].is_string());
    let s = protocol::summary(&run).unwrap();
    assert!(s["arms"]["C"]["strong_steps_vs_b"].as_f64().unwrap() > 0.0);
    let cells = std::fs::read_to_string(f.full.join("main/cells.csv")).unwrap();
    let header = cells.lines().next().unwrap();
    for col in [
        "task",
        "seed",
        "arm",
        "success",
        "draw",
        "steps",
        "horizon",
        "strong_steps",
        "fires",
        "halted",
        "stratum",
        "compute",
    ] {
        assert!(
            header.split(',').any(|c| c == col),
            "{col} missing from {header}"
        );
    }
    // 20 cells × 9 arms + 20 α-sweep rows of each of B, C, D and the placebo
    // (the controls matched to that α's B), each carrying its α.
    assert_eq!(cells.lines().count() - 1, 20 * 9 + 20 * 4);
    let arm_col = header.split(',').position(|c| c == "arm").unwrap();
    let alpha_col = header.split(',').position(|c| c == "alpha").unwrap();
    for arm in ["B", "C", "D", "placebo"] {
        let swept = cells
            .lines()
            .skip(1)
            .map(|l| l.split(',').collect::<Vec<_>>())
            .filter(|r| r[arm_col] == arm && !r[alpha_col].is_empty())
            .count();
        assert_eq!(swept, 20, "{arm}");
    }
    // The parquet twin holds the same rows.
    let bytes = bytes::Bytes::from(std::fs::read(f.full.join("main/cells.parquet")).unwrap());
    use parquet::file::reader::{FileReader, SerializedFileReader};
    let reader = SerializedFileReader::new(bytes).unwrap();
    assert_eq!(reader.metadata().file_metadata().num_rows(), 260);
}

/// The placebo: every cell reads another cell of its task (the donors are
/// recorded), and it fires at about B's rate although its scores carry
/// nothing about its own episode.
#[test]
fn the_placebo_reads_another_cells_scores_and_fires_at_about_bs_rate() {
    let f = fixture();
    let run = RunDir::open(&f.full, None).unwrap();
    let donors: serde_json::Value = serde_json::from_str(
        &std::fs::read_to_string(f.full.join("main/placebo_donors_d0.json")).unwrap(),
    )
    .unwrap();
    let donors = donors.as_object().unwrap();
    assert_eq!(donors.len(), 20);
    for (cell, donor) in donors {
        let donor = donor.as_str().unwrap();
        assert_ne!(cell, donor, "{cell} reads its own scores");
        let task = |k: &str| k.rsplit_once('/').unwrap().0.to_string();
        assert_eq!(task(cell), task(donor), "{cell} reads another task");
    }
    let logs = protocol::main_logs(&run).unwrap();
    let fires = |arm: &str| -> usize {
        logs.iter()
            .filter(|l| l.arm == arm && !l.sweep)
            .map(|l| l.fires)
            .sum()
    };
    let (b, placebo) = (fires("B"), fires("placebo"));
    assert!(
        b > 0 && placebo > 0,
        "B fired {b} times, the placebo {placebo}"
    );
    let ratio = placebo as f64 / b as f64;
    assert!(
        (0.5..=2.0).contains(&ratio),
        "the placebo fired {placebo} times against B's {b}"
    );
    // Its gate read the donor's scores, not its own: on some cell the
    // placebo's first fire differs from B's.
    let first = |arm: &str, task: &str, seed: u64| {
        logs.iter()
            .find(|l| l.arm == arm && !l.sweep && l.task == task && l.seed == seed)
            .map(|l| l.handoff_steps.first().copied())
    };
    assert!(logs
        .iter()
        .filter(|l| l.arm == "B" && !l.sweep)
        .any(|l| first("placebo", &l.task, l.seed) != Some(l.handoff_steps.first().copied())));
}

#[test]
fn a_configuration_built_in_code_is_checked_when_the_run_directory_opens() {
    let dir = tempfile::tempdir().unwrap();
    let mut c = config();
    c.grid.seeds = 0;
    let Err(err) = RunDir::open(dir.path(), Some(c)) else {
        panic!("a configuration with no seeds was accepted");
    };
    let err = err.to_string();
    assert!(err.contains("grid.seeds"), "{err}");
    // Nothing was written for the refused configuration.
    assert!(std::fs::read_dir(dir.path()).unwrap().next().is_none());
}

fn sha256_hex(path: &Path) -> String {
    use sha2::{Digest, Sha256};
    Sha256::digest(std::fs::read(path).unwrap())
        .iter()
        .map(|b| format!("{b:02x}"))
        .collect()
}

/// A run that deploys a gate built elsewhere (`probe.pretrained`,
/// `gate.thresholds`): here the fixture's own probe and thresholds, copied
/// out as a researcher would ship them.
fn pretrained_run(dir: &Path, edit: impl FnOnce(&mut RunConfig, &Path)) -> RunDir {
    let f = fixture();
    let gate = dir.join("gate");
    std::fs::create_dir_all(&gate).unwrap();
    for name in ["probe.safetensors", "probe.json"] {
        std::fs::copy(f.frozen.join("probe").join(name), gate.join(name)).unwrap();
    }
    std::fs::copy(
        f.frozen.join("calibrate/thresholds.json"),
        gate.join("thresholds.json"),
    )
    .unwrap();
    let mut c = config();
    c.arms.alpha_sweep.clear();
    c.probe.pretrained = Some(gate.join("probe.safetensors").display().to_string());
    c.probe.pretrained_sha256 = Some(sha256_hex(&gate.join("probe.safetensors")));
    c.gate.thresholds = Some(gate.join("thresholds.json").display().to_string());
    c.gate.thresholds_sha256 = Some(sha256_hex(&gate.join("thresholds.json")));
    edit(&mut c, &gate);
    let run_dir = dir.join("run");
    // The fixture's pilot and collect episodes: the same seeds on the same world.
    for phase in ["pilot", "collect"] {
        copy_dir(&f.frozen.join(phase), &run_dir.join(phase));
    }
    RunDir::open(&run_dir, Some(c)).unwrap()
}

#[test]
fn a_pretrained_probe_and_thresholds_are_checked_deployed_and_recorded_in_the_plan() {
    let f = fixture();
    let dir = tempfile::tempdir().unwrap();
    let run = pretrained_run(dir.path(), |_, _| {});
    let source = run.config.probe.pretrained.clone().unwrap();
    let report = protocol::probe_train(&run, &Silent).unwrap();
    // The deployed copy scores exactly as the source probe.
    let original = aegis_gate::Probe::load(&source).unwrap();
    let deployed =
        aegis_gate::Probe::load(run.phase_dir("probe").join("probe.safetensors")).unwrap();
    let collect = protocol::collect_logs(&run).unwrap();
    for l in &collect {
        assert_eq!(
            bits(&original.score_batch(&l.features).unwrap()),
            bits(&deployed.score_batch(&l.features).unwrap())
        );
    }
    assert_eq!(
        report["source"]["sha256"].as_str(),
        run.config.probe.pretrained_sha256.as_deref()
    );
    assert_eq!(report["training"], serde_json::Value::Null);
    // Every collect trajectory is the pretrained probe's test set.
    assert_eq!(report["split"]["test"].as_u64(), Some(collect.len() as u64));
    let (pos, neg) = (
        report["test"]["positives"].as_u64().unwrap(),
        report["test"]["negatives"].as_u64().unwrap(),
    );
    assert_eq!(pos + neg, collect.len() as u64);
    assert_eq!(pos, collect.iter().filter(|l| !l.success).count() as u64);
    let auc = report["test"]["early_auroc"].as_f64().unwrap();
    let [lo, hi] = [0, 1].map(|i| report["test"]["delong_ci"][i].as_f64().unwrap());
    assert!(lo <= auc && auc <= hi, "{auc} [{lo}, {hi}]");

    // The thresholds are deployed unchanged; their false-trigger rate is measured.
    let cal = protocol::calibrate(&run).unwrap();
    let read = |p: PathBuf| -> serde_json::Value {
        serde_json::from_str(&std::fs::read_to_string(p).unwrap()).unwrap()
    };
    let given = read(f.frozen.join("calibrate/thresholds.json"));
    let deployed = read(run.phase_dir("calibrate").join("thresholds.json"));
    // The same table for every stratum (a stratum that fell back to the shared
    // table may be written out with a copy of it), and the same α.
    let (g, d) = (
        aegis_gate::Calibration::from_json(&given).unwrap(),
        aegis_gate::Calibration::from_json(&deployed).unwrap(),
    );
    assert_eq!(g.shared(), d.shared());
    assert_eq!(
        g.strata().keys().collect::<Vec<_>>(),
        d.strata().keys().collect::<Vec<_>>()
    );
    for name in g.strata().keys() {
        assert_eq!(
            g.table_for(Some(name)).unwrap(),
            d.table_for(Some(name)).unwrap(),
            "{name}"
        );
    }
    assert_eq!(given["alpha"], deployed["alpha"]);
    assert!(deployed["false_trigger_rate"]["steps"].as_u64().unwrap() > 0);
    assert_eq!(
        cal["source"]["sha256"].as_str(),
        run.config.gate.thresholds_sha256.as_deref()
    );

    // The plan names both sources and the hashes they were imported with.
    protocol::prereg_freeze(&run, None).unwrap();
    let plan = std::fs::read_to_string(run.root.join(protocol::PREREG_FILE)).unwrap();
    for line in [
        format!("probe_source = \"pretrained: {source}\""),
        format!(
            "probe_source_sha256 = \"{}\"",
            run.config.probe.pretrained_sha256.as_deref().unwrap()
        ),
        format!(
            "thresholds_source_sha256 = \"{}\"",
            run.config.gate.thresholds_sha256.as_deref().unwrap()
        ),
    ] {
        assert!(plan.contains(&line), "{line} not in the plan:\n{plan}");
    }
    protocol::check_prereg(&run).unwrap();
}

#[test]
fn a_pretrained_gate_that_does_not_fit_the_run_is_refused_naming_the_field() {
    type Edit = fn(&mut RunConfig, &Path);
    let cases: [(&str, Edit); 4] = [
        ("probe.pretrained_sha256", |c, _| {
            c.probe.pretrained_sha256 = Some("0".repeat(64));
        }),
        ("probe.layer", |c, _| {
            c.probe.layer = "another.layer".into();
        }),
        ("gate.alpha", |c, _| {
            c.gate.alpha = 0.25;
        }),
        ("gate.thresholds_sha256", |c, _| {
            c.gate.thresholds_sha256 = Some("f".repeat(64));
        }),
    ];
    for (field, edit) in cases {
        let dir = tempfile::tempdir().unwrap();
        let run = pretrained_run(dir.path(), edit);
        let err = protocol::probe_train(&run, &Silent)
            .and_then(|_| protocol::calibrate(&run))
            .expect_err(field)
            .to_string();
        assert!(err.contains(field), "{field} not in: {err}");
        if field.starts_with("probe") {
            assert!(!run.phase_dir("probe").join("probe.safetensors").exists());
        }
    }
}

#[test]
fn compute_units_from_parameter_counts_are_recorded_frozen_and_charged() {
    use aegis_policy::recipes::Recipe;
    let dir = tempfile::tempdir().unwrap();
    let run = pretrained_run(dir.path(), |c, _| {
        c.costs.from_parameters = true;
        c.grid.seeds = 2;
    });
    protocol::probe_train(&run, &Silent).unwrap();
    protocol::calibrate(&run).unwrap();
    // The pilot and collect episodes were all present, so no phase has
    // loaded the models yet: freezing the plan loads them to count.
    assert!(!run.root.join("workers/parameters.json").exists());
    protocol::prereg_freeze(&run, None).unwrap();
    let recorded: serde_json::Value = serde_json::from_str(
        &std::fs::read_to_string(run.root.join("workers/parameters.json")).unwrap(),
    )
    .unwrap();
    let mut units = BTreeMap::new();
    for (role, recipe) in [
        ("weak", Recipe::Weak),
        ("strong", Recipe::Strong),
        ("second_strong", Recipe::SecondStrong),
    ] {
        let count = aegis_policy::shipped::load(recipe)
            .unwrap()
            .parameters()
            .unwrap();
        assert!(count > 1000, "{role}: {count} parameters");
        let r = &recorded[role];
        assert_eq!(r["parameters"].as_u64(), Some(count), "{recorded}");
        assert_eq!(r["units"].as_f64(), Some(count as f64 / 1e9), "{recorded}");
        assert_eq!(r["units_from"], "parameters");
        assert_eq!(r["costs_units"].as_f64(), Some(run.config.costs.role(role)));
        units.insert(role, count as f64 / 1e9);
    }
    assert_ne!(units["weak"], units["strong"]);
    // The plan freezes the counted units, which the analysis reads.
    let plan = std::fs::read_to_string(run.root.join(protocol::PREREG_FILE)).unwrap();
    for line in [
        format!("cost_weak = {:?}", units["weak"]),
        format!("cost_strong = {:?}", units["strong"]),
        format!("compute_units = {:?}", units["second_strong"]),
    ] {
        assert!(plan.contains(&line), "{line} not in the plan:\n{plan}");
    }
    let parsed = aegis_analysis::plan::Plan::from_toml_str(&plan).unwrap();
    assert_eq!(parsed.analysis.cost_weak, Some(units["weak"]));
    assert_eq!(parsed.analysis.cost_strong, Some(units["strong"]));
    protocol::check_prereg(&run).unwrap();

    // Every main episode is charged the counted units (the probe is free here).
    assert_eq!(run.config.costs.units.probe, 0.0);
    let out = protocol::main_phase(&run, Stage::Both, &options(2), &Silent).unwrap();
    assert!(out.complete);
    let mut strong_chunks = 0;
    for l in protocol::main_logs(&run).unwrap() {
        let s = if l.arm == "second_strong" {
            units["second_strong"]
        } else {
            units["strong"]
        };
        let expected = units["weak"] * l.weak_chunks as f64 + s * l.strong_chunks as f64;
        assert_eq!(
            l.compute.to_bits(),
            expected.to_bits(),
            "{} {} {}",
            l.task,
            l.seed,
            l.arm
        );
        strong_chunks += l.strong_chunks;
    }
    assert!(strong_chunks > 0);

    // A model that changed after the plan was frozen changes its units: refused.
    let path = run.root.join("workers/parameters.json");
    let mut changed = recorded.clone();
    changed["strong"]["units"] = serde_json::json!(9.5);
    std::fs::write(&path, changed.to_string()).unwrap();
    let e = protocol::check_prereg(&run).unwrap_err().to_string();
    assert!(e.contains("prereg") && e.contains("compute units"), "{e}");
    // Loading the models again counts them again, and refuses the changed record.
    let Err(e) = run.backends(0) else {
        panic!("a changed parameter record is refused")
    };
    let e = e.to_string();
    assert!(
        e.contains("parameters.json") && e.contains("new run directory"),
        "{e}"
    );
}
