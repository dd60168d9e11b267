//! The cross-process tests over real DDS on loopback, one test binary: every process of the
//! stack as a user starts it (the `macfn` binary, the rclpy bridge, rclpy peers), each test in
//! its own ROS domain (`tests/domains.toml`), waiting for discovery, never sleeping.
//!
//! - [`agent_node`]: one agent node against the scenario player.
//! - [`recorder`]: the recorder against the scenario player; its files read back by the
//!   Python `mcap` readers.
//! - [`msgs_vs_rclpy`], [`ros_interop`]: the message mirrors and the nodes' ROS interfaces
//!   (parameters, names, graph) against rclpy.
//! - [`closed_loop`], [`baseline_loop`], [`resume_loop`], [`transport`]: the whole loop
//!   (bridge, agents, recorder, trainer) for MACFN and a baseline, resumed, and against the
//!   in-process world on the same seed.
//! - [`launcher`], [`experiment_grid`]: `macfn launch` and `macfn experiment`.
//! - [`robot_namespaces`]: one namespace per robot, the whole loop.

mod agent_node;
mod baseline_loop;
mod closed_loop;
mod experiment_grid;
mod launcher;
mod msgs_vs_rclpy;
mod recorder;
mod resume_loop;
mod robot_namespaces;
mod ros_interop;
mod transport;
