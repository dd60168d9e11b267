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

/// How names resolve beyond the rule of ROS (absolute: the run's; relative: the agent's).
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Names {
    /// Keys of [`Topics`] that no namespace moves (`diagnostics`: one aggregator for all).
    pub global: Vec<String>,
}

#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Contract {
    /// The names as written: the run's absolute, each agent's relative with `{i}`; after
    /// [`Contract::under`] the run's absolute names are under the run's namespace (the
    /// per-agent names resolve through [`Contract::name`] and its helpers).
    pub topics: Topics,
    pub names: Names,
    pub qos: Qos,
    pub time: TimeConvention,
    /// The run's namespace ("" for none): the run's topics above are already under it.
    #[serde(skip)]
    namespace: String,
    /// Agent i's namespace, with `{i}` for the index ("" for the run's namespace).
    #[serde(skip)]
    agents: String,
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
/// entry point (the `macfn` binary, the Python bridge) as ROS_DOMAIN_ID is: the run's topics,
/// `/clock` included, and the agents' without a namespace of their own move under it, so
/// several runs can share one ROS domain (`/diagnostics`, global, stays). Unset or empty: no
/// namespace.
pub const NAMESPACE_ENV: &str = "MACFN_NAMESPACE";

/// Environment variable with the agents' namespace pattern (e.g. `/robot_{i}`), read by every
/// process's entry point as [`NAMESPACE_ENV`] is: agent i's own topics (observation, action,
/// policy, status) and its node live under it, the run's topics stay where the run's namespace
/// puts them. Unset or empty: the run's namespace.
pub const AGENT_NAMESPACE_ENV: &str = "MACFN_AGENT_NAMESPACE";

/// Checks an agents' namespace pattern (`/robot_{i}`, `/site/r{i}`, or one namespace for all)
/// and returns it normalised ("" for none): a namespace once `{i}` is replaced by an index.
pub fn parse_agent_namespace(pattern: &str) -> Result<String> {
    let p = pattern.trim();
    parse_namespace(&p.replace("{i}", "0")).map_err(|e| Error::Contract(format!("agent namespace pattern {p:?}: {e}"))).map(|ns| {
        if ns.is_empty() {
            String::new()
        } else {
            p.to_owned()
        }
    })
}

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

    /// Parses a contract and checks its names: the per-agent ones relative with `{i}`, the
    /// others absolute without it, the global ones among the keys.
    pub fn parse(text: &str) -> Result<Contract> {
        let mut c: Contract = toml::from_str(text).map_err(|e| Error::Contract(e.to_string()))?;
        for (key, name) in c.agent_templates() {
            if name.starts_with('/') || !name.contains("{i}") {
                return Err(Error::Contract(format!("topic {key} = {name:?}: an agent's topics are relative names with {{i}}")));
            }
        }
        let global = c.names.global.clone();
        let run = c.run_names();
        for (key, name) in &run {
            if !name.starts_with('/') || name.contains("{i}") {
                return Err(Error::Contract(format!("topic {key} = {name:?}: the run's topics are absolute names without {{i}}")));
            }
        }
        if let Some(k) = global.iter().find(|k| !run.iter().any(|(key, _)| key == k)) {
            return Err(Error::Contract(format!("names.global: {k:?} is not one of the run's topics")));
        }
        Ok(c)
    }

    /// The run's keys and their (absolute) names, to check or move.
    fn run_names(&mut self) -> [(&'static str, &mut String); 8] {
        let t = &mut self.topics;
        [
            ("clock", &mut t.clock),
            ("task", &mut t.task),
            ("episode", &mut t.episode),
            ("state", &mut t.state),
            ("reward", &mut t.reward),
            ("command", &mut t.command),
            ("bag", &mut t.bag),
            ("diagnostics", &mut t.diagnostics),
        ]
    }

    /// The per-agent keys and their relative templates.
    fn agent_templates(&self) -> [(&'static str, &String); 4] {
        let t = &self.topics;
        [("observation", &t.observation), ("action", &t.action), ("policy", &t.policy), ("status", &t.status)]
    }

    /// This contract with the run's topics (all but the global ones) moved under the
    /// (checked) namespace `ns`; agents without a namespace of their own follow it.
    pub fn under(mut self, ns: &str) -> Contract {
        let global = self.names.global.clone();
        for (key, name) in self.run_names() {
            if !global.iter().any(|g| g == key) {
                *name = format!("{ns}{name}");
            }
        }
        self.namespace = format!("{}{ns}", self.namespace);
        self
    }

    /// This contract with agent i's topics under `pattern` (checked by
    /// [`parse_agent_namespace`]; `{i}` the index; "" for the run's namespace).
    pub fn with_agents(mut self, pattern: &str) -> Contract {
        self.agents = pattern.to_owned();
        self
    }

    /// The run's namespace ("" for none).
    pub fn namespace(&self) -> &str {
        &self.namespace
    }

    /// The agents' namespace pattern as given to [`Contract::with_agents`] ("" for the run's).
    pub fn agents_pattern(&self) -> &str {
        &self.agents
    }

    /// Agent `agent`'s namespace ("" for the root): the agents' pattern, else the run's.
    pub fn agent_namespace(&self, agent: usize) -> String {
        if self.agents.is_empty() {
            self.namespace.clone()
        } else {
            self.agents.replace("{i}", &agent.to_string())
        }
    }

    /// A relative per-agent template resolved for `agent`: under its namespace.
    fn agent_name(&self, template: &str, agent: usize) -> String {
        format!("{}/{}", self.agent_namespace(agent), template.replace("{i}", &agent.to_string()))
    }

    pub fn observation(&self, agent: usize) -> String {
        self.agent_name(&self.topics.observation, agent)
    }
    pub fn action(&self, agent: usize) -> String {
        self.agent_name(&self.topics.action, agent)
    }
    pub fn policy(&self, agent: usize) -> String {
        self.agent_name(&self.topics.policy, agent)
    }
    pub fn status(&self, agent: usize) -> String {
        self.agent_name(&self.topics.status, agent)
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
        let prefix = if self.agents.is_empty() { self.namespace.as_str() } else { self.agents.as_str() };
        self.agent_templates().into_iter().find_map(|(key, template)| match_index(&format!("{prefix}/{template}"), topic).map(|i| (i, key)))
    }
}

/// The index `i` for which `pattern` (with one or more `{i}`) with `i` written in is `name`.
fn match_index(pattern: &str, name: &str) -> Option<usize> {
    let parts: Vec<&str> = pattern.split("{i}").collect();
    let rest = name.strip_prefix(parts[0])?;
    let digits = rest.bytes().take_while(u8::is_ascii_digit).count();
    let i: usize = rest[..digits].parse().ok()?;
    (pattern.replace("{i}", &i.to_string()) == name && rest[..digits] == i.to_string()).then_some(i)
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
        assert_eq!(c.namespace(), "/team_a");
        assert_eq!(c.observation(2), "/team_a/agent_2/observation");
        assert_eq!((c.topics.clock.as_str(), c.topics.bag.as_str()), ("/team_a/clock", "/team_a/macfn/bag"));
        assert_eq!(c.name(Topic::Diagnostics), "/diagnostics", "global: no namespace moves it");
        assert_eq!(c.agent_topic("/team_a/agent_4/status"), Some((4, "status")));
        assert_eq!(c.agent_topic("/agent_4/status"), None);
    }

    /// A robot namespace per agent moves exactly the agent's own topics; the run's stay.
    #[test]
    fn agent_namespaces_move_only_the_agents_topics() {
        let c = Contract::new("").unwrap().with_agents(&parse_agent_namespace("/robot_{i}").unwrap());
        assert_eq!(c.observation(3), "/robot_3/agent_3/observation");
        assert_eq!(c.name(Topic::Policy(12)), "/robot_12/agent_12/policy");
        assert_eq!((c.name(Topic::Task), c.name(Topic::Clock), c.name(Topic::Diagnostics)), ("/macfn/task".into(), "/clock".into(), "/diagnostics".into()));
        assert_eq!(c.agent_topic("/robot_3/agent_3/observation"), Some((3, "observation")));
        assert_eq!(c.agent_topic("/robot_3/agent_4/observation"), None, "agent 4's topic under robot 3's namespace");
        assert_eq!(c.agent_topic("/robot_03/agent_03/observation"), None);
        assert_eq!(c.agent_topic("/agent_3/observation"), None);
        // Under a run namespace too, and one namespace for all agents.
        let c = Contract::new("/site").unwrap().with_agents("/site/fleet_{i}");
        assert_eq!((c.action(1), c.name(Topic::Bag)), ("/site/fleet_1/agent_1/action".into(), "/site/macfn/bag".into()));
        let c = Contract::new("/site").unwrap().with_agents(&parse_agent_namespace("/robots").unwrap());
        assert_eq!(c.status(2), "/robots/agent_2/status");
        assert_eq!(c.agent_topic("/robots/agent_2/status"), Some((2, "status")));
        assert_eq!(parse_agent_namespace(" / ").unwrap(), "");
        for bad in ["robot_{i}", "/robot-{i}", "/{i}x"] {
            assert!(parse_agent_namespace(bad).unwrap_err().to_string().contains("agent namespace pattern"), "{bad}");
        }
        // A contract that writes an agent's topic absolute is refused.
        let bad = TOPICS_TOML.replace(r#"observation = "agent_{i}/observation""#, r#"observation = "/agent_{i}/observation""#);
        assert!(Contract::parse(&bad).unwrap_err().to_string().contains("relative"));
    }
}
