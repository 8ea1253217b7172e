//! Stepping the world through a cell's tree of executed paths.
//!
//! An episode follows the paths its cell's earlier arms took while its
//! actions match theirs, and the world catches up (a restore of the node's
//! snapshot) only when the episode first takes other actions. HELM's rewinds
//! go back along the episode's own path the same way. The tree lives in the
//! slot's [`PassMemo`]; [`Forking`] is one episode's place in it.

use aegis_world::{Environment, Observation};

use super::memo::{same_bits, Node, PassMemo};
use crate::error::{Result, RunnerError};

/// One episode's place in its cell's tree: the node its scene is at, whether
/// the world itself is behind that node (restored on the next new step), and
/// the nodes of its boundaries so far. Without a tree (an unshared memo and
/// an arm that never rewinds) it steps the world directly.
pub struct Forking {
    tree: bool,
    at: usize,
    behind: bool,
    path: Vec<usize>,
}

/// A chunk's steps: how many ran, how the episode ended on them if it did,
/// and the observation after them.
pub struct Stepped {
    /// Control steps taken.
    pub steps: usize,
    /// Success and failure mode, when the episode ended.
    pub end: Option<(bool, String)>,
    /// The last observation.
    pub observation: Observation,
}

impl Forking {
    /// Resets `env` to the cell `(task, seed)` and places the episode at the
    /// tree's root (made from `env` when the memo has none for this scene).
    /// `rewinds` says the episode may go back along its path (HELM), which
    /// needs the tree even where nothing is shared.
    pub fn start<E: Environment>(
        env: &mut E,
        memo: &mut PassMemo,
        cell: (usize, u64, u64),
        rewinds: bool,
    ) -> Result<(Forking, Observation)>
    where
        E::Snapshot: Send + 'static,
    {
        memo.enter(cell);
        let obs = env.reset(cell.0, cell.1)?;
        let tree = memo.shared || rewinds;
        if tree
            && !memo
                .nodes
                .first()
                .is_some_and(|n| same_bits(&n.observation, &obs))
        {
            memo.nodes.clear();
            memo.nodes.push(Node {
                snapshot: Box::new(env.snapshot()?),
                observation: obs.clone(),
                steps: 0,
                end: None,
                children: Vec::new(),
            });
        }
        let fork = Forking {
            tree,
            at: 0,
            behind: false,
            path: vec![0],
        };
        Ok((fork, obs))
    }

    /// Runs `actions` from the episode's scene, or follows an earlier arm's
    /// path where it took the same actions from the same scene.
    pub fn step<E: Environment>(
        &mut self,
        env: &mut E,
        memo: &mut PassMemo,
        actions: &[Vec<f32>],
    ) -> Result<Stepped>
    where
        E::Snapshot: Send + 'static,
    {
        if !self.tree {
            return step_chunk(env, actions);
        }
        let bits: Vec<u32> = actions.iter().flatten().map(|v| v.to_bits()).collect();
        let found = memo.nodes[self.at]
            .children
            .iter()
            .find(|(a, _)| *a == bits)
            .map(|(_, c)| *c);
        let stepped = match found {
            // Another arm of the cell took these actions from this scene.
            Some(next) => {
                let n = &memo.nodes[next];
                memo.counts.steps_shared += n.steps as u64;
                self.at = next;
                self.behind = true;
                Stepped {
                    steps: n.steps,
                    end: n.end.clone(),
                    observation: n.observation.clone(),
                }
            }
            None => {
                if self.behind {
                    let snap = memo.nodes[self.at]
                        .snapshot
                        .downcast_ref::<E::Snapshot>()
                        .expect("a cell's nodes hold its environment's snapshots");
                    env.restore(snap)?;
                    self.behind = false;
                }
                let s = step_chunk(env, actions)?;
                memo.counts.steps_run += s.steps as u64;
                let child = memo.nodes.len();
                memo.nodes.push(Node {
                    snapshot: Box::new(env.snapshot()?),
                    observation: s.observation.clone(),
                    steps: s.steps,
                    end: s.end.clone(),
                    children: Vec::new(),
                });
                memo.nodes[self.at].children.push((bits, child));
                self.at = child;
                s
            }
        };
        self.path.push(self.at);
        Ok(stepped)
    }

    /// Goes back to the scene at boundary `c` of this episode's path and
    /// returns its observation.
    pub fn rewind(&mut self, memo: &PassMemo, c: usize) -> Result<Observation> {
        let Some(&node) = self.path.get(c).filter(|_| self.tree) else {
            return Err(RunnerError::Order(format!(
                "a rewind to boundary {c} of an episode whose path has {} boundaries{}",
                self.path.len(),
                if self.tree { "" } else { " and no tree" }
            )));
        };
        self.path.truncate(c + 1);
        self.at = node;
        self.behind = true;
        Ok(memo.nodes[node].observation.clone())
    }
}

/// Steps `actions` until the episode ends.
fn step_chunk<E: Environment>(env: &mut E, actions: &[Vec<f32>]) -> Result<Stepped> {
    let mut last = None;
    for (i, action) in actions.iter().enumerate() {
        let step = env.step(action)?;
        if step.done {
            return Ok(Stepped {
                steps: i + 1,
                end: Some((step.success, step.failure_mode.unwrap_or_default())),
                observation: step.observation,
            });
        }
        last = Some(step.observation);
    }
    let observation = last
        .ok_or_else(|| RunnerError::Order("a chunk of no actions: nothing to step".to_string()))?;
    Ok(Stepped {
        steps: actions.len(),
        end: None,
        observation,
    })
}
