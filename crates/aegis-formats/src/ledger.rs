//! The seed ledger (design §5.1): every frozen plan's main seeds, with the
//! world (and its version) whose scenes they drew, the policies' weight
//! hashes and the software that froze it.
//!
//! A confirmatory result is only confirmatory on seeds no earlier plan saw.
//! What a seed *is* is its scene: the `env(task, seed)` stream of one world
//! at one version. So `aegis prereg freeze` refuses a plan whose main cells
//! overlap cells that a different plan already froze on the same world and
//! world version, whatever the policies or the software (a changed policy or
//! changed arm code does not make a seed new), unless the reuse is accepted
//! with a reason; the reason is then frozen into the plan as a deviation, so
//! the analysis and the report carry it. The freeze appends one line per new
//! plan (JSON Lines) to the run's own ledger and to the user-level one.

use std::collections::BTreeMap;
use std::io::Write;
use std::path::{Path, PathBuf};

use serde::{Deserialize, Serialize};

use crate::error::{FormatError, Result};

/// One frozen plan.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct LedgerEntry {
    /// SHA-256 of the frozen `prereg.toml`.
    pub plan_sha256: String,
    /// SHA-256 of the plan without its accepted deviations: the plan's
    /// identity (the same settings, probe and thresholds freeze to the same one).
    pub plan_base_sha256: String,
    /// The run directory, as the freezing command named it.
    pub run: String,
    /// The world backend.
    pub world: String,
    /// The version of the world's scene generator (`aegis-world 0.1.0`, or
    /// the benchmark's init-state set); empty in entries written before it
    /// was recorded, which match any version.
    #[serde(default)]
    pub world_version: String,
    /// The software that froze the plan (`aegis 0.1.0 (commit …)`); empty in
    /// entries written before it was recorded.
    #[serde(default)]
    pub software: String,
    /// Weight hashes by role (`weak`, `strong`, `second_strong`).
    pub policies: BTreeMap<String, String>,
    /// Task indices of the main grid.
    pub tasks: Vec<usize>,
    /// Main seeds, `[start, end)`.
    pub main_seeds: [u64; 2],
    /// The reason a seed reuse was accepted, if one was.
    #[serde(default)]
    pub accepted_reuse: Option<String>,
    /// Seconds since the Unix epoch when the plan was frozen.
    pub frozen_at: u64,
}

impl LedgerEntry {
    /// Whether the two plans drew their scenes from the same world at the
    /// same version (an entry without a recorded version matches any).
    pub fn same_scenes(&self, other: &LedgerEntry) -> bool {
        self.world == other.world
            && (self.world_version.is_empty()
                || other.world_version.is_empty()
                || self.world_version == other.world_version)
    }

    /// The main cells `(task, seed)` the two plans share: the tasks in both
    /// and the overlap of the seed ranges (empty when they share none).
    pub fn overlap(&self, other: &LedgerEntry) -> Option<(Vec<usize>, [u64; 2])> {
        let tasks: Vec<usize> = self
            .tasks
            .iter()
            .copied()
            .filter(|t| other.tasks.contains(t))
            .collect();
        let lo = self.main_seeds[0].max(other.main_seeds[0]);
        let hi = self.main_seeds[1].min(other.main_seeds[1]);
        (!tasks.is_empty() && lo < hi).then_some((tasks, [lo, hi]))
    }
}

/// The ledger file.
#[derive(Clone, Debug)]
pub struct Ledger {
    path: PathBuf,
    entries: Vec<LedgerEntry>,
}

impl Ledger {
    /// Reads the ledger at `path` (absent: empty). A line that is not an
    /// entry is an error naming the file and the line.
    pub fn open(path: &Path) -> Result<Ledger> {
        if !path.is_file() {
            return Ok(Ledger {
                path: path.to_path_buf(),
                entries: Vec::new(),
            });
        }
        let text = std::fs::read_to_string(path).map_err(|e| FormatError::io(path, e))?;
        Ledger::parse(&text, path)
    }

    /// The ledger whose JSON Lines text is `text`, kept at `path` (errors name it).
    pub fn parse(text: &str, path: &Path) -> Result<Ledger> {
        let mut entries = Vec::new();
        for (i, line) in text.lines().enumerate() {
            if line.trim().is_empty() {
                continue;
            }
            let entry: LedgerEntry = serde_json::from_str(line).map_err(|e| {
                FormatError::corrupt(
                    path,
                    format!("line {}: not a seed-ledger entry: {e}", i + 1),
                )
            })?;
            entries.push(entry);
        }
        Ok(Ledger {
            path: path.to_path_buf(),
            entries,
        })
    }

    /// The ledger's file.
    pub fn path(&self) -> &Path {
        &self.path
    }

    /// Every entry, oldest first.
    pub fn entries(&self) -> &[LedgerEntry] {
        &self.entries
    }

    /// Whether a plan with this hash is already recorded.
    pub fn has_plan(&self, plan_sha256: &str) -> bool {
        self.entries.iter().any(|e| e.plan_sha256 == plan_sha256)
    }

    /// Entries of other plans on the same world's scenes whose main cells
    /// overlap `new`'s, with the shared cells. The policies and the software
    /// do not enter: the same scene is the same seed under any of them.
    pub fn conflicts<'a>(
        &'a self,
        new: &LedgerEntry,
    ) -> Vec<(&'a LedgerEntry, Vec<usize>, [u64; 2])> {
        self.entries
            .iter()
            .filter(|e| e.plan_base_sha256 != new.plan_base_sha256 && e.same_scenes(new))
            .filter_map(|e| e.overlap(new).map(|(t, s)| (e, t, s)))
            .collect()
    }

    /// Appends an entry as one line (and syncs it to disk).
    pub fn append(&mut self, entry: LedgerEntry) -> Result<()> {
        if let Some(dir) = self.path.parent().filter(|d| !d.as_os_str().is_empty()) {
            std::fs::create_dir_all(dir).map_err(|e| FormatError::io(dir, e))?;
        }
        let line = serde_json::to_string(&entry).expect("an entry serialises") + "\n";
        let mut f = std::fs::OpenOptions::new()
            .create(true)
            .append(true)
            .open(&self.path)
            .map_err(|e| FormatError::io(&self.path, e))?;
        f.write_all(line.as_bytes())
            .and_then(|_| f.sync_all())
            .map_err(|e| FormatError::io(&self.path, e))?;
        self.entries.push(entry);
        Ok(())
    }
}

/// Describes conflicts for an error message or a deviation.
pub fn describe(conflicts: &[(&LedgerEntry, Vec<usize>, [u64; 2])]) -> String {
    conflicts
        .iter()
        .map(|(e, tasks, [lo, hi])| {
            format!(
                "plan {} (run {}) froze seeds {lo}..{hi} on tasks {tasks:?}",
                &e.plan_sha256[..12.min(e.plan_sha256.len())],
                e.run
            )
        })
        .collect::<Vec<_>>()
        .join("; ")
}

#[cfg(test)]
mod tests {
    use super::*;

    fn entry(base: &str, seeds: [u64; 2], tasks: Vec<usize>) -> LedgerEntry {
        LedgerEntry {
            plan_sha256: format!("{base}-full"),
            plan_base_sha256: base.into(),
            run: "r".into(),
            world: "embedded".into(),
            world_version: "aegis-world 0.1.0".into(),
            software: "aegis 0.1.0".into(),
            policies: [("weak".to_string(), "w1".to_string())].into(),
            tasks,
            main_seeds: seeds,
            accepted_reuse: None,
            frozen_at: 0,
        }
    }

    #[test]
    fn overlapping_cells_of_another_plan_on_the_same_scenes_conflict() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("ledger.jsonl");
        let mut l = Ledger::open(&path).unwrap();
        l.append(entry("p1", [0, 70], vec![0, 1, 2])).unwrap();
        let l = Ledger::open(&path).unwrap();
        assert_eq!(l.entries().len(), 1);
        // The same plan again: no conflict.
        assert!(l.conflicts(&entry("p1", [0, 70], vec![0])).is_empty());
        // Another plan, overlapping seeds and a shared task.
        let c = l.conflicts(&entry("p2", [60, 130], vec![2, 3]));
        assert_eq!(c.len(), 1);
        assert_eq!((c[0].1.clone(), c[0].2), (vec![2], [60, 70]));
        assert!(describe(&c).contains("seeds 60..70"));
        // Disjoint seeds, disjoint tasks, another world or another version
        // of its scenes: none.
        assert!(l.conflicts(&entry("p2", [70, 140], vec![0])).is_empty());
        assert!(l.conflicts(&entry("p2", [0, 70], vec![5])).is_empty());
        let mut other = entry("p2", [0, 70], vec![0]);
        other.world = "libero".into();
        assert!(l.conflicts(&other).is_empty());
        other.world = "embedded".into();
        other.world_version = "aegis-world 0.2.0".into();
        assert!(l.conflicts(&other).is_empty());
        // Other weights (any role) or other software on the same scenes: a
        // reuse all the same.
        let mut other = entry("p2", [0, 70], vec![0]);
        other.policies.insert("weak".into(), "w2".into());
        other.policies.insert("second_strong".into(), "s9".into());
        other.software = "aegis 0.1.0 (commit 0123abcd)".into();
        assert_eq!(l.conflicts(&other).len(), 1);
        // An entry from before the version was recorded matches any version.
        let mut old = entry("p3", [0, 70], vec![0]);
        old.world_version.clear();
        assert!(old.same_scenes(&other));
    }

    #[test]
    fn a_corrupt_ledger_line_is_an_error_naming_the_line() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("ledger.jsonl");
        let good = serde_json::to_string(&entry("p1", [0, 1], vec![0])).unwrap();
        std::fs::write(&path, format!("{good}\n{{\"plan\n")).unwrap();
        let e = Ledger::open(&path).unwrap_err().to_string();
        assert!(e.contains("line 2") && e.contains("ledger.jsonl"), "{e}");
    }
}
