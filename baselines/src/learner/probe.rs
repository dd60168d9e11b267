//! Diagnostics of a learner on one episode (no update): what the critic says at the episode's
//! actions and at the action box's corners, and how saturated the actors' tanh is. Used by the
//! credibility example to find why a method collapses (README, "Credibility").

use super::BaselineLearner;
use crate::config::Method;
use crate::error::{Error, Result};
use crate::mixer::QmixCache;
use crate::nets::QCache;
use crate::replay::joint;
use macfn_flow::batch::EpisodeData;
use macfn_flow::mlp::MlpCache;

/// Per step t of the probed episode (index t = 0..T).
#[derive(Debug, Clone, Default, PartialEq)]
pub struct Probe {
    /// The method's Q at the episode's actions: mean_i Q_i (IDDPG), Q(s, a) (MADDPG), Q_tot.
    pub q_taken: Vec<f32>,
    /// The same with every agent's action at the box's low corner.
    pub q_low: Vec<f32>,
    /// The same with every agent's action at the box's high corner.
    pub q_high: Vec<f32>,
    /// d(q_taken)/da at the episode's actions, mean over the agents' action elements.
    pub dq_da: Vec<f32>,
    /// Fraction of the actors' outputs on the episode's observations with |tanh z| > 0.99.
    pub saturated: f32,
    /// Mean |z| (pre-tanh) of the actors on the episode's observations.
    pub mean_abs_z: f32,
}

impl BaselineLearner {
    /// Probe the current networks on `ep` (raw observations, as recorded) and its states.
    pub fn probe(&self, ep: &EpisodeData, states: &[Vec<f32>]) -> Result<Probe> {
        let n = self.task.agents.len();
        let t_len = ep.len();
        if ep.obs.len() != n {
            return Err(Error::Agents { agents: n, got: ep.obs.len() });
        }
        if states.len() != t_len + 1 {
            return Err(Error::States { transitions: t_len, states: states.len() });
        }
        let scale = |v: &[f32], d: Option<&Vec<f32>>| -> Vec<f32> {
            match d {
                Some(d) if d.len() == v.len() => v.iter().zip(d).map(|(x, d)| x / d).collect(),
                _ => v.to_vec(),
            }
        };
        let ss = (!self.task.state_scale.is_empty()).then_some(&self.task.state_scale);
        let state: Vec<f32> = (0..t_len).flat_map(|t| scale(&states[t], ss)).collect();
        let obs: Vec<Vec<f32>> = (0..n).map(|i| (0..t_len).flat_map(|t| scale(&ep.obs[i][t], self.task.obs_scale.get(i))).collect()).collect();
        let act: Vec<Vec<f32>> = (0..n).map(|i| (0..t_len).flat_map(|t| ep.actions[i][t].clone()).collect()).collect();
        let corner = |high: bool| -> Vec<Vec<f32>> {
            self.task.agents.iter().map(|a| (0..t_len).flat_map(|_| if high { a.action_high.clone() } else { a.action_low.clone() }).collect()).collect()
        };
        let (q_taken, dq) = self.method_q(&obs, &state, &act, t_len, true);
        let (q_low, _) = self.method_q(&obs, &state, &corner(false), t_len, false);
        let (q_high, _) = self.method_q(&obs, &state, &corner(true), t_len, false);
        let elems: usize = self.task.agents.iter().map(|a| a.act_dim).sum();
        let dq_da = (0..t_len)
            .map(|t| dq.iter().zip(&self.task.agents).map(|(g, a)| g[t * a.act_dim..(t + 1) * a.act_dim].iter().sum::<f32>()).sum::<f32>() / elems as f32)
            .collect();
        let (mut sat, mut absz, mut count) = (0usize, 0.0f32, 0usize);
        for (i, actor) in self.actors.iter().enumerate() {
            for z in actor.mlp.forward(&obs[i], &mut MlpCache::default()) {
                sat += usize::from(z.tanh().abs() > 0.99);
                absz += z.abs();
                count += 1;
            }
        }
        let k = count.max(1) as f32;
        Ok(Probe { q_taken, q_low, q_high, dq_da, saturated: sat as f32 / k, mean_abs_z: absz / k })
    }

    /// The method's Q on rows (obs, state, actions) and, when `grad`, dQ/da_i per agent.
    fn method_q(&self, obs: &[Vec<f32>], state: &[f32], act: &[Vec<f32>], b: usize, grad: bool) -> (Vec<f32>, Vec<Vec<f32>>) {
        let n = self.task.agents.len();
        match self.config.method {
            Method::Maddpg => {
                let mut c = QCache::default();
                let q = self.critics[0].forward(state, &joint(act, b), &mut c).to_vec();
                let mut per = Vec::new();
                if grad {
                    let g = self.critics[0].action_grad(&c, &vec![1.0; b]);
                    let total = g.len() / b;
                    let mut off = 0;
                    for a in &self.task.agents {
                        per.push((0..b).flat_map(|r| g[r * total + off..r * total + off + a.act_dim].iter().copied()).collect());
                        off += a.act_dim;
                    }
                }
                (q, per)
            }
            method => {
                let mut caches = vec![QCache::default(); n];
                let qs: Vec<Vec<f32>> = (0..n).map(|i| self.critics[self.critic_of(i)].forward(&obs[i], &act[i], &mut caches[i]).to_vec()).collect();
                match (&self.mixer, method) {
                    (Some(m), _) => {
                        let mut mc = QmixCache::default();
                        let qtot = m.forward(&joint(&qs, b), state, n, &mut mc);
                        let mut per = Vec::new();
                        if grad {
                            let dq = m.backward(&mut mc, &vec![1.0; b], n, None);
                            for i in 0..n {
                                let dqi: Vec<f32> = (0..b).map(|r| dq[r * n + i]).collect();
                                per.push(self.critics[self.critic_of(i)].action_grad(&caches[i], &dqi));
                            }
                        }
                        (qtot, per)
                    }
                    _ => {
                        let q = (0..b).map(|r| qs.iter().map(|q| q[r]).sum::<f32>() / n as f32).collect();
                        let per = if grad {
                            (0..n).map(|i| self.critics[self.critic_of(i)].action_grad(&caches[i], &vec![1.0 / n as f32; b])).collect()
                        } else {
                            Vec::new()
                        };
                        (q, per)
                    }
                }
            }
        }
    }
}
