//! From bag episodes (`macfn-bags`) to the flow crate's `EpisodeData`, with the
//! checks that make a dataset usable: one task, the dimensions of the trainer.

use macfn_bags::Dataset;
use macfn_flow::{batch::EpisodeData, AgentSpec};
use macfn_msgs::Task;

use crate::error::{Error, Result};

/// The per-agent specs (dimensions, action box) of a task.
pub fn agent_specs(task: &Task) -> Vec<AgentSpec> {
    (0..task.n_agents)
        .map(|i| {
            let (low, high) = task.action_box(i);
            AgentSpec {
                obs_dim: task.obs_dims[i],
                act_dim: task.action_dims[i],
                action_low: low.iter().map(|&v| v as f32).collect(),
                action_high: high.iter().map(|&v| v as f32).collect(),
            }
        })
        .collect()
}

/// The episodes of a dataset in the flow crate's form.
pub fn episodes(data: &Dataset) -> Vec<EpisodeData> {
    let f = |v: &Vec<f64>| v.iter().map(|&x| x as f32).collect::<Vec<f32>>();
    data.episodes
        .iter()
        .map(|e| EpisodeData {
            obs: e.obs.iter().map(|per_t| per_t.iter().map(f).collect()).collect(),
            actions: e.actions.iter().map(|per_t| per_t.iter().map(f).collect()).collect(),
            rewards: e.rewards.iter().map(|&r| r as f32).collect(),
        })
        .collect()
}

/// Checks that `data` is of the task the trainer was built for (the same
/// comparison the bag reader uses to merge files).
pub fn check_task(trainer_task: &Task, data: &Dataset) -> Result<()> {
    match trainer_task.difference(&data.task) {
        None => Ok(()),
        Some((field, ours, theirs)) => Err(Error::TaskMismatch { task: trainer_task.task.clone(), field, bags: theirs, trainer: ours }),
    }
}
