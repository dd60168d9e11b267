//! Inverse transition network G_phi (paper Sec. 4.2, Assumption 1): predicts the parent
//! observation o_t from (o_{t+1}, a_t) with an MLP [o_next; a] -> 256 -> 256 -> 256 -> o,
//! trained by MSE: L(phi) = mean over rows and dims of (G_phi(o_{t+1}, a_t) - o_t)^2.

use rand_chacha::ChaCha8Rng;

use crate::adam::{Adam, AdamConfig};
use crate::error::{check_finite, check_len, Result};
use crate::mlp::{Mlp, MlpCache};

/// Default hidden widths of G_phi (reference code).
pub const DEFAULT_INVERSE_HIDDEN: [usize; 3] = [256, 256, 256];
/// Reference learning rate of G_phi (CFlowNets code: 3e-5).
pub const DEFAULT_INVERSE_LR: f32 = 3e-5;

/// One agent's inverse transition network with its optimiser.
#[derive(Debug, Clone)]
pub struct InverseNet {
    /// Observation width (input o_next and output o).
    pub obs_dim: usize,
    /// Action width.
    pub act_dim: usize,
    /// The MLP.
    pub mlp: Mlp,
    /// Its Adam state.
    pub adam: Adam,
    cache: MlpCache,
    grads: Vec<f32>,
    diff: Vec<f32>,
}

impl InverseNet {
    /// New network with PyTorch-default init.
    pub fn new(obs_dim: usize, act_dim: usize, hidden: &[usize], adam: AdamConfig, rng: &mut ChaCha8Rng) -> Self {
        let mut sizes = vec![obs_dim + act_dim];
        sizes.extend_from_slice(hidden);
        sizes.push(obs_dim);
        let mlp = Mlp::new(&sizes, rng);
        let n = mlp.params().len();
        Self { obs_dim, act_dim, mlp, adam: Adam::new(adam, n), cache: MlpCache::default(), grads: vec![0.0; n], diff: Vec::new() }
    }

    /// Number of rows of (`o_next`, `a`), after checking their lengths and values.
    fn rows(&self, o_next: &[f32], a: &[f32]) -> Result<usize> {
        let (od, ad) = (self.obs_dim, self.act_dim);
        let n = o_next.len() / od.max(1);
        check_len("inverse net: o_next (n * obs_dim)", n * od, o_next.len())?;
        check_len("inverse net: actions (n * act_dim)", n * ad, a.len())?;
        check_finite("inverse net: o_next", o_next)?;
        check_finite("inverse net: actions", a)?;
        Ok(n)
    }

    fn fill(&mut self, o_next: &[f32], a: &[f32]) -> Result<usize> {
        let (od, ad) = (self.obs_dim, self.act_dim);
        let n = self.rows(o_next, a)?;
        let x = self.mlp.input_mut(&mut self.cache, n);
        for (r, row) in x.chunks_exact_mut(od + ad).enumerate() {
            row[..od].copy_from_slice(&o_next[r * od..(r + 1) * od]);
            row[od..].copy_from_slice(&a[r * ad..(r + 1) * ad]);
        }
        Ok(n)
    }

    /// Predicted parents G(o_next_r, a_r), `n x obs_dim`.
    pub fn predict(&mut self, o_next: &[f32], a: &[f32]) -> Result<&[f32]> {
        self.fill(o_next, a)?;
        Ok(self.mlp.forward_cached(&mut self.cache))
    }

    /// [`InverseNet::predict`] into `out`, rows split over up to `threads` threads.
    pub fn predict_into(&mut self, o_next: &[f32], a: &[f32], out: &mut Vec<f32>, threads: usize) -> Result<()> {
        let (od, ad) = (self.obs_dim, self.act_dim);
        let n = self.rows(o_next, a)?;
        out.clear();
        out.resize(n * od, 0.0);
        // Row blocks of a fixed size keep activations in cache and make the work items
        // independent of the thread count.
        const BLOCK: usize = 2048;
        let mlp = &self.mlp;
        let run = |(b, out): (usize, &mut [f32]), cache: &mut MlpCache| {
            let rows = out.len() / od.max(1);
            let r0 = b * BLOCK;
            let x = mlp.input_mut(cache, rows);
            for (r, row) in x.chunks_exact_mut(od + ad).enumerate() {
                row[..od].copy_from_slice(&o_next[(r0 + r) * od..(r0 + r + 1) * od]);
                row[od..].copy_from_slice(&a[(r0 + r) * ad..(r0 + r + 1) * ad]);
            }
            out.copy_from_slice(mlp.forward_cached(cache));
        };
        if threads <= 1 || n <= BLOCK {
            let mut cache = std::mem::take(&mut self.cache);
            out.chunks_mut(BLOCK * od).enumerate().for_each(|job| run(job, &mut cache));
            self.cache = cache;
        } else {
            use rayon::prelude::*;
            crate::par::pool(threads).install(|| {
                out.par_chunks_mut(BLOCK * od).enumerate().for_each_init(MlpCache::default, |cache, job| run(job, cache));
            });
        }
        Ok(())
    }

    /// One Adam step on the MSE to `o_target`; returns the loss before the step.
    pub fn train_step(&mut self, o_next: &[f32], a: &[f32], o_target: &[f32]) -> Result<f32> {
        let n = self.fill(o_next, a)?;
        check_len("inverse net: targets (n * obs_dim)", n * self.obs_dim, o_target.len())?;
        check_finite("inverse net: targets", o_target)?;
        let y = self.mlp.forward_cached(&mut self.cache);
        let scale = 1.0 / (y.len().max(1) as f32);
        self.diff.clear();
        let mut loss = 0.0f64;
        for (p, t) in y.iter().zip(o_target) {
            let d = p - t;
            loss += (d as f64) * (d as f64);
            self.diff.push(2.0 * d * scale);
        }
        self.grads.iter_mut().for_each(|g| *g = 0.0);
        self.mlp.backward(&mut self.cache, &self.diff, &mut self.grads);
        self.adam.step(self.mlp.params_mut(), &mut self.grads);
        Ok((loss * scale as f64) as f32)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::{Rng, SeedableRng};

    #[test]
    fn learns_translation_inverse() {
        // o_next = o + a, so G(o_next, a) = o_next - a: a linear map an MLP fits quickly.
        let mut rng = ChaCha8Rng::seed_from_u64(9);
        let mut g = InverseNet::new(2, 2, &[32, 32], AdamConfig::with_lr(3e-3), &mut rng);
        let n = 64;
        let mut first = None;
        let mut last = 0.0;
        for _ in 0..300 {
            let o: Vec<f32> = (0..n * 2).map(|_| rng.gen_range(-2.0..2.0)).collect();
            let a: Vec<f32> = (0..n * 2).map(|_| rng.gen_range(-1.0..1.0)).collect();
            let on: Vec<f32> = o.iter().zip(&a).map(|(o, a)| o + a).collect();
            last = g.train_step(&on, &a, &o).unwrap();
            first.get_or_insert(last);
        }
        assert!(last < 0.05 * first.unwrap_or(1.0), "{first:?} -> {last}");
        assert!(g.train_step(&[0.0; 3], &[0.0; 2], &[0.0; 2]).is_err());
    }
}
