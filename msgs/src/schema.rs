//! Message definitions as MCAP schemas (`ros2msg` encoding) in the form rosbag2
//! writes them: the root definition, then every dependency after a line of 80
//! `=` and `MSG: pkg/Type`. The texts are the `.msg` files the ROS 2 Jazzy
//! Python packages install (copied verbatim into `msgs/definitions/`).

use crate::ros::RosMessage;

const TIME: &str = include_str!("../definitions/Time.msg");
const HEADER: &str = include_str!("../definitions/Header.msg");
const JOINT_STATE: &str = include_str!("../definitions/JointState.msg");
const STRING: &str = include_str!("../definitions/String.msg");
const DIM: &str = include_str!("../definitions/MultiArrayDimension.msg");
const LAYOUT: &str = include_str!("../definitions/MultiArrayLayout.msg");
const UINT8_ARRAY: &str = include_str!("../definitions/UInt8MultiArray.msg");
const CLOCK: &str = include_str!("../definitions/Clock.msg");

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
        _ => return None,
    })
}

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
}
