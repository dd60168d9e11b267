//! Writes a run into one MCAP file in the rosbag2 (Jazzy) layout: profile `ros2`, one
//! `ros2msg` schema per type, `cdr` channels with `offered_qos_profiles` and
//! `topic_type_hash` metadata, chunked (zstd by default), and at close the `rosbag2`
//! metadata record: `serialized_metadata` holding the bare BagMetadata node of this file
//! ([`BagMetadata::to_yaml`], what rosbag2's MCAP storage plugin writes and reads; the
//! `rosbag2_bagfile_information:` wrapper belongs to a directory's `metadata.yaml` only).
//!
//! Chunks are finished and flushed to the OS as they fill (and on [`BagWriter::flush`]),
//! so a killed recorder leaves a file readable up to its last complete chunk.

use std::collections::{BTreeMap, HashMap};
use std::fs::File;
use std::io::{BufWriter, Write};
use std::path::{Path, PathBuf};

use mcap::records::{MessageHeader, Metadata};

use crate::error::{Error, Result};
use crate::metadata::BagMetadata;
pub use crate::qos::{Durability, History, Liveliness, QosProfileInfo, Reliability, RmwTime};
pub use crate::summary::{BagSummary, ChannelSummary};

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

/// Writes one rosbag2-layout MCAP file. Call [`finish`](Self::finish) to close it; a dropped
/// writer closes it too (errors ignored).
pub struct BagWriter {
    path: PathBuf,
    inner: Option<mcap::Writer<BufWriter<File>>>,
    options: WriterOptions,
    pending_bytes: u64,
    schemas: HashMap<String, u16>,
    channels: BTreeMap<u16, ChannelSummary>,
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

    /// Adds a channel for `topic` of ROS type `type_name` (e.g. `sensor_msgs/msg/JointState`)
    /// offered with `qos`; returns its id for [`write`](Self::write). The same arguments give the same id.
    pub fn add_channel(&mut self, topic: &str, type_name: &str, qos: &QosProfileInfo) -> Result<u16> {
        self.add_channel_offered(topic, type_name, std::slice::from_ref(qos))
    }

    /// [`add_channel`](Self::add_channel) with the profiles of every publisher (rosbag2 stores
    /// the list). The channel carries the type's hash ([`macfn_msgs::schema::type_hash_of`]).
    pub fn add_channel_offered(&mut self, topic: &str, type_name: &str, qos: &[QosProfileInfo]) -> Result<u16> {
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
        let type_hash = macfn_msgs::schema::type_hash_of(type_name).unwrap_or_default().to_owned();
        let metadata = BTreeMap::from([("offered_qos_profiles".to_owned(), crate::qos::list_yaml(qos)), ("topic_type_hash".to_owned(), type_hash.clone())]);
        let r = self.mcap()?.add_channel(schema_id, topic, "cdr", &metadata);
        let id = r.map_err(self.werr())?;
        self.channels.entry(id).or_insert_with(|| ChannelSummary {
            topic: topic.to_owned(),
            type_name: type_name.to_owned(),
            qos: qos.to_vec(),
            count: 0,
            type_hash,
        });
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
            channels: self.channels.values().cloned().collect(),
            start_ns: self.bounds.map(|b| b.0),
            end_ns: self.bounds.map(|b| b.1),
        }
    }

    /// The bare BagMetadata YAML of this file alone, as its `rosbag2` record holds it.
    pub fn rosbag2_metadata_yaml(&self) -> String {
        BagMetadata::of_file(&self.summary()).to_yaml()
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
