//! MACFN flow mathematics (Luo et al. 2024, "Multi-Agent Continuous Control with
//! Generative Flow Networks"), shared by the agent nodes (acting) and the trainer
//! (learning). No ROS, no I/O: bytes in, bytes out.
//!
//! - [`mlp::Mlp`]: dense ReLU MLP, sgemm forward / analytic backward, flat parameters
//!   (`l{l}.weight` [out, in], `l{l}.bias`), PyTorch-default init from a `ChaCha8Rng`.
//! - [`flow_net::FlowNet`]: F_i(o, a) = softplus(MLP([o; a])); `log_flow(obs, act)`,
//!   `input_mut` + `forward_cached` + `backward(dL/dlogF)` for training.
//! - [`inverse::InverseNet`]: G_phi(o_next, a) -> o, `predict`, `train_step` (MSE, own Adam).
//! - [`adam::Adam`] / [`adam::AdamConfig`]: Adam with bias correction and global-norm clipping.
//! - [`sample`]: `Mode {Sample, Greedy}`, `choose` (softmax / argmax of log-flows),
//!   `uniform_action`, `fill_uniform`, `check_box`, `log_volume`.
//! - [`policy::Policy`]: the flow policy a node loads; `act(obs, k, mode, rng)`,
//!   `act_with` (reusable [`policy::ActScratch`]), `choose_among` (fixed candidates),
//!   `check_matches(task, agent, obs_dim, act_dim)`.
//! - [`header`]: the policy file of every method ("format" = "macfn-policy", a "kind", the
//!   [`header::PolicyHeader`] fields); [`weights`]: `Policy::to_bytes` / `Policy::from_bytes`,
//!   the flow kind; [`tensors`]: the safetensors helpers every network file uses.
//! - [`decomposition`]: Lemma 1 (joint policy = product of individual policies).
//! - [`batch::EpisodeData`], [`loss::flow_matching_loss`] (+ [`loss::LossConfig`],
//!   [`loss::KHatRule`], [`loss::LossStats`], [`loss::AgentSpec`], [`loss::Parents`]).
//! - [`learner::Learner`]: per-agent flows, inverses, Adam states and RNG;
//!   `train_inverse`, `train_flows`, `policy(agent)`, `to_bytes` / `from_bytes` checkpoints.
pub mod adam;
mod amx;
pub mod batch;
pub mod decomposition;
pub mod error;
pub mod flow_net;
mod gemm;
pub mod header;
pub mod inverse;
pub mod learner;
pub mod loss;
pub mod mlp;
pub mod par;
pub mod policy;
pub mod sample;
pub mod tensors;
pub mod weights;

pub use error::{Error, Result};
pub use flow_net::FlowNet;
pub use header::PolicyHeader;
pub use learner::{Learner, LearnerConfig};
pub use loss::{AgentSpec, Inflow, KHatRule, LossConfig, LossStats, Objective, PhaseTimes};
pub use policy::Policy;
pub use sample::Mode;
