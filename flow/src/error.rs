//! Error type of the flow crate: every message carries the offending values.

/// Errors from the flow mathematics, policy files and checkpoints.
#[derive(Debug, thiserror::Error)]
pub enum Error {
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
    /// An action box with low > high or non-finite bounds.
    #[error("action box dimension {index}: low {low} and high {high} do not form a finite interval")]
    BadBox {
        /// Dimension.
        index: usize,
        /// Lower bound.
        low: f32,
        /// Upper bound.
        high: f32,
    },
    /// A configuration value that cannot work.
    #[error("invalid configuration: {0}")]
    Config(String),
    /// An episode that is inconsistent with the agents.
    #[error("episode {episode}: {reason}")]
    Episode {
        /// Index in the batch.
        episode: usize,
        /// What is wrong.
        reason: String,
    },
    /// The bytes are not a safetensors file.
    #[error("not a safetensors file: {0}")]
    NotSafetensors(String),
    /// The `__metadata__` "format" field is missing or different.
    #[error("not a {expected} file: metadata field \"format\" is {found}")]
    WrongFormat {
        /// Format we read.
        expected: &'static str,
        /// What the file says (quoted, or "missing").
        found: String,
    },
    /// The file's format version is not one we read.
    #[error("unknown format_version {found} (this build reads {supported})")]
    FormatVersion {
        /// Version in the file.
        found: String,
        /// Version we support.
        supported: u32,
    },
    /// A metadata field is missing or unparsable.
    #[error("metadata field \"{field}\": {reason} (value {value:?})")]
    Meta {
        /// Field name.
        field: String,
        /// Raw value, empty if missing.
        value: String,
        /// Why it was rejected.
        reason: String,
    },
    /// A tensor named by the format is absent.
    #[error("missing tensor \"{name}\"")]
    MissingTensor {
        /// Tensor name.
        name: String,
    },
    /// A tensor has the wrong shape or dtype.
    #[error("tensor \"{name}\": expected {expected}, got {got}")]
    Tensor {
        /// Tensor name.
        name: String,
        /// Expected shape/dtype.
        expected: String,
        /// Found shape/dtype.
        got: String,
    },
    /// A policy loaded for a different task, agent or dimensions.
    #[error("policy is for {field} {policy}, this node is {field} {node}")]
    PolicyMismatch {
        /// Which field disagrees ("task", "agent", "obs_dim", "act_dim").
        field: &'static str,
        /// Value in the policy.
        policy: String,
        /// Value of the node.
        node: String,
    },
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
