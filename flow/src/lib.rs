//! MACFN flow mathematics (Luo et al. 2024), shared by the agent nodes and the trainer.
//! No ROS, no I/O: bytes in, bytes out.
pub mod adam;
pub mod batch;
pub mod decomposition;
pub mod loss;
pub mod error;
pub mod flow_net;
mod gemm;
pub mod inverse;
pub mod learner;
pub mod mlp;
pub mod policy;
pub mod sample;
pub mod weights;

pub use error::{Error, Result};
