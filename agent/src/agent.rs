//! One agent's decentralised execution, with no ROS inside: the agent node (`macfn agent`) and
//! the in-process world (`macfn_sims::world`) feed it what arrives and send what it returns.
//!
//! Inputs: the agent's observations ([`Agent::observation`]), the run's episode events
//! ([`Agent::episode_event`]), policy files ([`Agent::offer_policy`]) and the passing of time
//! ([`Agent::tick`]); each returns the action to publish, if any, and [`Agent::status_update`]
//! says when the status changed. The rules:
//!
//! - Every valid observation is answered with an action carrying its stamp; an invalid one
//!   (wrong length, non-finite) is refused and counted.
//! - Episodes are found by the run's episode events, not by stamp values, so any clock works
//!   (the bridge's sim time, a robot's, a replayed bag's). A start event names its episode's
//!   first observation by stamp; the observation with that stamp begins the episode: the
//!   pending policy is swapped in and the announced mode taken. A policy received mid-episode
//!   never acts before the next episode. An end event closes its episode.
//! - Observation t of the episode that started at stamp s is stamped s + t * step_ns (the
//!   contract's step), t <= the task's episode length: such an observation continues the
//!   episode. Any other observation (one of a next episode, whose end and start events may
//!   arrive after it: the topics are not ordered with each other, and the node takes them as
//!   they come) waits for its start event, at most [`START_WAIT`]; then the episode begins
//!   anyway, in the previous episode's mode. After an end event, an observation at or before
//!   the closed episode's end stamp (its terminal observation, say) is answered as that
//!   episode's, without waiting.
//! - A start event whose observation was already answered in the previous episode (it came
//!   before its start event and before the previous episode's end event) is counted and
//!   logged as `late-start`; that episode runs on in the previous episode's mode and policy.
//! - A policy is taken only if it fits this agent (task, agent, dimensions, action box) and is
//!   newer than the last one received (a policy given at start may be of any version).
//! - Without a policy the agent acts uniformly at random over the box.

use std::{
    collections::HashMap,
    time::{Duration, Instant},
};

use macfn_flow::{par::Engine, policy::ActScratch, Mode};
use macfn_msgs::{
    contract::Contract,
    payload::{ActMode, AgentStatus, EpisodeEvent},
    JointState, Task, Time,
};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use tracing::{info, warn};

use crate::error::{Error, Result};
use crate::policy::AgentPolicy;

/// At most this many announced episode starts are kept waiting for their first observation;
/// beyond it the oldest is dropped (a start never followed by its observation).
pub const MAX_PENDING_STARTS: usize = 64;

/// How long an episode's first observation waits for its start event.
pub const START_WAIT: Duration = Duration::from_secs(1);

/// How an agent decides, and the lockstep protocol's step.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Settings {
    /// Uniform candidate actions evaluated per decision (flow policies).
    pub k: usize,
    /// Always take the largest flow (the noise-free action), whatever mode an episode announces.
    pub greedy: bool,
    /// Seed of the candidate and sampling RNG.
    pub seed: u64,
    /// Threads and precision of a decision.
    pub engine: Engine,
    /// Stamp nanoseconds between two steps of an episode (the contract's `time.step_ns`):
    /// observation t of the episode that starts at stamp s is stamped s + t * step_ns.
    pub step_ns: u32,
}

/// Counts of refused inputs, by kind; each kind is logged at its first and every 100th.
#[derive(Debug, Default)]
pub struct Rejections {
    total: u64,
    by_kind: HashMap<&'static str, u64>,
}

impl Rejections {
    /// Counts one refused input of `kind`.
    pub fn reject(&mut self, kind: &'static str, detail: impl FnOnce() -> String) {
        self.total += 1;
        let n = self.by_kind.entry(kind).or_default();
        *n += 1;
        if *n == 1 || (*n).is_multiple_of(100) {
            warn!(kind, count = *n, "rejected input: {}", detail());
        }
    }

    /// Inputs refused so far.
    pub fn total(&self) -> u64 {
        self.total
    }

    /// Inputs refused so far, by kind, in name order.
    pub fn by_kind(&self) -> Vec<(&'static str, u64)> {
        let mut v: Vec<_> = self.by_kind.iter().map(|(k, n)| (*k, *n)).collect();
        v.sort();
        v
    }
}

/// Where an agent is in the run's episodes, as the episode events say.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
enum Phase {
    /// Before the first episode, or after the end event of the last one begun (`ended`: its
    /// end stamp; `None` before the first).
    Between { ended: Option<Time> },
    /// In the episode begun at `start`.
    In { start: Time },
}

/// One agent's state: its policies, the episode it is in, its random stream, its counts.
#[derive(Debug)]
pub struct Agent {
    id: usize,
    settings: Settings,
    task: Task,
    /// The policy in use and the one that takes over at the next episode.
    running: Option<AgentPolicy>,
    pending: Option<AgentPolicy>,
    received_version: u64,
    mode: ActMode,
    /// Start events by first-observation stamp, for boundaries not yet reached.
    starts: HashMap<Time, ActMode>,
    /// A first observation waiting for its start event, since when.
    deferred: Option<(JointState, Instant)>,
    phase: Phase,
    /// The newest observation stamp answered.
    last: Option<Time>,
    rng: ChaCha8Rng,
    rejected: Rejections,
    /// Candidate and activation buffers reused by every decision.
    scratch: ActScratch,
    /// The status last reported by [`Agent::status_update`].
    reported: Option<AgentStatus>,
}

impl Agent {
    /// Agent `id` of `task`, without a policy yet.
    pub fn new(id: usize, task: Task, settings: Settings) -> Result<Self> {
        if id >= task.n_agents {
            return Err(Error::NoSuchAgent { id, task: task.task.clone(), agents: task.n_agents });
        }
        if settings.k == 0 {
            return Err(Error::Zero { setting: "k" });
        }
        if settings.step_ns == 0 {
            return Err(Error::Zero { setting: "step_ns" });
        }
        Ok(Self {
            id,
            rng: ChaCha8Rng::seed_from_u64(settings.seed),
            settings,
            task,
            running: None,
            pending: None,
            received_version: 0,
            mode: ActMode::Sample,
            starts: HashMap::new(),
            deferred: None,
            phase: Phase::Between { ended: None },
            last: None,
            rejected: Rejections::default(),
            scratch: ActScratch::default(),
            reported: None,
        })
    }

    /// Runs the policy file `bytes` (`source` names it) from now on, whatever its version: the
    /// policy an agent starts with. An error says why it does not fit.
    pub fn run_policy(&mut self, bytes: &[u8], source: &str) -> Result<()> {
        let mut p = AgentPolicy::from_bytes(bytes)?;
        p.check_fits(&self.task, self.id)?;
        p.set_engine(self.settings.engine);
        info!(agent = self.id, version = p.version(), kind = p.kind(), source, "policy loaded");
        self.received_version = p.version();
        self.pending = None;
        self.running = Some(p);
        Ok(())
    }

    /// This agent's index.
    pub fn id(&self) -> usize {
        self.id
    }

    /// The task it acts in.
    pub fn task(&self) -> &Task {
        &self.task
    }

    /// How it decides.
    pub fn settings(&self) -> &Settings {
        &self.settings
    }

    /// The policy in use, if any.
    pub fn running(&self) -> Option<&AgentPolicy> {
        self.running.as_ref()
    }

    /// Refused inputs.
    pub fn rejections(&self) -> &Rejections {
        &self.rejected
    }

    /// Counts a refused input that never reached the core (undecodable bytes, say).
    pub fn reject(&mut self, kind: &'static str, detail: impl FnOnce() -> String) {
        self.rejected.reject(kind, detail);
    }

    /// Announced episode starts not reached yet.
    pub fn pending_starts(&self) -> usize {
        self.starts.len()
    }

    /// The status the agent reports (`/agent_<i>/status`).
    pub fn status(&self) -> AgentStatus {
        AgentStatus {
            agent: self.id,
            received_version: self.received_version,
            running_version: self.running.as_ref().map_or(0, AgentPolicy::version),
            rejected: self.rejected.total,
        }
    }

    /// The status, when it differs from the last one this returned (the first call always
    /// returns it): a policy received or swapped in, an input refused.
    pub fn status_update(&mut self) -> Option<AgentStatus> {
        let now = self.status();
        if self.reported.as_ref() == Some(&now) {
            return None;
        }
        self.reported = Some(now.clone());
        Some(now)
    }

    /// Takes a policy file from `source` if it fits this agent and is newer than the last one
    /// received; it takes effect at the next episode. False, counted and logged, otherwise.
    pub fn offer_policy(&mut self, bytes: &[u8], source: &str) -> bool {
        let p = AgentPolicy::from_bytes(bytes).and_then(|p| p.check_fits(&self.task, self.id).map(|()| p));
        match p {
            Ok(mut p) => {
                let v = p.version();
                if v <= self.received_version {
                    let last = self.received_version;
                    self.rejected.reject("old-policy", || format!("policy version {v} from {source} is not newer than {last}"));
                    return false;
                }
                p.set_engine(self.settings.engine);
                info!(agent = self.id, version = v, source, "policy received; it takes effect at the next episode");
                self.received_version = v;
                self.pending = Some(p);
                true
            }
            Err(e) => {
                self.rejected.reject("policy", || format!("policy from {source} refused: {e}"));
                false
            }
        }
    }

    /// An event of the run's episode topic; a start may release a first observation that
    /// waited for it, an end closes the episode it ends.
    pub fn episode_event(&mut self, event: EpisodeEvent, now: Instant) -> Option<JointState> {
        let (stamp, mode) = match event {
            EpisodeEvent::Start { stamp, mode, .. } => (stamp, mode),
            EpisodeEvent::End { stamp, .. } => {
                // The end of the episode in progress (an older episode's late end changes nothing).
                if let Phase::In { start } = self.phase {
                    if stamp >= start {
                        self.phase = Phase::Between { ended: Some(stamp) };
                    }
                }
                return None;
            }
            EpisodeEvent::CommandDone { .. } => return None,
        };
        if self.last.is_some_and(|last| stamp <= last) {
            self.rejected.reject("late-start", || {
                format!("the start event of the episode at {stamp:?} came after its first observation, which was answered in the previous episode's mode and policy; the episode runs on in them")
            });
            let newer = match self.phase {
                Phase::In { start } => stamp > start,
                Phase::Between { ended } => ended.is_none_or(|e| stamp > e),
            };
            if newer {
                self.phase = Phase::In { start: stamp };
            }
            return None;
        }
        self.starts.insert(stamp, mode);
        while self.starts.len() > MAX_PENDING_STARTS {
            let Some(&oldest) = self.starts.keys().min() else { break };
            self.starts.remove(&oldest);
            self.rejected.reject("start-never-followed", || format!("episode start at {oldest:?} never saw its first observation; forgotten"));
        }
        if self.deferred.as_ref().is_some_and(|(o, _)| o.header.stamp == stamp) {
            let (o, _) = self.deferred.take()?;
            return self.observation(o, now);
        }
        None
    }

    /// The time passed: a first observation that waited [`START_WAIT`] for its start event
    /// begins its episode anyway, in the previous episode's mode.
    pub fn tick(&mut self, now: Instant) -> Option<JointState> {
        if self.deferred.as_ref().is_none_or(|(_, since)| now.duration_since(*since) <= START_WAIT) {
            return None;
        }
        let (o, _) = self.deferred.take()?;
        warn!(agent = self.id, stamp = ?o.header.stamp, "no start event for this episode's first observation after {START_WAIT:?}; starting the episode anyway, in the previous episode's mode");
        self.starts.insert(o.header.stamp, self.mode);
        self.observation(o, now)
    }

    /// An observation: the action answering it (with its stamp), or none when it is refused or
    /// waits for its episode's start event.
    pub fn observation(&mut self, msg: JointState, now: Instant) -> Option<JointState> {
        let obs = match self.validate(&msg) {
            Ok(o) => o,
            Err((kind, why)) => {
                self.rejected.reject(kind, || why);
                return None;
            }
        };
        let stamp = msg.header.stamp;
        if !self.begin_episode(stamp) {
            let continues = match self.phase {
                Phase::In { start } => self.is_step_of(start, stamp),
                // The closed episode's terminal (or a late) observation.
                Phase::Between { ended: Some(end) } => stamp <= end,
                Phase::Between { ended: None } => false,
            };
            if !continues {
                self.deferred = Some((msg, now));
                return None;
            }
        }
        self.last = self.last.max(Some(stamp));
        match self.act(&obs) {
            Ok(a) => {
                let names = self.task.action_labels.get(self.id).cloned().unwrap_or_default();
                Some(JointState::with_effort(stamp, &Contract::agent_frame(self.id), names, a))
            }
            Err(e) => {
                self.rejected.reject("act", || e.to_string());
                None
            }
        }
    }

    /// Validates an observation; `Err` says why it is refused.
    fn validate(&self, msg: &JointState) -> std::result::Result<Vec<f32>, (&'static str, String)> {
        let want = self.task.obs_dims[self.id];
        if msg.position.len() != want {
            return Err(("length", format!("observation at {:?} has {} values, agent {} expects {want}", msg.header.stamp, msg.position.len(), self.id)));
        }
        if let Some(j) = msg.position.iter().position(|v| !v.is_finite()) {
            return Err(("non-finite", format!("observation at {:?} has a non-finite value at index {j}", msg.header.stamp)));
        }
        Ok(msg.position.iter().map(|&v| v as f32).collect())
    }

    /// Whether `stamp` is a later step (1 ..= the episode length) of the episode started at `start`.
    fn is_step_of(&self, start: Time, stamp: Time) -> bool {
        let (d, step) = (stamp.as_nanos() - start.as_nanos(), i64::from(self.settings.step_ns));
        d > 0 && d % step == 0 && d / step <= self.task.episode_len as i64
    }

    /// At an episode's first observation (the stamp of a start event): swaps in the pending
    /// policy and takes the announced mode; false for any other stamp.
    fn begin_episode(&mut self, stamp: Time) -> bool {
        let Some(mode) = self.starts.remove(&stamp) else { return false };
        self.starts.retain(|t, _| *t > stamp);
        self.mode = mode;
        self.phase = Phase::In { start: stamp };
        if let Some(p) = self.pending.take() {
            info!(agent = self.id, version = p.version(), kind = p.kind(), "policy swapped in at episode start");
            self.running = Some(p);
        }
        true
    }

    fn act(&mut self, obs: &[f32]) -> Result<Vec<f64>> {
        let mode = if self.settings.greedy || self.mode == ActMode::Greedy { Mode::Greedy } else { Mode::Sample };
        let a = match &self.running {
            Some(p) => p.act(obs, self.settings.k, mode, &mut self.rng, &mut self.scratch)?,
            None => {
                let (lo, hi) = self.task.action_box(self.id);
                let lo: Vec<f32> = lo.iter().map(|&v| v as f32).collect();
                let hi: Vec<f32> = hi.iter().map(|&v| v as f32).collect();
                macfn_flow::sample::uniform_action(&lo, &hi, &mut self.rng)?
            }
        };
        Ok(a.into_iter().map(f64::from).collect())
    }
}

#[cfg(test)]
mod tests;
