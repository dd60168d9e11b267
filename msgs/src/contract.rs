//! The topic contract: names, QoS and the sim-time convention, read from
//! `msgs/topics.toml` (the Python bridge reads the same file).

use serde::Deserialize;

use crate::error::{Error, Result};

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
    /// `diagnostic_msgs/msg/DiagnosticArray` from every node, about once a second.
    pub diagnostics: String,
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
    /// The run's namespace ("" for none): every topic above is already under it.
    #[serde(skip)]
    namespace: String,
}

/// A topic of the contract, by its key in `topics.toml` (and agent index where per agent).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub enum Topic {
    Clock,
    Task,
    Episode,
    State,
    Reward,
    Command,
    Bag,
    Observation(usize),
    Action(usize),
    Policy(usize),
    Status(usize),
    Diagnostics,
}

impl Topic {
    /// The key of the topic in `topics.toml` (`"task"`, `"policy"`, ...).
    pub fn key(self) -> &'static str {
        match self {
            Topic::Clock => "clock",
            Topic::Task => "task",
            Topic::Episode => "episode",
            Topic::State => "state",
            Topic::Reward => "reward",
            Topic::Command => "command",
            Topic::Bag => "bag",
            Topic::Observation(_) => "observation",
            Topic::Action(_) => "action",
            Topic::Policy(_) => "policy",
            Topic::Status(_) => "status",
            Topic::Diagnostics => "diagnostics",
        }
    }
}

/// The QoS of a contract topic: every topic is reliable; a latched one is transient-local
/// with depth 1, the others volatile, keep-last `depth`.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct TopicQos {
    pub latched: bool,
    pub depth: usize,
}

/// Environment variable with the run's namespace (e.g. `/team_a`), read by every process's
/// entry point (the `macfn` binary, the Python bridge) as ROS_DOMAIN_ID is: every contract topic, `/clock`
/// included, moves under it, so several runs can share one ROS domain. Unset or empty:
/// no namespace.
pub const NAMESPACE_ENV: &str = "MACFN_NAMESPACE";

/// Checks a ROS namespace and returns it normalised: "" for none ("" or "/"), else
/// "/seg[/seg...]" with segments of letters, digits and '_', not starting with a digit.
pub fn parse_namespace(ns: &str) -> Result<String> {
    let ns = ns.trim();
    if ns.is_empty() || ns == "/" {
        return Ok(String::new());
    }
    let bad = |why: &str| Err(Error::Contract(format!("namespace {ns:?} {why} (expected e.g. /team_a or /site/robots)")));
    let Some(rest) = ns.strip_prefix('/') else { return bad("does not start with '/'") };
    for seg in rest.split('/') {
        let mut chars = seg.chars();
        match chars.next() {
            None => return bad("has an empty segment or ends with '/'"),
            Some(c) if c.is_ascii_digit() => return bad("has a segment starting with a digit"),
            _ => {}
        }
        if !seg.chars().all(|c| c.is_ascii_alphanumeric() || c == '_') {
            return bad("has characters other than letters, digits, '_' and '/'");
        }
    }
    Ok(ns.to_owned())
}

impl Default for Contract {
    /// The compiled-in contract with no namespace.
    fn default() -> Self {
        Self::parse(TOPICS_TOML).expect("msgs/topics.toml is valid (tested)")
    }
}

impl Contract {
    /// The contract compiled into this binary (`msgs/topics.toml`), every topic under the
    /// namespace `ns` (checked by [`parse_namespace`]; "" for none).
    pub fn new(ns: &str) -> Result<Contract> {
        let ns = parse_namespace(ns)?;
        Ok(Self::parse(TOPICS_TOML)?.under(&ns))
    }

    pub fn parse(text: &str) -> Result<Contract> {
        toml::from_str(text).map_err(|e| Error::Contract(e.to_string()))
    }

    /// This contract with every topic moved under the (checked) namespace `ns`.
    pub fn under(mut self, ns: &str) -> Contract {
        let t = &mut self.topics;
        for name in [
            &mut t.clock,
            &mut t.task,
            &mut t.episode,
            &mut t.state,
            &mut t.reward,
            &mut t.command,
            &mut t.bag,
            &mut t.observation,
            &mut t.action,
            &mut t.policy,
            &mut t.status,
            &mut t.diagnostics,
        ] {
            *name = format!("{ns}{name}");
        }
        self.namespace = format!("{}{ns}", self.namespace);
        self
    }

    /// The namespace the topics are under ("" for none).
    pub fn namespace(&self) -> &str {
        &self.namespace
    }

    /// The ROS node namespace for this run's nodes: the namespace, or "/".
    pub fn node_namespace(&self) -> &str {
        if self.namespace.is_empty() {
            "/"
        } else {
            &self.namespace
        }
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
    /// The resolved name of a contract topic.
    pub fn name(&self, topic: Topic) -> String {
        let t = &self.topics;
        match topic {
            Topic::Clock => t.clock.clone(),
            Topic::Task => t.task.clone(),
            Topic::Episode => t.episode.clone(),
            Topic::State => t.state.clone(),
            Topic::Reward => t.reward.clone(),
            Topic::Command => t.command.clone(),
            Topic::Bag => t.bag.clone(),
            Topic::Observation(i) => self.observation(i),
            Topic::Action(i) => self.action(i),
            Topic::Policy(i) => self.policy(i),
            Topic::Status(i) => self.status(i),
            Topic::Diagnostics => t.diagnostics.clone(),
        }
    }
    /// The QoS the contract gives a topic.
    pub fn qos_of(&self, topic: Topic) -> TopicQos {
        if self.is_latched(topic.key()) {
            TopicQos { latched: true, depth: 1 }
        } else {
            TopicQos { latched: false, depth: self.qos.depth }
        }
    }
    /// The frame id of agent `i`'s observation and action messages.
    pub fn agent_frame(agent: usize) -> String {
        format!("agent_{agent}")
    }
    /// Which agent, if any, a topic name belongs to, and which per-agent key it is.
    pub fn agent_topic(&self, topic: &str) -> Option<(usize, &'static str)> {
        for (key, pattern) in
            [("observation", &self.topics.observation), ("action", &self.topics.action), ("policy", &self.topics.policy), ("status", &self.topics.status)]
        {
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
        let c = Contract::new("").unwrap();
        assert_eq!(c.observation(3), "/agent_3/observation");
        assert_eq!(c.name(Topic::Status(4)), "/agent_4/status");
        assert_eq!(c.qos_of(Topic::Policy(2)), TopicQos { latched: true, depth: 1 });
        assert_eq!(c.qos_of(Topic::Action(2)), TopicQos { latched: false, depth: 100 });
        assert!(c.qos_of(Topic::Bag).latched);
        assert_eq!(Contract::new("/team_b").unwrap().name(Topic::Task), "/team_b/macfn/task");
        assert!(Contract::new("team_b").is_err());
        assert_eq!(c.agent_topic("/agent_12/action"), Some((12, "action")));
        assert_eq!(c.agent_topic("/agent_x/action"), None);
        assert!(c.is_latched("policy"));
        assert!(!c.is_latched("observation"));
        assert_eq!((c.name(Topic::Diagnostics), c.qos_of(Topic::Diagnostics).latched), ("/diagnostics".to_owned(), false));
    }

    #[test]
    fn namespaces_are_checked_and_move_every_topic() {
        assert_eq!(parse_namespace("").unwrap(), "");
        assert_eq!(parse_namespace("/").unwrap(), "");
        assert_eq!(parse_namespace(" /site/team_a ").unwrap(), "/site/team_a");
        for bad in ["team", "/team/", "//x", "/9lives", "/a-b", "/a b"] {
            let e = parse_namespace(bad).unwrap_err().to_string();
            assert!(e.contains(bad.trim()) && e.contains("expected"), "{bad:?}: {e}");
        }
        let c = Contract::parse(TOPICS_TOML).unwrap().under("/team_a");
        assert_eq!((c.namespace(), c.node_namespace()), ("/team_a", "/team_a"));
        assert_eq!(c.observation(2), "/team_a/agent_2/observation");
        assert_eq!((c.topics.clock.as_str(), c.topics.bag.as_str()), ("/team_a/clock", "/team_a/macfn/bag"));
        assert_eq!(c.agent_topic("/team_a/agent_4/status"), Some((4, "status")));
        assert_eq!(c.agent_topic("/agent_4/status"), None);
        assert_eq!(Contract::parse(TOPICS_TOML).unwrap().node_namespace(), "/");
    }
}
