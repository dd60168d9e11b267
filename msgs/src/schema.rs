//! Message definitions as MCAP schemas (`ros2msg` encoding) in the form rosbag2
//! writes them: the root definition, then every dependency after a line of 80
//! `=` and `MSG: pkg/Type`. The texts are the `.msg` files the ROS 2 Jazzy
//! Python packages install (copied verbatim into `msgs/definitions/`).
//!
//! [`type_hash_of`]: the REP-2011 type description hash (`RIHS01_...`) of each type, as the
//! same packages ship it (`share/<pkg>/msg/<Type>.json`, `type_hashes[0]`) and as rmw announces
//! it; rosbag2 stores it per topic (`type_description_hash`, channel `topic_type_hash`).

use crate::ros::RosMessage;

const TIME: &str = include_str!("../definitions/Time.msg");
const HEADER: &str = include_str!("../definitions/Header.msg");
const JOINT_STATE: &str = include_str!("../definitions/JointState.msg");
const STRING: &str = include_str!("../definitions/String.msg");
const DIM: &str = include_str!("../definitions/MultiArrayDimension.msg");
const LAYOUT: &str = include_str!("../definitions/MultiArrayLayout.msg");
const UINT8_ARRAY: &str = include_str!("../definitions/UInt8MultiArray.msg");
const CLOCK: &str = include_str!("../definitions/Clock.msg");
const KEY_VALUE: &str = include_str!("../definitions/KeyValue.msg");
const DIAG_STATUS: &str = include_str!("../definitions/DiagnosticStatus.msg");
const DIAG_ARRAY: &str = include_str!("../definitions/DiagnosticArray.msg");

/// The root text and the dependencies (`pkg/Type`, text) of a known type name
/// such as `sensor_msgs/msg/JointState`; `None` for a type we do not know.
fn parts(type_name: &str) -> Option<(&'static str, Vec<(&'static str, &'static str)>)> {
    Some(match type_name {
        "builtin_interfaces/msg/Time" => (TIME, vec![]),
        "std_msgs/msg/Header" => (HEADER, vec![("builtin_interfaces/Time", TIME)]),
        "sensor_msgs/msg/JointState" => (JOINT_STATE, vec![("std_msgs/Header", HEADER), ("builtin_interfaces/Time", TIME)]),
        "std_msgs/msg/String" => (STRING, vec![]),
        "std_msgs/msg/UInt8MultiArray" => (UINT8_ARRAY, vec![("std_msgs/MultiArrayLayout", LAYOUT), ("std_msgs/MultiArrayDimension", DIM)]),
        "rosgraph_msgs/msg/Clock" => (CLOCK, vec![("builtin_interfaces/Time", TIME)]),
        "diagnostic_msgs/msg/KeyValue" => (KEY_VALUE, vec![]),
        "diagnostic_msgs/msg/DiagnosticStatus" => (DIAG_STATUS, vec![("diagnostic_msgs/KeyValue", KEY_VALUE)]),
        "diagnostic_msgs/msg/DiagnosticArray" => (
            DIAG_ARRAY,
            vec![
                ("std_msgs/Header", HEADER),
                ("builtin_interfaces/Time", TIME),
                ("diagnostic_msgs/DiagnosticStatus", DIAG_STATUS),
                ("diagnostic_msgs/KeyValue", KEY_VALUE),
            ],
        ),
        _ => return None,
    })
}

/// The type description hash (`RIHS01_<sha256 hex>`) of a known type name, or `None`.
/// Copied from the Jazzy packages' `share/<pkg>/msg/<Type>.json`; a test compares each with
/// those files, and `bags/src/tests/python_cross_check.rs` with what rclpy's type support reports.
pub fn type_hash_of(type_name: &str) -> Option<&'static str> {
    Some(match type_name {
        "builtin_interfaces/msg/Time" => "RIHS01_b106235e25a4c5ed35098aa0a61a3ee9c9b18d197f398b0e4206cea9acf9c197",
        "std_msgs/msg/Header" => "RIHS01_f49fb3ae2cf070f793645ff749683ac6b06203e41c891e17701b1cb597ce6a01",
        "sensor_msgs/msg/JointState" => "RIHS01_a13ee3a330e346c9d87b5aa18d24e11690752bd33a0350f11c5882bc9179260e",
        "std_msgs/msg/String" => "RIHS01_df668c740482bbd48fb39d76a70dfd4bd59db1288021743503259e948f6b1a18",
        "std_msgs/msg/MultiArrayDimension" => "RIHS01_5e773a60a4c7fc8a54985f307c7837aa2994252a126c301957a24e31282c9cbe",
        "std_msgs/msg/MultiArrayLayout" => "RIHS01_4c66e6f78e740ac103a94cf63259f968e48c617e7699e829b63c21a5cb50dac6",
        "std_msgs/msg/UInt8MultiArray" => "RIHS01_5687e861b8d307a5e48b7515467ae7a5fc2daf805bd0ce6d8e9e604bade9f385",
        "rosgraph_msgs/msg/Clock" => "RIHS01_692f7a66e93a3c83e71765d033b60349ba68023a8c689a79e48078bcb5c58564",
        "diagnostic_msgs/msg/KeyValue" => "RIHS01_d68081eaa540288c5440753baecef0c4e16e81a5f78ad68902ded5100413bb42",
        "diagnostic_msgs/msg/DiagnosticStatus" => "RIHS01_b0e3e692ea2d54a8af2f4ef1930e81556a2db55216b771f8a7d2724ed47bf0e4",
        "diagnostic_msgs/msg/DiagnosticArray" => "RIHS01_5a8a36efb05fb25070fa0fb3810290c0e6cd4862b54a8fb975a1ee8dc55a333e",
        _ => return None,
    })
}

/// Every type name [`type_hash_of`] and [`definition_of`] know.
pub const KNOWN_TYPES: [&str; 11] = [
    "builtin_interfaces/msg/Time",
    "std_msgs/msg/Header",
    "sensor_msgs/msg/JointState",
    "std_msgs/msg/String",
    "std_msgs/msg/MultiArrayDimension",
    "std_msgs/msg/MultiArrayLayout",
    "std_msgs/msg/UInt8MultiArray",
    "rosgraph_msgs/msg/Clock",
    "diagnostic_msgs/msg/KeyValue",
    "diagnostic_msgs/msg/DiagnosticStatus",
    "diagnostic_msgs/msg/DiagnosticArray",
];

/// The full `ros2msg` schema text of a type name, or `None` if unknown.
pub fn definition_of(type_name: &str) -> Option<String> {
    let (root, deps) = parts(type_name)?;
    let mut text = root.trim_end().to_owned();
    for (name, dep) in deps {
        text.push('\n');
        text.push_str(&"=".repeat(80));
        text.push_str("\nMSG: ");
        text.push_str(name);
        text.push('\n');
        text.push_str(dep.trim_end());
    }
    text.push('\n');
    Some(text)
}

/// The schema text of a Rust mirror.
pub fn definition<M: RosMessage>() -> String {
    definition_of(&M::type_name()).expect("every RosMessage impl has a definition")
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::JointState;

    #[test]
    fn joint_state_schema_lists_dependencies_in_rosbag2_form() {
        let text = definition::<JointState>();
        assert!(text.starts_with("# This is a message that holds data"));
        let sep = format!("\n{}\nMSG: std_msgs/Header\n", "=".repeat(80));
        assert!(text.contains(&sep), "missing Header section: {text}");
        assert!(text.contains("MSG: builtin_interfaces/Time\n"));
        assert!(definition_of("foo_msgs/msg/Bar").is_none());
    }

    /// The hashes are those the installed Jazzy packages ship (`.venv/share/<pkg>/msg/<Type>.json`).
    #[test]
    fn type_hashes_are_the_installed_packages() {
        let share = std::path::Path::new(concat!(env!("CARGO_MANIFEST_DIR"), "/../.venv/share"));
        if !share.exists() {
            assert!(std::env::var("MACFN_SKIP_PYTHON").is_ok_and(|v| v == "1"), "no {} (create .venv, or skip with MACFN_SKIP_PYTHON=1)", share.display());
            return;
        }
        for t in KNOWN_TYPES {
            let path = share.join(format!("{t}.json"));
            let text = std::fs::read_to_string(&path).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
            let v: serde_json::Value = serde_json::from_str(&text).unwrap();
            let first = &v["type_hashes"][0];
            assert_eq!(first["type_name"], t, "{}", path.display());
            assert_eq!(first["hash_string"].as_str(), type_hash_of(t), "{t}");
        }
        assert_eq!(type_hash_of("foo_msgs/msg/Bar"), None);
    }
}
