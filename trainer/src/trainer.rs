//! The update loop of Algorithm 1 (centralised part): minibatches of episodes,
//! one step of every inverse network G_i, then one step of all flows F_i on the
//! MACFN flow-matching loss; the resulting per-agent policies and checkpoints.

use std::path::{Path, PathBuf};

use macfn_flow::{batch::EpisodeData, learner::Learner, loss::KHatRule, LearnerConfig, LossConfig, Policy};
use macfn_msgs::Task;
use rand::{seq::index::sample, SeedableRng};
use rand_chacha::ChaCha8Rng;

use crate::{
    config::TrainConfig,
    dataset,
    error::{Error, Result},
    files::write_atomic,
    metrics::{read_rows, truncate_rows, CsvLog, UpdateRow},
    plot::{line_plot, Series},
};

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
    pub task: Task,
    pub config: TrainConfig,
    learner: Learner,
    replay: Vec<EpisodeData>,
    rng: ChaCha8Rng,
    dir: PathBuf,
    updates_log: CsvLog<UpdateRow>,
    pretrained: bool,
    total_updates: u64,
    /// Bag files whose episodes are in the replay data, in order (for resuming).
    bags: Vec<String>,
    /// The task's true parents, where its dynamics are known: [`UpdateRow::parent_rms`].
    oracle: Option<ParentOracle>,
}

/// The observation o of an agent from which an action leads to o': `(agent, o_next, action)`;
/// None where it is not known. Offered by a task's simulator (`macfn_sims::parent_oracle`).
pub type ParentOracle = Box<dyn Fn(usize, &[f32], &[f32]) -> Option<Vec<f32>> + Send>;

/// What a checkpoint needs besides the learner to resume exactly.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(deny_unknown_fields)]
pub struct TrainerState {
    pub total_updates: u64,
    pub learner_version: u64,
    pub pretrained: bool,
    pub rng_seed: [u8; 32],
    pub rng_stream: u64,
    /// u128 as text (JSON numbers lose precision).
    pub rng_word_pos: String,
    pub bags: Vec<String>,
    pub task: Task,
}

/// A loss above this is treated as divergence (flows are O(reward); losses are squared log ratios).
const MAX_LOSS: f32 = 1e6;
const CHECKPOINT: &str = "checkpoint.safetensors";
const STATE: &str = "trainer_state.json";
/// `<run>/train_config.json`: the MACFN training config of the run.
pub const CONFIG_FILE: &str = "train_config.json";
/// Directory of the untrained networks, `untrained/agent_<i>.safetensors`, written by a fresh run.
pub const UNTRAINED: &str = "untrained";

impl Trainer {
    /// A fresh trainer writing into `dir` (created), or the run in `dir` resumed
    /// exactly (networks, Adam moments, update count, RNGs) when it holds a
    /// checkpoint; then the saved configuration is used and `config` only checked.
    /// Returns whether it resumed.
    pub fn open(task: Task, config: TrainConfig, dir: &Path) -> Result<(Self, bool)> {
        if dir.join(CHECKPOINT).exists() {
            return Ok((Self::resume(task, dir)?, true));
        }
        Ok((Self::new(task, config, dir)?, false))
    }

    /// A fresh trainer writing into `dir` (created).
    pub fn new(task: Task, config: TrainConfig, dir: &Path) -> Result<Self> {
        let beta = config.reward_temperature;
        if !(beta.is_finite() && beta > 0.0) {
            return Err(Error::Settings { file: "reward_temperature".into(), detail: format!("{beta} must be finite and > 0") });
        }
        let agents = dataset::agent_specs(&task);
        let mut lc = LearnerConfig::new(&task.task, agents, config.seed);
        lc.hidden = config.hidden.clone();
        lc.inverse_hidden = config.inverse_hidden.clone();
        lc.flow_adam.lr = config.lr;
        lc.inverse_adam.lr = config.inverse_lr;
        lc.loss = LossConfig {
            k_hat: config.k_hat,
            k_hat_rule: KHatRule::Fixed,
            include_observed: config.include_observed,
            eps: config.eps.powf(config.reward_temperature),
            inflow: config.inflow,
            objective: config.objective,
            ..LossConfig::default()
        };
        let learner = Learner::new(lc)?;
        std::fs::create_dir_all(dir.join("weights")).map_err(|source| Error::Io { path: dir.display().to_string(), source })?;
        let cfg_text = serde_json::to_string_pretty(&config).unwrap_or_default();
        write_atomic(&dir.join(CONFIG_FILE), cfg_text.as_bytes())?;
        let path = dir.join("updates.csv");
        if path.exists() {
            std::fs::remove_file(&path).map_err(|source| Error::Io { path: path.display().to_string(), source })?;
        }
        let updates_log = CsvLog::open(&path)?;
        // The networks before any update, so that their test return can be measured like the
        // trained ones' (`macfn eval --weights <run>/untrained`).
        let untrained = (0..task.n_agents).map(|i| learner.policy(i).map(|p| p.to_bytes())).collect::<std::result::Result<Vec<_>, _>>()?;
        crate::files::write_policy_files(dir, UNTRAINED, untrained)?;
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
            bags: Vec::new(),
            oracle: None,
        })
    }

    fn resume(task: Task, dir: &Path) -> Result<Self> {
        let fail = |what: &str, detail: String| Error::Resume { path: dir.join(what).display().to_string(), detail };
        let read = |name: &str| std::fs::read(dir.join(name)).map_err(|e| fail(name, e.to_string()));
        let checkpoint = read(CHECKPOINT)?;
        if let Some(m) = macfn_baselines::checkpoint_method(&checkpoint) {
            return Err(fail(CHECKPOINT, format!("a {m} run (a baseline's checkpoint); cannot resume it as MACFN")));
        }
        let state: TrainerState = serde_json::from_slice(&read(STATE)?).map_err(|e| fail(STATE, e.to_string()))?;
        let config: TrainConfig = serde_json::from_slice(&read(CONFIG_FILE)?).map_err(|e| fail(CONFIG_FILE, e.to_string()))?;
        let learner = Learner::from_bytes(&checkpoint).map_err(|e| fail(CHECKPOINT, e.to_string()))?;
        if let Some((field, saved, now)) = state.task.difference(&task) {
            return Err(fail(STATE, format!("the run was trained on another task: {field} is {saved} there and {now} in the data now")));
        }
        if learner.version() != state.learner_version {
            return Err(fail(CHECKPOINT, format!("checkpoint is at version {}, the trainer state at {}", learner.version(), state.learner_version)));
        }
        let pos: u128 = state.rng_word_pos.parse().map_err(|_| fail(STATE, format!("rng_word_pos {:?} is not an integer", state.rng_word_pos)))?;
        let mut rng = ChaCha8Rng::from_seed(state.rng_seed);
        rng.set_stream(state.rng_stream);
        rng.set_word_pos(pos);
        // Keep only the metrics up to the checkpoint, so the curve continues without repeats.
        let path = dir.join("updates.csv");
        truncate_rows(&path, |r: &UpdateRow| r.update <= state.total_updates)?;
        let updates_log = CsvLog::open(&path)?;
        Ok(Self {
            task,
            config,
            learner,
            replay: Vec::new(),
            rng,
            dir: dir.to_owned(),
            updates_log,
            pretrained: state.pretrained,
            total_updates: state.total_updates,
            bags: state.bags,
            oracle: None,
        })
    }

    /// Measures the inverse network against the task's true parents from now on
    /// ([`UpdateRow::parent_rms`]; without an oracle it is NaN).
    pub fn set_parent_oracle(&mut self, oracle: ParentOracle) {
        self.oracle = Some(oracle);
    }

    /// Threads of the updates from now on (default: every core; the results do not depend on them).
    pub fn set_threads(&mut self, threads: usize) {
        self.learner.set_threads(threads);
    }

    /// Bag files already in the replay data (empty for a fresh trainer).
    pub fn bags(&self) -> &[String] {
        &self.bags
    }

    /// Adds the episodes of one bag file, remembering the file for a resume.
    pub fn add_bag(&mut self, path: &Path, eps: Vec<EpisodeData>) {
        self.bags.push(path.display().to_string());
        self.add_episodes(eps);
    }

    /// Adds episodes to the replay data (keeping the newest `replay_episodes`), their rewards
    /// tempered to R^beta ([`TrainConfig::reward_temperature`]).
    pub fn add_episodes(&mut self, mut eps: Vec<EpisodeData>) {
        let beta = self.config.reward_temperature;
        if beta != 1.0 {
            for r in eps.iter_mut().flat_map(|e| e.rewards.iter_mut()) {
                *r = r.signum() * r.abs().powf(beta);
            }
        }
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

    /// Runs up to `updates` updates; `progress(i, loss)` is called after each and
    /// stops the round early by returning false (Ctrl-C). A non-finite or
    /// exploding loss stops with [`Error::Diverged`] before anything is saved.
    pub fn train(&mut self, updates: usize, mut progress: impl FnMut(usize, f32) -> bool) -> Result<RoundStats> {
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
            let parent_rms = self.parent_rms(&batch)?;
            let inv = self.learner.train_inverse(&batch)?;
            let s = self.learner.train_flows(&batch)?;
            self.total_updates += 1;
            if !s.loss.is_finite() || !inv.is_finite() || s.loss > MAX_LOSS {
                return Err(Error::Diverged { update: self.total_updates, what: format!("flow loss {} / inverse loss {inv}", s.loss) });
            }
            if u == 0 {
                stats.first_loss = s.loss;
            }
            stats.last_loss = s.loss;
            stats.inverse_loss = inv;
            sum += f64::from(s.loss);
            self.updates_log.row(&UpdateRow {
                update: self.total_updates,
                loss: s.loss,
                terminal: s.terminal,
                non_terminal: s.non_terminal,
                mean_log_inflow: s.mean_log_inflow,
                mean_log_outflow: s.mean_log_outflow,
                inverse_loss: inv,
                episodes: self.replay.len(),
                parent_rms,
            })?;
            stats.updates = u + 1;
            if !progress(u, s.loss) {
                break;
            }
        }
        stats.mean_loss = if stats.updates > 0 { (sum / stats.updates as f64) as f32 } else { 0.0 };
        stats.updates_per_s = stats.updates as f64 / start.elapsed().as_secs_f64().max(1e-9);
        Ok(stats)
    }

    /// [`UpdateRow::parent_rms`] on `batch`: one uniform action per transition (NaN without an
    /// oracle).
    fn parent_rms(&mut self, batch: &[EpisodeData]) -> Result<f32> {
        let Some(oracle) = &self.oracle else { return Ok(f32::NAN) };
        let (mut sum, mut n) = (0.0f64, 0usize);
        // Its own generator, so that training draws the same minibatches and samples as without it.
        let mut rng = ChaCha8Rng::seed_from_u64(self.config.seed ^ 0x9a7e ^ self.total_updates.rotate_left(20));
        for i in 0..self.task.n_agents {
            let low: Vec<f32> = self.task.action_low[i].iter().map(|&x| x as f32).collect();
            let high: Vec<f32> = self.task.action_high[i].iter().map(|&x| x as f32).collect();
            let (mut o_next, mut acts, mut truth) = (Vec::new(), Vec::new(), Vec::new());
            for ep in batch {
                for o in &ep.obs[i][1..] {
                    let a = macfn_flow::sample::uniform_action(&low, &high, &mut rng)?;
                    let Some(p) = oracle(i, o, &a) else {
                        return Ok(f32::NAN);
                    };
                    o_next.extend_from_slice(o);
                    acts.extend_from_slice(&a);
                    truth.extend(p);
                }
            }
            let Some(g) = self.learner.inverse(i) else { continue };
            let pred = g.clone().predict(&o_next, &acts)?.to_vec();
            sum += pred.iter().zip(&truth).map(|(p, t)| f64::from(p - t).powi(2)).sum::<f64>();
            n += truth.len();
        }
        Ok(if n == 0 { f32::NAN } else { (sum / n as f64).sqrt() as f32 })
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
        let out = self.save_policies()?;
        self.save_checkpoint()?;
        Ok(out)
    }

    /// Writes every agent's policy file (`weights/agent_<i>.safetensors`) atomically; returns
    /// their paths and bytes.
    pub fn save_policies(&self) -> Result<Vec<(PathBuf, Vec<u8>)>> {
        crate::files::write_policy_files(&self.dir, "weights", self.policies()?.iter().map(|p| p.to_bytes()))
    }

    /// Writes the checkpoint and the resume state (`trainer_state.json`), each atomically.
    pub fn save_checkpoint(&self) -> Result<()> {
        write_atomic(&self.dir.join(CHECKPOINT), &self.learner.to_bytes())?;
        let state = TrainerState {
            total_updates: self.total_updates,
            learner_version: self.learner.version(),
            pretrained: self.pretrained,
            rng_seed: self.rng.get_seed(),
            rng_stream: self.rng.get_stream(),
            rng_word_pos: self.rng.get_word_pos().to_string(),
            bags: self.bags.clone(),
            task: self.task.clone(),
        };
        let text = serde_json::to_string_pretty(&state).expect("state serialises");
        write_atomic(&self.dir.join(STATE), text.as_bytes())
    }

    pub fn dir(&self) -> &Path {
        &self.dir
    }

    /// `loss.png` from the run's `updates.csv`: the flow-matching loss and the inverse networks' MSE.
    pub fn plot_losses(&self) -> Result<()> {
        let rows: Vec<UpdateRow> = read_rows(&self.dir.join("updates.csv"))?;
        let loss = rows.iter().map(|r| (r.update as f64, f64::from(r.loss))).collect();
        let inverse = rows.iter().map(|r| (r.update as f64, f64::from(r.inverse_loss))).collect();
        let series = [Series { name: "flow-matching loss", points: loss }, Series { name: "inverse-network MSE", points: inverse }];
        line_plot(&self.dir.join("loss.png"), "training losses", "update", "loss", &series, true)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use macfn_msgs::payload::TaskInfo;
    use rand::Rng;

    fn task() -> Task {
        info().try_into().unwrap()
    }

    fn info() -> TaskInfo {
        TaskInfo {
            task: "line".into(),
            n_agents: 2,
            obs_dims: vec![2, 2],
            action_dims: vec![1, 1],
            action_low: vec![vec![-1.0], vec![-1.0]],
            action_high: vec![vec![1.0], vec![1.0]],
            state_dim: 4,
            episode_len: 3,
            seed: 0,
            obs_labels: vec![vec!["x".into(), "t".into()]; 2],
            action_labels: vec![vec!["a".into()]; 2],
            arena: None,
            diversity: None,
        }
    }

    /// Two agents on a line, x' = x + a, three steps, reward exp(-|x0 - 2|) + exp(-|x1 + 2|).
    fn episodes(n: usize, rng: &mut ChaCha8Rng) -> Vec<EpisodeData> {
        (0..n)
            .map(|_| {
                let mut obs = vec![vec![vec![0.0f32, 0.0]]; 2];
                let mut actions = vec![Vec::new(); 2];
                for t in 0..3 {
                    for i in 0..2 {
                        let a: f32 = rng.gen_range(-1.0..=1.0);
                        let x = obs[i][t][0] + a;
                        actions[i].push(vec![a]);
                        obs[i].push(vec![x, (t + 1) as f32 / 3.0]);
                    }
                }
                let r = (-(obs[0][3][0] - 2.0).abs()).exp() + (-(obs[1][3][0] + 2.0).abs()).exp();
                EpisodeData { obs, actions, rewards: vec![0.0, 0.0, r] }
            })
            .collect()
    }

    #[test]
    fn training_lowers_the_loss_and_writes_weights_atomically() {
        let dir = std::env::temp_dir().join(format!("macfn-trainer-test-{}", std::process::id()));
        let mut t = Trainer::new(task(), TrainConfig::default(), &dir).unwrap();
        assert!(matches!(t.train(1, |_, _| true), Err(Error::NoEpisodes(_))));
        let mut rng = ChaCha8Rng::seed_from_u64(1);
        t.add_episodes(episodes(64, &mut rng));
        let first = t.train(20, |_, _| true).unwrap();
        let later = t.train(300, |_, _| true).unwrap();
        assert!(first.mean_loss.is_finite() && later.last_loss.is_finite());
        // Measured: 0.66 over the first 20 updates, 0.033 over the next 300 (ratio 0.05); a
        // quarter leaves 5x room, and a learner that does not learn (lr 0) stays near 1.
        assert!(later.mean_loss < 0.25 * first.mean_loss, "loss did not fall to a quarter: {} then {}", first.mean_loss, later.mean_loss);
        let saved = t.save().unwrap();
        assert_eq!(saved.len(), 2);
        for (i, (path, bytes)) in saved.iter().enumerate() {
            assert_eq!(&std::fs::read(path).unwrap(), bytes);
            let p = Policy::from_bytes(bytes).unwrap();
            assert_eq!((p.header().agent, p.header().version), (i, 320));
        }
        assert!(!dir.join("weights/agent_0.safetensors.tmp").exists());
        let lines = std::fs::read_to_string(dir.join("updates.csv")).unwrap().lines().count();
        assert_eq!(lines, 1 + 320);
        std::fs::remove_dir_all(&dir).ok();
    }

    #[test]
    fn resumed_run_continues_the_same_curve() {
        let base = std::env::temp_dir().join(format!("macfn-trainer-resume-{}", std::process::id()));
        let (a, b) = (base.join("straight"), base.join("resumed"));
        let data = episodes(32, &mut ChaCha8Rng::seed_from_u64(3));
        let cfg = TrainConfig { inverse_pretrain_updates: 20, ..TrainConfig::default() };

        let (mut t, resumed) = Trainer::open(task(), cfg.clone(), &a).unwrap();
        assert!(!resumed);
        t.add_episodes(data.clone());
        t.train(30, |_, _| true).unwrap();
        t.save().unwrap();

        let (mut t, _) = Trainer::open(task(), cfg.clone(), &b).unwrap();
        t.add_episodes(data.clone());
        t.train(15, |_, _| true).unwrap();
        t.save().unwrap();
        // Updates after the checkpoint are lost in a crash; the resumed run redoes them.
        t.train(5, |_, _| true).unwrap();
        drop(t);
        let (mut t, resumed) = Trainer::open(task(), cfg.clone(), &b).unwrap();
        assert!(resumed);
        assert_eq!(t.version(), 15);
        t.add_episodes(data);
        t.train(15, |_, _| true).unwrap();
        t.save().unwrap();

        // untrained/ holds the version-0 networks, not the resumed checkpoint's.
        let untrained = Policy::from_bytes(&std::fs::read(b.join("untrained/agent_0.safetensors")).unwrap()).unwrap();
        assert_eq!(untrained.header().version, 0);
        let curve = |d: &Path| std::fs::read_to_string(d.join("updates.csv")).unwrap();
        assert_eq!(curve(&a).lines().count(), 31);
        assert_eq!(curve(&a), curve(&b), "the resumed run's curve differs from the straight run's");
        assert_eq!(std::fs::read(a.join("weights/agent_0.safetensors")).unwrap().len(), std::fs::read(b.join("weights/agent_0.safetensors")).unwrap().len());
        let pa = Policy::from_bytes(&std::fs::read(a.join("weights/agent_1.safetensors")).unwrap()).unwrap();
        let pb = Policy::from_bytes(&std::fs::read(b.join("weights/agent_1.safetensors")).unwrap()).unwrap();
        assert_eq!(pa.net().mlp.params(), pb.net().mlp.params());

        // Another task at resume is refused before any training.
        let mut other = info();
        other.obs_dims = vec![3, 3];
        other.obs_labels = vec![vec!["x".into(), "v".into(), "t".into()]; 2];
        let err = Trainer::open(other.try_into().unwrap(), cfg.clone(), &b).err().expect("must refuse");
        assert!(err.to_string().contains("obs_dims"), "{err}");
        // Damaged resume files are refused, naming the file, and left as they are.
        let state_path = b.join(STATE);
        let good = std::fs::read_to_string(&state_path).unwrap();
        let mut state: serde_json::Value = serde_json::from_str(&good).unwrap();
        state["learner_version"] = serde_json::json!(99);
        for (bad, want) in [(good[..good.len() / 2].to_string(), STATE), (state.to_string(), "checkpoint is at version 30, the trainer state at 99")] {
            std::fs::write(&state_path, &bad).unwrap();
            let err = Trainer::open(task(), cfg.clone(), &b).err().expect("must refuse").to_string();
            assert!(err.contains(want), "{err}");
            assert_eq!(std::fs::read_to_string(&state_path).unwrap(), bad, "the damaged file is kept for inspection");
        }
        std::fs::write(&state_path, &good).unwrap();
        std::fs::write(b.join(CHECKPOINT), b"not a checkpoint").unwrap();
        let err = Trainer::open(task(), cfg, &b).err().expect("must refuse").to_string();
        assert!(err.contains(CHECKPOINT), "{err}");
        std::fs::remove_dir_all(&base).ok();
    }

    #[test]
    fn parent_error_is_measured_where_an_oracle_knows_the_dynamics() {
        // Uniform walks of the point robots (p' = p + (cos, sin)((a + 1) 45 deg), obs (x, y, t/12)).
        let step = |a: f32| {
            let ang = ((a + 1.0) * 45.0f32).to_radians();
            (ang.cos(), ang.sin())
        };
        let mut info = info();
        info.obs_dims = vec![3, 3];
        info.obs_labels = vec![vec!["x".into(), "y".into(), "t".into()]; 2];
        info.episode_len = 12;
        let mut rng = ChaCha8Rng::seed_from_u64(5);
        let eps: Vec<EpisodeData> = (0..64)
            .map(|_| {
                let mut obs = vec![vec![vec![0.0f32, 0.0, 0.0]]; 2];
                let mut actions = vec![Vec::new(); 2];
                for t in 0..12 {
                    for i in 0..2 {
                        let a: f32 = rng.gen_range(-1.0..=1.0);
                        let (dx, dy) = step(a);
                        let o = &obs[i][t];
                        let next = vec![o[0] + dx, o[1] + dy, (t + 1) as f32 / 12.0];
                        actions[i].push(vec![a]);
                        obs[i].push(next);
                    }
                }
                let mut rewards = vec![0.0; 12];
                rewards[11] = 1.0;
                EpisodeData { obs, actions, rewards }
            })
            .collect();
        let dir = std::env::temp_dir().join(format!("macfn-trainer-parent-{}", std::process::id()));
        let cfg = TrainConfig { inverse_pretrain_updates: 0, ..TrainConfig::default() };
        let task: Task = info.try_into().unwrap();
        // Without an oracle the column is NaN.
        let mut blind = Trainer::new(task.clone(), cfg.clone(), &dir).unwrap();
        blind.add_episodes(eps.clone());
        blind.train(2, |_, _| true).unwrap();
        let rows: Vec<UpdateRow> = crate::metrics::read_rows(&dir.join("updates.csv")).unwrap();
        assert!(rows.iter().all(|r| r.parent_rms.is_nan()), "no oracle, no parent error");
        let mut t = Trainer::new(task, cfg, &dir).unwrap();
        t.set_parent_oracle(Box::new(move |_, o_next: &[f32], a: &[f32]| {
            let (dx, dy) = step(a[0]);
            Some(vec![o_next[0] - dx, o_next[1] - dy, o_next[2] - 1.0 / 12.0])
        }));
        t.add_episodes(eps);
        t.train(300, |_, _| true).unwrap();
        let rows: Vec<UpdateRow> = crate::metrics::read_rows(&dir.join("updates.csv")).unwrap();
        let mean = |r: &[UpdateRow]| r.iter().map(|r| f64::from(r.parent_rms)).sum::<f64>() / r.len() as f64;
        let (first, last) = (mean(&rows[..10]), mean(&rows[250..]));
        // Untrained parents are off by about a unit step; training on the taken actions
        // brings the error at uniform actions down.
        assert!(first.is_finite() && last < 0.5 * first, "parent RMS {first} at the start, {last} after 250 updates");
        std::fs::remove_dir_all(&dir).ok();
    }

    #[test]
    fn replay_window_keeps_the_newest_episodes() {
        let dir = std::env::temp_dir().join(format!("macfn-trainer-replay-{}", std::process::id()));
        let cfg = TrainConfig { replay_episodes: 10, ..TrainConfig::default() };
        let mut t = Trainer::new(task(), cfg, &dir).unwrap();
        let mut rng = ChaCha8Rng::seed_from_u64(2);
        let eps = episodes(25, &mut rng);
        let last = eps[24].clone();
        t.add_episodes(eps);
        assert_eq!(t.replay_len(), 10);
        assert_eq!(t.replay.last(), Some(&last));
        std::fs::remove_dir_all(&dir).ok();
    }

    #[test]
    fn a_reward_temperature_trains_on_r_to_the_beta_with_eps_to_the_beta() {
        let dir = std::env::temp_dir().join(format!("macfn-trainer-beta-{}", std::process::id()));
        let mut rng = ChaCha8Rng::seed_from_u64(3);
        let eps = episodes(4, &mut rng);
        let mut t = Trainer::new(task(), TrainConfig { reward_temperature: 2.0, ..TrainConfig::default() }, &dir).unwrap();
        t.add_episodes(eps.clone());
        for (mine, given) in t.replay.iter().zip(&eps) {
            let want: Vec<f32> = given.rewards.iter().map(|r| r * r).collect();
            assert_eq!(mine.rewards, want);
        }
        assert!((t.learner.config().loss.eps - 1e-4).abs() < 1e-9, "{}", t.learner.config().loss.eps);
        // The default is the paper's R, untouched.
        let mut plain = Trainer::new(task(), TrainConfig::default(), &dir).unwrap();
        plain.add_episodes(eps.clone());
        assert_eq!(plain.replay, eps);
        for bad in [0.0, -1.0, f32::NAN, f32::INFINITY] {
            let e = Trainer::new(task(), TrainConfig { reward_temperature: bad, ..TrainConfig::default() }, &dir).err().expect("refused");
            assert!(e.to_string().contains("reward_temperature"), "{e}");
        }
        std::fs::remove_dir_all(&dir).ok();
    }
}
