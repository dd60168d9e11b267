//! Metrics of a run as CSV (the `csv` crate, with serde rows): one line per update
//! ([`UpdateRow`], `updates.csv`) and one per round ([`RoundRow`], `rounds.csv`), appended
//! as the run goes so that a crash keeps what was measured. The header is the row type's
//! field names, and the files are read back by name through the same types.

use std::{fs::File, marker::PhantomData, path::Path};

use serde::{de::DeserializeOwned, Deserialize, Serialize};

use crate::{
    error::{Error, Result},
    files::write_atomic,
};

/// One flow update (`updates.csv`).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct UpdateRow {
    /// Flow updates so far, this one included (the flows' version).
    pub update: u64,
    /// Flow-matching loss and its terminal and non-terminal parts.
    pub loss: f32,
    pub terminal: f32,
    pub non_terminal: f32,
    pub mean_log_inflow: f32,
    pub mean_log_outflow: f32,
    /// MSE of the inverse transition networks in the same update.
    pub inverse_loss: f32,
    /// Episodes in the replay data.
    pub episodes: usize,
    /// RMS error of the inverse networks' parents G_i(o_{t+1}, a) at uniform actions a (one
    /// per transition of the minibatch, before this update's step), against the true parent,
    /// where the trainer has the task's parent oracle (`Trainer::set_parent_oracle`: the point
    /// robots' twins offer one); NaN elsewhere. The loss queries G at uniform actions while G is
    /// trained only on the actions the policy took, so this is the error the inflows see.
    pub parent_rms: f32,
}

/// One round of the collect-train-deploy loop (`rounds.csv`).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct RoundRow {
    pub round: usize,
    /// Flow version deployed at the end of the round.
    pub version: u64,
    pub episodes_seen: usize,
    pub transitions_seen: usize,
    /// Mean return of the round's flow-sampled (collected) episodes.
    pub sample_return_mean: f64,
    /// Mean greedy test return after the round (NaN when not evaluated).
    pub greedy_return_mean: f64,
    pub distinct_trajectories: usize,
    pub updates: usize,
    /// The method's loss over the round's updates (flows: flow matching; a baseline: the TD
    /// loss of its critic or utilities + mixer), first, last and mean.
    pub loss_first: f32,
    pub loss_last: f32,
    pub loss_mean: f32,
    /// Flows: the inverse networks' MSE at the round's last update; a baseline: its actor loss
    /// there (0 for COVDN and COMIX).
    pub inverse_loss: f32,
    pub updates_per_s: f64,
    /// Wall seconds of the round's phases: collecting (until the bags are closed), reading
    /// the bags, training, writing and deploying the weights.
    pub collect_s: f64,
    pub read_s: f64,
    pub train_s: f64,
    pub deploy_s: f64,
    pub env_steps_per_s: f64,
    /// Environment steps collected so far with the exploring policies (the x axis of the
    /// paper's curves, the same for every method); test episodes are not counted. (Absent from
    /// files written before it existed: read as 0, and a resume rewrites the file with it.) The
    /// last column, so that readers by position keep theirs.
    #[serde(default)]
    pub env_steps: u64,
}

/// An append-only CSV file of rows of type `T`.
pub struct CsvLog<T> {
    writer: csv::Writer<File>,
    path: String,
    row: PhantomData<T>,
}

impl<T: Serialize> CsvLog<T> {
    /// Opens (appending) or creates `path`; a new file gets the header.
    pub fn open(path: &Path) -> Result<Self> {
        let io = |source| Error::Io { path: path.display().to_string(), source };
        let new = !path.exists() || std::fs::metadata(path).map_err(io)?.len() == 0;
        let file = std::fs::OpenOptions::new().create(true).append(true).open(path).map_err(io)?;
        let writer = csv::WriterBuilder::new().has_headers(new).from_writer(file);
        Ok(Self { writer, path: path.display().to_string(), row: PhantomData })
    }

    /// Appends one row and flushes it.
    pub fn row(&mut self, row: &T) -> Result<()> {
        let err = |e: csv::Error| Error::Csv { path: self.path.clone(), detail: e.to_string() };
        self.writer.serialize(row).map_err(err)?;
        self.writer.flush().map_err(|source| Error::Io { path: self.path.clone(), source })
    }
}

/// Every row of a CSV file written by [`CsvLog`]; a missing file has none.
pub fn read_rows<T: DeserializeOwned>(path: &Path) -> Result<Vec<T>> {
    if !path.exists() {
        return Ok(Vec::new());
    }
    let err = |e: csv::Error| Error::Csv { path: path.display().to_string(), detail: e.to_string() };
    let mut reader = csv::Reader::from_path(path).map_err(err)?;
    reader.deserialize().map(|r| r.map_err(err)).collect()
}

/// The last rows of `updates.csv`: the tuning examples' per-round summary of the loss's parts.
pub struct RecentUpdates(Vec<UpdateRow>);

impl RecentUpdates {
    /// The last `n` rows of `path` (fewer if it has fewer).
    pub fn read(path: &Path, n: usize) -> Result<Self> {
        let mut rows = read_rows::<UpdateRow>(path)?;
        Ok(Self(rows.split_off(rows.len().saturating_sub(n))))
    }

    /// The mean of one column over those rows (NaN if there are none).
    pub fn mean(&self, column: impl Fn(&UpdateRow) -> f32) -> f64 {
        self.0.iter().map(|r| f64::from(column(r))).sum::<f64>() / self.0.len() as f64
    }
}

/// Rewrites `path` (atomically) with only the rows that `keep` accepts; returns them.
/// A resumed run cuts what was measured after its checkpoint, so its curves go on without repeats.
pub fn truncate_rows<T: Serialize + DeserializeOwned>(path: &Path, keep: impl Fn(&T) -> bool) -> Result<Vec<T>> {
    if !path.exists() {
        return Ok(Vec::new());
    }
    let rows: Vec<T> = read_rows::<T>(path)?.into_iter().filter(|r| keep(r)).collect();
    let err = |e: String| Error::Csv { path: path.display().to_string(), detail: e };
    let mut w = csv::Writer::from_writer(Vec::new());
    for r in &rows {
        w.serialize(r).map_err(|e| err(e.to_string()))?;
    }
    let mut bytes = w.into_inner().map_err(|e| err(e.to_string()))?;
    if rows.is_empty() {
        // No row to take the header from: keep an empty file; the next row writes it.
        bytes.clear();
    }
    write_atomic(path, &bytes)?;
    Ok(rows)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
    struct Row {
        update: u64,
        loss: f32,
        note: f64,
    }

    #[test]
    fn rows_append_across_reopen_and_read_back_by_name() {
        let dir = std::env::temp_dir().join(format!("macfn-metrics-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let path = dir.join("rows.csv");
        std::fs::remove_file(&path).ok();
        let rows: Vec<Row> = (1..=4).map(|u| Row { update: u, loss: 1.0 / u as f32, note: if u == 2 { f64::NAN } else { 0.5 } }).collect();
        let mut log = CsvLog::open(&path).unwrap();
        log.row(&rows[0]).unwrap();
        log.row(&rows[1]).unwrap();
        drop(log);
        let mut log = CsvLog::open(&path).unwrap();
        log.row(&rows[2]).unwrap();
        log.row(&rows[3]).unwrap();
        let text = std::fs::read_to_string(&path).unwrap();
        assert_eq!(text.lines().next(), Some("update,loss,note"));
        assert_eq!(text.lines().count(), 5, "one header, four rows: {text}");
        let back: Vec<Row> = read_rows(&path).unwrap();
        assert_eq!(back.len(), 4);
        assert!(back[1].note.is_nan());
        assert_eq!((back[3].update, back[3].loss), (4, 0.25));

        let kept: Vec<Row> = truncate_rows(&path, |r: &Row| r.update <= 2).unwrap();
        assert_eq!(kept.iter().map(|r| r.update).collect::<Vec<_>>(), [1, 2]);
        let mut log = CsvLog::open(&path).unwrap();
        log.row(&rows[2]).unwrap();
        assert_eq!(read_rows::<Row>(&path).unwrap().iter().map(|r| r.update).collect::<Vec<_>>(), [1, 2, 3]);

        // Cut to nothing, the next row brings its header back.
        truncate_rows(&path, |_: &Row| false).unwrap();
        CsvLog::open(&path).unwrap().row(&rows[0]).unwrap();
        assert_eq!(read_rows::<Row>(&path).unwrap(), vec![rows[0].clone()]);

        // Another file's columns are refused with the file named.
        std::fs::write(&path, "a,b\n1,2\n").unwrap();
        let e = read_rows::<Row>(&path).unwrap_err().to_string();
        assert!(e.contains("rows.csv"), "{e}");
        // A row of the wrong width (a torn write, a hand edit) is refused, not padded, and a
        // resume's cut leaves the file as it was.
        let torn = "update,loss,note\n1,0.5,0.5\n2,0.25\n";
        std::fs::write(&path, torn).unwrap();
        let e = read_rows::<Row>(&path).unwrap_err().to_string();
        assert!(e.contains("rows.csv") && e.contains("field"), "{e}");
        assert!(truncate_rows(&path, |_: &Row| true).is_err());
        assert_eq!(std::fs::read_to_string(&path).unwrap(), torn);
        std::fs::remove_dir_all(&dir).ok();
    }

    #[test]
    fn recent_updates_average_only_the_last_rows() {
        let dir = std::env::temp_dir().join(format!("macfn-metrics-means-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let path = dir.join("updates.csv");
        std::fs::remove_file(&path).ok();
        let mut log = CsvLog::open(&path).unwrap();
        for u in 1..=4u64 {
            let x = u as f32;
            let row = UpdateRow {
                update: u,
                loss: x,
                terminal: 10.0 * x,
                non_terminal: 0.0,
                mean_log_inflow: 0.0,
                mean_log_outflow: 0.0,
                inverse_loss: 0.0,
                episodes: 1,
                parent_rms: f32::NAN,
            };
            log.row(&row).unwrap();
        }
        let recent = RecentUpdates::read(&path, 2).unwrap();
        assert_eq!(recent.mean(|r| r.loss), 3.5);
        assert_eq!(recent.mean(|r| r.terminal), 35.0);
        assert_eq!(RecentUpdates::read(&path, 10).unwrap().mean(|r| r.loss), 2.5, "fewer rows than asked: all of them");
        assert!(RecentUpdates::read(&dir.join("none.csv"), 2).unwrap().mean(|r| r.loss).is_nan());
        std::fs::remove_dir_all(&dir).ok();
    }
}
