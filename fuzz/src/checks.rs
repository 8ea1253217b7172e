//! What each fuzz target checks, one function per reader of outside data.
//!
//! A reader may refuse any input with an error, but it must never panic,
//! hang or allocate without bound; an input it accepts must write back to
//! bytes that read again to the same thing. The fuzz targets
//! (`fuzz/fuzz_targets/`) call these functions, and the workspace test
//! `tests/fuzz_corpus.rs` runs them on every seed and every saved crash, so a
//! crash found once stays fixed.

use std::path::Path;

use aegis_analysis::tables::{read_cells, read_scores, read_traces, Source};

/// A target's check of one input.
pub type Check = fn(&[u8]);

/// Every target: its name (the corpus folder) and its check.
pub const TARGETS: &[(&str, Check)] = &[
    ("cells_csv", cells_csv),
    ("scores_csv", scores_csv),
    ("traces_csv", traces_csv),
    ("thresholds_json", thresholds_json),
    ("probe", probe),
    ("config_toml", config_toml),
    ("plan_toml", plan_toml),
    ("audit_toml", audit_toml),
    ("episode_npz", episode_npz),
    ("ledger_jsonl", ledger_jsonl),
    ("summary_json", summary_json),
    ("worker_frame", worker_frame),
];

fn source(bytes: &[u8]) -> Source<'_> {
    Source::Bytes {
        name: Path::new("fuzz.csv"),
        bytes,
    }
}

/// The cell table (`cells.csv`), then the validated cell table built from it.
pub fn cells_csv(data: &[u8]) {
    if let Ok((cells, _sweep)) = read_cells(source(data), 0.10) {
        let _ = aegis_analysis::CellTable::new(cells);
    }
}

/// The step-score table (`scores.csv`).
pub fn scores_csv(data: &[u8]) {
    let _ = read_scores(source(data));
}

/// The trace table (`traces.csv`).
pub fn traces_csv(data: &[u8]) {
    let _ = read_traces(source(data));
}

/// A calibration's threshold file (`thresholds.json`): an accepted one
/// writes back to JSON that reads to the same JSON.
pub fn thresholds_json(data: &[u8]) {
    let Ok(value) = serde_json::from_slice::<serde_json::Value>(data) else {
        return;
    };
    if let Ok(c) = aegis_gate::Calibration::from_json(&value) {
        let written = c.to_json();
        let again =
            aegis_gate::Calibration::from_json(&written).expect("a written calibration reads back");
        assert_eq!(again.to_json(), written, "a calibration's JSON round trip");
    }
}

/// A probe: the input is a little-endian `u16` sidecar length, the sidecar's
/// JSON, then the safetensors bytes. An accepted probe scores a zero feature.
pub fn probe(data: &[u8]) {
    if data.len() < 2 {
        return;
    }
    let n = u16::from_le_bytes([data[0], data[1]]) as usize;
    let rest = &data[2..];
    if n > rest.len() {
        return;
    }
    let (sidecar, weights) = rest.split_at(n);
    if let Ok(p) = aegis_gate::Probe::from_bytes(sidecar, weights) {
        let x = vec![0.0f32; p.dim()];
        let _ = p.score(&x);
    }
}

/// The embedded backend's limits, as `aegis_runner::config::embedded` gives them.
const BACKEND: aegis_formats::Backend = aegis_formats::Backend {
    tasks: 10,
    chunk: 16,
    weights_file: "model.safetensors",
};

/// `aegis.toml`: an accepted configuration writes TOML that parses to the
/// same configuration and the same hash.
pub fn config_toml(data: &[u8]) {
    let Ok(text) = std::str::from_utf8(data) else {
        return;
    };
    if let Ok(c) = aegis_formats::RunConfig::parse(text, "fuzz.toml", &BACKEND) {
        let written = c.to_toml();
        let again = aegis_formats::RunConfig::parse(&written, "written.toml", &BACKEND)
            .expect("a written configuration reads back");
        assert_eq!(
            again.to_toml(),
            written,
            "a configuration's TOML round trip"
        );
        assert_eq!(
            again.hash(),
            c.hash(),
            "a configuration's hash after a round trip"
        );
    }
}

/// The frozen plan (`prereg.toml`) as `aegis analyze` reads it.
pub fn plan_toml(data: &[u8]) {
    if let Ok(text) = std::str::from_utf8(data) {
        let _ = aegis_analysis::plan::Plan::from_toml_str(text);
    }
}

/// A published table for `aegis audit`, then the audit itself.
pub fn audit_toml(data: &[u8]) {
    if let Ok(text) = std::str::from_utf8(data) {
        if let Ok(t) = aegis_analysis::audit::PublishedTable::from_toml_str(text) {
            let _ = aegis_analysis::audit::audit(&t);
        }
    }
}

/// A per-episode NPZ log: an accepted log writes NPZ bytes that read back
/// and write the same bytes again.
pub fn episode_npz(data: &[u8]) {
    if let Ok(log) = aegis_formats::EpisodeLog::from_npz(data) {
        let written = log.to_npz().expect("an accepted log writes");
        let again =
            aegis_formats::EpisodeLog::from_npz(&written).expect("a written log reads back");
        assert_eq!(
            again.to_npz().expect("a written log writes"),
            written,
            "a log's NPZ round trip"
        );
    }
}

/// The seed ledger (JSON Lines), then its overlap checks against its own entries.
pub fn ledger_jsonl(data: &[u8]) {
    let Ok(text) = std::str::from_utf8(data) else {
        return;
    };
    if let Ok(ledger) = aegis_formats::ledger::Ledger::parse(text, Path::new("fuzz.jsonl")) {
        for e in ledger.entries() {
            let _ = ledger.conflicts(e);
        }
    }
}

/// `summary.json`, as the report reads it.
pub fn summary_json(data: &[u8]) {
    if let Ok(text) = std::str::from_utf8(data) {
        let _ = aegis_analysis::Summary::from_json_str(text);
    }
}

/// A worker's stdout: length-prefixed msgpack frames, each read as the bridge
/// reads a policy worker's answers (`policy.load`'s reported shapes, then
/// `policy.infer`'s actions and captures), directly and under `ok`. A value
/// that decodes encodes to bytes that decode to the same bytes again.
pub fn worker_frame(data: &[u8]) {
    use aegis_wire::answers;
    let mut rest = data;
    for _ in 0..16 {
        let Ok(Some(frame)) = aegis_wire::read_frame(&mut rest) else {
            return;
        };
        let bytes = aegis_wire::encode(&frame);
        let again = aegis_wire::decode(&bytes).expect("an encoded value decodes");
        assert_eq!(aegis_wire::encode(&again), bytes, "msgpack round trip");
        for v in std::iter::once(&frame).chain(aegis_wire::get(&frame, "ok")) {
            let mut shapes = vec![(1, 1), (10, 7), (50, 32)];
            // The shape the answer's own actions have, as a policy reporting it would.
            if let Some(Ok(a)) =
                aegis_wire::get(v, "actions").map(|a| aegis_wire::Array::from_value(a, "actions"))
            {
                if let [p, d] = a.shape[..] {
                    shapes.push((p, d));
                }
            }
            if let Ok(info) = answers::policy_info(v) {
                assert!(info.chunk_len > 0 && info.action_dim > 0);
                shapes.push((info.chunk_len, info.action_dim));
            }
            for (chunk, dim) in shapes {
                if let Ok(actions) = answers::actions(v, chunk, dim) {
                    assert_eq!(actions.len(), chunk);
                    assert!(actions.iter().all(|a| a.len() == dim));
                }
            }
            if let Ok(captures) = answers::captures(v) {
                for (rows, cols, values) in captures {
                    assert_eq!(values.len(), rows * cols);
                }
            }
            if let Some(a) = aegis_wire::get(v, "actions") {
                if let Ok(array) = aegis_wire::Array::from_value(a, "actions") {
                    let back = aegis_wire::Array::from_value(&array.to_value(), "actions");
                    assert_eq!(back.ok(), Some(array.clone()), "array round trip");
                    let _ = array.to_f32("actions");
                }
            }
        }
    }
}
