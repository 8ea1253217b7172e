//! One chunk inference of each shipped policy (10 Euler steps for the flow
//! policies), with and without a tap on the last attention output.
//!
//! Run with `cargo bench -p aegis-policy --bench inference`; record results
//! in BENCHMARKS.md.

use aegis_policy::recipes::Recipe;
use aegis_policy::{shipped, Recorder};
use aegis_streams::StreamKey;
use aegis_world::{Environment, Tabletop};
use criterion::{criterion_group, criterion_main, Criterion};
use std::hint::black_box;

fn inference(c: &mut Criterion) {
    let mut env = Tabletop::new();
    let obs = env.reset(4, 7).unwrap();
    let key = StreamKey::policy("spatial_04", 7, "bench", 0, 0);
    let mut g = c.benchmark_group("chunk_inference");
    for recipe in [Recipe::Weak, Recipe::Strong, Recipe::SecondStrong] {
        let mut policy = shipped::load(recipe).unwrap();
        g.bench_function(recipe.id(), |b| {
            b.iter(|| black_box(policy.infer(&obs, &mut key.clone().stream(), None).unwrap()))
        });
        let layer = policy.layers().last().cloned().unwrap();
        g.bench_function(format!("{}_tapped", recipe.id()), |b| {
            b.iter(|| {
                let mut tap = Recorder::new(layer.clone());
                black_box(
                    policy
                        .infer(&obs, &mut key.clone().stream(), Some(&mut tap))
                        .unwrap(),
                );
                black_box(tap.captures.len())
            })
        });
    }
    g.finish();
}

criterion_group!(benches, inference);
criterion_main!(benches);
