//! Readers of a policy worker's answers (`policy.load`, `policy.infer`):
//! every size the peer reports is checked before it sizes anything here (no
//! zero dimension, no product that overflows, nothing larger than a frame),
//! and every refusal says what was expected. The bridge's `WorkerPolicy`
//! reads its answers through these; the `worker_frame` fuzz target calls them
//! on arbitrary frames.

use rmpv::Value;

use crate::{elements, get, need, text, to_json, uint, Array, WireError, MAX_FRAME};

/// What the worker reported when it loaded the policy.
#[derive(Clone, Debug, PartialEq)]
pub struct PolicyInfo {
    /// Actions per chunk the policy hands over (`P`).
    pub chunk_len: usize,
    /// Action length.
    pub action_dim: usize,
    /// The sampling noise's shape per chunk (`chunk_size × max_action_dim`),
    /// when the policy takes external noise.
    pub noise_shape: Option<(usize, usize)>,
    /// Modules a tap may name.
    pub layers: Vec<String>,
    /// Parameters of the loaded model (for compute units).
    pub parameters: u64,
    /// SHA-256 of the weights the worker loaded (or `random:` and its config's).
    pub weights_sha256: String,
    /// What else the worker reported (library versions, policy type, device),
    /// for the run's record (`run.json`'s `stack`).
    pub about: serde_json::Value,
}

fn message(e: WireError) -> String {
    e.to_string()
}

/// `policy.load`'s answer.
pub fn policy_info(v: &Value) -> Result<PolicyInfo, String> {
    let what = "policy.load's answer";
    let uint_of = |k: &str| -> Result<u64, String> {
        uint(need(v, k, what).map_err(message)?, k).map_err(message)
    };
    let noise_shape = match get(v, "noise_shape") {
        None | Some(Value::Nil) => None,
        Some(Value::Array(d)) if d.len() == 2 => Some((
            uint(&d[0], "noise_shape").map_err(message)? as usize,
            uint(&d[1], "noise_shape").map_err(message)? as usize,
        )),
        Some(other) => return Err(format!("noise_shape {other:.80}, not [chunk, dim]")),
    };
    let layers = match get(v, "layers") {
        Some(Value::Array(ls)) => ls
            .iter()
            .map(|l| text(l, "a layer").map(str::to_string).map_err(message))
            .collect::<Result<Vec<_>, _>>()?,
        _ => Vec::new(),
    };
    let chunk_len = uint_of("chunk_len")? as usize;
    let action_dim = uint_of("action_dim")? as usize;
    if chunk_len == 0 || action_dim == 0 {
        return Err(format!(
            "chunk_len {chunk_len} and action_dim {action_dim}: a policy's chunks need at least one action of at least one dimension"
        ));
    }
    if let Some((rows, cols)) = noise_shape {
        // The noise is drawn on this side and sent in one frame: it must be
        // non-empty and fit one.
        let fits = elements(&[rows, cols])
            .and_then(|n| n.checked_mul(4))
            .is_some_and(|b| b <= MAX_FRAME);
        if rows == 0 || cols == 0 || !fits {
            return Err(format!(
                "noise_shape [{rows}, {cols}]: a noise tensor needs both dimensions above 0 and must fit one frame ({MAX_FRAME} bytes)"
            ));
        }
    }
    Ok(PolicyInfo {
        chunk_len,
        action_dim,
        noise_shape,
        layers,
        parameters: uint_of("parameters")?,
        weights_sha256: get(v, "weights_sha256")
            .and_then(|s| text(s, "weights_sha256").ok())
            .unwrap_or_default()
            .to_string(),
        about: get(v, "about").map_or(serde_json::Value::Null, to_json),
    })
}

/// `policy.infer`'s actions: at least `chunk_len` rows of `action_dim`
/// finite values; the first `chunk_len` rows are the chunk.
pub fn actions(
    reply: &Value,
    chunk_len: usize,
    action_dim: usize,
) -> Result<Vec<Vec<f32>>, String> {
    if chunk_len == 0 || action_dim == 0 {
        return Err(format!(
            "chunks of {chunk_len} × {action_dim} asked for: both must be above 0"
        ));
    }
    let actions = Array::from_value(
        need(reply, "actions", "policy.infer's answer").map_err(message)?,
        "actions",
    )
    .map_err(message)?;
    let (p, d) = match actions.shape.as_slice() {
        [p, d] => (*p, *d),
        other => {
            return Err(format!(
                "actions of shape {other:?}; [chunk, action_dim] expected"
            ))
        }
    };
    if p < chunk_len || d != action_dim {
        return Err(format!(
            "actions of shape [{p}, {d}]; the policy reported chunks of {chunk_len} × {action_dim}"
        ));
    }
    let flat = actions.to_f32("actions").map_err(message)?;
    if let Some(i) = flat.iter().position(|v| !v.is_finite()) {
        return Err(format!(
            "a non-finite action value {} at index {i}",
            flat[i]
        ));
    }
    Ok(flat
        .chunks_exact(d)
        .take(chunk_len)
        .map(<[f32]>::to_vec)
        .collect())
}

/// One capture of a tapped layer: positions, width, and the values (row-major).
pub type Capture = (usize, usize, Vec<f32>);

/// `policy.infer`'s captures of the tapped layer: a list of `[positions, d]`
/// float arrays, both dimensions above 0.
pub fn captures(reply: &Value) -> Result<Vec<Capture>, String> {
    let list = match get(reply, "captures") {
        Some(Value::Array(cs)) => cs,
        _ => return Err("no captures in the answer".into()),
    };
    let mut out = Vec::with_capacity(list.len());
    for (i, c) in list.iter().enumerate() {
        let a = Array::from_value(c, "a capture").map_err(message)?;
        let (rows, cols) = match a.shape.as_slice() {
            [r, c] if *r > 0 && *c > 0 => (*r, *c),
            other => {
                return Err(format!(
                    "capture {i} of shape {other:?}; [positions, d] expected, both above 0"
                ))
            }
        };
        out.push((rows, cols, a.to_f32("a capture").map_err(message)?));
    }
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::map;

    fn info(chunk: u64, dim: u64, noise: Option<(u64, u64)>) -> Value {
        let mut entries = vec![
            ("chunk_len", Value::from(chunk)),
            ("action_dim", Value::from(dim)),
            ("parameters", Value::from(10u64)),
        ];
        if let Some((r, c)) = noise {
            entries.push((
                "noise_shape",
                Value::Array(vec![Value::from(r), Value::from(c)]),
            ));
        }
        map(entries)
    }

    #[test]
    fn a_reported_shape_with_a_zero_or_an_overflowing_dimension_is_refused() {
        let ok = policy_info(&info(10, 7, Some((50, 32)))).unwrap();
        assert_eq!((ok.chunk_len, ok.action_dim), (10, 7));
        assert_eq!(ok.noise_shape, Some((50, 32)));
        for (v, want) in [
            (info(10, 0, None), "action_dim 0"),
            (info(0, 7, None), "chunk_len 0"),
            (info(10, 7, Some((0, 32))), "noise_shape [0, 32]"),
            (info(10, 7, Some((50, 0))), "noise_shape [50, 0]"),
            // 2^62 × 4 elements: the product overflows usize.
            (info(10, 7, Some((1 << 62, 4))), "must fit one frame"),
            // No overflow, but far more than a frame holds.
            (info(10, 7, Some((1 << 20, 1 << 10))), "must fit one frame"),
        ] {
            let e = policy_info(&v).unwrap_err();
            assert!(e.contains(want), "{want}: {e}");
        }
    }

    fn reply(actions: Array, captures: Vec<Array>) -> Value {
        map(vec![
            ("actions", actions.to_value()),
            (
                "captures",
                Value::Array(captures.iter().map(Array::to_value).collect()),
            ),
        ])
    }

    #[test]
    fn actions_and_captures_are_checked_against_the_reported_shape() {
        let r = reply(
            Array::f32(vec![3, 2], &[1.0, 2.0, 3.0, 4.0, 5.0, 6.0]),
            vec![Array::f32(vec![2, 1], &[0.5, 0.25])],
        );
        assert_eq!(
            actions(&r, 2, 2).unwrap(),
            vec![vec![1.0, 2.0], vec![3.0, 4.0]]
        );
        assert_eq!(captures(&r).unwrap(), vec![(2, 1, vec![0.5, 0.25])]);
        let e = actions(&r, 4, 2).unwrap_err();
        assert!(e.contains("actions of shape [3, 2]"), "{e}");
        let e = actions(&r, 2, 3).unwrap_err();
        assert!(e.contains("chunks of 2 × 3"), "{e}");
        let e = actions(&r, 2, 0).unwrap_err();
        assert!(e.contains("both must be above 0"), "{e}");
        // A width-0 action array and a zero-row capture are refused, not divided by.
        let r = reply(
            Array::f32(vec![3, 0], &[]),
            vec![Array::f32(vec![0, 4], &[])],
        );
        let e = actions(&r, 2, 2).unwrap_err();
        assert!(e.contains("actions of shape [3, 0]"), "{e}");
        let e = captures(&r).unwrap_err();
        assert!(e.contains("capture 0 of shape [0, 4]"), "{e}");
        let nan = reply(Array::f32(vec![1, 1], &[f32::NAN]), Vec::new());
        assert!(actions(&nan, 1, 1).unwrap_err().contains("non-finite"));
        assert!(captures(&map(Vec::new()))
            .unwrap_err()
            .contains("no captures"));
    }
}
