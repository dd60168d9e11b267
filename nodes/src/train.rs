//! `macfn train`: the centralised trainer.
//!
//! - Loop mode (default): a ROS 2 node beside the bridge, the agents and the
//!   recorder, running Algorithm 1 over the deployed topology. Each round asks
//!   the bridge for episodes with flow sampling (`/macfn/command`), waits for the
//!   recorder to close that bag (`/macfn/bag`), reads it, trains, writes the
//!   weights and publishes each agent's network on its own latched
//!   `/agent_<i>/policy` topic, then waits until every agent reports it has it.
//!   Greedy evaluation episodes run before the first and after the last round.
//! - Offline mode (`--bags`): trains from recorded bags and writes the weights.

use std::{
    path::PathBuf,
    time::{Duration, Instant},
};

use anyhow::{bail, Context as _, Result};
use futures::FutureExt;
use macfn_bags::{read_dataset_with, ReadOptions};
use macfn_msgs::{
    contract::Contract,
    payload::{self, ActMode, AgentStatus, BagEvent, TaskInfo},
    StringMsg, UInt8MultiArray,
};
use macfn_trainer::{
    dataset,
    diversity::Distinct,
    metrics::CsvLog,
    plot::{line_plot, Series},
    TrainConfig, Trainer,
};
use tracing::{info, warn};

use crate::{
    bridge_client::{bar, BridgeClient, EpisodeRecord},
    ros::{publish, RosNode, Shutdown},
};

/// Options of `macfn train`.
#[derive(Debug, Clone, clap::Args)]
pub struct TrainArgs {
    /// Run directory: weights/, checkpoint, metrics CSVs, summary.json.
    #[arg(long)]
    pub out: PathBuf,
    /// Training hyperparameters (TOML, fields of `TrainConfig`); defaults otherwise.
    #[arg(long)]
    pub config: Option<PathBuf>,
    /// Seed (overrides the config's).
    #[arg(long)]
    pub seed: Option<u64>,
    /// Offline mode: train from these bag files or globs instead of running the loop.
    #[arg(long, num_args = 1..)]
    pub bags: Vec<String>,
    /// Offline mode: number of updates.
    #[arg(long, default_value_t = 500)]
    pub updates: usize,
    /// Offline mode: also stop after this many seconds of training, whichever of this
    /// and --updates comes first; weights and checkpoint are written either way, and the
    /// same command again resumes (e.g. --updates 1000000 --max-duration 600).
    #[arg(long, value_name = "SECONDS", value_parser = positive_seconds)]
    pub max_duration: Option<f64>,
    /// Loop mode: collect-train-deploy rounds.
    #[arg(long, default_value_t = 3)]
    pub rounds: usize,
    /// Loop mode: flow-sampled episodes collected per round.
    #[arg(long, default_value_t = 32)]
    pub episodes_per_round: usize,
    /// Loop mode: updates per round (default: one per two environment steps collected, as in the paper).
    #[arg(long)]
    pub updates_per_round: Option<usize>,
    /// Loop mode: greedy evaluation episodes before and after training.
    #[arg(long, default_value_t = 8)]
    pub eval_episodes: usize,
    /// Loop mode: seconds to wait for the bridge, agents and recorder to appear.
    #[arg(long, default_value_t = 60.0)]
    pub startup_timeout_s: f64,
    /// Loop mode: leave the bridge running at the end (default: ask it to shut down).
    #[arg(long)]
    pub keep_bridge: bool,
    /// Loop mode: greedy evaluation after every this many rounds (0: only before and after).
    #[arg(long, default_value_t = 1)]
    pub eval_every: usize,
    /// Distance threshold of the distinctive-trajectory count (mean per-step
    /// distance between global states, in state units).
    #[arg(long, default_value_t = 1.0)]
    pub distinct_threshold: f64,
}

fn positive_seconds(s: &str) -> std::result::Result<f64, String> {
    match s.parse::<f64>() {
        Ok(v) if v.is_finite() && v > 0.0 => Ok(v),
        _ => Err(format!("{s:?} is not a positive number of seconds")),
    }
}

fn load_config(args: &TrainArgs) -> Result<TrainConfig> {
    let mut cfg = match &args.config {
        Some(p) => {
            let text = std::fs::read_to_string(p).with_context(|| format!("cannot read training config {}", p.display()))?;
            toml::from_str(&text).with_context(|| format!("training config {} is not valid", p.display()))?
        }
        None => TrainConfig::default(),
    };
    if let Some(s) = args.seed {
        cfg.seed = s;
    }
    Ok(cfg)
}

pub fn run(args: TrainArgs) -> Result<()> {
    let cfg = load_config(&args)?;
    std::fs::create_dir_all(&args.out).with_context(|| format!("cannot create {}", args.out.display()))?;
    if args.bags.is_empty() {
        run_loop(args, cfg)
    } else {
        run_offline(args, cfg)
    }
}

fn expand(globs: &[String]) -> Result<Vec<PathBuf>> {
    let mut files = Vec::new();
    for g in globs {
        let matches: Vec<PathBuf> = glob::glob(g).with_context(|| format!("bad glob {g:?}"))?.filter_map(|p| p.ok()).collect();
        if matches.is_empty() {
            bail!("--bags {g:?} matches no file");
        }
        files.extend(matches);
    }
    Ok(files)
}

fn run_offline(args: TrainArgs, cfg: TrainConfig) -> Result<()> {
    let files = expand(&args.bags)?;
    let data = read_dataset_with(&files, &ReadOptions::sample_only()).context("reading the bags")?;
    for w in &data.warnings {
        warn!("{w}");
    }
    info!(files = files.len(), episodes = data.episodes.len(), aborted = data.skipped_aborted, incomplete = data.skipped_incomplete, "dataset read");
    if data.episodes.is_empty() {
        bail!(
            "the bags hold no complete flow-sampled episodes ({} aborted, {} incomplete): nothing to train on",
            data.skipped_aborted,
            data.skipped_incomplete
        );
    }
    let (mut trainer, resumed) = Trainer::open(data.task.clone(), cfg, &args.out)?;
    if resumed {
        info!(dir = %args.out.display(), version = trainer.version(), "resuming the run in this directory (its saved config is used)");
    }
    trainer.add_episodes(dataset::episodes(&data));
    let shutdown = Shutdown::install()?;
    let pb = bar(args.updates as u64, "updates");
    // (A budget too large for an Instant is no budget, not a panic.)
    let deadline = args.max_duration.and_then(|s| Instant::now().checked_add(Duration::try_from_secs_f64(s).ok()?));
    let mut out_of_time = false;
    let stats = trainer.train(args.updates, |_, loss| {
        pb.inc(1);
        pb.set_message(format!("loss {loss:.4}"));
        out_of_time = deadline.is_some_and(|d| Instant::now() >= d);
        !shutdown.requested() && !out_of_time
    })?;
    pb.finish_and_clear();
    if out_of_time && stats.updates < args.updates {
        info!(updates = stats.updates, max_duration_s = args.max_duration, "time budget reached; run the same command again to continue");
    }
    let saved = trainer.save()?;
    plot_losses(&trainer)?;
    if shutdown.requested() {
        warn!(updates = stats.updates, version = trainer.version(), "interrupted: checkpoint saved; run the same command again to resume");
    }
    info!(updates = stats.updates, first_loss = stats.first_loss, last_loss = stats.last_loss, ups = stats.updates_per_s, "trained");
    for (p, _) in &saved {
        println!("weights: {}", p.display());
    }
    Ok(())
}

/// Receives JSON payloads from a String subscription.
async fn next_json<T: for<'de> serde::Deserialize<'de>>(sub: &ros2_client::Subscription<StringMsg>, topic: &str, what: &'static str) -> Result<T> {
    loop {
        let (m, _) = sub.async_take().await.map_err(|e| anyhow::anyhow!("reading {topic}: {e:?}"))?;
        match payload::parse::<T>(topic, what, &m.data) {
            Ok(v) => return Ok(v),
            Err(e) => warn!("{e}"),
        }
    }
}

fn run_loop(args: TrainArgs, cfg: TrainConfig) -> Result<()> {
    let shutdown = Shutdown::install()?;
    let c = Contract::get();
    let mut ros = RosNode::new("macfn_trainer", None)?;
    let task_sub = ros.subscription::<StringMsg>(&c.topics.task, true)?;
    let bag_sub = ros.subscription::<StringMsg>(&c.topics.bag, true)?;
    let mut bridge = BridgeClient::new(&mut ros)?;
    let startup = Duration::from_secs_f64(args.startup_timeout_s);

    smol::block_on(async {
        info!(topic = %c.topics.task, "trainer waiting for the task metadata");
        let task: TaskInfo = futures::select! {
            t = next_json(&task_sub, &c.topics.task, "TaskInfo").fuse() => t?,
            _ = crate::ros::sleep(startup).fuse() => bail!("no task metadata on {} within {:.0?}: is the bridge running in this ROS domain?", c.topics.task, startup),
            _ = shutdown.wait().fuse() => return Ok(()),
        };
        let n = task.n_agents;
        let mut policy_pubs = Vec::new();
        let mut status_subs = Vec::new();
        for i in 0..n {
            policy_pubs.push(ros.publisher::<UInt8MultiArray>(&c.policy(i), true)?);
            status_subs.push(ros.subscription::<StringMsg>(&c.status(i), true)?);
        }
        let (mut trainer, resumed) = Trainer::open(task.clone(), cfg, &args.out)?;
        let mut distinct = Distinct::new(args.distinct_threshold);
        let mut episodes_seen = 0usize;
        let mut transitions_seen = 0usize;
        if resumed {
            // The replay data are the bags the run had used, read again.
            let files: Vec<PathBuf> = trainer.bags().iter().map(PathBuf::from).collect();
            let data = read_dataset_with(&files, &ReadOptions::sample_only()).context("re-reading the run's bags to resume")?;
            dataset::check_task(&task, &data)?;
            for e in &data.episodes {
                distinct.offer(&e.states);
                transitions_seen += e.steps();
            }
            episodes_seen = data.episodes.len();
            trainer.add_episodes(dataset::episodes(&data));
            info!(version = trainer.version(), episodes = episodes_seen, "resumed the run in {}", args.out.display());
        }
        info!(task = %task.task, agents = n, dir = %args.out.display(), "trainer up");

        // Wait for the agents (their latched status), the recorder and the bridge.
        let mut statuses: Vec<Option<AgentStatus>> = vec![None; n];
        let deadline = Instant::now() + startup;
        let mut recorder_ready = false;
        while statuses.iter().any(Option::is_none) || !recorder_ready || !bridge.bridge_listening(&ros) {
            if Instant::now() > deadline {
                let missing: Vec<String> = statuses.iter().enumerate().filter(|(_, s)| s.is_none()).map(|(i, _)| format!("agent_{i}")).collect();
                bail!(
                    "not everything of the run came up within {startup:.0?}: missing agents [{}], recorder ready: {recorder_ready}, bridge listening: {}",
                    missing.join(", "),
                    bridge.bridge_listening(&ros)
                );
            }
            if shutdown.requested() {
                return Ok(());
            }
            poll_statuses(&status_subs, &mut statuses, c);
            while let Ok(Some((m, _))) = bag_sub.take() {
                if matches!(payload::parse::<BagEvent>(&c.topics.bag, "BagEvent", &m.data), Ok(BagEvent::Ready { .. })) {
                    recorder_ready = true;
                }
            }
            smol::Timer::after(Duration::from_millis(20)).await;
        }
        info!("bridge, {n} agents and the recorder are up");

        let mut last_weights = Vec::new();
        // round, sample return, greedy return, distinct; a resumed run continues its curve.
        let mut curve = if resumed { previous_rounds(&args.out.join("rounds.csv"), trainer.version())? } else { Vec::new() };
        if resumed {
            // Collect and evaluate with the resumed policies, not with whatever the agents hold.
            let saved = trainer.save()?;
            deploy(&saved, &policy_pubs, c)?;
            wait_agents_have(&status_subs, &mut statuses, c, trainer.version(), &shutdown).await?;
            info!(version = trainer.version(), rounds_done = curve.len(), "every agent runs the resumed policy");
            last_weights = saved.into_iter().map(|(p, _)| p).collect();
        }
        let first_round = curve.last().map_or(1, |r| r[0] as usize + 1);
        let last_round = first_round + args.rounds - 1;

        let steps_per_episode = task.episode_len;
        let updates_per_round = args.updates_per_round.unwrap_or((args.episodes_per_round * steps_per_episode / 2).max(1));
        let mut rounds_log = CsvLog::open(&args.out.join("rounds.csv"), &ROUND_COLUMNS)?;

        // Every command is followed by waiting for the recorder to close its bag, so
        // the next command's messages can only land in the next file.
        let (before, cmd) = bridge.run(args.eval_episodes, ActMode::Greedy, &shutdown, "eval before", None).await?;
        wait_bag_closed(&bag_sub, c, cmd, &shutdown).await?;
        let before = returns(before);
        let before_mean = mean(&before);
        info!(mean = before_mean, episodes = before.len(), "greedy test return before training");
        if curve.is_empty() {
            curve.push([0.0, f64::NAN, before_mean, distinct.count() as f64]);
        }
        let mut after = before.clone();
        for round in first_round..=last_round {
            let t_collect = Instant::now();
            let (collected, command) = bridge.run(args.episodes_per_round, ActMode::Sample, &shutdown, &format!("collect {round}/{last_round}"), None).await?;
            let sampled = mean(&returns(collected));
            let files = wait_bag_closed(&bag_sub, c, command, &shutdown).await?;
            let collect_s = t_collect.elapsed().as_secs_f64();
            let t_read = Instant::now();
            let mut round_steps = 0usize;
            // One file per command, or several when the recorder splits by size or duration.
            for path in &files {
                let data = read_dataset_with(std::slice::from_ref(path), &ReadOptions::sample_only()).with_context(|| format!("reading {}", path.display()))?;
                for w in &data.warnings {
                    warn!("{w}");
                }
                dataset::check_task(&task, &data)?;
                episodes_seen += data.episodes.len();
                for e in &data.episodes {
                    distinct.offer(&e.states);
                    transitions_seen += e.steps();
                    round_steps += e.steps();
                }
                info!(round, file = %path.display(), episodes = data.episodes.len(), aborted = data.skipped_aborted, incomplete = data.skipped_incomplete, "bag read");
                trainer.add_bag(path, dataset::episodes(&data));
            }
            let read_s = t_read.elapsed().as_secs_f64();
            let t_train = Instant::now();
            let pb = bar(updates_per_round as u64, &format!("train {round}/{last_round}"));
            let stats = trainer.train(updates_per_round, |_, loss| {
                pb.inc(1);
                pb.set_message(format!("loss {loss:.4}"));
                !shutdown.requested()
            })?;
            pb.finish_and_clear();
            if shutdown.requested() {
                trainer.save()?;
                warn!(version = trainer.version(), "interrupted: checkpoint saved in {}; start the trainer again to resume", args.out.display());
                return Ok(());
            }
            info!(
                round,
                first = stats.first_loss,
                last = stats.last_loss,
                mean = stats.mean_loss,
                inverse = stats.inverse_loss,
                ups = format!("{:.1}", stats.updates_per_s),
                "round trained"
            );
            let train_s = t_train.elapsed().as_secs_f64();
            let t_deploy = Instant::now();
            let saved = trainer.save()?;
            let version = trainer.version();
            deploy(&saved, &policy_pubs, c)?;
            wait_agents_have(&status_subs, &mut statuses, c, version, &shutdown).await?;
            let deploy_s = t_deploy.elapsed().as_secs_f64();
            info!(round, version, "every agent received the new policy");
            // Every eval_every rounds, and always after the last one (the "after" return).
            let greedy = if round == last_round || (args.eval_every > 0 && round % args.eval_every == 0) {
                let (r, cmd) = bridge.run(args.eval_episodes, ActMode::Greedy, &shutdown, &format!("eval {round}/{last_round}"), None).await?;
                wait_bag_closed(&bag_sub, c, cmd, &shutdown).await?;
                after = returns(r);
                mean(&after)
            } else {
                f64::NAN
            };
            info!(round, sampled, greedy, distinct = distinct.count(), "round returns");
            curve.push([round as f64, sampled, greedy, distinct.count() as f64]);
            rounds_log.row(&[
                round as f64,
                version as f64,
                episodes_seen as f64,
                transitions_seen as f64,
                sampled,
                greedy,
                distinct.count() as f64,
                stats.updates as f64,
                f64::from(stats.first_loss),
                f64::from(stats.last_loss),
                f64::from(stats.mean_loss),
                f64::from(stats.inverse_loss),
                stats.updates_per_s,
                collect_s,
                read_s,
                train_s,
                deploy_s,
                round_steps as f64 / collect_s.max(1e-9),
            ])?;
            last_weights = saved.into_iter().map(|(p, _)| p).collect();
            plot_losses(&trainer)?;
            plot_rounds(&args.out, &curve)?;
        }
        let after_mean = mean(&after);
        plot_rounds(&args.out, &curve)?;
        let summary = serde_json::json!({
            "task": task.task,
            "agents": n,
            "rounds": args.rounds,
            "first_round": first_round,
            "resumed": resumed,
            "episodes_seen": episodes_seen,
            "updates": trainer.version(),
            "transitions_seen": transitions_seen,
            "distinct_trajectories": distinct.count(),
            "distinct_threshold": distinct.threshold(),
            "greedy_return_before": before_mean,
            "greedy_return_after": after_mean,
            "greedy_returns_before": before,
            "greedy_returns_after": after,
            "weights": last_weights.iter().map(|p| p.display().to_string()).collect::<Vec<_>>(),
        });
        macfn_trainer::write_atomic(&args.out.join("summary.json"), serde_json::to_string_pretty(&summary)?.as_bytes())?;
        println!();
        println!("== macfn: {} with {n} agents, {} rounds, {episodes_seen} training episodes, {} updates", task.task, args.rounds, trainer.version());
        println!("   greedy test return before training: {before_mean:.3} (mean of {})", before.len());
        println!("   greedy test return after training:  {after_mean:.3} (mean of {})", after.len());
        println!("   run directory: {}", args.out.display());
        println!("   weights: {}", last_weights.iter().map(|p| p.display().to_string()).collect::<Vec<_>>().join(", "));
        println!("   bags: {}", args.out.join("bags").display());
        println!("   distinctive trajectories among the {episodes_seen} sampled: {} (threshold {})", distinct.count(), distinct.threshold());
        println!("   metrics: {}, {}", args.out.join("rounds.csv").display(), args.out.join("updates.csv").display());
        println!("   plots: {}, {}", args.out.join("loss.png").display(), args.out.join("returns.png").display());
        if !args.keep_bridge {
            bridge.shutdown_bridge()?;
        }
        Ok(())
    })
}

const ROUND_COLUMNS: [&str; 18] = [
    "round",
    "version",
    "episodes_seen",
    "transitions_seen",
    "sample_return_mean",
    "greedy_return_mean",
    "distinct_trajectories",
    "updates",
    "loss_first",
    "loss_last",
    "loss_mean",
    "inverse_loss",
    "updates_per_s",
    // Wall seconds of the round's phases: collecting (bridge, agents, recorder, until
    // the bag is closed), reading the bag, training, writing and deploying the weights.
    "collect_s",
    "read_s",
    "train_s",
    "deploy_s",
    "env_steps_per_s",
];

/// Publishes each agent's weights file on its latched policy topic.
fn deploy(saved: &[(PathBuf, Vec<u8>)], pubs: &[ros2_client::Publisher<UInt8MultiArray>], c: &Contract) -> Result<()> {
    for (i, (_, bytes)) in saved.iter().enumerate() {
        let msg = UInt8MultiArray { data: bytes.clone(), ..Default::default() };
        publish(&pubs[i], &c.policy(i), msg)?;
    }
    Ok(())
}

/// The rounds of a resumed run from its rounds.csv, as (round, sampled return, greedy
/// return, distinct): rows up to the checkpoint's `version` are kept, later ones (trained
/// after the last checkpoint and lost) are cut from the file, as the trainer cuts
/// updates.csv.
fn previous_rounds(path: &std::path::Path, version: u64) -> Result<Vec<[f64; 4]>> {
    let Ok(text) = std::fs::read_to_string(path) else { return Ok(Vec::new()) };
    let mut kept = Vec::new();
    let mut curve = Vec::new();
    for (i, line) in text.lines().enumerate() {
        if i == 0 {
            kept.push(line);
            continue;
        }
        let f: Vec<f64> = line.split(',').map(|x| x.parse().unwrap_or(f64::NAN)).collect();
        if f.len() != ROUND_COLUMNS.len() {
            bail!("{} line {}: {} fields, expected {}; move the file away to start a new curve", path.display(), i + 1, f.len(), ROUND_COLUMNS.len());
        }
        if f[1] <= version as f64 {
            kept.push(line);
            curve.push([f[0], f[4], f[5], f[6]]);
        }
    }
    macfn_trainer::write_atomic(path, format!("{}\n", kept.join("\n")).as_bytes())?;
    Ok(curve)
}

/// `loss.png` from the run's updates.csv.
fn plot_losses(trainer: &Trainer) -> Result<()> {
    let text = std::fs::read_to_string(trainer.dir().join("updates.csv")).unwrap_or_default();
    let mut loss = Vec::new();
    let mut inverse = Vec::new();
    for line in text.lines().skip(1) {
        let f: Vec<f64> = line.split(',').filter_map(|x| x.parse().ok()).collect();
        if f.len() >= 7 {
            loss.push((f[0], f[1]));
            inverse.push((f[0], f[6]));
        }
    }
    let series = [Series { name: "flow-matching loss", points: loss }, Series { name: "inverse-network MSE", points: inverse }];
    line_plot(&trainer.dir().join("loss.png"), "training losses", "update", "loss", &series, true)?;
    Ok(())
}

/// `returns.png`: sampled and greedy return and the distinctive-trajectory count per round.
fn plot_rounds(dir: &std::path::Path, curve: &[[f64; 4]]) -> Result<()> {
    let pick = |k: usize| curve.iter().map(|r| (r[0], r[k])).filter(|p| p.1.is_finite()).collect::<Vec<_>>();
    let series = [Series { name: "flow-sampled return (collected)", points: pick(1) }, Series { name: "greedy test return", points: pick(2) }];
    line_plot(&dir.join("returns.png"), "returns per round", "round", "return", &series, false)?;
    let series = [Series { name: "distinctive trajectories", points: pick(3) }];
    line_plot(&dir.join("distinct.png"), "distinctive trajectories so far", "round", "count", &series, false)?;
    Ok(())
}

fn returns(eps: Vec<EpisodeRecord>) -> Vec<f64> {
    eps.into_iter().map(|e| e.ret).collect()
}

pub(crate) fn mean(v: &[f64]) -> f64 {
    if v.is_empty() {
        f64::NAN
    } else {
        v.iter().sum::<f64>() / v.len() as f64
    }
}

fn poll_statuses(subs: &[ros2_client::Subscription<StringMsg>], statuses: &mut [Option<AgentStatus>], c: &Contract) {
    for (i, sub) in subs.iter().enumerate() {
        while let Ok(Some((m, _))) = sub.take() {
            match payload::parse::<AgentStatus>(&c.status(i), "AgentStatus", &m.data) {
                Ok(s) if s.agent == i => statuses[i] = Some(s),
                Ok(s) => warn!("{} carries the status of agent {}", c.status(i), s.agent),
                Err(e) => warn!("{e}"),
            }
        }
    }
}

async fn wait_agents_have(
    subs: &[ros2_client::Subscription<StringMsg>],
    statuses: &mut [Option<AgentStatus>],
    c: &Contract,
    version: u64,
    shutdown: &Shutdown,
) -> Result<()> {
    let start = Instant::now();
    loop {
        poll_statuses(subs, statuses, c);
        if statuses.iter().all(|s| s.as_ref().is_some_and(|s| s.received_version >= version)) {
            return Ok(());
        }
        if shutdown.requested() {
            bail!("interrupted");
        }
        if start.elapsed() > Duration::from_secs(30) {
            let late: Vec<String> = statuses
                .iter()
                .enumerate()
                .filter(|(_, s)| !s.as_ref().is_some_and(|s| s.received_version >= version))
                .map(|(i, s)| format!("agent_{i} (has {})", s.as_ref().map_or(0, |s| s.received_version)))
                .collect();
            bail!("agents did not confirm policy version {version} within 30 s: {}", late.join(", "));
        }
        smol::Timer::after(Duration::from_millis(10)).await;
    }
}

/// Waits for the recorder's `closed` event of `command`; returns the command's files in
/// order (the split files first, then the one closed at the command's end).
async fn wait_bag_closed(sub: &ros2_client::Subscription<StringMsg>, c: &Contract, command: u64, shutdown: &Shutdown) -> Result<Vec<PathBuf>> {
    loop {
        let ev: BagEvent = futures::select! {
            e = next_json(sub, &c.topics.bag, "BagEvent").fuse() => e?,
            _ = crate::ros::sleep(Duration::from_secs(30)).fuse() => bail!("the recorder did not close the bag of command {command} within 30 s"),
            _ = shutdown.wait().fuse() => bail!("interrupted"),
        };
        if let BagEvent::Closed { path, command: Some(cmd), split_files, .. } = ev {
            if cmd == command {
                return Ok(split_files.into_iter().chain([path]).map(PathBuf::from).collect());
            }
        }
    }
}
