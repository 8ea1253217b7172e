//! The wire format shared by the Python workers and openpi's policy server:
//! msgpack values, with numpy arrays as maps
//! `{"__ndarray__": true, "data": <bytes>, "dtype": "<f4", "shape": [...]}`
//! (the layout of openpi's `msgpack_numpy`, so one codec serves both). Worker
//! frames are length-prefixed: a little-endian `u32` byte count, then one
//! msgpack value. Nothing is ever unpickled: a frame is plain msgpack data.

pub mod answers;

use std::io::{self, Read, Write};

use rmpv::Value;

/// The worker protocol's version; the handshake refuses any other.
pub const PROTOCOL: u64 = 1;

/// The largest frame either side accepts (a 4-byte length above it is garbage).
pub const MAX_FRAME: usize = 256 << 20;

/// Errors of the wire format.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum WireError {
    /// Reading or writing the pipe.
    #[error("{0}")]
    Io(#[from] io::Error),
    /// A length prefix above [`MAX_FRAME`].
    #[error("a frame of {0} bytes announced, more than the {MAX_FRAME} allowed: the peer is not speaking the worker protocol")]
    TooLarge(usize),
    /// The frame's body is not one msgpack value.
    #[error("the frame is not msgpack: {0}")]
    Msgpack(String),
    /// A value of the wrong shape.
    #[error("{0}")]
    Shape(String),
}

/// Writes one frame and flushes.
pub fn write_frame(w: &mut impl Write, value: &Value) -> Result<(), WireError> {
    let mut body = Vec::new();
    rmpv::encode::write_value(&mut body, value).map_err(|e| WireError::Msgpack(e.to_string()))?;
    if body.len() > MAX_FRAME {
        return Err(WireError::TooLarge(body.len()));
    }
    w.write_all(&(body.len() as u32).to_le_bytes())?;
    w.write_all(&body)?;
    w.flush()?;
    Ok(())
}

/// Reads one frame; `None` when the peer closed the pipe between frames.
pub fn read_frame(r: &mut impl Read) -> Result<Option<Value>, WireError> {
    let mut len = [0u8; 4];
    let mut got = 0;
    while got < 4 {
        match r.read(&mut len[got..])? {
            0 if got == 0 => return Ok(None),
            0 => {
                return Err(WireError::Io(io::Error::new(
                    io::ErrorKind::UnexpectedEof,
                    "the pipe closed inside a frame's length",
                )))
            }
            n => got += n,
        }
    }
    let len = u32::from_le_bytes(len) as usize;
    if len > MAX_FRAME {
        return Err(WireError::TooLarge(len));
    }
    // Read, not preallocated: a peer that announces a large frame and dies
    // costs only what it sent.
    let mut body = Vec::new();
    r.take(len as u64).read_to_end(&mut body)?;
    if body.len() < len {
        return Err(WireError::Io(io::Error::new(
            io::ErrorKind::UnexpectedEof,
            format!(
                "the pipe closed inside a frame: {} of its {len} bytes came",
                body.len()
            ),
        )));
    }
    decode(&body).map(Some)
}

/// One msgpack value from `bytes`, which it must fill exactly.
pub fn decode(bytes: &[u8]) -> Result<Value, WireError> {
    let mut cursor = bytes;
    let value =
        rmpv::decode::read_value(&mut cursor).map_err(|e| WireError::Msgpack(e.to_string()))?;
    if !cursor.is_empty() {
        return Err(WireError::Msgpack(format!(
            "{} bytes after the value",
            cursor.len()
        )));
    }
    Ok(value)
}

/// Encodes one value (a websocket message, say).
pub fn encode(value: &Value) -> Vec<u8> {
    let mut out = Vec::new();
    rmpv::encode::write_value(&mut out, value).expect("writing to a Vec cannot fail");
    out
}

/// A map entry's key as text: msgpack `str` or `bin` (openpi packs its array keys as bytes).
fn key_text(k: &Value) -> Option<&str> {
    match k {
        Value::String(s) => s.as_str(),
        Value::Binary(b) => std::str::from_utf8(b).ok(),
        _ => None,
    }
}

/// `map[key]`, with `str` or `bin` keys.
pub fn get<'v>(map: &'v Value, key: &str) -> Option<&'v Value> {
    match map {
        Value::Map(entries) => entries
            .iter()
            .find(|(k, _)| key_text(k) == Some(key))
            .map(|(_, v)| v),
        _ => None,
    }
}

/// `map[key]`, required; the error names the key and `what` holds it.
pub fn need<'v>(map: &'v Value, key: &str, what: &str) -> Result<&'v Value, WireError> {
    get(map, key).ok_or_else(|| WireError::Shape(format!("{what} has no `{key}`")))
}

/// A string value.
pub fn text<'v>(v: &'v Value, what: &str) -> Result<&'v str, WireError> {
    match v {
        Value::String(s) => s
            .as_str()
            .ok_or_else(|| WireError::Shape(format!("{what} is not UTF-8"))),
        Value::Binary(b) => {
            std::str::from_utf8(b).map_err(|_| WireError::Shape(format!("{what} is not UTF-8")))
        }
        other => Err(WireError::Shape(format!("{what} is {other}, not a string"))),
    }
}

/// A non-negative integer value.
pub fn uint(v: &Value, what: &str) -> Result<u64, WireError> {
    v.as_u64()
        .ok_or_else(|| WireError::Shape(format!("{what} is {v}, not a non-negative integer")))
}

/// A plain msgpack value (what a worker reports about itself: versions,
/// devices) as JSON, for the run's record: maps with string keys, arrays,
/// strings, numbers, booleans and nil. Binary values become text where they
/// are UTF-8; a non-finite float or an extension value becomes its msgpack
/// display text, so nothing is dropped.
pub fn to_json(v: &Value) -> serde_json::Value {
    use serde_json::Value as J;
    match v {
        Value::Nil => J::Null,
        Value::Boolean(b) => J::Bool(*b),
        Value::Integer(i) => match (i.as_u64(), i.as_i64()) {
            (Some(u), _) => J::from(u),
            (None, Some(s)) => J::from(s),
            _ => J::String(i.to_string()),
        },
        Value::F32(x) => {
            serde_json::Number::from_f64(f64::from(*x)).map_or(J::String(v.to_string()), J::Number)
        }
        Value::F64(x) => {
            serde_json::Number::from_f64(*x).map_or(J::String(v.to_string()), J::Number)
        }
        Value::String(s) => J::String(s.as_str().map_or_else(|| v.to_string(), str::to_string)),
        Value::Binary(b) => {
            J::String(String::from_utf8(b.clone()).unwrap_or_else(|_| v.to_string()))
        }
        Value::Array(a) => J::Array(a.iter().map(to_json).collect()),
        Value::Map(m) => J::Object(
            m.iter()
                .map(|(k, v)| {
                    (
                        key_text(k).map_or_else(|| k.to_string(), str::to_string),
                        to_json(v),
                    )
                })
                .collect(),
        ),
        Value::Ext(..) => J::String(v.to_string()),
    }
}

/// A map from `(key, value)` pairs with string keys.
pub fn map(entries: Vec<(&str, Value)>) -> Value {
    Value::Map(
        entries
            .into_iter()
            .map(|(k, v)| (Value::from(k), v))
            .collect(),
    )
}

/// A numpy array on the wire.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct Array {
    /// numpy's `dtype.str`: `<f4`, `|u1`, `<f8`, `<i8`, …
    pub dtype: String,
    /// The shape (C order).
    pub shape: Vec<usize>,
    /// The elements' bytes, C order.
    pub data: Vec<u8>,
}

impl Array {
    /// A float32 array.
    pub fn f32(shape: Vec<usize>, values: &[f32]) -> Array {
        let mut data = Vec::with_capacity(values.len() * 4);
        for v in values {
            data.extend_from_slice(&v.to_le_bytes());
        }
        Array {
            dtype: "<f4".into(),
            shape,
            data,
        }
    }

    /// A uint8 array.
    pub fn u8(shape: Vec<usize>, data: Vec<u8>) -> Array {
        Array {
            dtype: "|u1".into(),
            shape,
            data,
        }
    }

    /// Elements by the shape (`usize::MAX` for a shape whose product overflows,
    /// which [`Array::from_value`] never returns).
    pub fn len(&self) -> usize {
        elements(&self.shape).unwrap_or(usize::MAX)
    }

    /// Whether it has no elements.
    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }

    /// The openpi `msgpack_numpy` map (keys as bytes, as openpi packs them).
    pub fn to_value(&self) -> Value {
        Value::Map(vec![
            (Value::Binary(b"__ndarray__".to_vec()), Value::Boolean(true)),
            (
                Value::Binary(b"data".to_vec()),
                Value::Binary(self.data.clone()),
            ),
            (
                Value::Binary(b"dtype".to_vec()),
                Value::from(self.dtype.as_str()),
            ),
            (
                Value::Binary(b"shape".to_vec()),
                Value::Array(self.shape.iter().map(|&d| Value::from(d as u64)).collect()),
            ),
        ])
    }

    /// Reads an array map, checking that its bytes fill its shape.
    pub fn from_value(v: &Value, what: &str) -> Result<Array, WireError> {
        if get(v, "__ndarray__").and_then(Value::as_bool) != Some(true) {
            return Err(WireError::Shape(format!(
                "{what} is not a numpy array: {v:.80}"
            )));
        }
        let dtype = text(need(v, "dtype", what)?, what)?.to_string();
        let shape = match need(v, "shape", what)? {
            Value::Array(dims) => dims
                .iter()
                .map(|d| uint(d, &format!("{what}'s shape")).map(|d| d as usize))
                .collect::<Result<Vec<_>, _>>()?,
            other => return Err(WireError::Shape(format!("{what}'s shape is {other}"))),
        };
        let data = match need(v, "data", what)? {
            Value::Binary(b) => b.clone(),
            other => {
                return Err(WireError::Shape(format!(
                    "{what}'s data is {other:.40}, not bytes"
                )))
            }
        };
        let item = item_size(&dtype).ok_or_else(|| {
            WireError::Shape(format!("{what} has dtype {dtype}, which is not supported"))
        })?;
        let Some(bytes) = elements(&shape).and_then(|n| n.checked_mul(item)) else {
            return Err(WireError::Shape(format!(
                "{what}: shape {shape:?} of {dtype} has more bytes than this machine can address"
            )));
        };
        if bytes != data.len() {
            return Err(WireError::Shape(format!(
                "{what}: shape {shape:?} of {dtype} needs {bytes} bytes, got {}",
                data.len()
            )));
        }
        Ok(Array { dtype, shape, data })
    }

    /// The elements as f32: `<f4` as is, `<f8` rounded to the nearest f32.
    pub fn to_f32(&self, what: &str) -> Result<Vec<f32>, WireError> {
        match self.dtype.as_str() {
            "<f4" => Ok(self
                .data
                .chunks_exact(4)
                .map(|b| f32::from_le_bytes([b[0], b[1], b[2], b[3]]))
                .collect()),
            "<f8" => Ok(self
                .data
                .chunks_exact(8)
                .map(|b| f64::from_le_bytes(b.try_into().expect("8 bytes")) as f32)
                .collect()),
            other => Err(WireError::Shape(format!(
                "{what} has dtype {other}; float32 or float64 expected"
            ))),
        }
    }
}

/// The product of a shape's dimensions; `None` when it overflows `usize`
/// (a peer's shape is never multiplied unchecked).
pub fn elements(shape: &[usize]) -> Option<usize> {
    shape.iter().try_fold(1usize, |n, &d| n.checked_mul(d))
}

/// Bytes per element of the dtypes the bridge reads.
fn item_size(dtype: &str) -> Option<usize> {
    Some(match dtype {
        "|u1" | "|i1" | "|b1" => 1,
        "<f2" | "<i2" | "<u2" => 2,
        "<f4" | "<i4" | "<u4" => 4,
        "<f8" | "<i8" | "<u8" => 8,
        _ => return None,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn frames_round_trip_and_garbage_is_refused() {
        let v = map(vec![
            ("call", Value::from("step")),
            ("action", Array::f32(vec![7], &[0.5; 7]).to_value()),
        ]);
        let mut buf = Vec::new();
        write_frame(&mut buf, &v).unwrap();
        write_frame(&mut buf, &Value::from(3)).unwrap();
        let mut r = buf.as_slice();
        assert_eq!(read_frame(&mut r).unwrap(), Some(v.clone()));
        assert_eq!(read_frame(&mut r).unwrap(), Some(Value::from(3)));
        assert_eq!(read_frame(&mut r).unwrap(), None);
        // A peer printing text instead of frames: "hell" is a 1.8 GB length.
        let e = read_frame(&mut &b"hello world\n"[..])
            .unwrap_err()
            .to_string();
        assert!(e.contains("not speaking the worker protocol"), "{e}");
        // A frame cut short.
        let e = read_frame(&mut &buf[..10]).unwrap_err().to_string();
        assert!(
            e.contains("the pipe closed inside a frame: 6 of its"),
            "{e}"
        );
        // A body that is not one msgpack value.
        let mut bad = 2u32.to_le_bytes().to_vec();
        bad.extend_from_slice(&[0xc1, 0xc1]);
        let e = read_frame(&mut bad.as_slice()).unwrap_err().to_string();
        assert!(e.contains("not msgpack"), "{e}");
    }

    #[test]
    fn arrays_check_their_bytes_against_their_shape() {
        let a = Array::f32(vec![2, 3], &[1.0, 2.0, 3.0, 4.0, 5.0, 6.0]);
        let back = Array::from_value(&a.to_value(), "actions").unwrap();
        assert_eq!(back, a);
        assert_eq!(back.to_f32("actions").unwrap()[5], 6.0);
        let mut short = a.clone();
        short.data.pop();
        let e = Array::from_value(&short.to_value(), "actions")
            .unwrap_err()
            .to_string();
        assert!(
            e.contains("actions: shape [2, 3] of <f4 needs 24 bytes, got 23"),
            "{e}"
        );
        // A shape whose product overflows: refused, not multiplied (the old
        // error message itself multiplied it and panicked in a debug build).
        let huge = Array {
            dtype: "<f4".into(),
            shape: vec![1 << 40, 1 << 40],
            data: vec![0; 8],
        };
        let e = Array::from_value(&huge.to_value(), "actions")
            .unwrap_err()
            .to_string();
        assert!(
            e.contains("more bytes than this machine can address"),
            "{e}"
        );
        assert_eq!(huge.len(), usize::MAX);
        let mut odd = a.clone();
        odd.dtype = "<c8".into();
        let e = Array::from_value(&odd.to_value(), "x")
            .unwrap_err()
            .to_string();
        assert!(e.contains("<c8"), "{e}");
        let e = Array::u8(vec![1], vec![0])
            .to_f32("image")
            .unwrap_err()
            .to_string();
        assert!(e.contains("image has dtype |u1"), "{e}");
        // String keys are read as well as openpi's byte keys.
        let with_str_keys = map(vec![
            ("__ndarray__", Value::Boolean(true)),
            ("data", Value::Binary(vec![0, 0, 128, 63])),
            ("dtype", Value::from("<f4")),
            ("shape", Value::Array(vec![Value::from(1)])),
        ]);
        assert_eq!(
            Array::from_value(&with_str_keys, "x")
                .unwrap()
                .to_f32("x")
                .unwrap(),
            vec![1.0]
        );
    }
}
