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
//!
//! The main path, from episodes to the decision an agent node makes:
//!
//! ```
//! use macfn_flow::{batch::EpisodeData, AgentSpec, Learner, LearnerConfig, Mode, Policy};
//! use rand::SeedableRng;
//!
//! // Two agents on a line: observation (x, t), action a in [-1, 1], x' = x + a, two steps,
//! // reward at the end.
//! let spec = AgentSpec { obs_dim: 2, act_dim: 1, action_low: vec![-1.0], action_high: vec![1.0] };
//! let episode = |a: f32| EpisodeData {
//!     obs: vec![vec![vec![0.0, 0.0], vec![a, 1.0], vec![2.0 * a, 2.0]]; 2],
//!     actions: vec![vec![vec![a], vec![a]]; 2],
//!     rewards: vec![0.0, 1.0 + a],
//! };
//! let batch: Vec<EpisodeData> = [-0.5, 0.0, 0.5, 1.0].into_iter().map(episode).collect();
//! let mut cfg = LearnerConfig::new("line", vec![spec.clone(), spec], 0);
//! (cfg.hidden, cfg.inverse_hidden) = (vec![16], vec![16]);
//! let mut learner = Learner::new(cfg).unwrap();
//! for _ in 0..3 {
//!     learner.train_inverse(&batch).unwrap(); // G_i: parents for the inflows
//!     let stats = learner.train_flows(&batch).unwrap(); // one step on the flow-matching loss
//!     assert!(stats.loss.is_finite());
//! }
//! // Agent 1's policy file, as the trainer publishes it and the agent node loads it.
//! let bytes = learner.policy(1).unwrap().to_bytes();
//! let policy = Policy::from_bytes(&bytes).unwrap();
//! assert_eq!((policy.header().agent, policy.header().version), (1, 3));
//! let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(1);
//! let a = policy.act(&[0.5, 1.0], 100, Mode::Sample, &mut rng).unwrap(); // flow sampling over K = 100
//! assert!((-1.0..=1.0).contains(&a[0]));
//! ```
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
