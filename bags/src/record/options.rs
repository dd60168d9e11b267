//! What a recording is set up with: [`RecordOptions`] (where the files go, how they are
//! written, when they split) and the [`Topic`]s it records, plain data checked by
//! [`RecordOptions::validate`]. File names: `<prefix>_<NNN>.mcap`, numbered on after the files
//! an earlier recording left in the directory ([`first_free_index`]). The directory is a
//! rosbag2 bag: its `metadata.yaml` lists the closed files ([`crate::metadata`]).

use std::path::{Path, PathBuf};
use std::time::Duration;

use crate::qos::QosProfileInfo;
use crate::writer::WriterOptions;

use super::{Error, Result};

/// How a recording writes and splits its files.
#[derive(Clone, Debug, PartialEq)]
pub struct RecordOptions {
    /// Directory of the files (must exist): the rosbag2 bag directory, with `metadata.yaml`.
    pub out: PathBuf,
    /// File name prefix: `<prefix>_<NNN>.mcap`; no path separator (the numbering looks in `out` only).
    pub prefix: String,
    /// Compression and chunk size of every file.
    pub writer: WriterOptions,
    /// Start a new file once the open one holds this many bytes (on disk plus its open chunk).
    pub max_bytes: Option<u64>,
    /// Start a new file once the open one has been recorded this long (monotonic time).
    pub max_duration: Option<Duration>,
    /// Finish the open chunks when no message arrived for this long.
    pub flush_idle: Option<Duration>,
    /// QoS depth written with the channels of volatile topics.
    pub depth: u32,
    /// Sim-time length of one step (ns): an episode's last rewards are one step behind its end.
    pub step_ns: i64,
}

/// Whose stamps a file cut at an episode end waits for before it closes.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum CatchUp {
    /// Not waited for (no per-step stamps).
    No,
    /// Its newest stamp must reach the episode's end stamp (states, observations, actions).
    ToEnd,
    /// Its newest stamp must reach the end stamp less one step (rewards: none at the terminal observation).
    ToLastStep,
}

/// One topic of a recording; messages name it by its index in the list given to the router.
#[derive(Clone, Debug, PartialEq)]
pub struct Topic {
    pub name: String,
    /// ROS type name (`sensor_msgs/msg/JointState`); must have a schema in `macfn-msgs`.
    pub type_name: String,
    /// Transient-local: its newest message starts every file (the latched prologue).
    pub latched: bool,
    /// Written to the files (`false`: only read, e.g. the episode topic for rotation).
    pub write: bool,
    pub catch_up: CatchUp,
    /// The QoS profiles its publishers offered, written with its channel (rosbag2 stores
    /// them so that a replay offers the same); `None`: the contract's QoS (latched, or
    /// reliable with [`RecordOptions::depth`]).
    pub offered_qos: Option<Vec<QosProfileInfo>>,
}

impl RecordOptions {
    /// Files `run_NNN.mcap` in `out`, the default writer, no size/duration/idle limits,
    /// channel depth `depth`, steps of `step_ns`.
    pub fn new(out: impl Into<PathBuf>, depth: u32, step_ns: i64) -> Self {
        Self { out: out.into(), prefix: "run".into(), writer: WriterOptions::default(), max_bytes: None, max_duration: None, flush_idle: None, depth, step_ns }
    }

    /// Checks what the types cannot: a prefix without directories, limits that are not 0 (`None` is no limit), a positive step.
    pub fn validate(&self) -> Result<()> {
        let bad = |field: &'static str, detail: String| Err(Error::Options { field, detail });
        if self.prefix.contains(std::path::is_separator) {
            return bad("prefix", format!("{:?}: a file name prefix, without a path separator (put directories in the output directory)", self.prefix));
        }
        if self.max_bytes == Some(0) {
            return bad("max_bytes", "0: give None for no limit".into());
        }
        if self.max_duration == Some(Duration::ZERO) {
            return bad("max_duration", "0: give None for no limit".into());
        }
        if self.flush_idle == Some(Duration::ZERO) {
            return bad("flush_idle", "0: give None to flush only by size and at episode ends".into());
        }
        if self.step_ns <= 0 {
            return bad("step_ns", format!("{}: must be positive", self.step_ns));
        }
        Ok(())
    }

    /// Path of file `index`.
    pub fn file_path(&self, index: usize) -> PathBuf {
        self.out.join(format!("{}_{index:03}.mcap", self.prefix))
    }

    /// Where the drop report of a recording whose first file is `first_index` goes:
    /// `<prefix>_drops.json`, or `<prefix>_drops_<NNN>.json` after an earlier recording's files.
    pub fn drops_report_path(&self, first_index: usize) -> PathBuf {
        let name = match first_index {
            0 => format!("{}_drops.json", self.prefix),
            n => format!("{}_drops_{n:03}.json", self.prefix),
        };
        self.out.join(name)
    }
}

/// One more than the highest NNN of the `<prefix>_NNN.mcap` files in `dir` (0 if none).
pub fn first_free_index(dir: &Path, prefix: &str) -> Result<usize> {
    let io = |source| Error::Io { path: dir.to_path_buf(), source };
    let mut next = 0;
    for entry in std::fs::read_dir(dir).map_err(io)? {
        let name = entry.map_err(io)?.file_name();
        let index = name
            .to_str()
            .and_then(|n| n.strip_prefix(prefix)?.strip_prefix('_')?.strip_suffix(".mcap"))
            .filter(|d| !d.is_empty() && d.bytes().all(|b| b.is_ascii_digit()))
            .and_then(|d| d.parse::<usize>().ok());
        if let Some(i) = index {
            next = next.max(i.saturating_add(1));
        }
    }
    Ok(next)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn options(dir: &Path) -> RecordOptions {
        RecordOptions::new(dir, 10, 50_000_000)
    }

    #[test]
    fn numbering_goes_on_after_existing_files() -> Result<()> {
        let dir = tempfile::tempdir().map_err(|source| Error::Io { path: "tempdir".into(), source })?;
        let dir = dir.path();
        assert_eq!(first_free_index(dir, "run")?, 0);
        for f in ["run_000.mcap", "run_007.mcap", "run_drops.json", "run_x.mcap", "other_020.mcap", "run_1000.mcap.bak"] {
            std::fs::write(dir.join(f), b"").map_err(|source| Error::Io { path: dir.join(f), source })?;
        }
        assert_eq!(first_free_index(dir, "run")?, 8);
        assert_eq!(first_free_index(dir, "other")?, 21);
        assert_eq!(first_free_index(dir, "ru")?, 0);
        assert!(matches!(first_free_index(&dir.join("missing"), "run"), Err(Error::Io { .. })));
        Ok(())
    }

    #[test]
    fn names_and_validation() {
        let o = options(Path::new("/b"));
        assert_eq!(o.validate().ok(), Some(()));
        assert_eq!(o.file_path(7), Path::new("/b/run_007.mcap"));
        assert_eq!(o.drops_report_path(0), Path::new("/b/run_drops.json"));
        assert_eq!(o.drops_report_path(3), Path::new("/b/run_drops_003.json"));
        let field = |o: RecordOptions| match o.validate() {
            Err(Error::Options { field, .. }) => field,
            r => panic!("expected an options error, got {r:?}"),
        };
        assert_eq!(field(RecordOptions { prefix: "a/b".into(), ..options(Path::new("/b")) }), "prefix");
        assert_eq!(field(RecordOptions { max_bytes: Some(0), ..options(Path::new("/b")) }), "max_bytes");
        assert_eq!(field(RecordOptions { max_duration: Some(Duration::ZERO), ..options(Path::new("/b")) }), "max_duration");
        assert_eq!(field(RecordOptions { flush_idle: Some(Duration::ZERO), ..options(Path::new("/b")) }), "flush_idle");
        assert_eq!(field(RecordOptions { step_ns: 0, ..options(Path::new("/b")) }), "step_ns");
    }
}
