//! Hyperparameters of the five baselines: one TOML file per method in `baselines/configs/`,
//! every value cited there against the FACMAC reference code (oxwhirl/facmac,
//! `src/config/algs/<method>_pp.yaml`, and `configs/mamujoco/` against its `*_mamujoco.yaml`:
//! [`Family`]); [`BaselineConfig::reference_in`] embeds those files.

use serde::{Deserialize, Serialize};

use crate::error::{Error, Result};

/// Which baseline.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Method {
    /// Independent DDPG: actor mu_i(o_i), critic Q_i(o_i, a_i), team reward.
    Iddpg,
    /// MADDPG: actors mu_i(o_i), one centralised critic Q(s, a_1..a_N).
    Maddpg,
    /// Utilities Q_i(o_i, a_i) summed (VDN), actions by CEM.
    Covdn,
    /// Utilities mixed by QMIX, actions by CEM.
    Comix,
    /// Utilities mixed by QMIX, actors trained through the mixer.
    Facmac,
}

impl Method {
    /// All five, in the order of the paper's tables.
    pub const ALL: [Method; 5] = [Method::Iddpg, Method::Maddpg, Method::Covdn, Method::Comix, Method::Facmac];

    /// The lower-case name (file names, metadata).
    pub fn name(self) -> &'static str {
        match self {
            Method::Iddpg => "iddpg",
            Method::Maddpg => "maddpg",
            Method::Covdn => "covdn",
            Method::Comix => "comix",
            Method::Facmac => "facmac",
        }
    }

    /// Whether the deployed policy is a deterministic actor (else a CEM utility).
    pub fn has_actor(self) -> bool {
        matches!(self, Method::Iddpg | Method::Maddpg | Method::Facmac)
    }

    /// Whether the method mixes with QMIX.
    pub fn uses_qmix(self) -> bool {
        matches!(self, Method::Comix | Method::Facmac)
    }
}

impl std::str::FromStr for Method {
    type Err = Error;
    fn from_str(s: &str) -> Result<Self> {
        Method::ALL.into_iter().find(|m| m.name() == s).ok_or_else(|| Error::UnknownName {
            what: "method",
            name: s.into(),
            known: "iddpg, maddpg, covdn, comix, facmac",
        })
    }
}

/// The cross-entropy method over Q_i(o, .) (reference `CQMixMAC.cem_sampling`): `samples`
/// pre-tanh actions from N(mu, std) starting at N(0, 1), Q at tanh of them, the `elites`
/// best refit mu and std (unbiased), `iterations` rounds; the best sample of the last round wins.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct CemConfig {
    /// Samples per round (reference N = 64).
    pub samples: usize,
    /// Elites that refit the distribution (reference Ne = 6).
    pub elites: usize,
    /// Rounds (reference maxits = 2).
    pub iterations: usize,
}

/// The QMIX mixer's sizes (reference `modules/mixers/qmix.py`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct QmixConfig {
    /// Mixing embedding E (`mixing_embed_dim`).
    pub embed_dim: usize,
    /// 1: hyper_w_1 and hyper_w_final are linear; 2: Linear-ReLU-Linear (`hypernet_layers`).
    pub hypernet_layers: usize,
    /// Hidden width of two-layer hypernetworks (`hypernet_embed`).
    pub hypernet_embed: usize,
}

/// Gaussian exploration on the action while collecting (reference `exploration_mode:
/// "gaussian"`): a <- clip(a + act_noise * (high - low) / 2 * N(0, 1)), the scale annealed
/// linearly from `act_noise` to `act_noise_final` over `anneal_steps` environment steps;
/// uniform random actions for the first `start_steps` environment steps.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ExplorationConfig {
    /// Standard deviation at the start, in units of the box's half-width.
    pub act_noise: f32,
    /// Standard deviation after `anneal_steps`.
    pub act_noise_final: f32,
    /// Environment steps of the linear anneal (0: constant `act_noise`).
    pub anneal_steps: u64,
    /// Environment steps of uniform random actions before the policy acts.
    pub start_steps: u64,
}

impl ExplorationConfig {
    /// Noise scale after `env_steps` environment steps.
    pub fn noise_at(&self, env_steps: u64) -> f32 {
        if self.anneal_steps == 0 || env_steps >= self.anneal_steps {
            return if self.anneal_steps == 0 { self.act_noise } else { self.act_noise_final };
        }
        let f = env_steps as f32 / self.anneal_steps as f32;
        self.act_noise + f * (self.act_noise_final - self.act_noise)
    }
}

/// Everything that defines a baseline learner besides the task.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct BaselineConfig {
    /// Which baseline.
    pub method: Method,
    /// Adam learning rate of the actors (IDDPG, MADDPG, FACMAC) or of utilities + mixer (COVDN, COMIX).
    pub lr: f32,
    /// Adam learning rate of the critics + mixer (actor-critic methods; unused by COVDN, COMIX).
    pub critic_lr: f32,
    /// Adam epsilon.
    pub adam_eps: f32,
    /// Discount gamma of the TD target r + gamma (1 - done) Q'.
    pub gamma: f32,
    /// Soft target update theta' <- (1 - tau) theta' + tau theta after every update.
    pub tau: f32,
    /// Global L2 norm each optimiser's gradient is clipped to (actors together; critics + mixer together).
    pub grad_norm_clip: f32,
    /// Batch: this many episodes' worth of transitions (batch_episodes * T), drawn uniformly.
    pub batch_episodes: usize,
    /// Replay capacity in episodes (buffer_episodes * T transitions, oldest dropped first).
    pub buffer_episodes: usize,
    /// Updates per collected episode (the loop's update ratio).
    pub updates_per_episode: usize,
    /// Hidden widths of every actor, critic and utility MLP.
    pub hidden: Vec<usize>,
    /// Weight of the actor's action regulariser mean(tanh(z)^2).
    pub actor_reg: f32,
    /// Weight of a regulariser mean(z^2) on the actors' pre-tanh outputs (0 = off, the
    /// reference's choice; README, Credibility: keeps the actors out of tanh saturation).
    #[serde(default)]
    pub actor_reg_pre_tanh: f32,
    /// One critic Q(o_i, a_i) for every agent, fitted on every agent's transitions (IDDPG,
    /// FACMAC; needs agents of one width), as the reference's `critics/facmac.py` (shared, no
    /// agent id). The critic is not deployed, so execution stays decentralised. Off when
    /// absent: one critic per agent. Written into a run's copy only when on.
    #[serde(default, skip_serializing_if = "is_false")]
    pub shared_critic: bool,
    /// Exploration while collecting.
    pub exploration: ExplorationConfig,
    /// CEM settings (COVDN, COMIX).
    pub cem: Option<CemConfig>,
    /// QMIX mixer sizes (COMIX, FACMAC).
    pub qmix: Option<QmixConfig>,
}

fn is_false(b: &bool) -> bool {
    !*b
}

/// Which of the reference's settings families a task belongs to: its `*_pp.yaml` files (the
/// particle environments; also the point robots here) or its `*_mamujoco.yaml` ones.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Family {
    /// `baselines/configs/<method>.toml` (the default).
    Mpe,
    /// `baselines/configs/mamujoco/<method>.toml`.
    Mamujoco,
}

impl Family {
    /// Both, the default first.
    pub const ALL: [Family; 2] = [Family::Mpe, Family::Mamujoco];

    /// The lower-case name (`--baseline-family`).
    pub fn name(self) -> &'static str {
        match self {
            Family::Mpe => "mpe",
            Family::Mamujoco => "mamujoco",
        }
    }
}

impl std::str::FromStr for Family {
    type Err = Error;
    fn from_str(s: &str) -> Result<Self> {
        Family::ALL.into_iter().find(|f| f.name() == s).ok_or_else(|| Error::UnknownName { what: "settings family", name: s.into(), known: "mpe, mamujoco" })
    }
}

impl BaselineConfig {
    /// The path (under `baselines/`) and text of the embedded reference file of `method` in `family`.
    pub fn reference_file(family: Family, method: Method) -> (&'static str, &'static str) {
        macro_rules! file {
            ($p:literal) => {
                ($p, include_str!(concat!("../", $p)))
            };
        }
        match (family, method) {
            (Family::Mpe, Method::Iddpg) => file!("configs/iddpg.toml"),
            (Family::Mpe, Method::Maddpg) => file!("configs/maddpg.toml"),
            (Family::Mpe, Method::Covdn) => file!("configs/covdn.toml"),
            (Family::Mpe, Method::Comix) => file!("configs/comix.toml"),
            (Family::Mpe, Method::Facmac) => file!("configs/facmac.toml"),
            (Family::Mamujoco, Method::Iddpg) => file!("configs/mamujoco/iddpg.toml"),
            (Family::Mamujoco, Method::Maddpg) => file!("configs/mamujoco/maddpg.toml"),
            (Family::Mamujoco, Method::Covdn) => file!("configs/mamujoco/covdn.toml"),
            (Family::Mamujoco, Method::Comix) => file!("configs/mamujoco/comix.toml"),
            (Family::Mamujoco, Method::Facmac) => file!("configs/mamujoco/facmac.toml"),
        }
    }

    /// The reference settings of `method` for the particle tasks (`baselines/configs/<method>.toml`).
    pub fn reference(method: Method) -> Self {
        Self::reference_in(Family::Mpe, method)
    }

    /// The reference settings of `method` in `family`.
    pub fn reference_in(family: Family, method: Method) -> Self {
        let (path, text) = Self::reference_file(family, method);
        // The embedded files are parsed and validated by the tests.
        Self::from_toml(text, path).unwrap_or_else(|e| panic!("embedded {path}: {e}"))
    }

    /// Parse and validate TOML; `path` names the source in errors.
    pub fn from_toml(text: &str, path: &str) -> Result<Self> {
        let c: BaselineConfig = toml::from_str(text).map_err(|e| Error::ConfigFile { path: path.into(), reason: e.to_string() })?;
        c.validate()?;
        Ok(c)
    }

    /// The resolved configuration as TOML (written next to a run's results).
    pub fn to_toml(&self) -> String {
        toml::to_string(self).unwrap_or_default()
    }

    /// Error naming the first value that cannot work.
    pub fn validate(&self) -> Result<()> {
        let bad = |setting: &'static str, m: String| Err(Error::Config { setting, problem: format!("{m} ({})", self.method.name()) });
        for (name, v) in [("lr", self.lr), ("critic_lr", self.critic_lr), ("adam_eps", self.adam_eps), ("grad_norm_clip", self.grad_norm_clip)] {
            if !(v.is_finite() && v > 0.0) {
                return bad(name, format!("{v} must be finite and > 0"));
            }
        }
        if !(0.0..=1.0).contains(&self.gamma) {
            return bad("gamma", format!("{} must be in [0, 1]", self.gamma));
        }
        if !(self.tau > 0.0 && self.tau <= 1.0) {
            return bad("tau", format!("{} must be in (0, 1]", self.tau));
        }
        if self.batch_episodes == 0 || self.buffer_episodes == 0 {
            return bad("batch_episodes", format!("batch_episodes {} and buffer_episodes {} must be >= 1", self.batch_episodes, self.buffer_episodes));
        }
        if self.hidden.is_empty() || self.hidden.contains(&0) {
            return bad("hidden", format!("{:?} needs at least one layer and no zero width", self.hidden));
        }
        let e = &self.exploration;
        let finite = e.act_noise.is_finite()
            && e.act_noise_final.is_finite()
            && self.actor_reg.is_finite()
            && self.actor_reg_pre_tanh.is_finite()
            && self.actor_reg_pre_tanh >= 0.0;
        if !(finite && e.act_noise >= 0.0 && e.act_noise_final >= 0.0) {
            return bad(
                "exploration",
                format!(
                    "act_noise {} / act_noise_final {} must be finite and >= 0, actor_reg {} finite, actor_reg_pre_tanh {} finite and >= 0",
                    e.act_noise, e.act_noise_final, self.actor_reg, self.actor_reg_pre_tanh
                ),
            );
        }
        if self.shared_critic && !matches!(self.method, Method::Iddpg | Method::Facmac) {
            return bad("shared_critic", "applies to IDDPG and FACMAC (per-agent critics that are not deployed)".into());
        }
        let needs_cem = !self.method.has_actor();
        match (&self.cem, needs_cem) {
            (None, true) => return bad("cem", "needs a [cem] table".into()),
            (Some(_), false) => return bad("cem", "has an actor; a [cem] table would be ignored".into()),
            (Some(c), true) if c.samples < 2 || c.elites < 2 || c.elites > c.samples || c.iterations == 0 => {
                return bad("cem", format!("{c:?}: need 2 <= elites <= samples and iterations >= 1"))
            }
            _ => {}
        }
        match (&self.qmix, self.method.uses_qmix()) {
            (None, true) => return bad("qmix", "needs a [qmix] table".into()),
            (Some(_), false) => return bad("qmix", "does not use QMIX; a [qmix] table would be ignored".into()),
            (Some(q), true) if q.embed_dim == 0 || !(1..=2).contains(&q.hypernet_layers) || q.hypernet_embed == 0 => {
                return bad("qmix", format!("{q:?}: need embed_dim >= 1, hypernet_layers 1 or 2, hypernet_embed >= 1"))
            }
            _ => {}
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn every_reference_file_parses_and_round_trips() {
        for (f, m) in Family::ALL.into_iter().flat_map(|f| Method::ALL.map(|m| (f, m))) {
            let c = BaselineConfig::reference_in(f, m);
            assert_eq!(c.method, m);
            assert_eq!(c.lr, 3e-4, "{m:?}: the paper's learning rate");
            let back = BaselineConfig::from_toml(&c.to_toml(), "round trip").unwrap();
            assert_eq!(back, c);
            assert_eq!(m.name().parse::<Method>().unwrap(), m);
        }
    }

    #[test]
    fn mamujoco_files_change_only_the_reference_family_keys() {
        for m in Method::ALL {
            let (mpe, mj) = (BaselineConfig::reference(m), BaselineConfig::reference_in(Family::Mamujoco, m));
            let (path, text) = BaselineConfig::reference_file(Family::Mamujoco, m);
            assert_eq!(path, format!("configs/mamujoco/{}.toml", m.name()));
            assert_eq!(BaselineConfig::from_toml(text, path).unwrap(), mj);
            // oxwhirl/facmac *_mamujoco.yaml against *_pp.yaml: gamma, batch 100 transitions,
            // buffer 1e6 transitions, one update per step, 400 units, 10,000 random steps, 2 hypernet layers.
            assert_eq!((mj.gamma, mj.batch_episodes, mj.buffer_episodes, mj.updates_per_episode), (0.99, 2, 20_000, 50), "{m:?}");
            assert_eq!((mj.hidden.as_slice(), mj.exploration.start_steps), (&[400usize, 400][..], 10_000), "{m:?}");
            let mut same = mj.clone();
            same.gamma = mpe.gamma;
            same.batch_episodes = mpe.batch_episodes;
            same.buffer_episodes = mpe.buffer_episodes;
            same.updates_per_episode = mpe.updates_per_episode;
            same.hidden = mpe.hidden.clone();
            same.exploration.start_steps = mpe.exploration.start_steps;
            // Reacher's and hopper's agents differ in width (8 / 11, 9 / 10 / 9), so no shared critic there.
            assert!(!mj.shared_critic, "{m:?}");
            same.shared_critic = mpe.shared_critic;
            if let (Some(q), Some(p)) = (same.qmix.as_mut(), mpe.qmix.as_ref()) {
                assert_eq!(q.hypernet_layers, 2, "{m:?}");
                q.hypernet_layers = p.hypernet_layers;
            }
            assert_eq!(same, mpe, "{m:?}: a MaMuJoCo file differs from the MPE one beyond the family's keys");
        }
        // The reference's FACMAC and IDDPG share one critic over the agents on the particle tasks.
        let shared: Vec<bool> = Method::ALL.iter().map(|m| BaselineConfig::reference(*m).shared_critic).collect();
        assert_eq!(shared, [true, false, false, false, true], "{:?}", Method::ALL);
        assert_eq!("mamujoco".parse::<Family>().unwrap(), Family::Mamujoco);
        assert!("mujoco".parse::<Family>().unwrap_err().to_string().contains("mpe, mamujoco"));
    }

    #[test]
    fn bad_configs_are_refused_with_the_value() {
        let (_, text) = BaselineConfig::reference_file(Family::Mpe, Method::Comix);
        let e = BaselineConfig::from_toml(&text.replace("gamma = 0.85", "gamma = 1.5"), "x.toml").unwrap_err();
        assert!(matches!(&e, Error::Config { setting: "gamma", problem } if problem.contains("1.5")), "{e}");
        let e = BaselineConfig::from_toml(&format!("{text}\nsurprise = 1\n"), "x.toml").unwrap_err().to_string();
        assert!(e.contains("x.toml") && e.contains("surprise"), "{e}");
        let cut = text.split("[qmix]").next().unwrap();
        let e = BaselineConfig::from_toml(cut, "x.toml").unwrap_err().to_string();
        assert!(e.contains("[qmix]"), "{e}");
        assert!("qmix".parse::<Method>().is_err());
    }

    #[test]
    fn noise_anneals_linearly() {
        let e = ExplorationConfig { act_noise: 0.3, act_noise_final: 0.1, anneal_steps: 100, start_steps: 0 };
        assert!((e.noise_at(0) - 0.3).abs() < 1e-6 && (e.noise_at(50) - 0.2).abs() < 1e-6 && (e.noise_at(500) - 0.1).abs() < 1e-6);
        let c = ExplorationConfig { anneal_steps: 0, ..e };
        assert_eq!(c.noise_at(10_000), 0.3);
    }
}
