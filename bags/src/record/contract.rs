//! What a recording of a run holds: every topic of the contract for a task's agents, in the
//! order the recorder subscribes and writes them (the task first, then the episode topic), with
//! its ROS type, its latching and whose stamps a file waits for before it closes.

use macfn_msgs::contract::{self, Contract};
use macfn_msgs::ros::RosMessage;
use macfn_msgs::{Clock, DiagnosticArray, JointState, StringMsg, UInt8MultiArray};

use super::{CatchUp, Topic};

/// Every topic of `c` for `agents` agents, each with its contract key: task, episode, command,
/// state, reward, clock, then per agent its observation, action, policy and status.
pub fn contract_topics(c: &Contract, agents: usize) -> Vec<(contract::Topic, Topic)> {
    use contract::Topic as T;
    let spec = |key: T| {
        let (type_name, catch_up) = match key {
            T::Task | T::Episode | T::Command | T::Status(_) | T::Bag => (StringMsg::type_name(), CatchUp::No),
            T::State | T::Observation(_) | T::Action(_) => (JointState::type_name(), CatchUp::ToEnd),
            T::Reward => (JointState::type_name(), CatchUp::ToLastStep),
            T::Clock => (Clock::type_name(), CatchUp::No),
            T::Policy(_) => (UInt8MultiArray::type_name(), CatchUp::No),
            T::Diagnostics => (DiagnosticArray::type_name(), CatchUp::No),
        };
        (key, Topic { name: c.name(key), type_name, latched: c.qos_of(key).latched, write: true, catch_up, offered_qos: None })
    };
    let mut v: Vec<_> = [T::Task, T::Episode, T::Command, T::State, T::Reward, T::Clock].into_iter().map(spec).collect();
    for i in 0..agents {
        v.extend([T::Observation(i), T::Action(i), T::Policy(i), T::Status(i)].map(spec));
    }
    v
}
