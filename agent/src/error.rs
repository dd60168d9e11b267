//! Error type of the agent crate: every message carries the offending values.

/// Errors of policy files and of an agent's set-up.
#[derive(Debug, thiserror::Error)]
pub enum Error {
    /// The policy file names a kind this build cannot run.
    #[error("policy file kind {found:?} is not one this build runs ({})", crate::policy::KINDS.join(", "))]
    UnknownKind {
        /// The "kind" metadata value.
        found: String,
    },
    /// A policy whose action box is not the task's.
    #[error("policy action box {policy_low:?}..{policy_high:?} differs from the task's {task_low:?}..{task_high:?}")]
    ActionBox {
        /// The policy's lower corner.
        policy_low: Vec<f32>,
        /// The policy's upper corner.
        policy_high: Vec<f32>,
        /// The task's lower corner.
        task_low: Vec<f64>,
        /// The task's upper corner.
        task_high: Vec<f64>,
    },
    /// An agent id the task does not have.
    #[error("agent id {id} does not exist in task {task} with {agents} agents (ids 0..{agents})")]
    NoSuchAgent {
        /// The id asked for.
        id: usize,
        /// The task's name.
        task: String,
        /// Its number of agents.
        agents: usize,
    },
    /// A setting that cannot work.
    #[error("{setting} must be at least 1, got 0")]
    Zero {
        /// Which setting.
        setting: &'static str,
    },
    /// A flow policy file, or a decision of a flow policy, failed.
    #[error(transparent)]
    Flow(#[from] macfn_flow::Error),
    /// A baseline policy file, or a decision of a baseline policy, failed.
    #[error(transparent)]
    Baseline(#[from] macfn_baselines::Error),
}

/// Result with the crate's [`Error`].
pub type Result<T> = std::result::Result<T, Error>;
