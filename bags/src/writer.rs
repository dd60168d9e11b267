//! Writes a run into one MCAP file in the rosbag2 (Jazzy) layout: profile `ros2`, one
//! `ros2msg` schema per type, `cdr` channels with `offered_qos_profiles` and
//! `topic_type_hash` metadata, chunked (zstd by default), and at close the `rosbag2`
//! metadata record holding the YAML of rosbag2's `metadata.yaml`.
//!
//! Chunks are finished and flushed to the OS as they fill (and on [`BagWriter::flush`]),
//! so a killed recorder leaves a file readable up to its last complete chunk.

use std::collections::{BTreeMap, HashMap};
use std::fmt::Write as _;
use std::fs::File;
use std::io::{BufWriter, Write};
use std::path::{Path, PathBuf};

use macfn_msgs::contract::Contract;
use mcap::records::{MessageHeader, Metadata};

use crate::{Error, Result};

/// Chunk compression.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub enum Compression {
    #[default]
    Zstd,
    None,
}

/// How the file is written.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct WriterOptions {
    pub compression: Compression,
    /// Target uncompressed chunk size in bytes; a full chunk is flushed to the OS.
    pub chunk_size: u64,
}

impl Default for WriterOptions {
    fn default() -> Self {
        Self { compression: Compression::Zstd, chunk_size: 1024 * 1024 }
    }
}

#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum History {
    KeepLast,
    KeepAll,
}

#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Reliability {
    Reliable,
    BestEffort,
}

#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Durability {
    Volatile,
    TransientLocal,
}

/// The QoS a topic's publisher offered, as rosbag2 stores it with the channel.
/// Deadline, lifespan and lease duration are written as infinite, liveliness automatic.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct QosProfileInfo {
    pub history: History,
    pub depth: u32,
    pub reliability: Reliability,
    pub durability: Durability,
}

/// rmw's "infinite" duration as rosbag2 prints it.
const INFINITE_SEC: i64 = 9_223_372_036;
const INFINITE_NSEC: u32 = 854_775_807;

impl QosProfileInfo {
    /// Reliable, volatile, keep-last `depth`.
    pub fn reliable(depth: u32) -> Self {
        Self { history: History::KeepLast, depth, reliability: Reliability::Reliable, durability: Durability::Volatile }
    }
    /// Reliable, transient-local, keep-last 1 (latched topics).
    pub fn latched() -> Self {
        Self { durability: Durability::TransientLocal, ..Self::reliable(1) }
    }
    /// The contract's QoS of the topic with key `key` (`"task"`, `"observation"`, ...).
    pub fn for_key(contract: &Contract, key: &str) -> Self {
        if contract.is_latched(key) {
            Self::latched()
        } else {
            Self::reliable(u32::try_from(contract.qos.depth).unwrap_or(u32::MAX))
        }
    }

    /// One entry of rosbag2's YAML list, each line prefixed by `indent`.
    fn yaml_entry(&self, indent: &str) -> String {
        let history = match self.history {
            History::KeepLast => "keep_last",
            History::KeepAll => "keep_all",
        };
        let reliability = match self.reliability {
            Reliability::Reliable => "reliable",
            Reliability::BestEffort => "best_effort",
        };
        let durability = match self.durability {
            Durability::Volatile => "volatile",
            Durability::TransientLocal => "transient_local",
        };
        let dur = |name: &str| format!("{indent}  {name}:\n{indent}    sec: {INFINITE_SEC}\n{indent}    nsec: {INFINITE_NSEC}\n");
        let mut s = format!(
            "{indent}- history: {history}\n{indent}  depth: {}\n{indent}  reliability: {reliability}\n{indent}  durability: {durability}\n",
            self.depth
        );
        s += &dur("deadline");
        s += &dur("lifespan");
        let _ = writeln!(s, "{indent}  liveliness: automatic");
        s += &dur("liveliness_lease_duration");
        let _ = writeln!(s, "{indent}  avoid_ros_namespace_conventions: false");
        s
    }

    /// The `offered_qos_profiles` channel metadata: a YAML list of one profile.
    pub fn to_yaml(&self) -> String {
        let s = self.yaml_entry("");
        s.trim_end().to_owned()
    }
}

/// What a finished bag holds.
#[derive(Clone, Debug, PartialEq)]
pub struct BagSummary {
    pub path: PathBuf,
    pub message_count: u64,
    /// (topic, type name, message count), in channel order.
    pub topics: Vec<(String, String, u64)>,
    /// First and last log time (ns), if any message was written.
    pub start_ns: Option<u64>,
    pub end_ns: Option<u64>,
}

struct ChannelRec {
    topic: String,
    type_name: String,
    qos: QosProfileInfo,
    count: u64,
}

/// Writes one rosbag2-layout MCAP file. Call [`finish`](Self::finish) to close it; a dropped
/// writer closes it too (errors ignored).
pub struct BagWriter {
    path: PathBuf,
    inner: Option<mcap::Writer<BufWriter<File>>>,
    options: WriterOptions,
    pending_bytes: u64,
    schemas: HashMap<String, u16>,
    channels: BTreeMap<u16, ChannelRec>,
    bounds: Option<(u64, u64)>,
    message_count: u64,
}

/// Bytes a message record adds to a chunk besides its payload.
const MESSAGE_RECORD_OVERHEAD: u64 = 1 + 8 + 2 + 4 + 8 + 8;

impl BagWriter {
    /// Creates (truncates) `path` and writes the MCAP header with profile `ros2`.
    pub fn create(path: impl AsRef<Path>, options: WriterOptions) -> Result<Self> {
        let path = path.as_ref().to_path_buf();
        let file = File::create(&path).map_err(|source| Error::Io { path: path.clone(), source })?;
        let compression = match options.compression {
            Compression::Zstd => Some(mcap::Compression::Zstd),
            Compression::None => None,
        };
        let inner = mcap::WriteOptions::new()
            .profile("ros2")
            .library(concat!("macfn-bags/", env!("CARGO_PKG_VERSION")))
            .compression(compression)
            // We close chunks ourselves, so that a full chunk reaches the OS at once.
            .chunk_size(None)
            .create(BufWriter::new(file))
            .map_err(|source| Error::Write { path: path.clone(), source })?;
        Ok(Self { path, inner: Some(inner), options, pending_bytes: 0, schemas: HashMap::new(), channels: BTreeMap::new(), bounds: None, message_count: 0 })
    }

    pub fn path(&self) -> &Path {
        &self.path
    }

    fn mcap(&mut self) -> Result<&mut mcap::Writer<BufWriter<File>>> {
        match self.inner.as_mut() {
            Some(w) => Ok(w),
            None => Err(Error::Write { path: self.path.clone(), source: mcap::McapError::AttemptedWriteAfterFailure }),
        }
    }

    fn werr(&self) -> impl Fn(mcap::McapError) -> Error + '_ {
        |source| Error::Write { path: self.path.clone(), source }
    }

    /// Adds a channel for `topic` of ROS type `type_name` (e.g. `sensor_msgs/msg/JointState`);
    /// returns its id for [`write`](Self::write). The same arguments give the same id.
    pub fn add_channel(&mut self, topic: &str, type_name: &str, qos: &QosProfileInfo) -> Result<u16> {
        let definition =
            macfn_msgs::schema::definition_of(type_name).ok_or_else(|| Error::UnknownType { topic: topic.to_owned(), type_name: type_name.to_owned() })?;
        let schema_id = match self.schemas.get(type_name) {
            Some(&id) => id,
            None => {
                let r = self.mcap()?.add_schema(type_name, "ros2msg", definition.as_bytes());
                let id = r.map_err(self.werr())?;
                self.schemas.insert(type_name.to_owned(), id);
                id
            }
        };
        let metadata = BTreeMap::from([("offered_qos_profiles".to_owned(), qos.to_yaml()), ("topic_type_hash".to_owned(), String::new())]);
        let r = self.mcap()?.add_channel(schema_id, topic, "cdr", &metadata);
        let id = r.map_err(self.werr())?;
        self.channels.entry(id).or_insert_with(|| ChannelRec { topic: topic.to_owned(), type_name: type_name.to_owned(), qos: *qos, count: 0 });
        Ok(id)
    }

    /// Writes one CDR payload (with its encapsulation header, as `macfn_msgs::cdr::encode`
    /// makes it) to a channel from [`add_channel`](Self::add_channel).
    pub fn write(&mut self, channel: u16, sequence: u32, log_time_ns: u64, publish_time_ns: u64, cdr: &[u8]) -> Result<()> {
        let Some(rec) = self.channels.get_mut(&channel) else {
            return Err(Error::UnknownChannel { path: self.path.clone(), channel });
        };
        rec.count += 1;
        let header = MessageHeader { channel_id: channel, sequence, log_time: log_time_ns, publish_time: publish_time_ns };
        let r = self.mcap()?.write_to_known_channel(&header, cdr);
        r.map_err(self.werr())?;
        self.message_count += 1;
        self.bounds = Some(match self.bounds {
            None => (log_time_ns, log_time_ns),
            Some((a, b)) => (a.min(log_time_ns), b.max(log_time_ns)),
        });
        self.pending_bytes += MESSAGE_RECORD_OVERHEAD + cdr.len() as u64;
        if self.pending_bytes >= self.options.chunk_size {
            self.flush()?;
        }
        Ok(())
    }

    /// Finishes the open chunk and hands everything written so far to the OS.
    pub fn flush(&mut self) -> Result<()> {
        self.pending_bytes = 0;
        let r = self.mcap()?.flush();
        r.map_err(self.werr())
    }

    /// Bytes written since the last finished chunk (lost if the process is killed now).
    pub fn pending_bytes(&self) -> u64 {
        self.pending_bytes
    }

    /// Messages written so far.
    pub fn message_count(&self) -> u64 {
        self.message_count
    }

    fn summary(&self) -> BagSummary {
        BagSummary {
            path: self.path.clone(),
            message_count: self.message_count,
            topics: self.channels.values().map(|c| (c.topic.clone(), c.type_name.clone(), c.count)).collect(),
            start_ns: self.bounds.map(|b| b.0),
            end_ns: self.bounds.map(|b| b.1),
        }
    }

    /// The YAML of rosbag2's `metadata.yaml` for this file.
    pub fn rosbag2_metadata_yaml(&self) -> String {
        let (start, end) = self.bounds.unwrap_or((0, 0));
        let duration = end - start;
        let file_name = self.path.file_name().map(|f| f.to_string_lossy().into_owned()).unwrap_or_default();
        let mut y = String::new();
        y += "rosbag2_bagfile_information:\n  version: 9\n  storage_identifier: mcap\n";
        let _ = write!(y, "  duration:\n    nanoseconds: {duration}\n  starting_time:\n    nanoseconds_since_epoch: {start}\n");
        let _ = writeln!(y, "  message_count: {}", self.message_count);
        y += "  topics_with_message_count:\n";
        for c in self.channels.values() {
            let _ = write!(
                y,
                "    - topic_metadata:\n        name: {}\n        type: {}\n        serialization_format: cdr\n        offered_qos_profiles:\n{}        type_description_hash: \"\"\n      message_count: {}\n",
                c.topic,
                c.type_name,
                c.qos.yaml_entry("          "),
                c.count
            );
        }
        y += "  compression_format: \"\"\n  compression_mode: \"\"\n";
        let _ = write!(y, "  relative_file_paths:\n    - {file_name}\n");
        let _ = write!(
            y,
            "  files:\n    - path: {file_name}\n      starting_time:\n        nanoseconds_since_epoch: {start}\n      duration:\n        nanoseconds: {duration}\n      message_count: {}\n",
            self.message_count
        );
        y += "  custom_data: ~\n  ros_distro: jazzy\n";
        y
    }

    fn close(&mut self) -> Result<()> {
        let yaml = self.rosbag2_metadata_yaml();
        let path = self.path.clone();
        let werr = |source| Error::Write { path: path.clone(), source };
        let Some(mut w) = self.inner.take() else { return Ok(()) };
        let metadata = Metadata { name: "rosbag2".to_owned(), metadata: BTreeMap::from([("serialized_metadata".to_owned(), yaml)]) };
        w.write_metadata(&metadata).map_err(werr)?;
        w.finish().map_err(werr)?;
        let mut file = w.into_inner();
        file.flush().map_err(|source| Error::Io { path: path.clone(), source })?;
        Ok(())
    }

    /// Writes the `rosbag2` metadata record, the summary (with statistics) and the footer.
    pub fn finish(mut self) -> Result<BagSummary> {
        self.close()?;
        Ok(self.summary())
    }
}

impl Drop for BagWriter {
    fn drop(&mut self) {
        let _ = self.close();
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn qos_yaml_is_rosbag2_list() {
        let y = QosProfileInfo::latched().to_yaml();
        assert!(y.starts_with("- history: keep_last\n  depth: 1\n  reliability: reliable\n  durability: transient_local\n"));
        assert!(y.contains("  deadline:\n    sec: 9223372036\n    nsec: 854775807\n"));
        assert!(y.ends_with("avoid_ros_namespace_conventions: false"));
    }
}
