//! Mixing the per-agent utilities Q_i into Q_tot (COVDN, COMIX, FACMAC).
//!
//! - VDN (Sunehag et al. 2018; reference `modules/mixers/vdn.py`): Q_tot = sum_i Q_i.
//! - QMIX (Rashid et al. 2018; reference `modules/mixers/qmix.py`, as FACMAC runs it), per state s:
//!   W_1 = |hyper_w_1(s)| (N x E), b_1 = hyper_b_1(s) (E), w_f = |hyper_w_final(s)| (E),
//!   V(s) = Linear-ReLU-Linear; hidden = ELU(q^T W_1 + b_1); Q_tot = hidden . w_f + V(s).
//!   hyper_w_1 and hyper_w_final are one linear layer (`hypernet_layers = 1`) or
//!   Linear-ReLU-Linear with `hypernet_embed` units (`hypernet_layers = 2`). The absolute values
//!   make dQ_tot/dQ_i >= 0 (monotonic), so each agent's argmax of Q_i is consistent with Q_tot's.
//!
//! Backward, with dy = dL/dQ_tot per row, pre = q^T W_1 + b_1, ELU'(x) = 1 (x > 0) or e^x:
//! dV = dy; d w_f = dy hidden * sign(raw w_f); d pre = dy |w_f| ELU'(pre); d b_1 = d pre;
//! d W_1[n, e] = q_n d pre_e sign(raw W_1); dq_n = sum_e |W_1[n, e]| d pre_e.

use macfn_flow::mlp::{Mlp, MlpCache};
use rand_chacha::ChaCha8Rng;

use crate::config::QmixConfig;

/// The QMIX mixer's four hypernetworks.
#[derive(Debug, Clone, PartialEq)]
pub struct Qmix {
    /// Agents N.
    pub n_agents: usize,
    /// Mixing embedding E.
    pub embed: usize,
    /// s -> raw W_1 (N * E, index n * E + e).
    pub hyper_w1: Mlp,
    /// s -> b_1 (E).
    pub hyper_b1: Mlp,
    /// s -> raw w_f (E).
    pub hyper_wf: Mlp,
    /// s -> V(s) (1).
    pub v: Mlp,
}

/// What [`Qmix::forward`] keeps for the backward pass.
#[derive(Debug, Clone, Default)]
pub struct QmixCache {
    caches: [MlpCache; 4],
    w1: Vec<f32>,
    wf: Vec<f32>,
    pre: Vec<f32>,
    hidden: Vec<f32>,
    qs: Vec<f32>,
}

fn elu(x: f32) -> f32 {
    if x > 0.0 {
        x
    } else {
        x.exp_m1()
    }
}

fn elu_grad(x: f32) -> f32 {
    if x > 0.0 {
        1.0
    } else {
        x.exp()
    }
}

fn sign(x: f32) -> f32 {
    if x > 0.0 {
        1.0
    } else if x < 0.0 {
        -1.0
    } else {
        0.0
    }
}

impl Qmix {
    /// New mixer for `n_agents` utilities and states of `state_dim`, PyTorch-default init.
    pub fn new(n_agents: usize, state_dim: usize, cfg: &QmixConfig, rng: &mut ChaCha8Rng) -> Self {
        let e = cfg.embed_dim;
        let hyper = |out: usize, rng: &mut ChaCha8Rng| {
            if cfg.hypernet_layers >= 2 {
                Mlp::new(&[state_dim, cfg.hypernet_embed, out], rng)
            } else {
                Mlp::new(&[state_dim, out], rng)
            }
        };
        let hyper_w1 = hyper(n_agents * e, rng);
        let hyper_wf = hyper(e, rng);
        let hyper_b1 = Mlp::new(&[state_dim, e], rng);
        let v = Mlp::new(&[state_dim, e, 1], rng);
        Self { n_agents, embed: e, hyper_w1, hyper_b1, hyper_wf, v }
    }

    /// The four networks, in the order of gradients and tensors: w1, b1, wf, v.
    pub fn mlps(&self) -> [&Mlp; 4] {
        [&self.hyper_w1, &self.hyper_b1, &self.hyper_wf, &self.v]
    }
    /// The four networks, mutable.
    pub fn mlps_mut(&mut self) -> [&mut Mlp; 4] {
        [&mut self.hyper_w1, &mut self.hyper_b1, &mut self.hyper_wf, &mut self.v]
    }

    /// Q_tot for rows of utilities `qs` (`b x N`) and states (`b x state_dim`).
    pub fn forward(&self, qs: &[f32], states: &[f32], cache: &mut QmixCache) -> Vec<f32> {
        let (n, e) = (self.n_agents, self.embed);
        let b = qs.len() / n;
        let [c0, c1, c2, c3] = &mut cache.caches;
        cache.w1.clear();
        cache.w1.extend_from_slice(self.hyper_w1.forward(states, c0));
        let b1 = self.hyper_b1.forward(states, c1);
        cache.wf.clear();
        cache.wf.extend_from_slice(self.hyper_wf.forward(states, c2));
        let v = self.v.forward(states, c3);
        cache.pre.resize(b * e, 0.0);
        cache.hidden.resize(b * e, 0.0);
        cache.qs.clear();
        cache.qs.extend_from_slice(&qs[..b * n]);
        let mut y = vec![0.0f32; b];
        for r in 0..b {
            let mut out = v[r];
            for k in 0..e {
                let mut pre = b1[r * e + k];
                for i in 0..n {
                    pre += qs[r * n + i] * cache.w1[r * n * e + i * e + k].abs();
                }
                let h = elu(pre);
                cache.pre[r * e + k] = pre;
                cache.hidden[r * e + k] = h;
                out += h * cache.wf[r * e + k].abs();
            }
            y[r] = out;
        }
        y
    }

    /// dL/dq (`b x N`) for `dy = dL/dQ_tot` (`b`) at the last forward; with `grads` (one per
    /// network, [`Qmix::mlps`] order) also accumulates the hypernetworks' parameter gradients.
    pub fn backward(&self, cache: &mut QmixCache, dy: &[f32], grads: Option<&mut [Vec<f32>]>) -> Vec<f32> {
        let (n, e) = (self.n_agents, self.embed);
        let b = dy.len();
        let mut dq = vec![0.0f32; b * n];
        let mut dw1 = vec![0.0f32; b * n * e];
        let mut db1 = vec![0.0f32; b * e];
        let mut dwf = vec![0.0f32; b * e];
        for r in 0..b {
            for k in 0..e {
                let wf = cache.wf[r * e + k];
                dwf[r * e + k] = dy[r] * cache.hidden[r * e + k] * sign(wf);
                let dpre = dy[r] * wf.abs() * elu_grad(cache.pre[r * e + k]);
                db1[r * e + k] = dpre;
                for i in 0..n {
                    let w = cache.w1[r * n * e + i * e + k];
                    dw1[r * n * e + i * e + k] = cache.qs[r * n + i] * dpre * sign(w);
                    dq[r * n + i] += w.abs() * dpre;
                }
            }
        }
        if let Some(g) = grads {
            let [c0, c1, c2, c3] = &mut cache.caches;
            self.hyper_w1.backward(c0, &dw1, &mut g[0]);
            self.hyper_b1.backward(c1, &db1, &mut g[1]);
            self.hyper_wf.backward(c2, &dwf, &mut g[2]);
            self.v.backward(c3, dy, &mut g[3]);
        }
        dq
    }
}

/// How the utilities are combined.
#[derive(Debug, Clone, PartialEq)]
pub enum Mixer {
    /// Q_tot = sum_i Q_i.
    Vdn,
    /// The monotonic state-conditioned mixer.
    Qmix(Box<Qmix>),
}

impl Mixer {
    /// Q_tot rows (`b`) from utilities (`b x N`) and states.
    pub fn forward(&self, qs: &[f32], states: &[f32], n_agents: usize, cache: &mut QmixCache) -> Vec<f32> {
        match self {
            Mixer::Vdn => qs.chunks_exact(n_agents).map(|r| r.iter().sum()).collect(),
            Mixer::Qmix(m) => m.forward(qs, states, cache),
        }
    }
    /// dL/dq for dL/dQ_tot (see [`Qmix::backward`]).
    pub fn backward(&self, cache: &mut QmixCache, dy: &[f32], n_agents: usize, grads: Option<&mut [Vec<f32>]>) -> Vec<f32> {
        match self {
            Mixer::Vdn => dy.iter().flat_map(|&d| std::iter::repeat_n(d, n_agents)).collect(),
            Mixer::Qmix(m) => m.backward(cache, dy, grads),
        }
    }
    /// The trained networks (none for VDN).
    pub fn mlps(&self) -> Vec<&Mlp> {
        match self {
            Mixer::Vdn => Vec::new(),
            Mixer::Qmix(m) => m.mlps().to_vec(),
        }
    }
    /// The trained networks, mutable.
    pub fn mlps_mut(&mut self) -> Vec<&mut Mlp> {
        match self {
            Mixer::Vdn => Vec::new(),
            Mixer::Qmix(m) => m.mlps_mut().into_iter().collect(),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::testing::{central_diff, close};
    use rand::{Rng, SeedableRng};

    fn setup(layers: usize) -> (Qmix, Vec<f32>, Vec<f32>, Vec<f32>) {
        let mut rng = ChaCha8Rng::seed_from_u64(10 + layers as u64);
        let cfg = QmixConfig { embed_dim: 4, hypernet_layers: layers, hypernet_embed: 5 };
        let m = Qmix::new(3, 4, &cfg, &mut rng);
        let b = 6;
        let qs: Vec<f32> = (0..b * 3).map(|_| rng.gen_range(-2.0..2.0)).collect();
        let s: Vec<f32> = (0..b * 4).map(|_| rng.gen_range(-1.0..1.0)).collect();
        let c: Vec<f32> = (0..b).map(|_| rng.gen_range(-1.0..1.0)).collect();
        (m, qs, s, c)
    }

    #[test]
    fn qmix_gradients_match_finite_differences() {
        for layers in [1, 2] {
            let (m, qs, s, c) = setup(layers);
            let mut cache = QmixCache::default();
            m.forward(&qs, &s, &mut cache);
            let mut grads: Vec<Vec<f32>> = m.mlps().iter().map(|p| vec![0.0; p.params().len()]).collect();
            let dq = m.backward(&mut cache, &c, Some(&mut grads));
            // L = sum_r c_r Q_tot,r; in the utilities ...
            let lq = |q: &[f64]| -> f64 {
                let qf: Vec<f32> = q.iter().map(|&v| v as f32).collect();
                m.forward(&qf, &s, &mut QmixCache::default()).iter().zip(&c).map(|(y, w)| f64::from(y * w)).sum()
            };
            let q64: Vec<f64> = qs.iter().map(|&v| f64::from(v)).collect();
            for k in 0..qs.len() {
                close(dq[k], central_diff(&lq, &q64, k, 1e-3), &format!("layers {layers}: dQtot/dq {k}"));
            }
            // ... and in every hypernetwork parameter.
            for net in 0..4 {
                let lp = |p: &[f64]| -> f64 {
                    let mut mm = m.clone();
                    mm.mlps_mut()[net].params_mut().iter_mut().zip(p).for_each(|(d, v)| *d = *v as f32);
                    mm.forward(&qs, &s, &mut QmixCache::default()).iter().zip(&c).map(|(y, w)| f64::from(y * w)).sum()
                };
                let p64: Vec<f64> = m.mlps()[net].params().iter().map(|&v| f64::from(v)).collect();
                for k in 0..p64.len() {
                    close(grads[net][k], central_diff(&lp, &p64, k, 1e-3), &format!("layers {layers}: hypernet {net} param {k}"));
                }
            }
        }
    }

    #[test]
    fn qmix_is_monotonic_in_every_utility() {
        let (m, qs, s, _) = setup(2);
        let mut cache = QmixCache::default();
        m.forward(&qs, &s, &mut cache);
        let dq = m.backward(&mut cache, &[1.0; 6], None);
        assert!(dq.iter().all(|&d| d >= 0.0), "{dq:?}");
        let vdn = Mixer::Vdn;
        assert_eq!(vdn.forward(&[1.0, 2.0, 3.0, 4.0], &[], 2, &mut cache), vec![3.0, 7.0]);
        assert_eq!(vdn.backward(&mut cache, &[0.5, 2.0], 2, None), vec![0.5, 0.5, 2.0, 2.0]);
    }
}
