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
pub mod error;
pub mod files;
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
pub use error::{Error, Result};
pub use files::write_atomic;
pub use learn::RoundLearner;
pub use trainer::{ParentOracle, RoundStats, Trainer};
