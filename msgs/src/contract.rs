//! The topic contract: names, QoS and the sim-time convention, read from
//! `msgs/topics.toml` (the Python bridge reads the same file).

use serde::Deserialize;

use crate::{Error, Result};

const TOPICS_TOML: &str = include_str!("../topics.toml");

#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Topics {
    pub clock: String,
    pub task: String,
    pub episode: String,
    pub state: String,
    pub reward: String,
    pub command: String,
    pub bag: String,
    pub observation: String,
    pub action: String,
    pub policy: String,
    pub status: String,
}

#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Qos {
    /// Keep-last depth of every reliable topic.
    pub depth: usize,
    /// Keys of [`Topics`] that are transient-local with depth 1.
    pub latched: Vec<String>,
}

#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct TimeConvention {
    /// Sim-time nanoseconds between two steps of an episode.
    pub step_ns: u32,
}

#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Contract {
    pub topics: Topics,
    pub qos: Qos,
    pub time: TimeConvention,
}

impl Contract {
    /// The contract compiled into this binary.
    pub fn get() -> &'static Contract {
        static C: std::sync::OnceLock<Contract> = std::sync::OnceLock::new();
        C.get_or_init(|| Self::parse(TOPICS_TOML).expect("msgs/topics.toml is valid (tested)"))
    }

    pub fn parse(text: &str) -> Result<Contract> {
        toml::from_str(text).map_err(|e| Error::Contract(e.to_string()))
    }

    pub fn observation(&self, agent: usize) -> String {
        self.topics.observation.replace("{i}", &agent.to_string())
    }
    pub fn action(&self, agent: usize) -> String {
        self.topics.action.replace("{i}", &agent.to_string())
    }
    pub fn policy(&self, agent: usize) -> String {
        self.topics.policy.replace("{i}", &agent.to_string())
    }
    pub fn status(&self, agent: usize) -> String {
        self.topics.status.replace("{i}", &agent.to_string())
    }
    /// Is the topic with this key (`"task"`, `"policy"`, ...) latched?
    pub fn is_latched(&self, key: &str) -> bool {
        self.qos.latched.iter().any(|k| k == key)
    }
    /// The frame id of agent `i`'s observation and action messages.
    pub fn agent_frame(agent: usize) -> String {
        format!("agent_{agent}")
    }
    /// Which agent, if any, a topic name belongs to, and which per-agent key it is.
    pub fn agent_topic(&self, topic: &str) -> Option<(usize, &'static str)> {
        for (key, pattern) in [
            ("observation", &self.topics.observation),
            ("action", &self.topics.action),
            ("policy", &self.topics.policy),
            ("status", &self.topics.status),
        ] {
            let (pre, post) = pattern.split_once("{i}")?;
            if let Some(rest) = topic.strip_prefix(pre).and_then(|r| r.strip_suffix(post)) {
                if !rest.is_empty() && rest.bytes().all(|b| b.is_ascii_digit()) {
                    return rest.parse().ok().map(|i| (i, key));
                }
            }
        }
        None
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn contract_parses_and_names_agent_topics() {
        let c = Contract::get();
        assert_eq!(c.observation(3), "/agent_3/observation");
        assert_eq!(c.agent_topic("/agent_12/action"), Some((12, "action")));
        assert_eq!(c.agent_topic("/agent_x/action"), None);
        assert!(c.is_latched("policy"));
        assert!(!c.is_latched("observation"));
    }
}
