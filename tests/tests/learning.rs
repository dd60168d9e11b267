//! Learning in the real loop (bridge, one agent process per agent, recorder, trainer
//! over DDS): after a tiny budget the greedy test return beats the initial policy's by
//! a stated margin, on robot-navigation-sparse (2 agents) and point-robot (1 agent).
//!
//! The "initial policy" is what the agents run before any training, measured by the
//! same loop before the first round (`greedy_return_before` in summary.json). The
//! default `TrainConfig`, K = 1000 candidates, 32 flow-sampled episodes per round, 8
//! greedy episodes before and after, trainer seed 0. Both tasks are deterministic and
//! the trainer is seeded, so a run gives the same numbers on this machine; each margin
//! is set from the spread over several seeds (below), not from seed 0 alone.
//!
//! - robot-navigation-sparse, N = 2 (reward exponent k = 1, sim_bridge/README.md):
//!   3 rounds of 1000 updates, about 30 s. Seed 0 went from 0.72 to 1.08, seeds 1, 2, 3
//!   (same launch, not run here) to 2.03, 2.53, 2.00 (maximum 4). Without ROS
//!   (`trainer/examples/tune_nav.rs`, the same loop and budget), 12 of 12 seeds ended
//!   1.23-3.45 against 0.04-0.88 for the untrained networks; the uniform policy scores
//!   0.48. Margin 0.3.
//! - point-robot, the flat CFlowNets reference reward (k = 0.3): 5 rounds of 3000
//!   updates, about 60 s. Seeds 0 and 1 went from 0.886 to 1.128 and 1.299 (maximum
//!   about 2.3). Margin 0.15.

use std::{sync::Mutex, time::Duration};

use macfn_tests::{launch, loop_launch, temp_dir, LoopTask};

/// The loops share two cores: one at a time.
static ONE_AT_A_TIME: Mutex<()> = Mutex::new(());

/// Runs the loop (`rounds` x `updates` updates) and asserts that the greedy test return
/// after training is at least `margin` above the one before.
fn greedy_return_rises(task: &str, agents: usize, rounds: usize, updates: usize, domain: &str, margin: f64) -> anyhow::Result<()> {
    let _one = ONE_AT_A_TIME.lock().unwrap_or_else(|e| e.into_inner());
    let dir = temp_dir(&format!("learning-{task}"))?;
    let run_dir = dir.join("run");
    let file = dir.join("loop.toml");
    let (rounds_s, updates_s) = (rounds.to_string(), updates.to_string());
    let trainer =
        ["--seed", "0", "--rounds", &rounds_s, "--episodes-per-round", "32", "--updates-per-round", &updates_s, "--eval-episodes", "8", "--eval-every", "0"];
    std::fs::write(&file, loop_launch(&format!("learning-{task}"), &run_dir, LoopTask { task, agents, agent_k: 1000 }, &[], &trainer))?;
    let (code, output) = launch(&file, macfn_tests::domain(domain)?, Duration::from_secs(600))?;
    assert_eq!(code, 0, "macfn launch failed:\n{output}");
    let summary: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(run_dir.join("summary.json"))?)?;
    assert_eq!(summary["updates"].as_u64(), Some((rounds * updates) as u64), "{summary}");
    let get = |k: &str| summary[k].as_f64().unwrap_or_else(|| panic!("summary.json has no {k}: {summary}"));
    let (before, after) = (get("greedy_return_before"), get("greedy_return_after"));
    eprintln!("{task}, {agents} agent(s): greedy test return {before:.3} before training, {after:.3} after");
    assert!(after >= before + margin, "{task}: greedy test return {after:.3} after training is not {margin} above the initial policy's {before:.3}");
    std::fs::remove_dir_all(&dir).ok();
    Ok(())
}

#[test]
fn robot_navigation_two_agents_greedy_return_rises_by_the_margin() -> anyhow::Result<()> {
    greedy_return_rises("robot-navigation-sparse", 2, 3, 1000, "learning_nav", 0.3)
}

#[test]
fn point_robot_greedy_return_rises_by_the_margin() -> anyhow::Result<()> {
    greedy_return_rises("point-robot", 1, 5, 3000, "learning_point", 0.15)
}
