//! Driving the bridge over `/macfn/command` and following its episodes on
//! `/macfn/episode`, optionally collecting what the episodes did (global states
//! and each agent's terminal observation) for evaluation. Used by `macfn train`
//! and `macfn eval`.

use std::{collections::HashMap, time::Duration, time::Instant};

use anyhow::{bail, Result};
use futures::{FutureExt, StreamExt};
use indicatif::{ProgressBar, ProgressStyle};
use macfn_msgs::{
    contract::Contract,
    payload::{self, ActMode, Command, EpisodeEvent, EpisodeStatus},
    JointState, StringMsg, Time,
};
use ros2_client::{Publisher, Subscription};
use tracing::warn;

use crate::ros::{publish, sleep, RosNode, Shutdown};

/// A progress bar with rate and ETA.
pub fn bar(len: u64, what: &str) -> ProgressBar {
    let pb = ProgressBar::new(len);
    pb.set_style(ProgressStyle::with_template("{prefix:>12} [{bar:30}] {pos}/{len} {per_sec} eta {eta} {msg}").expect("static template").progress_chars("=> "));
    pb.set_prefix(what.to_owned());
    pb
}

/// One finished episode as seen from the topics.
#[derive(Debug, Clone)]
pub struct EpisodeRecord {
    pub ret: f64,
    /// Global states s_0..s_T (when collecting).
    pub states: Vec<Vec<f64>>,
    /// Each agent's terminal observation (when collecting).
    pub terminal_obs: Vec<Vec<f64>>,
}

/// Subscriptions to collect episode contents with.
pub struct Collect {
    pub state: Subscription<JointState>,
    pub obs: Vec<Subscription<JointState>>,
}

impl Collect {
    pub fn new(ros: &mut RosNode, c: &Contract, n_agents: usize) -> Result<Self> {
        let state = ros.subscription::<JointState>(&c.topics.state, false)?;
        let obs = (0..n_agents).map(|i| ros.subscription::<JointState>(&c.observation(i), false)).collect::<Result<_>>()?;
        Ok(Self { state, obs })
    }
}

pub struct BridgeClient {
    pub c: &'static Contract,
    cmd_pub: Publisher<StringMsg>,
    ep_sub: Subscription<StringMsg>,
    next_command: u64,
}

impl BridgeClient {
    pub fn new(ros: &mut RosNode) -> Result<Self> {
        let c = Contract::get();
        Ok(Self {
            cmd_pub: ros.publisher::<StringMsg>(&c.topics.command, false)?,
            ep_sub: ros.subscription::<StringMsg>(&c.topics.episode, false)?,
            c,
            next_command: 1,
        })
    }

    /// Is a bridge subscribed to the command topic?
    pub fn bridge_listening(&self, ros: &RosNode) -> bool {
        ros.matched_subscriptions(&self.c.topics.command, &self.cmd_pub) > 0
    }

    /// Asks the bridge to stop.
    pub fn shutdown_bridge(&mut self) -> Result<()> {
        let cmd = Command::Shutdown { command: self.next_command };
        self.next_command += 1;
        publish(&self.cmd_pub, &self.c.topics.command, StringMsg::new(payload::to_json(&cmd)))
    }

    /// Runs `episodes` episodes in `mode` and waits for them; returns the complete
    /// episodes (with states and terminal observations when `collect` is given)
    /// and the command id.
    pub async fn run(
        &mut self,
        episodes: usize,
        mode: ActMode,
        shutdown: &Shutdown,
        what: &str,
        collect: Option<&Collect>,
    ) -> Result<(Vec<EpisodeRecord>, u64)> {
        let command = self.next_command;
        self.next_command += 1;
        let cmd = Command::Run { command, episodes, mode };
        publish(&self.cmd_pub, &self.c.topics.command, StringMsg::new(payload::to_json(&cmd)))?;
        let pb = bar(episodes as u64, what);
        let mut events = Box::pin(self.ep_sub.async_stream());
        let never = || futures::stream::pending().boxed_local().fuse();
        let mut states = collect.map_or_else(never, |k| k.state.async_stream().boxed_local().fuse());
        let mut obs = match collect {
            Some(k) => {
                futures::stream::select_all(k.obs.iter().enumerate().map(|(i, s)| s.async_stream().map(move |r| (i, r)).boxed_local())).boxed_local().fuse()
            }
            None => futures::stream::pending().boxed_local().fuse(),
        };
        // Messages by stamp until their episode ends.
        let mut state_at: HashMap<Time, Vec<f64>> = HashMap::new();
        let mut obs_at: HashMap<(usize, Time), Vec<f64>> = HashMap::new();
        let mut starts: HashMap<u64, Time> = HashMap::new();
        let mut ends: Vec<(Time, Time, f64)> = Vec::new();
        let mut out = Vec::new();
        let mut last_progress = Instant::now();
        let n_agents = collect.map_or(0, |k| k.obs.len());
        let step_ns = i64::from(self.c.time.step_ns);
        loop {
            futures::select! {
                m = events.select_next_some() => {
                    let Ok((m, _)) = m else { continue };
                    match payload::parse::<EpisodeEvent>(&self.c.topics.episode, "EpisodeEvent", &m.data) {
                        Ok(EpisodeEvent::Start { command: cmd, episode, stamp, .. }) if cmd == command => {
                            starts.insert(episode, stamp);
                        }
                        Ok(EpisodeEvent::End { command: cmd, episode, status, reason, ret, stamp, .. }) if cmd == command => {
                            last_progress = Instant::now();
                            pb.inc(1);
                            match (status, starts.remove(&episode)) {
                                (EpisodeStatus::Complete, Some(start)) => ends.push((start, stamp, ret)),
                                (EpisodeStatus::Complete, None) => warn!(command, episode, "episode ended without a start event; left out"),
                                (EpisodeStatus::Aborted, _) => warn!(command, episode, "episode aborted: {reason}"),
                            }
                        }
                        Ok(EpisodeEvent::CommandDone { command: cmd, aborted, .. }) if cmd == command => {
                            pb.finish_and_clear();
                            if aborted > 0 {
                                warn!(command, aborted, "episodes aborted in {what}");
                            }
                            break;
                        }
                        Ok(_) => {}
                        Err(e) => warn!("{e}"),
                    }
                }
                s = states.select_next_some() => if let Ok((m, _)) = s { state_at.insert(m.header.stamp, m.position); },
                o = obs.select_next_some() => if let (i, Ok((m, _))) = o { obs_at.insert((i, m.header.stamp), m.position); },
                _ = sleep(Duration::from_secs(5)).fuse() => {
                    if last_progress.elapsed() > Duration::from_secs(120) {
                        bail!("the bridge made no progress on command {command} for 120 s");
                    }
                }
                _ = shutdown.wait().fuse() => bail!("interrupted"),
            }
        }
        // Messages of the last steps may still be in flight: drain briefly.
        if collect.is_some() {
            let deadline = Instant::now() + Duration::from_millis(500);
            while Instant::now() < deadline && ends.iter().any(|(_, e, _)| !state_at.contains_key(e) || (0..n_agents).any(|i| !obs_at.contains_key(&(i, *e)))) {
                futures::select! {
                    s = states.select_next_some() => if let Ok((m, _)) = s { state_at.insert(m.header.stamp, m.position); },
                    o = obs.select_next_some() => if let (i, Ok((m, _))) = o { obs_at.insert((i, m.header.stamp), m.position); },
                    _ = sleep(Duration::from_millis(20)).fuse() => {}
                }
            }
        }
        for (start, end, ret) in ends {
            let mut rec = EpisodeRecord { ret, states: Vec::new(), terminal_obs: Vec::new() };
            if collect.is_some() {
                let steps = (end.as_nanos() - start.as_nanos()) / step_ns;
                let st: Option<Vec<Vec<f64>>> = (0..=steps).map(|t| state_at.remove(&Time::from_nanos(start.as_nanos() + t * step_ns))).collect();
                let ob: Option<Vec<Vec<f64>>> = (0..n_agents).map(|i| obs_at.get(&(i, end)).cloned()).collect();
                match (st, ob) {
                    (Some(st), Some(ob)) => {
                        rec.states = st;
                        rec.terminal_obs = ob;
                    }
                    _ => {
                        warn!(command, "an episode's states or terminal observations did not all arrive; left out of the evaluation");
                        continue;
                    }
                }
            }
            out.push(rec);
        }
        Ok((out, command))
    }
}
