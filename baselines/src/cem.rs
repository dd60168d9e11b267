//! Action selection by the cross-entropy method over a utility Q_i(o, .) (COVDN, COMIX; the
//! reference `CQMixMAC.cem_sampling`): for each observation, x ~ N(mu, std) pre-tanh with
//! mu = 0, std = 1 at the start; Q at a = box(tanh(x)); the `elites` samples of highest Q refit
//! mu and the unbiased std; after `iterations` rounds the best sample of the last round is the
//! action. Batched: one forward pass per round over all observations' samples, each
//! observation's part of the first layer computed once for its samples and rounds
//! ([`QNet::forward_grouped`]). The observations are split between `threads` threads (samples,
//! forward pass, elites); the draws stay on the caller's thread, in order, and each row is
//! computed the same way however the rows are split, so the actions do not depend on the thread
//! count (tested against the plain loop).

use rand::Rng;

use crate::config::CemConfig;
use crate::nets::{QCache, QNet};

/// A standard normal draw (Box-Muller).
pub fn normal(rng: &mut impl Rng) -> f32 {
    normal_from(uniforms(rng))
}

/// The two uniforms of one [`normal`] draw, in the order it takes them.
fn uniforms(rng: &mut impl Rng) -> [f32; 2] {
    let u1: f32 = rng.gen_range(f32::MIN_POSITIVE..1.0);
    let u2: f32 = rng.gen();
    [u1, u2]
}

/// Box-Muller of `[u1, u2]`.
fn normal_from([u1, u2]: [f32; 2]) -> f32 {
    (-2.0 * u1.ln()).sqrt() * (std::f32::consts::TAU * u2).cos()
}

/// tanh in f32 without the libm call (`tanhf` and its `expm1f` were a quarter of a COVDN
/// update, `perf`, BENCHMARKS "CEM"): the odd rational minimax approximation p(x) / q(x) of
/// degrees 13 and 6 in x that Eigen and XLA use for f32, on x clamped to +-7.905 (beyond which
/// tanh rounds to +-1 in f32), x itself below 4e-4. Within 5e-7 of tanh (tested in f64; 8 f32
/// ulps near +-1, far below what moves a CEM sample).
#[inline]
pub(crate) fn tanh(x: f32) -> f32 {
    const CLAMP: f32 = 7.905_311;
    const P: [f32; 7] = [4.893_524_6e-3, 6.372_619_3e-4, 1.485_722_4e-5, 5.122_297e-8, -8.604_672e-11, 2.000_188e-13, -2.760_768_5e-16];
    const Q: [f32; 4] = [4.893_525e-3, 2.268_434_6e-3, 1.185_347e-4, 1.198_258_4e-6];
    if x.abs() < 4e-4 {
        return x;
    }
    let x = x.clamp(-CLAMP, CLAMP);
    let x2 = x * x;
    let p = x * P.iter().rev().fold(0.0, |acc, c| acc * x2 + c);
    let q = Q.iter().rev().fold(0.0, |acc, c| acc * x2 + c);
    p / q
}

/// Map u in [-1, 1] to the box.
pub(crate) fn to_box(u: f32, low: f32, high: f32) -> f32 {
    low + 0.5 * (u + 1.0) * (high - low)
}

/// Reusable buffers of [`cem_actions`].
#[derive(Debug, Clone, Default)]
pub struct CemScratch {
    u: Vec<[f32; 2]>,
    x: Vec<f32>,
    rows_a: Vec<f32>,
    workers: Vec<Worker>,
}

/// One thread's buffers.
#[derive(Debug, Clone, Default)]
struct Worker {
    cache: QCache,
    order: Vec<usize>,
    /// The observations' part of the first layer ([`QNet::x_pre`]), from the first round.
    pre: Vec<f32>,
}

/// CEM actions (`b x act_dim`) of utility `q` for observation rows `obs` (`b x obs_dim`), on up
/// to `threads` threads.
#[allow(clippy::too_many_arguments)]
pub fn cem_actions(q: &QNet, obs: &[f32], low: &[f32], high: &[f32], cfg: &CemConfig, threads: usize, rng: &mut impl Rng, s: &mut CemScratch) -> Vec<f32> {
    let (od, ad, n) = (q.x_dim, q.act_dim, cfg.samples);
    let b = obs.len() / od.max(1);
    let mut mu = vec![0.0f32; b * ad];
    let mut sd = vec![1.0f32; b * ad];
    let mut best = vec![0.0f32; b * ad];
    s.x.resize(b * n * ad, 0.0);
    s.rows_a.resize(b * n * ad, 0.0);
    let threads = threads.clamp(1, b.max(1));
    s.workers.resize_with(threads, Worker::default);
    // Observations per thread, and the rows of their samples.
    let per = b.div_ceil(threads).max(1);
    let per_a = per * n * ad;
    for it in 0..cfg.iterations {
        // The draws on this thread, observation by observation, sample by sample.
        s.u.clear();
        s.u.extend((0..b * n * ad).map(|_| uniforms(rng)));
        let round = Round { q, low, high, cfg, first: it == 0, last: it + 1 == cfg.iterations };
        let jobs = s
            .workers
            .iter_mut()
            .zip(s.u.chunks(per_a.max(1)))
            .zip(s.x.chunks_mut(per_a.max(1)))
            .zip(s.rows_a.chunks_mut(per_a.max(1)))
            .zip(obs[..b * od].chunks((per * od).max(1)))
            .zip(mu.chunks_mut(per * ad.max(1)).zip(sd.chunks_mut(per * ad.max(1))).zip(best.chunks_mut(per * ad.max(1))))
            .map(|(((((w, u), x), a), obs), ((mu, sd), best))| Share { w, u, x, a, obs, mu, sd, best });
        if threads == 1 {
            jobs.for_each(|job| round.run(job));
        } else {
            std::thread::scope(|scope| {
                for job in jobs {
                    scope.spawn(|| round.run(job));
                }
            });
        }
    }
    best
}

/// One CEM round's settings.
struct Round<'a> {
    q: &'a QNet,
    low: &'a [f32],
    high: &'a [f32],
    cfg: &'a CemConfig,
    first: bool,
    last: bool,
}

/// One thread's observations in a round: their draws, samples, rows and distributions.
struct Share<'a> {
    w: &'a mut Worker,
    u: &'a [[f32; 2]],
    x: &'a mut [f32],
    a: &'a mut [f32],
    obs: &'a [f32],
    mu: &'a mut [f32],
    sd: &'a mut [f32],
    best: &'a mut [f32],
}

impl Round<'_> {
    /// Samples at mu + sd * N(0, 1) (pre-tanh), Q of each, then per observation the elites'
    /// mean and unbiased std, or in the last round the best sample.
    fn run(&self, s: Share<'_>) {
        let (ad, n) = (self.q.act_dim, self.cfg.samples);
        let obs = s.mu.len() / ad.max(1);
        for r in 0..obs {
            for j in 0..n {
                for k in 0..ad {
                    let i = (r * n + j) * ad + k;
                    let x = s.mu[r * ad + k] + s.sd[r * ad + k] * normal_from(s.u[i]);
                    s.x[i] = x;
                    s.a[i] = to_box(tanh(x), self.low[k], self.high[k]);
                }
            }
        }
        if self.first {
            s.w.pre = self.q.x_pre(s.obs);
        }
        let qv = self.q.forward_grouped(&s.w.pre, s.a, n, &mut s.w.cache);
        let order = &mut s.w.order;
        for r in 0..obs {
            let qr = &qv[r * n..(r + 1) * n];
            order.clear();
            order.extend(0..n);
            // Highest Q first; NaN sorts last.
            order.sort_by(|&i, &j| qr[j].partial_cmp(&qr[i]).unwrap_or(std::cmp::Ordering::Equal));
            if self.last {
                let top = order[0];
                s.best[r * ad..(r + 1) * ad].copy_from_slice(&s.a[(r * n + top) * ad..(r * n + top + 1) * ad]);
                continue;
            }
            let elites = &order[..self.cfg.elites];
            for k in 0..ad {
                let vals = elites.iter().map(|&e| s.x[(r * n + e) * ad + k]);
                let m = vals.clone().sum::<f32>() / self.cfg.elites as f32;
                let var = vals.map(|v| (v - m) * (v - m)).sum::<f32>() / (self.cfg.elites - 1) as f32;
                s.mu[r * ad + k] = m;
                s.sd[r * ad + k] = var.sqrt();
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::SeedableRng;
    use rand_chacha::ChaCha8Rng;

    #[test]
    fn cem_finds_the_maximum_of_a_known_utility() {
        // Q(o, a) = -(a - 0.5)^2 made from a ReLU net is awkward; instead a linear Q with a
        // positive slope in the action: the maximiser is the box's upper corner, and CEM with
        // the reference settings must get close to it (tanh samples saturate toward +1).
        let mut rng = ChaCha8Rng::seed_from_u64(5);
        let mut q = QNet::new(2, 1, &[4], &mut rng);
        let p = q.mlp.params_mut();
        p.iter_mut().for_each(|v| *v = 0.0);
        // Hidden unit 0 = ReLU(a + 2) (input 2 is the action), output = hidden 0.
        p[2] = 1.0; // W0[0, 2]
        p[12] = 2.0; // b0[0]
        p[16] = 1.0; // W1[0, 0]
        let cfg = CemConfig { samples: 64, elites: 6, iterations: 2 };
        let obs = vec![0.3, -0.2, 1.0, 1.0];
        let a = cem_actions(&q, &obs, &[0.0], &[2.0], &cfg, 1, &mut rng, &mut CemScratch::default());
        assert_eq!(a.len(), 2);
        for v in a {
            assert!((1.8..=2.0).contains(&v), "CEM action {v} should be near the upper corner 2.0");
        }
    }

    /// CEM as the plain one-thread loop over observations, samples and action dimensions
    /// (the implementation before the work was split between threads; its Q is
    /// `forward_grouped`, which `nets::tests` checks against `forward` on the full rows).
    fn plain_cem(q: &QNet, obs: &[f32], low: &[f32], high: &[f32], cfg: &CemConfig, rng: &mut impl Rng) -> Vec<f32> {
        let (od, ad, n) = (q.x_dim, q.act_dim, cfg.samples);
        let b = obs.len() / od;
        let (mut mu, mut sd, mut best) = (vec![0.0f32; b * ad], vec![1.0f32; b * ad], vec![0.0f32; b * ad]);
        for it in 0..cfg.iterations {
            let (mut xs, mut rows_a) = (Vec::new(), Vec::new());
            for r in 0..b {
                for _ in 0..n {
                    for k in 0..ad {
                        let x = mu[r * ad + k] + sd[r * ad + k] * normal(rng);
                        xs.push(x);
                        rows_a.push(to_box(tanh(x), low[k], high[k]));
                    }
                }
            }
            let qv = q.forward_grouped(&q.x_pre(obs), &rows_a, n, &mut QCache::default()).to_vec();
            for r in 0..b {
                let qr = &qv[r * n..(r + 1) * n];
                let mut order: Vec<usize> = (0..n).collect();
                order.sort_by(|&i, &j| qr[j].partial_cmp(&qr[i]).unwrap_or(std::cmp::Ordering::Equal));
                if it + 1 == cfg.iterations {
                    best[r * ad..(r + 1) * ad].copy_from_slice(&rows_a[(r * n + order[0]) * ad..(r * n + order[0] + 1) * ad]);
                    continue;
                }
                for k in 0..ad {
                    let vals: Vec<f32> = order[..cfg.elites].iter().map(|&e| xs[(r * n + e) * ad + k]).collect();
                    let m = vals.iter().sum::<f32>() / cfg.elites as f32;
                    mu[r * ad + k] = m;
                    sd[r * ad + k] = (vals.iter().map(|v| (v - m) * (v - m)).sum::<f32>() / (cfg.elites - 1) as f32).sqrt();
                }
            }
        }
        best
    }

    /// The grid's shapes (the MPE and MaMuJoCo hidden widths, a batch of next observations):
    /// the plain loop's actions, bit for bit, on 1, 2 and 3 threads, and with reused buffers.
    #[test]
    fn the_actions_do_not_depend_on_the_thread_count() {
        let cfg = CemConfig { samples: 64, elites: 6, iterations: 2 };
        for (od, ad, hidden, b) in [(16, 2, vec![64, 64], 37), (12, 3, vec![400, 400], 9)] {
            let mut rng = ChaCha8Rng::seed_from_u64(11);
            let q = QNet::new(od, ad, &hidden, &mut rng);
            let obs: Vec<f32> = (0..b * od).map(|_| normal(&mut rng)).collect();
            let (low, high) = (vec![-1.0; ad], vec![0.5; ad]);
            let plain = plain_cem(&q, &obs, &low, &high, &cfg, &mut ChaCha8Rng::seed_from_u64(3));
            assert_eq!(plain.len(), b * ad);
            let mut scratch = CemScratch::default();
            for threads in [1, 2, 3, 2] {
                let a = cem_actions(&q, &obs, &low, &high, &cfg, threads, &mut ChaCha8Rng::seed_from_u64(3), &mut scratch);
                assert_eq!(a, plain, "hidden {hidden:?}: {threads} threads changed the actions");
            }
        }
    }

    #[test]
    fn tanh_is_within_5e_7_of_the_f64_tanh() {
        let mut worst = (0.0f64, 0.0f32);
        for i in -2_000_000..=2_000_000 {
            let x = i as f32 * 5e-6; // [-10, 10]
            let e = (f64::from(tanh(x)) - f64::from(x).tanh()).abs();
            if e > worst.0 {
                worst = (e, x);
            }
        }
        assert!(worst.0 <= 5e-7, "tanh({}) is {} off", worst.1, worst.0);
        for x in [f32::INFINITY, f32::NEG_INFINITY, 1e30, -1e30] {
            assert_eq!(tanh(x), x.signum(), "tanh({x})");
        }
        assert!(tanh(f32::NAN).is_nan(), "tanh(NaN) must stay NaN");
    }

    #[test]
    fn normal_has_unit_moments() {
        let mut rng = ChaCha8Rng::seed_from_u64(6);
        let xs: Vec<f32> = (0..50_000).map(|_| normal(&mut rng)).collect();
        let m = xs.iter().sum::<f32>() / xs.len() as f32;
        let v = xs.iter().map(|x| (x - m) * (x - m)).sum::<f32>() / xs.len() as f32;
        assert!(m.abs() < 0.02 && (v - 1.0).abs() < 0.03, "mean {m}, var {v}");
    }
}
