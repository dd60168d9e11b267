//! The agent's rules, driven without DDS: episodes, swaps, versions, validation, waiting.

use std::time::{Duration, Instant};

use macfn_msgs::{
    payload::{ActMode, EpisodeEvent, EpisodeStatus},
    Header, JointState, Time,
};

use super::*;
use crate::policy::tests::{actor, flow, task};

/// The tests' step: 100 ns (observation t at nanosec t * 100 past its episode's start).
const STEP: u32 = 100;

fn settings() -> Settings {
    Settings { k: 64, greedy: false, seed: 5, engine: Engine::default(), step_ns: STEP }
}

fn obs(sec: i32, nanosec: u32, x: f64) -> JointState {
    JointState { header: Header { stamp: Time::new(sec, nanosec), frame_id: "agent_1".into() }, position: vec![x, 0.5, 0.0], ..Default::default() }
}

fn start(sec: i32, mode: ActMode) -> EpisodeEvent {
    EpisodeEvent::Start { episode: sec as u64, command: 1, seed: 0, mode, stamp: Time::new(sec, 0) }
}

fn end(sec: i32) -> EpisodeEvent {
    EpisodeEvent::End {
        episode: sec as u64,
        command: 1,
        status: EpisodeStatus::Complete,
        reason: String::new(),
        steps: 3,
        ret: 0.0,
        stamp: Time::new(sec, 300),
    }
}

#[test]
fn a_policy_received_mid_episode_acts_from_the_next_episode_on() {
    let now = Instant::now();
    let mut a = Agent::new(1, task(2), settings()).unwrap();
    assert!(a.episode_event(start(1, ActMode::Greedy), now).is_none());
    assert!(a.observation(obs(1, 0, 0.1), now).is_some());
    assert!(a.offer_policy(&actor(1, 10).to_bytes(), "test"));
    assert_eq!((a.status().received_version, a.status().running_version), (10, 0));
    // Mid-episode: still uniform (no policy running).
    assert!(a.running().is_none());
    a.observation(obs(1, 100, 0.1), now).unwrap();
    a.episode_event(end(1), now);
    a.episode_event(start(2, ActMode::Greedy), now);
    let first = a.observation(obs(2, 0, 0.1), now).unwrap();
    assert_eq!(a.status().running_version, 10);
    // A greedy actor is noise-free: the same observation, the same action.
    assert_eq!(a.observation(obs(2, 100, 0.1), now).unwrap().effort, first.effort);
    assert_eq!(first.header.stamp, Time::new(2, 0));
}

#[test]
fn old_foreign_and_broken_policies_are_refused_and_counted() {
    let mut a = Agent::new(1, task(2), settings()).unwrap();
    assert!(a.offer_policy(&flow(1, 7).to_bytes(), "test"));
    assert!(!a.offer_policy(&flow(1, 7).to_bytes(), "test"), "not newer");
    assert!(!a.offer_policy(&flow(0, 8).to_bytes(), "test"), "another agent's");
    assert!(!a.offer_policy(b"not a file", "test"));
    assert_eq!(a.status().received_version, 7);
    assert_eq!(a.rejections().by_kind(), vec![("old-policy", 1), ("policy", 2)]);
    assert_eq!(a.status().rejected, 3);
}

#[test]
fn status_updates_come_once_per_change() {
    let now = Instant::now();
    let mut a = Agent::new(1, task(2), settings()).unwrap();
    assert!(a.status_update().is_some(), "the first call reports");
    assert!(a.status_update().is_none());
    a.offer_policy(&flow(1, 3).to_bytes(), "test");
    assert_eq!(a.status_update().map(|s| s.received_version), Some(3));
    a.episode_event(start(4, ActMode::Sample), now);
    a.observation(obs(4, 0, 0.0), now).unwrap();
    assert_eq!(a.status_update().map(|s| s.running_version), Some(3));
    a.observation(obs(4, 100, f64::NAN), now);
    assert_eq!(a.status_update().map(|s| s.rejected), Some(1));
    assert!(a.status_update().is_none());
}

#[test]
fn invalid_observations_are_refused_by_kind() {
    let now = Instant::now();
    let mut a = Agent::new(1, task(2), settings()).unwrap();
    let mut short = obs(1, 100, 0.0);
    short.position.pop();
    assert!(a.observation(short, now).is_none());
    assert!(a.observation(obs(1, 100, f64::INFINITY), now).is_none());
    assert_eq!(a.rejections().by_kind(), vec![("length", 1), ("non-finite", 1)]);
}

#[test]
fn a_first_observation_waits_for_its_start_event_then_takes_its_mode() {
    let now = Instant::now();
    let mut a = Agent::new(1, task(2), settings()).unwrap();
    a.run_policy(&actor(1, 2).to_bytes(), "file").unwrap();
    assert!(a.observation(obs(3, 0, 0.2), now).is_none(), "waits for the start");
    let act = a.episode_event(start(3, ActMode::Greedy), now).expect("released by its start event");
    assert_eq!(act.header.stamp, Time::new(3, 0));
    // Greedy now: the same observation gives the same action.
    assert_eq!(a.observation(obs(3, 100, 0.2), now).unwrap().effort, act.effort);
    // No start event: after the wait it begins anyway, in the previous episode's mode (greedy).
    a.episode_event(end(3), now);
    assert!(a.observation(obs(4, 0, 0.2), now).is_none());
    assert!(a.tick(now + START_WAIT / 2).is_none());
    let late = a.tick(now + START_WAIT + Duration::from_millis(1)).expect("begun after the wait");
    assert_eq!(late.effort, act.effort);
}

#[test]
fn starts_never_followed_by_their_observation_are_forgotten_beyond_the_limit() {
    let now = Instant::now();
    let mut a = Agent::new(0, task(1), settings()).unwrap();
    for s in 0..(MAX_PENDING_STARTS as i32 + 3) {
        a.episode_event(start(s + 1, ActMode::Sample), now);
    }
    assert_eq!(a.pending_starts(), MAX_PENDING_STARTS);
    assert_eq!(a.rejections().by_kind(), vec![("start-never-followed", 3)]);
}

#[test]
fn the_same_seed_gives_the_same_decisions_and_ids_are_checked() {
    let now = Instant::now();
    let run = || {
        let mut a = Agent::new(1, task(2), settings()).unwrap();
        a.run_policy(&flow(1, 1).to_bytes(), "file").unwrap();
        a.episode_event(start(1, ActMode::Sample), now);
        (0..4).map(|t| a.observation(obs(1, t * STEP, 0.1 * f64::from(t)), now).unwrap().effort).collect::<Vec<_>>()
    };
    assert_eq!(run(), run());
    let e = Agent::new(2, task(2), settings()).unwrap_err().to_string();
    assert_eq!(e, "agent id 2 does not exist in task nav with 2 agents (ids 0..2)");
    assert!(Agent::new(0, task(2), settings()).unwrap().run_policy(&flow(1, 1).to_bytes(), "file").is_err());
}

/// Stamps of a robot's clock: no episode starts at a whole second; the events (and the
/// contract's step within an episode) say where episodes begin and end, whatever order the
/// topics arrive in.
#[test]
fn episodes_follow_the_events_on_a_clock_without_whole_seconds() {
    let now = Instant::now();
    const SEC: i32 = 1_798_140_000;
    let at = |e: i32, t: u32| Time::new(SEC + e, 123_456_789 + t * 10_000_000);
    let ob =
        |e: i32, t: u32| JointState { header: Header { stamp: at(e, t), frame_id: "agent_1".into() }, position: vec![0.2, 0.5, 0.0], ..Default::default() };
    let start = |e: i32, mode| EpisodeEvent::Start { episode: e as u64, command: 1, seed: 0, mode, stamp: at(e, 0) };
    let end = |e: i32, steps: u32| EpisodeEvent::End {
        episode: e as u64,
        command: 1,
        status: EpisodeStatus::Complete,
        reason: String::new(),
        steps: steps as usize,
        ret: 0.0,
        stamp: at(e, steps),
    };
    let mut a = Agent::new(1, task(2), Settings { step_ns: 10_000_000, ..settings() }).unwrap();
    assert!(a.offer_policy(&actor(1, 3).to_bytes(), "test"));

    // Episode 1: its first observation before its start event waits, then takes the policy.
    assert!(a.observation(ob(1, 0), now).is_none(), "the first observation waits for its start");
    let first = a.episode_event(start(1, ActMode::Greedy), now).expect("released by its start event");
    assert_eq!((first.header.stamp, a.status().running_version), (at(1, 0), 3));
    assert!(a.offer_policy(&actor(1, 4).to_bytes(), "test"));
    for t in 1..=3 {
        // Mid-episode: answered at once, the new policy not yet running.
        assert_eq!(a.observation(ob(1, t), now).expect("answered").effort, first.effort);
    }
    assert_eq!(a.status().running_version, 3);
    a.episode_event(end(1, 3), now);
    // The closed episode's terminal observation is answered without waiting.
    assert!(a.observation(ob(1, 3), now).is_some());

    // Episode 2: its start first; the new policy takes over at its first observation.
    assert!(a.episode_event(start(2, ActMode::Sample), now).is_none());
    assert!(a.observation(ob(2, 0), now).is_some());
    assert_eq!(a.status().running_version, 4);
    a.observation(ob(2, 1), now).expect("answered");

    // Episode 3's first observation overtakes both the end of episode 2 and its own start: no
    // step of episode 2, it waits for its start event, then takes its mode.
    assert!(a.observation(ob(3, 0), now).is_none(), "not a step of episode 2: it waits");
    a.episode_event(end(2, 1), now);
    let greedy = a.episode_event(start(3, ActMode::Greedy), now).expect("released by its start");
    assert_eq!(a.observation(ob(3, 1), now).expect("episode 3 runs on").effort, greedy.effort, "greedy: the same action");
    assert!(a.rejections().by_kind().is_empty());

    // Episode 4's start never comes in time: after the wait the episode begins anyway; the
    // start arriving afterwards is counted as late, not taken again.
    a.episode_event(end(3, 1), now);
    assert!(a.observation(ob(4, 0), now).is_none());
    assert!(a.tick(now + START_WAIT * 2).is_some(), "begun after the wait");
    assert!(a.episode_event(start(4, ActMode::Sample), now).is_none());
    assert_eq!(a.rejections().by_kind(), vec![("late-start", 1)]);
    assert_eq!(a.pending_starts(), 0);
    assert!(a.observation(ob(4, 1), now).is_some(), "episode 4 runs on");
    assert_eq!(a.status().running_version, 4);
}
