//! Dense ReLU MLP in f32: h_0 = x, h_{l+1} = ReLU(h_l W_l^T + b_l), y = h_{L-1} W_{L-1}^T + b_{L-1}.
//!
//! Parameters live in one flat vector (layer by layer: weight `[out, in]` row-major as
//! in PyTorch's `nn.Linear`, then bias `[out]`), so Adam and checkpoints see one slice.
//! Backward: with delta_l = dL/d(pre-activation of layer l),
//! dW_l += delta_l^T h_l, db_l += sum_rows delta_l, delta_{l-1} = (delta_l W_l) * 1[h_l > 0].

use rand::Rng;
use rand_chacha::ChaCha8Rng;

use crate::gemm::{dot, gemm, Mat};

/// A multilayer perceptron with ReLU between layers and a linear output.
#[derive(Debug, Clone, PartialEq)]
pub struct Mlp {
    sizes: Vec<usize>,
    params: Vec<f32>,
}

/// Activations of one batched forward pass, kept for the backward pass; reusable.
#[derive(Debug, Clone, Default)]
pub struct MlpCache {
    n: usize,
    /// acts[0] = input, acts[l] = output of layer l-1 (post-ReLU if hidden).
    acts: Vec<Vec<f32>>,
    delta: Vec<f32>,
    delta_prev: Vec<f32>,
}

impl MlpCache {
    /// Rows in the last forward pass.
    pub fn rows(&self) -> usize {
        self.n
    }
    /// Output of the last forward pass (`rows x out`).
    pub fn output(&self) -> &[f32] {
        self.acts.last().map(|v| v.as_slice()).unwrap_or(&[])
    }
}

/// `d` where the activation `h` is positive, else 0; branch-free (a data-dependent branch
/// here mispredicts on about half of the rows and costs more than the matrix products).
#[inline(always)]
fn relu_mask(d: f32, h: f32) -> f32 {
    let keep = 0u32.wrapping_sub(u32::from(h > 0.0));
    f32::from_bits(d.to_bits() & keep)
}

fn resize(v: &mut Vec<f32>, len: usize) {
    if v.len() != len {
        v.resize(len, 0.0);
    }
}

impl Mlp {
    /// New MLP with layer widths `sizes = [in, h1, ..., out]`, PyTorch default init:
    /// weights and biases uniform in +-1/sqrt(fan_in).
    pub fn new(sizes: &[usize], rng: &mut ChaCha8Rng) -> Self {
        assert!(sizes.len() >= 2, "an MLP needs input and output sizes");
        let mut params = Vec::with_capacity(Self::count(sizes));
        for w in sizes.windows(2) {
            let (fan_in, out) = (w[0], w[1]);
            let bound = 1.0 / (fan_in.max(1) as f32).sqrt();
            for _ in 0..(fan_in * out + out) {
                params.push(rng.gen_range(-bound..=bound));
            }
        }
        Self { sizes: sizes.to_vec(), params }
    }

    /// An MLP with layer widths `sizes` and every parameter 0, to be filled through
    /// [`Mlp::params_mut`] (a copy of another network's layers, say).
    pub fn zeros(sizes: &[usize]) -> Self {
        assert!(sizes.len() >= 2, "an MLP needs input and output sizes");
        Self { sizes: sizes.to_vec(), params: vec![0.0; Self::count(sizes)] }
    }

    /// Number of parameters of an MLP with these widths.
    pub fn count(sizes: &[usize]) -> usize {
        sizes.windows(2).map(|w| w[0] * w[1] + w[1]).sum()
    }

    /// Layer widths `[in, h1, ..., out]`.
    pub fn sizes(&self) -> &[usize] {
        &self.sizes
    }
    /// Input width.
    pub fn in_dim(&self) -> usize {
        self.sizes[0]
    }
    /// Output width.
    pub fn out_dim(&self) -> usize {
        self.sizes[self.sizes.len() - 1]
    }
    /// Number of linear layers.
    pub fn layers(&self) -> usize {
        self.sizes.len() - 1
    }
    /// All parameters, flat.
    pub fn params(&self) -> &[f32] {
        &self.params
    }
    /// All parameters, flat, mutable.
    pub fn params_mut(&mut self) -> &mut [f32] {
        &mut self.params
    }

    /// Offset of layer `l`'s weight in the flat vector; its bias follows at `+ out*in`.
    fn offset(&self, l: usize) -> usize {
        Self::count(&self.sizes[..=l])
    }

    /// Named tensors `("l{l}.weight", [out, in], range)` and `("l{l}.bias", [out], range)`.
    pub fn tensor_layout(&self) -> Vec<(String, Vec<usize>, std::ops::Range<usize>)> {
        let mut out = Vec::with_capacity(2 * self.layers());
        for l in 0..self.layers() {
            let (i, o) = (self.sizes[l], self.sizes[l + 1]);
            let w = self.offset(l);
            out.push((format!("l{l}.weight"), vec![o, i], w..w + o * i));
            out.push((format!("l{l}.bias"), vec![o], w + o * i..w + o * i + o));
        }
        out
    }

    /// Build from widths and a flat parameter vector (length checked by the caller).
    pub(crate) fn from_params(sizes: Vec<usize>, params: Vec<f32>) -> Self {
        debug_assert_eq!(Self::count(&sizes), params.len());
        Self { sizes, params }
    }

    /// Input buffer of `cache` sized for `n` rows; fill it, then call [`Mlp::forward_cached`].
    pub fn input_mut<'c>(&self, cache: &'c mut MlpCache, n: usize) -> &'c mut [f32] {
        if cache.acts.len() != self.sizes.len() {
            cache.acts.resize_with(self.sizes.len(), Vec::new);
        }
        resize(&mut cache.acts[0], n * self.in_dim());
        cache.n = n;
        &mut cache.acts[0]
    }

    /// Forward pass on `x` (`n x in`, row-major); returns the `n x out` output.
    pub fn forward<'c>(&self, x: &[f32], cache: &'c mut MlpCache) -> &'c [f32] {
        let n = x.len() / self.in_dim();
        self.input_mut(cache, n).copy_from_slice(&x[..n * self.in_dim()]);
        self.forward_cached(cache)
    }

    /// Forward pass on the input already written by [`Mlp::input_mut`].
    pub fn forward_cached<'c>(&self, cache: &'c mut MlpCache) -> &'c [f32] {
        // Element-wise loops compiled for the best instruction set found at run time.
        pulp::Arch::new().dispatch(|| self.forward_impl(cache));
        cache.output()
    }

    #[inline(always)]
    fn forward_impl(&self, cache: &mut MlpCache) {
        self.layers_from(cache, 0);
    }

    /// Layer 0's pre-activations of the shared leading input columns: rows `x_shared`
    /// (`b x s`) times the first `s` columns of layer 0's weight, plus its bias (`b x h1`).
    /// For [`Mlp::forward_grouped`].
    pub fn shared_pre(&self, x_shared: &[f32], s: usize) -> Vec<f32> {
        let (i, o) = (self.sizes[0], self.sizes[1]);
        assert!((1..=i).contains(&s), "shared_pre: {s} shared columns of a {i}-wide input");
        let b = x_shared.len() / s;
        let (weight, bias) = self.params[..o * i + o].split_at(o * i);
        let mut pre = bias.repeat(b);
        // pre += x_shared W[:, :s]^T: W[:, :s]^T (s x o) viewed with strides (1, i).
        gemm(b, s, o, 1.0, Mat { data: x_shared, rs: s, cs: 1 }, Mat { data: weight, rs: 1, cs: i }, 1.0, &mut pre);
        pre
    }

    /// Forward pass on the rows `[x_shared(r / group); x_rows(r)]`, given `shared =
    /// shared_pre(x_shared, s)`: each shared row's part of layer 0 is computed once for its
    /// `group` rows (one observation, many candidate actions), not `group` times. `x_rows` is
    /// `(b * group) x (in - s)`. The same output as [`Mlp::forward`] on the full rows up to
    /// float rounding; the input rows are not kept, so [`Mlp::backward`] refuses this cache.
    pub fn forward_grouped<'c>(&self, shared: &[f32], x_rows: &[f32], group: usize, cache: &'c mut MlpCache) -> &'c [f32] {
        let (i, o) = (self.sizes[0], self.sizes[1]);
        let b = shared.len() / o;
        let n = b * group;
        let r = x_rows.len().checked_div(n).unwrap_or(0);
        assert!(r <= i && x_rows.len() == n * r, "forward_grouped: {} row values for {n} rows of at most {i}", x_rows.len());
        let s = i - r;
        if cache.acts.len() != self.sizes.len() {
            cache.acts.resize_with(self.sizes.len(), Vec::new);
        }
        cache.n = n;
        cache.acts[0].clear();
        pulp::Arch::new().dispatch(|| {
            let weight = &self.params[..o * i];
            let y = &mut cache.acts[1];
            resize(y, n * o);
            // y = x_rows W[:, s:]^T: the last r columns of W, transposed, strides (1, i).
            gemm(n, r, o, 1.0, Mat { data: x_rows, rs: r, cs: 1 }, Mat { data: &weight[s..], rs: 1, cs: i }, 0.0, y);
            let hidden = self.layers() > 1;
            for (rows, pre) in y.chunks_mut(group * o).zip(shared.chunks_exact(o)) {
                for row in rows.chunks_exact_mut(o) {
                    for (v, p) in row.iter_mut().zip(pre) {
                        *v += p;
                        if hidden {
                            *v = v.max(0.0);
                        }
                    }
                }
            }
            self.layers_from(cache, 1);
        });
        cache.output()
    }

    /// Layers `start..` of the forward pass on `cache.acts[start]`.
    #[inline(always)]
    fn layers_from(&self, cache: &mut MlpCache, start: usize) {
        let n = cache.n;
        let last = self.layers() - 1;
        for l in start..self.layers() {
            let (i, o) = (self.sizes[l], self.sizes[l + 1]);
            let w = self.offset(l);
            let (weight, bias) = self.params[w..w + o * i + o].split_at(o * i);
            let (before, after) = cache.acts.split_at_mut(l + 1);
            let x = &before[l];
            let y = &mut after[0];
            resize(y, n * o);
            if o == 1 {
                // Width-1 layer (the flow output): one dot product per row.
                for (v, row) in y.iter_mut().zip(x.chunks_exact(i)) {
                    *v = dot(row, weight);
                }
            } else {
                // y = x W^T: W^T (i x o) viewed with strides (1, i).
                gemm(n, i, o, 1.0, Mat { data: x, rs: i, cs: 1 }, Mat { data: weight, rs: 1, cs: i }, 0.0, y);
            }
            // Fused bias add (+ ReLU on hidden layers).
            if l < last {
                for row in y.chunks_exact_mut(o) {
                    for (v, b) in row.iter_mut().zip(bias) {
                        *v = (*v + b).max(0.0);
                    }
                }
            } else {
                for row in y.chunks_exact_mut(o) {
                    for (v, b) in row.iter_mut().zip(bias) {
                        *v += b;
                    }
                }
            }
        }
    }

    /// Backward pass for the last forward in `cache`, given `dout = dL/d(output)`
    /// (`n x out`); accumulates (adds) into `grads` (same layout as `params`).
    pub fn backward(&self, cache: &mut MlpCache, dout: &[f32], grads: &mut [f32]) {
        pulp::Arch::new().dispatch(|| self.backward_impl(cache, dout, grads));
    }

    #[inline(always)]
    fn backward_impl(&self, cache: &mut MlpCache, dout: &[f32], grads: &mut [f32]) {
        let n = cache.n;
        assert_eq!(dout.len(), n * self.out_dim(), "dout shape");
        assert_eq!(cache.acts[0].len(), n * self.in_dim(), "backward needs the input rows: not after forward_grouped");
        assert_eq!(grads.len(), self.params.len(), "grads shape");
        let MlpCache { acts, delta, delta_prev, .. } = cache;
        delta.clear();
        delta.extend_from_slice(dout);
        for l in (0..self.layers()).rev() {
            let (i, o) = (self.sizes[l], self.sizes[l + 1]);
            let w = self.offset(l);
            let x = &acts[l];
            let (gw, gb) = grads[w..w + o * i + o].split_at_mut(o * i);
            if o == 1 {
                // Width-1 layer: dW += sum_r delta_r x_r, db += sum_r delta_r, and
                // delta_prev_r = delta_r W masked by ReLU, row by row.
                for (&d, row) in delta.iter().zip(x.chunks_exact(i)) {
                    for (g, v) in gw.iter_mut().zip(row) {
                        *g += d * v;
                    }
                    gb[0] += d;
                }
                if l > 0 {
                    let weight = &self.params[w..w + i];
                    resize(delta_prev, n * i);
                    for ((dp, &d), row) in delta_prev.chunks_exact_mut(i).zip(delta.iter()).zip(x.chunks_exact(i)) {
                        for ((p, wv), h) in dp.iter_mut().zip(weight).zip(row) {
                            *p = relu_mask(d * wv, *h);
                        }
                    }
                    std::mem::swap(delta, delta_prev);
                }
                continue;
            }
            // dW (o x i) += delta^T (o x n) x (n x i)
            gemm(o, n, i, 1.0, Mat { data: delta, rs: 1, cs: o }, Mat { data: x, rs: i, cs: 1 }, 1.0, gw);
            for row in delta.chunks_exact(o) {
                for (g, d) in gb.iter_mut().zip(row) {
                    *g += d;
                }
            }
            if l > 0 {
                let weight = &self.params[w..w + o * i];
                resize(delta_prev, n * i);
                // delta_prev (n x i) = delta (n x o) W (o x i), then the ReLU mask.
                gemm(n, o, i, 1.0, Mat { data: delta, rs: o, cs: 1 }, Mat { data: weight, rs: i, cs: 1 }, 0.0, delta_prev);
                for (d, h) in delta_prev.iter_mut().zip(x.iter()) {
                    *d = relu_mask(*d, *h);
                }
                std::mem::swap(delta, delta_prev);
            }
        }
    }
}

/// The independent reference for the hand-written backward passes: the same forward
/// pass on forward-mode dual numbers (`num-dual`), so that one pass gives the exact
/// directional derivative of the output along the parameters' `eps` parts.
#[cfg(test)]
pub(crate) mod dual_reference {
    use num_dual::Dual64;

    /// Forward of an MLP with widths `sizes` and flat parameters `p` (layout of
    /// [`super::Mlp::params`]) on `x` (`n x sizes[0]`), ReLU between layers.
    pub(crate) fn forward(sizes: &[usize], p: &[Dual64], x: &[f32]) -> Vec<Dual64> {
        let n = x.len() / sizes[0];
        let mut h: Vec<Dual64> = x.iter().map(|&v| Dual64::from_re(f64::from(v))).collect();
        let mut off = 0;
        for l in 0..sizes.len() - 1 {
            let (i, o) = (sizes[l], sizes[l + 1]);
            let mut y = Vec::with_capacity(n * o);
            for r in 0..n {
                for j in 0..o {
                    let mut s = p[off + o * i + j];
                    for k in 0..i {
                        s += h[r * i + k] * p[off + j * i + k];
                    }
                    let hidden = l + 2 < sizes.len();
                    y.push(if hidden && s.re <= 0.0 { Dual64::from_re(0.0) } else { s });
                }
            }
            off += o * i + o;
            h = y;
        }
        h
    }

    /// Parameters as dual numbers with derivative parts `v`.
    pub(crate) fn seeded(p: &[f32], v: &[f64]) -> Vec<Dual64> {
        p.iter().zip(v).map(|(&p, &v)| Dual64::new(f64::from(p), v)).collect()
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::SeedableRng;

    /// f64 reference forward of the same network, for finite differences.
    fn forward_f64(sizes: &[usize], p: &[f64], x: &[f64]) -> Vec<f64> {
        let n = x.len() / sizes[0];
        let mut h = x.to_vec();
        let mut off = 0;
        for l in 0..sizes.len() - 1 {
            let (i, o) = (sizes[l], sizes[l + 1]);
            let mut y = vec![0.0; n * o];
            for r in 0..n {
                for j in 0..o {
                    let mut s = p[off + o * i + j];
                    for k in 0..i {
                        s += h[r * i + k] * p[off + j * i + k];
                    }
                    y[r * o + j] = if l + 2 < sizes.len() { s.max(0.0) } else { s };
                }
            }
            off += o * i + o;
            h = y;
        }
        h
    }

    #[test]
    fn forward_matches_reference() {
        let mut rng = ChaCha8Rng::seed_from_u64(1);
        let sizes = [3, 5, 4, 2];
        let mlp = Mlp::new(&sizes, &mut rng);
        let x: Vec<f32> = (0..12).map(|_| rng.gen_range(-1.0..1.0)).collect();
        let mut cache = MlpCache::default();
        let y = mlp.forward(&x, &mut cache).to_vec();
        let p64: Vec<f64> = mlp.params().iter().map(|&v| v as f64).collect();
        let x64: Vec<f64> = x.iter().map(|&v| v as f64).collect();
        let r = forward_f64(&sizes, &p64, &x64);
        for (a, b) in y.iter().zip(&r) {
            assert!((*a as f64 - b).abs() < 1e-5, "{a} vs {b}");
        }
    }

    /// A random MLP with widths `sizes`, `n` random input rows in +-`x_range`, upstream
    /// weights `c` of L = sum c * y (so dL/dy = c), and the backward pass's gradient of L.
    fn random_gradient(seed: u64, sizes: &[usize], n: usize, x_range: f32) -> (ChaCha8Rng, Mlp, Vec<f32>, Vec<f32>, Vec<f32>) {
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let mlp = Mlp::new(sizes, &mut rng);
        let x: Vec<f32> = (0..n * sizes[0]).map(|_| rng.gen_range(-x_range..x_range)).collect();
        let c: Vec<f32> = (0..n * sizes[sizes.len() - 1]).map(|_| rng.gen_range(-1.0..1.0)).collect();
        let mut cache = MlpCache::default();
        mlp.forward(&x, &mut cache);
        let mut g = vec![0.0; mlp.params().len()];
        mlp.backward(&mut cache, &c, &mut g);
        (rng, mlp, x, c, g)
    }

    /// Grouped rows (one shared part, many row parts) give what the full rows give, for
    /// hidden and output-only nets and every split of the input; and backward refuses them.
    #[test]
    fn forward_grouped_matches_forward_on_the_full_rows() {
        let mut rng = ChaCha8Rng::seed_from_u64(7);
        for (sizes, split, group) in [(vec![22, 64, 64, 1], 20, 64), (vec![5, 7, 3], 3, 4), (vec![4, 2], 1, 3), (vec![3, 6, 1], 3, 2)] {
            let mlp = Mlp::new(&sizes, &mut rng);
            let (i, b) = (sizes[0], 9);
            let shared: Vec<f32> = (0..b * split).map(|_| rng.gen_range(-2.0..2.0)).collect();
            let rows: Vec<f32> = (0..b * group * (i - split)).map(|_| rng.gen_range(-2.0..2.0)).collect();
            let full: Vec<f32> = (0..b * group)
                .flat_map(|r| {
                    shared[r / group * split..(r / group + 1) * split].iter().chain(&rows[r * (i - split)..(r + 1) * (i - split)]).copied().collect::<Vec<_>>()
                })
                .collect();
            let want = mlp.forward(&full, &mut MlpCache::default()).to_vec();
            let mut cache = MlpCache::default();
            let got = mlp.forward_grouped(&mlp.shared_pre(&shared, split), &rows, group, &mut cache).to_vec();
            assert_eq!(got.len(), want.len(), "{sizes:?}");
            for (g, w) in got.iter().zip(&want) {
                assert!((g - w).abs() <= 1e-5 * (1.0 + w.abs()), "{sizes:?} split {split}: {g} against {w}");
            }
            let out = mlp.out_dim();
            let refused = std::panic::catch_unwind(std::panic::AssertUnwindSafe(|| {
                mlp.backward(&mut cache, &vec![1.0; b * group * out], &mut vec![0.0; mlp.params().len()])
            }));
            assert!(refused.is_err(), "backward after forward_grouped must refuse");
        }
    }

    #[test]
    fn backward_matches_finite_differences() {
        let sizes = [3, 6, 5, 2];
        let (_, mlp, x, c, g) = random_gradient(2, &sizes, 4, 1.0);
        let p64: Vec<f64> = mlp.params().iter().map(|&v| v as f64).collect();
        let x64: Vec<f64> = x.iter().map(|&v| v as f64).collect();
        let loss = |p: &[f64]| -> f64 { forward_f64(&sizes, p, &x64).iter().zip(&c).map(|(y, c)| y * *c as f64).sum() };
        let h = 1e-6;
        for k in 0..p64.len() {
            let mut pp = p64.clone();
            pp[k] += h;
            let lp = loss(&pp);
            pp[k] -= 2.0 * h;
            let lm = loss(&pp);
            let fd = (lp - lm) / (2.0 * h);
            assert!((fd - g[k] as f64).abs() < 1e-4 + 1e-3 * fd.abs(), "param {k}: fd {fd} vs {}", g[k]);
        }
    }

    #[test]
    fn width_one_output_matches_finite_differences() {
        // The flow nets end in a width-1 layer, which takes its own forward/backward path.
        let mut rng = ChaCha8Rng::seed_from_u64(4);
        let sizes = [3, 6, 5, 1];
        let mlp = Mlp::new(&sizes, &mut rng);
        let n = 5;
        let x: Vec<f32> = (0..n * 3).map(|_| rng.gen_range(-1.0..1.0)).collect();
        let c: Vec<f32> = (0..n).map(|_| rng.gen_range(-1.0..1.0)).collect();
        let mut cache = MlpCache::default();
        mlp.forward(&x, &mut cache);
        let p64: Vec<f64> = mlp.params().iter().map(|&v| v as f64).collect();
        let x64: Vec<f64> = x.iter().map(|&v| v as f64).collect();
        for (a, b) in cache.output().iter().zip(forward_f64(&sizes, &p64, &x64)) {
            assert!((*a as f64 - b).abs() < 1e-5);
        }
        let mut g = vec![0.0; mlp.params().len()];
        mlp.backward(&mut cache, &c, &mut g);
        let loss = |p: &[f64]| -> f64 { forward_f64(&sizes, p, &x64).iter().zip(&c).map(|(y, c)| y * *c as f64).sum() };
        let h = 1e-6;
        for k in 0..p64.len() {
            let mut pp = p64.clone();
            pp[k] += h;
            let lp = loss(&pp);
            pp[k] -= 2.0 * h;
            let fd = (lp - loss(&pp)) / (2.0 * h);
            assert!((fd - g[k] as f64).abs() < 1e-4 + 1e-3 * fd.abs(), "param {k}: fd {fd} vs {}", g[k]);
        }
        // A width-1 hidden layer (not only the output) is covered too.
        let sizes = [2, 1, 4, 1];
        let mlp = Mlp::new(&sizes, &mut rng);
        let x: Vec<f32> = (0..n * 2).map(|_| rng.gen_range(-1.0..1.0)).collect();
        mlp.forward(&x, &mut cache);
        let mut g = vec![0.0; mlp.params().len()];
        mlp.backward(&mut cache, &c, &mut g);
        let p64: Vec<f64> = mlp.params().iter().map(|&v| v as f64).collect();
        let x64: Vec<f64> = x.iter().map(|&v| v as f64).collect();
        let loss = |p: &[f64]| -> f64 { forward_f64(&sizes, p, &x64).iter().zip(&c).map(|(y, c)| y * *c as f64).sum() };
        for k in 0..p64.len() {
            let mut pp = p64.clone();
            pp[k] += h;
            let lp = loss(&pp);
            pp[k] -= 2.0 * h;
            let fd = (lp - loss(&pp)) / (2.0 * h);
            assert!((fd - g[k] as f64).abs() < 1e-4 + 1e-3 * fd.abs(), "param {k}: fd {fd} vs {}", g[k]);
        }
    }

    /// Prints forward and backward time of a [20, 256, 256, 1] net on 2300 rows.
    #[test]
    #[ignore]
    fn flow_shape_timing() {
        let mut rng = ChaCha8Rng::seed_from_u64(5);
        let mlp = Mlp::new(&[20, 256, 256, 1], &mut rng);
        let x: Vec<f32> = (0..2300 * 20).map(|_| rng.gen_range(-1.0..1.0)).collect();
        let c = vec![0.01f32; 2300];
        let mut cache = MlpCache::default();
        let mut g = vec![0.0; mlp.params().len()];
        let (mut f, mut b) = (f64::MAX, f64::MAX);
        for _ in 0..20 {
            let t = std::time::Instant::now();
            mlp.forward(&x, &mut cache);
            let t1 = std::time::Instant::now();
            mlp.backward(&mut cache, &c, &mut g);
            f = f.min((t1 - t).as_secs_f64());
            b = b.min(t1.elapsed().as_secs_f64());
        }
        eprintln!("forward {:.2} ms, backward {:.2} ms", f * 1e3, b * 1e3);
    }

    #[test]
    fn init_is_within_pytorch_bounds() {
        let mut rng = ChaCha8Rng::seed_from_u64(3);
        let mlp = Mlp::new(&[16, 4, 1], &mut rng);
        let layout = mlp.tensor_layout();
        assert_eq!(layout[0].1, vec![4, 16]);
        assert!(mlp.params()[layout[0].2.clone()].iter().all(|w| w.abs() <= 0.25));
        assert!(mlp.params()[layout[2].2.clone()].iter().all(|w| w.abs() <= 0.5));
        assert_eq!(layout[3].2.end, mlp.params().len());
    }

    #[test]
    fn backward_matches_forward_mode_autodiff() {
        // Inverse-network shapes (width-3 output), enough rows for the blocked kernels:
        // grad . v from the backward pass against the exact directional derivative.
        let sizes = [5, 64, 48, 3];
        let (mut rng, mlp, x, c, g) = random_gradient(7, &sizes, 257, 2.0);
        for _ in 0..6 {
            let v: Vec<f64> = (0..g.len()).map(|_| rng.gen_range(-1.0..1.0)).collect();
            let y = dual_reference::forward(&sizes, &dual_reference::seeded(mlp.params(), &v), &x);
            let exact: f64 = y.iter().zip(&c).map(|(y, &c)| y.eps * f64::from(c)).sum();
            let ours: f64 = g.iter().zip(&v).map(|(&g, v)| f64::from(g) * v).sum();
            assert!((ours - exact).abs() <= 1e-4 * exact.abs().max(1.0), "grad . v {ours} vs autodiff {exact}");
        }
    }
}
