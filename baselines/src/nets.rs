//! The baselines' networks on the flow crate's [`Mlp`] (ReLU hidden layers, linear output):
//!
//! - [`Actor`]: mu_i(o) = low + (tanh(z) + 1) / 2 * (high - low), z = MLP(o) (the reference's
//!   `mlp_agent`/`rnn_agent` end in tanh; the affine map puts [-1, 1] onto the task's box).
//! - [`QNet`]: Q(x, a) = MLP([x; a]) with one output: a per-agent critic or utility
//!   Q_i(o_i, a_i) (x = o_i) or a centralised critic Q(s, a_1..a_N) (x = s, a = the joint action).
//! - [`input_grad`]: dL/d(input) of an [`Mlp`] (rows independent), the dQ/da the actors follow;
//!   `Mlp::backward` only accumulates parameter gradients.
//! - [`soft_update`]: theta' <- (1 - tau) theta' + tau theta (target networks).

use macfn_flow::mlp::{Mlp, MlpCache};
use rand_chacha::ChaCha8Rng;

/// MLP widths `[input, hidden..., output]`.
pub(crate) fn widths(input: usize, hidden: &[usize], output: usize) -> Vec<usize> {
    let mut s = vec![input];
    s.extend_from_slice(hidden);
    s.push(output);
    s
}

/// dL/d(input) (`n x in`) of `mlp` on rows `x` (`n x in`) given `dout = dL/d(output)`
/// (`n x out`): the forward pass again, then delta_{l-1} = (delta_l W_l) * 1[h_l > 0] down to
/// the input (no ReLU there).
pub fn input_grad(mlp: &Mlp, x: &[f32], dout: &[f32]) -> Vec<f32> {
    let sizes = mlp.sizes();
    let p = mlp.params();
    let layers = sizes.len() - 1;
    let n = x.len() / sizes[0];
    let mut offsets = Vec::with_capacity(layers);
    let mut off = 0;
    for l in 0..layers {
        offsets.push(off);
        off += sizes[l] * sizes[l + 1] + sizes[l + 1];
    }
    // acts[l] = input of layer l (post-ReLU for l > 0).
    let mut acts: Vec<Vec<f32>> = vec![x[..n * sizes[0]].to_vec()];
    for l in 0..layers - 1 {
        let (i, o) = (sizes[l], sizes[l + 1]);
        let (w, b) = p[offsets[l]..offsets[l] + o * i + o].split_at(o * i);
        let h = &acts[l];
        let mut y = vec![0.0f32; n * o];
        for r in 0..n {
            let row = &h[r * i..(r + 1) * i];
            for j in 0..o {
                let wj = &w[j * i..(j + 1) * i];
                let s: f32 = row.iter().zip(wj).map(|(a, b)| a * b).sum::<f32>() + b[j];
                y[r * o + j] = s.max(0.0);
            }
        }
        acts.push(y);
    }
    let mut delta = dout[..n * sizes[layers]].to_vec();
    for l in (0..layers).rev() {
        let (i, o) = (sizes[l], sizes[l + 1]);
        let w = &p[offsets[l]..offsets[l] + o * i];
        let mut prev = vec![0.0f32; n * i];
        for r in 0..n {
            let pr = &mut prev[r * i..(r + 1) * i];
            for j in 0..o {
                let d = delta[r * o + j];
                if d != 0.0 {
                    for (pk, wk) in pr.iter_mut().zip(&w[j * i..(j + 1) * i]) {
                        *pk += d * wk;
                    }
                }
            }
            if l > 0 {
                for (pk, h) in pr.iter_mut().zip(&acts[l][r * i..(r + 1) * i]) {
                    if *h <= 0.0 {
                        *pk = 0.0;
                    }
                }
            }
        }
        delta = prev;
    }
    delta
}

/// theta' <- (1 - tau) theta' + tau theta, parameter by parameter.
pub fn soft_update(target: &mut Mlp, online: &Mlp, tau: f32) {
    for (t, o) in target.params_mut().iter_mut().zip(online.params()) {
        *t = (1.0 - tau) * *t + tau * o;
    }
}

/// Deterministic actor mu_i(o) squashed into the action box.
#[derive(Debug, Clone, PartialEq)]
pub struct Actor {
    /// Lower corner of the action box.
    pub low: Vec<f32>,
    /// Upper corner of the action box.
    pub high: Vec<f32>,
    /// o -> z (pre-tanh), widths `[obs_dim, hidden..., act_dim]`.
    pub mlp: Mlp,
}

/// What [`Actor::forward`] keeps for [`Actor::backward`].
#[derive(Debug, Clone, Default)]
pub struct ActorCache {
    mlp: MlpCache,
    /// z (pre-tanh), `n x act_dim`.
    pub pre: Vec<f32>,
    /// tanh(z), `n x act_dim`, in [-1, 1].
    pub unit: Vec<f32>,
    /// The actions in the box, `n x act_dim`.
    pub actions: Vec<f32>,
}

impl Actor {
    /// New actor, PyTorch-default initialisation from `rng`.
    pub fn new(obs_dim: usize, low: &[f32], high: &[f32], hidden: &[usize], rng: &mut ChaCha8Rng) -> Self {
        Self { low: low.to_vec(), high: high.to_vec(), mlp: Mlp::new(&widths(obs_dim, hidden, low.len()), rng) }
    }
    /// Observation width.
    pub fn obs_dim(&self) -> usize {
        self.mlp.in_dim()
    }
    /// Action width.
    pub fn act_dim(&self) -> usize {
        self.low.len()
    }
    /// Hidden widths.
    pub fn hidden(&self) -> &[usize] {
        let s = self.mlp.sizes();
        &s[1..s.len() - 1]
    }

    /// Actions for observation rows `obs` (`n x obs_dim`), kept in `cache`.
    pub fn forward<'c>(&self, obs: &[f32], cache: &'c mut ActorCache) -> &'c [f32] {
        let ad = self.act_dim();
        let z = self.mlp.forward(obs, &mut cache.mlp);
        cache.pre.clear();
        cache.pre.extend_from_slice(z);
        cache.unit.clear();
        cache.unit.extend(z.iter().map(|z| z.tanh()));
        cache.actions.clear();
        for row in cache.unit.chunks_exact(ad) {
            for (k, u) in row.iter().enumerate() {
                cache.actions.push(self.low[k] + 0.5 * (u + 1.0) * (self.high[k] - self.low[k]));
            }
        }
        &cache.actions
    }

    /// Accumulate into `grads` the parameter gradient of a loss with `d_action = dL/da`,
    /// `d_unit = dL/d tanh(z)` (the action regulariser) and `d_pre = dL/dz` (the pre-tanh
    /// regulariser; empty = none), all `n x act_dim`, for the last forward.
    pub fn backward(&self, cache: &mut ActorCache, d_action: &[f32], d_unit: &[f32], d_pre: &[f32], grads: &mut [f32]) {
        let ad = self.act_dim();
        let dz: Vec<f32> = (0..cache.unit.len())
            .map(|e| {
                let k = e % ad;
                let u = cache.unit[e];
                (d_action[e] * 0.5 * (self.high[k] - self.low[k]) + d_unit[e]) * (1.0 - u * u) + d_pre.get(e).copied().unwrap_or(0.0)
            })
            .collect();
        self.mlp.backward(&mut cache.mlp, &dz, grads);
    }
}

/// Q(x, a) = MLP([x; a]), one output.
#[derive(Debug, Clone, PartialEq)]
pub struct QNet {
    /// Width of the non-action input (o_i, or s).
    pub x_dim: usize,
    /// Width of the action input (a_i, or the joint action).
    pub act_dim: usize,
    /// `[x; a] -> Q`, widths `[x_dim + act_dim, hidden..., 1]`.
    pub mlp: Mlp,
}

/// What [`QNet::forward`] keeps for the backward passes.
#[derive(Debug, Clone, Default)]
pub struct QCache {
    mlp: MlpCache,
    /// The rows `[x; a]` of the last forward.
    pub input: Vec<f32>,
}

impl QNet {
    /// New Q network, PyTorch-default initialisation from `rng`.
    pub fn new(x_dim: usize, act_dim: usize, hidden: &[usize], rng: &mut ChaCha8Rng) -> Self {
        Self { x_dim, act_dim, mlp: Mlp::new(&widths(x_dim + act_dim, hidden, 1), rng) }
    }
    /// Hidden widths.
    pub fn hidden(&self) -> &[usize] {
        let s = self.mlp.sizes();
        &s[1..s.len() - 1]
    }

    /// Q of rows `x` (`n x x_dim`) and `a` (`n x act_dim`).
    pub fn forward<'c>(&self, x: &[f32], a: &[f32], cache: &'c mut QCache) -> &'c [f32] {
        let (xd, ad) = (self.x_dim, self.act_dim);
        let n = a.len() / ad.max(1);
        cache.input.clear();
        for r in 0..n {
            cache.input.extend_from_slice(&x[r * xd..(r + 1) * xd]);
            cache.input.extend_from_slice(&a[r * ad..(r + 1) * ad]);
        }
        self.mlp.forward(&cache.input, &mut cache.mlp)
    }

    /// The `x` part of the first layer for rows `x` (`b x x_dim`), for [`QNet::forward_grouped`].
    pub fn x_pre(&self, x: &[f32]) -> Vec<f32> {
        self.mlp.shared_pre(x, self.x_dim)
    }

    /// Q of `group` candidate actions per row of `x` (CEM: one observation, many actions):
    /// the rows `[x(r / group); a(r)]`, `a` being `(b * group) x act_dim`, with `pre =
    /// x_pre(x)`, so the `x` part of the first layer is computed once per observation. The
    /// same Q as [`QNet::forward`] on the repeated rows up to float rounding; no gradients.
    pub fn forward_grouped<'c>(&self, pre: &[f32], a: &[f32], group: usize, cache: &'c mut QCache) -> &'c [f32] {
        cache.input.clear();
        self.mlp.forward_grouped(pre, a, group, &mut cache.mlp)
    }

    /// Accumulate into `grads` the parameter gradient for `dq = dL/dQ` (`n`), last forward.
    pub fn backward(&self, cache: &mut QCache, dq: &[f32], grads: &mut [f32]) {
        self.mlp.backward(&mut cache.mlp, dq, grads);
    }

    /// dL/da (`n x act_dim`) for `dq = dL/dQ` at the rows of the last [`QNet::forward`].
    pub fn action_grad(&self, cache: &QCache, dq: &[f32]) -> Vec<f32> {
        let (xd, ad) = (self.x_dim, self.act_dim);
        let full = input_grad(&self.mlp, &cache.input, dq);
        full.chunks_exact(xd + ad).flat_map(|row| row[xd..].iter().copied()).collect()
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::testing::{central_diff, close};
    use rand::{Rng, SeedableRng};

    #[test]
    fn input_grad_matches_finite_differences() {
        let mut rng = ChaCha8Rng::seed_from_u64(1);
        let mlp = Mlp::new(&[4, 7, 5, 2], &mut rng);
        let n = 3;
        let x: Vec<f32> = (0..n * 4).map(|_| rng.gen_range(-1.0..1.0)).collect();
        let c: Vec<f32> = (0..n * 2).map(|_| rng.gen_range(-1.0..1.0)).collect();
        let g = input_grad(&mlp, &x, &c);
        let mut cache = MlpCache::default();
        let loss = |x: &[f64]| -> f64 {
            let xf: Vec<f32> = x.iter().map(|&v| v as f32).collect();
            let mut cache = MlpCache::default();
            mlp.forward(&xf, &mut cache).iter().zip(&c).map(|(y, c)| f64::from(y * c)).sum()
        };
        let _ = mlp.forward(&x, &mut cache);
        let x64: Vec<f64> = x.iter().map(|&v| f64::from(v)).collect();
        for k in 0..x.len() {
            close(g[k], central_diff(&loss, &x64, k, 1e-3), &format!("input {k}"));
        }
    }

    #[test]
    fn actor_stays_in_box_and_backward_matches_finite_differences() {
        let mut rng = ChaCha8Rng::seed_from_u64(2);
        let (low, high) = (vec![-1.0, 0.5], vec![1.0, 2.0]);
        let actor = Actor::new(3, &low, &high, &[6, 5], &mut rng);
        let n = 4;
        let obs: Vec<f32> = (0..n * 3).map(|_| rng.gen_range(-2.0..2.0)).collect();
        let ca: Vec<f32> = (0..n * 2).map(|_| rng.gen_range(-1.0..1.0)).collect();
        let cu: Vec<f32> = (0..n * 2).map(|_| rng.gen_range(-1.0..1.0)).collect();
        let cz: Vec<f32> = (0..n * 2).map(|_| rng.gen_range(-1.0..1.0)).collect();
        let mut cache = ActorCache::default();
        let a = actor.forward(&obs, &mut cache).to_vec();
        for row in a.chunks(2) {
            assert!((-1.0..=1.0).contains(&row[0]) && (0.5..=2.0).contains(&row[1]), "{row:?}");
        }
        let mut g = vec![0.0; actor.mlp.params().len()];
        actor.backward(&mut cache, &ca, &cu, &cz, &mut g);
        // L = sum ca * a + sum cu * tanh(z) + sum cz * z.
        let loss = |p: &[f64]| -> f64 {
            let mut q = actor.clone();
            q.mlp.params_mut().iter_mut().zip(p).for_each(|(d, s)| *d = *s as f32);
            let mut c = ActorCache::default();
            q.forward(&obs, &mut c);
            c.actions.iter().zip(&ca).chain(c.unit.iter().zip(&cu)).chain(c.pre.iter().zip(&cz)).map(|(y, w)| f64::from(y * w)).sum()
        };
        let p64: Vec<f64> = actor.mlp.params().iter().map(|&v| f64::from(v)).collect();
        for k in 0..p64.len() {
            close(g[k], central_diff(&loss, &p64, k, 1e-3), &format!("actor param {k}"));
        }
    }

    #[test]
    fn q_action_grad_matches_finite_differences() {
        let mut rng = ChaCha8Rng::seed_from_u64(3);
        let q = QNet::new(3, 2, &[8, 8], &mut rng);
        let n = 5;
        let x: Vec<f32> = (0..n * 3).map(|_| rng.gen_range(-1.0..1.0)).collect();
        let a: Vec<f32> = (0..n * 2).map(|_| rng.gen_range(-1.0..1.0)).collect();
        let dq: Vec<f32> = (0..n).map(|_| rng.gen_range(-1.0..1.0)).collect();
        let mut cache = QCache::default();
        q.forward(&x, &a, &mut cache);
        let ga = q.action_grad(&cache, &dq);
        let loss = |a: &[f64]| -> f64 {
            let af: Vec<f32> = a.iter().map(|&v| v as f32).collect();
            let mut c = QCache::default();
            q.forward(&x, &af, &mut c).iter().zip(&dq).map(|(y, w)| f64::from(y * w)).sum()
        };
        let a64: Vec<f64> = a.iter().map(|&v| f64::from(v)).collect();
        for k in 0..a.len() {
            close(ga[k], central_diff(&loss, &a64, k, 1e-3), &format!("action {k}"));
        }
        // Grouped rows (each x with several actions) give the Q of the repeated rows.
        let group = a.len() / 2;
        let x0 = x[..3].repeat(group);
        let q1 = q.forward(&x0, &a, &mut cache).to_vec();
        let q2 = q.forward_grouped(&q.x_pre(&x[..3]), &a, group, &mut QCache::default()).to_vec();
        for (g, w) in q2.iter().zip(&q1) {
            assert!((g - w).abs() <= 1e-5 * (1.0 + w.abs()), "grouped {g} against {w}");
        }
    }
}
