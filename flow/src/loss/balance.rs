//! Trajectory balance (Malkin et al. 2022; for continuous GFlowNets Lahlou et al. 2023), the
//! objective behind [`Objective::TrajectoryBalance`], with the flow decomposition:
//!
//!   log P_F(tau) = sum_i sum_{t<T} [ log F_i(o_t^i, a_t^i) - log int F_i(o_t^i, .) ],
//!   a(tau)       = log P_F(tau) - log(eps + R(s_T)),
//!   loss         = mean_tau ( log Z + a(tau) )^2 at the batch's best log Z = -mean_tau a(tau),
//!                = the batch variance of a(tau)  (the log-variance / "VarGrad" form).
//!
//! Each agent's policy is its flow network normalised over its box, pi_i(a | o) = F_i(o, a) /
//! int F_i(o, .), the density that flow sampling (K uniform candidates, one drawn in
//! proportion to F) approaches as K grows; the integral is the Monte Carlo estimate of
//! [`log_integral`] over K_hat uniform actions (plus the taken one with `include_observed`).
//! The backward policy is the trivial one of the tree of action sequences, so a zero loss
//! means P_F(tau) = (eps + R(tau)) / Z for every action sequence: uniform action sequences
//! weighted by R, the target `macfn eval` measures and the solution of
//! [`Inflow::ObservedEdge`] flow matching. Unlike flow matching, every update sees the
//! terminal reward at every step of the episode instead of passing it back one step per
//! update, and no inverse network is used.
//!
//! log Z is not a learned parameter: for a batch the TB loss is minimised in log Z in closed
//! form, which leaves the variance of a(tau) (Richter et al. 2020; Malkin et al. 2023). Its
//! gradient equals trajectory balance's at that log Z, so nothing has to be checkpointed
//! besides the networks and no learning rate of Z has to be tuned; a batch needs at least two
//! episodes. Intermediate rewards must be zero: the tasks are fixed-horizon with the reward
//! at the last step.

use rand::Rng;

use super::{log_integral, AgentSpec, LossConfig, LossStats, LossWorkspace, Objective, CHUNK_EPISODES};
use crate::batch::EpisodeData;
use crate::error::{Error, Result};
use crate::flow_net::{FlowCache, FlowNet};
use crate::sample::{fill_uniform, log_volume};

/// One episode's networks activations and results, kept from the forward to the backward pass.
#[derive(Debug, Default)]
pub(super) struct Slot {
    caches: Vec<FlowCache>,
    /// a(tau) = log P_F(tau) - log(eps + R).
    a: f64,
    log_r: f64,
    dlog_f: Vec<f32>,
}

/// The trajectory-balance loss of `episodes` (see the module doc); its gradient w.r.t. each
/// agent's flow parameters is added into `grads[i]`. `LossStats`: `states` counts episodes,
/// `mean_log_inflow` is the mean of log Z + log P_F(tau), `mean_log_outflow` the mean of
/// log(eps + R), `terminal` = `loss`.
#[allow(clippy::too_many_arguments)]
pub fn trajectory_balance_loss(
    specs: &[AgentSpec],
    flows: &[FlowNet],
    episodes: &[EpisodeData],
    cfg: &LossConfig,
    rng: &mut impl Rng,
    ws: &mut LossWorkspace,
    grads: &mut [Vec<f32>],
) -> Result<LossStats> {
    let t0 = std::time::Instant::now();
    super::check_inputs(specs, flows, episodes, cfg, grads)?;
    if cfg.objective != Objective::TrajectoryBalance {
        return Err(Error::Config(format!("trajectory_balance_loss called with objective {:?}", cfg.objective)));
    }
    ws.times = Default::default();
    let n_agents = specs.len();
    let nonempty = episodes.iter().filter(|e| !e.is_empty()).count();
    if nonempty == 0 {
        return Ok(LossStats::default());
    }
    if nonempty < 2 {
        return Err(Error::Config("trajectory balance fits log Z to the batch: it needs at least 2 non-empty episodes per batch".into()));
    }
    for (e, ep) in episodes.iter().enumerate() {
        let t_len = ep.len();
        if let Some((t, r)) = ep.rewards.iter().take(t_len.saturating_sub(1)).enumerate().find(|(_, &r)| r != 0.0) {
            return Err(Error::Config(format!(
                "episode {e}: reward {r} at step {} of {t_len}; trajectory balance needs the reward at the last step only (use flow matching for rewards along the way)",
                t + 1
            )));
        }
    }
    let k_hat = cfg.k_hat(n_agents);
    let m = k_hat + 1;
    let m_int = if cfg.include_observed { m } else { k_hat };
    let log_eps = f64::from(cfg.eps).ln();
    let log_volumes: Vec<f64> = specs.iter().map(|s| log_volume(&s.action_low, &s.action_high)).collect();

    // Uniform samples in the RNG order of one sequential pass: per episode, per agent, T * K_hat.
    ws.u_out.resize_with(n_agents, Vec::new);
    let mut starts = Vec::with_capacity(episodes.len());
    let mut rows = 0;
    for ep in episodes {
        starts.push(rows);
        rows += ep.len() * k_hat;
    }
    for (i, s) in specs.iter().enumerate() {
        ws.u_out[i].resize(rows * s.act_dim, 0.0);
    }
    for (ep, &start) in episodes.iter().zip(&starts) {
        for (i, s) in specs.iter().enumerate() {
            let ad = s.act_dim;
            fill_uniform(&s.action_low, &s.action_high, &mut ws.u_out[i][start * ad..(start + ep.len() * k_hat) * ad], rng);
        }
    }
    let t1 = std::time::Instant::now();
    ws.times.sampling = (t1 - t0).as_secs_f64();

    // Forward: a(tau) of every episode, activations kept per episode.
    ws.slots.resize_with(episodes.len(), Slot::default);
    let u = &ws.u_out;
    let forward = |(e, slot): (usize, &mut Slot)| {
        let ep = &episodes[e];
        let t_len = ep.len();
        slot.caches.resize_with(n_agents, FlowCache::default);
        let mut log_pf = 0.0;
        for i in 0..n_agents {
            let (od, ad) = (specs[i].obs_dim, specs[i].act_dim);
            let w = od + ad;
            let cache = &mut slot.caches[i];
            let x = flows[i].input_mut(cache, t_len * m);
            for t in 0..t_len {
                for k in 0..m {
                    let row = &mut x[(t * m + k) * w..(t * m + k + 1) * w];
                    row[..od].copy_from_slice(&ep.obs[i][t]);
                    if k < k_hat {
                        let src = starts[e] + t * k_hat + k;
                        row[od..].copy_from_slice(&u[i][src * ad..(src + 1) * ad]);
                    } else {
                        row[od..].copy_from_slice(&ep.actions[i][t]);
                    }
                }
            }
            let log_f = flows[i].forward_cached(cache);
            for t in 0..t_len {
                let block = &log_f[t * m..(t + 1) * m];
                log_pf += f64::from(block[k_hat]) - log_integral(&block[..m_int], log_volumes[i]);
            }
        }
        slot.log_r = super::logaddexp(log_eps, f64::from(ep.rewards.last().copied().unwrap_or(0.0)).ln());
        slot.a = if t_len == 0 { f64::NAN } else { log_pf - slot.log_r };
    };
    let threads = cfg.threads.max(1);
    crate::par::run(threads, ws.slots.iter_mut().enumerate().collect(), forward);
    let t2 = std::time::Instant::now();
    ws.times.forward = (t2 - t1).as_secs_f64();

    let a_mean = ws.slots[..episodes.len()].iter().zip(episodes).filter(|(_, e)| !e.is_empty()).map(|(s, _)| s.a).sum::<f64>() / nonempty as f64;
    let inv = 1.0 / nonempty as f64;

    // Backward, per chunk of episodes, summed in order (independent of the thread count).
    let n_chunks = episodes.len().div_ceil(CHUNK_EPISODES);
    ws.chunks.resize_with(n_chunks, Default::default);
    for c in &mut ws.chunks[..n_chunks] {
        c.grads.resize_with(n_agents, Vec::new);
        for (g, f) in c.grads.iter_mut().zip(flows) {
            g.clear();
            g.resize(f.mlp.params().len(), 0.0);
        }
        c.sums = [0.0; 4];
    }
    let backward = |(slots, chunk): (&mut [Slot], &mut super::Chunk)| {
        for slot in slots.iter_mut().filter(|s| !s.a.is_nan()) {
            let d = slot.a - a_mean;
            chunk.sums[0] += d * d * inv;
            chunk.sums[2] += (slot.a - a_mean + slot.log_r) * inv;
            chunk.sums[3] += slot.log_r * inv;
            let g = 2.0 * d * inv;
            for i in 0..n_agents {
                let cache = &mut slot.caches[i];
                let t_len = cache.log_f.len() / m;
                slot.dlog_f.clear();
                slot.dlog_f.resize(cache.log_f.len(), 0.0);
                for t in 0..t_len {
                    let block = &cache.log_f[t * m..(t + 1) * m];
                    let lse = super::logsumexp(&block[..m_int]);
                    let dl = &mut slot.dlog_f[t * m..(t + 1) * m];
                    // d log_integral / d log F_k = softmax weight over the integral's rows.
                    for k in 0..m_int {
                        dl[k] = (-g * (f64::from(block[k]) - lse).exp()) as f32;
                    }
                    dl[k_hat] += g as f32;
                }
                flows[i].backward(cache, &slot.dlog_f, &mut chunk.grads[i]);
            }
        }
    };
    let jobs: Vec<_> = ws.slots[..episodes.len()].chunks_mut(CHUNK_EPISODES).zip(ws.chunks.iter_mut()).collect();
    crate::par::run(threads, jobs, backward);
    ws.times.backward = t2.elapsed().as_secs_f64();

    let t3 = std::time::Instant::now();
    let mut sums = [0.0f64; 4];
    for c in &ws.chunks[..n_chunks] {
        for (g, cg) in grads.iter_mut().zip(&c.grads) {
            for (a, b) in g.iter_mut().zip(cg) {
                *a += b;
            }
        }
        (0..4).for_each(|k| sums[k] += c.sums[k]);
    }
    ws.times.reduce = t3.elapsed().as_secs_f64();
    Ok(LossStats {
        loss: sums[0] as f32,
        terminal: sums[0] as f32,
        non_terminal: 0.0,
        mean_log_inflow: sums[2] as f32,
        mean_log_outflow: sums[3] as f32,
        states: nonempty,
    })
}
