//! What the nodes report on `/diagnostics` (`diagnostic_msgs/msg/DiagnosticArray`, the
//! diagnostic aggregator's input), about once a second: one `DiagnosticStatus` per node,
//! named `<node name>: <what>` with the node's fully qualified name as hardware id, its
//! counters as key/value pairs. Building the messages needs no ROS; the nodes publish them.

use std::{collections::VecDeque, time::Duration};

use macfn_msgs::{DiagnosticArray, DiagnosticStatus, Header, KeyValue, Time};

/// How often a node publishes its diagnostics.
pub const PERIOD: Duration = Duration::from_secs(1);

/// The most recent decision latencies, for percentiles over a sliding window.
#[derive(Debug, Clone)]
pub struct Latencies {
    window: VecDeque<f64>,
    cap: usize,
    total: u64,
}

impl Default for Latencies {
    fn default() -> Self {
        Self::with_window(1000)
    }
}

impl Latencies {
    /// Keeps the last `cap` samples.
    pub fn with_window(cap: usize) -> Self {
        Self { window: VecDeque::with_capacity(cap), cap: cap.max(1), total: 0 }
    }
    pub fn record(&mut self, d: Duration) {
        if self.window.len() == self.cap {
            self.window.pop_front();
        }
        self.window.push_back(d.as_secs_f64() * 1e3);
        self.total += 1;
    }
    /// Every sample ever recorded.
    pub fn total(&self) -> u64 {
        self.total
    }
    /// The `q`-quantile (0..=1) of the window in milliseconds, nearest rank; `None` when empty.
    pub fn quantile_ms(&self, q: f64) -> Option<f64> {
        if self.window.is_empty() {
            return None;
        }
        let mut v: Vec<f64> = self.window.iter().copied().collect();
        v.sort_by(f64::total_cmp);
        let rank = ((q.clamp(0.0, 1.0) * v.len() as f64).ceil() as usize).clamp(1, v.len());
        Some(v[rank - 1])
    }
}

/// One component's status.
pub fn status(level: u8, name: String, message: String, hardware_id: &str, values: Vec<(String, String)>) -> DiagnosticStatus {
    DiagnosticStatus {
        level,
        name,
        message,
        hardware_id: hardware_id.to_owned(),
        values: values.into_iter().map(|(key, value)| KeyValue { key, value }).collect(),
    }
}

/// The array of `statuses`, stamped with the wall clock.
pub fn array(statuses: Vec<DiagnosticStatus>) -> DiagnosticArray {
    let now = std::time::SystemTime::now().duration_since(std::time::UNIX_EPOCH).unwrap_or_default();
    DiagnosticArray { header: Header { stamp: Time::from_nanos(now.as_nanos() as i64), frame_id: String::new() }, status: statuses }
}

/// A key/value pair.
pub fn kv(key: impl Into<String>, value: impl ToString) -> (String, String) {
    (key.into(), value.to_string())
}

/// A latency in milliseconds as a value ("" when there is none yet).
pub fn ms(v: Option<f64>) -> String {
    v.map_or_else(String::new, |v| format!("{v:.3}"))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn quantiles_are_nearest_rank_over_the_window() {
        let mut l = Latencies::with_window(100);
        assert_eq!(l.quantile_ms(0.5), None);
        // 1..=200 ms: the window holds 101..=200.
        for i in 1..=200u64 {
            l.record(Duration::from_millis(i));
        }
        assert_eq!(l.total(), 200);
        let q = |p| l.quantile_ms(p).unwrap().round() as u64;
        assert_eq!((q(0.5), q(0.9), q(0.99), q(1.0), q(0.0)), (150, 190, 199, 200, 101));
        let a = array(vec![status(DiagnosticStatus::WARN, "n: x".into(), "m".into(), "/n", vec![kv("k", 3)])]);
        assert_eq!(a.status[0].values, [KeyValue { key: "k".into(), value: "3".into() }]);
        assert!(a.header.stamp.sec > 1_600_000_000);
    }
}
