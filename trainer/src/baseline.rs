//! A baseline (IDDPG, MADDPG, COVDN, COMIX, FACMAC; `macfn-baselines`) trained by the round
//! loop: off-policy from a replay of the same recorded bags the flows learn from, one
//! `BaselineLearner` update at a time, its policy files (actor or CEM utility, with the
//! exploration the agents apply while collecting) deployed like the flows' weights.
//!
//! Run directory: `baseline_config.toml` (the config file used, as written, with its
//! citations), `weights/agent_<i>.safetensors`, `untrained/agent_<i>.safetensors` (the networks
//! before any update, built from the first bag, for `macfn eval`), `checkpoint.safetensors` (the learner:
//! networks, targets, Adam moments, RNG; format `macfn-baseline-checkpoint`),
//! `trainer_state.json` ([`BaselineState`]: the bags, the task, the seed) and `updates.csv`
//! ([`BaselineUpdateRow`]). A directory with a checkpoint resumes exactly: the learner from
//! the checkpoint, its replay rebuilt from the same bags in the same order.
//!
//! Input scaling: each dimension of the observations and of the global state is divided by
//! max(1, its largest |value| in the first bag's exploring episodes), fixed from then on (in the
//! checkpoint and in every policy file's `obs_scale`, which the agent node applies). The
//! centralised networks and the QMIX mixer need O(1) inputs (baselines/README.md, "Input
//! scaling": Nav's positions up to 12 made the actors saturate); a rule from the data holds for
//! every task without a per-task table. Dimensions already within [-1, 1] stay as they are.

use std::path::{Path, PathBuf};

use macfn_bags::Dataset;
use macfn_baselines::{checkpoint_method, BaselineConfig, BaselineLearner, Method, TaskSpec};
use macfn_msgs::Task;
use serde::{Deserialize, Serialize};

use crate::{
    dataset,
    error::{Error, Result},
    files::write_atomic,
    learn::RoundLearner,
    metrics::{read_rows, truncate_rows, CsvLog},
    plot::{line_plot, Series},
    trainer::RoundStats,
};

/// The copy of the config file in the run directory.
pub const CONFIG_FILE: &str = "baseline_config.toml";
const CHECKPOINT: &str = "checkpoint.safetensors";
const STATE: &str = "trainer_state.json";
/// A TD loss above this is treated as divergence.
const MAX_LOSS: f32 = 1e8;

/// One baseline update (`updates.csv` of a baseline run).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct BaselineUpdateRow {
    /// Updates so far, this one included (the policies' version).
    pub update: u64,
    /// TD loss of the critic / utilities (+ mixer).
    pub critic_loss: f32,
    /// Actor loss (-Q + regularisers; 0 for COVDN, COMIX).
    pub actor_loss: f32,
    /// Mean Q (or Q_tot) of the replayed actions, and the mean TD target.
    pub q_mean: f32,
    pub target_mean: f32,
    /// Critic gradient norm before clipping.
    pub critic_grad_norm: f32,
    /// Transitions in the replay, and environment steps ever added to it.
    pub replay: usize,
    pub env_steps: u64,
}

/// What a resume needs besides the checkpoint (`trainer_state.json` of a baseline run).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct BaselineState {
    pub method: Method,
    pub seed: u64,
    pub version: u64,
    pub env_steps: u64,
    pub bags: Vec<String>,
    pub task: Task,
}

/// A baseline's learner, the bags behind its replay and its metrics, in one run directory.
pub struct BaselineTrainer {
    task: Task,
    config: BaselineConfig,
    seed: u64,
    /// Built at the first bag with episodes (the input scales come from them); restored from
    /// the checkpoint on a resume.
    learner: Option<BaselineLearner>,
    dir: PathBuf,
    updates_log: CsvLog<BaselineUpdateRow>,
    bags: Vec<String>,
    /// Environment steps in the checkpoint a resumed learner must reach again.
    resume_env_steps: Option<u64>,
    /// Threads of the learner's CEM passes, when set (else the learner's default).
    threads: Option<usize>,
}

fn io(path: &Path) -> impl FnOnce(std::io::Error) -> Error + '_ {
    move |source| Error::Io { path: path.display().to_string(), source }
}

impl BaselineTrainer {
    /// A fresh trainer of `config` (whose file text is `config_text`) writing into `dir`, or the
    /// run in `dir` resumed when it holds a checkpoint: then the checkpoint's config and seed
    /// are used (a different `config` is logged), and a checkpoint of another method, or of
    /// the flows, is refused. Returns whether it resumed.
    pub fn open(task: Task, config: BaselineConfig, config_text: &str, seed: u64, dir: &Path) -> Result<(Self, bool)> {
        config.validate()?;
        std::fs::create_dir_all(dir.join("weights")).map_err(io(dir))?;
        let updates = dir.join("updates.csv");
        if dir.join(CHECKPOINT).exists() {
            let t = Self::resume(task, &config, dir)?;
            return Ok((t, true));
        }
        write_atomic(&dir.join(CONFIG_FILE), config_text.as_bytes())?;
        if updates.exists() {
            std::fs::remove_file(&updates).map_err(io(&updates))?;
        }
        let updates_log = CsvLog::open(&updates)?;
        Ok((Self { task, config, seed, learner: None, dir: dir.to_owned(), updates_log, bags: Vec::new(), resume_env_steps: None, threads: None }, false))
    }

    /// Threads of the CEM methods' TD targets (COVDN, COMIX); the updates do not depend on it.
    pub fn set_threads(&mut self, threads: usize) {
        self.threads = Some(threads);
        if let Some(l) = &mut self.learner {
            l.set_threads(threads);
        }
    }

    fn resume(task: Task, config: &BaselineConfig, dir: &Path) -> Result<Self> {
        let fail = |what: &str, detail: String| Error::Resume { path: dir.join(what).display().to_string(), detail };
        let read = |name: &str| std::fs::read(dir.join(name)).map_err(|e| fail(name, e.to_string()));
        let bytes = read(CHECKPOINT)?;
        match checkpoint_method(&bytes) {
            None => return Err(fail(CHECKPOINT, format!("not a baseline checkpoint (a MACFN flow run?); cannot resume it as {}", config.method.name()))),
            Some(m) if m != config.method.name() => return Err(fail(CHECKPOINT, format!("a {m} run; cannot resume it as {}", config.method.name()))),
            Some(_) => {}
        }
        let learner = BaselineLearner::from_bytes(&bytes).map_err(|e| fail(CHECKPOINT, e.to_string()))?;
        let state: BaselineState = serde_json::from_slice(&read(STATE)?).map_err(|e| fail(STATE, e.to_string()))?;
        if let Some((field, saved, now)) = state.task.difference(&task) {
            return Err(fail(STATE, format!("the run was trained on another task: {field} is {saved} there and {now} now")));
        }
        if state.method != config.method || learner.version() != state.version || learner.checkpoint_env_steps() != Some(state.env_steps) {
            return Err(fail(
                STATE,
                format!(
                    "the state ({} at version {}, {} environment steps) does not fit the checkpoint ({} at version {}, {:?})",
                    state.method.name(),
                    state.version,
                    state.env_steps,
                    learner.config().method.name(),
                    learner.version(),
                    learner.checkpoint_env_steps()
                ),
            ));
        }
        if learner.config() != config {
            tracing::warn!(dir = %dir.display(), "resuming with the checkpoint's {} config; the one given now differs and is not used", config.method.name());
        }
        let path = dir.join("updates.csv");
        truncate_rows(&path, |r: &BaselineUpdateRow| r.update <= state.version)?;
        let updates_log = CsvLog::open(&path)?;
        Ok(Self {
            task,
            config: learner.config().clone(),
            seed: state.seed,
            learner: Some(learner),
            dir: dir.to_owned(),
            updates_log,
            bags: state.bags,
            resume_env_steps: Some(state.env_steps),
            threads: None,
        })
    }

    /// The method.
    pub fn baseline(&self) -> Method {
        self.config.method
    }

    /// The learner (None before the first bag with episodes).
    pub fn learner(&self) -> Option<&BaselineLearner> {
        self.learner.as_ref()
    }

    /// The learner's task with the input scales of `data` (the module doc).
    fn spec(&self, data: &Dataset) -> TaskSpec {
        let divisor = |m: f64| m.max(1.0) as f32;
        let mut state_max = vec![0.0f64; self.task.state_dim];
        let mut obs_max: Vec<Vec<f64>> = self.task.obs_dims.iter().map(|&d| vec![0.0; d]).collect();
        for e in &data.episodes {
            for s in &e.states {
                for (m, x) in state_max.iter_mut().zip(s) {
                    *m = m.max(x.abs());
                }
            }
            for (per_agent, maxes) in e.obs.iter().zip(obs_max.iter_mut()) {
                for o in per_agent {
                    for (m, x) in maxes.iter_mut().zip(o) {
                        *m = m.max(x.abs());
                    }
                }
            }
        }
        TaskSpec {
            task: self.task.task.clone(),
            agents: dataset::agent_specs(&self.task),
            state_dim: self.task.state_dim,
            state_scale: state_max.into_iter().map(divisor).collect(),
            obs_scale: obs_max.into_iter().map(|v| v.into_iter().map(divisor).collect()).collect(),
        }
    }

    fn learner_mut(&mut self) -> Result<&mut BaselineLearner> {
        self.learner.as_mut().ok_or_else(|| Error::NoEpisodes("no exploring episode reached the baseline's replay yet".into()))
    }
}

impl RoundLearner for BaselineTrainer {
    fn method(&self) -> &'static str {
        self.config.method.name()
    }
    fn task(&self) -> &Task {
        &self.task
    }
    fn dir(&self) -> &Path {
        &self.dir
    }
    fn version(&self) -> u64 {
        self.learner.as_ref().map_or(0, BaselineLearner::version)
    }
    fn bags(&self) -> &[String] {
        &self.bags
    }

    fn add_bag(&mut self, path: &Path, data: &Dataset, known: bool) -> Result<()> {
        if self.learner.is_none() {
            if data.episodes.is_empty() {
                return Ok(());
            }
            let spec = self.spec(data);
            tracing::info!(method = self.config.method.name(), state_scale = ?spec.state_scale, obs_scale = ?spec.obs_scale, "baseline input scales, from the first bag");
            let mut learner = BaselineLearner::new(spec, self.config.clone(), self.seed)?;
            if let Some(t) = self.threads {
                learner.set_threads(t);
            }
            if !known {
                // The networks before any update, as the flows keep theirs (`macfn eval --weights <run>/untrained`).
                crate::files::write_policy_files(&self.dir, crate::trainer::UNTRAINED, learner.policies()?.iter().map(|p| p.to_bytes()))?;
            }
            self.learner = Some(learner);
        }
        let learner = self.learner_mut()?;
        for (e, ep) in data.episodes.iter().zip(dataset::episodes(data)) {
            let states: Vec<Vec<f32>> = e.states.iter().map(|s| s.iter().map(|&x| x as f32).collect()).collect();
            learner.add_episode(&ep, &states).map_err(|source| Error::Episode { bag: path.display().to_string(), episode: e.episode, source })?;
        }
        if !known {
            self.bags.push(path.display().to_string());
        }
        Ok(())
    }

    fn check_resumed(&self) -> Result<()> {
        let (Some(want), Some(l)) = (self.resume_env_steps, &self.learner) else { return Ok(()) };
        if l.env_steps() != want {
            return Err(Error::Resume {
                path: self.dir.join(STATE).display().to_string(),
                detail: format!("its bags give {} environment steps, the checkpoint had {want}: a bag file changed or is missing", l.env_steps()),
            });
        }
        Ok(())
    }

    fn default_updates(&self, episodes_per_round: usize) -> usize {
        (episodes_per_round * self.config.updates_per_episode).max(1)
    }
    fn set_threads(&mut self, threads: usize) {
        BaselineTrainer::set_threads(self, threads)
    }

    fn train(&mut self, updates: usize, progress: &mut dyn FnMut(usize, f32) -> bool) -> Result<RoundStats> {
        let start = std::time::Instant::now();
        let learner = self.learner.as_mut().ok_or_else(|| Error::NoEpisodes("the baseline's replay is empty".into()))?;
        if learner.replay_len() == 0 {
            return Err(Error::NoEpisodes("the baseline's replay is empty".into()));
        }
        let mut stats = RoundStats { episodes: learner.replay_len() / self.task.episode_len.max(1), ..Default::default() };
        let mut sum = 0.0f64;
        for u in 0..updates {
            let s = learner.train(1)?;
            let version = learner.version();
            if !s.critic_loss.is_finite() || !s.actor_loss.is_finite() || s.critic_loss > MAX_LOSS {
                return Err(Error::Diverged { update: version, what: format!("TD loss {} / actor loss {}", s.critic_loss, s.actor_loss) });
            }
            if u == 0 {
                stats.first_loss = s.critic_loss;
            }
            stats.last_loss = s.critic_loss;
            stats.inverse_loss = s.actor_loss;
            sum += f64::from(s.critic_loss);
            self.updates_log.row(&BaselineUpdateRow {
                update: version,
                critic_loss: s.critic_loss,
                actor_loss: s.actor_loss,
                q_mean: s.q_mean,
                target_mean: s.target_mean,
                critic_grad_norm: s.critic_grad_norm,
                replay: learner.replay_len(),
                env_steps: learner.env_steps(),
            })?;
            stats.updates = u + 1;
            if !progress(u, s.critic_loss) {
                break;
            }
        }
        stats.mean_loss = if stats.updates > 0 { (sum / stats.updates as f64) as f32 } else { 0.0 };
        stats.updates_per_s = stats.updates as f64 / start.elapsed().as_secs_f64().max(1e-9);
        Ok(stats)
    }

    fn save_policies(&mut self) -> Result<Vec<(PathBuf, Vec<u8>)>> {
        let dir = self.dir.clone();
        crate::files::write_policy_files(&dir, "weights", self.learner_mut()?.policies()?.iter().map(|p| p.to_bytes()))
    }

    fn save_checkpoint(&mut self) -> Result<()> {
        let dir = self.dir.clone();
        let (method, seed, bags, task) = (self.config.method, self.seed, self.bags.clone(), self.task.clone());
        let learner = self.learner_mut()?;
        write_atomic(&dir.join(CHECKPOINT), &learner.to_bytes())?;
        let state = BaselineState { method, seed, version: learner.version(), env_steps: learner.env_steps(), bags, task };
        let text = serde_json::to_string_pretty(&state).map_err(|e| Error::Serialise { what: "the baseline state", detail: e.to_string() })?;
        write_atomic(&dir.join(STATE), text.as_bytes())
    }

    fn plot_losses(&self) -> Result<()> {
        let rows: Vec<BaselineUpdateRow> = read_rows(&self.dir.join("updates.csv"))?;
        let td = rows.iter().map(|r| (r.update as f64, f64::from(r.critic_loss))).collect();
        let series = [Series { name: "TD loss (critic / utilities + mixer)", points: td }];
        line_plot(&self.dir.join("loss.png"), &format!("{} training loss", self.config.method.name()), "update", "loss", &series, true)
    }
}
