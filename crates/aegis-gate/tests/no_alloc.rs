//! ARCHITECTURE.md's claim that the hot paths do not allocate, checked with a
//! counting allocator: after construction, a whole episode of gate decisions,
//! each with ten pooled captures and a probe read, performs no heap allocation.
//! (Faults within the episode's preallocated record, too.)

use std::alloc::{GlobalAlloc, Layout, System};
use std::cell::Cell;

use aegis_gate::{
    ChunkPooler, Gate, GateConfig, Normaliser, PoolingMode, Probe, ProbeMeta, ProbeParams,
    ThresholdTable,
};
use aegis_streams::StreamKey;

/// Counts allocations made on the thread that switched counting on.
struct Counting;

thread_local! {
    static ON: Cell<bool> = const { Cell::new(false) };
    static COUNT: Cell<usize> = const { Cell::new(0) };
}

fn note() {
    let _ = ON.try_with(|on| {
        if on.get() {
            let _ = COUNT.try_with(|c| c.set(c.get() + 1));
        }
    });
}

// SAFETY: every call is forwarded to the system allocator unchanged; the
// counter only reads and writes thread-local cells, which do not allocate.
unsafe impl GlobalAlloc for Counting {
    unsafe fn alloc(&self, layout: Layout) -> *mut u8 {
        note();
        unsafe { System.alloc(layout) }
    }
    unsafe fn alloc_zeroed(&self, layout: Layout) -> *mut u8 {
        note();
        unsafe { System.alloc_zeroed(layout) }
    }
    unsafe fn realloc(&self, ptr: *mut u8, layout: Layout, new_size: usize) -> *mut u8 {
        note();
        unsafe { System.realloc(ptr, layout, new_size) }
    }
    unsafe fn dealloc(&self, ptr: *mut u8, layout: Layout) {
        unsafe { System.dealloc(ptr, layout) }
    }
}

#[global_allocator]
static ALLOCATOR: Counting = Counting;

/// Allocations made by `f` on this thread.
fn allocations<R>(f: impl FnOnce() -> R) -> (usize, R) {
    COUNT.with(|c| c.set(0));
    ON.with(|on| on.set(true));
    let r = f();
    ON.with(|on| on.set(false));
    (COUNT.with(Cell::get), r)
}

fn normal_vec(name: &str, n: usize, scale: f32) -> Vec<f32> {
    let mut s = StreamKey::new("no-alloc").with_str(name).stream();
    (0..n).map(|_| s.next_normal() as f32 * scale).collect()
}

#[test]
fn an_episode_of_decisions_allocates_nothing_after_construction() {
    const D: usize = 720;
    const H: usize = 10;
    let params = ProbeParams::Mlp {
        fc1_weight: normal_vec("w1", 256 * D, 0.05),
        fc1_bias: normal_vec("b1", 256, 0.1),
        fc2_weight: normal_vec("w2", 256, 0.1),
        fc2_bias: 0.0,
    };
    let normaliser = Normaliser {
        mean: vec![0.0; D],
        std: vec![1.5; D],
    };
    let meta = ProbeMeta {
        tap: "layer".into(),
        pooling: PoolingMode::default(),
        extra: Default::default(),
    };
    let probe = Probe::new(D, params, Some(normaliser), meta).unwrap();
    let upper: Vec<f32> = (0..10).map(|b| 0.6 + 0.02 * b as f32).collect();
    let lower: Vec<f32> = (0..10).map(|b| 0.4 + 0.01 * b as f32).collect();
    let gate = Gate::new(
        GateConfig::for_horizon(280),
        ThresholdTable::new(upper, lower, vec![100; 10]).unwrap(),
    )
    .unwrap();
    let mut pooler = ChunkPooler::new(D, H, PoolingMode::default()).unwrap();
    let captures: Vec<Vec<f32>> = (0..10)
        .map(|i| normal_vec(&format!("cap{i}"), 16 * D, 3.0))
        .collect();
    let mut episode = gate.episode();

    let (count, decisions) = allocations(|| {
        let mut decisions = 0usize;
        let mut fired = false;
        while !episode.is_over() {
            for cap in &captures {
                pooler.push_capture(cap, 16).unwrap();
            }
            let feature = pooler.finish().unwrap();
            let mut score = probe.score(feature).unwrap();
            // Two faulted boundaries (NaN scores) past t_min: a fault escalates.
            if decisions == 10 || decisions == 20 {
                score = f32::NAN;
            }
            let d = episode.decide(score).unwrap();
            fired |= d.event.is_some();
            decisions += 1;
        }
        (decisions, fired)
    });
    assert_eq!(decisions.0, 28, "a 280-step episode has 28 boundaries");
    assert!(
        decisions.1,
        "the episode should see at least one gate event"
    );
    assert_eq!(count, 0, "the hot path allocated {count} times");
}
