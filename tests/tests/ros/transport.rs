//! The round loop over ROS (bridge, one agent process per agent, recorder, trainer over DDS)
//! against the same loop in the in-process world (`macfn_sims::world`), on one trainer seed:
//! the transport and the processes, where `sims/tests/learning.rs` checks the learning itself
//! on three seeds in process.
//!
//! robot-navigation-sparse, N = 2, 3 rounds of 32 episodes and 1000 updates, K = 1000, 8 greedy
//! test episodes after each round, seed 0:
//!
//! - The two runs are the same run: every greedy test episode before training (the uniform
//!   policy) and after it has the same return in both, to 1e-6 (the twin computes in f64, as the
//!   bridge does; the agents, the recorder's core, the reader and the trainer are the same code),
//!   so a fault of the transport (a lost, duplicated or reordered message) shows as a difference.
//! - Over ROS the bridge stamps like a robot's clock (`--stamp-origin-ns` [`ORIGIN_NS`]: no
//!   stamp is a whole second, none is the in-process world's): the agents, the recorder and the
//!   reader find episodes by the start and end events alone, so the returns are still equal.
//! - The ROS run is fuzzed from an outside participant for the whole of it
//!   (`tests/py/fuzzer.py`): only malformed messages, on every topic a node subscribes (task,
//!   episode, command, bag, state, reward, and each agent's observation, action, policy and
//!   status). Every node refuses and counts them, the recorder records them as they came and the
//!   reader skips them, so the returns stay those of the unfuzzed in-process run.
//! - Over ROS the greedy return after training is above the better of the uniform policy and the
//!   untrained networks (`macfn eval` of the run's `untrained/`), recomputed from the greedy
//!   episodes in the run's bags and checked against `summary.json`.

use std::{path::Path, time::Duration};

use macfn_bags::{read_dataset_with, ReadOptions};
use macfn_msgs::payload::ActMode;
use macfn_sims::{
    offline::{self, Budget, Learn},
    Nav,
};
use macfn_tests::{loop_launch, temp_dir, LoopTask, Run};
use macfn_trainer::TrainConfig;

const EVAL_EPISODES: usize = 8;
/// The ROS bridge's stamp origin: a robot's clock in 2026, 123,456,789 ns past a second.
const ORIGIN_NS: i64 = 1_798_140_000_123_456_789;

/// Every well-formed observation stamp in the run's bags (the bridge's: the fuzzer's are of
/// other lengths or not finite): none a whole second, the first at the origin's first episode
/// (origin + 1 s), so the run did use a robot-like clock.
fn check_robot_clock(bags: &Path) -> anyhow::Result<()> {
    let mut stamps = Vec::new();
    for file in macfn_bags::bag_files(bags)? {
        for m in macfn_bags::read_messages(&file)?.messages.iter().filter(|m| m.topic.ends_with("/agent_0/observation")) {
            match macfn_msgs::cdr::decode::<macfn_msgs::JointState>(&m.data) {
                Ok(js) if js.position.len() == 3 && js.position.iter().all(|v| v.is_finite()) => stamps.push(js.header.stamp),
                _ => {}
            }
        }
    }
    anyhow::ensure!(!stamps.is_empty(), "no observation of agent 0 in {}", bags.display());
    let first = stamps.iter().min().copied().unwrap_or_default();
    assert_eq!(first.as_nanos(), ORIGIN_NS + 1_000_000_000, "the first observation's stamp");
    let whole: Vec<_> = stamps.iter().filter(|t| t.nanosec == 0).collect();
    assert!(whole.is_empty(), "{} of {} observation stamps are whole seconds: {:?}", whole.len(), stamps.len(), &whole[..whole.len().min(3)]);
    Ok(())
}

fn mean(v: &[f64]) -> f64 {
    v.iter().sum::<f64>() / v.len().max(1) as f64
}

/// Greedy returns of one trainer seed: before training and after (per episode), untrained networks.
struct Returns {
    before: Vec<f64>,
    untrained: f64,
    after: Vec<f64>,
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
        "1",
    ];
    let origin = ORIGIN_NS.to_string();
    let bridge = LoopTask { task, agents, agent_k: 1000, bridge_args: &["--stamp-origin-ns", &origin] };
    std::fs::write(&file, loop_launch(&format!("learning-{task}-{seed}"), &run_dir, bridge, &[], &trainer))?;
    let mut procs = Run::in_dir(&dir);
    let fuzzer = macfn_tests::root().join("tests/py/fuzzer.py");
    let fuzz_args = [fuzzer.display().to_string(), domain.to_string(), agents.to_string(), "80".into(), origin.clone()];
    procs.spawn("fuzzer", &macfn_tests::python()?, &fuzz_args, &[])?;
    let (code, output) = procs.launch("launch", &file, domain, Duration::from_secs(600))?;
    assert_eq!(code, 0, "macfn launch failed under fuzzing:\n{output}");
    let fuzzed = fuzz_report(&mut procs)?;
    let summary: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(run_dir.join("summary.json"))?)?;
    assert_eq!(summary["updates"].as_u64(), Some((rounds * updates) as u64), "{summary}");
    let listed = |k: &str| -> Vec<f64> {
        summary[k].as_array().unwrap_or_else(|| panic!("summary.json has no {k}: {summary}")).iter().filter_map(|v| v.as_f64()).collect()
    };

    check_robot_clock(&run_dir.join("bags"))?;
    // Recomputed from the bags: the evaluation before training, then the one after the last round.
    let greedy = greedy_returns_in_bags(&run_dir.join("bags"))?;
    assert_eq!(greedy.len(), rounds + 1, "{task} seed {seed}: a greedy evaluation before training and after each round in the bags, found {}", greedy.len());
    let (before, after) = (&greedy[0], &greedy[rounds]);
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
    let r = Returns { before: before.clone(), untrained, after: after.clone() };
    eprintln!(
        "{task}, {agents} agent(s), trainer seed {seed}: greedy test return {:.3} before training (uniform), {:.3} untrained networks, {:.3} after",
        mean(&r.before),
        r.untrained,
        mean(&r.after)
    );
    eprintln!("fuzzed: {fuzzed}");
    std::fs::remove_dir_all(&dir).ok();
    Ok(r)
}

/// Stops the fuzzer and checks that it fuzzed every topic it was meant to, each read by at
/// least one node; returns its report.
fn fuzz_report(procs: &mut Run) -> anyhow::Result<serde_json::Value> {
    procs.stop("fuzzer", "INT")?;
    let log = procs.log("fuzzer");
    let line = log.lines().find_map(|l| l.strip_prefix("REPORT ")).ok_or_else(|| anyhow::anyhow!("the fuzzer gave no report:\n{log}"))?;
    let report: serde_json::Value = serde_json::from_str(line)?;
    let (sent, matched) = (&report["sent"], &report["matched"]);
    let slots = sent.as_object().ok_or_else(|| anyhow::anyhow!("fuzzer report without sent: {report}"))?;
    assert!(slots.len() >= 14, "the fuzzer covers 6 shared and 4 per-agent topics: {report}");
    for (slot, n) in slots {
        assert!(n.as_u64().unwrap_or(0) >= 20, "{slot}: only {n} malformed messages sent: {report}");
        assert!(matched[slot].as_u64().unwrap_or(0) >= 1, "{slot}: no node subscribed while it was fuzzed: {report}");
    }
    Ok(report)
}

/// The same greedy returns, episode by episode (1e-6: the end events' JSON and the twin's f32
/// rewards' sum).
fn same(what: &str, ros: &[f64], here: &[f64]) {
    assert_eq!(ros.len(), here.len(), "{what}");
    for (k, (a, b)) in here.iter().zip(ros).enumerate() {
        assert!((a - b).abs() < 1e-6, "{what}, test episode {k}: in process {a}, over ROS {b} (all: {here:?} vs {ros:?})");
    }
}

#[test]
fn the_loop_over_ros_is_the_in_process_loop_and_learns() -> anyhow::Result<()> {
    let (rounds, updates) = (3, 1000);
    let domain = macfn_tests::domain("transport")?;
    let r = one_seed("robot-navigation-sparse", 2, rounds, updates, domain, 0)?;
    let gain = mean(&r.after) - mean(&r.before).max(r.untrained);
    assert!(gain > 0.0, "greedy return after training {:.3}, {gain:.3} over max(uniform, untrained)", mean(&r.after));
    // The same run in process: the bridge's seed 0, the agents' default seeds, the trainer's seed 0.
    let dir = temp_dir("transport-world")?;
    let cfg = TrainConfig { seed: 0, ..TrainConfig::default() };
    let budget = Budget { rounds, episodes: 32, first: None, updates, eval: EVAL_EPISODES, k: 1000 };
    let here = offline::train(&Nav::new(2), &Learn::macfn(cfg), &budget, &dir, |_| ())?;
    same("before training (uniform)", &r.before, &here.summary.greedy_returns_before);
    same("after training", &r.after, &here.summary.greedy_returns_after);
    std::fs::remove_dir_all(&dir).ok();
    Ok(())
}
