//! Generates the example files of `examples/replay/`: synthetic probe scores of
//! successful calibration episodes and one logged trace, drawn from keyed
//! streams so that the files are reproducible bit for bit.
//!
//! Regenerate with `cargo run --example make_replay_example`; the test
//! `tests/example_files.rs` checks the committed files still match.

use aegis_streams::StreamKey;

/// LIBERO-Spatial's horizon and the executed chunk length.
pub const HORIZON: usize = 280;
pub const CHUNK: usize = 10;

fn sigmoid(z: f64) -> f64 {
    1.0 / (1.0 + (-z).exp())
}

/// `episode,fraction,score,stratum` for successful episodes: 24 easy, 24
/// medium and 6 hard (too few for its own table, so it falls back to shared).
pub fn calibration_csv() -> String {
    let mut out = String::from("episode,fraction,score,stratum\n");
    let strata = [("easy", 24, -2.4), ("medium", 24, -1.9), ("hard", 6, -1.5)];
    for (stratum, episodes, base) in strata {
        for e in 0..episodes {
            let mut s = StreamKey::new("example-calibration")
                .with_str(stratum)
                .with_u64(e)
                .stream();
            let episode_offset = 0.5 * s.next_normal();
            for c in 0..HORIZON / CHUNK {
                let f = (c * CHUNK) as f64 / HORIZON as f64;
                let z = base + 0.6 * f + episode_offset + 0.45 * s.next_normal();
                out.push_str(&format!(
                    "{stratum}-{e:02},{f},{:.6},{stratum}\n",
                    sigmoid(z)
                ));
            }
        }
    }
    out
}

/// `step,score` for one logged episode whose risk rises from step ~100, falls
/// after ~190, and whose tap faulted (NaN) at step 240.
pub fn trace_csv() -> String {
    let mut out = String::from("step,score\n");
    let mut s = StreamKey::new("example-trace").stream();
    for c in 0..HORIZON / CHUNK {
        let t = c * CHUNK;
        if t == 240 {
            out.push_str(&format!("{t},nan\n"));
            continue;
        }
        let bump = if (100..190).contains(&t) { 3.2 } else { 0.0 };
        let z = -2.2 + 0.6 * t as f64 / HORIZON as f64 + bump + 0.3 * s.next_normal();
        out.push_str(&format!("{t},{:.6}\n", sigmoid(z)));
    }
    out
}
