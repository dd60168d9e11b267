//! Flow decomposition (paper Definition 1, Lemma 1): F(s, a) = prod_i F_i(o^i, a^i), so on
//! candidate sets C_i the joint policy F(s,a) / sum_{a'} F(s,a') = prod_i F_i(o^i,a^i) /
//! sum_{a'^i} F_i(o^i,a'^i) = prod_i pi_i(a^i | o^i): each agent samples on its own.

/// Normalised individual policy over candidates from log-flows: softmax(log F_i).
pub fn individual_policy(log_f: &[f32]) -> Vec<f64> {
    let max = log_f.iter().fold(f64::NEG_INFINITY, |m, &l| m.max(l as f64));
    let w: Vec<f64> = log_f.iter().map(|&l| (l as f64 - max).exp()).collect();
    let z: f64 = w.iter().sum();
    w.into_iter().map(|w| w / z).collect()
}

/// Normalised joint policy over the product of candidate sets, from each agent's
/// log-flows, using the joint flow log F = sum_i log F_i; tuples in row-major order
/// (agent 0 slowest).
pub fn joint_policy(log_f: &[Vec<f32>]) -> Vec<f64> {
    let mut joint = vec![0.0f64];
    for l in log_f {
        joint = joint.iter().flat_map(|j| l.iter().map(move |&x| j + x as f64)).collect();
    }
    let max = joint.iter().cloned().fold(f64::NEG_INFINITY, f64::max);
    let w: Vec<f64> = joint.iter().map(|l| (l - max).exp()).collect();
    let z: f64 = w.iter().sum();
    w.into_iter().map(|w| w / z).collect()
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::flow_net::{FlowCache, FlowNet};
    use crate::policy::Policy;
    use crate::sample::Mode;
    use rand::{Rng, SeedableRng};
    use rand_chacha::ChaCha8Rng;

    /// Lemma 1 on the path the agent nodes use: each agent draws on its own with
    /// `Policy::choose_among` (its own network, its own observation), and the joint frequency
    /// of the pairs matches the joint policy of the global flow prod_i F_i over the product of
    /// the candidate sets. A negative control (the joint policy of F_0^2 F_1) must be told apart.
    #[test]
    fn lemma1_independent_policy_draws_follow_the_joint_flow_policy() {
        let mut rng = ChaCha8Rng::seed_from_u64(31);
        let mut policies = Vec::new();
        for agent in 0..2 {
            let mut net = FlowNet::new(2, 1, &[8, 8], &mut rng);
            let n = net.mlp.params().len();
            net.mlp.params_mut()[n - 9..].iter_mut().for_each(|w| *w *= 3.0);
            let spec = crate::AgentSpec { obs_dim: 2, act_dim: 1, action_low: vec![-1.0], action_high: vec![1.0] };
            policies.push(Policy::for_agent("t", agent, &spec, net, 0).unwrap());
        }
        let obs: Vec<Vec<f32>> = (0..2).map(|_| (0..2).map(|_| rng.gen_range(-1.0..1.0)).collect()).collect();
        let cands: Vec<Vec<f32>> = [3usize, 4].iter().map(|&k| (0..k).map(|_| rng.gen_range(-1.0..1.0)).collect()).collect();
        let log_f: Vec<Vec<f32>> = (0..2).map(|i| policies[i].net().log_flow(&obs[i].repeat(cands[i].len()), &cands[i]).unwrap()).collect();
        let joint = joint_policy(&log_f);
        let draws = 100_000;
        let mut counts = vec![0usize; joint.len()];
        let mut caches = [FlowCache::default(), FlowCache::default()];
        for _ in 0..draws {
            let a0 = policies[0].choose_among(&obs[0], &cands[0], Mode::Sample, &mut rng, &mut caches[0]).unwrap();
            let a1 = policies[1].choose_among(&obs[1], &cands[1], Mode::Sample, &mut rng, &mut caches[1]).unwrap();
            counts[a0 * cands[1].len() + a1] += 1;
        }
        // Largest deviation in standard errors.
        let z = |p: &[f64]| -> f64 {
            counts.iter().zip(p).map(|(&c, &p)| (c as f64 / draws as f64 - p).abs() / (p * (1.0 - p) / draws as f64).sqrt().max(1e-9)).fold(0.0, f64::max)
        };
        assert!(joint.iter().all(|&p| p > 0.005), "every pair should be drawn: {joint:?}");
        assert!(z(&joint) < 4.5, "joint frequencies differ from the joint flow policy by {} standard errors", z(&joint));
        let sharper: Vec<Vec<f32>> = vec![log_f[0].iter().map(|l| 2.0 * l).collect(), log_f[1].clone()];
        assert!(z(&joint_policy(&sharper)) > 4.5, "the control F_0^2 F_1 is not told apart");
    }
}
