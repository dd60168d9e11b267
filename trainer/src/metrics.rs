//! Metrics of a run as CSV, one line per update and one per round, appended as
//! the run goes so that a crash keeps what was measured.

use std::{fs::File, io::Write, path::Path};

use crate::{Error, Result};

/// An append-only CSV file with a fixed header.
pub struct CsvLog {
    file: File,
    path: String,
    columns: usize,
}

impl CsvLog {
    /// Opens (appending) or creates `path`; writes `header` if the file is new.
    pub fn open(path: &Path, header: &[&str]) -> Result<Self> {
        let io = |source| Error::Io { path: path.display().to_string(), source };
        let new = !path.exists();
        let mut file = std::fs::OpenOptions::new().create(true).append(true).open(path).map_err(io)?;
        if new {
            writeln!(file, "{}", header.join(",")).map_err(io)?;
        }
        Ok(Self { file, path: path.display().to_string(), columns: header.len() })
    }

    /// Appends one row (numbers formatted with full precision).
    pub fn row(&mut self, values: &[f64]) -> Result<()> {
        debug_assert_eq!(values.len(), self.columns);
        let line: Vec<String> = values.iter().map(|v| format!("{v}")).collect();
        writeln!(self.file, "{}", line.join(",")).map_err(|source| Error::Io { path: self.path.clone(), source })
    }
}
