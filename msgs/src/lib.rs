//! The messages macfn puts on the wire, the topic contract, and the ROS command-line grammar.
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
//! - [`rosargs`]: the standard `--ros-args` block (remaps, parameters, params files, log levels), parsed as rcl does.

pub mod cdr;
pub mod contract;
pub mod error;
pub mod payload;
pub mod ros;
pub mod rosargs;
pub mod schema;
pub mod task;

pub use ros::{
    Clock, DiagnosticArray, DiagnosticStatus, Header, JointState, KeyValue, MultiArrayDimension, MultiArrayLayout, StringMsg, Time, UInt8MultiArray,
};
pub use task::Task;

pub use error::{Error, Result};

#[cfg(test)]
mod tests;
