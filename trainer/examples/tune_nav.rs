//! Tuning experiment: Algorithm 1 on a Rust re-implementation of the demo task
//! robot-navigation-sparse (2 agents from (0, 0), 12 unit steps, heading (a + 1) * 45
//! degrees, observation (x_i, y_i, t / 12), reward at step 12 only:
//! R = sum over g in {(5, 10), (10, 5)} of 1 / ((min_i |p_i - g|^2)^k + 0.5), k = 1 as
//! in sim_bridge's robot-navigation-sparse),
//! run the way the ROS loop does: rounds of E episodes with the current policies
//! (Mode::Sample, K candidates; uniform actions before the first training), added to a
//! `Trainer`, then `train(updates)`; after each round the greedy and sampled returns.
//!
//! cargo run --release -p macfn-trainer --example tune_nav -- [key=value ...]
//! keys: rounds, episodes (per round), first (episodes of the uniform round, default
//! = episodes), updates (per round), eval (episodes per evaluation), k (candidates),
//! hidden (e.g. 64x64), inv_hidden, lr, inv_lr, batch, k_hat, eps, pretrain,
//! observed (0/1), seed, replay, inv_check (1: report the inverse network's parent
//! error on fresh uniform transitions after pre-training), beta (train on R^beta: a
//! sharper target; the greedy return is still measured on R), n (agents, default 2; the
//! destinations stay (5, 10) and (10, 5)), p
//! (the reward's exponent k). The run prints the uniform policy's return, the untrained
//! networks' greedy return ("initial") and, per round, the greedy and sampled returns.
//! `inflow=edge` trains with `Inflow::ObservedEdge` (default `parents`, the paper's).
//! At the end ("FINAL"): the sampled return of `final` (default 400) flow-sampled episodes,
//! the terminal-position TV (per agent, 1-unit grid) to the reward-proportional target
//! (uniform action sequences weighted by R, 20000 episodes) and the uniform policy's TV, and
//! per step t the TV between the learned and the target marginal of agent 0's action a_t
//! (10 bins): where the sampled distribution departs from the exact per-step target.

use std::time::Instant;

use macfn_flow::{batch::EpisodeData, sample::uniform_action, AgentSpec, Learner, LearnerConfig, LossConfig, Mode, Policy};
use macfn_msgs::payload::TaskInfo;
use macfn_trainer::{metrics::RecentUpdates, TrainConfig, Trainer};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;

static AGENTS: std::sync::OnceLock<usize> = std::sync::OnceLock::new();

/// Number of agents (key `n`, default 2).
fn n_agents() -> usize {
    *AGENTS.get().unwrap_or(&2)
}

const T: usize = 12;
const GOALS: [(f32, f32); 2] = [(5.0, 10.0), (10.0, 5.0)];

static EXPONENT: std::sync::OnceLock<f32> = std::sync::OnceLock::new();

/// Exponent k on the squared distance in the reward (key `p`; default the task's 1; the
/// point-robot reference's 0.3 gives the flat reward of issue 6).
fn exponent() -> f32 {
    *EXPONENT.get().unwrap_or(&1.0)
}

fn reward(pos: &[(f32, f32)]) -> f32 {
    GOALS
        .iter()
        .map(|&(gx, gy)| {
            let d2 = pos.iter().map(|&(x, y)| (x - gx).powi(2) + (y - gy).powi(2)).fold(f32::INFINITY, f32::min);
            1.0 / (d2.powf(exponent()) + 0.5)
        })
        .sum()
}

fn obs(p: (f32, f32), t: usize) -> Vec<f32> {
    vec![p.0, p.1, t as f32 / T as f32]
}

/// One episode; `policies` None = uniform actions.
fn episode(policies: Option<&[Policy]>, k: usize, mode: Mode, rng: &mut ChaCha8Rng) -> (EpisodeData, f32) {
    let mut pos = vec![(0.0f32, 0.0f32); n_agents()];
    let mut ep = EpisodeData { obs: vec![Vec::new(); n_agents()], actions: vec![Vec::new(); n_agents()], rewards: Vec::new() };
    for t in 0..T {
        for i in 0..n_agents() {
            let o = obs(pos[i], t);
            let a = match policies {
                Some(p) => p[i].act(&o, k, mode, rng).expect("act"),
                None => uniform_action(&[-1.0], &[1.0], rng).expect("uniform"),
            };
            let ang = ((a[0] + 1.0) * 45.0).to_radians();
            pos[i].0 += ang.cos();
            pos[i].1 += ang.sin();
            ep.obs[i].push(o);
            ep.actions[i].push(a);
        }
        ep.rewards.push(if t + 1 == T { reward(&pos) } else { 0.0 });
    }
    for i in 0..n_agents() {
        ep.obs[i].push(obs(pos[i], T));
    }
    let r = ep.rewards[T - 1];
    (ep, r)
}

fn mean(v: &[f32]) -> f32 {
    v.iter().sum::<f32>() / v.len().max(1) as f32
}

fn task_info() -> TaskInfo {
    TaskInfo {
        task: "robot-navigation-sparse".into(),
        n_agents: n_agents(),
        obs_dims: vec![3; n_agents()],
        action_dims: vec![1; n_agents()],
        action_low: vec![vec![-1.0]; n_agents()],
        action_high: vec![vec![1.0]; n_agents()],
        state_dim: 2 * n_agents() + 1,
        episode_len: T,
        seed: 0,
        obs_labels: vec![vec!["x".into(), "y".into(), "t".into()]; n_agents()],
        action_labels: vec![vec!["a".into()]; n_agents()],
        arena: None,
        diversity: None,
    }
}

fn widths(s: &str) -> Vec<usize> {
    s.split('x').map(|w| w.parse().expect("width")).collect()
}

/// Parent error of a learner's inverse networks (pre-trained like the Trainer does)
/// on fresh uniform transitions: RMS of (x, y) and of t / 12.
fn inverse_check(cfg: &TrainConfig, data: &[EpisodeData], rng: &mut ChaCha8Rng) {
    let task = task_info();
    let agents: Vec<AgentSpec> = (0..n_agents()).map(|_| AgentSpec { obs_dim: 3, act_dim: 1, action_low: vec![-1.0], action_high: vec![1.0] }).collect();
    let mut lc = LearnerConfig::new(&task.task, agents, cfg.seed);
    lc.hidden = cfg.hidden.clone();
    lc.inverse_hidden = cfg.inverse_hidden.clone();
    lc.inverse_adam.lr = cfg.inverse_lr;
    lc.loss =
        LossConfig { k_hat: cfg.k_hat, k_hat_rule: macfn_flow::KHatRule::Fixed, include_observed: cfg.include_observed, eps: cfg.eps, ..LossConfig::default() };
    let mut l = Learner::new(lc).expect("learner");
    let mut brng = ChaCha8Rng::seed_from_u64(cfg.seed ^ 0x5eed);
    for u in 0..cfg.inverse_pretrain_updates.max(1) {
        let idx = rand::seq::index::sample(&mut brng, data.len(), cfg.batch_episodes.min(data.len()));
        let batch: Vec<EpisodeData> = idx.into_iter().map(|i| data[i].clone()).collect();
        let mse = l.train_inverse(&batch).expect("inverse");
        if u + 1 == cfg.inverse_pretrain_updates || u == 0 {
            eprint!("inverse mse after {} updates: {mse:.5}; ", u + 1);
        }
    }
    // Fresh transitions: random positions along uniform episodes, random actions
    // (the loss queries G at uniform actions, not the observed ones).
    let test: Vec<EpisodeData> = (0..64).map(|_| episode(None, 0, Mode::Sample, rng).0).collect();
    let (mut exy, mut et, mut n) = (0.0f64, 0.0f64, 0usize);
    let mut g = l.inverse(0).expect("inv").clone();
    let (mut o_next, mut acts, mut truth) = (Vec::new(), Vec::new(), Vec::new());
    for ep in &test {
        for t in 1..=T {
            let o = &ep.obs[0][t];
            let a = uniform_action(&[-1.0], &[1.0], rng).unwrap();
            let ang = ((a[0] + 1.0) * 45.0).to_radians();
            o_next.extend_from_slice(o);
            acts.extend_from_slice(&a);
            truth.extend_from_slice(&[o[0] - ang.cos(), o[1] - ang.sin(), o[2] - 1.0 / T as f32]);
        }
    }
    let p = g.predict(&o_next, &acts).expect("predict");
    for (pr, tr) in p.chunks(3).zip(truth.chunks(3)) {
        exy += f64::from((pr[0] - tr[0]).powi(2) + (pr[1] - tr[1]).powi(2)) / 2.0;
        et += f64::from((pr[2] - tr[2]).powi(2));
        n += 1;
    }
    eprintln!("parent RMS error at uniform actions: xy {:.3} (unit step 1.0), t/12 {:.4} (step 0.083)", (exy / n as f64).sqrt(), (et / n as f64).sqrt());
}

/// Greedy end points, and how well the learned terminal inflow (true parents, 64
/// uniform actions) matches log R on uniform episodes (correlation and RMS).
fn diagnostics(p: &[Policy], rng: &mut ChaCha8Rng) {
    for (i, pi) in p.iter().enumerate() {
        let grid: Vec<f32> = (0..9).map(|k| -1.0 + 0.25 * k as f32).collect();
        let obs: Vec<f32> = grid.iter().flat_map(|_| obs((0.0, 0.0), 0)).collect();
        let lf = pi.net().log_flow(&obs, &grid).unwrap();
        eprintln!("  agent {i} log F(s_0, a) at a = -1, -0.75, .., 1: {:?}", lf.iter().map(|l| format!("{l:.2}")).collect::<Vec<_>>());
    }
    let mut pos = vec![(0.0f32, 0.0f32); n_agents()];
    for t in 0..T {
        for i in 0..n_agents() {
            let a = p[i].act(&obs(pos[i], t), 1000, Mode::Greedy, rng).unwrap();
            let ang = ((a[0] + 1.0) * 45.0).to_radians();
            pos[i].0 += ang.cos();
            pos[i].1 += ang.sin();
        }
    }
    let (mut xs, mut ys) = (Vec::new(), Vec::new());
    for _ in 0..128 {
        let (ep, r) = episode(None, 0, Mode::Sample, rng);
        let mut h = 0.0f64;
        for i in 0..n_agents() {
            let o = &ep.obs[i][T];
            let (mut po, mut pa) = (Vec::new(), Vec::new());
            for k in 0..64 {
                let a = -1.0 + 2.0 * (k as f32 + 0.5) / 64.0;
                let ang = ((a + 1.0) * 45.0f32).to_radians();
                po.extend_from_slice(&[o[0] - ang.cos(), o[1] - ang.sin(), o[2] - 1.0 / T as f32]);
                pa.push(a);
            }
            let lf = p[i].net().log_flow(&po, &pa).unwrap();
            let m = lf.iter().cloned().fold(f32::NEG_INFINITY, f32::max) as f64;
            h += m + (lf.iter().map(|&l| (l as f64 - m).exp()).sum::<f64>() / 64.0).ln() + 2f64.ln();
        }
        xs.push(h);
        ys.push(f64::from(r).ln());
    }
    // Last step from uniform o_11: the reward of the greedy child against the best child.
    let (mut got, mut best, mut uni) = (0.0f64, 0.0f64, 0.0f64);
    for _ in 0..64 {
        let (ep, _) = episode(None, 0, Mode::Sample, rng);
        let o = &ep.obs[0][T - 1];
        let child = |a: f32| {
            let ang = ((a + 1.0) * 45.0f32).to_radians();
            let mut pos: Vec<(f32, f32)> = (0..n_agents()).map(|i| (ep.obs[i][T][0], ep.obs[i][T][1])).collect();
            pos[0] = (o[0] + ang.cos(), o[1] + ang.sin());
            reward(&pos)
        };
        let a = p[0].act(o, 1000, Mode::Greedy, rng).unwrap()[0];
        got += f64::from(child(a));
        best += f64::from((0..=200).map(|k| child(-1.0 + k as f32 / 100.0)).fold(0.0, f32::max));
        uni += f64::from((0..=200).map(|k| child(-1.0 + k as f32 / 100.0)).sum::<f32>() / 201.0);
    }
    eprintln!("  last step of agent 0 from uniform states: greedy child R {:.3}, best {:.3}, uniform {:.3}", got / 64.0, best / 64.0, uni / 64.0);
    let n = xs.len() as f64;
    let (mx, my) = (xs.iter().sum::<f64>() / n, ys.iter().sum::<f64>() / n);
    let cov: f64 = xs.iter().zip(&ys).map(|(x, y)| (x - mx) * (y - my)).sum::<f64>() / n;
    let (vx, vy) = (xs.iter().map(|x| (x - mx).powi(2)).sum::<f64>() / n, ys.iter().map(|y| (y - my).powi(2)).sum::<f64>() / n);
    let rms = (xs.iter().zip(&ys).map(|(x, y)| (x - y).powi(2)).sum::<f64>() / n).sqrt();
    eprintln!(
        "  greedy ends {:?} R {:.3}; terminal log-inflow vs log R: corr {:.3}, rms {rms:.3}, sd(log R) {:.3}, mean {mx:.3} vs {my:.3}",
        pos.iter().map(|&(x, y)| (format!("{x:.1}"), format!("{y:.1}"))).collect::<Vec<_>>(),
        reward(&pos),
        cov / (vx * vy).sqrt().max(1e-12),
        vy.sqrt()
    );
}

/// Terminal positions (per agent, 1-unit cells on [-1, 13]^2) and agent 0's actions per
/// step (10 bins), as normalised histograms weighted by `w`.
fn histograms(eps: &[(EpisodeData, f32)], w: impl Fn(f32) -> f64) -> (Vec<f64>, Vec<Vec<f64>>) {
    let mut pos = vec![0.0f64; 14 * 14];
    let mut acts = vec![vec![0.0f64; 10]; T];
    let mut z = 0.0;
    for (ep, r) in eps {
        let wt = w(*r);
        z += wt;
        for i in 0..n_agents() {
            let o = &ep.obs[i][T];
            let cx = ((o[0] + 1.0).floor() as isize).clamp(0, 13) as usize;
            let cy = ((o[1] + 1.0).floor() as isize).clamp(0, 13) as usize;
            pos[cy * 14 + cx] += wt / n_agents() as f64;
        }
        for (t, a) in ep.actions[0].iter().enumerate() {
            acts[t][(((a[0] + 1.0) * 5.0).floor() as usize).min(9)] += wt;
        }
    }
    pos.iter_mut().for_each(|x| *x /= z);
    acts.iter_mut().for_each(|h| h.iter_mut().for_each(|x| *x /= z));
    (pos, acts)
}

fn tv(p: &[f64], q: &[f64]) -> f64 {
    0.5 * p.iter().zip(q).map(|(a, b)| (a - b).abs()).sum::<f64>()
}

fn main() {
    let mut cfg = TrainConfig::default();
    let mut final_n = 400usize;
    let mut diag = false;
    let mut beta = 1.0f32;
    let (mut rounds, mut episodes, mut first, mut updates, mut eval, mut k, mut inv_check) = (6usize, 16usize, 0usize, 96usize, 16usize, 1000usize, false);
    for arg in std::env::args().skip(1) {
        let (key, v) = arg.split_once('=').unwrap_or_else(|| panic!("argument {arg:?} is not key=value"));
        match key {
            "rounds" => rounds = v.parse().unwrap(),
            "episodes" => episodes = v.parse().unwrap(),
            "first" => first = v.parse().unwrap(),
            "updates" => updates = v.parse().unwrap(),
            "eval" => eval = v.parse().unwrap(),
            "k" => k = v.parse().unwrap(),
            "hidden" => cfg.hidden = widths(v),
            "inv_hidden" => cfg.inverse_hidden = widths(v),
            "lr" => cfg.lr = v.parse().unwrap(),
            "inv_lr" => cfg.inverse_lr = v.parse().unwrap(),
            "batch" => cfg.batch_episodes = v.parse().unwrap(),
            "k_hat" => cfg.k_hat = v.parse().unwrap(),
            "eps" => cfg.eps = v.parse().unwrap(),
            "pretrain" => cfg.inverse_pretrain_updates = v.parse().unwrap(),
            "observed" => cfg.include_observed = v != "0",
            "seed" => cfg.seed = v.parse().unwrap(),
            "replay" => cfg.replay_episodes = v.parse().unwrap(),
            "inv_check" => inv_check = v != "0",
            "diag" => diag = v != "0",
            "beta" => beta = v.parse().unwrap(),
            "final" => final_n = v.parse().unwrap(),
            "inflow" => {
                cfg.inflow = match v {
                    "edge" => macfn_flow::Inflow::ObservedEdge,
                    "parents" => macfn_flow::Inflow::InverseParents,
                    "pedges" => macfn_flow::Inflow::ParentEdges,
                    _ => panic!("inflow is edge, pedges or parents, got {v}"),
                }
            }
            "p" => EXPONENT.set(v.parse().unwrap()).expect("p given twice"),
            "n" => AGENTS.set(v.parse().unwrap()).expect("n given twice"),
            _ => panic!("unknown key {key}"),
        }
    }
    if first == 0 {
        first = episodes;
    }
    eprintln!("config {cfg:?}; rounds {rounds}, episodes {episodes} (first {first}), updates {updates}, eval {eval}, K {k}");
    let dir = std::env::temp_dir().join(format!("tune_nav_{}_{}", std::process::id(), cfg.seed));
    let mut rng = ChaCha8Rng::seed_from_u64(cfg.seed.wrapping_add(1000));
    let mut trainer = Trainer::new(task_info().try_into().expect("a valid task"), cfg.clone(), &dir).expect("trainer");
    let uniform: Vec<f32> = (0..256).map(|_| episode(None, k, Mode::Sample, &mut rng).1).collect();
    eprintln!("uniform random return (256 episodes): {:.3}", mean(&uniform));
    let p0 = trainer.policies().expect("policies");
    let initial = mean(&(0..eval).map(|_| episode(Some(&p0), k, Mode::Greedy, &mut rng).1).collect::<Vec<_>>());
    eprintln!("initial (untrained) greedy return: {initial:.3}");
    let (mut train_s, total_s) = (0.0f64, Instant::now());
    let mut policies: Option<Vec<Policy>> = None;
    let mut last = (0.0, 0.0);
    for round in 0..rounds {
        let n = if round == 0 { first } else { episodes };
        let collected: Vec<(EpisodeData, f32)> = (0..n).map(|_| episode(policies.as_deref(), k, Mode::Sample, &mut rng)).collect();
        let collect_r = mean(&collected.iter().map(|e| e.1).collect::<Vec<_>>());
        let data: Vec<EpisodeData> = collected
            .into_iter()
            .map(|mut e| {
                for r in e.0.rewards.iter_mut() {
                    if *r > 0.0 {
                        *r = r.powf(beta);
                    }
                }
                e.0
            })
            .collect();
        if round == 0 && inv_check {
            inverse_check(&cfg, &data, &mut rng);
        }
        trainer.add_episodes(data);
        let t0 = Instant::now();
        let stats = trainer.train(updates, |_, _| true).expect("train");
        train_s += t0.elapsed().as_secs_f64();
        let p = trainer.policies().expect("policies");
        let greedy: Vec<f32> = (0..eval).map(|_| episode(Some(&p), k, Mode::Greedy, &mut rng).1).collect();
        let sampled: Vec<f32> = (0..eval).map(|_| episode(Some(&p), k, Mode::Sample, &mut rng).1).collect();
        // Terminal vs non-terminal parts of the loss, from the trainer's updates.csv.
        let recent = RecentUpdates::read(&dir.join("updates.csv"), updates).expect("updates.csv");
        eprintln!(
            "round {round}: collected {collect_r:.3} | loss {:.5} -> {:.5} (mean {:.5}; terminal {:.5}, non-terminal {:.5}; in {:.2} out {:.2}) inv {:.5} parent RMS {:.3} | greedy {:.3} sampled {:.3} | {:.1} upd/s, train {train_s:.1}s",
            stats.first_loss, stats.last_loss, stats.mean_loss, recent.mean(|r| r.terminal), recent.mean(|r| r.non_terminal), recent.mean(|r| r.mean_log_inflow), recent.mean(|r| r.mean_log_outflow), stats.inverse_loss, recent.mean(|r| r.parent_rms), mean(&greedy), mean(&sampled), stats.updates_per_s
        );
        if diag {
            diagnostics(&p, &mut rng);
        }
        last = (mean(&greedy), mean(&sampled));
        policies = Some(p);
    }
    let p = policies.expect("trained policies");
    let uni: Vec<(EpisodeData, f32)> = (0..20_000).map(|_| episode(None, k, Mode::Sample, &mut rng)).collect();
    let (target_pos, target_acts) = histograms(&uni, f64::from);
    let (uni_pos, _) = histograms(&uni, |_| 1.0);
    let sampled: Vec<(EpisodeData, f32)> = (0..final_n).map(|_| episode(Some(&p), k, Mode::Sample, &mut rng)).collect();
    let (s_pos, s_acts) = histograms(&sampled, |_| 1.0);
    let per_step: Vec<String> = (0..T).map(|t| format!("{:.2}", tv(&s_acts[t], &target_acts[t]))).collect();
    let uni_step = tv(&[0.1; 10], &target_acts[0]);
    println!(
        "FINAL sampled {:.3} (target sampler {:.3}, uniform {:.3}) terminal TV {:.3} (uniform {:.3}) | per-step action TV agent 0: {} (uniform vs target at t=0: {uni_step:.3}) | {}",
        mean(&sampled.iter().map(|e| e.1).collect::<Vec<_>>()),
        uni.iter().map(|e| f64::from(e.1).powi(2)).sum::<f64>() / uni.iter().map(|e| f64::from(e.1)).sum::<f64>(),
        mean(&uni.iter().map(|e| e.1).collect::<Vec<_>>()),
        tv(&s_pos, &target_pos),
        tv(&uni_pos, &target_pos),
        per_step.join(" "),
        std::env::args().skip(1).collect::<Vec<_>>().join(" ")
    );
    println!(
        "RESULT initial {initial:.3} greedy {:.3} sampled {:.3} train_s {train_s:.1} total_s {:.1} | {}",
        last.0,
        last.1,
        total_s.elapsed().as_secs_f64(),
        std::env::args().skip(1).collect::<Vec<_>>().join(" ")
    );
    let _ = std::fs::remove_dir_all(&dir);
}
