//! `macfn record`: the recorder node. Subscribes to every topic of the contract (for all
//! agents of the task announced on `/macfn/task`), or to the `--topics` given, and feeds what
//! arrives, CDR-encoded as received, to the recorder core [`macfn_bags::record::Router`],
//! which writes the rosbag2-layout MCAP files and decides where one ends and the next begins;
//! the node publishes the core's `BagEvent`s on `/macfn/bag` and writes its drop report.
//!
//! - Files: `<prefix>_000.mcap`, `<prefix>_001.mcap`, ..., numbered on after the files an
//!   earlier recorder left in the directory (never overwritten). A new file starts after
//!   each command the bridge completes (`command_done`) and, with `--max-bag-size` /
//!   `--max-bag-duration`, at the first episode end after the open file passed a limit.
//!   Every file starts with the newest latched messages (task, policies, statuses), so it
//!   stands alone, and holds whole episodes only: messages are routed to a file by their
//!   sim-time stamp, so the terminal actions of an episode that arrive after its `end` event
//!   still land in the file of that episode (see [`macfn_bags::record`]).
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
//!   so the earlier report stays) says whether any were missed. The latched messages re-written
//!   at the start of a file are not received again and not counted.

use std::time::{Duration, Instant};

use anyhow::{bail, Context as _, Result};
use futures::{stream::LocalBoxStream, FutureExt, StreamExt};
use macfn_bags::{
    record::{CatchUp, DropCounter, Message, Now, Router, Topic},
    QosProfileInfo,
};
use macfn_msgs::{
    cdr,
    contract::{self, Contract, TopicQos},
    payload::{self, BagEvent, EpisodeEvent},
    ros::RosMessage,
    Clock, DiagnosticArray, DiagnosticStatus, JointState, StringMsg, Time, UInt8MultiArray,
};
use ros2_client::{Publisher, Subscription};
use serde::de::DeserializeOwned;
use tracing::{info, warn};

use crate::{
    diagnostics::{self, kv},
    ros::{next_valid, publish, RosNode, RosSetup, Shutdown},
};

/// A task announcement with more agents than this is refused (logged, the recorder keeps
/// waiting for a valid one): each agent costs four DDS readers.
pub const MAX_AGENTS: usize = 256;

/// What a subscription delivers: a message, or one that could not be decoded.
enum Item {
    Msg(Message),
    Undecodable { topic: usize, error: String },
}

/// The recorder's default ROS node name (`-r __node:=` renames it).
pub const NODE_NAME: &str = "macfn_recorder";

mod args;
pub use args::RecordArgs;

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
    /// What the core records (name, type, latched, written, caught up for).
    topic: Topic,
    role: Role,
    /// The recorder waits (up to 60 s) for a publisher before it reports ready.
    wait_for_publisher: bool,
    /// Given with --topics NAME:TYPE (not a contract topic).
    extra: bool,
}

fn item_of<M: RosMessage>(topic: usize, m: &M, info: &ros2_client::MessageInfo, stamp: Option<Time>, event: Option<EpisodeEvent>) -> Message {
    Message {
        topic,
        cdr: cdr::encode(m),
        stamp: stamp.map(|s| s.as_nanos()),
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
        .map(move |r| match r {
            Ok((m, info)) => {
                let (stamp, event) = extract(&m);
                Item::Msg(item_of(topic, &m, &info, stamp, event))
            }
            Err(e) => Item::Undecodable { topic, error: format!("{e:?}") },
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
        let name = spec.topic.name.as_str();
        let q = TopicQos { latched: spec.topic.latched, depth: if spec.topic.latched { 1 } else { ros.contract().qos.depth } };
        Ok(match spec.topic.type_name.as_str() {
            t if t == StringMsg::type_name() => Self::Str(ros.subscription_named(name, q)?),
            t if t == JointState::type_name() => Self::Joint(ros.subscription_named(name, q)?),
            t if t == Clock::type_name() => Self::Clock(ros.subscription_named(name, q)?),
            t if t == UInt8MultiArray::type_name() => Self::Bytes(ros.subscription_named(name, q)?),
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
    use contract::Topic as T;
    macfn_bags::record::contract_topics(c, n)
        .into_iter()
        .map(|(key, topic)| {
            let role = match key {
                T::Task => Role::Task,
                T::Episode => Role::Episode,
                T::State | T::Reward | T::Observation(_) | T::Action(_) => Role::Step,
                T::Clock => Role::Clock,
                _ => Role::Plain,
            };
            TopicSpec { wait_for_publisher: !topic.latched && matches!(role, Role::Episode | Role::Step), topic, role, extra: false }
        })
        .collect()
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
            if all.iter().any(|s| s.topic.name == name) {
                bail!("--topics {w}: {name} is a contract topic; give it without a type");
            }
            if !known_type(type_name) {
                bail!("--topics {w}: the recorder cannot record type {type_name}");
            }
            let topic = Topic { name: name.to_owned(), type_name: type_name.to_owned(), latched: false, write: true, catch_up: CatchUp::No, offered_qos: None };
            extra.push(TopicSpec { topic, role: Role::Plain, wait_for_publisher: false, extra: true });
        } else {
            let Some(k) = all.iter().position(|s| s.topic.name == w) else {
                bail!("--topics {w}: not a topic of the contract for {n} agents (give NAME:TYPE for an extra topic)");
            };
            chosen[k] = true;
        }
    }
    let mut out = Vec::new();
    for (k, mut s) in all.drain(..).enumerate() {
        if matches!(s.role, Role::Task | Role::Episode) {
            s.topic.write = chosen[k];
            out.push(s);
        } else if chosen[k] {
            out.push(s);
        }
    }
    out.extend(extra);
    Ok(out)
}

/// Publishes the core's events on `/macfn/bag`.
fn announce(bag_pub: &Publisher<StringMsg>, topic: &str, events: Vec<BagEvent>) -> Result<()> {
    for ev in events {
        publish(bag_pub, topic, StringMsg::new(payload::to_json(&ev)))?;
    }
    Ok(())
}

/// Runs the recorder until SIGINT/SIGTERM; always closes the open file.
pub fn run(args: RecordArgs, c: &Contract, setup: &RosSetup) -> Result<()> {
    let shutdown = Shutdown::install()?;
    let options = args.options(c);
    options.validate().context("macfn record")?;
    std::fs::create_dir_all(&args.out).with_context(|| format!("cannot create {}", args.out.display()))?;
    let mut ros = RosNode::create(setup, c, vec![])?;
    let bag_pub = ros.publisher::<StringMsg>(contract::Topic::Bag)?;
    let task_sub = ros.subscription::<StringMsg>(contract::Topic::Task)?;
    let diag_pub = ros.publisher::<DiagnosticArray>(contract::Topic::Diagnostics)?;
    let diag_topic = ros.name(contract::Topic::Diagnostics);
    let (fqn, node) = (setup.identity.fully_qualified(), setup.identity.name.clone());

    crate::ros::block_on(async {
        info!(topic = %c.topics.task, "recorder waiting for the task metadata");
        let rejected_tasks = std::cell::Cell::new(0u64);
        let parse_task = |m: &StringMsg| {
            let t = macfn_msgs::Task::parse(&c.topics.task, &m.data).map_err(|e| e.to_string()).and_then(|t| {
                if t.n_agents > MAX_AGENTS {
                    Err(format!("task {} announces {} agents; the recorder records at most {MAX_AGENTS}", t.task, t.n_agents))
                } else {
                    Ok(t)
                }
            });
            if t.is_err() {
                rejected_tasks.set(rejected_tasks.get() + 1);
            }
            t
        };
        let first_task = futures::select! {
            r = next_valid(&task_sub, &c.topics.task, parse_task).fuse() => r?,
            _ = shutdown.wait().fuse() => return Ok(()),
        };
        let (task, first_task) = (first_task.0, (first_task.1, first_task.2));
        let n = task.n_agents;
        let specs = select_topics(c, n, &args.topics)?;

        // subs[k] for specs[k], k >= 1 (index 0 is the task, read through task_sub).
        let mut subs = Vec::new();
        for s in &specs[1..] {
            subs.push(AnySub::new(&mut ros, s)?);
        }
        let first = Item::Msg(item_of(0, &first_task.0, &first_task.1, None, None));
        let mut streams: Vec<LocalBoxStream<'_, Item>> =
            vec![futures::stream::once(async move { first }).boxed_local(), stream_of(&task_sub, 0, |_| (None, None))];
        for (k, sub) in subs.iter().enumerate() {
            streams.push(sub.stream(k + 1, specs[k + 1].role));
        }
        let mut merged = futures::stream::select_all(streams);

        // Ready once the bridge's and the agents' publishers are matched.
        let start = Instant::now();
        let waits: Vec<(&AnySub, &str)> = subs.iter().zip(&specs[1..]).filter(|(_, s)| s.wait_for_publisher).map(|(a, s)| (a, s.topic.name.as_str())).collect();
        while !waits.iter().all(|(s, topic)| s.publisher_count(&ros, topic) > 0) {
            if shutdown.requested() {
                return Ok(());
            }
            if start.elapsed() > Duration::from_secs(60) {
                warn!("recorder: not every publisher of the run is matched after 60 s; recording anyway");
                break;
            }
            crate::ros::sleep(Duration::from_millis(20)).await;
        }

        // Extra topics (--topics NAME:TYPE) are stored with the QoS their publishers offered,
        // as `ros2 bag record` does; the contract's own topics with the contract's.
        let mut topics: Vec<Topic> = specs.iter().map(|s| s.topic.clone()).collect();
        for (t, s) in topics.iter_mut().zip(&specs) {
            if s.extra {
                let offered: Vec<QosProfileInfo> = ros.discovered_publications(&t.name).iter().map(offered_qos).collect();
                if offered.is_empty() {
                    warn!(topic = %t.name, "no publisher discovered yet: its QoS is stored as the recorder's subscription (reliable, volatile)");
                } else {
                    t.offered_qos = Some(offered);
                }
            }
        }
        let recorded = topics.clone();
        let mut router = Router::open(options.clone(), topics, Now::system()).with_context(|| format!("cannot start recording in {}", args.out.display()))?;
        let ready = BagEvent::Ready { file: router.current_path().display().to_string() };
        publish(&bag_pub, &c.topics.bag, StringMsg::new(payload::to_json(&ready)))?;
        info!(agents = n, topics = specs.iter().filter(|s| s.topic.write).count(), max_bag_size = ?options.max_bytes, max_bag_duration = ?options.max_duration, "recorder ready");

        let mut stats = RecorderStats { rejected_tasks: rejected_tasks.get(), ..Default::default() };
        let mut last_diag = Instant::now();
        loop {
            let item = futures::select! {
                it = merged.next().fuse() => match it {
                    Some(it) => Some(it),
                    None => break, // every subscription ended
                },
                _ = shutdown.wait().fuse() => break,
                _ = crate::ros::sleep(Duration::from_millis(50)).fuse() => None,
            };
            let events = match item {
                Some(Item::Msg(m)) => {
                    stats.count(&m, &recorded);
                    router.message(m, Now::system())
                }
                Some(Item::Undecodable { topic, error }) => {
                    stats.undecodable += 1;
                    if stats.undecodable == 1 || stats.undecodable.is_multiple_of(100) {
                        let name = recorded.get(topic).map_or("?", |t| t.name.as_str());
                        warn!(topic = %name, count = stats.undecodable, "recorder: undecodable message ignored: {error}");
                    }
                    router.tick(Now::system())
                }
                None => router.tick(Now::system()),
            };
            announce(&bag_pub, &c.topics.bag, events.context("recording")?)?;
            if last_diag.elapsed() >= diagnostics::PERIOD {
                last_diag = Instant::now();
                publish(&diag_pub, &diag_topic, stats.diagnostics(&router, &node, &fqn))?;
            }
        }
        let fin = router.finish(Now::system()).context("closing the bag files")?;
        announce(&bag_pub, &c.topics.bag, fin.events)?;
        info!(file = %fin.last.display(), messages = fin.messages, files = fin.files.len(), "recorder stopped");
        fin.drops.write(&fin.drops_path, &fin.files).context("writing the drop report")?;
        Ok(())
    })?
}

/// What the recorder reports on `/diagnostics`.
#[derive(Default)]
struct RecorderStats {
    messages: u64,
    bytes: u64,
    undecodable: u64,
    rejected_tasks: u64,
    drops: DropCounter,
}

impl RecorderStats {
    fn count(&mut self, m: &Message, topics: &[Topic]) {
        self.messages += 1;
        self.bytes += m.cdr.len() as u64;
        if let Some(t) = topics.get(m.topic) {
            self.drops.add(m, t);
        }
    }

    /// Files closed and the open one, messages and CDR bytes received, messages missed
    /// (by sequence numbers), undecodable messages, refused task announcements.
    fn diagnostics(&self, router: &Router, node: &str, fqn: &str) -> DiagnosticArray {
        let meta = router.metadata();
        let open = router.current_path();
        let on_disk: u64 = meta.files.iter().filter_map(|f| std::fs::metadata(open.with_file_name(&f.path)).ok()).map(|m| m.len()).sum::<u64>()
            + std::fs::metadata(open).map_or(0, |m| m.len());
        let drops = self.drops.report();
        let (level, message) = if drops.missing > 0 || self.undecodable > 0 {
            (DiagnosticStatus::WARN, format!("{} messages missed, {} undecodable", drops.missing, self.undecodable))
        } else {
            (DiagnosticStatus::OK, format!("recording {}", open.display()))
        };
        let values = vec![
            kv("files_closed", meta.files.len()),
            kv("file_open", open.display()),
            kv("messages", self.messages),
            kv("bytes_received", self.bytes),
            kv("bytes_on_disk", on_disk),
            kv("drops_missing", drops.missing),
            kv("drops_out_of_order", drops.out_of_order),
            kv("undecodable", self.undecodable),
            kv("rejected_tasks", self.rejected_tasks),
        ];
        diagnostics::array(vec![diagnostics::status(level, format!("{node}: recorder"), message, fqn, values)])
    }
}

/// A discovered writer's announced QoS as rosbag2 stores it: history and depth are never
/// announced over DDS (rmw reports them as unknown, 0); a policy it did not announce has
/// the DDS default.
fn offered_qos(p: &ros2_client::dds::rustdds::discovery::PublicationBuiltinTopicData) -> QosProfileInfo {
    use macfn_bags::qos::{Durability as D, History, Liveliness as L, Reliability as R, RmwTime};
    use ros2_client::dds::rustdds::policy;
    let ns = |d: ros2_client::dds::rustdds::Duration| u64::try_from(d.to_nanoseconds()).ok();
    let (liveliness, lease) = match p.liveliness {
        Some(policy::Liveliness::Automatic { lease_duration }) => (L::Automatic, RmwTime::from_nanos(ns(lease_duration))),
        Some(policy::Liveliness::ManualByTopic { lease_duration }) => (L::ManualByTopic, RmwTime::from_nanos(ns(lease_duration))),
        Some(policy::Liveliness::ManualByParticipant { lease_duration }) => (L::Unknown, RmwTime::from_nanos(ns(lease_duration))),
        None => (L::Automatic, RmwTime::INFINITE),
    };
    QosProfileInfo {
        history: History::Unknown,
        depth: 0,
        // DDS's default for a writer is reliable.
        reliability: match p.reliability {
            Some(policy::Reliability::BestEffort) => R::BestEffort,
            _ => R::Reliable,
        },
        durability: match p.durability {
            Some(policy::Durability::TransientLocal) => D::TransientLocal,
            Some(policy::Durability::Volatile) | None => D::Volatile,
            Some(_) => D::Unknown,
        },
        deadline: p.deadline.map_or(RmwTime::INFINITE, |d| RmwTime::from_nanos(ns(d.0))),
        lifespan: p.lifespan.map_or(RmwTime::INFINITE, |l| RmwTime::from_nanos(ns(l.duration))),
        liveliness,
        liveliness_lease_duration: lease,
        avoid_ros_namespace_conventions: false,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn an_extra_topic_keeps_the_qos_its_publisher_offered() {
        use ros2_client::dds::rustdds::{discovery::PublicationBuiltinTopicData, policy, Duration as DdsDuration, GUID};
        let mut p = PublicationBuiltinTopicData::new(GUID::GUID_UNKNOWN, None, "rt/extra".into(), "std_msgs::msg::dds_::String_".into(), None);
        // Nothing announced: DDS's defaults for a writer, history unknown.
        let q = offered_qos(&p);
        assert_eq!(
            (q.history, q.depth, q.reliability, q.durability),
            (macfn_bags::History::Unknown, 0, macfn_bags::Reliability::Reliable, macfn_bags::Durability::Volatile)
        );
        assert_eq!(q.deadline, macfn_bags::RmwTime::INFINITE);
        // A sensor-style publisher: best effort, transient local, a 0.5 s deadline, manual liveliness.
        p.reliability = Some(policy::Reliability::BestEffort);
        p.durability = Some(policy::Durability::TransientLocal);
        p.deadline = Some(policy::Deadline(DdsDuration::from_millis(500)));
        p.liveliness = Some(policy::Liveliness::ManualByTopic { lease_duration: DdsDuration::from_secs(2) });
        let q = offered_qos(&p);
        assert_eq!(
            (q.reliability, q.durability, q.liveliness),
            (macfn_bags::Reliability::BestEffort, macfn_bags::Durability::TransientLocal, macfn_bags::Liveliness::ManualByTopic)
        );
        assert_eq!((q.deadline.sec, q.deadline.nsec), (0, 500_000_000));
        assert_eq!((q.liveliness_lease_duration.sec, q.liveliness_lease_duration.nsec), (2, 0));
    }

    #[test]
    fn topic_selection_keeps_task_and_episode_for_rotation() {
        let c = &Contract::default();
        let all = select_topics(c, 2, &[]).unwrap();
        assert_eq!(all.len(), 6 + 2 * 4);
        assert!(all.iter().all(|s| s.topic.write));
        let sel = select_topics(c, 2, &["/agent_1/action".into(), "/extra:sensor_msgs/msg/JointState".into()]).unwrap();
        let names: Vec<(&str, bool)> = sel.iter().map(|s| (s.topic.name.as_str(), s.topic.write)).collect();
        assert_eq!(names, [("/macfn/task", false), ("/macfn/episode", false), ("/agent_1/action", true), ("/extra", true)]);
        assert!(select_topics(c, 2, &["/agent_2/action".into()]).unwrap_err().to_string().contains("not a topic of the contract for 2 agents"));
        assert!(select_topics(c, 2, &["/x:foo_msgs/msg/Bar".into()]).unwrap_err().to_string().contains("cannot record type"));
    }
}
