//! The flow-matching loss of the module above ([`super`]): per state, the inflow (inverse
//! parents or the observed edge) against the outflow and the reward, the flow decomposition
//! over the agents, forward and backward in chunks of episodes on worker threads.

use rand::Rng;

use super::{
    check_inputs, log_integral, logaddexp, logsumexp, AgentSpec, Chunk, Inflow, LossConfig, LossStats, LossWorkspace, Objective, Parents, PhaseTimes, Worker,
    CHUNK_EPISODES,
};
use crate::batch::EpisodeData;
use crate::error::{Error, Result};
use crate::flow_net::{FlowCache, FlowNet};
use crate::sample::{fill_uniform, log_volume};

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
    crate::par::run(workers, ws.workers.iter_mut().zip(groups).collect(), run);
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
        let a = logaddexp(s.log_eps, log_in);
        let d = a - b;
        let (l, g_in) = (d * d, 2.0 * d * (log_in - a).exp() * s.inv_states);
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
            for (d, &l) in wk.dlog_f[range.clone()].iter_mut().zip(&cache.log_f[range]) {
                *d = (g_in * (l as f64 - lin).exp()) as f32;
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
