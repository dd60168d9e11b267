//! The baselines' policies, as an agent runs them on its own observation only: a deterministic
//! actor (IDDPG, MADDPG, FACMAC) or a utility acted on by CEM (COVDN, COMIX). `act(obs, explore,
//! rng)`: with `explore` (collection) Gaussian noise on the action, clipped to the box, or
//! uniform actions before `start_steps`; without it (the test return) the noise-free action.
//! Their files are in [`crate::weights`].

use macfn_flow::PolicyHeader;
use rand::Rng;
use serde::{Deserialize, Serialize};

use crate::cem::{cem_actions, normal, CemScratch};
use crate::config::{CemConfig, Method};
use crate::error::Result;
use crate::nets::{Actor, ActorCache, QNet};

/// The "kind" metadata value of a deterministic-actor file.
pub const KIND_ACTOR: &str = "ddpg-actor";
/// The "kind" metadata value of a CEM-utility file.
pub const KIND_UTILITY: &str = "cem-utility";

/// How a baseline policy explores in `Mode::Sample`.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Explore {
    /// a + std * (high - low) / 2 * N(0, 1) per dimension, clipped to the box.
    Gaussian {
        /// Standard deviation in units of the box's half-width.
        std: f32,
    },
    /// Uniform random actions (the first `start_steps` environment steps).
    Uniform,
}

/// Everything about a baseline policy besides its weights (the file's `__metadata__`): the
/// header every policy file has, and the baselines' own fields.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct BaselineMeta {
    /// Task, agent, dimensions, box, widths, version.
    pub header: PolicyHeader,
    /// The method that trained it.
    pub method: Method,
    /// Exploration in collection.
    pub explore: Explore,
    /// Divisor of each observation dimension before the network (empty = none).
    pub obs_scale: Vec<f32>,
}

/// A deterministic actor mu_i(o_i).
#[derive(Debug, Clone, PartialEq)]
pub struct ActorPolicy {
    /// Metadata.
    pub meta: BaselineMeta,
    /// The network.
    pub actor: Actor,
}

/// A utility Q_i(o_i, a_i) maximised by CEM.
#[derive(Debug, Clone, PartialEq)]
pub struct UtilityPolicy {
    /// Metadata.
    pub meta: BaselineMeta,
    /// The network.
    pub q: QNet,
    /// CEM settings.
    pub cem: CemConfig,
}

/// Noise (or a uniform draw) on `a` in place, clipped to the box.
pub(crate) fn explore(a: &mut [f32], low: &[f32], high: &[f32], how: Explore, rng: &mut impl Rng) {
    for (k, v) in a.iter_mut().enumerate() {
        let (l, h) = (low[k], high[k]);
        *v = match how {
            Explore::Gaussian { std } => (*v + std * 0.5 * (h - l) * normal(rng)).clamp(l, h),
            Explore::Uniform => rng.gen_range(l..=h),
        };
    }
}

impl BaselineMeta {
    /// The network's input: `obs` checked, then divided by `obs_scale`.
    fn input(&self, obs: &[f32]) -> Result<Vec<f32>> {
        self.header.check_observation(obs)?;
        Ok(if self.obs_scale.is_empty() { obs.to_vec() } else { obs.iter().zip(&self.obs_scale).map(|(x, d)| x / d).collect() })
    }
}

impl ActorPolicy {
    /// The action for `obs`; with `explore` the metadata's exploration is applied.
    pub fn act(&self, obs: &[f32], explore_now: bool, rng: &mut impl Rng) -> Result<Vec<f32>> {
        let x = self.meta.input(obs)?;
        let mut a = self.actor.forward(&x, &mut ActorCache::default()).to_vec();
        if explore_now {
            explore(&mut a, &self.meta.header.action_low, &self.meta.header.action_high, self.meta.explore, rng);
        }
        Ok(a)
    }
}

impl UtilityPolicy {
    /// The CEM action for `obs`; with `explore` the metadata's exploration is applied.
    pub fn act(&self, obs: &[f32], explore_now: bool, rng: &mut impl Rng) -> Result<Vec<f32>> {
        let x = self.meta.input(obs)?;
        let h = &self.meta.header;
        let mut a = cem_actions(&self.q, &x, &h.action_low, &h.action_high, &self.cem, 1, rng, &mut CemScratch::default());
        if explore_now {
            explore(&mut a, &h.action_low, &h.action_high, self.meta.explore, rng);
        }
        Ok(a)
    }
}

/// A baseline's policy, of either kind.
#[derive(Debug, Clone, PartialEq)]
pub enum BaselinePolicy {
    /// Deterministic actor (IDDPG, MADDPG, FACMAC).
    Actor(ActorPolicy),
    /// CEM over a utility (COVDN, COMIX).
    Utility(UtilityPolicy),
}

impl BaselinePolicy {
    /// The metadata.
    pub fn meta(&self) -> &BaselineMeta {
        match self {
            BaselinePolicy::Actor(p) => &p.meta,
            BaselinePolicy::Utility(p) => &p.meta,
        }
    }

    /// [`KIND_ACTOR`] or [`KIND_UTILITY`].
    pub fn kind(&self) -> &'static str {
        match self {
            BaselinePolicy::Actor(_) => KIND_ACTOR,
            BaselinePolicy::Utility(_) => KIND_UTILITY,
        }
    }

    /// The action for `obs`; with `explore` the metadata's exploration is applied.
    pub fn act(&self, obs: &[f32], explore_now: bool, rng: &mut impl Rng) -> Result<Vec<f32>> {
        match self {
            BaselinePolicy::Actor(p) => p.act(obs, explore_now, rng),
            BaselinePolicy::Utility(p) => p.act(obs, explore_now, rng),
        }
    }
}
