//! The centralised learner of the five baselines, off-policy from a replay of transitions
//! (reference: oxwhirl/facmac `learners/facmac_learner.py`, `maddpg_learner.py`, `cq_learner.py`).
//! One update on a batch of b transitions, with targets (') updated softly afterwards:
//!
//! - critic / utility TD step, y = r + gamma (1 - done) Q'_next:
//!   - IDDPG: per agent, Q'_next,i = Q'_i(o'_i, mu'_i(o'_i)); L = mean_{b,i} (Q_i(o_i, a_i) - y_i)^2.
//!   - MADDPG: Q'_next = Q'(s', mu'_1(o'_1), ..); L = mean_b (Q(s, a) - y)^2.
//!   - FACMAC: Q'_next = Mix'(Q'_i(o'_i, mu'_i(o'_i)); s'); L = mean_b (Mix(Q_i(o_i, a_i); s) - y)^2.
//!   - COVDN / COMIX: Q'_next = Mix'(Q'_i(o'_i, CEM_{Q'_i}(o'_i)); s') with VDN or QMIX.
//! - actor step (with the critic just updated), reg = actor_reg * mean(tanh(z)^2)
//!   + actor_reg_pre_tanh * mean(z^2):
//!   - IDDPG: L = -mean_{b,i} Q_i(o_i, mu_i(o_i)) + reg.
//!   - MADDPG: L = -mean_{b,i} Q(s, a_1, .., mu_i(o_i), .., a_N) + reg (the others' replayed actions).
//!   - FACMAC: L = -mean_b Mix(Q_i(o_i, mu_i(o_i)); s) + reg: every agent's current action at
//!     once, the gradient through the mixer (the centralised policy gradient).
//!
//! Each optimiser (actors together; critics + mixer together) clips its global gradient norm.
//! Networks are per agent (no parameter sharing), except that IDDPG and FACMAC may share one
//! critic Q over every agent (`shared_critic`, the reference's critic): Q_i = Q. Seeded: the
//! same data and seed give the same parameters bit for bit.

use macfn_flow::adam::{Adam, AdamConfig};
use macfn_flow::batch::EpisodeData;
use macfn_flow::mlp::Mlp;
use macfn_flow::AgentSpec;
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;

use crate::cem::{cem_actions, CemScratch};
use crate::config::{BaselineConfig, Method};
use crate::error::{Error, Result};
use crate::mixer::{Mixer, Qmix, QmixCache};
use crate::nets::{soft_update, Actor, ActorCache, QCache, QNet};
use crate::policy::{ActorPolicy, BaselinePolicy, Explore, UtilityPolicy};
use crate::replay::{joint, Batch, Dims, Replay};
use crate::weights::meta_for;

/// The task as the learner needs it.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(deny_unknown_fields)]
pub struct TaskSpec {
    /// Task name (copied into policies).
    pub task: String,
    /// One entry per agent.
    pub agents: Vec<AgentSpec>,
    /// Width of the global state s.
    pub state_dim: usize,
    /// Per-dimension divisor of the global state before the centralised networks (MADDPG's
    /// critic, the QMIX mixer), e.g. the arena size, so that they see O(1) inputs as the
    /// reference's MPE states are; empty = 1 everywhere. The policies see raw observations.
    pub state_scale: Vec<f32>,
    /// Per agent, the per-dimension divisor of its observation before its networks (empty =
    /// none); carried in the policy files, so the agent node applies the same scaling.
    pub obs_scale: Vec<Vec<f32>>,
}

impl TaskSpec {
    /// A task whose state is used unscaled.
    pub fn new(task: &str, agents: Vec<AgentSpec>, state_dim: usize) -> Self {
        Self { task: task.into(), agents, state_dim, state_scale: Vec::new(), obs_scale: Vec::new() }
    }
}

/// Averages over the updates of one [`BaselineLearner::train`] call.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct TrainStats {
    /// Updates done.
    pub updates: usize,
    /// TD loss (mean over updates).
    pub critic_loss: f32,
    /// Actor loss (0 for COVDN, COMIX).
    pub actor_loss: f32,
    /// Mean Q (or Q_tot) of the replayed actions.
    pub q_mean: f32,
    /// Mean TD target.
    pub target_mean: f32,
    /// Critic gradient norm before clipping (mean).
    pub critic_grad_norm: f32,
    /// Updates per second.
    pub updates_per_s: f32,
}

/// One optimiser over several networks: a global-norm clip, then Adam on each.
#[derive(Debug, Clone)]
struct Optim {
    adams: Vec<Adam>,
    grads: Vec<Vec<f32>>,
    clip: f32,
}

impl Optim {
    fn new(mlps: &[&Mlp], lr: f32, eps: f32, clip: f32) -> Self {
        let cfg = AdamConfig { lr, beta1: 0.9, beta2: 0.999, eps, max_grad_norm: None };
        Self {
            adams: mlps.iter().map(|m| Adam::new(cfg.clone(), m.params().len())).collect(),
            grads: mlps.iter().map(|m| vec![0.0; m.params().len()]).collect(),
            clip,
        }
    }
    fn zero(&mut self) {
        self.grads.iter_mut().for_each(|g| g.iter_mut().for_each(|x| *x = 0.0));
    }
    /// Clip, step, zero; returns the norm before clipping.
    fn step(&mut self, mlps: Vec<&mut Mlp>) -> f32 {
        let norm = self.grads.iter().flatten().map(|g| f64::from(*g) * f64::from(*g)).sum::<f64>().sqrt() as f32;
        if norm > self.clip {
            let s = self.clip / norm;
            self.grads.iter_mut().flatten().for_each(|g| *g *= s);
        }
        for ((m, a), g) in mlps.into_iter().zip(&mut self.adams).zip(&mut self.grads) {
            a.step(m.params_mut(), g);
        }
        self.zero();
        norm
    }
}

/// Online and target networks of every agent (and the mixer), their optimisers, the replay.
#[derive(Debug, Clone)]
pub struct BaselineLearner {
    config: BaselineConfig,
    task: TaskSpec,
    rng: ChaCha8Rng,
    replay: Replay,
    episode_len: usize,
    version: u64,
    actors: Vec<Actor>,
    actors_target: Vec<Actor>,
    /// Per-agent critics / utilities, or the one centralised critic (MADDPG).
    critics: Vec<QNet>,
    critics_target: Vec<QNet>,
    mixer: Option<Mixer>,
    mixer_target: Option<Mixer>,
    actor_opt: Option<Optim>,
    critic_opt: Optim,
    batch: Batch,
    /// CEM buffers kept between updates (tens of MB per update otherwise).
    cem_scratch: CemScratch,
    /// Threads of the CEM forward passes in the TD targets (the results do not depend on it).
    threads: usize,
    /// The replay's environment steps in the checkpoint this learner was restored from.
    checkpoint_env_steps: Option<u64>,
}

fn mixer_mlps(m: &Option<Mixer>) -> Vec<&Mlp> {
    m.as_ref().map(|m| m.mlps()).unwrap_or_default()
}

impl BaselineLearner {
    /// Fresh networks for `task` from `seed`.
    pub fn new(task: TaskSpec, config: BaselineConfig, seed: u64) -> Result<Self> {
        config.validate()?;
        if task.agents.is_empty() {
            return Err(Error::Config { setting: "agents", problem: "the task has none".into() });
        }
        for (i, a) in task.agents.iter().enumerate() {
            if a.obs_dim == 0 || a.act_dim == 0 || a.action_low.len() != a.act_dim || a.action_high.len() != a.act_dim {
                return Err(Error::Config {
                    setting: "agents",
                    problem: format!("agent {i}: obs_dim {}, act_dim {}, box {:?}..{:?}", a.obs_dim, a.act_dim, a.action_low, a.action_high),
                });
            }
            macfn_flow::sample::check_box(&a.action_low, &a.action_high)?;
        }
        if task.state_dim == 0 {
            return Err(Error::Config { setting: "state_dim", problem: "must be >= 1".into() });
        }
        if !task.state_scale.is_empty() && (task.state_scale.len() != task.state_dim || task.state_scale.iter().any(|x| !(x.is_finite() && *x > 0.0))) {
            return Err(Error::Config {
                setting: "state_scale",
                problem: format!("{:?}: need state_dim = {} finite divisors > 0, or none", task.state_scale, task.state_dim),
            });
        }
        let n = task.agents.len();
        if !task.obs_scale.is_empty() {
            let ok = task.obs_scale.len() == n
                && task.obs_scale.iter().zip(&task.agents).all(|(s, a)| s.len() == a.obs_dim && s.iter().all(|x| x.is_finite() && *x > 0.0));
            if !ok {
                return Err(Error::Config {
                    setting: "obs_scale",
                    problem: format!("{:?}: need one finite divisor > 0 per observation dimension of every agent, or none", task.obs_scale),
                });
            }
        }
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let h = &config.hidden;
        let method = config.method;
        let actors: Vec<Actor> = if method.has_actor() {
            task.agents.iter().map(|a| Actor::new(a.obs_dim, &a.action_low, &a.action_high, h, &mut rng)).collect()
        } else {
            Vec::new()
        };
        let critics: Vec<QNet> = if method == Method::Maddpg {
            let joint_act: usize = task.agents.iter().map(|a| a.act_dim).sum();
            vec![QNet::new(task.state_dim, joint_act, h, &mut rng)]
        } else if config.shared_critic {
            let a = &task.agents[0];
            if let Some((i, b)) = task.agents.iter().enumerate().find(|(_, b)| b.obs_dim != a.obs_dim || b.act_dim != a.act_dim) {
                return Err(Error::Config {
                    setting: "shared_critic",
                    problem: format!(
                        "needs agents of one width: agent 0 has obs {} / action {}, agent {i} obs {} / action {}",
                        a.obs_dim, a.act_dim, b.obs_dim, b.act_dim
                    ),
                });
            }
            vec![QNet::new(a.obs_dim, a.act_dim, h, &mut rng)]
        } else {
            task.agents.iter().map(|a| QNet::new(a.obs_dim, a.act_dim, h, &mut rng)).collect()
        };
        let mixer = match (method, &config.qmix) {
            (Method::Covdn, _) => Some(Mixer::Vdn),
            (Method::Comix | Method::Facmac, Some(q)) => Some(Mixer::Qmix(Box::new(Qmix::new(n, task.state_dim, q, &mut rng)))),
            _ => None,
        };
        let critic_lr = if method.has_actor() { config.critic_lr } else { config.lr };
        let mut cm: Vec<&Mlp> = critics.iter().map(|c| &c.mlp).collect();
        cm.extend(mixer_mlps(&mixer));
        let critic_opt = Optim::new(&cm, critic_lr, config.adam_eps, config.grad_norm_clip);
        let actor_opt = method.has_actor().then(|| {
            let am: Vec<&Mlp> = actors.iter().map(|a| &a.mlp).collect();
            Optim::new(&am, config.lr, config.adam_eps, config.grad_norm_clip)
        });
        let dims = task.agents.iter().map(|a| Dims { obs: a.obs_dim, act: a.act_dim }).collect();
        // Capacity in transitions: buffer_episodes of the first episode's length (set on the first push).
        let replay = Replay::new(1, dims, task.state_dim);
        Ok(Self {
            rng,
            replay,
            episode_len: 0,
            version: 0,
            actors_target: actors.clone(),
            actors,
            critics_target: critics.clone(),
            critics,
            mixer_target: mixer.clone(),
            mixer,
            actor_opt,
            critic_opt,
            batch: Batch::default(),
            cem_scratch: CemScratch::default(),
            threads: macfn_flow::par::default_threads(),
            checkpoint_env_steps: None,
            config,
            task,
        })
    }

    /// The critic (utility) of agent `i`: its own, or the shared one.
    fn critic_of(&self, i: usize) -> usize {
        if self.config.shared_critic {
            0
        } else {
            i
        }
    }

    /// Threads of the CEM methods' TD targets (default: the machine's parallelism, as the
    /// flows' loss); the updates are the same on any number.
    pub fn set_threads(&mut self, threads: usize) {
        self.threads = threads.max(1);
    }

    /// The configuration.
    pub fn config(&self) -> &BaselineConfig {
        &self.config
    }
    /// The task.
    pub fn task(&self) -> &TaskSpec {
        &self.task
    }
    /// Updates so far.
    pub fn version(&self) -> u64 {
        self.version
    }
    /// Environment steps added so far (transitions ever pushed).
    pub fn env_steps(&self) -> u64 {
        self.replay.pushed()
    }
    /// Transitions in the replay.
    pub fn replay_len(&self) -> usize {
        self.replay.len()
    }

    /// Add one recorded episode and its global states s_0..=s_T to the replay.
    pub fn add_episode(&mut self, ep: &EpisodeData, states: &[Vec<f32>]) -> Result<()> {
        if self.episode_len == 0 {
            let pushed = self.replay.pushed();
            let dims = self.task.agents.iter().map(|a| Dims { obs: a.obs_dim, act: a.act_dim }).collect();
            if pushed == 0 {
                self.replay = Replay::new(self.config.buffer_episodes * ep.len().max(1), dims, self.task.state_dim);
            }
        }
        let scale = |v: &[f32], d: &[f32]| -> Vec<f32> { v.iter().zip(d).map(|(x, d)| x / d).collect() };
        let scaled_states: Vec<Vec<f32>>;
        let states = if self.task.state_scale.is_empty() || states.iter().any(|s| s.len() != self.task.state_dim) {
            states
        } else {
            scaled_states = states.iter().map(|s| scale(s, &self.task.state_scale)).collect();
            &scaled_states
        };
        if self.task.obs_scale.is_empty() || ep.obs.len() != self.task.obs_scale.len() {
            self.replay.push_episode(ep, states)?;
        } else {
            let mut scaled = ep.clone();
            for (per_t, d) in scaled.obs.iter_mut().zip(&self.task.obs_scale) {
                for o in per_t.iter_mut() {
                    if o.len() == d.len() {
                        *o = scale(o, d);
                    }
                }
            }
            self.replay.push_episode(&scaled, states)?;
        }
        self.episode_len = ep.len();
        Ok(())
    }

    /// How the policies explore now (uniform before `start_steps`, then the annealed noise).
    pub fn explore(&self) -> Explore {
        let e = &self.config.exploration;
        let steps = self.replay.pushed();
        if steps < e.start_steps {
            Explore::Uniform
        } else {
            Explore::Gaussian { std: e.noise_at(steps) }
        }
    }

    /// The deployable policy of `agent` (actor or CEM utility, with the current exploration).
    pub fn policy(&self, agent: usize) -> Result<BaselinePolicy> {
        let spec = self.task.agents.get(agent).ok_or(Error::NoAgent { agent, agents: self.task.agents.len() })?;
        let meta = meta_for(
            &self.task.task,
            agent,
            spec.obs_dim,
            &spec.action_low,
            &spec.action_high,
            &self.config.hidden,
            self.version,
            self.config.method,
            self.explore(),
            self.task.obs_scale.get(agent).cloned().unwrap_or_default(),
        );
        if self.config.method.has_actor() {
            Ok(BaselinePolicy::Actor(ActorPolicy { meta, actor: self.actors[agent].clone() }))
        } else {
            let cem = self.config.cem.clone().ok_or_else(|| Error::Config { setting: "cem", problem: "no [cem] table".into() })?;
            Ok(BaselinePolicy::Utility(UtilityPolicy { meta, q: self.critics[self.critic_of(agent)].clone(), cem }))
        }
    }

    /// Every agent's policy.
    pub fn policies(&self) -> Result<Vec<BaselinePolicy>> {
        (0..self.task.agents.len()).map(|i| self.policy(i)).collect()
    }

    /// `updates` updates, each on batch_episodes * T transitions drawn from the replay.
    pub fn train(&mut self, updates: usize) -> Result<TrainStats> {
        if self.replay.is_empty() {
            return Err(Error::EmptyReplay);
        }
        let t0 = std::time::Instant::now();
        let mut s = TrainStats { updates, ..TrainStats::default() };
        for _ in 0..updates {
            let u = self.update()?;
            s.critic_loss += u.critic_loss;
            s.actor_loss += u.actor_loss;
            s.q_mean += u.q_mean;
            s.target_mean += u.target_mean;
            s.critic_grad_norm += u.critic_grad_norm;
        }
        let k = updates.max(1) as f32;
        s.critic_loss /= k;
        s.actor_loss /= k;
        s.q_mean /= k;
        s.target_mean /= k;
        s.critic_grad_norm /= k;
        s.updates_per_s = updates as f32 / t0.elapsed().as_secs_f32().max(1e-9);
        Ok(s)
    }

    fn update(&mut self) -> Result<TrainStats> {
        let b = self.config.batch_episodes * self.episode_len.max(1);
        let mut batch = std::mem::take(&mut self.batch);
        self.replay.sample(b, &mut self.rng, &mut batch)?;
        let targets = self.td_targets(&batch);
        let mut stats = self.critic_step(&batch, &targets);
        if self.config.method.has_actor() {
            stats.actor_loss = self.actor_step(&batch);
        }
        let tau = self.config.tau;
        for (t, o) in self.actors_target.iter_mut().zip(&self.actors) {
            soft_update(&mut t.mlp, &o.mlp, tau);
        }
        for (t, o) in self.critics_target.iter_mut().zip(&self.critics) {
            soft_update(&mut t.mlp, &o.mlp, tau);
        }
        if let (Some(t), Some(o)) = (&mut self.mixer_target, &self.mixer) {
            for (t, o) in t.mlps_mut().into_iter().zip(o.mlps()) {
                soft_update(t, o, tau);
            }
        }
        self.version += 1;
        self.batch = batch;
        Ok(stats)
    }

    /// TD targets: `b` rows (mixed, MADDPG) or `b x N` (IDDPG, row-major).
    fn td_targets(&mut self, batch: &Batch) -> Vec<f32> {
        let (b, n) = (batch.b, self.task.agents.len());
        let method = self.config.method;
        // Next actions of every agent from the target policies (actors, or CEM over Q'_i).
        let next_actions: Vec<Vec<f32>> = (0..n)
            .map(|i| {
                if method.has_actor() {
                    self.actors_target[i].forward(&batch.next_obs[i], &mut ActorCache::default()).to_vec()
                } else {
                    let a = &self.task.agents[i];
                    let cem = self.config.cem.as_ref().expect("validated: CEM methods have [cem]");
                    cem_actions(
                        &self.critics_target[self.critic_of(i)],
                        &batch.next_obs[i],
                        &a.action_low,
                        &a.action_high,
                        cem,
                        self.threads,
                        &mut self.rng,
                        &mut self.cem_scratch,
                    )
                }
            })
            .collect();
        let next_q: Vec<f32> = match method {
            Method::Maddpg => self.critics_target[0].forward(&batch.next_state, &joint(&next_actions, b), &mut QCache::default()).to_vec(),
            _ => {
                let per_agent: Vec<Vec<f32>> = (0..n)
                    .map(|i| self.critics_target[self.critic_of(i)].forward(&batch.next_obs[i], &next_actions[i], &mut QCache::default()).to_vec())
                    .collect();
                let qs = joint(&per_agent, b);
                match &self.mixer_target {
                    Some(m) => m.forward(&qs, &batch.next_state, n, &mut QmixCache::default()),
                    None => qs,
                }
            }
        };
        let width = next_q.len() / b;
        let g = self.config.gamma;
        next_q.iter().enumerate().map(|(k, q)| batch.reward[k / width] + g * (1.0 - batch.done[k / width]) * q).collect()
    }

    fn critic_step(&mut self, batch: &Batch, y: &[f32]) -> TrainStats {
        let mut stats = self.critic_grads(batch, y);
        let mut mlps: Vec<&mut Mlp> = self.critics.iter_mut().map(|c| &mut c.mlp).collect();
        if let Some(m) = &mut self.mixer {
            mlps.extend(m.mlps_mut());
        }
        stats.critic_grad_norm = self.critic_opt.step(mlps);
        stats
    }

    /// The critic (+ mixer) gradient of the TD loss into `critic_opt.grads`; the loss in the stats.
    fn critic_grads(&mut self, batch: &Batch, y: &[f32]) -> TrainStats {
        let (b, n) = (batch.b, self.task.agents.len());
        let mut stats = TrainStats::default();
        self.critic_opt.zero();
        let n_critics = self.critics.len();
        match self.config.method {
            Method::Maddpg => {
                let mut c = QCache::default();
                let q = self.critics[0].forward(&batch.state, &batch.joint_action(), &mut c).to_vec();
                let dq: Vec<f32> = q.iter().zip(y).map(|(q, y)| 2.0 * (q - y) / b as f32).collect();
                stats.critic_loss = q.iter().zip(y).map(|(q, y)| (q - y) * (q - y)).sum::<f32>() / b as f32;
                stats.q_mean = q.iter().sum::<f32>() / b as f32;
                self.critics[0].backward(&mut c, &dq, &mut self.critic_opt.grads[0]);
            }
            Method::Iddpg => {
                for i in 0..n {
                    let ci = self.critic_of(i);
                    let mut c = QCache::default();
                    let q = self.critics[ci].forward(&batch.obs[i], &batch.act[i], &mut c).to_vec();
                    let yi: Vec<f32> = (0..b).map(|r| y[r * n + i]).collect();
                    let m = (b * n) as f32;
                    let dq: Vec<f32> = q.iter().zip(&yi).map(|(q, y)| 2.0 * (q - y) / m).collect();
                    stats.critic_loss += q.iter().zip(&yi).map(|(q, y)| (q - y) * (q - y)).sum::<f32>() / m;
                    stats.q_mean += q.iter().sum::<f32>() / m;
                    self.critics[ci].backward(&mut c, &dq, &mut self.critic_opt.grads[ci]);
                }
            }
            _ => {
                let mut caches = vec![QCache::default(); n];
                let per_agent: Vec<Vec<f32>> =
                    (0..n).map(|i| self.critics[self.critic_of(i)].forward(&batch.obs[i], &batch.act[i], &mut caches[i]).to_vec()).collect();
                let qs = joint(&per_agent, b);
                let mixer = self.mixer.as_ref().expect("mixed methods have a mixer");
                let mut mc = QmixCache::default();
                let qtot = mixer.forward(&qs, &batch.state, n, &mut mc);
                let dy: Vec<f32> = qtot.iter().zip(y).map(|(q, y)| 2.0 * (q - y) / b as f32).collect();
                stats.critic_loss = qtot.iter().zip(y).map(|(q, y)| (q - y) * (q - y)).sum::<f32>() / b as f32;
                stats.q_mean = qtot.iter().sum::<f32>() / b as f32;
                let dq = mixer.backward(&mut mc, &dy, n, Some(&mut self.critic_opt.grads[n_critics..]));
                for i in 0..n {
                    let ci = self.critic_of(i);
                    let dqi: Vec<f32> = (0..b).map(|r| dq[r * n + i]).collect();
                    self.critics[ci].backward(&mut caches[i], &dqi, &mut self.critic_opt.grads[ci]);
                }
            }
        }
        stats.target_mean = y.iter().sum::<f32>() / y.len() as f32;
        stats
    }

    /// The actor step; returns the actor loss.
    fn actor_step(&mut self, batch: &Batch) -> f32 {
        let loss = self.actor_grads(batch);
        if let Some(opt) = self.actor_opt.as_mut() {
            opt.step(self.actors.iter_mut().map(|a| &mut a.mlp).collect());
        }
        loss
    }

    /// The actors' gradient of the policy loss into `actor_opt.grads`; returns the loss.
    fn actor_grads(&mut self, batch: &Batch) -> f32 {
        let (b, n) = (batch.b, self.task.agents.len());
        let q_of: Vec<usize> = (0..n).map(|i| self.critic_of(i)).collect();
        let Some(opt) = self.actor_opt.as_mut() else { return 0.0 };
        opt.zero();
        let mut caches = vec![ActorCache::default(); n];
        let acts: Vec<Vec<f32>> = (0..n).map(|i| self.actors[i].forward(&batch.obs[i], &mut caches[i]).to_vec()).collect();
        // dL/da_i for the Q part of the loss.
        let mut d_act: Vec<Vec<f32>> = Vec::with_capacity(n);
        let mut loss = 0.0f32;
        match self.config.method {
            Method::Iddpg => {
                let m = (b * n) as f32;
                for i in 0..n {
                    let q_i = &self.critics[q_of[i]];
                    let mut c = QCache::default();
                    let q = q_i.forward(&batch.obs[i], &acts[i], &mut c).to_vec();
                    loss -= q.iter().sum::<f32>() / m;
                    d_act.push(q_i.action_grad(&c, &vec![-1.0 / m; b]));
                }
            }
            Method::Maddpg => {
                let m = (b * n) as f32;
                let offsets: Vec<usize> = self.task.agents.iter().scan(0, |o, a| Some(std::mem::replace(o, *o + a.act_dim))).collect();
                for i in 0..n {
                    let mut with_i = batch.act.clone();
                    with_i[i] = acts[i].clone();
                    let mut c = QCache::default();
                    let q = self.critics[0].forward(&batch.state, &joint(&with_i, b), &mut c).to_vec();
                    loss -= q.iter().sum::<f32>() / m;
                    let g = self.critics[0].action_grad(&c, &vec![-1.0 / m; b]);
                    let (ad, total) = (self.task.agents[i].act_dim, g.len() / b);
                    d_act.push((0..b).flat_map(|r| g[r * total + offsets[i]..r * total + offsets[i] + ad].iter().copied()).collect());
                }
            }
            _ => {
                let mut qc = vec![QCache::default(); n];
                let per_agent: Vec<Vec<f32>> = (0..n).map(|i| self.critics[q_of[i]].forward(&batch.obs[i], &acts[i], &mut qc[i]).to_vec()).collect();
                let mixer = self.mixer.as_ref().expect("FACMAC has a mixer");
                let mut mc = QmixCache::default();
                let qtot = mixer.forward(&joint(&per_agent, b), &batch.state, n, &mut mc);
                loss -= qtot.iter().sum::<f32>() / b as f32;
                let dq = mixer.backward(&mut mc, &vec![-1.0 / b as f32; b], n, None);
                for i in 0..n {
                    let dqi: Vec<f32> = (0..b).map(|r| dq[r * n + i]).collect();
                    d_act.push(self.critics[q_of[i]].action_grad(&qc[i], &dqi));
                }
            }
        }
        // The regulariser over every action element of every agent.
        let elements = (b * self.task.agents.iter().map(|a| a.act_dim).sum::<usize>()) as f32;
        let (reg, reg_pre) = (self.config.actor_reg, self.config.actor_reg_pre_tanh);
        for i in 0..n {
            loss += reg * caches[i].unit.iter().map(|u| u * u).sum::<f32>() / elements;
            let du: Vec<f32> = caches[i].unit.iter().map(|u| 2.0 * reg * u / elements).collect();
            let dz: Vec<f32> = if reg_pre > 0.0 {
                loss += reg_pre * caches[i].pre.iter().map(|z| z * z).sum::<f32>() / elements;
                caches[i].pre.iter().map(|z| 2.0 * reg_pre * z / elements).collect()
            } else {
                Vec::new()
            };
            self.actors[i].backward(&mut caches[i], &d_act[i], &du, &dz, &mut opt.grads[i]);
        }
        loss
    }
}

mod checkpoint;
mod probe;
pub use checkpoint::{checkpoint_method, CHECKPOINT_FORMAT, CHECKPOINT_VERSION};
pub use probe::Probe;

#[cfg(test)]
mod tests;
