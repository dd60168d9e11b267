//! rosbag2-layout MCAP bags of macfn runs, with no ROS runtime inside.
//!
//! - [`writer`]: [`BagWriter`] writes CDR messages the recorder node received into a chunked,
//!   zstd-compressed MCAP with the `ros2` profile, the channel metadata rosbag2 (Jazzy) writes,
//!   and the `rosbag2` metadata record at close (the bare BagMetadata node, [`metadata`]).
//! - [`metadata`]: rosbag2's BagMetadata: the YAML of the MCAP record and of a bag directory's
//!   `metadata.yaml`, a decoder that follows `rosbag2_storage/yaml.hpp`, and [`bag_files`]
//!   (a directory's storage files). [`qos`]: the offered QoS profiles rosbag2 stores.
//! - [`reader`]: [`read_dataset`] turns one or many bags into complete episodes
//!   (states, observations, actions, rewards matched by sim-time stamp), see [`episodes`].
//! - [`info`]: [`bag_info`] summarises one bag (topics, counts, episodes, closed or not).
//! - [`read_messages`]: every message of a bag as stored (topic, times, CDR bytes), for round-trip checks.
//!
//! A bag is a file, or a rosbag2 directory (`metadata.yaml` and the files it lists), as the
//! recorder writes it ([`record`]); [`read_dataset`] and [`bag_info`] take either.
//!
//! A file the recorder never closed (no summary) is read linearly up to its last complete
//! chunk; anything that is not a ros2 MCAP gives an [`Error`] naming the file.

pub mod episodes;
pub mod info;
pub mod metadata;
pub mod qos;
pub mod reader;
pub mod record;
mod scan;
pub mod testing;
pub mod writer;

pub use episodes::{Assembled, Assembler, Episode};
pub use info::{bag_info, bag_info_bytes, bag_info_with, BagInfo, TopicInfo};
pub use metadata::{bag_files, BagMetadata};
pub use qos::{Durability, History, Liveliness, QosProfileInfo, Reliability, RmwTime};
pub use reader::{read_bag_bytes, read_dataset, read_dataset_with, Dataset, ReadOptions};
pub use scan::{read_messages, read_messages_bytes, MessageLog, RawMessage};
pub use writer::{BagSummary, BagWriter, ChannelSummary, Compression, WriterOptions};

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
    #[error("{path}: topic {topic}: message at log time {log_time} ns: {source}")]
    Decode { path: PathBuf, topic: String, log_time: u64, source: macfn_msgs::Error },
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
