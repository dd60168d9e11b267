//! `food-collection-sparse` (sim_bridge/macfn_bridge/envs/mpe.py on mpe2 1.1.1's simple_spread
//! physics), step for step: N agents and N foods, 25 steps, actions in [0, 1]^5, reward at
//! the last step only.
//!
//! Physics (mpe2 `_mpe_utils/core.py`, `simple_env.py`): the force of agent i is
//! u = (a[2] - a[1], a[4] - a[3]) * 5 (mpe2's default sensitivity; simple_spread sets no
//! accel), plus the soft contact force between every pair of agents (size 0.15 each, foods do
//! not collide): f = 100 * (p_a - p_b) / |p_a - p_b| * k * softplus(-(|p_a - p_b| - 0.3) / k),
//! k = 1e-3. Then, with dt = 0.1, damping 0.25, mass 1 and no speed limit,
//! p <- p + v dt; v <- v (1 - 0.25) + f dt: the position moves with the velocity *before*
//! the step's force. The simulator computes in f64 like numpy and hands out f32.
//!
//! Observation of agent i (6N + 2): (vx, vy, x, y), one slot (seen, dx, dy) per food j and
//! per other agent k (ascending, i skipped), seen = 1 and (dx, dy) = p - p_i when
//! |p - p_i| <= view radius (1.0, inclusive), (0, 0, 0) otherwise; then t / 25.
//! State (6N + 1): (x, y, vx, vy) per agent, (x, y) per food, t / 25.
//! Reward at step 25: R = sum_j 1 / ((min_i |p_i - f_j| / 0.3)^(2 k) + 0.5), k = 1.
//!
//! Layouts: agents and foods uniform in [-1, 1]^2 (mpe2's ranges) from the caller's
//! ChaCha8Rng, not mpe2's numpy generator, so episode seeds do not reproduce the bridge's
//! layouts; dynamics, observations, state and reward do (sims/tests/food.rs replays episodes
//! of the Python env to 1e-4).

use macfn_msgs::payload::{Diversity, TaskInfo};
use rand::Rng;
use rand_chacha::ChaCha8Rng;

use crate::Sim;

/// Steps per episode.
pub const T: usize = 25;
/// The bridge's view radius of food collection.
pub const VIEW_RADIUS: f64 = 1.0;
/// Distance unit of the reward (sim_bridge `FOOD_SHARPNESS`).
pub const UNIT: f64 = 0.3;
/// Exponent on the squared distance, in units of [`UNIT`].
pub const EXPONENT: f64 = 1.0;
/// mpe2 World: dt, damping, contact force and margin.
pub const DT: f64 = 0.1;
pub const DAMPING: f64 = 0.25;
pub const CONTACT_FORCE: f64 = 1e2;
pub const CONTACT_MARGIN: f64 = 1e-3;
/// simple_spread: agent size (radius) and mpe2's default action sensitivity.
pub const AGENT_SIZE: f64 = 0.15;
pub const SENSITIVITY: f64 = 5.0;

/// log(1 + exp(x)) without overflow (numpy's logaddexp(0, x)).
fn softplus(x: f64) -> f64 {
    x.max(0.0) + (-x.abs()).exp().ln_1p()
}

/// food-collection-sparse with `n` agents and `n` foods. `view_radius`, `unit` and
/// `exponent` are the bridge's by default and may be changed for experiments
/// (e.g. `view_radius = f64::INFINITY`: full observation).
#[derive(Debug, Clone)]
pub struct FoodCollection {
    pub n: usize,
    pub view_radius: f64,
    pub unit: f64,
    pub exponent: f64,
    pos: Vec<[f64; 2]>,
    vel: Vec<[f64; 2]>,
    foods: Vec<[f64; 2]>,
    t: usize,
}

impl FoodCollection {
    pub fn new(n: usize) -> Self {
        assert!(n >= 1, "food collection needs at least one agent");
        FoodCollection {
            n,
            view_radius: VIEW_RADIUS,
            unit: UNIT,
            exponent: EXPONENT,
            pos: vec![[0.0; 2]; n],
            vel: vec![[0.0; 2]; n],
            foods: vec![[0.0; 2]; n],
            t: 0,
        }
    }

    /// Start an episode at a given layout: agents at `agents` at rest, foods at `foods`.
    pub fn set_layout(&mut self, agents: &[[f64; 2]], foods: &[[f64; 2]]) {
        assert!(agents.len() == self.n && foods.len() == self.n, "layout of {} agents and {} foods for n = {}", agents.len(), foods.len(), self.n);
        self.pos = agents.to_vec();
        self.vel = vec![[0.0; 2]; self.n];
        self.foods = foods.to_vec();
        self.t = 0;
    }

    /// Agent positions.
    pub fn agents(&self) -> &[[f64; 2]] {
        &self.pos
    }

    /// Agent velocities.
    pub fn velocities(&self) -> &[[f64; 2]] {
        &self.vel
    }

    /// Food positions.
    pub fn foods(&self) -> &[[f64; 2]] {
        &self.foods
    }

    /// Steps taken in this episode.
    pub fn t(&self) -> usize {
        self.t
    }

    /// The terminal reward if the agents were at `pos`.
    pub fn reward_at(&self, pos: &[[f64; 2]]) -> f64 {
        self.foods
            .iter()
            .map(|f| {
                let d2 = pos.iter().map(|p| (p[0] - f[0]).powi(2) + (p[1] - f[1]).powi(2)).fold(f64::INFINITY, f64::min);
                1.0 / ((d2 / (self.unit * self.unit)).powf(self.exponent) + 0.5)
            })
            .sum()
    }

    /// Observation as f64 (what [`Sim::observe`] rounds to f32).
    pub fn observe_f64(&self, agent: usize) -> Vec<f64> {
        let me = self.pos[agent];
        let mut o = Vec::with_capacity(6 * self.n + 2);
        o.extend_from_slice(&self.vel[agent]);
        o.extend_from_slice(&me);
        let others = self.pos.iter().enumerate().filter(|&(k, _)| k != agent).map(|(_, p)| p);
        for p in self.foods.iter().chain(others) {
            let (dx, dy) = (p[0] - me[0], p[1] - me[1]);
            if dx * dx + dy * dy <= self.view_radius * self.view_radius {
                o.extend_from_slice(&[1.0, dx, dy]);
            } else {
                o.extend_from_slice(&[0.0; 3]);
            }
        }
        o.push(self.t as f64 / T as f64);
        o
    }

    /// State as f64.
    pub fn state_f64(&self) -> Vec<f64> {
        let mut s = Vec::with_capacity(6 * self.n + 1);
        for (p, v) in self.pos.iter().zip(&self.vel) {
            s.extend_from_slice(&[p[0], p[1], v[0], v[1]]);
        }
        for f in &self.foods {
            s.extend_from_slice(f);
        }
        s.push(self.t as f64 / T as f64);
        s
    }

    /// One step with f64 actions (mpe2's `_set_action` then `World.step`); the reward.
    pub fn step_f64(&mut self, actions: &[Vec<f64>]) -> f64 {
        assert!(self.t < T, "step after the end of the episode");
        assert_eq!(actions.len(), self.n, "one action per agent");
        let mut force: Vec<[f64; 2]> = actions.iter().map(|a| [(a[2] - a[1]) * SENSITIVITY, (a[4] - a[3]) * SENSITIVITY]).collect();
        // mpe2 `apply_environment_force`: every pair a < b of colliding entities (the agents).
        for a in 0..self.n {
            for b in a + 1..self.n {
                let d = [self.pos[a][0] - self.pos[b][0], self.pos[a][1] - self.pos[b][1]];
                let dist = (d[0] * d[0] + d[1] * d[1]).sqrt();
                let k = CONTACT_MARGIN;
                let pen = softplus(-(dist - 2.0 * AGENT_SIZE) / k) * k;
                let f = [CONTACT_FORCE * d[0] / dist * pen, CONTACT_FORCE * d[1] / dist * pen];
                for c in 0..2 {
                    force[a][c] += f[c];
                    force[b][c] -= f[c];
                }
            }
        }
        // mpe2 `integrate_state` (mass 1, no max speed).
        for ((p, v), f) in self.pos.iter_mut().zip(self.vel.iter_mut()).zip(&force) {
            for c in 0..2 {
                p[c] += v[c] * DT;
                v[c] = v[c] * (1.0 - DAMPING) + f[c] * DT;
            }
        }
        self.t += 1;
        if self.t == T {
            self.reward_at(&self.pos)
        } else {
            0.0
        }
    }
}

impl Sim for FoodCollection {
    fn info(&self) -> TaskInfo {
        let n = self.n;
        let mut obs: Vec<String> = ["vx", "vy", "x", "y"].iter().map(|s| s.to_string()).collect();
        for j in 0..n {
            obs.extend(["seen", "dx", "dy"].iter().map(|c| format!("food{j}_{c}")));
        }
        for k in 0..n - 1 {
            obs.extend(["seen", "dx", "dy"].iter().map(|c| format!("other{k}_{c}")));
        }
        obs.push("t".into());
        TaskInfo {
            task: "food-collection-sparse".into(),
            n_agents: n,
            obs_dims: vec![6 * n + 2; n],
            action_dims: vec![5; n],
            action_low: vec![vec![0.0; 5]; n],
            action_high: vec![vec![1.0; 5]; n],
            state_dim: 6 * n + 1,
            episode_len: T,
            seed: 0,
            obs_labels: vec![obs; n],
            action_labels: vec![["noop", "-x", "+x", "-y", "+y"].iter().map(|s| s.to_string()).collect(); n],
            arena: None,
            diversity: Some(Diversity { valid_return: 2.0, distance: 2.0 }),
        }
    }

    fn reset(&mut self, rng: &mut ChaCha8Rng) {
        let mut draw = |_| [rng.gen_range(-1.0..1.0), rng.gen_range(-1.0..1.0)];
        let agents: Vec<[f64; 2]> = (0..self.n).map(&mut draw).collect();
        let foods: Vec<[f64; 2]> = (0..self.n).map(&mut draw).collect();
        self.set_layout(&agents, &foods);
    }

    fn observe(&self, agent: usize) -> Vec<f32> {
        self.observe_f64(agent).into_iter().map(|x| x as f32).collect()
    }

    fn state(&self) -> Vec<f32> {
        self.state_f64().into_iter().map(|x| x as f32).collect()
    }

    fn step(&mut self, actions: &[Vec<f32>]) -> f32 {
        let a: Vec<Vec<f64>> = actions.iter().map(|a| a.iter().map(|&x| f64::from(x)).collect()).collect();
        self.step_f64(&a) as f32
    }

    fn positions(&self) -> Vec<(f32, f32)> {
        self.pos.iter().map(|p| (p[0] as f32, p[1] as f32)).collect()
    }
}
