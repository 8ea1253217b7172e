//! The step-score table: its owned and borrowed row types and the
//! column-wise [`ScoreTable`] with interned names.

use std::collections::HashMap;
use std::sync::Arc;

/// One row of the step-score table (design §10.2), owned. Tables are held
/// by column in a [`ScoreTable`]; this is the row type for building one.
#[derive(Clone, Debug, PartialEq)]
pub struct StepScore {
    /// Task.
    pub task: Arc<str>,
    /// Episode id within the task.
    pub episode: Arc<str>,
    /// 1 = the episode failed.
    pub label: bool,
    /// `t/T ∈ [0, 1]`.
    pub fraction: f64,
    /// The signal's value at this boundary (finite).
    pub score: f64,
    /// Which signal (`probe`, `chunk_delta`, …).
    pub signal: Arc<str>,
    /// The row's line in its file, for messages (the caller names the file).
    pub line: u64,
}

/// One row of the step-score table, borrowed from the reader's buffer.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct ScoreRow<'a> {
    /// Task.
    pub task: &'a str,
    /// Episode id within the task.
    pub episode: &'a str,
    /// 1 = the episode failed.
    pub label: bool,
    /// `t/T ∈ [0, 1]`.
    pub fraction: f64,
    /// The signal's value at this boundary (finite).
    pub score: f64,
    /// Which signal.
    pub signal: &'a str,
    /// The row's line in its file, for messages.
    pub line: u64,
}

/// The step-score table by column. A table repeats each task, episode and
/// signal name on thousands of rows, so names are stored once and rows hold
/// their indices; consecutive rows usually share all three names, so a name
/// equal to one of the column's two most recent names skips the lookup.
#[derive(Clone, Debug, Default)]
pub struct ScoreTable {
    pub(super) names: Vec<Box<str>>,
    index: HashMap<Box<str>, u32>,
    recent: [[u32; 2]; 3],
    pub(super) task: Vec<u32>,
    pub(super) episode: Vec<u32>,
    pub(super) signal: Vec<u32>,
    pub(super) label: Vec<bool>,
    pub(super) fraction: Vec<f64>,
    pub(super) score: Vec<f64>,
    pub(super) line: Vec<u64>,
}

impl ScoreTable {
    /// An empty table.
    pub fn new() -> ScoreTable {
        ScoreTable::default()
    }

    /// An empty table with room for `rows` rows.
    pub fn with_capacity(rows: usize) -> ScoreTable {
        ScoreTable {
            task: Vec::with_capacity(rows),
            episode: Vec::with_capacity(rows),
            signal: Vec::with_capacity(rows),
            label: Vec::with_capacity(rows),
            fraction: Vec::with_capacity(rows),
            score: Vec::with_capacity(rows),
            line: Vec::with_capacity(rows),
            ..ScoreTable::default()
        }
    }

    /// Number of rows.
    pub fn len(&self) -> usize {
        self.label.len()
    }

    /// Whether the table has no rows.
    pub fn is_empty(&self) -> bool {
        self.label.is_empty()
    }

    fn name_id(&mut self, column: usize, text: &str) -> u32 {
        // The two most recent names of this column: rows of one episode repeat
        // its task and episode, and signals often alternate row by row.
        let [recent, before] = self.recent[column];
        for id in [recent, before] {
            if self.names.get(id as usize).is_some_and(|n| &**n == text) {
                if id == before {
                    self.recent[column] = [before, recent];
                }
                return id;
            }
        }
        let id = match self.index.get(text) {
            Some(&id) => id,
            None => {
                let id = self.names.len() as u32;
                self.names.push(text.into());
                self.index.insert(text.into(), id);
                id
            }
        };
        self.recent[column] = [id, recent];
        id
    }

    /// Appends a row.
    pub fn push(&mut self, row: ScoreRow<'_>) {
        let task = self.name_id(0, row.task);
        let episode = self.name_id(1, row.episode);
        let signal = self.name_id(2, row.signal);
        self.task.push(task);
        self.episode.push(episode);
        self.signal.push(signal);
        self.label.push(row.label);
        self.fraction.push(row.fraction);
        self.score.push(row.score);
        self.line.push(row.line);
    }
}

impl<'a> FromIterator<&'a StepScore> for ScoreTable {
    fn from_iter<I: IntoIterator<Item = &'a StepScore>>(rows: I) -> ScoreTable {
        let mut table = ScoreTable::new();
        for r in rows {
            table.push(ScoreRow {
                task: &r.task,
                episode: &r.episode,
                label: r.label,
                fraction: r.fraction,
                score: r.score,
                signal: &r.signal,
                line: r.line,
            });
        }
        table
    }
}
