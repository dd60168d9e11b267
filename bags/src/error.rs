//! Error type of the bags crate.

use std::path::PathBuf;

/// Errors of this crate; each names the file and what is wrong with it.
#[derive(Debug, thiserror::Error)]
pub enum Error {
    #[error("{path}: {source}")]
    Io { path: PathBuf, source: std::io::Error },
    #[error("{path}: not an MCAP file (missing the MCAP magic bytes)")]
    NotMcap { path: PathBuf },
    #[error("{path}: MCAP profile is {profile:?}, expected \"ros2\"")]
    Profile { path: PathBuf, profile: String },
    #[error("{path}: invalid MCAP: {detail}")]
    Mcap { path: PathBuf, detail: String },
    #[error("{path}: topic {topic}: {detail}")]
    Schema { path: PathBuf, topic: String, detail: String },
    #[error("{path}: no TaskInfo on {topic}; cannot interpret the bag")]
    NoTask { path: PathBuf, topic: String },
    #[error("{path}: invalid TaskInfo: {detail}")]
    InvalidTask { path: PathBuf, detail: String },
    #[error("{path}: two different TaskInfo messages in one bag (field {field})")]
    TaskConflict { path: PathBuf, field: &'static str },
    #[error("TaskInfo of {other} differs from {first} in field {field}: {other_value} vs {first_value}")]
    TaskMismatch { first: PathBuf, other: PathBuf, field: &'static str, first_value: String, other_value: String },
    #[error("no bag files given")]
    NoFiles,
    #[error("unknown message type {type_name:?} for topic {topic} (no schema in macfn-msgs)")]
    UnknownType { topic: String, type_name: String },
    #[error("{path}: unknown channel id {channel}")]
    UnknownChannel { path: PathBuf, channel: u16 },
    #[error("{path}: not rosbag2 bag metadata: {detail}")]
    Metadata { path: PathBuf, detail: String },
    #[error("{path}: writing MCAP failed: {source}")]
    Write { path: PathBuf, source: mcap::McapError },
}

pub type Result<T> = std::result::Result<T, Error>;
