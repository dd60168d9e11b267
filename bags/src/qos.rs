//! The QoS profile a publisher offered, as rosbag2 (Jazzy, metadata version 9) stores it: in
//! the channel metadata `offered_qos_profiles` (a YAML list of profiles, one per publisher)
//! and in `metadata.yaml` (the same list, nested). Policies are written by name
//! (`keep_last`, `reliable`, ...), durations as `{sec, nsec}` with rmw's infinite value.
//!
//! Decoding ([`QosProfileInfo::from_yaml`]) follows rosbag2's `qos.cpp`: a profile whose
//! `history` is an integer is read with the integer policies of metadata versions up to 8.

use std::fmt::Write as _;

use yaml_rust2::Yaml;

/// One rmw QoS policy enum: each value with its integer (metadata versions <= 8) and its
/// name (version 9); anything else decodes to `Unknown`, which rmw also reports for what DDS
/// does not announce (a discovered publisher's history).
macro_rules! rmw_policy {
    ($(#[$doc:meta])* $name:ident { $($variant:ident = $int:literal, $text:literal;)* }) => {
        $(#[$doc])*
        #[derive(Clone, Copy, Debug, PartialEq, Eq)]
        pub enum $name {
            $($variant,)*
            Unknown,
        }

        impl $name {
            /// rosbag2's name of the value (`keep_last`, `reliable`, ...).
            pub fn name(self) -> &'static str {
                match self {
                    $(Self::$variant => $text,)*
                    Self::Unknown => "unknown",
                }
            }

            fn decode(v: &PolicyValue) -> Self {
                match v {
                    $(PolicyValue::Int($int) => Self::$variant,)*
                    PolicyValue::Name(n) => match n.as_str() {
                        $($text => Self::$variant,)*
                        _ => Self::Unknown,
                    },
                    PolicyValue::Int(_) => Self::Unknown,
                }
            }
        }
    };
}

rmw_policy! {
    /// History policy (`rmw_qos_history_policy_t`).
    History { SystemDefault = 0, "system_default"; KeepLast = 1, "keep_last"; KeepAll = 2, "keep_all"; }
}
rmw_policy! {
    /// Reliability policy (`rmw_qos_reliability_policy_t`).
    Reliability { SystemDefault = 0, "system_default"; Reliable = 1, "reliable"; BestEffort = 2, "best_effort"; }
}
rmw_policy! {
    /// Durability policy (`rmw_qos_durability_policy_t`).
    Durability { SystemDefault = 0, "system_default"; TransientLocal = 1, "transient_local"; Volatile = 2, "volatile"; }
}
rmw_policy! {
    /// Liveliness policy (`rmw_qos_liveliness_policy_t`; 2, the deprecated manual-by-node, is `Unknown`).
    Liveliness { SystemDefault = 0, "system_default"; Automatic = 1, "automatic"; ManualByTopic = 3, "manual_by_topic"; }
}

/// A duration as rmw gives it (`rmw_time_t`).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct RmwTime {
    pub sec: u64,
    pub nsec: u64,
}

impl RmwTime {
    /// rmw's infinite duration (`RMW_DURATION_INFINITE`), as rosbag2 prints it.
    pub const INFINITE: Self = Self { sec: 9_223_372_036, nsec: 854_775_807 };

    /// From nanoseconds; `None` (no such policy) and anything at or past rmw's infinity are infinite.
    pub fn from_nanos(ns: Option<u64>) -> Self {
        match ns {
            Some(ns) if ns < 9_223_372_036_854_775_807 => Self { sec: ns / 1_000_000_000, nsec: ns % 1_000_000_000 },
            _ => Self::INFINITE,
        }
    }
}

/// The QoS a topic's publisher offered, as rosbag2 stores it with the channel.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct QosProfileInfo {
    pub history: History,
    pub depth: u32,
    pub reliability: Reliability,
    pub durability: Durability,
    pub deadline: RmwTime,
    pub lifespan: RmwTime,
    pub liveliness: Liveliness,
    pub liveliness_lease_duration: RmwTime,
    pub avoid_ros_namespace_conventions: bool,
}

impl QosProfileInfo {
    /// Reliable, volatile, keep-last `depth`; deadline, lifespan, lease infinite, liveliness automatic.
    pub fn reliable(depth: u32) -> Self {
        Self {
            history: History::KeepLast,
            depth,
            reliability: Reliability::Reliable,
            durability: Durability::Volatile,
            deadline: RmwTime::INFINITE,
            lifespan: RmwTime::INFINITE,
            liveliness: Liveliness::Automatic,
            liveliness_lease_duration: RmwTime::INFINITE,
            avoid_ros_namespace_conventions: false,
        }
    }

    /// Reliable, transient-local, keep-last 1 (latched topics).
    pub fn latched() -> Self {
        Self { durability: Durability::TransientLocal, ..Self::reliable(1) }
    }

    /// The contract's QoS of the topic with key `key` (`"task"`, `"observation"`, ...).
    pub fn for_key(contract: &macfn_msgs::contract::Contract, key: &str) -> Self {
        if contract.is_latched(key) {
            Self::latched()
        } else {
            Self::reliable(u32::try_from(contract.qos.depth).unwrap_or(u32::MAX))
        }
    }

    /// One entry of rosbag2's YAML list, each line prefixed by `indent`.
    pub(crate) fn yaml_entry(&self, indent: &str) -> String {
        let (history, reliability, durability, liveliness) = (self.history.name(), self.reliability.name(), self.durability.name(), self.liveliness.name());
        let dur = |name: &str, t: RmwTime| format!("{indent}  {name}:\n{indent}    sec: {}\n{indent}    nsec: {}\n", t.sec, t.nsec);
        let mut s = format!(
            "{indent}- history: {history}\n{indent}  depth: {}\n{indent}  reliability: {reliability}\n{indent}  durability: {durability}\n",
            self.depth
        );
        s += &dur("deadline", self.deadline);
        s += &dur("lifespan", self.lifespan);
        let _ = writeln!(s, "{indent}  liveliness: {liveliness}");
        s += &dur("liveliness_lease_duration", self.liveliness_lease_duration);
        let _ = writeln!(s, "{indent}  avoid_ros_namespace_conventions: {}", self.avoid_ros_namespace_conventions);
        s
    }

    /// The `offered_qos_profiles` channel metadata of one profile: a YAML list of one.
    pub fn to_yaml(&self) -> String {
        list_yaml(std::slice::from_ref(self))
    }

    /// Decodes one profile node as rosbag2's `convert<rclcpp::QoS>::decode` does: integer
    /// policies (metadata version <= 8) if `history` is an integer, names otherwise.
    pub fn from_yaml(node: &Yaml) -> Result<Self, String> {
        let ints = matches!(node["history"], Yaml::Integer(_));
        let policy = |key: &str| -> Result<PolicyValue, String> {
            match &node[key] {
                Yaml::Integer(i) if ints => Ok(PolicyValue::Int(*i)),
                Yaml::String(s) if !ints => Ok(PolicyValue::Name(s.clone())),
                Yaml::BadValue => Err(format!("no {key}")),
                other => Err(format!("{key}: {other:?} is not a policy")),
            }
        };
        let history = History::decode(&policy("history")?);
        let reliability = Reliability::decode(&policy("reliability")?);
        let durability = Durability::decode(&policy("durability")?);
        let liveliness = Liveliness::decode(&policy("liveliness")?);
        let time = |key: &str| -> Result<RmwTime, String> {
            let t = &node[key];
            let part = |k: &str| t[k].as_i64().and_then(|v| u64::try_from(v).ok()).ok_or_else(|| format!("{key}.{k}: not a non-negative integer"));
            Ok(RmwTime { sec: part("sec")?, nsec: part("nsec")? })
        };
        // Only keep-last reads the depth.
        let depth = match history {
            History::KeepLast => node["depth"].as_i64().and_then(|d| u32::try_from(d).ok()).ok_or("depth: not a non-negative integer")?,
            _ => node["depth"].as_i64().and_then(|d| u32::try_from(d).ok()).unwrap_or(0),
        };
        Ok(Self {
            history,
            depth,
            reliability,
            durability,
            deadline: time("deadline")?,
            lifespan: time("lifespan")?,
            liveliness,
            liveliness_lease_duration: time("liveliness_lease_duration")?,
            avoid_ros_namespace_conventions: node["avoid_ros_namespace_conventions"].as_bool().ok_or("avoid_ros_namespace_conventions: not a bool")?,
        })
    }
}

enum PolicyValue {
    Int(i64),
    Name(String),
}

/// The `offered_qos_profiles` channel metadata: the YAML list of `profiles` (`[]` for none).
pub fn list_yaml(profiles: &[QosProfileInfo]) -> String {
    if profiles.is_empty() {
        return "[]".to_owned();
    }
    let s: String = profiles.iter().map(|p| p.yaml_entry("")).collect();
    s.trim_end().to_owned()
}

/// Decodes a YAML list of profiles (a channel's `offered_qos_profiles`, or the node in `metadata.yaml`).
pub fn list_from_yaml(node: &Yaml) -> Result<Vec<QosProfileInfo>, String> {
    match node {
        Yaml::Array(items) => items.iter().map(QosProfileInfo::from_yaml).collect(),
        other => Err(format!("offered_qos_profiles: {other:?} is not a list")),
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use yaml_rust2::YamlLoader;

    #[test]
    fn qos_yaml_is_rosbag2_list() {
        let y = QosProfileInfo::latched().to_yaml();
        assert!(y.starts_with("- history: keep_last\n  depth: 1\n  reliability: reliable\n  durability: transient_local\n"));
        assert!(y.contains("  deadline:\n    sec: 9223372036\n    nsec: 854775807\n"));
        assert!(y.ends_with("avoid_ros_namespace_conventions: false"));
    }

    #[test]
    fn qos_lists_round_trip_and_old_integer_form_decodes() {
        let unknown = QosProfileInfo {
            history: History::Unknown,
            depth: 0,
            reliability: Reliability::BestEffort,
            deadline: RmwTime::from_nanos(Some(1_500_000_000)),
            ..QosProfileInfo::reliable(0)
        };
        let list = [QosProfileInfo::latched(), unknown];
        let text = list_yaml(&list);
        let docs = YamlLoader::load_from_str(&text).unwrap();
        assert_eq!(list_from_yaml(&docs[0]).unwrap(), list);
        assert_eq!(list_yaml(&[]), "[]");
        assert_eq!(list_from_yaml(&YamlLoader::load_from_str("[]").unwrap()[0]).unwrap(), []);
        // Version 8 wrote the policies as integers (history 3: unknown, durability 2: volatile).
        let old = "- history: 3\n  depth: 0\n  reliability: 1\n  durability: 2\n  deadline:\n    sec: 9223372036\n    nsec: 854775807\n  lifespan:\n    sec: 9223372036\n    nsec: 854775807\n  liveliness: 1\n  liveliness_lease_duration:\n    sec: 9223372036\n    nsec: 854775807\n  avoid_ros_namespace_conventions: false";
        let p = list_from_yaml(&YamlLoader::load_from_str(old).unwrap()[0]).unwrap();
        assert_eq!(p, [QosProfileInfo { history: History::Unknown, ..QosProfileInfo::reliable(0) }]);
        let bad = YamlLoader::load_from_str("- history: keep_last\n  depth: -1").unwrap();
        assert!(list_from_yaml(&bad[0]).is_err());
    }
}
