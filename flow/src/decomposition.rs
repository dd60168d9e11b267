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
    use crate::flow_net::FlowNet;
    use rand::{Rng, SeedableRng};
    use rand_chacha::ChaCha8Rng;

    #[test]
    fn lemma1_product_of_individual_policies_is_the_joint_policy() {
        let mut rng = ChaCha8Rng::seed_from_u64(31);
        for trial in 0..10 {
            let n_agents = 2 + trial % 2;
            let mut log_f = Vec::new();
            for _ in 0..n_agents {
                let net = FlowNet::new(2, 1, &[8, 8], &mut rng);
                let k = rng.gen_range(2..5);
                let o: Vec<f32> = (0..2).map(|_| rng.gen_range(-1.0..1.0)).collect();
                let a: Vec<f32> = (0..k).map(|_| rng.gen_range(-1.0..1.0)).collect();
                log_f.push(net.log_flow(&o.repeat(k), &a).unwrap());
            }
            let joint = joint_policy(&log_f);
            let ind: Vec<Vec<f64>> = log_f.iter().map(|l| individual_policy(l)).collect();
            let mut prod = vec![1.0f64];
            for p in &ind {
                prod = prod.iter().flat_map(|j| p.iter().map(move |x| j * x)).collect();
            }
            assert_eq!(prod.len(), joint.len());
            for (a, b) in prod.iter().zip(&joint) {
                assert!((a - b).abs() < 1e-12, "trial {trial}: {a} vs {b}");
            }
        }
    }
}
