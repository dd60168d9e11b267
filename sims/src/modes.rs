//! `robot-modes-sparse` (sim_bridge/macfn_bridge/envs/point.py, `RobotModesSparse`): N robots
//! from (0, 0), 4 steps of translation p <- p + a, a in [-1, 1]^2; observation (x_i, y_i, t / 4);
//! state (x_0, y_0, ..., t / 4); at step 4, R = prod_i r(p_i) with
//! r(p) = 0.1 + 3 sum_m exp(-|p - m|^2 / (2 * 0.3^2)) over the modes (+-1.5, +-1.5).

use macfn_msgs::payload::{Arena, TaskInfo};
use rand_chacha::ChaCha8Rng;

use crate::sim::Sim;

/// Steps per episode.
pub const T: usize = 4;
pub const CENTRES: [(f32, f32); 4] = [(1.5, 1.5), (1.5, -1.5), (-1.5, 1.5), (-1.5, -1.5)];
pub const WIDTH: f32 = 0.3;
pub const FLOOR: f32 = 0.1;
pub const HEIGHT: f32 = 3.0;

/// One robot's factor of the reward at `p`.
pub fn closeness(p: (f32, f32)) -> f32 {
    FLOOR + HEIGHT * CENTRES.iter().map(|&(mx, my)| (-((p.0 - mx).powi(2) + (p.1 - my).powi(2)) / (2.0 * WIDTH * WIDTH)).exp()).sum::<f32>()
}

/// robot-modes-sparse with `n` robots.
#[derive(Debug, Clone)]
pub struct Modes {
    pub n: usize,
    pos: Vec<(f32, f32)>,
    t: usize,
}

impl Modes {
    pub fn new(n: usize) -> Self {
        Modes { n, pos: vec![(0.0, 0.0); n], t: 0 }
    }

    /// The terminal reward of positions `pos`.
    pub fn reward(pos: &[(f32, f32)]) -> f32 {
        pos.iter().map(|&p| closeness(p)).product()
    }
}

impl Sim for Modes {
    fn info(&self) -> TaskInfo {
        let n = self.n;
        TaskInfo {
            task: "robot-modes-sparse".into(),
            n_agents: n,
            obs_dims: vec![3; n],
            action_dims: vec![2; n],
            action_low: vec![vec![-1.0, -1.0]; n],
            action_high: vec![vec![1.0, 1.0]; n],
            state_dim: 2 * n + 1,
            episode_len: T,
            seed: 0,
            obs_labels: vec![vec!["x".into(), "y".into(), "t".into()]; n],
            action_labels: vec![vec!["dx".into(), "dy".into()]; n],
            arena: Some(Arena { position: [0, 1], bounds: [-(T as f64), T as f64], proportional_target: true }),
            diversity: None,
        }
    }

    fn reset(&mut self, _rng: &mut ChaCha8Rng) {
        self.pos = vec![(0.0, 0.0); self.n];
        self.t = 0;
    }

    fn observe(&self, agent: usize) -> Vec<f32> {
        let p = self.pos[agent];
        vec![p.0, p.1, self.t as f32 / T as f32]
    }

    fn state(&self) -> Vec<f32> {
        let mut s: Vec<f32> = self.pos.iter().flat_map(|&(x, y)| [x, y]).collect();
        s.push(self.t as f32 / T as f32);
        s
    }

    fn step(&mut self, actions: &[Vec<f32>]) -> f64 {
        assert!(self.t < T, "step after the end of the episode");
        for (p, a) in self.pos.iter_mut().zip(actions) {
            p.0 += a[0];
            p.1 += a[1];
        }
        self.t += 1;
        if self.t == T {
            f64::from(Modes::reward(&self.pos))
        } else {
            0.0
        }
    }

    fn positions(&self) -> Vec<(f32, f32)> {
        self.pos.clone()
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::rollout;
    use rand::SeedableRng;

    /// The Python env (`make_env("robot-modes-sparse")`) stepped with agent 0: (0.75, 0.75) twice
    /// then (0, 0) twice; agent 1: (-0.75, 0.75) three times then (0, 0): R = 0.3279532,
    /// state (1.5, 1.5, -2.25, 2.25, 1).
    #[test]
    fn matches_the_bridge_env() {
        let mut sim = Modes::new(2);
        let mut rng = ChaCha8Rng::seed_from_u64(0);
        let plan = [[[0.75, 0.75], [-0.75, 0.75]], [[0.75, 0.75], [-0.75, 0.75]], [[0.0, 0.0], [-0.75, 0.75]], [[0.0, 0.0], [0.0, 0.0]]];
        let mut t = 0;
        let r = rollout(&mut sim, &mut rng, |i, _, _| {
            let a = plan[t / 2][i].to_vec();
            t += 1;
            a
        });
        assert!((r.ret - 0.327_953_2).abs() < 1e-5, "{}", r.ret);
        assert!(r.states[T].iter().zip([1.5, 1.5, -2.25, 2.25, 1.0]).all(|(a, b)| (a - b).abs() < 1e-5), "{:?}", r.states[T]);
    }
}
