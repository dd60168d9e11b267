//! Scenarios for the Python scenario player (tests/py/player.py, whose docstring lists the
//! ops) and its report. A scenario says which side of the contract the player plays, in
//! which domains, and the ops in order; [`crate::Run::play`] runs it.

use std::time::Duration;

use serde_json::{json, Value};

/// What the player writes and reads: contract keys (msgs/topics.toml).
const BRIDGE_SIDE: (&[&str], &[&str]) = (&["task", "episode", "observation", "policy"], &["action", "status"]);
const RUN_SIDE: (&[&str], &[&str]) = (&["task", "episode", "command", "state", "reward", "clock", "observation", "action", "policy", "status"], &["bag"]);

/// One scenario.
#[derive(Debug, Clone)]
pub struct Scenario {
    pub domains: Vec<u16>,
    pub agents: Vec<usize>,
    pub publish: Vec<&'static str>,
    pub subscribe: Vec<&'static str>,
    /// MACFN_NAMESPACE of the player's topics (None: none).
    pub namespace: Option<String>,
    /// Default limit of each waiting op, in seconds.
    pub timeout: f64,
    /// Limit of the whole run.
    pub deadline: Duration,
    pub ops: Vec<Value>,
}

impl Scenario {
    /// The bridge and the trainer of agent nodes: writes the task, episode events,
    /// observations and policies, reads actions and statuses, of `agents` in `domains`.
    pub fn bridge_side(domains: &[u16], agents: &[usize]) -> Self {
        Self::new(domains, agents, BRIDGE_SIDE)
    }

    /// Every writer of a run of `n_agents` agents (bridge, agents, trainer), for a recorder;
    /// reads the recorder's bag events.
    pub fn run_side(domain: u16, n_agents: usize) -> Self {
        let mut s = Self::new(&[domain], &(0..n_agents).collect::<Vec<_>>(), RUN_SIDE);
        s.timeout = 30.0;
        s.deadline = Duration::from_secs(90);
        s
    }

    fn new(domains: &[u16], agents: &[usize], (publish, subscribe): (&[&'static str], &[&'static str])) -> Self {
        Self {
            domains: domains.to_vec(),
            agents: agents.to_vec(),
            publish: publish.to_vec(),
            subscribe: subscribe.to_vec(),
            namespace: None,
            timeout: 10.0,
            deadline: Duration::from_secs(45),
            ops: Vec::new(),
        }
    }

    pub fn push(&mut self, op: Value) -> &mut Self {
        self.ops.push(op);
        self
    }

    pub fn extend(&mut self, ops: impl IntoIterator<Item = Value>) -> &mut Self {
        self.ops.extend(ops);
        self
    }

    pub fn with_ops(mut self, ops: impl IntoIterator<Item = Value>) -> Self {
        self.ops.extend(ops);
        self
    }

    /// The JSON the player reads.
    pub fn to_json(&self) -> Value {
        json!({
            "domains": self.domains, "agents": self.agents, "publish": self.publish, "subscribe": self.subscribe,
            "namespace": self.namespace, "timeout": self.timeout, "ops": self.ops,
        })
    }
}

/// Op constructors for the common ops (anything else: `json!({"op": ...})`).
pub mod op {
    use serde_json::{json, Value};

    pub fn task(task: &Value) -> Value {
        json!({"op": "task", "task": task})
    }
    /// Waits until agent `agent` is matched (observation, action, policy, episode, task) and serving (its status).
    pub fn discover(agent: usize) -> Value {
        json!({"op": "discover", "agent": agent, "policy": true})
    }
    pub fn start(episode: u64, sec: i64, mode: &str) -> Value {
        json!({"op": "start", "episode": episode, "stamp": [sec, 0], "mode": mode})
    }
    pub fn end(episode: u64, stamp: (i64, u32), steps: usize) -> Value {
        json!({"op": "end", "episode": episode, "stamp": [stamp.0, stamp.1], "steps": steps})
    }
    /// An observation for `agent`; with `expect`, waits for its action.
    pub fn obs(agent: usize, stamp: (i64, u32), position: Value, expect: bool) -> Value {
        json!({"op": "obs", "agent": agent, "stamp": [stamp.0, stamp.1], "position": position, "expect": expect})
    }
    pub fn policy(agent: usize, file: &std::path::Path) -> Value {
        json!({"op": "policy", "agent": agent, "file": file})
    }
    /// Waits until agent `agent`'s newest status has the fields of `until`.
    pub fn wait_status(agent: usize, until: Value) -> Value {
        json!({"op": "wait_status", "agent": agent, "until": until})
    }
    pub fn snapshot(agent: usize, label: &str) -> Value {
        json!({"op": "snapshot", "agent": agent, "label": label})
    }
    pub fn wait_actions(agent: usize, count: usize) -> Value {
        json!({"op": "wait_actions", "agent": agent, "count": count})
    }
    /// Lets the graph run `s` seconds: pacing, or the window of a negative check.
    pub fn sleep(s: f64) -> Value {
        json!({"op": "sleep", "s": s})
    }
    /// Prints `SIGNAL label`; the player goes on at once.
    pub fn signal(label: &str) -> Value {
        json!({"op": "signal", "label": label})
    }
    /// Prints `SIGNAL label` and waits until the test's `on_signal` returned.
    pub fn signal_wait(label: &str) -> Value {
        json!({"op": "signal", "label": label, "wait": true})
    }
    /// Waits until every reader acknowledged every message the player published.
    pub fn acked() -> Value {
        json!({"op": "acked"})
    }
    /// Records the matched counts of the player's endpoints under `label`.
    pub fn counts(label: &str) -> Value {
        json!({"op": "counts", "label": label})
    }
    pub fn wait_ready() -> Value {
        json!({"op": "wait_ready"})
    }
    pub fn wait_closed(command: u64) -> Value {
        json!({"op": "wait_closed", "command": command})
    }
    /// `op` in domain `d` (multi-domain scenarios).
    pub fn in_domain(d: u16, mut op: Value) -> Value {
        op["domain"] = json!(d);
        op
    }
    /// `op`, after which every message received carries `phase`.
    pub fn phase(label: &str, mut op: Value) -> Value {
        op["phase"] = json!(label);
        op
    }
}

/// One action as the player received it.
#[derive(Debug, Clone)]
pub struct Act {
    pub stamp: (i64, u32),
    pub frame: String,
    pub effort: Vec<f64>,
    pub names: Vec<String>,
    /// The phase of the player when it arrived.
    pub phase: String,
}

/// The player's report.
#[derive(Debug, Clone)]
pub struct Report(pub Value);

impl Report {
    /// The messages received on `slot` ("action/0", "bag", ...) in `domain`.
    pub fn received(&self, domain: u16, slot: &str) -> Vec<Value> {
        self.0["received"][format!("{domain}/{slot}")].as_array().cloned().unwrap_or_default()
    }

    pub fn actions(&self, domain: u16, agent: usize) -> Vec<Act> {
        let f = |a: &Value, k: &str| a[k].as_array().cloned().unwrap_or_default();
        self.received(domain, &format!("action/{agent}"))
            .iter()
            .map(|a| Act {
                stamp: (a["stamp"][0].as_i64().unwrap_or(-1), a["stamp"][1].as_u64().unwrap_or(0) as u32),
                frame: a["frame"].as_str().unwrap_or_default().into(),
                effort: f(a, "effort").iter().map(|v| v.as_f64().unwrap_or(f64::NAN)).collect(),
                names: f(a, "name").iter().map(|v| v.as_str().unwrap_or_default().into()).collect(),
                phase: a["phase"].as_str().unwrap_or_default().into(),
            })
            .collect()
    }

    /// The JSON payloads of the String messages on `slot`, each with the phase it arrived in.
    pub fn payloads(&self, domain: u16, slot: &str) -> Vec<(Value, String)> {
        self.received(domain, slot)
            .iter()
            .map(|m| {
                let v = serde_json::from_str(m["data"].as_str().unwrap_or_default()).unwrap_or(Value::Null);
                (v, m["phase"].as_str().unwrap_or_default().to_owned())
            })
            .collect()
    }

    /// Every status of `agent` received, in order.
    pub fn statuses(&self, domain: u16, agent: usize) -> Vec<Value> {
        self.payloads(domain, &format!("status/{agent}")).into_iter().map(|(v, _)| v).collect()
    }

    /// The recorder's bag events, in order.
    pub fn bag_events(&self, domain: u16) -> Vec<Value> {
        self.payloads(domain, "bag").into_iter().map(|(v, _)| v).collect()
    }

    pub fn snapshot(&self, label: &str) -> &Value {
        &self.0["snapshots"][label]
    }

    /// The matched counts recorded by `op::counts(label)`: slot -> count.
    pub fn counts(&self, label: &str) -> &Value {
        &self.0["counts"][label]
    }
}
