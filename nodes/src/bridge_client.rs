//! Driving the bridge over `/macfn/command` and following its episodes on
//! `/macfn/episode`, optionally collecting what the episodes did (global states
//! and each agent's terminal observation) for evaluation. Used by `macfn train`
//! and `macfn eval`.

use std::{time::Duration, time::Instant};

use anyhow::{bail, Result};
use futures::{stream::LocalBoxStream, FutureExt, StreamExt};
use indicatif::{ProgressBar, ProgressStyle};
use macfn_bags::{Assembler, Episode};
use macfn_msgs::{
    contract::{Contract, Topic},
    payload::{self, ActMode, Command, EpisodeEvent, EpisodeStatus},
    JointState, StringMsg, Task,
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
    /// The whole episode (when collecting): states, observations, actions, rewards.
    pub episode: Option<Episode>,
}

/// Subscriptions to collect episode contents with; the bags crate's [`Assembler`] puts
/// them together, by the same rules as for a recorded bag.
pub struct Collect {
    state: Subscription<JointState>,
    reward: Subscription<JointState>,
    obs: Vec<Subscription<JointState>>,
    actions: Vec<Subscription<JointState>>,
}

impl Collect {
    /// Subscribes to the per-step topics of `n` agents (before the bridge starts, so that
    /// discovery is done when the first episode runs).
    pub fn new(ros: &mut RosNode, n: usize) -> Result<Self> {
        Ok(Self {
            state: ros.subscription::<JointState>(Topic::State)?,
            reward: ros.subscription::<JointState>(Topic::Reward)?,
            obs: (0..n).map(|i| ros.subscription::<JointState>(Topic::Observation(i))).collect::<Result<_>>()?,
            actions: (0..n).map(|i| ros.subscription::<JointState>(Topic::Action(i))).collect::<Result<_>>()?,
        })
    }

    /// Every per-step message as one stream, already routed into the assembler's calls.
    fn messages(&self) -> LocalBoxStream<'_, (Topic, JointState)> {
        fn tag(t: Topic, s: &Subscription<JointState>) -> LocalBoxStream<'_, (Topic, JointState)> {
            s.async_stream().filter_map(move |r| futures::future::ready(r.ok().map(|(m, _)| (t, m)))).boxed_local()
        }
        let mut all = vec![tag(Topic::State, &self.state), tag(Topic::Reward, &self.reward)];
        all.extend(self.obs.iter().enumerate().map(|(i, s)| tag(Topic::Observation(i), s)));
        all.extend(self.actions.iter().enumerate().map(|(i, s)| tag(Topic::Action(i), s)));
        futures::stream::select_all(all).boxed_local()
    }
}

fn feed(asm: &mut Assembler, topic: Topic, m: JointState) {
    let stamp = m.header.stamp;
    match topic {
        Topic::State => asm.state(stamp, m.position),
        Topic::Reward => asm.reward(stamp, m.position),
        Topic::Observation(i) => asm.observation(i, stamp, m.position),
        Topic::Action(i) => asm.action(i, stamp, m.effort),
        _ => {}
    }
}

pub struct BridgeClient {
    pub c: Contract,
    cmd_pub: Publisher<StringMsg>,
    ep_sub: Subscription<StringMsg>,
    next_command: u64,
}

impl BridgeClient {
    pub fn new(ros: &mut RosNode) -> Result<Self> {
        Ok(Self {
            cmd_pub: ros.publisher::<StringMsg>(Topic::Command)?,
            ep_sub: ros.subscription::<StringMsg>(Topic::Episode)?,
            c: ros.contract().clone(),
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
    /// episodes (whole, assembled for `task`, when `collect` is given) and the command id.
    pub async fn run(
        &mut self,
        episodes: usize,
        mode: ActMode,
        shutdown: &Shutdown,
        what: &str,
        collect: Option<(&Collect, &Task)>,
    ) -> Result<(Vec<EpisodeRecord>, u64)> {
        let command = self.next_command;
        self.next_command += 1;
        let cmd = Command::Run { command, episodes, mode };
        publish(&self.cmd_pub, &self.c.topics.command, StringMsg::new(payload::to_json(&cmd)))?;
        let pb = bar(episodes as u64, what);
        let mut events = Box::pin(self.ep_sub.async_stream());
        let mut messages = match collect {
            Some((k, _)) => k.messages().fuse(),
            None => futures::stream::pending().boxed_local().fuse(),
        };
        let mut asm = Assembler::default();
        // The returns of the command's complete episodes, in end order.
        let mut ends: Vec<f64> = Vec::new();
        let mut last_progress = Instant::now();
        loop {
            futures::select! {
                m = events.select_next_some() => {
                    let Ok((m, _)) = m else { continue };
                    match payload::parse::<EpisodeEvent>(&self.c.topics.episode, "EpisodeEvent", &m.data) {
                        Ok(e @ EpisodeEvent::Start { command: cmd, .. }) if cmd == command => asm.event(e),
                        Ok(e @ EpisodeEvent::End { command: cmd, .. }) if cmd == command => {
                            last_progress = Instant::now();
                            pb.inc(1);
                            if let EpisodeEvent::End { episode, status, reason, ret, .. } = &e {
                                match status {
                                    EpisodeStatus::Complete => ends.push(*ret),
                                    EpisodeStatus::Aborted => warn!(command, episode, "episode aborted: {reason}"),
                                }
                            }
                            asm.event(e);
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
                m = messages.select_next_some() => feed(&mut asm, m.0, m.1),
                _ = sleep(Duration::from_secs(5)).fuse() => {
                    if last_progress.elapsed() > Duration::from_secs(120) {
                        bail!("the bridge made no progress on command {command} for 120 s");
                    }
                }
                _ = shutdown.wait().fuse() => bail!("interrupted"),
            }
        }
        let Some((_, task)) = collect else {
            return Ok((ends.into_iter().map(|ret| EpisodeRecord { ret, episode: None }).collect(), command));
        };
        // Messages of the last steps may still be in flight: drain briefly.
        let source = std::path::PathBuf::from(format!("{what} (command {command})"));
        let step_ns = i64::from(self.c.time.step_ns);
        let deadline = Instant::now() + Duration::from_millis(500);
        let mut got = asm.episodes(&source, task, step_ns);
        while got.complete.len() < ends.len() && Instant::now() < deadline {
            futures::select! {
                m = messages.select_next_some() => feed(&mut asm, m.0, m.1),
                _ = sleep(Duration::from_millis(20)).fuse() => got = asm.episodes(&source, task, step_ns),
            }
        }
        if got.complete.len() < ends.len() {
            // The deadline passed: take what arrived since the last look.
            got = asm.episodes(&source, task, step_ns);
        }
        if !got.incomplete.is_empty() {
            warn!(
                command,
                missing = got.incomplete.len(),
                "episodes whose messages did not all arrive are left out of the evaluation; first: {}",
                got.incomplete[0]
            );
        }
        let out = got.complete.into_iter().map(|e| EpisodeRecord { ret: e.ret, episode: Some(e) }).collect();
        Ok((out, command))
    }
}
