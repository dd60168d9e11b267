//! Training data: one episode of N agents, s_0 .. s_T with joint actions a_0 .. a_{T-1};
//! `rewards[t]` = R(s_{t+1}) is received on reaching s_{t+1}; s_T is terminal.

use crate::error::{Error, Result};

/// One recorded episode.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct EpisodeData {
    /// `[agent][t in 0..=T][obs_dim]`.
    pub obs: Vec<Vec<Vec<f32>>>,
    /// `[agent][t in 0..T][act_dim]`.
    pub actions: Vec<Vec<Vec<f32>>>,
    /// `[t in 0..T]`: reward received on reaching state t+1 (>= 0).
    pub rewards: Vec<f32>,
}

impl EpisodeData {
    /// Episode length T (number of transitions).
    pub fn len(&self) -> usize {
        self.rewards.len()
    }
    /// True when the episode has no transition.
    pub fn is_empty(&self) -> bool {
        self.rewards.is_empty()
    }

    /// Check shapes against `(obs_dim, act_dim)` per agent, finiteness and R >= 0;
    /// `episode` is its index in the batch, for the message.
    pub fn validate(&self, dims: &[(usize, usize)], episode: usize) -> Result<()> {
        let bad = |reason: String| Err(Error::Episode { episode, reason });
        let t_len = self.rewards.len();
        if t_len == 0 {
            return bad("no transitions (rewards is empty)".into());
        }
        if self.obs.len() != dims.len() || self.actions.len() != dims.len() {
            return bad(format!("{} agents expected, obs has {} and actions {}", dims.len(), self.obs.len(), self.actions.len()));
        }
        for (i, &(od, ad)) in dims.iter().enumerate() {
            if self.obs[i].len() != t_len + 1 || self.actions[i].len() != t_len {
                return bad(format!(
                    "agent {i}: {} rewards need {} observations and {} actions, got {} and {}",
                    t_len,
                    t_len + 1,
                    t_len,
                    self.obs[i].len(),
                    self.actions[i].len()
                ));
            }
            for (t, o) in self.obs[i].iter().enumerate() {
                if o.len() != od || o.iter().any(|x| !x.is_finite()) {
                    return bad(format!("agent {i} obs at t={t}: need {od} finite values, got {o:?}"));
                }
            }
            for (t, a) in self.actions[i].iter().enumerate() {
                if a.len() != ad || a.iter().any(|x| !x.is_finite()) {
                    return bad(format!("agent {i} action at t={t}: need {ad} finite values, got {a:?}"));
                }
            }
        }
        if let Some((t, r)) = self.rewards.iter().enumerate().find(|(_, r)| !(r.is_finite() && **r >= 0.0)) {
            return bad(format!("reward at t={t} is {r}; flows need finite R >= 0"));
        }
        Ok(())
    }
}
