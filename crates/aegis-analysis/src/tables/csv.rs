//! Reading the documented CSV tables with errors that name file, line and value.

use std::collections::HashMap;
use std::io::Read;
use std::path::{Path, PathBuf};

use crate::error::{AnalysisError, Result};

/// A table error: the message already names the file (and line, column, value).
fn input(message: String) -> AnalysisError {
    AnalysisError::Input(message)
}

/// Where a table comes from: a file, or bytes already in memory that errors
/// name as a file.
#[derive(Clone, Copy, Debug)]
pub enum Source<'a> {
    /// A file on disk.
    File(&'a Path),
    /// Bytes in memory; `name` stands for the file in errors.
    Bytes {
        /// The name errors give.
        name: &'a Path,
        /// The table's bytes.
        bytes: &'a [u8],
    },
}

impl<'a> Source<'a> {
    /// The path errors name.
    pub fn path(&self) -> &'a Path {
        match *self {
            Source::File(p) => p,
            Source::Bytes { name, .. } => name,
        }
    }

    /// The source's size in bytes, when known without reading it.
    pub fn len_hint(&self) -> usize {
        match *self {
            Source::File(p) => std::fs::metadata(p).map_or(0, |m| m.len() as usize),
            Source::Bytes { bytes, .. } => bytes.len(),
        }
    }

    fn reader(&self) -> Result<Box<dyn Read + 'a>> {
        match *self {
            Source::File(path) => {
                Ok(Box::new(std::fs::File::open(path).map_err(|e| {
                    input(format!("{}: cannot open: {e}", path.display()))
                })?))
            }
            Source::Bytes { bytes, .. } => Ok(Box::new(bytes)),
        }
    }
}

impl<'a> From<&'a Path> for Source<'a> {
    fn from(path: &'a Path) -> Source<'a> {
        Source::File(path)
    }
}

impl<'a> From<&'a PathBuf> for Source<'a> {
    fn from(path: &'a PathBuf) -> Source<'a> {
        Source::File(path)
    }
}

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
    /// Reads a table; every row must have as many fields as the header.
    pub fn read<'a>(source: impl Into<Source<'a>>) -> Result<CsvTable> {
        let source = source.into();
        let path = source.path();
        let (mut table, mut reader) = CsvTable::open(source)?;
        for record in reader.records() {
            let record = record.map_err(|e| record_error(path, &e))?;
            let line = record.position().map_or(0, |p| p.line());
            table.rows.push((line, record));
        }
        Ok(table)
    }

    /// Streams a table row by row without keeping the rows: `columns` resolves
    /// the column indices from the header, then `each` sees every row. For
    /// tables too large to hold as strings.
    pub fn stream<'a, C>(
        source: impl Into<Source<'a>>,
        columns: impl FnOnce(&CsvTable) -> Result<C>,
        mut each: impl FnMut(&C, Row<'_>) -> Result<()>,
    ) -> Result<()> {
        let source = source.into();
        let path = source.path();
        let (table, mut reader) = CsvTable::open(source)?;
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
    fn open<'a>(source: Source<'a>) -> Result<(CsvTable, csv::Reader<Box<dyn Read + 'a>>)> {
        let path = source.path();
        let file = source.reader()?;
        // Fields are trimmed when read (`Row::text`): trimming every field of
        // every record in the parser costs more than the rest of the parse.
        // The csv reader buffers its input itself.
        let mut reader = csv::ReaderBuilder::new().from_reader(file);
        let header: Vec<String> = reader
            .headers()
            .map_err(|e| input(format!("{}: cannot read the header: {e}", path.display())))?
            .iter()
            .map(|h| h.trim().to_string())
            .collect();
        if header.iter().all(String::is_empty) {
            return Err(input(format!(
                "{}: empty file (expected a header row)",
                path.display()
            )));
        }
        let mut columns = HashMap::new();
        for (i, name) in header.iter().enumerate() {
            if columns.insert(name.clone(), i).is_some() {
                return Err(input(format!(
                    "{}: line 1: column {name:?} appears twice",
                    path.display()
                )));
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

    /// Whether the table has no data rows.
    pub fn is_empty(&self) -> bool {
        self.rows.is_empty()
    }

    /// The index of a required column, or an error listing the header.
    pub fn require(&self, name: &str) -> Result<usize> {
        self.columns.get(name).copied().ok_or_else(|| {
            input(format!(
                "{}: line 1: missing column {name:?} (the header has: {})",
                self.path.display(),
                self.header.join(", ")
            ))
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

fn record_error(path: &Path, e: &csv::Error) -> AnalysisError {
    match e.position() {
        Some(p) => input(format!(
            "{}: line {}: {}",
            path.display(),
            p.line(),
            csv_reason(e)
        )),
        None => input(format!("{}: {e}", path.display())),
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
    pub fn error(&self, column: usize, problem: &str) -> AnalysisError {
        input(format!(
            "{}: line {}: column {:?} = {:?}: {problem}",
            self.table.path.display(),
            self.line,
            self.name(column),
            self.text(column)
        ))
    }

    /// A float (`nan`, `inf`, `-inf` are accepted here; callers decide what they mean).
    pub fn float(&self, column: usize) -> Result<f64> {
        let text = self.text(column);
        if let Some(v) = plain_decimal(text.as_bytes()) {
            return Ok(v);
        }
        text.parse::<f64>()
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

/// Powers of ten exactly representable as `f64`.
const POW10: [f64; 23] = [
    1e0, 1e1, 1e2, 1e3, 1e4, 1e5, 1e6, 1e7, 1e8, 1e9, 1e10, 1e11, 1e12, 1e13, 1e14, 1e15, 1e16,
    1e17, 1e18, 1e19, 1e20, 1e21, 1e22,
];

/// The value of a plain decimal (`[+-]digits[.digits]`, no exponent) whose
/// digits form an integer `m ≤ 2⁵³` with at most 22 after the point, else
/// `None`. Then `m` and `10^k` are exact and one IEEE division rounds
/// correctly (Clinger's fast path), so the result is the one `str::parse`
/// gives, bit for bit, at a fraction of its cost: the step-score table
/// holds 300,000 such numbers. Anything else goes to `str::parse`.
fn plain_decimal(text: &[u8]) -> Option<f64> {
    let (negative, digits) = match text.first() {
        Some(b'-') => (true, &text[1..]),
        Some(b'+') => (false, &text[1..]),
        _ => (false, text),
    };
    let (mut m, mut count, mut after_point, mut point) = (0u64, 0usize, 0usize, false);
    for &c in digits {
        match c {
            b'0'..=b'9' => {
                if count == 19 {
                    return None;
                }
                m = m * 10 + u64::from(c - b'0');
                count += 1;
                after_point += usize::from(point);
            }
            b'.' if !point => point = true,
            _ => return None,
        }
    }
    if count == 0 || m > 1 << 53 || after_point >= POW10.len() {
        return None;
    }
    let v = m as f64 / POW10[after_point];
    Some(if negative { -v } else { v })
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The fast path agrees with `str::parse` bit for bit wherever it answers,
    /// and declines what it cannot do exactly.
    #[test]
    fn plain_decimals_parse_exactly_as_std() {
        let fixed = [
            "0",
            "-0",
            "+0",
            "0.0",
            "-0.0",
            "5.",
            ".5",
            "-.5",
            "0.000000",
            "0.16864",
            "1.000000",
            "123456.789",
            "9007199254740992",
            "0.1",
            "0.2",
            "0.3",
            "2.675",
            "1e5",
            "inf",
            "nan",
            ".",
            "-",
            "",
            "1.2.3",
            "12a",
            "9007199254740993",
            "0.00000000000000000000001",
            "12345678901234567890",
            "1234567890123456789",
        ];
        for t in fixed {
            check(t);
        }
        for t in ["0.16864", "-0.5", "280", "0.000000"] {
            assert!(
                plain_decimal(t.as_bytes()).is_some(),
                "{t:?} takes the fast path"
            );
        }
        // Random decimals of up to 19 digits with the point anywhere.
        let mut x = 0x9E37_79B9_7F4A_7C15u64;
        for _ in 0..200_000 {
            x ^= x << 13;
            x ^= x >> 7;
            x ^= x << 17;
            let digits = 1 + (x % 19) as usize;
            let mut t: String = (0..digits)
                .map(|k| char::from(b'0' + ((x >> (k * 3 % 61)) % 10) as u8))
                .collect();
            let point = (x >> 40) as usize % (digits + 1);
            t.insert(point, '.');
            if x & (1 << 63) != 0 {
                t.insert(0, '-');
            }
            check(&t);
        }
    }

    fn check(t: &str) {
        match (plain_decimal(t.as_bytes()), t.parse::<f64>()) {
            (Some(fast), Ok(std)) => assert_eq!(fast.to_bits(), std.to_bits(), "{t:?}"),
            (Some(fast), Err(_)) => panic!("{t:?}: fast path gave {fast}, std rejects it"),
            (None, _) => {}
        }
    }
}
