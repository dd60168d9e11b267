//! Edge-flow network of one agent: F_i(o, a) = softplus(MLP([o; a])) > 0 (paper Sec. 4.1,
//! Definition 1's individual flows), computed as log F = log softplus(z), stably:
//! log softplus(z) = z for z < -15 (softplus(z) = e^z (1 + O(e^z))), ln z for z > 20,
//! and d log F / dz = sigmoid(z) / softplus(z) (-> 1 for z << 0, -> 1/z for z >> 0).

use rand_chacha::ChaCha8Rng;

use crate::error::{check_finite, check_len, Result};
use crate::gemm::{dot, gemm, Mat};
use crate::mlp::{Mlp, MlpCache};

/// Default hidden widths: [o; a] -> 256 -> 256 -> 1 (paper / reference code).
pub const DEFAULT_HIDDEN: [usize; 2] = [256, 256];

/// log softplus(z), without overflow or log(0).
#[inline]
pub fn log_softplus(z: f32) -> f32 {
    if z < -15.0 {
        z
    } else if z > 20.0 {
        z.ln()
    } else {
        z.exp().ln_1p().ln()
    }
}

/// d/dz log softplus(z) = sigmoid(z) / softplus(z).
#[inline]
pub fn dlog_softplus(z: f32) -> f32 {
    if z < -15.0 {
        1.0
    } else if z > 20.0 {
        1.0 / z
    } else {
        let e = z.exp();
        (e / (1.0 + e)) / e.ln_1p()
    }
}

/// One agent's edge-flow network.
#[derive(Debug, Clone, PartialEq)]
pub struct FlowNet {
    /// Observation width.
    pub obs_dim: usize,
    /// Action width.
    pub act_dim: usize,
    /// The MLP [obs + act] -> hidden... -> 1 (pre-softplus).
    pub mlp: Mlp,
}

/// Buffers of one batched pass: MLP activations, log-flows, dL/dz.
#[derive(Debug, Clone, Default)]
pub struct FlowCache {
    /// MLP activations.
    pub mlp: MlpCache,
    /// log F of the last forward (one per row).
    pub log_f: Vec<f32>,
    dz: Vec<f32>,
    shared: SharedObsBufs,
}

/// Buffers of [`FlowNet::log_flow_shared_obs`]: the folded first-layer bias, the action
/// columns of the first layer transposed, and per worker two activation buffers.
#[derive(Debug, Clone, Default)]
struct SharedObsBufs {
    bias0: Vec<f32>,
    w0a_t: Vec<f32>,
    rows: Vec<RowBufs>,
}

#[derive(Debug, Clone, Default)]
struct RowBufs {
    x: Vec<f32>,
    y: Vec<f32>,
    xb: Vec<u16>,
}

/// Hidden-to-hidden weights of a [`FlowNet`] packed for the bf16 AMX kernel (one entry
/// per layer 1..L-2; `None` where the shape does not fit the kernel).
#[derive(Debug, Clone)]
pub(crate) struct Bf16Weights(Vec<Option<Vec<u16>>>);

impl FlowNet {
    /// New network with PyTorch-default init.
    pub fn new(obs_dim: usize, act_dim: usize, hidden: &[usize], rng: &mut ChaCha8Rng) -> Self {
        let mut sizes = Vec::with_capacity(hidden.len() + 2);
        sizes.push(obs_dim + act_dim);
        sizes.extend_from_slice(hidden);
        sizes.push(1);
        Self { obs_dim, act_dim, mlp: Mlp::new(&sizes, rng) }
    }

    /// Hidden widths.
    pub fn hidden(&self) -> &[usize] {
        let s = self.mlp.sizes();
        &s[1..s.len() - 1]
    }

    /// Input buffer for `n` rows `[o; a]` (row width obs_dim + act_dim).
    pub fn input_mut<'c>(&self, cache: &'c mut FlowCache, n: usize) -> &'c mut [f32] {
        self.mlp.input_mut(&mut cache.mlp, n)
    }

    /// log F for the rows already written by [`FlowNet::input_mut`]; kept for backward.
    pub fn forward_cached<'c>(&self, cache: &'c mut FlowCache) -> &'c [f32] {
        let z = self.mlp.forward_cached(&mut cache.mlp);
        cache.log_f.clear();
        cache.log_f.extend(z.iter().map(|&z| log_softplus(z)));
        &cache.log_f
    }

    /// Backward from `dlog_f = dL/d(log F)` of the last forward; adds into `grads`.
    pub fn backward(&self, cache: &mut FlowCache, dlog_f: &[f32], grads: &mut [f32]) {
        let FlowCache { mlp, dz, .. } = cache;
        dz.clear();
        dz.extend(mlp.output().iter().zip(dlog_f).map(|(&z, &d)| d * dlog_softplus(z)));
        self.mlp.backward(mlp, dz, grads);
    }

    /// log F(o, a_r) for one observation `obs` shared by all rows `act` (`n x act_dim`),
    /// into `cache.log_f`, on `threads` threads (rows split between them). The first
    /// layer's observation columns are folded into its bias once (b0 + W0_o o), so the
    /// first layer costs only the action columns per row; the last (width 1) layer and
    /// the softplus are fused into one pass. Inputs are not validated here (see
    /// [`crate::policy::Policy::choose_among`]).
    pub fn log_flow_shared_obs(&self, obs: &[f32], act: &[f32], cache: &mut FlowCache, threads: usize) {
        self.log_flow_shared_obs_with(obs, act, cache, threads, None)
    }

    /// The bf16 weights of [`FlowNet::log_flow_shared_obs_with`], or `None` where AMX is
    /// not available.
    pub(crate) fn bf16_weights(&self) -> Option<Bf16Weights> {
        if !crate::amx::available() {
            return None;
        }
        let sizes = self.mlp.sizes();
        let mut off = Mlp::count(&sizes[..2]);
        let mut out = Vec::new();
        for l in 1..sizes.len().saturating_sub(2) {
            let (i, o) = (sizes[l], sizes[l + 1]);
            let w = &self.mlp.params()[off..off + o * i];
            out.push(crate::amx::fits(i, o).then(|| crate::amx::pack_weight(w, o, i)));
            off += o * i + o;
        }
        Some(Bf16Weights(out))
    }

    /// [`FlowNet::log_flow_shared_obs`], with the hidden-to-hidden layers in bf16 on AMX
    /// where `bf16` has their packed weights.
    pub(crate) fn log_flow_shared_obs_with(&self, obs: &[f32], act: &[f32], cache: &mut FlowCache, threads: usize, bf16: Option<&Bf16Weights>) {
        let (od, ad) = (self.obs_dim, self.act_dim);
        let sizes = self.mlp.sizes();
        let n = act.len() / ad.max(1);
        if sizes.len() < 3 || ad == 0 {
            // No hidden layer (or no action): the generic path.
            let x = self.mlp.input_mut(&mut cache.mlp, n);
            for row in x.chunks_exact_mut(od + ad) {
                row[..od].copy_from_slice(obs);
            }
            for (row, a) in x.chunks_exact_mut(od + ad).zip(act.chunks_exact(ad.max(1))) {
                row[od..].copy_from_slice(&a[..ad]);
            }
            self.forward_cached(cache);
            return;
        }
        let p = self.mlp.params();
        let h0 = sizes[1];
        let w = od + ad;
        let SharedObsBufs { bias0, w0a_t, rows } = &mut cache.shared;
        bias0.clear();
        w0a_t.clear();
        w0a_t.resize(ad * h0, 0.0);
        for j in 0..h0 {
            let wr = &p[j * w..(j + 1) * w];
            bias0.push(p[w * h0 + j] + dot(&wr[..od], obs));
            for d in 0..ad {
                w0a_t[d * h0 + j] = wr[od + d];
            }
        }
        cache.log_f.resize(n, 0.0);
        let threads = threads.clamp(1, n.max(1));
        rows.resize_with(threads, Default::default);
        let per = n.div_ceil(threads);
        let (bias0, w0a_t) = (&bias0[..], &w0a_t[..]);
        let work = |(bufs, (out, a)): (&mut RowBufs, (&mut [f32], &[f32]))| {
            pulp::Arch::new().dispatch(|| self.shared_obs_rows(bias0, w0a_t, a, bufs, out, bf16));
        };
        let jobs = rows.iter_mut().zip(cache.log_f.chunks_mut(per).zip(act.chunks(per * ad)));
        if threads == 1 {
            jobs.for_each(work);
        } else {
            use rayon::prelude::*;
            let jobs: Vec<_> = jobs.collect();
            crate::par::pool(threads).install(|| jobs.into_par_iter().for_each(work));
        }
    }

    /// Rows of [`FlowNet::log_flow_shared_obs`] on one thread.
    #[inline(always)]
    fn shared_obs_rows(&self, bias0: &[f32], w0a_t: &[f32], act: &[f32], bufs: &mut RowBufs, out: &mut [f32], bf16: Option<&Bf16Weights>) {
        let ad = self.act_dim;
        let sizes = self.mlp.sizes();
        let p = self.mlp.params();
        let n = out.len();
        let h0 = sizes[1];
        let RowBufs { x, y, xb } = bufs;
        let layers = sizes.len() - 1;
        let packed_of = |l: usize| bf16.and_then(|b| b.0.get(l - 1)).and_then(|p| p.as_ref());
        // When layer 1 runs in bf16, layer 0 writes its rows straight into the bf16 buffer
        // (rows padded to a multiple of 32 with zeros for the AMX tiles).
        let first_bf16 = layers > 2 && packed_of(1).is_some();
        x.resize(if first_bf16 { h0 } else { n * h0 }, 0.0);
        if first_bf16 {
            xb.clear();
            xb.resize(n.div_ceil(32) * 32 * h0, 0);
        }
        for (r, a) in act.chunks_exact(ad).enumerate().take(n) {
            let row = if first_bf16 { &mut x[..h0] } else { &mut x[r * h0..(r + 1) * h0] };
            row.copy_from_slice(bias0);
            for (d, &ad_v) in a.iter().enumerate() {
                for (v, w) in row.iter_mut().zip(&w0a_t[d * h0..(d + 1) * h0]) {
                    *v += ad_v * w;
                }
            }
            if first_bf16 {
                for (b, v) in xb[r * h0..(r + 1) * h0].iter_mut().zip(row.iter()) {
                    *b = crate::amx::to_bf16(v.max(0.0));
                }
            } else {
                for v in row.iter_mut() {
                    *v = v.max(0.0);
                }
            }
        }
        let mut off = Mlp::count(&sizes[..2]);
        for l in 1..layers - 1 {
            let (i, o) = (sizes[l], sizes[l + 1]);
            let (weight, bias) = p[off..off + o * i + o].split_at(o * i);
            match packed_of(l) {
                Some(packed) => {
                    // bf16 inputs (rows padded to 32 with zeros), f32 accumulation on AMX.
                    let n_pad = n.div_ceil(32) * 32;
                    if l > 1 {
                        xb.clear();
                        xb.extend(x[..n * i].iter().map(|&v| crate::amx::to_bf16(v)));
                        xb.resize(n_pad * i, 0);
                    }
                    y.resize(n_pad * o, 0.0);
                    crate::amx::matmul_bt(n_pad, i, o, xb, packed, y);
                }
                None => {
                    y.resize(n * o, 0.0);
                    gemm(n, i, o, 1.0, Mat { data: x, rs: i, cs: 1 }, Mat { data: weight, rs: 1, cs: i }, 0.0, y);
                }
            }
            off += o * i + o;
            if l == layers - 2 {
                // Last hidden layer: bias, ReLU, the width-1 output and log softplus in
                // one pass over the rows.
                let (wl, bl) = (&p[off..off + o], p[off + o]);
                for (out, row) in out.iter_mut().zip(y.chunks_exact(o)) {
                    let mut acc = [0.0f32; 16];
                    for ((yc, bc), wc) in row.chunks_exact(16).zip(bias.chunks_exact(16)).zip(wl.chunks_exact(16)) {
                        for q in 0..16 {
                            acc[q] += (yc[q] + bc[q]).max(0.0) * wc[q];
                        }
                    }
                    let tail = o - o % 16;
                    let mut z: f32 = acc.iter().sum();
                    for q in tail..o {
                        z += (row[q] + bias[q]).max(0.0) * wl[q];
                    }
                    *out = log_softplus(z + bl);
                }
                return;
            }
            for row in y[..n * o].chunks_exact_mut(o) {
                for (v, b) in row.iter_mut().zip(bias) {
                    *v = (*v + b).max(0.0);
                }
            }
            std::mem::swap(x, y);
        }
        // One hidden layer only: its (f32) rows are in x.
        let i = sizes[layers - 1];
        let (wl, bl) = (&p[off..off + i], p[off + i]);
        for (o, row) in out.iter_mut().zip(x.chunks_exact(i)) {
            *o = log_softplus(dot(row, wl) + bl);
        }
    }

    /// log F(o_r, a_r) for `obs` (`n x obs_dim`) and `act` (`n x act_dim`).
    pub fn log_flow(&self, obs: &[f32], act: &[f32]) -> Result<Vec<f32>> {
        let mut cache = FlowCache::default();
        self.log_flow_with(obs, act, &mut cache)?;
        Ok(cache.log_f)
    }

    /// [`FlowNet::log_flow`] into a reusable cache (result in `cache.log_f`).
    pub fn log_flow_with(&self, obs: &[f32], act: &[f32], cache: &mut FlowCache) -> Result<()> {
        let n = act.len().checked_div(self.act_dim).unwrap_or_else(|| obs.len() / self.obs_dim.max(1));
        check_len("observations (n * obs_dim)", n * self.obs_dim, obs.len())?;
        check_len("actions (n * act_dim)", n * self.act_dim, act.len())?;
        check_finite("observations", obs)?;
        check_finite("actions", act)?;
        let (od, ad) = (self.obs_dim, self.act_dim);
        let x = self.input_mut(cache, n);
        for (r, row) in x.chunks_exact_mut(od + ad).enumerate() {
            row[..od].copy_from_slice(&obs[r * od..(r + 1) * od]);
            row[od..].copy_from_slice(&act[r * ad..(r + 1) * ad]);
        }
        self.forward_cached(cache);
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::{Rng, SeedableRng};

    #[test]
    fn log_softplus_is_stable_and_continuous() {
        for z in [-100.0f32, -15.0, -1.0, 0.0, 3.0, 20.0, 1e4] {
            let v = log_softplus(z);
            assert!(v.is_finite(), "{z}");
            let exact = ((z as f64).exp().ln_1p()).ln();
            if z > -50.0 && z < 50.0 {
                assert!((v as f64 - exact).abs() < 1e-5 * exact.abs().max(1.0), "{z}: {v} vs {exact}");
            }
        }
        assert!((log_softplus(-15.0001) - log_softplus(-14.9999)).abs() < 1e-3);
        assert!((log_softplus(20.0001) - log_softplus(19.9999)).abs() < 1e-3);
        // d/dz by central differences in f64 at a few points.
        for z in [-14.0f64, -2.0, 0.0, 0.5, 5.0, 19.0] {
            let f = |z: f64| z.exp().ln_1p().ln();
            let fd = (f(z + 1e-6) - f(z - 1e-6)) / 2e-6;
            assert!((fd - dlog_softplus(z as f32) as f64).abs() < 1e-4, "{z}");
        }
    }

    #[test]
    fn log_flow_gradient_matches_finite_differences() {
        let mut rng = ChaCha8Rng::seed_from_u64(5);
        let mut net = FlowNet::new(2, 1, &[5, 4], &mut rng);
        let n = 3;
        let obs: Vec<f32> = (0..n * 2).map(|_| rng.gen_range(-1.0..1.0)).collect();
        let act: Vec<f32> = (0..n).map(|_| rng.gen_range(-1.0..1.0)).collect();
        let c = [0.7f32, -1.3, 0.4];
        let mut cache = FlowCache::default();
        net.log_flow_with(&obs, &act, &mut cache).unwrap();
        let mut g = vec![0.0; net.mlp.params().len()];
        net.backward(&mut cache, &c, &mut g);
        let h = 1e-3f32;
        for k in 0..g.len() {
            let p0 = net.mlp.params()[k];
            let mut eval = |p: f32| -> f64 {
                net.mlp.params_mut()[k] = p;
                let l = net.log_flow(&obs, &act).unwrap();
                l.iter().zip(&c).map(|(l, c)| (*l as f64) * (*c as f64)).sum()
            };
            let fd = (eval(p0 + h) - eval(p0 - h)) / (2.0 * h as f64);
            net.mlp.params_mut()[k] = p0;
            // ReLU kinks make an h-sized step inexact; tolerance covers O(h^2) curvature.
            assert!((fd - g[k] as f64).abs() < 1e-3 + 1e-2 * fd.abs(), "param {k}: fd {fd} vs {}", g[k]);
        }
    }

    #[test]
    fn shared_obs_path_matches_generic_forward() {
        let mut rng = ChaCha8Rng::seed_from_u64(7);
        for (od, ad, hidden) in [(3usize, 2usize, vec![16usize, 8]), (5, 1, vec![7]), (4, 3, vec![9, 6, 5]), (2, 1, vec![])] {
            let net = FlowNet::new(od, ad, &hidden, &mut rng);
            let n = 37;
            let obs: Vec<f32> = (0..od).map(|_| rng.gen_range(-1.0..1.0)).collect();
            let act: Vec<f32> = (0..n * ad).map(|_| rng.gen_range(-1.0..1.0)).collect();
            let reference = net.log_flow(&obs.repeat(n), &act).unwrap();
            for threads in [1, 2, 3] {
                let mut cache = FlowCache::default();
                net.log_flow_shared_obs(&obs, &act, &mut cache, threads);
                assert_eq!(cache.log_f.len(), n);
                for (a, b) in cache.log_f.iter().zip(&reference) {
                    assert!((a - b).abs() < 1e-5 * b.abs().max(1.0), "{hidden:?} x{threads}: {a} vs {b}");
                }
            }
        }
    }

    #[test]
    fn rejects_bad_input() {
        let mut rng = ChaCha8Rng::seed_from_u64(6);
        let net = FlowNet::new(2, 1, &[4], &mut rng);
        assert!(net.log_flow(&[0.0; 3], &[0.0; 2]).is_err());
        assert!(net.log_flow(&[0.0, f32::NAN], &[0.0]).is_err());
    }

    #[test]
    fn backward_matches_forward_mode_autodiff() {
        // Reference shapes in small: [o; a] -> 64 -> 32 -> 1 -> log softplus, 300 rows.
        // L = sum_r u_r log F_r; grad . v from the backward pass against the exact
        // directional derivative along v from dual numbers (crate::mlp::dual_reference).
        let mut rng = ChaCha8Rng::seed_from_u64(8);
        let net = FlowNet::new(3, 2, &[64, 32], &mut rng);
        let n = 300;
        let obs: Vec<f32> = (0..n * 3).map(|_| rng.gen_range(-2.0..2.0)).collect();
        let act: Vec<f32> = (0..n * 2).map(|_| rng.gen_range(-1.0..1.0)).collect();
        let u: Vec<f32> = (0..n).map(|_| rng.gen_range(-1.0..1.0)).collect();
        let mut cache = FlowCache::default();
        let x = net.input_mut(&mut cache, n);
        for r in 0..n {
            x[r * 5..r * 5 + 3].copy_from_slice(&obs[r * 3..r * 3 + 3]);
            x[r * 5 + 3..r * 5 + 5].copy_from_slice(&act[r * 2..r * 2 + 2]);
        }
        let input = x.to_vec();
        net.forward_cached(&mut cache);
        let mut g = vec![0.0; net.mlp.params().len()];
        net.backward(&mut cache, &u, &mut g);
        for _ in 0..6 {
            let v: Vec<f64> = (0..g.len()).map(|_| rng.gen_range(-1.0..1.0)).collect();
            let p = crate::mlp::dual_reference::seeded(net.mlp.params(), &v);
            let z = crate::mlp::dual_reference::forward(net.mlp.sizes(), &p, &input);
            // log softplus(z) = ln(ln(1 + e^z)) on duals.
            use num_dual::DualNum;
            let exact: f64 = z.iter().zip(&u).map(|(z, &u)| z.exp().ln_1p().ln().eps * f64::from(u)).sum();
            let ours: f64 = g.iter().zip(&v).map(|(&g, v)| f64::from(g) * v).sum();
            assert!((ours - exact).abs() <= 1e-4 * exact.abs().max(1.0), "grad . v {ours} vs autodiff {exact}");
        }
    }
}
