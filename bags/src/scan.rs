//! One linear pass over a bag: the header profile, per-topic counts, and the decoded
//! contract topics keyed by sim-time stamp. A file with a valid summary must read to its
//! end; one without (recorder killed) is read up to the first unreadable record.

use std::collections::{BTreeMap, HashMap};
use std::io::{Read, Seek, SeekFrom};
use std::path::{Path, PathBuf};

use macfn_msgs::contract::Contract;
use macfn_msgs::payload::{self, EpisodeEvent, TaskInfo};
use macfn_msgs::ros::RosMessage;
use macfn_msgs::{cdr, JointState, StringMsg};
use mcap::records::Record;
use mcap::sans_io::{LinearReadEvent, LinearReader, LinearReaderOptions};

use crate::episodes::StepData;
use crate::error::{Error, Result};

/// Per-topic facts.
#[derive(Clone, Debug, Default)]
pub(crate) struct TopicStat {
    pub type_name: String,
    pub count: u64,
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
    /// Messages that could not be decoded as their topic's payload, skipped: per topic, how
    /// many and the first one's error.
    pub undecodable: BTreeMap<String, (usize, String)>,
    /// A second, valid TaskInfo that differs from the first (the field): not one run's bag.
    pub conflict: Option<&'static str>,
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

/// A channel as the file declares it.
struct Chan {
    topic: String,
    /// (name, encoding) of its schema; `None` for schema id 0.
    schema: Option<(String, String)>,
    message_encoding: String,
}

/// Checks that a contract topic's channel carries the type we expect, in CDR.
fn check_channel(path: &Path, ch: &Chan, expected: &str) -> Result<()> {
    let bad = |detail: String| Err(Error::Schema { path: path.to_path_buf(), topic: ch.topic.clone(), detail });
    let Some((name, encoding)) = ch.schema.as_ref() else {
        return bad(format!("channel has no schema (expected {expected})"));
    };
    if name != expected {
        return bad(format!("schema {name:?} where the contract says {expected}"));
    }
    if encoding != "ros2msg" && encoding != "ros2idl" {
        return bad(format!("schema encoding {encoding:?}, expected \"ros2msg\""));
    }
    if ch.message_encoding != "cdr" {
        return bad(format!("message encoding {:?}, expected \"cdr\"", ch.message_encoding));
    }
    Ok(())
}

fn classify(path: &Path, ch: &Chan, contract: &Contract) -> Result<Kind> {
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

/// Does the file end with a valid footer whose summary section is a whole sequence of
/// records, statistics among them? Reads only the footer and the summary section.
/// (mcap's `Summary::read` is not used: it trusts the length fields inside records, and a
/// corrupt one makes it allocate gigabytes; found by the fuzz target in fuzz/.)
fn closed_properly<R: Read + Seek>(r: &mut R, len: u64) -> std::io::Result<bool> {
    const FOOTER_RECORD: u64 = 1 + 8 + 20;
    let magic = mcap::MAGIC.len() as u64;
    if len < 2 * magic + FOOTER_RECORD {
        return Ok(false);
    }
    let footer_at = len - magic - FOOTER_RECORD;
    let mut tail = [0u8; (FOOTER_RECORD as usize) + 8];
    r.seek(SeekFrom::Start(footer_at))?;
    r.read_exact(&mut tail)?;
    let u64_at = |b: &[u8], k: usize| u64::from_le_bytes([b[k], b[k + 1], b[k + 2], b[k + 3], b[k + 4], b[k + 5], b[k + 6], b[k + 7]]);
    if &tail[FOOTER_RECORD as usize..] != mcap::MAGIC || tail[0] != 0x02 || u64_at(&tail, 1) != 20 {
        return Ok(false);
    }
    let start = u64_at(&tail, 9);
    if start < magic || start >= footer_at {
        return Ok(false);
    }
    let mut summary = vec![0u8; (footer_at - start) as usize];
    r.seek(SeekFrom::Start(start))?;
    r.read_exact(&mut summary)?;
    let (mut off, mut statistics) = (0usize, false);
    while off < summary.len() {
        let Some(head) = summary.get(off..off + 9) else { return Ok(false) };
        let Some(end) = usize::try_from(u64_at(head, 1)).ok().and_then(|l| (off + 9).checked_add(l)).filter(|&e| e <= summary.len()) else {
            return Ok(false);
        };
        statistics |= head[0] == 0x0B;
        off = end;
    }
    Ok(statistics)
}

/// Reads until `out` is full or the end of the input; returns the bytes read.
fn read_full<R: Read>(r: &mut R, out: &mut [u8]) -> std::io::Result<usize> {
    let mut n = 0;
    while n < out.len() {
        match r.read(&mut out[n..]) {
            Ok(0) => break,
            Ok(k) => n += k,
            Err(e) if e.kind() == std::io::ErrorKind::Interrupted => {}
            Err(e) => return Err(e),
        }
    }
    Ok(n)
}

/// The records the scan needs, parsed by mcap only after checking that the length of every
/// string and map inside them fits the record (mcap allocates what a length field says
/// before reading). Other records are skipped: `Ok(None)`.
fn parse_bounded(opcode: u8, body: &[u8]) -> std::result::Result<Option<Record<'_>>, String> {
    fn skip(body: &[u8], off: &mut usize, n: usize) -> std::result::Result<(), String> {
        *off = off.checked_add(n).filter(|&e| e <= body.len()).ok_or_else(|| format!("record of {} bytes is too short", body.len()))?;
        Ok(())
    }
    fn len32(body: &[u8], off: &mut usize) -> std::result::Result<usize, String> {
        let b = body.get(*off..*off + 4).ok_or("record ends inside a length field")?;
        *off += 4;
        Ok(u32::from_le_bytes([b[0], b[1], b[2], b[3]]) as usize)
    }
    fn string(body: &[u8], off: &mut usize) -> std::result::Result<(), String> {
        let n = len32(body, off)?;
        skip(body, off, n).map_err(|_| format!("string of {n} bytes overruns its record"))
    }
    let mut off = 0usize;
    match opcode {
        0x01 => {
            string(body, &mut off)?;
            string(body, &mut off)?;
        }
        0x03 => {
            skip(body, &mut off, 2)?;
            string(body, &mut off)?;
            string(body, &mut off)?;
        }
        0x04 => {
            skip(body, &mut off, 4)?;
            string(body, &mut off)?;
            string(body, &mut off)?;
            let n = len32(body, &mut off)?;
            let end = off.checked_add(n).filter(|&e| e <= body.len()).ok_or_else(|| format!("map of {n} bytes overruns its record"))?;
            while off < end {
                string(&body[..end], &mut off)?;
                string(&body[..end], &mut off)?;
            }
        }
        0x06 => {
            skip(body, &mut off, 8 + 8 + 8 + 4)?;
            string(body, &mut off)?;
        }
        0x05 | 0x0F => {}
        _ => return Ok(None),
    }
    mcap::read::parse_record(opcode, body).map(Some).map_err(|e| e.to_string())
}

/// Streams the file (memory: one chunk at a time, plus the decoded contract topics).
pub(crate) fn scan_file(path: &Path, contract: &Contract) -> Result<Scan> {
    let io = |source| Error::Io { path: path.to_path_buf(), source };
    let file = std::fs::File::open(path).map_err(io)?;
    let len = file.metadata().map_err(io)?.len();
    Ok(scan_with(path, &mut std::io::BufReader::with_capacity(1 << 20, file), len, false, contract)?.0)
}

/// Largest record or decompressed chunk we accept: generous for real files, but bounded,
/// so that a corrupt length field cannot ask for an absurd allocation.
fn record_limit(file_len: usize) -> usize {
    file_len.saturating_mul(64).clamp(64 << 20, 4 << 30)
}

/// What to do after a record.
enum Flow {
    Go,
    /// The file is damaged here: an error if it was closed properly, else the end of it.
    Damaged(String),
}

/// Decompresses a chunk's records, checking sizes and the CRC. mcap's own chunk readers are
/// not used: they trust length fields (huge allocations, overflow panics on corrupt input).
fn chunk_records(header: &mcap::records::ChunkHeader, data: &[u8], limit: usize) -> std::result::Result<Vec<u8>, String> {
    use std::io::Read;
    let size = usize::try_from(header.uncompressed_size).ok().filter(|&n| n <= limit);
    let Some(size) = size else {
        return Err(format!("chunk claims {} uncompressed bytes", header.uncompressed_size));
    };
    let out = match header.compression.as_str() {
        "" => data.to_vec(),
        "zstd" => zstd::bulk::decompress(data, size).map_err(|e| format!("zstd chunk: {e}"))?,
        "lz4" => {
            let mut out = Vec::new();
            let dec = lz4::Decoder::new(data).map_err(|e| format!("lz4 chunk: {e}"))?;
            dec.take(size as u64 + 1).read_to_end(&mut out).map_err(|e| format!("lz4 chunk: {e}"))?;
            out
        }
        other => return Err(format!("unsupported chunk compression {other:?}")),
    };
    if out.len() != size {
        return Err(format!("chunk decompressed to {} bytes instead of {size}", out.len()));
    }
    if header.uncompressed_crc != 0 {
        let crc = crc32fast::hash(&out);
        if crc != header.uncompressed_crc {
            return Err(format!("chunk CRC failed (expected {:08X}, got {crc:08X})", header.uncompressed_crc));
        }
    }
    Ok(out)
}

struct State<'c> {
    scan: Scan,
    contract: &'c Contract,
    schemas: HashMap<u16, (String, String)>,
    channels: HashMap<u16, (Chan, Option<Kind>)>,
    limit: usize,
    /// `Some`: keep every message undecoded (see [`read_messages`]) instead of decoding the contract topics.
    raw: Option<Vec<RawMessage>>,
}

impl State<'_> {
    fn record(&mut self, record: Record<'_>) -> Result<Flow> {
        match record {
            Record::Schema { header, .. } => {
                self.schemas.insert(header.id, (header.name, header.encoding));
            }
            Record::Channel(c) => {
                let schema = if c.schema_id == 0 {
                    None
                } else {
                    match self.schemas.get(&c.schema_id) {
                        Some(s) => Some(s.clone()),
                        None => return Ok(Flow::Damaged(format!("channel {} ({}) references unknown schema {}", c.id, c.topic, c.schema_id))),
                    }
                };
                let chan = Chan { topic: c.topic, schema, message_encoding: c.message_encoding };
                self.channels.entry(c.id).or_insert((chan, None));
            }
            Record::Message { header, data } => {
                let Some((ch, kind)) = self.channels.get_mut(&header.channel_id) else {
                    return Ok(Flow::Damaged(format!("message references unknown channel {}", header.channel_id)));
                };
                if let Some(raw) = self.raw.as_mut() {
                    self.scan.count(ch, header.log_time);
                    raw.push(RawMessage {
                        topic: ch.topic.clone(),
                        type_name: ch.schema.as_ref().map(|s| s.0.clone()).unwrap_or_default(),
                        sequence: header.sequence,
                        log_time: header.log_time,
                        publish_time: header.publish_time,
                        data: data.into_owned(),
                    });
                    return Ok(Flow::Go);
                }
                let kind = match kind {
                    Some(k) => *k,
                    None => {
                        let k = classify(&self.scan.path, ch, self.contract)?;
                        *kind = Some(k);
                        k
                    }
                };
                self.scan.add(ch, kind, header.log_time, &data)?;
            }
            Record::Chunk { header, data } => {
                let records = match chunk_records(&header, &data, self.limit) {
                    Ok(r) => r,
                    Err(e) => return Ok(Flow::Damaged(e)),
                };
                let mut off = 0usize;
                while off < records.len() {
                    let Some(head) = records.get(off..off + 9) else {
                        return Ok(Flow::Damaged("chunk ends in the middle of a record header".into()));
                    };
                    let opcode = head[0];
                    let len = u64::from_le_bytes([head[1], head[2], head[3], head[4], head[5], head[6], head[7], head[8]]);
                    let end = usize::try_from(len).ok().and_then(|l| (off + 9).checked_add(l));
                    let Some(body) = end.and_then(|end| records.get(off + 9..end)) else {
                        return Ok(Flow::Damaged(format!("record of {len} bytes overruns its chunk")));
                    };
                    off += 9 + body.len();
                    let record = match parse_bounded(opcode, body) {
                        Ok(Some(r)) => r,
                        Ok(None) => continue,
                        Err(e) => return Ok(Flow::Damaged(format!("record in chunk: {e}"))),
                    };
                    if let Record::Chunk { .. } = record {
                        return Ok(Flow::Damaged("chunk inside a chunk".into()));
                    }
                    if let Flow::Damaged(e) = self.record(record)? {
                        return Ok(Flow::Damaged(e));
                    }
                }
            }
            _ => {}
        }
        Ok(Flow::Go)
    }
}

pub(crate) fn scan_bytes(path: &Path, buf: &[u8], contract: &Contract) -> Result<Scan> {
    Ok(scan_with(path, &mut std::io::Cursor::new(buf), buf.len() as u64, false, contract)?.0)
}

/// One message as stored, undecoded.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct RawMessage {
    pub topic: String,
    /// The channel's schema name (e.g. `sensor_msgs/msg/JointState`); empty without a schema.
    pub type_name: String,
    pub sequence: u32,
    pub log_time: u64,
    pub publish_time: u64,
    /// CDR with its encapsulation header, as `macfn_msgs::cdr::decode` takes it.
    pub data: Vec<u8>,
}

/// Every message of one bag in file order, undecoded, with whether the file was closed.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct MessageLog {
    pub closed_properly: bool,
    /// For an unclosed file: why reading stopped.
    pub stopped: Option<String>,
    pub messages: Vec<RawMessage>,
}

/// Reads every message of a bag (any topic) without interpreting the contract topics.
/// A file that was not closed is read up to its last readable record.
pub fn read_messages(path: &Path) -> Result<MessageLog> {
    let io = |source| Error::Io { path: path.to_path_buf(), source };
    let file = std::fs::File::open(path).map_err(io)?;
    let len = file.metadata().map_err(io)?.len();
    let (scan, raw) = scan_with(path, &mut std::io::BufReader::with_capacity(1 << 20, file), len, true, &Contract::default())?;
    Ok(MessageLog { closed_properly: scan.closed_properly, stopped: scan.stopped, messages: raw })
}

/// [`read_messages`] for a bag in memory; `path` only names it in messages.
pub fn read_messages_bytes(path: &Path, buf: &[u8]) -> Result<MessageLog> {
    let (scan, raw) = scan_with(path, &mut std::io::Cursor::new(buf), buf.len() as u64, true, &Contract::default())?;
    Ok(MessageLog { closed_properly: scan.closed_properly, stopped: scan.stopped, messages: raw })
}

/// `contract` names the topics to decode (unused when `raw`).
fn scan_with<R: Read + Seek>(path: &Path, r: &mut R, len: u64, raw: bool, contract: &Contract) -> Result<(Scan, Vec<RawMessage>)> {
    let io = |source| Error::Io { path: path.to_path_buf(), source };
    let mut magic = [0u8; 8];
    r.seek(SeekFrom::Start(0)).map_err(io)?;
    if read_full(r, &mut magic).map_err(io)? < magic.len() || magic != *mcap::MAGIC {
        return Err(Error::NotMcap { path: path.to_path_buf() });
    }
    let closed = closed_properly(r, len).map_err(io)?;
    r.seek(SeekFrom::Start(0)).map_err(io)?;
    let limit = record_limit(usize::try_from(len).unwrap_or(usize::MAX));
    let mut st = State {
        scan: Scan {
            path: path.to_path_buf(),
            profile: String::new(),
            library: String::new(),
            closed_properly: closed,
            stopped: None,
            topics: BTreeMap::new(),
            message_count: 0,
            log_bounds: None,
            task: None,
            events: Vec::new(),
            steps: StepData::default(),
            undecodable: BTreeMap::new(),
            conflict: None,
        },
        contract,
        schemas: HashMap::new(),
        channels: HashMap::new(),
        limit,
        raw: raw.then(Vec::new),
    };
    // Top-level records only (chunks whole), each at most `limit` bytes.
    let mut reader =
        LinearReader::new_with_options(LinearReaderOptions::default().with_skip_end_magic(true).with_emit_chunks(true).with_record_length_limit(limit));
    let mut first = true;
    while let Some(event) = reader.next_event() {
        let parsed = match event {
            Ok(LinearReadEvent::ReadRequest(n)) => {
                let m = read_full(r, reader.insert(n)).map_err(io)?;
                reader.notify_read(m);
                continue;
            }
            Ok(LinearReadEvent::Record { opcode, data }) => parse_bounded(opcode, data),
            Err(e) if first => return Err(mcap_err(path, e)),
            Err(e) => Err(e.to_string()),
        };
        let flow = match parsed {
            Err(e) if first => return Err(Error::Mcap { path: path.to_path_buf(), detail: e }),
            Err(e) => Flow::Damaged(e),
            Ok(None) if first => return Err(Error::Mcap { path: path.to_path_buf(), detail: "first record is not a header".into() }),
            Ok(None) => Flow::Go,
            Ok(Some(record)) if first => {
                let Record::Header(h) = record else {
                    return Err(Error::Mcap { path: path.to_path_buf(), detail: "first record is not a header".into() });
                };
                if h.profile != "ros2" {
                    return Err(Error::Profile { path: path.to_path_buf(), profile: h.profile });
                }
                st.scan.profile = h.profile;
                st.scan.library = h.library;
                first = false;
                Flow::Go
            }
            Ok(Some(Record::DataEnd(_))) => break,
            Ok(Some(record)) => st.record(record)?,
        };
        if let Flow::Damaged(detail) = flow {
            if closed {
                return Err(Error::Mcap { path: path.to_path_buf(), detail });
            }
            st.scan.stopped = Some(format!("{detail} (after {} messages)", st.scan.message_count));
            break;
        }
    }
    if first {
        return Err(Error::Mcap { path: path.to_path_buf(), detail: "file ends before the header record".into() });
    }
    Ok((st.scan, st.raw.unwrap_or_default()))
}

impl Scan {
    /// One warning line per topic with skipped messages.
    pub fn undecodable_warnings(&self) -> Vec<String> {
        self.undecodable
            .iter()
            .map(|(topic, (n, first))| format!("{}: {n} message(s) on {topic} did not decode and were skipped (the first {first})", self.path.display()))
            .collect()
    }

    /// Messages skipped as undecodable, all topics.
    pub fn undecodable_count(&self) -> usize {
        self.undecodable.values().map(|(n, _)| n).sum()
    }

    /// Counts a message on its topic and in the log-time bounds.
    fn count(&mut self, ch: &Chan, log_time: u64) {
        let stat = self.topics.entry(ch.topic.clone()).or_default();
        if stat.type_name.is_empty() {
            stat.type_name = ch.schema.as_ref().map(|s| s.0.clone()).unwrap_or_default();
        }
        stat.count += 1;
        self.message_count += 1;
        self.log_bounds = Some(match self.log_bounds {
            None => (log_time, log_time),
            Some((a, b)) => (a.min(log_time), b.max(log_time)),
        });
    }

    /// Counts a message and takes what it says. A message that does not decode as its topic's
    /// payload (a malformed message some participant published, recorded as it came) is
    /// skipped and counted, never fatal: the episodes are built from the well-formed ones.
    fn add(&mut self, ch: &Chan, kind: Kind, log_time: u64, data: &[u8]) -> Result<()> {
        self.count(ch, log_time);
        if let Err(e) = self.take(ch, kind, data) {
            let entry = self.undecodable.entry(ch.topic.clone()).or_insert_with(|| (0, format!("at log time {log_time} ns: {e}")));
            entry.0 += 1;
        }
        Ok(())
    }

    /// The payload of one message, or why it is not one.
    fn take(&mut self, ch: &Chan, kind: Kind, data: &[u8]) -> std::result::Result<(), String> {
        let str_payload = |data: &[u8]| cdr::decode::<StringMsg>(data).map(|s| s.data).map_err(|e| e.to_string());
        match kind {
            Kind::Other => {}
            Kind::Task => {
                let text = str_payload(data)?;
                let task: TaskInfo = payload::parse(&ch.topic, "TaskInfo", &text).map_err(|e| e.to_string())?;
                macfn_msgs::Task::try_from(task.clone()).map_err(|e| e.to_string())?;
                match &self.task {
                    None => self.task = Some(task),
                    Some(prev) => {
                        if let Some((field, _, _)) = prev.difference(&task) {
                            self.conflict.get_or_insert(field);
                        }
                    }
                }
            }
            Kind::Episode => {
                let text = str_payload(data)?;
                let ev: EpisodeEvent = payload::parse(&ch.topic, "EpisodeEvent", &text).map_err(|e| e.to_string())?;
                self.events.push(ev);
            }
            Kind::State | Kind::Reward | Kind::Obs(_) | Kind::Action(_) => {
                let js: JointState = cdr::decode(data).map_err(|e| e.to_string())?;
                let stamp = js.header.stamp.as_nanos();
                let st = &mut self.steps;
                match kind {
                    Kind::State => st.states.insert(stamp, js.position),
                    Kind::Reward => st.rewards.insert(stamp, js.position),
                    Kind::Obs(i) => st.obs.entry(i).or_default().insert(stamp, js.position),
                    Kind::Action(i) => st.actions.entry(i).or_default().insert(stamp, js.effort),
                    Kind::Task | Kind::Episode | Kind::Other => {}
                }
            }
        }
        Ok(())
    }
}
