//! The router message by message, on real files in a temporary directory, with time passed
//! in: each test plays what the recorder node would feed it and reads the files back.

use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};

use macfn_msgs::payload::{ActMode, BagEvent, ClosedBy, EpisodeEvent, EpisodeStatus};
use macfn_msgs::{cdr, StringMsg, Time};

use super::*;
use crate::writer::{Compression, WriterOptions};

/// Sim-time step (ns).
const STEP: i64 = 100;
// Topic indices of `topics()`.
const TASK: usize = 0;
const EPISODE: usize = 1;
const OBS: usize = 2;
const ACT: usize = 3;
const REWARD: usize = 4;
const STATUS: usize = 5;
const NOTE: usize = 6;

fn topics() -> Vec<Topic> {
    let t = |name: &str, latched: bool, catch_up: CatchUp| Topic {
        name: name.into(),
        type_name: "std_msgs/msg/String".into(),
        latched,
        write: true,
        catch_up,
        offered_qos: None,
    };
    vec![
        t("/task", true, CatchUp::No),
        t("/episode", false, CatchUp::No),
        t("/obs", false, CatchUp::ToEnd),
        t("/act", false, CatchUp::ToEnd),
        t("/reward", false, CatchUp::ToLastStep),
        t("/status", true, CatchUp::No),
        t("/note", false, CatchUp::No),
    ]
}

fn io(path: &Path) -> impl Fn(std::io::Error) -> Error + '_ {
    move |source| Error::Io { path: path.to_path_buf(), source }
}

/// A router on a temporary directory; time is `t0` plus the milliseconds each call names.
struct Rig {
    dir: tempfile::TempDir,
    t0: Instant,
    seq: Vec<i64>,
    router: Router,
}

impl Rig {
    fn new(set: impl FnOnce(&mut RecordOptions)) -> Result<Self> {
        let dir = tempfile::tempdir().map_err(io(Path::new("tempdir")))?;
        let mut opts =
            RecordOptions { writer: WriterOptions { compression: Compression::None, chunk_size: 1 << 20 }, ..RecordOptions::new(dir.path(), 10, STEP) };
        set(&mut opts);
        let t0 = Instant::now();
        let router = Router::open(opts, topics(), Now { mono: t0, wall_ns: 1 })?;
        Ok(Self { dir, t0, seq: vec![0; topics().len()], router })
    }

    fn at(&self, ms: u64) -> Now {
        Now { mono: self.t0 + Duration::from_millis(ms), wall_ns: 1 + ms * 1_000_000 }
    }

    fn path(&self, index: usize) -> PathBuf {
        self.dir.path().join(format!("run_{index:03}.mcap"))
    }

    fn send(&mut self, ms: u64, topic: usize, label: &str, stamp: Option<i64>, event: Option<EpisodeEvent>) -> Result<Vec<BagEvent>> {
        self.send_from("p", ms, topic, label, stamp, event)
    }

    fn send_from(&mut self, publisher: &str, ms: u64, topic: usize, label: &str, stamp: Option<i64>, event: Option<EpisodeEvent>) -> Result<Vec<BagEvent>> {
        self.seq[topic] += 1;
        let m = Message { topic, cdr: cdr::encode(&StringMsg::new(label)), stamp, publish_ns: None, seq: self.seq[topic], publisher: publisher.into(), event };
        let now = self.at(ms);
        self.router.message(m, now)
    }

    /// A message of `topic` stamped `stamp`, labelled `<topic name> <stamp>`.
    fn step(&mut self, ms: u64, topic: usize, stamp: i64) -> Result<Vec<BagEvent>> {
        let label = format!("{} {stamp}", &topics()[topic].name[1..]);
        self.send(ms, topic, &label, Some(stamp), None)
    }

    /// A message without stamp.
    fn plain(&mut self, ms: u64, topic: usize, label: &str) -> Result<Vec<BagEvent>> {
        self.send(ms, topic, label, None, None)
    }

    fn start(&mut self, ms: u64, episode: u64, stamp: i64) -> Result<Vec<BagEvent>> {
        let ev = EpisodeEvent::Start { episode, command: 1, seed: 0, mode: ActMode::Sample, stamp: Time::from_nanos(stamp) };
        self.send(ms, EPISODE, &format!("start {episode}"), None, Some(ev))
    }

    fn end(&mut self, ms: u64, episode: u64, stamp: i64) -> Result<Vec<BagEvent>> {
        let ev = EpisodeEvent::End {
            episode,
            command: 1,
            status: EpisodeStatus::Complete,
            reason: String::new(),
            steps: 2,
            ret: 0.0,
            stamp: Time::from_nanos(stamp),
        };
        self.send(ms, EPISODE, &format!("end {episode}"), None, Some(ev))
    }

    fn done(&mut self, ms: u64, command: u64) -> Result<Vec<BagEvent>> {
        let ev = EpisodeEvent::CommandDone { command, episodes: 1, aborted: 0, returns: vec![] };
        self.send(ms, EPISODE, &format!("done {command}"), None, Some(ev))
    }

    /// One whole episode `e` of steps at stamps `first`, `first + STEP` (terminal), all at `ms`:
    /// start, obs/act/reward of the first step, the terminal obs, end, and the terminal act.
    fn episode(&mut self, ms: u64, e: u64, first: i64) -> Result<Vec<BagEvent>> {
        let mut events = self.start(ms, e, first)?;
        for (topic, stamp) in [(OBS, first), (ACT, first), (REWARD, first + STEP), (OBS, first + STEP)] {
            events.extend(self.step(ms, topic, stamp)?);
        }
        events.extend(self.end(ms, e, first + STEP)?);
        events.extend(self.step(ms, ACT, first + STEP)?);
        Ok(events)
    }

    fn tick(&mut self, ms: u64) -> Result<Vec<BagEvent>> {
        let now = self.at(ms);
        self.router.tick(now)
    }

    fn finish(self, ms: u64) -> Result<(Finished, tempfile::TempDir)> {
        let now = self.at(ms);
        Ok((self.router.finish(now)?, self.dir))
    }
}

/// The labels of a file's messages, in file order; whether it was closed properly.
fn read(path: &Path) -> Result<(Vec<String>, bool)> {
    let log = crate::read_messages(path)?;
    let labels = log.messages.iter().map(|m| cdr::decode::<StringMsg>(&m.data).map(|s| s.data)).collect::<std::result::Result<_, _>>();
    Ok((labels.map_err(|e| Error::Options { field: "test", detail: format!("{}: {e}", path.display()) })?, log.closed_properly))
}

fn labels(path: &Path) -> Result<Vec<String>> {
    let (labels, closed) = read(path)?;
    assert!(closed, "{} was not closed properly", path.display());
    Ok(labels)
}

fn split(path: &Path, messages: u64) -> BagEvent {
    BagEvent::Closed { path: path.display().to_string(), closed_by: ClosedBy::Split, command: None, messages, split_files: vec![] }
}

fn by_command(path: &Path, command: u64, messages: u64, split_files: &[&Path]) -> BagEvent {
    let split_files = split_files.iter().map(|p| p.display().to_string()).collect();
    BagEvent::Closed { path: path.display().to_string(), closed_by: ClosedBy::Command, command: Some(command), messages, split_files }
}

/// While a duration split waits for the episode end, the next episode's first observation
/// (sent before the `end`) is held; the `end` routes the held messages by stamp: the
/// terminal observation to the old file, the next episode's to the new one. The terminal
/// action after the `end` still goes to the old file, which then closes (split).
#[test]
fn held_messages_are_routed_by_stamp_when_the_episode_ends() -> Result<()> {
    let mut r = Rig::new(|o| o.max_duration = Some(Duration::from_secs(1)))?;
    r.plain(0, TASK, "task")?;
    r.start(10, 0, 0)?;
    r.step(10, OBS, 0)?;
    r.step(10, ACT, 0)?;
    // Past the limit: stamped messages are held until the episode ends.
    assert!(r.step(1100, OBS, 100)?.is_empty());
    assert!(r.step(1100, REWARD, 100)?.is_empty());
    assert!(r.step(1100, OBS, 200)?.is_empty()); // the next episode's first observation, early
    r.plain(1100, NOTE, "note")?; // no stamp: written at once
    assert_eq!(r.router.held(), 3);
    assert!(r.end(1110, 0, 100)?.is_empty(), "the old file waits for the terminal action");
    assert_eq!((r.router.held(), r.router.closing()), (0, 1));
    assert_eq!(r.step(1120, ACT, 100)?, [split(&r.path(0), 9)]);
    r.start(1130, 1, 200)?;
    let (fin, _dir) = r.finish(1200)?;
    assert!(fin.events.is_empty());
    assert_eq!(fin.files, [fin.files[0].clone(), fin.last.clone()]);
    assert_eq!(labels(&fin.files[0])?, ["task", "start 0", "obs 0", "act 0", "note", "end 0", "obs 100", "reward 100", "act 100"]);
    assert_eq!(labels(&fin.last)?, ["task", "obs 200", "start 1"]);
    assert_eq!(fin.messages, 3);
    Ok(())
}

/// A size split with a bridge comes at the first episode end after the limit: the episode
/// that passed it stays whole in its file; a file below the limit is not split.
#[test]
fn size_split_comes_at_the_episode_end_after_the_limit() -> Result<()> {
    // Two big observations pass 12 kB; a file of small messages (schema and channel records
    // included once its first chunk is on disk) does not.
    let mut r = Rig::new(|o| o.max_bytes = Some(12_000))?;
    r.plain(0, TASK, "task")?;
    let big = "x".repeat(6_000);
    r.start(0, 0, 0)?;
    r.send(0, OBS, &big, Some(0), None)?;
    r.send(0, OBS, &big, Some(100), None)?;
    r.step(0, REWARD, 100)?;
    assert_eq!(r.router.held(), 1, "past the size, the reward waits for the end");
    assert_eq!(r.end(0, 0, 100)?, [split(&r.path(0), 6)], "every topic reached the end: closed at once");
    let events = r.episode(0, 1, 200)?;
    assert!(events.is_empty(), "episode 1 alone stays below the limit: {events:?}");
    let (fin, _dir) = r.finish(0)?;
    assert_eq!(fin.files.len(), 2);
    assert_eq!(labels(&fin.files[0])?, ["task", "start 0", &big, &big, "end 0", "reward 100"]);
    assert_eq!(labels(&fin.files[1])?, ["task", "start 1", "obs 200", "act 200", "reward 300", "obs 300", "end 1", "act 300"]);
    Ok(())
}

/// Without episode events (no bridge), a file is split right after the message that
/// passed the limit, and closed at once.
#[test]
fn without_episodes_a_size_split_follows_the_message_that_passed() -> Result<()> {
    let mut r = Rig::new(|o| o.max_bytes = Some(200))?;
    let big = "y".repeat(150);
    assert!(r.plain(0, NOTE, "a")?.is_empty());
    assert_eq!(r.send(0, NOTE, &big, Some(5), None)?, [split(&r.path(0), 2)]);
    assert!(r.plain(0, NOTE, "b")?.is_empty());
    let (fin, _dir) = r.finish(0)?;
    assert_eq!((labels(&fin.files[0])?, labels(&fin.files[1])?), (vec!["a".to_owned(), big], vec!["b".to_owned()]));
    Ok(())
}

/// A duration split without a bridge: by the monotonic time passed in, from each file's opening.
#[test]
fn duration_split_counts_from_each_files_opening() -> Result<()> {
    let mut r = Rig::new(|o| o.max_duration = Some(Duration::from_secs(1)))?;
    assert!(r.plain(100, NOTE, "a")?.is_empty());
    assert!(r.plain(999, NOTE, "b")?.is_empty());
    assert_eq!(r.plain(1000, NOTE, "c")?, [split(&r.path(0), 3)]);
    assert!(r.plain(1999, NOTE, "d")?.is_empty(), "the second file opened at 1000 ms");
    assert_eq!(r.plain(2000, NOTE, "e")?, [split(&r.path(1), 2)]);
    let (fin, _dir) = r.finish(2100)?;
    assert_eq!(fin.files.len(), 3);
    assert_eq!(labels(&fin.files[1])?, ["d", "e"]);
    assert_eq!(labels(&fin.last)?, Vec::<String>::new());
    Ok(())
}

/// Cuts episode 0 at its end (stamp `end`) at 1000 ms by a duration split, with the action
/// topic's newest stamp at 0.
fn cut_at(end: i64) -> Result<Rig> {
    let mut r = Rig::new(|o| o.max_duration = Some(Duration::from_secs(1)))?;
    r.start(0, 0, 0)?;
    r.step(0, OBS, 0)?;
    r.step(0, ACT, 0)?;
    r.step(0, REWARD, end)?;
    r.step(0, OBS, end)?;
    assert!(r.end(1000, 0, end)?.is_empty());
    assert_eq!(r.router.closing(), 1);
    Ok(r)
}

/// Only the last step's answers missing (the action one step behind the end): the file
/// closes 300 ms after the cut, not before.
#[test]
fn missing_last_answers_close_after_the_grace() -> Result<()> {
    let mut r = cut_at(100)?;
    assert!(r.tick(1299)?.is_empty());
    assert_eq!(r.tick(1300)?, [split(&r.path(0), 6)]);
    Ok(())
}

/// A topic two steps behind: the file waits the full 2 s, then closes anyway.
#[test]
fn a_lagging_topic_is_waited_for_two_seconds() -> Result<()> {
    let mut r = Rig::new(|o| o.max_duration = Some(Duration::from_secs(1)))?;
    r.start(0, 0, 0)?;
    r.step(0, ACT, 0)?;
    r.step(0, OBS, 200)?;
    assert!(r.end(1000, 0, 200)?.is_empty());
    assert!(r.tick(1300)?.is_empty(), "two steps behind: no grace");
    assert!(r.tick(2999)?.is_empty());
    assert_eq!(r.tick(3000)?, [split(&r.path(0), 4)]);
    Ok(())
}

/// Held messages with no episode end coming are written after 2 s, where they belong.
#[test]
fn held_messages_are_written_after_two_seconds_without_an_end() -> Result<()> {
    let mut r = Rig::new(|o| o.max_duration = Some(Duration::from_secs(1)))?;
    r.start(0, 0, 0)?;
    r.step(1000, OBS, 0)?;
    r.step(2000, OBS, 100)?;
    r.step(3000, OBS, 200)?;
    assert_eq!(r.router.held(), 3);
    r.step(3001, OBS, 300)?;
    assert_eq!(r.router.held(), 0);
    let (fin, _dir) = r.finish(3002)?;
    assert_eq!(labels(&fin.last)?, ["start 0", "obs 0", "obs 100", "obs 200", "obs 300"]);
    Ok(())
}

/// A command of three episodes split twice by duration: the command's close (its last file)
/// lists the two split files; each file starts with the newest latched messages; the next
/// command's close lists none.
#[test]
fn command_close_lists_the_split_files() -> Result<()> {
    let mut r = Rig::new(|o| o.max_duration = Some(Duration::from_secs(1)))?;
    r.plain(0, TASK, "task")?;
    r.plain(0, STATUS, "status a")?;
    assert_eq!(r.episode(1000, 0, 0)?, [split(&r.path(0), 9)]);
    r.plain(1500, STATUS, "status b")?;
    assert_eq!(r.episode(2000, 1, 200)?, [split(&r.path(1), 10)]);
    r.episode(2100, 2, 400)?;
    assert_eq!(r.done(2200, 7)?, [by_command(&r.path(2), 7, 10, &[&r.path(0), &r.path(1)])]);
    r.episode(2300, 3, 600)?;
    assert_eq!(r.done(2400, 8)?, [by_command(&r.path(3), 8, 10, &[])]);
    let (fin, _dir) = r.finish(2500)?;
    assert_eq!(fin.files.len(), 5);
    assert_eq!(labels(&fin.files[1])?[..3], ["task", "status a", "status b"]);
    assert_eq!(labels(&fin.files[2])?[..2], ["task", "status b"]);
    assert_eq!(labels(&fin.files[2])?.last().map(String::as_str), Some("done 7"));
    assert_eq!(labels(&fin.last)?, ["task", "status b"]);
    Ok(())
}

/// A latched topic with two publishers (the run's bridge and a stranger whose task message is
/// malformed): every file starts with the newest message of each, as a late-joining reader
/// gets them, so the stranger's last word does not displace the run's task.
#[test]
fn the_prologue_holds_the_newest_message_of_each_publisher() -> Result<()> {
    let mut r = Rig::new(|o| o.max_duration = Some(Duration::from_secs(1)))?;
    r.send_from("bridge", 0, TASK, "task", None, None)?;
    r.send_from("stranger", 10, TASK, "[[[ not a task", None, None)?;
    r.plain(20, STATUS, "status a")?;
    r.send_from("stranger", 30, TASK, "{ still not one", None, None)?;
    assert_eq!(r.episode(1000, 0, 0)?, [split(&r.path(0), 11)]);
    let (fin, _dir) = r.finish(1100)?;
    assert_eq!(labels(&fin.files[1])?, ["task", "status a", "{ still not one"]);
    Ok(())
}

/// A split at the command's last episode end whose file is still closing when
/// `command_done` arrives: that file is the command's (no extra empty file).
#[test]
fn command_done_after_a_split_at_its_last_end_claims_that_file() -> Result<()> {
    let mut r = cut_at(100)?;
    assert!(r.done(1010, 4)?.is_empty(), "still waiting for the terminal action");
    assert_eq!(r.step(1020, ACT, 100)?, [by_command(&r.path(0), 4, 8, &[])]);
    let (fin, _dir) = r.finish(1030)?;
    assert_eq!(fin.files.len(), 2);
    assert_eq!(labels(&fin.files[0])?[5..], ["end 0", "done 4", "act 100"]);
    Ok(())
}

/// Ending while a file is closing and a message is held: the held one is written, the
/// closing file is announced, the open one closed without an event.
#[test]
fn finish_closes_everything() -> Result<()> {
    // The action two steps behind: the cut file closes at 3000 ms at the latest.
    let mut r = cut_at(200)?;
    // The new file (opened at 1000 ms) is past its limit at 2100 ms: its message is held;
    // the clock-like note (not waited for) has a stamp of the closing file's, written there.
    r.step(2100, OBS, 300)?;
    r.step(2100, NOTE, 150)?;
    assert_eq!((r.router.held(), r.router.closing()), (1, 1));
    let (path0, path1) = (r.path(0), r.path(1));
    let (fin, _dir) = r.finish(2200)?;
    assert_eq!(fin.events, [split(&path0, 7)]);
    assert_eq!(fin.files, [path0.clone(), path1.clone()]);
    assert_eq!((fin.last, fin.messages), (path1.clone(), 1));
    assert_eq!(labels(&path0)?, ["start 0", "obs 0", "act 0", "reward 200", "obs 200", "end 0", "note 150"]);
    assert_eq!(labels(&path1)?, ["obs 300"]);
    Ok(())
}

/// `finish` announces a file still waiting for its topics.
#[test]
fn finish_announces_a_closing_file() -> Result<()> {
    let r = cut_at(100)?;
    let path = r.path(0);
    let (fin, _dir) = r.finish(1010)?;
    assert_eq!(fin.events, [split(&path, 6)]);
    assert_eq!(labels(&path)?, ["start 0", "obs 0", "act 0", "reward 100", "obs 100", "end 0"]);
    Ok(())
}

/// After `flush_idle` without messages the open chunk is finished: a killed recorder's file
/// reads up to it. Episode ends flush too.
#[test]
fn idle_and_episode_ends_flush_the_chunk() -> Result<()> {
    let mut r = Rig::new(|o| o.flush_idle = Some(Duration::from_millis(1000)))?;
    r.plain(0, NOTE, "a")?;
    r.tick(999)?;
    assert_eq!(read(&r.path(0))?, (vec![], false));
    r.tick(1000)?;
    assert_eq!(read(&r.path(0))?, (vec!["a".to_owned()], false));
    r.start(1100, 0, 0)?;
    r.end(1100, 0, 0)?;
    assert_eq!(read(&r.path(0))?.0, ["a", "start 0", "end 0"]);
    Ok(())
}

/// Drops counted per publisher against sequence numbers, across files; the report file
/// goes next to the bags, named after the first file of a recorder started again.
#[test]
fn drops_are_counted_by_sequence_number() -> Result<()> {
    let dir = tempfile::tempdir().map_err(io(Path::new("tempdir")))?;
    std::fs::write(dir.path().join("run_004.mcap"), b"").map_err(io(dir.path()))?;
    let opts = RecordOptions::new(dir.path(), 10, STEP);
    let t0 = Instant::now();
    let now = Now { mono: t0, wall_ns: 1 };
    let mut router = Router::open(opts, topics(), now)?;
    assert_eq!((router.first_index(), router.current_path()), (5, dir.path().join("run_005.mcap").as_path()));
    let mut send = |topic: usize, seq: i64, publisher: &str| {
        let m = Message { topic, cdr: cdr::encode(&StringMsg::new("m")), stamp: None, publish_ns: Some(7), seq, publisher: publisher.into(), event: None };
        router.message(m, now).map(|_| ())
    };
    for seq in [3, 4, 6, 9, 9] {
        send(NOTE, seq, "p")?;
    }
    send(NOTE, 1, "q")?;
    send(STATUS, 5, "p")?; // latched: earlier numbers were not lost to this recorder
    assert!(matches!(send(7, 1, "p"), Err(Error::UnknownTopic { index: 7, topics: 7 })));
    let fin = router.finish(now)?;
    let want = |topic: &str, publisher: &str, (first_seq, last_seq): (i64, i64), received, missing, out_of_order, before_first| PublisherStats {
        topic: topic.into(),
        publisher: publisher.into(),
        first_seq,
        last_seq,
        received,
        missing,
        out_of_order,
        before_first,
    };
    let rows = vec![want("/note", "p", (3, 9), 5, 3, 1, 2), want("/note", "q", (1, 1), 1, 0, 0, 0), want("/status", "p", (5, 5), 1, 0, 0, 0)];
    assert_eq!(fin.drops, DropReport { rows, received: 7, missing: 3, out_of_order: 1, before_first: 2 });
    assert_eq!(fin.drops_path, dir.path().join("run_drops_005.json"));
    fin.drops.write(&fin.drops_path, &fin.files)?;
    let text = std::fs::read_to_string(&fin.drops_path).map_err(io(&fin.drops_path))?;
    let json: serde_json::Value = serde_json::from_str(&text).map_err(|e| io(&fin.drops_path)(e.into()))?;
    assert_eq!((json["missing"].as_u64(), json["publishers"].as_u64()), (Some(3), Some(3)));
    assert_eq!(json["files"], serde_json::json!([dir.path().join("run_005.mcap").display().to_string()]));
    Ok(())
}

/// Regression: with the next file past its limit at once (here its latched prologue alone
/// passes the size; a duration under the catch-up time does the same), the terminal action
/// that arrives after the cut was held for the next split, the cut file closed without it
/// (its topic's stamp counted as arrived), and the action landed in the next episode's file,
/// leaving both episodes incomplete. It belongs to the cut file: written there at once.
#[test]
fn terminal_action_after_a_cut_goes_to_the_cut_file_when_the_next_is_past_its_limit() -> Result<()> {
    let mut r = Rig::new(|o| o.max_bytes = Some(100))?;
    // No episodes seen yet: split right after the task; every file starts past the limit.
    assert_eq!(r.plain(0, TASK, &"t".repeat(200))?, [split(&r.path(0), 1)]);
    r.start(0, 0, 0)?;
    for (topic, stamp) in [(OBS, 0), (ACT, 0), (REWARD, 100), (OBS, 100)] {
        r.step(0, topic, stamp)?;
    }
    assert!(r.end(0, 0, 100)?.is_empty());
    assert_eq!(r.step(0, ACT, 100)?, [split(&r.path(1), 8)]);
    assert_eq!(r.router.held(), 0);
    r.start(0, 1, 200)?;
    r.step(0, OBS, 200)?;
    assert_eq!(r.router.held(), 1, "the next file is past its limit: its own messages wait for its end");
    let (fin, _dir) = r.finish(0)?;
    // The held messages follow the end event that released them.
    assert_eq!(labels(&fin.files[1])?[1..], ["start 0", "end 0", "obs 0", "act 0", "reward 100", "obs 100", "act 100"]);
    assert_eq!(labels(&fin.files[2])?[1..], ["start 1", "obs 200"]);
    Ok(())
}

/// The directory is a rosbag2 bag: `metadata.yaml` exists from the start, lists each file as
/// it closes (before its event), with its counts and times, and a recorder started again on the
/// directory keeps the earlier files and adds its own.
#[test]
fn metadata_yaml_lists_closed_files_and_survives_a_restart() -> Result<()> {
    use crate::metadata::read_metadata_yaml;
    let mut r = Rig::new(|o| o.max_duration = Some(Duration::from_secs(1)))?;
    let dir = r.dir.path().to_path_buf();
    assert_eq!(read_metadata_yaml(&dir)?.relative_file_paths, Vec::<String>::new());
    r.plain(0, TASK, "task")?;
    assert_eq!(r.episode(1000, 0, 0)?, [split(&r.path(0), 8)]);
    let m = read_metadata_yaml(&dir)?;
    assert_eq!(m.relative_file_paths, ["run_000.mcap"]);
    assert_eq!((m.message_count, m.files[0].message_count), (8, 8));
    assert_eq!(m.files[0].starting_time_ns, 1, "log time of the first message (wall_ns at 0 ms)");
    assert_eq!(m.files[0].duration_ns, 1000 * 1_000_000);
    let obs = m.topics_with_message_count.iter().find(|t| t.topic_metadata.name == "/obs").map(|t| t.message_count);
    assert_eq!(obs, Some(2));
    let (fin, tmp) = r.finish(1100)?;
    let m = read_metadata_yaml(&dir)?;
    assert_eq!(m.relative_file_paths, ["run_000.mcap", "run_001.mcap"]);
    assert_eq!(m.message_count, 8 + fin.messages);
    // Started again: numbering goes on, and the earlier files stay listed.
    let opts = RecordOptions::new(dir.clone(), 10, STEP);
    let t0 = Instant::now();
    let mut again = Router::open(opts, topics(), Now { mono: t0, wall_ns: 5_000_000_000 })?;
    again.message(
        Message { topic: NOTE, cdr: cdr::encode(&StringMsg::new("n")), stamp: None, publish_ns: None, seq: 1, publisher: "q".into(), event: None },
        Now { mono: t0, wall_ns: 5_000_000_000 },
    )?;
    let fin2 = again.finish(Now { mono: t0, wall_ns: 5_000_000_001 })?;
    assert_eq!(fin2.last, dir.join("run_002.mcap"));
    let m = read_metadata_yaml(&dir)?;
    assert_eq!(m.relative_file_paths, ["run_000.mcap", "run_001.mcap", "run_002.mcap"]);
    assert_eq!(m.starting_time_ns, 1);
    assert_eq!(m.duration_ns, 5_000_000_000 - 1);
    drop(tmp);
    Ok(())
}
