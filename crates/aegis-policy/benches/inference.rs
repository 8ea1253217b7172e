//! One chunk inference of each shipped policy (10 Euler steps for the flow
//! policies), with and without a tap on the last attention output.
//!
//! Run with `cargo bench -p aegis-policy --bench inference`; record results
//! in BENCHMARKS.md.

use aegis_policy::recipes::Recipe;
use aegis_policy::{shipped, Recorder, Request, Tap};
use aegis_streams::StreamKey;
use aegis_world::{Environment, Tabletop};
use criterion::{criterion_group, Criterion, Throughput};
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

/// Lockstep batches: one `infer_batch` call of `b` requests on `b` different
/// observations (each tapped, as the weak policy's are in a run), reported
/// per request, so the batch's gain reads off as a ratio.
fn batched(c: &mut Criterion) {
    let mut env = Tabletop::new();
    let obs: Vec<_> = (0..64)
        .map(|i| env.reset(i % 10, i as u64).unwrap())
        .collect();
    let mut g = c.benchmark_group("chunk_inference_batched");
    g.sample_size(10);
    for recipe in [Recipe::Weak, Recipe::Strong, Recipe::SecondStrong] {
        let mut policy = shipped::load(recipe).unwrap();
        let layer = policy.layers().last().cloned().unwrap();
        for b in [1usize, 4, 16, 64] {
            g.throughput(Throughput::Elements(b as u64));
            g.bench_function(format!("{}/batch_{b}", recipe.id()), |bench| {
                bench.iter(|| {
                    let mut noises: Vec<_> = (0..b)
                        .map(|i| StreamKey::policy("spatial", i as u64, "bench", 0, 0).stream())
                        .collect();
                    let mut taps: Vec<Recorder> =
                        (0..b).map(|_| Recorder::new(layer.clone())).collect();
                    let mut requests: Vec<Request<'_>> = obs[..b]
                        .iter()
                        .zip(noises.iter_mut())
                        .zip(taps.iter_mut())
                        .map(|((o, noise), tap)| Request {
                            observation: o,
                            noise,
                            tap: Some(tap as &mut dyn Tap),
                        })
                        .collect();
                    black_box(policy.infer_batch(&mut requests).unwrap())
                })
            });
        }
    }
    g.finish();
}

/// GELU on one weak-policy MLP activation (18 tokens × 192): candle's, which
/// calls the platform's scalar `tanhf` per element, against the lanes of
/// `aegis_policy::gelu` (the same bits), side by side in one run.
fn gelu(c: &mut Criterion) {
    let mut s = StreamKey::new("gelu-bench").stream();
    let v: Vec<f32> = (0..18 * 192)
        .map(|_| (2.0 * s.next_normal()) as f32)
        .collect();
    let x = candle_core::Tensor::from_vec(v, (1, 18, 192), &candle_core::Device::Cpu).unwrap();
    let mut g = c.benchmark_group("gelu");
    g.throughput(Throughput::Elements(18 * 192));
    g.bench_function("candle", |b| b.iter(|| black_box(x.gelu().unwrap())));
    g.bench_function("lanes", |b| {
        b.iter(|| black_box(aegis_policy::gelu::gelu(&x).unwrap()))
    });
    g.finish();
}

criterion_group!(single, inference);
criterion_group!(activation, gelu);
criterion_group!(lockstep, batched);

/// The single-chunk group runs from the bench's own thread. The batched group
/// runs inside a one-thread rayon pool, as every runner thread does
/// (`aegis_jobs::in_own_pool`), so its calls pay no round trip to rayon's
/// global pool, which the runner never pays either.
fn main() {
    single();
    aegis_jobs::in_own_pool(lockstep);
    aegis_jobs::in_own_pool(activation);
    Criterion::default().configure_from_args().final_summary();
}
