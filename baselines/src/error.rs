//! Error type of the baselines crate: every message carries the offending values.

/// Errors from configurations, replay data, learners and policy files.
#[derive(Debug, thiserror::Error)]
pub enum Error {
    /// A configuration or task value that cannot work.
    #[error("invalid baseline configuration: {setting}: {problem}")]
    Config {
        /// The setting's name as the TOML file or the task spells it (`lr`, `cem`, `obs_scale`, ...).
        setting: &'static str,
        /// What is wrong with its value.
        problem: String,
    },
    /// A method or settings-family name that is not one of the known ones.
    #[error("unknown {what} {name:?} ({known})")]
    UnknownName {
        /// What was named (`method`, `settings family`).
        what: &'static str,
        /// The name given.
        name: String,
        /// The names known.
        known: &'static str,
    },
    /// An agent index past the task's agents.
    #[error("agent {agent} out of range (the task has {agents})")]
    NoAgent {
        /// The index asked for.
        agent: usize,
        /// The task's agents.
        agents: usize,
    },
    /// A configuration file that does not parse.
    #[error("baseline configuration {path}: {reason}")]
    ConfigFile {
        /// Where it came from.
        path: String,
        /// The parser's message.
        reason: String,
    },
    /// An episode whose global states are not one per state of the episode.
    #[error("episode: {transitions} transitions need {} global states, got {states}", transitions + 1)]
    States {
        /// Transitions of the episode.
        transitions: usize,
        /// Global states given.
        states: usize,
    },
    /// A global state of the wrong width or with a non-finite value.
    #[error("episode: the global state at t={t} is not {dim} finite values: {values:?}")]
    State {
        /// Its step.
        t: usize,
        /// The state width.
        dim: usize,
        /// What it holds.
        values: Vec<f32>,
    },
    /// An episode of another number of agents than the learner's.
    #[error("episode: {got} agents, the learner has {agents}")]
    Agents {
        /// The learner's agents.
        agents: usize,
        /// The episode's.
        got: usize,
    },
    /// Training asked for before the replay holds a transition.
    #[error("replay buffer is empty: add episodes before training")]
    EmptyReplay,
    /// A policy file of another kind than the one read.
    #[error("policy file of kind {found:?}, not {expected:?}")]
    WrongKind {
        /// The kind asked for.
        expected: &'static str,
        /// The file's "kind" metadata value.
        found: String,
    },
    /// A policy file whose kind does not fit the method it names.
    #[error("policy file kind {kind:?} does not fit method {method:?}")]
    KindOfMethod {
        /// The file's kind.
        kind: &'static str,
        /// The file's method.
        method: crate::config::Method,
    },
    /// A policy file's observation divisors.
    #[error("policy file: obs_scale {scale:?}: need obs_dim = {obs_dim} finite divisors > 0, or none")]
    ObsScale {
        /// The file's obs_dim.
        obs_dim: usize,
        /// The divisors.
        scale: Vec<f32>,
    },
    /// A policy file whose network has a zero width or no hidden layer.
    #[error("policy file: obs_dim {obs_dim}, act_dim {act_dim}, hidden {hidden:?}: no zero widths allowed")]
    Widths {
        /// Observation width.
        obs_dim: usize,
        /// Action width.
        act_dim: usize,
        /// Hidden widths.
        hidden: Vec<usize>,
    },
    /// A policy file's exploration noise.
    #[error("policy file: explore std {std} must be finite and >= 0")]
    ExploreStd {
        /// The standard deviation.
        std: f32,
    },
    /// A utility file's CEM settings.
    #[error("policy file: cem {cem:?}: need 2 <= elites <= samples <= 65536 and iterations >= 1")]
    Cem {
        /// The settings.
        cem: crate::config::CemConfig,
    },
    /// A learner checkpoint that is truncated, damaged or not one.
    #[error("baseline checkpoint: {part}: {problem}")]
    Checkpoint {
        /// The part that is wrong (`file`, `metadata field "config"`, `tensor "critic0.w0"`, ...).
        part: String,
        /// What is wrong with it.
        problem: String,
    },
    /// A flow policy file, or a flow-policy check, failed.
    #[error(transparent)]
    Flow(#[from] macfn_flow::Error),
    // A policy of another task, agent or dimensions is the flow crate's
    // `PolicyMismatch` (through `Flow`): one wording for every kind of policy file.
}

/// Result with the crate's [`Error`].
pub type Result<T> = std::result::Result<T, Error>;
