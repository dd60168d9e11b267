//! Algorithm 1 on a Rust re-implementation of a bridge task, without ROS, and how close the
//! trained flows sample to proportional to reward.
//!
//! cargo run --release -p macfn-sims --features research --example tune_flow -- [key=value ...]
//! keys: task (nav = robot-navigation-sparse, modes = robot-modes-sparse, food =
//! food-collection-sparse, prey = predator-prey-sparse; default nav), n (agents, default 2),
//! seed, rounds, episodes (per round), first (episodes of the first round; default: episodes),
//! updates (per round), eval (episodes per round's
//! evaluation), k (candidates), final (flow-sampled episodes of the final measure), target
//! (uniform episodes of the reward-proportional target, 200,000: on robot-modes-sparse 20,000 understated its return by 6 %), cell (grid of the terminal TV), and the
//! trainer's: objective (fm | tb), inflow (parents | edge), hidden (e.g. 64x64), inv_hidden, lr, inv_lr,
//! batch, k_hat, eps, pretrain, replay; png (a path: the terminal positions of the target, the
//! flow-sampled and the uniform-policy episodes as a picture).
//! Prints per round the collected and greedy returns, then a FINAL line: sampled return
//! against the target sampler's and the uniform policy's, terminal TV against the uniform
//! policy's (tasks with an arena: nav, modes), the run's valid distinctive trajectories.

use macfn_flow::Mode;
use macfn_sims::{
    offline::{self, Budget, Learn},
    FoodCollection, Modes, Nav, PredatorPrey, Sim,
};
use macfn_trainer::TrainConfig;
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;

fn main() {
    let mut cfg = TrainConfig::default();
    let mut budget = Budget { rounds: 8, episodes: 32, first: None, updates: 1000, eval: 16, k: 1000 };
    let (mut task, mut n, mut final_n, mut target_n, mut cell) = ("nav".to_string(), 2usize, 4000usize, 200_000usize, None::<f64>);
    let mut png: Option<std::path::PathBuf> = None;
    for arg in std::env::args().skip(1) {
        let (key, v) = arg.split_once('=').unwrap_or_else(|| panic!("argument {arg:?} is not key=value"));
        let num = || v.parse::<usize>().unwrap_or_else(|_| panic!("{key}={v}: not a count"));
        match key {
            "task" => task = v.to_string(),
            "n" => n = num(),
            "rounds" => budget.rounds = num(),
            "episodes" => budget.episodes = num(),
            "first" => budget.first = Some(num()),
            "updates" => budget.updates = num(),
            "eval" => budget.eval = num(),
            "k" => budget.k = num(),
            "final" => final_n = num(),
            "target" => target_n = num(),
            "cell" => cell = Some(v.parse().expect("cell size")),
            "png" => png = Some(v.into()),
            _ => {
                if !offline::set_train_key(&mut cfg, key, v).unwrap_or_else(|e| panic!("{e}")) {
                    panic!("unknown key {key}")
                }
            }
        }
    }
    let mut sim: Box<dyn Sim> = match task.as_str() {
        "nav" => Box::new(Nav::new(n)),
        "modes" => Box::new(Modes::new(n)),
        "food" => Box::new(FoodCollection::new(n)),
        "prey" => Box::new(PredatorPrey::new(n)),
        _ => panic!("task is nav, modes, food or prey, got {task}"),
    };
    let info = sim.info();
    let cell = cell.unwrap_or(if task == "modes" { 0.5 } else { 1.0 });
    eprintln!("{} (N = {n}); {cfg:?}; {budget:?}", info.task);
    let dir = std::env::temp_dir().join(format!("tune_flow_{}_{}", std::process::id(), cfg.seed));
    let t0 = std::time::Instant::now();
    let seed = cfg.seed;
    let out = offline::train(sim.as_ref(), &Learn::macfn(cfg), &budget, &dir, |r| {
        eprintln!(
            "round {}: collected {:.3} greedy {:.3} (mean loss {:.5}, {:.0} updates/s)",
            r.round, r.sample_return_mean, r.greedy_return_mean, r.loss_mean, r.updates_per_s
        )
    })
    .expect("training");
    let train_s = t0.elapsed().as_secs_f64();
    let mut rng = ChaCha8Rng::seed_from_u64(seed ^ 0xf17a1);
    let uniform: Vec<_> = (0..target_n).map(|_| offline::episode(sim.as_mut(), None, budget.k, Mode::Sample, &mut rng)).collect();
    let sampled: Vec<_> = (0..final_n).map(|_| offline::episode(sim.as_mut(), Some(&out.policies), budget.k, Mode::Sample, &mut rng)).collect();
    let greedy = offline::mean(&offline::returns(sim.as_mut(), Some(&out.policies), budget.k, Mode::Greedy, 64, &mut rng));
    let untrained = out.untrained_greedy.iter().sum::<f64>() / out.untrained_greedy.len().max(1) as f64;
    let args: Vec<String> = std::env::args().skip(1).collect();
    let distinct = out.summary.distinct_trajectories;
    let Some(arena) = info.arena.clone() else {
        // No arena: the sampled return against the exact R-proportional sampler's, from the
        // uniform episodes (sum R^2 / sum R), without a terminal distribution.
        let r: Vec<f64> = uniform.iter().map(|r| f64::from(r.ret)).collect();
        let target = r.iter().map(|r| r * r).sum::<f64>() / r.iter().sum::<f64>();
        let got = sampled.iter().map(|r| f64::from(r.ret)).sum::<f64>() / sampled.len().max(1) as f64;
        println!(
            "FINAL sampled {got:.3} = {:.2} x target sampler {target:.3} (uniform {:.3}) | greedy {greedy:.3} (untrained {untrained:.3}) | valid distinct {distinct} | {train_s:.0} s | {}",
            got / target,
            r.iter().sum::<f64>() / r.len().max(1) as f64,
            args.join(" ")
        );
        let _ = std::fs::remove_dir_all(&dir);
        return;
    };
    let p = offline::proportionality(&arena, cell, &sampled, &uniform);
    if let Some(path) = &png {
        let run: Vec<&str> = args.iter().map(String::as_str).filter(|a| !a.starts_with("png=")).collect();
        p.picture(path, &format!("{} ({cell}-unit cells): {}", info.task, run.join(" "))).expect("picture");
    }
    println!(
        "FINAL sampled {:.3} = {:.2} x target sampler {:.3} (uniform {:.3}) | terminal TV {:.3} = {:.2} x uniform's {:.3} | greedy {greedy:.3} (untrained {untrained:.3}) | valid distinct {distinct} | {train_s:.0} s | {}",
        p.sampled,
        p.sampled / p.target,
        p.target,
        p.uniform,
        p.tv,
        p.tv / p.uniform_tv,
        p.uniform_tv,
        args.join(" ")
    );
    let _ = std::fs::remove_dir_all(&dir);
}
