//! The round loop's in-process world: a [`Sim`] stepped in lockstep with one
//! [`macfn_agent::Agent`] per agent (the agent node's own core, each deciding from its own
//! observation only), recorded by the recorder's core (`macfn_bags::record::Router`) into
//! rosbag2-layout MCAP files. It implements the trainer's [`Collect`] and [`Deploy`], so
//! `macfn_trainer::rounds::run_rounds` runs Algorithm 1 here exactly as over ROS: the same
//! messages in the same order as the bridge, the agents and the trainer publish them, the same
//! bag files, read back by the same reader. What it leaves out is the transport.
//!
//! Per episode `e` (sim time from one second past the last stamp, steps of the contract's
//! `step_ns`): the start event; per step the clock, the state and every observation, every
//! agent's action, then the reward `[r, done]`; the terminal state and observations (the agents
//! answer them too, as nodes do); the end event. The layout of episode `e` is drawn from
//! `seed + e`, as the bridge seeds its environment. A command's end (`command_done`) closes its
//! bag file, as it does for the recorder node.

use std::{
    collections::HashMap,
    path::{Path, PathBuf},
    time::Instant,
};

use macfn_agent::{Agent, Settings};
use macfn_bags::record::{contract_topics, Message, Now, RecordOptions, Router};
use macfn_msgs::{
    cdr,
    contract::{Contract, Topic},
    payload::{to_json, ActMode, BagEvent, Command, EpisodeEvent, EpisodeStatus},
    ros::RosMessage,
    Clock, Header, JointState, StringMsg, Task, Time, UInt8MultiArray,
};
use macfn_trainer::rounds::{Collect, Collected, Deploy, External};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;

use crate::error::{Error, Result};
use crate::sim::Sim;

const NS: i64 = 1_000_000_000;

/// How the world's agents decide: what each agent node is started with.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct AgentOptions {
    /// Candidates per decision (`macfn agent --k`).
    pub k: usize,
    /// Seed of agent i's random stream: `seed + i` (the node's default `--seed` is its id: 0).
    pub seed: u64,
}

impl Default for AgentOptions {
    fn default() -> Self {
        Self { k: 1000, seed: 0 }
    }
}

/// A [`Sim`] with its agents and its recorder; see the module doc.
pub struct SimWorld {
    sim: Box<dyn Sim>,
    task: Task,
    contract: Contract,
    agents: Vec<Agent>,
    router: Option<Router>,
    /// Topic index in the recording by contract key.
    index: HashMap<Topic, usize>,
    /// Sequence numbers by publisher and topic.
    seq: HashMap<(String, usize), i64>,
    seed: u64,
    episode: u64,
    command: u64,
    last_ns: i64,
}

impl SimWorld {
    /// The world of `sim` with the bridge's `seed`, recording into `bags` (created).
    pub fn new(sim: Box<dyn Sim>, seed: u64, agents: AgentOptions, contract: &Contract, bags: &Path) -> Result<Self> {
        let mut info = sim.info();
        info.seed = seed;
        let task = Task::try_from(info)?;
        std::fs::create_dir_all(bags).map_err(|source| macfn_bags::record::Error::Io { path: bags.to_owned(), source })?;
        let topics = contract_topics(contract, task.n_agents);
        let index = topics.iter().enumerate().map(|(k, (key, _))| (*key, k)).collect();
        let opts = RecordOptions::new(bags, u32::try_from(contract.qos.depth).unwrap_or(u32::MAX), i64::from(contract.time.step_ns));
        let router = Router::open(opts, topics.into_iter().map(|(_, t)| t).collect(), Now::system())?;
        let agents = (0..task.n_agents)
            .map(|i| {
                let settings =
                    Settings { k: agents.k, greedy: false, seed: agents.seed + i as u64, engine: Default::default(), step_ns: contract.time.step_ns };
                Agent::new(i, task.clone(), settings)
            })
            .collect::<std::result::Result<Vec<_>, _>>()?;
        let mut world =
            Self { sim, task, contract: contract.clone(), agents, router: Some(router), index, seq: HashMap::new(), seed, episode: 0, command: 0, last_ns: 0 };
        world.publish(Topic::Task, "bridge", &StringMsg::new(to_json(world.task.info())), None, None)?;
        world.statuses()?;
        Ok(world)
    }

    /// The task as the world announces it.
    pub fn task(&self) -> &Task {
        &self.task
    }

    /// Closes the recording (the open file, as a recorder stopped at the run's end leaves it);
    /// every file it wrote.
    pub fn finish(mut self) -> Result<Vec<PathBuf>> {
        match self.router.take() {
            Some(r) => Ok(r.finish(Now::system())?.files),
            None => Ok(Vec::new()),
        }
    }

    /// Records one message of `publisher` on `key`; the recorder's bag events.
    fn publish<M: RosMessage>(&mut self, key: Topic, publisher: &str, m: &M, stamp: Option<Time>, event: Option<EpisodeEvent>) -> Result<Vec<BagEvent>> {
        let topic = self.index[&key];
        let seq = self.seq.entry((publisher.to_owned(), topic)).or_insert(0);
        *seq += 1;
        let now = Now::system();
        let msg = Message {
            topic,
            cdr: cdr::encode(m),
            stamp: stamp.map(|s| s.as_nanos()),
            publish_ns: Some(now.wall_ns),
            seq: *seq,
            publisher: publisher.to_owned(),
            event,
        };
        let router = self.router.as_mut().expect("the recording is open until finish");
        Ok(router.message(msg, now)?)
    }

    fn event(&mut self, event: EpisodeEvent) -> Result<Vec<BagEvent>> {
        self.publish(Topic::Episode, "bridge", &StringMsg::new(to_json(&event)), None, Some(event.clone()))
    }

    /// Every agent's status that changed, on its latched topic.
    fn statuses(&mut self) -> Result<()> {
        for i in 0..self.agents.len() {
            if let Some(s) = self.agents[i].status_update() {
                self.publish(Topic::Status(i), &format!("agent_{i}"), &StringMsg::new(to_json(&s)), None, None)?;
            }
        }
        Ok(())
    }

    fn step_message(&self, frame: &str, names: Vec<String>, stamp: Time, values: &[f32]) -> JointState {
        JointState {
            header: Header { stamp, frame_id: frame.to_owned() },
            name: names,
            position: values.iter().map(|&v| f64::from(v)).collect(),
            ..Default::default()
        }
    }

    /// Publishes the clock, the state and every observation at `stamp`; every agent's answer.
    fn observe(&mut self, stamp: Time, now: Instant) -> Result<Vec<Vec<f32>>> {
        self.publish(Topic::Clock, "bridge", &Clock { clock: stamp }, Some(stamp), None)?;
        let state = self.sim.state();
        let names = (0..state.len()).map(|k| format!("s{k}")).collect();
        let msg = self.step_message("world", names, stamp, &state);
        self.publish(Topic::State, "bridge", &msg, Some(stamp), None)?;
        let mut actions = Vec::with_capacity(self.agents.len());
        for i in 0..self.agents.len() {
            let msg = self.step_message(&Contract::agent_frame(i), self.task.obs_labels[i].clone(), stamp, &self.sim.observe(i));
            self.publish(Topic::Observation(i), "bridge", &msg, Some(stamp), None)?;
            let action = self.agents[i].observation(msg, now).ok_or(Error::NoAction { agent: i, stamp })?;
            self.publish(Topic::Action(i), &format!("agent_{i}"), &action, Some(stamp), None)?;
            actions.push(action.effort.iter().map(|&v| v as f32).collect());
        }
        self.statuses()?;
        Ok(actions)
    }

    /// Runs one episode of `command`; its return.
    fn episode(&mut self, command: u64, mode: ActMode) -> Result<f64> {
        let (e, seed) = (self.episode, self.seed + self.episode);
        self.episode += 1;
        let step_ns = i64::from(self.contract.time.step_ns);
        // The bridge's rule: the first whole second more than a full episode's steps after the last stamp.
        let base = ((self.last_ns + self.task.episode_len as i64 * step_ns) / NS + 1) * NS;
        let now = Instant::now();
        self.sim.reset(&mut ChaCha8Rng::seed_from_u64(seed));
        let start = EpisodeEvent::Start { episode: e, command, seed, mode, stamp: Time::from_nanos(base) };
        self.event(start.clone())?;
        for a in &mut self.agents {
            a.episode_event(start.clone(), now);
        }
        let len = self.task.episode_len;
        let mut ret = 0.0f64;
        for t in 0..=len {
            let stamp = Time::from_nanos(base + t as i64 * step_ns);
            self.last_ns = stamp.as_nanos();
            let actions = self.observe(stamp, now)?;
            if t == len {
                break;
            }
            let r = self.sim.step(&actions);
            ret += r;
            let done = if t + 1 == len { 1.0 } else { 0.0 };
            let msg = JointState {
                header: Header { stamp, frame_id: "world".into() },
                name: vec!["reward".into(), "done".into()],
                position: vec![r, done],
                ..Default::default()
            };
            self.publish(Topic::Reward, "bridge", &msg, Some(stamp), None)?;
        }
        let end = EpisodeEvent::End {
            episode: e,
            command,
            status: EpisodeStatus::Complete,
            reason: String::new(),
            steps: len,
            ret,
            stamp: Time::from_nanos(self.last_ns),
        };
        self.event(end.clone())?;
        for a in &mut self.agents {
            a.episode_event(end.clone(), now);
        }
        Ok(ret)
    }

    /// Runs `episodes` episodes in `mode`: the returns and the files the command's bag took.
    pub fn run(&mut self, episodes: usize, mode: ActMode) -> Result<Collected> {
        self.command += 1;
        let command = self.command;
        self.publish(Topic::Command, "trainer", &StringMsg::new(to_json(&Command::Run { command, episodes, mode })), None, None)?;
        let returns = (0..episodes).map(|_| self.episode(command, mode)).collect::<Result<Vec<_>>>()?;
        let done = EpisodeEvent::CommandDone { command, episodes, aborted: 0, returns: returns.clone() };
        let events = self.event(done)?;
        let files = events
            .into_iter()
            .find_map(|ev| match ev {
                BagEvent::Closed { path, command: Some(c), split_files, .. } if c == command => {
                    Some(split_files.into_iter().chain([path]).map(PathBuf::from).collect())
                }
                _ => None,
            })
            .ok_or(Error::NoBag { command })?;
        Ok(Collected { returns, files })
    }

    /// Every agent runs `policies[i]` (policy files) from now on, as a node started with
    /// `--weights` does.
    pub fn start_with(&mut self, policies: &[Vec<u8>]) -> Result<()> {
        if policies.len() != self.agents.len() {
            return Err(Error::Policies { given: policies.len(), agents: self.agents.len() });
        }
        for (a, bytes) in self.agents.iter_mut().zip(policies) {
            a.run_policy(bytes, "a policy file given at start")?;
        }
        self.statuses()
    }

    /// Hands agent i `weights[i]` of version `version`, as the trainer's latched policy topics do.
    pub fn hand_out(&mut self, version: u64, weights: &[(PathBuf, Vec<u8>)]) -> Result<()> {
        if weights.len() != self.agents.len() {
            return Err(Error::Policies { given: weights.len(), agents: self.agents.len() });
        }
        for (i, (_, bytes)) in weights.iter().enumerate() {
            let msg = UInt8MultiArray { data: bytes.clone(), ..Default::default() };
            self.publish(Topic::Policy(i), "trainer", &msg, None, None)?;
            let source = self.contract.policy(i);
            self.agents[i].offer_policy(bytes, &source);
        }
        self.statuses()?;
        for (i, a) in self.agents.iter().enumerate() {
            let s = a.status();
            if s.received_version < version {
                return Err(Error::Refused { agent: i, version, received: s.received_version });
            }
        }
        Ok(())
    }
}

impl Collect for SimWorld {
    fn collect(&mut self, episodes: usize, mode: ActMode, _label: &str) -> std::result::Result<Collected, External> {
        Ok(self.run(episodes, mode)?)
    }
}

impl Deploy for SimWorld {
    fn deploy(&mut self, version: u64, weights: &[(PathBuf, Vec<u8>)]) -> std::result::Result<(), External> {
        Ok(self.hand_out(version, weights)?)
    }
}

impl Drop for SimWorld {
    fn drop(&mut self) {
        if let Some(r) = self.router.take() {
            if let Err(e) = r.finish(Now::system()) {
                tracing::warn!(error = %e, "closing the in-process world's recording");
            }
        }
    }
}
