//! The paper's comparison as grids of independent runs, with no ROS inside:
//!
//! grid file (`experiments/*.toml`) -> [`grid::Grid`] (validated) -> [`grid::RunSpec`] per
//! task x N x method x seed -> one `macfn launch` per run in its own run directory, ROS
//! domain and namespace ([`runner`], resumable) or a job list for an existing scheduler
//! ([`export`]) -> the run directories' `rounds.csv` and `summary.json` -> [`report`]:
//! tables in the form of the paper's Tables 1 and 2, curves against environment steps
//! with std bands ([`bands`]), MACFN's flow-sampled trajectories from its bags
//! ([`trajectories`]), the raw CSV; runs made again against the committed ones ([`reproduce`]).
//!
//! The binary (`macfn experiment`, in `nodes/`) parses the command line, reads the
//! environment once and calls in here.

pub mod bands;
pub mod export;
pub mod grid;
pub mod paper;
pub mod report;
pub mod reproduce;
pub mod runner;
pub mod settings;
pub mod stats;
pub mod trajectories;

/// Errors of the experiment tools; messages carry the file and the values.
#[derive(Debug, thiserror::Error)]
pub enum Error {
    /// A grid file that cannot be used (`key` names the offending key).
    #[error("{path}: {detail}")]
    Grid { path: String, detail: String },
    /// A run directory that cannot be resumed or read as the grid says.
    #[error("run {run} ({dir}): {detail}")]
    Run { run: String, dir: String, detail: String },
    /// (The I/O error is in the message, not a `source`: shown once, not twice, by anyhow's chain.)
    #[error("{path}: {err}")]
    Io { path: String, err: std::io::Error },
    #[error("{path}: {detail}")]
    Parse { path: String, detail: String },
    #[error("plotting {path}: {detail}")]
    Plot { path: String, detail: String },
    #[error(transparent)]
    Trainer(#[from] macfn_trainer::Error),
}

pub type Result<T> = std::result::Result<T, Error>;

/// An I/O error naming `path`.
pub(crate) fn io_err(path: &std::path::Path) -> impl FnOnce(std::io::Error) -> Error + '_ {
    move |err| Error::Io { path: path.display().to_string(), err }
}

/// The repository root, where the tests read the real launch files and configs.
#[cfg(test)]
pub(crate) fn test_root() -> &'static std::path::Path {
    std::path::Path::new(concat!(env!("CARGO_MANIFEST_DIR"), "/.."))
}
