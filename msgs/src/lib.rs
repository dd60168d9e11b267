//! The messages macfn puts on the wire, and the topic contract.
//!
//! Only ROS 2 common_interfaces types are used, so any ROS 2 Jazzy install can
//! echo or record the topics without building this project. Each type here is a
//! plain serde mirror whose field order follows the `.msg` file shipped by the
//! ROS 2 Python packages (copied into `msgs/definitions/`); CDR depends on that
//! order, and `tests` check it byte for byte against rclpy's serialisation.
//!
//! - [`ros`]: the mirrors (`JointState`, `String`, `UInt8MultiArray`, `Clock`, `DiagnosticArray`, ...).
//! - [`cdr`]: CDR encoding with the 4-byte encapsulation header, as DDS and rosbag2 store it.
//! - [`schema`]: the MCAP schema text in rosbag2's concatenated `ros2msg` form.
//! - [`contract`]: topic names and QoS from `msgs/topics.toml` (shared with the Python bridge).
//! - [`payload`]: the JSON payloads carried in `std_msgs/String` topics.
//! - [`task`]: [`Task`], the one validated form of the `TaskInfo` payload.

pub mod cdr;
pub mod contract;
pub mod payload;
pub mod ros;
pub mod schema;
pub mod task;

pub use ros::{
    Clock, DiagnosticArray, DiagnosticStatus, Header, JointState, KeyValue, MultiArrayDimension, MultiArrayLayout, StringMsg, Time, UInt8MultiArray,
};
pub use task::Task;

/// Errors of this crate; messages carry the offending values.
#[derive(Debug, thiserror::Error)]
pub enum Error {
    #[error("CDR decoding of {type_name} failed: {detail}")]
    Cdr { type_name: &'static str, detail: String },
    #[error("CDR payload of {len} bytes is too short for the 4-byte encapsulation header")]
    ShortPayload { len: usize },
    #[error("unsupported CDR encapsulation {0:02x?} (expected little- or big-endian plain CDR)")]
    Encapsulation([u8; 2]),
    #[error("JSON payload on {topic} is not a valid {what}: {detail}")]
    Json { topic: String, what: &'static str, detail: String },
    #[error("task {task}: {detail}")]
    Task { task: String, detail: String },
    #[error("topic contract: {0}")]
    Contract(String),
}

pub type Result<T> = std::result::Result<T, Error>;

#[cfg(test)]
mod tests;
