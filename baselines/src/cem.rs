//! Action selection by the cross-entropy method over a utility Q_i(o, .) (COVDN, COMIX; the
//! reference `CQMixMAC.cem_sampling`): for each observation, x ~ N(mu, std) pre-tanh with
//! mu = 0, std = 1 at the start; Q at a = box(tanh(x)); the `elites` samples of highest Q refit
//! mu and the unbiased std; after `iterations` rounds the best sample of the last round is the
//! action.
//!
//! Each observation's rounds are independent of the others', so the observations are split
//! between `threads` threads in blocks of [`BLOCK`] and each block runs all its rounds at once
//! (its buffers stay in cache). Q comes from [`CandidateQ`] (each observation's part of the
//! first layer computed once; the sweep for one action dimension). The draws of observation
//! r in round k are a ChaCha8 stream of their own (stream r * iterations + k of a key drawn
//! from the caller's rng), so the actions do not depend on the thread count.

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

use crate::config::CemConfig;
use crate::nets::{simd, CandidateCache, CandidateQ, Kernel, QNet};

/// A standard normal draw (Box-Muller, the cosine branch).
pub fn normal(rng: &mut impl Rng) -> f32 {
    let u1: f32 = rng.gen_range(f32::MIN_POSITIVE..1.0);
    let u2: f32 = rng.gen();
    (-2.0 * u1.ln()).sqrt() * (std::f32::consts::TAU * u2).cos()
}

/// tanh in f32 without the libm call (`tanhf` and its `expm1f` were a quarter of a COVDN
/// update, `perf`, BENCHMARKS "CEM"): the odd rational minimax approximation p(x) / q(x) of
/// degrees 13 and 6 in x that Eigen and XLA use for f32, on x clamped to +-7.905 (beyond which
/// tanh rounds to +-1 in f32), x itself below 4e-4. Within 5e-7 of tanh (tested in f64; 8 f32
/// ulps near +-1, far below what moves a CEM sample).
#[inline(always)]
pub(crate) fn tanh(x: f32) -> f32 {
    const CLAMP: f32 = 7.905_311;
    const P: [f32; 7] = [4.893_524_6e-3, 6.372_619_3e-4, 1.485_722_4e-5, 5.122_297e-8, -8.604_672e-11, 2.000_188e-13, -2.760_768_5e-16];
    const Q: [f32; 4] = [4.893_525e-3, 2.268_434_6e-3, 1.185_347e-4, 1.198_258_4e-6];
    let c = x.clamp(-CLAMP, CLAMP);
    let x2 = c * c;
    let p = c * P.iter().rev().fold(0.0, |acc, c| acc * x2 + c);
    let q = Q.iter().rev().fold(0.0, |acc, c| acc * x2 + c);
    // A select, not a branch: the loops over samples vectorise.
    if x.abs() < 4e-4 {
        x
    } else {
        p / q
    }
}

/// Map u in [-1, 1] to the box.
#[inline(always)]
pub(crate) fn to_box(u: f32, low: f32, high: f32) -> f32 {
    low + 0.5 * (u + 1.0) * (high - low)
}

/// ln(x) for normal positive f32 `x` (Cephes `logf`: x = m 2^e with m in [sqrt(1/2),
/// sqrt(2)), ln(m) by a degree-9 polynomial in m - 1); within 2e-7 (1 + |ln x|) of ln on
/// [2^-24, 1] (tested in f64). No branches, so loops over it vectorise.
#[inline(always)]
fn ln(x: f32) -> f32 {
    const P: [f32; 9] =
        [7.037_683_6e-2, -1.151_461e-1, 1.167_699_9e-1, -1.242_014_1e-1, 1.424_932_3e-1, -1.666_805_8e-1, 2.000_071_4e-1, -2.499_999_4e-1, 3.333_333e-1];
    let bits = x.to_bits();
    let e = ((bits >> 23) & 0xff) as i32 - 126;
    // m in [0.5, 1).
    let m = f32::from_bits((bits & 0x007f_ffff) | 0x3f00_0000);
    let small = m < std::f32::consts::FRAC_1_SQRT_2;
    let e = (e - i32::from(small)) as f32;
    let f = if small { m + m - 1.0 } else { m - 1.0 };
    let z = f * f;
    let y = P.iter().fold(0.0, |acc, c| acc * f + c) * f * z - 2.121_944_4e-4 * e - 0.5 * z;
    f + y + 0.693_359_4 * e
}

/// sin(2 pi t) for t in [-1.5, 1.5]: t folded onto [-1/4, 1/4] (t - round(t) by selects,
/// then sin(pi - x) = sin x), then the Taylor polynomial of degree 11 (its error there is
/// below 6e-8).
#[inline(always)]
fn sin_2pi(t: f32) -> f32 {
    const C: [f32; 6] = [-15.094_643, 42.058_693, -76.705_86, 81.605_25, -41.341_7, std::f32::consts::TAU];
    let t = if t > 0.5 {
        t - 1.0
    } else if t < -0.5 {
        t + 1.0
    } else {
        t
    };
    let t = if t > 0.25 {
        0.5 - t
    } else if t < -0.25 {
        -0.5 - t
    } else {
        t
    };
    let t2 = t * t;
    t * C.iter().fold(0.0, |acc, c| acc * t2 + c)
}

/// Fill `out` with standard normal draws from `rng`: Box-Muller on pairs of 24-bit uniforms
/// u1 in (0, 1], u2 in [0, 1), both of its outputs used (r cos into the first half of
/// `out`, r sin into the second; an odd count drops the last sine); `bits` is scratch.
#[inline(always)]
pub(crate) fn fill_normals(rng: &mut ChaCha8Rng, out: &mut [f32], bits: &mut Vec<u32>) {
    let pairs = out.len().div_ceil(2);
    bits.resize(2 * pairs, 0);
    rng.fill(&mut bits[..]);
    let (b1, b2) = bits.split_at(pairs);
    let (cos, sin) = out.split_at_mut(pairs);
    let (cos_paired, cos_odd) = cos.split_at_mut(sin.len());
    for (((c, s), &b1), &b2) in cos_paired.iter_mut().zip(sin.iter_mut()).zip(b1).zip(b2) {
        [*c, *s] = box_muller(b1, b2);
    }
    if let Some(c) = cos_odd.first_mut() {
        *c = box_muller(b1[pairs - 1], b2[pairs - 1])[0];
    }
}

/// The pair (r cos, r sin) of Box-Muller from the random words `b1`, `b2`.
#[inline(always)]
fn box_muller(b1: u32, b2: u32) -> [f32; 2] {
    const UNIT: f32 = 1.0 / (1u32 << 24) as f32;
    let u1 = ((b1 >> 8) + 1) as f32 * UNIT;
    let u2 = (b2 >> 8) as f32 * UNIT;
    let r = (-2.0 * ln(u1)).sqrt();
    [r * sin_2pi(0.25 - u2), r * sin_2pi(u2)]
}

/// The normal draws of observation `row` in round `round` of `rounds`: [`fill_normals`] on
/// stream `row * rounds + round` of `key`.
#[inline(always)]
pub(crate) fn draws(key: &ChaCha8Rng, row: usize, round: usize, rounds: usize, out: &mut [f32], bits: &mut Vec<u32>) {
    let mut rng = key.clone();
    rng.set_stream((row * rounds + round) as u64);
    fill_normals(&mut rng, out, bits);
}

/// Observations per block of a thread's share: 16 x 64 samples of 64-wide rows is 256 KiB a
/// buffer, inside the 1 MiB L2 of the machine that measured it (BENCHMARKS "CEM target
/// utilities").
pub const BLOCK: usize = 16;

/// Reusable buffers of [`cem_actions`].
#[derive(Debug, Clone, Default)]
pub struct CemScratch {
    q: CandidateQ,
    workers: Vec<Worker>,
}

/// One thread's buffers, for one block.
#[derive(Debug, Clone, Default)]
struct Worker {
    cache: CandidateCache,
    /// The block's normal draws, then its pre-tanh samples, `rows x act_dim`.
    x: Vec<f32>,
    /// The samples' actions in the box.
    a: Vec<f32>,
    mu: Vec<f32>,
    sd: Vec<f32>,
    bits: Vec<u32>,
    top: Vec<usize>,
}

/// CEM actions (`b x act_dim`) of utility `q` for observation rows `obs` (`b x obs_dim`), on up
/// to `threads` threads.
#[allow(clippy::too_many_arguments)]
pub fn cem_actions(q: &QNet, obs: &[f32], low: &[f32], high: &[f32], cfg: &CemConfig, threads: usize, rng: &mut impl Rng, s: &mut CemScratch) -> Vec<f32> {
    let (od, ad) = (q.x_dim, q.act_dim);
    let b = obs.len() / od.max(1);
    let key = ChaCha8Rng::from_seed(rng.gen());
    let mut best = vec![0.0f32; b * ad];
    if b == 0 {
        return best;
    }
    s.q.load(q);
    // Whole blocks per thread, so that every block is the same set of rows on any thread count.
    let blocks = b.div_ceil(BLOCK);
    let threads = threads.clamp(1, blocks);
    let per = blocks.div_ceil(threads) * BLOCK;
    s.workers.resize_with(threads, Worker::default);
    let job = Job { q, eval: &s.q, low, high, cfg, key: &key };
    let shares = s.workers.iter_mut().zip(obs[..b * od].chunks(per * od).zip(best.chunks_mut(per * ad))).enumerate();
    if threads == 1 {
        shares.for_each(|(t, (w, (obs, best)))| job.run(w, t * per, obs, best));
    } else {
        let job = &job;
        std::thread::scope(|scope| {
            for (t, (w, (obs, best))) in shares {
                scope.spawn(move || job.run(w, t * per, obs, best));
            }
        });
    }
    best
}

/// What every thread of one [`cem_actions`] call shares.
struct Job<'a> {
    q: &'a QNet,
    eval: &'a CandidateQ,
    low: &'a [f32],
    high: &'a [f32],
    cfg: &'a CemConfig,
    key: &'a ChaCha8Rng,
}

impl Job<'_> {
    /// The CEM of one thread's observations `obs`, the first of them row `first` of the call,
    /// block by block; their actions into `best`.
    fn run(&self, w: &mut Worker, first: usize, obs: &[f32], best: &mut [f32]) {
        simd(Blocks { job: self, w, first, obs, best });
    }

    /// All rounds of the observations `obs`, the first of them row `first` of the call.
    #[inline(always)]
    fn block(&self, w: &mut Worker, first: usize, obs: &[f32], best: &mut [f32]) {
        let (ad, n, rounds) = (self.q.act_dim, self.cfg.samples, self.cfg.iterations);
        let b = best.len() / ad.max(1);
        let pre = self.q.x_pre(obs);
        w.mu.clear();
        w.mu.resize(b * ad, 0.0);
        w.sd.clear();
        w.sd.resize(b * ad, 1.0);
        w.x.resize(b * n * ad, 0.0);
        w.a.resize(b * n * ad, 0.0);
        for round in 0..rounds {
            for (r, z) in w.x.chunks_exact_mut(n * ad).enumerate() {
                draws(self.key, first + r, round, rounds, z, &mut w.bits);
            }
            self.samples(w);
            let qv = self.eval.q_values(&pre, &w.a, n, &mut w.cache);
            for r in 0..b {
                let qr = &qv[r * n..(r + 1) * n];
                let at = |e: usize| (r * n + e) * ad..(r * n + e + 1) * ad;
                if round + 1 == rounds {
                    best[r * ad..(r + 1) * ad].copy_from_slice(&w.a[at(argmax(qr))]);
                    continue;
                }
                top(qr, self.cfg.elites, &mut w.top);
                refit(&w.top, |e| &w.x[at(e)], &mut w.mu[r * ad..(r + 1) * ad], &mut w.sd[r * ad..(r + 1) * ad]);
            }
        }
    }

    /// x = mu + sd * z over the draws z in `w.x`, in place, and their actions box(tanh(x)),
    /// tanh in a pass of its own over the block (it vectorises there).
    #[inline(always)]
    fn samples(&self, w: &mut Worker) {
        let (ad, n) = (self.q.act_dim, self.cfg.samples);
        for ((xs, mu), sd) in w.x.chunks_exact_mut(n * ad).zip(w.mu.chunks_exact(ad)).zip(w.sd.chunks_exact(ad)) {
            for x in xs.chunks_exact_mut(ad) {
                for k in 0..ad {
                    x[k] = mu[k] + sd[k] * x[k];
                }
            }
        }
        for (a, x) in w.a.iter_mut().zip(&w.x) {
            *a = tanh(*x);
        }
        for a in w.a.chunks_exact_mut(ad) {
            for k in 0..ad {
                a[k] = to_box(a[k], self.low[k], self.high[k]);
            }
        }
    }
}

/// A thread's share of [`Job::run`] as a [`Kernel`].
struct Blocks<'a> {
    job: &'a Job<'a>,
    w: &'a mut Worker,
    first: usize,
    obs: &'a [f32],
    best: &'a mut [f32],
}

impl Kernel for Blocks<'_> {
    type Output = ();
    #[inline(always)]
    fn run(self) {
        let (od, ad) = (self.job.q.x_dim, self.job.q.act_dim);
        for (k, (obs, best)) in self.obs.chunks(BLOCK * od).zip(self.best.chunks_mut(BLOCK * ad)).enumerate() {
            self.job.block(self.w, self.first + k * BLOCK, obs, best);
        }
    }
}

/// `q[i]` is ranked above `q[j]`: higher Q first, NaN last, the lower index first among equals
/// (the order of a stable sort by descending Q).
#[inline(always)]
fn above(q: &[f32], i: usize, j: usize) -> bool {
    let key = |v: f32| if v.is_nan() { f32::NEG_INFINITY } else { v };
    let (a, b) = (key(q[i]), key(q[j]));
    a > b || (a == b && i < j)
}

/// The index of the best Q (the first of [`above`]'s order).
#[inline(always)]
fn argmax(q: &[f32]) -> usize {
    (1..q.len()).fold(0, |best, i| if above(q, i, best) { i } else { best })
}

/// The `k` best indices of `q` in [`above`]'s order, best first, into `top` (insertion into
/// a list of `k`: no full sort of the samples).
#[inline(always)]
fn top(q: &[f32], k: usize, top: &mut Vec<usize>) {
    top.clear();
    for i in 0..q.len() {
        if top.len() == k && !above(q, i, top[k - 1]) {
            continue;
        }
        if top.len() == k {
            top.pop();
        }
        let at = top.iter().position(|&j| above(q, i, j)).unwrap_or(top.len());
        top.insert(at, i);
    }
}

/// mu and the unbiased std of the elites' pre-tanh samples `x(e)`, dimension by dimension,
/// summed in the elites' order.
#[inline(always)]
fn refit<'x>(elites: &[usize], x: impl Fn(usize) -> &'x [f32], mu: &mut [f32], sd: &mut [f32]) {
    let ne = elites.len() as f32;
    for k in 0..mu.len() {
        let m = elites.iter().map(|&e| x(e)[k]).sum::<f32>() / ne;
        let var = elites.iter().map(|&e| (x(e)[k] - m) * (x(e)[k] - m)).sum::<f32>() / (ne - 1.0);
        mu[k] = m;
        sd[k] = var.sqrt();
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::nets::QCache;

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

    /// CEM as the plain one-thread loop over observations, samples and action dimensions, on
    /// the same draws as [`cem_actions`] ([`draws`]): Q from [`QNet::forward`] on the full rows
    /// `[o; a]`, elites by a full stable sort.
    fn plain_cem(q: &QNet, obs: &[f32], low: &[f32], high: &[f32], cfg: &CemConfig, rng: &mut impl Rng) -> Vec<f32> {
        let (od, ad, n) = (q.x_dim, q.act_dim, cfg.samples);
        let b = obs.len() / od;
        let key = ChaCha8Rng::from_seed(rng.gen());
        let (mut mu, mut sd, mut best) = (vec![0.0f32; b * ad], vec![1.0f32; b * ad], vec![0.0f32; b * ad]);
        let (mut z, mut bits) = (vec![0.0f32; n * ad], Vec::new());
        for it in 0..cfg.iterations {
            let (mut xs, mut rows_o, mut rows_a) = (Vec::new(), Vec::new(), Vec::new());
            for r in 0..b {
                draws(&key, r, it, cfg.iterations, &mut z, &mut bits);
                for j in 0..n {
                    rows_o.extend_from_slice(&obs[r * od..(r + 1) * od]);
                    for k in 0..ad {
                        let x = mu[r * ad + k] + sd[r * ad + k] * z[j * ad + k];
                        xs.push(x);
                        rows_a.push(to_box(tanh(x), low[k], high[k]));
                    }
                }
            }
            let qv = q.forward(&rows_o, &rows_a, &mut QCache::default()).to_vec();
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

    /// A utility with widths `[od + ad, hidden..., 1]`, `b` observations and a box.
    fn setup(od: usize, ad: usize, hidden: &[usize], b: usize) -> (QNet, Vec<f32>, Vec<f32>, Vec<f32>) {
        let mut rng = ChaCha8Rng::seed_from_u64(11);
        let q = QNet::new(od, ad, hidden, &mut rng);
        let obs: Vec<f32> = (0..b * od).map(|_| normal(&mut rng)).collect();
        (q, obs, vec![-1.0; ad], vec![0.5; ad])
    }

    /// The grid's shapes (food collection N = 3: obs 20, action 5, [64, 64]; reacher: obs 8
    /// and 11, action 1, [400, 400]) and the odd ones (no hidden layer; one action dimension
    /// with one or three hidden layers): the plain loop's actions on the same draws, up to
    /// float rounding in Q (an elite swap between two samples whose Q differ by rounding would
    /// show as a large difference).
    #[test]
    fn the_actions_match_the_plain_loop_on_the_same_draws() {
        let cfg = CemConfig { samples: 64, elites: 6, iterations: 2 };
        let shapes: [(usize, usize, Vec<usize>, usize); 7] = [
            (20, 5, vec![64, 64], 37),
            (8, 1, vec![400, 400], 21),
            (11, 1, vec![400, 400], 21),
            (12, 3, vec![400, 400], 9),
            (6, 2, vec![], 13),
            (6, 1, vec![16], 13),
            (6, 1, vec![32, 16, 8], 13),
        ];
        for (od, ad, hidden, b) in shapes {
            let (q, obs, low, high) = setup(od, ad, &hidden, b);
            for seed in [3, 4] {
                let plain = plain_cem(&q, &obs, &low, &high, &cfg, &mut ChaCha8Rng::seed_from_u64(seed));
                let got = cem_actions(&q, &obs, &low, &high, &cfg, 1, &mut ChaCha8Rng::seed_from_u64(seed), &mut CemScratch::default());
                assert_eq!(got.len(), b * ad);
                let (mut ties, mut worst) = (0, 0.0f32);
                for (r, (g, p)) in got.chunks_exact(ad).zip(plain.chunks_exact(ad)).enumerate() {
                    let off = g.iter().zip(p).map(|(g, p)| (g - p).abs()).fold(0.0f32, f32::max);
                    if off <= 1e-4 {
                        continue;
                    }
                    // Another action only where the last round's best two Q tie up to rounding.
                    let o = &obs[r * od..(r + 1) * od];
                    let (qg, qp) = (q.forward(o, g, &mut QCache::default())[0], q.forward(o, p, &mut QCache::default())[0]);
                    worst = worst.max((qg - qp).abs() / (1.0 + qp.abs()));
                    ties += 1;
                }
                let at = format!("obs {od}, action {ad}, hidden {hidden:?}, seed {seed}");
                assert!(worst <= 1e-6 && ties * 10 <= b, "{at}: {ties} actions off the plain loop's, their Q up to {worst} apart");
            }
        }
    }

    /// The grid's shapes: the same actions, bit for bit, on 1, 2 and 3 threads, and with reused
    /// buffers (also across shapes).
    #[test]
    fn the_actions_do_not_depend_on_the_thread_count() {
        let cfg = CemConfig { samples: 64, elites: 6, iterations: 2 };
        let mut scratch = CemScratch::default();
        for (od, ad, hidden, b) in [(20, 5, vec![64, 64], 37), (11, 1, vec![400, 400], 19)] {
            let (q, obs, low, high) = setup(od, ad, &hidden, b);
            let one = cem_actions(&q, &obs, &low, &high, &cfg, 1, &mut ChaCha8Rng::seed_from_u64(3), &mut CemScratch::default());
            for threads in [2, 3, 1, 2] {
                let a = cem_actions(&q, &obs, &low, &high, &cfg, threads, &mut ChaCha8Rng::seed_from_u64(3), &mut scratch);
                assert_eq!(a, one, "hidden {hidden:?}: {threads} threads changed the actions");
            }
        }
    }

    #[test]
    fn the_elites_are_those_of_a_stable_sort_by_descending_q() {
        let mut rng = ChaCha8Rng::seed_from_u64(9);
        let mut t = Vec::new();
        for case in 0..200 {
            // Few distinct values, so that ties are common; some NaN.
            let q: Vec<f32> = (0..64).map(|_| if rng.gen_bool(0.05) { f32::NAN } else { rng.gen_range(0..(2 + case % 20)) as f32 }).collect();
            let mut order: Vec<usize> = (0..64).collect();
            let key = |v: f32| if v.is_nan() { f32::NEG_INFINITY } else { v };
            order.sort_by(|&i, &j| key(q[j]).total_cmp(&key(q[i])));
            top(&q, 6, &mut t);
            assert_eq!(t, order[..6], "case {case}: {q:?}");
            assert_eq!(argmax(&q), order[0], "case {case}");
        }
    }

    #[test]
    fn ln_and_sin_2pi_are_within_2e_7_of_f64() {
        let mut x = 2f32.powi(-24);
        while x <= 1.0 {
            let e = (f64::from(ln(x)) - f64::from(x).ln()).abs();
            assert!(e <= 2e-7 * (1.0 + f64::from(x).ln().abs()), "ln({x}) is {e} off");
            x = f32::from_bits(x.to_bits() + 997);
        }
        for i in -1_000_000..=1_000_000 {
            let t = i as f32 * 1e-6;
            let e = (f64::from(sin_2pi(t)) - (std::f64::consts::TAU * f64::from(t)).sin()).abs();
            assert!(e <= 2e-7, "sin(2 pi {t}) is {e} off");
        }
    }

    /// Mean, variance, the mass within 1 and 2 standard deviations and the symmetry of
    /// [`fill_normals`], an odd count included.
    #[test]
    fn fill_normals_draws_standard_normals() {
        let mut rng = ChaCha8Rng::seed_from_u64(6);
        let mut xs = vec![0.0f32; 200_001];
        fill_normals(&mut rng, &mut xs, &mut Vec::new());
        let n = xs.len() as f32;
        let m = xs.iter().sum::<f32>() / n;
        let v = xs.iter().map(|x| (x - m) * (x - m)).sum::<f32>() / n;
        let within = |k: f32| xs.iter().filter(|x| x.abs() < k).count() as f32 / n;
        let positive = xs.iter().filter(|&&x| x > 0.0).count() as f32 / n;
        assert!(m.abs() < 0.01 && (v - 1.0).abs() < 0.01, "mean {m}, var {v}");
        assert!((within(1.0) - 0.6827).abs() < 0.005 && (within(2.0) - 0.9545).abs() < 0.003, "{} {}", within(1.0), within(2.0));
        assert!((positive - 0.5).abs() < 0.005, "{positive}");
        assert!(xs.iter().all(|x| x.is_finite()) && xs[200_000] != 0.0);
        // Consecutive draws are uncorrelated (the two outputs of one Box-Muller pair too).
        let c = xs.windows(2).map(|w| w[0] * w[1]).sum::<f32>() / n;
        assert!(c.abs() < 0.01, "lag-1 correlation {c}");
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
