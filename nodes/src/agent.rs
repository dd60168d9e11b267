//! `macfn agent --id <i>`: one agent's decentralised policy as its own ROS 2 node.
//!
//! It subscribes to `/agent_<i>/observation` (its local observation only), to
//! `/agent_<i>/policy` (its own network, latched), to `/macfn/task` (dimensions
//! and action box) and to `/macfn/episode` (episode boundaries and the acting
//! mode, nothing of any agent's state), and answers every valid observation on
//! `/agent_<i>/action` with the observation's stamp. The rules (episodes, the policy swap at
//! an episode's first observation, versions, validation) are `macfn_agent::Agent`'s; this file
//! is its ROS adapter. Without weights it acts uniformly at random over the box.

use std::{collections::BTreeMap, path::PathBuf, time::Duration};

use anyhow::{Context as _, Result};
use futures::{FutureExt, StreamExt};
use macfn_agent::{Agent, Settings};
use macfn_flow::par::Engine;
use macfn_msgs::{
    contract::{Contract, Topic},
    payload::{self, EpisodeEvent},
    rosargs::ParamValue,
    DiagnosticArray, DiagnosticStatus, JointState, StringMsg, Task, UInt8MultiArray,
};
use tracing::{info, warn};

use crate::{
    diagnostics::{self, kv, Latencies},
    ros::{next_valid, publish, Reliability, RosNode, RosSetup, Shutdown},
};

/// The default ROS node name of agent `id` (`-r __node:=` renames it).
pub fn node_name(id: usize) -> String {
    format!("macfn_agent_{id}")
}

/// One of the agent's ROS parameters: set by `--ros-args -p name:=value` or a params file,
/// overridden by the flag of the same name, its default otherwise. Declaring, resolving and
/// listing read [`PARAMS`], and each flag's `--help` is its entry's.
#[derive(Debug)]
pub struct Param {
    pub name: &'static str,
    pub kind: Kind,
    /// The flag's and the parameter's help, its default said.
    pub help: &'static str,
}

/// What a [`Param`] takes.
#[derive(Debug)]
pub enum Kind {
    /// An integer of at least `min`.
    Integer {
        min: i64,
    },
    Bool,
    /// A file name (empty: none).
    Path,
    /// One of these names.
    Choice(&'static [&'static str]),
}

const K: Param =
    Param { name: "k", kind: Kind::Integer { min: 1 }, help: "Uniform candidate actions evaluated per decision [default: 1000] (ROS parameter `k`)" };
const GREEDY: Param = Param {
    name: "greedy",
    kind: Kind::Bool,
    help: "Always take the candidate with the largest flow (evaluation), whatever mode the episode announces (ROS parameter `greedy`)",
};
const SEED: Param =
    Param { name: "seed", kind: Kind::Integer { min: 0 }, help: "Seed of the candidate and sampling RNG [default: the agent id] (ROS parameter `seed`)" };
const WEIGHTS: Param =
    Param { name: "weights", kind: Kind::Path, help: "Weights file to start with; a policy published later replaces it (ROS parameter `weights`)" };
const BF16: Param = Param {
    name: "bf16",
    kind: Kind::Bool,
    help: "Run the decision's 256-wide hidden layers in bf16 on AMX tiles (inputs rounded to bf16, f32 accumulation): about 2x faster at K = 1000 \
           (BENCHMARKS.md), with a sampling distribution tested against f32's; falls back to f32, with a warning, on a CPU without AMX-BF16 \
           (ROS parameter `bf16`)",
};
const THREADS: Param = Param {
    name: "threads",
    kind: Kind::Integer { min: 1 },
    help: "Threads of one decision's forward pass [default: 1]: several agents usually share a host, and one thread per agent avoids them \
           fighting over cores (ROS parameter `threads`)",
};
const OBS_RELIABILITY: Param = Param {
    name: "obs_reliability",
    kind: Kind::Choice(&["reliable", "best_effort"]),
    help: "Reliability of the observation subscription [default: reliable]; the standard \
           `qos_overrides.<observation topic>.subscription.reliability` wins over it (ROS parameter only)",
};

/// The ROS parameters the agent declares (besides the `qos_overrides` one of its observation topic).
pub const PARAMS: [&Param; 7] = [&K, &GREEDY, &SEED, &WEIGHTS, &BF16, &THREADS, &OBS_RELIABILITY];

/// Options of `macfn agent`. The settings of [`PARAMS`] can also come from
/// `--ros-args -p name:=value` or a params file; a flag given here wins over the parameter,
/// the parameter over the default.
#[derive(Debug, Clone, clap::Args)]
pub struct AgentArgs {
    /// Index of this agent (topics `/agent_<id>/...`), from 0.
    #[arg(long)]
    pub id: usize,
    #[arg(long, help = K.help)]
    pub k: Option<usize>,
    #[arg(long, help = GREEDY.help)]
    pub greedy: bool,
    #[arg(long, help = SEED.help)]
    pub seed: Option<u64>,
    #[arg(long, help = WEIGHTS.help)]
    pub weights: Option<PathBuf>,
    #[arg(long, help = THREADS.help)]
    pub threads: Option<usize>,
    #[arg(long, env = "MACFN_BF16", help = BF16.help)]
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

impl Param {
    /// The value of this parameter in `params` (`key` its name there), checked against its kind.
    fn get<'a>(&self, params: &'a BTreeMap<String, ParamValue>, key: &str) -> Result<Option<&'a ParamValue>> {
        let Some(v) = params.get(key) else { return Ok(None) };
        let fits = match (&self.kind, v) {
            (Kind::Integer { min }, ParamValue::Integer(i)) => i >= min,
            (Kind::Bool, ParamValue::Bool(_)) | (Kind::Path, ParamValue::String(_)) => true,
            (Kind::Choice(names), ParamValue::String(s)) => names.contains(&s.as_str()),
            _ => false,
        };
        if !fits {
            let want = match &self.kind {
                Kind::Integer { min } => format!("an integer >= {min}"),
                Kind::Bool => "a bool".to_owned(),
                Kind::Path => "a file name".to_owned(),
                Kind::Choice(names) => format!("one of {}", names.join(", ")),
            };
            anyhow::bail!("parameter {key}: {v} is not {want}");
        }
        Ok(Some(v))
    }

    fn integer(&self, params: &BTreeMap<String, ParamValue>) -> Result<Option<i64>> {
        Ok(match self.get(params, self.name)? {
            Some(ParamValue::Integer(i)) => Some(*i),
            _ => None,
        })
    }

    fn boolean(&self, params: &BTreeMap<String, ParamValue>) -> Result<bool> {
        Ok(matches!(self.get(params, self.name)?, Some(ParamValue::Bool(true))))
    }
}

impl AgentSettings {
    /// Flags win over parameters (`params`, from -p and params files), parameters over the
    /// defaults. The observation's reliability: `qos_overrides.<obs topic>.subscription.reliability`,
    /// else `obs_reliability`, else reliable. Returns the settings and the parameters it did not know.
    pub fn resolve(args: &AgentArgs, params: &BTreeMap<String, ParamValue>, obs_topic: &str) -> Result<(Self, Vec<String>)> {
        let weights = match WEIGHTS.get(params, WEIGHTS.name)? {
            Some(ParamValue::String(s)) if !s.is_empty() => Some(PathBuf::from(s)),
            _ => None,
        };
        let qos_prefix = format!("qos_overrides.{obs_topic}.subscription.");
        let reliability_key = format!("{qos_prefix}reliability");
        let reliability = match OBS_RELIABILITY.get(params, &reliability_key)? {
            Some(v) => Some(v),
            None => OBS_RELIABILITY.get(params, OBS_RELIABILITY.name)?,
        };
        let obs_reliability = match reliability {
            Some(ParamValue::String(s)) if s == "best_effort" => Reliability::BestEffort,
            _ => Reliability::Reliable,
        };
        let mut unknown = Vec::new();
        for name in params.keys() {
            if name.starts_with(&qos_prefix) && *name != reliability_key {
                anyhow::bail!("parameter {name}: only the reliability of {obs_topic}'s subscription can be overridden");
            }
            if !PARAMS.iter().any(|p| p.name == name) && *name != reliability_key && name != "use_sim_time" {
                unknown.push(name.clone());
            }
        }
        let s = AgentSettings {
            k: args.k.or(K.integer(params)?.map(|v| v as usize)).unwrap_or(1000),
            greedy: args.greedy || GREEDY.boolean(params)?,
            seed: args.seed.or(SEED.integer(params)?.map(|v| v as u64)).unwrap_or(args.id as u64),
            weights: args.weights.clone().or(weights),
            bf16: args.bf16 || BF16.boolean(params)?,
            threads: args.threads.or(THREADS.integer(params)?.map(|v| v as usize)).unwrap_or(1),
            obs_reliability,
        };
        if s.k == 0 || s.threads == 0 {
            anyhow::bail!("--k and --threads must be at least 1");
        }
        Ok((s, unknown))
    }

    /// The value in effect of parameter `p`.
    fn value(&self, p: &Param) -> ParamValue {
        match p.name {
            "k" => ParamValue::Integer(self.k as i64),
            "greedy" => ParamValue::Bool(self.greedy),
            "seed" => ParamValue::Integer(self.seed as i64),
            "weights" => ParamValue::String(self.weights.as_ref().map(|p| p.display().to_string()).unwrap_or_default()),
            "bf16" => ParamValue::Bool(self.bf16),
            "threads" => ParamValue::Integer(self.threads as i64),
            _ => ParamValue::String(
                match self.obs_reliability {
                    Reliability::Reliable => "reliable",
                    Reliability::BestEffort => "best_effort",
                }
                .to_owned(),
            ),
        }
    }

    /// The parameters the node declares, with the values in effect (`use_sim_time` passed on).
    pub fn declared(&self, obs_topic: &str, params: &BTreeMap<String, ParamValue>) -> Vec<(String, ParamValue)> {
        let mut v: Vec<(String, ParamValue)> = PARAMS.iter().map(|p| (p.name.to_owned(), self.value(p))).collect();
        v.push((format!("qos_overrides.{obs_topic}.subscription.reliability"), self.value(&OBS_RELIABILITY)));
        if let Some(b @ ParamValue::Bool(_)) = params.get("use_sim_time") {
            v.push(("use_sim_time".to_owned(), b.clone()));
        }
        v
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
        let known: Vec<&str> = PARAMS.iter().map(|p| p.name).collect();
        warn!(agent = id, ?unknown, "ROS parameters this node does not declare are ignored (it knows {known:?})");
    }
    let bf16 = settings.bf16 && macfn_flow::par::bf16_available();
    if settings.bf16 && !bf16 {
        warn!("bf16 decisions asked for, but this CPU has no AMX-BF16: decisions run in f32");
    }
    let engine = Engine { threads: settings.threads, bf16 };
    info!(threads = settings.threads, precision = if bf16 { "bf16 (AMX)" } else { "f32" }, "decision engine");
    let obs_name = setup.args.remap_topic(&setup.identity, &contract_obs);
    let mut ros = RosNode::create(setup, c, settings.declared(&obs_name, &params))?;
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
        let decide = Settings { k: settings.k, greedy: settings.greedy, seed: settings.seed, engine, step_ns: c.time.step_ns };
        let mut agent = Agent::new(id, task, decide)?;
        match &settings.weights {
            Some(path) => {
                let bytes = std::fs::read(path).with_context(|| format!("cannot read weights file {}", path.display()))?;
                agent.run_policy(&bytes, &path.display().to_string()).with_context(|| format!("weights file {} does not fit agent {id}", path.display()))?;
            }
            None => info!(agent = id, "no weights yet: acting uniformly at random over the action box"),
        }
        let obs_dim = agent.task().obs_dims[id];
        info!(agent = id, task = %agent.task().task, obs_dim, k = settings.k, reliability = ?settings.obs_reliability, "agent ready on {obs_topic}");

        let mut obs_stream = Box::pin(obs_sub.async_stream());
        let mut pol_stream = Box::pin(pol_sub.async_stream());
        let mut ep_stream = Box::pin(ep_sub.async_stream());
        // Time for an episode's first observation that waits for its start event.
        let mut tick = tokio::time::interval(Duration::from_millis(20));
        tick.set_missed_tick_behavior(tokio::time::MissedTickBehavior::Delay);
        let mut latencies = Latencies::default();
        let mut diag_tick = tokio::time::interval(diagnostics::PERIOD);
        diag_tick.set_missed_tick_behavior(tokio::time::MissedTickBehavior::Delay);
        let mut diag_rejected = 0u64;
        loop {
            // Rejections show in the status too (at most once per input, so a flood of bad
            // input costs one small message each; the log line is rate-limited).
            if let Some(status) = agent.status_update() {
                publish(&st_pub, &st_topic, StringMsg::new(payload::to_json(&status)))?;
            }
            let started = std::time::Instant::now();
            let action = futures::select_biased! {
                _ = shutdown.wait().fuse() => break,
                _ = diag_tick.tick().fuse() => {
                    let total = agent.rejections().total();
                    let msg = agent_diagnostics(&agent, &latencies, &fqn, &setup.identity.name, total - diag_rejected);
                    diag_rejected = total;
                    publish(&diag_pub, &diag_topic, msg)?;
                    None
                },
                r = ep_stream.select_next_some() => match r {
                    Ok((m, _)) => match payload::parse::<EpisodeEvent>(&ep_topic, "EpisodeEvent", &m.data) {
                        Ok(event) => agent.episode_event(event, started),
                        Err(e) => {
                            agent.reject("episode-event", || e.to_string());
                            None
                        }
                    },
                    Err(e) => {
                        agent.reject("episode-cdr", || format!("{ep_topic}: {e:?}"));
                        None
                    }
                },
                r = pol_stream.select_next_some() => {
                    match r {
                        Ok((m, _)) => {
                            agent.offer_policy(&m.data, &pol_topic);
                        }
                        Err(e) => agent.reject("policy-cdr", || format!("{pol_topic}: {e:?}")),
                    }
                    None
                },
                r = obs_stream.select_next_some() => match r {
                    Ok((m, _)) => agent.observation(m, started),
                    Err(e) => {
                        agent.reject("observation-cdr", || format!("{obs_topic}: {e:?}"));
                        None
                    }
                },
                _ = tick.tick().fuse() => agent.tick(std::time::Instant::now()),
            };
            if let Some(msg) = action {
                publish(&act_pub, &act_topic, msg)?;
                latencies.record(started.elapsed());
            }
        }
        info!(agent = id, rejected = agent.rejections().total(), "agent stopping");
        Ok(())
    })?
}

/// The agent's `/diagnostics` status: policy versions, decisions, latency percentiles over
/// the last 1000 decisions, rejected inputs by reason. WARN while inputs are being rejected
/// (`new_rejections` since the last report).
fn agent_diagnostics(agent: &Agent, lat: &Latencies, fqn: &str, node: &str, new_rejections: u64) -> DiagnosticArray {
    let st = agent.status();
    let k = agent.settings().k;
    let (level, message) = if new_rejections > 0 {
        (DiagnosticStatus::WARN, format!("{new_rejections} inputs rejected in the last period"))
    } else if st.running_version == 0 {
        (DiagnosticStatus::OK, "acting uniformly at random (no policy yet)".to_owned())
    } else {
        (DiagnosticStatus::OK, format!("running policy version {}", st.running_version))
    };
    let mut values = vec![
        kv("agent", agent.id()),
        kv("task", &agent.task().task),
        kv("policy_version", st.running_version),
        kv("received_version", st.received_version),
        kv("k", k),
        kv("decisions", lat.total()),
        kv("latency_p50_ms", diagnostics::ms(lat.quantile_ms(0.5))),
        kv("latency_p90_ms", diagnostics::ms(lat.quantile_ms(0.9))),
        kv("latency_p99_ms", diagnostics::ms(lat.quantile_ms(0.99))),
        kv("rejected", st.rejected),
        kv("pending_starts", agent.pending_starts()),
    ];
    values.extend(agent.rejections().by_kind().into_iter().map(|(k, n)| kv(format!("rejected.{k}"), n)));
    diagnostics::array(vec![diagnostics::status(level, format!("{node}: agent {}", agent.id()), message, fqn, values)])
}

#[cfg(test)]
mod tests {
    use super::*;

    fn args() -> AgentArgs {
        AgentArgs { id: 3, k: None, greedy: false, seed: None, weights: None, threads: None, bf16: false }
    }

    fn params(kv: &[(&str, ParamValue)]) -> BTreeMap<String, ParamValue> {
        kv.iter().map(|(k, v)| (k.to_string(), v.clone())).collect()
    }

    const OBS: &str = "/agent_3/observation";

    #[test]
    fn every_parameter_of_the_table_is_declared_with_its_default() {
        let (s, unknown) = AgentSettings::resolve(&args(), &BTreeMap::new(), OBS).unwrap();
        assert!(unknown.is_empty());
        assert_eq!((s.k, s.greedy, s.seed, s.threads, s.obs_reliability), (1000, false, 3, 1, Reliability::Reliable));
        let declared = s.declared(OBS, &BTreeMap::new());
        for p in PARAMS {
            let (_, v) = declared.iter().find(|(n, _)| n == p.name).unwrap_or_else(|| panic!("{} not declared", p.name));
            assert!(p.get(&params(&[(p.name, v.clone())]), p.name).is_ok(), "{}: the declared value {v} fits its kind", p.name);
        }
        assert_eq!(declared.len(), PARAMS.len() + 1, "the table and the observation's qos override");
    }

    #[test]
    fn flags_win_over_parameters_and_wrong_values_are_refused_by_name() {
        let p =
            params(&[("k", ParamValue::Integer(50)), ("seed", ParamValue::Integer(9)), ("greedy", ParamValue::Bool(true)), ("colour", ParamValue::Bool(true))]);
        let (s, unknown) = AgentSettings::resolve(&AgentArgs { k: Some(7), ..args() }, &p, OBS).unwrap();
        assert_eq!((s.k, s.seed, s.greedy), (7, 9, true));
        assert_eq!(unknown, ["colour"]);
        let e = AgentSettings::resolve(&args(), &params(&[("k", ParamValue::Integer(0))]), OBS).unwrap_err().to_string();
        assert_eq!(e, "parameter k: 0 (integer) is not an integer >= 1");
        let e = AgentSettings::resolve(&args(), &params(&[("obs_reliability", ParamValue::String("sometimes".into()))]), OBS).unwrap_err().to_string();
        assert!(e.contains("one of reliable, best_effort"), "{e}");
        let qos = format!("qos_overrides.{OBS}.subscription.reliability");
        let p = params(&[(qos.as_str(), ParamValue::String("best_effort".into())), ("obs_reliability", ParamValue::String("reliable".into()))]);
        assert_eq!(AgentSettings::resolve(&args(), &p, OBS).unwrap().0.obs_reliability, Reliability::BestEffort, "the standard override wins");
    }
}
