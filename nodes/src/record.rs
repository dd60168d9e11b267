//! `macfn record`: the recorder node. Subscribes to every topic of the
//! contract (for all agents of the task announced on `/macfn/task`) and writes
//! them, CDR-encoded as received, into rosbag2-layout MCAP files through
//! `macfn-bags`. The file is closed and a new one opened after each command the
//! bridge completes, and each closed file is announced on `/macfn/bag` so the
//! trainer can read it. Drops are detected from per-publisher sequence numbers.

use std::{
    collections::HashMap,
    path::PathBuf,
    time::{Duration, Instant, SystemTime},
};

use anyhow::{Context as _, Result};
use futures::{stream::LocalBoxStream, FutureExt, StreamExt};
use macfn_bags::{BagWriter, Compression, QosProfileInfo, WriterOptions};
use macfn_msgs::{
    cdr,
    contract::Contract,
    payload::{self, BagEvent, EpisodeEvent, TaskInfo},
    ros::RosMessage,
    Clock, JointState, StringMsg, Time, UInt8MultiArray,
};
use ros2_client::{Node, Subscription};
use serde::de::DeserializeOwned;
use tracing::{info, warn};

use crate::ros::{publish, RosNode, Shutdown};

/// Options of `macfn record`.
#[derive(Debug, Clone, clap::Args)]
pub struct RecordArgs {
    /// Directory for the MCAP files (created if missing).
    #[arg(long, default_value = "bags")]
    pub out: PathBuf,
    /// File name prefix; files are `<prefix>_<NNN>.mcap`.
    #[arg(long, default_value = "run")]
    pub prefix: String,
    /// Chunk compression.
    #[arg(long, value_enum, default_value_t = CompressionArg::Zstd)]
    pub compression: CompressionArg,
    /// Chunk size in bytes (a chunk is the unit that survives a hard kill).
    #[arg(long, default_value_t = 256 * 1024)]
    pub chunk_size: u64,
}

#[derive(Debug, Clone, Copy, clap::ValueEnum)]
pub enum CompressionArg {
    Zstd,
    None,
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

struct TopicSpec {
    name: String,
    type_name: String,
    latched: bool,
    /// Carries per-step stamps that must be in before the file closes.
    per_step: bool,
}

fn stream_of<'a, M>(
    sub: &'a Subscription<M>,
    topic: usize,
    stamp: fn(&M) -> Option<Time>,
    event: fn(&M) -> Option<EpisodeEvent>,
) -> LocalBoxStream<'a, Item>
where
    M: RosMessage + DeserializeOwned + 'static,
{
    sub.async_stream()
        .filter_map(move |r| async move {
            match r {
                Ok((m, info)) => Some(Item {
                    topic,
                    cdr: cdr::encode(&m),
                    stamp: stamp(&m),
                    publish_ns: info.source_timestamp().map(|t| t.to_nanos().max(0) as u64),
                    seq: info.sequence_number(),
                    publisher: format!("{:?}", info.publisher_gid()),
                    event: event(&m),
                }),
                Err(e) => {
                    warn!("recorder could not decode a message on topic #{topic}: {e:?}");
                    None
                }
            }
        })
        .boxed_local()
}

fn now_ns() -> u64 {
    SystemTime::now().duration_since(SystemTime::UNIX_EPOCH).map_or(0, |d| d.as_nanos() as u64)
}

struct OpenBag {
    writer: BagWriter,
    path: PathBuf,
    channels: Vec<u16>,
    sequences: Vec<u32>,
    messages: u64,
}

fn open_bag(args: &RecordArgs, index: usize, topics: &[TopicSpec], depth: usize) -> Result<OpenBag> {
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
        let qos = if t.latched { QosProfileInfo::latched() } else { QosProfileInfo::reliable(depth as u32) };
        channels.push(writer.add_channel(&t.name, &t.type_name, &qos).with_context(|| format!("bag {}: channel {}", path.display(), t.name))?);
    }
    info!(file = %path.display(), "recording");
    Ok(OpenBag { writer, path, sequences: vec![0; channels.len()], channels, messages: 0 })
}

impl OpenBag {
    fn write(&mut self, it: &Item) -> Result<()> {
        let log_ns = now_ns();
        let seq = self.sequences[it.topic];
        self.sequences[it.topic] = seq.wrapping_add(1);
        self.writer
            .write(self.channels[it.topic], seq, log_ns, it.publish_ns.unwrap_or(log_ns), &it.cdr)
            .with_context(|| format!("writing to {}", self.path.display()))?;
        self.messages += 1;
        Ok(())
    }
}

fn close_bag(bag: OpenBag) -> Result<(PathBuf, u64)> {
    let OpenBag { writer, path, messages, .. } = bag;
    writer.finish().with_context(|| format!("cannot finish bag {}", path.display()))?;
    info!(file = %path.display(), messages, "bag closed");
    Ok((path, messages))
}

/// All publishers matched?
fn all_matched(node: &Node, counts: &[Box<dyn Fn(&Node) -> usize + '_>]) -> bool {
    counts.iter().all(|f| f(node) > 0)
}

/// Runs the recorder until SIGINT/SIGTERM; always closes the open file.
pub fn run(args: RecordArgs) -> Result<()> {
    let shutdown = Shutdown::install()?;
    let c = Contract::get();
    std::fs::create_dir_all(&args.out).with_context(|| format!("cannot create {}", args.out.display()))?;
    let mut ros = RosNode::new("/", "macfn_recorder", None)?;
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

        // Topic table: index -> spec. Order: task, episode, state, reward, clock, then per agent.
        let mut specs = vec![
            TopicSpec { name: c.topics.task.clone(), type_name: StringMsg::type_name(), latched: true, per_step: false },
            TopicSpec { name: c.topics.episode.clone(), type_name: StringMsg::type_name(), latched: false, per_step: false },
            TopicSpec { name: c.topics.state.clone(), type_name: JointState::type_name(), latched: false, per_step: true },
            TopicSpec { name: c.topics.reward.clone(), type_name: JointState::type_name(), latched: false, per_step: true },
            TopicSpec { name: c.topics.clock.clone(), type_name: Clock::type_name(), latched: false, per_step: false },
        ];
        for i in 0..n {
            specs.push(TopicSpec { name: c.observation(i), type_name: JointState::type_name(), latched: false, per_step: true });
            specs.push(TopicSpec { name: c.action(i), type_name: JointState::type_name(), latched: false, per_step: true });
            specs.push(TopicSpec { name: c.policy(i), type_name: UInt8MultiArray::type_name(), latched: true, per_step: false });
            specs.push(TopicSpec { name: c.status(i), type_name: StringMsg::type_name(), latched: true, per_step: false });
        }
        let js_stamp: fn(&JointState) -> Option<Time> = |m| Some(m.header.stamp);
        let no_stamp_s: fn(&StringMsg) -> Option<Time> = |_| None;
        let no_event_s: fn(&StringMsg) -> Option<EpisodeEvent> = |_| None;
        let no_event_j: fn(&JointState) -> Option<EpisodeEvent> = |_| None;
        let ep_event: fn(&StringMsg) -> Option<EpisodeEvent> = |m| serde_json::from_str(&m.data).ok();

        let episode_sub = ros.subscription::<StringMsg>(&c.topics.episode, false)?;
        let state_sub = ros.subscription::<JointState>(&c.topics.state, false)?;
        let reward_sub = ros.subscription::<JointState>(&c.topics.reward, false)?;
        let clock_sub = ros.subscription::<Clock>(&c.topics.clock, false)?;
        let mut obs_subs = Vec::new();
        let mut act_subs = Vec::new();
        let mut pol_subs = Vec::new();
        let mut st_subs = Vec::new();
        for i in 0..n {
            obs_subs.push(ros.subscription::<JointState>(&c.observation(i), false)?);
            act_subs.push(ros.subscription::<JointState>(&c.action(i), false)?);
            pol_subs.push(ros.subscription::<UInt8MultiArray>(&c.policy(i), true)?);
            st_subs.push(ros.subscription::<StringMsg>(&c.status(i), true)?);
        }
        let mut streams: Vec<LocalBoxStream<'_, Item>> = vec![
            futures::stream::once(async move { first_task }).map(|(m, info)| Item {
                topic: 0,
                cdr: cdr::encode(&m),
                stamp: None,
                publish_ns: info.source_timestamp().map(|t| t.to_nanos().max(0) as u64),
                seq: info.sequence_number(),
                publisher: format!("{:?}", info.publisher_gid()),
                event: None,
            }).boxed_local(),
            stream_of(&task_sub, 0, no_stamp_s, no_event_s),
            stream_of(&episode_sub, 1, no_stamp_s, ep_event),
            stream_of(&state_sub, 2, js_stamp, no_event_j),
            stream_of(&reward_sub, 3, js_stamp, no_event_j),
            stream_of(&clock_sub, 4, |m: &Clock| Some(m.clock), |_| None),
        ];
        for i in 0..n {
            let base = 5 + 4 * i;
            streams.push(stream_of(&obs_subs[i], base, js_stamp, no_event_j));
            streams.push(stream_of(&act_subs[i], base + 1, js_stamp, no_event_j));
            streams.push(stream_of(&pol_subs[i], base + 2, |_| None, |_| None));
            streams.push(stream_of(&st_subs[i], base + 3, no_stamp_s, no_event_s));
        }
        let mut merged = futures::stream::select_all(streams);

        // Ready once the bridge's and the agents' publishers are matched.
        {
            let node = &ros.node;
            let mut counts: Vec<Box<dyn Fn(&Node) -> usize + '_>> = vec![
                Box::new(|nd| episode_sub.get_publisher_count(nd)),
                Box::new(|nd| state_sub.get_publisher_count(nd)),
                Box::new(|nd| reward_sub.get_publisher_count(nd)),
            ];
            for i in 0..n {
                let (o, a) = (&obs_subs[i], &act_subs[i]);
                counts.push(Box::new(move |nd| o.get_publisher_count(nd)));
                counts.push(Box::new(move |nd| a.get_publisher_count(nd)));
            }
            let start = Instant::now();
            while !all_matched(node, &counts) {
                if shutdown.requested() {
                    return Ok(());
                }
                if start.elapsed() > Duration::from_secs(60) {
                    warn!("recorder: not every publisher of the run is matched after 60 s; recording anyway");
                    break;
                }
                smol::Timer::after(Duration::from_millis(20)).await;
            }
        }

        let mut index = 0usize;
        let mut bag = open_bag(&args, index, &specs, depth)?;
        let ready = BagEvent::Ready { file: bag.path.display().to_string() };
        publish(&bag_pub, &c.topics.bag, StringMsg::new(payload::to_json(&ready)))?;
        info!(agents = n, topics = specs.len(), "recorder ready");

        let mut last_seq: HashMap<(usize, String), i64> = HashMap::new();
        let mut latched: std::collections::BTreeMap<usize, Item> = std::collections::BTreeMap::new();
        let mut dropped: u64 = 0;
        let mut last_stamp: Vec<Option<Time>> = vec![None; specs.len()];
        let mut last_end: Option<Time> = None;
        // (command, the last end stamp, when) of a completed command whose file is to be closed.
        let mut rotate: Option<(u64, Time, Instant)> = None;
        let step_ns = i64::from(c.time.step_ns);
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
                let key = (it.topic, it.publisher.clone());
                if let Some(prev) = last_seq.insert(key, it.seq) {
                    if it.seq > prev + 1 {
                        dropped += (it.seq - prev - 1) as u64;
                        warn!(topic = %specs[it.topic].name, missing = it.seq - prev - 1, "recorder missed messages (sequence gap)");
                    }
                }
                bag.write(&it)?;
                if specs[it.topic].latched {
                    latched.insert(it.topic, it.clone());
                }
                if let Some(s) = it.stamp {
                    last_stamp[it.topic] = Some(s);
                }
                match it.event {
                    Some(EpisodeEvent::End { stamp, .. }) => last_end = Some(stamp),
                    Some(EpisodeEvent::CommandDone { command, .. }) => {
                        rotate = Some((command, last_end.unwrap_or_default(), Instant::now()));
                    }
                    _ => {}
                }
            }
            if let Some((command, end, since)) = rotate {
                // Close when every per-step topic has caught up with the last episode end
                // (actions and rewards one step earlier), or after 2 s.
                let caught_up = specs.iter().zip(&last_stamp).all(|(s, l)| {
                    !s.per_step || l.is_some_and(|t| t.as_nanos() >= end.as_nanos() - step_ns)
                });
                if caught_up || since.elapsed() > Duration::from_secs(2) {
                    if !caught_up {
                        warn!(command, "closing the bag although some topics did not reach the last episode's end stamp");
                    }
                    index += 1;
                    let mut next = open_bag(&args, index, &specs, depth)?;
                    // Each file stands alone: it starts with the latest latched messages (task, policies, statuses).
                    for it in latched.values() {
                        next.write(it)?;
                    }
                    let (path, messages) = close_bag(std::mem::replace(&mut bag, next))?;
                    let ev = BagEvent::Closed { path: path.display().to_string(), command, messages };
                    publish(&bag_pub, &c.topics.bag, StringMsg::new(payload::to_json(&ev)))?;
                    rotate = None;
                }
            }
        }
        let (path, messages) = close_bag(bag)?;
        if dropped > 0 {
            warn!(dropped, "recorder missed {dropped} messages during the run (sequence gaps)");
        } else {
            info!(file = %path.display(), messages, "recorder stopped; no messages missed");
        }
        Ok(())
    })
}
