//! Training hyperparameters, as a TOML file or flags, written next to the weights.

use serde::{Deserialize, Serialize};

/// Every knob of a training run. Defaults are sized for the 2-core demo; the
/// paper's reference values are given in each comment.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct TrainConfig {
    /// Hidden widths of each agent's flow MLP (paper: [256, 256]).
    pub hidden: Vec<usize>,
    /// Hidden widths of each inverse transition MLP (reference: [256, 256, 256]).
    pub inverse_hidden: Vec<usize>,
    /// Adam learning rate of the flows (paper: 3e-4).
    pub lr: f32,
    /// Adam learning rate of the inverse networks (reference: 3e-5 after pre-training).
    pub inverse_lr: f32,
    /// Episodes per minibatch (paper: 128).
    pub batch_episodes: usize,
    /// Uniform action samples per agent and state in the loss (reference: 99).
    pub k_hat: usize,
    /// Add the observed edge to the sums, as the reference code does.
    pub include_observed: bool,
    /// The eps of log(eps + flow), in units of the reward. The CFlowNets reference adds 1.0
    /// to sums of M = K_hat + 1 raw flows and to M R, which in this loss's form is eps = 1/M
    /// (0.01 at its M = 100; `macfn_flow::LossConfig::eps`); with this config's M = 16 and
    /// two agents the reference's equivalent would be 1/256. 0.01 here: with 1.0, flows below
    /// about 1 are matched only loosely, and most of robot-navigation-sparse's rewards are
    /// below 1 (both measured: BENCHMARKS.md, "Learning at a tiny budget").
    pub eps: f32,
    /// How the loss estimates inflows: `InverseParents` (the paper: inverse-network parents at
    /// K_hat uniform actions), `ObservedEdge` (the exact parent, the edge taken; flow
    /// matching on the tree of action sequences); see `macfn_flow::loss` and BENCHMARKS.md for
    /// what each gives: `ObservedEdge` samples in proportion to R and learns food collection,
    /// the paper's keeps the stronger greedy policy on robot-navigation-sparse.
    pub inflow: macfn_flow::Inflow,
    /// What the flows are trained on: `FlowMatching` (the paper's, with `inflow`) or
    /// `TrajectoryBalance` (whole episodes, the flows normalised over the box as policies, log Z
    /// fitted to each minibatch; `macfn_flow::loss::trajectory_balance_loss`; the reward must
    /// come at the last step, and `inflow` is unused). BENCHMARKS.md compares them.
    pub objective: macfn_flow::Objective,
    /// Inverse-network updates on all data before the first flow update.
    pub inverse_pretrain_updates: usize,
    /// Seed of initialisation, minibatches and loss samples.
    pub seed: u64,
    /// Episodes kept for replay (the newest); 0 keeps everything.
    pub replay_episodes: usize,
    /// The reward temperature beta: the flows are trained on R^beta (sign kept), so an exact
    /// sampler draws episodes in proportion to R^beta; `eps` is in units of R, so the loss
    /// uses eps^beta. The returns reported (bags, summaries, the greedy tests) stay R. 1: the
    /// paper's R. Must be finite and > 0.
    pub reward_temperature: f32,
}

impl Default for TrainConfig {
    fn default() -> Self {
        Self {
            hidden: vec![64, 64],
            inverse_hidden: vec![64, 64, 64],
            lr: 1e-3,
            inverse_lr: 1e-3,
            batch_episodes: 16,
            k_hat: 15,
            include_observed: true,
            eps: 0.01,
            inflow: macfn_flow::Inflow::InverseParents,
            objective: macfn_flow::Objective::FlowMatching,
            inverse_pretrain_updates: 200,
            seed: 0,
            replay_episodes: 0,
            reward_temperature: 1.0,
        }
    }
}
