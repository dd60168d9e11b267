//! MACFN flow mathematics (Luo et al. 2024), shared by the agent nodes and the trainer.
//! No ROS, no I/O: bytes in, bytes out.
pub mod adam;
pub mod error;
pub mod flow_net;
mod gemm;
pub mod mlp;

pub use error::{Error, Result};
