//! Edge-flow network of one agent: F_i(o, a) = softplus(MLP([o; a])) > 0 (paper Sec. 4.1,
//! Definition 1's individual flows), computed as log F = log softplus(z), stably:
//! log softplus(z) = z for z < -15 (softplus(z) = e^z (1 + O(e^z))), ln z for z > 20,
//! and d log F / dz = sigmoid(z) / softplus(z) (-> 1 for z << 0, -> 1/z for z >> 0).

use rand_chacha::ChaCha8Rng;

use crate::error::{check_finite, check_len, Result};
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
}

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

    /// log F(o_r, a_r) for `obs` (`n x obs_dim`) and `act` (`n x act_dim`).
    pub fn log_flow(&self, obs: &[f32], act: &[f32]) -> Result<Vec<f32>> {
        let mut cache = FlowCache::default();
        self.log_flow_with(obs, act, &mut cache)?;
        Ok(cache.log_f)
    }

    /// [`FlowNet::log_flow`] into a reusable cache (result in `cache.log_f`).
    pub fn log_flow_with(&self, obs: &[f32], act: &[f32], cache: &mut FlowCache) -> Result<()> {
        let n = if self.act_dim > 0 { act.len() / self.act_dim } else { obs.len() / self.obs_dim.max(1) };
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
    fn rejects_bad_input() {
        let mut rng = ChaCha8Rng::seed_from_u64(6);
        let net = FlowNet::new(2, 1, &[4], &mut rng);
        assert!(net.log_flow(&[0.0; 3], &[0.0; 2]).is_err());
        assert!(net.log_flow(&[0.0, f32::NAN], &[0.0]).is_err());
    }
}
