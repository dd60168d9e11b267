//! The Rust message mirrors against the installed ROS 2 Python packages: we
//! decode what rclpy's `serialize_message` writes, rclpy decodes what we write
//! (byte-for-byte comparison is not possible: rclpy leaves alignment padding
//! uninitialised), and the embedded `.msg` texts are the installed ones.

use std::{
    io::Write,
    process::{Command, Stdio},
};

use macfn_msgs::{cdr, Clock, Header, JointState, MultiArrayDimension, MultiArrayLayout, StringMsg, Time, UInt8MultiArray};
use macfn_tests::{python, root};

const DECODE: &str = r#"
import sys, json
from rclpy.serialization import deserialize_message
from sensor_msgs.msg import JointState
from std_msgs.msg import String, UInt8MultiArray
from rosgraph_msgs.msg import Clock
lines = sys.stdin.read().split()
js = deserialize_message(bytes.fromhex(lines[0]), JointState)
s = deserialize_message(bytes.fromhex(lines[1]), String)
u = deserialize_message(bytes.fromhex(lines[2]), UInt8MultiArray)
c = deserialize_message(bytes.fromhex(lines[3]), Clock)
print(json.dumps([js.header.stamp.sec, js.header.stamp.nanosec, js.header.frame_id, list(js.name), list(js.position),
  list(js.velocity), list(js.effort), s.data, list(u.data), [(d.label, d.size, d.stride) for d in u.layout.dim],
  c.clock.sec, c.clock.nanosec]))
"#;

const SCRIPT: &str = r#"
import sys
from rclpy.serialization import serialize_message
from sensor_msgs.msg import JointState
from std_msgs.msg import String, UInt8MultiArray, MultiArrayDimension
from rosgraph_msgs.msg import Clock
js = JointState()
js.header.stamp.sec = 7; js.header.stamp.nanosec = 30000000; js.header.frame_id = "agent_1"
js.name = ["x", "y", "t"]; js.position = [1.5, -2.25, 0.5]; js.effort = [0.125]
s = String(data="{\"event\":\"start\"}")
u = UInt8MultiArray(data=bytes([1, 2, 3, 250]))
u.layout.dim = [MultiArrayDimension(label="bytes", size=4, stride=4)]
c = Clock(); c.clock.sec = 3; c.clock.nanosec = 10
for m in (js, s, u, c):
    print(serialize_message(m).hex())
import os
share = os.path.join(sys.prefix, "share")
print(share)
"#;

#[test]
fn mirrors_serialise_like_rclpy_and_embed_the_installed_definitions() -> anyhow::Result<()> {
    let out = Command::new(python()?).arg("-c").arg(SCRIPT).output()?;
    assert!(out.status.success(), "rclpy script failed: {}", String::from_utf8_lossy(&out.stderr));
    let text = String::from_utf8(out.stdout)?;
    let lines: Vec<&str> = text.lines().collect();
    let hex = |b: Vec<u8>| b.iter().map(|x| format!("{x:02x}")).collect::<String>();

    let js = JointState {
        header: Header { stamp: Time::new(7, 30_000_000), frame_id: "agent_1".into() },
        name: vec!["x".into(), "y".into(), "t".into()],
        position: vec![1.5, -2.25, 0.5],
        velocity: vec![],
        effort: vec![0.125],
    };
    let unhex = |h: &str| (0..h.len()).step_by(2).map(|i| u8::from_str_radix(&h[i..i + 2], 16)).collect::<Result<Vec<u8>, _>>();
    let u = UInt8MultiArray {
        layout: MultiArrayLayout { dim: vec![MultiArrayDimension { label: "bytes".into(), size: 4, stride: 4 }], data_offset: 0 },
        data: vec![1, 2, 3, 250],
    };
    let s = StringMsg::new("{\"event\":\"start\"}");
    let c = Clock { clock: Time::new(3, 10) };
    // rclpy -> Rust
    assert_eq!(cdr::decode::<JointState>(&unhex(lines[0])?)?, js, "JointState");
    assert_eq!(cdr::decode::<StringMsg>(&unhex(lines[1])?)?, s, "String");
    assert_eq!(cdr::decode::<UInt8MultiArray>(&unhex(lines[2])?)?, u, "UInt8MultiArray");
    assert_eq!(cdr::decode::<Clock>(&unhex(lines[3])?)?, c, "Clock");
    // Rust -> rclpy
    let mut child = Command::new(python()?).arg("-c").arg(DECODE).stdin(Stdio::piped()).stdout(Stdio::piped()).spawn()?;
    let ours = [hex(cdr::encode(&js)), hex(cdr::encode(&s)), hex(cdr::encode(&u)), hex(cdr::encode(&c))].join("\n");
    child.stdin.take().expect("piped").write_all(ours.as_bytes())?;
    let out = child.wait_with_output()?;
    assert!(out.status.success(), "rclpy could not decode our CDR");
    let got: serde_json::Value = serde_json::from_slice(&out.stdout)?;
    let want = serde_json::json!([
        7,
        30000000,
        "agent_1",
        ["x", "y", "t"],
        [1.5, -2.25, 0.5],
        [],
        [0.125],
        "{\"event\":\"start\"}",
        [1, 2, 3, 250],
        [["bytes", 4, 4]],
        3,
        10
    ]);
    assert_eq!(got, want);

    let share = std::path::Path::new(lines[4]);
    for (pkg, name) in [
        ("sensor_msgs", "JointState"),
        ("std_msgs", "Header"),
        ("std_msgs", "String"),
        ("std_msgs", "UInt8MultiArray"),
        ("std_msgs", "MultiArrayLayout"),
        ("std_msgs", "MultiArrayDimension"),
        ("rosgraph_msgs", "Clock"),
        ("builtin_interfaces", "Time"),
    ] {
        let installed = std::fs::read_to_string(share.join(pkg).join("msg").join(format!("{name}.msg")))?;
        let ours = std::fs::read_to_string(root().join("msgs/definitions").join(format!("{name}.msg")))?;
        assert_eq!(ours, installed, "msgs/definitions/{name}.msg differs from the installed {pkg}/msg/{name}.msg");
    }
    Ok(())
}
