//! The agent node (`macfn agent`) as a black box: real `macfn agent` processes over
//! real DDS on loopback, driven by the scenario player (tests/py/player.py) playing the
//! bridge (task, episode events, observations) and the trainer (policies), which reports
//! every action and status it saw. Each test has its own domains (tests/domains.toml).

use anyhow::{bail, Result};
use macfn_flow::{FlowNet, Policy, PolicyHeader};
use macfn_tests::{domain, op, Report, Run, Scenario};
use rand::SeedableRng;
use serde_json::{json, Value};

const TASK: &str = "agent-node-test";
const MS: u32 = 1_000_000;

/// Agent 0: 3 observations, 1 action in [-1, 1]; agent 1: 2 observations, 2 actions in [0, 2] x [-0.5, 0.5].
fn task() -> Value {
    json!({
        "task": TASK, "n_agents": 2, "obs_dims": [3, 2], "action_dims": [1, 2],
        "action_low": [[-1.0], [0.0, -0.5]], "action_high": [[1.0], [2.0, 0.5]],
        "state_dim": 5, "episode_len": 50, "seed": 0,
        "obs_labels": [["a", "b", "c"], ["d", "e"]], "action_labels": [["u"], ["v", "w"]],
    })
}

fn box_of(agent: usize) -> (Vec<f32>, Vec<f32>) {
    let t = task();
    let f = |k: &str| t[k][agent].as_array().expect("box").iter().map(|v| v.as_f64().expect("number") as f32).collect();
    (f("action_low"), f("action_high"))
}

/// A weights file whose log-flow is linear in the action with `slope` (and ignores the
/// observation): greedy picks the candidate nearest the top of the box for slope > 0,
/// the bottom for slope < 0. `meta_agent`/`obs_dim` let a test forge foreign or misfit files.
fn linear_policy(meta_agent: usize, dims_of: usize, obs_dim: usize, version: u64, slope: f32) -> Vec<u8> {
    let (low, high) = box_of(dims_of);
    let act_dim = low.len();
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(version);
    let mut net = FlowNet::new(obs_dim, act_dim, &[], &mut rng);
    let p = net.mlp.params_mut();
    assert_eq!(p.len(), obs_dim + act_dim + 1, "one linear layer: weights [1, obs+act] then bias");
    p.iter_mut().for_each(|w| *w = 0.0);
    p[obs_dim..obs_dim + act_dim].iter_mut().for_each(|w| *w = slope);
    let meta = PolicyHeader { task: TASK.into(), agent: meta_agent, obs_dim, act_dim, action_low: low, action_high: high, hidden: vec![], version };
    Policy::new(meta, net).expect("consistent policy").to_bytes()
}

fn stamp(sec: i64, ns: u32) -> (i64, u32) {
    (sec, ns)
}
fn obs(agent: usize, sec: i64, ns: u32, position: Value, expect: bool) -> Value {
    op::obs(agent, (sec, ns), position, expect)
}
fn set_task() -> Value {
    op::task(&task())
}

/// Starts `macfn agent --id <id> <extra>` in `domain` as `name`.
fn agent(run: &mut Run, name: &str, domain: u16, id: usize, extra: &[&str]) -> Result<()> {
    let id = id.to_string();
    let args: Vec<&str> = ["agent", "--id", id.as_str()].into_iter().chain(extra.iter().copied()).collect();
    run.macfn(name, domain, &args)
}

/// Plays `ops` as the bridge and trainer of `agents` in `domains`, failing on any signal.
fn drive(run: &mut Run, domains: &[u16], agents: &[usize], ops: Vec<Value>) -> Result<Report> {
    run.play(&Scenario::bridge_side(domains, agents).with_ops(ops), |_, l| bail!("unexpected signal {l}"))
}

/// Case 1: Every valid observation is answered exactly once, with its stamp, frame `agent_1`,
/// the task's action labels and an action inside the box; lock-step and in a burst.
#[test]
fn answers_every_observation_once_with_its_stamp_inside_the_box() -> Result<()> {
    let d = domain("agent_answers")?;
    let mut run = Run::new("agent-answers")?;
    agent(&mut run, "agent1", d, 1, &["--k", "50"])?;
    let mut ops = vec![set_task(), op::discover(1)];
    let mut sent = Vec::new();
    // Episode 1 lock-step (as the bridge does), episode 2 as a burst, then a sentinel
    // observation: answers arrive in order on one writer, so any duplicate answer
    // would have arrived before the sentinel's.
    ops.push(op::start(1, 1, "sample"));
    for t in 0..12u32 {
        ops.push(obs(1, 1, t * 10 * MS, json!([0.1 * f64::from(t), -0.5]), true));
        sent.push((1, t * 10 * MS));
    }
    ops.push(op::start(2, 2, "greedy"));
    for t in 0..12u32 {
        ops.push(obs(1, 2, t * 10 * MS, json!([1.0, f64::from(t)]), false));
        sent.push((2, t * 10 * MS));
    }
    ops.push(op::wait_actions(1, 24));
    ops.push(obs(1, 2, 990 * MS, json!([0.0, 0.0]), true));
    sent.push((2, 990 * MS));
    let r = drive(&mut run, &[d], &[0, 1], ops)?;
    run.assert_alive();

    let acts = r.actions(d, 1);
    let mut got: Vec<_> = acts.iter().map(|a| a.stamp).collect();
    got.sort();
    sent.sort();
    assert_eq!(got, sent, "each observation answered exactly once, by stamp");
    let (lo, hi) = box_of(1);
    for a in &acts {
        assert_eq!(a.frame, "agent_1", "{a:?}");
        assert_eq!(a.names, ["v", "w"], "{a:?}");
        assert_eq!(a.effort.len(), 2, "{a:?}");
        for k in 0..2 {
            assert!((f64::from(lo[k])..=f64::from(hi[k])).contains(&a.effort[k]), "action outside the box: {a:?}");
        }
    }
    assert!(r.actions(d, 0).is_empty(), "agent 1 answered on agent 0's topic");
    let st = r.statuses(d, 1);
    assert_eq!(st.last().expect("a status")["agent"], 1);
    assert_eq!(st.last().expect("a status")["rejected"], 0);
    Ok(())
}

/// A task announcement that does not hold together (agent 1's observation size missing) is
/// logged and ignored, not fatal: the agent keeps waiting and serves the next, valid one.
#[test]
fn an_inconsistent_task_announcement_is_ignored_not_fatal() -> Result<()> {
    let d = domain("agent_bad_task")?;
    let mut run = Run::new("agent-bad-task")?;
    agent(&mut run, "agent1", d, 1, &["--k", "50"])?;
    let mut bad = task();
    bad["obs_dims"] = json!([3]);
    let ops =
        vec![op::task(&bad), op::signal_wait("bad task sent"), set_task(), op::discover(1), op::start(1, 1, "sample"), obs(1, 1, 0, json!([0.1, -0.5]), true)];
    let r = run.play(&Scenario::bridge_side(&[d], &[0, 1]).with_ops(ops), |run, label| {
        assert_eq!(label, "bad task sent");
        // The bad announcement is latched: the agent gets it once it matches the writer.
        run.wait_log("agent1", "message ignored", std::time::Duration::from_secs(30))
    })?;
    run.assert_alive();
    assert!(run.log("agent1").contains("obs_dims has 1 entries for n_agents = 2"), "{}", run.log("agent1"));
    assert_eq!(r.actions(d, 1).iter().map(|a| a.stamp).collect::<Vec<_>>(), [(1, 0)], "the valid task's observation is answered");
    Ok(())
}

/// Case 2: Agent 0 does not hear /agent_1/observation (even observations that would fit it):
/// it has no reader there, and answers only its own observations.
#[test]
fn ignores_another_agents_observations() -> Result<()> {
    let d = domain("agent_foreign_topic")?;
    let mut run = Run::new("agent-foreign-topic")?;
    agent(&mut run, "agent0", d, 0, &["--k", "50"])?;
    let mut ops = vec![set_task(), op::discover(0)];
    for t in 1..6u32 {
        // Agent 0's length (3) on agent 1's topic.
        ops.push(json!({"op": "obs", "agent": 0, "topic_agent": 1, "stamp": stamp(1, t * 10 * MS), "position": [0.0, 1.0, 2.0]}));
    }
    ops.push(obs(0, 1, 60 * MS, json!([0.0, 1.0, 2.0]), true));
    // The window of the negative check: an answer to the foreign observations would come now.
    ops.push(op::sleep(0.4));
    ops.push(obs(0, 1, 70 * MS, json!([0.0, 1.0, 2.0]), true));
    ops.push(op::counts("end"));
    let r = drive(&mut run, &[d], &[0, 1], ops)?;
    run.assert_alive();
    let stamps: Vec<_> = r.actions(d, 0).iter().map(|a| a.stamp).collect();
    assert_eq!(stamps, [(1, 60 * MS), (1, 70 * MS)], "agent 0 answered only its own observations");
    assert!(r.actions(d, 1).is_empty(), "someone answered on /agent_1/action");
    let c = r.counts("end");
    assert_eq!((c["observation/0"].as_u64(), c["observation/1"].as_u64()), (Some(1), Some(0)), "readers of /agent_i/observation: {c}");
    Ok(())
}

/// Case 3: Bad observations (wrong length, NaN, +inf, -inf) get no answer, bad policies
/// (another agent's, wrong dims, garbage bytes) are refused, the node keeps answering
/// valid observations, and its status counts every rejection.
#[test]
fn survives_and_counts_bad_inputs() -> Result<()> {
    let d = domain("agent_bad_inputs")?;
    let mut run = Run::new("agent-bad-inputs")?;
    agent(&mut run, "agent0", d, 0, &["--k", "50"])?;
    let foreign = run.write("foreign.safetensors", &linear_policy(1, 0, 3, 5, 1.0))?;
    let misfit = run.write("misfit.safetensors", &linear_policy(0, 0, 4, 6, 1.0))?;
    let garbage = run.write("garbage.safetensors", b"\x08\x00\x00\x00\x00\x00\x00\x00not a safetensors file at all")?;
    let good = run.write("good.safetensors", &linear_policy(0, 0, 3, 3, 1.0))?;
    let mut ops = vec![set_task(), op::discover(0), obs(0, 1, 10 * MS, json!([0.0, 0.0, 0.0]), true)];
    let bad_obs = [json!([1.0, 2.0]), json!([1.0, 2.0, 3.0, 4.0]), json!([0.0, "nan", 0.0]), json!(["inf", 0.0, 0.0]), json!([0.0, 0.0, "-inf"])];
    for (k, o) in bad_obs.iter().enumerate() {
        ops.push(obs(0, 1, (20 + k as u32) * MS, o.clone(), false));
    }
    // Answers come in order: the next valid observation's answer closes the window
    // in which an answer to the bad ones could arrive.
    ops.push(obs(0, 1, 30 * MS, json!([0.5, 0.5, 0.5]), true));
    ops.push(op::wait_status(0, json!({"rejected": 5})));
    // Policies are latched (keep-last 1 on both ends): a burst could collapse into its
    // last file, so each waits until the status counts its rejection.
    for (k, f) in [&foreign, &misfit, &garbage].into_iter().enumerate() {
        ops.push(op::policy(0, f));
        ops.push(op::wait_status(0, json!({"rejected": 6 + k})));
    }
    ops.push(obs(0, 1, 40 * MS, json!([0.5, 0.5, 0.5]), true));
    // A valid policy makes the node publish its status, which carries the count.
    ops.push(op::policy(0, &good));
    ops.push(op::wait_status(0, json!({"received_version": 3})));
    ops.push(op::snapshot(0, "after"));
    ops.push(obs(0, 1, 50 * MS, json!([0.5, 0.5, 0.5]), true));
    let r = drive(&mut run, &[d], &[0], ops)?;
    run.assert_alive();
    let stamps: Vec<_> = r.actions(d, 0).iter().map(|a| a.stamp).collect();
    assert_eq!(stamps, [(1, 10 * MS), (1, 30 * MS), (1, 40 * MS), (1, 50 * MS)], "only the valid observations are answered");
    let s = r.snapshot("after");
    assert_eq!(s["rejected"], 8, "5 bad observations + 3 bad policies: {s}\n{}", run.logs());
    assert_eq!(s["running_version"], 0, "{s}");
    let logs = run.logs();
    for kind in ["kind=\"length\"", "kind=\"non-finite\"", "kind=\"policy\""] {
        assert!(logs.contains(kind), "no {kind} rejection logged:\n{logs}");
    }
    Ok(())
}

/// Case 3b: The status (latched, read by the trainer) reports each rejection when it happens,
/// without waiting for some later accepted policy.
#[test]
fn status_reports_each_rejection_promptly() -> Result<()> {
    let d = domain("agent_rejected_status")?;
    let mut run = Run::new("agent-rejected-status")?;
    agent(&mut run, "agent0", d, 0, &["--k", "50"])?;
    let garbage = run.write("garbage.safetensors", b"garbage")?;
    let misfit = run.write("misfit.safetensors", &linear_policy(0, 0, 4, 6, 1.0))?;
    let within = |mut op: Value| {
        op["timeout"] = json!(3.0);
        op
    };
    let r = drive(
        &mut run,
        &[d],
        &[0],
        vec![
            set_task(),
            op::discover(0),
            op::wait_status(0, json!({"rejected": 0})),
            obs(0, 1, 10 * MS, json!([1.0]), false),
            within(op::wait_status(0, json!({"rejected": 1}))),
            obs(0, 1, 20 * MS, json!(["nan", 0.0, 0.0]), false),
            within(op::wait_status(0, json!({"rejected": 2}))),
            op::policy(0, &garbage),
            within(op::wait_status(0, json!({"rejected": 3}))),
            op::policy(0, &misfit),
            within(op::wait_status(0, json!({"rejected": 4}))),
            obs(0, 1, 30 * MS, json!([0.0, 0.0, 0.0]), true),
        ],
    )?;
    run.assert_alive();
    assert_eq!(r.actions(d, 0).len(), 1);
    Ok(())
}

/// Case 4: A policy received mid-episode takes effect at the next episode's first
/// observation: greedy actions near -1 (policy A) for the rest of the episode, near +1
/// (policy B) from the next start on; running_version changes only then.
#[test]
fn policy_received_mid_episode_takes_effect_at_the_next_episode() -> Result<()> {
    let d = domain("agent_swap")?;
    let mut run = Run::new("agent-swap")?;
    agent(&mut run, "agent0", d, 0, &["--k", "1000"])?;
    let a = run.write("a.safetensors", &linear_policy(0, 0, 3, 1, -8.0))?;
    let b = run.write("b.safetensors", &linear_policy(0, 0, 3, 2, 8.0))?;
    let o = |sec, t: u32| obs(0, sec, t * 10 * MS, json!([0.2, -0.1, f64::from(t)]), true);
    let mut ops = vec![
        set_task(),
        op::discover(0),
        op::policy(0, &a),
        op::wait_status(0, json!({"received_version": 1})),
        op::snapshot(0, "a-received"),
        op::start(1, 1, "greedy"),
        op::phase("ep1", obs(0, 1, 0, json!([0.2, -0.1, 0.0]), true)),
        op::wait_status(0, json!({"running_version": 1})),
        o(1, 1),
        o(1, 2),
        op::phase("ep1-b-received", op::policy(0, &b)),
        op::wait_status(0, json!({"received_version": 2})),
        op::snapshot(0, "b-received"),
    ];
    ops.extend((3..8).map(|t| o(1, t)));
    ops.push(op::end(1, stamp(1, 70 * MS), 7));
    // Sync point: a bad observation's rejection is counted in a status published after
    // everything the node did in episode 1, so every status of episode 1 has arrived once
    // this one has (one writer, reliable, in order; our reader keeps them all).
    ops.push(obs(0, 1, 75 * MS, json!([0.0]), false));
    ops.push(op::wait_status(0, json!({"rejected": 1})));
    ops.push(op::snapshot(0, "ep1-end"));
    ops.push(op::phase("ep2", op::start(2, 2, "greedy")));
    ops.extend((0..5).map(|t| o(2, t)));
    ops.push(op::wait_status(0, json!({"running_version": 2})));
    let r = drive(&mut run, &[d], &[0], ops)?;
    run.assert_alive();

    let acts = r.actions(d, 0);
    assert_eq!(acts.len(), 13, "{acts:?}");
    for a in &acts {
        let u = a.effort[0];
        match (a.stamp.0, a.phase.as_str()) {
            (1, "ep1" | "ep1-b-received") => assert!(u < -0.9, "episode 1 must act like policy A (near -1): {a:?}"),
            (2, "ep2") => assert!(u > 0.9, "episode 2 must act like policy B (near +1): {a:?}"),
            _ => panic!("unexpected action {a:?}"),
        }
    }
    assert_eq!(acts.iter().filter(|a| a.phase == "ep1-b-received").count(), 5, "{acts:?}");
    let v = |label: &str, field: &str| r.snapshot(label)[field].as_u64();
    assert_eq!((v("a-received", "received_version"), v("a-received", "running_version")), (Some(1), Some(0)));
    assert_eq!((v("b-received", "received_version"), v("b-received", "running_version")), (Some(2), Some(1)));
    assert_eq!((v("ep1-end", "received_version"), v("ep1-end", "running_version")), (Some(2), Some(1)));
    let last = r.statuses(d, 0).last().cloned().expect("a status");
    assert_eq!((last["received_version"].as_u64(), last["running_version"].as_u64()), (Some(2), Some(2)), "{last}");
    // No status ever claimed version 2 running before episode 2: every status the node
    // published arrived (see the sync point), each with the phase it arrived in.
    let st = r.payloads(d, "status/0");
    let early: Vec<_> = st.iter().filter(|(s, phase)| phase != "ep2" && s["running_version"] != 0 && s["running_version"] != 1).collect();
    assert!(early.is_empty(), "running a version other than 0 or 1 before episode 2: {early:?} of {st:?}");
    let running: Vec<u64> = st.iter().filter_map(|(s, _)| s["running_version"].as_u64()).collect();
    assert!(running.windows(2).all(|w| w[0] <= w[1]) && running.contains(&1), "running versions {running:?}");
    assert_eq!(running.iter().filter(|&&v| v == 2).count(), 1, "version 2 runs from episode 2's first observation on: {st:?}");
    Ok(())
}

/// Case 5: A node started after the task and the policy were published still gets both
/// (latched): it reports the published version and runs it from the next episode.
#[test]
fn late_node_gets_the_latched_policy() -> Result<()> {
    let d = domain("agent_late")?;
    let mut run = Run::new("agent-late")?;
    let pol = run.write("p.safetensors", &linear_policy(0, 0, 3, 7, 8.0))?;
    let ops = vec![
        set_task(),
        op::policy(0, &pol),
        op::signal("published"),
        op::discover(0),
        op::wait_status(0, json!({"received_version": 7})),
        op::snapshot(0, "received"),
        op::start(1, 1, "greedy"),
        obs(0, 1, 0, json!([0.0, 0.0, 0.0]), true),
        op::wait_status(0, json!({"running_version": 7})),
    ];
    let r = run.play(&Scenario::bridge_side(&[d], &[0]).with_ops(ops), |run, label| {
        assert_eq!(label, "published");
        agent(run, "agent0", d, 0, &["--k", "1000"])
    })?;
    run.assert_alive();
    let s = r.snapshot("received");
    assert_eq!((s["received_version"].as_u64(), s["running_version"].as_u64()), (Some(7), Some(0)), "{s}");
    let acts = r.actions(d, 0);
    assert_eq!(acts.len(), 1);
    assert!(acts[0].effort[0] > 0.9, "the first episode runs the latched policy: {:?}", acts[0]);
    Ok(())
}

/// Case 6: Two agents 0 in different ROS domains never hear each other: each answers only
/// the observations of its own domain.
#[test]
fn agents_in_different_domains_are_isolated() -> Result<()> {
    let (x, y) = (domain("agent_domains_x")?, domain("agent_domains_y")?);
    let mut run = Run::new("agent-domains")?;
    agent(&mut run, "agent0-x", x, 0, &["--k", "50"])?;
    agent(&mut run, "agent0-y", y, 0, &["--k", "50", "--seed", "9"])?;
    let ops = vec![
        op::in_domain(x, set_task()),
        op::in_domain(y, set_task()),
        op::in_domain(x, op::discover(0)),
        op::in_domain(y, op::discover(0)),
        op::in_domain(x, obs(0, 1, 10 * MS, json!([0.0, 0.0, 0.0]), true)),
        op::in_domain(y, obs(0, 1, 20 * MS, json!([0.0, 0.0, 0.0]), true)),
        op::in_domain(x, obs(0, 1, 30 * MS, json!([0.0, 0.0, 0.0]), true)),
        // The window of the negative check: a cross-domain answer would come now.
        op::in_domain(x, op::sleep(0.5)),
        op::in_domain(y, obs(0, 1, 40 * MS, json!([0.0, 0.0, 0.0]), true)),
        op::in_domain(x, obs(0, 1, 50 * MS, json!([0.0, 0.0, 0.0]), true)),
    ];
    let r = drive(&mut run, &[x, y], &[0], ops)?;
    run.assert_alive();
    let stamps = |d| r.actions(d, 0).iter().map(|a| a.stamp).collect::<Vec<_>>();
    assert_eq!(stamps(x), [(1, 10 * MS), (1, 30 * MS), (1, 50 * MS)], "domain {x}");
    assert_eq!(stamps(y), [(1, 20 * MS), (1, 40 * MS)], "domain {y}");
    Ok(())
}

/// Case 7: namespaces. In one ROS domain, agent 0 under `--namespace /team_a` serves the
/// player's /team_a topics (task, observations, status), while agent 0 under /team_b,
/// same id and same domain, hears none of it: it never gets the task and never answers.
#[test]
fn agents_in_different_namespaces_of_one_domain_are_isolated() -> Result<()> {
    let d = domain("agent_namespaces")?;
    let mut run = Run::new("agent-namespaces")?;
    agent(&mut run, "agent0-a", d, 0, &["--k", "50", "--namespace", "/team_a"])?;
    agent(&mut run, "agent0-b", d, 0, &["--k", "50", "--namespace", "/team_b"])?;
    let mut scenario = Scenario::bridge_side(&[d], &[0]).with_ops([
        set_task(),
        op::discover(0),
        obs(0, 1, 10 * MS, json!([0.0, 0.0, 0.0]), true),
        obs(0, 1, 20 * MS, json!([0.0, 0.0, 0.0]), true),
        // The window of the negative check: the /team_b agent would log its task now.
        op::sleep(0.5),
    ]);
    scenario.namespace = Some("/team_a".into());
    let r = run.play(&scenario, |_, l| bail!("unexpected signal {l}"))?;
    run.assert_alive();
    let stamps: Vec<_> = r.actions(d, 0).iter().map(|a| a.stamp).collect();
    assert_eq!(stamps, [(1, 10 * MS), (1, 20 * MS)], "the /team_a agent answers each observation once");
    let (a, b) = (run.log("agent0-a"), run.log("agent0-b"));
    assert!(a.contains("/team_a/macfn/task") && a.contains("agent ready on /team_a/agent_0/observation"), "agent /team_a:\n{a}");
    assert!(b.contains("/team_b/macfn/task") && !b.contains("agent ready"), "agent /team_b heard /team_a's task:\n{b}");
    let st = r.statuses(d, 0);
    assert!(!st.is_empty() && st.iter().all(|s| s["agent"] == 0), "statuses on /team_a: {st:?}");
    Ok(())
}

/// A baseline's policy file: the node runs a MADDPG actor from `--weights` (the
/// file's `kind` says which decision rule), noise-free in a greedy episode, exactly the actor's
/// action for each observation; with noise in a sampled one. (Refusals of wrong or foreign
/// baseline files are `macfn_baselines`' tests; the node refuses through the same check.)
#[test]
fn runs_a_baseline_actor_noise_free_when_greedy_and_exploring_when_sampling() -> Result<()> {
    use macfn_baselines::{BaselineConfig, BaselineLearner, Method, TaskSpec};
    use macfn_flow::AgentSpec;
    let d = domain("agent_baseline")?;
    let mut run = Run::new("agent-baseline")?;
    let specs: Vec<AgentSpec> = (0..2)
        .map(|i| {
            let (low, high) = box_of(i);
            let obs_dim = [3, 2][i];
            AgentSpec { obs_dim, act_dim: low.len(), action_low: low, action_high: high }
        })
        .collect();
    let learner = BaselineLearner::new(TaskSpec::new(TASK, specs, 5), BaselineConfig::reference(Method::Maddpg), 4)?;
    let actor = learner.policy(0)?;
    assert_eq!(actor.kind(), macfn_baselines::KIND_ACTOR);
    let file = run.write("actor.safetensors", &actor.to_bytes())?;
    agent(&mut run, "agent0", d, 0, &["--weights", &file.display().to_string()])?;
    let positions = [[0.2, -0.1, 0.0], [0.9, 0.4, 1.0], [-0.7, 0.3, 2.0]];
    let mut ops = vec![set_task(), op::discover(0), op::start(1, 1, "greedy")];
    ops.extend(positions.iter().enumerate().map(|(t, p)| obs(0, 1, t as u32 * 10 * MS, json!(p), true)));
    ops.push(op::start(2, 2, "sample"));
    ops.extend(positions.iter().enumerate().map(|(t, p)| obs(0, 2, t as u32 * 10 * MS, json!(p), true)));
    let r = drive(&mut run, &[d], &[0], ops)?;
    run.assert_alive();
    let acts = r.actions(d, 0);
    assert_eq!(acts.len(), 6, "{acts:?}");
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(0);
    for (t, p) in positions.iter().enumerate() {
        let o: Vec<f32> = p.iter().map(|&v| v as f32).collect();
        let want = actor.act(&o, false, &mut rng)?[0];
        let greedy = acts.iter().find(|a| a.stamp == (1, t as u32 * 10 * MS)).expect("greedy action").effort[0];
        let sampled = acts.iter().find(|a| a.stamp == (2, t as u32 * 10 * MS)).expect("sampled action").effort[0];
        assert!((greedy - f64::from(want)).abs() < 1e-5, "t={t}: greedy action {greedy} is not the actor's {want}");
        assert!((sampled - f64::from(want)).abs() > 1e-7 && (-1.0..=1.0).contains(&sampled), "t={t}: sampled action {sampled} has no noise or leaves the box");
    }
    Ok(())
}
