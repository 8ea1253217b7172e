//! The task lists of the worlds a run may use, known without starting them:
//! the runner names files, keys streams and sizes gates from these before any
//! environment (possibly a Python process) exists. A live environment is
//! checked against its catalog when it starts.

use crate::suite::Suite;
use crate::WorldError;

/// One task of a suite.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct TaskEntry {
    /// The name that keys the task's random streams and names its logs.
    pub name: String,
    /// The instruction text, as the benchmark states it.
    pub instruction: String,
    /// The benchmark's maximum episode length `T` in steps.
    pub horizon: usize,
}

/// The tasks of a suite, in the benchmark's order.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct Catalog {
    /// The world's name (`embedded`, `libero`).
    pub world: &'static str,
    /// The suite's name.
    pub suite: &'static str,
    tasks: Vec<TaskEntry>,
}

/// LIBERO-Spatial's ten tasks, in the order of LIBERO's `libero_spatial`
/// benchmark (`benchmark.get_benchmark_dict()["libero_spatial"]().get_task(i)`):
/// the task's `name` and `language`. `TASK_SUITE_MAX_STEPS["libero_spatial"]`
/// in LeRobot's LIBERO env is 280.
const LIBERO_SPATIAL: [&str; 10] = [
    "pick_up_the_black_bowl_between_the_plate_and_the_ramekin_and_place_it_on_the_plate",
    "pick_up_the_black_bowl_next_to_the_ramekin_and_place_it_on_the_plate",
    "pick_up_the_black_bowl_from_table_center_and_place_it_on_the_plate",
    "pick_up_the_black_bowl_on_the_cookie_box_and_place_it_on_the_plate",
    "pick_up_the_black_bowl_in_the_top_drawer_of_the_wooden_cabinet_and_place_it_on_the_plate",
    "pick_up_the_black_bowl_on_the_ramekin_and_place_it_on_the_plate",
    "pick_up_the_black_bowl_next_to_the_cookie_box_and_place_it_on_the_plate",
    "pick_up_the_black_bowl_on_the_stove_and_place_it_on_the_plate",
    "pick_up_the_black_bowl_next_to_the_plate_and_place_it_on_the_plate",
    "pick_up_the_black_bowl_on_the_wooden_cabinet_and_place_it_on_the_plate",
];

/// LIBERO-Spatial's horizon.
pub const LIBERO_SPATIAL_HORIZON: usize = 280;

impl Catalog {
    /// The embedded world's suite.
    pub fn embedded() -> Catalog {
        let suite = Suite::libero_spatial();
        Catalog {
            world: "embedded",
            suite: "embedded_spatial",
            tasks: suite
                .tasks()
                .iter()
                .map(|t| TaskEntry {
                    name: t.name.clone(),
                    instruction: t.instruction.clone(),
                    horizon: t.horizon,
                })
                .collect(),
        }
    }

    /// LIBERO-Spatial in MuJoCo: the official task names and instructions
    /// (the instruction is the name with spaces).
    pub fn libero_spatial() -> Catalog {
        Catalog {
            world: "libero",
            suite: "libero_spatial",
            tasks: LIBERO_SPATIAL
                .iter()
                .map(|name| TaskEntry {
                    name: (*name).into(),
                    instruction: name.replace('_', " "),
                    horizon: LIBERO_SPATIAL_HORIZON,
                })
                .collect(),
        }
    }

    /// Every task, in order.
    pub fn tasks(&self) -> &[TaskEntry] {
        &self.tasks
    }

    /// Task `task`, or an error listing the valid ones.
    pub fn task(&self, task: usize) -> Result<&TaskEntry, WorldError> {
        self.tasks.get(task).ok_or_else(|| WorldError::UnknownTask {
            task,
            last: self.tasks.len().saturating_sub(1),
            names: self
                .tasks
                .iter()
                .enumerate()
                .map(|(i, t)| format!("{i}: {}", t.name))
                .collect::<Vec<_>>()
                .join(", "),
        })
    }

    /// Checks a live environment's tasks against this catalog: the same
    /// count, names and instructions, in order.
    pub fn check(&self, names: &[(String, String)]) -> Result<(), WorldError> {
        if names.len() != self.tasks.len() {
            return Err(WorldError::Backend(format!(
                "the {} world reports {} tasks; suite {} has {}",
                self.world,
                names.len(),
                self.suite,
                self.tasks.len()
            )));
        }
        for (i, ((name, instruction), want)) in names.iter().zip(&self.tasks).enumerate() {
            if *name != want.name || *instruction != want.instruction {
                return Err(WorldError::Backend(format!(
                    "task {i} of the {} world is {name:?} ({instruction:?}); suite {} expects {:?} ({:?})",
                    self.world, self.suite, want.name, want.instruction
                )));
            }
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_libero_catalog_states_the_embedded_suites_instructions() {
        // The embedded suite models LIBERO-Spatial task by task.
        let (e, l) = (Catalog::embedded(), Catalog::libero_spatial());
        assert_eq!(l.tasks().len(), 10);
        for (a, b) in e.tasks().iter().zip(l.tasks()) {
            assert_eq!(a.instruction, b.instruction);
            assert_eq!(b.horizon, 280);
        }
        let live: Vec<(String, String)> = l
            .tasks()
            .iter()
            .map(|t| (t.name.clone(), t.instruction.clone()))
            .collect();
        assert!(l.check(&live).is_ok());
        let mut wrong = live.clone();
        wrong.swap(0, 1);
        let err = l.check(&wrong).unwrap_err().to_string();
        assert!(err.contains("task 0 of the libero world"), "{err}");
        assert!(l
            .task(10)
            .unwrap_err()
            .to_string()
            .contains("valid tasks are 0..=9"));
    }
}
