//! Shards: which cells of the grid a process owns (`i/N`, or from Slurm / Kubernetes).

use super::*;

/// A shard: this process runs the cells whose grid index is `index mod count`.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Shard {
    /// 0-based index.
    pub index: usize,
    /// Number of shards.
    pub count: usize,
}

impl Shard {
    /// The whole grid.
    pub const ALL: Shard = Shard { index: 0, count: 1 };

    /// Parses `i/N`.
    pub fn parse(s: &str) -> Result<Shard> {
        let bad = |m: &str| RunnerError::Config {
            file: "--shard".into(),
            field: "shard".into(),
            message: format!("{s:?}: {m}"),
        };
        let (i, n) = s
            .split_once('/')
            .ok_or_else(|| bad("expected i/N, e.g. 0/4"))?;
        let index: usize = i.trim().parse().map_err(|_| bad("i is not a number"))?;
        let count: usize = n.trim().parse().map_err(|_| bad("N is not a number"))?;
        Shard::new(index, count).map_err(|_| bad("needs 0 <= i < N"))
    }

    /// Checks `index < count`.
    pub fn new(index: usize, count: usize) -> Result<Shard> {
        if count == 0 || index >= count {
            return Err(RunnerError::Config {
                file: "--shard".into(),
                field: "shard".into(),
                message: format!("{index}/{count}: needs 0 <= i < N"),
            });
        }
        Ok(Shard { index, count })
    }

    /// From the scheduler's environment: `SLURM_ARRAY_TASK_ID` with
    /// `SLURM_ARRAY_TASK_COUNT`, or Kubernetes' `JOB_COMPLETION_INDEX` with
    /// `AEGIS_SHARD_COUNT`. `None` when neither is set.
    pub fn from_env(get: impl Fn(&str) -> Option<String>) -> Result<Option<Shard>> {
        let num = |name: &str, v: String| -> Result<usize> {
            v.trim().parse().map_err(|_| RunnerError::Config {
                file: "environment".into(),
                field: name.into(),
                message: format!("{v:?} is not a number"),
            })
        };
        let pair = |id: &str, count: &str| -> Result<Option<Shard>> {
            match (get(id), get(count)) {
                (Some(i), Some(n)) => Ok(Some(Shard::new(num(id, i)?, num(count, n)?)?)),
                (Some(_), None) => Err(RunnerError::Config {
                    file: "environment".into(),
                    field: count.into(),
                    message: format!("{id} is set but {count} is not"),
                }),
                _ => Ok(None),
            }
        };
        if let Some(s) = pair("SLURM_ARRAY_TASK_ID", "SLURM_ARRAY_TASK_COUNT")? {
            return Ok(Some(s));
        }
        pair("JOB_COMPLETION_INDEX", "AEGIS_SHARD_COUNT")
    }

    pub(super) fn owns(&self, cell_index: usize) -> bool {
        cell_index % self.count == self.index
    }
}
