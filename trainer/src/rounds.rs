//! The round loop of Algorithm 1 (its centralised half), with no ROS inside: each round
//! collects episodes with flow sampling, reads the bags that hold them, trains the flows,
//! saves the weights and deploys them to the agents; greedy test episodes run before the
//! first round, every `eval_every` rounds and after the last one. The learner is behind
//! [`RoundLearner`]: the flows ([`crate::Trainer`]) or a baseline ([`crate::BaselineTrainer`]),
//! which collects with its exploration noise (`ActMode::Sample`) and is tested noise-free
//! (`ActMode::Greedy`).
//!
//! The world is behind two small traits: [`Collect`] runs episodes and says which bag files
//! hold them (over ROS: the bridge, the agents and the recorder), [`Deploy`] hands every agent
//! its weights and returns once each runs them (over ROS: the latched policy topics and the
//! agents' statuses). [`Progress`] shows what happens and says whether to stop. The loop
//! writes `rounds.csv` ([`RoundRow`]), `summary.json` ([`Summary`]), `returns.png`,
//! `distinct.png` and `loss.png`. The checkpoint is written once a round's row is, so a run
//! directory with a checkpoint resumes from the end of its last finished round, whenever it
//! stopped: a round cut short (in collection, training, deployment or evaluation) is run again
//! whole, and every run trains on the same budget however often it was resumed.

use std::{
    path::{Path, PathBuf},
    time::Instant,
};

use macfn_bags::{read_dataset_with, ReadOptions};
use macfn_msgs::{contract::Contract, payload::ActMode};
use serde::{Deserialize, Serialize};
use tracing::{info, warn};

use crate::{
    dataset,
    diversity::{self, Distinct},
    error::{Error, Result},
    files::write_atomic,
    learn::RoundLearner,
    metrics::{truncate_rows, CsvLog, RoundRow},
    plot::{line_plot, Series},
};

/// The greedy test returns of a run before its training (JSON list), kept for its resumes. In a
/// fresh run the agents hold no weights yet then, so they act uniformly at random over the box:
/// these are the uniform policy's returns on the test episodes, not the untrained networks'
/// (`macfn eval --weights <run>/untrained` measures those; every method keeps them).
pub const BEFORE_FILE: &str = "greedy_before.json";

pub use crate::error::External;

/// What a [`Collect::collect`] call ran.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct Collected {
    /// The return of every complete episode.
    pub returns: Vec<f64>,
    /// The bag files that hold the episodes, in order, all closed.
    pub files: Vec<PathBuf>,
}

/// Runs episodes: `episodes` of them with the agents acting in `mode`; returns once the
/// bags that hold them are closed. `label` names the phase for progress output.
pub trait Collect {
    fn collect(&mut self, episodes: usize, mode: ActMode, label: &str) -> std::result::Result<Collected, External>;
}

/// Hands agent i the weights file `weights[i]` (path, bytes) of flow version `version`;
/// returns once every agent runs it for its next episode.
pub trait Deploy {
    fn deploy(&mut self, version: u64, weights: &[(PathBuf, Vec<u8>)]) -> std::result::Result<(), External>;
}

impl<T: Collect + ?Sized> Collect for &mut T {
    fn collect(&mut self, episodes: usize, mode: ActMode, label: &str) -> std::result::Result<Collected, External> {
        (**self).collect(episodes, mode, label)
    }
}

impl<T: Deploy + ?Sized> Deploy for &mut T {
    fn deploy(&mut self, version: u64, weights: &[(PathBuf, Vec<u8>)]) -> std::result::Result<(), External> {
        (**self).deploy(version, weights)
    }
}

/// A world made of two parts, one collecting and one deploying (the ROS side's subscriptions
/// and publishers are such parts); the in-process world is one value implementing both.
pub struct Parts<C, D> {
    pub collect: C,
    pub deploy: D,
}

impl<C: Collect, D> Collect for Parts<C, D> {
    fn collect(&mut self, episodes: usize, mode: ActMode, label: &str) -> std::result::Result<Collected, External> {
        self.collect.collect(episodes, mode, label)
    }
}

impl<C, D: Deploy> Deploy for Parts<C, D> {
    fn deploy(&mut self, version: u64, weights: &[(PathBuf, Vec<u8>)]) -> std::result::Result<(), External> {
        self.deploy.deploy(version, weights)
    }
}

/// Progress of the long phases, and the request to stop (Ctrl-C).
pub trait Progress {
    /// A training phase of `len` updates starts.
    fn start(&mut self, _label: &str, _len: u64) {}
    /// One update is done, with its loss.
    fn update(&mut self, _loss: f32) {}
    /// The phase ended.
    fn finish(&mut self) {}
    /// A round ended, with its row of `rounds.csv`.
    fn round_done(&mut self, _row: &RoundRow) {}
    /// Stop at the next update and drop the round (a resume runs it again whole).
    fn interrupted(&self) -> bool {
        false
    }
    /// End the round's training at the next update and keep the round as it is (a time budget).
    fn out_of_time(&self) -> bool {
        false
    }
}

/// No output, never interrupted.
pub struct Quiet;
impl Progress for Quiet {}

/// The loop's schedule.
#[derive(Clone, Debug)]
pub struct LoopConfig {
    /// Rounds to run in this call (a resumed run goes on from its last round).
    pub rounds: usize,
    /// Flow-sampled episodes collected per round.
    pub episodes_per_round: usize,
    /// Episodes of round 1 of a fresh run (the agents' uniform actions, before any training);
    /// `None`: `episodes_per_round`. A broad first dataset is what lets the flows generalise
    /// over random layouts (food collection).
    pub first_round_episodes: Option<usize>,
    /// Updates per round; `None`: one per two environment steps collected, as in the paper.
    pub updates_per_round: Option<usize>,
    /// Greedy test episodes per evaluation.
    pub eval_episodes: usize,
    /// Greedy evaluation after every this many rounds (0: only before and after).
    pub eval_every: usize,
    /// Distance threshold of the distinctive-trajectory count; `None`: the task's
    /// ([`macfn_msgs::Task::diversity`]), else [`crate::diversity::DEFAULT_DISTANCE`].
    pub distinct_threshold: Option<f64>,
    /// Return a flow-sampled episode needs to count as valid for that count; `None`: the
    /// task's, else every complete episode is valid.
    pub valid_return: Option<f64>,
    /// The contract the bags were recorded under (topic names, sim-time step); only their
    /// flow-sampled episodes are trained on.
    pub contract: Contract,
}

/// `summary.json`: what the run did. Read back by `macfn experiment` (fields newer than
/// the first summaries have defaults: such a file is MACFN's, without these).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Summary {
    /// "macfn" or the baseline's name.
    #[serde(default = "macfn_method")]
    pub method: String,
    pub task: String,
    pub agents: usize,
    /// Rounds of this trainer call, from `first_round`.
    pub rounds: usize,
    pub first_round: usize,
    #[serde(default)]
    pub resumed: bool,
    pub episodes_seen: usize,
    pub updates: u64,
    pub transitions_seen: usize,
    /// Environment steps of the exploring episodes collected ([`RoundRow::env_steps`]).
    #[serde(default)]
    pub env_steps: u64,
    /// Valid distinctive trajectories among the flow-sampled episodes trained on.
    pub distinct_trajectories: usize,
    pub distinct_threshold: f64,
    /// Flow-sampled episodes with a return at least `valid_return` (null: every one valid).
    pub valid_trajectories: usize,
    pub valid_return: Option<f64>,
    /// The greedy test return before training (on a resumed run: the first call's). The agents
    /// hold no weights yet then and act uniformly at random ([`BEFORE_FILE`]).
    pub greedy_return_before: f64,
    /// A resumed run: the greedy test return of the policies it resumed with.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub greedy_return_at_resume: Option<f64>,
    pub greedy_return_after: f64,
    #[serde(default)]
    pub greedy_returns_before: Vec<f64>,
    #[serde(default)]
    pub greedy_returns_after: Vec<f64>,
    #[serde(default)]
    pub weights: Vec<PathBuf>,
}

/// The method of a summary that names none (written before baselines existed).
pub fn macfn_method() -> String {
    "macfn".into()
}

/// The last round of a trainer call of `rounds` rounds from `first_round`.
pub fn last_round(first_round: usize, rounds: usize) -> usize {
    (first_round + rounds).saturating_sub(1)
}

impl Summary {
    /// The last round the run reached.
    pub fn last_round(&self) -> usize {
        last_round(self.first_round, self.rounds)
    }
}

/// How [`run_rounds`] ended.
#[derive(Clone, Debug, PartialEq)]
pub enum Outcome {
    /// Every round ran; `summary.json` is written. (Boxed: far larger than the other variant.)
    Finished(Box<Summary>),
    /// Stopped by [`Progress::interrupted`] while training; the round's collection and updates
    /// are dropped, and the checkpoint at `version` (the last finished round's) is where a
    /// resume starts.
    Interrupted { version: u64 },
}

/// Episodes and transitions trained on so far, and the valid distinctive trajectories among them.
struct Tally {
    episodes: usize,
    transitions: usize,
    distinct: Distinct,
}

impl Tally {
    /// Environment steps of the exploring episodes collected so far (the test episodes are not
    /// counted, as PyMARL's `t_env` does not count them): every collected episode the loop
    /// trains on, so the same number as `transitions` (aborted episodes are not among the bags'
    /// episodes, and their steps are not known here).
    fn env_steps(&self) -> u64 {
        self.transitions as u64
    }

    /// Reads `files`, adds their flow-sampled episodes to the learner (and the files to its
    /// list of bags unless they are already on it: `known`); returns the transitions added.
    fn add_bags(&mut self, trainer: &mut dyn RoundLearner, files: &[PathBuf], read: &ReadOptions, known: bool) -> Result<usize> {
        let mut steps = 0;
        for path in files {
            let mut file_steps = 0;
            let data = read_dataset_with(std::slice::from_ref(path), read)?;
            for w in &data.warnings {
                warn!("{w}");
            }
            dataset::check_task(trainer.task(), &data)?;
            for e in &data.episodes {
                self.distinct.offer(&e.states, e.ret);
                file_steps += e.steps();
            }
            self.episodes += data.episodes.len();
            // (Per file: a command's split files were counted cumulatively before.)
            self.transitions += file_steps;
            steps += file_steps;
            info!(file = %path.display(), episodes = data.episodes.len(), aborted = data.skipped_aborted, incomplete = data.skipped_incomplete, "bag read");
            trainer.add_bag(path, &data, known)?;
        }
        Ok(steps)
    }
}

/// One point of `returns.png` / `distinct.png`.
struct Point {
    round: f64,
    sampled: f64,
    greedy: f64,
    distinct: f64,
}

impl From<&RoundRow> for Point {
    fn from(r: &RoundRow) -> Self {
        Self { round: r.round as f64, sampled: r.sample_return_mean, greedy: r.greedy_return_mean, distinct: r.distinct_trajectories as f64 }
    }
}

fn external(what: &'static str) -> impl FnOnce(External) -> Error {
    move |source| Error::External { what, source }
}

/// Runs `config.rounds` rounds of Algorithm 1 on `trainer` (opened on its run directory;
/// `resumed` as its `open` said). A resumed run first re-reads the bags it had
/// trained on, cuts `rounds.csv` to its checkpoint and deploys the checkpoint's policies,
/// so that it collects with them rather than with whatever the agents hold. The checkpoint
/// is saved after each round's row (see the module doc).
pub fn run_rounds<W: Collect + Deploy>(
    trainer: &mut dyn RoundLearner,
    resumed: bool,
    config: &LoopConfig,
    world: &mut W,
    progress: &mut impl Progress,
) -> Result<Outcome> {
    let read = ReadOptions { contract: config.contract.clone(), ..ReadOptions::sample_only() };
    let dir = trainer.dir().to_owned();
    let rounds_path = dir.join("rounds.csv");
    let rule = diversity::rule(trainer.task(), config.distinct_threshold, config.valid_return);
    info!(valid_return = rule.valid_return, distance = rule.distance, "distinctive trajectories: valid from this return, distinct beyond this distance");
    let mut tally = Tally { episodes: 0, transitions: 0, distinct: Distinct::new(rule) };
    let mut curve: Vec<Point> = Vec::new();
    let mut weights: Vec<PathBuf> = Vec::new();
    if resumed {
        // The replay data are the bags the run had used, read again.
        let files: Vec<PathBuf> = trainer.bags().iter().map(PathBuf::from).collect();
        tally.add_bags(trainer, &files, &read, true)?;
        trainer.check_resumed()?;
        info!(version = trainer.version(), episodes = tally.episodes, "resumed the run in {}", dir.display());
        let version = trainer.version();
        let kept = truncate_rows(&rounds_path, |r: &RoundRow| r.version <= version)?;
        let last = kept.last().map_or(0, |r| r.version);
        if last != version {
            return Err(Error::Resume {
                path: dir.display().to_string(),
                detail: format!(
                    "the checkpoint (version {version}) is ahead of rounds.csv's last finished round (version {last}): it was saved in the middle of a round, and resuming it would train the run on more than its budget; delete the run directory to rerun it"
                ),
            });
        }
        curve = kept.iter().map(Point::from).collect();
        let saved = trainer.save_policies()?;
        world.deploy(version, &saved).map_err(external("deploying the resumed policies"))?;
        info!(version, rounds_done = curve.len(), "every agent runs the resumed policy");
        weights = saved.into_iter().map(|(p, _)| p).collect();
    }
    let first_round = curve.last().map_or(1, |p| p.round as usize + 1);
    // The version of the checkpoint on disk (none yet: 0, a fresh start).
    let mut checkpointed = trainer.version();
    let last_round = first_round + config.rounds - 1;
    let updates_per_round = config.updates_per_round.unwrap_or_else(|| trainer.default_updates(config.episodes_per_round));
    info!(method = trainer.method(), updates_per_round, "training");
    let mut rounds_log = CsvLog::<RoundRow>::open(&rounds_path)?;

    let evaluate = |world: &mut W, label: &str, what: &'static str| -> Result<Vec<f64>> {
        if config.eval_episodes == 0 {
            return Ok(Vec::new());
        }
        Ok(world.collect(config.eval_episodes, ActMode::Greedy, label).map_err(external(what))?.returns)
    };
    let before = evaluate(world, "eval before", "greedy evaluation before training")?;
    let before_mean = mean(&before);
    info!(
        mean = before_mean,
        episodes = before.len(),
        "{}",
        if resumed { "greedy test return of the resumed policies" } else { "greedy test return before training" }
    );
    // "Before training" is a fresh run's first evaluation (agents without weights: uniform
    // actions): it keeps it, a resumed run reads it back, and its own evaluation (of the
    // resumed policies) is `greedy_return_at_resume`.
    let before_path = dir.join(BEFORE_FILE);
    let (before, at_resume) = if resumed && before_path.exists() {
        let text = std::fs::read_to_string(&before_path).map_err(|e| Error::Io { path: before_path.display().to_string(), source: e })?;
        let saved: Vec<f64> = serde_json::from_str(&text).map_err(|e| Error::Resume {
            path: before_path.display().to_string(),
            detail: format!(
                "not a list of the greedy returns before training ({e}); delete it to resume (the summary's before figure is then the resumed policies')"
            ),
        })?;
        (saved, Some(before_mean))
    } else {
        if resumed {
            warn!(file = %before_path.display(), "no greedy returns before training saved (a run from before they were): the summary's before figure is the resumed policies'");
        } else {
            write_atomic(&before_path, serde_json::to_string(&before).expect("f64s serialise").as_bytes())?;
        }
        (before, None)
    };
    let before_mean = mean(&before);
    if curve.is_empty() {
        curve.push(Point { round: 0.0, sampled: f64::NAN, greedy: before_mean, distinct: tally.distinct.count() as f64 });
    }
    let mut after = before.clone();
    for round in first_round..=last_round {
        let t_collect = Instant::now();
        let episodes = match config.first_round_episodes {
            Some(n) if round == 1 => n,
            _ => config.episodes_per_round,
        };
        let collected = world.collect(episodes, ActMode::Sample, &format!("collect {round}/{last_round}")).map_err(external("collecting episodes"))?;
        let sampled = mean(&collected.returns);
        let collect_s = t_collect.elapsed().as_secs_f64();
        let t_read = Instant::now();
        let round_steps = tally.add_bags(trainer, &collected.files, &read, false)?;
        let read_s = t_read.elapsed().as_secs_f64();

        let t_train = Instant::now();
        progress.start(&format!("train {round}/{last_round}"), updates_per_round as u64);
        let stats = trainer.train(updates_per_round, &mut |_, loss| {
            progress.update(loss);
            !progress.interrupted() && !progress.out_of_time()
        })?;
        progress.finish();
        if progress.interrupted() {
            warn!(
                round,
                dropped_updates = stats.updates,
                checkpoint_version = checkpointed,
                "interrupted while training: this round is dropped; started again on {}, the trainer resumes from the end of the last finished round (checkpoint_version; 0: from the start)",
                dir.display()
            );
            return Ok(Outcome::Interrupted { version: checkpointed });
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
        let saved = trainer.save_policies()?;
        let version = trainer.version();
        world.deploy(version, &saved).map_err(external("deploying the new policies"))?;
        let deploy_s = t_deploy.elapsed().as_secs_f64();
        info!(round, version, "every agent received the new policy");
        // Every eval_every rounds, and always after the last one (the "after" return).
        let greedy = if round == last_round || (config.eval_every > 0 && round % config.eval_every == 0) {
            after = evaluate(world, &format!("eval {round}/{last_round}"), "greedy evaluation")?;
            mean(&after)
        } else {
            f64::NAN
        };
        info!(round, sampled, greedy, valid = tally.distinct.valid(), distinct = tally.distinct.count(), "round returns");
        let row = RoundRow {
            round,
            version,
            episodes_seen: tally.episodes,
            transitions_seen: tally.transitions,
            env_steps: tally.env_steps(),
            sample_return_mean: sampled,
            greedy_return_mean: greedy,
            distinct_trajectories: tally.distinct.count(),
            updates: stats.updates,
            loss_first: stats.first_loss,
            loss_last: stats.last_loss,
            loss_mean: stats.mean_loss,
            inverse_loss: stats.inverse_loss,
            updates_per_s: stats.updates_per_s,
            collect_s,
            read_s,
            train_s,
            deploy_s,
            env_steps_per_s: round_steps as f64 / collect_s.max(1e-9),
        };
        rounds_log.row(&row)?;
        trainer.save_checkpoint()?;
        progress.round_done(&row);
        checkpointed = version;
        curve.push(Point::from(&row));
        weights = saved.into_iter().map(|(p, _)| p).collect();
        trainer.plot_losses()?;
        plot_rounds(&dir, &curve)?;
    }
    plot_rounds(&dir, &curve)?;
    let summary = Summary {
        method: trainer.method().to_string(),
        task: trainer.task().task.clone(),
        agents: trainer.task().n_agents,
        rounds: config.rounds,
        first_round,
        resumed,
        episodes_seen: tally.episodes,
        updates: trainer.version(),
        transitions_seen: tally.transitions,
        env_steps: tally.env_steps(),
        distinct_trajectories: tally.distinct.count(),
        distinct_threshold: tally.distinct.threshold(),
        valid_trajectories: tally.distinct.valid(),
        valid_return: Some(tally.distinct.valid_return()).filter(|v| v.is_finite()),
        greedy_return_before: before_mean,
        greedy_return_at_resume: at_resume,
        greedy_return_after: mean(&after),
        greedy_returns_before: before,
        greedy_returns_after: after,
        weights,
    };
    let text = serde_json::to_string_pretty(&summary).expect("the summary serialises");
    write_atomic(&dir.join("summary.json"), text.as_bytes())?;
    Ok(Outcome::Finished(Box::new(summary)))
}

/// `returns.png`: sampled and greedy return per round; `distinct.png`: the distinctive-trajectory count.
fn plot_rounds(dir: &Path, curve: &[Point]) -> Result<()> {
    let pick = |f: fn(&Point) -> f64| curve.iter().map(|p| (p.round, f(p))).filter(|p| p.1.is_finite()).collect::<Vec<_>>();
    let series =
        [Series { name: "flow-sampled return (collected)", points: pick(|p| p.sampled) }, Series { name: "greedy test return", points: pick(|p| p.greedy) }];
    line_plot(&dir.join("returns.png"), "returns per round", "round", "return", &series, false)?;
    let series = [Series { name: "distinctive trajectories", points: pick(|p| p.distinct) }];
    line_plot(&dir.join("distinct.png"), "distinctive trajectories so far", "round", "count", &series, false)
}

/// The mean, NaN for none.
pub fn mean(v: &[f64]) -> f64 {
    if v.is_empty() {
        f64::NAN
    } else {
        v.iter().sum::<f64>() / v.len() as f64
    }
}

#[cfg(test)]
mod tests;
