//! `macfn agent --id <i>`: one agent's decentralised policy as its own ROS 2 node.
//!
//! It subscribes to `/agent_<i>/observation` (its local observation only), to
//! `/agent_<i>/policy` (its own network, latched), to `/macfn/task` (dimensions
//! and action box) and to `/macfn/episode` (episode boundaries and the acting
//! mode, nothing of any agent's state), and answers every valid observation on
//! `/agent_<i>/action` with the observation's stamp. A new policy is swapped in
//! only at the first observation of an episode (sim time nanosec == 0), never
//! mid-episode. Without weights it acts uniformly at random over the box.

use std::{
    collections::{BTreeMap, HashMap},
    path::PathBuf,
    time::Duration,
};

use anyhow::{Context as _, Result};
use futures::{FutureExt, StreamExt};
use macfn_baselines::AgentPolicy;
use macfn_flow::{par::Engine, policy::ActScratch, Mode};
use macfn_msgs::{
    contract::{Contract, Topic},
    payload::{self, ActMode, AgentStatus, EpisodeEvent},
    DiagnosticArray, DiagnosticStatus, JointState, StringMsg, Task, Time, UInt8MultiArray,
};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use tracing::{info, warn};

use crate::{
    diagnostics::{self, kv, Latencies},
    ros::{next_valid, publish, Reliability, RosNode, RosSetup, Shutdown},
    rosargs::ParamValue,
};

/// The default ROS node name of agent `id` (`-r __node:=` renames it).
pub fn node_name(id: usize) -> String {
    format!("macfn_agent_{id}")
}

/// Options of `macfn agent`. The settings marked "(ROS parameter)" can also come from
/// `--ros-args -p name:=value` or a params file; a flag given here wins over the parameter,
/// the parameter over the default.
#[derive(Debug, Clone, clap::Args)]
pub struct AgentArgs {
    /// Index of this agent (topics `/agent_<id>/...`), from 0.
    #[arg(long)]
    pub id: usize,
    /// Number of uniform candidate actions evaluated per decision [default: 1000] (ROS parameter `k`).
    #[arg(long)]
    pub k: Option<usize>,
    /// Always take the candidate with the largest flow (evaluation), whatever
    /// mode the episode announces (ROS parameter `greedy`).
    #[arg(long)]
    pub greedy: bool,
    /// Seed of the candidate and sampling RNG (default: the agent id) (ROS parameter `seed`).
    #[arg(long)]
    pub seed: Option<u64>,
    /// Weights file to start with (a policy published later replaces it) (ROS parameter `weights`).
    #[arg(long)]
    pub weights: Option<PathBuf>,
    /// Keep-last depth of the reliable topics (default from msgs/topics.toml).
    #[arg(long)]
    pub qos_depth: Option<usize>,
    /// Threads of one decision's forward pass [default: 1]: several agents usually
    /// share a host, and one thread per agent avoids them fighting over cores (ROS parameter `threads`).
    #[arg(long)]
    pub threads: Option<usize>,
    /// Run the decision's 256-wide hidden layers in bf16 on AMX tiles (inputs rounded
    /// to bf16, f32 accumulation): about 2x faster at K = 1000 (BENCHMARKS.md), with a
    /// sampling distribution tested against f32's in macfn-flow. Falls back to f32, with
    /// a warning, on a CPU without AMX-BF16 (ROS parameter `bf16`).
    #[arg(long, env = "MACFN_BF16")]
    pub bf16: bool,
}

/// The agent's settings after flags, ROS parameters and defaults (in that order).
#[derive(Debug, Clone, PartialEq)]
pub struct AgentSettings {
    pub k: usize,
    pub greedy: bool,
    pub seed: u64,
    pub weights: Option<PathBuf>,
    /// bf16 asked for (it still needs AMX-BF16).
    pub bf16: bool,
    pub threads: usize,
    /// Reliability of the observation subscription.
    pub obs_reliability: Reliability,
}

/// The ROS parameters the agent declares (besides the `qos_overrides` one of its observation topic).
pub const AGENT_PARAMETERS: [&str; 7] = ["k", "greedy", "seed", "weights", "bf16", "threads", "obs_reliability"];

fn reliability_of(name: &str, v: &ParamValue) -> Result<Reliability> {
    match v {
        ParamValue::String(s) if s == "reliable" => Ok(Reliability::Reliable),
        ParamValue::String(s) if s == "best_effort" => Ok(Reliability::BestEffort),
        other => anyhow::bail!("parameter {name}: {other} is not reliable or best_effort"),
    }
}

impl AgentSettings {
    /// Flags win over parameters (`params`, from -p and params files), parameters over the
    /// defaults. The observation's reliability: `qos_overrides.<obs topic>.subscription.reliability`,
    /// else `obs_reliability`, else reliable. Returns the settings and the parameters it did not know.
    pub fn resolve(args: &AgentArgs, params: &BTreeMap<String, ParamValue>, obs_topic: &str) -> Result<(Self, Vec<String>)> {
        let int = |name: &str, min: i64| -> Result<Option<i64>> {
            match params.get(name) {
                None => Ok(None),
                Some(ParamValue::Integer(i)) if *i >= min => Ok(Some(*i)),
                Some(other) => anyhow::bail!("parameter {name}: {other} is not an integer >= {min}"),
            }
        };
        let boolean = |name: &str| -> Result<Option<bool>> {
            match params.get(name) {
                None => Ok(None),
                Some(ParamValue::Bool(b)) => Ok(Some(*b)),
                Some(other) => anyhow::bail!("parameter {name}: {other} is not a bool"),
            }
        };
        let weights = match params.get("weights") {
            None => None,
            Some(ParamValue::String(s)) if s.is_empty() => None,
            Some(ParamValue::String(s)) => Some(PathBuf::from(s)),
            Some(other) => anyhow::bail!("parameter weights: {other} is not a file name"),
        };
        let qos_prefix = format!("qos_overrides.{obs_topic}.subscription.");
        let reliability_key = format!("{qos_prefix}reliability");
        let obs_reliability = match (params.get(&reliability_key), params.get("obs_reliability")) {
            (Some(v), _) => reliability_of(&reliability_key, v)?,
            (None, Some(v)) => reliability_of("obs_reliability", v)?,
            (None, None) => Reliability::Reliable,
        };
        let mut unknown = Vec::new();
        for name in params.keys() {
            if name.starts_with(&qos_prefix) && *name != reliability_key {
                anyhow::bail!("parameter {name}: only the reliability of {obs_topic}'s subscription can be overridden");
            }
            if !AGENT_PARAMETERS.contains(&name.as_str()) && *name != reliability_key && name != "use_sim_time" {
                unknown.push(name.clone());
            }
        }
        let s = AgentSettings {
            k: args.k.or(int("k", 1)?.map(|v| v as usize)).unwrap_or(1000),
            greedy: args.greedy || boolean("greedy")?.unwrap_or(false),
            seed: args.seed.or(int("seed", 0)?.map(|v| v as u64)).unwrap_or(args.id as u64),
            weights: args.weights.clone().or(weights),
            bf16: args.bf16 || boolean("bf16")?.unwrap_or(false),
            threads: args.threads.or(int("threads", 1)?.map(|v| v as usize)).unwrap_or(1),
            obs_reliability,
        };
        if s.k == 0 || s.threads == 0 {
            anyhow::bail!("--k and --threads must be at least 1");
        }
        Ok((s, unknown))
    }

    /// The parameters the node declares, with the values in effect (`use_sim_time` passed on).
    pub fn declared(&self, obs_topic: &str, params: &BTreeMap<String, ParamValue>) -> Vec<(String, ParamValue)> {
        let rel = match self.obs_reliability {
            Reliability::Reliable => "reliable",
            Reliability::BestEffort => "best_effort",
        };
        let mut v = vec![
            ("k".to_owned(), ParamValue::Integer(self.k as i64)),
            ("greedy".to_owned(), ParamValue::Bool(self.greedy)),
            ("seed".to_owned(), ParamValue::Integer(self.seed as i64)),
            ("weights".to_owned(), ParamValue::String(self.weights.as_ref().map(|p| p.display().to_string()).unwrap_or_default())),
            ("bf16".to_owned(), ParamValue::Bool(self.bf16)),
            ("threads".to_owned(), ParamValue::Integer(self.threads as i64)),
            ("obs_reliability".to_owned(), ParamValue::String(rel.to_owned())),
            (format!("qos_overrides.{obs_topic}.subscription.reliability"), ParamValue::String(rel.to_owned())),
        ];
        if let Some(b @ ParamValue::Bool(_)) = params.get("use_sim_time") {
            v.push(("use_sim_time".to_owned(), b.clone()));
        }
        v
    }
}

/// At most this many announced episode starts are kept waiting for their first observation;
/// beyond it the oldest is dropped (a start never followed by its observation).
const MAX_PENDING_STARTS: usize = 64;

/// Counts of rejected inputs, logged rate-limited.
#[derive(Default)]
struct Rejections {
    total: u64,
    by_kind: HashMap<&'static str, u64>,
}

impl Rejections {
    fn reject(&mut self, kind: &'static str, detail: impl FnOnce() -> String) {
        self.total += 1;
        let n = self.by_kind.entry(kind).or_default();
        *n += 1;
        // The first of each kind, then every 100th.
        if *n == 1 || (*n).is_multiple_of(100) {
            warn!(kind, count = *n, "rejected input: {}", detail());
        }
    }
}

struct Agent {
    id: usize,
    k: usize,
    force_greedy: bool,
    task: Task,
    /// The policy in use and the one that takes over at the next episode: a flow network, or a
    /// baseline's actor or utility (`macfn_baselines::AgentPolicy`, by the file's `kind`).
    running: Option<AgentPolicy>,
    pending: Option<AgentPolicy>,
    received_version: u64,
    mode: ActMode,
    /// Start events by first-observation stamp, for boundaries not yet reached.
    starts: HashMap<Time, ActMode>,
    rng: ChaCha8Rng,
    rejected: Rejections,
    /// How decisions are computed (threads, bf16).
    engine: Engine,
    /// Candidate and activation buffers reused by every decision.
    scratch: ActScratch,
}

impl Agent {
    fn status(&self) -> AgentStatus {
        AgentStatus {
            agent: self.id,
            received_version: self.received_version,
            running_version: self.running.as_ref().map_or(0, AgentPolicy::version),
            rejected: self.rejected.total,
        }
    }

    fn obs_dim(&self) -> usize {
        self.task.obs_dims[self.id]
    }

    fn check_policy(&self, p: &AgentPolicy) -> Result<(), String> {
        p.check_matches(&self.task.task, self.id, self.obs_dim(), self.task.action_dims[self.id]).map_err(|e| e.to_string())?;
        let (lo, hi) = self.task.action_box(self.id);
        let same = |a: &[f32], b: &[f64]| a.len() == b.len() && a.iter().zip(b).all(|(x, y)| (f64::from(*x) - y).abs() < 1e-6);
        let (plo, phi) = p.action_box();
        if !same(plo, lo) || !same(phi, hi) {
            return Err(format!("policy action box {plo:?}..{phi:?} differs from the task's {lo:?}..{hi:?}"));
        }
        Ok(())
    }

    /// Takes a policy file's bytes; returns true if it was accepted.
    /// Takes a policy from `source` if it fits this agent and is newer than the last one received
    /// (a policy given at start, `initial`, may be of any version: the untrained networks are
    /// version 0); false, counted and logged, otherwise.
    fn offer_policy(&mut self, bytes: &[u8], source: &str, initial: bool) -> bool {
        match AgentPolicy::from_bytes(bytes).map_err(|e| e.to_string()).and_then(|p| self.check_policy(&p).map(|()| p)) {
            Ok(mut p) => {
                if let AgentPolicy::Flow(f) = &mut p {
                    f.set_engine(self.engine);
                }
                let v = p.version();
                if v <= self.received_version && !initial {
                    self.rejected.reject("old-policy", || format!("policy version {v} from {source} is not newer than {}", self.received_version));
                    return false;
                }
                info!(agent = self.id, version = v, source, "policy received; it takes effect at the next episode");
                self.received_version = v;
                self.pending = Some(p);
                true
            }
            Err(e) => {
                self.rejected.reject("policy", || format!("policy from {source} refused: {e}"));
                false
            }
        }
    }

    /// Validates an observation; `Err` says why it is refused.
    fn validate(&self, msg: &JointState) -> Result<Vec<f32>, (&'static str, String)> {
        let want = self.obs_dim();
        if msg.position.len() != want {
            return Err(("length", format!("observation at {:?} has {} values, agent {} expects {want}", msg.header.stamp, msg.position.len(), self.id)));
        }
        if let Some(j) = msg.position.iter().position(|v| !v.is_finite()) {
            return Err(("non-finite", format!("observation at {:?} has a non-finite value at index {j}", msg.header.stamp)));
        }
        Ok(msg.position.iter().map(|&v| v as f32).collect())
    }

    /// At an episode's first observation: swap in the pending policy and take the announced mode.
    fn begin_episode(&mut self, stamp: Time) -> bool {
        let Some(mode) = self.starts.remove(&stamp) else { return false };
        self.starts.retain(|t, _| *t > stamp);
        self.mode = mode;
        if let Some(p) = self.pending.take() {
            info!(agent = self.id, version = p.version(), kind = p.kind(), "policy swapped in at episode start");
            self.running = Some(p);
        }
        true
    }

    fn act(&mut self, obs: &[f32]) -> Result<Vec<f64>, String> {
        let mode = if self.force_greedy || self.mode == ActMode::Greedy { Mode::Greedy } else { Mode::Sample };
        let a = match &self.running {
            Some(AgentPolicy::Flow(p)) => p.act_with(obs, self.k, mode, &mut self.rng, &mut self.scratch).map_err(|e| e.to_string())?,
            // A baseline: Sample explores (Gaussian noise clipped to the box), Greedy is noise-free.
            Some(p) => p.act(obs, self.k, mode, &mut self.rng).map_err(|e| e.to_string())?,
            None => {
                let lo: Vec<f32> = self.task.action_low[self.id].iter().map(|&v| v as f32).collect();
                let hi: Vec<f32> = self.task.action_high[self.id].iter().map(|&v| v as f32).collect();
                macfn_flow::sample::uniform_action(&lo, &hi, &mut self.rng).map_err(|e| e.to_string())?
            }
        };
        Ok(a.into_iter().map(f64::from).collect())
    }
}

/// Runs the agent node until SIGINT/SIGTERM.
pub fn run(args: AgentArgs, c: &Contract, setup: &RosSetup) -> Result<()> {
    let shutdown = Shutdown::install()?;
    let id = args.id;
    let params = setup.parameters()?;
    let contract_obs = c.observation(id);
    let (settings, unknown) = AgentSettings::resolve(&args, &params, &setup.args.remap_topic(&setup.identity, &contract_obs))?;
    if !unknown.is_empty() {
        warn!(agent = id, ?unknown, "ROS parameters this node does not declare are ignored (it knows {AGENT_PARAMETERS:?})");
    }
    let bf16 = settings.bf16 && macfn_flow::par::bf16_available();
    if settings.bf16 && !bf16 {
        warn!("bf16 decisions asked for, but this CPU has no AMX-BF16: decisions run in f32");
    }
    let engine = Engine { threads: settings.threads, bf16 };
    info!(threads = settings.threads, precision = if bf16 { "bf16 (AMX)" } else { "f32" }, "decision engine");
    let obs_name = setup.args.remap_topic(&setup.identity, &contract_obs);
    let mut ros = RosNode::create(setup, c, args.qos_depth, settings.declared(&obs_name, &params))?;
    let (obs_topic, act_topic, pol_topic, st_topic, diag_topic) =
        (ros.name(Topic::Observation(id)), ros.name(Topic::Action(id)), ros.name(Topic::Policy(id)), ros.name(Topic::Status(id)), ros.name(Topic::Diagnostics));
    let (task_topic, ep_topic) = (ros.name(Topic::Task), ros.name(Topic::Episode));
    let obs_sub = ros.subscription_reliability::<JointState>(Topic::Observation(id), settings.obs_reliability)?;
    let pol_sub = ros.subscription::<UInt8MultiArray>(Topic::Policy(id))?;
    let task_sub = ros.subscription::<StringMsg>(Topic::Task)?;
    let ep_sub = ros.subscription::<StringMsg>(Topic::Episode)?;
    let act_pub = ros.publisher::<JointState>(Topic::Action(id))?;
    let st_pub = ros.publisher::<StringMsg>(Topic::Status(id))?;
    let diag_pub = ros.publisher::<DiagnosticArray>(Topic::Diagnostics)?;
    let fqn = setup.identity.fully_qualified();

    crate::ros::block_on(async {
        info!(agent = id, topic = %task_topic, "waiting for the task metadata");
        let task = futures::select! {
            r = next_valid(&task_sub, &task_topic, |m: &StringMsg| Task::parse(&task_topic, &m.data)).fuse() => r?.0,
            _ = shutdown.wait().fuse() => return Ok(()),
        };
        if id >= task.n_agents {
            anyhow::bail!("agent id {id} does not exist in task {} with {} agents (ids 0..{})", task.task, task.n_agents, task.n_agents);
        }
        let mut agent = Agent {
            id,
            k: settings.k,
            force_greedy: settings.greedy,
            running: None,
            pending: None,
            received_version: 0,
            mode: ActMode::Sample,
            starts: HashMap::new(),
            rng: ChaCha8Rng::seed_from_u64(settings.seed),
            rejected: Rejections::default(),
            engine,
            scratch: ActScratch::default(),
            task,
        };
        if let Some(path) = &settings.weights {
            let bytes = std::fs::read(path).with_context(|| format!("cannot read weights file {}", path.display()))?;
            if !agent.offer_policy(&bytes, &path.display().to_string(), true) {
                anyhow::bail!("weights file {} does not fit agent {id} of task {} (the log line above says why)", path.display(), agent.task.task);
            }
            agent.running = agent.pending.take();
        }
        if agent.running.is_none() {
            info!(agent = id, "no weights yet: acting uniformly at random over the action box");
        }
        info!(agent = id, task = %agent.task.task, obs_dim = agent.obs_dim(), k = agent.k, reliability = ?settings.obs_reliability, "agent ready on {obs_topic}");
        publish(&st_pub, &st_topic, StringMsg::new(payload::to_json(&agent.status())))?;

        // An episode's first observation waits (briefly) for its start event.
        let mut deferred: Option<(JointState, std::time::Instant)> = None;
        let mut obs_stream = Box::pin(obs_sub.async_stream());
        let mut pol_stream = Box::pin(pol_sub.async_stream());
        let mut ep_stream = Box::pin(ep_sub.async_stream());
        let mut tick = tokio::time::interval(Duration::from_millis(20));
        tick.set_missed_tick_behavior(tokio::time::MissedTickBehavior::Delay);
        let mut published_rejected = 0u64;
        let mut latencies = Latencies::default();
        let mut diag_tick = tokio::time::interval(diagnostics::PERIOD);
        diag_tick.set_missed_tick_behavior(tokio::time::MissedTickBehavior::Delay);
        let mut diag_rejected = 0u64;
        loop {
            let mut status_changed = false;
            let mut to_serve: Option<JointState> = None;
            futures::select_biased! {
                _ = shutdown.wait().fuse() => break,
                _ = diag_tick.tick().fuse() => {
                    let msg = agent_diagnostics(&agent, &latencies, &fqn, &setup.identity.name, agent.rejected.total - diag_rejected);
                    diag_rejected = agent.rejected.total;
                    publish(&diag_pub, &diag_topic, msg)?;
                },
                r = ep_stream.select_next_some() => match r {
                    Ok((m, _)) => match payload::parse::<EpisodeEvent>(&ep_topic, "EpisodeEvent", &m.data) {
                        Ok(EpisodeEvent::Start { stamp, mode, .. }) => {
                            agent.starts.insert(stamp, mode);
                            while agent.starts.len() > MAX_PENDING_STARTS {
                                let Some(&oldest) = agent.starts.keys().min() else { break };
                                agent.starts.remove(&oldest);
                                agent.rejected.reject("start-never-followed", || format!("episode start at {oldest:?} never saw its first observation; forgotten"));
                            }
                            if deferred.as_ref().is_some_and(|(o, _)| o.header.stamp == stamp) {
                                to_serve = deferred.take().map(|(o, _)| o);
                            }
                        }
                        Ok(_) => {}
                        Err(e) => agent.rejected.reject("episode-event", || e.to_string()),
                    },
                    Err(e) => agent.rejected.reject("episode-cdr", || format!("{ep_topic}: {e:?}")),
                },
                r = pol_stream.select_next_some() => match r {
                    Ok((m, _)) => status_changed = agent.offer_policy(&m.data, &pol_topic, false),
                    Err(e) => agent.rejected.reject("policy-cdr", || format!("{pol_topic}: {e:?}")),
                },
                r = obs_stream.select_next_some() => match r {
                    Ok((m, _)) => to_serve = Some(m),
                    Err(e) => agent.rejected.reject("observation-cdr", || format!("{obs_topic}: {e:?}")),
                },
                _ = tick.tick().fuse() => {
                    if deferred.as_ref().is_some_and(|(_, t)| t.elapsed() > Duration::from_secs(1)) {
                        let (o, _) = deferred.take().expect("checked");
                        warn!(agent = id, stamp = ?o.header.stamp, "no start event for this episode's first observation after 1 s; starting the episode anyway, in the previous episode's mode");
                        to_serve = Some(o);
                        agent.starts.insert(to_serve.as_ref().expect("set").header.stamp, agent.mode);
                    }
                },
            }
            if let Some(obs) = to_serve {
                let started = std::time::Instant::now();
                let stamp = obs.header.stamp;
                match agent.validate(&obs) {
                    Err((kind, why)) => agent.rejected.reject(kind, || why),
                    Ok(o) => {
                        if stamp.nanosec == 0 {
                            let before = agent.running.as_ref().map(AgentPolicy::version);
                            if !agent.begin_episode(stamp) {
                                deferred = Some((obs, std::time::Instant::now()));
                                continue;
                            }
                            status_changed |= agent.running.as_ref().map(AgentPolicy::version) != before;
                        }
                        match agent.act(&o) {
                            Ok(a) => {
                                let names = agent.task.action_labels.get(id).cloned().unwrap_or_default();
                                let msg = JointState::with_effort(stamp, &Contract::agent_frame(id), names, a);
                                publish(&act_pub, &act_topic, msg)?;
                                latencies.record(started.elapsed());
                            }
                            Err(e) => agent.rejected.reject("act", || e),
                        }
                    }
                }
            }
            // Rejections show in the status too (at most once per input, so a flood of bad
            // input costs one small message each; the log line is rate-limited).
            if status_changed || agent.rejected.total != published_rejected {
                published_rejected = agent.rejected.total;
                publish(&st_pub, &st_topic, StringMsg::new(payload::to_json(&agent.status())))?;
            }
        }
        info!(agent = id, rejected = agent.rejected.total, "agent stopping");
        Ok(())
    })?
}

/// The agent's `/diagnostics` status: policy versions, decisions, latency percentiles over
/// the last 1000 decisions, rejected inputs by reason. WARN while inputs are being rejected
/// (`new_rejections` since the last report).
fn agent_diagnostics(agent: &Agent, lat: &Latencies, fqn: &str, node: &str, new_rejections: u64) -> DiagnosticArray {
    let st = agent.status();
    let (level, message) = if new_rejections > 0 {
        (DiagnosticStatus::WARN, format!("{new_rejections} inputs rejected in the last period"))
    } else if st.running_version == 0 {
        (DiagnosticStatus::OK, "acting uniformly at random (no policy yet)".to_owned())
    } else {
        (DiagnosticStatus::OK, format!("running policy version {}", st.running_version))
    };
    let mut values = vec![
        kv("agent", agent.id),
        kv("task", &agent.task.task),
        kv("policy_version", st.running_version),
        kv("received_version", st.received_version),
        kv("k", agent.k),
        kv("decisions", lat.total()),
        kv("latency_p50_ms", diagnostics::ms(lat.quantile_ms(0.5))),
        kv("latency_p90_ms", diagnostics::ms(lat.quantile_ms(0.9))),
        kv("latency_p99_ms", diagnostics::ms(lat.quantile_ms(0.99))),
        kv("rejected", st.rejected),
        kv("pending_starts", agent.starts.len()),
    ];
    let mut kinds: Vec<_> = agent.rejected.by_kind.iter().collect();
    kinds.sort();
    values.extend(kinds.into_iter().map(|(k, n)| kv(format!("rejected.{k}"), n)));
    diagnostics::array(vec![diagnostics::status(level, format!("{node}: agent {}", agent.id), message, fqn, values)])
}
