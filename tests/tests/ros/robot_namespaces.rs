//! A fleet run: `macfn launch ... --agent-namespace '/robot_{i}'` runs the whole loop (bridge,
//! two agents, recorder, trainer) with agent i's own topics under `/robot_i`, the run's topics
//! where they were, and every node's diagnostics on the absolute `/diagnostics`, seen by a
//! stock rclpy listener (`tests/py/diagnostics_listener.py`); the agents have `respawn = true`,
//! and agent 1, SIGKILLed while the first round's episodes run, comes back and serves the rest.

use std::time::{Duration, Instant};

use macfn_bags::{read_dataset_with, ReadOptions};
use macfn_msgs::contract::Contract;
use macfn_tests::{domain, loop_launch, temp_dir, LoopTask, Run};
use serde_json::Value;

#[test]
fn a_fleet_run_with_a_namespace_per_robot_survives_an_agent_crash() -> anyhow::Result<()> {
    let d = domain("robot_namespaces")?;
    let dir = temp_dir("robot-namespaces")?;
    let run_dir = dir.join("run");
    let file = dir.join("loop.toml");
    // Long enough (several seconds) for every node's once-a-second diagnostics to go out; the
    // first round's 64 episodes take long enough to be in flight when agent 1 is killed.
    let trainer = ["--rounds", "2", "--episodes-per-round", "64", "--updates-per-round", "500", "--eval-episodes", "4"];
    // The step a killed agent never answers is aborted after the bridge's action timeout; the
    // next episode starts at once, so the timeout is also the respawned agent's time to start
    // and be discovered (6 s: margin for a loaded 2-core machine, where a start took about 1 s).
    let task = LoopTask { bridge_args: &["--action-timeout", "6"], ..LoopTask::nav(100) };
    let text = loop_launch("robot-namespaces", &run_dir, task, &[], &trainer)
        .replace("role = \"agents\"\n", "role = \"agents\"\nrespawn = true\nrespawn_delay_s = 0.2\n");
    std::fs::write(&file, text)?;
    let mut procs = Run::in_dir(&dir);
    let listener = macfn_tests::root().join("tests/py/diagnostics_listener.py");
    procs.spawn("listener", &macfn_tests::python()?, &[listener.display().to_string(), d.to_string()], &[])?;
    let bin = macfn_tests::macfn_bin()?;
    let launch_args = ["launch".to_owned(), file.display().to_string(), "--domain-id".into(), d.to_string(), "--agent-namespace".into(), "/robot_{i}".into()];
    procs.spawn("launch", &bin, &launch_args, &[("MACFN_PYTHON", macfn_tests::python()?.display().to_string())])?;
    // Agent 1's pid, then the first round's collection under way: SIGKILL it.
    procs.wait_log("launch", "greedy test return before training", Duration::from_secs(120))?;
    let log = procs.log("launch");
    let pid: u32 = log
        .lines()
        .find_map(|l| l.strip_prefix("[launch] started agent_1 (pid ")?.split(')').next()?.parse().ok())
        .ok_or_else(|| anyhow::anyhow!("no pid of agent_1 in:\n{log}"))?;
    let killed_at = Instant::now();
    let kill = std::process::Command::new("kill").args(["-KILL", &pid.to_string()]).status()?;
    assert!(kill.success(), "kill -KILL {pid}");
    let status = procs.wait_exit("launch", Duration::from_secs(240))?;
    let output = procs.log("launch");
    assert!(status.success(), "macfn launch failed ({status}):\n{output}");
    assert!(output.contains("agents under /robot_{i}"), "{output}");
    assert!(output.contains("[launch] agent_1 failed (signal: 9 (SIGKILL)); respawning it in 0.2 s (1 of 5)"), "{output}");
    assert!(output.contains("[launch] agent_1 respawned (pid "), "{output}");
    eprintln!("agent 1 killed; the run finished {:.1} s later", killed_at.elapsed().as_secs_f64());
    procs.stop("listener", "INT")?;
    let log = procs.log("listener");
    let line = log.lines().find_map(|l| l.strip_prefix("REPORT ")).ok_or_else(|| anyhow::anyhow!("the listener gave no report:\n{log}"))?;
    let report: Value = serde_json::from_str(line)?;
    let list = |k: &str| -> Vec<String> { report[k].as_array().into_iter().flatten().filter_map(|v| v.as_str().map(str::to_owned)).collect() };
    let (topics, nodes, publishers) = (list("topics"), list("nodes"), list("publishers"));

    // The graph: each agent's topics and node under its robot's namespace, the run's topics absolute.
    for i in 0..2 {
        for key in ["observation", "action", "policy", "status"] {
            let t = format!("/robot_{i}/agent_{i}/{key}");
            assert!(topics.contains(&t), "{t} not in the graph: {topics:?}");
            assert!(!topics.contains(&format!("/agent_{i}/{key}")), "an agent topic outside its namespace: {topics:?}");
        }
        assert!(nodes.contains(&format!("/robot_{i}/macfn_agent_{i}")), "agent {i}'s node: {nodes:?}");
    }
    for t in ["/macfn/task", "/macfn/episode", "/macfn/command", "/macfn/bag", "/macfn/state", "/macfn/reward", "/clock", "/diagnostics"] {
        assert!(topics.contains(&t.to_owned()), "{t} not in the graph: {topics:?}");
    }
    assert!(!topics.iter().any(|t| t.starts_with("/robot_") && t.contains("/macfn/")), "a run topic moved into a robot's namespace: {topics:?}");

    // Every node that reports publishes on the absolute /diagnostics and reached the listener
    // there: the bridge, both agents (hardware id: the node's full name), the recorder.
    for who in ["/macfn_bridge", "/robot_0/macfn_agent_0", "/robot_1/macfn_agent_1", "/macfn_recorder"] {
        assert!(publishers.contains(&who.to_owned()), "{who} does not publish on /diagnostics: {publishers:?}");
    }
    let statuses: Vec<(String, String)> =
        report["statuses"].as_array().into_iter().flatten().filter_map(|p| Some((p[0].as_str()?.to_owned(), p[1].as_str()?.to_owned()))).collect();
    for who in ["macfn_bridge: lockstep", "macfn_recorder"] {
        assert!(statuses.iter().any(|(n, _)| n.starts_with(who)), "no diagnostics from {who}: {statuses:?}");
    }
    for i in 0..2 {
        assert!(statuses.iter().any(|(_, hw)| *hw == format!("/robot_{i}/macfn_agent_{i}")), "no diagnostics from /robot_{i}/macfn_agent_{i}: {statuses:?}");
    }

    // The bags hold the robots' topics; read with the same namespaces, every episode is whole.
    let summary: Value = serde_json::from_str(&std::fs::read_to_string(run_dir.join("summary.json"))?)?;
    assert_eq!(summary["updates"], 1000, "{summary}");
    let bags = macfn_tests::bag_files(&run_dir.join("bags"))?;
    let options = ReadOptions { contract: Contract::new("")?.with_agents("/robot_{i}"), ..ReadOptions::default() };
    let data = read_dataset_with(&bags, &options)?;
    assert_eq!(data.skipped_incomplete, 0, "{:?}", data.warnings);
    // Every episode ran: complete, or the one in flight when agent 1 died, aborted (and said).
    eprintln!("{} episodes complete, {} aborted", data.episodes.len(), data.skipped_aborted);
    assert!(data.skipped_aborted <= 1, "{} aborted", data.skipped_aborted);
    assert_eq!(data.episodes.len() + data.skipped_aborted, 4 + 2 * (64 + 4), "greedy before, then sampled and greedy per round");
    if data.skipped_aborted == 1 {
        assert!(output.contains("aborted=1"), "the trainer names the aborted episode:\n{output}");
    }
    // The respawned agent served the episodes after it: the last greedy test is whole.
    let last = data.episodes.iter().map(|e| e.command).max().unwrap_or(0);
    assert_eq!(data.episodes.iter().filter(|e| e.command == last).count(), 4);
    // Without them, the agents' topics are not the contract's: no episode is whole.
    assert!(read_dataset_with(&bags, &ReadOptions::default()).map_or(true, |d| d.episodes.is_empty()));
    std::fs::remove_dir_all(&dir).ok();
    Ok(())
}
