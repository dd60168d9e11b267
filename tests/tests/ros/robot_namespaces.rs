//! One namespace per robot: `macfn launch ... --agent-namespace '/robot_{i}'` runs the whole
//! loop (bridge, two agents, recorder, trainer) with agent i's own topics under `/robot_i`,
//! the run's topics where they were, and every node's diagnostics on the absolute
//! `/diagnostics`, seen by a stock rclpy listener (`tests/py/diagnostics_listener.py`).

use std::time::Duration;

use macfn_bags::{read_dataset_with, ReadOptions};
use macfn_msgs::contract::Contract;
use macfn_tests::{domain, loop_launch, temp_dir, LoopTask, Run};
use serde_json::Value;

#[test]
fn a_namespace_per_robot_moves_only_its_own_topics_and_the_run_completes() -> anyhow::Result<()> {
    let d = domain("robot_namespaces")?;
    let dir = temp_dir("robot-namespaces")?;
    let run_dir = dir.join("run");
    let file = dir.join("loop.toml");
    // Long enough (several seconds) for every node's once-a-second diagnostics to go out.
    let trainer = ["--rounds", "2", "--episodes-per-round", "8", "--updates-per-round", "500", "--eval-episodes", "4"];
    std::fs::write(&file, loop_launch("robot-namespaces", &run_dir, LoopTask::nav(100), &[], &trainer))?;
    let mut procs = Run::in_dir(&dir);
    let listener = macfn_tests::root().join("tests/py/diagnostics_listener.py");
    procs.spawn("listener", &macfn_tests::python()?, &[listener.display().to_string(), d.to_string()], &[])?;
    let (code, output) = procs.launch_with("launch", &file, d, Duration::from_secs(240), &["--agent-namespace", "/robot_{i}"])?;
    assert_eq!(code, 0, "macfn launch failed:\n{output}");
    assert!(output.contains("agents under /robot_{i}"), "{output}");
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
    assert_eq!((data.skipped_incomplete, data.skipped_aborted), (0, 0), "{:?}", data.warnings);
    assert_eq!(data.episodes.len(), 4 + 2 * (8 + 4), "greedy before, then sampled and greedy per round");
    // Without them, the agents' topics are not the contract's: no episode is whole.
    assert!(read_dataset_with(&bags, &ReadOptions::default()).map_or(true, |d| d.episodes.is_empty()));
    std::fs::remove_dir_all(&dir).ok();
    Ok(())
}
