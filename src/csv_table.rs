//! Reading the documented CSV tables with errors that name file, line and value.

use std::collections::HashMap;
use std::path::{Path, PathBuf};

use anyhow::{bail, Context, Result};

/// A CSV file read whole, with its header mapped to column indices.
pub struct CsvTable {
    path: PathBuf,
    /// `path` as displayed, computed once: every row's origin starts with it.
    shown: String,
    columns: HashMap<String, usize>,
    header: Vec<String>,
    rows: Vec<(u64, csv::StringRecord)>,
}

impl CsvTable {
    /// Reads `path`; every row must have as many fields as the header.
    pub fn read(path: &Path) -> Result<CsvTable> {
        let (mut table, mut reader) = CsvTable::open(path)?;
        for record in reader.records() {
            let record = record.map_err(|e| record_error(path, &e))?;
            let line = record.position().map_or(0, |p| p.line());
            table.rows.push((line, record));
        }
        Ok(table)
    }

    /// Streams `path` row by row without keeping the rows: `columns` resolves
    /// the column indices from the header, then `each` sees every row. For
    /// tables too large to hold as strings.
    pub fn stream<C>(
        path: &Path,
        columns: impl FnOnce(&CsvTable) -> Result<C>,
        mut each: impl FnMut(&C, Row<'_>) -> Result<()>,
    ) -> Result<()> {
        let (table, mut reader) = CsvTable::open(path)?;
        let cols = columns(&table)?;
        let mut record = csv::StringRecord::new();
        while reader
            .read_record(&mut record)
            .map_err(|e| record_error(path, &e))?
        {
            let line = record.position().map_or(0, |p| p.line());
            each(
                &cols,
                Row {
                    table: &table,
                    line,
                    record: &record,
                },
            )?;
        }
        Ok(())
    }

    /// The header, with an open reader positioned at the first data row.
    fn open(path: &Path) -> Result<(CsvTable, csv::Reader<std::fs::File>)> {
        let file = std::fs::File::open(path)
            .with_context(|| format!("{}: cannot open", path.display()))?;
        // Fields are trimmed when read (`Row::text`): trimming every field of
        // every record in the parser costs more than the rest of the parse.
        // The csv reader buffers its input itself.
        let mut reader = csv::ReaderBuilder::new().from_reader(file);
        let header: Vec<String> = reader
            .headers()
            .with_context(|| format!("{}: cannot read the header", path.display()))?
            .iter()
            .map(|h| h.trim().to_string())
            .collect();
        if header.iter().all(String::is_empty) {
            bail!("{}: empty file (expected a header row)", path.display());
        }
        let mut columns = HashMap::new();
        for (i, name) in header.iter().enumerate() {
            if columns.insert(name.clone(), i).is_some() {
                bail!("{}: line 1: column {name:?} appears twice", path.display());
            }
        }
        let table = CsvTable {
            path: path.to_path_buf(),
            shown: path.display().to_string(),
            columns,
            header,
            rows: Vec::new(),
        };
        Ok((table, reader))
    }

    /// Number of data rows.
    pub fn len(&self) -> usize {
        self.rows.len()
    }

    /// The index of a required column, or an error listing the header.
    pub fn require(&self, name: &str) -> Result<usize> {
        self.columns.get(name).copied().ok_or_else(|| {
            anyhow::anyhow!(
                "{}: line 1: missing column {name:?} (the header has: {})",
                self.path.display(),
                self.header.join(", ")
            )
        })
    }

    /// The index of an optional column.
    pub fn optional(&self, name: &str) -> Option<usize> {
        self.columns.get(name).copied()
    }

    /// The rows with their 1-based line numbers.
    pub fn rows(&self) -> impl Iterator<Item = Row<'_>> {
        self.rows.iter().map(move |(line, record)| Row {
            table: self,
            line: *line,
            record,
        })
    }
}

fn record_error(path: &Path, e: &csv::Error) -> anyhow::Error {
    match e.position() {
        Some(p) => anyhow::anyhow!("{}: line {}: {}", path.display(), p.line(), csv_reason(e)),
        None => anyhow::anyhow!("{}: {e}", path.display()),
    }
}

fn csv_reason(e: &csv::Error) -> String {
    match e.kind() {
        csv::ErrorKind::UnequalLengths {
            expected_len, len, ..
        } => {
            format!("{len} fields, but the header has {expected_len}")
        }
        csv::ErrorKind::Utf8 { .. } => "not valid UTF-8".into(),
        _ => e.to_string(),
    }
}

/// One data row.
pub struct Row<'a> {
    table: &'a CsvTable,
    /// The 1-based line number in the file.
    pub line: u64,
    record: &'a csv::StringRecord,
}

impl Row<'_> {
    /// The raw text of a column.
    pub fn text(&self, column: usize) -> &str {
        let field = self.record.get(column).unwrap_or("");
        // Most fields have nothing to trim: an ASCII non-space at both ends
        // settles it without the general Unicode scan.
        match (field.as_bytes().first(), field.as_bytes().last()) {
            (Some(a), Some(b)) if a.is_ascii_graphic() && b.is_ascii_graphic() => field,
            _ => field.trim(),
        }
    }

    fn name(&self, column: usize) -> &str {
        &self.table.header[column]
    }

    /// An error about this row's `column`, naming file, line, column and value.
    pub fn error(&self, column: usize, problem: &str) -> anyhow::Error {
        anyhow::anyhow!(
            "{}: line {}: column {:?} = {:?}: {problem}",
            self.table.path.display(),
            self.line,
            self.name(column),
            self.text(column)
        )
    }

    /// A float (`nan`, `inf`, `-inf` are accepted here; callers decide what they mean).
    pub fn float(&self, column: usize) -> Result<f64> {
        self.text(column)
            .parse::<f64>()
            .map_err(|_| self.error(column, "not a number"))
    }

    /// A signed integer.
    pub fn integer(&self, column: usize) -> Result<i64> {
        self.text(column)
            .parse::<i64>()
            .map_err(|_| self.error(column, "not an integer"))
    }

    /// `0` or `1`.
    pub fn flag(&self, column: usize) -> Result<bool> {
        match self.text(column) {
            "0" => Ok(false),
            "1" => Ok(true),
            _ => Err(self.error(column, "expected 0 or 1")),
        }
    }

    /// The file and line, as `path: line N` (the form every error uses).
    pub fn origin(&self) -> String {
        use std::fmt::Write;
        let mut origin = String::with_capacity(self.table.shown.len() + 12);
        origin.push_str(&self.table.shown);
        let _ = write!(origin, ": line {}", self.line);
        origin
    }

    /// A non-negative integer.
    pub fn count(&self, column: usize) -> Result<usize> {
        self.text(column)
            .parse::<usize>()
            .map_err(|_| self.error(column, "not a non-negative integer"))
    }
}
