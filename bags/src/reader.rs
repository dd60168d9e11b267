//! Reads one or many bags into a [`Dataset`] of complete episodes.

use std::path::{Path, PathBuf};

use macfn_msgs::{contract::Contract, payload::ActMode, Task};

use crate::episodes::{assemble, Episode, Outcome};
use crate::error::{Error, Result};
use crate::scan::{scan_bytes, scan_file, Scan};

/// How to read: the contract the bags were recorded under, and which episodes to keep.
#[derive(Clone, Debug, Default)]
pub struct ReadOptions {
    /// Topic names (namespace included) and the sim-time convention of the recording;
    /// the default is the compiled-in contract without a namespace.
    pub contract: Contract,
    /// Keep only episodes run in one of these modes; `None` keeps all.
    pub modes: Option<Vec<ActMode>>,
}

impl ReadOptions {
    /// Every episode of bags recorded under `contract`.
    pub fn new(contract: Contract) -> Self {
        Self { contract, modes: None }
    }

    /// Only flow-sampled episodes (training data), of bags recorded under the default
    /// contract; `ReadOptions { contract, ..ReadOptions::sample_only() }` for another.
    pub fn sample_only() -> Self {
        Self { contract: Contract::default(), modes: Some(vec![ActMode::Sample]) }
    }
}

/// Complete episodes of one or many bags of the same task.
#[derive(Clone, Debug, PartialEq)]
pub struct Dataset {
    pub task: Task,
    /// In file order, then bag order.
    pub episodes: Vec<Episode>,
    pub skipped_aborted: usize,
    pub skipped_incomplete: usize,
    /// Complete episodes left out by [`ReadOptions::modes`].
    pub skipped_mode: usize,
    /// Messages that did not decode as their topic's payload, or whose vector is not the
    /// task's width of finite values, skipped (each file's warnings say where); the episodes
    /// are built from the well-formed messages.
    pub skipped_undecodable: usize,
    /// One line per skipped-incomplete episode, unclosed file, or oddity.
    pub warnings: Vec<String>,
    pub files: Vec<PathBuf>,
}

/// The TaskInfo of a scanned bag, validated into a [`Task`], so that indexing by agent is safe.
pub(crate) fn task_of(scan: &Scan, contract: &Contract) -> Result<Task> {
    let task = scan.task.as_ref().ok_or_else(|| Error::NoTask { path: scan.path.clone(), topic: contract.topics.task.clone() })?;
    Task::try_from(task.clone()).map_err(|e| Error::InvalidTask { path: scan.path.clone(), detail: e.to_string() })
}

/// A warning line for a bag the recorder did not close, or `None`.
pub(crate) fn unclosed_warning(scan: &Scan) -> Option<String> {
    if scan.closed_properly {
        return None;
    }
    let why = scan.stopped.as_deref().unwrap_or("no error before the end of the data");
    Some(format!(
        "{}: not closed properly (no valid summary/footer); read {} messages up to the last readable record ({why})",
        scan.path.display(),
        scan.message_count
    ))
}

/// [`read_dataset_with`] keeping every mode.
pub fn read_dataset(paths: &[PathBuf]) -> Result<Dataset> {
    read_dataset_with(paths, &ReadOptions::default())
}

/// Reads the bags one after the other, each streamed from disk (one chunk in memory at a
/// time besides the decoded topics), into complete episodes. A path that is a rosbag2 bag
/// directory stands for the files it lists ([`crate::bag_files`]); [`Dataset::files`] names files.
/// Fails if any file is not a readable ros2 bag of the contract, has no TaskInfo, or has a
/// TaskInfo that differs from the first file's.
pub fn read_dataset_with(paths: &[PathBuf], options: &ReadOptions) -> Result<Dataset> {
    let mut acc = Acc::default();
    let mut files = Vec::new();
    for path in paths {
        files.extend(crate::bag_files(path)?);
    }
    for path in &files {
        acc.add(scan_file(path, &options.contract)?, options)?;
    }
    acc.finish(files)
}

/// [`read_dataset_with`] for one bag already in memory; `path` only names it in messages.
pub fn read_bag_bytes(path: &Path, bytes: &[u8], options: &ReadOptions) -> Result<Dataset> {
    let mut acc = Acc::default();
    acc.add(scan_bytes(path, bytes, &options.contract)?, options)?;
    acc.finish(vec![path.to_path_buf()])
}

#[derive(Default)]
struct Acc {
    first: Option<(PathBuf, Task)>,
    episodes: Vec<Episode>,
    aborted: usize,
    incomplete: usize,
    skipped_mode: usize,
    undecodable: usize,
    warnings: Vec<String>,
}

impl Acc {
    fn add(&mut self, scan: Scan, options: &ReadOptions) -> Result<()> {
        let path = &scan.path;
        if let Some(field) = scan.conflict {
            return Err(Error::TaskConflict { path: path.clone(), field });
        }
        let task = task_of(&scan, &options.contract)?;
        let task = match &self.first {
            None => &self.first.insert((path.clone(), task)).1,
            Some((first_path, first_task)) => {
                if let Some((field, first_value, other_value)) = first_task.difference(&task) {
                    return Err(Error::TaskMismatch { first: first_path.clone(), other: path.clone(), field, first_value, other_value });
                }
                first_task
            }
        };
        self.warnings.extend(unclosed_warning(&scan));
        self.warnings.extend(scan.undecodable_warnings());
        self.undecodable += scan.undecodable_count();
        for agent in scan.steps.obs.keys().chain(scan.steps.actions.keys()) {
            if *agent >= task.n_agents {
                self.warnings.push(format!("{}: topics of agent {agent} ignored (task has {} agents)", path.display(), task.n_agents));
                break;
            }
        }
        let (malformed, warning) = scan.steps.malformed_warning(path, task);
        self.undecodable += malformed;
        self.warnings.extend(warning);
        for outcome in assemble(path, &scan.events, &scan.steps, task, i64::from(options.contract.time.step_ns), &mut self.warnings) {
            match outcome {
                Outcome::Complete(e) => {
                    if options.modes.as_ref().is_some_and(|m| !m.contains(&e.mode)) {
                        self.skipped_mode += 1;
                    } else {
                        self.episodes.push(e);
                    }
                }
                Outcome::Aborted => self.aborted += 1,
                Outcome::Incomplete(w) => {
                    self.incomplete += 1;
                    self.warnings.push(w);
                }
            }
        }
        Ok(())
    }

    fn finish(self, files: Vec<PathBuf>) -> Result<Dataset> {
        let (_, task) = self.first.ok_or(Error::NoFiles)?;
        Ok(Dataset {
            task,
            episodes: self.episodes,
            skipped_aborted: self.aborted,
            skipped_incomplete: self.incomplete,
            skipped_mode: self.skipped_mode,
            skipped_undecodable: self.undecodable,
            warnings: self.warnings,
            files,
        })
    }
}
