//! Reward-proportional sampling at a tiny budget, without ROS (issue 13): on
//! robot-navigation-sparse (N = 2) the flows trained by Algorithm 1 with the observed-edge
//! inflow must sample closer to the reward-proportional target than the uniform policy does,
//! in return and in terminal positions. A weak form of the criterion (0.8 x the
//! target sampler's return, half the uniform policy's TV), measured at full budgets in the
//! real loop in BENCHMARKS.md; this one fails when learning is broken (checked by skipping the
//! Adam step of the flow networks: the sampled return stays the uniform policy's, 0.473).

use macfn_flow::{Inflow, Mode};
use macfn_sims::{
    offline::{self, Budget, Learn},
    Nav,
};
use macfn_trainer::TrainConfig;
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;

#[test]
fn observed_edge_flows_sample_towards_the_reward_proportional_target_at_a_tiny_budget() {
    let mut sim = Nav::new(2);
    let cfg = TrainConfig { inflow: Inflow::ObservedEdge, seed: 3, ..TrainConfig::default() };
    let budget = Budget { rounds: 4, episodes: 32, first: None, updates: 400, eval: 4, k: 256 };
    let dir = std::env::temp_dir().join(format!("macfn-sampling-{}", std::process::id()));
    let out = offline::train(&sim, &Learn::Macfn(cfg), &budget, &dir, |_| ()).expect("training");
    std::fs::remove_dir_all(&dir).ok();
    let mut rng = ChaCha8Rng::seed_from_u64(11);
    let uniform: Vec<_> = (0..6000).map(|_| offline::episode(&mut sim, None, 0, Mode::Sample, &mut rng)).collect();
    let sampled: Vec<_> = (0..1500).map(|_| offline::episode(&mut sim, Some(&out.policies), budget.k, Mode::Sample, &mut rng)).collect();
    let arena = sim_arena(&sim);
    let p = offline::proportionality(&arena, 1.0, &sampled, &uniform);
    eprintln!("sampled {:.3}, target {:.3}, uniform {:.3}, TV {:.3} (uniform {:.3})", p.sampled, p.target, p.uniform, p.tv, p.uniform_tv);
    // Where the sampled return lies between the uniform policy's (0) and the target sampler's (1).
    let progress = (p.sampled - p.uniform) / (p.target - p.uniform);
    assert!(progress > 0.25, "sampled return {:.3}: {progress:.2} of the way from uniform {:.3} to the target {:.3}", p.sampled, p.uniform, p.target);
    assert!(p.tv < 0.75 * p.uniform_tv, "terminal TV {:.3} not below 0.75 x the uniform policy's {:.3}", p.tv, p.uniform_tv);
}

fn sim_arena(sim: &Nav) -> macfn_msgs::payload::Arena {
    use macfn_sims::Sim;
    sim.info().arena.expect("robot-navigation-sparse has an arena")
}
