//! Learning checks on the stack's own round loop (`macfn_trainer::rounds::run_rounds`) in the
//! in-process world (`macfn_sims::world`): the agents' own core deciding, the recorder's core
//! writing rosbag2 MCAP bags, the bag reader feeding the trainer, exactly as over ROS but for
//! the transport (`tests/` keeps one real loop for that). Each check runs three trainer seeds
//! and asserts on medians, against the two baselines a learner must beat, both measured in the
//! same run on the same test episodes: the uniform policy the agents run before any training,
//! and the untrained networks (the run's `untrained/` files). The greedy returns are recomputed
//! from the greedy episodes in the run's bags and checked against `summary.json`.
//!
//! Breaking the learning (the flows' Adam step skipped in `macfn_flow::adam`) makes every check
//! here fail: BENCHMARKS.md "Test suite" has the figures of both runs.

use std::path::Path;

use macfn_bags::{read_dataset_with, ReadOptions};
use macfn_flow::{Inflow, Mode};
use macfn_msgs::{contract::Contract, payload::ActMode};
use macfn_sims::{
    offline::{self, Budget, Learn},
    AgentOptions, Nav, Sim, SimWorld,
};
use macfn_trainer::TrainConfig;
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;

const SEEDS: [u64; 3] = [0, 1, 2];

fn temp(name: &str) -> std::path::PathBuf {
    let dir = std::env::temp_dir().join(format!("macfn-learning-{name}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    dir
}

fn mean(v: &[f64]) -> f64 {
    v.iter().sum::<f64>() / v.len().max(1) as f64
}

fn median(mut v: Vec<f64>) -> f64 {
    v.sort_by(f64::total_cmp);
    v[v.len() / 2]
}

/// The greedy commands' returns in the bags of `dir`, in command order.
fn greedy_returns_in_bags(dir: &Path) -> Vec<Vec<f64>> {
    let data =
        read_dataset_with(&[dir.to_path_buf()], &ReadOptions { modes: Some(vec![ActMode::Greedy]), ..ReadOptions::default() }).expect("the run's bags read");
    let mut by_command: std::collections::BTreeMap<u64, Vec<(u64, f64)>> = Default::default();
    for e in &data.episodes {
        by_command.entry(e.command).or_default().push((e.episode, e.ret));
    }
    by_command
        .into_values()
        .map(|mut eps| {
            eps.sort_by_key(|e| e.0);
            eps.into_iter().map(|e| e.1).collect()
        })
        .collect()
}

/// Greedy test returns of one run: before training (uniform), untrained networks, after training.
struct Returns {
    before: f64,
    untrained: f64,
    after: f64,
}

fn one_seed(name: &str, sim: &dyn Sim, learn: &Learn, budget: &Budget) -> Returns {
    let dir = temp(&format!("{name}-{}", learn.seed()));
    let out = offline::train(sim, learn, budget, &dir, |_| ()).expect("training");
    let s = &out.summary;
    assert_eq!(s.updates, (budget.rounds * budget.updates) as u64, "{name}: the whole budget trained");
    let greedy = greedy_returns_in_bags(&dir.join("bags"));
    assert_eq!(greedy.len(), budget.rounds + 1, "{name}: a greedy evaluation before training and after every round");
    for (what, bags, said) in [("before", &greedy[0], &s.greedy_returns_before), ("after", &greedy[budget.rounds], &s.greedy_returns_after)] {
        assert_eq!(bags.len(), budget.eval, "{name}: greedy episodes {what} training in the bags");
        assert!(bags.iter().zip(said).all(|(a, b)| (a - b).abs() < 1e-9), "{name}: greedy returns {what}: bags {bags:?}, summary {said:?}");
    }
    let r = Returns { before: mean(&s.greedy_returns_before), untrained: mean(&out.untrained_greedy), after: mean(&s.greedy_returns_after) };
    eprintln!("{name} seed {}: greedy {:.3} before (uniform), {:.3} untrained networks, {:.3} after", learn.seed(), r.before, r.untrained, r.after);
    std::fs::remove_dir_all(&dir).ok();
    r
}

/// The median greedy return after training is at least `floor`, and the median gain over the
/// better of the two baselines at least `margin`.
fn greedy_return_rises(name: &str, sim: &dyn Sim, cfg: TrainConfig, budget: Budget, margin: f64, floor: f64) {
    let runs: Vec<Returns> = SEEDS.iter().map(|&seed| one_seed(name, sim, &Learn::macfn(TrainConfig { seed, ..cfg.clone() }), &budget)).collect();
    let after = median(runs.iter().map(|r| r.after).collect());
    let gain = median(runs.iter().map(|r| r.after - r.before.max(r.untrained)).collect());
    let table: Vec<String> = runs.iter().map(|r| format!("{:.3}/{:.3}/{:.3}", r.before, r.untrained, r.after)).collect();
    eprintln!("{name}: before/untrained/after per seed {table:?}; median after {after:.3}, median gain {gain:.3}");
    assert!(after >= floor, "{name}: median greedy return after training {after:.3} is below the floor {floor} ({table:?})");
    assert!(gain >= margin, "{name}: median gain over max(uniform, untrained) {gain:.3} is below {margin} ({table:?})");
}

/// robot-navigation-sparse, N = 2 (reward exponent 1, maximum 4), the paper's inverse-parent
/// inflow, 3 rounds of 32 episodes and 1000 updates, K = 1000, 8 greedy test episodes.
#[test]
fn robot_navigation_greedy_return_rises_by_the_margin() {
    let cfg = TrainConfig { inflow: Inflow::InverseParents, ..TrainConfig::default() };
    let budget = Budget { rounds: 3, episodes: 32, first: None, updates: 1000, eval: 8, k: 1000 };
    greedy_return_rises("robot-navigation-sparse", &Nav::new(2), cfg, budget, 0.5, 1.0);
}

/// point-robot, the flat CFlowNets reference reward (k = 0.3, maximum about 2.3).
#[test]
fn point_robot_greedy_return_rises_by_the_margin() {
    let cfg = TrainConfig { inflow: Inflow::InverseParents, ..TrainConfig::default() };
    let budget = Budget { rounds: 5, episodes: 32, first: None, updates: 2000, eval: 8, k: 1000 };
    greedy_return_rises("point-robot", &Nav::point_robot(), cfg, budget, 0.1, 1.0);
}

/// Reward-proportional sampling at a tiny budget (robot-navigation-sparse, N = 2, the
/// observed-edge inflow): the flow-sampled return lies a quarter of the way or more from the
/// uniform policy's to the reward-proportional sampler's, and the terminal positions are closer
/// to the target's than the uniform policy's are (medians over the seeds). A weak form of the
/// full-budget criterion measured in BENCHMARKS.md.
#[test]
fn observed_edge_flows_sample_towards_the_reward_proportional_target() {
    let mut sim = Nav::new(2);
    let arena = sim.info().arena.expect("robot-navigation-sparse has an arena");
    let budget = Budget { rounds: 4, episodes: 32, first: None, updates: 400, eval: 4, k: 256 };
    let mut rng = ChaCha8Rng::seed_from_u64(11);
    let uniform: Vec<_> = (0..6000).map(|_| offline::episode(&mut sim, None, 0, Mode::Sample, &mut rng)).collect();
    let (mut progress, mut tv) = (Vec::new(), Vec::new());
    for seed in SEEDS {
        let dir = temp(&format!("sampling-{seed}"));
        let cfg = TrainConfig { inflow: Inflow::ObservedEdge, seed, ..TrainConfig::default() };
        let out = offline::train(&sim, &Learn::macfn(cfg), &budget, &dir, |_| ()).expect("training");
        std::fs::remove_dir_all(&dir).ok();
        let sampled: Vec<_> = (0..1500).map(|_| offline::episode(&mut sim, Some(&out.policies), budget.k, Mode::Sample, &mut rng)).collect();
        let p = offline::proportionality(&arena, 1.0, &sampled, &uniform);
        eprintln!("seed {seed}: sampled {:.3}, target {:.3}, uniform {:.3}, TV {:.3} (uniform {:.3})", p.sampled, p.target, p.uniform, p.tv, p.uniform_tv);
        // Where the sampled return lies between the uniform policy's (0) and the target sampler's (1).
        progress.push((p.sampled - p.uniform) / (p.target - p.uniform));
        tv.push(p.tv / p.uniform_tv);
    }
    let (progress, tv) = (median(progress), median(tv));
    assert!(progress > 0.25, "median sampled return {progress:.2} of the way from uniform to the target");
    assert!(tv < 0.75, "median terminal TV {tv:.2} x the uniform policy's");
}

/// The world records what it runs: its bags read back (by the stack's reader) to the episodes
/// and returns it reported; uniform episodes (no policies yet) and a deployed policy's.
#[test]
fn the_worlds_bags_read_back_to_its_episodes_and_returns() {
    let dir = temp("world");
    let c = Contract::default();
    let mut w = SimWorld::new(Box::new(Nav::new(2)), 3, AgentOptions { k: 64, seed: 0 }, &c, &dir.join("bags")).unwrap();
    let uniform = w.run(5, ActMode::Sample).unwrap();
    let cfg = TrainConfig::default();
    let trainer = macfn_trainer::Trainer::new(w.task().clone(), cfg, &dir.join("run")).unwrap();
    let files: Vec<_> = trainer
        .policies()
        .unwrap()
        .into_iter()
        .map(|p| {
            let spec = macfn_flow::AgentSpec { obs_dim: 3, act_dim: 1, action_low: vec![-1.0], action_high: vec![1.0] };
            let h = p.header().clone();
            (dir.join(format!("agent_{}", h.agent)), macfn_flow::Policy::for_agent(&h.task, h.agent, &spec, p.net().clone(), 7).unwrap().to_bytes())
        })
        .collect();
    // Each agent's file to the other: refused by both (another agent's policy), and said so.
    let swapped: Vec<_> = files.iter().rev().cloned().collect();
    assert!(matches!(w.hand_out(7, &swapped), Err(macfn_sims::Error::Refused { version: 7, received: 0, .. })), "another agent's policy is refused");
    w.hand_out(7, &files).unwrap();
    let greedy = w.run(3, ActMode::Greedy).unwrap();
    let all = w.finish().unwrap();
    assert_eq!(all.len(), 3, "a file per command, and the one open at the end: {all:?}");
    for (collected, mode) in [(&uniform, ActMode::Sample), (&greedy, ActMode::Greedy)] {
        let data = read_dataset_with(&collected.files, &ReadOptions { modes: Some(vec![mode]), ..ReadOptions::default() }).unwrap();
        assert_eq!(data.skipped_aborted + data.skipped_incomplete, 0);
        let rets: Vec<f64> = data.episodes.iter().map(|e| e.ret).collect();
        // (Through the end events' JSON: equal to the last bits but one.)
        assert!(
            rets.len() == collected.returns.len() && rets.iter().zip(&collected.returns).all(|(a, b)| (a - b).abs() < 1e-12),
            "{mode:?}: {rets:?} vs {:?}",
            collected.returns
        );
        for e in &data.episodes {
            assert_eq!(e.steps(), 12);
            assert!((e.rewards.iter().sum::<f64>() - e.ret).abs() < 1e-6);
            assert_eq!(e.seed, 3 + e.episode, "the layout seed of episode {}", e.episode);
        }
    }
    let info = macfn_bags::bag_info(&greedy.files[0]).unwrap();
    assert!(info.closed_properly && info.episodes_complete == 3, "{info:?}");
    std::fs::remove_dir_all(&dir).ok();
}
