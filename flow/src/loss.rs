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
//! the first step unconstrained when the start state is fixed (issue 13).
//!
//! [`Inflow::ObservedEdge`] constrains F(s, a) only at the actions that were taken; the greedy
//! argmax over K candidates then lands where nothing was trained. [`Inflow::ParentEdges`] adds,
//! per state, the K_hat virtual edges of uniform actions into it: the parent p_k = G(o_t, a_k)
//! with a_k leads to s_t as the observed edge does, and the same solution (edge flow = the
//! child's outflow, for every edge) gives
//!   loss_t = (1 / M_in) sum over the M_in = K_hat + 1 edges e into s_t of
//!            ( logaddexp(log eps, sum_i log F_i(e)) - logaddexp(log eps, log Out(s_t)) )^2,
//! with the agents' k-th parents and actions forming the k-th joint edge. A parent that is
//! never visited (every p_k at t = 1 with a fixed start) still gets the right value there:
//! F(p, a) = Out(child(p, a)) holds for any p; only errors of G bias it.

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

/// How the inflow of a state is estimated.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, serde::Serialize, serde::Deserialize)]
pub enum Inflow {
    /// The paper's: the integral over K_hat uniform actions a of F(G(o_t, a), a), parents from
    /// the inverse networks (plus the observed edge with `include_observed`).
    #[default]
    InverseParents,
    /// The observed edge alone, F(o_{t-1}, a_{t-1}): the exact parent (see the module doc).
    ObservedEdge,
    /// Every edge into s_t matched to Out(s_t) on its own: the observed edge and the K_hat
    /// edges (G(o_t, a_k), a_k) of uniform actions through the inverse networks, one equation
    /// per edge (see the module doc). The observed edge's target, with the shape of F(s, .)
    /// also trained at uniform actions, which greedy acting reads.
    ParentEdges,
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
    /// [`Inflow::ParentEdges`]: dL/d(sum_i log F_i) per inflow edge row, `T * m_in`.
    g_edge: Vec<f64>,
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

/// Shapes and constants shared by all episodes of one call.
struct Setup<'a> {
    specs: &'a [AgentSpec],
    flows: &'a [FlowNet],
    cfg: &'a LossConfig,
    k_hat: usize,
    m: usize,
    /// Uniform inflow samples per state (K_hat, or 0 with [`Inflow::ObservedEdge`]).
    k_in: usize,
    /// Inflow rows per state (k_in plus the observed edge where it is used).
    m_in: usize,
    log_eps: f64,
    inv_states: f64,
    /// log mu(A^i) per agent.
    log_volumes: Vec<f64>,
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

/// Compute the loss over `episodes` and add its gradient (w.r.t. each agent's flow
/// parameters) into `grads[i]`. Episodes are validated first. Uses
/// `cfg.threads` threads; the result does not depend on that number.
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
    let t0 = std::time::Instant::now();
    let threads = cfg.threads.max(1);
    let n_agents = specs.len();
    check_inputs(specs, flows, episodes, cfg, grads)?;
    if cfg.objective != Objective::FlowMatching {
        return Err(Error::Config(format!("flow_matching_loss called with objective {:?}", cfg.objective)));
    }
    let dims: Vec<(usize, usize)> = specs.iter().map(|s| (s.obs_dim, s.act_dim)).collect();
    let total_states: usize = episodes.iter().map(|e| e.len()).sum();
    ws.times = PhaseTimes::default();
    if total_states == 0 {
        return Ok(LossStats::default());
    }
    let k_hat = cfg.k_hat(n_agents);
    let m = k_hat + usize::from(cfg.include_observed);
    let (k_in, m_in) = match cfg.inflow {
        Inflow::InverseParents => (k_hat, m),
        Inflow::ObservedEdge => (0, 1),
        Inflow::ParentEdges => (k_hat, k_hat + 1),
    };
    let setup = Setup {
        specs,
        flows,
        cfg,
        k_hat,
        m,
        k_in,
        m_in,
        log_eps: (cfg.eps as f64).ln(),
        inv_states: 1.0 / total_states as f64,
        log_volumes: specs.iter().map(|s| log_volume(&s.action_low, &s.action_high)).collect(),
    };

    // 1. Uniform samples, in the RNG order of one sequential pass: per episode, per agent,
    //    the inflow actions (T * K_hat) then the outflow actions ((T-1) * K_hat).
    ws.u_in.resize_with(n_agents, Vec::new);
    ws.u_out.resize_with(n_agents, Vec::new);
    ws.parents.resize_with(n_agents, Vec::new);
    for (i, &(_, ad)) in dims.iter().enumerate() {
        let rows_in: usize = episodes.iter().map(|e| e.len() * k_in).sum();
        let rows_out: usize = episodes.iter().map(|e| (e.len() - 1) * k_hat).sum();
        ws.u_in[i].resize(rows_in * ad, 0.0);
        ws.u_out[i].resize(rows_out * ad, 0.0);
    }
    let mut off_in = vec![0usize; n_agents];
    let mut off_out = vec![0usize; n_agents];
    for ep in episodes {
        let t_len = ep.len();
        for i in 0..n_agents {
            let (spec, ad) = (&specs[i], dims[i].1);
            let a = t_len * k_in * ad;
            fill_uniform(&spec.action_low, &spec.action_high, &mut ws.u_in[i][off_in[i]..off_in[i] + a], rng);
            off_in[i] += a;
            let b = (t_len - 1) * k_hat * ad;
            fill_uniform(&spec.action_low, &spec.action_high, &mut ws.u_out[i][off_out[i]..off_out[i] + b], rng);
            off_out[i] += b;
        }
    }
    let t1 = std::time::Instant::now();
    ws.times.sampling = (t1 - t0).as_secs_f64();

    // 2. Parents of every inflow sample, one batched call per agent.
    for i in 0..n_agents {
        ws.o_next.clear();
        ws.parents[i].clear();
        if k_in == 0 {
            continue;
        }
        for ep in episodes {
            for o in &ep.obs[i][1..] {
                for _ in 0..k_in {
                    ws.o_next.extend_from_slice(o);
                }
            }
        }
        parents.parents_threads(i, &ws.o_next, &ws.u_in[i], &mut ws.parents[i], threads)?;
        crate::error::check_len("parents (rows * obs_dim)", ws.o_next.len(), ws.parents[i].len())?;
    }
    let t2 = std::time::Instant::now();
    ws.times.parents = (t2 - t1).as_secs_f64();

    // 3. Chunks of episodes on `threads` workers (worker w takes chunks w, w + threads, ...).
    let n_chunks = episodes.len().div_ceil(CHUNK_EPISODES);
    ws.chunks.resize_with(n_chunks, Chunk::default);
    for c in &mut ws.chunks {
        c.grads.resize_with(n_agents, Vec::new);
        for (g, f) in c.grads.iter_mut().zip(flows) {
            g.clear();
            g.resize(f.mlp.params().len(), 0.0);
        }
        c.sums = [0.0; 4];
    }
    // Sample offsets (in rows) of every episode.
    let mut starts = Vec::with_capacity(episodes.len());
    let (mut ri, mut ro) = (0usize, 0usize);
    for ep in episodes {
        starts.push((ri, ro));
        ri += ep.len() * k_in;
        ro += (ep.len() - 1) * k_hat;
    }
    let workers = threads.clamp(1, n_chunks);
    ws.workers.resize_with(workers, Worker::default);
    for w in &mut ws.workers {
        w.times = [0.0; 4];
    }
    let shared = (&ws.u_in, &ws.u_out, &ws.parents);
    let mut groups: Vec<Vec<(usize, &mut Chunk)>> = (0..workers).map(|_| Vec::new()).collect();
    for (c, chunk) in ws.chunks.iter_mut().enumerate() {
        groups[c % workers].push((c, chunk));
    }
    let run = |(worker, group): (&mut Worker, Vec<(usize, &mut Chunk)>)| {
        for (c, chunk) in group {
            let lo = c * CHUNK_EPISODES;
            let hi = (lo + CHUNK_EPISODES).min(episodes.len());
            for e in lo..hi {
                episode_pass(&setup, &episodes[e], starts[e], shared, worker, chunk);
            }
        }
    };
    let jobs = ws.workers.iter_mut().zip(groups);
    if workers == 1 {
        jobs.for_each(run);
    } else {
        use rayon::prelude::*;
        let jobs: Vec<_> = jobs.collect();
        crate::par::pool(workers).install(|| jobs.into_par_iter().for_each(run));
    }
    let t3 = std::time::Instant::now();
    let busy: [f64; 4] = ws.workers.iter().fold([0.0; 4], |mut a, w| {
        (0..4).for_each(|k| a[k] += w.times[k]);
        a
    });
    let total: f64 = busy.iter().sum::<f64>().max(1e-12);
    let wall = (t3 - t2).as_secs_f64();
    ws.times.fill = wall * busy[0] / total;
    ws.times.forward = wall * busy[1] / total;
    ws.times.loss = wall * busy[2] / total;
    ws.times.backward = wall * busy[3] / total;

    // 4. Sum the chunks in order.
    let mut sums = [0.0f64; 4];
    for c in &ws.chunks {
        for (g, cg) in grads.iter_mut().zip(&c.grads) {
            for (a, b) in g.iter_mut().zip(cg) {
                *a += b;
            }
        }
        (0..4).for_each(|k| sums[k] += c.sums[k]);
    }
    ws.times.reduce = t3.elapsed().as_secs_f64();
    let [sum_loss, sum_term, sum_in, sum_out] = sums;
    let inv_states = setup.inv_states;
    Ok(LossStats {
        states: total_states,
        loss: (sum_loss * inv_states) as f32,
        terminal: (sum_term * inv_states) as f32,
        non_terminal: ((sum_loss - sum_term) * inv_states) as f32,
        mean_log_inflow: (sum_in * inv_states) as f32,
        mean_log_outflow: (sum_out * inv_states) as f32,
    })
}

/// Per agent: inflow uniform actions, outflow uniform actions, parents (all episodes).
type Samples<'a> = (&'a Vec<Vec<f32>>, &'a Vec<Vec<f32>>, &'a Vec<Vec<f32>>);

/// Forward, loss and backward of one episode; gradients and sums into `chunk`.
fn episode_pass(
    s: &Setup<'_>,
    ep: &EpisodeData,
    (start_in, start_out): (usize, usize),
    (u_in, u_out, parents): Samples<'_>,
    wk: &mut Worker,
    chunk: &mut Chunk,
) {
    let n_agents = s.specs.len();
    let (k_hat, m, k_in, m_in) = (s.k_hat, s.m, s.k_in, s.m_in);
    let in_edge = m_in > k_in;
    let t_len = ep.len();
    wk.caches.resize_with(n_agents, FlowCache::default);
    wk.lse.resize_with(n_agents, Vec::new);
    let mut clock = std::time::Instant::now();
    let mut lap = |slot: usize, times: &mut [f64; 4]| {
        let now = std::time::Instant::now();
        times[slot] += (now - clock).as_secs_f64();
        clock = now;
    };
    // Rows per agent: T*m_in inflow rows, then (T-1)*m outflow rows.
    for i in 0..n_agents {
        let (od, ad) = (s.specs[i].obs_dim, s.specs[i].act_dim);
        let obs = &ep.obs[i];
        let acts = &ep.actions[i];
        let u_in = &u_in[i][start_in * ad..];
        let u_out = &u_out[i][start_out * ad..];
        let par = &parents[i][start_in * od..];
        let n_rows = t_len * m_in + (t_len - 1) * m;
        let w = od + ad;
        let cache = &mut wk.caches[i];
        let x = s.flows[i].input_mut(cache, n_rows);
        let mut r = 0;
        for t in 1..=t_len {
            for k in 0..k_in {
                let src = (t - 1) * k_in + k;
                let row = &mut x[r * w..(r + 1) * w];
                row[..od].copy_from_slice(&par[src * od..(src + 1) * od]);
                row[od..].copy_from_slice(&u_in[src * ad..(src + 1) * ad]);
                r += 1;
            }
            if in_edge {
                let row = &mut x[r * w..(r + 1) * w];
                row[..od].copy_from_slice(&obs[t - 1]);
                row[od..].copy_from_slice(&acts[t - 1]);
                r += 1;
            }
        }
        for t in 1..t_len {
            for k in 0..k_hat {
                let src = (t - 1) * k_hat + k;
                let row = &mut x[r * w..(r + 1) * w];
                row[..od].copy_from_slice(&obs[t]);
                row[od..].copy_from_slice(&u_out[src * ad..(src + 1) * ad]);
                r += 1;
            }
            if s.cfg.include_observed {
                let row = &mut x[r * w..(r + 1) * w];
                row[..od].copy_from_slice(&obs[t]);
                row[od..].copy_from_slice(&acts[t]);
                r += 1;
            }
        }
        debug_assert_eq!(r, n_rows);
        lap(0, &mut wk.times);
        let log_f = s.flows[i].forward_cached(cache);
        lap(1, &mut wk.times);
        let lse = &mut wk.lse[i];
        lse.clear();
        let log_vol = s.log_volumes[i];
        for t in 1..=t_len {
            let block = &log_f[(t - 1) * m_in..t * m_in];
            // The observed edge alone is the inflow itself, not a Monte Carlo integral.
            let lin = if k_in == 0 { logsumexp(block) } else { log_integral(block, log_vol) };
            let lout = if t < t_len {
                let o = t_len * m_in + (t - 1) * m;
                log_integral(&log_f[o..o + m], log_vol)
            } else {
                f64::NEG_INFINITY
            };
            lse.push((lin, lout));
        }
        lap(2, &mut wk.times);
    }
    // Per-state loss and the gradient w.r.t. the summed logs.
    wk.g.clear();
    let per_edge = s.cfg.inflow == Inflow::ParentEdges;
    wk.g_edge.clear();
    wk.g_edge.resize(if per_edge { t_len * m_in } else { 0 }, 0.0);
    for t in 1..=t_len {
        // The flow decomposition: log of the product over agents of their integrals.
        let log_in: f64 = (0..n_agents).map(|i| wk.lse[i][t - 1].0).sum();
        let log_r = (ep.rewards[t - 1] as f64).ln();
        let (log_out, s_out) = if t < t_len {
            let so: f64 = (0..n_agents).map(|i| wk.lse[i][t - 1].1).sum();
            (logaddexp(log_r, so), so)
        } else {
            (log_r, f64::NEG_INFINITY)
        };
        let b = logaddexp(s.log_eps, log_out);
        // (loss of the state, mean log(eps + In), the d that drives the outflow's gradient)
        let (l, a, d, g_in) = if per_edge {
            let (mut l, mut a_mean, mut d_mean) = (0.0, 0.0, 0.0);
            let w = 1.0 / m_in as f64;
            for k in 0..m_in {
                let row = (t - 1) * m_in + k;
                let joint: f64 = (0..n_agents).map(|i| f64::from(wk.caches[i].log_f[row])).sum();
                let a = logaddexp(s.log_eps, joint);
                let d = a - b;
                l += w * d * d;
                a_mean += w * a;
                d_mean += w * d;
                wk.g_edge[row] = 2.0 * w * d * (joint - a).exp() * s.inv_states;
            }
            (l, a_mean, d_mean, 0.0)
        } else {
            let a = logaddexp(s.log_eps, log_in);
            let d = a - b;
            (d * d, a, d, 2.0 * d * (log_in - a).exp() * s.inv_states)
        };
        chunk.sums[0] += l;
        if t == t_len {
            chunk.sums[1] += l;
        }
        chunk.sums[2] += a;
        chunk.sums[3] += b;
        let g_out = if t < t_len { -2.0 * d * (log_out - b).exp() * (s_out - log_out).exp() * s.inv_states } else { 0.0 };
        wk.g.push((g_in, g_out));
    }
    // Back to each row: d(log_integral)/d(log F_k) = softmax weight
    // exp(log F_k - logsumexp), where logsumexp = log_integral - log mu(A^i) + log M.
    let log_m = (m as f64).ln();
    for i in 0..n_agents {
        let unscale = log_m - s.log_volumes[i];
        let unscale_in = if k_in == 0 { 0.0 } else { unscale };
        let cache = &mut wk.caches[i];
        wk.dlog_f.clear();
        wk.dlog_f.resize(cache.log_f.len(), 0.0);
        for t in 1..=t_len {
            let (g_in, g_out) = wk.g[t - 1];
            let (lin, lout) = (wk.lse[i][t - 1].0 + unscale_in, wk.lse[i][t - 1].1 + unscale);
            let range = (t - 1) * m_in..t * m_in;
            if per_edge {
                for (d, &g) in wk.dlog_f[range.clone()].iter_mut().zip(&wk.g_edge[range]) {
                    *d = g as f32;
                }
            } else {
                for (d, &l) in wk.dlog_f[range.clone()].iter_mut().zip(&cache.log_f[range]) {
                    *d = (g_in * (l as f64 - lin).exp()) as f32;
                }
            }
            if t < t_len {
                let o = t_len * m_in + (t - 1) * m;
                for (d, &l) in wk.dlog_f[o..o + m].iter_mut().zip(&cache.log_f[o..o + m]) {
                    *d = (g_out * (l as f64 - lout).exp()) as f32;
                }
            }
        }
        lap(2, &mut wk.times);
        s.flows[i].backward(cache, &wk.dlog_f, &mut chunk.grads[i]);
        lap(3, &mut wk.times);
    }
}

mod balance;
pub use balance::trajectory_balance_loss;

#[cfg(test)]
mod tests;
