//! The update loop of Algorithm 1 (centralised part): minibatches of episodes,
//! one step of every inverse network G_i, then one step of all flows F_i on the
//! MACFN flow-matching loss; the resulting per-agent policies and checkpoints.

use std::path::{Path, PathBuf};

use macfn_flow::{batch::EpisodeData, learner::Learner, loss::KHatRule, LearnerConfig, LossConfig, Policy};
use macfn_msgs::payload::TaskInfo;
use rand::{seq::index::sample, SeedableRng};
use rand_chacha::ChaCha8Rng;

use crate::{config::TrainConfig, dataset, metrics::CsvLog, write_atomic, Error, Result};

/// Summary of one round of updates.
#[derive(Debug, Clone, Default, serde::Serialize)]
pub struct RoundStats {
    pub updates: usize,
    pub first_loss: f32,
    pub last_loss: f32,
    /// Mean flow-matching loss over the round.
    pub mean_loss: f32,
    pub inverse_loss: f32,
    pub episodes: usize,
    pub updates_per_s: f64,
}

/// Learner, replay data and metrics of one run directory.
pub struct Trainer {
    pub task: TaskInfo,
    pub config: TrainConfig,
    learner: Learner,
    replay: Vec<EpisodeData>,
    rng: ChaCha8Rng,
    dir: PathBuf,
    updates_log: CsvLog,
    pretrained: bool,
    total_updates: u64,
}

const UPDATE_COLUMNS: [&str; 8] =
    ["update", "loss", "terminal", "non_terminal", "mean_log_inflow", "mean_log_outflow", "inverse_loss", "episodes"];

impl Trainer {
    /// A fresh trainer writing into `dir` (created).
    pub fn new(task: TaskInfo, config: TrainConfig, dir: &Path) -> Result<Self> {
        let agents = dataset::agent_specs(&task)?;
        let mut lc = LearnerConfig::new(&task.task, agents, config.seed);
        lc.hidden = config.hidden.clone();
        lc.inverse_hidden = config.inverse_hidden.clone();
        lc.flow_adam.lr = config.lr;
        lc.inverse_adam.lr = config.inverse_lr;
        lc.loss = LossConfig { k_hat: config.k_hat, k_hat_rule: KHatRule::Fixed, include_observed: config.include_observed, eps: config.eps };
        let learner = Learner::new(lc)?;
        std::fs::create_dir_all(dir.join("weights")).map_err(|source| Error::Io { path: dir.display().to_string(), source })?;
        let cfg_text = serde_json::to_string_pretty(&config).unwrap_or_default();
        write_atomic(&dir.join("train_config.json"), cfg_text.as_bytes())?;
        let updates_log = CsvLog::open(&dir.join("updates.csv"), &UPDATE_COLUMNS)?;
        Ok(Self {
            rng: ChaCha8Rng::seed_from_u64(config.seed ^ 0x5eed),
            task,
            config,
            learner,
            replay: Vec::new(),
            dir: dir.to_owned(),
            updates_log,
            pretrained: false,
            total_updates: 0,
        })
    }

    /// Adds episodes to the replay data (keeping the newest `replay_episodes`).
    pub fn add_episodes(&mut self, eps: Vec<EpisodeData>) {
        self.replay.extend(eps);
        let keep = self.config.replay_episodes;
        if keep > 0 && self.replay.len() > keep {
            let drop = self.replay.len() - keep;
            self.replay.drain(..drop);
        }
    }

    pub fn replay_len(&self) -> usize {
        self.replay.len()
    }

    /// Version of the current flows (number of flow updates).
    pub fn version(&self) -> u64 {
        self.learner.version()
    }

    /// Runs `updates` updates; `progress(i)` is called after each.
    pub fn train(&mut self, updates: usize, mut progress: impl FnMut(usize, f32)) -> Result<RoundStats> {
        if self.replay.is_empty() {
            return Err(Error::NoEpisodes("the replay data is empty".into()));
        }
        let start = std::time::Instant::now();
        let mut stats = RoundStats { episodes: self.replay.len(), ..Default::default() };
        if !self.pretrained {
            for _ in 0..self.config.inverse_pretrain_updates {
                let batch = self.minibatch();
                stats.inverse_loss = self.learner.train_inverse(&batch)?;
            }
            self.pretrained = true;
        }
        let mut sum = 0.0f64;
        for u in 0..updates {
            let batch = self.minibatch();
            let inv = self.learner.train_inverse(&batch)?;
            let s = self.learner.train_flows(&batch)?;
            self.total_updates += 1;
            if !s.loss.is_finite() || !inv.is_finite() {
                return Err(Error::Diverged { update: self.total_updates, what: format!("flow loss {} / inverse loss {inv}", s.loss) });
            }
            if u == 0 {
                stats.first_loss = s.loss;
            }
            stats.last_loss = s.loss;
            stats.inverse_loss = inv;
            sum += f64::from(s.loss);
            self.updates_log.row(&[
                self.total_updates as f64,
                f64::from(s.loss),
                f64::from(s.terminal),
                f64::from(s.non_terminal),
                f64::from(s.mean_log_inflow),
                f64::from(s.mean_log_outflow),
                f64::from(inv),
                self.replay.len() as f64,
            ])?;
            progress(u, s.loss);
        }
        stats.updates = updates;
        stats.mean_loss = if updates > 0 { (sum / updates as f64) as f32 } else { 0.0 };
        stats.updates_per_s = updates as f64 / start.elapsed().as_secs_f64().max(1e-9);
        Ok(stats)
    }

    fn minibatch(&mut self) -> Vec<EpisodeData> {
        let n = self.replay.len();
        let b = self.config.batch_episodes.min(n).max(1);
        sample(&mut self.rng, n, b).into_iter().map(|i| self.replay[i].clone()).collect()
    }

    /// The deployable policies, one per agent.
    pub fn policies(&self) -> Result<Vec<Policy>> {
        (0..self.task.n_agents).map(|i| self.learner.policy(i).map_err(Error::from)).collect()
    }

    /// Writes every agent's weights (`weights/agent_<i>.safetensors`) and the
    /// checkpoint, each atomically; returns the weights' paths and bytes.
    pub fn save(&self) -> Result<Vec<(PathBuf, Vec<u8>)>> {
        let mut out = Vec::new();
        for (i, p) in self.policies()?.iter().enumerate() {
            let path = self.dir.join("weights").join(format!("agent_{i}.safetensors"));
            let bytes = p.to_bytes();
            write_atomic(&path, &bytes)?;
            out.push((path, bytes));
        }
        write_atomic(&self.dir.join("checkpoint.safetensors"), &self.learner.to_bytes())?;
        Ok(out)
    }

    pub fn dir(&self) -> &Path {
        &self.dir
    }
}

