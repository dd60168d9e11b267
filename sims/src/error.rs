//! Error type of the sims crate: every message carries the offending values.

use std::path::PathBuf;

use macfn_msgs::Time;

/// Errors of the in-process world and of offline runs.
#[derive(Debug, thiserror::Error)]
pub enum Error {
    #[error("the sim's task does not validate: {0}")]
    Task(#[from] macfn_msgs::Error),
    #[error(transparent)]
    Agent(#[from] macfn_agent::Error),
    #[error(transparent)]
    Record(#[from] macfn_bags::record::Error),
    #[error(transparent)]
    Trainer(#[from] macfn_trainer::Error),
    #[error("agent {agent} did not answer its observation at {stamp:?} (its log says why)")]
    NoAction { agent: usize, stamp: Time },
    #[error("agent {agent} refused policy version {version} (it has {received}; its log says why)")]
    Refused { agent: usize, version: u64, received: u64 },
    #[error("{given} policy files for {agents} agents")]
    Policies { given: usize, agents: usize },
    #[error("the recording closed no file for command {command}")]
    NoBag { command: u64 },
    #[error("the run was interrupted at version {version}")]
    Interrupted { version: u64 },
    #[error("{path}: {source}")]
    Io { path: PathBuf, source: std::io::Error },
}

/// Result with the crate's [`Error`].
pub type Result<T> = std::result::Result<T, Error>;
