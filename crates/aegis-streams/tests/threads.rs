//! The same key gives the same stream whatever thread draws it and however
//! many threads run at once: a stream holds no shared state.

use aegis_streams::StreamKey;
use rand_core::RngCore;

fn draw(task: usize) -> Vec<u64> {
    let mut s = StreamKey::policy(&format!("task_{task}"), 42, "weak", 3, 0).stream();
    (0..1000).map(|_| s.next_u64()).collect()
}

fn on_threads(threads: usize) -> Vec<Vec<u64>> {
    let tasks: Vec<usize> = (0..16).collect();
    let per_thread = tasks.len().div_ceil(threads);
    let mut out = vec![Vec::new(); tasks.len()];
    std::thread::scope(|scope| {
        let handles: Vec<_> = tasks
            .chunks(per_thread)
            .map(|chunk| {
                scope.spawn(move || chunk.iter().map(|&t| (t, draw(t))).collect::<Vec<_>>())
            })
            .collect();
        for h in handles {
            for (t, v) in h.join().expect("thread panicked") {
                out[t] = v;
            }
        }
    });
    out
}

#[test]
fn one_and_eight_threads_give_identical_streams() {
    let one = on_threads(1);
    let eight = on_threads(8);
    assert_eq!(one, eight);
    // And the streams of different tasks differ.
    assert_ne!(one[0], one[1]);
}
