//! Synthetic runs written through [`BagWriter`] exactly as the recorder would, following
//! the topic contract, for tests here and in the trainer. Values are a closed form of
//! (episode, t, agent, entry) so a reader can be checked field by field.

use std::path::Path;

use macfn_msgs::contract::Contract;
use macfn_msgs::payload::{to_json, ActMode, Command, EpisodeEvent, EpisodeStatus, TaskInfo};
use macfn_msgs::ros::RosMessage;
use macfn_msgs::{cdr, Clock, JointState, StringMsg, Time};

use crate::episodes::Episode;
use crate::error::Result;
use crate::writer::{BagWriter, QosProfileInfo, WriterOptions};

/// What happens to a synthetic episode.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Fate {
    Complete,
    /// End event with status aborted after the given steps.
    Aborted,
    /// The action of `agent` at step `t` is not published.
    MissingAction {
        agent: usize,
        t: usize,
    },
    /// The observation of `agent` at step `t` is not published.
    MissingObs {
        agent: usize,
        t: usize,
    },
    /// The state at step `t` has a NaN.
    NanState {
        t: usize,
    },
    /// No end event (the bag was cut).
    NoEnd,
    /// No start event (the bag begins mid-episode).
    NoStart,
}

#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct SyntheticEpisode {
    pub steps: usize,
    pub mode: ActMode,
    pub fate: Fate,
}

impl SyntheticEpisode {
    pub fn complete(steps: usize) -> Self {
        Self { steps, mode: ActMode::Sample, fate: Fate::Complete }
    }
    pub fn with(steps: usize, fate: Fate) -> Self {
        Self { steps, mode: ActMode::Sample, fate }
    }
}

/// A task with `n_agents` agents: obs dims 2, 3, 2, 3, ..., action dim 2, state dim 3.
pub fn synthetic_task(n_agents: usize) -> TaskInfo {
    let obs_dims: Vec<usize> = (0..n_agents).map(|i| 2 + i % 2).collect();
    let action_dims = vec![2; n_agents];
    TaskInfo {
        task: "synthetic-line".into(),
        n_agents,
        obs_labels: obs_dims.iter().map(|&d| (0..d).map(|k| format!("o{k}")).collect()).collect(),
        action_labels: action_dims.iter().map(|&d| (0..d).map(|k| format!("a{k}")).collect()).collect(),
        action_low: vec![vec![-1.0; 2]; n_agents],
        action_high: vec![vec![1.0; 2]; n_agents],
        obs_dims,
        action_dims,
        state_dim: 3,
        episode_len: 25,
        seed: 7,
        arena: None,
        diversity: None,
    }
}

/// The closed form of every value: `kind` 0 state, 1 obs, 2 action.
pub fn value(episode: u64, t: usize, agent: usize, k: usize, kind: u8) -> f64 {
    episode as f64 * 1000.0 + t as f64 * 10.0 + agent as f64 + k as f64 * 0.125 + f64::from(kind) * 0.015625
}

/// The reward of step `t`.
pub fn reward(episode: u64, t: usize) -> f64 {
    0.5 * t as f64 + episode as f64
}

/// A run to write.
#[derive(Clone, Debug)]
pub struct SyntheticRun {
    pub task: TaskInfo,
    pub episodes: Vec<SyntheticEpisode>,
    pub writer: WriterOptions,
    pub command: u64,
    /// Number of the first episode.
    pub first_episode: u64,
    /// Sim second at which the first episode starts.
    pub start_sec: i32,
    /// Malformed messages of a stranger between the run's own, on every topic the reader
    /// decodes (text that is no JSON, JSON that is no payload, a task that does not validate,
    /// bytes that are no CDR); a reader must skip them and find the same episodes.
    pub strangers: bool,
}

struct Out {
    w: BagWriter,
    seq: u32,
    log: u64,
}

impl Out {
    fn put<M: RosMessage>(&mut self, ch: u16, msg: &M) -> Result<()> {
        self.put_bytes(ch, &cdr::encode(msg))
    }

    fn put_bytes(&mut self, ch: u16, bytes: &[u8]) -> Result<()> {
        self.seq += 1;
        self.log += 1_000;
        self.w.write(ch, self.seq, self.log, self.log, bytes)
    }

    /// The malformed messages of [`SyntheticRun::strangers`]: the number written.
    /// A stranger's malformed messages: episode events and tasks that are no payload, bytes
    /// that are no CDR, and on every step channel, at `stamp` (the next step's), vectors with
    /// a NaN or of no length, before the run's own messages of that stamp.
    fn strangers(&mut self, ch_task: u16, ch_ep: u16, step_channels: &[u16], stamp: Time) -> Result<usize> {
        let texts = ["{not json", "[[[[[[[[", r#"{"event":"start","episode":"one"}"#, "null"];
        for t in texts {
            self.put(ch_ep, &StringMsg::new(t))?;
        }
        let mut bad_task = synthetic_task(2);
        bad_task.n_agents = 0;
        self.put(ch_task, &StringMsg::new(to_json(&bad_task)))?;
        self.put(ch_task, &StringMsg::new("{\"task\": 7}"))?;
        for &ch in step_channels {
            self.put_bytes(ch, &[0, 1, 0, 0, 0xff, 0xff, 0xff])?;
            self.put(ch, &JointState::with_position(stamp, "stranger", vec![], vec![f64::NAN; 3]))?;
            self.put(ch, &JointState::with_position(stamp, "stranger", vec![], vec![]))?;
        }
        Ok(texts.len() + 2 + 3 * step_channels.len())
    }
}

impl SyntheticRun {
    pub fn new(n_agents: usize, episodes: Vec<SyntheticEpisode>) -> Self {
        Self { task: synthetic_task(n_agents), episodes, writer: WriterOptions::default(), command: 1, first_episode: 0, start_sec: 1, strangers: false }
    }

    /// Writes and closes the bag; returns the episodes a reader must find complete.
    pub fn write(&self, path: &Path) -> Result<Vec<Episode>> {
        Ok(self.write_summarised(path)?.0)
    }

    /// [`write`](Self::write), also returning what the writer reports of the file (for a
    /// directory's `metadata.yaml`, [`crate::BagMetadata::add_file`]).
    pub fn write_summarised(&self, path: &Path) -> Result<(Vec<Episode>, crate::BagSummary)> {
        let (out, expected, _) = self.write_open(path, false)?;
        let summary = out.w.finish()?;
        Ok((expected, summary))
    }

    /// Writes the bag like a recorder killed at the end: each episode is flushed after its
    /// end event, then half of one more episode is written and the writer is leaked
    /// without closing the file. Returns the episodes a reader must still find complete.
    pub fn write_killed(&self, path: &Path) -> Result<Vec<Episode>> {
        let (out, expected, _) = self.write_open(path, true)?;
        std::mem::forget(out);
        Ok(expected)
    }

    /// Writes and closes the bag with [`SyntheticRun::strangers`]: the episodes a reader must
    /// find complete and the number of malformed messages among the run's.
    pub fn write_with_strangers(&self, path: &Path) -> Result<(Vec<Episode>, usize)> {
        let run = SyntheticRun { strangers: true, ..self.clone() };
        let (out, expected, strangers) = run.write_open(path, false)?;
        out.w.finish()?;
        Ok((expected, strangers))
    }

    #[allow(clippy::needless_range_loop)]
    fn write_open(&self, path: &Path, killed: bool) -> Result<(Out, Vec<Episode>, usize)> {
        let c = &Contract::default();
        let t = &c.topics;
        let task = &self.task;
        let mut w = BagWriter::create(path, self.writer)?;
        let js = JointState::type_name();
        let st = StringMsg::type_name();
        let q = |key: &str| QosProfileInfo::for_key(c, key);
        let ch_task = w.add_channel(&t.task, &st, &q("task"))?;
        let ch_ep = w.add_channel(&t.episode, &st, &q("episode"))?;
        let ch_cmd = w.add_channel(&t.command, &st, &q("command"))?;
        let ch_clock = w.add_channel(&t.clock, &Clock::type_name(), &q("clock"))?;
        let ch_state = w.add_channel(&t.state, &js, &q("state"))?;
        let ch_reward = w.add_channel(&t.reward, &js, &q("reward"))?;
        let mut ch_obs = Vec::new();
        let mut ch_act = Vec::new();
        for i in 0..task.n_agents {
            ch_obs.push(w.add_channel(&c.observation(i), &js, &q("observation"))?);
            ch_act.push(w.add_channel(&c.action(i), &js, &q("action"))?);
        }
        let mut out = Out { w, seq: 0, log: 1_700_000_000_000_000_000 };
        let mut strangers = 0;
        let step_channels: Vec<u16> = [ch_state, ch_reward].into_iter().chain(ch_obs.iter().copied()).chain(ch_act.iter().copied()).collect();
        if self.strangers {
            strangers += out.strangers(ch_task, ch_ep, &step_channels, Time::new(self.start_sec, 0))?;
        }
        out.put(ch_task, &StringMsg::new(to_json(task)))?;
        let cmd = Command::Run { command: self.command, episodes: self.episodes.len(), mode: ActMode::Sample };
        out.put(ch_cmd, &StringMsg::new(to_json(&cmd)))?;
        let step_ns = i64::from(c.time.step_ns);
        let mut sec = self.start_sec;
        let mut expected = Vec::new();
        let mut returns = Vec::new();
        let n_eps = self.episodes.len() + usize::from(killed);
        for idx in 0..n_eps {
            let (spec, last_half) = match self.episodes.get(idx) {
                Some(s) => (*s, false),
                None => (SyntheticEpisode::complete(4), true),
            };
            let e = self.first_episode + idx as u64;
            let s0 = Time::new(sec, 0).as_nanos();
            let stamp = |t: usize| Time::from_nanos(s0 + t as i64 * step_ns);
            let big_t = spec.steps;
            if spec.fate != Fate::NoStart {
                let ev = EpisodeEvent::Start { episode: e, command: self.command, seed: 100 + e, mode: spec.mode, stamp: stamp(0) };
                out.put(ch_ep, &StringMsg::new(to_json(&ev)))?;
            }
            if self.strangers {
                strangers += out.strangers(ch_task, ch_ep, &step_channels, stamp(0))?;
            }
            let mut ep = Episode {
                file: path.to_path_buf(),
                episode: e,
                command: self.command,
                seed: 100 + e,
                mode: spec.mode,
                states: vec![],
                obs: vec![vec![]; task.n_agents],
                actions: vec![vec![]; task.n_agents],
                rewards: vec![],
                ret: 0.0,
            };
            let last_t = if last_half { big_t / 2 } else { big_t };
            for step in 0..=last_t {
                let s = stamp(step);
                out.put(ch_clock, &Clock { clock: s })?;
                let mut state: Vec<f64> = (0..task.state_dim).map(|k| value(e, step, 0, k, 0)).collect();
                if spec.fate == (Fate::NanState { t: step }) {
                    state[1] = f64::NAN;
                }
                ep.states.push(state.clone());
                out.put(ch_state, &JointState::with_position(s, "world", vec![], state))?;
                for i in 0..task.n_agents {
                    let o: Vec<f64> = (0..task.obs_dims[i]).map(|k| value(e, step, i, k, 1)).collect();
                    ep.obs[i].push(o.clone());
                    if spec.fate != (Fate::MissingObs { agent: i, t: step }) {
                        let frame = Contract::agent_frame(i);
                        out.put(ch_obs[i], &JointState::with_position(s, &frame, task.obs_labels[i].clone(), o))?;
                    }
                }
                // Agents answer every observation, the terminal one too (the reader ignores it).
                for i in 0..task.n_agents {
                    let a: Vec<f64> = (0..task.action_dims[i]).map(|k| value(e, step, i, k, 2)).collect();
                    if step < big_t {
                        ep.actions[i].push(a.clone());
                    }
                    if spec.fate != (Fate::MissingAction { agent: i, t: step }) {
                        let frame = Contract::agent_frame(i);
                        out.put(ch_act[i], &JointState::with_effort(s, &frame, task.action_labels[i].clone(), a))?;
                    }
                }
                if step < big_t {
                    let r = reward(e, step);
                    ep.rewards.push(r);
                    let done = if step + 1 == big_t { 1.0 } else { 0.0 };
                    let names = vec!["reward".to_owned(), "done".to_owned()];
                    out.put(ch_reward, &JointState::with_position(s, "world", names, vec![r, done]))?;
                }
            }
            if last_half {
                break;
            }
            ep.ret = ep.rewards.iter().sum();
            let status = if spec.fate == Fate::Aborted { EpisodeStatus::Aborted } else { EpisodeStatus::Complete };
            if spec.fate != Fate::NoEnd {
                let ev = EpisodeEvent::End {
                    episode: e,
                    command: self.command,
                    status,
                    reason: if status == EpisodeStatus::Aborted { "agent 1 timed out".into() } else { String::new() },
                    steps: big_t,
                    ret: ep.ret,
                    stamp: stamp(big_t),
                };
                out.put(ch_ep, &StringMsg::new(to_json(&ev)))?;
            }
            if spec.fate == Fate::Complete {
                returns.push(ep.ret);
                expected.push(ep);
            }
            if killed {
                out.w.flush()?;
            }
            sec = Time::from_nanos(stamp(big_t).as_nanos()).sec + 1;
        }
        if !killed {
            let aborted = self.episodes.iter().filter(|s| s.fate == Fate::Aborted).count();
            let done = EpisodeEvent::CommandDone { command: self.command, episodes: self.episodes.len(), aborted, returns };
            out.put(ch_ep, &StringMsg::new(to_json(&done)))?;
        }
        Ok((out, expected, strangers))
    }
}

/// Writes a closed bag of `episodes` with `n_agents` agents; returns the complete episodes.
pub fn write_synthetic_run(path: &Path, n_agents: usize, episodes: &[SyntheticEpisode]) -> Result<Vec<Episode>> {
    SyntheticRun::new(n_agents, episodes.to_vec()).write(path)
}
