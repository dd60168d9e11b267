//! The run a recorder test plays: [`Play`] builds the player's ops (task, latched policies
//! and statuses, episodes with every per-step topic, commands) and remembers every message
//! it publishes with the file of the recorder it should land in.

use std::collections::BTreeMap;

use serde_json::{json, Value};

pub const MS: u32 = 1_000_000;

pub fn task() -> Value {
    json!({
        "task": "recorder-test", "n_agents": 2, "obs_dims": [3, 2], "action_dims": [1, 2],
        "action_low": [[-1.0], [0.0, -0.5]], "action_high": [[1.0], [2.0, 0.5]],
        "state_dim": 4, "episode_len": 20, "seed": 7,
        "obs_labels": [["a", "b", "c"], ["d", "e"]], "action_labels": [["u"], ["v", "w"]],
    })
}

/// An exactly representable but not trivial value of (episode, t, agent, entry, kind).
pub fn value(e: u64, t: usize, i: usize, k: usize, kind: usize) -> f64 {
    (e as f64) * 1.25 + (t as f64) * 0.015625 - (i as f64) * 0.3 + (k as f64) / 7.0 + (kind as f64) * 1e-3
}

/// A published message in the normalised form both dumpers print.
#[derive(Clone, Debug, PartialEq)]
pub struct Pub {
    pub topic: String,
    pub type_name: &'static str,
    pub msg: Value,
}

/// Ops and published messages held back (see `Play::deferred`).
pub type Deferred = (Vec<Value>, Vec<(usize, Pub)>);

/// Builds the player's ops and remembers every message it publishes, per file of the recorder.
#[derive(Default)]
pub struct Play {
    pub ops: Vec<Value>,
    /// Messages in publication order, each with the index of the file it should land in.
    pub published: Vec<(usize, Pub)>,
    pub file: usize,
    /// Publish the answers to the terminal observations after the `end` event, as real
    /// agents do (the bridge does not wait for them).
    pub late_terminal: bool,
    /// Added to every value (tells the players of a merge apart).
    pub offset: f64,
    /// Publish the next episode's first clock, state and observations before this
    /// episode's `end` event: topics are not ordered against each other, so a recorder can
    /// receive them in that order from a real bridge.
    pub early_next: bool,
    /// With `early_next`: the ops and messages of the last `end` event (and what followed
    /// it), published after the next episode's first messages or before `command_done`.
    pub deferred: Option<Deferred>,
}

pub const JS: &str = "sensor_msgs/msg/JointState";
pub const ST: &str = "std_msgs/msg/String";
pub const CL: &str = "rosgraph_msgs/msg/Clock";
pub const U8: &str = "std_msgs/msg/UInt8MultiArray";

pub fn short(type_name: &str) -> &'static str {
    match type_name {
        JS => "JointState",
        ST => "String",
        CL => "Clock",
        _ => "UInt8MultiArray",
    }
}

pub fn joint(stamp: (i64, u32), frame: &str, name: &[&str], position: Vec<f64>, effort: Vec<f64>) -> Value {
    json!({"stamp": [stamp.0, stamp.1], "frame": frame, "name": name, "position": position, "velocity": Vec::<f64>::new(), "effort": effort})
}

impl Play {
    pub fn put(&mut self, topic: &str, type_name: &'static str, msg: Value) {
        self.ops.push(json!({"op": "pub", "topic": topic, "type": short(type_name), "msg": msg}));
        self.published.push((self.file, Pub { topic: topic.into(), type_name, msg }));
    }
    pub fn op(&mut self, op: Value) {
        self.ops.push(op);
    }
    pub fn string(&mut self, topic: &str, data: &Value) {
        self.put(topic, ST, json!({"data": data.to_string()}));
    }
    pub fn flush_deferred(&mut self) {
        if let Some((ops, published)) = self.deferred.take() {
            self.ops.extend(ops);
            self.published.extend(published);
        }
    }

    /// Task, policies and statuses (latched), then waits for the recorder.
    pub fn prologue(&mut self) {
        self.prologue_with(&task());
    }

    pub fn prologue_with(&mut self, task: &Value) {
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
    pub fn episode(&mut self, command: u64, e: u64, sec: i64, steps: usize, abort_at: Option<usize>) -> f64 {
        self.episode_cut(command, e, sec, steps, abort_at, None)
    }

    pub fn episode_cut(&mut self, command: u64, e: u64, sec: i64, steps: usize, abort_at: Option<usize>, cut: Option<usize>) -> f64 {
        let stamp = |t: usize| (sec, t as u32 * 10 * MS);
        let off = self.offset;
        let v = |t: usize, i: usize, k: usize, kind: usize| value(e, t, i, k, kind) + off;
        let mode = if e.is_multiple_of(2) { "greedy" } else { "sample" };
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

    pub fn command_done(&mut self, command: u64, episodes: usize, aborted: usize, returns: Vec<f64>) {
        self.flush_deferred();
        self.op(json!({"op": "sleep", "s": 0.05}));
        self.string("/macfn/episode", &json!({"event": "command_done", "command": command, "episodes": episodes, "aborted": aborted, "returns": returns}));
    }

    /// Expected messages of file `f`, per topic, in order.
    pub fn expected(&self, f: usize) -> BTreeMap<String, Vec<Value>> {
        let mut m: BTreeMap<String, Vec<Value>> = BTreeMap::new();
        for (file, p) in &self.published {
            if *file == f {
                m.entry(p.topic.clone()).or_default().push(p.msg.clone());
            }
        }
        m
    }

    /// Starts file `f + 1`: it opens with the newest message of each latched topic.
    pub fn rotate(&mut self) {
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

pub fn blob(seed: u8, len: usize) -> String {
    (0..len).map(|k| format!("{:02x}", (k as u8).wrapping_mul(31).wrapping_add(seed))).collect()
}
