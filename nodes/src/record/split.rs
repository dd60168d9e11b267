//! Where one bag file ends and the next begins: after each command the bridge completes, and
//! at the `--max-bag-size` / `--max-bag-duration` limits.
//!
//! - With a bridge running (episode events seen), a file that passed a limit is cut at the
//!   next episode `end` event, so that every episode lies whole in one file: the reader
//!   assembles episodes per file, and an episode cut in two is lost to it. Without episode
//!   events (no bridge), the file is cut at the limit itself, before the next message.
//! - Cutting at an end stamp E: the next file opens at once (with the latched prologue).
//!   Until the old file is closed, a message stamped at or before E (sim time) still goes to
//!   the old file, anything else to the new one; the agents' answers to the terminal
//!   observations, for one, arrive after the `end` event. The old file is closed when every
//!   per-step topic has reached E (rewards: the last step, E - step), after 300 ms when only
//!   the last step's answers are missing (an aborted episode has none), and after 2 s in any
//!   case (with a warning).
//! - A command's `command_done` goes to the file of the command's last episode, which is
//!   closed as above and announced with `closed_by: command` and the command's number; a
//!   file closed by a split is announced with `closed_by: split` and no command.

use std::{
    collections::{BTreeMap, VecDeque},
    path::{Path, PathBuf},
    time::{Duration, Instant},
};

use anyhow::{Context as _, Result};
use macfn_msgs::payload::{BagEvent, ClosedBy};
use tracing::{info, warn};

use super::{close_bag, open_bag, Item, OpenBag, RecordArgs, Role, TopicSpec};

/// A closed file waits at most this long for the per-step topics to catch up.
const CATCH_UP_LIMIT: Duration = Duration::from_secs(2);
/// ... and this long for the answers to an episode's last step (which may never come).
const LAST_STEP_GRACE: Duration = Duration::from_millis(300);

/// Parses `--max-bag-size`: bytes, or a number with a unit `B`, `kB`/`KB`, `MB`, `GB`, `TB`
/// (powers of 1000), `KiB`, `MiB`, `GiB`, `TiB` (powers of 1024); unit letters in any case.
pub fn parse_size(s: &str) -> Result<u64, String> {
    let t = s.trim();
    let split = t.find(|c: char| !(c.is_ascii_digit() || c == '.')).unwrap_or(t.len());
    let (num, unit) = (&t[..split], t[split..].trim());
    let bad = || format!("{s:?}: not a size (a number of bytes, optionally with a unit: 64MiB, 500kB)");
    if num.is_empty() {
        return Err(bad());
    }
    let factor: u64 = match unit.to_ascii_lowercase().as_str() {
        "" | "b" => 1,
        "kb" => 1_000,
        "mb" => 1_000_000,
        "gb" => 1_000_000_000,
        "tb" => 1_000_000_000_000,
        "kib" => 1 << 10,
        "mib" => 1 << 20,
        "gib" => 1 << 30,
        "tib" => 1 << 40,
        _ => return Err(format!("{s:?}: unknown unit {unit:?} (use bytes, kB, MB, GB, KiB, MiB or GiB)")),
    };
    if let Ok(n) = num.parse::<u64>() {
        return n.checked_mul(factor).ok_or_else(|| format!("{s:?}: too large"));
    }
    let x: f64 = num.parse().map_err(|_| bad())?;
    let bytes = (x * factor as f64).round();
    if !bytes.is_finite() || bytes >= u64::MAX as f64 {
        return Err(format!("{s:?}: too large"));
    }
    Ok(bytes as u64)
}

/// Parses `--max-bag-duration`: non-negative seconds, decimals allowed.
pub fn parse_seconds(s: &str) -> Result<f64, String> {
    match s.trim().parse::<f64>() {
        Ok(x) if x.is_finite() && x >= 0.0 && x < 1e12 => Ok(x),
        _ => Err(format!("{s:?}: not a duration in seconds (a number >= 0, e.g. 600 or 0.5)")),
    }
}

/// One more than the highest NNN of the `<prefix>_NNN.mcap` files in `dir` (0 if none).
fn first_free_index(dir: &Path, prefix: &str) -> Result<usize> {
    let mut next = 0;
    let entries = std::fs::read_dir(dir).with_context(|| format!("cannot list {}", dir.display()))?;
    for entry in entries {
        let name = entry.with_context(|| format!("cannot list {}", dir.display()))?.file_name();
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

/// The split limits of a run; 0 in an option means no limit.
#[derive(Clone, Copy, Debug, Default)]
pub struct Limits {
    pub bytes: Option<u64>,
    pub duration: Option<Duration>,
}

impl Limits {
    pub fn of(args: &RecordArgs) -> Self {
        Self {
            bytes: (args.max_bag_size > 0).then_some(args.max_bag_size),
            duration: (args.max_bag_duration > 0.0).then(|| Duration::from_secs_f64(args.max_bag_duration)),
        }
    }

    /// Whether `bag` is due for a split (cheap: no message text; per message while a split
    /// is pending).
    pub fn is_passed(&self, bag: &OpenBag) -> bool {
        self.bytes.is_some_and(|b| bag.size() >= b) || self.duration.is_some_and(|d| bag.opened.elapsed() >= d)
    }

    /// Why `bag` is due for a split, if it is.
    pub fn passed(&self, bag: &OpenBag) -> Option<String> {
        if let Some(b) = self.bytes.filter(|b| bag.size() >= *b) {
            return Some(format!("size {} B >= --max-bag-size {b} B", bag.size()));
        }
        if let Some(d) = self.duration.filter(|d| bag.opened.elapsed() >= *d) {
            return Some(format!("recorded {:.1?} >= --max-bag-duration {d:.1?}", bag.opened.elapsed()));
        }
        None
    }
}

/// A file that was cut at `end` and closes once the per-step topics caught up.
struct Closing {
    bag: OpenBag,
    /// Sim-time stamp (ns) of the episode end it was cut at; `None`: cut where no episode was.
    end: Option<i64>,
    /// The command that ended with this file; `None` for a split.
    command: Option<u64>,
    since: Instant,
}

/// The open file and the files that are being closed, in order.
pub struct Files<'a> {
    args: &'a RecordArgs,
    specs: &'a [TopicSpec],
    depth: usize,
    step_ns: i64,
    /// Per topic: how far behind the end stamp its last message may be for a file to close
    /// at once (one step for rewards, none for the other per-step topics); `None` for topics
    /// without per-step stamps.
    lag: Vec<Option<i64>>,
    index: usize,
    /// Index of the first file this recorder opened (0, or after an earlier recording's).
    pub first_index: usize,
    pub current: OpenBag,
    closing: VecDeque<Closing>,
    /// Every file closed so far.
    pub closed: Vec<PathBuf>,
    /// Files closed by splits since the last command's close (its `split_files`).
    split_since_command: Vec<String>,
    warned_prologue: bool,
}

impl<'a> Files<'a> {
    /// Opens the first file: index 0, or the one after the highest `<prefix>_NNN.mcap`
    /// already in the output directory (a recorder started again, e.g. for a resumed run,
    /// adds files and never overwrites those of an earlier run).
    pub fn open(args: &'a RecordArgs, specs: &'a [TopicSpec], depth: usize, step_ns: i64, reward_topic: &str) -> Result<Self> {
        let index = first_free_index(&args.out, &args.prefix)?;
        if index > 0 {
            info!(dir = %args.out.display(), index, "bag files of an earlier recording found; numbering on after them");
        }
        let current = open_bag(args, index, specs, depth, &BTreeMap::new())?;
        let lag = specs.iter().map(|s| (s.role == Role::Step).then_some(if s.name == reward_topic { step_ns } else { 0 })).collect();
        Ok(Self {
            args,
            specs,
            depth,
            step_ns,
            lag,
            index,
            first_index: index,
            current,
            closing: VecDeque::new(),
            closed: Vec::new(),
            split_since_command: Vec::new(),
            warned_prologue: false,
        })
    }

    /// Writes `it` (sim-time stamp `stamp` in ns, of the message or of its episode event) to
    /// the file it belongs to; `flush`: finish that file's chunk afterwards. Returns whether
    /// it went to the open file.
    pub fn write(&mut self, it: &Item, stamp: Option<i64>, flush: bool) -> Result<bool> {
        let older = stamp.and_then(|s| self.closing.iter_mut().find(|c| c.end.is_some_and(|e| s <= e)));
        let (bag, current) = match older {
            Some(c) => (&mut c.bag, false),
            None => (&mut self.current, true),
        };
        bag.write(it)?;
        if flush {
            bag.flush()?;
        }
        Ok(current)
    }

    /// A `command_done` (`it`) of `command`, whose last episode ended at `last_end`: written to
    /// that episode's file, which is then closed and announced with `command`.
    pub fn command_done(&mut self, it: &Item, command: u64, last_end: Option<i64>, latched: &BTreeMap<usize, Item>) -> Result<()> {
        if let Some(c) = self.closing.back_mut().filter(|c| c.command.is_none() && c.end.is_some() && c.end == last_end) {
            // Split at the command's last episode end already: that file is the command's.
            c.bag.write(it)?;
            c.command = Some(command);
            return Ok(());
        }
        self.current.write(it)?;
        self.cut(last_end, Some(command), latched, "command done")
    }

    /// Cuts the open file at `end` (see the module doc): opens the next one, with the latched
    /// prologue, and queues the old one for closing.
    pub fn cut(&mut self, end: Option<i64>, command: Option<u64>, latched: &BTreeMap<usize, Item>, why: &str) -> Result<()> {
        self.index += 1;
        let next = open_bag(self.args, self.index, self.specs, self.depth, latched)?;
        let old = std::mem::replace(&mut self.current, next);
        info!(file = %old.path.display(), next = %self.current.path.display(), reason = why, "starting the next bag file");
        if !self.warned_prologue && Limits::of(self.args).bytes.is_some_and(|b| self.current.size() >= b) {
            self.warned_prologue = true;
            warn!(
                prologue_bytes = self.current.size(),
                max_bag_size = self.args.max_bag_size,
                "the latched messages alone (task, policies, statuses) pass --max-bag-size: every file will hold one episode"
            );
        }
        self.closing.push_back(Closing { bag: old, end, command, since: Instant::now() });
        Ok(())
    }

    /// Every per-step topic's last stamp is at most its lag (plus `extra`) behind `end`.
    fn reached(&self, end: i64, last_stamp: &[Option<i64>], extra: i64) -> bool {
        // A topic that never carried a message has nothing to wait for.
        self.lag.iter().zip(last_stamp).all(|(lag, l)| match (lag, l) {
            (Some(lag), Some(l)) => *l >= end - lag - extra,
            _ => true,
        })
    }

    /// Closes the files whose topics caught up (all of them if `force`); returns the events
    /// to announce, in file order.
    pub fn close_ready(&mut self, last_stamp: &[Option<i64>], force: bool) -> Result<Vec<BagEvent>> {
        let mut events = Vec::new();
        while let Some(c) = self.closing.front() {
            let waited = c.since.elapsed();
            let ready = match c.end {
                None => true,
                Some(e) => {
                    self.reached(e, last_stamp, 0) || (waited >= LAST_STEP_GRACE && self.reached(e, last_stamp, self.step_ns)) || waited >= CATCH_UP_LIMIT
                }
            };
            if !(ready || force) {
                break;
            }
            let Some(c) = self.closing.pop_front() else { break };
            if let Some(e) = c.end.filter(|e| !self.reached(*e, last_stamp, self.step_ns)) {
                warn!(file = %c.bag.path.display(), end_stamp_ns = e, "closing the bag although some topics did not reach the last episode's end stamp");
            }
            let (path, messages) = close_bag(c.bag)?;
            self.closed.push(path.clone());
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

    /// Finishes the open chunk of every file.
    pub fn flush_all(&mut self) -> Result<()> {
        self.current.flush()?;
        for c in &mut self.closing {
            c.bag.flush()?;
        }
        Ok(())
    }

    /// Closes every file; returns the events of the queued ones and the open file's path and
    /// message count.
    pub fn finish(mut self, last_stamp: &[Option<i64>]) -> Result<(Vec<BagEvent>, PathBuf, u64, Vec<PathBuf>)> {
        let events = self.close_ready(last_stamp, true)?;
        let (path, messages) = close_bag(self.current)?;
        self.closed.push(path.clone());
        Ok((events, path, messages, self.closed))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn sizes_parse_with_si_and_iec_units() {
        assert_eq!(parse_size("0"), Ok(0));
        assert_eq!(parse_size("4096"), Ok(4096));
        assert_eq!(parse_size("64MiB"), Ok(64 << 20));
        assert_eq!(parse_size("64 mib"), Ok(64 << 20));
        assert_eq!(parse_size("512KiB"), Ok(512 << 10));
        assert_eq!(parse_size("1GiB"), Ok(1 << 30));
        assert_eq!(parse_size("500kB"), Ok(500_000));
        assert_eq!(parse_size("20MB"), Ok(20_000_000));
        assert_eq!(parse_size("1.5GB"), Ok(1_500_000_000));
        assert_eq!(parse_size("1.5KiB"), Ok(1536));
        assert_eq!(parse_size("10B"), Ok(10));
        assert!(parse_size("64XB").unwrap_err().contains("unknown unit"));
        assert!(parse_size("MiB").unwrap_err().contains("not a size"));
        assert!(parse_size("-5").unwrap_err().contains("not a size"));
        assert!(parse_size("1.2.3MB").unwrap_err().contains("not a size"));
        assert!(parse_size("20000000TiB").unwrap_err().contains("too large"));
        assert!(parse_size("99999999999999999999").unwrap_err().contains("too large"));
    }

    #[test]
    fn numbering_goes_on_after_existing_files() -> Result<()> {
        let dir = std::env::temp_dir().join(format!("macfn-record-index-{}", std::process::id()));
        std::fs::create_dir_all(&dir)?;
        assert_eq!(first_free_index(&dir, "run")?, 0);
        for f in ["run_000.mcap", "run_007.mcap", "run_drops.json", "run_x.mcap", "other_020.mcap", "run_1000.mcap.bak"] {
            std::fs::write(dir.join(f), b"")?;
        }
        assert_eq!(first_free_index(&dir, "run")?, 8);
        assert_eq!(first_free_index(&dir, "other")?, 21);
        assert_eq!(first_free_index(&dir, "ru")?, 0);
        std::fs::remove_dir_all(&dir)?;
        Ok(())
    }

    #[test]
    fn durations_parse_as_seconds() {
        assert_eq!(parse_seconds("600"), Ok(600.0));
        assert_eq!(parse_seconds("0.5"), Ok(0.5));
        assert_eq!(parse_seconds("0"), Ok(0.0));
        assert!(parse_seconds("-1").is_err());
        assert!(parse_seconds("inf").is_err());
        assert!(parse_seconds("10s").is_err());
    }
}
