//! Centralised MACFN training (the trainer's half of CTDE), with no ROS inside:
//! bags -> [`dataset`] -> [`Trainer`] updates (flow matching over all agents with
//! the product decomposition, in `macfn-flow`) -> per-agent weights files and
//! metrics. The baselines (`macfn-baselines`) train in the same round loop through
//! [`BaselineTrainer`]; [`RoundLearner`] is what the loop needs of either. The ROS side
//! (receiving bags, publishing weights) is `macfn train`
//! in `nodes/`.
//!
//! The main path: recorded bags in, policy files out, through the round loop (here over
//! [`BagFiles`], the world of offline training; the ROS loop and the in-process world run the
//! same [`rounds::run_rounds`]).
//!
//! ```
//! use macfn_bags::testing::{SyntheticEpisode, SyntheticRun};
//! use macfn_msgs::{contract::Contract, Task};
//! use macfn_trainer::{methods::{self, Settings}, rounds::{run_rounds, LoopConfig, Outcome, Quiet}, BagFiles, TrainConfig};
//!
//! let dir = std::env::temp_dir().join(format!("macfn-trainer-doc-{}", std::process::id()));
//! std::fs::create_dir_all(&dir).unwrap();
//! let bag = dir.join("run_000.mcap");
//! let run = SyntheticRun::new(2, vec![SyntheticEpisode::complete(4); 8]);
//! run.write(&bag).unwrap();
//! // MACFN with small networks (any method of `methods::METHODS` opens the same way).
//! let cfg = TrainConfig { hidden: vec![16], inverse_hidden: vec![16], ..TrainConfig::default() };
//! let task = Task::try_from(run.task.clone()).unwrap();
//! let (mut learner, resumed) = Settings::Macfn(cfg).open(task, 0, &dir.join("run")).unwrap();
//! assert_eq!(learner.method(), methods::method("macfn").unwrap().name);
//! let config = LoopConfig {
//!     rounds: 1, episodes_per_round: 0, first_round_episodes: None, updates_per_round: Some(5),
//!     eval_episodes: 0, eval_every: 0, distinct_threshold: None, valid_return: None,
//!     contract: Contract::default(),
//! };
//! let Outcome::Finished(summary) = run_rounds(learner.as_mut(), resumed, &config, &mut BagFiles::new(vec![bag]), &mut Quiet).unwrap() else { panic!() };
//! assert_eq!((summary.updates, summary.episodes_seen), (5, 8));
//! // The policy files the agents load: `weights/agent_<i>.safetensors`.
//! let bytes = std::fs::read(&summary.weights[1]).unwrap();
//! assert_eq!(macfn_flow::Policy::from_bytes(&bytes).unwrap().header().version, 5);
//! # std::fs::remove_dir_all(&dir).ok();
//! ```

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
