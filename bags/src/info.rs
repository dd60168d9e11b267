//! A summary of one bag, like `ros2 bag info` with macfn's episodes.

use std::fmt;
use std::path::{Path, PathBuf};

use macfn_msgs::{contract::Contract, payload::TaskInfo};

use crate::episodes::{assemble, Outcome};
use crate::error::Result;
use crate::reader::{task_of, unclosed_warning};
use crate::scan::{scan_bytes, scan_file, Scan};

#[derive(Clone, Debug, PartialEq, Eq)]
pub struct TopicInfo {
    pub topic: String,
    pub type_name: String,
    pub message_count: u64,
}

#[derive(Clone, Debug, PartialEq)]
pub struct BagInfo {
    pub path: PathBuf,
    pub profile: String,
    pub library: String,
    /// Summary and footer present and valid (the writer finished the file).
    pub closed_properly: bool,
    /// For an unclosed file: the error at which reading stopped.
    pub stopped: Option<String>,
    /// Sorted by topic name.
    pub topics: Vec<TopicInfo>,
    pub message_count: u64,
    /// First and last log time (ns).
    pub start_ns: Option<u64>,
    pub end_ns: Option<u64>,
    pub task: Option<TaskInfo>,
    pub episodes_complete: usize,
    pub episodes_aborted: usize,
    pub episodes_incomplete: usize,
    pub warnings: Vec<String>,
}

impl BagInfo {
    /// Last minus first log time, in ns.
    pub fn duration_ns(&self) -> u64 {
        match (self.start_ns, self.end_ns) {
            (Some(a), Some(b)) => b.saturating_sub(a),
            _ => 0,
        }
    }
}

/// Scans one bag. A bag without TaskInfo is reported (episodes not counted), not refused;
/// a file that is not a readable ros2 bag is an error.
/// Topics are those of the compiled-in contract without a namespace; see [`bag_info_with`].
pub fn bag_info(path: impl AsRef<Path>) -> Result<BagInfo> {
    bag_info_with(path, &Contract::default())
}

/// [`bag_info`] of a bag recorded under `contract` (a run's namespace, say).
pub fn bag_info_with(path: impl AsRef<Path>, contract: &Contract) -> Result<BagInfo> {
    info_of(scan_file(path.as_ref(), contract)?, contract)
}

/// [`bag_info`] for a bag already in memory; `path` only names it in messages.
pub fn bag_info_bytes(path: &Path, bytes: &[u8]) -> Result<BagInfo> {
    let contract = Contract::default();
    info_of(scan_bytes(path, bytes, &contract)?, &contract)
}

fn info_of(scan: Scan, contract: &Contract) -> Result<BagInfo> {
    let path = scan.path.clone();
    let path = path.as_path();
    let mut warnings = Vec::new();
    warnings.extend(unclosed_warning(&scan));
    warnings.extend(scan.undecodable_warnings());
    if let Some(field) = scan.conflict {
        warnings.push(format!("two different TaskInfo messages in one bag (field {field})"));
    }
    let (mut complete, mut aborted, mut incomplete) = (0, 0, 0);
    let task = match task_of(&scan, contract) {
        Ok(task) => {
            warnings.extend(scan.steps.malformed_warning(path, &task).1);
            for o in assemble(path, &scan.events, &scan.steps, &task, i64::from(contract.time.step_ns), &mut warnings) {
                match o {
                    Outcome::Complete(_) => complete += 1,
                    Outcome::Aborted => aborted += 1,
                    Outcome::Incomplete(w) => {
                        incomplete += 1;
                        warnings.push(w);
                    }
                }
            }
            Some(task.into())
        }
        Err(e) => {
            warnings.push(format!("{e}; episodes not counted"));
            None
        }
    };
    Ok(BagInfo {
        path: path.to_path_buf(),
        profile: scan.profile,
        library: scan.library,
        closed_properly: scan.closed_properly,
        stopped: scan.stopped,
        topics: scan.topics.into_iter().map(|(topic, s)| TopicInfo { topic, type_name: s.type_name, message_count: s.count }).collect(),
        message_count: scan.message_count,
        start_ns: scan.log_bounds.map(|b| b.0),
        end_ns: scan.log_bounds.map(|b| b.1),
        task,
        episodes_complete: complete,
        episodes_aborted: aborted,
        episodes_incomplete: incomplete,
        warnings,
    })
}

fn secs(ns: u64) -> String {
    format!("{}.{:09}", ns / 1_000_000_000, ns % 1_000_000_000)
}

impl fmt::Display for BagInfo {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        writeln!(f, "File:      {}", self.path.display())?;
        writeln!(f, "Profile:   {} (library {})", self.profile, self.library)?;
        let closed = if self.closed_properly { "yes" } else { "NO (recorder did not finish the file)" };
        writeln!(f, "Closed:    {closed}")?;
        if let Some(s) = &self.stopped {
            writeln!(f, "Stopped:   {s}")?;
        }
        writeln!(f, "Duration:  {} s", secs(self.duration_ns()))?;
        if let (Some(a), Some(b)) = (self.start_ns, self.end_ns) {
            writeln!(f, "Log time:  {} .. {}", secs(a), secs(b))?;
        }
        writeln!(f, "Messages:  {}", self.message_count)?;
        match &self.task {
            Some(t) => writeln!(
                f,
                "Task:      {} ({} agents, state {}, obs {:?}, actions {:?}, episode_len {})",
                t.task, t.n_agents, t.state_dim, t.obs_dims, t.action_dims, t.episode_len
            )?,
            None => writeln!(f, "Task:      none")?,
        }
        writeln!(f, "Episodes:  {} complete, {} aborted, {} incomplete", self.episodes_complete, self.episodes_aborted, self.episodes_incomplete)?;
        let tw = self.topics.iter().map(|t| t.topic.len()).max().unwrap_or(5).max(5);
        let yw = self.topics.iter().map(|t| t.type_name.len()).max().unwrap_or(4).max(4);
        writeln!(f, "  {:<tw$}  {:<yw$}  {:>8}", "topic", "type", "messages")?;
        for t in &self.topics {
            writeln!(f, "  {:<tw$}  {:<yw$}  {:>8}", t.topic, t.type_name, t.message_count)?;
        }
        for w in &self.warnings {
            writeln!(f, "warning: {w}")?;
        }
        Ok(())
    }
}
