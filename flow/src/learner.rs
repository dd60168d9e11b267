//! The centralised learner of Algorithm 1: per agent a flow network F_i (Adam on the
//! flow-matching loss, [`crate::loss`]) and an inverse network G_i (Adam on the MSE,
//! [`crate::inverse`]), one seeded RNG for the loss's uniform samples; checkpoints hold
//! every parameter, every Adam moment and the RNG position, so training resumes exactly.

use std::collections::HashMap;

use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;

use crate::adam::{Adam, AdamConfig};
use crate::batch::EpisodeData;
use crate::error::{check_len, Error, Result};
use crate::flow_net::{FlowNet, DEFAULT_HIDDEN};
use crate::inverse::{InverseNet, DEFAULT_INVERSE_HIDDEN, DEFAULT_INVERSE_LR};
use crate::loss::{flow_matching_loss, trajectory_balance_loss, AgentSpec, LossConfig, LossStats, LossWorkspace, Objective, PhaseTimes};
use crate::policy::Policy;
use crate::sample::check_box;
use crate::tensors::{self, f32_bytes, json, meta_field, mlp_tensors, read_f32, read_mlp};

/// "format" metadata value of a learner checkpoint.
pub const CHECKPOINT_FORMAT: &str = "macfn-checkpoint";
/// Checkpoint format version.
pub const CHECKPOINT_VERSION: u32 = 1;

/// Everything that defines a learner.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(deny_unknown_fields)]
pub struct LearnerConfig {
    /// Task name (copied into policies).
    pub task: String,
    /// One entry per agent.
    pub agents: Vec<AgentSpec>,
    /// Flow MLP hidden widths (paper: [256, 256]).
    pub hidden: Vec<usize>,
    /// Inverse MLP hidden widths (reference: [256, 256, 256]).
    pub inverse_hidden: Vec<usize>,
    /// Flow optimiser (paper: lr 3e-4).
    pub flow_adam: AdamConfig,
    /// Inverse optimiser (reference: lr 3e-5).
    pub inverse_adam: AdamConfig,
    /// Loss options.
    pub loss: LossConfig,
    /// Seed of initialisation and sampling.
    pub seed: u64,
}

impl LearnerConfig {
    /// Reference settings for these agents.
    pub fn new(task: &str, agents: Vec<AgentSpec>, seed: u64) -> Self {
        Self {
            task: task.into(),
            agents,
            hidden: DEFAULT_HIDDEN.to_vec(),
            inverse_hidden: DEFAULT_INVERSE_HIDDEN.to_vec(),
            flow_adam: AdamConfig::with_lr(3e-4),
            inverse_adam: AdamConfig::with_lr(DEFAULT_INVERSE_LR),
            loss: LossConfig::default(),
            seed,
        }
    }

    fn validate(&self) -> Result<()> {
        if self.agents.is_empty() {
            return Err(Error::Config("no agents".into()));
        }
        for (i, a) in self.agents.iter().enumerate() {
            check_len(&format!("agent {i} action_low (act_dim)"), a.act_dim, a.action_low.len())?;
            check_box(&a.action_low, &a.action_high)?;
            if a.obs_dim == 0 || a.act_dim == 0 {
                return Err(Error::Config(format!("agent {i}: obs_dim {} and act_dim {} must be >= 1", a.obs_dim, a.act_dim)));
            }
        }
        if self.hidden.contains(&0) || self.inverse_hidden.contains(&0) {
            return Err(Error::Config(format!("zero-width hidden layer in {:?} / {:?}", self.hidden, self.inverse_hidden)));
        }
        self.loss.validate(self.agents.len())
    }
}

/// Per-agent flow and inverse networks with their optimisers.
#[derive(Debug)]
pub struct Learner {
    config: LearnerConfig,
    flows: Vec<FlowNet>,
    flow_adam: Vec<Adam>,
    inverses: Vec<InverseNet>,
    rng: ChaCha8Rng,
    version: u64,
    grads: Vec<Vec<f32>>,
    ws: LossWorkspace,
    adam_time: f64,
}

impl Learner {
    /// Fresh networks from `config.seed`.
    pub fn new(config: LearnerConfig) -> Result<Self> {
        config.validate()?;
        let mut rng = ChaCha8Rng::seed_from_u64(config.seed);
        let mut flows = Vec::new();
        let mut inverses = Vec::new();
        for a in &config.agents {
            flows.push(FlowNet::new(a.obs_dim, a.act_dim, &config.hidden, &mut rng));
            inverses.push(InverseNet::new(a.obs_dim, a.act_dim, &config.inverse_hidden, config.inverse_adam.clone(), &mut rng));
        }
        let flow_adam = flows.iter().map(|f| Adam::new(config.flow_adam.clone(), f.mlp.params().len())).collect();
        let grads = flows.iter().map(|f| vec![0.0; f.mlp.params().len()]).collect();
        Ok(Self { config, flows, flow_adam, inverses, rng, version: 0, grads, ws: LossWorkspace::default(), adam_time: 0.0 })
    }

    /// The configuration.
    /// Threads of the loss from now on (the results do not depend on them).
    pub fn set_threads(&mut self, threads: usize) {
        self.config.loss.threads = threads.max(1);
    }

    pub fn config(&self) -> &LearnerConfig {
        &self.config
    }
    /// Flow updates so far.
    pub fn version(&self) -> u64 {
        self.version
    }
    /// Agent `i`'s flow network.
    pub fn flow(&self, i: usize) -> Option<&FlowNet> {
        self.flows.get(i)
    }
    /// Agent `i`'s inverse network.
    pub fn inverse(&self, i: usize) -> Option<&InverseNet> {
        self.inverses.get(i)
    }

    /// One Adam step of every G_i on all transitions of `episodes`; mean MSE over agents.
    pub fn train_inverse(&mut self, episodes: &[EpisodeData]) -> Result<f32> {
        let dims: Vec<(usize, usize)> = self.config.agents.iter().map(|a| (a.obs_dim, a.act_dim)).collect();
        for (e, ep) in episodes.iter().enumerate() {
            ep.validate(&dims, e)?;
        }
        let mut total = 0.0;
        for (i, g) in self.inverses.iter_mut().enumerate() {
            let (mut o_next, mut a, mut o) = (Vec::new(), Vec::new(), Vec::new());
            for ep in episodes {
                for t in 0..ep.len() {
                    o_next.extend_from_slice(&ep.obs[i][t + 1]);
                    a.extend_from_slice(&ep.actions[i][t]);
                    o.extend_from_slice(&ep.obs[i][t]);
                }
            }
            if !o.is_empty() {
                total += g.train_step(&o_next, &a, &o)?;
            }
        }
        Ok(total / self.inverses.len() as f32)
    }

    /// One Adam step of every F_i on the flow-matching loss of `episodes`.
    pub fn train_flows(&mut self, episodes: &[EpisodeData]) -> Result<LossStats> {
        self.grads.iter_mut().for_each(|g| g.iter_mut().for_each(|x| *x = 0.0));
        let (agents, loss) = (&self.config.agents, &self.config.loss);
        let stats = match loss.objective {
            Objective::FlowMatching => {
                flow_matching_loss(agents, &self.flows, self.inverses.as_mut_slice(), episodes, loss, &mut self.rng, &mut self.ws, &mut self.grads)?
            }
            Objective::TrajectoryBalance => trajectory_balance_loss(agents, &self.flows, episodes, loss, &mut self.rng, &mut self.ws, &mut self.grads)?,
        };
        let t = std::time::Instant::now();
        for ((f, a), g) in self.flows.iter_mut().zip(&mut self.flow_adam).zip(&mut self.grads) {
            a.step(f.mlp.params_mut(), g);
        }
        self.adam_time = t.elapsed().as_secs_f64();
        self.version += 1;
        Ok(stats)
    }

    /// Phase times of the last [`Learner::train_flows`]: the loss's phases and the Adam
    /// step (seconds).
    pub fn last_times(&self) -> (PhaseTimes, f64) {
        (self.ws.times, self.adam_time)
    }

    /// The deployable policy of `agent`.
    pub fn policy(&self, agent: usize) -> Result<Policy> {
        let (spec, net) = match (self.config.agents.get(agent), self.flows.get(agent)) {
            (Some(s), Some(n)) => (s, n),
            _ => return Err(Error::Config(format!("agent {agent} out of range (have {})", self.flows.len()))),
        };
        Policy::for_agent(&self.config.task, agent, spec, net.clone(), self.version)
    }

    /// Checkpoint: safetensors with `flow{i}.*`, `inverse{i}.*` parameters and their
    /// `.adam_m` / `.adam_v` moments; metadata holds the config, version, Adam steps and
    /// the RNG (seed, stream, word position).
    pub fn to_bytes(&self) -> Vec<u8> {
        let mut tensors = Vec::new();
        let mut meta = HashMap::new();
        meta.insert("format".to_string(), CHECKPOINT_FORMAT.to_string());
        meta.insert("format_version".to_string(), CHECKPOINT_VERSION.to_string());
        meta.insert("config".to_string(), json(&self.config));
        meta.insert("version".to_string(), json(&self.version));
        meta.insert("rng_seed".to_string(), json(&self.rng.get_seed()));
        meta.insert("rng_stream".to_string(), json(&self.rng.get_stream()));
        meta.insert("rng_word_pos".to_string(), json(&self.rng.get_word_pos().to_string()));
        let mut steps = Vec::new();
        for i in 0..self.flows.len() {
            for (prefix, mlp, adam) in
                [(format!("flow{i}."), &self.flows[i].mlp, &self.flow_adam[i]), (format!("inverse{i}."), &self.inverses[i].mlp, &self.inverses[i].adam)]
            {
                tensors.extend(mlp_tensors(mlp, &prefix));
                tensors.push((format!("{prefix}adam_m"), vec![adam.m.len()], f32_bytes(&adam.m)));
                tensors.push((format!("{prefix}adam_v"), vec![adam.v.len()], f32_bytes(&adam.v)));
                steps.push(adam.t);
            }
        }
        meta.insert("adam_steps".to_string(), json(&steps));
        tensors::write_tensors(&tensors, meta)
    }

    /// Restore a checkpoint written by [`Learner::to_bytes`].
    pub fn from_bytes(bytes: &[u8]) -> Result<Self> {
        let (st, meta) = tensors::read_file(bytes)?;
        tensors::check_format(&meta, CHECKPOINT_FORMAT, CHECKPOINT_VERSION)?;
        let config: LearnerConfig = meta_field(&meta, "config")?;
        let mut l = Learner::new(config)?;
        l.version = meta_field(&meta, "version")?;
        let steps: Vec<u64> = meta_field(&meta, "adam_steps")?;
        check_len("metadata adam_steps (2 per agent)", 2 * l.flows.len(), steps.len())?;
        for i in 0..l.flows.len() {
            let sizes = l.flows[i].mlp.sizes().to_vec();
            l.flows[i].mlp = read_mlp(&st, &format!("flow{i}."), &sizes, "from config")?;
            let sizes = l.inverses[i].mlp.sizes().to_vec();
            l.inverses[i].mlp = read_mlp(&st, &format!("inverse{i}."), &sizes, "from config")?;
            for (prefix, adam, t) in
                [(format!("flow{i}."), &mut l.flow_adam[i], steps[2 * i]), (format!("inverse{i}."), &mut l.inverses[i].adam, steps[2 * i + 1])]
            {
                let n = adam.m.len();
                adam.m = read_f32(&st, &format!("{prefix}adam_m"), &[n], "one per parameter")?;
                adam.v = read_f32(&st, &format!("{prefix}adam_v"), &[n], "one per parameter")?;
                adam.t = t;
            }
        }
        let seed: [u8; 32] = meta_field(&meta, "rng_seed")?;
        let stream: u64 = meta_field(&meta, "rng_stream")?;
        let pos: String = meta_field(&meta, "rng_word_pos")?;
        let pos: u128 = pos.parse().map_err(|_| Error::Meta { field: "rng_word_pos".into(), value: pos.clone(), reason: "not an integer".into() })?;
        l.rng = ChaCha8Rng::from_seed(seed);
        l.rng.set_stream(stream);
        l.rng.set_word_pos(pos);
        Ok(l)
    }
}

#[cfg(test)]
mod tests;
