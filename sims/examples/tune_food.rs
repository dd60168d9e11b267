//! Tuning and diagnosis on food-collection-sparse (N agents, N foods, 25 steps, actions in
//! [0, 1]^5, R = sum_j 1 / ((min_i |p_i - f_j| / 0.3)^2 + 0.5) at the last step), on the
//! Rust re-implementation `macfn_sims::FoodCollection` (mpe2 simple_spread physics, pinned
//! against the bridge's env by sims/src/tests/food.rs), trained by the stack's round loop in the
//! in-process world (`macfn_sims::offline::train`), as `macfn launch` runs it over ROS.
//!
//! cargo run --release -p macfn-sims --features research --example tune_food -- [key=value ...]
//!
//! Loop: rounds (5), episodes (per round, 32), first (episodes of the uniform round, default
//! = episodes), updates (per round, 1000), eval (greedy test episodes per evaluation, 64),
//! uniform_n (episodes of the uniform policy, 1000), k (candidates when acting, 1000), seed.
//! Trainer: hidden (e.g. 64x64), inv_hidden, lr, inv_lr, batch, k_hat, eps, pretrain,
//! observed (0/1), replay, inflow=edge|parents, objective=fm|tb.
//! Task: n (agents, 3), view (view radius, 1.0; `inf`: full observation), unit (0.3), p
//! (exponent on the squared distance, 1).
//! Diagnosis: baselines=1 (information at t = 0, scripted policies, a full-information
//! oracle; then exits unless rounds > 0), diag=1 (after every round: the loss's residual by
//! t, the fit of the terminal inflow to log R on held-out episodes, the inverse networks'
//! parent error, the action ranking against Monte Carlo E[R | s, a, uniform after] and the
//! greedy force's alignment with a food-seeking push), final (valid-distinct among that many
//! fresh flow-sampled episodes after training, and as many uniform ones),
//! qgreedy=EPISODES,CANDIDATES,CONTINUATIONS,BETA (greedy on the exact observed-edge target by
//! Monte Carlo; then exits unless rounds > 0). The results: sims/FOOD.md.
//!
//! Prints the uniform policy's return, per round the collected (flow-sampled) and greedy
//! returns and the valid-distinct count, the untrained networks' greedy return, and a RESULT line.

use std::time::Instant;

use macfn_flow::{Inflow, Learner, Mode, Policy};
use macfn_msgs::payload::Diversity;
use macfn_sims::{offline, rollout, uniform, FoodCollection, Rollout, Sim};
use macfn_trainer::{diversity::Distinct, metrics::RecentUpdates, TrainConfig};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

const T: usize = macfn_sims::mpe::T;

fn mean(v: &[f32]) -> f32 {
    v.iter().sum::<f32>() / v.len().max(1) as f32
}

fn sd(v: &[f32]) -> f32 {
    let m = mean(v);
    (v.iter().map(|x| (x - m).powi(2)).sum::<f32>() / v.len().max(1) as f32).sqrt()
}

fn num<T: std::str::FromStr>(key: &str, v: &str) -> T {
    v.parse().unwrap_or_else(|_| panic!("bad value {v:?} for {key}"))
}

/// One episode with the flow policies (None: uniform actions), acted on directly.
fn play(sim: &mut FoodCollection, policies: Option<&[Policy]>, k: usize, mode: Mode, rng: &mut ChaCha8Rng) -> Rollout {
    let info = sim.info();
    rollout(sim, rng, |i, o, rng| match policies {
        Some(p) => p[i].act(o, k, mode, rng).expect("act"),
        None => uniform(&info, i, rng),
    })
}

/// The flow policies of a run directory's `weights/`.
fn flows(dir: &std::path::Path) -> Vec<Policy> {
    offline::read_policies(&dir.join("weights")).expect("weights").iter().map(|b| Policy::from_bytes(b).expect("a flow policy file")).collect()
}

/// mpe2's 5-dim force for a desired (ux, uy) in [-1, 1]^2.
fn force(ux: f64, uy: f64) -> Vec<f32> {
    let (ux, uy) = (ux.clamp(-1.0, 1.0), uy.clamp(-1.0, 1.0));
    vec![0.0, (-ux).max(0.0) as f32, ux.max(0.0) as f32, (-uy).max(0.0) as f32, uy.max(0.0) as f32]
}

/// PD steering towards a target at relative position (dx, dy), with velocity (vx, vy).
fn pd(dx: f64, dy: f64, vx: f64, vy: f64, gains: (f64, f64)) -> Vec<f32> {
    force(gains.0 * dx - gains.1 * vx, gains.0 * dy - gains.1 * vy)
}

/// Decentralised scripted policies on the observation alone.
#[derive(Clone, Copy, Debug)]
enum Script {
    /// All-zero actions (the agents stay where they start).
    Zero,
    /// To the centre of the arena.
    Centre,
    /// To the nearest seen food; stay when none is seen.
    Nearest,
    /// To the nearest seen food; to the centre when none is seen.
    NearestOrCentre,
    /// To the nearest seen food that no seen other agent is closer to (a decentralised
    /// assignment); else the nearest seen food; else the centre.
    Claim,
}

fn scripted(script: Script, o: &[f32], n: usize, gains: (f64, f64)) -> Vec<f32> {
    let o: Vec<f64> = o.iter().map(|&x| f64::from(x)).collect();
    let (vx, vy, x, y) = (o[0], o[1], o[2], o[3]);
    let seen = |s: usize| -> Option<(f64, f64)> { (o[s] == 1.0).then(|| (o[s + 1], o[s + 2])) };
    let foods: Vec<(f64, f64)> = (0..n).filter_map(|j| seen(4 + 3 * j)).collect();
    let others: Vec<(f64, f64)> = (0..n - 1).filter_map(|k| seen(4 + 3 * n + 3 * k)).collect();
    let d = |a: (f64, f64), b: (f64, f64)| ((a.0 - b.0).powi(2) + (a.1 - b.1).powi(2)).sqrt();
    let nearest = |fs: &[(f64, f64)]| fs.iter().copied().min_by(|a, b| d(*a, (0.0, 0.0)).total_cmp(&d(*b, (0.0, 0.0))));
    let centre = pd(-x, -y, vx, vy, gains);
    match script {
        Script::Zero => vec![0.0; 5],
        Script::Centre => centre,
        Script::Nearest => nearest(&foods).map_or(vec![0.0; 5], |f| pd(f.0, f.1, vx, vy, gains)),
        Script::NearestOrCentre => nearest(&foods).map_or(centre, |f| pd(f.0, f.1, vx, vy, gains)),
        Script::Claim => {
            let mine: Vec<(f64, f64)> = foods.iter().copied().filter(|&f| others.iter().all(|&a| d(a, f) > d((0.0, 0.0), f))).collect();
            nearest(&mine).or(nearest(&foods)).map_or(centre, |f| pd(f.0, f.1, vx, vy, gains))
        }
    }
}

/// Full-information oracle: the agent-food assignment with the least total distance at
/// t = 0 (every permutation), then PD steering of each agent to its food.
fn oracle(sim: &mut FoodCollection, gains: (f64, f64), rng: &mut ChaCha8Rng) -> f32 {
    sim.reset(rng);
    let n = sim.n;
    let mut best: (f64, Vec<usize>) = (f64::INFINITY, Vec::new());
    let mut perm: Vec<usize> = (0..n).collect();
    permutations(&mut perm, 0, &mut |p| {
        let cost: f64 = p
            .iter()
            .enumerate()
            .map(|(i, &j)| ((sim.agents()[i][0] - sim.foods()[j][0]).powi(2) + (sim.agents()[i][1] - sim.foods()[j][1]).powi(2)).sqrt())
            .sum();
        if cost < best.0 {
            best = (cost, p.to_vec());
        }
    });
    let mut ret = 0.0;
    for _ in 0..T {
        let acts: Vec<Vec<f32>> = (0..n)
            .map(|i| {
                let (p, v, f) = (sim.agents()[i], sim.velocities()[i], sim.foods()[best.1[i]]);
                pd(f[0] - p[0], f[1] - p[1], v[0], v[1], gains)
            })
            .collect();
        ret += sim.step(&acts) as f32;
    }
    ret
}

fn permutations(p: &mut Vec<usize>, k: usize, f: &mut impl FnMut(&[usize])) {
    if k == p.len() {
        f(p);
        return;
    }
    for i in k..p.len() {
        p.swap(k, i);
        permutations(p, k + 1, f);
        p.swap(k, i);
    }
}

/// Information at t = 0, scripted policies and the oracle, over `n_eps` layouts each.
fn baselines(sim: &FoodCollection, n_eps: usize, seed: u64) {
    let n = sim.n;
    let mut rng = ChaCha8Rng::seed_from_u64(seed ^ 0xba5e);
    let (mut any, mut seen, mut covered, mut agents_seen) = (0usize, 0usize, 0usize, 0usize);
    let mut s = sim.clone();
    for _ in 0..n_eps {
        s.reset(&mut rng);
        let mut food_seen = vec![false; n];
        for i in 0..n {
            let o = s.observe(i);
            let f: Vec<usize> = (0..n).filter(|&j| o[4 + 3 * j] == 1.0).collect();
            any += usize::from(!f.is_empty());
            seen += f.len();
            agents_seen += (0..n - 1).filter(|&k| o[4 + 3 * n + 3 * k] == 1.0).count();
            f.iter().for_each(|&j| food_seen[j] = true);
        }
        covered += food_seen.iter().filter(|&&b| b).count();
    }
    let per = (n_eps * n) as f64;
    println!(
        "INFO view {:.2}: at t = 0 an agent sees >= 1 food in {:.1}% of cases, {:.2} foods and {:.2} other agents on average; {:.1}% of foods are seen by some agent",
        sim.view_radius,
        100.0 * any as f64 / per,
        seen as f64 / per,
        agents_seen as f64 / per,
        100.0 * covered as f64 / per
    );
    let uni: Vec<f32> = (0..n_eps)
        .map(|_| {
            let mut s = sim.clone();
            play(&mut s, None, 1, Mode::Sample, &mut rng).ret
        })
        .collect();
    let prop = uni.iter().map(|&r| f64::from(r).powi(2)).sum::<f64>() / uni.iter().map(|&r| f64::from(r)).sum::<f64>();
    let mut sorted = uni.clone();
    sorted.sort_by(f32::total_cmp);
    println!(
        "BASE uniform {:.3} (sd {:.3}, p10 {:.3} p50 {:.3} p90 {:.3}); reward-proportional sampler over uniform sequences {prop:.3}; valid (>= 2.0) {:.1}%",
        mean(&uni),
        sd(&uni),
        sorted[n_eps / 10],
        sorted[n_eps / 2],
        sorted[9 * n_eps / 10],
        100.0 * uni.iter().filter(|&&r| r >= 2.0).count() as f64 / n_eps as f64
    );
    for beta in [1.0, 2.0, 4.0, 8.0] {
        let w: Vec<f64> = uni.iter().map(|&r| f64::from(r).powf(beta)).collect();
        let z: f64 = w.iter().sum();
        let ret = uni.iter().zip(&w).map(|(&r, w)| f64::from(r) * w).sum::<f64>() / z;
        let valid = uni.iter().zip(&w).filter(|(&r, _)| r >= 2.0).map(|(_, w)| w).sum::<f64>() / z;
        println!(
            "BASE sampler proportional to R^{beta} over uniform action sequences (the observed-edge target trained on R^{beta}): return {ret:.3}, valid {:.1}%",
            100.0 * valid
        );
    }
    // PD gains: the best of a small grid for the oracle.
    let mut best = (0.0f32, (1.0, 0.0));
    for kp in [1.0, 2.0, 4.0, 8.0] {
        for kd in [0.0, 0.5, 1.0, 2.0] {
            let mut r2 = ChaCha8Rng::seed_from_u64(seed ^ 0x6a1);
            let mut s = sim.clone();
            let r = mean(&(0..200).map(|_| oracle(&mut s, (kp, kd), &mut r2)).collect::<Vec<_>>());
            if r > best.0 {
                best = (r, (kp, kd));
            }
        }
    }
    let gains = best.1;
    let mut s = sim.clone();
    let orc: Vec<f32> = (0..n_eps).map(|_| oracle(&mut s, gains, &mut rng)).collect();
    println!("BASE oracle (full information, best assignment, PD gains kp {} kd {}) {:.3} (sd {:.3})", gains.0, gains.1, mean(&orc), sd(&orc));
    for script in [Script::Zero, Script::Centre, Script::Nearest, Script::NearestOrCentre, Script::Claim] {
        let mut s = sim.clone();
        let r: Vec<f32> = (0..n_eps).map(|_| rollout(&mut s, &mut rng, |_, o, _| scripted(script, o, n, gains)).ret).collect();
        let mut full = sim.clone();
        full.view_radius = f64::INFINITY;
        let rf: Vec<f32> = (0..n_eps).map(|_| rollout(&mut full, &mut rng, |_, o, _| scripted(script, o, n, gains)).ret).collect();
        println!("BASE scripted {script:?}: {:.3} (sd {:.3}) with the view radius; {:.3} with full observation", mean(&r), sd(&r), mean(&rf));
    }
}

/// The loss's residual log(eps + In) - log(eps + Out) at every state t = 1..=T of `eps`,
/// computed the way `macfn_flow::loss` does (fresh uniform samples), from the learner's own
/// flow and inverse networks; and log In(s_T) against log R.
fn residuals(learner: &mut Learner, cfg: &TrainConfig, eps: &[Rollout], rng: &mut ChaCha8Rng) -> (Vec<f64>, f64, f64, f64) {
    let n = eps[0].data.obs.len();
    let kh = cfg.k_hat;
    let log_eps = f64::from(cfg.eps).ln();
    let lse = |v: &[f32]| {
        let m = v.iter().cloned().fold(f32::NEG_INFINITY, f32::max) as f64;
        m + (v.iter().map(|&x| (f64::from(x) - m).exp()).sum::<f64>() / v.len() as f64).ln()
    };
    let lae = |a: f64, b: f64| {
        let m = a.max(b);
        if m == f64::NEG_INFINITY {
            m
        } else {
            m + ((a - m).exp() + (b - m).exp()).ln()
        }
    };
    let mut sq = vec![0.0f64; T + 1];
    let (mut xs, mut ys) = (Vec::new(), Vec::new());
    for ep in eps {
        let d = &ep.data;
        let mut lin = vec![0.0f64; T + 1];
        let mut lout = vec![0.0f64; T + 1];
        for i in 0..n {
            let flow = learner.flow(i).expect("flow").clone();
            let (od, ad) = (flow.obs_dim, flow.act_dim);
            for t in 1..=T {
                // inflow
                let (mut po, mut pa) = (Vec::new(), Vec::new());
                if cfg.inflow == Inflow::InverseParents {
                    let mut on = Vec::new();
                    for _ in 0..kh {
                        on.extend_from_slice(&d.obs[i][t]);
                        pa.extend((0..ad).map(|_| rng.gen::<f32>()));
                    }
                    let mut g = learner.inverse(i).expect("inverse").clone();
                    po = g.predict(&on, &pa).expect("parents").to_vec();
                }
                if cfg.include_observed || cfg.inflow == Inflow::ObservedEdge {
                    po.extend_from_slice(&d.obs[i][t - 1]);
                    pa.extend_from_slice(&d.actions[i][t - 1]);
                }
                debug_assert_eq!(po.len() / od, pa.len() / ad);
                lin[t] += lse(&flow.log_flow(&po, &pa).expect("flow"));
                if t < T {
                    let (mut oo, mut oa) = (Vec::new(), Vec::new());
                    for _ in 0..kh {
                        oo.extend_from_slice(&d.obs[i][t]);
                        oa.extend((0..ad).map(|_| rng.gen::<f32>()));
                    }
                    if cfg.include_observed {
                        oo.extend_from_slice(&d.obs[i][t]);
                        oa.extend_from_slice(&d.actions[i][t]);
                    }
                    lout[t] += lse(&flow.log_flow(&oo, &oa).expect("flow"));
                }
            }
        }
        for t in 1..=T {
            let out = if t < T { lout[t] } else { f64::from(d.rewards[T - 1]).ln() };
            sq[t] += (lae(log_eps, lin[t]) - lae(log_eps, out)).powi(2);
        }
        xs.push(lin[T]);
        ys.push(f64::from(d.rewards[T - 1]).ln());
    }
    let m = eps.len() as f64;
    let rms: Vec<f64> = sq.iter().map(|s| (s / m).sqrt()).collect();
    let (mx, my) = (xs.iter().sum::<f64>() / m, ys.iter().sum::<f64>() / m);
    let cov: f64 = xs.iter().zip(&ys).map(|(x, y)| (x - mx) * (y - my)).sum::<f64>() / m;
    let (vx, vy) = (xs.iter().map(|x| (x - mx).powi(2)).sum::<f64>() / m, ys.iter().map(|y| (y - my).powi(2)).sum::<f64>() / m);
    (rms, cov / (vx * vy).sqrt().max(1e-12), vy.sqrt(), vx.sqrt())
}

/// Whether the policies' greedy actions point where a food-seeking controller would push:
/// over the states of `eps` where the agent sees a food, the cosine between the greedy force
/// u = (a[2] - a[1], a[4] - a[3]) and the PD force towards the nearest seen food, and |u|,
/// for t < 8, 8 <= t < 16, t >= 16; also for the flow-weighted mean force over the K
/// candidates (the sampling policy's mean). Returns "cos greedy / cos mean / |u| greedy" per bucket.
fn alignment(p: &[Policy], eps: &[Rollout], k: usize, rng: &mut ChaCha8Rng) -> String {
    let n = p.len();
    let mut acc = [[0.0f64; 4]; 3];
    for ep in eps {
        for t in (0..T).step_by(3) {
            for (i, pol) in p.iter().enumerate() {
                let o = &ep.data.obs[i][t];
                let Some(f) =
                    (0..n).filter(|&j| o[4 + 3 * j] == 1.0).map(|j| (o[5 + 3 * j], o[6 + 3 * j])).min_by(|a, b| (a.0.hypot(a.1)).total_cmp(&b.0.hypot(b.1)))
                else {
                    continue;
                };
                let want = (4.0 * f.0 - 2.0 * o[0], 4.0 * f.1 - 2.0 * o[1]);
                let wn = want.0.hypot(want.1).max(1e-6);
                let cands: Vec<f32> = (0..k * 5).map(|_| rng.gen::<f32>()).collect();
                let lf = pol.net().log_flow(&o.repeat(k), &cands).expect("flow");
                let best = (0..k).max_by(|&a, &b| lf[a].total_cmp(&lf[b])).expect("k > 0");
                let m = lf.iter().cloned().fold(f32::NEG_INFINITY, f32::max);
                let w: Vec<f32> = lf.iter().map(|&l| (l - m).exp()).collect();
                let z: f32 = w.iter().sum();
                let u = |c: &[f32]| (c[2] - c[1], c[4] - c[3]);
                let g = u(&cands[best * 5..best * 5 + 5]);
                let mean = (0..k).fold((0.0, 0.0), |acc, j| {
                    let x = u(&cands[j * 5..j * 5 + 5]);
                    (acc.0 + w[j] * x.0 / z, acc.1 + w[j] * x.1 / z)
                });
                let cos = |x: (f32, f32)| f64::from((x.0 * want.0 + x.1 * want.1) / (x.0.hypot(x.1).max(1e-6) * wn));
                let b = (t / 8).min(2);
                acc[b][0] += cos(g);
                acc[b][1] += cos(mean);
                acc[b][2] += f64::from(g.0.hypot(g.1));
                acc[b][3] += 1.0;
            }
        }
    }
    acc.iter()
        .zip(["t<8", "t8-15", "t>=16"])
        .map(|(a, name)| format!("{name} {:.2}/{:.2}/{:.2}", a[0] / a[3].max(1.0), a[1] / a[3].max(1.0), a[2] / a[3].max(1.0)))
        .collect::<Vec<_>>()
        .join(", ")
}

/// What greedy on a perfectly fitted flow would score: with `Inflow::ObservedEdge` the
/// flow-matching solution is F(s_t, a) = E[R | s_t, a, uniform actions after] (times a
/// constant), so its greedy agent i plays argmax over `cands` uniform candidates a of the Monte
/// Carlo estimate (`m` uniform continuations, common random numbers across candidates) of
/// E[R^beta | s_t, a_i = a, the other agents and all later actions uniform], from the full
/// state. Mean return over `eps` episodes.
fn q_uniform_greedy(sim: &FoodCollection, eps: usize, cands: usize, m: usize, beta: f64, seed: u64) -> f32 {
    let info = sim.info();
    let n = sim.n;
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let mut total = 0.0f32;
    for _ in 0..eps {
        let mut s = sim.clone();
        s.reset(&mut rng);
        let mut ret = 0.0;
        for t in 0..T {
            let joint: Vec<Vec<f32>> = (0..n)
                .map(|i| {
                    let seeds: Vec<u64> = (0..m).map(|_| rng.gen()).collect();
                    let mut best = (f64::NEG_INFINITY, vec![0.0; 5]);
                    for _ in 0..cands {
                        let a = uniform(&info, i, &mut rng);
                        let mut q = 0.0;
                        for &sd in &seeds {
                            let mut r2 = ChaCha8Rng::seed_from_u64(sd);
                            let mut c = s.clone();
                            let mut acts: Vec<Vec<f32>> = (0..n).map(|j| if j == i { a.clone() } else { uniform(&info, j, &mut r2) }).collect();
                            let mut r = c.step(&acts) as f32;
                            for _ in t + 1..T {
                                acts = (0..n).map(|j| uniform(&info, j, &mut r2)).collect();
                                r = c.step(&acts) as f32;
                            }
                            q += f64::from(r).powf(beta);
                        }
                        if q > best.0 {
                            best = (q, a);
                        }
                    }
                    best.1
                })
                .collect();
            ret += s.step(&joint) as f32;
        }
        total += ret;
    }
    total / eps as f32
}

/// How well the learned flows rank actions: at states of `eps` (t in `TS`, every agent), 16
/// uniform candidates a, the true log E[R^beta | s_t, a_i = a, everything else uniform] by Monte
/// Carlo (48 continuations, common random numbers) against log F_i(o_t, a). Per t: the mean
/// within-state correlation, sd of the true and learned log-values across candidates, and the
/// share of the available gain the flow's argmax takes, (Q[argmax F] - mean Q) / (max Q - mean Q).
fn action_fit(p: &[Policy], sim: &FoodCollection, eps: &[Rollout], beta: f64, rng: &mut ChaCha8Rng) -> String {
    const TS: [usize; 4] = [0, 6, 12, 18];
    let (n, nc, m) = (sim.n, 16usize, 48usize);
    let info = sim.info();
    let mut out = Vec::new();
    for &t in &TS {
        let (mut corr, mut sdq, mut sdf, mut share, mut cnt) = (0.0f64, 0.0f64, 0.0f64, 0.0f64, 0.0f64);
        for ep in eps.iter().take(24) {
            let state: Vec<f64> = ep.states[t].iter().map(|&x| f64::from(x)).collect();
            for (i, pol) in p.iter().enumerate() {
                let cands: Vec<Vec<f32>> = (0..nc).map(|_| uniform(&info, i, rng)).collect();
                let seeds: Vec<u64> = (0..m).map(|_| rng.gen()).collect();
                let q: Vec<f64> = cands
                    .iter()
                    .map(|a| {
                        let sum: f64 = seeds
                            .iter()
                            .map(|&sd| {
                                let mut r2 = ChaCha8Rng::seed_from_u64(sd);
                                let mut c = sim.clone();
                                c.set_state(&state);
                                let mut r = 0.0;
                                for u in t..T {
                                    let acts: Vec<Vec<f32>> = (0..n).map(|j| if j == i && u == t { a.clone() } else { uniform(&info, j, &mut r2) }).collect();
                                    r = c.step(&acts) as f32;
                                }
                                f64::from(r).powf(beta)
                            })
                            .sum();
                        (sum / m as f64).ln()
                    })
                    .collect();
                let o = &ep.data.obs[i][t];
                let flat: Vec<f32> = cands.concat();
                let lf: Vec<f64> = pol.net().log_flow(&o.repeat(nc), &flat).expect("flow").into_iter().map(f64::from).collect();
                let mq = q.iter().sum::<f64>() / nc as f64;
                let mf = lf.iter().sum::<f64>() / nc as f64;
                let vq = q.iter().map(|x| (x - mq).powi(2)).sum::<f64>() / nc as f64;
                let vf = lf.iter().map(|x| (x - mf).powi(2)).sum::<f64>() / nc as f64;
                let cov = q.iter().zip(&lf).map(|(a, b)| (a - mq) * (b - mf)).sum::<f64>() / nc as f64;
                corr += cov / (vq * vf).sqrt().max(1e-12);
                sdq += vq.sqrt();
                sdf += vf.sqrt();
                let qe: Vec<f64> = q.iter().map(|x| x.exp()).collect();
                let best_f = (0..nc).max_by(|&a, &b| lf[a].total_cmp(&lf[b])).expect("candidates");
                let qmean = qe.iter().sum::<f64>() / nc as f64;
                let qmax = qe.iter().cloned().fold(f64::NEG_INFINITY, f64::max);
                share += (qe[best_f] - qmean) / (qmax - qmean).max(1e-12);
                cnt += 1.0;
            }
        }
        out.push(format!("t{t}: corr {:.2} sd(log Q) {:.3} sd(log F) {:.3} gain share {:.2}", corr / cnt, sdq / cnt, sdf / cnt, share / cnt));
    }
    out.join("; ")
}

/// The inverse networks' error on held-out transitions (o_{t+1}, a_t) -> o_t, RMS per
/// part of the observation: own velocity, own position, food slots, other-agent slots, t.
fn inverse_error(learner: &mut Learner, eps: &[Rollout]) -> String {
    let n = eps[0].data.obs.len();
    let groups = [("vel", 0..2), ("pos", 2..4), ("foods", 4..4 + 3 * n), ("others", 4 + 3 * n..6 * n + 1), ("t", 6 * n + 1..6 * n + 2)];
    let mut sq = vec![0.0f64; groups.len()];
    let mut cnt = vec![0usize; groups.len()];
    for i in 0..n {
        let (mut on, mut a, mut truth) = (Vec::new(), Vec::new(), Vec::new());
        for ep in eps {
            for t in 0..T {
                on.extend_from_slice(&ep.data.obs[i][t + 1]);
                a.extend_from_slice(&ep.data.actions[i][t]);
                truth.extend_from_slice(&ep.data.obs[i][t]);
            }
        }
        let mut g = learner.inverse(i).expect("inverse").clone();
        let pred = g.predict(&on, &a).expect("predict").to_vec();
        let od = 6 * n + 2;
        for (pr, tr) in pred.chunks(od).zip(truth.chunks(od)) {
            for (gi, (_, r)) in groups.iter().enumerate() {
                for c in r.clone() {
                    sq[gi] += f64::from(pr[c] - tr[c]).powi(2);
                    cnt[gi] += 1;
                }
            }
        }
    }
    groups.iter().enumerate().map(|(gi, (name, _))| format!("{name} {:.4}", (sq[gi] / cnt[gi].max(1) as f64).sqrt())).collect::<Vec<_>>().join(", ")
}

fn main() {
    let mut cfg = TrainConfig::default();
    let (mut rounds, mut episodes, mut first, mut updates, mut eval, mut k, mut uniform_n) =
        (5usize, 32usize, 0usize, 1000usize, 64usize, 1000usize, 1000usize);
    let (mut n, mut view, mut unit, mut p) = (3usize, 1.0f64, 0.3f64, 1.0f64);
    let (mut base, mut diag, mut final_n) = (false, false, 0usize);
    // qgreedy=EPISODES,CANDIDATES,ROLLOUTS,BETA: `q_uniform_greedy`, then exit unless rounds > 0
    let mut qgreedy: Vec<f64> = Vec::new();
    for arg in std::env::args().skip(1) {
        let (key, v) = arg.split_once('=').unwrap_or_else(|| panic!("argument {arg:?} is not key=value"));
        match key {
            "rounds" => rounds = num(key, v),
            "episodes" => episodes = num(key, v),
            "first" => first = num(key, v),
            "updates" => updates = num(key, v),
            "eval" => eval = num(key, v),
            "uniform_n" => uniform_n = num(key, v),
            "k" => k = num(key, v),
            "n" => n = num(key, v),
            "view" => view = if v == "inf" { f64::INFINITY } else { num(key, v) },
            "unit" => unit = num(key, v),
            "p" => p = num(key, v),
            "baselines" => base = v != "0",
            "diag" => diag = v != "0",
            "final" => final_n = num(key, v),
            "qgreedy" => qgreedy = v.split(',').map(|x| num(key, x)).collect(),
            _ => {
                if !offline::set_train_key(&mut cfg, key, v).unwrap_or_else(|e| panic!("{e}")) {
                    panic!("unknown key {key}")
                }
            }
        }
    }
    if first == 0 {
        first = episodes;
    }
    let args = std::env::args().skip(1).collect::<Vec<_>>().join(" ");
    let mut sim = FoodCollection::new(n);
    (sim.view_radius, sim.unit, sim.exponent) = (view, unit, p);
    let info = sim.info();
    if qgreedy.len() == 4 {
        let (e, c, m, b) = (qgreedy[0] as usize, qgreedy[1] as usize, qgreedy[2] as usize, qgreedy[3]);
        let t0 = Instant::now();
        let r = q_uniform_greedy(&sim, e, c, m, b, cfg.seed ^ 0x9);
        println!("QGREEDY {r:.3} over {e} episodes ({c} candidates, {m} uniform continuations, beta {b}; {:.0} s)", t0.elapsed().as_secs_f64());
        if rounds == 0 && !base {
            return;
        }
    }
    if base {
        baselines(&sim, uniform_n, cfg.seed);
        if rounds == 0 {
            return;
        }
    }
    eprintln!(
        "config {cfg:?}; rounds {rounds}, episodes {episodes} (first {first}), updates {updates}, eval {eval}, K {k}; n {n} view {view} unit {unit} p {p}"
    );
    let dir = std::env::temp_dir().join(format!("tune_food_{}_{}", std::process::id(), cfg.seed));
    let rets = |v: &[Rollout]| v.iter().map(|r| r.ret).collect::<Vec<f32>>();
    let mut urng = ChaCha8Rng::seed_from_u64(cfg.seed ^ 0x0d15);
    let uni_eps: Vec<Rollout> = (0..uniform_n).map(|_| play(&mut sim, None, k, Mode::Sample, &mut urng)).collect();
    let uni = rets(&uni_eps);
    let uni_valid = uni.iter().filter(|&&r| f64::from(r) >= 2.0).count() as f64 / uni.len().max(1) as f64;
    eprintln!("uniform random return ({} episodes): {:.3}; valid {:.1}%", uni.len(), mean(&uni), 100.0 * uni_valid);
    let budget = offline::Budget { rounds, episodes, first: Some(first), updates, eval, k };
    let total_s = Instant::now();
    let mut dsim = sim.clone();
    let out = offline::train(&sim, &offline::Learn::macfn(cfg.clone()), &budget, &dir, |row| {
        let recent = RecentUpdates::read(&dir.join("updates.csv"), updates).expect("updates.csv");
        eprintln!(
            "round {}: collected {:.3} | loss {:.4} -> {:.4} (mean {:.4}; terminal {:.4}, non-terminal {:.4}; in {:.2} out {:.2}) inv {:.5} | greedy {:.3} | valid-distinct {}/{} | {:.1} upd/s",
            row.round,
            row.sample_return_mean,
            row.loss_first,
            row.loss_last,
            row.loss_mean,
            recent.mean(|r| r.terminal),
            recent.mean(|r| r.non_terminal),
            recent.mean(|r| r.mean_log_inflow),
            recent.mean(|r| r.mean_log_outflow),
            row.inverse_loss,
            row.greedy_return_mean,
            row.distinct_trajectories,
            row.episodes_seen,
            row.updates_per_s
        );
        if diag {
            let bytes = std::fs::read(dir.join("checkpoint.safetensors")).expect("checkpoint");
            let mut learner = Learner::from_bytes(&bytes).expect("learner");
            let pol = flows(&dir);
            let mut drng = ChaCha8Rng::seed_from_u64(cfg.seed ^ 0xd1a9);
            let held_out: Vec<Rollout> = (0..eval).map(|_| play(&mut dsim, Some(&pol), k, Mode::Sample, &mut drng)).collect();
            let uni_eps: Vec<Rollout> = (0..eval).map(|_| play(&mut dsim, None, k, Mode::Sample, &mut drng)).collect();
            for (name, set) in [("flow-sampled", &held_out), ("uniform", &uni_eps)] {
                let (rms, corr, sdr, sdin) = residuals(&mut learner, &cfg, set, &mut drng);
                let buckets = [(1, 1), (2, 5), (6, 12), (13, 20), (21, 24), (25, 25)];
                let by_t: Vec<String> = buckets
                    .iter()
                    .map(|&(a, b)| format!("t{a}-{b} {:.3}", (rms[a..=b].iter().map(|x| x * x).sum::<f64>() / (b - a + 1) as f64).sqrt()))
                    .collect();
                eprintln!(
                    "  diag {name}: residual RMS by t: {} | terminal log-inflow vs log R: corr {corr:.3}, sd(log In) {sdin:.3}, sd(log R) {sdr:.3}",
                    by_t.join(", ")
                );
            }
            if cfg.inflow == Inflow::InverseParents {
                eprintln!(
                    "  diag inverse-network parent error (RMS, held-out uniform transitions at the observed action): {}",
                    inverse_error(&mut learner, &uni_eps)
                );
            }
            eprintln!("  diag action ranking vs Monte Carlo E[R | s, a, uniform after]: {}", action_fit(&pol, &dsim, &uni_eps, 1.0, &mut drng));
            eprintln!("  diag alignment with a food-seeking push (cos greedy / cos flow-mean / |u| greedy): {}", alignment(&pol, &uni_eps, k, &mut drng));
        }
    })
    .expect("training");
    let untrained = out.untrained_greedy.iter().sum::<f64>() / out.untrained_greedy.len().max(1) as f64;
    eprintln!("untrained networks' greedy return: {untrained:.3}");
    // Key `final`: valid-distinct among that many fresh flow-sampled episodes of the final
    // policies against as many uniform ones.
    let mut final_s = String::new();
    if final_n > 0 {
        let pol = flows(&dir);
        let mut frng = ChaCha8Rng::seed_from_u64(cfg.seed ^ 0xf1a1);
        let rule = info.diversity.unwrap_or(Diversity { valid_return: 2.0, distance: 2.0 });
        let (mut fd, mut fu) = (Distinct::new(rule), Distinct::new(rule));
        let (mut fr, mut ur) = (Vec::new(), Vec::new());
        for _ in 0..final_n {
            for (d, p, rets) in [(&mut fd, Some(pol.as_slice()), &mut fr), (&mut fu, None, &mut ur)] {
                let r = play(&mut sim, p, k, Mode::Sample, &mut frng);
                let states: Vec<Vec<f64>> = r.states.iter().map(|s| s.iter().map(|&x| f64::from(x)).collect()).collect();
                d.offer(&states, f64::from(r.ret));
                rets.push(r.ret);
            }
        }
        final_s = format!(
            " | final {final_n}: flow-sampled {:.3} valid-distinct {} (valid {}), uniform {:.3} valid-distinct {} (valid {})",
            mean(&fr),
            fd.count(),
            fd.valid(),
            mean(&ur),
            fu.count(),
            fu.valid()
        );
    }
    let s = &out.summary;
    let curve: Vec<String> = out.rounds.iter().map(|r| format!("{:.2}", r.greedy_return_mean)).collect();
    let train_s: f64 = out.rounds.iter().map(|r| r.train_s).sum();
    let collected = out.rounds.last().map_or(f64::NAN, |r| r.sample_return_mean);
    println!(
        "RESULT seed {} uniform {:.3} initial {untrained:.3} greedy {:.3} collected {collected:.3} gain_vs_max {:.3} | curve {} | valid-distinct {}/{} | train_s {train_s:.0} total_s {:.0}{final_s} | {args}",
        cfg.seed,
        mean(&uni),
        s.greedy_return_after,
        s.greedy_return_after - f64::from(mean(&uni)).max(untrained),
        curve.join(" "),
        s.distinct_trajectories,
        s.episodes_seen,
        total_s.elapsed().as_secs_f64(),
    );
    let _ = std::fs::remove_dir_all(&dir);
}
