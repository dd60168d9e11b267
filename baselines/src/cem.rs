//! Action selection by the cross-entropy method over a utility Q_i(o, .) (COVDN, COMIX; the
//! reference `CQMixMAC.cem_sampling`): for each observation, x ~ N(mu, std) pre-tanh with
//! mu = 0, std = 1 at the start; Q at a = box(tanh(x)); the `elites` samples of highest Q refit
//! mu and the unbiased std; after `iterations` rounds the best sample of the last round is the
//! action. Batched: one forward pass per round over all observations' samples, its rows split
//! by observation between `threads` threads. The draws stay on the caller's thread, in order,
//! and each row's Q is computed the same way however the rows are split, so the actions do not
//! depend on the thread count (tested).

use rand::Rng;

use crate::config::CemConfig;
use crate::nets::{QCache, QNet};

/// A standard normal draw (Box-Muller).
pub fn normal(rng: &mut impl Rng) -> f32 {
    let u1: f32 = rng.gen_range(f32::MIN_POSITIVE..1.0);
    let u2: f32 = rng.gen();
    (-2.0 * u1.ln()).sqrt() * (std::f32::consts::TAU * u2).cos()
}

/// Map u in [-1, 1] to the box.
pub(crate) fn to_box(u: f32, low: f32, high: f32) -> f32 {
    low + 0.5 * (u + 1.0) * (high - low)
}

/// Reusable buffers of [`cem_actions`].
#[derive(Debug, Clone, Default)]
pub struct CemScratch {
    x: Vec<f32>,
    rows_x: Vec<f32>,
    rows_a: Vec<f32>,
    order: Vec<usize>,
    caches: Vec<QCache>,
    q: Vec<f32>,
}

/// CEM actions (`b x act_dim`) of utility `q` for observation rows `obs` (`b x obs_dim`), the
/// forward passes on up to `threads` threads.
#[allow(clippy::too_many_arguments)]
pub fn cem_actions(q: &QNet, obs: &[f32], low: &[f32], high: &[f32], cfg: &CemConfig, threads: usize, rng: &mut impl Rng, s: &mut CemScratch) -> Vec<f32> {
    let (od, ad, n) = (q.x_dim, q.act_dim, cfg.samples);
    let b = obs.len() / od.max(1);
    let mut mu = vec![0.0f32; b * ad];
    let mut sd = vec![1.0f32; b * ad];
    s.rows_x.clear();
    for r in 0..b {
        for _ in 0..n {
            s.rows_x.extend_from_slice(&obs[r * od..(r + 1) * od]);
        }
    }
    let mut best = vec![0.0f32; b * ad];
    for it in 0..cfg.iterations {
        s.x.clear();
        s.rows_a.clear();
        for r in 0..b {
            for _ in 0..n {
                for k in 0..ad {
                    let x = mu[r * ad + k] + sd[r * ad + k] * normal(rng);
                    s.x.push(x);
                    s.rows_a.push(to_box(x.tanh(), low[k], high[k]));
                }
            }
        }
        forward_split(q, &s.rows_x, &s.rows_a, n, threads.clamp(1, b.max(1)), &mut s.caches, &mut s.q);
        let qv = &s.q;
        let last = it + 1 == cfg.iterations;
        for r in 0..b {
            let qr = &qv[r * n..(r + 1) * n];
            s.order.clear();
            s.order.extend(0..n);
            // Highest Q first; NaN sorts last.
            s.order.sort_by(|&i, &j| qr[j].partial_cmp(&qr[i]).unwrap_or(std::cmp::Ordering::Equal));
            if last {
                let top = s.order[0];
                best[r * ad..(r + 1) * ad].copy_from_slice(&s.rows_a[(r * n + top) * ad..(r * n + top + 1) * ad]);
                continue;
            }
            let elites = &s.order[..cfg.elites];
            for k in 0..ad {
                let vals = elites.iter().map(|&e| s.x[(r * n + e) * ad + k]);
                let m = vals.clone().sum::<f32>() / cfg.elites as f32;
                let var = vals.map(|v| (v - m) * (v - m)).sum::<f32>() / (cfg.elites - 1) as f32;
                mu[r * ad + k] = m;
                sd[r * ad + k] = var.sqrt();
            }
        }
    }
    best
}

/// Q of rows `x`, `a` into `out`, on `threads` threads, each taking whole groups of `group`
/// rows (one observation's samples).
fn forward_split(q: &QNet, x: &[f32], a: &[f32], group: usize, threads: usize, caches: &mut Vec<QCache>, out: &mut Vec<f32>) {
    let (xd, ad) = (q.x_dim, q.act_dim);
    let rows = a.len() / ad.max(1);
    out.resize(rows, 0.0);
    caches.resize_with(threads, QCache::default);
    if threads == 1 {
        out.copy_from_slice(q.forward(x, a, &mut caches[0]));
        return;
    }
    let per = rows.div_ceil(group).div_ceil(threads) * group;
    std::thread::scope(|scope| {
        for (((cache, out), x), a) in caches.iter_mut().zip(out.chunks_mut(per)).zip(x.chunks(per * xd)).zip(a.chunks(per * ad)) {
            scope.spawn(move || out.copy_from_slice(q.forward(x, a, cache)));
        }
    });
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

    /// The grid's shapes (the MPE and MaMuJoCo hidden widths, a batch of next observations):
    /// the same actions, bit for bit, on 1, 2 and 3 threads.
    #[test]
    fn the_actions_do_not_depend_on_the_thread_count() {
        let cfg = CemConfig { samples: 64, elites: 6, iterations: 2 };
        for (od, ad, hidden, b) in [(16, 2, vec![64, 64], 37), (12, 3, vec![400, 400], 9)] {
            let mut rng = ChaCha8Rng::seed_from_u64(11);
            let q = QNet::new(od, ad, &hidden, &mut rng);
            let obs: Vec<f32> = (0..b * od).map(|_| normal(&mut rng)).collect();
            let (low, high) = (vec![-1.0; ad], vec![0.5; ad]);
            let run = |threads| cem_actions(&q, &obs, &low, &high, &cfg, threads, &mut ChaCha8Rng::seed_from_u64(3), &mut CemScratch::default());
            let one = run(1);
            assert_eq!(one.len(), b * ad);
            for threads in [2, 3] {
                assert_eq!(run(threads), one, "hidden {hidden:?}: {threads} threads changed the actions");
            }
        }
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
