//! What a recorder test checks in the files: every stored message decoded (by macfn-bags and
//! by the Python `mcap` + `mcap-ros2-support` readers, tests/py/recorder_dump.py) against what
//! was published, the split files, the drop report and the bag events.

use std::{
    collections::{BTreeMap, BTreeSet},
    path::{Path, PathBuf},
    process::Command,
    time::SystemTime,
};

use anyhow::{bail, Result};
use macfn_bags::{read_dataset, read_messages, RawMessage};
use macfn_msgs::{cdr, Clock, JointState, StringMsg, UInt8MultiArray};
use macfn_tests::{python, root};
use serde_json::{json, Value};

use crate::recorder::play::{Play, CL, JS, ST, U8};

/// The normalised form of one stored message, decoded by macfn-msgs.
pub fn normalise(m: &RawMessage) -> Result<Value> {
    let err = |e: macfn_msgs::Error| anyhow::anyhow!("{}: {e}", m.topic);
    Ok(match m.type_name.as_str() {
        ST => json!({"data": cdr::decode::<StringMsg>(&m.data).map_err(err)?.data}),
        CL => {
            let c: Clock = cdr::decode(&m.data).map_err(err)?;
            json!({"stamp": [c.clock.sec, c.clock.nanosec]})
        }
        U8 => {
            let b: UInt8MultiArray = cdr::decode(&m.data).map_err(err)?;
            json!({"hex": b.data.iter().map(|x| format!("{x:02x}")).collect::<String>()})
        }
        JS => {
            let j: JointState = cdr::decode(&m.data).map_err(err)?;
            json!({"stamp": [j.header.stamp.sec, j.header.stamp.nanosec], "frame": j.header.frame_id, "name": j.name,
                   "position": j.position, "velocity": j.velocity, "effort": j.effort})
        }
        t => bail!("{}: unexpected type {t}", m.topic),
    })
}

pub fn wall_ns() -> u64 {
    SystemTime::now().duration_since(SystemTime::UNIX_EPOCH).expect("clock after 1970").as_nanos() as u64
}

/// File `f` of the bags in `bags`.
pub fn file(bags: &Path, f: usize) -> PathBuf {
    bags.join(format!("run_{f:03}.mcap"))
}

/// Checks one closed or killed bag against what was published. `prefix`: the file may hold
/// only a prefix of each topic (killed recorder). Returns the stored messages.
pub fn check_file(path: &Path, expected: &BTreeMap<String, Vec<Value>>, window: (u64, u64), prefix: bool) -> Result<Vec<RawMessage>> {
    let log = read_messages(path)?;
    assert_eq!(log.closed_properly, !prefix, "{}: closed_properly", path.display());
    let mut got: BTreeMap<String, Vec<Value>> = BTreeMap::new();
    for m in &log.messages {
        let list = got.entry(m.topic.clone()).or_default();
        assert_eq!(m.sequence as usize, list.len(), "{}: sequence of {} counts per channel from 0", path.display(), m.topic);
        assert!((window.0..=window.1).contains(&m.log_time), "{}: log time {} outside the test", path.display(), m.log_time);
        assert!(
            (window.0..=m.log_time).contains(&m.publish_time),
            "{}: publish time {} not in [test start, log time {}]",
            path.display(),
            m.publish_time,
            m.log_time
        );
        list.push(normalise(m)?);
    }
    for (topic, want) in expected {
        let have = got.get(topic).map(Vec::as_slice).unwrap_or_default();
        if prefix {
            assert!(have.len() <= want.len() && have == &want[..have.len()], "{}: {topic} is not a prefix of what was published", path.display());
        } else {
            assert_eq!(have.len(), want.len(), "{}: message count of {topic}", path.display());
            for (k, (h, w)) in have.iter().zip(want).enumerate() {
                assert_eq!(h, w, "{}: message {k} of {topic}", path.display());
            }
        }
    }
    for topic in got.keys() {
        assert!(expected.contains_key(topic), "{}: topic {topic} was never published", path.display());
    }
    Ok(log.messages)
}

/// Runs recorder_dump.py on `files`; returns (file, topic) -> [(sequence, log, publish, msg)].
pub type PyDump = BTreeMap<(String, String), Vec<(u64, u64, u64, Value)>>;
pub fn python_dump(files: &[PathBuf]) -> Result<PyDump> {
    let out = Command::new(python()?).arg(root().join("tests/py/recorder_dump.py")).args(files).output()?;
    let stdout = String::from_utf8_lossy(&out.stdout);
    if !out.status.success() {
        bail!("recorder_dump.py failed:\n{}", String::from_utf8_lossy(&out.stderr));
    }
    let mut m = PyDump::new();
    for line in stdout.lines() {
        let v: Value = serde_json::from_str(line)?;
        let key = (v["file"].as_str().unwrap_or_default().to_owned(), v["topic"].as_str().unwrap_or_default().to_owned());
        let n = |k: &str| v[k].as_u64().unwrap_or(u64::MAX);
        m.entry(key).or_default().push((n("sequence"), n("log_time"), n("publish_time"), v["msg"].clone()));
    }
    Ok(m)
}

/// The Python readers decode every message of `path` to the same values and times as ours
/// (float arrays compared bit for bit).
pub fn check_python_agrees(py: &PyDump, path: &Path, ours: &[RawMessage]) -> Result<()> {
    let f = path.display().to_string();
    let mut by_topic: BTreeMap<String, Vec<(u64, u64, u64, Value)>> = BTreeMap::new();
    for m in ours {
        let mut v = normalise(m)?;
        for key in ["position", "velocity", "effort"] {
            if let Some(a) = v.get_mut(key).and_then(Value::as_array_mut) {
                a.iter_mut().for_each(|x| *x = json!(x.as_f64().unwrap_or(f64::NAN).to_bits()));
            }
        }
        by_topic.entry(m.topic.clone()).or_default().push((u64::from(m.sequence), m.log_time, m.publish_time, v));
    }
    let theirs: BTreeMap<&String, &Vec<_>> = py.iter().filter(|((pf, _), _)| *pf == f).map(|((_, t), v)| (t, v)).collect();
    assert_eq!(theirs.len(), by_topic.len(), "{f}: topics seen by the Python reader");
    for (topic, list) in &by_topic {
        assert_eq!(theirs.get(topic).copied(), Some(list), "{f}: {topic} as the Python mcap-ros2 reader decodes it");
    }
    Ok(())
}

pub fn is_latched(topic: &str) -> bool {
    topic == "/macfn/task" || topic.ends_with("/policy") || topic.ends_with("/status")
}

/// The bag files of a run, `run_000.mcap` on without gaps, and the drop report beside them.
pub fn bag_files(bags: &Path) -> Result<Vec<PathBuf>> {
    let mut listed: Vec<String> = std::fs::read_dir(bags)?.map(|e| Ok(e?.file_name().to_string_lossy().into_owned())).collect::<Result<_>>()?;
    listed.sort();
    // The directory is a rosbag2 bag: metadata.yaml lists the closed files.
    assert_eq!(listed.first().map(String::as_str), Some("metadata.yaml"), "no metadata.yaml: {listed:?}");
    listed.remove(0);
    let reports = listed.iter().filter(|n| n.ends_with(".json")).count();
    assert!(reports >= 1 && listed.iter().any(|n| n == "run_drops.json"), "no drop report: {listed:?}");
    let names_on_disk = &listed[..listed.len() - reports];
    let files: Vec<PathBuf> = (0..names_on_disk.len()).map(|f| file(bags, f)).collect();
    let names: Vec<String> = files.iter().map(|f| f.file_name().unwrap_or_default().to_string_lossy().into_owned()).collect();
    assert_eq!(names[..], names_on_disk[..], "bag files are numbered without gaps, the reports after them: {listed:?}");
    assert_eq!(macfn_bags::bag_files(bags)?, files, "metadata.yaml lists every file, in order");
    Ok(files)
}

/// What one file of a split run holds.
#[derive(Debug)]
pub struct FileCheck {
    /// Complete episodes read from the file alone.
    pub episodes: Vec<u64>,
    pub aborted: usize,
    /// Messages besides the latched prologue.
    pub own: usize,
    pub messages: usize,
}

/// Checks the files of a run recorded in one piece by the player but split by the recorder:
/// each file is a closed bag that stands alone (it starts with the newest latched messages of
/// the files before it), `read_dataset` of the file alone finds only complete or aborted
/// episodes (none cut), every per-step message lies in the file of its episode, and the files
/// together hold every published message exactly once, in order.
pub fn check_split_files(files: &[PathBuf], play: &Play, window: (u64, u64)) -> Result<Vec<FileCheck>> {
    let mut want: BTreeMap<String, Vec<Value>> = BTreeMap::new();
    for (_, pb) in &play.published {
        want.entry(pb.topic.clone()).or_default().push(pb.msg.clone());
    }
    let mut got: BTreeMap<String, Vec<Value>> = BTreeMap::new();
    let mut newest_latched: BTreeMap<String, Value> = BTreeMap::new();
    let mut out = Vec::new();
    for path in files {
        let name = path.display();
        let log = read_messages(path)?;
        assert!(log.closed_properly, "{name}: not closed properly");
        let mut seq: BTreeMap<String, u32> = BTreeMap::new();
        let (prologue, own) = log.messages.split_at(newest_latched.len().min(log.messages.len()));
        // The prologue: the newest message of every latched topic so far, before anything else.
        let mut pro: BTreeMap<String, Value> = BTreeMap::new();
        for m in prologue {
            pro.insert(m.topic.clone(), normalise(m)?);
        }
        assert_eq!(pro, newest_latched, "{name}: the latched prologue");
        let mut episode_secs: BTreeSet<i64> = BTreeSet::new();
        let mut stamped: Vec<(String, i64)> = Vec::new();
        for m in &log.messages {
            let n = seq.entry(m.topic.clone()).or_default();
            assert_eq!(m.sequence, *n, "{name}: sequence of {} counts per channel from 0", m.topic);
            *n += 1;
            assert!((window.0..=window.1).contains(&m.log_time), "{name}: log time {} outside the test", m.log_time);
        }
        for m in own {
            let v = normalise(m)?;
            if is_latched(&m.topic) {
                newest_latched.insert(m.topic.clone(), v.clone());
            }
            if m.topic == "/macfn/episode" {
                let ev: Value = serde_json::from_str(v["data"].as_str().unwrap_or_default())?;
                if ev["event"] == "start" {
                    episode_secs.insert(ev["stamp"]["sec"].as_i64().unwrap_or(-1));
                }
            }
            if let Some(sec) = v.get("stamp").and_then(|s| s[0].as_i64()) {
                stamped.push((m.topic.clone(), sec));
            }
            got.entry(m.topic.clone()).or_default().push(v);
        }
        for (topic, sec) in &stamped {
            assert!(episode_secs.contains(sec), "{name}: {topic} message of the episode at second {sec}, which did not start in this file");
        }
        let ds = read_dataset(std::slice::from_ref(path))?;
        assert_eq!(ds.skipped_incomplete, 0, "{name}: an episode was cut: {:?}", ds.warnings);
        assert!(ds.warnings.is_empty(), "{name}: {:?}", ds.warnings);
        let published_task = play.published.iter().find(|(_, pb)| pb.topic == "/macfn/task").map(|(_, pb)| pb.msg["data"].as_str().unwrap_or_default());
        assert_eq!(Some(serde_json::to_value(&ds.task)?), published_task.map(serde_json::from_str).transpose()?, "{name}: task");
        out.push(FileCheck {
            episodes: ds.episodes.iter().map(|e| e.episode).collect(),
            aborted: ds.skipped_aborted,
            own: own.len(),
            messages: log.messages.len(),
        });
    }
    for (topic, list) in &want {
        let have = got.get(topic).map(Vec::as_slice).unwrap_or_default();
        assert_eq!(have.len(), list.len(), "{topic}: messages over all files (no loss, no duplicates)");
        for (k, (h, w)) in have.iter().zip(list).enumerate() {
            assert_eq!(h, w, "{topic}: message {k} over all files");
        }
    }
    assert_eq!(got.len(), want.len(), "topics over all files");
    Ok(out)
}

/// The drop report of a split run: nothing missed, each published message received once
/// (the re-written prologues are not received again), and the files named.
pub fn check_drops(bags: &Path, play: &Play, files: &[PathBuf]) -> Result<()> {
    let drops: Value = serde_json::from_slice(&std::fs::read(bags.join("run_drops.json"))?)?;
    assert_eq!(drops["missing"], 0, "{drops}");
    assert_eq!(drops["out_of_order"], 0, "{drops}");
    let sent = play.ops.iter().filter(|o| o["op"] == "pub").count() as u64;
    assert_eq!(drops["received"].as_u64(), Some(sent), "{drops}");
    let named: Vec<String> = files.iter().map(|f| f.display().to_string()).collect();
    assert_eq!(drops["files"], json!(named), "{drops}");
    Ok(())
}

/// The `closed` events of a split run of one command: every file but the last was announced
/// with its message count, by a split except the command's last file (`command`); the last
/// file holds only the prologue (the recorder was stopped with SIGINT). Returns per file
/// whether a split closed it.
pub fn check_split_events(events: &[Value], files: &[PathBuf], checks: &[FileCheck], command: u64) -> Result<Vec<bool>> {
    let ev = events;
    let closed: Vec<&Value> = ev.iter().filter(|e| e["event"] == "closed").collect();
    assert_eq!(closed.len(), files.len() - 1, "{ev:?}");
    let mut by_split = Vec::new();
    for (f, path) in files[..files.len() - 1].iter().enumerate() {
        let by_command = f + 2 == files.len();
        let mut want = if by_command {
            json!({"event": "closed", "path": path.display().to_string(), "closed_by": "command", "command": command, "messages": checks[f].messages})
        } else {
            json!({"event": "closed", "path": path.display().to_string(), "closed_by": "split", "messages": checks[f].messages})
        };
        if by_command && f > 0 {
            // The command's close lists its earlier (split) files, for the trainer.
            want["split_files"] = json!(files[..f].iter().map(|p| p.display().to_string()).collect::<Vec<_>>());
        }
        assert_eq!(closed[f], &want, "closed event {f} of {ev:?}");
        by_split.push(!by_command);
    }
    let last = checks.last().expect("files");
    assert_eq!(last.own, 0, "the file opened after the command's last holds only the prologue: {last:?}");
    by_split.push(false);
    Ok(by_split)
}

/// Messages per topic in the bag files under `bags` as they are on disk now (an open file
/// up to its last finished chunk); a file caught mid-write counts as empty.
pub fn on_disk(bags: &Path) -> BTreeMap<String, usize> {
    let mut n: BTreeMap<String, usize> = BTreeMap::new();
    for f in macfn_tests::bag_files(bags).unwrap_or_default() {
        for m in read_messages(&f).map(|l| l.messages).unwrap_or_default() {
            *n.entry(m.topic).or_default() += 1;
        }
    }
    n
}

/// Sync point: waits until the bag files under `bags` hold at least `want[topic]` messages
/// of every topic (the recorder has received and written them).
pub fn wait_on_disk(bags: &Path, want: &BTreeMap<String, usize>, timeout: std::time::Duration) -> Result<()> {
    let mut have = BTreeMap::new();
    let r = macfn_tests::wait_until("the recorder to write every message", timeout, || {
        have = on_disk(bags);
        Ok(want.iter().all(|(t, n)| have.get(t).copied().unwrap_or(0) >= *n))
    });
    r.map_err(|e| anyhow::anyhow!("{e}: on disk {have:?}, want {want:?}"))
}

/// Messages per topic of `published`.
pub fn per_topic<'a>(published: impl IntoIterator<Item = &'a crate::recorder::play::Pub>) -> BTreeMap<String, usize> {
    let mut n: BTreeMap<String, usize> = BTreeMap::new();
    for p in published {
        *n.entry(p.topic.clone()).or_default() += 1;
    }
    n
}
