//! Mean-pooling a chunk's tapped activations into one feature `h_c ∈ R^d`.
//!
//! A tap may fire several times per policy call — SmolVLA's action expert runs
//! once per flow-matching integration step, ten per chunk — and each capture is
//! `[positions × d]` over the chunk's predicted action tokens. [`ChunkPooler`]
//! receives the captures of one chunk and averages the selected rows.

use serde::{Deserialize, Serialize};

use crate::error::{invalid, GateError, Result};
use crate::probe::kernel::Supported;

/// Which captures of a chunk are pooled.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum CaptureSelection {
    /// Every capture of the chunk (e.g. all ten integration steps).
    #[default]
    All,
    /// Only the chunk's last capture (the final integration step).
    Last,
}

/// Which positions (action tokens) of a capture are pooled.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum PositionSelection {
    /// The first `H` positions: the actions that will actually be executed.
    #[default]
    Executed,
    /// Every predicted position `P ≥ H`.
    All,
}

/// How a chunk's captures become one pooled feature.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
pub struct PoolingMode {
    /// Which captures.
    pub captures: CaptureSelection,
    /// Which positions of each capture.
    pub positions: PositionSelection,
}

/// Accumulates one chunk's captures; allocation-free after construction.
///
/// ```
/// use aegis_gate::{ChunkPooler, PoolingMode};
/// let mut pool = ChunkPooler::new(2, 1, PoolingMode::default())?; // d = 2, H = 1
/// pool.push_capture(&[1.0, 2.0, 9.0, 9.0], 2)?; // positions 0 and 1; only 0 is executed
/// pool.push_capture(&[3.0, 4.0, 9.0, 9.0], 2)?;
/// assert_eq!(pool.finish()?, &[2.0, 3.0]);
/// # Ok::<(), aegis_gate::GateError>(())
/// ```
#[derive(Clone, Debug)]
pub struct ChunkPooler {
    d: usize,
    executed: usize,
    mode: PoolingMode,
    sum: Vec<f32>,
    rows: usize,
    captures: usize,
    pooled: Vec<f32>,
    isa: Supported,
}

impl ChunkPooler {
    /// A pooler for features of width `d` and chunks executing `executed` (`H`) steps.
    pub fn new(d: usize, executed: usize, mode: PoolingMode) -> Result<ChunkPooler> {
        if d == 0 {
            return Err(invalid("d", d, "the feature dimension must be at least 1"));
        }
        if executed == 0 {
            return Err(invalid(
                "chunk",
                executed,
                "a chunk executes at least one step",
            ));
        }
        Ok(ChunkPooler {
            d,
            executed,
            mode,
            sum: vec![0.0; d],
            rows: 0,
            captures: 0,
            pooled: vec![0.0; d],
            isa: Supported::detect(),
        })
    }

    /// The pooling mode.
    pub fn mode(&self) -> PoolingMode {
        self.mode
    }

    /// Captures received for the current chunk.
    pub fn captures(&self) -> usize {
        self.captures
    }

    /// Adds one capture, row-major `[positions × d]`. Values are summed as
    /// given; a NaN stays NaN and surfaces as a gate fault downstream.
    pub fn push_capture(&mut self, capture: &[f32], positions: usize) -> Result<()> {
        if capture.len() != positions * self.d {
            return Err(GateError::DimensionMismatch {
                what: format!("capture length ({positions} positions × d = {})", self.d),
                expected: positions * self.d,
                got: capture.len(),
            });
        }
        let take = match self.mode.positions {
            PositionSelection::Executed => {
                if positions < self.executed {
                    return Err(GateError::DimensionMismatch {
                        what: "capture positions (fewer than the executed H)".into(),
                        expected: self.executed,
                        got: positions,
                    });
                }
                self.executed
            }
            PositionSelection::All => {
                if positions == 0 {
                    return Err(invalid(
                        "positions",
                        0,
                        "a capture holds at least one position",
                    ));
                }
                positions
            }
        };
        if self.mode.captures == CaptureSelection::Last {
            self.sum.fill(0.0);
            self.rows = 0;
        }
        let (sum, rows) = (&mut self.sum, &capture[..take * self.d]);
        self.isa.run(|| add_rows(sum, rows));
        self.rows += take;
        self.captures += 1;
        Ok(())
    }

    /// The mean of the selected rows; resets the pooler for the next chunk.
    pub fn finish(&mut self) -> Result<&[f32]> {
        if self.captures == 0 {
            return Err(GateError::NoCapture);
        }
        let scale = 1.0 / self.rows as f32;
        for (p, s) in self.pooled.iter_mut().zip(&self.sum) {
            *p = *s * scale;
        }
        self.sum.fill(0.0);
        self.rows = 0;
        self.captures = 0;
        Ok(&self.pooled)
    }
}

/// Columns summed per pass over the rows: 64 floats are four AVX-512 or
/// eight AVX2 registers, so the running sums stay in registers while every
/// row is read, instead of each row loading and storing all of `sum`.
const BLOCK: usize = 64;

/// `sum += Σ rows`, row by row in order for every column, so the result is
/// bit-identical to adding one row after another.
#[inline(always)]
fn add_rows(sum: &mut [f32], rows: &[f32]) {
    let d = sum.len();
    let mut start = 0;
    while start + BLOCK <= d {
        let mut acc = [0f32; BLOCK];
        acc.copy_from_slice(&sum[start..start + BLOCK]);
        for row in rows.chunks_exact(d) {
            let block: &[f32; BLOCK] = row[start..start + BLOCK].try_into().expect("a block");
            for (a, v) in acc.iter_mut().zip(block) {
                *a += *v;
            }
        }
        sum[start..start + BLOCK].copy_from_slice(&acc);
        start += BLOCK;
    }
    if start < d {
        for row in rows.chunks_exact(d) {
            for (s, v) in sum[start..].iter_mut().zip(&row[start..]) {
                *s += *v;
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn mode(captures: CaptureSelection, positions: PositionSelection) -> PoolingMode {
        PoolingMode {
            captures,
            positions,
        }
    }

    #[test]
    fn all_captures_all_positions_is_the_grand_mean() {
        let mut p =
            ChunkPooler::new(1, 1, mode(CaptureSelection::All, PositionSelection::All)).unwrap();
        p.push_capture(&[1.0, 2.0, 3.0], 3).unwrap();
        p.push_capture(&[5.0], 1).unwrap();
        assert_eq!(p.finish().unwrap(), &[11.0 / 4.0]);
    }

    #[test]
    fn last_capture_ignores_earlier_ones() {
        let mut p = ChunkPooler::new(
            2,
            2,
            mode(CaptureSelection::Last, PositionSelection::Executed),
        )
        .unwrap();
        p.push_capture(&[100.0, 100.0, 100.0, 100.0, 7.0, 7.0], 3)
            .unwrap();
        p.push_capture(&[1.0, 2.0, 3.0, 4.0, 7.0, 7.0], 3).unwrap();
        assert_eq!(p.finish().unwrap(), &[2.0, 3.0]);
    }

    #[test]
    fn finish_resets_for_the_next_chunk() {
        let mut p = ChunkPooler::new(1, 1, PoolingMode::default()).unwrap();
        p.push_capture(&[4.0], 1).unwrap();
        assert_eq!(p.finish().unwrap(), &[4.0]);
        p.push_capture(&[2.0], 1).unwrap();
        assert_eq!(p.finish().unwrap(), &[2.0]);
        assert!(
            p.finish().is_err(),
            "an empty chunk is an error, not a stale feature"
        );
    }

    #[test]
    fn wrong_width_and_too_few_positions_are_errors() {
        let mut p = ChunkPooler::new(3, 2, PoolingMode::default()).unwrap();
        assert!(matches!(
            p.push_capture(&[1.0; 5], 2),
            Err(GateError::DimensionMismatch { .. })
        ));
        assert!(matches!(
            p.push_capture(&[1.0; 3], 1),
            Err(GateError::DimensionMismatch { .. })
        ));
    }

    #[test]
    fn blocked_sums_are_bit_identical_to_adding_row_after_row() {
        // d = 150: two full blocks of 64 and a remainder of 22.
        let (d, positions) = (150, 7);
        let mut s = aegis_streams::StreamKey::new("pooling-test").stream();
        let capture: Vec<f32> = (0..d * positions)
            .map(|_| (s.next_normal() * 1e3) as f32)
            .collect();
        let mut p = ChunkPooler::new(d, positions, PoolingMode::default()).unwrap();
        p.push_capture(&capture, positions).unwrap();
        p.push_capture(&capture, positions).unwrap();
        let got = p.finish().unwrap().to_vec();
        let mut sum = vec![0f32; d];
        for _ in 0..2 {
            for row in capture.chunks_exact(d) {
                for (a, v) in sum.iter_mut().zip(row) {
                    *a += *v;
                }
            }
        }
        let scale = 1.0 / (2 * positions) as f32;
        let want: Vec<u32> = sum.iter().map(|v| (v * scale).to_bits()).collect();
        assert_eq!(got.iter().map(|v| v.to_bits()).collect::<Vec<_>>(), want);
    }

    #[test]
    fn nan_activation_propagates() {
        let mut p = ChunkPooler::new(2, 1, PoolingMode::default()).unwrap();
        p.push_capture(&[f32::NAN, 1.0], 1).unwrap();
        let h = p.finish().unwrap();
        assert!(h[0].is_nan() && h[1] == 1.0);
    }
}
