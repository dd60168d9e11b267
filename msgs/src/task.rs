//! [`Task`]: a [`TaskInfo`] from the wire, checked once at the boundary so that nothing
//! downstream (the agent node, the trainer, the bag reader) indexes an unchecked vector.
//!
//! Checked: at least one agent; every per-agent vector (`obs_dims`, `action_dims`,
//! `action_low`, `action_high`, `obs_labels`, `action_labels`) has `n_agents` entries;
//! dimensions are at least 1 and match their labels; each action box has one finite
//! `low < high` pair per action dimension; the episode has at least one step; an arena's
//! position entries exist in every observation and its bounds are finite and ordered; a
//! diversity rule has a finite `valid_return` and a finite `distance > 0`.
//!
//! The diversity rule (the JSON key `diversity` of the task payload, optional) is held by
//! the `Task`, not by the `TaskInfo` struct: [`Task::parse`] and `Task`'s serde read and
//! write it next to the TaskInfo fields, so a Task round-trips the whole payload, while
//! `TaskInfo` (built field by field in several crates) keeps its fields and ignores the key.

use std::ops::Deref;

use serde::{Deserialize, Serialize};

use crate::{
    payload::{Diversity, TaskInfo},
    Error, Result,
};

/// A validated [`TaskInfo`]; read its fields through `Deref`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(try_from = "TaskInfo", into = "TaskInfo")]
pub struct Task(TaskInfo);

impl TryFrom<TaskInfo> for Task {
    type Error = Error;

    fn try_from(t: TaskInfo) -> Result<Self> {
        let bad = |detail: String| Err(Error::Task { task: t.task.clone(), detail });
        let n = t.n_agents;
        if n == 0 {
            return bad("n_agents is 0".into());
        }
        for (name, len) in [
            ("obs_dims", t.obs_dims.len()),
            ("action_dims", t.action_dims.len()),
            ("action_low", t.action_low.len()),
            ("action_high", t.action_high.len()),
            ("obs_labels", t.obs_labels.len()),
            ("action_labels", t.action_labels.len()),
        ] {
            if len != n {
                return bad(format!("{name} has {len} entries for n_agents = {n}"));
            }
        }
        for i in 0..n {
            let (od, ad) = (t.obs_dims[i], t.action_dims[i]);
            if od == 0 || ad == 0 {
                return bad(format!("agent {i} has obs_dims {od} and action_dims {ad}; both must be at least 1"));
            }
            if t.obs_labels[i].len() != od || t.action_labels[i].len() != ad {
                return bad(format!(
                    "agent {i} has {} obs labels for obs_dims {od} and {} action labels for action_dims {ad}",
                    t.obs_labels[i].len(),
                    t.action_labels[i].len()
                ));
            }
            if t.action_low[i].len() != ad || t.action_high[i].len() != ad {
                return bad(format!(
                    "the action box of agent {i} has {} lower and {} upper bounds for action_dims {ad}",
                    t.action_low[i].len(),
                    t.action_high[i].len()
                ));
            }
            for (k, (&lo, &hi)) in t.action_low[i].iter().zip(&t.action_high[i]).enumerate() {
                if !(lo.is_finite() && hi.is_finite() && lo < hi) {
                    return bad(format!("the action box of agent {i} has [{lo}, {hi}] in entry {k}; it needs finite low < high"));
                }
            }
        }
        if t.episode_len == 0 {
            return bad("episode_len is 0".into());
        }
        if let Some(a) = &t.arena {
            if let Some((i, d)) = t.obs_dims.iter().enumerate().find(|(_, &d)| a.position.iter().any(|&p| p >= d)) {
                return bad(format!("arena position entries {:?} do not exist in agent {i}'s observation of {d} entries", a.position));
            }
            let [lo, hi] = a.bounds;
            if !(lo.is_finite() && hi.is_finite() && lo < hi) {
                return bad(format!("arena bounds [{lo}, {hi}] need finite low < high"));
            }
        }
        if let Some(d) = &t.diversity {
            if !(d.valid_return.is_finite() && d.distance.is_finite() && d.distance > 0.0) {
                return bad(format!("diversity valid_return {} and distance {} need a finite return and a finite distance > 0", d.valid_return, d.distance));
            }
        }
        Ok(Self(t))
    }
}

impl From<Task> for TaskInfo {
    fn from(t: Task) -> Self {
        t.0
    }
}

impl Deref for Task {
    type Target = TaskInfo;
    fn deref(&self) -> &TaskInfo {
        &self.0
    }
}

impl Task {
    /// Parses and checks a TaskInfo JSON payload received on `topic` (with its `diversity`).
    pub fn parse(topic: &str, data: &str) -> Result<Self> {
        Self::try_from(crate::payload::parse::<TaskInfo>(topic, "TaskInfo", data)?)
    }

    /// This task with the diversity rule `d` (checked: finite `valid_return`, finite `distance > 0`).
    pub fn with_diversity(self, d: Option<Diversity>) -> Result<Self> {
        Self::try_from(TaskInfo { diversity: d, ..self.0 })
    }

    /// The task's distinctive-trajectory rule, if the bridge sent one.
    pub fn diversity(&self) -> Option<&Diversity> {
        self.0.diversity.as_ref()
    }

    /// The wire form.
    pub fn info(&self) -> &TaskInfo {
        &self.0
    }

    /// Agent `i`'s action box as (low, high); `i < n_agents`.
    pub fn action_box(&self, i: usize) -> (&[f64], &[f64]) {
        (&self.0.action_low[i], &self.0.action_high[i])
    }

    /// [`TaskInfo::difference`]: the first field that keeps two tasks from sharing data.
    pub fn difference(&self, other: &Task) -> Option<(&'static str, String, String)> {
        self.0.difference(&other.0)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::payload::{Arena, Diversity};

    fn info() -> TaskInfo {
        TaskInfo {
            task: "t".into(),
            n_agents: 2,
            obs_dims: vec![3, 2],
            action_dims: vec![1, 2],
            action_low: vec![vec![-1.0], vec![0.0, 0.0]],
            action_high: vec![vec![1.0], vec![1.0, 1.0]],
            state_dim: 4,
            episode_len: 5,
            seed: 0,
            obs_labels: vec![vec!["x".into(), "y".into(), "t".into()], vec!["x".into(), "t".into()]],
            action_labels: vec![vec!["a".into()], vec!["a".into(), "b".into()]],
            arena: Some(Arena { position: [0, 1], bounds: [-1.0, 13.0], proportional_target: true }),
            diversity: None,
        }
    }

    #[test]
    fn a_consistent_task_passes_and_round_trips() {
        let t = Task::try_from(info()).unwrap();
        assert_eq!(t.action_box(1), (&[0.0, 0.0][..], &[1.0, 1.0][..]));
        let json = crate::payload::to_json(&t);
        assert_eq!(json, crate::payload::to_json(&info()));
        assert_eq!(Task::parse("/t", &json).unwrap(), t);
    }

    #[test]
    fn every_inconsistency_is_refused_with_its_values() {
        type Edit = fn(&mut TaskInfo);
        let cases: [(Edit, &str); 12] = [
            (|t| t.n_agents = 0, "n_agents is 0"),
            (|t| t.n_agents = 3, "obs_dims has 2 entries for n_agents = 3"),
            (|t| t.action_high.pop().map(drop).unwrap_or(()), "action_high has 1 entries"),
            (|t| t.obs_labels.truncate(1), "obs_labels has 1 entries"),
            (|t| t.obs_dims[1] = 0, "obs_dims 0"),
            (|t| t.obs_dims[1] = 3, "2 obs labels for obs_dims 3"),
            (|t| t.action_low[1].pop().map(drop).unwrap_or(()), "1 lower and 2 upper bounds"),
            (|t| t.action_low[0][0] = 1.0, "[1, 1] in entry 0"),
            (|t| t.action_high[1][1] = f64::NAN, "[0, NaN] in entry 1"),
            (|t| t.episode_len = 0, "episode_len is 0"),
            (|t| t.arena.as_mut().unwrap().position = [0, 2], "agent 1's observation of 2 entries"),
            (|t| t.arena.as_mut().unwrap().bounds = [3.0, 3.0], "bounds [3, 3]"),
        ];
        for (edit, want) in cases {
            let mut t = info();
            edit(&mut t);
            let e = Task::try_from(t).unwrap_err().to_string();
            assert!(e.contains(want), "expected {want:?} in {e:?}");
        }
        // The JSON path checks too.
        let mut t = info();
        t.action_dims[0] = 2;
        assert!(Task::parse("/t", &crate::payload::to_json(&t)).is_err());
    }

    #[test]
    fn the_diversity_rule_travels_with_the_task_and_is_checked() {
        let d = Diversity { valid_return: 2.0, distance: 0.5 };
        let t = Task::try_from(info()).unwrap().with_diversity(Some(d)).unwrap();
        assert_eq!(t.diversity(), Some(&d));
        let json = crate::payload::to_json(&t);
        assert!(json.contains(r#""diversity":{"valid_return":2.0,"distance":0.5}"#), "{json}");
        assert_eq!(Task::parse("/t", &json).unwrap(), t);
        // Without the key: no rule, and the payload is the TaskInfo's.
        assert_eq!(Task::parse("/t", &crate::payload::to_json(&info())).unwrap().diversity(), None);
        for (bad, want) in [((f64::NAN, 1.0), "valid_return NaN"), ((1.0, 0.0), "distance 0"), ((1.0, -1.0), "distance -1"), ((1.0, f64::INFINITY), "inf")] {
            let e = Task::try_from(info()).unwrap().with_diversity(Some(Diversity { valid_return: bad.0, distance: bad.1 })).unwrap_err().to_string();
            assert!(e.contains(want), "expected {want:?} in {e:?}");
        }
        let text = json.replace(r#""distance":0.5"#, r#""distance":-0.5"#);
        assert!(Task::parse("/t", &text).unwrap_err().to_string().contains("distance -0.5"));
        let text = json.replace(r#""distance":0.5"#, r#""distance":0.5,"x":1"#);
        assert!(Task::parse("/t", &text).is_err(), "unknown fields in diversity are refused");
    }

    #[test]
    fn difference_names_the_first_field_that_matters() {
        let a = Task::try_from(info()).unwrap();
        let mut b = info();
        b.seed = 9;
        b.obs_labels[0][0] = "u".into();
        assert_eq!(a.difference(&Task::try_from(b.clone()).unwrap()), None);
        b.state_dim = 5;
        assert_eq!(a.difference(&Task::try_from(b).unwrap()), Some(("state_dim", "4".into(), "5".into())));
    }
}
