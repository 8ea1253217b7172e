//! One openpi request, read and checked before any policy sees it.
//!
//! openpi's LIBERO client sends a msgpack map: `observation/image` and
//! `observation/wrist_image` (HWC `uint8`, already rotated by 180° as LeRobot's
//! LIBERO env gives them), `observation/state` (8 floats: end-effector
//! position, axis-angle, gripper) and `prompt` (the instruction). Two keys of
//! ours are optional: `aegis/reset` (true: this request starts a new episode)
//! and `aegis/step` (the step the client is at, checked against the
//! episode's). Anything else is refused, so a misnamed camera is an error, not
//! an observation without it.
//!
//! Every check here runs before the request reaches a policy worker, so a bad
//! request fails alone and never a batch it would have joined.

use std::sync::Arc;

use aegis_wire::{self as wire, Array};
use aegis_world::{Image, Observation, StateField};
use rmpv::Value;

/// The keys an observation may carry.
pub const KEYS: [&str; 6] = [IMAGE, WRIST_IMAGE, STATE, PROMPT, RESET, STEP];
/// The agent-view camera.
pub const IMAGE: &str = "observation/image";
/// The wrist camera.
pub const WRIST_IMAGE: &str = "observation/wrist_image";
/// The 8-value state.
pub const STATE: &str = "observation/state";
/// The instruction.
pub const PROMPT: &str = "prompt";
/// Starts a new episode.
pub const RESET: &str = "aegis/reset";
/// The client's step.
pub const STEP: &str = "aegis/step";

/// The state's fields, as LIBERO's worker env names them.
const STATE_FIELDS: [(&str, usize); 3] =
    [("eef_pos", 3), ("eef_axis_angle", 3), ("gripper_qpos", 2)];
/// The largest camera side accepted.
pub const MAX_SIDE: usize = 2048;
/// The longest instruction accepted, in bytes.
pub const MAX_PROMPT: usize = 4096;

/// One request.
#[derive(Debug)]
pub struct Request {
    /// What the policies read.
    pub observation: Observation,
    /// `aegis/reset`.
    pub reset: bool,
    /// `aegis/step`.
    pub step: Option<usize>,
}

fn key_name(k: &Value) -> Option<&str> {
    match k {
        Value::String(s) => s.as_str(),
        Value::Binary(b) => std::str::from_utf8(b).ok(),
        _ => None,
    }
}

/// Reads a request; the error says what is wrong with it.
pub fn parse(value: &Value) -> Result<Request, String> {
    let Value::Map(entries) = value else {
        return Err(format!(
            "the request is msgpack {}, not a map of observation keys",
            kind(value)
        ));
    };
    let mut unknown = Vec::new();
    for (k, _) in entries {
        match key_name(k) {
            Some(name) if KEYS.contains(&name) => {}
            Some(name) => unknown.push(format!("{name:?}")),
            None => unknown.push(format!("{k:.40}")),
        }
    }
    if !unknown.is_empty() {
        unknown.truncate(8);
        return Err(format!(
            "unknown key(s) {}; this server reads {}",
            unknown.join(", "),
            KEYS.join(", ")
        ));
    }
    let images = vec![
        image(value, IMAGE, "agentview")?,
        image(value, WRIST_IMAGE, "eye_in_hand")?,
    ];
    let state = state(value)?;
    let prompt = match wire::get(value, PROMPT) {
        Some(Value::String(s)) => match s.as_str() {
            Some(t) if !t.trim().is_empty() && t.len() <= MAX_PROMPT => t.to_string(),
            Some(t) if t.len() > MAX_PROMPT => {
                return Err(format!(
                    "{PROMPT}: {} bytes, more than {MAX_PROMPT}",
                    t.len()
                ))
            }
            Some(_) => return Err(format!("{PROMPT}: empty")),
            None => return Err(format!("{PROMPT}: not valid UTF-8")),
        },
        Some(other) => return Err(format!("{PROMPT}: msgpack {}, not a string", kind(other))),
        None => return Err(format!("{PROMPT}: missing (the instruction)")),
    };
    let reset = match wire::get(value, RESET) {
        None | Some(Value::Nil) => false,
        Some(Value::Boolean(b)) => *b,
        Some(other) => return Err(format!("{RESET}: msgpack {}, not a boolean", kind(other))),
    };
    let step = match wire::get(value, STEP) {
        None | Some(Value::Nil) => None,
        Some(v) => match v.as_u64() {
            Some(s) if s <= u32::MAX as u64 => Some(s as usize),
            _ => {
                return Err(format!(
                    "{STEP}: {v:.40} is not a step (a non-negative integer)"
                ))
            }
        },
    };
    let state_fields: Arc<[StateField]> = STATE_FIELDS
        .iter()
        .map(|(name, len)| StateField {
            name: (*name).into(),
            len: *len,
        })
        .collect();
    Ok(Request {
        observation: Observation {
            state,
            state_fields,
            instruction: 0,
            instruction_text: prompt.into(),
            images,
            instruction_embedding: Vec::new(),
            step: step.unwrap_or(0),
        },
        reset,
        step,
    })
}

fn kind(v: &Value) -> &'static str {
    match v {
        Value::Nil => "nil",
        Value::Boolean(_) => "boolean",
        Value::Integer(_) => "integer",
        Value::F32(_) | Value::F64(_) => "float",
        Value::String(_) => "string",
        Value::Binary(_) => "bytes",
        Value::Array(_) => "array",
        Value::Map(_) => "map",
        Value::Ext(..) => "extension",
    }
}

fn array(value: &Value, key: &str) -> Result<Array, String> {
    let v = wire::get(value, key).ok_or_else(|| format!("{key}: missing"))?;
    Array::from_value(v, key).map_err(|e| e.to_string())
}

fn image(value: &Value, key: &str, camera: &str) -> Result<Image, String> {
    let a = array(value, key)?;
    if a.dtype != "|u1" {
        return Err(format!("{key}: dtype {}, uint8 (|u1) expected", a.dtype));
    }
    match a.shape.as_slice() {
        &[h, w, 3] if (1..=MAX_SIDE).contains(&h) && (1..=MAX_SIDE).contains(&w) => Ok(Image {
            name: camera.into(),
            height: h,
            width: w,
            channels: 3,
            data: a.data.into(),
        }),
        other => Err(format!(
            "{key}: shape {other:?}, [H, W, 3] with 1 <= H, W <= {MAX_SIDE} expected"
        )),
    }
}

fn state(value: &Value) -> Result<Vec<f32>, String> {
    let a = array(value, STATE)?;
    let want: usize = STATE_FIELDS.iter().map(|(_, n)| n).sum();
    if a.shape != [want] {
        return Err(format!(
            "{STATE}: shape {:?}, [{want}] expected (eef_pos 3, axis-angle 3, gripper 2)",
            a.shape
        ));
    }
    let v = a.to_f32(STATE).map_err(|e| e.to_string())?;
    if let Some(i) = v.iter().position(|x| !x.is_finite()) {
        return Err(format!("{STATE}[{i}] is {}, not finite", v[i]));
    }
    Ok(v)
}

#[cfg(test)]
mod tests {
    use super::*;
    use aegis_wire::map;

    fn good() -> Vec<(&'static str, Value)> {
        vec![
            (IMAGE, Array::u8(vec![4, 5, 3], vec![7; 60]).to_value()),
            (
                WRIST_IMAGE,
                Array::u8(vec![4, 5, 3], vec![9; 60]).to_value(),
            ),
            (STATE, Array::f32(vec![8], &[0.5; 8]).to_value()),
            (PROMPT, Value::from("put the bowl on the plate")),
        ]
    }

    #[test]
    fn a_libero_request_reads_as_the_workers_observation() {
        let mut entries = good();
        entries.push((STEP, Value::from(20u64)));
        let r = parse(&map(entries)).unwrap();
        let o = &r.observation;
        assert_eq!(
            (o.images[0].name.as_str(), o.images[1].name.as_str()),
            ("agentview", "eye_in_hand")
        );
        assert_eq!(o.images[1].data[0], 9);
        assert_eq!(o.state, vec![0.5; 8]);
        assert_eq!(o.state_fields.iter().map(|f| f.len).sum::<usize>(), 8);
        assert_eq!(&*o.instruction_text, "put the bowl on the plate");
        assert_eq!((r.reset, r.step), (false, Some(20)));
    }

    #[test]
    fn each_bad_part_is_named() {
        let with = |key: &'static str, v: Value| {
            let mut e: Vec<_> = good().into_iter().filter(|(k, _)| *k != key).collect();
            e.push((key, v));
            map(e)
        };
        let cases = [
            (
                with(IMAGE, Array::u8(vec![4, 15], vec![0; 60]).to_value()),
                "observation/image: shape [4, 15]",
            ),
            (
                with(IMAGE, Array::f32(vec![2, 2, 3], &[0.0; 12]).to_value()),
                "dtype <f4",
            ),
            (
                with(STATE, Array::f32(vec![7], &[0.0; 7]).to_value()),
                "observation/state: shape [7]",
            ),
            (
                with(STATE, Array::f32(vec![8], &[f32::NAN; 8]).to_value()),
                "not finite",
            ),
            (with(PROMPT, Value::from(3)), "prompt: msgpack integer"),
            (
                with("observation/imag", Value::Nil),
                "unknown key(s) \"observation/imag\"",
            ),
            (
                with(RESET, Value::from("yes")),
                "aegis/reset: msgpack string",
            ),
            (with(STEP, Value::from(-1)), "aegis/step"),
            (Value::from(5), "not a map"),
        ];
        for (v, want) in cases {
            let e = parse(&v).unwrap_err();
            assert!(e.contains(want), "{e} (wanted {want})");
        }
        // A declared shape far beyond the bytes sent.
        let mut huge = Array::u8(vec![1, 1, 3], vec![0; 3]);
        huge.shape = vec![1 << 40, 1 << 40, 3];
        let e = parse(&with(IMAGE, huge.to_value())).unwrap_err();
        assert!(e.contains("bytes"), "{e}");
    }
}
