//! Control steps per second (physics substeps included, no rendering), a
//! reset, a snapshot and restore, and a whole scripted-expert episode.
//!
//! Run with `cargo bench -p aegis-world --bench world`; record results in
//! BENCHMARKS.md. Throughput lines are control steps per second.

use aegis_world::rollout::{expert_episode, Record};
use aegis_world::{Environment, Expert, ExpertConfig, Tabletop};
use criterion::{criterion_group, criterion_main, BatchSize, Criterion, Throughput};
use std::hint::black_box;

/// The actions of one expert episode, replayed so the bench times only the world.
fn actions(task: usize, seed: u64, noise: f64) -> Vec<[f32; 4]> {
    let mut env = Tabletop::new();
    env.reset(task, seed).unwrap();
    let name = env.suite().tasks()[task].name.clone();
    let mut expert = Expert::new(ExpertConfig {
        noise,
        perturb: 0.0,
    })
    .unwrap();
    let mut out = Vec::new();
    loop {
        let a = expert.act(&env.privileged().unwrap(), &name, seed);
        out.push(a);
        if env.step(&a).unwrap().done {
            return out;
        }
    }
}

fn world(c: &mut Criterion) {
    let mut g = c.benchmark_group("world");
    // A clean episode (mostly free motion and one carry) and a noisy one
    // (repeated contact, pushes and regrasps) of the drawer task.
    for (label, noise) in [("expert", 0.0), ("noisy_expert", 0.4)] {
        let acts = actions(4, 7, noise);
        g.throughput(Throughput::Elements(acts.len() as u64));
        g.bench_function(format!("control_steps_{label}_{}_steps", acts.len()), |b| {
            b.iter_batched_ref(
                || {
                    let mut env = Tabletop::new();
                    env.reset(4, 7).unwrap();
                    env
                },
                |env| {
                    for a in &acts {
                        black_box(env.step(a).unwrap());
                    }
                },
                BatchSize::LargeInput,
            )
        });
    }
    g.throughput(Throughput::Elements(1));
    let mut env = Tabletop::new();
    g.bench_function("reset", |b| b.iter(|| black_box(env.reset(4, 7).unwrap())));
    env.reset(4, 7).unwrap();
    for a in &actions(4, 7, 0.0)[..40] {
        env.step(a).unwrap();
    }
    g.bench_function("snapshot_and_restore", |b| {
        b.iter(|| {
            let s = env.snapshot().unwrap();
            env.restore(black_box(&s)).unwrap();
        })
    });
    g.bench_function("expert_episode_reset_to_success", |b| {
        let mut env = Tabletop::new();
        b.iter(|| {
            let (r, _) =
                expert_episode(&mut env, 4, 7, ExpertConfig::default(), Record::default()).unwrap();
            assert!(r.success);
            black_box(r)
        })
    });
    g.finish();
}

criterion_group!(benches, world);
criterion_main!(benches);
