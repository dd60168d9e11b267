//! `macfn eval --weights <dir> --task <task>`: runs trained agents against the
//! bridge in a private ROS domain and reports
//! - the greedy test return (mean and std over seeds and episodes),
//! - the number of valid distinctive trajectories among flow-sampled episodes
//!   (`macfn_trainer::diversity`: complete, with a return at least the task's
//!   `valid_return`, and a mean per-step distance of global states above the task's
//!   `distance` to every one kept before; both from the TaskInfo's `diversity`,
//!   `--valid-return` / `--threshold` override),
//! - on tasks whose TaskInfo has an `arena` with `proportional_target` (the point
//!   robots), the total variation distance
//!   between the sampled terminal positions and the reward-proportional target
//!   (`macfn_trainer::terminal`), with the uniform policy's distance beside it and
//!   a picture of both (`terminal.png`).
//!
//! It starts the bridge and one agent process per weights file itself.

use std::{
    collections::BTreeMap,
    path::PathBuf,
    time::{Duration, Instant},
};

use anyhow::{bail, Context as _, Result};
use macfn_agent::AgentPolicy;
use macfn_bags::Episode;
use macfn_msgs::{
    contract::{Contract, Topic},
    payload::{self, ActMode, AgentStatus, Arena},
    StringMsg, Task,
};
use macfn_trainer::{
    diversity::{self, Distinct},
    plot::{heatmaps, Grid},
    rounds::mean,
    terminal::Histogram,
};
use tracing::info;

use crate::{
    bridge_client::{BridgeClient, Collect, EpisodeRecord},
    launch::{spawn_child, stop_all, Running},
    ros::{RosNode, Shutdown},
};

/// Options of `macfn eval`.
#[derive(Debug, Clone, clap::Args)]
pub struct EvalArgs {
    /// Directory with `agent_<i>.safetensors`, one per agent (a run's `weights/`).
    #[arg(long)]
    pub weights: PathBuf,
    /// Task to run (the bridge's --task); must match the weights.
    #[arg(long)]
    pub task: String,
    /// Greedy episodes per seed.
    #[arg(long, default_value_t = 16)]
    pub episodes: usize,
    /// Flow-sampled episodes per seed (distinctive trajectories, terminal distribution).
    #[arg(long, default_value_t = 200)]
    pub sampled: usize,
    /// Bridge seeds, comma separated.
    #[arg(long, value_delimiter = ',', default_value = "0")]
    pub seeds: Vec<u64>,
    /// Candidates per decision.
    #[arg(long, default_value_t = 1000)]
    pub k: usize,
    /// Uniform-policy episodes for the reward-proportional target (point-robot,
    /// robot-navigation-sparse); when `--uniform` asks for more, the target uses all of them.
    #[arg(long, default_value_t = 2000)]
    pub target_episodes: usize,
    /// The distinctive-trajectory count's rule.
    #[command(flatten)]
    pub distinct: DistinctArgs,
    /// Uniform-policy episodes (the agents without weights) whose valid distinctive
    /// trajectories are counted by the same rule as the flow-sampled ones: the random
    /// policy's side of that comparison. 0: none.
    #[arg(long, default_value_t = 0)]
    pub uniform: usize,
    /// Grid cell of the terminal distributions, in position units.
    #[arg(long, default_value_t = 1.0)]
    pub cell: f64,
    /// ROS domain of the evaluation (default: ROS_DOMAIN_ID, else 0).
    #[arg(long)]
    pub domain_id: Option<u16>,
    /// Where eval.json and terminal.png go (default: next to the weights directory).
    #[arg(long)]
    pub out: Option<PathBuf>,
}

/// A bridge and its agents, stopped on drop.
struct Group(Vec<Running>);

impl Drop for Group {
    fn drop(&mut self) {
        stop_all(&mut self.0, Duration::from_secs(5));
    }
}

/// The group in `c`'s namespaces (the run's, and the agents' passed on as the launcher does).
fn start_group(task: &str, n: usize, seed: u64, weights: Option<&[PathBuf]>, k: usize, domain: u16, c: &Contract) -> Result<Group> {
    let python = std::env::var("MACFN_PYTHON").unwrap_or_else(|_| "python3".into());
    let me = std::env::current_exe().context("cannot locate the macfn binary")?.display().to_string();
    let env = BTreeMap::from([(macfn_msgs::contract::AGENT_NAMESPACE_ENV.to_owned(), c.agents_pattern().to_owned())]);
    let namespace = c.namespace();
    let mut g = Group(Vec::new());
    let argv: Vec<String> = [python.as_str(), "-m", "macfn_bridge", "--task", task, "--agents", &n.to_string(), "--seed", &seed.to_string()]
        .iter()
        .map(|s| s.to_string())
        .collect();
    g.0.push(Running { name: "bridge".into(), main: false, child: spawn_child("bridge", &argv, domain, namespace, &env, false)?, status: None });
    for i in 0..n {
        let mut argv = vec![me.clone(), "agent".into(), "--id".into(), i.to_string(), "--k".into(), k.to_string()];
        argv.extend(["--seed".into(), agent_seed(seed, i).to_string()]);
        if let Some(w) = weights {
            argv.push("--weights".into());
            argv.push(w[i].display().to_string());
        }
        let name = format!("agent_{i}");
        g.0.push(Running { name: name.clone(), main: false, child: spawn_child(&name, &argv, domain, namespace, &env, false)?, status: None });
    }
    Ok(g)
}

/// The candidate/sampling seed of agent `i` under evaluation seed `seed`: a fresh stream per
/// evaluation seed (else every seed's episodes would repeat each other on a deterministic
/// task); seed 0 keeps the agents' own default (their id).
fn agent_seed(seed: u64, i: usize) -> u64 {
    seed.wrapping_mul(1 << 20).wrapping_add(i as u64)
}

/// Waits until the bridge listens and published its task, and every agent published its
/// status; returns the task.
async fn wait_ready(
    ros: &RosNode,
    bridge: &BridgeClient,
    task_sub: &ros2_client::Subscription<StringMsg>,
    status: &[ros2_client::Subscription<StringMsg>],
    c: &Contract,
    shutdown: &Shutdown,
) -> Result<Task> {
    let start = Instant::now();
    let mut seen = vec![false; status.len()];
    let mut task = None;
    loop {
        while let Ok(Some((m, _))) = task_sub.take() {
            task = Some(Task::parse(&c.topics.task, &m.data).with_context(|| format!("the bridge's task metadata on {}", c.topics.task))?);
        }
        if let Some(t) = &task {
            if bridge.bridge_listening(ros) && seen.iter().all(|s| *s) {
                if t.n_agents != status.len() {
                    bail!("the bridge runs {} with {} agents, but {} weights files were given", t.task, t.n_agents, status.len());
                }
                return Ok(task.take().expect("checked"));
            }
        }
        for (i, sub) in status.iter().enumerate() {
            while let Ok(Some((m, _))) = sub.take() {
                seen[i] |= payload::parse::<AgentStatus>(&c.status(i), "AgentStatus", &m.data).is_ok();
            }
        }
        if shutdown.requested() {
            bail!("interrupted");
        }
        if start.elapsed() > Duration::from_secs(60) {
            bail!("the bridge or the agents did not come up within 60 s (task seen: {}, agents seen: {seen:?})", task.is_some());
        }
        crate::ros::sleep(Duration::from_millis(20)).await;
    }
}

fn std_dev(v: &[f64]) -> f64 {
    let m = mean(v);
    (v.iter().map(|x| (x - m) * (x - m)).sum::<f64>() / (v.len().max(2) - 1) as f64).sqrt()
}

/// Terminal positions of every agent, at the arena's position entries of each terminal
/// observation, on the arena's square.
fn histogram(eps: &[Episode], arena: &Arena, weight: impl Fn(&Episode) -> f64, cell: f64) -> Histogram {
    let [lo, hi] = arena.bounds;
    let [x, y] = arena.position;
    let mut h = Histogram::new(lo, hi, cell);
    for e in eps {
        for o in e.obs.iter().filter_map(|per_t| per_t.last()) {
            h.add(o[x], o[y], weight(e));
        }
    }
    h
}

/// The whole episodes of a collecting run.
fn whole(records: Vec<EpisodeRecord>) -> Vec<Episode> {
    records.into_iter().filter_map(|r| r.episode).collect()
}

/// The rule of the distinctive-trajectory count (the paper's diversity metric), as `macfn train`
/// and `macfn eval` both take it.
#[derive(Debug, Clone, clap::Args)]
pub struct DistinctArgs {
    /// Distance threshold of the distinctive-trajectory count (mean per-step distance between
    /// global states, in state units). Default: the task's (TaskInfo `diversity`), else 1.
    #[arg(long)]
    pub threshold: Option<f64>,
    /// Return a flow-sampled episode needs to count as a valid trajectory for that count.
    /// Default: the task's (TaskInfo `diversity`), else every complete episode is valid.
    #[arg(long, allow_hyphen_values = true)]
    pub valid_return: Option<f64>,
}

pub fn run(args: EvalArgs, c: &Contract) -> Result<()> {
    let shutdown = Shutdown::install()?;
    let mut files = Vec::new();
    while args.weights.join(format!("agent_{}.safetensors", files.len())).exists() {
        files.push(args.weights.join(format!("agent_{}.safetensors", files.len())));
    }
    if files.is_empty() {
        bail!("no agent_0.safetensors in {}: give a run's weights/ directory", args.weights.display());
    }
    for (i, f) in files.iter().enumerate() {
        let p = AgentPolicy::from_bytes(&std::fs::read(f).with_context(|| format!("cannot read {}", f.display()))?)
            .with_context(|| format!("{} is not a macfn policy file", f.display()))?;
        let h = p.header();
        if h.task != args.task || h.agent != i {
            bail!("{} is agent {} of task {}, not agent {i} of task {}", f.display(), h.agent, h.task, args.task);
        }
    }
    let n = files.len();
    let domain = match args.domain_id {
        Some(d) => d,
        None => crate::ros::domain_id_from_env()?,
    };
    let out = args.out.clone().unwrap_or_else(|| args.weights.parent().unwrap_or(&args.weights).join("eval"));
    std::fs::create_dir_all(&out).with_context(|| format!("cannot create {}", out.display()))?;
    let mut ros = RosNode::in_domain(domain, c, "macfn_eval")?;
    let mut bridge = BridgeClient::new(&mut ros)?;
    let collect = Collect::new(&mut ros, n)?;
    let task_sub = ros.subscription::<StringMsg>(Topic::Task)?;
    let status: Vec<_> = (0..n).map(|i| ros.subscription::<StringMsg>(Topic::Status(i))).collect::<Result<_>>()?;

    crate::ros::block_on(async {
        let mut greedy = Vec::new();
        let mut sampled: Vec<Episode> = Vec::new();
        let mut task = None;
        for &seed in &args.seeds {
            let _group = start_group(&args.task, n, seed, Some(&files), args.k, domain, c)?;
            let t = task.insert(wait_ready(&ros, &bridge, &task_sub, &status, c, &shutdown).await?);
            let (g, _) = bridge.run(args.episodes, ActMode::Greedy, &shutdown, &format!("greedy s{seed}"), None).await?;
            greedy.extend(g.into_iter().map(|e| e.ret));
            let (s, _) = bridge.run(args.sampled, ActMode::Sample, &shutdown, &format!("sampled s{seed}"), Some((&collect, t))).await?;
            sampled.extend(whole(s));
            bridge.shutdown_bridge()?;
        }
        let task = task.context("no seed to evaluate (--seeds is empty)")?;
        let mut distinct = Distinct::new(diversity::rule(&task, args.distinct.threshold, args.distinct.valid_return));
        for e in &sampled {
            distinct.offer(&e.states, e.ret);
        }
        let valid_return = Some(distinct.valid_return()).filter(|v| v.is_finite());
        let sampled_returns: Vec<f64> = sampled.iter().map(|e| e.ret).collect();
        let mut report = serde_json::json!({
            "task": args.task,
            "agents": n,
            "seeds": args.seeds,
            "greedy_return_mean": mean(&greedy),
            "greedy_return_std": std_dev(&greedy),
            "greedy_episodes": greedy.len(),
            "sampled_return_mean": mean(&sampled_returns),
            "sampled_episodes": sampled.len(),
            "distinct_trajectories": distinct.count(),
            "distinct_threshold": distinct.threshold(),
            "valid_trajectories": distinct.valid(),
            "valid_return": valid_return,
        });
        println!("== macfn eval: {} with {n} agents, seeds {:?}", args.task, args.seeds);
        println!("   greedy test return: {:.3} +- {:.3} over {} episodes", mean(&greedy), std_dev(&greedy), greedy.len());
        println!("   flow-sampled return: {:.3} over {} episodes", mean(&sampled_returns), sampled.len());
        let valid = valid_return.map_or("every complete episode".to_string(), |r| format!("return >= {r}"));
        println!(
            "   distinctive trajectories: {} of {} valid ({valid}) of {} sampled (distance threshold {})",
            distinct.count(),
            distinct.valid(),
            sampled.len(),
            distinct.threshold()
        );
        // Uniform-policy episodes (the agents without weights), run once for both the
        // random policy's distinctive trajectories and the reward-proportional target.
        let arena = task.arena.as_ref().filter(|a| a.proportional_target);
        let wanted = args.uniform.max(if arena.is_some() { args.target_episodes } else { 0 });
        let mut uniform = Vec::new();
        if wanted > 0 {
            let _group = start_group(&args.task, n, args.seeds[0], None, args.k, domain, c)?;
            wait_ready(&ros, &bridge, &task_sub, &status, c, &shutdown).await?;
            uniform = whole(bridge.run(wanted, ActMode::Sample, &shutdown, "uniform policy", Some((&collect, &task))).await?.0);
            bridge.shutdown_bridge()?;
        }
        if args.uniform > 0 {
            let counted = &uniform[..args.uniform.min(uniform.len())];
            let mut d = Distinct::new(diversity::rule(&task, args.distinct.threshold, args.distinct.valid_return));
            for e in counted {
                d.offer(&e.states, e.ret);
            }
            let returns: Vec<f64> = counted.iter().map(|e| e.ret).collect();
            println!(
                "   the uniform random policy: return {:.3}, {} distinctive of {} valid of {} episodes",
                mean(&returns),
                d.count(),
                d.valid(),
                counted.len()
            );
            report["uniform_episodes"] = serde_json::json!(counted.len());
            report["uniform_return_mean"] = serde_json::json!(mean(&returns));
            report["uniform_valid_trajectories"] = serde_json::json!(d.valid());
            report["uniform_distinct_trajectories"] = serde_json::json!(d.count());
        }
        if let Some(arena) = arena {
            // The target: uniform action sequences weighted by R, from the real simulator.
            let target = histogram(&uniform, arena, |e| e.ret.max(0.0), args.cell);
            let random = histogram(&uniform, arena, |_| 1.0, args.cell);
            let ours = histogram(&sampled, arena, |_| 1.0, args.cell);
            let (tv, tv_random) = (ours.tv(&target), random.tv(&target));
            println!(
                "   terminal positions vs the reward-proportional target (uniform action sequences weighted by R, {} episodes, {}-unit grid):",
                uniform.len(),
                args.cell
            );
            println!("     total variation, flow sampling: {tv:.3}; the uniform random policy: {tv_random:.3}");
            // A reward-proportional sampler's mean return, E_u[R^2] / E_u[R] over the same episodes.
            let (r1, r2) = uniform.iter().fold((0.0, 0.0), |(a, b), e| (a + e.ret.max(0.0), b + e.ret.max(0.0).powi(2)));
            let (target_return, uniform_return) = (r2 / r1, r1 / uniform.len().max(1) as f64);
            println!(
                "   flow-sampled return {:.3} = {:.2} x a reward-proportional sampler's {target_return:.3} (uniform policy {uniform_return:.3})",
                mean(&sampled_returns),
                mean(&sampled_returns) / target_return
            );
            report["target_sampler_return"] = serde_json::json!(target_return);
            report["uniform_policy_return"] = serde_json::json!(uniform_return);
            report["terminal_tv"] = serde_json::json!(tv);
            report["terminal_tv_uniform_policy"] = serde_json::json!(tv_random);
            report["target_episodes"] = serde_json::json!(uniform.len());
            let (t, s, r) = (target.normalized(), ours.normalized(), random.normalized());
            let png = out.join("terminal.png");
            heatmaps(
                &png,
                &format!("{}: terminal positions of all agents ({}-unit cells)", args.task, args.cell),
                ((t.lo, t.hi), (t.lo, t.hi)),
                &[
                    Grid { title: "target: uniform sequences weighted by R", mass: &t.mass },
                    Grid { title: &format!("flow sampling (TV {tv:.3})"), mass: &s.mass },
                    Grid { title: &format!("uniform policy (TV {tv_random:.3})"), mass: &r.mass },
                ],
            )?;
            println!("   picture: {}", png.display());
        }
        let path = out.join("eval.json");
        macfn_trainer::write_atomic(&path, serde_json::to_string_pretty(&report)?.as_bytes())?;
        println!("   report: {}", path.display());
        info!("evaluation done");
        Ok(())
    })?
}

#[cfg(test)]
mod tests {
    use super::agent_seed;

    #[test]
    fn every_evaluation_seed_gives_every_agent_its_own_stream() {
        let seeds: Vec<u64> = (0..4).flat_map(|s| (0..5).map(move |i| agent_seed(s, i))).collect();
        let mut unique = seeds.clone();
        unique.sort_unstable();
        unique.dedup();
        assert_eq!(unique.len(), seeds.len(), "{seeds:?}");
        assert_eq!((agent_seed(0, 0), agent_seed(0, 3)), (0, 3), "seed 0 keeps the agents' default seeds (their ids)");
    }
}
