//! ROS-free Rust twins of some of the bridge's tasks (`sim_bridge/macfn_bridge/envs`), and the
//! round loop's in-process world over them: what must run many thousands of episodes without
//! DDS (the learning checks, the tuning examples, exact targets by Monte Carlo).
//!
//! - [`sim`]: the [`Sim`] trait and [`rollout`]; the twins [`nav`] (point-robot,
//!   robot-navigation-sparse), [`modes`], [`mpe`] (food collection, predator-prey), each the
//!   bridge's task step for step (the tests pin each against numbers the Python env produces).
//! - [`registry`]: the twin of an announced task, and its parent oracle.
//! - [`world`]: [`SimWorld`], a twin in lockstep with the agents' own core, recorded into
//!   rosbag2 MCAP by the recorder's core: the `Collect` and `Deploy` of the round loop.
//! - [`offline`]: the round loop in that world (`offline::train`), evaluation, and the
//!   measures of reward-proportional sampling.
//!
//! ```
//! use macfn_sims::{offline::{self, Budget, Learn}, Nav};
//! use macfn_trainer::TrainConfig;
//!
//! let dir = std::env::temp_dir().join(format!("macfn-sims-doc-{}", std::process::id()));
//! let budget = Budget { rounds: 1, episodes: 4, first: None, updates: 2, eval: 2, k: 16 };
//! let cfg = TrainConfig { hidden: vec![16], inverse_hidden: vec![16], ..TrainConfig::default() };
//! let out = offline::train(&Nav::new(2), &Learn::macfn(cfg), &budget, &dir, |_| ()).unwrap();
//! assert_eq!(out.summary.updates, 2);
//! assert_eq!(out.policies.len(), 2);
//! # std::fs::remove_dir_all(&dir).ok();
//! ```

pub mod error;
pub mod modes;
pub mod mpe;
pub mod nav;
pub mod offline;
pub mod registry;
pub mod sim;
pub mod world;

pub use error::{Error, Result};
pub use macfn_trainer::ParentOracle;
pub use modes::Modes;
pub use mpe::{FoodCollection, PredatorPrey};
pub use nav::Nav;
pub use registry::{parent_oracle, twin};
pub use sim::{rollout, uniform, Rollout, Sim, SimClone};
pub use world::{AgentOptions, SimWorld};

#[cfg(test)]
mod tests;
