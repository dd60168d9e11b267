//! One open file of a recording: a [`BagWriter`] with a channel per written topic, the
//! latched prologue it starts with, and the size `max_bytes` compares (bytes on disk after
//! the last finished chunk plus the open chunk, uncompressed).

use std::path::PathBuf;
use std::time::Instant;

use tracing::info;

use crate::writer::{BagSummary, BagWriter, QosProfileInfo};

use super::{Message, Now, RecordOptions, Result, Topic};

pub(super) struct OpenBag {
    writer: BagWriter,
    pub path: PathBuf,
    /// Channel per topic index; `None` for topics read but not written.
    channels: Vec<Option<u16>>,
    sequences: Vec<u32>,
    pub messages: u64,
    /// Messages of the latched prologue the file started with.
    prologue: u64,
    /// Bytes on disk after the last finished chunk.
    disk_bytes: u64,
    pub opened: Instant,
}

impl OpenBag {
    /// Creates file `index` and writes the latched prologue (`latched`: the newest message of
    /// each publisher on each latched topic, in arrival order), so that the file stands alone.
    pub fn create(opts: &RecordOptions, index: usize, topics: &[Topic], latched: &[&Message], now: Now) -> Result<Self> {
        let path = opts.file_path(index);
        let mut writer = BagWriter::create(&path, opts.writer)?;
        let mut channels = Vec::new();
        for t in topics {
            if !t.write {
                channels.push(None);
                continue;
            }
            let qos = match &t.offered_qos {
                Some(offered) => offered.clone(),
                None if t.latched => vec![QosProfileInfo::latched()],
                None => vec![QosProfileInfo::reliable(opts.depth)],
            };
            channels.push(Some(writer.add_channel_offered(&t.name, &t.type_name, &qos)?));
        }
        info!(file = %path.display(), "recording");
        let mut bag = Self { writer, path, sequences: vec![0; channels.len()], channels, messages: 0, prologue: 0, disk_bytes: 0, opened: now.mono };
        for m in latched {
            bag.write(m, now)?;
        }
        bag.prologue = bag.messages;
        Ok(bag)
    }

    /// Writes `m` with log time `now.wall_ns` (nothing for a topic that is not written).
    pub fn write(&mut self, m: &Message, now: Now) -> Result<()> {
        let Some(channel) = self.channels[m.topic] else { return Ok(()) };
        let seq = self.sequences[m.topic];
        self.sequences[m.topic] = seq.wrapping_add(1);
        self.writer.write(channel, seq, now.wall_ns, m.publish_ns.unwrap_or(now.wall_ns), &m.cdr)?;
        self.messages += 1;
        if self.writer.pending_bytes() == 0 {
            self.chunk_finished(); // the write filled the chunk
        }
        Ok(())
    }

    /// Finishes the open chunk, if any, so that it survives a hard kill.
    pub fn flush(&mut self) -> Result<()> {
        if self.writer.pending_bytes() > 0 {
            self.writer.flush()?;
            self.chunk_finished();
        }
        Ok(())
    }

    fn chunk_finished(&mut self) {
        // On error keep the last known size: the limit is then checked late, never early.
        if let Ok(m) = std::fs::metadata(&self.path) {
            self.disk_bytes = m.len();
        }
    }

    /// What `max_bytes` compares: bytes on disk plus the open chunk (uncompressed).
    pub fn size(&self) -> u64 {
        self.disk_bytes + self.writer.pending_bytes()
    }

    /// Messages received for this file, besides its latched prologue.
    pub fn own_messages(&self) -> u64 {
        self.messages - self.prologue
    }

    /// Writes the summary and closes the file; returns what it holds.
    pub fn close(self) -> Result<BagSummary> {
        let Self { writer, path, messages, .. } = self;
        let summary = writer.finish()?;
        info!(file = %path.display(), messages, "bag closed");
        Ok(summary)
    }
}
