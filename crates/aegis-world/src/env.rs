//! The environment interface.

use std::sync::Arc;

/// Errors of environments and of the suite.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum WorldError {
    /// A task index outside the suite; lists the valid ones.
    #[error("unknown task {task}: valid tasks are 0..={last} ({names})")]
    UnknownTask {
        /// The requested index.
        task: usize,
        /// The last valid index.
        last: usize,
        /// `id: name` of every task.
        names: String,
    },
    /// An action of the wrong length or with a non-finite entry.
    #[error("bad action: {0}")]
    BadAction(String),
    /// `step` before `reset`, or after the episode ended.
    #[error("{0}")]
    State(String),
    /// The scene generator could not place the objects.
    #[error("layout of task {task}, seed {seed}: {reason}")]
    Layout {
        /// Task index.
        task: usize,
        /// Seed.
        seed: u64,
        /// What failed.
        reason: String,
    },
    /// A configuration value out of range.
    #[error("{0}")]
    Config(String),
    /// A backend outside Rust failed (a Python LIBERO env, say).
    #[error("backend: {0}")]
    Backend(String),
}

/// One camera's image: `height × width × channels` bytes in row-major HWC
/// order (8-bit RGB for the LIBERO backend). The bytes are shared, not copied,
/// when an observation is cloned (HELM's snapshots, several arms).
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct Image {
    /// The camera's name as the backend gives it (`agentview`, `eye_in_hand`, …).
    pub name: String,
    /// Rows.
    pub height: usize,
    /// Columns.
    pub width: usize,
    /// Channels per pixel.
    pub channels: usize,
    /// `height · width · channels` bytes.
    pub data: Arc<[u8]>,
}

impl Image {
    /// An image, checked: `data` must hold exactly `height · width · channels` bytes.
    pub fn new(
        name: impl Into<String>,
        height: usize,
        width: usize,
        channels: usize,
        data: Arc<[u8]>,
    ) -> Result<Image, WorldError> {
        let name = name.into();
        let want = height
            .checked_mul(width)
            .and_then(|n| n.checked_mul(channels));
        if want != Some(data.len()) {
            return Err(WorldError::Backend(format!(
                "camera `{name}`: {height}×{width}×{channels} needs {} bytes, got {}",
                want.map_or("more than usize".to_string(), |n| n.to_string()),
                data.len()
            )));
        }
        Ok(Image {
            name,
            height,
            width,
            channels,
            data,
        })
    }
}

/// One named field of an observation's state vector: `len` entries, in order.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct StateField {
    /// The field's name (`ee_position`, `robot0_eef_pos`, …).
    pub name: String,
    /// Its width.
    pub len: usize,
}

/// What a policy sees after a reset or a step.
#[derive(Clone, Debug, PartialEq)]
pub struct Observation {
    /// Low-dimensional state (end-effector pose, gripper, object poses), in the
    /// layout `state_fields` names.
    pub state: Vec<f32>,
    /// The name and width of each field of `state`, in order (their widths sum
    /// to `state.len()`); shared by every observation of a backend.
    pub state_fields: Arc<[StateField]>,
    /// The task's instruction, as an index into the suite.
    pub instruction: usize,
    /// The task's instruction text, as the benchmark states it.
    pub instruction_text: Arc<str>,
    /// Camera images, in the backend's order (none for the embedded world,
    /// whose policies read the state).
    pub images: Vec<Image>,
    /// A fixed embedding of the instruction's text (the same for every step
    /// and seed of a task), standing in for a frozen language encoder.
    pub instruction_embedding: Vec<f32>,
    /// Steps taken since the reset.
    pub step: usize,
}

/// The result of one step.
#[derive(Clone, Debug, PartialEq)]
pub struct Step {
    /// The observation after the action.
    pub observation: Observation,
    /// Whether the task is solved now.
    pub success: bool,
    /// Whether the episode is over (success, the horizon, or a point of no return).
    pub done: bool,
    /// Why the episode can no longer succeed, once it cannot (e.g. `bowl_off_table`).
    pub failure_mode: Option<String>,
}

/// An environment the runner can drive.
///
/// Every call is fallible, because a backend may be a Python process. Nothing
/// here assumes `Send`, and nothing assumes the backend is bit-deterministic:
/// the runner checks determinism where it needs it instead of trusting it.
pub trait Environment {
    /// A full copy of the simulation state (for HELM-style rollback).
    type Snapshot: Clone;

    /// Number of tasks in the suite.
    fn task_count(&self) -> usize;

    /// The task's short name, the key of its random streams and its logs.
    fn task_name(&self, task: usize) -> Result<String, WorldError>;

    /// The task's instruction text.
    fn instruction(&self, task: usize) -> Result<String, WorldError>;

    /// The task's maximum episode length `T` in steps.
    fn horizon(&self, task: usize) -> Result<usize, WorldError>;

    /// Length of an action vector.
    fn action_dim(&self) -> usize;

    /// Starts an episode of `task` whose scene and noise come from the keyed
    /// `env(task, seed)` stream.
    fn reset(&mut self, task: usize, seed: u64) -> Result<Observation, WorldError>;

    /// Applies one action. An action of the wrong length or with NaN is an
    /// error, never silently clamped (see [`check_action`]).
    fn step(&mut self, action: &[f32]) -> Result<Step, WorldError>;

    /// Copies the whole state.
    fn snapshot(&self) -> Result<Self::Snapshot, WorldError>;

    /// Returns to a snapshot taken in this episode.
    fn restore(&mut self, snapshot: &Self::Snapshot) -> Result<(), WorldError>;
}

/// Checks an action's length and finiteness, for backends to call first.
pub fn check_action(action: &[f32], dim: usize) -> Result<(), WorldError> {
    if action.len() != dim {
        return Err(WorldError::BadAction(format!(
            "expected {dim} values, got {}",
            action.len()
        )));
    }
    if let Some(i) = action.iter().position(|v| !v.is_finite()) {
        return Err(WorldError::BadAction(format!(
            "entry {i} is {}; actions must be finite",
            action[i]
        )));
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn actions_of_the_wrong_length_or_with_nan_are_errors() {
        assert!(check_action(&[0.0; 4], 4).is_ok());
        assert!(check_action(&[0.0; 3], 4)
            .unwrap_err()
            .to_string()
            .contains("expected 4 values, got 3"));
        let err = check_action(&[0.0, f32::NAN, 0.0, 0.0], 4)
            .unwrap_err()
            .to_string();
        assert!(err.contains("entry 1 is NaN"), "{err}");
    }
}
