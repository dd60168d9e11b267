//! The drop report: per (topic, publisher), the messages received against the DDS sequence
//! numbers, for the whole recording across files. A gap in the numbers is a message lost
//! while recording; on a volatile topic, the numbers below the first one received were
//! published before the recorder matched the publisher (not recorded, not counted as lost).

use std::collections::HashMap;
use std::path::{Path, PathBuf};

use tracing::{info, warn};

use super::{Error, Message, Result, Topic};

/// Messages of one publisher on one topic, against its DDS sequence numbers.
#[derive(Clone, Debug, PartialEq, Eq, serde::Serialize)]
pub struct PublisherStats {
    pub topic: String,
    pub publisher: String,
    pub first_seq: i64,
    pub last_seq: i64,
    pub received: u64,
    /// Sequence numbers skipped between `first_seq` and `last_seq`: messages lost while recording.
    pub missing: u64,
    /// Sequence numbers at or below one already seen (duplicates or reordering).
    pub out_of_order: u64,
    /// `first_seq - 1` on a volatile topic: published before this recorder matched the publisher.
    pub before_first: u64,
}

/// Counts, per (topic, publisher), what arrived against the sequence numbers.
#[derive(Debug, Default)]
pub struct DropCounter {
    stats: HashMap<(usize, String), PublisherStats>,
}

/// Totals of a [`DropCounter`], with its rows sorted by topic and publisher.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct DropReport {
    pub rows: Vec<PublisherStats>,
    pub received: u64,
    pub missing: u64,
    pub out_of_order: u64,
    pub before_first: u64,
}

impl DropCounter {
    /// Counts `m`, received on `topic`.
    pub fn add(&mut self, m: &Message, topic: &Topic) {
        let key = (m.topic, m.publisher.clone());
        let Some(s) = self.stats.get_mut(&key) else {
            let before_first = if topic.latched { 0 } else { (m.seq - 1).max(0) as u64 };
            let s = PublisherStats {
                topic: topic.name.clone(),
                publisher: m.publisher.clone(),
                first_seq: m.seq,
                last_seq: m.seq,
                received: 1,
                missing: 0,
                out_of_order: 0,
                before_first,
            };
            self.stats.insert(key, s);
            return;
        };
        s.received += 1;
        if m.seq > s.last_seq {
            let gap = (m.seq - s.last_seq - 1) as u64;
            if gap > 0 {
                warn!(topic = %topic.name, missing = gap, "recorder missed messages (sequence gap)");
            }
            s.missing += gap;
            s.last_seq = m.seq;
        } else {
            s.out_of_order += 1;
        }
    }

    /// The totals so far.
    pub fn report(&self) -> DropReport {
        let mut rows: Vec<PublisherStats> = self.stats.values().cloned().collect();
        rows.sort_by(|a, b| (&a.topic, &a.publisher).cmp(&(&b.topic, &b.publisher)));
        DropReport {
            received: rows.iter().map(|r| r.received).sum(),
            missing: rows.iter().map(|r| r.missing).sum(),
            out_of_order: rows.iter().map(|r| r.out_of_order).sum(),
            before_first: rows.iter().map(|r| r.before_first).sum(),
            rows,
        }
    }
}

impl DropReport {
    /// The report as JSON; `files`: the bag files of the recording, named in it.
    pub fn to_json(&self, files: &[PathBuf]) -> serde_json::Value {
        serde_json::json!({
            "publishers": self.rows.len(), "received": self.received, "missing": self.missing,
            "out_of_order": self.out_of_order, "before_first": self.before_first, "per_publisher": self.rows,
            "files": files.iter().map(|f| f.display().to_string()).collect::<Vec<_>>(),
        })
    }

    /// Logs the report and writes it as JSON ([`to_json`](Self::to_json)) to `path`.
    pub fn write(&self, path: &Path, files: &[PathBuf]) -> Result<()> {
        for r in self.rows.iter().filter(|r| r.missing > 0 || r.out_of_order > 0) {
            warn!(topic = %r.topic, publisher = %r.publisher, received = r.received, missing = r.missing,
                out_of_order = r.out_of_order, seq = %format!("{}..={}", r.first_seq, r.last_seq), "drop report: publisher lost messages");
        }
        let io = |source| Error::Io { path: path.to_path_buf(), source };
        let json = serde_json::to_vec_pretty(&self.to_json(files)).map_err(|e| io(e.into()))?;
        std::fs::write(path, json).map_err(io)?;
        let (received, missing, odd, before, publishers) = (self.received, self.missing, self.out_of_order, self.before_first, self.rows.len());
        if missing > 0 || odd > 0 {
            warn!(received, missing, out_of_order = odd, publishers, report = %path.display(),
                "drop report: MISSED {missing} messages while recording (by sequence numbers)");
        } else {
            info!(received, publishers, report = %path.display(),
                "drop report: no messages missed (every sequence number from each publisher's first message on was received)");
        }
        if before > 0 {
            info!(
                before_first = before,
                "drop report: {before} messages were published before the recorder matched their publisher (not recorded, not counted as missed)"
            );
        }
        Ok(())
    }
}
