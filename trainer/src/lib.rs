//! Centralised MACFN training (the trainer's half of CTDE), with no ROS inside:
//! bags -> [`dataset`] -> [`Trainer`] updates (flow matching over all agents with
//! the product decomposition, in `macfn-flow`) -> per-agent weights files and
//! metrics. The baselines (`macfn-baselines`) train in the same round loop through
//! [`BaselineTrainer`]; [`RoundLearner`] is what the loop needs of either. The ROS side
//! (receiving bags, publishing weights) is `macfn train`
//! in `nodes/`.

pub mod bag_files;
pub mod baseline;
pub mod config;
pub mod dataset;
pub mod diversity;
pub mod learn;
pub mod methods;
pub mod metrics;
pub mod plot;
pub mod rounds;
pub mod terminal;
pub mod trainer;

pub use bag_files::BagFiles;
pub use baseline::BaselineTrainer;
pub use config::TrainConfig;
pub use learn::RoundLearner;
pub use trainer::{ParentOracle, RoundStats, Trainer};

/// Errors of the trainer; messages carry the values.
#[derive(Debug, thiserror::Error)]
pub enum Error {
    #[error("no complete episodes to train on ({0})")]
    NoEpisodes(String),
    #[error("dataset does not fit the trainer: {0}")]
    Mismatch(String),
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
    External { what: &'static str, source: crate::rounds::External },
    #[error("{path}: {source}")]
    Io { path: String, source: std::io::Error },
}

pub type Result<T> = std::result::Result<T, Error>;

/// Writes `bytes` to `path` through a temporary file and a rename, so a reader
/// never sees a half-written file.
pub fn write_atomic(path: &std::path::Path, bytes: &[u8]) -> Result<()> {
    let io = |source| Error::Io { path: path.display().to_string(), source };
    let tmp = path.with_extension(format!("{}.tmp", path.extension().and_then(|e| e.to_str()).unwrap_or("")));
    std::fs::write(&tmp, bytes).map_err(io)?;
    std::fs::rename(&tmp, path).map_err(io)
}

/// Writes policy files as the agents load them, `<dir>/<folder>/agent_<i>.safetensors` for the
/// i-th of `files`, each atomically (`folder`: `weights`, or `untrained` for a fresh run's
/// networks before any update); returns their paths and bytes.
pub(crate) fn write_policy_files(dir: &std::path::Path, folder: &str, files: impl IntoIterator<Item = Vec<u8>>) -> Result<Vec<(std::path::PathBuf, Vec<u8>)>> {
    let folder = dir.join(folder);
    std::fs::create_dir_all(&folder).map_err(|source| Error::Io { path: folder.display().to_string(), source })?;
    files
        .into_iter()
        .enumerate()
        .map(|(i, bytes)| {
            let path = folder.join(format!("agent_{i}.safetensors"));
            write_atomic(&path, &bytes)?;
            Ok((path, bytes))
        })
        .collect()
}
