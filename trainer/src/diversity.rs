//! Number of distinctive trajectories (the paper's diversity metric): among the
//! *valid* trajectories (return at least the task's `valid_return`), one counts when its
//! distance to every trajectory counted before is above a threshold. Distance: the mean
//! over steps of the Euclidean distance between the global states (`s_0..s_T`), so two
//! runs that visit the same states in the same order are the same trajectory. Only
//! complete episodes are offered (aborted ones never reach the trainer); trajectories of
//! different lengths are always distinct. Both thresholds come from the task
//! ([`macfn_msgs::Task::diversity`], chosen per task in sim_bridge/README.md) unless
//! overridden; a task without a rule counts every complete episode as valid, with
//! [`DEFAULT_DISTANCE`].

use macfn_msgs::{payload::Diversity, Task};

/// The distance threshold where neither the task nor the caller gives one.
pub const DEFAULT_DISTANCE: f64 = 1.0;

/// The rule of `task` with the caller's overrides: `distance` and `valid_return` replace the
/// task's values where given; without a task rule every return is valid.
pub fn rule(task: &Task, distance: Option<f64>, valid_return: Option<f64>) -> Diversity {
    let base = task.diversity().copied().unwrap_or(Diversity { valid_return: f64::NEG_INFINITY, distance: DEFAULT_DISTANCE });
    Diversity { valid_return: valid_return.unwrap_or(base.valid_return), distance: distance.unwrap_or(base.distance) }
}

/// What [`Distinct::offer`] made of a trajectory.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Offered {
    /// Its return is below the validity threshold: not counted.
    Invalid,
    /// Valid, but within the distance threshold of one kept before.
    Similar,
    /// Valid and farther than the threshold from every one kept: counted.
    Distinct,
}

/// The trajectories kept so far.
#[derive(Debug, Clone)]
pub struct Distinct {
    rule: Diversity,
    valid: usize,
    kept: Vec<Vec<Vec<f64>>>,
}

impl Distinct {
    /// Valid: return >= `rule.valid_return` (`f64::NEG_INFINITY`: every trajectory);
    /// distinct: farther than `rule.distance`.
    pub fn new(rule: Diversity) -> Self {
        Self { rule, valid: 0, kept: Vec::new() }
    }

    /// Every trajectory valid, distinct beyond `threshold` (the count before validity).
    pub fn all_valid(threshold: f64) -> Self {
        Self::new(Diversity { valid_return: f64::NEG_INFINITY, distance: threshold })
    }

    pub fn threshold(&self) -> f64 {
        self.rule.distance
    }

    pub fn valid_return(&self) -> f64 {
        self.rule.valid_return
    }

    /// Number of valid distinctive trajectories so far.
    pub fn count(&self) -> usize {
        self.kept.len()
    }

    /// Number of valid trajectories offered so far (distinct or not).
    pub fn valid(&self) -> usize {
        self.valid
    }

    /// Offers one trajectory of states with its return.
    pub fn offer(&mut self, states: &[Vec<f64>], ret: f64) -> Offered {
        if ret.is_nan() || ret < self.rule.valid_return {
            return Offered::Invalid;
        }
        self.valid += 1;
        if self.kept.iter().all(|k| distance(k, states) > self.rule.distance) {
            self.kept.push(states.to_vec());
            Offered::Distinct
        } else {
            Offered::Similar
        }
    }
}

fn distance(a: &[Vec<f64>], b: &[Vec<f64>]) -> f64 {
    if a.len() != b.len() || a.is_empty() {
        return f64::INFINITY;
    }
    let sum: f64 = a
        .iter()
        .zip(b)
        .map(|(x, y)| if x.len() != y.len() { f64::INFINITY } else { x.iter().zip(y).map(|(p, q)| (p - q) * (p - q)).sum::<f64>().sqrt() })
        .sum();
    sum / a.len() as f64
}

#[cfg(test)]
mod tests {
    use super::*;

    fn line(dx: f64) -> Vec<Vec<f64>> {
        (0..4).map(|t| vec![t as f64 + dx, 0.0]).collect()
    }

    #[test]
    fn counts_only_trajectories_farther_than_the_threshold() {
        let mut d = Distinct::all_valid(0.5);
        assert_eq!(d.offer(&line(0.0), 0.0), Offered::Distinct);
        assert_eq!(d.offer(&line(0.3), 0.0), Offered::Similar, "0.3 away on every step: mean distance 0.3 < 0.5");
        assert_eq!(d.offer(&line(0.6), -5.0), Offered::Distinct);
        assert_eq!(d.offer(&line(0.0), 0.0), Offered::Similar);
        assert_eq!(d.offer(&line(0.0)[..3], 0.0), Offered::Distinct, "another length is another trajectory");
        assert_eq!((d.count(), d.valid()), (3, 5));
    }

    #[test]
    fn only_valid_trajectories_count_and_an_invalid_one_keeps_nothing() {
        let mut d = Distinct::new(Diversity { valid_return: 1.0, distance: 0.5 });
        // Far apart but below the validity threshold: none counts (ignoring validity gives 3).
        for dx in [0.0, 1.0, 2.0] {
            assert_eq!(d.offer(&line(dx), 0.99), Offered::Invalid);
        }
        assert_eq!((d.count(), d.valid()), (0, 0));
        // An invalid trajectory is not kept, so a valid one near it still counts.
        assert_eq!(d.offer(&line(0.1), 1.0), Offered::Distinct, "the bound is inclusive");
        assert_eq!(d.offer(&line(0.2), 2.0), Offered::Similar);
        assert_eq!(d.offer(&line(5.0), f64::NAN), Offered::Invalid, "a NaN return is not valid");
        assert_eq!((d.count(), d.valid()), (1, 2));
    }

    #[test]
    fn the_task_rule_applies_unless_overridden() {
        let task = Task::try_from(macfn_bags::testing::synthetic_task(2)).unwrap();
        assert_eq!(rule(&task, None, None), Diversity { valid_return: f64::NEG_INFINITY, distance: DEFAULT_DISTANCE });
        let task = task.with_diversity(Some(Diversity { valid_return: 2.0, distance: 3.0 })).unwrap();
        assert_eq!(rule(&task, None, None), Diversity { valid_return: 2.0, distance: 3.0 });
        assert_eq!(rule(&task, Some(0.5), None), Diversity { valid_return: 2.0, distance: 0.5 });
        assert_eq!(rule(&task, None, Some(-1.0)), Diversity { valid_return: -1.0, distance: 3.0 });
    }
}
