//! The recorder (`macfn record`) as a black box over real DDS: an rclpy player
//! (tests/py/recorder_player.py) publishes a run on the contract's topics, the recorder
//! writes it, and the bags are read back with macfn_bags and with the Python `mcap` +
//! `mcap-ros2-support` readers (tests/py/recorder_dump.py). Every decoded message is
//! compared with what was published. Each test has its own ROS_DOMAIN_ID (70-79).

use std::{
    collections::{BTreeMap, BTreeSet},
    path::{Path, PathBuf},
    process::{Child, Command, Stdio},
    time::{Duration, Instant, SystemTime},
};

use anyhow::{bail, Context, Result};
use macfn_bags::{bag_info, read_dataset, read_messages, Error as BagError, RawMessage};
use macfn_msgs::{cdr, Clock, JointState, StringMsg, UInt8MultiArray};
use macfn_tests::{macfn_bin, python, root, temp_dir};
use serde_json::{json, Value};

const MS: u32 = 1_000_000;

fn task() -> Value {
    json!({
        "task": "recorder-test", "n_agents": 2, "obs_dims": [3, 2], "action_dims": [1, 2],
        "action_low": [[-1.0], [0.0, -0.5]], "action_high": [[1.0], [2.0, 0.5]],
        "state_dim": 4, "episode_len": 20, "seed": 7,
        "obs_labels": [["a", "b", "c"], ["d", "e"]], "action_labels": [["u"], ["v", "w"]],
    })
}

/// An exactly representable but not trivial value of (episode, t, agent, entry, kind).
fn value(e: u64, t: usize, i: usize, k: usize, kind: usize) -> f64 {
    (e as f64) * 1.25 + (t as f64) * 0.015625 - (i as f64) * 0.3 + (k as f64) / 7.0 + (kind as f64) * 1e-3
}

/// A published message in the normalised form both dumpers print.
#[derive(Clone, Debug, PartialEq)]
struct Pub {
    topic: String,
    type_name: &'static str,
    msg: Value,
}

/// Builds the player's ops and remembers every message it publishes, per file of the recorder.
#[derive(Default)]
struct Play {
    ops: Vec<Value>,
    /// Messages in publication order, each with the index of the file it should land in.
    published: Vec<(usize, Pub)>,
    file: usize,
    /// Publish the answers to the terminal observations after the `end` event, as real
    /// agents do (the bridge does not wait for them).
    late_terminal: bool,
    /// Added to every value (tells the players of a merge apart).
    offset: f64,
    /// Publish the next episode's first clock, state and observations before this
    /// episode's `end` event: topics are not ordered against each other, so a recorder can
    /// receive them in that order from a real bridge.
    early_next: bool,
    /// With `early_next`: the ops and messages of the last `end` event (and what followed
    /// it), published after the next episode's first messages or before `command_done`.
    deferred: Option<(Vec<Value>, Vec<(usize, Pub)>)>,
}

const JS: &str = "sensor_msgs/msg/JointState";
const ST: &str = "std_msgs/msg/String";
const CL: &str = "rosgraph_msgs/msg/Clock";
const U8: &str = "std_msgs/msg/UInt8MultiArray";

fn short(type_name: &str) -> &'static str {
    match type_name {
        JS => "JointState",
        ST => "String",
        CL => "Clock",
        _ => "UInt8MultiArray",
    }
}

fn joint(stamp: (i64, u32), frame: &str, name: &[&str], position: Vec<f64>, effort: Vec<f64>) -> Value {
    json!({"stamp": [stamp.0, stamp.1], "frame": frame, "name": name, "position": position, "velocity": Vec::<f64>::new(), "effort": effort})
}

impl Play {
    fn put(&mut self, topic: &str, type_name: &'static str, msg: Value) {
        self.ops.push(json!({"op": "pub", "topic": topic, "type": short(type_name), "msg": msg}));
        self.published.push((self.file, Pub { topic: topic.into(), type_name, msg }));
    }
    fn op(&mut self, op: Value) {
        self.ops.push(op);
    }
    fn string(&mut self, topic: &str, data: &Value) {
        self.put(topic, ST, json!({"data": data.to_string()}));
    }
    fn flush_deferred(&mut self) {
        if let Some((ops, published)) = self.deferred.take() {
            self.ops.extend(ops);
            self.published.extend(published);
        }
    }

    /// Task, policies and statuses (latched), then waits for the recorder.
    fn prologue(&mut self) {
        self.prologue_with(&task());
    }

    fn prologue_with(&mut self, task: &Value) {
        // The task first (the recorder subscribes to the per-agent topics once it knows N),
        // then, once every subscription is matched, the other latched messages: published
        // before the match, Fast DDS delivers their history only with its next periodic
        // heartbeat (up to 3 s later; see BENCHMARKS.md, agent start-up), which can come
        // after a short run has ended.
        self.string("/macfn/task", task);
        self.op(json!({"op": "wait_ready"}));
        self.put("/agent_0/policy", U8, json!({"hex": blob(0, 3000)}));
        self.put("/agent_1/policy", U8, json!({"hex": blob(1, 700)}));
        for i in 0..2 {
            self.string(&format!("/agent_{i}/status"), &json!({"agent": i, "received_version": 1, "running_version": 1, "rejected": 0}));
        }
    }

    /// Episode `e` of `command` at whole second `sec` with `steps` steps: complete, aborted
    /// after `abort_at` steps, or cut (no end event) after the observations of step `cut`.
    fn episode(&mut self, command: u64, e: u64, sec: i64, steps: usize, abort_at: Option<usize>) -> f64 {
        self.episode_cut(command, e, sec, steps, abort_at, None)
    }

    fn episode_cut(&mut self, command: u64, e: u64, sec: i64, steps: usize, abort_at: Option<usize>, cut: Option<usize>) -> f64 {
        let stamp = |t: usize| (sec, t as u32 * 10 * MS);
        let off = self.offset;
        let v = |t: usize, i: usize, k: usize, kind: usize| value(e, t, i, k, kind) + off;
        let mode = if e % 2 == 0 { "greedy" } else { "sample" };
        let labels: [&[&str]; 2] = [&["a", "b", "c"], &["d", "e"]];
        let first_msgs = |play: &mut Self, t: usize| {
            let s = stamp(t);
            play.put("/clock", CL, json!({"stamp": [s.0, s.1]}));
            play.put("/macfn/state", JS, joint(s, "world", &[], (0..4).map(|k| v(t, 0, k, 0)).collect(), vec![]));
            for i in 0..2 {
                let o = (0..[3, 2][i]).map(|k| v(t, i, k, 1)).collect();
                play.put(&format!("/agent_{i}/observation"), JS, joint(s, &format!("agent_{i}"), labels[i], o, vec![]));
            }
        };
        let early = self.deferred.is_some();
        if early {
            // This episode's first messages, then the previous episode's end.
            first_msgs(self, 0);
            self.flush_deferred();
        }
        self.string(
            "/macfn/episode",
            &json!({"event": "start", "episode": e, "command": command, "seed": 100 + e, "mode": mode, "stamp": {"sec": sec, "nanosec": 0}}),
        );
        let last = abort_at.unwrap_or(steps);
        let act_labels: [&[&str]; 2] = [&["u"], &["v", "w"]];
        let actions = |play: &mut Self, t: usize| {
            for i in 0..2 {
                let a = (0..[1, 2][i]).map(|k| v(t, i, k, 2)).collect();
                play.put(&format!("/agent_{i}/action"), JS, joint(stamp(t), &format!("agent_{i}"), act_labels[i], vec![], a));
            }
        };
        let mut ret = 0.0;
        for t in 0..=last {
            let s = stamp(t);
            if !(early && t == 0) {
                first_msgs(self, t);
            }
            if cut == Some(t) {
                return f64::NAN;
            }
            if t == last && (abort_at.is_some() || self.late_terminal) {
                break; // the agents did not answer (yet)
            }
            actions(self, t);
            if t < steps {
                let r = v(t, 0, 0, 3);
                ret += r;
                let done = if t + 1 == steps { 1.0 } else { 0.0 };
                self.put("/macfn/reward", JS, joint(s, "world", &["reward", "done"], vec![r, done], vec![]));
            }
            // The bridge is lock-step; pace the player likewise (and let DDS deliver).
            self.op(json!({"op": "sleep", "s": 0.003}));
        }
        self.op(json!({"op": "sleep", "s": 0.05}));
        let (status, reason, n) = match abort_at {
            Some(t) => ("aborted", format!("agent 1 did not answer step {t}"), t),
            None => ("complete", String::new(), steps),
        };
        let end = stamp(n);
        let mark = (self.ops.len(), self.published.len());
        self.string(
            "/macfn/episode",
            &json!({"event": "end", "episode": e, "command": command, "status": status, "reason": reason, "steps": n, "return": ret, "stamp": {"sec": end.0, "nanosec": end.1}}),
        );
        if self.late_terminal && abort_at.is_none() {
            actions(self, last);
        }
        if self.early_next {
            self.deferred = Some((self.ops.split_off(mark.0), self.published.split_off(mark.1)));
        }
        ret
    }

    fn command_done(&mut self, command: u64, episodes: usize, aborted: usize, returns: Vec<f64>) {
        self.flush_deferred();
        self.op(json!({"op": "sleep", "s": 0.05}));
        self.string("/macfn/episode", &json!({"event": "command_done", "command": command, "episodes": episodes, "aborted": aborted, "returns": returns}));
    }

    /// Expected messages of file `f`, per topic, in order.
    fn expected(&self, f: usize) -> BTreeMap<String, Vec<Value>> {
        let mut m: BTreeMap<String, Vec<Value>> = BTreeMap::new();
        for (file, p) in &self.published {
            if *file == f {
                m.entry(p.topic.clone()).or_default().push(p.msg.clone());
            }
        }
        m
    }

    /// Starts file `f + 1`: it opens with the newest message of each latched topic.
    fn rotate(&mut self) {
        let mut latest: BTreeMap<String, Pub> = BTreeMap::new();
        for (_, p) in &self.published {
            if p.topic == "/macfn/task" || p.topic.ends_with("/policy") || p.topic.ends_with("/status") {
                latest.insert(p.topic.clone(), p.clone());
            }
        }
        self.file += 1;
        for p in latest.into_values() {
            self.published.push((self.file, p));
        }
    }
}

fn blob(seed: u8, len: usize) -> String {
    (0..len).map(|k| format!("{:02x}", (k as u8).wrapping_mul(31).wrapping_add(seed))).collect()
}

/// The normalised form of one stored message, decoded by macfn-msgs.
fn normalise(m: &RawMessage) -> Result<Value> {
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

/// The recorder and the player of one test, killed (and reaped) when the test ends.
struct Procs {
    dir: PathBuf,
    domain: u16,
    recorder: Option<Child>,
    player: Option<Child>,
}

impl Procs {
    fn new(name: &str, domain: u16) -> Result<Self> {
        Ok(Self { dir: temp_dir(name)?, domain, recorder: None, player: None })
    }

    fn bags(&self) -> PathBuf {
        self.dir.join("bags")
    }

    fn record(&mut self, extra: &[&str]) -> Result<()> {
        let log = std::fs::File::create(self.dir.join("recorder.log"))?;
        let child = Command::new(macfn_bin()?)
            .arg("record")
            .arg("--out")
            .arg(self.bags())
            .args(extra)
            .env("ROS_DOMAIN_ID", self.domain.to_string())
            .current_dir(root())
            .stdin(Stdio::null())
            .stdout(Stdio::from(log.try_clone()?))
            .stderr(Stdio::from(log))
            .spawn()
            .context("cannot start macfn record")?;
        self.recorder = Some(child);
        Ok(())
    }

    fn recorder_log(&self) -> String {
        std::fs::read_to_string(self.dir.join("recorder.log")).unwrap_or_default()
    }

    fn recorder_pid(&self) -> u32 {
        self.recorder.as_ref().expect("recorder started").id()
    }

    /// Sends `sig` (e.g. "INT") to the recorder and waits for its exit code.
    fn stop_recorder(&mut self, sig: &str) -> Result<i32> {
        let pid = self.recorder_pid();
        let st = Command::new("kill").arg(format!("-{sig}")).arg(pid.to_string()).status()?;
        assert!(st.success(), "kill -{sig} {pid} failed");
        let child = self.recorder.as_mut().expect("recorder");
        let deadline = Instant::now() + Duration::from_secs(15);
        loop {
            if let Some(s) = child.try_wait()? {
                self.recorder = None;
                return Ok(s.code().unwrap_or(-1));
            }
            if Instant::now() > deadline {
                bail!("recorder did not exit within 15 s of SIG{sig}:\n{}", self.recorder_log());
            }
            std::thread::sleep(Duration::from_millis(50));
        }
    }

    /// Runs the player on `ops`; `on_signal` is called for each `signal` op. Returns the report.
    fn play(&mut self, ops: &[Value], mut on_signal: impl FnMut(&mut Self, &str) -> Result<()>) -> Result<Value> {
        let scenario = json!({"n_agents": 2, "timeout": 30.0, "ops": ops});
        let path = self.dir.join("scenario.json");
        std::fs::write(&path, serde_json::to_vec(&scenario)?)?;
        let err = std::fs::File::create(self.dir.join("player.log"))?;
        let mut child = Command::new(python()?)
            .arg(root().join("tests/py/recorder_player.py"))
            .arg(&path)
            .env("ROS_DOMAIN_ID", self.domain.to_string())
            .stdin(Stdio::null())
            .stdout(Stdio::piped())
            .stderr(Stdio::from(err))
            .spawn()
            .context("cannot start the rclpy player")?;
        let stdout = child.stdout.take().expect("piped");
        self.player = Some(child);
        let rx = macfn_tests::stdout_lines(stdout);
        let deadline = Instant::now() + Duration::from_secs(90);
        loop {
            let left = deadline.saturating_duration_since(Instant::now());
            let line = match rx.recv_timeout(left) {
                Ok(l) => l,
                Err(e) => bail!("player gave no report ({e:?}); player.log:\n{}\nrecorder.log:\n{}", self.player_log(), self.recorder_log()),
            };
            if let Some(label) = line.strip_prefix("SIGNAL ") {
                on_signal(self, label)?;
            } else if let Some(r) = line.strip_prefix("REPORT ") {
                let v: Value = serde_json::from_str(r)?;
                if v["ok"] != true {
                    bail!("player failed: {}\nrecorder.log:\n{}", v["error"].as_str().unwrap_or("?"), self.recorder_log());
                }
                if let Some(mut c) = self.player.take() {
                    let _ = c.wait();
                }
                return Ok(v);
            }
        }
    }

    fn player_log(&self) -> String {
        std::fs::read_to_string(self.dir.join("player.log")).unwrap_or_default()
    }
}

impl Drop for Procs {
    fn drop(&mut self) {
        for c in [self.recorder.as_mut(), self.player.as_mut()].into_iter().flatten() {
            let _ = c.kill();
            let _ = c.wait();
        }
        if !std::thread::panicking() {
            std::fs::remove_dir_all(&self.dir).ok();
        }
    }
}

fn wall_ns() -> u64 {
    SystemTime::now().duration_since(SystemTime::UNIX_EPOCH).expect("clock after 1970").as_nanos() as u64
}

fn file(p: &Procs, f: usize) -> PathBuf {
    p.bags().join(format!("run_{f:03}.mcap"))
}

/// Checks one closed or killed bag against what was published. `prefix`: the file may hold
/// only a prefix of each topic (killed recorder). Returns the stored messages.
fn check_file(path: &Path, expected: &BTreeMap<String, Vec<Value>>, window: (u64, u64), prefix: bool) -> Result<Vec<RawMessage>> {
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
type PyDump = BTreeMap<(String, String), Vec<(u64, u64, u64, Value)>>;
fn python_dump(files: &[PathBuf]) -> Result<PyDump> {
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
fn check_python_agrees(py: &PyDump, path: &Path, ours: &[RawMessage]) -> Result<()> {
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

/// Round trip: a run of two commands (a complete and an aborted episode, then one more
/// complete episode, a policy and a status update in between) recorded over DDS into three
/// files (rotation after each command_done, SIGINT at the end); every message of every file
/// decoded by macfn_bags and by the Python readers equals what was published.
#[test]
fn round_trip_every_message_over_dds_and_python_agrees() -> Result<()> {
    let mut p = Procs::new("recorder-roundtrip", 70)?;
    let t0 = wall_ns();
    p.record(&["--chunk-size", "8192"])?;
    let mut play = Play::default();
    play.prologue();
    play.string("/macfn/command", &json!({"op": "run", "command": 1, "episodes": 2, "mode": "sample"}));
    let r1 = play.episode(1, 1, 1, 8, None);
    play.episode(1, 2, 2, 8, Some(3));
    play.command_done(1, 2, 1, vec![r1]);
    play.op(json!({"op": "wait_closed", "command": 1}));
    play.rotate();
    play.put("/agent_0/policy", U8, json!({"hex": blob(9, 2500)}));
    play.string("/agent_0/status", &json!({"agent": 0, "received_version": 2, "running_version": 2, "rejected": 0}));
    play.string("/macfn/command", &json!({"op": "run", "command": 2, "episodes": 1, "mode": "greedy"}));
    let r3 = play.episode(2, 3, 3, 5, None);
    play.command_done(2, 1, 0, vec![r3]);
    play.op(json!({"op": "wait_closed", "command": 2}));
    play.rotate();
    let report = p.play(&play.ops, |_, l| bail!("unexpected signal {l}"))?;
    let code = p.stop_recorder("INT")?;
    let log = p.recorder_log();
    assert_eq!(code, 0, "recorder exit code:\n{log}");
    assert!(log.contains("drop report: no messages missed"), "{log}");
    let window = (t0, wall_ns());

    let files: Vec<PathBuf> = (0..3).map(|f| file(&p, f)).collect();
    let mut listed: Vec<String> = std::fs::read_dir(p.bags())?.map(|e| Ok(e?.file_name().to_string_lossy().into_owned())).collect::<Result<_>>()?;
    listed.sort();
    assert_eq!(listed, ["run_000.mcap", "run_001.mcap", "run_002.mcap", "run_drops.json"]);
    let drops: Value = serde_json::from_slice(&std::fs::read(p.bags().join("run_drops.json"))?)?;
    assert_eq!(drops["missing"], 0, "{drops}");
    // Each published message received once (the re-written latched ones are not received again).
    let sent = play.ops.iter().filter(|o| o["op"] == "pub").count() as u64;
    assert_eq!(drops["received"].as_u64(), Some(sent), "{drops}");

    let py = python_dump(&files)?;
    let mut counts = Vec::new();
    for (f, path) in files.iter().enumerate() {
        let expected = play.expected(f);
        let ours = check_file(path, &expected, window, false)?;
        check_python_agrees(&py, path, &ours)?;
        let info = bag_info(path)?;
        assert!(info.closed_properly, "{info}");
        let info_counts: BTreeMap<String, u64> = info.topics.iter().map(|t| (t.topic.clone(), t.message_count)).collect();
        let want_counts: BTreeMap<String, u64> = expected.iter().map(|(t, v)| (t.clone(), v.len() as u64)).collect();
        // Channels exist for every contract topic; those without messages count 0.
        assert_eq!(info_counts.into_iter().filter(|(_, n)| *n > 0).collect::<BTreeMap<_, _>>(), want_counts, "{info}");
        counts.push(ours.len() as u64);
        let eps = [(1, 1, 0), (1, 0, 0), (0, 0, 0)][f];
        assert_eq!((info.episodes_complete, info.episodes_aborted, info.episodes_incomplete), eps, "{info}");
    }
    // BagEvents: ready for the first file, closed for the first two with their message counts.
    let ev = report["bag_events"].as_array().cloned().unwrap_or_default();
    let s = |f: usize| file(&p, f).display().to_string();
    assert_eq!(ev.first(), Some(&json!({"event": "ready", "file": s(0)})), "{ev:?}");
    assert!(ev.contains(&json!({"event": "closed", "path": s(0), "command": 1, "messages": counts[0]})), "{ev:?}");
    assert!(ev.contains(&json!({"event": "closed", "path": s(1), "command": 2, "messages": counts[1]})), "{ev:?}");

    // The episode reader over the files: episodes 1 and 3 with the published values.
    let ds = read_dataset(&files)?;
    assert_eq!(ds.episodes.iter().map(|e| e.episode).collect::<Vec<_>>(), [1, 3], "{:?}", ds.warnings);
    assert_eq!(ds.skipped_aborted, 1);
    for e in &ds.episodes {
        assert_eq!(e.states[2], (0..4).map(|k| value(e.episode, 2, 0, k, 0)).collect::<Vec<_>>());
        assert_eq!(e.actions[1][1], (0..2).map(|k| value(e.episode, 1, 1, k, 2)).collect::<Vec<_>>());
    }
    Ok(())
}

/// SIGINT and SIGTERM: the recorder finishes the file (summary, footer), and it holds the run.
fn signal_finishes_the_file(sig: &str, domain: u16) -> Result<()> {
    let mut p = Procs::new(&format!("recorder-sig{sig}"), domain)?;
    let t0 = wall_ns();
    p.record(&[])?;
    let mut play = Play::default();
    play.prologue();
    play.episode(1, 1, 1, 6, None);
    play.op(json!({"op": "sleep", "s": 0.5}));
    p.play(&play.ops, |_, l| bail!("unexpected signal {l}"))?;
    let code = p.stop_recorder(sig)?;
    assert_eq!(code, 0, "exit code after SIG{sig}:\n{}", p.recorder_log());
    let path = file(&p, 0);
    check_file(&path, &play.expected(0), (t0, wall_ns()), false)?;
    let info = bag_info(&path)?;
    assert!(info.closed_properly, "{info}");
    assert_eq!(info.episodes_complete, 1, "{info}");
    Ok(())
}

#[test]
fn sigint_finishes_the_file() -> Result<()> {
    signal_finishes_the_file("INT", 71)
}

#[test]
fn sigterm_finishes_the_file() -> Result<()> {
    signal_finishes_the_file("TERM", 72)
}

/// SIGKILL mid-episode: the file holds what was published up to its last complete chunk
/// (the recorder finishes a chunk at every episode end), every complete episode before the
/// kill reads back, and `macfn bag info` says the file was not closed.
#[test]
fn sigkill_leaves_the_file_readable_up_to_the_last_chunk() -> Result<()> {
    let mut p = Procs::new("recorder-sigkill", 73)?;
    let t0 = wall_ns();
    // No idle flush: the half episode stays in the open chunk and is lost with the process.
    p.record(&["--flush-idle-ms", "0"])?;
    let mut play = Play::default();
    play.prologue();
    for e in 1..=3 {
        play.episode(1, e, e as i64, 10, None);
    }
    let before_kill = play.published.len();
    // Episode 4: start and 5 steps, then the kill (no end event is ever published).
    play.episode_cut(1, 4, 4, 10, None, Some(5));
    play.op(json!({"op": "sleep", "s": 0.3}));
    play.op(json!({"op": "signal", "label": "kill"}));
    let mut killed = false;
    p.play(&play.ops, |p, label| {
        assert_eq!(label, "kill");
        let r = p.recorder.as_mut().expect("recorder");
        r.kill()?; // SIGKILL
        r.wait()?;
        killed = true;
        Ok(())
    })?;
    assert!(killed);
    let path = file(&p, 0);
    let expected = play.expected(0);
    let ours = check_file(&path, &expected, (t0, wall_ns()), true)?;
    // Everything up to episode 3's end event is there, the half episode is not.
    let mut upto: BTreeMap<&str, usize> = BTreeMap::new();
    for (_, pb) in &play.published[..before_kill] {
        *upto.entry(pb.topic.as_str()).or_default() += 1;
    }
    for (topic, n) in &upto {
        let have = ours.iter().filter(|m| m.topic == *topic).count();
        assert!(have >= *n, "{topic}: {have} messages, {n} were published before episode 3 ended");
    }
    assert!(ours.len() < play.published.len(), "the unfinished chunk should be lost with the process");

    let out = Command::new(macfn_bin()?).args(["bag", "info"]).arg(&path).output()?;
    let text = String::from_utf8_lossy(&out.stdout);
    assert!(out.status.success(), "macfn bag info failed: {}", String::from_utf8_lossy(&out.stderr));
    assert!(text.contains("Closed:    NO (recorder did not finish the file)"), "{text}");
    assert!(text.contains("Episodes:  3 complete, 0 aborted"), "{text}");
    assert!(text.contains("warning:") && text.contains("not closed properly"), "{text}");
    let ds = read_dataset(std::slice::from_ref(&path))?;
    assert_eq!(ds.episodes.iter().map(|e| e.episode).collect::<Vec<_>>(), [1, 2, 3], "{:?}", ds.warnings);
    Ok(())
}

/// `command` of the `closed` event of a file closed by a size/duration split.

fn is_latched(topic: &str) -> bool {
    topic == "/macfn/task" || topic.ends_with("/policy") || topic.ends_with("/status")
}

/// The bag files of a run, `run_000.mcap` on without gaps, and the drop report beside them.
fn bag_files(p: &Procs) -> Result<Vec<PathBuf>> {
    let mut listed: Vec<String> = std::fs::read_dir(p.bags())?.map(|e| Ok(e?.file_name().to_string_lossy().into_owned())).collect::<Result<_>>()?;
    listed.sort();
    let reports = listed.iter().filter(|n| n.ends_with(".json")).count();
    assert!(reports >= 1 && listed.iter().any(|n| n == "run_drops.json"), "no drop report: {listed:?}");
    let bags = &listed[..listed.len() - reports];
    let files: Vec<PathBuf> = (0..bags.len()).map(|f| file(p, f)).collect();
    let names: Vec<String> = files.iter().map(|f| f.file_name().unwrap_or_default().to_string_lossy().into_owned()).collect();
    assert_eq!(names[..], bags[..], "bag files are numbered without gaps, the reports after them: {listed:?}");
    Ok(files)
}

/// What one file of a split run holds.
#[derive(Debug)]
struct FileCheck {
    /// Complete episodes read from the file alone.
    episodes: Vec<u64>,
    aborted: usize,
    /// Messages besides the latched prologue.
    own: usize,
    messages: usize,
}

/// Checks the files of a run recorded in one piece by the player but split by the recorder:
/// each file is a closed bag that stands alone (it starts with the newest latched messages of
/// the files before it), `read_dataset` of the file alone finds only complete or aborted
/// episodes (none cut), every per-step message lies in the file of its episode, and the files
/// together hold every published message exactly once, in order.
fn check_split_files(files: &[PathBuf], play: &Play, window: (u64, u64)) -> Result<Vec<FileCheck>> {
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
fn check_drops(p: &Procs, play: &Play, files: &[PathBuf]) -> Result<()> {
    let drops: Value = serde_json::from_slice(&std::fs::read(p.bags().join("run_drops.json"))?)?;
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
fn check_split_events(report: &Value, files: &[PathBuf], checks: &[FileCheck], command: u64) -> Result<Vec<bool>> {
    let ev: Vec<Value> = report["bag_events"].as_array().cloned().unwrap_or_default();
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

/// `--max-bag-size`: one command of 9 episodes (one aborted) recorded into several files,
/// each split at the first episode end after the size passed the limit: each file reads
/// alone with whole episodes only, and the files hold every episode (and message) once.
#[test]
fn size_limit_splits_at_episode_ends_and_loses_nothing() -> Result<()> {
    let limit: u64 = 16 * 1024;
    let mut p = Procs::new("recorder-split-size", 74)?;
    let t0 = wall_ns();
    p.record(&["--max-bag-size", "16KiB", "--compression", "none", "--chunk-size", "4096"])?;
    let mut play = Play { late_terminal: true, early_next: true, ..Play::default() };
    play.prologue();
    play.string("/macfn/command", &json!({"op": "run", "command": 1, "episodes": 9, "mode": "sample"}));
    let mut returns = Vec::new();
    for e in 1..=9u64 {
        let abort = (e == 5).then_some(4);
        let r = play.episode(1, e, e as i64, 10, abort);
        if abort.is_none() {
            returns.push(r);
        }
        if e == 6 {
            // A policy update between episodes: from the next file on it is the prologue's.
            play.put("/agent_1/policy", U8, json!({"hex": blob(5, 900)}));
        }
    }
    play.command_done(1, 9, 1, returns);
    play.op(json!({"op": "wait_closed", "command": 1}));
    let report = p.play(&play.ops, |_, l| bail!("unexpected signal {l}"))?;
    assert_eq!(p.stop_recorder("INT")?, 0, "{}", p.recorder_log());
    let window = (t0, wall_ns());

    let files = bag_files(&p)?;
    assert!(files.len() >= 4, "a 16 KiB limit should split ~8 KiB episodes several times: {files:?}\n{}", p.recorder_log());
    let checks = check_split_files(&files, &play, window)?;
    check_drops(&p, &play, &files)?;
    let by_split = check_split_events(&report, &files, &checks, 1)?;
    let mut all: Vec<u64> = Vec::new();
    for ((path, c), split) in files.iter().zip(&checks).zip(&by_split) {
        let size = std::fs::metadata(path)?.len();
        if *split {
            assert!(size >= limit, "{}: split at {size} B, before the limit {limit}", path.display());
            assert!(!c.episodes.is_empty() || c.aborted > 0, "{}: a split file without an episode", path.display());
        }
        all.extend(&c.episodes);
    }
    assert_eq!(all, [1, 2, 3, 4, 6, 7, 8, 9], "every complete episode once, in order: {checks:?}");
    assert_eq!(checks.iter().map(|c| c.aborted).sum::<usize>(), 1);
    Ok(())
}

/// `--max-bag-duration`: the same with a 0.4 s limit on a run of about 2 s.
#[test]
fn duration_limit_splits_at_episode_ends_and_loses_nothing() -> Result<()> {
    let limit = Duration::from_millis(400);
    let mut p = Procs::new("recorder-split-duration", 75)?;
    let t0 = wall_ns();
    p.record(&["--max-bag-duration", "0.4"])?;
    let mut play = Play { late_terminal: true, ..Play::default() };
    play.prologue();
    let mut returns = Vec::new();
    for e in 1..=10u64 {
        returns.push(play.episode(1, e, e as i64, 10, None));
        play.op(json!({"op": "sleep", "s": 0.1}));
    }
    play.command_done(1, 10, 0, returns);
    play.op(json!({"op": "wait_closed", "command": 1}));
    let report = p.play(&play.ops, |_, l| bail!("unexpected signal {l}"))?;
    assert_eq!(p.stop_recorder("TERM")?, 0, "{}", p.recorder_log());
    let window = (t0, wall_ns());

    let files = bag_files(&p)?;
    assert!(files.len() >= 4, "a 0.4 s limit should split a 2 s run several times: {files:?}\n{}", p.recorder_log());
    let checks = check_split_files(&files, &play, window)?;
    check_drops(&p, &play, &files)?;
    let by_split = check_split_events(&report, &files, &checks, 1)?;
    for ((path, c), split) in files.iter().zip(&checks).zip(&by_split) {
        if *split {
            let info = bag_info(path)?;
            assert!(Duration::from_nanos(info.duration_ns()) >= limit.mul_f64(0.9), "{}: split after {} ns: {info}", path.display(), info.duration_ns());
            assert!(!c.episodes.is_empty(), "{}: a split file without an episode", path.display());
        }
    }
    let all: Vec<u64> = checks.iter().flat_map(|c| c.episodes.clone()).collect();
    assert_eq!(all, (1..=10).collect::<Vec<u64>>(), "every episode once, in order: {checks:?}");
    Ok(())
}

/// With no bridge (no episode events), a size split happens at the limit itself: 40
/// messages of ~400 B on a 3 KiB limit give several files, each starting with the task.
#[test]
fn size_limit_without_episodes_splits_at_the_limit() -> Result<()> {
    let limit: u64 = 3 * 1024;
    let mut p = Procs::new("recorder-split-noepisodes", 76)?;
    let t0 = wall_ns();
    p.record(&["--max-bag-size", "3KiB", "--compression", "none"])?;
    let mut play = Play::default();
    play.string("/macfn/task", &task());
    play.op(json!({"op": "wait_ready"}));
    for k in 0..40 {
        play.string("/macfn/command", &json!({"op": "note", "k": k, "pad": "x".repeat(400)}));
        play.op(json!({"op": "sleep", "s": 0.005}));
    }
    play.op(json!({"op": "sleep", "s": 0.3}));
    let report = p.play(&play.ops, |_, l| bail!("unexpected signal {l}"))?;
    assert_eq!(p.stop_recorder("INT")?, 0, "{}", p.recorder_log());
    let files = bag_files(&p)?;
    // 40 * ~450 B = 18 KB over 3 KiB files.
    assert!(files.len() >= 5, "{files:?}\n{}", p.recorder_log());
    let checks = check_split_files(&files, &play, (t0, wall_ns()))?;
    check_drops(&p, &play, &files)?;
    let ev: Vec<Value> = report["bag_events"].as_array().cloned().unwrap_or_default();
    let closed: Vec<&Value> = ev.iter().filter(|e| e["event"] == "closed").collect();
    assert_eq!(closed.len(), files.len() - 1, "{ev:?}");
    for (f, path) in files[..files.len() - 1].iter().enumerate() {
        let size = std::fs::metadata(path)?.len();
        assert!(size >= limit, "{}: split at {size} B, before the limit {limit}", path.display());
        assert_eq!(closed[f], &json!({"event": "closed", "path": path.display().to_string(), "closed_by": "split", "messages": checks[f].messages}));
        // Split at the limit, not later: at most limit / 400 B messages (and at least one).
        assert!((1..=limit / 400 + 1).contains(&(checks[f].own as u64)), "{}: {size} B, {} messages", path.display(), checks[f].own);
    }
    Ok(())
}

/// Parallel bridges: two players in two ROS domains, each with its own recorder (one of
/// them splitting by size), publish the same task (seeds differ) with overlapping episode
/// numbers and stamps; `read_dataset` over all the files merges every episode of both, each
/// with its own player's values, and refuses a bag of another task.
#[test]
fn bags_of_parallel_bridges_merge_into_one_dataset() -> Result<()> {
    let mut a = Procs::new("recorder-merge-a", 78)?;
    let mut b = Procs::new("recorder-merge-b", 79)?;
    let t0 = wall_ns();
    a.record(&["--max-bag-size", "12KiB", "--compression", "none"])?;
    b.record(&[])?;
    let run = |offset: f64, seed: u64, episodes: u64| {
        let mut play = Play { late_terminal: true, offset, ..Play::default() };
        let mut t = task();
        t["seed"] = json!(seed);
        play.prologue_with(&t);
        let mut returns = Vec::new();
        for e in 0..episodes {
            returns.push(play.episode(0, e, 1 + e as i64, 8, None));
        }
        play.command_done(0, episodes as usize, 0, returns);
        play.op(json!({"op": "wait_closed", "command": 0}));
        play
    };
    let (play_a, play_b) = (run(0.0, 7, 4), run(1000.0, 8, 3));
    let (ra, rb) = std::thread::scope(|s| {
        let ha = s.spawn(|| a.play(&play_a.ops, |_, l| bail!("unexpected signal {l}")));
        let hb = s.spawn(|| b.play(&play_b.ops, |_, l| bail!("unexpected signal {l}")));
        (ha.join(), hb.join())
    });
    let (ra, rb) = (ra.map_err(|_| anyhow::anyhow!("player thread A panicked"))??, rb.map_err(|_| anyhow::anyhow!("player thread B panicked"))??);
    assert_eq!(a.stop_recorder("INT")?, 0, "{}", a.recorder_log());
    assert_eq!(b.stop_recorder("INT")?, 0, "{}", b.recorder_log());
    let window = (t0, wall_ns());
    let (fa, fb) = (bag_files(&a)?, bag_files(&b)?);
    assert!(fa.len() >= 3, "recorder A should have split: {fa:?}");
    assert_eq!(fb.len(), 2, "recorder B: the command's file and the empty next one: {fb:?}");
    let ca = check_split_files(&fa, &play_a, window)?;
    let cb = check_split_files(&fb, &play_b, window)?;
    check_split_events(&ra, &fa, &ca, 0)?;
    check_split_events(&rb, &fb, &cb, 0)?;

    let all: Vec<PathBuf> = fa.iter().chain(&fb).cloned().collect();
    let ds = read_dataset(&all)?;
    assert!(ds.warnings.is_empty(), "{:?}", ds.warnings);
    assert_eq!(ds.skipped_incomplete, 0);
    assert_eq!(ds.task.seed, 7, "the first file's task");
    let ids: Vec<(u64, bool)> = ds.episodes.iter().map(|e| (e.episode, fa.contains(&e.file))).collect();
    assert_eq!(ids, [(0, true), (1, true), (2, true), (3, true), (0, false), (1, false), (2, false)], "all episodes of both, A's files first");
    for e in &ds.episodes {
        let off = if fa.contains(&e.file) { 0.0 } else { 1000.0 };
        assert_eq!(e.steps(), 8);
        assert_eq!(e.states[3], (0..4).map(|k| value(e.episode, 3, 0, k, 0) + off).collect::<Vec<_>>(), "{}", e.file.display());
        assert_eq!(e.obs[1][8], (0..2).map(|k| value(e.episode, 8, 1, k, 1) + off).collect::<Vec<_>>());
        assert_eq!(e.actions[0][7], vec![value(e.episode, 7, 0, 0, 2) + off]);
        assert_eq!(e.rewards[2], value(e.episode, 2, 0, 0, 3) + off);
    }

    // A bag of another task does not merge: the error names the field and both files.
    let other = a.dir.join("other-task.mcap");
    macfn_bags::testing::write_synthetic_run(&other, 2, &[macfn_bags::testing::SyntheticEpisode::complete(4)])?;
    let mixed = [fa[0].clone(), other.clone()];
    match read_dataset(&mixed) {
        Err(BagError::TaskMismatch { field, first, other: o, .. }) => {
            assert_eq!((field, first, o), ("task", fa[0].clone(), other));
        }
        r => bail!("expected a TaskMismatch, got {:?}", r.map(|d| d.episodes.len())),
    }
    Ok(())
}

/// A recorder started again on the same directory (a resumed run) numbers its files on
/// after the earlier ones and leaves them byte for byte as they were.
#[test]
fn restarted_recorder_numbers_on_and_keeps_earlier_files() -> Result<()> {
    let mut p = Procs::new("recorder-restart", 77)?;
    let one_run = |p: &mut Procs, e: u64| -> Result<Play> {
        p.record(&[])?;
        let mut play = Play::default();
        play.prologue();
        let r = play.episode(1, e, e as i64, 6, None);
        play.command_done(1, 1, 0, vec![r]);
        play.op(json!({"op": "wait_closed", "command": 1}));
        p.play(&play.ops, |_, l| bail!("unexpected signal {l}"))?;
        assert_eq!(p.stop_recorder("INT")?, 0, "{}", p.recorder_log());
        Ok(play)
    };
    one_run(&mut p, 1)?;
    let first = bag_files(&p)?;
    assert_eq!(first.len(), 2, "{first:?}");
    let report = p.bags().join("run_drops.json");
    let first_report = std::fs::read(&report)?;
    let before: Vec<Vec<u8>> = first.iter().map(std::fs::read).collect::<std::io::Result<_>>()?;
    one_run(&mut p, 2)?;
    let all = bag_files(&p)?;
    assert_eq!(all.len(), 4, "{all:?}\n{}", p.recorder_log());
    for (path, bytes) in first.iter().zip(&before) {
        assert!(&std::fs::read(path)? == bytes, "{} was rewritten by the second recorder", path.display());
    }
    // The first recording's drop report stays; the second has its own, for its files.
    assert!(std::fs::read(&report)? == first_report, "the second recorder overwrote run_drops.json");
    let second: Value = serde_json::from_slice(&std::fs::read(p.bags().join("run_drops_002.json"))?)?;
    let names: Vec<String> = all[2..].iter().map(|f| f.display().to_string()).collect();
    assert_eq!(second["files"], json!(names), "{second}");
    assert_eq!(second["missing"], 0, "{second}");
    let ds = read_dataset(&all)?;
    assert_eq!(ds.episodes.iter().map(|e| (e.episode, e.file.clone())).collect::<Vec<_>>(), [(1, all[0].clone()), (2, all[2].clone())]);
    Ok(())
}
