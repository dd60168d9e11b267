//! Replay of transitions (s, o, a, r, s', o', done), built from recorded episodes
//! ([`EpisodeData`] plus the global states s_0..=s_T): transition t of an episode of length T is
//! (s_t, o_t, a_t, r_t, s_{t+1}, o_{t+1}, done = t + 1 == T). Our tasks end every episode at a
//! terminal state (the observation carries t, the reward comes at the last step), so the last
//! transition does not bootstrap. A ring buffer of fixed capacity; uniform sampling with
//! replacement into contiguous per-agent rows.

use macfn_flow::batch::EpisodeData;
use rand::Rng;

use crate::error::{Error, Result};

/// Widths of one agent's observation and action.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Dims {
    /// Observation width.
    pub obs: usize,
    /// Action width.
    pub act: usize,
}

/// The transitions, stored column by column.
#[derive(Debug, Clone)]
pub struct Replay {
    capacity: usize,
    dims: Vec<Dims>,
    state_dim: usize,
    len: usize,
    next: usize,
    pushed: u64,
    state: Vec<f32>,
    next_state: Vec<f32>,
    obs: Vec<Vec<f32>>,
    next_obs: Vec<Vec<f32>>,
    act: Vec<Vec<f32>>,
    reward: Vec<f32>,
    done: Vec<f32>,
}

/// A sampled batch: `b` rows of every column.
#[derive(Debug, Clone, Default)]
pub struct Batch {
    /// Rows.
    pub b: usize,
    /// `b x state_dim`.
    pub state: Vec<f32>,
    /// `b x state_dim`.
    pub next_state: Vec<f32>,
    /// Per agent, `b x obs_dim`.
    pub obs: Vec<Vec<f32>>,
    /// Per agent, `b x obs_dim`.
    pub next_obs: Vec<Vec<f32>>,
    /// Per agent, `b x act_dim`.
    pub act: Vec<Vec<f32>>,
    /// `b`.
    pub reward: Vec<f32>,
    /// `b`, 1.0 where the transition ends the episode.
    pub done: Vec<f32>,
}

impl Batch {
    /// The joint action rows (`b x sum act_dim`), agents in order.
    pub fn joint_action(&self) -> Vec<f32> {
        joint(&self.act, self.b)
    }
}

/// Concatenate per-agent rows (`b x d_i` each) into joint rows.
pub(crate) fn joint(per_agent: &[Vec<f32>], b: usize) -> Vec<f32> {
    let widths: Vec<usize> = per_agent.iter().map(|a| a.len() / b.max(1)).collect();
    let mut out = Vec::with_capacity(widths.iter().sum::<usize>() * b);
    for r in 0..b {
        for (a, &w) in per_agent.iter().zip(&widths) {
            out.extend_from_slice(&a[r * w..(r + 1) * w]);
        }
    }
    out
}

impl Replay {
    /// Empty buffer of `capacity` transitions for these agents and state width.
    pub fn new(capacity: usize, dims: Vec<Dims>, state_dim: usize) -> Self {
        let n = dims.len();
        Self {
            capacity: capacity.max(1),
            dims,
            state_dim,
            len: 0,
            next: 0,
            pushed: 0,
            state: Vec::new(),
            next_state: Vec::new(),
            obs: vec![Vec::new(); n],
            next_obs: vec![Vec::new(); n],
            act: vec![Vec::new(); n],
            reward: Vec::new(),
            done: Vec::new(),
        }
    }
    /// Transitions held.
    pub fn len(&self) -> usize {
        self.len
    }
    /// True when no transition is held.
    pub fn is_empty(&self) -> bool {
        self.len == 0
    }
    /// Transitions ever added (the environment steps seen).
    pub fn pushed(&self) -> u64 {
        self.pushed
    }

    /// Add every transition of an episode; `states` = s_0..=s_T. The episode is validated
    /// against the agents first (nothing is added on error).
    pub fn push_episode(&mut self, ep: &EpisodeData, states: &[Vec<f32>]) -> Result<()> {
        let dims: Vec<(usize, usize)> = self.dims.iter().map(|d| (d.obs, d.act)).collect();
        ep.validate(&dims, 0)?;
        let t_len = ep.len();
        if states.len() != t_len + 1 {
            return Err(Error::States { transitions: t_len, states: states.len() });
        }
        if let Some((t, s)) = states.iter().enumerate().find(|(_, s)| s.len() != self.state_dim || s.iter().any(|x| !x.is_finite())) {
            return Err(Error::State { t, dim: self.state_dim, values: s.clone() });
        }
        for t in 0..t_len {
            self.push(t, ep, states);
        }
        Ok(())
    }

    fn push(&mut self, t: usize, ep: &EpisodeData, states: &[Vec<f32>]) {
        let slot = self.next;
        let put = |col: &mut Vec<f32>, w: usize, v: &[f32]| {
            if col.len() < (slot + 1) * w {
                col.extend_from_slice(v);
            } else {
                col[slot * w..(slot + 1) * w].copy_from_slice(v);
            }
        };
        put(&mut self.state, self.state_dim, &states[t]);
        put(&mut self.next_state, self.state_dim, &states[t + 1]);
        for (i, d) in self.dims.iter().enumerate() {
            put(&mut self.obs[i], d.obs, &ep.obs[i][t]);
            put(&mut self.next_obs[i], d.obs, &ep.obs[i][t + 1]);
            put(&mut self.act[i], d.act, &ep.actions[i][t]);
        }
        put(&mut self.reward, 1, &[ep.rewards[t]]);
        put(&mut self.done, 1, &[if t + 1 == ep.len() { 1.0 } else { 0.0 }]);
        self.next = (self.next + 1) % self.capacity;
        self.len = (self.len + 1).min(self.capacity);
        self.pushed += 1;
    }

    /// `b` transitions drawn uniformly with replacement.
    pub fn sample(&self, b: usize, rng: &mut impl Rng, out: &mut Batch) -> Result<()> {
        if self.len == 0 {
            return Err(Error::EmptyReplay);
        }
        let idx: Vec<usize> = (0..b).map(|_| rng.gen_range(0..self.len)).collect();
        let gather = |col: &[f32], w: usize, dst: &mut Vec<f32>| {
            dst.clear();
            for &i in &idx {
                dst.extend_from_slice(&col[i * w..(i + 1) * w]);
            }
        };
        let n = self.dims.len();
        out.b = b;
        out.obs.resize(n, Vec::new());
        out.next_obs.resize(n, Vec::new());
        out.act.resize(n, Vec::new());
        gather(&self.state, self.state_dim, &mut out.state);
        gather(&self.next_state, self.state_dim, &mut out.next_state);
        for (i, d) in self.dims.iter().enumerate() {
            gather(&self.obs[i], d.obs, &mut out.obs[i]);
            gather(&self.next_obs[i], d.obs, &mut out.next_obs[i]);
            gather(&self.act[i], d.act, &mut out.act[i]);
        }
        gather(&self.reward, 1, &mut out.reward);
        gather(&self.done, 1, &mut out.done);
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::SeedableRng;
    use rand_chacha::ChaCha8Rng;

    /// Two agents (obs 2, act 1), T = 3, state (t, 10 t): every value names its origin.
    fn episode(tag: f32) -> (EpisodeData, Vec<Vec<f32>>) {
        let obs = (0..2).map(|i| (0..=3).map(|t| vec![tag + i as f32, t as f32]).collect()).collect();
        let actions = (0..2).map(|i| (0..3).map(|t| vec![0.1 * (t as f32) + i as f32]).collect()).collect();
        let ep = EpisodeData { obs, actions, rewards: vec![0.0, 0.0, tag] };
        (ep, (0..=3).map(|t| vec![t as f32, 10.0 * t as f32]).collect())
    }

    #[test]
    fn transitions_line_up_and_the_ring_drops_the_oldest() {
        let dims = vec![Dims { obs: 2, act: 1 }; 2];
        let mut r = Replay::new(4, dims, 2);
        let (ep, st) = episode(5.0);
        r.push_episode(&ep, &st).unwrap();
        assert_eq!((r.len(), r.pushed()), (3, 3));
        let mut b = Batch::default();
        let mut rng = ChaCha8Rng::seed_from_u64(1);
        r.sample(64, &mut rng, &mut b).unwrap();
        for k in 0..64 {
            let t = b.state[2 * k];
            assert_eq!(b.next_state[2 * k], t + 1.0);
            assert_eq!(b.obs[1][2 * k..2 * k + 2], [6.0, t]);
            assert_eq!(b.next_obs[0][2 * k + 1], t + 1.0);
            assert!((b.act[1][k] - (1.0 + 0.1 * t)).abs() < 1e-6);
            assert_eq!(b.done[k], if t == 2.0 { 1.0 } else { 0.0 });
            assert_eq!(b.reward[k], if t == 2.0 { 5.0 } else { 0.0 });
        }
        let ja = b.joint_action();
        assert_eq!(ja.len(), 128);
        assert_eq!(ja[1], b.act[1][0]);
        // Capacity 4: a second episode overwrites the oldest transitions.
        let (ep2, st2) = episode(7.0);
        r.push_episode(&ep2, &st2).unwrap();
        assert_eq!((r.len(), r.pushed()), (4, 6));
        r.sample(200, &mut rng, &mut b).unwrap();
        let tags: std::collections::BTreeSet<i64> = b.obs[0].chunks(2).map(|o| o[0] as i64).collect();
        assert_eq!(tags.into_iter().collect::<Vec<_>>(), vec![5, 7]);
        let fives = b.obs[0].chunks(2).filter(|o| o[0] == 5.0).map(|o| o[1] as i64).collect::<std::collections::BTreeSet<_>>();
        assert_eq!(fives.into_iter().collect::<Vec<_>>(), vec![2], "only the newest transition of the first episode is left");
    }

    #[test]
    fn bad_episodes_are_refused_whole() {
        let mut r = Replay::new(10, vec![Dims { obs: 2, act: 1 }; 2], 2);
        let (ep, mut st) = episode(1.0);
        assert!(r.push_episode(&ep, &st[..3]).unwrap_err().to_string().contains("need 4 global states"));
        st[1] = vec![f32::NAN, 0.0];
        assert!(r.push_episode(&ep, &st).is_err());
        let (mut ep, st) = episode(1.0);
        ep.actions[1].pop();
        assert!(r.push_episode(&ep, &st).is_err());
        assert!(r.is_empty());
        assert!(matches!(r.sample(3, &mut ChaCha8Rng::seed_from_u64(0), &mut Batch::default()), Err(Error::EmptyReplay)));
    }
}
