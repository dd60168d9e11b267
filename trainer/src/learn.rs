//! What the round loop trains: one trait over the methods, so that [`crate::rounds::run_rounds`]
//! (collect, read the bags, train, save, deploy, evaluate) is the same for all of them. Two
//! implementations: the flows of MACFN ([`crate::Trainer`]) and the five baselines
//! ([`crate::baseline::BaselineTrainer`], off-policy from a replay of the same bags).
//!
//! Both keep the list of bag files they trained on; a resumed learner gets those files again,
//! in the same order, and rebuilds its replay from them (neither checkpoint holds the data).

use std::path::{Path, PathBuf};

use macfn_bags::Dataset;
use macfn_msgs::Task;

use crate::{
    dataset,
    error::Result,
    trainer::{ParentOracle, RoundStats, Trainer},
};

/// A learner of the round loop. `version` is the number of updates behind the current
/// policies (the version the agents report); `save` writes the policy files the agents run,
/// the checkpoint and the state a resume needs.
pub trait RoundLearner {
    /// The method's name: "macfn", or a baseline's (`macfn_baselines::Method::name`).
    fn method(&self) -> &'static str;
    /// The task it trains for.
    fn task(&self) -> &Task;
    /// The run directory.
    fn dir(&self) -> &Path;
    /// Updates so far.
    fn version(&self) -> u64;
    /// Bag files whose episodes are in the training data, in order (for resuming).
    fn bags(&self) -> &[String];
    /// Adds the (flow-sampled, i.e. exploring) episodes of the bag `path`, read as `data`; the
    /// file joins [`RoundLearner::bags`] unless `known` (a resume re-reading its own files).
    fn add_bag(&mut self, path: &Path, data: &Dataset, known: bool) -> Result<()>;
    /// Called once after a resumed learner got its bags again: checks that its replay is the
    /// checkpoint's.
    fn check_resumed(&self) -> Result<()> {
        Ok(())
    }
    /// Updates per round of `episodes_per_round` episodes when the loop's config does not fix them.
    fn default_updates(&self, episodes_per_round: usize) -> usize;
    /// Threads of the updates from now on (the results do not depend on them).
    fn set_threads(&mut self, threads: usize);
    /// The task's parent oracle, for the learners that measure against it.
    fn set_parent_oracle(&mut self, _oracle: ParentOracle) {}
    /// Up to `updates` updates; `progress(i, loss)` after each one stops early by returning false.
    fn train(&mut self, updates: usize, progress: &mut dyn FnMut(usize, f32) -> bool) -> Result<RoundStats>;
    /// Writes every agent's policy file (`weights/agent_<i>.safetensors`), each atomically;
    /// returns their paths and bytes.
    fn save_policies(&mut self) -> Result<Vec<(PathBuf, Vec<u8>)>>;
    /// Writes the checkpoint and the resume state, each atomically: where a resumed run starts.
    /// The round loop writes it only once a round's row is written, so that a run resumes
    /// from the end of its last finished round, whenever it stopped.
    fn save_checkpoint(&mut self) -> Result<()>;
    /// `loss.png` from the run's `updates.csv`.
    fn plot_losses(&self) -> Result<()>;
}

impl RoundLearner for Trainer {
    fn method(&self) -> &'static str {
        "macfn"
    }
    fn task(&self) -> &Task {
        &self.task
    }
    fn dir(&self) -> &Path {
        Trainer::dir(self)
    }
    fn version(&self) -> u64 {
        Trainer::version(self)
    }
    fn bags(&self) -> &[String] {
        Trainer::bags(self)
    }
    fn add_bag(&mut self, path: &Path, data: &Dataset, known: bool) -> Result<()> {
        if known {
            self.add_episodes(dataset::episodes(data));
        } else {
            Trainer::add_bag(self, path, dataset::episodes(data));
        }
        Ok(())
    }
    /// One per two environment steps collected, as in the paper.
    fn default_updates(&self, episodes_per_round: usize) -> usize {
        (episodes_per_round * self.task.episode_len / 2).max(1)
    }
    fn set_threads(&mut self, threads: usize) {
        Trainer::set_threads(self, threads)
    }
    fn set_parent_oracle(&mut self, oracle: ParentOracle) {
        Trainer::set_parent_oracle(self, oracle)
    }
    fn train(&mut self, updates: usize, progress: &mut dyn FnMut(usize, f32) -> bool) -> Result<RoundStats> {
        Trainer::train(self, updates, progress)
    }
    fn save_policies(&mut self) -> Result<Vec<(PathBuf, Vec<u8>)>> {
        Trainer::save_policies(self)
    }
    fn save_checkpoint(&mut self) -> Result<()> {
        Trainer::save_checkpoint(self)
    }
    fn plot_losses(&self) -> Result<()> {
        Trainer::plot_losses(self)
    }
}
