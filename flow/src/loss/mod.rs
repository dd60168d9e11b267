//! MACFN flow-matching loss (paper Sec. 4.2, Eq. for L~(tau, eps; theta), Algorithm 1):
//!
//! for every non-initial state s_t (t = 1..=T) of every episode,
//!   log In(s_t)  = sum_i [ logsumexp_k log F_i(G_i(o_t^i, a_k), a_k) + c_i ],
//!   log Out(s_t) = logaddexp( log R(s_t), sum_i [ logsumexp_k log F_i(o_t^i, b_k) + c_i ] )  (t < T),
//!   log Out(s_T) = log R(s_T),
//!   loss = mean_states ( logaddexp(log eps, log In) - logaddexp(log eps, log Out) )^2,
//! with a_k, b_k ~ U(A^i) fresh per state and agent (K_hat of each), plus, when
//! `include_observed`, the observed edges (parent o_{t-1}^i with a_{t-1}^i for the inflow,
//! a_t^i for the outflow), as in the CFlowNets reference code.
//!
//! Scaling: c_i = log mu(A^i) - log M_i, M_i = number of samples in the sum, so each
//! per-agent sum is the Monte Carlo estimate of the integral int_{A^i} F_i da and the
//! product over agents estimates the joint integral. Inflows, outflows and the reward then
//! share one scale, and the terminal boundary condition In(s_T) = R(s_T) is matched
//! unscaled. (The single-agent reference code instead sums raw flows and matches the
//! terminal inflow against log(R (K_hat + 1)), i.e. c_i = 0 with the reward rescaled; the
//! two agree up to the fixed factor mu(A) between F and the reference's F.)
//! Parents from G_i are constants: no gradient flows into the inverse networks.
//!
//! [`Inflow::ObservedEdge`] replaces the inflow by the one edge that was taken,
//! log In(s_t) = sum_i log F_i(o_{t-1}^i, a_{t-1}^i): the exact parent, with no inverse
//! network. That is flow matching on the tree of action sequences (detailed balance with a
//! trivial backward policy, Lahlou et al. 2023): its unique solution is
//! F(s_t, a) = integral of R over the uniform continuations of (s_t, a), so the sampler
//! puts density proportional to R on action sequences (uniform action sequences weighted
//! by R, the target `macfn eval` measures). The paper's inflow through inverse parents
//! instead makes the state density proportional to R per unit of state volume, and leaves
//! the first step unconstrained when the start state is fixed.
//!
//!
//! The file layout: this module holds the vocabulary (configs, specs, statistics, the
//! [`Parents`] source, the log-space helpers); [`matching`] the flow-matching loss,
//! [`balance`] trajectory balance.

use crate::batch::EpisodeData;
use crate::error::{Error, Result};
use crate::flow_net::{FlowCache, FlowNet};
use crate::inverse::InverseNet;
use crate::sample::check_box;

/// How K_hat (uniform samples per agent and state) is chosen.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
pub enum KHatRule {
    /// Use `LossConfig::k_hat`.
    Fixed,
    /// The paper's K_hat = log_N K for N agents (rounded, at least 1; K itself if N = 1).
    LogNK {
        /// Joint sample count K.
        k: usize,
    },
}

/// How the inflow of a state is estimated.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, serde::Serialize, serde::Deserialize)]
pub enum Inflow {
    /// The paper's: the integral over K_hat uniform actions a of F(G(o_t, a), a), parents from
    /// the inverse networks (plus the observed edge with `include_observed`).
    #[default]
    InverseParents,
    /// The observed edge alone, F(o_{t-1}, a_{t-1}): the exact parent (see the module doc).
    ObservedEdge,
}

/// What the flows are trained to satisfy.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, serde::Serialize, serde::Deserialize)]
pub enum Objective {
    /// The paper's flow matching, per state, with inflows as [`Inflow`] says.
    #[default]
    FlowMatching,
    /// Trajectory balance over whole episodes, with the flow networks normalised over their
    /// boxes as the policies and log Z fitted to each batch ([`balance`]); `inflow` is unused.
    TrajectoryBalance,
}

/// Loss options.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(deny_unknown_fields)]
pub struct LossConfig {
    /// Uniform samples per agent and state (reference: 99) when the rule is `Fixed`.
    pub k_hat: usize,
    /// Rule for K_hat.
    pub k_hat_rule: KHatRule,
    /// Add the observed edge to the inflow and outflow sums (reference code: yes).
    pub include_observed: bool,
    /// The eps in log(eps + flow), in units of the reward. The paper leaves it unspecified.
    /// The CFlowNets reference code adds 1.0 to sums of M = K_hat + 1 raw flows and to M R:
    /// log(1 + sum_k F) - log(1 + M R) = log(1/M + mean_k F) - log(1/M + R), so in this
    /// loss's form (integrals matched to R) its eps is 1/M: 0.01 at the reference's
    /// M = 100 with one agent (with N agents the product of the sums makes it 1 / prod_i M_i).
    /// The default is that 0.01. Flows far below eps are matched only loosely.
    pub eps: f32,
    /// How inflows are estimated (default: the paper's inverse parents).
    #[serde(default)]
    pub inflow: Inflow,
    /// The objective (default: the paper's flow matching).
    #[serde(default)]
    pub objective: Objective,
    /// Threads of the loss (the result does not depend on them); not saved with a checkpoint.
    #[serde(skip, default = "crate::par::default_threads")]
    pub threads: usize,
}

impl Default for LossConfig {
    fn default() -> Self {
        Self {
            k_hat: 99,
            k_hat_rule: KHatRule::Fixed,
            include_observed: true,
            eps: 0.01,
            inflow: Inflow::InverseParents,
            objective: Objective::FlowMatching,
            threads: crate::par::default_threads(),
        }
    }
}

impl LossConfig {
    /// K_hat for `n_agents` agents.
    pub fn k_hat(&self, n_agents: usize) -> usize {
        match self.k_hat_rule {
            KHatRule::Fixed => self.k_hat,
            KHatRule::LogNK { k } if n_agents <= 1 => k,
            KHatRule::LogNK { k } => (((k.max(1) as f64).ln() / (n_agents as f64).ln()).round() as usize).max(1),
        }
    }

    /// Error unless usable.
    pub fn validate(&self, n_agents: usize) -> Result<()> {
        if self.k_hat(n_agents) == 0 {
            return Err(Error::Config(format!("k_hat is 0 (rule {:?}, k_hat {})", self.k_hat_rule, self.k_hat)));
        }
        if !(self.eps.is_finite() && self.eps > 0.0) {
            return Err(Error::Config(format!("loss eps must be finite and > 0, got {}", self.eps)));
        }
        Ok(())
    }
}

/// Action box and dimensions of one agent.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(deny_unknown_fields)]
pub struct AgentSpec {
    /// Observation width.
    pub obs_dim: usize,
    /// Action width.
    pub act_dim: usize,
    /// Lower corner of the action box.
    pub action_low: Vec<f32>,
    /// Upper corner of the action box.
    pub action_high: Vec<f32>,
}

/// Loss value and its parts, all averaged over the states of the batch.
#[derive(Debug, Clone, Copy, PartialEq, Default, serde::Serialize, serde::Deserialize)]
pub struct LossStats {
    /// The loss (= terminal + non_terminal).
    pub loss: f32,
    /// Mean of log(eps + Inflows).
    pub mean_log_inflow: f32,
    /// Mean of log(eps + Outflows).
    pub mean_log_outflow: f32,
    /// Contribution of terminal states.
    pub terminal: f32,
    /// Contribution of non-terminal states.
    pub non_terminal: f32,
    /// Number of states averaged over.
    pub states: usize,
}

/// Source of parent observations o_t^i = G_i(o_{t+1}^i, a) for the inflows.
pub trait Parents {
    /// Write parents (`n x obs_dim`) of rows `o_next` (`n x obs_dim`), `a` (`n x act_dim`).
    fn parents(&mut self, agent: usize, o_next: &[f32], a: &[f32], out: &mut Vec<f32>) -> Result<()>;

    /// [`Parents::parents`] allowed to use up to `threads` threads (default: one).
    fn parents_threads(&mut self, agent: usize, o_next: &[f32], a: &[f32], out: &mut Vec<f32>, threads: usize) -> Result<()> {
        let _ = threads;
        self.parents(agent, o_next, a, out)
    }
}

impl Parents for [InverseNet] {
    fn parents(&mut self, agent: usize, o_next: &[f32], a: &[f32], out: &mut Vec<f32>) -> Result<()> {
        let g = self.get_mut(agent).ok_or_else(|| Error::Config(format!("no inverse network for agent {agent}")))?;
        let p = g.predict(o_next, a)?;
        out.clear();
        out.extend_from_slice(p);
        Ok(())
    }

    fn parents_threads(&mut self, agent: usize, o_next: &[f32], a: &[f32], out: &mut Vec<f32>, threads: usize) -> Result<()> {
        let g = self.get_mut(agent).ok_or_else(|| Error::Config(format!("no inverse network for agent {agent}")))?;
        g.predict_into(o_next, a, out, threads)
    }
}

/// Wall time of the phases of the last [`flow_matching_loss`] call, in seconds. The
/// parallel part (fill, forward, loss, backward) is the wall time of that part split in
/// the proportions of the workers' summed time.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct PhaseTimes {
    /// Validation and drawing the uniform samples.
    pub sampling: f64,
    /// Parent observations from the inverse networks (forward only).
    pub parents: f64,
    /// Writing the network inputs [o; a].
    pub fill: f64,
    /// Forward passes of the flow networks (inflow and outflow rows together).
    pub forward: f64,
    /// logsumexp, the loss and dL/dlogF.
    pub loss: f64,
    /// Backward passes.
    pub backward: f64,
    /// Summing the per-chunk gradients.
    pub reduce: f64,
}

/// Episodes per gradient chunk: chunks are independent work items whose gradients are
/// summed in order, so results do not depend on the thread count.
const CHUNK_EPISODES: usize = 8;

/// Per-worker buffers.
#[derive(Debug, Default)]
struct Worker {
    caches: Vec<FlowCache>,
    dlog_f: Vec<f32>,
    lse: Vec<Vec<(f64, f64)>>,
    g: Vec<(f64, f64)>,
    /// fill, forward, loss, backward (seconds).
    times: [f64; 4],
}

/// Per-chunk results: gradients per agent and (loss, terminal, in, out) sums.
#[derive(Debug, Default)]
struct Chunk {
    grads: Vec<Vec<f32>>,
    sums: [f64; 4],
}

/// Reusable buffers of the loss.
#[derive(Debug, Default)]
pub struct LossWorkspace {
    o_next: Vec<f32>,
    /// Per agent: inflow uniform actions (all episodes), outflow uniform actions, parents.
    u_in: Vec<Vec<f32>>,
    u_out: Vec<Vec<f32>>,
    parents: Vec<Vec<f32>>,
    workers: Vec<Worker>,
    chunks: Vec<Chunk>,
    /// [`trajectory_balance_loss`]: per episode, activations kept between its two passes.
    slots: Vec<balance::Slot>,
    /// Phase times of the last call.
    pub times: PhaseTimes,
}

fn logaddexp(a: f64, b: f64) -> f64 {
    let m = a.max(b);
    if m == f64::NEG_INFINITY {
        return m;
    }
    m + ((a - m).exp() + (b - m).exp()).ln()
}

fn logsumexp(xs: &[f32]) -> f64 {
    let m = xs.iter().fold(f64::NEG_INFINITY, |m, &x| m.max(x as f64));
    if m == f64::NEG_INFINITY {
        return m;
    }
    m + xs.iter().map(|&x| (x as f64 - m).exp()).sum::<f64>().ln()
}

/// Log of the Monte Carlo estimate of one agent's integral of F_i(o, a) over its action
/// box (paper Lemma 4, per agent): `log_volume` = log mu(A^i), `log_f` = log F_i at the
/// M sampled actions, result = log mu(A^i) + log((1 / M) sum_k F_i(o, a_k)).
///
/// The loss estimates every inflow and outflow as the product over agents of these
/// (in log space: their sum), the flow decomposition. With the actions uniform in the
/// boxes and independent across agents, the product (not its log) is an unbiased
/// estimate of the joint integral, and its error shrinks like 1 / sqrt(M) (Theorem 1);
/// tested in `loss/tests.rs`. With `include_observed`, one of the M actions is the
/// observed one instead of a uniform draw, as in the reference code.
pub fn log_integral(log_f: &[f32], log_volume: f64) -> f64 {
    logsumexp(log_f) + log_volume - (log_f.len() as f64).ln()
}

/// Error unless the config, specs, networks, gradient buffers and episodes fit each other.
fn check_inputs(specs: &[AgentSpec], flows: &[FlowNet], episodes: &[EpisodeData], cfg: &LossConfig, grads: &[Vec<f32>]) -> Result<()> {
    let n_agents = specs.len();
    cfg.validate(n_agents)?;
    if flows.len() != n_agents || grads.len() != n_agents {
        return Err(Error::Config(format!("{n_agents} agents but {} flow nets and {} gradient buffers", flows.len(), grads.len())));
    }
    let dims: Vec<(usize, usize)> = specs.iter().map(|s| (s.obs_dim, s.act_dim)).collect();
    for (i, (s, f)) in specs.iter().zip(flows).enumerate() {
        check_box(&s.action_low, &s.action_high)?;
        if s.action_low.len() != s.act_dim || f.obs_dim != s.obs_dim || f.act_dim != s.act_dim || grads[i].len() != f.mlp.params().len() {
            return Err(Error::Config(format!("agent {i}: spec, flow network and gradient buffer disagree")));
        }
    }
    for (e, ep) in episodes.iter().enumerate() {
        ep.validate(&dims, e)?;
    }
    Ok(())
}

mod balance;
mod matching;
pub use balance::trajectory_balance_loss;
pub use matching::flow_matching_loss;

#[cfg(test)]
mod tests;
