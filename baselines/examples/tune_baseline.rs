//! Credibility check of a baseline on robot-navigation-sparse (`macfn_sims::Nav`, N agents,
//! default 2), run the way the ROS loop runs: rounds of E episodes collected with the current
//! policies exploring (`Mode::Sample`: Gaussian noise on the action, or uniform before
//! `start_steps`), added to the learner's replay with their global states, then `train(U)`
//! (off-policy); after each round the greedy (noise-free) return of the policies.
//!
//! cargo run --release -p macfn-baselines --example tune_baseline -- method=covdn seed=0 [key=value ...]
//! keys: method (iddpg, maddpg, covdn, comix, facmac), seed, steps (environment-step budget,
//! default 60000), episodes (per round, default 50), updates (per round, default episodes *
//! updates_per_episode of the config), eval (greedy episodes per evaluation, default 4),
//! n (agents), probe (1: print the critic's diagnostics after each round), config (a TOML file instead of the reference one), and overrides of the
//! config: lr, critic_lr, eps (adam_eps), gamma, tau, reg_pre (actor_reg_pre_tanh), batch (episodes), noise (act_noise), noise_final,
//! anneal (steps), start (start_steps), hidden (e.g. 64x64).
//! Output: the uniform random policy's return, one line per round, then a RESULT line.

use std::time::Instant;

use macfn_baselines::{BaselineConfig, BaselineLearner, BaselinePolicy, Method, TaskSpec};
use macfn_flow::{AgentSpec, Mode};
use macfn_sims::{rollout, uniform, Nav, Sim};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;

fn mean(v: &[f32]) -> f32 {
    v.iter().sum::<f32>() / v.len().max(1) as f32
}

fn run_episode(sim: &mut Nav, policies: &[BaselinePolicy], mode: Mode, rng: &mut ChaCha8Rng) -> macfn_sims::Rollout {
    rollout(sim, rng, |i, o, rng| policies[i].act(o, mode == Mode::Sample, rng).expect("act"))
}

fn main() {
    let mut method = Method::Covdn;
    let mut seed = 0u64;
    let (mut steps, mut episodes, mut updates, mut eval, mut n) = (60_000u64, 50usize, 0usize, 4usize, 2usize);
    let mut config_path: Option<String> = None;
    let mut probe = false;
    let mut overrides: Vec<(String, String)> = Vec::new();
    for arg in std::env::args().skip(1) {
        let (key, v) = arg.split_once('=').unwrap_or_else(|| panic!("argument {arg:?} is not key=value"));
        let num = |v: &str| -> u64 { v.parse().unwrap_or_else(|_| panic!("{key}={v}: not an integer")) };
        match key {
            "method" => method = v.parse().unwrap_or_else(|e| panic!("{e}")),
            "seed" => seed = num(v),
            "steps" => steps = num(v),
            "episodes" => episodes = num(v) as usize,
            "updates" => updates = num(v) as usize,
            "eval" => eval = num(v) as usize,
            "n" => n = num(v) as usize,
            "config" => config_path = Some(v.to_string()),
            "probe" => probe = num(v) != 0,
            _ => overrides.push((key.to_string(), v.to_string())),
        }
    }
    let mut cfg = match &config_path {
        Some(p) => BaselineConfig::from_toml(&std::fs::read_to_string(p).unwrap_or_else(|e| panic!("{p}: {e}")), p).unwrap_or_else(|e| panic!("{e}")),
        None => BaselineConfig::reference(method),
    };
    for (key, v) in &overrides {
        let f = || -> f32 { v.parse().unwrap_or_else(|_| panic!("{key}={v}: not a number")) };
        match key.as_str() {
            "lr" => cfg.lr = f(),
            "critic_lr" => cfg.critic_lr = f(),
            "gamma" => cfg.gamma = f(),
            "tau" => cfg.tau = f(),
            "reg_pre" => cfg.actor_reg_pre_tanh = f(),
            "eps" => cfg.adam_eps = f(),
            "batch" => cfg.batch_episodes = f() as usize,
            "noise" => cfg.exploration.act_noise = f(),
            "noise_final" => cfg.exploration.act_noise_final = f(),
            "anneal" => cfg.exploration.anneal_steps = f() as u64,
            "start" => cfg.exploration.start_steps = f() as u64,
            "hidden" => cfg.hidden = v.split('x').map(|w| w.parse().expect("width")).collect(),
            _ => panic!("unknown key {key}"),
        }
    }
    cfg.validate().unwrap_or_else(|e| panic!("{e}"));
    if updates == 0 {
        updates = episodes * cfg.updates_per_episode;
    }
    let mut sim = Nav::new(n);
    let info = sim.info();
    let agents: Vec<AgentSpec> = (0..n)
        .map(|i| AgentSpec {
            obs_dim: info.obs_dims[i],
            act_dim: info.action_dims[i],
            action_low: info.action_low[i].iter().map(|&x| x as f32).collect(),
            action_high: info.action_high[i].iter().map(|&x| x as f32).collect(),
        })
        .collect();
    // Positions divided by the episode length (the arena's size), t / 12 as it is, in the
    // state and in every observation.
    let mut state_scale = vec![macfn_sims::nav::T as f32; info.state_dim];
    state_scale[info.state_dim - 1] = 1.0;
    let obs_scale = (0..n).map(|_| vec![macfn_sims::nav::T as f32, macfn_sims::nav::T as f32, 1.0]).collect();
    let task = TaskSpec { task: info.task.clone(), agents, state_dim: info.state_dim, state_scale, obs_scale };
    let mut learner = BaselineLearner::new(task, cfg.clone(), seed).unwrap_or_else(|e| panic!("{e}"));
    let mut rng = ChaCha8Rng::seed_from_u64(seed.wrapping_add(1000));
    let random: Vec<f32> = (0..1000).map(|_| rollout(&mut sim, &mut rng, |i, _, rng| uniform(&info, i, rng)).ret).collect();
    eprintln!("{} seed {seed}: config {cfg:?}", method.name());
    eprintln!("uniform random return (1000 episodes): {:.3}", mean(&random));
    let t0 = Instant::now();
    let (mut train_s, mut round) = (0.0f64, 0usize);
    let mut curve = Vec::new();
    while learner.env_steps() < steps {
        let policies = learner.policies().expect("policies");
        let collected: Vec<f32> = (0..episodes)
            .map(|_| {
                let r = run_episode(&mut sim, &policies, Mode::Sample, &mut rng);
                learner.add_episode(&r.data, &r.states).expect("episode");
                r.ret
            })
            .collect();
        let t = Instant::now();
        let stats = learner.train(updates).expect("train");
        train_s += t.elapsed().as_secs_f64();
        let policies = learner.policies().expect("policies");
        let greedy_eps: Vec<macfn_sims::Rollout> = (0..eval).map(|_| run_episode(&mut sim, &policies, Mode::Greedy, &mut rng)).collect();
        let greedy: Vec<f32> = greedy_eps.iter().map(|r| r.ret).collect();
        if probe {
            // The critic on the first greedy episode: Q at its actions against the discounted
            // return it got (G_t = gamma^(T-1-t) R), Q with every action at the box's low / high
            // corner, dQ/da, and the actors' tanh saturation.
            let r = &greedy_eps[0];
            let p = learner.probe(&r.data, &r.states).expect("probe");
            let t_len = p.q_taken.len();
            let mc: Vec<f32> = (0..t_len).map(|t| cfg.gamma.powi((t_len - 1 - t) as i32) * r.ret).collect();
            let at = |t: usize| format!("t{t}: q {:.3} mc {:.3} lo {:.3} hi {:.3} dq/da {:+.3}", p.q_taken[t], mc[t], p.q_low[t], p.q_high[t], p.dq_da[t]);
            let over = p.q_taken.iter().zip(&mc).map(|(q, m)| q - m).sum::<f32>() / t_len as f32;
            eprintln!(
                "probe round {round}: saturated {:.3} mean|z| {:.2} | Q - G mean {over:+.3} | {} | {} | {}",
                p.saturated,
                p.mean_abs_z,
                at(0),
                at(t_len / 2),
                at(t_len - 1)
            );
        }
        let g = mean(&greedy);
        curve.push(g);
        eprintln!(
            "round {round} steps {}: collected {:.3} | greedy {g:.3} | critic loss {:.5} q {:.3} target {:.3} |grad| {:.3} actor {:.4} | {:.0} upd/s",
            learner.env_steps(),
            mean(&collected),
            stats.critic_loss,
            stats.q_mean,
            stats.target_mean,
            stats.critic_grad_norm,
            stats.actor_loss,
            stats.updates_per_s
        );
        round += 1;
    }
    // The final greedy return, and the best and the mean of the last quarter of the curve.
    let last = curve.last().copied().unwrap_or(0.0);
    let tail = &curve[curve.len() - (curve.len() / 4).max(1)..];
    println!(
        "RESULT method {} seed {seed} steps {} random {:.3} final {last:.3} last_quarter {:.3} best {:.3} train_s {train_s:.1} total_s {:.1} | {}",
        method.name(),
        learner.env_steps(),
        mean(&random),
        mean(tail),
        curve.iter().cloned().fold(f32::NEG_INFINITY, f32::max),
        t0.elapsed().as_secs_f64(),
        std::env::args().skip(1).collect::<Vec<_>>().join(" ")
    );
}
