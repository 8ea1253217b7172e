//! The runner on the real benchmark, on a CPU: LIBERO-Spatial in MuJoCo in a
//! Python worker, a tiny random-weight SmolVLA built offline by LeRobot in
//! every policy role (python/tests/fixtures/tiny_smolvla.py), driven through
//! `RunDir::backends` and `episode::run` exactly as the protocol drives them.
//! Needs the Python environment with LIBERO's verified assets
//! (scripts/setup-python.sh) and the package installed in it
//! (scripts/install-package.sh); `scripts/test.sh` runs these with
//! `--include-ignored`.

use std::path::{Path, PathBuf};
use std::sync::OnceLock;

use aegis_gate::{
    CostUnits, FaultPolicy, Gate, GateConfig, PoolingMode, Probe, ProbeMeta, ProbeParams,
    ThresholdTable,
};
use aegis_runner::backend::Backends;
use aegis_runner::episode::{self, Control, Job};
use aegis_runner::{ArmKind, RunConfig, RunDir};
use aegis_world::Environment;

const LAYER: &str = "model.vlm_with_expert.lm_expert.layers.3.self_attn.o_proj";
const HORIZON: usize = 40;

fn root() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../..")
}

fn python() -> PathBuf {
    match std::env::var_os("AEGIS_WORKER_PYTHON") {
        Some(p) => p.into(),
        None => root().join(".venv/bin/python"),
    }
}

/// The tiny SmolVLA, built once per test process.
fn model() -> &'static Path {
    static DIR: OnceLock<PathBuf> = OnceLock::new();
    DIR.get_or_init(|| {
        let dir = std::env::temp_dir().join(format!("aegis-libero-test-{}", std::process::id()));
        let out = std::process::Command::new(python())
            .arg(root().join("python/tests/fixtures/tiny_smolvla.py"))
            .arg(&dir)
            .env("HF_HUB_OFFLINE", "1")
            .output()
            .expect("the Python environment (scripts/setup-python.sh)");
        assert!(
            out.status.success(),
            "building the tiny SmolVLA failed: {}",
            String::from_utf8_lossy(&out.stderr)
        );
        dir.join("policy")
    })
}

/// examples/libero/smoke.toml with the model built here and this Python.
fn config() -> RunConfig {
    let text = std::fs::read_to_string(root().join("examples/libero/smoke.toml"))
        .unwrap()
        .replace("target/libero-smoke/tiny/policy", model().to_str().unwrap());
    let mut c = RunConfig::parse_for(&text, "smoke.toml", aegis_runner::config::limits).unwrap();
    c.workers.python = python().display().to_string();
    c
}

fn backends(dir: &Path) -> (RunDir, Backends) {
    backends_with(dir, |_| {})
}

fn backends_with(dir: &Path, edit: impl FnOnce(&mut RunConfig)) -> (RunDir, Backends) {
    let mut c = config();
    edit(&mut c);
    let run = RunDir::open(dir, Some(c)).unwrap();
    let b = run.backends(0).unwrap();
    (run, b)
}

/// A gate on a fixed table: `upper` everywhere (−∞ fires at the first
/// eligible boundary, +∞ never).
fn gate(upper: f32) -> Gate {
    let cfg = GateConfig {
        horizon: HORIZON,
        chunk: 10,
        hold: 3,
        t_min_fraction: 0.2,
        k_max_fraction: 0.05,
        fault_policy: FaultPolicy::TreatAsInfinite,
        costs: CostUnits::default(),
    };
    let table =
        ThresholdTable::new(vec![upper; 10], vec![upper.min(0.0); 10], vec![10; 10]).unwrap();
    Gate::new(cfg, table).unwrap()
}

fn probe() -> Probe {
    let d = 96;
    let weight: Vec<f32> = (0..d)
        .map(|i| ((i * 37 % 17) as f32 - 8.0) * 0.05)
        .collect();
    let meta = ProbeMeta {
        tap: LAYER.into(),
        pooling: PoolingMode::default(),
        extra: Default::default(),
    };
    Probe::new(d, ProbeParams::Linear { weight, bias: 0.0 }, None, meta).unwrap()
}

fn job<'a>(
    arm: ArmKind,
    gate: &'a Gate,
    probe: &'a Probe,
    costs: &'a aegis_runner::config::CostSettings,
) -> Job<'a> {
    Job {
        phase: "main",
        task: 0,
        seed: 300_000,
        draw: 0,
        arm,
        alpha: 0.3,
        sweep: false,
        stratum: "",
        gate,
        probe: Some(probe),
        layer: Some(LAYER),
        pooling: PoolingMode::default(),
        record_features: true,
        mad_samples: 0,
        stac_m: 3,
        costs,
        control: Control::None,
    }
}

fn bits(v: &[f32]) -> Vec<u32> {
    v.iter().map(|x| x.to_bits()).collect()
}

#[test]
#[ignore = "needs LIBERO and LeRobot in the Python environment; scripts/test.sh runs it"]
fn a_and_b_are_bit_identical_up_to_bs_first_fire_on_libero() {
    let tmp = tempfile::tempdir().unwrap();
    let (run, mut b) = backends(tmp.path());
    // The policies loaded first, then the first world opened in their worker
    // (`RunDir::policies`, `RunDir::world`); both report themselves.
    let shared = b.worker.as_ref().expect("the LeRobot policies' worker");
    let world_worker = b.world.worker().expect("a LIBERO world lives in a worker");
    assert!(std::sync::Arc::ptr_eq(shared, world_worker));
    assert!(
        b.stack.contains_key("world") && b.stack.contains_key("policies"),
        "{:?}",
        b.stack.keys()
    );
    // smoke.toml takes compute units from the loaded models' parameter counts.
    assert!(run.config.costs.from_parameters);
    assert_eq!(
        (
            b.costs.units.weak,
            b.costs.units.strong,
            b.costs.second_strong
        ),
        (0.001251552, 0.001251552, 0.001251552)
    );
    assert!(
        b.notes.iter().any(|n| n.contains("costs.from_parameters")),
        "{:?}",
        b.notes
    );
    let (never, always, probe) = (gate(f32::INFINITY), gate(f32::NEG_INFINITY), probe());
    let costs = &b.costs;
    let a = episode::run(
        &mut b.world,
        &mut b.actors,
        &job(ArmKind::A, &never, &probe, costs),
    )
    .unwrap();
    let bl = episode::run(
        &mut b.world,
        &mut b.actors,
        &job(ArmKind::B, &always, &probe, costs),
    )
    .unwrap();
    assert_eq!(a.steps, HORIZON, "a random policy runs to the cap");
    assert_eq!(a.fires, 0);
    assert_eq!(a.feature_dim, 96);
    // B fires at its first eligible boundary, t = 10 (t_min = 8).
    assert_eq!(bl.handoff_steps, vec![10]);
    let until = 10;
    assert_eq!(
        bits(&a.signal_trace[..until]),
        bits(&bl.signal_trace[..until])
    );
    assert_eq!(
        bits(&a.probe[..2]),
        bits(&bl.probe[..2]),
        "the weak passes at c = 0, 1"
    );
    assert_eq!(bits(&a.features[..2 * 96]), bits(&bl.features[..2 * 96]));
    assert!(bl.source_is_strong[until] && !bl.source_is_strong[..until].iter().any(|s| *s));
    // The same episode again gives the same bits: the worker's LIBERO resets
    // and the policies' keyed noise are reproducible.
    let again = episode::run(
        &mut b.world,
        &mut b.actors,
        &job(ArmKind::A, &never, &probe, costs),
    )
    .unwrap();
    assert_eq!(bits(&again.probe), bits(&a.probe));
    assert_eq!(bits(&again.features), bits(&a.features));
    // The arms sharing their cell's passes and forking its physics (B first,
    // then A follows B's path to its fire and restores from there): the same logs.
    let mut memo = episode::PassMemo::new();
    let shared_b = episode::run_shared(
        &mut b.world,
        &mut b.actors,
        &job(ArmKind::B, &always, &probe, costs),
        Some(&mut memo),
    )
    .unwrap();
    let shared_a = episode::run_shared(
        &mut b.world,
        &mut b.actors,
        &job(ArmKind::A, &never, &probe, costs),
        Some(&mut memo),
    )
    .unwrap();
    assert_eq!(
        memo.counts.steps_shared, 10,
        "A took B's first chunk from its path"
    );
    assert!(memo.counts.weak_shared >= 2, "{:?}", memo.counts);
    // Logs hold NaNs (no chunk_delta at the first boundary), so they are compared as written.
    let written = |log: &aegis_runner::EpisodeLog, name: &str| -> Vec<u8> {
        let path = tmp.path().join(name);
        log.write(&path).unwrap();
        std::fs::read(&path).unwrap()
    };
    assert!(
        written(&shared_b, "shared_b.npz") == written(&bl, "b.npz"),
        "B with a memo"
    );
    assert!(
        written(&shared_a, "shared_a.npz") == written(&a, "a.npz"),
        "A forked from B's path"
    );
    // Snapshots are the worker's whole state: restore, the same actions, the same states.
    let w = &mut b.world;
    w.reset(1, 7).unwrap();
    for _ in 0..3 {
        w.step(&[0.2, 0.0, -0.1, 0.0, 0.0, 0.0, -1.0]).unwrap();
    }
    let snap = w.snapshot().unwrap();
    let actions: Vec<[f32; 7]> = (0..5)
        .map(|i| [0.1 * i as f32, -0.2, 0.3, 0.0, 0.05, 0.0, 1.0])
        .collect();
    let first: Vec<Vec<u32>> = actions
        .iter()
        .map(|a| bits(&w.step(a).unwrap().observation.state))
        .collect();
    w.restore(&snap).unwrap();
    let second: Vec<Vec<u32>> = actions
        .iter()
        .map(|a| bits(&w.step(a).unwrap().observation.state))
        .collect();
    assert_eq!(
        first, second,
        "restore → the same actions → the same states"
    );
    batched_calls_match_one_at_a_time(&mut b);
}

/// The LeRobot worker's batched call (`policy.infer_batch`): a batch of one
/// is the one-at-a-time call bit for bit; a batch of three, each request with
/// its own keyed noise and some tapped, gives each the chunk and captures it
/// gets alone up to float rounding (measured: docs/libero.md, "Batched policy
/// calls").
fn batched_calls_match_one_at_a_time(b: &mut Backends) {
    use aegis_policy::{Recorder, Request, Tap};
    use aegis_streams::StreamKey;
    let obs = b.world.reset(0, 300_001).unwrap();
    let noise = |c: u64| StreamKey::policy("t", 1, "weak", c, 0).stream();
    type Captures = Vec<(usize, usize, Vec<f32>)>;
    let alone: Vec<(Vec<Vec<f32>>, Captures)> = (0..3u64)
        .map(|c| {
            let mut tap = Recorder::new(LAYER);
            let tapped = c != 1;
            let chunk = b
                .actors
                .weak
                .infer(
                    &obs,
                    &mut noise(c),
                    tapped.then_some(&mut tap as &mut dyn Tap),
                )
                .unwrap();
            (chunk.actions, tap.captures)
        })
        .collect();
    // A batch of one: the call alone, bit for bit.
    let (mut s0, mut tap0) = (noise(0), Recorder::new(LAYER));
    let one = b
        .actors
        .weak
        .infer_batch(&mut [Request {
            observation: &obs,
            noise: &mut s0,
            tap: Some(&mut tap0 as &mut dyn Tap),
        }])
        .unwrap();
    assert_eq!(
        one[0].actions, alone[0].0,
        "a batch of one is the call alone"
    );
    assert_eq!(tap0.captures, alone[0].1);
    // A batch of three: each request its own chunk and captures, up to rounding.
    let mut streams: Vec<_> = (0..3u64).map(noise).collect();
    let mut taps: Vec<Recorder> = (0..3).map(|_| Recorder::new(LAYER)).collect();
    let mut requests: Vec<Request<'_>> = streams
        .iter_mut()
        .zip(taps.iter_mut())
        .enumerate()
        .map(|(c, (noise, tap))| Request {
            observation: &obs,
            noise,
            tap: (c != 1).then_some(tap as &mut dyn Tap),
        })
        .collect();
    let chunks = b.actors.weak.infer_batch(&mut requests).unwrap();
    drop(requests);
    let mut worst = 0f32;
    for (c, (chunk, (actions, captures))) in chunks.iter().zip(&alone).enumerate() {
        for (x, y) in chunk.actions.iter().flatten().zip(actions.iter().flatten()) {
            worst = worst.max((x - y).abs());
        }
        let got = &taps[c].captures;
        assert_eq!(got.len(), captures.len(), "request {c}'s captures");
        for ((r, k, v), (r2, k2, v2)) in got.iter().zip(captures) {
            assert_eq!((r, k), (r2, k2), "request {c}'s capture shape");
            for (x, y) in v.iter().zip(v2) {
                worst = worst.max((x - y).abs());
            }
        }
    }
    assert!(taps[1].captures.is_empty(), "the untapped request");
    assert!(
        worst < 1e-4,
        "batched chunks and captures differ from one at a time by {worst}"
    );
    eprintln!("LeRobot worker, a batch of 3 against one at a time: max |Δ| over actions and captures = {worst:e}");
}

#[test]
#[ignore = "needs LIBERO and LeRobot in the Python environment; scripts/test.sh runs it"]
fn a_worker_killed_mid_episode_is_restarted_and_the_episode_rerun_gives_the_same_log() {
    let tmp = tempfile::tempdir().unwrap();
    // With units as written in [costs], the strong role's disagree with the loaded
    // model's parameter count (1.25 M, the smoke's units are 0.00125 B): the runner says so.
    let (run, mut b) = backends_with(tmp.path(), |c| {
        c.costs.from_parameters = false;
        c.costs.units.strong = 4.14;
    });
    assert_eq!(b.costs.units.strong, 4.14);
    assert_eq!(b.notes.len(), 1, "{:?}", b.notes);
    assert!(
        b.notes[0].contains("policies.strong") && b.notes[0].contains("costs.strong is 4.14"),
        "{}",
        b.notes[0]
    );
    let record: serde_json::Value = serde_json::from_str(
        &std::fs::read_to_string(run.root.join("workers/parameters.json")).unwrap(),
    )
    .unwrap();
    assert_eq!(record["weak"]["within_5_percent"], true);
    assert_eq!(record["strong"]["within_5_percent"], false);
    assert_eq!(
        record["weak"]["parameters"], record["strong"]["parameters"],
        "every role is the same tiny model"
    );
    let (never, probe) = (gate(f32::INFINITY), probe());
    let costs = &run.config.costs;
    let j = job(ArmKind::A, &never, &probe, costs);
    let clean = episode::run(&mut b.world, &mut b.actors, &j).unwrap();
    // Mid-episode: a few steps in, SIGKILL the worker as an OOM killer would.
    b.world.reset(0, 300_000).unwrap();
    b.world.step(&[0.0; 7]).unwrap();
    let pid = b.worker.as_ref().unwrap().lock().unwrap().pid();
    unsafe {
        libc::kill(pid as i32, libc::SIGKILL);
    }
    let e = b.world.step(&[0.0; 7]).unwrap_err().to_string();
    assert!(
        e.contains("worker 0 died during `env.step`") && e.contains("SIGKILL"),
        "{e}"
    );
    assert!(
        std::fs::read_to_string(tmp.path().join("workers/worker-0.log"))
            .unwrap()
            .contains("aegis worker")
    );
    assert!(
        b.worker_failed(),
        "a dead worker counts as failed, so the runner restarts it"
    );
    // The runner's recovery: a fresh worker with the environment and the
    // policies loaded again, and the episode re-run from its start.
    assert!(b.restart().unwrap());
    let rerun = episode::run(&mut b.world, &mut b.actors, &j).unwrap();
    // The logs as written (their NaN signals compare by bits in the file).
    let (p1, p2) = (tmp.path().join("clean.npz"), tmp.path().join("rerun.npz"));
    clean.write(&p1).unwrap();
    rerun.write(&p2).unwrap();
    assert!(
        std::fs::read(&p1).unwrap() == std::fs::read(&p2).unwrap(),
        "the re-run episode's log differs from the uninterrupted one's"
    );
}

/// Kills the process of `worker 0.1` (the thread's second world) once `after`
/// episodes are done, and keeps every note.
struct KillSecondWorld {
    dir: PathBuf,
    after: usize,
    done: std::sync::atomic::AtomicUsize,
    notes: std::sync::Mutex<Vec<String>>,
}

impl aegis_runner::Progress for KillSecondWorld {
    fn start(&self, _: &str, _: usize, _: usize, _: usize) {}
    fn episode(&self) {
        let n = self.done.fetch_add(1, std::sync::atomic::Ordering::SeqCst) + 1;
        if n != self.after {
            return;
        }
        // The lane worker's log names its process: "aegis worker <pid> started".
        let log = std::fs::read_to_string(self.dir.join("workers/worker-0-1.log")).unwrap();
        let pid: i32 = log
            .split("aegis worker ")
            .nth(1)
            .and_then(|rest| rest.split_whitespace().next())
            .and_then(|p| p.parse().ok())
            .expect("the second world's worker logged its pid");
        unsafe {
            libc::kill(pid, libc::SIGKILL);
        }
    }
    fn note(&self, message: &str) {
        self.notes.lock().unwrap().push(message.to_string());
    }
    fn finish(&self, _: &str) {}
}

/// Every pilot log of `dir`, by file name.
fn pilot_logs(dir: &Path) -> std::collections::BTreeMap<String, aegis_runner::EpisodeLog> {
    std::fs::read_dir(dir.join("pilot/episodes"))
        .unwrap()
        .flatten()
        .filter(|e| e.file_name().to_string_lossy().ends_with(".npz"))
        .map(|e| {
            (
                e.file_name().to_string_lossy().into_owned(),
                aegis_runner::EpisodeLog::read(&e.path()).unwrap(),
            )
        })
        .collect()
}

#[test]
#[ignore = "needs LIBERO and LeRobot in the Python environment; scripts/test.sh runs it"]
fn two_worlds_step_in_parallel_and_a_dead_world_reruns_only_its_own_episode() {
    let (one, two) = (tempfile::tempdir().unwrap(), tempfile::tempdir().unwrap());
    let edit = |worlds: usize| {
        move |c: &mut RunConfig| {
            c.grid.n_pilot = 2;
            c.workers.worlds = worlds;
        }
    };
    let opts = aegis_runner::RunOptions {
        threads: 1,
        ..aegis_runner::RunOptions::default()
    };
    let mut c = config();
    edit(1)(&mut c);
    let run = RunDir::open(one.path(), Some(c)).unwrap();
    aegis_runner::protocol::pilot(&run, &opts, &aegis_runner::Silent).unwrap();
    let mut c = config();
    edit(2)(&mut c);
    let run = RunDir::open(two.path(), Some(c)).unwrap();
    let progress = KillSecondWorld {
        dir: two.path().to_path_buf(),
        after: 1,
        done: Default::default(),
        notes: Default::default(),
    };
    aegis_runner::protocol::pilot(&run, &opts, &progress).unwrap();
    // The second world ran in a worker of its own, which was killed once and
    // restarted alone: one note, naming it and only it.
    let notes = progress.notes.lock().unwrap().clone();
    let restarts: Vec<&String> = notes.iter().filter(|n| n.contains("restarting")).collect();
    assert_eq!(restarts.len(), 1, "{notes:#?}");
    assert!(
        restarts[0].contains("restarting worker 0.1 and re-running"),
        "{}",
        restarts[0]
    );
    assert_eq!(
        progress.done.load(std::sync::atomic::Ordering::SeqCst),
        4,
        "each of the 2 tasks × 2 pilot episodes is logged once"
    );
    // The same episodes as with one world, up to the rounding of batched
    // policy calls (measured below and printed; docs/libero.md records it).
    let (a, b) = (pilot_logs(one.path()), pilot_logs(two.path()));
    assert_eq!(a.keys().collect::<Vec<_>>(), b.keys().collect::<Vec<_>>());
    let mut worst = 0.0f32;
    for (name, x) in &a {
        let y = &b[name];
        assert_eq!((x.success, x.steps), (y.success, y.steps), "{name}");
        // chunk_delta: how far each predicted chunk moved from the last, a
        // function of the actions the policy chose.
        assert_eq!(x.chunk_delta.len(), y.chunk_delta.len(), "{name}");
        assert!(!x.chunk_delta.is_empty(), "{name}");
        for (p, q) in x.chunk_delta.iter().zip(&y.chunk_delta) {
            if p.is_finite() || q.is_finite() {
                worst = worst.max((p - q).abs());
            }
        }
    }
    println!("two worlds against one: largest chunk_delta difference {worst:e}");
    assert!(worst < 1e-3, "chunk_delta differs by {worst}");
    // The worlds stepping while the policy computes ([workers] overlap): the
    // two worlds alternate, so each weak call carries one episode's pass, and
    // the episodes are the one-world run's again.
    let overlap = tempfile::tempdir().unwrap();
    let mut c = config();
    edit(2)(&mut c);
    c.workers.overlap = true;
    let run = RunDir::open(overlap.path(), Some(c)).unwrap();
    aegis_runner::protocol::pilot(&run, &opts, &aegis_runner::Silent).unwrap();
    let o = pilot_logs(overlap.path());
    assert_eq!(a.keys().collect::<Vec<_>>(), o.keys().collect::<Vec<_>>());
    for (name, x) in &a {
        let y = &o[name];
        assert_eq!((x.success, x.steps), (y.success, y.steps), "{name}");
        assert_eq!(x.chunk_delta.len(), y.chunk_delta.len(), "{name}");
        for (p, q) in x.chunk_delta.iter().zip(&y.chunk_delta) {
            assert!(
                p.to_bits() == q.to_bits() || (p - q).abs() < 1e-3,
                "{name}: chunk_delta {p} against {q}"
            );
        }
    }
    let timing: serde_json::Value = serde_json::from_str(
        &std::fs::read_to_string(overlap.path().join("pilot/timing.json")).unwrap(),
    )
    .unwrap();
    // With two worlds alternating, every weak call holds one pass.
    assert_eq!(
        timing["lockstep"]["mean_batch"].as_f64(),
        Some(1.0),
        "{timing}"
    );
}
