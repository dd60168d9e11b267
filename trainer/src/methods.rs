//! The methods of the comparison, MACFN included, in one registry: each one's name (CLI values,
//! grid files, run directories), label (reports), the kind of policy file it deploys and its
//! default settings. Every list of methods derives from [`METHODS`].

use std::path::Path;

use macfn_baselines::{BaselineConfig, Family, Method as Baseline, KIND_ACTOR, KIND_UTILITY};
use macfn_flow::header::KIND_FLOW;
use macfn_msgs::Task;

use crate::{
    baseline::BaselineTrainer,
    config::TrainConfig,
    error::{Error, Result},
    learn::RoundLearner,
    trainer::Trainer,
};

/// What a method trains: MACFN's flows, or one of the baselines.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub enum Learner {
    /// The flow networks (`crate::Trainer`).
    Flows,
    /// A baseline (`crate::BaselineTrainer`).
    Baseline(Baseline),
}

/// One method of the comparison.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct MethodInfo {
    /// Its name: `--method`, grid files, run directories, `summary.json`.
    pub name: &'static str,
    /// Its name in reports.
    pub label: &'static str,
    /// The kind of the policy files it deploys.
    pub kind: &'static str,
    /// What it trains.
    pub learner: Learner,
}

/// Every method, MACFN first, then the baselines in the order of the paper's tables.
pub const METHODS: [MethodInfo; 6] = [
    MethodInfo { name: "macfn", label: "MACFN", kind: KIND_FLOW, learner: Learner::Flows },
    MethodInfo { name: "iddpg", label: "IDDPG", kind: KIND_ACTOR, learner: Learner::Baseline(Baseline::Iddpg) },
    MethodInfo { name: "maddpg", label: "MADDPG", kind: KIND_ACTOR, learner: Learner::Baseline(Baseline::Maddpg) },
    MethodInfo { name: "covdn", label: "COVDN", kind: KIND_UTILITY, learner: Learner::Baseline(Baseline::Covdn) },
    MethodInfo { name: "comix", label: "COMIX", kind: KIND_UTILITY, learner: Learner::Baseline(Baseline::Comix) },
    MethodInfo { name: "facmac", label: "FACMAC", kind: KIND_ACTOR, learner: Learner::Baseline(Baseline::Facmac) },
];

/// The method named `name`.
pub fn method(name: &str) -> Option<&'static MethodInfo> {
    METHODS.iter().find(|m| m.name == name)
}

/// The names of every method, in registry order, for messages (`"macfn, iddpg, ..."`).
pub fn names() -> String {
    METHODS.iter().map(|m| m.name).collect::<Vec<_>>().join(", ")
}

/// A method's `--method` value parsed, or the message naming the known ones.
pub fn parse(name: &str) -> std::result::Result<&'static MethodInfo, String> {
    method(name).ok_or_else(|| format!("{name:?} is not a method ({})", names()))
}

/// A method with its settings: what a run trains.
#[derive(Clone, Debug, PartialEq)]
pub enum Settings {
    /// MACFN, with the flows' settings (`launch/train/*.toml`).
    Macfn(TrainConfig),
    /// A baseline, with its settings (`baselines/configs/`) and their text, kept in the run directory.
    Baseline { config: BaselineConfig, text: String },
}

impl MethodInfo {
    /// The method's default settings: the flows' defaults, or the baseline's reference file of
    /// `family`.
    pub fn defaults(&self, family: Family) -> Settings {
        match self.learner {
            Learner::Flows => Settings::Macfn(TrainConfig::default()),
            Learner::Baseline(b) => {
                let (_, text) = BaselineConfig::reference_file(family, b);
                Settings::Baseline { config: BaselineConfig::reference_in(family, b), text: text.to_owned() }
            }
        }
    }
}

impl Settings {
    /// The method these settings are for.
    pub fn method(&self) -> &'static MethodInfo {
        let learner = match self {
            Settings::Macfn(_) => Learner::Flows,
            Settings::Baseline { config, .. } => Learner::Baseline(config.method),
        };
        METHODS.iter().find(|m| m.learner == learner).expect("every learner is in the registry")
    }

    /// The learner of these settings for `task` in run directory `dir`, seeded with `seed` (a
    /// baseline's; the flows' seed is their config's), resumed when `dir` holds a checkpoint
    /// (of the same method: another method's is refused); whether it resumed.
    pub fn open(&self, task: Task, seed: u64, dir: &Path) -> Result<(Box<dyn RoundLearner>, bool)> {
        Ok(match self {
            Settings::Macfn(cfg) => {
                let (t, resumed) = Trainer::open(task, cfg.clone(), dir)?;
                (Box::new(t), resumed)
            }
            Settings::Baseline { config, text } => {
                let (t, resumed) = BaselineTrainer::open(task, config.clone(), text, seed, dir)?;
                (Box::new(t), resumed)
            }
        })
    }
}

/// A settings file's text as `method`'s settings: the flows' TOML (`TrainConfig`) or a
/// baseline's (`BaselineConfig`, its `method` that one); `source` names it in errors.
pub fn settings_from_toml(method: &MethodInfo, text: &str, source: &str) -> Result<Settings> {
    match method.learner {
        Learner::Flows => {
            let cfg: TrainConfig = toml::from_str(text).map_err(|e| Error::Settings { file: source.to_owned(), detail: e.to_string() })?;
            Ok(Settings::Macfn(cfg))
        }
        Learner::Baseline(b) => {
            let config = BaselineConfig::from_toml(text, source)?;
            if config.method != b {
                return Err(Error::Settings { file: source.to_owned(), detail: format!("for {}, not {}", config.method.name(), b.name()) });
            }
            Ok(Settings::Baseline { config, text: text.to_owned() })
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn every_method_is_named_once_and_its_kind_and_learner_agree() {
        for (i, m) in METHODS.iter().enumerate() {
            assert_eq!(parse(m.name), Ok(m));
            assert!(METHODS[..i].iter().all(|o| o.name != m.name && o.label != m.label));
            match m.learner {
                Learner::Flows => assert_eq!(m.kind, KIND_FLOW),
                Learner::Baseline(b) => {
                    assert_eq!(b.name(), m.name);
                    assert_eq!(m.kind, if b.has_actor() { KIND_ACTOR } else { KIND_UTILITY });
                }
            }
            assert_eq!(m.defaults(Family::Mpe).method(), m);
        }
        assert_eq!(METHODS.len(), Baseline::ALL.len() + 1);
        assert_eq!(parse("sac").unwrap_err(), "\"sac\" is not a method (macfn, iddpg, maddpg, covdn, comix, facmac)");
    }

    #[test]
    fn a_settings_file_is_read_for_its_method() {
        let macfn = method("macfn").unwrap();
        assert!(
            matches!(settings_from_toml(macfn, "inflow = \"ObservedEdge\"", "x.toml").unwrap(), Settings::Macfn(c) if c.inflow == macfn_flow::Inflow::ObservedEdge)
        );
        let covdn = method("covdn").unwrap();
        let (_, text) = BaselineConfig::reference_file(Family::Mpe, Baseline::Covdn);
        assert_eq!(settings_from_toml(covdn, text, "covdn.toml").unwrap().method(), covdn);
        let e = settings_from_toml(method("comix").unwrap(), text, "covdn.toml").unwrap_err().to_string();
        assert!(e.contains("for covdn, not comix"), "{e}");
    }
}
