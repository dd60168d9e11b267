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

use rand::Rng;

use crate::batch::EpisodeData;
use crate::error::{Error, Result};
use crate::flow_net::{FlowCache, FlowNet};
use crate::inverse::InverseNet;
use crate::sample::{check_box, fill_uniform, log_volume};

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
    /// The eps in log(eps + flow). The paper leaves it unspecified; the CFlowNets
    /// reference code adds 1.0 (`epi = torch.Tensor([1.0])`), so flows far below 1 are
    /// matched only loosely, which keeps log-space gradients bounded early in training.
    pub eps: f32,
}

impl Default for LossConfig {
    fn default() -> Self {
        Self { k_hat: 99, k_hat_rule: KHatRule::Fixed, include_observed: true, eps: 1.0 }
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
}

impl Parents for [InverseNet] {
    fn parents(&mut self, agent: usize, o_next: &[f32], a: &[f32], out: &mut Vec<f32>) -> Result<()> {
        let g = self.get_mut(agent).ok_or_else(|| Error::Config(format!("no inverse network for agent {agent}")))?;
        let p = g.predict(o_next, a)?;
        out.clear();
        out.extend_from_slice(p);
        Ok(())
    }
}

/// Reusable buffers of the loss.
#[derive(Debug, Default)]
pub struct LossWorkspace {
    caches: Vec<FlowCache>,
    o_next: Vec<f32>,
    uniform: Vec<f32>,
    parents: Vec<f32>,
    dlog_f: Vec<f32>,
    /// Per agent, per state: (logsumexp in, logsumexp out).
    lse: Vec<Vec<(f64, f64)>>,
    /// Per state: (dloss/dlogIn_sum, dloss/dS_out).
    g: Vec<(f64, f64)>,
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

/// Compute the loss over `episodes` and add its gradient (w.r.t. each agent's flow
/// parameters) into `grads[i]`. Episodes are validated first.
#[allow(clippy::too_many_arguments)]
pub fn flow_matching_loss<P: Parents + ?Sized>(
    specs: &[AgentSpec],
    flows: &[FlowNet],
    parents: &mut P,
    episodes: &[EpisodeData],
    cfg: &LossConfig,
    rng: &mut impl Rng,
    ws: &mut LossWorkspace,
    grads: &mut [Vec<f32>],
) -> Result<LossStats> {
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
    let total_states: usize = episodes.iter().map(|e| e.len()).sum();
    if total_states == 0 {
        return Ok(LossStats::default());
    }
    let inv_states = 1.0 / total_states as f64;
    let k_hat = cfg.k_hat(n_agents);
    let m = k_hat + usize::from(cfg.include_observed);
    let log_eps = (cfg.eps as f64).ln();
    let scales: Vec<f64> = specs.iter().map(|s| log_volume(&s.action_low, &s.action_high) - (m as f64).ln()).collect();
    ws.caches.resize_with(n_agents, FlowCache::default);
    ws.lse.resize_with(n_agents, Vec::new);
    let mut stats = LossStats { states: total_states, ..LossStats::default() };
    let (mut sum_loss, mut sum_term, mut sum_in, mut sum_out) = (0.0f64, 0.0f64, 0.0f64, 0.0f64);

    for ep in episodes {
        let t_len = ep.len();
        // Rows per agent: T*m inflow rows, then (T-1)*m outflow rows.
        for i in 0..n_agents {
            let (od, ad) = dims[i];
            let spec = &specs[i];
            let obs = &ep.obs[i];
            let acts = &ep.actions[i];
            // Parents of K_hat uniform actions at every t = 1..=T.
            ws.uniform.resize(t_len * k_hat * ad, 0.0);
            fill_uniform(&spec.action_low, &spec.action_high, &mut ws.uniform, rng);
            ws.o_next.clear();
            for o in &obs[1..] {
                for _ in 0..k_hat {
                    ws.o_next.extend_from_slice(o);
                }
            }
            parents.parents(i, &ws.o_next, &ws.uniform, &mut ws.parents)?;
            crate::error::check_len("parents (rows * obs_dim)", ws.o_next.len(), ws.parents.len())?;
            let n_rows = t_len * m + (t_len - 1) * m;
            let w = od + ad;
            let cache = &mut ws.caches[i];
            let x = flows[i].input_mut(cache, n_rows);
            let mut r = 0;
            for t in 1..=t_len {
                for k in 0..k_hat {
                    let src = (t - 1) * k_hat + k;
                    let row = &mut x[r * w..(r + 1) * w];
                    row[..od].copy_from_slice(&ws.parents[src * od..(src + 1) * od]);
                    row[od..].copy_from_slice(&ws.uniform[src * ad..(src + 1) * ad]);
                    r += 1;
                }
                if cfg.include_observed {
                    let row = &mut x[r * w..(r + 1) * w];
                    row[..od].copy_from_slice(&obs[t - 1]);
                    row[od..].copy_from_slice(&acts[t - 1]);
                    r += 1;
                }
            }
            // Fresh uniform actions for the outflows of t = 1..T-1.
            ws.uniform.resize((t_len - 1) * k_hat * ad, 0.0);
            fill_uniform(&spec.action_low, &spec.action_high, &mut ws.uniform, rng);
            for t in 1..t_len {
                for k in 0..k_hat {
                    let src = (t - 1) * k_hat + k;
                    let row = &mut x[r * w..(r + 1) * w];
                    row[..od].copy_from_slice(&obs[t]);
                    row[od..].copy_from_slice(&ws.uniform[src * ad..(src + 1) * ad]);
                    r += 1;
                }
                if cfg.include_observed {
                    let row = &mut x[r * w..(r + 1) * w];
                    row[..od].copy_from_slice(&obs[t]);
                    row[od..].copy_from_slice(&acts[t]);
                    r += 1;
                }
            }
            debug_assert_eq!(r, n_rows);
            let log_f = flows[i].forward_cached(cache);
            let lse = &mut ws.lse[i];
            lse.clear();
            for t in 1..=t_len {
                let lin = logsumexp(&log_f[(t - 1) * m..t * m]);
                let lout = if t < t_len {
                    let o = t_len * m + (t - 1) * m;
                    logsumexp(&log_f[o..o + m])
                } else {
                    f64::NEG_INFINITY
                };
                lse.push((lin, lout));
            }
        }
        // Per-state loss and the gradient w.r.t. the summed logs.
        ws.g.clear();
        for t in 1..=t_len {
            let log_in: f64 = (0..n_agents).map(|i| ws.lse[i][t - 1].0 + scales[i]).sum();
            let log_r = (ep.rewards[t - 1] as f64).ln();
            let (log_out, s_out) = if t < t_len {
                let s: f64 = (0..n_agents).map(|i| ws.lse[i][t - 1].1 + scales[i]).sum();
                (logaddexp(log_r, s), s)
            } else {
                (log_r, f64::NEG_INFINITY)
            };
            let a = logaddexp(log_eps, log_in);
            let b = logaddexp(log_eps, log_out);
            let d = a - b;
            sum_loss += d * d;
            if t == t_len {
                sum_term += d * d;
            }
            sum_in += a;
            sum_out += b;
            let g_in = 2.0 * d * (log_in - a).exp() * inv_states;
            let g_out = if t < t_len { -2.0 * d * (log_out - b).exp() * (s_out - log_out).exp() * inv_states } else { 0.0 };
            ws.g.push((g_in, g_out));
        }
        // Back to each row: d(logsumexp)/d(log F_k) = softmax weight.
        for i in 0..n_agents {
            let cache = &mut ws.caches[i];
            ws.dlog_f.clear();
            ws.dlog_f.resize(cache.log_f.len(), 0.0);
            for t in 1..=t_len {
                let (g_in, g_out) = ws.g[t - 1];
                let (lin, lout) = ws.lse[i][t - 1];
                let range = (t - 1) * m..t * m;
                for (d, &l) in ws.dlog_f[range.clone()].iter_mut().zip(&cache.log_f[range]) {
                    *d = (g_in * (l as f64 - lin).exp()) as f32;
                }
                if t < t_len {
                    let o = t_len * m + (t - 1) * m;
                    for (d, &l) in ws.dlog_f[o..o + m].iter_mut().zip(&cache.log_f[o..o + m]) {
                        *d = (g_out * (l as f64 - lout).exp()) as f32;
                    }
                }
            }
            flows[i].backward(cache, &ws.dlog_f, &mut grads[i]);
        }
    }
    stats.loss = (sum_loss * inv_states) as f32;
    stats.terminal = (sum_term * inv_states) as f32;
    stats.non_terminal = ((sum_loss - sum_term) * inv_states) as f32;
    stats.mean_log_inflow = (sum_in * inv_states) as f32;
    stats.mean_log_outflow = (sum_out * inv_states) as f32;
    Ok(stats)
}

#[cfg(test)]
mod tests;
