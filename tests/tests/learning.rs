//! Learning in the real loop (bridge, one agent process per agent, recorder, trainer over DDS):
//! after a tiny budget the greedy test return is above both baselines a learner must beat, by a
//! stated margin, with an absolute floor, as the median over three trainer seeds:
//!
//! - the policy the agents run before any training (uniform random actions), measured by the
//!   loop itself before the first round;
//! - the untrained networks (the run's `untrained/` weights, written by a fresh trainer),
//!   measured by `macfn eval` on the same task with the same number of greedy episodes.
//!
//! The returns are not taken from the trainer's word: they are recomputed from the greedy
//! episodes in the run's bags (the first greedy command is the evaluation before training,
//! the last the one after) and checked against `summary.json`.
//!
//! Defaults: `TrainConfig` (the paper's inverse-parent inflow), K = 1000, 32 flow-sampled
//! episodes per round, 8 greedy episodes per evaluation, trainer seeds 0, 1, 2.
//!
//! - robot-navigation-sparse, N = 2 (reward exponent 1, maximum 4): 3 rounds of 1000 updates
//!   (about 30 s a seed). Offline (`trainer/examples/tune_nav.rs`, same loop and budget), 12 of
//!   12 seeds ended 1.23-3.45 against 0.04-0.88 for the untrained networks; the uniform policy
//!   scores 0.48. Margin 0.5, floor 1.0.
//! - point-robot, the flat CFlowNets reference reward (k = 0.3, maximum about 2.3): 5 rounds of
//!   3000 updates (about 60 s a seed). Seeds 0 and 1 went from 0.886 to 1.128 and 1.299 in the
//!   loop. Margin 0.1, floor 1.0.
//!
//! Breaking the learning (the flow gradient zeroed in `Trainer::train`) makes both fail: the
//! greedy return then stays the untrained networks'.

use std::{path::Path, sync::Mutex, time::Duration};

use macfn_bags::{read_dataset_with, ReadOptions};
use macfn_msgs::payload::ActMode;
use macfn_tests::{launch, loop_launch, temp_dir, LoopTask};

/// The loops share two cores: one at a time.
static ONE_AT_A_TIME: Mutex<()> = Mutex::new(());

const SEEDS: [u64; 3] = [0, 1, 2];
const EVAL_EPISODES: usize = 8;

fn mean(v: &[f64]) -> f64 {
    v.iter().sum::<f64>() / v.len().max(1) as f64
}

fn median(mut v: Vec<f64>) -> f64 {
    v.sort_by(f64::total_cmp);
    v[v.len() / 2]
}

/// Greedy returns of one trainer seed: before training, untrained networks, after training.
struct Returns {
    before: f64,
    untrained: f64,
    after: f64,
}

/// The greedy commands' returns in the run's bags, in command order.
fn greedy_returns_in_bags(bags: &Path) -> anyhow::Result<Vec<Vec<f64>>> {
    let data = read_dataset_with(&[bags.to_path_buf()], &ReadOptions { modes: Some(vec![ActMode::Greedy]), ..ReadOptions::default() })?;
    let mut by_command: std::collections::BTreeMap<u64, Vec<(u64, f64)>> = Default::default();
    for e in &data.episodes {
        by_command.entry(e.command).or_default().push((e.episode, e.ret));
    }
    Ok(by_command
        .into_values()
        .map(|mut eps| {
            eps.sort_by_key(|e| e.0);
            eps.into_iter().map(|e| e.1).collect()
        })
        .collect())
}

fn one_seed(task: &str, agents: usize, rounds: usize, updates: usize, domain: u16, seed: u64) -> anyhow::Result<Returns> {
    let dir = temp_dir(&format!("learning-{task}-{seed}"))?;
    let run_dir = dir.join("run");
    let file = dir.join("loop.toml");
    let (rounds_s, updates_s, seed_s, eval_s) = (rounds.to_string(), updates.to_string(), seed.to_string(), EVAL_EPISODES.to_string());
    let trainer = [
        "--seed",
        &seed_s,
        "--rounds",
        &rounds_s,
        "--episodes-per-round",
        "32",
        "--updates-per-round",
        &updates_s,
        "--eval-episodes",
        &eval_s,
        "--eval-every",
        "0",
    ];
    std::fs::write(&file, loop_launch(&format!("learning-{task}-{seed}"), &run_dir, LoopTask { task, agents, agent_k: 1000 }, &[], &trainer))?;
    let (code, output) = launch(&file, domain, Duration::from_secs(600))?;
    assert_eq!(code, 0, "macfn launch failed:\n{output}");
    let summary: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(run_dir.join("summary.json"))?)?;
    assert_eq!(summary["updates"].as_u64(), Some((rounds * updates) as u64), "{summary}");
    let listed = |k: &str| -> Vec<f64> {
        summary[k].as_array().unwrap_or_else(|| panic!("summary.json has no {k}: {summary}")).iter().filter_map(|v| v.as_f64()).collect()
    };

    // Recomputed from the bags: the evaluation before training, then the one after the last round.
    let greedy = greedy_returns_in_bags(&run_dir.join("bags"))?;
    assert_eq!(greedy.len(), 2, "{task} seed {seed}: two greedy evaluations in the bags, found {}", greedy.len());
    let (before, after) = (&greedy[0], &greedy[1]);
    assert_eq!(before.len(), EVAL_EPISODES, "{task} seed {seed}: greedy episodes before training in the bags");
    assert_eq!(after.len(), EVAL_EPISODES, "{task} seed {seed}: greedy episodes after training in the bags");
    for (what, bags, said) in [("before", before, listed("greedy_returns_before")), ("after", after, listed("greedy_returns_after"))] {
        assert!(
            bags.iter().zip(&said).all(|(a, b)| (a - b).abs() < 1e-9) && bags.len() == said.len(),
            "{task} seed {seed}: greedy returns {what} training: bags {bags:?}, summary {said:?}"
        );
    }

    // The untrained networks, with the same greedy episodes count.
    let eval_dir = dir.join("eval_untrained");
    let out = std::process::Command::new(macfn_tests::macfn_bin()?)
        .args(["eval", "--task", task, "--episodes", &eval_s, "--sampled", "4", "--target-episodes", "4", "--k", "1000", "--seeds", "0"])
        .args(["--domain-id", &domain.to_string(), "--weights"])
        .arg(run_dir.join("untrained"))
        .arg("--out")
        .arg(&eval_dir)
        .env("MACFN_PYTHON", macfn_tests::python()?)
        .output()?;
    assert!(out.status.success(), "macfn eval of the untrained networks failed: {}", String::from_utf8_lossy(&out.stderr));
    let report: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(eval_dir.join("eval.json"))?)?;
    assert_eq!(report["greedy_episodes"].as_u64(), Some(EVAL_EPISODES as u64), "{report}");
    let untrained = report["greedy_return_mean"].as_f64().expect("greedy_return_mean");
    let r = Returns { before: mean(before), untrained, after: mean(after) };
    eprintln!(
        "{task}, {agents} agent(s), trainer seed {seed}: greedy test return {:.3} before training (uniform), {:.3} untrained networks, {:.3} after",
        r.before, r.untrained, r.after
    );
    std::fs::remove_dir_all(&dir).ok();
    Ok(r)
}

/// Runs the loop for each trainer seed and asserts that the median greedy return after training
/// is at least `floor`, and the median gain over the better of the two baselines at least `margin`.
fn greedy_return_rises(task: &str, agents: usize, rounds: usize, updates: usize, domain: &str, margin: f64, floor: f64) -> anyhow::Result<()> {
    let _one = ONE_AT_A_TIME.lock().unwrap_or_else(|e| e.into_inner());
    let domain = macfn_tests::domain(domain)?;
    let runs: Vec<Returns> = SEEDS.iter().map(|&s| one_seed(task, agents, rounds, updates, domain, s)).collect::<anyhow::Result<_>>()?;
    let after = median(runs.iter().map(|r| r.after).collect());
    let gain = median(runs.iter().map(|r| r.after - r.before.max(r.untrained)).collect());
    let table: Vec<String> = runs.iter().map(|r| format!("{:.3}/{:.3}/{:.3}", r.before, r.untrained, r.after)).collect();
    eprintln!("{task}: before/untrained/after per seed {table:?}; median after {after:.3}, median gain {gain:.3}");
    assert!(after >= floor, "{task}: median greedy return after training {after:.3} is below the floor {floor} ({table:?})");
    assert!(gain >= margin, "{task}: median gain over max(uniform, untrained) {gain:.3} is below {margin} ({table:?})");
    Ok(())
}

#[test]
fn robot_navigation_two_agents_greedy_return_rises_by_the_margin() -> anyhow::Result<()> {
    greedy_return_rises("robot-navigation-sparse", 2, 3, 1000, "learning_nav", 0.5, 1.0)
}

#[test]
fn point_robot_greedy_return_rises_by_the_margin() -> anyhow::Result<()> {
    greedy_return_rises("point-robot", 1, 5, 3000, "learning_point", 0.1, 1.0)
}
