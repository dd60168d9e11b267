//! Reading the runs of a grid: from their run directories, or from the copy of their small
//! files a report keeps ([`ARCHIVED`]), and keeping that copy.

use std::path::{Path, PathBuf};

use serde::Deserialize;

use crate::{
    grid::RunSpec,
    io_err,
    runner::{attempts, classify, locate, RunState, RunSummary, ATTEMPTS_FILE, SPEC_FILE, TRAINER_STATE},
    Result,
};

/// The fields of a `rounds.csv` row (`macfn_trainer::metrics::RoundRow`) the report reads.
/// `env_steps` (every environment step the run collected) is newer than the rest: where a
/// file lacks it, `transitions_seen` (the steps of the collected training episodes) is used.
#[derive(Clone, Debug, PartialEq, Deserialize)]
pub struct RoundView {
    pub round: usize,
    pub transitions_seen: usize,
    #[serde(default)]
    pub env_steps: Option<usize>,
    pub greedy_return_mean: f64,
    pub distinct_trajectories: usize,
    pub updates: usize,
    pub updates_per_s: f64,
}

impl RoundView {
    pub fn steps(&self) -> usize {
        self.env_steps.unwrap_or(self.transitions_seen)
    }
}

/// What the report found of one run.
#[derive(Clone, Debug, PartialEq)]
pub enum Status {
    Finished,
    Partial {
        rounds_done: usize,
    },
    Missing,
    /// The directory cannot be used (another spec, unreadable files): the reason.
    Broken(String),
}

/// One run as read.
#[derive(Clone, Debug)]
pub struct RunData {
    pub spec: RunSpec,
    pub status: Status,
    pub summary: Option<RunSummary>,
    pub rows: Vec<RoundView>,
    /// Wall seconds of all its attempts (`experiment_attempts.json`).
    pub wall_s: f64,
    /// The code versions its attempts ran ([`crate::runner::Attempt::version`]), each once.
    pub versions: Vec<String>,
    /// The directory it was read from: its run directory, or its copy in the report's folder.
    pub dir: PathBuf,
    /// Read from the copy in the report's folder (its run directory is not here).
    pub archived: bool,
}

/// The files of a finished run that the report keeps beside itself, in
/// `<out>/<run id>/` (the run directories' layout): the spec, the attempts, the summary,
/// every round, the returns before training and the method's config and state; not
/// the bags, weights, checkpoint or logs. A report reads a run from there when its run
/// directory is not under `--runs-dir`, so the committed results regenerate without the
/// runs. Files a run lacks (a MACFN run has no baseline config) are skipped.
pub const ARCHIVED: &[&str] = &[
    SPEC_FILE,
    ATTEMPTS_FILE,
    "summary.json",
    "rounds.csv",
    macfn_trainer::rounds::BEFORE_FILE,
    macfn_trainer::trainer::CONFIG_FILE,
    macfn_trainer::baseline::CONFIG_FILE,
    TRAINER_STATE,
];

/// Reads every run of `runs` from where [`locate`] finds it: its directory under `runs_dir`,
/// else its finished copy under `archive` (the report's folder; see [`ARCHIVED`]). A run whose
/// directory, or (with no directory) whose copy, cannot be used is read from there, so the
/// report says why; the grid runs it again.
pub fn read_runs(root: &Path, runs: &[RunSpec], runs_dir: &Path, archive: &Path) -> Vec<RunData> {
    runs.iter()
        .map(|spec| {
            let live = spec.dir(runs_dir);
            let dir = locate(root, spec, runs_dir, Some(archive)).map_or_else(|_| live.clone(), |(_, dir)| dir);
            let data = RunData { archived: dir != live, ..read_run(root, spec, &dir) };
            if data.status == Status::Missing && spec.dir(archive).exists() {
                let copy = read_run(root, spec, &spec.dir(archive));
                if matches!(copy.status, Status::Broken(_)) {
                    return RunData { archived: true, ..copy };
                }
            }
            data
        })
        .collect()
}

/// What a run directory holds.
struct Found {
    status: Status,
    summary: Option<RunSummary>,
    rows: Vec<RoundView>,
    tries: Vec<crate::runner::Attempt>,
}

pub(super) fn read_run(root: &Path, spec: &RunSpec, dir: &Path) -> RunData {
    let mut data = RunData {
        spec: spec.clone(),
        status: Status::Missing,
        summary: None,
        rows: Vec::new(),
        wall_s: 0.0,
        versions: Vec::new(),
        dir: dir.to_path_buf(),
        archived: false,
    };
    if !dir.exists() {
        return data;
    }
    let read = || -> Result<Found> {
        let state = classify(root, spec, dir)?;
        let rows: Vec<RoundView> = macfn_trainer::metrics::read_rows(&dir.join("rounds.csv"))?;
        let tries = attempts(dir)?;
        let (status, summary) = match state {
            RunState::Fresh => (Status::Missing, None),
            RunState::Finished(s) => (Status::Finished, Some(*s)),
            RunState::Partial { rounds_done } => (Status::Partial { rounds_done }, None),
        };
        Ok(Found { status, summary, rows, tries })
    };
    match read() {
        Ok(Found { status, summary, rows, tries }) => {
            let wall = tries.iter().map(|a| a.wall_s).sum();
            for v in tries.iter().map(crate::runner::Attempt::version) {
                if !data.versions.contains(&v) {
                    data.versions.push(v);
                }
            }
            if status == Status::Finished && rows.len() != spec.rounds {
                data.status = Status::Broken(format!("finished, but rounds.csv has {} rows for {} rounds", rows.len(), spec.rounds));
            } else {
                data.status = status;
            }
            data.summary = summary;
            data.rows = rows;
            data.wall_s = wall;
        }
        Err(e) => data.status = Status::Broken(e.to_string()),
    }
    data
}

/// Copies the [`ARCHIVED`] files of every finished run read from its run directory to
/// `<archive>/<run id>/`, replacing an older copy; returns how many runs it copied.
pub(super) fn archive_runs(data: &[RunData], archive: &Path) -> Result<usize> {
    let mut n = 0;
    for d in data.iter().filter(|d| d.status == Status::Finished && !d.archived) {
        let to = d.spec.dir(archive);
        if to == d.dir {
            continue;
        }
        if to.exists() {
            std::fs::remove_dir_all(&to).map_err(io_err(&to))?;
        }
        std::fs::create_dir_all(&to).map_err(io_err(&to))?;
        for name in ARCHIVED {
            let from = d.dir.join(name);
            if from.exists() {
                std::fs::copy(&from, to.join(name)).map_err(io_err(&from))?;
            }
        }
        n += 1;
    }
    Ok(n)
}
