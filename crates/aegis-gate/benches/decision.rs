//! One full gate decision and the probe forward alone, on SmolVLA's shapes:
//! pool a chunk of `10 × 720` activations (H = 10 executed positions of one
//! capture), probe `720 → 256 → 1`, threshold lookup, state update.
//!
//! `benches/numpy_decision.py` times the same two things in numpy; run both with
//! `benches/run_decision_bench.sh` and record the ratio in BENCHMARKS.md.

use aegis_gate::{
    ChunkPooler, Gate, GateConfig, Isa, Normaliser, PoolingMode, Probe, ProbeMeta, ProbeParams,
    ThresholdTable,
};
use aegis_streams::StreamKey;
use criterion::{criterion_group, criterion_main, Criterion};
use std::hint::black_box;

const D: usize = 720;
const HIDDEN: usize = 256;
const H: usize = 10;
const HORIZON: usize = 280;

fn normal_vec(name: &str, n: usize, scale: f32) -> Vec<f32> {
    let mut s = StreamKey::new("bench").with_str(name).stream();
    (0..n).map(|_| s.next_normal() as f32 * scale).collect()
}

fn probe(isa: Isa) -> Probe {
    let params = ProbeParams::Mlp {
        fc1_weight: normal_vec("w1", HIDDEN * D, 0.05),
        fc1_bias: normal_vec("b1", HIDDEN, 0.1),
        fc2_weight: normal_vec("w2", HIDDEN, 0.1),
        fc2_bias: 0.0,
    };
    let normaliser = Normaliser {
        mean: vec![0.0; D],
        std: normal_vec("std", D, 0.2)
            .iter()
            .map(|v| 1.0 + v.abs())
            .collect(),
    };
    let meta = ProbeMeta {
        tap: "model.vlm_with_expert.lm_expert.layers.15.self_attn.o_proj".into(),
        pooling: PoolingMode::default(),
        extra: Default::default(),
    };
    Probe::with_isa(D, params, Some(normaliser), meta, isa).expect("valid probe")
}

/// A sum of `x` in 64 independent lanes (enough to keep the loads, not the
/// additions, the bottleneck), under AVX2 where the CPU has it.
fn sum_lanes(x: &[f32]) -> f32 {
    #[inline(always)]
    fn lanes(x: &[f32]) -> f32 {
        let mut acc = [0.0f32; 64];
        for row in x.chunks_exact(64) {
            for (a, v) in acc.iter_mut().zip(row) {
                *a += v;
            }
        }
        acc.iter().sum()
    }
    #[cfg(target_arch = "x86_64")]
    #[target_feature(enable = "avx2")]
    fn avx2(x: &[f32]) -> f32 {
        lanes(x)
    }
    #[cfg(target_arch = "x86_64")]
    if std::arch::is_x86_feature_detected!("avx2") {
        // SAFETY: the CPU has AVX2 (checked just above).
        return unsafe { avx2(x) };
    }
    lanes(x)
}

fn bench(c: &mut Criterion) {
    let chunks: Vec<Vec<f32>> = (0..64)
        .map(|i| normal_vec(&format!("act{i}"), H * D, 3.0))
        .collect();
    let upper: Vec<f32> = (0..10).map(|b| 0.6 + 0.02 * b as f32).collect();
    let lower: Vec<f32> = (0..10).map(|b| 0.4 + 0.01 * b as f32).collect();
    let table = ThresholdTable::new(upper, lower, vec![100; 10]).expect("valid table");
    let gate = Gate::new(GateConfig::for_horizon(HORIZON), table).expect("valid gate");

    let best = probe(Isa::detect());
    eprintln!("probe kernel ISA on this machine: {:?}", best.isa());
    let mut group = c.benchmark_group("gate");
    for isa in [Isa::Avx512, Isa::Avx2Fma, Isa::Portable] {
        if !isa.is_supported() {
            continue;
        }
        let p = probe(isa);
        let x = normal_vec("x", D, 1.0);
        group.bench_function(format!("probe_forward/{isa:?}"), |b| {
            b.iter(|| p.score(black_box(&x)).expect("scores"))
        });
    }

    // The memory floor of one probe forward: reading as many bytes as the first
    // layer's weights (`HIDDEN × D` float32, 737 KB) once, summed in 64 lanes.
    // Where the weights do not fit in L2 (512 KiB on the AMD EPYC guest of
    // BENCHMARKS.md) no forward can be faster than this read.
    let weights = normal_vec("floor", HIDDEN * D, 1.0);
    group.bench_function("read_first_layer_bytes", |b| {
        b.iter(|| sum_lanes(black_box(&weights)))
    });

    let mut pooler = ChunkPooler::new(D, H, PoolingMode::default()).expect("valid pooler");
    let mut episode = gate.episode();
    let mut i = 0usize;
    group.bench_function("decision", |b| {
        b.iter(|| {
            if episode.is_over() {
                episode = gate.episode();
            }
            let chunk = &chunks[i % chunks.len()];
            i += 1;
            pooler.push_capture(black_box(chunk), H).expect("pools");
            let h = pooler.finish().expect("pooled");
            let s = best.score(h).expect("scores");
            episode.decide(s).expect("decides")
        })
    });

    // SmolVLA's expert fires once per flow-matching step: ten captures per chunk.
    let ten: Vec<Vec<f32>> = (0..10)
        .map(|i| normal_vec(&format!("cap{i}"), H * D, 3.0))
        .collect();
    let mut episode = gate.episode();
    group.bench_function("decision_10_captures", |b| {
        b.iter(|| {
            if episode.is_over() {
                episode = gate.episode();
            }
            for cap in &ten {
                pooler.push_capture(black_box(cap), H).expect("pools");
            }
            let h = pooler.finish().expect("pooled");
            let s = best.score(h).expect("scores");
            episode.decide(s).expect("decides")
        })
    });

    // The same, split as a deployment pays it: each capture is pooled as it
    // arrives (a running sum over its executed positions, during the policy's
    // forward pass, while the capture is in cache), and the decision at the
    // boundary is one probe forward whatever the number of captures.
    group.bench_function("push_capture", |b| {
        let mut i = 0usize;
        b.iter(|| {
            pooler
                .push_capture(black_box(&ten[i % ten.len()]), H)
                .expect("pools");
            i += 1;
        })
    });
    // A fresh pooler: the one above holds whatever `push_capture` left in it
    // (nothing when a filter skipped that benchmark).
    let pooler = ChunkPooler::new(D, H, PoolingMode::default()).expect("valid pooler");
    let mut episode = gate.episode();
    group.bench_function("decide_after_10_captures", |b| {
        b.iter_batched_ref(
            || {
                let mut p = pooler.clone();
                for cap in &ten {
                    p.push_capture(cap, H).expect("pools");
                }
                p
            },
            |p| {
                if episode.is_over() {
                    episode = gate.episode();
                }
                let h = p.finish().expect("pooled");
                let s = best.score(h).expect("scores");
                episode.decide(s).expect("decides")
            },
            criterion::BatchSize::SmallInput,
        )
    });
    group.finish();
}

criterion_group!(benches, bench);
criterion_main!(benches);
