//! The MPE tasks of sim_bridge/macfn_bridge/envs/mpe.py: [`FoodCollection`] and [`PredatorPrey`].
//!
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
//! layouts; dynamics, observations, state and reward do (sims/src/tests/food.rs replays episodes
//! of the Python env to 1e-4).

use macfn_msgs::payload::{Diversity, TaskInfo};
use rand::Rng;
use rand_chacha::ChaCha8Rng;

use crate::sim::Sim;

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

    /// Restore the state `s` (the layout of [`FoodCollection::state_f64`]), for continuations
    /// from a recorded state.
    pub fn set_state(&mut self, s: &[f64]) {
        let n = self.n;
        assert_eq!(s.len(), 6 * n + 1, "state of food collection with n = {n}");
        for i in 0..n {
            self.pos[i] = [s[4 * i], s[4 * i + 1]];
            self.vel[i] = [s[4 * i + 2], s[4 * i + 3]];
        }
        for j in 0..n {
            self.foods[j] = [s[4 * n + 2 * j], s[4 * n + 2 * j + 1]];
        }
        self.t = (s[6 * n] * T as f64).round() as usize;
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
        let force: Vec<[f64; 2]> = actions.iter().map(|a| control(a, SENSITIVITY)).collect();
        let mut bodies: Vec<Body> =
            (0..self.n).map(|i| Body { pos: self.pos[i], vel: self.vel[i], size: AGENT_SIZE, movable: true, max_speed: None }).collect();
        world_step(&mut bodies, force);
        for (i, b) in bodies.iter().enumerate() {
            (self.pos[i], self.vel[i]) = (b.pos, b.vel);
        }
        self.t += 1;
        if self.t == T {
            self.reward_at(&self.pos)
        } else {
            0.0
        }
    }
}

/// mpe2 `_set_action` for continuous actions: u = (a[2] - a[1], a[4] - a[3]) * sensitivity.
fn control(a: &[f64], sensitivity: f64) -> [f64; 2] {
    [(a[2] - a[1]) * sensitivity, (a[4] - a[3]) * sensitivity]
}

/// One colliding mpe2 entity (foods, which do not collide, are not bodies).
#[derive(Debug, Clone, Copy)]
struct Body {
    pos: [f64; 2],
    vel: [f64; 2],
    size: f64,
    movable: bool,
    max_speed: Option<f64>,
}

/// mpe2 `World.step` (mass 1 everywhere): `force[i]` is the control force of body i
/// (0 for immovable ones); adds the soft contact force of every pair a < b
/// (`get_collision_force`: 100 (p_a - p_b) / |p_a - p_b| * k softplus(-(|p_a - p_b| - size_a - size_b) / k),
/// k = 1e-3, to the movable ones), then integrates p += v dt, v = v (1 - damping) + f dt,
/// and rescales the speed to `max_speed` where it is exceeded.
fn world_step(bodies: &mut [Body], mut force: Vec<[f64; 2]>) {
    force.resize(bodies.len(), [0.0; 2]);
    for a in 0..bodies.len() {
        for b in a + 1..bodies.len() {
            let (ba, bb) = (&bodies[a], &bodies[b]);
            if !ba.movable && !bb.movable {
                continue;
            }
            let d = [ba.pos[0] - bb.pos[0], ba.pos[1] - bb.pos[1]];
            let dist = (d[0] * d[0] + d[1] * d[1]).sqrt();
            let k = CONTACT_MARGIN;
            let pen = softplus(-(dist - (ba.size + bb.size)) / k) * k;
            let f = [CONTACT_FORCE * d[0] / dist * pen, CONTACT_FORCE * d[1] / dist * pen];
            for c in 0..2 {
                if ba.movable {
                    force[a][c] += f[c];
                }
                if bb.movable {
                    force[b][c] -= f[c];
                }
            }
        }
    }
    for (b, f) in bodies.iter_mut().zip(&force) {
        if !b.movable {
            continue;
        }
        for c in 0..2 {
            b.pos[c] += b.vel[c] * DT;
            b.vel[c] = b.vel[c] * (1.0 - DAMPING) + f[c] * DT;
        }
        if let Some(max) = b.max_speed {
            let speed = (b.vel[0] * b.vel[0] + b.vel[1] * b.vel[1]).sqrt();
            if speed > max {
                b.vel = [b.vel[0] / speed * max, b.vel[1] / speed * max];
            }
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

    fn step(&mut self, actions: &[Vec<f32>]) -> f64 {
        let a: Vec<Vec<f64>> = actions.iter().map(|a| a.iter().map(|&x| f64::from(x)).collect()).collect();
        self.step_f64(&a)
    }

    fn positions(&self) -> Vec<(f32, f32)> {
        self.pos.iter().map(|p| (p[0] as f32, p[1] as f32)).collect()
    }
}

/// `predator-prey-sparse` (simple_tag core): N predators (size 0.075, accel 3, max speed 1),
/// one prey (size 0.05, accel 4, max speed 1.3) driven by the bridge's scripted
/// `prey_action`, and 2 landmarks (radius 0.2, immovable, colliding). Every pair of
/// entities collides. Observation of predator i (2N + 11): (vx, vy, x, y), the landmarks
/// relative (2 x 2), the other predators relative (ascending, i skipped), the prey relative,
/// the prey's velocity, t / 25. State (4N + 9): (x, y, vx, vy) of every predator then the
/// prey, the landmarks' (x, y), t / 25. Reward at step 25:
/// R = (1 / N) sum_i 1 / (|p_i - q|^2 + 0.5). Layouts: agents uniform in [-1, 1]^2,
/// landmarks in [-0.9, 0.9]^2 (mpe2's ranges), from the caller's generator.
#[derive(Debug, Clone)]
pub struct PredatorPrey {
    pub n: usize,
    /// Predators then the prey, then the two landmarks.
    bodies: Vec<Body>,
    t: usize,
}

/// simple_tag's sizes, sensitivities and speed limits.
pub const PREDATOR_SIZE: f64 = 0.075;
pub const PREY_SIZE: f64 = 0.05;
pub const LANDMARK_SIZE: f64 = 0.2;
pub const PREDATOR_ACCEL: f64 = 3.0;
pub const PREY_ACCEL: f64 = 4.0;
pub const PREDATOR_MAX_SPEED: f64 = 1.0;
pub const PREY_MAX_SPEED: f64 = 1.3;

/// The bridge's scripted prey (`prey_action` in envs/mpe.py): the unit vector away from the
/// nearest predator, minus sign(q) clip((|q| - 0.8) / 0.1, 0, 2) per axis, scaled so that its
/// largest component is 1, as mpe2's 5-dim force; f32 like the Python array.
pub fn prey_action(prey: [f64; 2], predators: &[[f64; 2]]) -> [f32; 5] {
    let d2 = |p: &[f64; 2]| (p[0] - prey[0]).powi(2) + (p[1] - prey[1]).powi(2);
    // numpy argmin: the first of equal minima
    let near = predators.iter().enumerate().fold((0, f64::INFINITY), |best, (i, p)| if d2(p) < best.1 { (i, d2(p)) } else { best }).0;
    let away = [prey[0] - predators[near][0], prey[1] - predators[near][1]];
    let norm = (away[0] * away[0] + away[1] * away[1]).sqrt().max(1e-9);
    let sign = |x: f64| {
        if x > 0.0 {
            1.0
        } else if x < 0.0 {
            -1.0
        } else {
            0.0
        }
    };
    let mut u = [0.0f64; 2];
    for c in 0..2 {
        u[c] = away[c] / norm - sign(prey[c]) * ((prey[c].abs() - 0.8) / 0.1).clamp(0.0, 2.0);
    }
    let m = u[0].abs().max(u[1].abs()).max(1e-9);
    let u = [u[0] / m, u[1] / m];
    [0.0, (-u[0]).max(0.0) as f32, u[0].max(0.0) as f32, (-u[1]).max(0.0) as f32, u[1].max(0.0) as f32]
}

impl PredatorPrey {
    pub fn new(n: usize) -> Self {
        assert!(n >= 1, "predator-prey needs at least one predator");
        let body = |size, movable, max_speed| Body { pos: [0.0; 2], vel: [0.0; 2], size, movable, max_speed };
        let mut bodies: Vec<Body> = (0..n).map(|_| body(PREDATOR_SIZE, true, Some(PREDATOR_MAX_SPEED))).collect();
        bodies.push(body(PREY_SIZE, true, Some(PREY_MAX_SPEED)));
        bodies.extend((0..2).map(|_| body(LANDMARK_SIZE, false, None)));
        PredatorPrey { n, bodies, t: 0 }
    }

    /// Start an episode at a given layout (everything at rest).
    pub fn set_layout(&mut self, predators: &[[f64; 2]], prey: [f64; 2], landmarks: &[[f64; 2]]) {
        assert!(
            predators.len() == self.n && landmarks.len() == 2,
            "layout of {} predators and {} landmarks for n = {}",
            predators.len(),
            landmarks.len(),
            self.n
        );
        let pos = predators.iter().copied().chain([prey]).chain(landmarks.iter().copied());
        for (b, p) in self.bodies.iter_mut().zip(pos) {
            (b.pos, b.vel) = (p, [0.0; 2]);
        }
        self.t = 0;
    }

    /// Predator positions.
    pub fn predators(&self) -> Vec<[f64; 2]> {
        self.bodies[..self.n].iter().map(|b| b.pos).collect()
    }

    /// The prey's position.
    pub fn prey(&self) -> [f64; 2] {
        self.bodies[self.n].pos
    }

    /// The terminal reward of the current positions.
    pub fn reward_now(&self) -> f64 {
        let q = self.prey();
        self.predators().iter().map(|p| 1.0 / ((p[0] - q[0]).powi(2) + (p[1] - q[1]).powi(2) + 0.5)).sum::<f64>() / self.n as f64
    }

    pub fn observe_f64(&self, agent: usize) -> Vec<f64> {
        let me = self.bodies[agent];
        let mut o = vec![me.vel[0], me.vel[1], me.pos[0], me.pos[1]];
        for lm in &self.bodies[self.n + 1..] {
            o.extend_from_slice(&[lm.pos[0] - me.pos[0], lm.pos[1] - me.pos[1]]);
        }
        for (k, b) in self.bodies[..=self.n].iter().enumerate() {
            if k != agent {
                o.extend_from_slice(&[b.pos[0] - me.pos[0], b.pos[1] - me.pos[1]]);
            }
        }
        o.extend_from_slice(&self.bodies[self.n].vel);
        o.push(self.t as f64 / T as f64);
        o
    }

    pub fn state_f64(&self) -> Vec<f64> {
        let mut s = Vec::with_capacity(4 * self.n + 9);
        for b in &self.bodies[..=self.n] {
            s.extend_from_slice(&[b.pos[0], b.pos[1], b.vel[0], b.vel[1]]);
        }
        for lm in &self.bodies[self.n + 1..] {
            s.extend_from_slice(&lm.pos);
        }
        s.push(self.t as f64 / T as f64);
        s
    }

    pub fn step_f64(&mut self, actions: &[Vec<f64>]) -> f64 {
        assert!(self.t < T, "step after the end of the episode");
        assert_eq!(actions.len(), self.n, "one action per predator");
        let mut force: Vec<[f64; 2]> = actions.iter().map(|a| control(a, PREDATOR_ACCEL)).collect();
        let pa = prey_action(self.prey(), &self.predators());
        // mpe2 subtracts the f32 entries in f32, then scales in f64
        force.push([f64::from(pa[2] - pa[1]) * PREY_ACCEL, f64::from(pa[4] - pa[3]) * PREY_ACCEL]);
        world_step(&mut self.bodies, force);
        self.t += 1;
        if self.t == T {
            self.reward_now()
        } else {
            0.0
        }
    }
}

impl Sim for PredatorPrey {
    fn info(&self) -> TaskInfo {
        let n = self.n;
        let mut obs: Vec<String> = ["vx", "vy", "x", "y"].iter().map(|s| s.to_string()).collect();
        for j in 0..2 {
            obs.extend(["dx", "dy"].iter().map(|c| format!("landmark{j}_{c}")));
        }
        for k in 0..n - 1 {
            obs.extend(["dx", "dy"].iter().map(|c| format!("other{k}_{c}")));
        }
        obs.extend(["prey_dx", "prey_dy", "prey_vx", "prey_vy", "t"].iter().map(|s| s.to_string()));
        TaskInfo {
            task: "predator-prey-sparse".into(),
            n_agents: n,
            obs_dims: vec![2 * n + 11; n],
            action_dims: vec![5; n],
            action_low: vec![vec![0.0; 5]; n],
            action_high: vec![vec![1.0; 5]; n],
            state_dim: 4 * n + 9,
            episode_len: T,
            seed: 0,
            obs_labels: vec![obs; n],
            action_labels: vec![["noop", "-x", "+x", "-y", "+y"].iter().map(|s| s.to_string()).collect(); n],
            arena: None,
            diversity: Some(Diversity { valid_return: 0.7, distance: 2.0 }),
        }
    }

    fn reset(&mut self, rng: &mut ChaCha8Rng) {
        let predators: Vec<[f64; 2]> = (0..self.n).map(|_| [rng.gen_range(-1.0..1.0), rng.gen_range(-1.0..1.0)]).collect();
        let prey = [rng.gen_range(-1.0..1.0), rng.gen_range(-1.0..1.0)];
        let landmarks: Vec<[f64; 2]> = (0..2).map(|_| [rng.gen_range(-0.9..0.9), rng.gen_range(-0.9..0.9)]).collect();
        self.set_layout(&predators, prey, &landmarks);
    }

    fn observe(&self, agent: usize) -> Vec<f32> {
        self.observe_f64(agent).into_iter().map(|x| x as f32).collect()
    }

    fn state(&self) -> Vec<f32> {
        self.state_f64().into_iter().map(|x| x as f32).collect()
    }

    fn step(&mut self, actions: &[Vec<f32>]) -> f64 {
        let a: Vec<Vec<f64>> = actions.iter().map(|a| a.iter().map(|&x| f64::from(x)).collect()).collect();
        self.step_f64(&a)
    }

    fn positions(&self) -> Vec<(f32, f32)> {
        self.predators().iter().map(|p| (p[0] as f32, p[1] as f32)).collect()
    }
}
