//! The cell table of design §10.1: one row per episode, validated.

use std::collections::BTreeMap;
use std::fmt;

use crate::error::{AnalysisError, Result};

/// The arms of the factorial (design §4).
#[derive(Clone, Copy, Debug, PartialEq, Eq, PartialOrd, Ord, Hash)]
pub enum Arm {
    /// Weak-only (floor).
    A,
    /// Targeted: the gate (the method).
    B,
    /// Budget-matched blind.
    C,
    /// Random trigger.
    D,
    /// Strong policy throughout (ceiling).
    AlwaysStrong,
    /// HELM-style rollback and replan.
    Helm,
    /// SAFE-style detect and halt.
    Safe,
    /// B with a second strong policy as the target.
    SecondStrong,
    /// B with the probe's information removed (another cell's score trace).
    Placebo,
}

impl Arm {
    /// Every arm, in report order.
    pub const ALL: [Arm; 9] = [
        Arm::A,
        Arm::B,
        Arm::C,
        Arm::D,
        Arm::AlwaysStrong,
        Arm::Helm,
        Arm::Safe,
        Arm::SecondStrong,
        Arm::Placebo,
    ];

    /// The name used in cell tables.
    pub fn as_str(self) -> &'static str {
        match self {
            Arm::A => "A",
            Arm::B => "B",
            Arm::C => "C",
            Arm::D => "D",
            Arm::AlwaysStrong => "always_strong",
            Arm::Helm => "helm",
            Arm::Safe => "safe",
            Arm::SecondStrong => "second_strong",
            Arm::Placebo => "placebo",
        }
    }

    /// What the arm does, in one sentence: the report's glossary and its
    /// tables read this, so they cannot disagree.
    pub fn describe(self) -> &'static str {
        match self {
            Arm::A => "the weak policy alone (weak-only): the floor.",
            Arm::B => {
                "AEGIS: the weak policy, with the probe-driven gate handing chunks to the strong policy."
            }
            Arm::C => {
                "blind control: the strong policy for the strong chunks B ran on the cell, on a \
                 schedule that ignores the probe; whether its budget matched B's is measured in \
                 the budget table."
            }
            Arm::D => {
                "random-trigger control: the gate's hold and cap, fired at random boundaries at \
                 B's fire rate; whether its budget matched B's is measured in the budget table."
            }
            Arm::AlwaysStrong => "the strong policy for the whole episode: the compute ceiling.",
            Arm::Helm => {
                "rollback and replan (HELM-style): the same gate, but a fire restores an earlier \
                 snapshot and the weak policy replans from it; no strong steps."
            }
            Arm::Safe => {
                "detect and halt (SAFE-style): the same gate, but a fire halts the episode."
            }
            Arm::SecondStrong => {
                "the same gate, handing chunks to a second strong policy of another family."
            }
            Arm::Placebo => {
                "placebo gate: B's gate, thresholds, hold and cap, fed the probe scores of another \
                 cell's weak-only episode, so it fires at about B's rate but knows nothing of this \
                 episode; if it beats C or D, the controls are unfair (K0)."
            }
        }
    }

    /// Parses a cell-table name; the error lists the valid ones.
    pub fn parse(name: &str) -> Result<Arm> {
        Arm::ALL
            .into_iter()
            .find(|a| a.as_str() == name)
            .ok_or_else(|| AnalysisError::InvalidInput {
                statistic: "cell table",
                reason: format!(
                    "unknown arm {name:?} (valid: {})",
                    Arm::ALL.map(Arm::as_str).join(", ")
                ),
            })
    }
}

impl fmt::Display for Arm {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.as_str())
    }
}

/// Difficulty strata: terciles of weak-only base success per task.
#[derive(Clone, Copy, Debug, PartialEq, Eq, PartialOrd, Ord, Hash)]
pub enum Stratum {
    /// Top tercile of weak-only success.
    Easy,
    /// Middle tercile.
    Medium,
    /// Bottom tercile.
    Hard,
}

impl Stratum {
    /// All strata in report order.
    pub const ALL: [Stratum; 3] = [Stratum::Easy, Stratum::Medium, Stratum::Hard];

    /// `easy`, `medium` or `hard`.
    pub fn as_str(self) -> &'static str {
        match self {
            Stratum::Easy => "easy",
            Stratum::Medium => "medium",
            Stratum::Hard => "hard",
        }
    }

    /// The stratum of the task ranked `rank` of `n` by weak-only success,
    /// highest first: tercile `⌊3·rank/n⌋`, so ten tasks split 4/3/3. The
    /// pilot's frozen strata and the analysis's fallback both use this rule.
    pub fn tercile(rank: usize, n: usize) -> Stratum {
        Stratum::ALL[(3 * rank / n.max(1)).min(2)]
    }

    /// Parses a stratum name.
    pub fn parse(name: &str) -> Result<Stratum> {
        Stratum::ALL
            .into_iter()
            .find(|s| s.as_str() == name)
            .ok_or_else(|| AnalysisError::InvalidInput {
                statistic: "cell table",
                reason: format!("unknown stratum {name:?} (valid: easy, medium, hard)"),
            })
    }
}

/// One episode row of the cell table.
#[derive(Clone, Debug, PartialEq)]
pub struct Cell {
    /// Task name.
    pub task: String,
    /// Seed.
    pub seed: i64,
    /// Arm.
    pub arm: Arm,
    /// Replicate draw of this (task, seed, arm); 0 by default.
    pub draw: u32,
    /// Whether the episode succeeded.
    pub success: bool,
    /// Executed steps.
    pub steps: Option<u64>,
    /// Horizon `T`.
    pub horizon: Option<u64>,
    /// Steps executed by the strong policy.
    pub strong_steps: Option<u64>,
    /// Weak → strong switches.
    pub fires: Option<u64>,
    /// Strong steps the arm's plan scheduled (C's and D's schedules drawn
    /// from B; B's own gate for B), when the table records it.
    pub planned_strong_steps: Option<u64>,
    /// Planned strong steps not run because the episode ended in success first.
    pub unspent_success: Option<u64>,
    /// Planned strong steps not run because the episode ended in a terminal
    /// failure first.
    pub unspent_failure: Option<u64>,
    /// Planned strong steps not run because the horizon `T` cut them.
    pub unspent_horizon: Option<u64>,
    /// Halted (SAFE-style or a fault).
    pub halted: bool,
    /// Difficulty stratum, if the table records it.
    pub stratum: Option<Stratum>,
    /// Host that ran it.
    pub host: Option<String>,
    /// Compute units spent.
    pub compute: Option<f64>,
    /// The gate's α for this episode, when the table carries an α sweep.
    pub alpha: Option<f64>,
    /// Where the row came from (for error messages), e.g. `cells.csv: line 12`.
    pub origin: String,
}

/// The sort key of a row: pairing unit, arm, draw.
fn key(c: &Cell) -> (&str, i64, Arm, u32) {
    (c.task.as_str(), c.seed, c.arm, c.draw)
}

/// The (task, seed) a cell belongs to: the unit of pairing.
pub type CellKey = (String, i64);

/// A validated cell table, indexed by pairing unit, arm and draw.
#[derive(Clone, Debug)]
pub struct CellTable {
    /// `(task, seed) → arm → draw → cell`. Cells are boxed: a map node has
    /// room for eleven values, so unboxed cells made every one- or two-draw
    /// map allocate room for eleven whole cells. Boxing them (with the sorted
    /// build) took `aegis analyze`'s peak memory on the paper-size bench input
    /// from 32 MB to 23 MB.
    pub by_key: BTreeMap<CellKey, BTreeMap<Arm, BTreeMap<u32, Box<Cell>>>>,
    /// Rows read.
    pub rows: usize,
}

impl CellTable {
    /// Indexes the rows; a duplicate `(task, seed, arm, draw)` is an error naming both rows.
    pub fn new(mut cells: Vec<Cell>) -> Result<CellTable> {
        let rows = cells.len();
        // Sorting once and filling the maps in key order is several times
        // faster than inserting rows in file order into nested maps. The sort
        // is stable, so equal keys keep their file order: the first of two
        // duplicates is the earlier row.
        let mut order: Vec<usize> = (0..rows).collect();
        order.sort_by(|&a, &b| key(&cells[a]).cmp(&key(&cells[b])));
        // Of all duplicate pairs, report the one whose later row comes first
        // in the file, as reading the file row by row would.
        let duplicate = order
            .windows(2)
            .filter(|w| key(&cells[w[0]]) == key(&cells[w[1]]))
            .min_by_key(|w| w[1]);
        if let Some(w) = duplicate {
            let (previous, cell) = (&cells[w[0]], &cells[w[1]]);
            // A blank `alpha` counts at the headline level: a row that names
            // the headline α explicitly then collides with it.
            let hint = match (previous.alpha, cell.alpha) {
                (None, Some(a)) | (Some(a), None) => format!(
                    "; one row has a blank alpha and the other alpha {a}, and both count at the \
                     headline α {a}: pass the headline level the blank rows were run at \
                     (--alpha), or fill the alpha column"
                ),
                _ => String::new(),
            };
            return Err(AnalysisError::InvalidInput {
                statistic: "cell table",
                reason: format!(
                    "{}: duplicate row for task {:?}, seed {}, arm {}, draw {} (first at {}){hint}",
                    cell.origin, cell.task, cell.seed, cell.arm, cell.draw, previous.origin
                ),
            });
        }
        // Move the cells out in key order.
        let mut slots: Vec<Option<Cell>> = cells.drain(..).map(Some).collect();
        let mut sorted = order
            .iter()
            .map(|&i| slots[i].take().expect("each row is taken once"))
            .peekable();
        let mut by_key: BTreeMap<CellKey, BTreeMap<Arm, BTreeMap<u32, Box<Cell>>>> =
            BTreeMap::new();
        while let Some(first) = sorted.next() {
            let (task, seed) = (first.task.clone(), first.seed);
            let mut arms: BTreeMap<Arm, BTreeMap<u32, Box<Cell>>> = BTreeMap::new();
            let mut pending = Some(first);
            while let Some(cell) = pending
                .take()
                .or_else(|| sorted.next_if(|c| c.task == task && c.seed == seed))
            {
                arms.entry(cell.arm)
                    .or_default()
                    .insert(cell.draw, Box::new(cell));
            }
            by_key.insert((task, seed), arms);
        }
        Ok(CellTable { by_key, rows })
    }

    /// Arms present anywhere in the table.
    pub fn arms(&self) -> Vec<Arm> {
        let mut arms: Vec<Arm> = self
            .by_key
            .values()
            .flat_map(|m| m.keys().copied())
            .collect();
        arms.sort();
        arms.dedup();
        arms
    }

    /// Whether any (task, seed, arm) carries more than one draw.
    pub fn has_replicates(&self) -> bool {
        self.by_key
            .values()
            .flat_map(|m| m.values())
            .any(|d| d.len() > 1)
    }
}
