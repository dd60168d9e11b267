//! Error type of the baselines crate: every message carries the offending values.

/// Errors from configurations, replay data, learners and policy files.
#[derive(Debug, thiserror::Error)]
pub enum Error {
    /// A configuration value that cannot work.
    #[error("invalid baseline configuration: {0}")]
    Config(String),
    /// A configuration file that does not parse.
    #[error("baseline configuration {path}: {reason}")]
    ConfigFile {
        /// Where it came from.
        path: String,
        /// The parser's message.
        reason: String,
    },
    /// An episode that does not fit the agents or the state.
    #[error("episode: {0}")]
    Episode(String),
    /// A slice had the wrong length.
    #[error("{what}: expected length {expected}, got {got}")]
    Length {
        /// What was measured.
        what: String,
        /// Expected length.
        expected: usize,
        /// Actual length.
        got: usize,
    },
    /// An input held NaN or an infinity.
    #[error("{what}: value {value} at index {index} is not finite")]
    NonFinite {
        /// Which input.
        what: String,
        /// Index of the first bad value.
        index: usize,
        /// The bad value.
        value: f32,
    },
    /// Training asked for before the replay holds a transition.
    #[error("replay buffer is empty: add episodes before training")]
    EmptyReplay,
    /// The policy file names a kind this build cannot run.
    #[error("policy file kind {found:?} is not one this build runs (flow, {actor}, {utility})", actor = crate::policy::KIND_ACTOR, utility = crate::policy::KIND_UTILITY)]
    UnknownKind {
        /// The "kind" metadata value.
        found: String,
    },
    /// A baseline policy file that is malformed (metadata or tensors).
    #[error("policy file: {0}")]
    File(String),
    /// A learner checkpoint that is truncated, damaged or not one.
    #[error("baseline checkpoint: {0}")]
    Checkpoint(String),
    /// A flow policy file, or a flow-policy check, failed.
    #[error(transparent)]
    Flow(#[from] macfn_flow::Error),
    // A policy of another task, agent or dimensions is the flow crate's
    // `PolicyMismatch` (through `Flow`): one wording for every kind of policy file.
}

/// Result with the crate's [`Error`].
pub type Result<T> = std::result::Result<T, Error>;

/// Error unless `got == expected`.
pub(crate) fn check_len(what: &str, expected: usize, got: usize) -> Result<()> {
    if expected == got {
        Ok(())
    } else {
        Err(Error::Length { what: what.to_string(), expected, got })
    }
}

/// Error at the first non-finite value.
pub(crate) fn check_finite(what: &str, xs: &[f32]) -> Result<()> {
    match xs.iter().position(|x| !x.is_finite()) {
        None => Ok(()),
        Some(index) => Err(Error::NonFinite { what: what.to_string(), index, value: xs[index] }),
    }
}
