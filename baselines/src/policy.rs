//! What an agent node runs: [`AgentPolicy`] = a flow policy (MACFN), a deterministic actor
//! (IDDPG, MADDPG, FACMAC) or a utility acted on by CEM (COVDN, COMIX), each on the agent's own
//! observation only. `act(obs, k, mode, rng)` has the flow policy's signature: `Mode::Sample`
//! is collection (flow sampling; for the baselines, Gaussian noise on the action, clipped to
//! the box, or uniform actions before `start_steps`), `Mode::Greedy` the test return (the
//! largest flow; the noise-free action). The file format is in [`crate::weights`].

use macfn_flow::{Mode, Policy};
use rand::Rng;
use serde::{Deserialize, Serialize};

use crate::cem::{cem_actions, normal, CemScratch};
use crate::config::{CemConfig, Method};
use crate::error::{check_finite, check_len, Error, Result};
use crate::nets::{Actor, ActorCache, QNet};

/// The "kind" metadata value of a deterministic-actor file.
pub const KIND_ACTOR: &str = "ddpg-actor";
/// The "kind" metadata value of a CEM-utility file.
pub const KIND_UTILITY: &str = "cem-utility";
/// The "kind" a flow file has (flow files written before kinds existed have none).
pub const KIND_FLOW: &str = "flow";

/// How a baseline policy explores in `Mode::Sample`.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Explore {
    /// a + std * (high - low) / 2 * N(0, 1) per dimension, clipped to the box.
    Gaussian {
        /// Standard deviation in units of the box's half-width.
        std: f32,
    },
    /// Uniform random actions (the first `start_steps` environment steps).
    Uniform,
}

/// Everything about a baseline policy besides its weights (the file's `__metadata__`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct BaselineMeta {
    /// Task name.
    pub task: String,
    /// Agent index.
    pub agent: usize,
    /// Observation width.
    pub obs_dim: usize,
    /// Action width.
    pub act_dim: usize,
    /// Lower corner of the action box.
    pub action_low: Vec<f32>,
    /// Upper corner of the action box.
    pub action_high: Vec<f32>,
    /// Hidden widths of the MLP.
    pub hidden: Vec<usize>,
    /// Training version (updates behind it).
    pub version: u64,
    /// The method that trained it.
    pub method: Method,
    /// Exploration in `Mode::Sample`.
    pub explore: Explore,
    /// Divisor of each observation dimension before the network (empty = none).
    pub obs_scale: Vec<f32>,
}

/// A deterministic actor mu_i(o_i).
#[derive(Debug, Clone, PartialEq)]
pub struct ActorPolicy {
    /// Metadata.
    pub meta: BaselineMeta,
    /// The network.
    pub actor: Actor,
}

/// A utility Q_i(o_i, a_i) maximised by CEM.
#[derive(Debug, Clone, PartialEq)]
pub struct UtilityPolicy {
    /// Metadata.
    pub meta: BaselineMeta,
    /// The network.
    pub q: QNet,
    /// CEM settings.
    pub cem: CemConfig,
}

/// One agent's policy, of any kind.
#[derive(Debug, Clone)]
pub enum AgentPolicy {
    /// MACFN flow policy.
    Flow(Policy),
    /// Deterministic actor.
    Actor(ActorPolicy),
    /// CEM over a utility.
    Utility(UtilityPolicy),
}

/// Noise (or a uniform draw) on `a` in place, clipped to the box.
pub(crate) fn explore(a: &mut [f32], low: &[f32], high: &[f32], how: Explore, rng: &mut impl Rng) {
    for (k, v) in a.iter_mut().enumerate() {
        let (l, h) = (low[k], high[k]);
        *v = match how {
            Explore::Gaussian { std } => (*v + std * 0.5 * (h - l) * normal(rng)).clamp(l, h),
            Explore::Uniform => rng.gen_range(l..=h),
        };
    }
}

impl BaselineMeta {
    /// The network's input: `obs` checked, then divided by `obs_scale`.
    fn input(&self, obs: &[f32]) -> Result<Vec<f32>> {
        check_len("observation (obs_dim)", self.obs_dim, obs.len())?;
        check_finite("observation", obs)?;
        Ok(if self.obs_scale.is_empty() { obs.to_vec() } else { obs.iter().zip(&self.obs_scale).map(|(x, d)| x / d).collect() })
    }
}

impl ActorPolicy {
    /// The action for `obs`; with `explore` the metadata's exploration is applied.
    pub fn act(&self, obs: &[f32], explore_now: bool, rng: &mut impl Rng) -> Result<Vec<f32>> {
        let x = self.meta.input(obs)?;
        let mut a = self.actor.forward(&x, &mut ActorCache::default()).to_vec();
        if explore_now {
            explore(&mut a, &self.meta.action_low, &self.meta.action_high, self.meta.explore, rng);
        }
        Ok(a)
    }
}

impl UtilityPolicy {
    /// The CEM action for `obs`; with `explore` the metadata's exploration is applied.
    pub fn act(&self, obs: &[f32], explore_now: bool, rng: &mut impl Rng) -> Result<Vec<f32>> {
        let x = self.meta.input(obs)?;
        let m = &self.meta;
        let mut a = cem_actions(&self.q, &x, &m.action_low, &m.action_high, &self.cem, 1, rng, &mut CemScratch::default());
        if explore_now {
            explore(&mut a, &m.action_low, &m.action_high, m.explore, rng);
        }
        Ok(a)
    }
}

impl AgentPolicy {
    /// "flow", [`KIND_ACTOR`] or [`KIND_UTILITY`].
    pub fn kind(&self) -> &'static str {
        match self {
            AgentPolicy::Flow(_) => KIND_FLOW,
            AgentPolicy::Actor(_) => KIND_ACTOR,
            AgentPolicy::Utility(_) => KIND_UTILITY,
        }
    }
    /// The method: None for a flow policy.
    pub fn method(&self) -> Option<Method> {
        self.baseline_meta().map(|m| m.method)
    }
    fn baseline_meta(&self) -> Option<&BaselineMeta> {
        match self {
            AgentPolicy::Flow(_) => None,
            AgentPolicy::Actor(p) => Some(&p.meta),
            AgentPolicy::Utility(p) => Some(&p.meta),
        }
    }
    /// Task name.
    pub fn task(&self) -> &str {
        match (self, self.baseline_meta()) {
            (AgentPolicy::Flow(p), _) => &p.meta().task,
            (_, Some(m)) => &m.task,
            _ => "",
        }
    }
    /// Agent index.
    pub fn agent(&self) -> usize {
        match self {
            AgentPolicy::Flow(p) => p.meta().agent,
            AgentPolicy::Actor(p) => p.meta.agent,
            AgentPolicy::Utility(p) => p.meta.agent,
        }
    }
    /// Training version.
    pub fn version(&self) -> u64 {
        match self {
            AgentPolicy::Flow(p) => p.meta().version,
            AgentPolicy::Actor(p) => p.meta.version,
            AgentPolicy::Utility(p) => p.meta.version,
        }
    }
    /// Observation and action widths.
    pub fn dims(&self) -> (usize, usize) {
        match self {
            AgentPolicy::Flow(p) => (p.meta().obs_dim, p.meta().act_dim),
            AgentPolicy::Actor(p) => (p.meta.obs_dim, p.meta.act_dim),
            AgentPolicy::Utility(p) => (p.meta.obs_dim, p.meta.act_dim),
        }
    }
    /// The action box (low, high).
    pub fn action_box(&self) -> (&[f32], &[f32]) {
        match self {
            AgentPolicy::Flow(p) => (&p.meta().action_low, &p.meta().action_high),
            AgentPolicy::Actor(p) => (&p.meta.action_low, &p.meta.action_high),
            AgentPolicy::Utility(p) => (&p.meta.action_low, &p.meta.action_high),
        }
    }

    /// Error naming the first field where this policy and the node disagree.
    pub fn check_matches(&self, task: &str, agent: usize, obs_dim: usize, act_dim: usize) -> Result<()> {
        if let AgentPolicy::Flow(p) = self {
            return Ok(p.check_matches(task, agent, obs_dim, act_dim)?);
        }
        let mismatch = |field, policy: String, node: String| Err(Error::Flow(macfn_flow::Error::PolicyMismatch { field, policy, node }));
        let (od, ad) = self.dims();
        if self.task() != task {
            return mismatch("task", format!("{:?}", self.task()), format!("{task:?}"));
        }
        if self.agent() != agent {
            return mismatch("agent", self.agent().to_string(), agent.to_string());
        }
        if od != obs_dim {
            return mismatch("obs_dim", od.to_string(), obs_dim.to_string());
        }
        if ad != act_dim {
            return mismatch("act_dim", ad.to_string(), act_dim.to_string());
        }
        Ok(())
    }

    /// One decision on `obs`: flow policies sample among `k` candidates (`mode` as theirs);
    /// baselines ignore `k` and explore in `Mode::Sample`, act noise-free in `Mode::Greedy`.
    pub fn act(&self, obs: &[f32], k: usize, mode: Mode, rng: &mut impl Rng) -> Result<Vec<f32>> {
        let explore_now = mode == Mode::Sample;
        match self {
            AgentPolicy::Flow(p) => Ok(p.act(obs, k, mode, rng)?),
            AgentPolicy::Actor(p) => p.act(obs, explore_now, rng),
            AgentPolicy::Utility(p) => p.act(obs, explore_now, rng),
        }
    }
}
