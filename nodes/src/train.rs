//! `macfn train`: the centralised trainer.
//!
//! - Loop mode (default): a ROS 2 node beside the bridge, the agents and the
//!   recorder, running Algorithm 1 over the deployed topology. The round loop itself
//!   is `macfn_trainer::rounds` (no ROS inside); this file is its two adapters:
//!   [`RosCollect`] asks the bridge for episodes (`/macfn/command`) and waits for the
//!   recorder to close their bags (`/macfn/bag`); [`RosDeploy`] publishes each agent's
//!   network on its own latched `/agent_<i>/policy` topic and waits until every agent
//!   reports it has it (`/agent_<i>/status`).
//! - Offline mode (`--bags`): the same round loop over recorded bags (one round of `--updates`
//!   updates on every file given, `macfn_trainer::BagFiles`), writing the weights.
//!
//! `--method` picks what the loop trains: `macfn` (the flows, `--config` their settings) or a
//! baseline (`iddpg`, `maddpg`, `covdn`, `comix`, `facmac`; `--baseline-config` its settings,
//! default the cited reference file `baselines/configs/<method>.toml`), both behind the
//! trainer's `RoundLearner`, so the ROS side below is the same for every method.

use std::{
    path::PathBuf,
    time::{Duration, Instant},
};

use anyhow::{bail, Context as _, Result};
use futures::FutureExt;
use indicatif::ProgressBar;
use macfn_bags::{read_dataset_with, ReadOptions};
use macfn_baselines::Family;
use macfn_msgs::{
    contract::{Contract, Topic},
    payload::{self, ActMode, AgentStatus, BagEvent},
    StringMsg, Task, UInt8MultiArray,
};
use macfn_trainer::{
    methods::{self, Learner, MethodInfo, Settings},
    rounds::{self, Collect, Collected, Deploy, External, LoopConfig, Outcome, Progress},
    BagFiles, RoundLearner,
};
use ros2_client::{Publisher, Subscription};
use tracing::{info, warn};

use crate::{
    bridge_client::{bar, BridgeClient},
    eval::DistinctArgs,
    ros::{next_valid, publish, RosNode, RosSetup, Shutdown},
};

/// Options of `macfn train`.
#[derive(Debug, Clone, clap::Args)]
pub struct TrainArgs {
    /// Run directory: weights/, checkpoint, metrics CSVs, summary.json.
    #[arg(long)]
    pub out: PathBuf,
    /// Training hyperparameters of the flows (TOML, fields of `TrainConfig`); defaults otherwise.
    /// Not used by a baseline (see --baseline-config).
    #[arg(long)]
    pub config: Option<PathBuf>,
    /// What the loop trains: macfn (the flows), or a baseline: iddpg, maddpg, covdn, comix, facmac.
    #[arg(long, default_value = "macfn", value_parser = methods::parse)]
    pub method: &'static MethodInfo,
    /// A baseline's settings (TOML, fields of `macfn_baselines::BaselineConfig`, its `method` the
    /// one of --method); default: the reference file baselines/configs/<method>.toml, built in.
    /// Copied into the run directory as baseline_config.toml.
    #[arg(long)]
    pub baseline_config: Option<PathBuf>,
    /// Without --baseline-config, which built-in reference files a baseline takes: mpe
    /// (baselines/configs/<method>.toml, from the reference's *_pp.yaml; the particle tasks and
    /// point robots) or mamujoco (baselines/configs/mamujoco/<method>.toml, from its
    /// *_mamujoco.yaml). The MaMuJoCo launch files pass mamujoco.
    #[arg(long, default_value = "mpe", value_parser = |s: &str| s.parse::<Family>().map_err(|e| e.to_string()))]
    pub baseline_family: Family,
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
    /// Loop mode: episodes of the first round of a fresh run (uniform actions, before any
    /// training; default: --episodes-per-round). A broad first dataset helps on tasks with
    /// random layouts (food collection: 4096, BENCHMARKS.md).
    #[arg(long)]
    pub first_round_episodes: Option<usize>,
    /// Loop mode: updates per round (default: one per two environment steps collected, as in the paper).
    #[arg(long)]
    pub updates_per_round: Option<usize>,
    /// Loop mode: greedy evaluation episodes before and after training.
    #[arg(long, default_value_t = 8)]
    pub eval_episodes: usize,
    /// Loop mode: seconds to wait for the bridge, agents and recorder to appear.
    #[arg(long, default_value_t = 60.0)]
    pub startup_timeout_s: f64,
    /// Loop mode: greedy evaluation after every this many rounds (0: only before and after).
    #[arg(long, default_value_t = 1)]
    pub eval_every: usize,
    /// Threads of the training updates: the flows' loss, and the CEM over Q_i in COVDN's and
    /// COMIX's TD targets (default: every core; the results do not depend on it).
    #[arg(long, env = "MACFN_THREADS")]
    pub threads: Option<usize>,
    /// The distinctive-trajectory count's rule.
    #[command(flatten)]
    pub distinct: DistinctArgs,
}

/// The settings of `--method`: the flows' (`--config`, else the defaults) or a baseline's
/// (`--baseline-config`, else the built-in reference file of `--baseline-family`).
fn settings(args: &TrainArgs) -> Result<Settings> {
    let file = match args.method.learner {
        Learner::Flows => args.config.as_ref(),
        Learner::Baseline(_) => {
            if args.config.is_some() {
                info!(method = args.method.name, "--config holds the flows' settings; a baseline uses its own (--baseline-config)");
            }
            args.baseline_config.as_ref()
        }
    };
    let mut settings = match file {
        Some(p) => {
            let text = std::fs::read_to_string(p).with_context(|| format!("cannot read the settings file {}", p.display()))?;
            methods::settings_from_toml(args.method, &text, &p.display().to_string())?
        }
        None => args.method.defaults(args.baseline_family),
    };
    if let (Settings::Macfn(cfg), Some(s)) = (&mut settings, args.seed) {
        cfg.seed = s;
    }
    Ok(settings)
}

fn positive_seconds(s: &str) -> std::result::Result<f64, String> {
    match s.parse::<f64>() {
        Ok(v) if v.is_finite() && v > 0.0 => Ok(v),
        _ => Err(format!("{s:?} is not a positive number of seconds")),
    }
}

/// The trainer's default ROS node name (`-r __node:=` renames it).
pub const NODE_NAME: &str = "macfn_trainer";

pub fn run(args: TrainArgs, c: &Contract, setup: &RosSetup) -> Result<()> {
    let settings = settings(&args)?;
    std::fs::create_dir_all(&args.out).with_context(|| format!("cannot create {}", args.out.display()))?;
    if args.bags.is_empty() {
        run_loop(args, settings, c, setup)
    } else {
        run_offline(args, settings, c)
    }
}

/// The learner of `settings` for `task` on the run directory (resumed when it holds a checkpoint).
fn open_learner(args: &TrainArgs, settings: &Settings, task: &Task) -> Result<(Box<dyn RoundLearner>, bool)> {
    let seed = match settings {
        Settings::Macfn(cfg) => cfg.seed,
        Settings::Baseline { .. } => args.seed.unwrap_or(0),
    };
    let (mut learner, resumed) = settings.open(task.clone(), seed, &args.out)?;
    if let Some(threads) = args.threads {
        learner.set_threads(threads);
    }
    if let Some(o) = macfn_sims::parent_oracle(task) {
        learner.set_parent_oracle(o);
    }
    Ok((learner, resumed))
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

/// The round loop of one round over the bags given: `--updates` updates (or fewer, at
/// `--max-duration` or Ctrl-C; the round is kept either way), weights and checkpoint written;
/// the same command again resumes and trains `--updates` more.
fn run_offline(args: TrainArgs, settings: Settings, c: &Contract) -> Result<()> {
    let files = expand(&args.bags)?;
    let read = ReadOptions { contract: c.clone(), ..ReadOptions::sample_only() };
    let first = read_dataset_with(&files[..1], &read).with_context(|| format!("reading {}", files[0].display()))?;
    let (mut trainer, resumed) = open_learner(&args, &settings, &first.task)?;
    if resumed {
        info!(dir = %args.out.display(), version = trainer.version(), "resuming the run in this directory (its saved config is used)");
    }
    // A resumed run reads its own bags again; the world yields the others.
    let known: std::collections::HashSet<&String> = trainer.bags().iter().collect();
    let new: Vec<PathBuf> = files.iter().filter(|f| !known.contains(&f.display().to_string())).cloned().collect();
    info!(files = files.len(), new = new.len(), updates = args.updates, "training on the bags");
    let mut world = BagFiles::new(new);
    let config = LoopConfig {
        rounds: 1,
        episodes_per_round: 0,
        first_round_episodes: None,
        updates_per_round: Some(args.updates),
        eval_episodes: 0,
        eval_every: 0,
        distinct_threshold: args.distinct.threshold,
        valid_return: args.distinct.valid_return,
        contract: c.clone(),
    };
    let shutdown = Shutdown::install()?;
    // (A budget too large for an Instant is no budget, not a panic.)
    let deadline = args.max_duration.and_then(|s| Instant::now().checked_add(Duration::try_from_secs_f64(s).ok()?));
    let mut progress = Bar { pb: None, shutdown: shutdown.clone(), deadline, keep_on_stop: true };
    let outcome = rounds::run_rounds(trainer.as_mut(), resumed, &config, &mut world, &mut progress)?;
    let Outcome::Finished(s) = outcome else { return Ok(()) };
    let updates = s.updates;
    if shutdown.requested() || deadline.is_some_and(|d| Instant::now() >= d) {
        info!(version = updates, max_duration_s = args.max_duration, "stopped early; run the same command again to continue");
    }
    info!(version = updates, episodes = s.episodes_seen, "trained");
    for p in &s.weights {
        println!("weights: {}", p.display());
    }
    Ok(())
}

fn run_loop(args: TrainArgs, settings: Settings, c: &Contract, setup: &RosSetup) -> Result<()> {
    let shutdown = Shutdown::install()?;
    let mut ros = RosNode::create(setup, c, vec![])?;
    let task_sub = ros.subscription::<StringMsg>(Topic::Task)?;
    let bag_sub = ros.subscription::<StringMsg>(Topic::Bag)?;
    let bridge = BridgeClient::new(&mut ros)?;
    let startup = Duration::from_secs_f64(args.startup_timeout_s);

    info!(topic = %c.topics.task, "trainer waiting for the task metadata");
    let task = crate::ros::block_on(async {
        futures::select! {
            t = next_valid(&task_sub, &c.topics.task, |m: &StringMsg| Task::parse(&c.topics.task, &m.data)).fuse() => Ok(Some(t?.0)),
            _ = crate::ros::sleep(startup).fuse() => bail!("no task metadata on {} within {:.0?}: is the bridge running in this ROS domain?", c.topics.task, startup),
            _ = shutdown.wait().fuse() => Ok(None),
        }
    })??;
    let Some(task) = task else { return Ok(()) };
    // With the task's diversity rule (the distinctive-trajectory count's thresholds).
    let n = task.n_agents;
    let mut deploy = RosDeploy { pubs: Vec::new(), subs: Vec::new(), statuses: vec![None; n], c: c.clone(), shutdown: shutdown.clone() };
    for i in 0..n {
        deploy.pubs.push(ros.publisher::<UInt8MultiArray>(Topic::Policy(i))?);
        deploy.subs.push(ros.subscription::<StringMsg>(Topic::Status(i))?);
    }
    let (mut trainer, resumed) = open_learner(&args, &settings, &task)?;
    info!(method = trainer.method(), task = %task.task, agents = n, dir = %args.out.display(), resumed, "trainer up");

    // Wait for the agents (their latched status), the recorder and the bridge.
    let deadline = Instant::now() + startup;
    let mut recorder_ready = false;
    while deploy.statuses.iter().any(Option::is_none) || !recorder_ready || !bridge.bridge_listening(&ros) {
        if Instant::now() > deadline {
            let missing: Vec<String> = deploy.statuses.iter().enumerate().filter(|(_, s)| s.is_none()).map(|(i, _)| format!("agent_{i}")).collect();
            bail!(
                "not everything of the run came up within {startup:.0?}: missing agents [{}], recorder ready: {recorder_ready}, bridge listening: {}",
                missing.join(", "),
                bridge.bridge_listening(&ros)
            );
        }
        if shutdown.requested() {
            return Ok(());
        }
        deploy.poll();
        while let Ok(Some((m, _))) = bag_sub.take() {
            if matches!(payload::parse::<BagEvent>(&c.topics.bag, "BagEvent", &m.data), Ok(BagEvent::Ready { .. })) {
                recorder_ready = true;
            }
        }
        std::thread::sleep(Duration::from_millis(20));
    }
    info!("bridge, {n} agents and the recorder are up");

    let config = LoopConfig {
        rounds: args.rounds,
        episodes_per_round: args.episodes_per_round,
        first_round_episodes: args.first_round_episodes,
        updates_per_round: args.updates_per_round,
        eval_episodes: args.eval_episodes,
        eval_every: args.eval_every,
        distinct_threshold: args.distinct.threshold,
        valid_return: args.distinct.valid_return,
        contract: c.clone(),
    };
    let collect = RosCollect { bridge, bag_sub, c: c.clone(), shutdown: shutdown.clone() };
    let mut progress = Bar { pb: None, shutdown: shutdown.clone(), deadline: None, keep_on_stop: false };
    let mut world = rounds::Parts { collect, deploy };
    let outcome = rounds::run_rounds(trainer.as_mut(), resumed, &config, &mut world, &mut progress)?;
    let Outcome::Finished(s) = outcome else { return Ok(()) };
    let weights = s.weights.iter().map(|p| p.display().to_string()).collect::<Vec<_>>().join(", ");
    println!();
    println!(
        "== macfn: {} on {} with {n} agents, {} rounds, {} training episodes ({} environment steps), {} updates",
        s.method, s.task, s.rounds, s.episodes_seen, s.env_steps, s.updates
    );
    println!("   greedy test return before training: {:.3} (mean of {})", s.greedy_return_before, s.greedy_returns_before.len());
    println!("   greedy test return after training:  {:.3} (mean of {})", s.greedy_return_after, s.greedy_returns_after.len());
    println!("   run directory: {}", args.out.display());
    println!("   weights: {weights}");
    println!("   bags: {}", args.out.join("bags").display());
    let valid = s.valid_return.map_or("every complete episode".to_string(), |r| format!("return >= {r}"));
    println!(
        "   distinctive trajectories among the {} sampled: {} of {} valid ({valid}; distance threshold {})",
        s.episodes_seen, s.distinct_trajectories, s.valid_trajectories, s.distinct_threshold
    );
    println!("   metrics: {}, {}", args.out.join("rounds.csv").display(), args.out.join("updates.csv").display());
    println!("   plots: {}, {}", args.out.join("loss.png").display(), args.out.join("returns.png").display());
    world.collect.bridge.shutdown_bridge()?;
    Ok(())
}

/// Episodes from the bridge, in bags closed by the recorder.
struct RosCollect {
    bridge: BridgeClient,
    bag_sub: Subscription<StringMsg>,
    c: Contract,
    shutdown: Shutdown,
}

impl Collect for RosCollect {
    fn collect(&mut self, episodes: usize, mode: ActMode, label: &str) -> std::result::Result<Collected, External> {
        crate::ros::block_on(async {
            let (records, command) = self.bridge.run(episodes, mode, &self.shutdown, label, None).await?;
            // Every command is followed by waiting for the recorder to close its bag, so
            // the next command's messages can only land in the next file.
            let files = wait_bag_closed(&self.bag_sub, &self.c, command, &self.shutdown).await?;
            Ok(Collected { returns: records.into_iter().map(|e| e.ret).collect(), files })
        })
        .and_then(|r: Result<Collected>| r)
        .map_err(|e| e.into())
    }
}

/// Policies on the agents' latched topics, confirmed by their statuses.
struct RosDeploy {
    pubs: Vec<Publisher<UInt8MultiArray>>,
    subs: Vec<Subscription<StringMsg>>,
    statuses: Vec<Option<AgentStatus>>,
    c: Contract,
    shutdown: Shutdown,
}

impl RosDeploy {
    /// Takes the newest status of every agent.
    fn poll(&mut self) {
        for (i, sub) in self.subs.iter().enumerate() {
            while let Ok(Some((m, _))) = sub.take() {
                match payload::parse::<AgentStatus>(&self.c.status(i), "AgentStatus", &m.data) {
                    Ok(s) if s.agent == i => self.statuses[i] = Some(s),
                    Ok(s) => warn!("{} carries the status of agent {}", self.c.status(i), s.agent),
                    Err(e) => warn!("{e}"),
                }
            }
        }
    }

    fn deploy_and_wait(&mut self, version: u64, weights: &[(PathBuf, Vec<u8>)]) -> Result<()> {
        for (i, (_, bytes)) in weights.iter().enumerate() {
            let msg = UInt8MultiArray { data: bytes.clone(), ..Default::default() };
            publish(&self.pubs[i], &self.c.policy(i), msg)?;
        }
        let start = Instant::now();
        loop {
            self.poll();
            if self.statuses.iter().all(|s| s.as_ref().is_some_and(|s| s.received_version >= version)) {
                return Ok(());
            }
            if self.shutdown.requested() {
                bail!("interrupted");
            }
            if start.elapsed() > Duration::from_secs(30) {
                let late: Vec<String> = self
                    .statuses
                    .iter()
                    .enumerate()
                    .filter(|(_, s)| s.as_ref().is_none_or(|s| s.received_version < version))
                    .map(|(i, s)| format!("agent_{i} (has {})", s.as_ref().map_or(0, |s| s.received_version)))
                    .collect();
                bail!("agents did not confirm policy version {version} within 30 s: {}", late.join(", "));
            }
            std::thread::sleep(Duration::from_millis(10));
        }
    }
}

impl Deploy for RosDeploy {
    fn deploy(&mut self, version: u64, weights: &[(PathBuf, Vec<u8>)]) -> std::result::Result<(), External> {
        self.deploy_and_wait(version, weights).map_err(|e| e.into())
    }
}

/// A progress bar per training phase; Ctrl-C interrupts (the loop drops the round; offline,
/// `keep_on_stop`, the round ends there and is kept), a deadline ends the round's training.
struct Bar {
    pb: Option<ProgressBar>,
    shutdown: Shutdown,
    deadline: Option<Instant>,
    keep_on_stop: bool,
}

impl Progress for Bar {
    fn start(&mut self, label: &str, len: u64) {
        self.pb = Some(bar(len, label));
    }
    fn update(&mut self, loss: f32) {
        if let Some(pb) = &self.pb {
            pb.inc(1);
            pb.set_message(format!("loss {loss:.4}"));
        }
    }
    fn finish(&mut self) {
        if let Some(pb) = self.pb.take() {
            pb.finish_and_clear();
        }
    }
    fn interrupted(&self) -> bool {
        !self.keep_on_stop && self.shutdown.requested()
    }
    fn out_of_time(&self) -> bool {
        (self.keep_on_stop && self.shutdown.requested()) || self.deadline.is_some_and(|d| Instant::now() >= d)
    }
}

/// Waits for the recorder's `closed` event of `command`; returns the command's files in
/// order (the split files first, then the one closed at the command's end).
async fn wait_bag_closed(sub: &Subscription<StringMsg>, c: &Contract, command: u64, shutdown: &Shutdown) -> Result<Vec<PathBuf>> {
    loop {
        let ev: BagEvent = futures::select! {
            e = next_valid(sub, &c.topics.bag, |m: &StringMsg| payload::parse::<BagEvent>(&c.topics.bag, "BagEvent", &m.data)).fuse() => e?.0,
            _ = crate::ros::sleep(Duration::from_secs(30)).fuse() => bail!("the recorder did not close the bag of command {command} within 30 s"),
            _ = shutdown.wait().fuse() => bail!("interrupted"),
        };
        if let BagEvent::Closed { path, command: Some(cmd), split_files, .. } = ev {
            if cmd == command {
                let files: Vec<PathBuf> = split_files.into_iter().chain([path]).map(PathBuf::from).collect();
                // A closed event naming files this trainer cannot read (another host's recorder,
                // a forged event) is not the command's bag: logged, ignored, waited past.
                if let Some(missing) = files.iter().find(|f| !f.is_file()) {
                    warn!(command, file = %missing.display(), "a closed event names a bag file that does not exist here; ignored");
                    continue;
                }
                return Ok(files);
            }
        }
    }
}
