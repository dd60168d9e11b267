//! The policy an agent runs, whatever method trained it: MACFN's flow policy (flow sampling
//! over K uniform candidates, paper Lemma 1) or a baseline's actor or CEM utility, read from the
//! one policy file format ([`macfn_flow::header`]) by its "kind". `act` has one signature for
//! all: `Mode::Sample` is collection (flow sampling; for a baseline its exploration),
//! `Mode::Greedy` the test return (the largest flow; the noise-free action).

use macfn_baselines::{BaselinePolicy, Method, KIND_ACTOR, KIND_UTILITY};
use macfn_flow::{
    header::{kind_of, KIND_FLOW},
    par::Engine,
    policy::ActScratch,
    tensors::read_metadata,
    Mode, Policy, PolicyHeader,
};
use macfn_msgs::Task;
use rand::Rng;

use crate::error::{Error, Result};

/// Every kind of policy file this build runs.
pub const KINDS: [&str; 3] = [KIND_FLOW, KIND_ACTOR, KIND_UTILITY];

/// One agent's policy, of any kind.
#[derive(Debug, Clone)]
pub enum AgentPolicy {
    /// MACFN's flow policy.
    Flow(Policy),
    /// A baseline's actor or utility.
    Baseline(BaselinePolicy),
}

impl AgentPolicy {
    /// Parses and validates a policy file of any kind.
    pub fn from_bytes(bytes: &[u8]) -> Result<Self> {
        match kind_of(&read_metadata(bytes)?) {
            KIND_FLOW => Ok(AgentPolicy::Flow(Policy::from_bytes(bytes)?)),
            KIND_ACTOR | KIND_UTILITY => Ok(AgentPolicy::Baseline(BaselinePolicy::from_bytes(bytes)?)),
            other => Err(Error::UnknownKind { found: other.to_string() }),
        }
    }

    /// The policy file.
    pub fn to_bytes(&self) -> Vec<u8> {
        match self {
            AgentPolicy::Flow(p) => p.to_bytes(),
            AgentPolicy::Baseline(p) => p.to_bytes(),
        }
    }

    /// Task, agent, dimensions, box, widths, version.
    pub fn header(&self) -> &PolicyHeader {
        match self {
            AgentPolicy::Flow(p) => p.header(),
            AgentPolicy::Baseline(p) => &p.meta().header,
        }
    }

    /// The file's kind: [`KIND_FLOW`], [`KIND_ACTOR`] or [`KIND_UTILITY`].
    pub fn kind(&self) -> &'static str {
        match self {
            AgentPolicy::Flow(_) => KIND_FLOW,
            AgentPolicy::Baseline(p) => p.kind(),
        }
    }

    /// The baseline method that trained it (None: MACFN's flows).
    pub fn baseline(&self) -> Option<Method> {
        match self {
            AgentPolicy::Flow(_) => None,
            AgentPolicy::Baseline(p) => Some(p.meta().method),
        }
    }

    /// Training version.
    pub fn version(&self) -> u64 {
        self.header().version
    }

    /// Error naming the first thing where this policy and agent `agent` of `task` disagree:
    /// task, agent, dimensions, action box.
    pub fn check_fits(&self, task: &Task, agent: usize) -> Result<()> {
        let h = self.header();
        h.check_matches(&task.task, agent, task.obs_dims[agent], task.action_dims[agent])?;
        let (lo, hi) = task.action_box(agent);
        let same = |a: &[f32], b: &[f64]| a.len() == b.len() && a.iter().zip(b).all(|(x, y)| (f64::from(*x) - y).abs() < 1e-6);
        if !same(&h.action_low, lo) || !same(&h.action_high, hi) {
            return Err(Error::ActionBox {
                policy_low: h.action_low.clone(),
                policy_high: h.action_high.clone(),
                task_low: lo.to_vec(),
                task_high: hi.to_vec(),
            });
        }
        Ok(())
    }

    /// How a flow policy's decisions are computed (threads, bf16); the baselines' are small.
    pub fn set_engine(&mut self, engine: Engine) {
        if let AgentPolicy::Flow(p) = self {
            p.set_engine(engine);
        }
    }

    /// One decision on `obs`: a flow policy samples among `k` candidates (reusing `scratch`);
    /// a baseline ignores `k` and explores in `Mode::Sample`, acts noise-free in `Mode::Greedy`.
    pub fn act(&self, obs: &[f32], k: usize, mode: Mode, rng: &mut impl Rng, scratch: &mut ActScratch) -> Result<Vec<f32>> {
        match self {
            AgentPolicy::Flow(p) => Ok(p.act_with(obs, k, mode, rng, scratch)?),
            AgentPolicy::Baseline(p) => Ok(p.act(obs, mode == Mode::Sample, rng)?),
        }
    }
}

#[cfg(test)]
pub(crate) mod tests {
    use super::*;
    use macfn_baselines::{
        config::CemConfig,
        nets::{Actor, QNet},
        ActorPolicy, BaselineMeta, Explore, UtilityPolicy,
    };
    use macfn_flow::{AgentSpec, FlowNet};
    use macfn_msgs::payload::TaskInfo;
    use rand::{RngCore, SeedableRng};
    use rand_chacha::ChaCha8Rng;

    fn header(agent: usize, version: u64) -> PolicyHeader {
        PolicyHeader {
            task: "nav".into(),
            agent,
            obs_dim: 3,
            act_dim: 2,
            action_low: vec![-1.0, 0.0],
            action_high: vec![1.0, 2.0],
            hidden: vec![6, 5],
            version,
        }
    }

    pub(crate) fn actor(agent: usize, version: u64) -> AgentPolicy {
        let mut rng = ChaCha8Rng::seed_from_u64(1);
        let actor = Actor::new(3, &[-1.0, 0.0], &[1.0, 2.0], &[6, 5], &mut rng);
        let meta = BaselineMeta {
            header: header(agent, version),
            method: macfn_baselines::Method::Maddpg,
            explore: Explore::Gaussian { std: 0.1 },
            obs_scale: vec![2.0, 1.0, 0.5],
        };
        AgentPolicy::Baseline(BaselinePolicy::Actor(ActorPolicy { meta, actor }))
    }

    fn utility(agent: usize, version: u64) -> AgentPolicy {
        let mut rng = ChaCha8Rng::seed_from_u64(2);
        let q = QNet::new(3, 2, &[6, 5], &mut rng);
        let meta = BaselineMeta { header: header(agent, version), method: macfn_baselines::Method::Comix, explore: Explore::Uniform, obs_scale: Vec::new() };
        AgentPolicy::Baseline(BaselinePolicy::Utility(UtilityPolicy { meta, q, cem: CemConfig { samples: 64, elites: 6, iterations: 2 } }))
    }

    pub(crate) fn flow(agent: usize, version: u64) -> AgentPolicy {
        let mut rng = ChaCha8Rng::seed_from_u64(3);
        let spec = AgentSpec { obs_dim: 3, act_dim: 2, action_low: vec![-1.0, 0.0], action_high: vec![1.0, 2.0] };
        AgentPolicy::Flow(Policy::for_agent("nav", agent, &spec, FlowNet::new(3, 2, &[6, 5], &mut rng), version).unwrap())
    }

    pub(crate) fn task(agents: usize) -> Task {
        Task::try_from(TaskInfo {
            task: "nav".into(),
            n_agents: agents,
            obs_dims: vec![3; agents],
            action_dims: vec![2; agents],
            action_low: vec![vec![-1.0, 0.0]; agents],
            action_high: vec![vec![1.0, 2.0]; agents],
            state_dim: 4,
            episode_len: 3,
            seed: 0,
            obs_labels: vec![vec!["x".into(), "y".into(), "t".into()]; agents],
            action_labels: vec![vec!["a".into(), "b".into()]; agents],
            arena: None,
            diversity: None,
        })
        .unwrap()
    }

    #[test]
    fn every_kind_round_trips_and_acts_the_same() {
        let mut rng = ChaCha8Rng::seed_from_u64(4);
        let obs = [0.2, -0.4, 0.5];
        for p in [actor(1, 9), utility(1, 4), flow(1, 7)] {
            let q = AgentPolicy::from_bytes(&p.to_bytes()).unwrap();
            assert_eq!((q.kind(), q.header()), (p.kind(), p.header()));
            assert_eq!(q.baseline(), p.baseline());
            for mode in [Mode::Greedy, Mode::Sample] {
                let seed = rng.next_u64();
                let x = p.act(&obs, 50, mode, &mut ChaCha8Rng::seed_from_u64(seed), &mut ActScratch::default()).unwrap();
                let y = q.act(&obs, 50, mode, &mut ChaCha8Rng::seed_from_u64(seed), &mut ActScratch::default()).unwrap();
                assert_eq!(x, y, "{} {mode:?}", p.kind());
                assert!((-1.0..=1.0).contains(&x[0]) && (0.0..=2.0).contains(&x[1]), "{x:?}");
            }
            assert!(p.act(&[0.0, f32::NAN, 0.0], 10, Mode::Greedy, &mut rng, &mut ActScratch::default()).is_err());
            assert!(p.act(&[0.0; 2], 10, Mode::Greedy, &mut rng, &mut ActScratch::default()).is_err());
        }
    }

    #[test]
    fn a_policy_fits_only_its_own_agent_task_dimensions_and_box() {
        let p = flow(1, 7);
        p.check_fits(&task(2), 1).unwrap();
        let e = p.check_fits(&task(2), 0).unwrap_err().to_string();
        assert_eq!(e, "policy is for agent 1, this node is agent 0");
        let mut other = task(2).info().clone();
        other.task = "food".into();
        assert!(p.check_fits(&Task::try_from(other).unwrap(), 1).unwrap_err().to_string().contains("task"));
        let mut wider = task(2).info().clone();
        wider.action_high[1] = vec![1.0, 3.0];
        let e = p.check_fits(&Task::try_from(wider).unwrap(), 1).unwrap_err();
        assert!(matches!(e, Error::ActionBox { .. }), "{e}");
    }

    #[test]
    fn unknown_kinds_and_foreign_bytes_are_refused() {
        assert!(AgentPolicy::from_bytes(b"hello").unwrap_err().to_string().contains("not a safetensors file"));
        let good = actor(0, 1).to_bytes();
        let (st, mut meta) = macfn_flow::tensors::read_file(&good).unwrap();
        let tensors: Vec<_> = st.tensors().into_iter().map(|(n, t)| (n.to_string(), t.shape().to_vec(), t.data().to_vec())).collect();
        meta.insert("kind".into(), "sac-actor".into());
        let e = AgentPolicy::from_bytes(&macfn_flow::tensors::write_tensors(&tensors, meta.clone())).unwrap_err();
        assert!(matches!(e, Error::UnknownKind { ref found } if found == "sac-actor"), "{e}");
        assert!(e.to_string().contains("flow, ddpg-actor, cem-utility"), "{e}");
        // A file without a kind is a flow file: an actor's tensors are not a flow network's.
        meta.remove("kind");
        assert!(AgentPolicy::from_bytes(&macfn_flow::tensors::write_tensors(&tensors, meta)).is_err());
    }
}
