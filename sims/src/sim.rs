//! What a twin is: a cooperative multi-agent task with a fixed episode length and a team reward,
//! stepped by one joint action at a time; [`rollout`] runs one episode with decentralised actors.

use macfn_flow::batch::EpisodeData;
use macfn_msgs::payload::TaskInfo;
use rand_chacha::ChaCha8Rng;

/// A cooperative multi-agent task with a fixed episode length and a team reward.
pub trait Sim: SimClone + Send {
    /// The task as the bridge announces it (dimensions, boxes, labels, arena).
    fn info(&self) -> TaskInfo;
    /// Start an episode; `rng` draws the layout where the task has a random one.
    fn reset(&mut self, rng: &mut ChaCha8Rng);
    /// Agent `agent`'s local observation o_i of the current state.
    fn observe(&self, agent: usize) -> Vec<f32>;
    /// The global state s (training only).
    fn state(&self) -> Vec<f32>;
    /// Apply one joint action (one vector per agent, inside the task's box); the team reward
    /// received on reaching the next state.
    fn step(&mut self, actions: &[Vec<f32>]) -> f64;
    /// Planar positions of the agents (for terminal-position measures), when the task has them.
    fn positions(&self) -> Vec<(f32, f32)>;
    /// The observation o of agent `agent` from which `action` leads to `o_next`, where the
    /// dynamics are simple enough to invert (an oracle for the inverse network's parents); None
    /// otherwise.
    fn parent(&self, _agent: usize, _o_next: &[f32], _action: &[f32]) -> Option<Vec<f32>> {
        None
    }
}

/// A copy of a boxed [`Sim`] (every sim is `Clone`).
pub trait SimClone {
    /// A copy, in its current state.
    fn boxed(&self) -> Box<dyn Sim>;
}

impl<T: Sim + Clone + 'static> SimClone for T {
    fn boxed(&self) -> Box<dyn Sim> {
        Box::new(self.clone())
    }
}

/// One episode: the flow crate's training record, the global states s_0..=s_T and the return.
#[derive(Debug, Clone)]
pub struct Rollout {
    pub data: EpisodeData,
    pub states: Vec<Vec<f32>>,
    pub ret: f32,
    /// Agents' positions at the end of the episode.
    pub terminal: Vec<(f32, f32)>,
}

/// Run one episode of `sim`; `act(agent, obs, rng)` returns each agent's action from its
/// own observation only (decentralised execution).
pub fn rollout(sim: &mut dyn Sim, rng: &mut ChaCha8Rng, mut act: impl FnMut(usize, &[f32], &mut ChaCha8Rng) -> Vec<f32>) -> Rollout {
    let info = sim.info();
    let n = info.n_agents;
    sim.reset(rng);
    let mut data = EpisodeData { obs: vec![Vec::new(); n], actions: vec![Vec::new(); n], rewards: Vec::new() };
    let mut states = Vec::with_capacity(info.episode_len + 1);
    for _ in 0..info.episode_len {
        states.push(sim.state());
        let mut joint = Vec::with_capacity(n);
        for i in 0..n {
            let o = sim.observe(i);
            let a = act(i, &o, rng);
            data.obs[i].push(o);
            joint.push(a.clone());
            data.actions[i].push(a);
        }
        let r = sim.step(&joint);
        data.rewards.push(r as f32);
    }
    states.push(sim.state());
    for i in 0..n {
        data.obs[i].push(sim.observe(i));
    }
    let ret = data.rewards.iter().sum();
    Rollout { data, states, ret, terminal: sim.positions() }
}

/// Uniform random action in the box of agent `agent`.
pub fn uniform(info: &TaskInfo, agent: usize, rng: &mut ChaCha8Rng) -> Vec<f32> {
    use rand::Rng;
    info.action_low[agent].iter().zip(&info.action_high[agent]).map(|(&l, &h)| rng.gen_range(l as f32..h as f32)).collect()
}
