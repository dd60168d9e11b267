//! `macfn record`: the recorder node. Subscribes to every topic of the contract (for all
//! agents of the task announced on `/macfn/task`), or to the `--topics` given, and writes
//! them, CDR-encoded as received, into rosbag2-layout MCAP files through `macfn-bags`.
//!
//! - Files: `<prefix>_000.mcap`, `<prefix>_001.mcap`, ..., numbered on after the files an
//!   earlier recorder left in the directory (never overwritten). A new file starts after
//!   each command the bridge completes (`command_done`) and, with `--max-bag-size` /
//!   `--max-bag-duration`, at the first episode end after the open file passed a limit
//!   (see [`split`]). Every file starts with the newest latched messages (task, policies,
//!   statuses), so it stands alone, and holds whole episodes only: messages are routed to a
//!   file by their sim-time stamp, so the terminal actions of an episode that arrive after
//!   its `end` event still land in the file of that episode.
//! - Each closed file is announced on `/macfn/bag` (`BagEvent::Closed`): after a command with
//!   that command's number and the command's earlier files closed by splits
//!   (`split_files`; the trainer waits for this event and reads them all), after a
//!   size/duration split with `closed_by: split` and no command.
//! - Hard kills: the open chunk is finished after every episode end and after
//!   `--flush-idle-ms` without messages, so a SIGKILL loses at most the episode in progress.
//!   SIGINT/SIGTERM finish the files properly.
//! - Drops: per publisher, messages received are counted against the DDS sequence numbers,
//!   for the whole run across files; the report at the end (log and `<out>/<prefix>_drops.json`,
//!   or `<prefix>_drops_<NNN>.json` for a recorder started again whose first file is NNN,
//!   so the earlier report stays) says whether any were missed. The latched messages re-written at the start of a file are
//!   not received again and not counted.

use std::{
    collections::{BTreeMap, HashMap},
    path::PathBuf,
    time::{Duration, Instant, SystemTime},
};

use anyhow::{bail, Context as _, Result};
use futures::{stream::LocalBoxStream, FutureExt, StreamExt};
use macfn_bags::{BagWriter, Compression, QosProfileInfo, WriterOptions};
use macfn_msgs::{
    cdr,
    contract::Contract,
    payload::{self, BagEvent, EpisodeEvent, TaskInfo},
    ros::RosMessage,
    Clock, JointState, StringMsg, Time, UInt8MultiArray,
};
use ros2_client::Subscription;
use serde::de::DeserializeOwned;
use tracing::{info, warn};

use crate::ros::{publish, RosNode, Shutdown};

mod split;
use split::{Files, Limits};

/// Options of `macfn record`.
#[derive(Debug, Clone, clap::Args)]
pub struct RecordArgs {
    /// Directory for the MCAP files (created if missing).
    #[arg(long, default_value = "bags")]
    pub out: PathBuf,
    /// File name prefix; files are `<prefix>_<NNN>.mcap`, the drop report `<prefix>_drops.json`
    /// (`<prefix>_drops_<NNN>.json` when this recorder's first file NNN follows earlier ones).
    /// Numbering starts after the highest `<prefix>_<NNN>.mcap` already in --out, so a
    /// recorder started again on the same directory adds files and overwrites none.
    #[arg(long, default_value = "run")]
    pub prefix: String,
    /// Chunk compression.
    #[arg(long, value_enum, default_value_t = CompressionArg::Zstd)]
    pub compression: CompressionArg,
    /// Chunk size in bytes (a chunk is the unit that survives a hard kill).
    #[arg(long, default_value_t = 256 * 1024)]
    pub chunk_size: u64,
    /// Finish the open chunk when no message arrived for this many ms (0: only by size and
    /// at episode ends).
    #[arg(long, default_value_t = 1000)]
    pub flush_idle_ms: u64,
    /// Start a new file once the open one holds this many bytes (rosbag2's option name).
    /// Plain bytes or with a unit: `64MiB`, `512KiB`, `1GiB` (powers of 1024), `500kB`, `20MB`,
    /// `1GB` (powers of 1000). 0: no limit.
    ///
    /// The size is the file's size on disk plus the uncompressed bytes of its open chunk (the
    /// summary and index written at close come on top). With
    /// a bridge running (episode events seen), the file is split at the first episode end
    /// after the limit is passed, so no episode is cut across two files (a replay-buffer reader
    /// reads complete episodes per file): a file exceeds the limit by up to one episode. With
    /// no episodes (no bridge), it is split at the limit itself, right after the message that
    /// passed it. The next
    /// file gets the next index, starts again with the newest latched messages (task,
    /// policies, statuses), and the closed one is announced on /macfn/bag as
    /// `closed {path, closed_by: "split", messages}` (not at the end of a command; a
    /// command's last file is announced with `closed_by: "command"` and its number).
    #[arg(long, value_name = "BYTES", value_parser = split::parse_size, default_value = "0")]
    pub max_bag_size: u64,
    /// Start a new file once the open one has been recorded for this many seconds, wall
    /// clock (log time; decimals allowed; rosbag2's option name). 0: no limit.
    ///
    /// Split at the first episode end after the limit is passed, or with no episodes at the
    /// first message after it; as for --max-bag-size.
    #[arg(long, value_name = "SECONDS", value_parser = split::parse_seconds, default_value = "0")]
    pub max_bag_duration: f64,
    /// Record only these topics (comma-separated), instead of every topic of the contract:
    /// contract topics by name (`/agent_0/observation`), extra topics as `NAME:TYPE` with
    /// TYPE one of std_msgs/msg/String, sensor_msgs/msg/JointState, rosgraph_msgs/msg/Clock,
    /// std_msgs/msg/UInt8MultiArray. The task and episode topics are always read (rotation
    /// needs them) but written only if listed.
    #[arg(long, value_delimiter = ',')]
    pub topics: Vec<String>,
}

#[derive(Debug, Clone, Copy, clap::ValueEnum)]
pub enum CompressionArg {
    Zstd,
    None,
}

/// What the recorder does with a topic besides writing it.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
enum Role {
    /// `/macfn/task` (index 0).
    Task,
    /// `/macfn/episode`: rotation and chunk flushes follow its events.
    Episode,
    /// Carries per-step stamps that must be in before the file closes.
    Step,
    Clock,
    Plain,
}

#[derive(Debug)]
struct TopicSpec {
    name: String,
    type_name: String,
    latched: bool,
    role: Role,
    /// Written to the bag (`false`: read only for rotation).
    write: bool,
    /// The recorder waits (up to 60 s) for a publisher before it reports ready.
    wait_for_publisher: bool,
}

/// One received message, ready to be written.
#[derive(Clone)]
struct Item {
    topic: usize,
    cdr: Vec<u8>,
    stamp: Option<Time>,
    publish_ns: Option<u64>,
    seq: i64,
    publisher: String,
    event: Option<EpisodeEvent>,
}

fn item_of<M: RosMessage>(topic: usize, m: &M, info: &ros2_client::MessageInfo, stamp: Option<Time>, event: Option<EpisodeEvent>) -> Item {
    Item {
        topic,
        cdr: cdr::encode(m),
        stamp,
        publish_ns: info.source_timestamp().map(|t| t.to_nanos().max(0) as u64),
        seq: info.sequence_number(),
        publisher: format!("{:?}", info.publisher_gid()),
        event,
    }
}

fn stream_of<'a, M>(sub: &'a Subscription<M>, topic: usize, extract: fn(&M) -> (Option<Time>, Option<EpisodeEvent>)) -> LocalBoxStream<'a, Item>
where
    M: RosMessage + DeserializeOwned + 'static,
{
    sub.async_stream()
        .filter_map(move |r| async move {
            match r {
                Ok((m, info)) => {
                    let (stamp, event) = extract(&m);
                    Some(item_of(topic, &m, &info, stamp, event))
                }
                Err(e) => {
                    warn!("recorder could not decode a message on topic #{topic}: {e:?}");
                    None
                }
            }
        })
        .boxed_local()
}

/// A subscription of one of the message types the recorder can write.
enum AnySub {
    Str(Subscription<StringMsg>),
    Joint(Subscription<JointState>),
    Clock(Subscription<Clock>),
    Bytes(Subscription<UInt8MultiArray>),
}

impl AnySub {
    fn new(ros: &mut RosNode, spec: &TopicSpec) -> Result<Self> {
        let (name, latched) = (spec.name.as_str(), spec.latched);
        Ok(match spec.type_name.as_str() {
            t if t == StringMsg::type_name() => Self::Str(ros.subscription(name, latched)?),
            t if t == JointState::type_name() => Self::Joint(ros.subscription(name, latched)?),
            t if t == Clock::type_name() => Self::Clock(ros.subscription(name, latched)?),
            t if t == UInt8MultiArray::type_name() => Self::Bytes(ros.subscription(name, latched)?),
            t => bail!("topic {name}: the recorder cannot record type {t}"),
        })
    }

    fn publisher_count(&self, ros: &RosNode, topic: &str) -> usize {
        match self {
            Self::Str(s) => ros.matched_publishers(topic, s),
            Self::Joint(s) => ros.matched_publishers(topic, s),
            Self::Clock(s) => ros.matched_publishers(topic, s),
            Self::Bytes(s) => ros.matched_publishers(topic, s),
        }
    }

    fn stream(&self, topic: usize, role: Role) -> LocalBoxStream<'_, Item> {
        match (self, role) {
            (Self::Str(s), Role::Episode) => stream_of(s, topic, |m| (None, serde_json::from_str(&m.data).ok())),
            (Self::Str(s), _) => stream_of(s, topic, |_| (None, None)),
            (Self::Joint(s), Role::Step) => stream_of(s, topic, |m| (Some(m.header.stamp), None)),
            (Self::Joint(s), _) => stream_of(s, topic, |_| (None, None)),
            (Self::Clock(s), _) => stream_of(s, topic, |m| (Some(m.clock), None)),
            (Self::Bytes(s), _) => stream_of(s, topic, |_| (None, None)),
        }
    }
}

/// The types an extra topic (`NAME:TYPE`) may have.
fn known_type(t: &str) -> bool {
    [StringMsg::type_name(), JointState::type_name(), Clock::type_name(), UInt8MultiArray::type_name()].iter().any(|k| k == t)
}

/// Every topic of the contract for `n` agents. Index 0 is the task, 1 the episode topic.
fn contract_topics(c: &Contract, n: usize) -> Vec<TopicSpec> {
    let t = &c.topics;
    let spec = |name: &str, type_name: String, latched: bool, role: Role| TopicSpec {
        name: name.to_owned(),
        type_name,
        latched,
        role,
        write: true,
        wait_for_publisher: !latched && matches!(role, Role::Episode | Role::Step),
    };
    let (st, js) = (StringMsg::type_name(), JointState::type_name());
    let mut v = vec![
        spec(&t.task, st.clone(), true, Role::Task),
        spec(&t.episode, st.clone(), false, Role::Episode),
        spec(&t.command, st.clone(), false, Role::Plain),
        spec(&t.state, js.clone(), false, Role::Step),
        spec(&t.reward, js.clone(), false, Role::Step),
        spec(&t.clock, Clock::type_name(), false, Role::Clock),
    ];
    for i in 0..n {
        v.push(spec(&c.observation(i), js.clone(), false, Role::Step));
        v.push(spec(&c.action(i), js.clone(), false, Role::Step));
        v.push(spec(&c.policy(i), UInt8MultiArray::type_name(), true, Role::Plain));
        v.push(spec(&c.status(i), st.clone(), true, Role::Plain));
    }
    v
}

/// The topics to record: all of the contract's, or the `--topics` selection (validated).
fn select_topics(c: &Contract, n: usize, wanted: &[String]) -> Result<Vec<TopicSpec>> {
    let mut all = contract_topics(c, n);
    if wanted.is_empty() {
        return Ok(all);
    }
    let mut extra = Vec::new();
    let mut chosen = vec![false; all.len()];
    for w in wanted.iter().map(|w| w.trim()).filter(|w| !w.is_empty()) {
        if let Some((name, type_name)) = w.split_once(':') {
            if all.iter().any(|s| s.name == name) {
                bail!("--topics {w}: {name} is a contract topic; give it without a type");
            }
            if !known_type(type_name) {
                bail!("--topics {w}: the recorder cannot record type {type_name}");
            }
            extra.push(TopicSpec {
                name: name.to_owned(),
                type_name: type_name.to_owned(),
                latched: false,
                role: Role::Plain,
                write: true,
                wait_for_publisher: false,
            });
        } else {
            let Some(k) = all.iter().position(|s| s.name == w) else {
                bail!("--topics {w}: not a topic of the contract for {n} agents (give NAME:TYPE for an extra topic)");
            };
            chosen[k] = true;
        }
    }
    let mut out = Vec::new();
    for (k, mut s) in all.drain(..).enumerate() {
        if matches!(s.role, Role::Task | Role::Episode) {
            s.write = chosen[k];
            out.push(s);
        } else if chosen[k] {
            out.push(s);
        }
    }
    out.extend(extra);
    Ok(out)
}

fn now_ns() -> u64 {
    SystemTime::now().duration_since(SystemTime::UNIX_EPOCH).map_or(0, |d| d.as_nanos() as u64)
}

struct OpenBag {
    writer: BagWriter,
    path: PathBuf,
    /// Channel per topic index; `None` for topics read but not written.
    channels: Vec<Option<u16>>,
    sequences: Vec<u32>,
    messages: u64,
    /// Messages of the latched prologue the file started with.
    prologue: u64,
    /// Bytes on disk after the last finished chunk.
    disk_bytes: u64,
    opened: Instant,
}

/// Creates file `index` and writes the latched prologue (`latched`: the newest message of
/// each latched topic), so that the file stands alone.
/// Bound of the messages held back for a pending split (about 20 s of 16 agents at 200 Hz).
const MAX_HELD: usize = 200_000;
/// Longest a pending split holds messages back.
const MAX_HOLD: Duration = Duration::from_secs(2);

/// Writes the held messages with stamps up to `until` (all of them if `None`), in arrival
/// order, each to the file its stamp belongs to; keeps the others held.
fn release(files: &mut split::Files<'_>, held: &mut Vec<(Item, i64)>, until: Option<i64>) -> Result<()> {
    let mut keep = Vec::new();
    for (it, stamp) in held.drain(..) {
        if until.is_some_and(|u| stamp > u) {
            keep.push((it, stamp));
        } else {
            files.write(&it, Some(stamp), false)?;
        }
    }
    *held = keep;
    Ok(())
}

fn open_bag(args: &RecordArgs, index: usize, topics: &[TopicSpec], depth: usize, latched: &BTreeMap<usize, Item>) -> Result<OpenBag> {
    let path = args.out.join(format!("{}_{index:03}.mcap", args.prefix));
    let opts = WriterOptions {
        compression: match args.compression {
            CompressionArg::Zstd => Compression::Zstd,
            CompressionArg::None => Compression::None,
        },
        chunk_size: args.chunk_size,
    };
    let mut writer = BagWriter::create(&path, opts).with_context(|| format!("cannot create bag {}", path.display()))?;
    let mut channels = Vec::new();
    for t in topics {
        if !t.write {
            channels.push(None);
            continue;
        }
        let qos = if t.latched { QosProfileInfo::latched() } else { QosProfileInfo::reliable(depth as u32) };
        let ch = writer.add_channel(&t.name, &t.type_name, &qos).with_context(|| format!("bag {}: channel {}", path.display(), t.name))?;
        channels.push(Some(ch));
    }
    info!(file = %path.display(), "recording");
    let mut bag = OpenBag { writer, path, sequences: vec![0; channels.len()], channels, messages: 0, prologue: 0, disk_bytes: 0, opened: Instant::now() };
    for it in latched.values() {
        bag.write(it)?;
    }
    bag.prologue = bag.messages;
    Ok(bag)
}

impl OpenBag {
    fn write(&mut self, it: &Item) -> Result<()> {
        let Some(channel) = self.channels[it.topic] else { return Ok(()) };
        let log_ns = now_ns();
        let seq = self.sequences[it.topic];
        self.sequences[it.topic] = seq.wrapping_add(1);
        self.writer.write(channel, seq, log_ns, it.publish_ns.unwrap_or(log_ns), &it.cdr).with_context(|| format!("writing to {}", self.path.display()))?;
        self.messages += 1;
        if self.writer.pending_bytes() == 0 {
            self.chunk_finished(); // the write filled the chunk
        }
        Ok(())
    }

    /// Finishes the open chunk, if any, so that it survives a hard kill.
    fn flush(&mut self) -> Result<()> {
        if self.writer.pending_bytes() > 0 {
            self.writer.flush().with_context(|| format!("flushing {}", self.path.display()))?;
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

    /// What `--max-bag-size` compares: bytes on disk plus the open chunk (uncompressed).
    fn size(&self) -> u64 {
        self.disk_bytes + self.writer.pending_bytes()
    }

    /// Messages received for this file, besides its latched prologue.
    fn own_messages(&self) -> u64 {
        self.messages - self.prologue
    }
}

fn close_bag(bag: OpenBag) -> Result<(PathBuf, u64)> {
    let OpenBag { writer, path, messages, .. } = bag;
    writer.finish().with_context(|| format!("cannot finish bag {}", path.display()))?;
    info!(file = %path.display(), messages, "bag closed");
    Ok((path, messages))
}

/// Messages of one publisher on one topic, against its DDS sequence numbers.
#[derive(Clone, Debug, serde::Serialize)]
struct PublisherStats {
    topic: String,
    publisher: String,
    first_seq: i64,
    last_seq: i64,
    received: u64,
    /// Sequence numbers skipped between `first_seq` and `last_seq`: messages lost while recording.
    missing: u64,
    /// Sequence numbers at or below one already seen (duplicates or reordering).
    out_of_order: u64,
    /// `first_seq - 1` on a volatile topic: published before this recorder matched the publisher.
    before_first: u64,
}

/// Counts, per (topic, publisher), what arrived against the sequence numbers.
#[derive(Default)]
struct DropCounter {
    stats: HashMap<(usize, String), PublisherStats>,
}

impl DropCounter {
    fn add(&mut self, it: &Item, spec: &TopicSpec) {
        let key = (it.topic, it.publisher.clone());
        let Some(s) = self.stats.get_mut(&key) else {
            let before_first = if spec.latched { 0 } else { (it.seq - 1).max(0) as u64 };
            let s = PublisherStats {
                topic: spec.name.clone(),
                publisher: it.publisher.clone(),
                first_seq: it.seq,
                last_seq: it.seq,
                received: 1,
                missing: 0,
                out_of_order: 0,
                before_first,
            };
            self.stats.insert(key, s);
            return;
        };
        s.received += 1;
        if it.seq > s.last_seq {
            let gap = (it.seq - s.last_seq - 1) as u64;
            if gap > 0 {
                warn!(topic = %spec.name, missing = gap, "recorder missed messages (sequence gap)");
            }
            s.missing += gap;
            s.last_seq = it.seq;
        } else {
            s.out_of_order += 1;
        }
    }

    /// Logs the report and writes it as JSON to `path`; returns the messages missed.
    /// `files`: the bag files of the run, named in the report.
    fn report(&self, path: &std::path::Path, files: &[PathBuf]) -> Result<u64> {
        let mut rows: Vec<&PublisherStats> = self.stats.values().collect();
        rows.sort_by(|a, b| (&a.topic, &a.publisher).cmp(&(&b.topic, &b.publisher)));
        let received: u64 = rows.iter().map(|r| r.received).sum();
        let missing: u64 = rows.iter().map(|r| r.missing).sum();
        let odd: u64 = rows.iter().map(|r| r.out_of_order).sum();
        let before: u64 = rows.iter().map(|r| r.before_first).sum();
        for r in rows.iter().filter(|r| r.missing > 0 || r.out_of_order > 0) {
            warn!(topic = %r.topic, publisher = %r.publisher, received = r.received, missing = r.missing,
                out_of_order = r.out_of_order, seq = %format!("{}..={}", r.first_seq, r.last_seq), "drop report: publisher lost messages");
        }
        let json = serde_json::json!({
            "publishers": rows.len(), "received": received, "missing": missing,
            "out_of_order": odd, "before_first": before, "per_publisher": rows,
            "files": files.iter().map(|f| f.display().to_string()).collect::<Vec<_>>(),
        });
        std::fs::write(path, serde_json::to_vec_pretty(&json)?).with_context(|| format!("cannot write {}", path.display()))?;
        if missing > 0 || odd > 0 {
            warn!(received, missing, out_of_order = odd, publishers = rows.len(), report = %path.display(),
                "drop report: MISSED {missing} messages while recording (by sequence numbers)");
        } else {
            info!(received, publishers = rows.len(), report = %path.display(),
                "drop report: no messages missed (every sequence number from each publisher's first message on was received)");
        }
        if before > 0 {
            info!(
                before_first = before,
                "drop report: {before} messages were published before the recorder matched their publisher (not recorded, not counted as missed)"
            );
        }
        Ok(missing)
    }
}

/// Where the drop report of a recording whose first file is `first_index` goes.
fn drops_report_path(args: &RecordArgs, first_index: usize) -> PathBuf {
    let name = match first_index {
        0 => format!("{}_drops.json", args.prefix),
        n => format!("{}_drops_{n:03}.json", args.prefix),
    };
    args.out.join(name)
}

/// Runs the recorder until SIGINT/SIGTERM; always closes the open file.
pub fn run(args: RecordArgs) -> Result<()> {
    let shutdown = Shutdown::install()?;
    let c = Contract::get();
    std::fs::create_dir_all(&args.out).with_context(|| format!("cannot create {}", args.out.display()))?;
    let mut ros = RosNode::new("macfn_recorder", None)?;
    let depth = c.qos.depth;
    let bag_pub = ros.publisher::<StringMsg>(&c.topics.bag, true)?;
    let task_sub = ros.subscription::<StringMsg>(&c.topics.task, true)?;

    smol::block_on(async {
        info!(topic = %c.topics.task, "recorder waiting for the task metadata");
        let first_task = futures::select! {
            r = task_sub.async_take().fuse() => r.map_err(|e| anyhow::anyhow!("reading {}: {e:?}", c.topics.task))?,
            _ = shutdown.wait().fuse() => return Ok(()),
        };
        let task: TaskInfo = payload::parse(&c.topics.task, "TaskInfo", &first_task.0.data)?;
        let n = task.n_agents;
        let specs = select_topics(c, n, &args.topics)?;

        // subs[k] for specs[k], k >= 1 (index 0 is the task, read through task_sub).
        let mut subs = Vec::new();
        for s in &specs[1..] {
            subs.push(AnySub::new(&mut ros, s)?);
        }
        let first = item_of(0, &first_task.0, &first_task.1, None, None);
        let mut streams: Vec<LocalBoxStream<'_, Item>> =
            vec![futures::stream::once(async move { first }).boxed_local(), stream_of(&task_sub, 0, |_| (None, None))];
        for (k, sub) in subs.iter().enumerate() {
            streams.push(sub.stream(k + 1, specs[k + 1].role));
        }
        let mut merged = futures::stream::select_all(streams);

        // Ready once the bridge's and the agents' publishers are matched.
        let start = Instant::now();
        let waits: Vec<(&AnySub, &str)> = subs.iter().zip(&specs[1..]).filter(|(_, s)| s.wait_for_publisher).map(|(a, s)| (a, s.name.as_str())).collect();
        while !waits.iter().all(|(s, topic)| s.publisher_count(&ros, topic) > 0) {
            if shutdown.requested() {
                return Ok(());
            }
            if start.elapsed() > Duration::from_secs(60) {
                warn!("recorder: not every publisher of the run is matched after 60 s; recording anyway");
                break;
            }
            smol::Timer::after(Duration::from_millis(20)).await;
        }

        let mut files = Files::open(&args, &specs, depth, i64::from(c.time.step_ns), &c.topics.reward)?;
        let ready = BagEvent::Ready { file: files.current.path.display().to_string() };
        publish(&bag_pub, &c.topics.bag, StringMsg::new(payload::to_json(&ready)))?;
        let limits = Limits::of(&args);
        info!(agents = n, topics = specs.iter().filter(|s| s.write).count(), max_bag_size = ?limits.bytes, max_bag_duration = ?limits.duration, "recorder ready");

        let mut drops = DropCounter::default();
        let mut latched: BTreeMap<usize, Item> = BTreeMap::new();
        // Per topic, the newest sim-time stamp received (ns).
        let mut last_stamp: Vec<Option<i64>> = vec![None; specs.len()];
        let mut last_end: Option<i64> = None;
        // Episode events seen: size/duration splits wait for episode ends.
        let mut bridge_seen = false;
        let mut last_message = Instant::now();
        // Stamped messages held back while a size/duration split waits for the episode end:
        // topics are not ordered against each other, so the next episode's first messages
        // can arrive before the current episode's `end` event; held, they are routed by
        // stamp once that event decides the cut (see `release`).
        let mut held: Vec<(Item, i64)> = Vec::new();
        let mut held_since = Instant::now();
        let flush_idle = (args.flush_idle_ms > 0).then(|| Duration::from_millis(args.flush_idle_ms));
        loop {
            let item = futures::select! {
                it = merged.next().fuse() => match it {
                    Some(it) => Some(it),
                    None => break, // every subscription ended
                },
                _ = shutdown.wait().fuse() => break,
                _ = crate::ros::sleep(Duration::from_millis(50)).fuse() => None,
            };
            if let Some(it) = item {
                last_message = Instant::now();
                let spec = &specs[it.topic];
                drops.add(&it, spec);
                if spec.latched {
                    latched.insert(it.topic, it.clone());
                }
                if let Some(s) = it.stamp {
                    let s = s.as_nanos();
                    last_stamp[it.topic] = Some(last_stamp[it.topic].map_or(s, |l| l.max(s)));
                }
                match it.event {
                    Some(EpisodeEvent::CommandDone { command, .. }) => {
                        bridge_seen = true;
                        release(&mut files, &mut held, None)?;
                        files.command_done(&it, command, last_end, &latched)?;
                    }
                    Some(EpisodeEvent::End { stamp, .. }) => {
                        bridge_seen = true;
                        let end = stamp.as_nanos();
                        last_end = Some(end);
                        // Flushed: a hard kill from here on loses at most the next episode.
                        let current = files.write(&it, Some(end), true)?;
                        // Held messages of this episode go to its file before the cut.
                        release(&mut files, &mut held, Some(end))?;
                        if let Some(why) = limits.passed(&files.current).filter(|_| current) {
                            files.cut(last_end, None, &latched, &why)?;
                        }
                        release(&mut files, &mut held, None)?;
                    }
                    Some(EpisodeEvent::Start { stamp, .. }) => {
                        bridge_seen = true;
                        files.write(&it, Some(stamp.as_nanos()), false)?;
                    }
                    None if bridge_seen && it.stamp.is_some() && limits.is_passed(&files.current) => {
                        if held.is_empty() {
                            held_since = Instant::now();
                        }
                        let stamp = it.stamp.map_or(0, |s| s.as_nanos());
                        held.push((it, stamp));
                        if held.len() > MAX_HELD || held_since.elapsed() > MAX_HOLD {
                            // No episode end is coming (the bridge stopped mid-episode?):
                            // write what is held where it belongs now.
                            warn!(held = held.len(), "a split waited too long for an episode end; writing the held messages");
                            release(&mut files, &mut held, None)?;
                        }
                    }
                    None => {
                        let current = files.write(&it, it.stamp.map(|s| s.as_nanos()), false)?;
                        // No episodes to wait for: split at the limit itself.
                        if current && !bridge_seen && files.current.own_messages() > 0 {
                            if let Some(why) = limits.passed(&files.current) {
                                files.cut(None, None, &latched, &why)?;
                            }
                        }
                    }
                }
            } else if flush_idle.is_some_and(|d| last_message.elapsed() >= d) {
                files.flush_all()?;
            }
            for ev in files.close_ready(&last_stamp, false)? {
                publish(&bag_pub, &c.topics.bag, StringMsg::new(payload::to_json(&ev)))?;
            }
        }
        release(&mut files, &mut held, None)?;
        let first_index = files.first_index;
        let (events, path, messages, closed) = files.finish(&last_stamp)?;
        for ev in events {
            publish(&bag_pub, &c.topics.bag, StringMsg::new(payload::to_json(&ev)))?;
        }
        info!(file = %path.display(), messages, files = closed.len(), "recorder stopped");
        drops.report(&drops_report_path(&args, first_index), &closed)?;
        Ok(())
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn topic_selection_keeps_task_and_episode_for_rotation() {
        let c = Contract::get();
        let all = select_topics(c, 2, &[]).unwrap();
        assert_eq!(all.len(), 6 + 2 * 4);
        assert!(all.iter().all(|s| s.write));
        let sel = select_topics(c, 2, &["/agent_1/action".into(), "/extra:sensor_msgs/msg/JointState".into()]).unwrap();
        let names: Vec<(&str, bool)> = sel.iter().map(|s| (s.name.as_str(), s.write)).collect();
        assert_eq!(names, [("/macfn/task", false), ("/macfn/episode", false), ("/agent_1/action", true), ("/extra", true)]);
        assert!(select_topics(c, 2, &["/agent_2/action".into()]).unwrap_err().to_string().contains("not a topic of the contract for 2 agents"));
        assert!(select_topics(c, 2, &["/x:foo_msgs/msg/Bar".into()]).unwrap_err().to_string().contains("cannot record type"));
    }
}
