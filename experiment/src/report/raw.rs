//! The raw CSV of every run's rounds, and the status words of the run list.

use std::{collections::BTreeMap, path::Path};

use super::load::{RunData, Status};
use crate::{io_err, Error, Result};

/// Every run's `rounds.csv` rows in one CSV, each row led by the run's id, task, agents,
/// method, seed and status; the columns are the union of the files' headers (a run whose
/// file lacks one leaves it empty).
pub(super) fn raw_csv(path: &Path, data: &[RunData]) -> Result<usize> {
    let mut header: Vec<String> = Vec::new();
    let mut tables: Vec<(&RunData, Vec<BTreeMap<String, String>>)> = Vec::new();
    for d in data {
        let file = d.dir.join("rounds.csv");
        if !file.exists() || matches!(d.status, Status::Missing | Status::Broken(_)) {
            continue;
        }
        let parse = |e: csv::Error| Error::Parse { path: file.display().to_string(), detail: e.to_string() };
        let mut reader = csv::Reader::from_path(&file).map_err(parse)?;
        let h: Vec<String> = reader.headers().map_err(parse)?.iter().map(str::to_owned).collect();
        for name in &h {
            if !header.contains(name) {
                header.push(name.clone());
            }
        }
        let mut rows = Vec::new();
        for rec in reader.records() {
            let rec = rec.map_err(parse)?;
            rows.push(h.iter().cloned().zip(rec.iter().map(str::to_owned)).collect());
        }
        tables.push((d, rows));
    }
    let io = |e: csv::Error| Error::Parse { path: path.display().to_string(), detail: e.to_string() };
    let mut w = csv::Writer::from_path(path).map_err(io)?;
    let lead = ["run", "task", "agents", "method", "seed", "status"];
    w.write_record(lead.iter().map(|s| s.to_string()).chain(header.iter().cloned())).map_err(io)?;
    let mut n = 0;
    for (d, rows) in &tables {
        let status = status_word(&d.status);
        for row in rows {
            let lead = [d.spec.id.clone(), d.spec.task.clone(), d.spec.agents.to_string(), d.spec.method.clone(), d.spec.seed.to_string(), status.clone()];
            w.write_record(lead.into_iter().chain(header.iter().map(|h| row.get(h).cloned().unwrap_or_default()))).map_err(io)?;
            n += 1;
        }
    }
    w.flush().map_err(io_err(path))?;
    Ok(n)
}

pub(super) fn status_word(s: &Status) -> String {
    match s {
        Status::Finished => "finished".into(),
        Status::Partial { rounds_done } => format!("partial ({rounds_done} rounds)"),
        Status::Missing => "missing".into(),
        Status::Broken(why) => format!("unusable: {why}"),
    }
}
