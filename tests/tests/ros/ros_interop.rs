//! The nodes as a stock ROS 2 system sees them (names, parameters, `/diagnostics`, bad
//! input): real `macfn` processes started the way launch_ros starts
//! them (`--ros-args -r __node:= -r __ns:= --params-file`), against an rclpy peer
//! (`ros_interop_probe.py`) that reads their parameters through the parameter services,
//! publishes best-effort observations, decodes `/diagnostics` and sends bad input.

use std::time::Duration;

use anyhow::{bail, Result};
use macfn_tests::{domain, python, root, Run};
use serde_json::{json, Value};

/// Agent 0: 3 observations, 1 action in [-1, 1]; agent 1: 2 observations, 2 actions.
fn task() -> Value {
    json!({
        "task": "ros-interop-test", "n_agents": 2, "obs_dims": [3, 2], "action_dims": [1, 2],
        "action_low": [[-1.0], [0.0, -0.5]], "action_high": [[1.0], [2.0, 0.5]],
        "state_dim": 5, "episode_len": 50, "seed": 0,
        "obs_labels": [["a", "b", "c"], ["d", "e"]], "action_labels": [["u"], ["v", "w"]],
    })
}

fn start(sec: i64) -> String {
    json!({"event": "start", "episode": sec, "command": 1, "seed": 0, "mode": "sample", "stamp": {"sec": sec, "nanosec": 0}}).to_string()
}

fn set_task() -> Value {
    json!({"op": "pub", "key": "task", "data": task().to_string()})
}

/// Runs the probe with `cfg` in `domain`; its report.
fn probe(run: &mut Run, name: &str, d: u16, cfg: Value) -> Result<Value> {
    let path = run.write(&format!("{name}.json"), &serde_json::to_vec_pretty(&cfg)?)?;
    let script = root().join("tests/tests/ros/ros_interop_probe.py");
    run.spawn(name, &python()?, &[script.as_os_str(), path.as_os_str()], &[("ROS_DOMAIN_ID", d.to_string()), ("MACFN_NAMESPACE", String::new())])?;
    let st = run.wait_exit(name, Duration::from_secs(150))?;
    let log = run.log(name);
    match log.lines().find_map(|l| l.strip_prefix("REPORT ")) {
        Some(r) => Ok(serde_json::from_str(r)?),
        None => bail!("the probe gave no report ({st:?})\n{}", run.logs()),
    }
}

/// `macfn <args>` run to its end without DDS; (exit code, stderr+stdout).
fn macfn_exit(args: &[&str], env: &[(&str, &str)]) -> Result<(i32, String)> {
    let mut cmd = std::process::Command::new(macfn_tests::macfn_bin()?);
    cmd.args(args).env("ROS_DOMAIN_ID", "0").env_remove("ROS_AUTOMATIC_DISCOVERY_RANGE").env_remove("ROS_STATIC_PEERS");
    for (k, v) in env {
        cmd.env(k, v);
    }
    let out = cmd.output()?;
    Ok((out.status.code().unwrap_or(-1), format!("{}{}", String::from_utf8_lossy(&out.stderr), String::from_utf8_lossy(&out.stdout))))
}

/// Started like launch_ros starts a node: the name and namespace come from `__node`/`__ns`,
/// the settings from a params file and `-p`, an explicit flag wins over both; the parameters
/// are served to rclpy and read-only; the namespace moves the node and its own topics
/// (`/robot_3/agent_0/observation`), as rclcpp resolves relative names, while the run's
/// (`/macfn/task`, `/macfn/episode`) and `/diagnostics` stay absolute.
#[test]
fn an_agent_started_like_launch_ros_serves_its_parameters_under_its_name_and_namespace() -> Result<()> {
    let d = domain("ros_interop_launch")?;
    let mut run = Run::new("ros-interop-launch")?;
    let params = run.write(
        "params.yaml",
        b"/**:\n  ros__parameters:\n    k: 77\n    seed: 5\n    threads: 2\n    use_sim_time: false\n/**/x:\n  ros__parameters:\n    greedy: true\n    other_setting: 1\n",
    )?;
    let params = params.to_string_lossy().into_owned();
    let args = ["agent", "--id", "0", "--k", "9", "--ros-args", "-r", "__node:=x", "-r", "__ns:=/robot_3", "--params-file", &params, "-p", "bf16:=false"];
    run.macfn("agent", d, &args)?;
    let report = probe(
        &mut run,
        "probe",
        d,
        json!({"agent_ns": "/robot_3", "agents": [0], "ops": [
            set_task(),
            {"op": "match", "key": "episode"},
            {"op": "match", "key": "observation", "agent": 0},
            {"op": "pub", "key": "episode", "data": start(1)},
            {"op": "obs", "agent": 0, "stamp": [1, 0], "position": [0.1, 0.2, 0.3]},
            {"op": "action", "agent": 0, "stamp": [1, 0], "label": "first"},
            {"op": "list_params", "node": "/robot_3/x", "label": "names"},
            {"op": "params", "node": "/robot_3/x", "names": ["k", "seed", "threads", "greedy", "bf16", "weights", "obs_reliability"], "label": "values"},
            {"op": "set_param", "node": "/robot_3/x", "name": "k", "value": 5, "label": "k"},
            {"op": "params", "node": "/robot_3/x", "names": ["k"], "label": "after_set"},
            {"op": "diag", "contains": "x: agent 0", "key": "decisions", "at_least": 1, "label": "agent"},
        ]}),
    )?;
    run.assert_alive();
    assert_eq!(report["actions"]["first"], true, "the agent under /robot_3 answered on /robot_3/agent_0/action\n{}", run.logs());
    let names: Vec<&str> = report["lists"]["names"].as_array().expect("names").iter().filter_map(Value::as_str).collect();
    for n in ["k", "greedy", "seed", "weights", "bf16", "threads", "obs_reliability", "qos_overrides./robot_3/agent_0/observation.subscription.reliability"] {
        assert!(names.contains(&n), "{n} not declared: {names:?}");
    }
    assert!(!names.contains(&"other_setting"), "an undeclared setting stays undeclared: {names:?}");
    let v = &report["params"]["values"];
    assert_eq!(v["k"], 9, "the flag wins over the params file: {v}");
    assert_eq!((&v["seed"], &v["threads"], &v["greedy"], &v["bf16"]), (&json!(5), &json!(2), &json!(true), &json!(false)), "{v}");
    assert_eq!((&v["weights"], &v["obs_reliability"]), (&json!(""), &json!("reliable")), "{v}");
    assert_eq!(report["set"]["k"]["successful"], false, "{}", report["set"]);
    assert!(report["set"]["k"]["reason"].as_str().unwrap_or("").contains("read-only"), "{}", report["set"]);
    assert_eq!(report["params"]["after_set"]["k"], 9);
    let diag = &report["diag"]["agent"];
    assert_eq!(diag["hardware_id"], "/robot_3/x", "{diag}");
    let vals = &diag["values"];
    assert_eq!((&vals["agent"], &vals["policy_version"], &vals["k"]), (&json!("0"), &json!("0"), &json!("9")), "{diag}");
    for q in ["latency_p50_ms", "latency_p90_ms", "latency_p99_ms"] {
        let ms: f64 = vals[q].as_str().unwrap_or("").parse().unwrap_or(-1.0);
        assert!((0.0..1000.0).contains(&ms), "{q}: {diag}");
    }
    assert!(run.log("agent").contains("other_setting"), "the unknown parameter is named in the log\n{}", run.log("agent"));
    Ok(())
}

/// A best-effort (sensor-style) observation publisher: an agent with the standard
/// `qos_overrides` parameter (or `obs_reliability`) hears it; a default, reliable one never matches it.
#[test]
fn best_effort_observations_reach_an_agent_whose_subscription_is_set_best_effort() -> Result<()> {
    let d = domain("ros_interop_qos")?;
    let mut run = Run::new("ros-interop-qos")?;
    run.macfn("agent0", d, &["agent", "--id", "0", "--ros-args", "-p", "qos_overrides./agent_0/observation.subscription.reliability:=best_effort"])?;
    run.macfn("agent1", d, &["agent", "--id", "1"])?;
    let report = probe(
        &mut run,
        "probe",
        d,
        json!({"agents": [0, 1], "ops": [
            set_task(),
            {"op": "match", "key": "episode"},
            {"op": "match", "key": "observation", "agent": 0, "best_effort": true},
            {"op": "pub", "key": "episode", "data": start(1)},
            {"op": "sleep", "s": 0.3},
            {"op": "obs", "agent": 0, "stamp": [1, 0], "position": [0.1, 0.2, 0.3], "best_effort": true},
            {"op": "obs", "agent": 1, "stamp": [1, 0], "position": [0.1, 0.2], "best_effort": true},
            {"op": "action", "agent": 0, "stamp": [1, 0], "label": "best_effort_agent", "timeout": 10},
            {"op": "obs", "agent": 1, "stamp": [1, 10000000], "position": [0.1, 0.2], "best_effort": true},
            {"op": "action", "agent": 1, "stamp": [1, 0], "label": "reliable_agent", "timeout": 3},
        ]}),
    )?;
    run.assert_alive();
    assert_eq!(report["actions"]["best_effort_agent"], true, "{}", run.logs());
    assert_eq!(report["actions"]["reliable_agent"], false, "a reliable reader must not match a best-effort writer");
    assert!(run.log("agent0").contains("BestEffort"), "{}", run.log("agent0"));
    Ok(())
}

/// Bad input on `/macfn/episode`: garbage JSON, 100 starts never followed (the map of
/// pending starts stays bounded), a first observation without its start (answered after the
/// 1 s grace); each counted in `/diagnostics`, none stops the agent.
#[test]
fn an_agent_survives_and_counts_bad_episode_input() -> Result<()> {
    let d = domain("ros_interop_agent_bad")?;
    let mut run = Run::new("ros-interop-agent-bad")?;
    run.macfn("agent", d, &["agent", "--id", "0", "--k", "20"])?;
    let mut ops = vec![set_task(), json!({"op": "match", "key": "episode"}), json!({"op": "match", "key": "observation", "agent": 0})];
    // One valid round trip first: the agent's readers have matched our writers by its end.
    ops.push(json!({"op": "pub", "key": "episode", "data": start(1)}));
    ops.push(json!({"op": "obs", "agent": 0, "stamp": [1, 0], "position": [0.0, 0.0, 0.0]}));
    ops.push(json!({"op": "action", "agent": 0, "stamp": [1, 0], "label": "valid", "timeout": 10}));
    for garbage in ["{not json", "[]", "{\"event\": \"start\"}", "\u{0}\u{1}"] {
        ops.push(json!({"op": "pub", "key": "episode", "data": garbage}));
    }
    for k in 0..100 {
        ops.push(json!({"op": "pub", "key": "episode", "data": start(1000 + k)}));
    }
    // Episode 5000 has no start event.
    ops.push(json!({"op": "obs", "agent": 0, "stamp": [5000, 0], "position": [0.0, 0.0, 0.0]}));
    ops.push(json!({"op": "action", "agent": 0, "stamp": [5000, 0], "label": "no_start", "timeout": 10}));
    // A report after both decisions (the no-start one came 1 s after everything else was sent).
    ops.push(json!({"op": "diag", "contains": "agent 0", "key": "decisions", "at_least": 2, "label": "agent"}));
    let report = probe(&mut run, "probe", d, json!({"agents": [0], "ops": ops}))?;
    run.assert_alive();
    assert_eq!(report["actions"]["valid"], true, "{}", run.logs());
    assert_eq!(report["actions"]["no_start"], true, "a first observation without its start is still answered\n{}", run.logs());
    let diag = &report["diag"]["agent"];
    let n = |k: &str| diag["values"][k].as_str().and_then(|v| v.parse::<u64>().ok()).unwrap_or(0);
    assert_eq!(n("rejected.episode-event"), 4, "{diag}");
    assert_eq!(n("rejected.start-never-followed"), 36, "100 starts, at most 64 kept: {diag}");
    assert!(n("pending_starts") <= 64, "{diag}");
    Ok(())
}

/// Recorder: a task with a huge `n_agents` is refused (logged, counted) and the recorder
/// waits for a valid one; undecodable CDR on a recorded topic is counted and skipped; files,
/// bytes and drops show in `/diagnostics`.
#[test]
fn the_recorder_refuses_a_huge_task_and_skips_undecodable_messages() -> Result<()> {
    let d = domain("ros_interop_recorder_bad")?;
    let mut run = Run::new("ros-interop-recorder-bad")?;
    let out = run.dir().join("bags");
    let out = out.to_string_lossy().into_owned();
    run.macfn("recorder", d, &["record", "--out", &out, "--topics", "/macfn/command"])?;
    // A consistent task of 300 agents (1200 topics to subscribe).
    let n = 300;
    let huge = json!({
        "task": "huge", "n_agents": n, "obs_dims": vec![1; n], "action_dims": vec![1; n],
        "action_low": vec![[-1.0]; n], "action_high": vec![[1.0]; n], "state_dim": 1, "episode_len": 5, "seed": 0,
        "obs_labels": vec![["o"]; n], "action_labels": vec![["a"]; n],
    });
    let good = task().to_string();
    let report = probe(
        &mut run,
        "probe",
        d,
        json!({"ops": [
            // Latched with depth 1: the recorder must have matched before the second one replaces it.
            {"op": "match", "key": "task"},
            {"op": "sleep", "s": 0.5},
            {"op": "pub", "key": "task", "data": huge.to_string()},
            {"op": "sleep", "s": 1.0},
            {"op": "pub", "key": "task", "data": good},
            // The recorder is ready once the episode topic has a publisher.
            {"op": "match", "key": "episode"},
            {"op": "match", "key": "command"},
            // A String whose CDR length field says 4 GiB.
            {"op": "raw", "key": "command", "type": "String", "hex": "00010000ffffffff6162"},
            {"op": "pub", "key": "command", "data": "{\"op\": \"shutdown\", \"id\": 9}"},
            {"op": "diag", "contains": "recorder", "key": "undecodable", "at_least": 1, "label": "rec"},
            {"op": "diag", "contains": "recorder", "key": "messages", "at_least": 2, "label": "rec2"},
        ]}),
    )?;
    run.assert_alive();
    let log = run.log("recorder");
    assert!(log.contains("300 agents") && log.contains("at most 256"), "{log}");
    let diag = &report["diag"]["rec2"];
    let v = &diag["values"];
    assert_eq!((&v["undecodable"], &v["rejected_tasks"]), (&json!("1"), &json!("1")), "{diag}");
    assert_eq!(v["drops_missing"], "0", "{diag}");
    assert!(v["bytes_received"].as_str().and_then(|b| b.parse::<u64>().ok()).unwrap_or(0) > 0, "{diag}");
    assert!(v["file_open"].as_str().unwrap_or("").ends_with("run_000.mcap"), "{diag}");
    assert_eq!(diag["level"], 1, "WARN while messages are undecodable: {diag}");
    Ok(())
}

/// Trainer: garbage on `/agent_0/status` and agent 1's status on agent 0's topic are ignored
/// (logged): at its start-up timeout agent 0 is still missing, agent 1 (a valid status) is not,
/// and the trainer ends with its own error, not a panic.
#[test]
fn the_trainer_ignores_garbage_and_foreign_statuses() -> Result<()> {
    let d = domain("ros_interop_trainer_bad")?;
    let mut run = Run::new("ros-interop-trainer-bad")?;
    let out = run.dir().join("train");
    let out = out.to_string_lossy().into_owned();
    run.macfn("trainer", d, &["train", "--out", &out, "--startup-timeout-s", "12"])?;
    let status = |agent: usize| json!({"agent": agent, "received_version": 0, "running_version": 0, "rejected": 0}).to_string();
    probe(
        &mut run,
        "probe",
        d,
        json!({"ops": [
            set_task(),
            {"op": "match", "key": "status", "agent": 0, "timeout": 30},
            {"op": "match", "key": "status", "agent": 1, "timeout": 30},
            {"op": "pub", "key": "status", "agent": 0, "data": "{garbage"},
            {"op": "pub", "key": "status", "agent": 0, "data": status(1)},
            // Agent 1's valid status, again after a while: on a loaded host the trainer's reader
            // may match the probe's writer late, and one sample could land before it does.
            {"op": "pub", "key": "status", "agent": 1, "data": status(1)},
            {"op": "sleep", "s": 1.0},
            {"op": "pub", "key": "status", "agent": 1, "data": status(1)},
            {"op": "sleep", "s": 2.0},
            {"op": "pub", "key": "status", "agent": 1, "data": status(1)},
            {"op": "sleep", "s": 1.0},
        ]}),
    )?;
    let st = run.wait_exit("trainer", Duration::from_secs(60))?;
    let log = run.log("trainer");
    assert_eq!(st.code(), Some(1), "{log}");
    assert!(log.contains("missing agents [agent_0]"), "{log}");
    assert!(log.contains("carries the status of agent 1"), "{log}");
    assert!(!log.contains("panicked"), "{log}");
    Ok(())
}

/// Unknown ROS arguments are refused by name, before any DDS; the nodes are the only commands
/// with a ROS block; discovery settings RustDDS cannot honour stop the node with a clear error.
#[test]
fn unknown_ros_arguments_and_unsupported_discovery_are_refused() -> Result<()> {
    for (args, needle) in [
        (vec!["agent", "--id", "0", "--ros-args", "--enclave", "/e"], "--enclave"),
        (vec!["agent", "--id", "0", "--ros-args", "-x"], "\"-x\""),
        (vec!["record", "--ros-args", "-r", "__bogus:=1"], "__bogus"),
        (vec!["train", "--out", "/tmp/x", "--ros-args", "-p", "k:=[1,a]"], "mixes"),
        (vec!["eval", "--weights", "w", "--task", "t", "--ros-args", "-p", "k:=1"], "only the nodes"),
        (vec!["agent", "--id", "0", "--ros-args", "--log-level", "loud"], "loud"),
    ] {
        let (code, out) = macfn_exit(&args, &[])?;
        assert_eq!(code, 2, "{args:?}: {out}");
        assert!(out.contains(needle), "{args:?}: {out}");
    }
    for (k, v, needle) in [
        ("ROS_AUTOMATIC_DISCOVERY_RANGE", "OFF", "OFF cannot be honoured"),
        ("ROS_AUTOMATIC_DISCOVERY_RANGE", "LAN", "\"LAN\""),
        ("ROS_STATIC_PEERS", "192.168.0.2", "ROS_STATIC_PEERS"),
    ] {
        let (code, out) = macfn_exit(&["agent", "--id", "0"], &[(k, v)])?;
        assert_eq!(code, 2, "{k}={v}: {out}");
        assert!(out.contains(needle), "{k}={v}: {out}");
    }
    // clap still sees the arguments after the block's `--`.
    let (code, out) = macfn_exit(&["agent", "--ros-args", "-p", "k:=3", "--", "--bogus-flag"], &[])?;
    assert_eq!(code, 2, "{out}");
    assert!(out.contains("--bogus-flag"), "{out}");
    Ok(())
}

/// The `diagnostic_msgs` mirrors against rclpy's: we decode what `serialize_message` writes and
/// rclpy decodes what we write (the pattern of msgs_vs_rclpy.rs).
#[test]
fn diagnostic_array_serialises_like_rclpy() -> Result<()> {
    use macfn_msgs::{cdr, DiagnosticArray, DiagnosticStatus, Header, KeyValue, Time};
    let ours = DiagnosticArray {
        header: Header { stamp: Time::new(12, 34), frame_id: "f".into() },
        status: vec![
            DiagnosticStatus {
                level: DiagnosticStatus::WARN,
                name: "x: agent 0".into(),
                message: "m".into(),
                hardware_id: "/robot_3/x".into(),
                values: vec![KeyValue { key: "k".into(), value: "9".into() }, KeyValue { key: "latency_p50_ms".into(), value: "0.5".into() }],
            },
            DiagnosticStatus { level: DiagnosticStatus::STALE, name: "empty".into(), ..Default::default() },
        ],
    };
    let script = r#"
import sys, json
from rclpy.serialization import serialize_message, deserialize_message
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
a = DiagnosticArray()
a.header.stamp.sec = 12; a.header.stamp.nanosec = 34; a.header.frame_id = "f"
s = DiagnosticStatus(level=DiagnosticStatus.WARN, name="x: agent 0", message="m", hardware_id="/robot_3/x",
                     values=[KeyValue(key="k", value="9"), KeyValue(key="latency_p50_ms", value="0.5")])
a.status = [s, DiagnosticStatus(level=DiagnosticStatus.STALE, name="empty")]
print(serialize_message(a).hex())
b = deserialize_message(bytes.fromhex(sys.stdin.read().strip()), DiagnosticArray)
print(json.dumps([b == a, [int.from_bytes(x.level, "little") for x in b.status]]))
"#;
    let hex: String = cdr::encode(&ours).iter().map(|b| format!("{b:02x}")).collect();
    let mut child = std::process::Command::new(python()?)
        .arg("-c")
        .arg(script)
        .stdin(std::process::Stdio::piped())
        .stdout(std::process::Stdio::piped())
        .stderr(std::process::Stdio::piped())
        .spawn()?;
    std::io::Write::write_all(&mut child.stdin.take().expect("piped"), hex.as_bytes())?;
    let out = child.wait_with_output()?;
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let text = String::from_utf8(out.stdout)?;
    let lines: Vec<&str> = text.lines().collect();
    let theirs: Vec<u8> = (0..lines[0].len()).step_by(2).map(|i| u8::from_str_radix(&lines[0][i..i + 2], 16)).collect::<Result<_, _>>()?;
    assert_eq!(cdr::decode::<DiagnosticArray>(&theirs)?, ours, "rclpy -> Rust");
    assert_eq!(lines[1], "[true, [1, 3]]", "Rust -> rclpy");
    Ok(())
}
