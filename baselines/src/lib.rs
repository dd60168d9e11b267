//! The paper's baselines (Luo et al. 2024, Section 5; run there on the FACMAC code,
//! oxwhirl/facmac): IDDPG, MADDPG, COVDN, COMIX and FACMAC, on the flow crate's MLPs and Adam.
//! No ROS, no I/O: episodes in, policy files out.
//!
//! - [`config`]: [`BaselineConfig`] (one TOML per method in `baselines/configs/`, values cited
//!   against the reference), [`Method`], [`config::CemConfig`], [`config::QmixConfig`],
//!   [`config::ExplorationConfig`].
//! - [`nets`]: [`nets::Actor`] (tanh into the box), [`nets::QNet`] (critics, utilities),
//!   [`nets::input_grad`] (dQ/da), [`nets::soft_update`].
//! - [`mixer`]: VDN and the monotonic QMIX mixer with hypernetworks, forward and backward.
//! - [`cem`]: the cross-entropy method over Q_i.
//! - [`replay`]: transitions (s, o, a, r, s', o', done) from `EpisodeData` + global states.
//! - [`learner`]: [`BaselineLearner`] (`add_episode`, `train(updates)`, `policy(agent)`).
//! - [`policy`] + [`weights`]: [`ActorPolicy`] and [`UtilityPolicy`], what an agent runs, and
//!   their policy files (kinds [`KIND_ACTOR`], [`KIND_UTILITY`]).
pub mod cem;
pub mod config;
pub mod error;
pub mod learner;
pub mod mixer;
pub mod nets;
pub mod policy;
pub mod replay;
#[cfg(test)]
mod testing;
pub mod weights;

pub use config::{BaselineConfig, Family, Method};
pub use error::{Error, Result};
pub use learner::{checkpoint_method, BaselineLearner, Probe, TaskSpec, TrainStats};
pub use policy::{ActorPolicy, BaselineMeta, BaselinePolicy, Explore, UtilityPolicy, KIND_ACTOR, KIND_UTILITY};
