//! JSON payloads carried in `std_msgs/String` topics. The Python bridge writes
//! and reads the same fields (sim_bridge/README.md documents them too).

use serde::{Deserialize, Serialize};

use crate::error::{Error, Result};
use crate::Time;

/// `/macfn/task`, latched: everything needed to interpret the other topics.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct TaskInfo {
    /// Task name, e.g. `robot-navigation-sparse`.
    pub task: String,
    pub n_agents: usize,
    /// Observation dimension per agent.
    pub obs_dims: Vec<usize>,
    /// Action dimension per agent.
    pub action_dims: Vec<usize>,
    /// Lower and upper bounds of each agent's action box.
    pub action_low: Vec<Vec<f64>>,
    pub action_high: Vec<Vec<f64>>,
    pub state_dim: usize,
    /// Maximum number of steps of an episode.
    pub episode_len: usize,
    /// Base seed of the bridge (episode seeds are in the start events).
    pub seed: u64,
    /// Labels of the observation and action entries, per agent.
    pub obs_labels: Vec<Vec<String>>,
    pub action_labels: Vec<Vec<String>>,
    /// Where the agents are, on tasks played on a planar field (absent otherwise):
    /// what `macfn eval` needs for terminal-position distributions.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub arena: Option<Arena>,
    /// The task's distinctive-trajectory rule (absent: the consumer's defaults).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub diversity: Option<Diversity>,
}

impl TaskInfo {
    /// The first field in which two tasks differ that matters for sharing data between
    /// them (merging bags, resuming a run): (field, value here, value in `other`).
    /// Labels, the seed and the arena may differ.
    pub fn difference(&self, other: &TaskInfo) -> Option<(&'static str, String, String)> {
        macro_rules! cmp {
            ($($field:ident),*) => {$(
                if self.$field != other.$field {
                    return Some((stringify!($field), format!("{:?}", self.$field), format!("{:?}", other.$field)));
                }
            )*};
        }
        cmp!(task, n_agents, state_dim, obs_dims, action_dims, action_low, action_high, episode_len);
        None
    }
}

/// A planar field the agents move on.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Arena {
    /// Indices of x and y in every agent's observation.
    pub position: [usize; 2],
    /// Lower and upper bound of both coordinates of the field (a square).
    pub bounds: [f64; 2],
    /// Whether the reward-proportional terminal distribution is estimated by weighting
    /// uniform-policy episodes by their reward (a sparse reward of the terminal positions).
    pub proportional_target: bool,
}

/// A task's rule for the distinctive-trajectory count (the paper's diversity metric): an
/// episode is *valid* when its return is at least `valid_return`; a valid episode is
/// *distinctive* when its distance to every distinctive one kept before (the mean per-step
/// Euclidean distance between global states) exceeds `distance`. Published by the bridge
/// next to the TaskInfo fields (key `diversity`; carried by [`crate::Task`], see there).
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Diversity {
    pub valid_return: f64,
    pub distance: f64,
}

/// Outcome of an episode.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum EpisodeStatus {
    Complete,
    Aborted,
}

/// How the agents choose actions in an episode.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "snake_case")]
pub enum ActMode {
    /// Flow sampling: probability proportional to F_i (training data).
    #[default]
    Sample,
    /// The candidate with the largest flow (test return).
    Greedy,
}

/// `/macfn/episode`: episode boundaries and command completion.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(tag = "event", rename_all = "snake_case")]
pub enum EpisodeEvent {
    /// Published before the episode's first observation; `stamp` is that observation's stamp.
    Start { episode: u64, command: u64, seed: u64, mode: ActMode, stamp: Time },
    /// Published after the last step. `stamp` is the terminal observation's stamp (complete)
    /// or the stamp of the step that failed (aborted).
    End {
        episode: u64,
        command: u64,
        status: EpisodeStatus,
        #[serde(default)]
        reason: String,
        steps: usize,
        #[serde(rename = "return")]
        ret: f64,
        stamp: Time,
    },
    /// All episodes of a command have run.
    CommandDone { command: u64, episodes: usize, aborted: usize, returns: Vec<f64> },
}

/// `/macfn/command`: what the trainer asks the bridge to do.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(tag = "op", rename_all = "snake_case")]
pub enum Command {
    /// Run `episodes` episodes with the agents in `mode`.
    Run { command: u64, episodes: usize, mode: ActMode },
    /// Stop the bridge.
    Shutdown { command: u64 },
}

/// `/agent_<i>/status`, latched: what an agent node runs.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct AgentStatus {
    pub agent: usize,
    /// Version of the newest valid policy received (0: none).
    pub received_version: u64,
    /// Version of the policy in use (0: the initial uniform policy).
    pub running_version: u64,
    /// Inputs rejected so far (wrong length, NaN, foreign policy, ...).
    pub rejected: u64,
}

/// `/macfn/bag`, latched: what the recorder is doing. A `closed` event has a `command`
/// exactly when it is `closed_by: command`, and `split_files` only then.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(tag = "event", rename_all = "snake_case", try_from = "BagEventWire")]
pub enum BagEvent {
    /// Subscribed to every topic of the run and matched their publishers.
    Ready { file: String },
    /// A bag file was closed; it is complete and readable.
    Closed {
        /// Path of the closed MCAP file.
        path: String,
        /// Why it was closed: a command completed, or a size/duration split.
        closed_by: ClosedBy,
        /// The command after whose completion the file was closed (absent for a split).
        #[serde(default, skip_serializing_if = "Option::is_none")]
        command: Option<u64>,
        messages: u64,
        /// On a command's close: the files closed by size/duration splits since the
        /// previous command's close, in order; they hold the earlier episodes of this
        /// command (`path` the last ones). Empty (and not sent) without splits.
        #[serde(default, skip_serializing_if = "Vec::is_empty")]
        split_files: Vec<String>,
    },
}

/// [`BagEvent`] as read, before its fields are checked against each other.
#[derive(Deserialize)]
#[serde(tag = "event", rename_all = "snake_case")]
enum BagEventWire {
    // Subscribed to every topic of the run and matched their publishers.
    Ready {
        file: String,
    },
    // A bag file was closed; it is complete and readable.
    Closed {
        // Path of the closed MCAP file.
        path: String,
        // Why it was closed: a command completed, or a size/duration split.
        closed_by: ClosedBy,
        // The command after whose completion the file was closed (absent for a split).
        #[serde(default, skip_serializing_if = "Option::is_none")]
        command: Option<u64>,
        messages: u64,
        // On a command's close: the files closed by size/duration splits since the
        // previous command's close, in order; they hold the earlier episodes of this
        // command (`path` the last ones). Empty (and not sent) without splits.
        #[serde(default, skip_serializing_if = "Vec::is_empty")]
        split_files: Vec<String>,
    },
}

impl TryFrom<BagEventWire> for BagEvent {
    type Error = String;
    fn try_from(w: BagEventWire) -> std::result::Result<Self, String> {
        Ok(match w {
            BagEventWire::Ready { file } => BagEvent::Ready { file },
            BagEventWire::Closed { path, closed_by, command, messages, split_files } => {
                match (closed_by, command) {
                    (ClosedBy::Command, None) => return Err(format!("closed {path}: closed_by command without a command")),
                    (ClosedBy::Split, Some(c)) => return Err(format!("closed {path}: closed_by split with command {c}")),
                    (ClosedBy::Split, None) if !split_files.is_empty() => return Err(format!("closed {path}: closed_by split with split_files")),
                    _ => {}
                }
                BagEvent::Closed { path, closed_by, command, messages, split_files }
            }
        })
    }
}

/// Why the recorder closed a bag file.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum ClosedBy {
    /// The bridge's command completed (`command` says which).
    Command,
    /// A size or duration limit was passed at an episode end; the command goes on in the next file.
    Split,
}

/// Parses a JSON payload received on `topic`. A payload is a JSON object (serde would also
/// read an array of the fields in order; the Python side does not, so neither does this).
pub fn parse<T: for<'de> Deserialize<'de>>(topic: &str, what: &'static str, data: &str) -> Result<T> {
    let err = |detail: String| Error::Json { topic: topic.to_owned(), what, detail };
    if !data.trim_start().starts_with('{') {
        return Err(err(format!("expected a JSON object, got {:?}", data.chars().take(40).collect::<String>())));
    }
    serde_json::from_str(data).map_err(|e| err(e.to_string()))
}

/// Serialises a payload to JSON text.
pub fn to_json<T: Serialize>(value: &T) -> String {
    serde_json::to_string(value).expect("payload types serialise")
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn episode_events_round_trip_with_tags() {
        let e = EpisodeEvent::End {
            episode: 3,
            command: 1,
            status: EpisodeStatus::Aborted,
            reason: "agent 1 timed out".into(),
            steps: 4,
            ret: 0.0,
            stamp: Time::new(5, 0),
        };
        let s = to_json(&e);
        assert!(s.contains("\"event\":\"end\"") && s.contains("\"status\":\"aborted\"") && s.contains("\"return\""));
        assert_eq!(parse::<EpisodeEvent>("/t", "event", &s).unwrap(), e);
        assert!(parse::<EpisodeEvent>("/t", "event", "{\"event\":\"nope\"}").is_err());
    }
}
