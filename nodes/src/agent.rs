//! `macfn agent --id <i>`: one agent's decentralised policy as its own ROS 2 node.
//!
//! It subscribes to `/agent_<i>/observation` (its local observation only), to
//! `/agent_<i>/policy` (its own network, latched), to `/macfn/task` (dimensions
//! and action box) and to `/macfn/episode` (episode boundaries and the acting
//! mode, nothing of any agent's state), and answers every valid observation on
//! `/agent_<i>/action` with the observation's stamp. A new policy is swapped in
//! only at the first observation of an episode (sim time nanosec == 0), never
//! mid-episode. Without weights it acts uniformly at random over the box.

use std::{collections::HashMap, path::PathBuf, time::Duration};

use anyhow::{Context as _, Result};
use futures::{FutureExt, StreamExt};
use macfn_flow::{par::Engine, policy::ActScratch, Mode, Policy};
use macfn_msgs::{
    contract::{Contract, Topic},
    payload::{self, ActMode, AgentStatus, EpisodeEvent},
    JointState, StringMsg, Task, Time, UInt8MultiArray,
};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use tracing::{info, warn};

use crate::ros::{next_valid, publish, RosNode, Shutdown};

/// Options of `macfn agent`.
#[derive(Debug, Clone, clap::Args)]
pub struct AgentArgs {
    /// Index of this agent (topics `/agent_<id>/...`), from 0.
    #[arg(long)]
    pub id: usize,
    /// Number of uniform candidate actions evaluated per decision.
    #[arg(long, default_value_t = 1000)]
    pub k: usize,
    /// Always take the candidate with the largest flow (evaluation), whatever
    /// mode the episode announces.
    #[arg(long)]
    pub greedy: bool,
    /// Seed of the candidate and sampling RNG (default: the agent id).
    #[arg(long)]
    pub seed: Option<u64>,
    /// Weights file to start with (a policy published later replaces it).
    #[arg(long)]
    pub weights: Option<PathBuf>,
    /// Keep-last depth of the reliable topics (default from msgs/topics.toml).
    #[arg(long)]
    pub qos_depth: Option<usize>,
    /// Threads of one decision's forward pass. Default 1: several agents usually
    /// share a host, and one thread per agent avoids them fighting over cores.
    #[arg(long, default_value_t = 1)]
    pub threads: usize,
    /// Run the decision's 256-wide hidden layers in bf16 on AMX tiles (inputs rounded
    /// to bf16, f32 accumulation): about 2x faster at K = 1000 (BENCHMARKS.md), with a
    /// sampling distribution tested against f32's in macfn-flow. Falls back to f32, with
    /// a warning, on a CPU without AMX-BF16.
    #[arg(long, env = "MACFN_BF16")]
    pub bf16: bool,
}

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
    running: Option<Policy>,
    pending: Option<Policy>,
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
            running_version: self.running.as_ref().map_or(0, |p| p.meta().version),
            rejected: self.rejected.total,
        }
    }

    fn obs_dim(&self) -> usize {
        self.task.obs_dims[self.id]
    }

    fn check_policy(&self, p: &Policy) -> Result<(), String> {
        p.check_matches(&self.task.task, self.id, self.obs_dim(), self.task.action_dims[self.id]).map_err(|e| e.to_string())?;
        let (lo, hi) = self.task.action_box(self.id);
        let same = |a: &[f32], b: &[f64]| a.len() == b.len() && a.iter().zip(b).all(|(x, y)| (f64::from(*x) - y).abs() < 1e-6);
        if !same(&p.meta().action_low, lo) || !same(&p.meta().action_high, hi) {
            return Err(format!("policy action box {:?}..{:?} differs from the task's {lo:?}..{hi:?}", p.meta().action_low, p.meta().action_high));
        }
        Ok(())
    }

    /// Takes a policy file's bytes; returns true if it was accepted.
    /// Takes a policy from `source` if it fits this agent and is newer than the last one received
    /// (a policy given at start, `initial`, may be of any version: the untrained networks are
    /// version 0); false, counted and logged, otherwise.
    fn offer_policy(&mut self, bytes: &[u8], source: &str, initial: bool) -> bool {
        match Policy::from_bytes(bytes).map_err(|e| e.to_string()).and_then(|p| self.check_policy(&p).map(|()| p)) {
            Ok(mut p) => {
                p.set_engine(self.engine);
                let v = p.meta().version;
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
            info!(agent = self.id, version = p.meta().version, "policy swapped in at episode start");
            self.running = Some(p);
        }
        true
    }

    fn act(&mut self, obs: &[f32]) -> Result<Vec<f64>, String> {
        let mode = if self.force_greedy || self.mode == ActMode::Greedy { Mode::Greedy } else { Mode::Sample };
        let a = match &self.running {
            Some(p) => p.act_with(obs, self.k, mode, &mut self.rng, &mut self.scratch).map_err(|e| e.to_string())?,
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
pub fn run(args: AgentArgs, c: &Contract) -> Result<()> {
    let shutdown = Shutdown::install()?;
    let bf16 = args.bf16 && macfn_flow::par::bf16_available();
    if args.bf16 && !bf16 {
        warn!("bf16 decisions asked for, but this CPU has no AMX-BF16: decisions run in f32");
    }
    let engine = Engine { threads: args.threads.max(1), bf16 };
    info!(threads = args.threads, precision = if bf16 { "bf16 (AMX)" } else { "f32" }, "decision engine");
    let id = args.id;
    let mut ros = RosNode::new(c, &format!("macfn_agent_{id}"), args.qos_depth)?;
    let (obs_topic, act_topic, pol_topic, st_topic) = (c.observation(id), c.action(id), c.policy(id), c.status(id));
    let obs_sub = ros.subscription::<JointState>(Topic::Observation(id))?;
    let pol_sub = ros.subscription::<UInt8MultiArray>(Topic::Policy(id))?;
    let task_sub = ros.subscription::<StringMsg>(Topic::Task)?;
    let ep_sub = ros.subscription::<StringMsg>(Topic::Episode)?;
    let act_pub = ros.publisher::<JointState>(Topic::Action(id))?;
    let st_pub = ros.publisher::<StringMsg>(Topic::Status(id))?;

    crate::ros::block_on(async {
        info!(agent = id, topic = %c.topics.task, "waiting for the task metadata");
        let task = futures::select! {
            r = next_valid(&task_sub, &c.topics.task, |m: &StringMsg| Task::parse(&c.topics.task, &m.data)).fuse() => r?.0,
            _ = shutdown.wait().fuse() => return Ok(()),
        };
        if id >= task.n_agents {
            anyhow::bail!("agent id {id} does not exist in task {} with {} agents (ids 0..{})", task.task, task.n_agents, task.n_agents);
        }
        let mut agent = Agent {
            id,
            k: args.k,
            force_greedy: args.greedy,
            running: None,
            pending: None,
            received_version: 0,
            mode: ActMode::Sample,
            starts: HashMap::new(),
            rng: ChaCha8Rng::seed_from_u64(args.seed.unwrap_or(id as u64)),
            rejected: Rejections::default(),
            engine,
            scratch: ActScratch::default(),
            task,
        };
        if let Some(path) = &args.weights {
            let bytes = std::fs::read(path).with_context(|| format!("cannot read weights file {}", path.display()))?;
            if !agent.offer_policy(&bytes, &path.display().to_string(), true) {
                anyhow::bail!("weights file {} does not fit agent {id} of task {} (the log line above says why)", path.display(), agent.task.task);
            }
            agent.running = agent.pending.take();
        }
        if agent.running.is_none() {
            info!(agent = id, "no weights yet: acting uniformly at random over the action box");
        }
        info!(agent = id, task = %agent.task.task, obs_dim = agent.obs_dim(), k = agent.k, "agent ready on {obs_topic}");
        publish(&st_pub, &st_topic, StringMsg::new(payload::to_json(&agent.status())))?;

        // An episode's first observation waits (briefly) for its start event.
        let mut deferred: Option<(JointState, std::time::Instant)> = None;
        let mut obs_stream = Box::pin(obs_sub.async_stream());
        let mut pol_stream = Box::pin(pol_sub.async_stream());
        let mut ep_stream = Box::pin(ep_sub.async_stream());
        let mut tick = tokio::time::interval(Duration::from_millis(20));
        tick.set_missed_tick_behavior(tokio::time::MissedTickBehavior::Delay);
        let mut published_rejected = 0u64;
        loop {
            let mut status_changed = false;
            let mut to_serve: Option<JointState> = None;
            futures::select_biased! {
                _ = shutdown.wait().fuse() => break,
                r = ep_stream.select_next_some() => match r {
                    Ok((m, _)) => match payload::parse::<EpisodeEvent>(&c.topics.episode, "EpisodeEvent", &m.data) {
                        Ok(EpisodeEvent::Start { stamp, mode, .. }) => {
                            agent.starts.insert(stamp, mode);
                            if deferred.as_ref().is_some_and(|(o, _)| o.header.stamp == stamp) {
                                to_serve = deferred.take().map(|(o, _)| o);
                            }
                        }
                        Ok(_) => {}
                        Err(e) => agent.rejected.reject("episode-event", || e.to_string()),
                    },
                    Err(e) => warn!("reading {}: {e:?}", c.topics.episode),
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
                let stamp = obs.header.stamp;
                match agent.validate(&obs) {
                    Err((kind, why)) => agent.rejected.reject(kind, || why),
                    Ok(o) => {
                        if stamp.nanosec == 0 {
                            let before = agent.running.as_ref().map(|p| p.meta().version);
                            if !agent.begin_episode(stamp) {
                                deferred = Some((obs, std::time::Instant::now()));
                                continue;
                            }
                            status_changed |= agent.running.as_ref().map(|p| p.meta().version) != before;
                        }
                        match agent.act(&o) {
                            Ok(a) => {
                                let names = agent.task.action_labels.get(id).cloned().unwrap_or_default();
                                let msg = JointState::with_effort(stamp, &Contract::agent_frame(id), names, a);
                                publish(&act_pub, &act_topic, msg)?;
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
