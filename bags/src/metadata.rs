//! rosbag2's bag metadata (Jazzy, `rosbag2_storage::BagMetadata`, version 9): written bare
//! into each MCAP file's `rosbag2` metadata record (`serialized_metadata`, what the MCAP
//! storage plugin writes and reads), and wrapped in `rosbag2_bagfile_information:` as the
//! bag directory's `metadata.yaml` (what `ros2 bag info <dir>` and rosbags' `Reader(<dir>)` open).
//!
//! [`BagMetadata::decode`] reads the bare node the way `rosbag2_storage/yaml.hpp` does, key by
//! key and by version (`compression_*` from 3, `files` from 5, `custom_data` from 6,
//! `type_description_hash` from 7, `ros_distro` from 8, QoS lists rather than strings from 9),
//! so a file that decodes here is one rosbag2 can read; [`read_metadata_yaml`] reads a directory's.

use std::collections::BTreeMap;
use std::fmt::Write as _;
use std::io::Write as _;
use std::path::{Path, PathBuf};

use yaml_rust2::{Yaml, YamlLoader};

use crate::error::{Error, Result};
use crate::qos::{list_from_yaml, QosProfileInfo};
use crate::summary::BagSummary;

/// The metadata version rosbag2 Jazzy writes.
pub const VERSION: i64 = 9;
/// The file of a bag directory that lists its files.
pub const METADATA_FILE: &str = "metadata.yaml";
/// Top-level key of `metadata.yaml` (only there, never in the MCAP record).
pub const WRAPPER_KEY: &str = "rosbag2_bagfile_information";

/// Offered QoS as stored: a list (version >= 9) or the YAML text of one (versions 4 to 8).
#[derive(Clone, Debug, PartialEq)]
pub enum OfferedQos {
    Profiles(Vec<QosProfileInfo>),
    Text(String),
}

/// `rosbag2_storage::TopicMetadata`.
#[derive(Clone, Debug, PartialEq)]
pub struct TopicMetadata {
    pub name: String,
    /// ROS type name (`sensor_msgs/msg/JointState`).
    pub type_name: String,
    pub serialization_format: String,
    pub offered_qos_profiles: OfferedQos,
    /// `RIHS01_...`; empty if unknown.
    pub type_description_hash: String,
}

/// `rosbag2_storage::TopicInformation`.
#[derive(Clone, Debug, PartialEq)]
pub struct TopicInformation {
    pub topic_metadata: TopicMetadata,
    pub message_count: u64,
}

/// `rosbag2_storage::FileInformation`: one storage file of the bag.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct FileInformation {
    /// Relative to the bag directory (the file name).
    pub path: String,
    pub starting_time_ns: u64,
    pub duration_ns: u64,
    pub message_count: u64,
}

/// `rosbag2_storage::BagMetadata` (less `bag_size`, which rosbag2 does not serialise).
#[derive(Clone, Debug, PartialEq)]
pub struct BagMetadata {
    pub version: i64,
    pub storage_identifier: String,
    pub duration_ns: u64,
    pub starting_time_ns: u64,
    pub message_count: u64,
    pub topics_with_message_count: Vec<TopicInformation>,
    pub compression_format: String,
    pub compression_mode: String,
    pub relative_file_paths: Vec<String>,
    pub files: Vec<FileInformation>,
    pub custom_data: BTreeMap<String, String>,
    pub ros_distro: String,
}

impl Default for BagMetadata {
    /// An MCAP bag of no files, version 9, Jazzy.
    fn default() -> Self {
        Self {
            version: VERSION,
            storage_identifier: "mcap".into(),
            duration_ns: 0,
            starting_time_ns: 0,
            message_count: 0,
            topics_with_message_count: Vec::new(),
            compression_format: String::new(),
            compression_mode: String::new(),
            relative_file_paths: Vec::new(),
            files: Vec::new(),
            custom_data: BTreeMap::new(),
            ros_distro: "jazzy".into(),
        }
    }
}

/// A scalar as yaml-cpp would emit it: plain when that reads back as the same string, else double-quoted.
fn scalar(s: &str) -> String {
    let plain = !s.is_empty()
        && !s.starts_with(|c: char| c.is_whitespace() || "-?:,[]{}#&*!|>'\"%@`~".contains(c))
        && !s.ends_with(char::is_whitespace)
        && !s.contains(": ")
        && !s.contains(" #")
        && !s.contains(|c: char| c.is_control())
        && matches!(YamlLoader::load_from_str(s).as_deref(), Ok([Yaml::String(t)]) if t == s);
    if plain {
        return s.to_owned();
    }
    let mut q = String::from("\"");
    for c in s.chars() {
        match c {
            '"' => q += "\\\"",
            '\\' => q += "\\\\",
            '\n' => q += "\\n",
            '\t' => q += "\\t",
            c if c.is_control() => {
                let _ = write!(q, "\\u{:04x}", c as u32);
            }
            c => q.push(c),
        }
    }
    q.push('"');
    q
}

impl BagMetadata {
    /// The metadata of one finished file alone (its `rosbag2` record).
    pub fn of_file(summary: &BagSummary) -> Self {
        let mut m = Self::default();
        m.add_file(summary);
        m
    }

    /// Last message time over all files (ns), if any file has messages.
    fn end_ns(&self) -> Option<u64> {
        self.files.iter().filter(|f| f.message_count > 0).map(|f| f.starting_time_ns + f.duration_ns).max()
    }

    /// Adds a finished file: its entry in `relative_file_paths` and `files`, its messages to
    /// the counts, its topics (a topic seen before keeps its entry, counts added; its QoS and
    /// hash are the newest file's), and the bag's start and duration.
    pub fn add_file(&mut self, s: &BagSummary) {
        let name = s.path.file_name().map(|f| f.to_string_lossy().into_owned()).unwrap_or_default();
        let (start, end) = match (s.start_ns, s.end_ns) {
            (Some(a), Some(b)) => (a, b),
            _ => (0, 0),
        };
        let had = self.end_ns().map(|e| (self.starting_time_ns, e));
        self.files.push(FileInformation {
            path: name.clone(),
            starting_time_ns: start,
            duration_ns: end.saturating_sub(start),
            message_count: s.message_count,
        });
        self.relative_file_paths.push(name);
        self.message_count += s.message_count;
        if s.message_count > 0 {
            let (a, b) = had.map_or((start, end), |(a, b)| (a.min(start), b.max(end)));
            self.starting_time_ns = a;
            self.duration_ns = b - a;
        }
        for c in &s.channels {
            let meta = TopicMetadata {
                name: c.topic.clone(),
                type_name: c.type_name.clone(),
                serialization_format: "cdr".into(),
                offered_qos_profiles: OfferedQos::Profiles(c.qos.clone()),
                type_description_hash: c.type_hash.clone(),
            };
            match self.topics_with_message_count.iter_mut().find(|t| t.topic_metadata.name == c.topic) {
                Some(t) => {
                    t.message_count += c.count;
                    t.topic_metadata = meta;
                }
                None => self.topics_with_message_count.push(TopicInformation { topic_metadata: meta, message_count: c.count }),
            }
        }
    }

    /// The bare BagMetadata node as YAML, each line prefixed by `indent` (what the MCAP
    /// storage plugin writes as `serialized_metadata`, with `indent` "").
    pub fn to_yaml_indented(&self, indent: &str) -> String {
        let i = indent;
        let mut y = String::new();
        let _ = writeln!(y, "{i}version: {}", self.version);
        let _ = writeln!(y, "{i}storage_identifier: {}", scalar(&self.storage_identifier));
        let _ = write!(y, "{i}duration:\n{i}  nanoseconds: {}\n", self.duration_ns);
        let _ = write!(y, "{i}starting_time:\n{i}  nanoseconds_since_epoch: {}\n", self.starting_time_ns);
        let _ = writeln!(y, "{i}message_count: {}", self.message_count);
        if self.topics_with_message_count.is_empty() {
            let _ = writeln!(y, "{i}topics_with_message_count: []");
        } else {
            let _ = writeln!(y, "{i}topics_with_message_count:");
        }
        for t in &self.topics_with_message_count {
            let m = &t.topic_metadata;
            let _ = writeln!(y, "{i}  - topic_metadata:");
            let _ = writeln!(y, "{i}      name: {}", scalar(&m.name));
            let _ = writeln!(y, "{i}      type: {}", scalar(&m.type_name));
            let _ = writeln!(y, "{i}      serialization_format: {}", scalar(&m.serialization_format));
            match &m.offered_qos_profiles {
                OfferedQos::Profiles(p) if p.is_empty() => {
                    let _ = writeln!(y, "{i}      offered_qos_profiles: []");
                }
                OfferedQos::Profiles(p) => {
                    let _ = writeln!(y, "{i}      offered_qos_profiles:");
                    for q in p {
                        y += &q.yaml_entry(&format!("{i}        "));
                    }
                }
                OfferedQos::Text(s) => {
                    let _ = writeln!(y, "{i}      offered_qos_profiles: {}", scalar(s));
                }
            }
            let _ = writeln!(y, "{i}      type_description_hash: {}", scalar(&m.type_description_hash));
            let _ = writeln!(y, "{i}    message_count: {}", t.message_count);
        }
        let _ = writeln!(y, "{i}compression_format: {}", scalar(&self.compression_format));
        let _ = writeln!(y, "{i}compression_mode: {}", scalar(&self.compression_mode));
        if self.relative_file_paths.is_empty() {
            let _ = writeln!(y, "{i}relative_file_paths: []");
        } else {
            let _ = writeln!(y, "{i}relative_file_paths:");
        }
        for p in &self.relative_file_paths {
            let _ = writeln!(y, "{i}  - {}", scalar(p));
        }
        if self.files.is_empty() {
            let _ = writeln!(y, "{i}files: []");
        } else {
            let _ = writeln!(y, "{i}files:");
        }
        for f in &self.files {
            let _ = writeln!(y, "{i}  - path: {}", scalar(&f.path));
            let _ = write!(y, "{i}    starting_time:\n{i}      nanoseconds_since_epoch: {}\n", f.starting_time_ns);
            let _ = write!(y, "{i}    duration:\n{i}      nanoseconds: {}\n", f.duration_ns);
            let _ = writeln!(y, "{i}    message_count: {}", f.message_count);
        }
        if self.custom_data.is_empty() {
            let _ = writeln!(y, "{i}custom_data: ~");
        } else {
            let _ = writeln!(y, "{i}custom_data:");
            for (k, v) in &self.custom_data {
                let _ = writeln!(y, "{i}  {}: {}", scalar(k), scalar(v));
            }
        }
        let _ = writeln!(y, "{i}ros_distro: {}", scalar(&self.ros_distro));
        y
    }

    /// The bare node (the MCAP `rosbag2` record's `serialized_metadata`).
    pub fn to_yaml(&self) -> String {
        self.to_yaml_indented("")
    }

    /// A directory's `metadata.yaml`: the node under `rosbag2_bagfile_information:`.
    pub fn to_metadata_yaml(&self) -> String {
        format!("{WRAPPER_KEY}:\n{}", self.to_yaml_indented("  "))
    }

    /// Decodes a bare BagMetadata node as `rosbag2_storage/yaml.hpp` does (see the module doc).
    pub fn decode(node: &Yaml) -> std::result::Result<Self, String> {
        let version = req(node, "version")?.as_i64().ok_or("version: not an integer")?;
        let storage_identifier = string(req(node, "storage_identifier")?, "storage_identifier")?;
        let duration_ns = u64_of(req(req(node, "duration")?, "nanoseconds")?, "duration.nanoseconds")?;
        let starting_time_ns = u64_of(req(req(node, "starting_time")?, "nanoseconds_since_epoch")?, "starting_time.nanoseconds_since_epoch")?;
        let message_count = u64_of(req(node, "message_count")?, "message_count")?;
        let Yaml::Array(topics) = req(node, "topics_with_message_count")? else {
            return Err("topics_with_message_count: not a list".into());
        };
        let mut topics_with_message_count = Vec::new();
        for (k, t) in topics.iter().enumerate() {
            let at = |e: String| format!("topics_with_message_count[{k}]: {e}");
            let m = req(t, "topic_metadata").map_err(at)?;
            let offered_qos_profiles = if version >= 9 {
                OfferedQos::Profiles(list_from_yaml(req(m, "offered_qos_profiles").map_err(at)?).map_err(at)?)
            } else if version >= 4 {
                OfferedQos::Text(string(req(m, "offered_qos_profiles").map_err(at)?, "offered_qos_profiles").map_err(at)?)
            } else {
                OfferedQos::Profiles(Vec::new())
            };
            let type_description_hash =
                if version >= 7 { string(req(m, "type_description_hash").map_err(at)?, "type_description_hash").map_err(at)? } else { String::new() };
            let topic_metadata = TopicMetadata {
                name: string(req(m, "name").map_err(at)?, "name").map_err(at)?,
                type_name: string(req(m, "type").map_err(at)?, "type").map_err(at)?,
                serialization_format: string(req(m, "serialization_format").map_err(at)?, "serialization_format").map_err(at)?,
                offered_qos_profiles,
                type_description_hash,
            };
            let message_count = u64_of(req(t, "message_count").map_err(at)?, "message_count").map_err(at)?;
            topics_with_message_count.push(TopicInformation { topic_metadata, message_count });
        }
        let Yaml::Array(paths) = req(node, "relative_file_paths")? else {
            return Err("relative_file_paths: not a list".into());
        };
        let relative_file_paths = paths.iter().map(|p| string(p, "relative_file_paths[]")).collect::<std::result::Result<Vec<_>, _>>()?;
        let mut m = Self {
            version,
            storage_identifier,
            duration_ns,
            starting_time_ns,
            message_count,
            topics_with_message_count,
            compression_format: String::new(),
            compression_mode: String::new(),
            relative_file_paths,
            files: Vec::new(),
            custom_data: BTreeMap::new(),
            ros_distro: String::new(),
        };
        if version >= 3 {
            m.compression_format = string(req(node, "compression_format")?, "compression_format")?;
            m.compression_mode = string(req(node, "compression_mode")?, "compression_mode")?;
        }
        if version >= 5 {
            let Yaml::Array(files) = req(node, "files")? else {
                return Err("files: not a list".into());
            };
            for (k, f) in files.iter().enumerate() {
                let at = |e: String| format!("files[{k}]: {e}");
                m.files.push(FileInformation {
                    path: string(req(f, "path").map_err(at)?, "path").map_err(at)?,
                    starting_time_ns: u64_of(req(req(f, "starting_time").map_err(at)?, "nanoseconds_since_epoch").map_err(at)?, "starting_time").map_err(at)?,
                    duration_ns: u64_of(req(req(f, "duration").map_err(at)?, "nanoseconds").map_err(at)?, "duration").map_err(at)?,
                    message_count: u64_of(req(f, "message_count").map_err(at)?, "message_count").map_err(at)?,
                });
            }
        }
        if version >= 6 {
            // yaml-cpp iterates a null node as an empty map.
            match req(node, "custom_data")? {
                Yaml::Null => {}
                Yaml::Hash(h) => {
                    for (k, v) in h {
                        m.custom_data.insert(string(k, "custom_data key")?, string(v, "custom_data value")?);
                    }
                }
                other => return Err(format!("custom_data: {other:?} is not a map")),
            }
        }
        if version >= 8 {
            m.ros_distro = string(req(node, "ros_distro")?, "ros_distro")?;
        }
        Ok(m)
    }

    /// [`decode`](Self::decode) of YAML text holding the bare node.
    pub fn from_yaml(text: &str) -> std::result::Result<Self, String> {
        let docs = YamlLoader::load_from_str(text).map_err(|e| format!("not YAML: {e}"))?;
        Self::decode(docs.first().ok_or("empty YAML")?)
    }
}

/// `node[key]`, which must exist (yaml-cpp throws on a missing key's conversion).
fn req<'a>(node: &'a Yaml, key: &str) -> std::result::Result<&'a Yaml, String> {
    match &node[key] {
        Yaml::BadValue => Err(format!("missing key {key}")),
        v => Ok(v),
    }
}

/// A scalar as text (`as<std::string>`: any scalar, not a null, list or map).
fn string(v: &Yaml, what: &str) -> std::result::Result<String, String> {
    match v {
        Yaml::String(s) | Yaml::Real(s) => Ok(s.clone()),
        Yaml::Integer(i) => Ok(i.to_string()),
        Yaml::Boolean(b) => Ok(b.to_string()),
        other => Err(format!("{what}: {other:?} is not a scalar")),
    }
}

fn u64_of(v: &Yaml, what: &str) -> std::result::Result<u64, String> {
    match v {
        Yaml::Integer(i) => u64::try_from(*i).map_err(|_| format!("{what}: {i} is negative")),
        // Past i64::MAX yaml-rust2 keeps the text.
        Yaml::String(s) | Yaml::Real(s) => s.parse().map_err(|_| format!("{what}: {s:?} is not an unsigned integer")),
        other => Err(format!("{what}: {other:?} is not an unsigned integer")),
    }
}

/// Reads `<dir>/metadata.yaml` (the node under `rosbag2_bagfile_information`).
pub fn read_metadata_yaml(dir: &Path) -> Result<BagMetadata> {
    let path = dir.join(METADATA_FILE);
    let text = std::fs::read_to_string(&path).map_err(|source| Error::Io { path: path.clone(), source })?;
    let bad = |detail: String| Error::Metadata { path: path.clone(), detail };
    let docs = YamlLoader::load_from_str(&text).map_err(|e| bad(format!("not YAML: {e}")))?;
    let root = docs.first().ok_or_else(|| bad("empty".into()))?;
    let node = req(root, WRAPPER_KEY).map_err(bad)?;
    BagMetadata::decode(node).map_err(bad)
}

/// Writes `<dir>/metadata.yaml` atomically: a temporary file in `dir` renamed over it, so a
/// reader, or a recorder killed at any point, sees the old file or the new one. Not synced to
/// the disk (an fsync per closed file stalls the recorder's receive loop on a busy disk).
pub fn write_metadata_yaml(dir: &Path, metadata: &BagMetadata) -> Result<PathBuf> {
    let path = dir.join(METADATA_FILE);
    let tmp = dir.join(format!(".{METADATA_FILE}.tmp"));
    let io = |p: &Path| {
        let p = p.to_path_buf();
        move |source| Error::Io { path: p, source }
    };
    let mut f = std::fs::File::create(&tmp).map_err(io(&tmp))?;
    f.write_all(metadata.to_metadata_yaml().as_bytes()).map_err(io(&tmp))?;
    drop(f);
    std::fs::rename(&tmp, &path).map_err(io(&path))?;
    Ok(path)
}

/// The storage files of a bag: for a directory, those its `metadata.yaml` lists (in order),
/// or without one its `*.mcap` files by name; a file is itself.
pub fn bag_files(path: &Path) -> Result<Vec<PathBuf>> {
    if !path.is_dir() {
        return Ok(vec![path.to_path_buf()]);
    }
    if path.join(METADATA_FILE).exists() {
        let m = read_metadata_yaml(path)?;
        // rosbag2 and rosbags take the file name of each entry.
        return Ok(m.relative_file_paths.iter().map(|p| path.join(Path::new(p).file_name().unwrap_or_default())).collect());
    }
    let io = |source| Error::Io { path: path.to_path_buf(), source };
    let mut files = Vec::new();
    for e in std::fs::read_dir(path).map_err(io)? {
        let p = e.map_err(io)?.path();
        if p.extension().is_some_and(|x| x == "mcap") && p.is_file() {
            files.push(p);
        }
    }
    files.sort();
    Ok(files)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::qos::{History, Reliability};
    use crate::summary::ChannelSummary;

    fn summary(name: &str, start: u64, end: u64, topics: &[(&str, u64)]) -> BagSummary {
        BagSummary {
            path: PathBuf::from("/x").join(name),
            message_count: topics.iter().map(|t| t.1).sum(),
            channels: topics
                .iter()
                .map(|(t, n)| ChannelSummary {
                    topic: (*t).into(),
                    type_name: "std_msgs/msg/String".into(),
                    count: *n,
                    qos: vec![QosProfileInfo::reliable(10)],
                    type_hash: macfn_msgs::schema::type_hash_of("std_msgs/msg/String").unwrap_or_default().into(),
                })
                .collect(),
            start_ns: Some(start),
            end_ns: Some(end),
        }
    }

    #[test]
    fn files_accumulate_counts_times_and_topics() {
        let mut m = BagMetadata::default();
        m.add_file(&summary("run_000.mcap", 100, 250, &[("/a", 3), ("/b", 1)]));
        m.add_file(&summary("run_001.mcap", 300, 400, &[("/a", 2), ("/c", 4)]));
        assert_eq!(m.relative_file_paths, ["run_000.mcap", "run_001.mcap"]);
        assert_eq!(m.message_count, 10);
        assert_eq!((m.starting_time_ns, m.duration_ns), (100, 300));
        assert_eq!(m.files[1], FileInformation { path: "run_001.mcap".into(), starting_time_ns: 300, duration_ns: 100, message_count: 6 });
        let counts: Vec<(&str, u64)> = m.topics_with_message_count.iter().map(|t| (t.topic_metadata.name.as_str(), t.message_count)).collect();
        assert_eq!(counts, [("/a", 5), ("/b", 1), ("/c", 4)]);
    }

    #[test]
    fn bare_and_wrapped_yaml_decode_back() {
        let mut m = BagMetadata::default();
        m.add_file(&summary("run_000.mcap", 100, 250, &[("/a", 3)]));
        m.custom_data.insert("run".into(), "a: b".into());
        if let Some(t) = m.topics_with_message_count.first_mut() {
            let q = QosProfileInfo { history: History::Unknown, depth: 0, reliability: Reliability::BestEffort, ..QosProfileInfo::reliable(0) };
            t.topic_metadata.offered_qos_profiles = OfferedQos::Profiles(vec![q, QosProfileInfo::latched()]);
        }
        let bare = m.to_yaml();
        assert!(bare.starts_with("version: 9\nstorage_identifier: mcap\n"), "{bare}");
        assert!(!bare.contains(WRAPPER_KEY));
        assert_eq!(BagMetadata::from_yaml(&bare), Ok(m.clone()));
        let dir = tempfile::tempdir().unwrap();
        write_metadata_yaml(dir.path(), &m).unwrap();
        assert_eq!(read_metadata_yaml(dir.path()).unwrap(), m);
        assert_eq!(bag_files(dir.path()).unwrap(), [dir.path().join("run_000.mcap")]);
        // An empty bag.
        let empty = BagMetadata::default();
        assert_eq!(BagMetadata::from_yaml(&empty.to_yaml()), Ok(empty));
    }

    #[test]
    fn decoding_follows_the_version_and_names_what_is_missing() {
        let m = BagMetadata::of_file(&summary("f.mcap", 1, 2, &[("/a", 1)]));
        let y = m.to_yaml();
        // The wrapper belongs to metadata.yaml only: the storage record must be bare.
        let wrapped = m.to_metadata_yaml();
        assert_eq!(BagMetadata::from_yaml(&wrapped), Err("missing key version".into()));
        assert_eq!(BagMetadata::from_yaml(&y.replace("ros_distro: jazzy\n", "")), Err("missing key ros_distro".into()));
        // Version 7 has no ros_distro yet.
        let v7 = y.replace("version: 9", "version: 7").replace("ros_distro: jazzy\n", "");
        let v7 = v7
            .replace(&y[y.find("      offered_qos_profiles:").unwrap()..y.find("      type_description_hash").unwrap()], "      offered_qos_profiles: \"\"\n");
        let d = BagMetadata::from_yaml(&v7).unwrap();
        assert_eq!((d.version, d.ros_distro.as_str()), (7, ""));
        assert_eq!(d.topics_with_message_count[0].topic_metadata.offered_qos_profiles, OfferedQos::Text(String::new()));
        assert!(BagMetadata::from_yaml(&y.replace("nanoseconds: 1", "nanoseconds: x")).unwrap_err().contains("duration.nanoseconds"));
    }

    #[test]
    fn scalars_quote_what_yaml_would_read_otherwise() {
        for s in ["", "9", "true", "~", "a: b", "- x", "#c", "x #y", "null", " lead", "1.5", "q\"\n"] {
            let y = format!("k: {}", scalar(s));
            let d = YamlLoader::load_from_str(&y).unwrap();
            assert_eq!(d[0]["k"].as_str(), Some(s), "{y}");
        }
        assert_eq!(scalar("/macfn/task"), "/macfn/task");
        assert_eq!(scalar("RIHS01_ab"), "RIHS01_ab");
    }
}
