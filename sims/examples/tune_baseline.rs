//! A baseline on robot-navigation-sparse (`macfn_sims::Nav`, N agents, default 2), trained by
//! the stack's round loop in the in-process world (`macfn_sims::offline::train`), as
//! `macfn launch ... --set method=<m>` runs it over ROS: rounds of E episodes collected with the
//! current policies exploring, added to the learner's replay, then U updates (off-policy); after
//! each round the greedy (noise-free) test return.
//!
//! cargo run --release -p macfn-sims --features research --example tune_baseline -- method=covdn seed=0 [key=value ...]
//! keys: method (iddpg, maddpg, covdn, comix, facmac), seed, steps (environment-step budget,
//! default 60000), episodes (per round, default 50), updates (per round, default episodes *
//! updates_per_episode of the config), eval (greedy episodes per evaluation, default 4), k
//! (candidates of the agents, default 1000; a baseline does not use them), n (agents), config
//! (a TOML file instead of the reference one), and overrides of the config: lr, critic_lr, eps
//! (adam_eps), gamma, tau, reg_pre (actor_reg_pre_tanh), batch (episodes), noise (act_noise),
//! noise_final, anneal (steps), start (start_steps), hidden (e.g. 64x64).
//! Output: the uniform random policy's return, one line per round, then a RESULT line.

use macfn_baselines::{BaselineConfig, Method};
use macfn_flow::Mode;
use macfn_sims::{
    nav,
    offline::{self, Budget, Learn},
    Nav,
};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;

fn main() {
    let mut method = Method::Covdn;
    let mut seed = 0u64;
    let (mut steps, mut episodes, mut updates, mut eval, mut n, mut k) = (60_000usize, 50usize, 0usize, 4usize, 2usize, 1000usize);
    let mut config_path: Option<String> = None;
    let mut overrides: Vec<(String, String)> = Vec::new();
    for arg in std::env::args().skip(1) {
        let (key, v) = arg.split_once('=').unwrap_or_else(|| panic!("argument {arg:?} is not key=value"));
        let num = |v: &str| -> usize { v.parse().unwrap_or_else(|_| panic!("{key}={v}: not an integer")) };
        match key {
            "method" => method = v.parse().unwrap_or_else(|e| panic!("{e}")),
            "seed" => seed = num(v) as u64,
            "steps" => steps = num(v),
            "episodes" => episodes = num(v),
            "updates" => updates = num(v),
            "eval" => eval = num(v),
            "n" => n = num(v),
            "k" => k = num(v),
            "config" => config_path = Some(v.to_string()),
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
    let rounds = steps.div_ceil(episodes * nav::T).max(1);
    let mut sim = Nav::new(n);
    let mut rng = ChaCha8Rng::seed_from_u64(seed.wrapping_add(1000));
    let random = offline::returns(&mut sim, None, k, Mode::Sample, 1000, &mut rng);
    eprintln!("{} seed {seed}: config {cfg:?}; {rounds} rounds of {episodes} episodes and {updates} updates", method.name());
    eprintln!("uniform random return (1000 episodes): {:.3}", offline::mean(&random));
    let dir = std::env::temp_dir().join(format!("tune_baseline_{}_{}_{seed}", std::process::id(), method.name()));
    let t0 = std::time::Instant::now();
    let budget = Budget { rounds, episodes, first: None, updates, eval, k };
    let out = offline::train(&sim, &Learn::baseline(cfg, seed), &budget, &dir, |r| {
        eprintln!(
            "round {} steps {}: collected {:.3} | greedy {:.3} | loss {:.5} | {:.0} upd/s",
            r.round, r.env_steps, r.sample_return_mean, r.greedy_return_mean, r.loss_mean, r.updates_per_s
        )
    })
    .unwrap_or_else(|e| panic!("{e}"));
    let curve: Vec<f64> = out.rounds.iter().map(|r| r.greedy_return_mean).collect();
    let tail = &curve[curve.len() - (curve.len() / 4).max(1)..];
    let train_s: f64 = out.rounds.iter().map(|r| r.train_s).sum();
    println!(
        "RESULT method {} seed {seed} steps {} random {:.3} final {:.3} last_quarter {:.3} best {:.3} train_s {train_s:.1} total_s {:.1} | {}",
        method.name(),
        out.summary.env_steps,
        offline::mean(&random),
        out.summary.greedy_return_after,
        tail.iter().sum::<f64>() / tail.len() as f64,
        curve.iter().cloned().fold(f64::NEG_INFINITY, f64::max),
        t0.elapsed().as_secs_f64(),
        std::env::args().skip(1).collect::<Vec<_>>().join(" ")
    );
    let _ = std::fs::remove_dir_all(&dir);
}
