//! The agent node (`macfn agent`) as a black box: real `macfn agent` processes over
//! real DDS on loopback, driven by an rclpy driver (tests/py/agent_driver.py) that
//! plays the bridge (task, episode events, observations) and the trainer (policies)
//! and reports every action and status it saw as JSON. Each test has its own
//! ROS_DOMAIN_ID (80, 82-95) for all of its processes.

use std::{
    path::PathBuf,
    process::{Child, Command, Stdio},
    time::{Duration, Instant},
};

use anyhow::{bail, Context, Result};
use macfn_flow::{FlowNet, Policy, PolicyMeta};
use macfn_tests::{macfn_bin, python, root, temp_dir};
use rand::SeedableRng;
use serde_json::{json, Value};

const TASK: &str = "agent-node-test";
const MS: u32 = 1_000_000;

/// Agent 0: 3 observations, 1 action in [-1, 1]; agent 1: 2 observations, 2 actions in [0, 2] x [-0.5, 0.5].
fn task() -> Value {
    json!({
        "task": TASK, "n_agents": 2, "obs_dims": [3, 2], "action_dims": [1, 2],
        "action_low": [[-1.0], [0.0, -0.5]], "action_high": [[1.0], [2.0, 0.5]],
        "state_dim": 5, "episode_len": 50, "seed": 0,
        "obs_labels": [["a", "b", "c"], ["d", "e"]], "action_labels": [["u"], ["v", "w"]],
    })
}

fn box_of(agent: usize) -> (Vec<f32>, Vec<f32>) {
    let t = task();
    let f = |k: &str| t[k][agent].as_array().expect("box").iter().map(|v| v.as_f64().expect("number") as f32).collect();
    (f("action_low"), f("action_high"))
}

/// A weights file whose log-flow is linear in the action with `slope` (and ignores the
/// observation): greedy picks the candidate nearest the top of the box for slope > 0,
/// the bottom for slope < 0. `meta_agent`/`obs_dim` let a test forge foreign or misfit files.
fn linear_policy(meta_agent: usize, dims_of: usize, obs_dim: usize, version: u64, slope: f32) -> Vec<u8> {
    let (low, high) = box_of(dims_of);
    let act_dim = low.len();
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(version);
    let mut net = FlowNet::new(obs_dim, act_dim, &[], &mut rng);
    let p = net.mlp.params_mut();
    assert_eq!(p.len(), obs_dim + act_dim + 1, "one linear layer: weights [1, obs+act] then bias");
    p.iter_mut().for_each(|w| *w = 0.0);
    p[obs_dim..obs_dim + act_dim].iter_mut().for_each(|w| *w = slope);
    let meta = PolicyMeta {
        format_version: macfn_flow::weights::FORMAT_VERSION,
        task: TASK.into(),
        agent: meta_agent,
        obs_dim,
        act_dim,
        action_low: low,
        action_high: high,
        hidden: vec![],
        version,
    };
    Policy::new(meta, net).expect("consistent policy").to_bytes()
}

/// Child processes of one test, killed (and reaped) when the test ends, pass or fail.
struct Procs {
    dir: PathBuf,
    children: Vec<(String, Child)>,
    /// MACFN_NAMESPACE of the driver (None: unset).
    driver_namespace: Option<String>,
}

impl Procs {
    fn new(name: &str) -> Result<Self> {
        Ok(Self { dir: temp_dir(name)?, children: Vec::new(), driver_namespace: None })
    }

    /// Starts `macfn agent --id <id> <extra>` in `domain`, its log in the test directory.
    fn agent(&mut self, domain: u16, id: usize, extra: &[&str]) -> Result<()> {
        let mut name = format!("agent{id}-d{domain}");
        if self.children.iter().any(|(n, _)| *n == name) {
            name = format!("{name}-{}", self.children.len());
        }
        let log = std::fs::File::create(self.dir.join(format!("{name}.log")))?;
        let child = Command::new(macfn_bin()?)
            .args(["agent", "--id", &id.to_string()])
            .args(extra)
            .env("ROS_DOMAIN_ID", domain.to_string())
            .env("ROS_DISTRO", "jazzy")
            .current_dir(root())
            .stdin(Stdio::null())
            .stdout(Stdio::from(log.try_clone()?))
            .stderr(Stdio::from(log))
            .spawn()
            .context("cannot start macfn agent")?;
        self.children.push((name, child));
        Ok(())
    }

    /// Writes `bytes` to a file in the test directory and returns its path.
    fn file(&self, name: &str, bytes: &[u8]) -> Result<String> {
        let p = self.dir.join(name);
        std::fs::write(&p, bytes)?;
        Ok(p.display().to_string())
    }

    /// The agents' logs, for failure messages.
    fn logs(&self) -> String {
        let mut s = String::new();
        for (name, _) in &self.children {
            if let Ok(t) = std::fs::read_to_string(self.dir.join(format!("{name}.log"))) {
                s += &format!("--- {name}.log ---\n{t}\n");
            }
        }
        s
    }

    /// Checks that every agent is still running (none crashed on bad input).
    fn assert_alive(&mut self) {
        for (name, c) in &mut self.children {
            if let Ok(Some(st)) = c.try_wait() {
                panic!("{name} exited with {st}");
            }
        }
        let logs = self.logs();
        assert!(!logs.contains("panicked"), "a node panicked:\n{logs}");
    }

    /// Runs the driver on `domains` with `ops`; `on_signal` is called for each `signal` op
    /// (the driver waits for nothing: a signal only lets the test start a process).
    fn drive(&mut self, domains: &[u16], agents: &[usize], ops: Vec<Value>, mut on_signal: impl FnMut(&mut Self, &str) -> Result<()>) -> Result<Report> {
        let scenario = json!({ "domains": domains, "agents": agents, "ops": ops, "timeout": 10.0 });
        let path = self.dir.join("scenario.json");
        std::fs::write(&path, serde_json::to_vec_pretty(&scenario)?)?;
        let err = std::fs::File::create(self.dir.join("driver.log"))?;
        let mut child = Command::new(python()?)
            .arg(root().join("tests/py/agent_driver.py"))
            .arg(&path)
            .env("ROS_DOMAIN_ID", domains[0].to_string())
            .env("MACFN_NAMESPACE", self.driver_namespace.as_deref().unwrap_or(""))
            .stdin(Stdio::null())
            .stdout(Stdio::piped())
            .stderr(Stdio::from(err))
            .spawn()
            .context("cannot start the rclpy driver")?;
        let stdout = child.stdout.take().expect("piped");
        self.children.push(("driver".into(), child));
        let rx = macfn_tests::stdout_lines(stdout);
        let deadline = Instant::now() + Duration::from_secs(45);
        loop {
            let left = deadline.saturating_duration_since(Instant::now());
            let line = match rx.recv_timeout(left) {
                Ok(l) => l,
                Err(e) => bail!("driver gave no report ({e:?}); driver.log:\n{}\n{}", self.driver_log(), self.logs()),
            };
            if let Some(label) = line.strip_prefix("SIGNAL ") {
                on_signal(self, label)?;
            } else if let Some(r) = line.strip_prefix("REPORT ") {
                let v: Value = serde_json::from_str(r)?;
                if v["ok"] != true {
                    bail!("driver failed: {}\nagent logs:\n{}", v["error"].as_str().unwrap_or("?"), self.logs());
                }
                return Ok(Report(v));
            }
        }
    }

    fn driver_log(&self) -> String {
        std::fs::read_to_string(self.dir.join("driver.log")).unwrap_or_default()
    }
}

impl Drop for Procs {
    fn drop(&mut self) {
        for (_, c) in &mut self.children {
            let _ = c.kill();
            let _ = c.wait();
        }
        if !std::thread::panicking() {
            std::fs::remove_dir_all(&self.dir).ok();
        }
    }
}

/// One action as the driver received it.
#[derive(Debug, Clone)]
struct Act {
    stamp: (i64, u32),
    frame: String,
    effort: Vec<f64>,
    names: Vec<String>,
    phase: String,
}

/// The driver's JSON report.
struct Report(Value);

impl Report {
    fn actions(&self, domain: u16, agent: usize) -> Vec<Act> {
        let list = &self.0["actions"][format!("{domain}/{agent}")];
        list.as_array()
            .unwrap_or_else(|| panic!("no action list for {domain}/{agent}"))
            .iter()
            .map(|a| Act {
                stamp: (a["stamp"][0].as_i64().expect("sec"), a["stamp"][1].as_u64().expect("ns") as u32),
                frame: a["frame"].as_str().expect("frame").into(),
                effort: a["effort"].as_array().expect("effort").iter().map(|v| v.as_f64().expect("f64")).collect(),
                names: a["names"].as_array().expect("names").iter().map(|v| v.as_str().expect("str").into()).collect(),
                phase: a["after"].as_str().expect("phase").into(),
            })
            .collect()
    }
    fn statuses(&self, domain: u16, agent: usize) -> Vec<Value> {
        self.0["statuses"][format!("{domain}/{agent}")].as_array().cloned().unwrap_or_default()
    }
    fn snapshot(&self, label: &str) -> &Value {
        &self.0["snapshots"][label]
    }
}

fn stamp(sec: i64, ns: u32) -> Value {
    json!([sec, ns])
}
fn obs(agent: usize, sec: i64, ns: u32, position: Value, expect: bool) -> Value {
    json!({"op": "obs", "agent": agent, "stamp": stamp(sec, ns), "position": position, "expect": expect})
}
fn start(episode: u64, sec: i64, mode: &str) -> Value {
    json!({"op": "start", "episode": episode, "stamp": stamp(sec, 0), "mode": mode})
}
fn discover(agent: usize) -> Value {
    json!({"op": "discover", "agent": agent, "policy": true})
}
fn set_task() -> Value {
    json!({"op": "task", "task": task()})
}

fn no_signal(_: &mut Procs, label: &str) -> Result<()> {
    bail!("unexpected signal {label}")
}

/// Case 1: Every valid observation is answered exactly once, with its stamp, frame `agent_1`,
/// the task's action labels and an action inside the box; lock-step and in a burst.
#[test]
fn answers_every_observation_once_with_its_stamp_inside_the_box() -> Result<()> {
    const D: u16 = 82;
    let mut p = Procs::new("agent-answers")?;
    p.agent(D, 1, &["--k", "50"])?;
    let mut ops = vec![set_task(), discover(1)];
    let mut sent = Vec::new();
    // Episode 1 lock-step (as the bridge does), episode 2 as a burst, then a sentinel
    // observation: answers arrive in order on one writer, so any duplicate answer
    // would have arrived before the sentinel's.
    ops.push(start(1, 1, "sample"));
    for t in 0..12u32 {
        ops.push(obs(1, 1, t * 10 * MS, json!([0.1 * f64::from(t), -0.5]), true));
        sent.push((1, t * 10 * MS));
    }
    ops.push(start(2, 2, "greedy"));
    for t in 0..12u32 {
        ops.push(obs(1, 2, t * 10 * MS, json!([1.0, f64::from(t)]), false));
        sent.push((2, t * 10 * MS));
    }
    ops.push(json!({"op": "wait_actions", "agent": 1, "count": 24}));
    ops.push(obs(1, 2, 990 * MS, json!([0.0, 0.0]), true));
    sent.push((2, 990 * MS));
    let r = p.drive(&[D], &[0, 1], ops, no_signal)?;
    p.assert_alive();

    let acts = r.actions(D, 1);
    let mut got: Vec<_> = acts.iter().map(|a| a.stamp).collect();
    got.sort();
    sent.sort();
    assert_eq!(got, sent, "each observation answered exactly once, by stamp");
    let (lo, hi) = box_of(1);
    for a in &acts {
        assert_eq!(a.frame, "agent_1", "{a:?}");
        assert_eq!(a.names, ["v", "w"], "{a:?}");
        assert_eq!(a.effort.len(), 2, "{a:?}");
        for k in 0..2 {
            assert!((f64::from(lo[k])..=f64::from(hi[k])).contains(&a.effort[k]), "action outside the box: {a:?}");
        }
    }
    assert!(r.actions(D, 0).is_empty(), "agent 1 answered on agent 0's topic");
    let st = r.statuses(D, 1);
    assert_eq!(st.last().expect("a status")["agent"], 1);
    assert_eq!(st.last().expect("a status")["rejected"], 0);
    Ok(())
}

/// Case 2: Agent 0 does not hear /agent_1/observation (even observations that would fit it).
#[test]
fn ignores_another_agents_observations() -> Result<()> {
    const D: u16 = 83;
    let mut p = Procs::new("agent-foreign-topic")?;
    p.agent(D, 0, &["--k", "50"])?;
    let mut ops = vec![set_task(), discover(0)];
    for t in 1..6u32 {
        // Agent 0's length (3) on agent 1's topic.
        ops.push(json!({"op": "obs", "agent": 0, "topic_agent": 1, "stamp": stamp(1, t * 10 * MS), "position": [0.0, 1.0, 2.0]}));
    }
    ops.push(obs(0, 1, 60 * MS, json!([0.0, 1.0, 2.0]), true));
    ops.push(json!({"op": "quiet", "s": 0.4}));
    ops.push(obs(0, 1, 70 * MS, json!([0.0, 1.0, 2.0]), true));
    let r = p.drive(&[D], &[0, 1], ops, no_signal)?;
    p.assert_alive();
    let stamps: Vec<_> = r.actions(D, 0).iter().map(|a| a.stamp).collect();
    assert_eq!(stamps, [(1, 60 * MS), (1, 70 * MS)], "agent 0 answered only its own observations");
    assert!(r.actions(D, 1).is_empty(), "someone answered on /agent_1/action");
    Ok(())
}

/// Case 3: Bad observations (wrong length, NaN, +inf, -inf) get no answer, bad policies
/// (another agent's, wrong dims, garbage bytes) are refused, the node keeps answering
/// valid observations, and its status counts every rejection.
#[test]
fn survives_and_counts_bad_inputs() -> Result<()> {
    const D: u16 = 84;
    let mut p = Procs::new("agent-bad-inputs")?;
    p.agent(D, 0, &["--k", "50"])?;
    let foreign = p.file("foreign.safetensors", &linear_policy(1, 0, 3, 5, 1.0))?;
    let misfit = p.file("misfit.safetensors", &linear_policy(0, 0, 4, 6, 1.0))?;
    let garbage = p.file("garbage.safetensors", b"\x08\x00\x00\x00\x00\x00\x00\x00not a safetensors file at all")?;
    let good = p.file("good.safetensors", &linear_policy(0, 0, 3, 3, 1.0))?;
    let mut ops = vec![set_task(), discover(0), obs(0, 1, 10 * MS, json!([0.0, 0.0, 0.0]), true)];
    let bad_obs = [json!([1.0, 2.0]), json!([1.0, 2.0, 3.0, 4.0]), json!([0.0, "nan", 0.0]), json!(["inf", 0.0, 0.0]), json!([0.0, 0.0, "-inf"])];
    for (k, o) in bad_obs.iter().enumerate() {
        ops.push(obs(0, 1, (20 + k as u32) * MS, o.clone(), false));
    }
    // Answers come in order: the next valid observation's answer closes the window
    // in which an answer to the bad ones could arrive.
    ops.push(obs(0, 1, 30 * MS, json!([0.5, 0.5, 0.5]), true));
    // Policies are latched (keep-last 1 on both ends): a burst could collapse into its
    // last file, so give the node time to take each one.
    for f in [&foreign, &misfit, &garbage] {
        ops.push(json!({"op": "policy", "agent": 0, "file": f}));
        ops.push(json!({"op": "quiet", "s": 0.3}));
    }
    ops.push(obs(0, 1, 40 * MS, json!([0.5, 0.5, 0.5]), true));
    // A valid policy makes the node publish its status, which carries the count.
    ops.push(json!({"op": "policy", "agent": 0, "file": good}));
    ops.push(json!({"op": "wait_status", "agent": 0, "until": {"received_version": 3}}));
    ops.push(json!({"op": "snapshot", "agent": 0, "label": "after"}));
    ops.push(obs(0, 1, 50 * MS, json!([0.5, 0.5, 0.5]), true));
    let r = p.drive(&[D], &[0], ops, no_signal)?;
    p.assert_alive();
    let stamps: Vec<_> = r.actions(D, 0).iter().map(|a| a.stamp).collect();
    assert_eq!(stamps, [(1, 10 * MS), (1, 30 * MS), (1, 40 * MS), (1, 50 * MS)], "only the valid observations are answered");
    let s = r.snapshot("after");
    assert_eq!(s["rejected"], 8, "5 bad observations + 3 bad policies: {s}\n{}", p.logs());
    assert_eq!(s["running_version"], 0, "{s}");
    let logs = p.logs();
    for kind in ["kind=\"length\"", "kind=\"non-finite\"", "kind=\"policy\""] {
        assert!(logs.contains(kind), "no {kind} rejection logged:\n{logs}");
    }
    Ok(())
}

/// Case 3b: The status (latched, read by the trainer) reports each rejection when it happens,
/// without waiting for some later accepted policy.
#[test]
fn status_reports_each_rejection_promptly() -> Result<()> {
    const D: u16 = 85;
    let mut p = Procs::new("agent-rejected-status")?;
    p.agent(D, 0, &["--k", "50"])?;
    let garbage = p.file("garbage.safetensors", b"garbage")?;
    let misfit = p.file("misfit.safetensors", &linear_policy(0, 0, 4, 6, 1.0))?;
    let r = p.drive(
        &[D],
        &[0],
        vec![
            set_task(),
            discover(0),
            json!({"op": "wait_status", "agent": 0, "until": {"rejected": 0}}),
            obs(0, 1, 10 * MS, json!([1.0]), false),
            json!({"op": "wait_status", "agent": 0, "until": {"rejected": 1}, "timeout": 3.0}),
            obs(0, 1, 20 * MS, json!(["nan", 0.0, 0.0]), false),
            json!({"op": "wait_status", "agent": 0, "until": {"rejected": 2}, "timeout": 3.0}),
            json!({"op": "policy", "agent": 0, "file": garbage}),
            json!({"op": "wait_status", "agent": 0, "until": {"rejected": 3}, "timeout": 3.0}),
            json!({"op": "policy", "agent": 0, "file": misfit}),
            json!({"op": "wait_status", "agent": 0, "until": {"rejected": 4}, "timeout": 3.0}),
            obs(0, 1, 30 * MS, json!([0.0, 0.0, 0.0]), true),
        ],
        no_signal,
    )?;
    p.assert_alive();
    assert_eq!(r.actions(D, 0).len(), 1);
    Ok(())
}

/// Case 4: A policy received mid-episode takes effect at the next episode's first
/// observation: greedy actions near -1 (policy A) for the rest of the episode, near +1
/// (policy B) from the next start on; running_version changes only then.
#[test]
fn policy_received_mid_episode_takes_effect_at_the_next_episode() -> Result<()> {
    const D: u16 = 86;
    let mut p = Procs::new("agent-swap")?;
    p.agent(D, 0, &["--k", "1000"])?;
    let a = p.file("a.safetensors", &linear_policy(0, 0, 3, 1, -8.0))?;
    let b = p.file("b.safetensors", &linear_policy(0, 0, 3, 2, 8.0))?;
    let o = |sec, t: u32| obs(0, sec, t * 10 * MS, json!([0.2, -0.1, f64::from(t)]), true);
    let mut ops = vec![
        set_task(),
        discover(0),
        json!({"op": "policy", "agent": 0, "file": a}),
        json!({"op": "wait_status", "agent": 0, "until": {"received_version": 1}}),
        json!({"op": "snapshot", "agent": 0, "label": "a-received"}),
        start(1, 1, "greedy"),
        json!({"op": "obs", "agent": 0, "stamp": stamp(1, 0), "position": [0.2, -0.1, 0.0], "expect": true, "phase": "ep1"}),
        json!({"op": "wait_status", "agent": 0, "until": {"running_version": 1}}),
        o(1, 1),
        o(1, 2),
        json!({"op": "policy", "agent": 0, "file": b, "phase": "ep1-b-received"}),
        json!({"op": "wait_status", "agent": 0, "until": {"received_version": 2}}),
        json!({"op": "snapshot", "agent": 0, "label": "b-received"}),
    ];
    ops.extend((3..8).map(|t| o(1, t)));
    ops.push(json!({"op": "end", "episode": 1, "stamp": stamp(1, 70 * MS), "steps": 7}));
    ops.push(json!({"op": "snapshot", "agent": 0, "label": "ep1-end"}));
    ops.push(json!({"op": "start", "episode": 2, "stamp": stamp(2, 0), "mode": "greedy", "phase": "ep2"}));
    ops.extend((0..5).map(|t| o(2, t)));
    ops.push(json!({"op": "wait_status", "agent": 0, "until": {"running_version": 2}}));
    let r = p.drive(&[D], &[0], ops, no_signal)?;
    p.assert_alive();

    let acts = r.actions(D, 0);
    assert_eq!(acts.len(), 13, "{acts:?}");
    for a in &acts {
        let u = a.effort[0];
        match (a.stamp.0, a.phase.as_str()) {
            (1, "ep1" | "ep1-b-received") => assert!(u < -0.9, "episode 1 must act like policy A (near -1): {a:?}"),
            (2, "ep2") => assert!(u > 0.9, "episode 2 must act like policy B (near +1): {a:?}"),
            _ => panic!("unexpected action {a:?}"),
        }
    }
    assert_eq!(acts.iter().filter(|a| a.phase == "ep1-b-received").count(), 5, "{acts:?}");
    let v = |label: &str, field: &str| r.snapshot(label)[field].as_u64();
    assert_eq!((v("a-received", "received_version"), v("a-received", "running_version")), (Some(1), Some(0)));
    assert_eq!((v("b-received", "received_version"), v("b-received", "running_version")), (Some(2), Some(1)));
    assert_eq!((v("ep1-end", "received_version"), v("ep1-end", "running_version")), (Some(2), Some(1)));
    let last = r.statuses(D, 0).last().cloned().expect("a status");
    assert_eq!((last["received_version"].as_u64(), last["running_version"].as_u64()), (Some(2), Some(2)), "{last}");
    // No status ever claimed version 2 running before episode 2.
    let st = r.statuses(D, 0);
    let first_running_2 = st.iter().position(|s| s["running_version"] == 2).expect("running 2");
    assert_eq!(first_running_2, st.len() - 1, "{st:?}");
    Ok(())
}

/// Case 5: A node started after the task and the policy were published still gets both
/// (latched): it reports the published version and runs it from the next episode.
#[test]
fn late_node_gets_the_latched_policy() -> Result<()> {
    const D: u16 = 87;
    let mut p = Procs::new("agent-late")?;
    let pol = p.file("p.safetensors", &linear_policy(0, 0, 3, 7, 8.0))?;
    let ops = vec![
        set_task(),
        json!({"op": "policy", "agent": 0, "file": pol}),
        json!({"op": "signal", "label": "published"}),
        discover(0),
        json!({"op": "wait_status", "agent": 0, "until": {"received_version": 7}}),
        json!({"op": "snapshot", "agent": 0, "label": "received"}),
        start(1, 1, "greedy"),
        obs(0, 1, 0, json!([0.0, 0.0, 0.0]), true),
        json!({"op": "wait_status", "agent": 0, "until": {"running_version": 7}}),
    ];
    let r = p.drive(&[D], &[0], ops, |p, label| {
        assert_eq!(label, "published");
        p.agent(D, 0, &["--k", "1000"])
    })?;
    p.assert_alive();
    let s = r.snapshot("received");
    assert_eq!((s["received_version"].as_u64(), s["running_version"].as_u64()), (Some(7), Some(0)), "{s}");
    let acts = r.actions(D, 0);
    assert_eq!(acts.len(), 1);
    assert!(acts[0].effort[0] > 0.9, "the first episode runs the latched policy: {:?}", acts[0]);
    Ok(())
}

/// Case 6: Two agents 0 in different ROS domains never hear each other: each answers only
/// the observations of its own domain.
#[test]
fn agents_in_different_domains_are_isolated() -> Result<()> {
    const X: u16 = 88;
    const Y: u16 = 89;
    let mut p = Procs::new("agent-domains")?;
    p.agent(X, 0, &["--k", "50"])?;
    p.agent(Y, 0, &["--k", "50", "--seed", "9"])?;
    let in_dom = |d: u16, mut op: Value| {
        op["domain"] = json!(d);
        op
    };
    let ops = vec![
        in_dom(X, set_task()),
        in_dom(Y, set_task()),
        in_dom(X, discover(0)),
        in_dom(Y, discover(0)),
        in_dom(X, obs(0, 1, 10 * MS, json!([0.0, 0.0, 0.0]), true)),
        in_dom(Y, obs(0, 1, 20 * MS, json!([0.0, 0.0, 0.0]), true)),
        in_dom(X, obs(0, 1, 30 * MS, json!([0.0, 0.0, 0.0]), true)),
        in_dom(X, json!({"op": "quiet", "s": 0.5})),
        in_dom(Y, obs(0, 1, 40 * MS, json!([0.0, 0.0, 0.0]), true)),
        in_dom(X, obs(0, 1, 50 * MS, json!([0.0, 0.0, 0.0]), true)),
    ];
    let r = p.drive(&[X, Y], &[0], ops, no_signal)?;
    p.assert_alive();
    let stamps = |d| r.actions(d, 0).iter().map(|a| a.stamp).collect::<Vec<_>>();
    assert_eq!(stamps(X), [(1, 10 * MS), (1, 30 * MS), (1, 50 * MS)], "domain {X}");
    assert_eq!(stamps(Y), [(1, 20 * MS), (1, 40 * MS)], "domain {Y}");
    Ok(())
}

/// Case 7: namespaces. In one ROS domain, agent 0 under `--namespace /team_a` serves the
/// driver's /team_a topics (task, observations, status), while agent 0 under /team_b,
/// same id and same domain, hears none of it: it never gets the task and never answers.
#[test]
fn agents_in_different_namespaces_of_one_domain_are_isolated() -> Result<()> {
    const D: u16 = 80;
    let mut p = Procs::new("agent-namespaces")?;
    p.agent(D, 0, &["--k", "50", "--namespace", "/team_a"])?;
    p.agent(D, 0, &["--k", "50", "--namespace", "/team_b"])?;
    p.driver_namespace = Some("/team_a".into());
    let ops = vec![
        set_task(),
        discover(0),
        obs(0, 1, 10 * MS, json!([0.0, 0.0, 0.0]), true),
        obs(0, 1, 20 * MS, json!([0.0, 0.0, 0.0]), true),
        json!({"op": "quiet", "s": 0.5}),
    ];
    let r = p.drive(&[D], &[0], ops, no_signal)?;
    p.assert_alive();
    let stamps: Vec<_> = r.actions(D, 0).iter().map(|a| a.stamp).collect();
    assert_eq!(stamps, [(1, 10 * MS), (1, 20 * MS)], "the /team_a agent answers each observation once");
    let log = |name: &str| std::fs::read_to_string(p.dir.join(format!("{name}.log"))).unwrap_or_default();
    let (a, b) = (log("agent0-d80"), log("agent0-d80-1"));
    assert!(a.contains("/team_a/macfn/task") && a.contains("agent ready on /team_a/agent_0/observation"), "agent /team_a:\n{a}");
    assert!(b.contains("/team_b/macfn/task") && !b.contains("agent ready"), "agent /team_b heard /team_a's task:\n{b}");
    assert!(r.statuses(D, 0).iter().all(|s| s["agent"] == 0), "statuses on /team_a");
    Ok(())
}
