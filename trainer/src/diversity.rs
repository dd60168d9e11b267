//! Number of distinctive trajectories (the paper's diversity metric): a
//! trajectory counts when its distance to every trajectory counted before is
//! above a threshold. Distance: the mean over steps of the Euclidean distance
//! between the global states (`s_0..s_T`), so two runs that visit the same
//! states in the same order are the same trajectory. Only complete episodes are
//! offered (aborted ones never reach the trainer); trajectories of different
//! lengths are always distinct.

/// The trajectories kept so far.
#[derive(Debug, Clone)]
pub struct Distinct {
    threshold: f64,
    kept: Vec<Vec<Vec<f64>>>,
}

impl Distinct {
    pub fn new(threshold: f64) -> Self {
        Self { threshold, kept: Vec::new() }
    }

    pub fn threshold(&self) -> f64 {
        self.threshold
    }

    /// Number of distinctive trajectories so far.
    pub fn count(&self) -> usize {
        self.kept.len()
    }

    /// Offers one trajectory of states; returns whether it was distinctive.
    pub fn offer(&mut self, states: &[Vec<f64>]) -> bool {
        let distinct = self.kept.iter().all(|k| distance(k, states) > self.threshold);
        if distinct {
            self.kept.push(states.to_vec());
        }
        distinct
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

    #[test]
    fn counts_only_trajectories_farther_than_the_threshold() {
        let line = |dx: f64| (0..4).map(|t| vec![t as f64 + dx, 0.0]).collect::<Vec<_>>();
        let mut d = Distinct::new(0.5);
        assert!(d.offer(&line(0.0)));
        assert!(!d.offer(&line(0.3)), "0.3 away on every step: mean distance 0.3 < 0.5");
        assert!(d.offer(&line(0.6)));
        assert!(!d.offer(&line(0.0)));
        assert!(d.offer(&line(0.0)[..3]), "another length is another trajectory");
        assert_eq!(d.count(), 3);
    }
}
