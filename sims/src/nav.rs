//! The point robots of sim_bridge/macfn_bridge/envs/point.py. `robot-navigation-sparse`: N
//! agents start at (0, 0) and make 12 unit steps, heading (a + 1) * 45 degrees for a in [-1, 1];
//! observation of agent i (x_i, y_i, t / 12); state (x_0, y_0, ..., t / 12); reward at step 12
//! only, R = sum_j 1 / ((min_i |p_i - g_j|^2)^k + 0.5) over N destinations g_j, k = 1.
//! `point-robot`: the CFlowNets reference robot, one agent, the destinations of N = 2, k = 0.3,
//! observation and state (x, y).

use macfn_msgs::payload::{Arena, TaskInfo};
use rand_chacha::ChaCha8Rng;

use crate::sim::Sim;

/// Steps per episode.
pub const T: usize = 12;
/// The bridge's exponent on the squared distance for this task.
pub const EXPONENT: f32 = 1.0;

/// The bridge's destinations: (5, 10) and (10, 5) for N = 2, otherwise evenly spaced on the
/// arc of radius sqrt(125) between those two angles (N = 1: its middle).
pub fn destinations(n: usize) -> Vec<(f32, f32)> {
    if n == 2 {
        return vec![(5.0, 10.0), (10.0, 5.0)];
    }
    let r = 125f64.sqrt();
    let (hi, lo) = (10f64.atan2(5.0), 5f64.atan2(10.0));
    let angles: Vec<f64> = if n == 1 { vec![0.5 * (hi + lo)] } else { (0..n).map(|k| hi + (lo - hi) * k as f64 / (n - 1) as f64).collect() };
    angles.into_iter().map(|a| ((r * a.cos()) as f32, (r * a.sin()) as f32)).collect()
}

/// The unit step of heading action `a`, in f64 as the bridge computes it (Python floats), so
/// that the twin's positions are the bridge's to the last bit.
pub fn heading(a: f32) -> (f64, f64) {
    let ang = ((f64::from(a) + 1.0) * 45.0).to_radians();
    (ang.cos(), ang.sin())
}

/// The point-robot reference's exponent.
pub const REFERENCE_EXPONENT: f32 = 0.3;

/// robot-navigation-sparse with `n` agents, or point-robot (the exponent can be changed for
/// experiments).
#[derive(Debug, Clone)]
pub struct Nav {
    pub n: usize,
    pub goals: Vec<(f32, f32)>,
    pub exponent: f32,
    /// point-robot: observation (x, y), no step counter.
    point: bool,
    /// Positions in f64, as the bridge keeps them.
    pos: Vec<(f64, f64)>,
    t: usize,
}

impl Nav {
    /// robot-navigation-sparse with `n` agents.
    pub fn new(n: usize) -> Self {
        Nav { n, goals: destinations(n), exponent: EXPONENT, point: false, pos: vec![(0.0, 0.0); n], t: 0 }
    }

    /// point-robot.
    pub fn point_robot() -> Self {
        Nav { n: 1, goals: destinations(2), exponent: REFERENCE_EXPONENT, point: true, pos: vec![(0.0, 0.0)], t: 0 }
    }

    /// The terminal reward of positions `pos` (in f64, as the bridge computes it).
    pub fn reward(&self, pos: &[(f64, f64)]) -> f64 {
        self.goals
            .iter()
            .map(|&(gx, gy)| {
                let (gx, gy) = (f64::from(gx), f64::from(gy));
                let d2 = pos.iter().map(|&(x, y)| (x - gx).powi(2) + (y - gy).powi(2)).fold(f64::INFINITY, f64::min);
                1.0 / (d2.powf(f64::from(self.exponent)) + 0.5)
            })
            .sum()
    }

    /// Observation of a robot at `p` after `t` steps.
    pub fn obs_at(&self, p: (f64, f64), t: usize) -> Vec<f32> {
        let mut o = vec![p.0 as f32, p.1 as f32];
        if !self.point {
            o.push((t as f64 / T as f64) as f32);
        }
        o
    }
}

impl Sim for Nav {
    fn info(&self) -> TaskInfo {
        let n = self.n;
        let labels: Vec<String> = if self.point { vec!["x".into(), "y".into()] } else { vec!["x".into(), "y".into(), "t".into()] };
        TaskInfo {
            task: if self.point { "point-robot" } else { "robot-navigation-sparse" }.into(),
            n_agents: n,
            obs_dims: vec![labels.len(); n],
            action_dims: vec![1; n],
            action_low: vec![vec![-1.0]; n],
            action_high: vec![vec![1.0]; n],
            state_dim: if self.point { 2 } else { 2 * n + 1 },
            episode_len: T,
            seed: 0,
            obs_labels: vec![labels; n],
            action_labels: vec![vec!["heading".into()]; n],
            arena: Some(Arena { position: [0, 1], bounds: [-1.0, T as f64 + 1.0], proportional_target: true }),
            diversity: None,
        }
    }

    fn reset(&mut self, _rng: &mut ChaCha8Rng) {
        self.pos = vec![(0.0, 0.0); self.n];
        self.t = 0;
    }

    fn observe(&self, agent: usize) -> Vec<f32> {
        self.obs_at(self.pos[agent], self.t)
    }

    fn state(&self) -> Vec<f32> {
        let mut s: Vec<f32> = self.pos.iter().flat_map(|&(x, y)| [x as f32, y as f32]).collect();
        if !self.point {
            s.push((self.t as f64 / T as f64) as f32);
        }
        s
    }

    fn step(&mut self, actions: &[Vec<f32>]) -> f64 {
        assert!(self.t < T, "step after the end of the episode");
        for (p, a) in self.pos.iter_mut().zip(actions) {
            let (dx, dy) = heading(a[0]);
            p.0 += dx;
            p.1 += dy;
        }
        self.t += 1;
        if self.t == T {
            self.reward(&self.pos)
        } else {
            0.0
        }
    }

    fn positions(&self) -> Vec<(f32, f32)> {
        self.pos.iter().map(|&(x, y)| (x as f32, y as f32)).collect()
    }

    /// p = p' - (cos, sin)((a + 1) 45 degrees); the step counter one step back.
    fn parent(&self, _agent: usize, o_next: &[f32], action: &[f32]) -> Option<Vec<f32>> {
        if o_next.len() != self.obs_at((0.0, 0.0), 0).len() || action.len() != 1 {
            return None;
        }
        let (dx, dy) = heading(action[0]);
        let mut p = vec![o_next[0] - dx as f32, o_next[1] - dy as f32];
        if !self.point {
            p.push(o_next[2] - 1.0 / T as f32);
        }
        Some(p)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::rollout;
    use rand::SeedableRng;

    /// Numbers from the Python env (sim_bridge/macfn_bridge/envs/point.py): all headings 0
    /// (45 degrees) for N = 2 end at (12 / sqrt 2, 12 / sqrt 2) with
    /// `terminal_reward(np.full((2, 2), 12 / sqrt(2)), destinations(2), 1.0)` = 0.1338548;
    /// `destinations(3)`.
    #[test]
    fn matches_the_bridge_env() {
        let mut nav = Nav::new(2);
        let mut rng = ChaCha8Rng::seed_from_u64(0);
        let r = rollout(&mut nav, &mut rng, |_, _, _| vec![0.0]);
        let s = 12.0 / 2f32.sqrt();
        assert!((r.terminal[0].0 - s).abs() < 1e-4 && (r.terminal[1].1 - s).abs() < 1e-4);
        // python: terminal_reward(np.full((2, 2), 12/sqrt(2)), destinations(2), 1.0)
        assert!((r.ret - 0.133_854_84).abs() < 1e-4, "{}", r.ret);
        assert_eq!(r.data.obs[0].len(), T + 1);
        assert!(r.states[T].iter().zip([s, s, s, s, 1.0]).all(|(a, b)| (a - b).abs() < 1e-4), "{:?}", r.states[T]);
        // The parent oracle inverts every step.
        let mut rng = ChaCha8Rng::seed_from_u64(1);
        for mut sim in [Nav::new(2), Nav::point_robot()] {
            let r = rollout(&mut sim, &mut rng, |_, _, rng| vec![rand::Rng::gen_range(rng, -1.0..1.0)]);
            for t in 0..T {
                let (o, a, next) = (&r.data.obs[0][t], &r.data.actions[0][t], &r.data.obs[0][t + 1]);
                let back = sim.parent(0, next, a).unwrap();
                assert!(back.iter().zip(o).all(|(b, o)| (b - o).abs() < 1e-4), "{back:?} vs {o:?}");
            }
            assert_eq!(sim.parent(0, &[0.0; 5], &[0.0]), None, "not an observation of the task");
        }
        // python: destinations(3)
        let d = destinations(3);
        assert!((d[0].0 - 5.0).abs() < 1e-4 && (d[0].1 - 10.0).abs() < 1e-4);
        assert!((d[1].0 - 7.905_694).abs() < 1e-4 && (d[1].1 - 7.905_694).abs() < 1e-4, "{d:?}");
    }
}
