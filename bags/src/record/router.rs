//! [`Router`]: the recorder's rotation as a state machine. It is fed the messages as they
//! arrive ([`Router::message`]), the passing of time ([`Router::tick`]) and the end
//! ([`Router::finish`]), each with the clock readings ([`Now`]) it may use, writes every
//! message to the file it belongs to, and returns the [`BagEvent`]s to announce.
//!
//! - A new file starts after each command the bridge completes (`command_done`) and, with
//!   `max_bytes` / `max_duration`, when the open file passed a limit: with a bridge running
//!   (episode events seen), at the next episode `end` event, so that every episode lies whole
//!   in one file; without episode events, right after the message that passed it.
//! - Hold-back: while the open file waits for an episode end to split, stamped messages are
//!   held (topics are not ordered against each other, so the next episode's first messages
//!   can arrive before this episode's `end`); the `end` then routes them by stamp. A message
//!   that a file being closed takes (below) is written there at once, never held. Held
//!   longer than [`MAX_HOLD`] (or more than [`MAX_HELD`]), they are written where they belong
//!   now.
//! - Cutting at an end stamp E: the next file opens at once, with the latched prologue. Until
//!   the old file is closed, a message stamped at or before E (sim time) still goes to the old
//!   file, anything else to the new one; the agents' answers to the terminal observations,
//!   for one, arrive after the `end` event. The old file is closed when every per-step topic
//!   has reached E ([`CatchUp`]), after [`LAST_STEP_GRACE`] when only the last step's answers
//!   are missing (an aborted episode has none), and after [`CATCH_UP_LIMIT`] in any case.
//! - A command's `command_done` goes to the file of the command's last episode, which is
//!   closed as above and announced with `closed_by: command`, the command's number and the
//!   files closed by splits since the previous command (`split_files`); a file closed by a
//!   split is announced with `closed_by: split` and no command.
//! - The open chunks are finished after every episode end and after `flush_idle` without
//!   messages, so a hard kill loses at most the episode in progress.
//! - The output directory is one rosbag2 bag: its `metadata.yaml` lists every closed file
//!   (with its counts and times), written at open and rewritten atomically as each file
//!   closes, so a killed recorder leaves a directory that rosbag2 and rosbags open (the file
//!   open at the kill is not listed). A recorder started again on the directory keeps the
//!   files an earlier one listed and adds its own.

use std::collections::{BTreeMap, VecDeque};
use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};

use macfn_msgs::payload::{BagEvent, ClosedBy, EpisodeEvent};
use tracing::{info, warn};

use crate::metadata::{read_metadata_yaml, write_metadata_yaml, BagMetadata, METADATA_FILE};

use super::drops::{DropCounter, DropReport};
use super::file::OpenBag;
use super::options::{first_free_index, CatchUp, RecordOptions, Topic};
use super::{Error, Message, Now, Result};

/// A closed file waits at most this long for the per-step topics to catch up.
pub const CATCH_UP_LIMIT: Duration = Duration::from_secs(2);
/// ... and this long for the answers to an episode's last step (which may never come).
pub const LAST_STEP_GRACE: Duration = Duration::from_millis(300);
/// Bound of the messages held back for a pending split (about 20 s of 16 agents at 200 Hz).
pub const MAX_HELD: usize = 200_000;
/// Longest a pending split holds messages back.
pub const MAX_HOLD: Duration = Duration::from_secs(2);

/// A file that was cut at `end` and closes once the per-step topics caught up.
struct Closing {
    bag: OpenBag,
    /// Sim-time stamp (ns) of the episode end it was cut at; `None`: cut where no episode was.
    end: Option<i64>,
    /// The command that ended with this file; `None` for a split.
    command: Option<u64>,
    since: Instant,
}

/// What [`Router::finish`] leaves.
#[derive(Debug)]
pub struct Finished {
    /// `closed` events of the files that were still closing, in file order.
    pub events: Vec<BagEvent>,
    /// The file that was open (closed now, not announced) and its message count.
    pub last: PathBuf,
    pub messages: u64,
    /// Every file of the recording, in order.
    pub files: Vec<PathBuf>,
    pub drops: DropReport,
    /// Where the drop report goes ([`RecordOptions::drops_report_path`]).
    pub drops_path: PathBuf,
}

/// The recorder's files and where each message goes; see the module doc.
pub struct Router {
    opts: RecordOptions,
    topics: Vec<Topic>,
    /// Per topic: how far behind the end stamp its newest stamp may be for a file to close
    /// at once; `None` for topics without per-step stamps.
    lag: Vec<Option<i64>>,
    index: usize,
    first_index: usize,
    current: OpenBag,
    closing: VecDeque<Closing>,
    /// Every file closed so far.
    closed: Vec<PathBuf>,
    /// Files closed by splits since the last command's close (its `split_files`).
    split_since_command: Vec<String>,
    warned_prologue: bool,
    drops: DropCounter,
    /// The newest message of each publisher on each latched topic, with its arrival number:
    /// what a late-joining reader of a transient-local topic gets (one per writer, so a
    /// stranger's message cannot displace the run's own), the prologue of the next file.
    latched: BTreeMap<(usize, String), (u64, Message)>,
    /// Messages on latched topics so far (their arrival numbers).
    latched_arrivals: u64,
    /// Per topic, the newest sim-time stamp received (ns).
    last_stamp: Vec<Option<i64>>,
    last_end: Option<i64>,
    /// Episode events seen: splits wait for episode ends.
    bridge_seen: bool,
    last_message: Instant,
    /// Stamped messages (with their stamps) held back while a split waits for an episode end.
    held: Vec<(Message, i64)>,
    held_since: Instant,
    /// The directory's rosbag2 metadata: every closed file.
    bag: BagMetadata,
}

impl Router {
    /// Validates the options and opens the first file: index 0, or the one after the highest
    /// `<prefix>_NNN.mcap` already in the output directory (a recorder started again, e.g. for
    /// a resumed run, adds files and never overwrites those of an earlier run).
    pub fn open(opts: RecordOptions, topics: Vec<Topic>, now: Now) -> Result<Self> {
        opts.validate()?;
        let index = first_free_index(&opts.out, &opts.prefix)?;
        if index > 0 {
            info!(dir = %opts.out.display(), index, "bag files of an earlier recording found; numbering on after them");
        }
        let bag = match opts.out.join(METADATA_FILE).exists() {
            true => match read_metadata_yaml(&opts.out) {
                Ok(m) => m,
                Err(e) => {
                    warn!(error = %e, "the bag directory's metadata.yaml is unreadable; rewriting it with this recording's files only");
                    BagMetadata::default()
                }
            },
            false => BagMetadata::default(),
        };
        write_metadata_yaml(&opts.out, &bag)?;
        let current = OpenBag::create(&opts, index, &topics, &[], now)?;
        let lag = topics
            .iter()
            .map(|t| match t.catch_up {
                CatchUp::No => None,
                CatchUp::ToEnd => Some(0),
                CatchUp::ToLastStep => Some(opts.step_ns),
            })
            .collect();
        Ok(Self {
            lag,
            index,
            first_index: index,
            current,
            closing: VecDeque::new(),
            closed: Vec::new(),
            split_since_command: Vec::new(),
            warned_prologue: false,
            drops: DropCounter::default(),
            latched: BTreeMap::new(),
            latched_arrivals: 0,
            last_stamp: vec![None; topics.len()],
            last_end: None,
            bridge_seen: false,
            last_message: now.mono,
            held: Vec::new(),
            held_since: now.mono,
            bag,
            opts,
            topics,
        })
    }

    /// The open file.
    pub fn current_path(&self) -> &Path {
        &self.current.path
    }

    /// The directory's rosbag2 metadata as last written (the closed files).
    pub fn metadata(&self) -> &BagMetadata {
        &self.bag
    }

    /// Index of the first file this router opened (0, or after an earlier recording's).
    pub fn first_index(&self) -> usize {
        self.first_index
    }

    /// Messages held back for a pending split.
    pub fn held(&self) -> usize {
        self.held.len()
    }

    /// The latched prologue of the next file, in arrival order.
    fn prologue(&self) -> Vec<&Message> {
        let mut newest: Vec<&(u64, Message)> = self.latched.values().collect();
        newest.sort_by_key(|(arrival, _)| *arrival);
        newest.into_iter().map(|(_, m)| m).collect()
    }

    /// Files cut but not yet closed (waiting for their topics to catch up).
    pub fn closing(&self) -> usize {
        self.closing.len()
    }

    /// A message arrived: counts it, writes it (or holds it back), splits if due, and closes
    /// the files whose topics caught up; returns their events.
    pub fn message(&mut self, m: Message, now: Now) -> Result<Vec<BagEvent>> {
        let Some(topic) = self.topics.get(m.topic) else {
            return Err(Error::UnknownTopic { index: m.topic, topics: self.topics.len() });
        };
        self.last_message = now.mono;
        self.drops.add(&m, topic);
        if topic.latched {
            self.latched_arrivals += 1;
            self.latched.insert((m.topic, m.publisher.clone()), (self.latched_arrivals, m.clone()));
        }
        if let Some(s) = m.stamp {
            let l = &mut self.last_stamp[m.topic];
            *l = Some(l.map_or(s, |l| l.max(s)));
        }
        match &m.event {
            Some(EpisodeEvent::CommandDone { command, .. }) => {
                self.bridge_seen = true;
                let command = *command;
                self.release(None, now)?;
                self.command_done(&m, command, now)?;
            }
            Some(EpisodeEvent::End { stamp, .. }) => {
                self.bridge_seen = true;
                let end = stamp.as_nanos();
                self.last_end = Some(end);
                // Flushed: a hard kill from here on loses at most the next episode.
                let current = self.write(&m, Some(end), true, now)?;
                // Held messages of this episode go to its file before the cut.
                self.release(Some(end), now)?;
                if let Some(why) = self.passed(now).filter(|_| current) {
                    self.cut(Some(end), None, &why, now)?;
                }
                self.release(None, now)?;
            }
            Some(EpisodeEvent::Start { stamp, .. }) => {
                self.bridge_seen = true;
                let stamp = stamp.as_nanos();
                self.write(&m, Some(stamp), false, now)?;
            }
            None => match m.stamp {
                // Held: a stamp that a closing file takes is decided already.
                Some(stamp) if self.bridge_seen && self.is_passed(now) && !self.closing_takes(stamp) => {
                    if self.held.is_empty() {
                        self.held_since = now.mono;
                    }
                    self.held.push((m, stamp));
                    if self.held.len() > MAX_HELD || now.mono.saturating_duration_since(self.held_since) > MAX_HOLD {
                        // No episode end is coming (the bridge stopped mid-episode?):
                        // write what is held where it belongs now.
                        warn!(held = self.held.len(), "a split waited too long for an episode end; writing the held messages");
                        self.release(None, now)?;
                    }
                }
                stamp => {
                    let current = self.write(&m, stamp, false, now)?;
                    // No episodes to wait for: split at the limit itself.
                    if current && !self.bridge_seen && self.current.own_messages() > 0 {
                        if let Some(why) = self.passed(now) {
                            self.cut(None, None, &why, now)?;
                        }
                    }
                }
            },
        }
        self.close_ready(now, false)
    }

    /// Time passed without a message: finishes the open chunks after `flush_idle` of quiet,
    /// and closes the files whose topics caught up (or waited long enough); returns their events.
    pub fn tick(&mut self, now: Now) -> Result<Vec<BagEvent>> {
        if self.opts.flush_idle.is_some_and(|d| now.mono.saturating_duration_since(self.last_message) >= d) {
            self.current.flush()?;
            for c in &mut self.closing {
                c.bag.flush()?;
            }
        }
        self.close_ready(now, false)
    }

    /// The end: writes what is held, closes every file, and returns the events of those that
    /// were closing (the open one is closed without an event) with the drop report.
    pub fn finish(mut self, now: Now) -> Result<Finished> {
        self.release(None, now)?;
        let events = self.close_ready(now, true)?;
        let summary = self.current.close()?;
        let (last, messages) = (summary.path.clone(), summary.message_count);
        self.closed.push(last.clone());
        self.bag.add_file(&summary);
        write_metadata_yaml(&self.opts.out, &self.bag)?;
        Ok(Finished { events, last, messages, drops: self.drops.report(), drops_path: self.opts.drops_report_path(self.first_index), files: self.closed })
    }

    /// Whether the open file is due for a split (cheap: per message while a split is pending).
    fn is_passed(&self, now: Now) -> bool {
        let recorded = now.mono.saturating_duration_since(self.current.opened);
        self.opts.max_bytes.is_some_and(|b| self.current.size() >= b) || self.opts.max_duration.is_some_and(|d| recorded >= d)
    }

    /// Why the open file is due for a split, if it is.
    fn passed(&self, now: Now) -> Option<String> {
        let size = self.current.size();
        if let Some(b) = self.opts.max_bytes.filter(|b| size >= *b) {
            return Some(format!("size {size} B >= max bag size {b} B"));
        }
        let recorded = now.mono.saturating_duration_since(self.current.opened);
        if let Some(d) = self.opts.max_duration.filter(|d| recorded >= *d) {
            return Some(format!("recorded {recorded:.1?} >= max bag duration {d:.1?}"));
        }
        None
    }

    /// Writes `m` (sim-time stamp `stamp` in ns, of the message or of its episode event) to
    /// the file it belongs to; `flush`: finish that file's chunk afterwards. Returns whether
    /// it went to the open file.
    fn write(&mut self, m: &Message, stamp: Option<i64>, flush: bool, now: Now) -> Result<bool> {
        let older = stamp.and_then(|s| self.closing.iter_mut().find(|c| c.end.is_some_and(|e| s <= e)));
        let (bag, current) = match older {
            Some(c) => (&mut c.bag, false),
            None => (&mut self.current, true),
        };
        bag.write(m, now)?;
        if flush {
            bag.flush()?;
        }
        Ok(current)
    }

    /// Whether a file being closed takes messages stamped `stamp` (at or before its end).
    fn closing_takes(&self, stamp: i64) -> bool {
        self.closing.iter().any(|c| c.end.is_some_and(|e| stamp <= e))
    }

    /// Writes the held messages with stamps up to `until` (all of them if `None`), in arrival
    /// order, each to the file its stamp belongs to; keeps the others held.
    fn release(&mut self, until: Option<i64>, now: Now) -> Result<()> {
        let mut keep = Vec::new();
        for (m, stamp) in std::mem::take(&mut self.held) {
            if until.is_some_and(|u| stamp > u) {
                keep.push((m, stamp));
            } else {
                self.write(&m, Some(stamp), false, now)?;
            }
        }
        self.held = keep;
        Ok(())
    }

    /// A `command_done` (`m`) of `command`: written to the file of the command's last episode,
    /// which is then closed and announced with `command`.
    fn command_done(&mut self, m: &Message, command: u64, now: Now) -> Result<()> {
        let last_end = self.last_end;
        if let Some(c) = self.closing.back_mut().filter(|c| c.command.is_none() && c.end.is_some() && c.end == last_end) {
            // Split at the command's last episode end already: that file is the command's.
            c.bag.write(m, now)?;
            c.command = Some(command);
            return Ok(());
        }
        self.current.write(m, now)?;
        self.cut(last_end, Some(command), "command done", now)
    }

    /// Cuts the open file at `end`: opens the next one, with the latched prologue, and queues
    /// the old one for closing.
    fn cut(&mut self, end: Option<i64>, command: Option<u64>, why: &str, now: Now) -> Result<()> {
        self.index += 1;
        let next = OpenBag::create(&self.opts, self.index, &self.topics, &self.prologue(), now)?;
        let old = std::mem::replace(&mut self.current, next);
        info!(file = %old.path.display(), next = %self.current.path.display(), reason = why, "starting the next bag file");
        if let Some(b) = self.opts.max_bytes.filter(|b| !self.warned_prologue && self.current.size() >= *b) {
            self.warned_prologue = true;
            warn!(
                prologue_bytes = self.current.size(),
                max_bag_size = b,
                "the latched messages alone (task, policies, statuses) pass the max bag size: every file will hold one episode"
            );
        }
        self.closing.push_back(Closing { bag: old, end, command, since: now.mono });
        Ok(())
    }

    /// Every per-step topic's newest stamp is at most its lag (plus `extra`) behind `end`.
    fn reached(&self, end: i64, extra: i64) -> bool {
        // A topic that never carried a message has nothing to wait for.
        self.lag.iter().zip(&self.last_stamp).all(|(lag, l)| match (lag, l) {
            (Some(lag), Some(l)) => *l >= end - lag - extra,
            _ => true,
        })
    }

    /// Closes the files whose topics caught up (all of them if `force`); returns the events
    /// to announce, in file order.
    fn close_ready(&mut self, now: Now, force: bool) -> Result<Vec<BagEvent>> {
        let mut events = Vec::new();
        while let Some(c) = self.closing.front() {
            let waited = now.mono.saturating_duration_since(c.since);
            let step = self.opts.step_ns;
            let ready = match c.end {
                None => true,
                Some(e) => self.reached(e, 0) || (waited >= LAST_STEP_GRACE && self.reached(e, step)) || waited >= CATCH_UP_LIMIT,
            };
            if !(ready || force) {
                break;
            }
            let Some(c) = self.closing.pop_front() else { break };
            if let Some(e) = c.end.filter(|e| !self.reached(*e, step)) {
                warn!(file = %c.bag.path.display(), end_stamp_ns = e, "closing the bag although some topics did not reach the last episode's end stamp");
            }
            let summary = c.bag.close()?;
            let (path, messages) = (summary.path.clone(), summary.message_count);
            self.closed.push(path.clone());
            // Listed before it is announced: a reader told of the file finds it in the bag.
            self.bag.add_file(&summary);
            write_metadata_yaml(&self.opts.out, &self.bag)?;
            let path = path.display().to_string();
            let event = match c.command {
                Some(command) => BagEvent::Closed {
                    path,
                    closed_by: ClosedBy::Command,
                    command: Some(command),
                    messages,
                    split_files: std::mem::take(&mut self.split_since_command),
                },
                None => {
                    self.split_since_command.push(path.clone());
                    BagEvent::Closed { path, closed_by: ClosedBy::Split, command: None, messages, split_files: Vec::new() }
                }
            };
            events.push(event);
        }
        Ok(events)
    }
}
