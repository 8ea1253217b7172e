//! The complementary signals of design §2, as pure functions over action chunks.
//!
//! A chunk is row-major `[P × A]`: `P` predicted steps of an `A`-dimensional
//! action, of which the first `H` are executed. The chunk predicted at boundary
//! `c` covers steps `cH … cH + P − 1`. Each function returns `None` where the
//! signal is undefined (there is no earlier chunk to compare with).

use crate::error::{invalid, GateError, Result};

/// The shape of predicted chunks.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct ChunkShape {
    /// Predicted steps per chunk, `P ≥ H`.
    pub predicted: usize,
    /// Executed steps per chunk, `H ≥ 1`.
    pub executed: usize,
    /// Action dimension `A ≥ 1`.
    pub action_dim: usize,
}

impl ChunkShape {
    /// A checked shape.
    pub fn new(predicted: usize, executed: usize, action_dim: usize) -> Result<ChunkShape> {
        if executed == 0 {
            return Err(invalid(
                "chunk",
                executed,
                "a chunk executes at least one step",
            ));
        }
        if predicted < executed {
            return Err(invalid(
                "predicted",
                predicted,
                format!("a chunk predicts at least the {executed} steps it executes"),
            ));
        }
        if action_dim == 0 {
            return Err(invalid(
                "action_dim",
                action_dim,
                "actions have at least one dimension",
            ));
        }
        Ok(ChunkShape {
            predicted,
            executed,
            action_dim,
        })
    }

    fn check(&self, what: &str, chunk: &[f32]) -> Result<()> {
        let expected = self.predicted * self.action_dim;
        if chunk.len() != expected {
            return Err(GateError::DimensionMismatch {
                what: format!("{what} (P × A)"),
                expected,
                got: chunk.len(),
            });
        }
        Ok(())
    }
}

/// `chunk_delta`: the L2 norm of the difference between the chunk predicted at
/// boundary `c` and the one predicted at `c − 1`, over the steps both cover
/// (`P − H` of them: rows `H…P−1` of `previous`, rows `0…P−H−1` of `current`).
/// `None` when `P = H` (no overlap).
pub fn chunk_delta(shape: ChunkShape, previous: &[f32], current: &[f32]) -> Result<Option<f32>> {
    shape.check("previous chunk", previous)?;
    shape.check("current chunk", current)?;
    let overlap = shape.predicted - shape.executed;
    if overlap == 0 {
        return Ok(None);
    }
    let a = shape.action_dim;
    let old = &previous[shape.executed * a..];
    let new = &current[..overlap * a];
    let sq: f64 = old
        .iter()
        .zip(new)
        .map(|(x, y)| {
            let d = (*y - *x) as f64;
            d * d
        })
        .sum();
    Ok(Some(sq.sqrt() as f32))
}

/// `stac_var`: temporal-consistency variance. `recent` holds the chunks
/// predicted at the last `m` consecutive boundaries, oldest first, ending with
/// the current one. For each future step `cH + u` (`0 ≤ u < P`) that at least
/// two of them predict, the population variance of those predictions, averaged
/// over such steps and action dimensions. `None` when no step is predicted twice.
pub fn stac_var(shape: ChunkShape, recent: &[&[f32]]) -> Result<Option<f32>> {
    for (i, chunk) in recent.iter().enumerate() {
        shape.check(&format!("chunk {i} of the STAC window"), chunk)?;
    }
    let Some(last) = recent.len().checked_sub(1) else {
        return Ok(None);
    };
    let (p, h, a) = (shape.predicted, shape.executed, shape.action_dim);
    let mut total = 0.0f64;
    let mut terms = 0usize;
    for u in 0..p {
        // Chunk `last − r` predicted step cH + u at row u + rH.
        let covering: Vec<usize> = (0..=last).filter(|r| u + r * h < p).collect();
        if covering.len() < 2 {
            continue;
        }
        for dim in 0..a {
            let values = covering
                .iter()
                .map(|r| recent[last - r][(u + r * h) * a + dim] as f64);
            let n = covering.len() as f64;
            let mean = values.clone().sum::<f64>() / n;
            total += values.map(|v| (v - mean) * (v - mean)).sum::<f64>() / n;
            terms += 1;
        }
    }
    Ok((terms > 0).then(|| (total / terms as f64) as f32))
}

/// `mad_k`: disagreement between `K ≥ 2` chunks sampled from the same policy
/// with distinct flow-matching noise: for every predicted step and dimension,
/// the mean absolute deviation of the samples from their mean, averaged over
/// the `P` steps and `A` dimensions.
pub fn mad_k(shape: ChunkShape, samples: &[&[f32]]) -> Result<f32> {
    if samples.len() < 2 {
        return Err(invalid(
            "mad_k samples",
            samples.len(),
            "needs at least two sampled chunks",
        ));
    }
    for (i, s) in samples.iter().enumerate() {
        shape.check(&format!("sample {i}"), s)?;
    }
    let n = samples.len() as f64;
    let len = shape.predicted * shape.action_dim;
    let mut total = 0.0f64;
    for j in 0..len {
        let mean = samples.iter().map(|s| s[j] as f64).sum::<f64>() / n;
        total += samples
            .iter()
            .map(|s| (s[j] as f64 - mean).abs())
            .sum::<f64>()
            / n;
    }
    Ok((total / len as f64) as f32)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn chunk_delta_compares_the_overlapping_rows_only() {
        // P = 3, H = 1, A = 2: previous rows 1..3 against current rows 0..2.
        let shape = ChunkShape::new(3, 1, 2).unwrap();
        let previous = [9.0, 9.0, 1.0, 1.0, 2.0, 2.0];
        let current = [1.0, 1.0, 2.0, 5.0, 7.0, 7.0];
        // Differences: (0,0), (0,3) → norm 3.
        assert_eq!(chunk_delta(shape, &previous, &current).unwrap(), Some(3.0));
    }

    #[test]
    fn chunk_delta_is_undefined_without_overlap() {
        let shape = ChunkShape::new(2, 2, 1).unwrap();
        assert_eq!(chunk_delta(shape, &[0.0, 0.0], &[1.0, 1.0]).unwrap(), None);
    }

    #[test]
    fn stac_var_by_hand() {
        // P = 3, H = 1, A = 1, m = 3 chunks at boundaries c-2, c-1, c.
        let shape = ChunkShape::new(3, 1, 1).unwrap();
        let c2 = [0.0, 0.0, 4.0]; // predicts steps c-2, c-1, c
        let c1 = [0.0, 2.0, 6.0]; // predicts steps c-1, c, c+1
        let c0 = [0.0, 8.0, 9.0]; // predicts steps c, c+1, c+2
                                  // step c: {4, 2, 0} → var 8/3; step c+1: {6, 8} → var 1; step c+2: one prediction.
        let got = stac_var(shape, &[&c2, &c1, &c0]).unwrap().unwrap();
        assert!((got - (8.0 / 3.0 + 1.0) / 2.0).abs() < 1e-6, "{got}");
    }

    #[test]
    fn stac_var_of_one_chunk_is_undefined() {
        let shape = ChunkShape::new(3, 1, 1).unwrap();
        assert_eq!(stac_var(shape, &[&[1.0, 2.0, 3.0]]).unwrap(), None);
    }

    #[test]
    fn mad_k_by_hand() {
        let shape = ChunkShape::new(1, 1, 2).unwrap();
        // dim 0: {0, 2, 4} → MAD 4/3; dim 1: {1, 1, 1} → 0.
        let got = mad_k(shape, &[&[0.0, 1.0], &[2.0, 1.0], &[4.0, 1.0]]).unwrap();
        assert!((got - 2.0 / 3.0).abs() < 1e-6);
    }

    #[test]
    fn wrong_shapes_are_errors() {
        let shape = ChunkShape::new(2, 1, 2).unwrap();
        assert!(chunk_delta(shape, &[0.0; 4], &[0.0; 3]).is_err());
        assert!(mad_k(shape, &[&[0.0; 4]]).is_err());
        assert!(ChunkShape::new(1, 2, 1).is_err());
    }
}
