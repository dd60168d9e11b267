//! What one agent runs, with no ROS inside: the agent node (`macfn agent`, one process per
//! agent) and the in-process world of `macfn-sims` both drive an [`Agent`], so that a policy
//! acts the same wherever it runs.
//!
//! - [`policy`]: [`AgentPolicy`], the policy file of any method (MACFN's flows, a baseline's
//!   actor or utility) read by its kind, and one decision rule for all.
//! - [`agent`]: [`Agent`], one agent's state: episodes by their start and end events, policy
//!   versions and the swap at an episode's first observation, input validation, the decisions.
//!
//! ```
//! use macfn_agent::{Agent, Settings};
//! use macfn_msgs::{payload::{ActMode, EpisodeEvent, TaskInfo}, JointState, Task, Time};
//!
//! let info = TaskInfo {
//!     task: "line".into(), n_agents: 1, obs_dims: vec![2], action_dims: vec![1],
//!     action_low: vec![vec![-1.0]], action_high: vec![vec![1.0]], state_dim: 2, episode_len: 3,
//!     seed: 0, obs_labels: vec![vec!["x".into(), "t".into()]], action_labels: vec![vec!["a".into()]],
//!     arena: None, diversity: None,
//! };
//! let step_ns = macfn_msgs::contract::Contract::default().time.step_ns;
//! let settings = Settings { k: 100, greedy: false, seed: 0, engine: Default::default(), step_ns };
//! let mut agent = Agent::new(0, Task::try_from(info).unwrap(), settings).unwrap();
//! let now = std::time::Instant::now();
//! let start = Time::new(1, 0);
//! agent.episode_event(EpisodeEvent::Start { episode: 0, command: 1, seed: 0, mode: ActMode::Sample, stamp: start }, now);
//! let obs = JointState { header: macfn_msgs::Header { stamp: start, frame_id: "agent_0".into() }, position: vec![0.0, 0.0], ..Default::default() };
//! let action = agent.observation(obs, now).expect("an action for a valid observation");
//! assert_eq!(action.header.stamp, start);
//! assert!((-1.0..=1.0).contains(&action.effort[0])); // no policy yet: uniform over the box
//! ```

pub mod agent;
pub mod error;
pub mod policy;

pub use agent::{Agent, Rejections, Settings};
pub use error::{Error, Result};
pub use policy::AgentPolicy;
