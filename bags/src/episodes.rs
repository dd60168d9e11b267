//! Assembles complete episodes from decoded topics, matching by stamp: one bag's (the
//! reader), or a live run's ([`Assembler`], fed message by message by `macfn eval`).
//!
//! An episode `e` that starts at stamp `s` and ends complete after `T` steps has, at
//! stamps `s + t * step_ns`: the state and every agent's observation for `t = 0..=T`,
//! every agent's action and the reward for `t = 0..T` (actions answering the terminal
//! observation are ignored). Nothing is padded: any missing, duplicated, mis-sized or
//! non-finite piece makes the episode incomplete.

use std::collections::{BTreeMap, HashMap};
use std::path::{Path, PathBuf};

use macfn_msgs::payload::{ActMode, EpisodeEvent, EpisodeStatus, TaskInfo};
use macfn_msgs::Time;

/// Vectors keyed by stamp (ns): every message at a stamp, in file order (a stranger's
/// malformed message may share a stamp with the run's own).
#[derive(Debug, Default)]
pub(crate) struct Series {
    pub by_stamp: BTreeMap<i64, Vec<Vec<f64>>>,
}

impl Series {
    pub(crate) fn insert(&mut self, stamp: i64, v: Vec<f64>) {
        self.by_stamp.entry(stamp).or_default().push(v);
    }
}

/// Why `v` is not `dim` finite values, if it is not.
fn malformed(v: &[f64], dim: usize) -> Option<String> {
    if v.len() != dim {
        return Some(format!("has length {} instead of {dim}", v.len()));
    }
    v.iter().position(|x| !x.is_finite()).map(|k| format!("has non-finite entry {k} ({})", v[k]))
}

/// The per-step topics of a run, keyed by stamp.
#[derive(Debug, Default)]
pub(crate) struct StepData {
    pub states: Series,
    /// `[reward, done]` as published.
    pub rewards: Series,
    pub obs: BTreeMap<usize, Series>,
    pub actions: BTreeMap<usize, Series>,
}

impl StepData {
    /// The messages that are not the task's width of finite values (a stranger's, or a broken
    /// publisher's): how many, and the first one's topic, stamp and fault. Episodes are built
    /// from the well-formed messages only; these are skipped.
    pub(crate) fn malformed(&self, task: &TaskInfo) -> (usize, Option<String>) {
        let mut series: Vec<(String, &Series, usize)> = vec![("state".into(), &self.states, task.state_dim), ("reward".into(), &self.rewards, 2)];
        for (i, s) in self.obs.iter().filter(|(i, _)| **i < task.n_agents) {
            series.push((format!("observation of agent {i}"), s, task.obs_dims[*i]));
        }
        for (i, s) in self.actions.iter().filter(|(i, _)| **i < task.n_agents) {
            series.push((format!("action of agent {i}"), s, task.action_dims[*i]));
        }
        let (mut count, mut first) = (0, None);
        for (what, s, dim) in series {
            for (stamp, v) in s.by_stamp.iter().flat_map(|(stamp, all)| all.iter().map(move |v| (stamp, v))) {
                if let Some(why) = malformed(v, dim) {
                    count += 1;
                    first.get_or_insert_with(|| format!("{what} at stamp {} {why}", stamp_str(*stamp)));
                }
            }
        }
        (count, first)
    }

    /// A warning for `file` if any message is malformed for `task`, and how many are.
    pub(crate) fn malformed_warning(&self, file: &Path, task: &TaskInfo) -> (usize, Option<String>) {
        let (n, first) = self.malformed(task);
        (
            n,
            first.map(|first| {
                format!("{}: {n} step message(s) are not the task's width of finite values and were skipped (the first: {first})", file.display())
            }),
        )
    }
}

/// Complete episodes from messages as they arrive (sans I/O): feed the episode events and
/// the stamped per-step messages in any order, then ask for the episodes. The same rules as
/// for a bag apply: nothing is padded, a missing or broken piece leaves an episode incomplete.
#[derive(Debug, Default)]
pub struct Assembler {
    events: Vec<EpisodeEvent>,
    steps: StepData,
}

/// What [`Assembler::episodes`] found.
#[derive(Debug, Default)]
pub struct Assembled {
    pub complete: Vec<Episode>,
    pub aborted: usize,
    /// One line per incomplete episode, saying what is missing.
    pub incomplete: Vec<String>,
    /// Non-fatal notes (a return that differs from the sum of the rewards).
    pub warnings: Vec<String>,
}

impl Assembler {
    /// An event of `/macfn/episode`.
    pub fn event(&mut self, e: EpisodeEvent) {
        self.events.push(e);
    }
    /// `/macfn/state` at `stamp`.
    pub fn state(&mut self, stamp: Time, position: Vec<f64>) {
        self.steps.states.insert(stamp.as_nanos(), position);
    }
    /// `/macfn/reward` (`[reward, done]`) at `stamp`.
    pub fn reward(&mut self, stamp: Time, position: Vec<f64>) {
        self.steps.rewards.insert(stamp.as_nanos(), position);
    }
    /// Agent `i`'s observation at `stamp`.
    pub fn observation(&mut self, agent: usize, stamp: Time, position: Vec<f64>) {
        self.steps.obs.entry(agent).or_default().insert(stamp.as_nanos(), position);
    }
    /// Agent `i`'s action at `stamp`.
    pub fn action(&mut self, agent: usize, stamp: Time, effort: Vec<f64>) {
        self.steps.actions.entry(agent).or_default().insert(stamp.as_nanos(), effort);
    }

    /// The episodes ended so far, in start order; `source` names them in messages.
    pub fn episodes(&self, source: &Path, task: &TaskInfo, step_ns: i64) -> Assembled {
        let mut out = Assembled::default();
        for o in assemble(source, &self.events, &self.steps, task, step_ns, &mut out.warnings) {
            match o {
                Outcome::Complete(e) => out.complete.push(e),
                Outcome::Aborted => out.aborted += 1,
                Outcome::Incomplete(w) => out.incomplete.push(w),
            }
        }
        out
    }
}

/// One complete episode.
#[derive(Clone, Debug, PartialEq)]
pub struct Episode {
    /// The bag it came from.
    pub file: PathBuf,
    pub episode: u64,
    pub command: u64,
    pub seed: u64,
    pub mode: ActMode,
    /// Global state `s_t`, `t = 0..=T`.
    pub states: Vec<Vec<f64>>,
    /// `obs[i][t]` = `o_t^i`, `t = 0..=T`.
    pub obs: Vec<Vec<Vec<f64>>>,
    /// `actions[i][t]` = `a_t^i`, `t = 0..T`.
    pub actions: Vec<Vec<Vec<f64>>>,
    /// `r_t`, `t = 0..T`.
    pub rewards: Vec<f64>,
    /// The return reported by the end event.
    pub ret: f64,
}

impl Episode {
    /// Number of steps `T`.
    pub fn steps(&self) -> usize {
        self.rewards.len()
    }
}

/// What became of one episode found in a bag.
#[derive(Debug)]
pub(crate) enum Outcome {
    Complete(Episode),
    Aborted,
    /// The message names the file, the episode and what is missing.
    Incomplete(String),
}

struct Start {
    seed: u64,
    mode: ActMode,
    stamp: Time,
}

/// At most this many problems are listed per episode.
const MAX_PROBLEMS: usize = 6;

fn stamp_str(ns: i64) -> String {
    let t = Time::from_nanos(ns);
    format!("{}.{:09}", t.sec, t.nanosec)
}

/// Outcomes in the order the episodes appear in the bag; `warnings` gets non-fatal notes.
pub(crate) fn assemble(file: &Path, events: &[EpisodeEvent], steps: &StepData, task: &TaskInfo, step_ns: i64, warnings: &mut Vec<String>) -> Vec<Outcome> {
    let f = file.display();
    let mut pending: HashMap<(u64, u64), (usize, Start)> = HashMap::new();
    let mut out: Vec<(usize, Outcome)> = Vec::new();
    for (idx, ev) in events.iter().enumerate() {
        match ev {
            EpisodeEvent::Start { episode, command, seed, mode, stamp } => {
                let start = Start { seed: *seed, mode: *mode, stamp: *stamp };
                if let Some((i, _)) = pending.insert((*command, *episode), (idx, start)) {
                    out.push((i, Outcome::Incomplete(format!("{f}: episode {episode} (command {command}): started again before its end event"))));
                }
            }
            EpisodeEvent::End { episode, command, status, steps: t_len, ret, stamp, .. } => {
                let start = pending.remove(&(*command, *episode));
                if *status == EpisodeStatus::Aborted {
                    out.push((idx, Outcome::Aborted));
                    continue;
                }
                let Some((i, start)) = start else {
                    out.push((
                        idx,
                        Outcome::Incomplete(format!("{f}: episode {episode} (command {command}): end event without start event (bag begins mid-episode?)")),
                    ));
                    continue;
                };
                let o = build(file, *episode, *command, &start, *t_len, *ret, *stamp, steps, task, step_ns, warnings);
                out.push((i, o));
            }
            EpisodeEvent::CommandDone { .. } => {}
        }
    }
    for ((command, episode), (i, _)) in pending {
        out.push((i, Outcome::Incomplete(format!("{f}: episode {episode} (command {command}): no end event (bag cut?)"))));
    }
    out.sort_by_key(|(i, _)| *i);
    out.into_iter().map(|(_, o)| o).collect()
}

/// Looks up a vector of length `dim` at `stamp`; records a problem otherwise.
fn take(series: Option<&Series>, stamp: i64, dim: usize, what: &str, t: usize, problems: &mut Vec<String>) -> Option<Vec<f64>> {
    let s = stamp_str(stamp);
    let Some(series) = series else {
        problems.push(format!("{what} missing at t={t} (stamp {s}; topic never seen)"));
        return None;
    };
    let Some(all) = series.by_stamp.get(&stamp) else {
        problems.push(format!("{what} missing at t={t} (stamp {s})"));
        return None;
    };
    let mut good = all.iter().filter(|v| malformed(v, dim).is_none());
    match (good.next(), good.next()) {
        (Some(v), None) => Some(v.clone()),
        (Some(_), Some(_)) => {
            problems.push(format!("{what} published twice at t={t} (stamp {s})"));
            None
        }
        (None, _) => {
            let why = all.first().and_then(|v| malformed(v, dim)).unwrap_or_default();
            problems.push(format!("{what} at t={t} {why}"));
            None
        }
    }
}

#[allow(clippy::too_many_arguments)]
fn build(
    file: &Path,
    episode: u64,
    command: u64,
    start: &Start,
    t_len: usize,
    ret: f64,
    end_stamp: Time,
    steps: &StepData,
    task: &TaskInfo,
    step_ns: i64,
    warnings: &mut Vec<String>,
) -> Outcome {
    let name = format!("{}: episode {episode} (command {command})", file.display());
    let incomplete = |what: String| Outcome::Incomplete(format!("{name}: incomplete: {what}"));
    if t_len > task.episode_len {
        return incomplete(format!("{t_len} steps, more than the task's episode_len {}", task.episode_len));
    }
    let s0 = start.stamp.as_nanos();
    let stamp_of = |t: usize| i64::try_from(t).ok().and_then(|t| t.checked_mul(step_ns)).and_then(|d| d.checked_add(s0));
    let Some(last) = stamp_of(t_len) else {
        return incomplete(format!("{t_len} steps overflow the stamp range"));
    };
    if end_stamp.as_nanos() != last {
        return incomplete(format!("end stamp {} is not start {} + {t_len} steps", stamp_str(end_stamp.as_nanos()), stamp_str(s0)));
    }
    let n = task.n_agents;
    let mut problems = Vec::new();
    let mut states = Vec::new();
    let mut obs: Vec<Vec<Vec<f64>>> = vec![Vec::new(); n];
    let mut actions: Vec<Vec<Vec<f64>>> = vec![Vec::new(); n];
    let mut rewards = Vec::new();
    for t in 0..=t_len {
        if problems.len() >= MAX_PROBLEMS {
            break;
        }
        let Some(stamp) = stamp_of(t) else { break };
        if let Some(v) = take(Some(&steps.states), stamp, task.state_dim, "state", t, &mut problems) {
            states.push(v);
        }
        for i in 0..n {
            let what = format!("observation of agent {i}");
            if let Some(v) = take(steps.obs.get(&i), stamp, task.obs_dims[i], &what, t, &mut problems) {
                obs[i].push(v);
            }
            if t < t_len {
                let what = format!("action of agent {i}");
                if let Some(v) = take(steps.actions.get(&i), stamp, task.action_dims[i], &what, t, &mut problems) {
                    actions[i].push(v);
                }
            }
        }
        if t < t_len {
            if let Some(v) = take(Some(&steps.rewards), stamp, 2, "reward", t, &mut problems) {
                if v[1] != 0.0 && t + 1 < t_len {
                    problems.push(format!("reward at t={t} says done before the last step {}", t_len - 1));
                }
                rewards.push(v[0]);
            }
        }
    }
    if !problems.is_empty() {
        return incomplete(problems.join("; "));
    }
    if !ret.is_finite() {
        return incomplete(format!("return {ret} is not finite"));
    }
    let sum: f64 = rewards.iter().sum();
    if (sum - ret).abs() > 1e-6 * ret.abs().max(1.0) {
        warnings.push(format!("{name}: end event return {ret} differs from the sum of rewards {sum}"));
    }
    Outcome::Complete(Episode { file: file.to_path_buf(), episode, command, seed: start.seed, mode: start.mode, states, obs, actions, rewards, ret })
}

#[cfg(test)]
mod tests {
    use super::*;
    use macfn_msgs::Task;

    const STEP: i64 = 10_000_000;

    /// A two-step episode of `synthetic_task(2)` fed message by message, out of order;
    /// `skip` leaves out agent 1's action at t = 1.
    fn feed(skip: bool) -> Assembler {
        let task = crate::testing::synthetic_task(2);
        let mut a = Assembler::default();
        let t0 = Time::new(3, 0);
        let at = |t: i64| Time::from_nanos(t0.as_nanos() + t * STEP);
        a.event(EpisodeEvent::Start { episode: 4, command: 2, seed: 9, mode: ActMode::Greedy, stamp: t0 });
        for t in (0..=2).rev() {
            a.state(at(t), vec![t as f64; task.state_dim]);
            for i in 0..2 {
                a.observation(i, at(t), vec![(10 * i) as f64 + t as f64; task.obs_dims[i]]);
                if t < 2 && !(skip && i == 1 && t == 1) {
                    a.action(i, at(t), vec![0.5; 2]);
                }
            }
            if t < 2 {
                a.reward(at(t), vec![t as f64, (t == 1) as u8 as f64]);
            }
        }
        a.event(EpisodeEvent::End { episode: 4, command: 2, status: EpisodeStatus::Complete, reason: String::new(), steps: 2, ret: 1.0, stamp: at(2) });
        a
    }

    #[test]
    fn a_live_episode_is_assembled_like_a_bag_one() {
        let task = Task::try_from(crate::testing::synthetic_task(2)).unwrap();
        let got = feed(false).episodes(Path::new("live"), &task, STEP);
        assert_eq!((got.complete.len(), got.aborted, got.incomplete.len()), (1, 0, 0), "{got:?}");
        let e = &got.complete[0];
        assert_eq!((e.episode, e.command, e.seed, e.mode, e.steps()), (4, 2, 9, ActMode::Greedy, 2));
        assert_eq!(e.states, [vec![0.0; 3], vec![1.0; 3], vec![2.0; 3]]);
        assert_eq!(e.obs[1][2], [12.0; 3]);
        assert_eq!(e.rewards, [0.0, 1.0]);

        let got = feed(true).episodes(Path::new("live"), &task, STEP);
        assert_eq!((got.complete.len(), got.incomplete.len()), (0, 1));
        assert!(got.incomplete[0].contains("action of agent 1 missing at t=1"), "{:?}", got.incomplete);
    }
}
