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

/// Q(x, a) of `group` candidate actions per observation, as the CEM asks it, from a
/// [`QNet`]'s weights (load them with [`CandidateQ::load`]): the same Q as
/// [`QNet::forward_grouped`] up to float rounding.
///
/// - Several action dimensions: [`QNet::forward_grouped`] itself.
/// - One action dimension (the sweep): z1_j(a) = p_j + w_j a (p = the observation's part of
///   layer 0, [`QNet::x_pre`]) is linear in the scalar a, so layer 1's pre-activation
///   z2(a) = b1 + sum_{j: z1_j(a) > 0} W1[:, j] (p_j + w_j a) = c0 + a c1 is linear between
///   the breakpoints t_j = -p_j / w_j. With an observation's samples in ascending order, c0
///   and c1 are built once at the first sample and updated by one column of W1 at each
///   breakpoint passed: about (h1 + breakpoints) * h2 products per observation instead of
///   group * h1 * h2. Layers 2.. run on ReLU(z2) as their own [`Mlp`].
#[derive(Debug, Clone, Default)]
pub struct CandidateQ {
    path: Option<Path>,
}

/// How [`CandidateQ`] evaluates.
#[derive(Debug, Clone)]
enum Path {
    /// [`QNet::forward_grouped`] of this copy of the net.
    Grouped(Box<QNet>),
    /// The sweep.
    Sweep(Box<Sweep>),
}

/// The weights of [`CandidateQ`]'s sweep (one action dimension, two layers or more).
#[derive(Debug, Clone, Default)]
struct Sweep {
    /// Layer 0's action column, `h1`.
    w: Vec<f32>,
    /// W1 transposed, `h1 x h2`: row j is column j of W1.
    w1t: Vec<f32>,
    /// Layer 1's bias.
    b1: Vec<f32>,
    /// Layer 1 without its bias, `h1 -> h2`, for c0 and c1 at the first samples.
    lin: Option<Mlp>,
    /// Layers 2.. as their own MLP; none when layer 1 is the output.
    rest: Option<Mlp>,
}

/// [`CandidateQ`]'s per-thread buffers.
#[derive(Debug, Clone, Default)]
pub struct CandidateCache {
    grouped: QCache,
    lin: MlpCache,
    rest: MlpCache,
    out: Vec<f32>,
    c0: Vec<f32>,
    c1: Vec<f32>,
    active: Vec<bool>,
    order: Vec<usize>,
    cross: Vec<(f32, usize)>,
}

/// Work for [`simd`]; `run` must be `#[inline(always)]`, so that it is compiled into
/// [`simd`]'s function for AVX2 (a closure would stay a function of its own).
pub(crate) trait Kernel {
    /// What the work returns.
    type Output;
    /// Do the work.
    fn run(self) -> Self::Output;
}

/// Runs `k` as part of a function compiled for AVX2 and FMA where the CPU has both (detected
/// at run time), else as it is: the loops inlined into it then run 8 lanes wide (the
/// element-wise loops of the CEM and the sweep; the matrix products have their own dispatch).
#[inline(always)]
pub(crate) fn simd<K: Kernel>(k: K) -> K::Output {
    #[cfg(target_arch = "x86_64")]
    {
        #[target_feature(enable = "avx2,fma")]
        fn avx2<K: Kernel>(k: K) -> K::Output {
            k.run()
        }
        if std::arch::is_x86_feature_detected!("avx2") && std::arch::is_x86_feature_detected!("fma") {
            // SAFETY: `avx2` needs only that the CPU has AVX2 and FMA, detected just above.
            #[allow(unsafe_code)]
            return unsafe { avx2(k) };
        }
    }
    k.run()
}

/// [`Sweep::sweep`] as a [`Kernel`].
struct SweepKernel<'a> {
    s: &'a Sweep,
    pre: &'a [f32],
    a: &'a [f32],
    group: usize,
    c: &'a mut CandidateCache,
}

impl Kernel for SweepKernel<'_> {
    type Output = ();
    #[inline(always)]
    fn run(self) {
        self.s.sweep(self.pre, self.a, self.group, self.c);
    }
}

/// The layers `l..` of `mlp` as an MLP of their own; `reuse` keeps its allocation when the
/// widths match.
fn layers_from(mlp: &Mlp, l: usize, reuse: Option<Mlp>) -> Mlp {
    let sizes = &mlp.sizes()[l..];
    let mut tail = match reuse {
        Some(t) if t.sizes() == sizes => t,
        _ => Mlp::zeros(sizes),
    };
    let skip = Mlp::count(&mlp.sizes()[..=l]);
    tail.params_mut().copy_from_slice(&mlp.params()[skip..]);
    tail
}

impl Sweep {
    /// The sweep's weights of `q` (one action dimension, two layers or more); `self`'s
    /// buffers reused.
    fn load(mut self, q: &QNet) -> Self {
        let sizes = q.mlp.sizes();
        let (i, h1, h2) = (sizes[0], sizes[1], sizes[2]);
        let p = q.mlp.params();
        self.w.clear();
        self.w.extend((0..h1).map(|j| p[j * i + q.x_dim]));
        let (w1, b1) = p[h1 * i + h1..][..h2 * h1 + h2].split_at(h2 * h1);
        self.w1t.clear();
        self.w1t.extend((0..h1).flat_map(|j| (0..h2).map(move |r| w1[r * h1 + j])));
        self.b1.clear();
        self.b1.extend_from_slice(b1);
        let mut lin = match self.lin.take() {
            Some(m) if m.sizes() == [h1, h2] => m,
            _ => Mlp::zeros(&[h1, h2]),
        };
        let (lw, lb) = lin.params_mut().split_at_mut(h2 * h1);
        lw.copy_from_slice(w1);
        lb.fill(0.0);
        self.lin = Some(lin);
        self.rest = (q.mlp.layers() > 2).then(|| layers_from(&q.mlp, 2, self.rest.take()));
        self
    }
}

impl CandidateQ {
    /// Take `q`'s current weights (the sweep's buffers reused).
    pub fn load(&mut self, q: &QNet) {
        self.path = Some(if q.act_dim == 1 && q.mlp.layers() > 1 {
            let reuse = match self.path.take() {
                Some(Path::Sweep(s)) => *s,
                _ => Sweep::default(),
            };
            Path::Sweep(Box::new(reuse.load(q)))
        } else {
            Path::Grouped(Box::new(q.clone()))
        });
    }

    /// Q (`b * group`) of the rows `[x(r / group); a(r)]`, `a` being `(b * group) x act_dim`,
    /// given `pre = x_pre(x)` (`b x h1`). Panics before [`CandidateQ::load`].
    pub fn q_values<'c>(&self, pre: &[f32], a: &[f32], group: usize, c: &'c mut CandidateCache) -> &'c [f32] {
        match self.path.as_ref().expect("CandidateQ::load first") {
            Path::Grouped(q) => q.forward_grouped(pre, a, group, &mut c.grouped),
            Path::Sweep(s) => {
                simd(SweepKernel { s, pre, a, group, c: &mut *c });
                s.output(c)
            }
        }
    }
}

impl Sweep {
    /// [`CandidateQ::q_values`] by the sweep ([`CandidateQ`]'s doc), into `c` (read it with
    /// [`Sweep::output`]): c0 and c1 of every observation at its lowest sample in one
    /// product, then observation by observation the samples in ascending order.
    #[inline(always)]
    fn sweep(&self, pre: &[f32], a: &[f32], group: usize, c: &mut CandidateCache) {
        let (h1, h2, n) = (self.w.len(), self.b1.len(), a.len());
        let b = n / group;
        self.start(pre, a, group, c);
        let CandidateCache { lin, rest: mlp, out, c0, c1, active, order, cross, .. } = c;
        let c01 = lin.output();
        let rows: &mut [f32] = match &self.rest {
            Some(rest) => rest.input_mut(mlp, n),
            None => {
                out.resize(n, 0.0);
                out
            }
        };
        let relu = self.rest.is_some();
        for (r, (p, ar)) in pre.chunks_exact(h1).zip(a.chunks_exact(group)).enumerate() {
            let order = &order[r * group..(r + 1) * group];
            let active = &mut active[r * h1..(r + 1) * h1];
            c0.clear();
            c0.extend(c01[r * h2..(r + 1) * h2].iter().zip(&self.b1).map(|(v, b)| v + b));
            c1.clear();
            c1.extend_from_slice(&c01[(b + r) * h2..(b + r + 1) * h2]);
            let (lo, hi) = (ar[order[0]], ar[order[group - 1]]);
            // The breakpoints inside (lo, hi], in ascending order.
            cross.clear();
            cross
                .extend(p.iter().zip(&self.w).enumerate().filter(|(_, (_, &w))| w != 0.0).map(|(j, (&p, &w))| (-p / w, j)).filter(|&(t, _)| t > lo && t <= hi));
            cross.sort_unstable_by(|x, y| x.0.total_cmp(&y.0));
            let mut next = 0;
            for &k in order {
                let ak = ar[k];
                while let Some(&(_, j)) = cross.get(next).filter(|(t, _)| *t <= ak) {
                    // Past t_j unit j is on exactly when w_j > 0.
                    let on = self.w[j] > 0.0;
                    if on != active[j] {
                        active[j] = on;
                        let sign = if on { 1.0 } else { -1.0 };
                        axpy2(c0, c1, sign * p[j], sign * self.w[j], &self.w1t[j * h2..(j + 1) * h2]);
                    }
                    next += 1;
                }
                let row = &mut rows[(r * group + k) * h2..][..h2];
                for ((v, &z0), &z1) in row.iter_mut().zip(c0.iter()).zip(c1.iter()) {
                    let z = z0 + ak * z1;
                    *v = if relu { z.max(0.0) } else { z };
                }
            }
        }
        if let Some(rest) = &self.rest {
            rest.forward_cached(mlp);
        }
    }

    /// Q of the last [`Sweep::sweep`].
    fn output<'c>(&self, c: &'c CandidateCache) -> &'c [f32] {
        match &self.rest {
            Some(_) => c.rest.output(),
            None => &c.out,
        }
    }

    /// Each observation's samples in ascending order (`c.order`), its units on at the lowest
    /// sample a (`c.active`), and `2b x h2` rows: W1 (p o on) for the b observations, then
    /// W1 (w o on) (c0 without the bias, and c1, at a).
    #[inline(always)]
    fn start(&self, pre: &[f32], a: &[f32], group: usize, c: &mut CandidateCache) {
        let (h1, n) = (self.w.len(), a.len());
        let b = n / group;
        let lin = self.lin.as_ref().expect("loaded with the sweep");
        let CandidateCache { lin: cache, active, order, .. } = c;
        order.clear();
        active.clear();
        let rows = lin.input_mut(cache, 2 * b);
        let (pm, wm) = rows.split_at_mut(b * h1);
        for (r, (p, ar)) in pre.chunks_exact(h1).zip(a.chunks_exact(group)).enumerate() {
            let first = order.len();
            order.extend(0..group);
            order[first..].sort_unstable_by(|&i, &j| ar[i].total_cmp(&ar[j]));
            let lo = ar[order[first]];
            for (j, (&pj, &wj)) in p.iter().zip(&self.w).enumerate() {
                let on = pj + wj * lo > 0.0;
                active.push(on);
                pm[r * h1 + j] = if on { pj } else { 0.0 };
                wm[r * h1 + j] = if on { wj } else { 0.0 };
            }
        }
        lin.forward_cached(cache);
    }
}

/// c0 += s0 * col, c1 += s1 * col.
#[inline(always)]
fn axpy2(c0: &mut [f32], c1: &mut [f32], s0: f32, s1: f32, col: &[f32]) {
    for ((x, y), &w) in c0.iter_mut().zip(c1.iter_mut()).zip(col) {
        *x += s0 * w;
        *y += s1 * w;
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

    /// [`CandidateQ::q_values`] against [`QNet::forward`] on the full rows: the layer-0 path
    /// (several action dimensions, no hidden layer) and the sweep (one action dimension, one to
    /// three hidden layers), on actions spread wide enough that many breakpoints fall between
    /// an observation's samples, ties and reused buffers included.
    #[test]
    fn candidate_q_matches_forward_on_the_full_rows() {
        let mut rng = ChaCha8Rng::seed_from_u64(4);
        let mut c = CandidateCache::default();
        let mut eval = CandidateQ::default();
        for (xd, ad, hidden) in
            [(20, 5, vec![64, 64]), (6, 2, vec![]), (11, 1, vec![400, 400]), (8, 1, vec![400, 400]), (5, 1, vec![16]), (5, 1, vec![32, 16, 8]), (5, 1, vec![])]
        {
            let q = QNet::new(xd, ad, &hidden, &mut rng);
            let (b, group) = (5, 64);
            let x: Vec<f32> = (0..b * xd).map(|_| rng.gen_range(-1.0..1.0)).collect();
            let mut a: Vec<f32> = (0..b * group * ad).map(|_| rng.gen_range(-20.0..20.0)).collect();
            a.copy_within(..ad, 3 * ad);
            let rows: Vec<f32> = (0..b * group).flat_map(|r| x[(r / group) * xd..(r / group + 1) * xd].to_vec()).collect();
            let want = q.forward(&rows, &a, &mut QCache::default()).to_vec();
            eval.load(&q);
            let got = eval.q_values(&q.x_pre(&x), &a, group, &mut c).to_vec();
            assert_eq!(got.len(), want.len());
            let scale = want.iter().fold(1.0f32, |m, w| m.max(w.abs()));
            for (r, (g, w)) in got.iter().zip(&want).enumerate() {
                assert!((g - w).abs() <= 2e-6 * scale, "{xd} {ad} {hidden:?} row {r}: {g} against {w}");
            }
        }
    }
}
