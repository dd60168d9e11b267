//! Error type of the msgs crate.

/// Errors of this crate; messages carry the offending values.
#[derive(Debug, thiserror::Error)]
pub enum Error {
    #[error("CDR decoding of {type_name} failed: {detail}")]
    Cdr { type_name: &'static str, detail: String },
    #[error("CDR payload of {len} bytes is too short for the 4-byte encapsulation header")]
    ShortPayload { len: usize },
    #[error("unsupported CDR encapsulation {0:02x?} (expected little- or big-endian plain CDR)")]
    Encapsulation([u8; 2]),
    #[error("JSON payload on {topic} is not a valid {what}: {detail}")]
    Json { topic: String, what: &'static str, detail: String },
    #[error("task {task}: {detail}")]
    Task { task: String, detail: String },
    #[error("topic contract: {0}")]
    Contract(String),
}

pub type Result<T> = std::result::Result<T, Error>;
