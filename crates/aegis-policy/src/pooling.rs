//! The feature the AEGIS probe reads: a tapped layer's captures during a
//! chunk, mean-pooled by the gate's own [`ChunkPooler`] over the first `H`
//! executed positions.

use aegis_gate::{ChunkPooler, GateError, PoolingMode};

use crate::Tap;

/// Pools one layer's captures during a chunk with the gate's own
/// [`ChunkPooler`], so that a study, the runner and a deployed gate all read
/// the same feature (the first `H` executed positions of every capture, in f32;
/// design §3.2).
#[derive(Debug)]
pub struct PoolingTap {
    layer: String,
    executed: usize,
    mode: PoolingMode,
    pooler: Option<ChunkPooler>,
    error: Option<GateError>,
}

impl PoolingTap {
    /// A tap on `layer` for chunks that execute `executed` (`H`) steps.
    pub fn new(layer: impl Into<String>, executed: usize, mode: PoolingMode) -> PoolingTap {
        PoolingTap {
            layer: layer.into(),
            executed,
            mode,
            pooler: None,
            error: None,
        }
    }

    /// The pooled feature of the captures since the last call (`None` when the
    /// layer was not captured), and a fresh start. A capture the pooler refused
    /// (a wrong width, too few positions) is the error.
    pub fn take(&mut self) -> Result<Option<Vec<f32>>, GateError> {
        if let Some(e) = self.error.take() {
            return Err(e);
        }
        match self.pooler.as_mut() {
            Some(p) if p.captures() > 0 => Ok(Some(p.finish()?.to_vec())),
            _ => Ok(None),
        }
    }
}

impl Tap for PoolingTap {
    fn layer(&self) -> &str {
        &self.layer
    }

    fn capture(&mut self, rows: usize, cols: usize, values: &[f32]) {
        if self.error.is_some() {
            return;
        }
        // The width is learnt from the first capture; a later capture of another
        // width is the pooler's dimension error.
        if self.pooler.is_none() {
            match ChunkPooler::new(cols, self.executed, self.mode) {
                Ok(p) => self.pooler = Some(p),
                Err(e) => {
                    self.error = Some(e);
                    return;
                }
            }
        }
        let pooler = self.pooler.as_mut().expect("created above");
        if let Err(e) = pooler.push_capture(values, rows) {
            self.error = Some(e);
        }
    }
}
