//! One linear pass over a bag: the header profile, per-topic counts, and the decoded
//! contract topics keyed by sim-time stamp. A file with a valid summary must read to its
//! end; one without (recorder killed) is read up to the first unreadable record.

use std::collections::{BTreeMap, HashMap};
use std::path::{Path, PathBuf};

use macfn_msgs::contract::Contract;
use macfn_msgs::payload::{self, EpisodeEvent, TaskInfo};
use macfn_msgs::ros::RosMessage;
use macfn_msgs::{cdr, JointState, StringMsg};
use mcap::read::Options;
use mcap::records::Record;

use crate::{Error, Result};

/// Per-topic facts.
#[derive(Clone, Debug, Default)]
pub(crate) struct TopicStat {
    pub type_name: String,
    pub count: u64,
}

/// Vectors keyed by stamp (ns); a second message at a stamp is recorded in `duplicates`.
#[derive(Debug, Default)]
pub(crate) struct Series {
    pub by_stamp: BTreeMap<i64, Vec<f64>>,
    pub duplicates: BTreeMap<i64, usize>,
}

impl Series {
    fn insert(&mut self, stamp: i64, v: Vec<f64>) {
        if self.by_stamp.contains_key(&stamp) {
            *self.duplicates.entry(stamp).or_insert(0) += 1;
        } else {
            self.by_stamp.insert(stamp, v);
        }
    }
}

#[derive(Debug, Default)]
pub(crate) struct StepData {
    pub states: Series,
    /// `[reward, done]` as published.
    pub rewards: Series,
    pub obs: BTreeMap<usize, Series>,
    pub actions: BTreeMap<usize, Series>,
}

#[derive(Debug)]
pub(crate) struct Scan {
    pub path: PathBuf,
    pub profile: String,
    pub library: String,
    pub closed_properly: bool,
    /// Why reading stopped early, for a file without a valid summary.
    pub stopped: Option<String>,
    pub topics: BTreeMap<String, TopicStat>,
    pub message_count: u64,
    pub log_bounds: Option<(u64, u64)>,
    pub task: Option<TaskInfo>,
    /// Episode events in file order.
    pub events: Vec<EpisodeEvent>,
    pub steps: StepData,
}

#[derive(Clone, Copy, Debug)]
enum Kind {
    Task,
    Episode,
    State,
    Reward,
    Obs(usize),
    Action(usize),
    Other,
}

fn mcap_err(path: &Path, e: mcap::McapError) -> Error {
    Error::Mcap { path: path.to_path_buf(), detail: e.to_string() }
}

/// Checks that a contract topic's channel carries the type we expect, in CDR.
fn check_channel(path: &Path, ch: &mcap::Channel, expected: &str) -> Result<()> {
    let bad = |detail: String| Err(Error::Schema { path: path.to_path_buf(), topic: ch.topic.clone(), detail });
    let Some(schema) = ch.schema.as_ref() else {
        return bad(format!("channel has no schema (expected {expected})"));
    };
    if schema.name != expected {
        return bad(format!("schema {:?} where the contract says {expected}", schema.name));
    }
    if schema.encoding != "ros2msg" && schema.encoding != "ros2idl" {
        return bad(format!("schema encoding {:?}, expected \"ros2msg\"", schema.encoding));
    }
    if ch.message_encoding != "cdr" {
        return bad(format!("message encoding {:?}, expected \"cdr\"", ch.message_encoding));
    }
    Ok(())
}

fn classify(path: &Path, ch: &mcap::Channel, contract: &Contract) -> Result<Kind> {
    let t = &contract.topics;
    let js = JointState::type_name();
    let st = StringMsg::type_name();
    let (kind, expected) = if ch.topic == t.task {
        (Kind::Task, &st)
    } else if ch.topic == t.episode {
        (Kind::Episode, &st)
    } else if ch.topic == t.state {
        (Kind::State, &js)
    } else if ch.topic == t.reward {
        (Kind::Reward, &js)
    } else {
        match contract.agent_topic(&ch.topic) {
            Some((i, "observation")) => (Kind::Obs(i), &js),
            Some((i, "action")) => (Kind::Action(i), &js),
            _ => return Ok(Kind::Other),
        }
    };
    check_channel(path, ch, expected)?;
    Ok(kind)
}

/// Reads and checks the header record; returns (profile, library).
fn header(path: &Path, buf: &[u8]) -> Result<(String, String)> {
    if !buf.starts_with(mcap::MAGIC) {
        return Err(Error::NotMcap { path: path.to_path_buf() });
    }
    let mut records = mcap::read::LinearReader::new_with_options(buf, Options::IgnoreEndMagic.into())
        .map_err(|e| mcap_err(path, e))?;
    match records.next() {
        Some(Ok(Record::Header(h))) => {
            if h.profile != "ros2" {
                return Err(Error::Profile { path: path.to_path_buf(), profile: h.profile });
            }
            Ok((h.profile, h.library))
        }
        Some(Ok(_)) => Err(Error::Mcap { path: path.to_path_buf(), detail: "first record is not a header".into() }),
        Some(Err(e)) => Err(mcap_err(path, e)),
        None => Err(Error::Mcap { path: path.to_path_buf(), detail: "file ends before the header record".into() }),
    }
}

/// Does the file end with a footer and a summary that parse?
fn closed_properly(buf: &[u8]) -> bool {
    mcap::read::footer(buf).is_ok() && matches!(mcap::read::Summary::read(buf), Ok(Some(_)))
}

pub(crate) fn scan_file(path: &Path) -> Result<Scan> {
    let buf = std::fs::read(path).map_err(|source| Error::Io { path: path.to_path_buf(), source })?;
    scan_bytes(path, &buf)
}

pub(crate) fn scan_bytes(path: &Path, buf: &[u8]) -> Result<Scan> {
    let (profile, library) = header(path, buf)?;
    let contract = Contract::get();
    let closed = closed_properly(buf);
    let mut scan = Scan {
        path: path.to_path_buf(),
        profile,
        library,
        closed_properly: closed,
        stopped: None,
        topics: BTreeMap::new(),
        message_count: 0,
        log_bounds: None,
        task: None,
        events: Vec::new(),
        steps: StepData::default(),
    };
    let stream = mcap::read::MessageStream::new_with_options(buf, Options::IgnoreEndMagic | Options::ValidateChunkCrcs)
        .map_err(|e| mcap_err(path, e))?;
    let mut kinds: HashMap<u16, Kind> = HashMap::new();
    for item in stream {
        let msg = match item {
            Ok(m) => m,
            Err(e) if !closed => {
                scan.stopped = Some(format!("{e} after {} messages", scan.message_count));
                break;
            }
            Err(e) => return Err(mcap_err(path, e)),
        };
        let ch = &msg.channel;
        let kind = match kinds.get(&ch.id) {
            Some(k) => *k,
            None => {
                let k = classify(path, ch, contract)?;
                kinds.insert(ch.id, k);
                k
            }
        };
        let stat = scan.topics.entry(ch.topic.clone()).or_default();
        if stat.type_name.is_empty() {
            stat.type_name = ch.schema.as_ref().map(|s| s.name.clone()).unwrap_or_default();
        }
        stat.count += 1;
        scan.message_count += 1;
        scan.log_bounds = Some(match scan.log_bounds {
            None => (msg.log_time, msg.log_time),
            Some((a, b)) => (a.min(msg.log_time), b.max(msg.log_time)),
        });
        let decode_err = |source| Error::Decode { path: path.to_path_buf(), topic: ch.topic.clone(), log_time: msg.log_time, source };
        match kind {
            Kind::Other => {}
            Kind::Task | Kind::Episode => {
                let s: StringMsg = cdr::decode(&msg.data).map_err(decode_err)?;
                if let Kind::Task = kind {
                    let task: TaskInfo = payload::parse(&ch.topic, "TaskInfo", &s.data).map_err(decode_err)?;
                    match &scan.task {
                        None => scan.task = Some(task),
                        Some(prev) => {
                            if let Some((field, _, _)) = crate::reader::task_difference(prev, &task) {
                                return Err(Error::TaskConflict { path: path.to_path_buf(), field });
                            }
                        }
                    }
                } else {
                    let ev: EpisodeEvent = payload::parse(&ch.topic, "EpisodeEvent", &s.data).map_err(decode_err)?;
                    scan.events.push(ev);
                }
            }
            Kind::State | Kind::Reward | Kind::Obs(_) | Kind::Action(_) => {
                let js: JointState = cdr::decode(&msg.data).map_err(decode_err)?;
                let stamp = js.header.stamp.as_nanos();
                let st = &mut scan.steps;
                match kind {
                    Kind::State => st.states.insert(stamp, js.position),
                    Kind::Reward => st.rewards.insert(stamp, js.position),
                    Kind::Obs(i) => st.obs.entry(i).or_default().insert(stamp, js.position),
                    Kind::Action(i) => st.actions.entry(i).or_default().insert(stamp, js.effort),
                    _ => {}
                }
            }
        }
    }
    Ok(scan)
}
