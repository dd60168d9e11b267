//! Error type of the trainer crate; messages carry the values.

/// Errors of the trainer; messages carry the values.
#[derive(Debug, thiserror::Error)]
pub enum Error {
    #[error("no complete episodes to train on ({0})")]
    NoEpisodes(String),
    #[error("the bags are of another task than the trainer's ({task}): {field} is {bags} in the bags, {trainer} in the trainer")]
    TaskMismatch { task: String, field: &'static str, bags: String, trainer: String },
    #[error("{bag}: episode {episode}: {source}")]
    Episode { bag: String, episode: u64, source: macfn_baselines::Error },
    #[error("{what} does not serialise: {detail}")]
    Serialise { what: &'static str, detail: String },
    #[error("training diverged at update {update}: {what}")]
    Diverged { update: u64, what: String },
    #[error(transparent)]
    Flow(#[from] macfn_flow::Error),
    #[error(transparent)]
    Baseline(#[from] macfn_baselines::Error),
    #[error(transparent)]
    Bags(#[from] macfn_bags::Error),
    #[error("settings {file}: {detail}")]
    Settings { file: String, detail: String },
    #[error("plotting {path}: {detail}")]
    Plot { path: String, detail: String },
    #[error("cannot resume from {path}: {detail}")]
    Resume { path: String, detail: String },
    #[error("{path}: {detail}")]
    Csv { path: String, detail: String },
    #[error("{what}: {source}")]
    External { what: &'static str, source: External },
    #[error("{path}: {source}")]
    Io { path: String, source: std::io::Error },
}

pub type Result<T> = std::result::Result<T, Error>;

/// An error of the world outside the round loop (the ROS side, the in-process world), carried through it.
pub type External = Box<dyn std::error::Error + Send + Sync>;
