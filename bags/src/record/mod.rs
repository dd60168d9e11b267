//! The recorder's core, with no ROS inside: where each received message is written, when a
//! file ends and the next begins, what is announced when one closes, and the drop report.
//! The recorder node (`macfn record`) only feeds it what its subscriptions deliver.
//!
//! - [`Router`] ([`router`]): the state machine. Inputs: a [`Message`] arrived, time passed
//!   ([`Router::tick`]), the end ([`Router::finish`]), each with the clock readings it may
//!   use ([`Now`]; nothing here reads a clock or sleeps, so tests drive time). Outputs: the
//!   files written, and the `BagEvent::Closed` events to publish on `/macfn/bag`.
//! - [`RecordOptions`] and [`Topic`] ([`options`]): what a recording is set up with.
//! - [`DropCounter`] ([`drops`]): messages received against the DDS sequence numbers.
//! - [`contract_topics`]: the topics of a run's recording, as the contract names them.

mod contract;
mod drops;
mod file;
mod options;
mod router;
#[cfg(test)]
mod tests;

use std::path::PathBuf;
use std::time::{Instant, SystemTime};

use macfn_msgs::payload::EpisodeEvent;

pub use contract::contract_topics;
pub use drops::{DropCounter, DropReport, PublisherStats};
pub use options::{first_free_index, CatchUp, RecordOptions, Topic};
pub use router::{Finished, Router, CATCH_UP_LIMIT, LAST_STEP_GRACE, MAX_HELD, MAX_HOLD};

/// One received message, as the router takes it.
#[derive(Clone, Debug, PartialEq)]
pub struct Message {
    /// Index of its topic in the list the router was opened with.
    pub topic: usize,
    /// CDR with its encapsulation header, written as received.
    pub cdr: Vec<u8>,
    /// Sim-time stamp (ns) of a per-step or clock message (`header.stamp`, `clock`).
    pub stamp: Option<i64>,
    /// The publisher's source timestamp (ns since the epoch), the file's publish time.
    pub publish_ns: Option<u64>,
    /// DDS sequence number, for the drop report.
    pub seq: i64,
    /// The publisher (its GID as text), for the drop report.
    pub publisher: String,
    /// The episode event it carries (messages of the episode topic).
    pub event: Option<EpisodeEvent>,
}

/// The two clocks, read by the caller and passed in with every input.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Now {
    /// Monotonic time: splits by duration, catch-up limits, hold-back, idle flushes.
    pub mono: Instant,
    /// Wall clock (ns since the epoch): the log time of the messages written now.
    pub wall_ns: u64,
}

impl Now {
    /// The system's clocks now.
    pub fn system() -> Self {
        let wall_ns = SystemTime::now().duration_since(SystemTime::UNIX_EPOCH).map_or(0, |d| d.as_nanos() as u64);
        Self { mono: Instant::now(), wall_ns }
    }
}

/// Errors of a recording; each names what is wrong.
#[derive(Debug, thiserror::Error)]
pub enum Error {
    #[error(transparent)]
    Bag(#[from] crate::error::Error),
    #[error("{path}: {source}")]
    Io { path: PathBuf, source: std::io::Error },
    #[error("record options: {field}: {detail}")]
    Options { field: &'static str, detail: String },
    #[error("message of topic #{index}, but the recording has {topics} topics")]
    UnknownTopic { index: usize, topics: usize },
}

pub type Result<T> = std::result::Result<T, Error>;
