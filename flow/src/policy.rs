//! The policy an agent node loads (paper Lemma 1): pi_i(a | o) = F_i(o, a) / int F_i(o, .),
//! realised by flow sampling over K uniform candidates (see [`crate::sample`]).

use rand::Rng;

use crate::error::{check_finite, check_len, Error, Result};
use crate::flow_net::{FlowCache, FlowNet};
use crate::header::PolicyHeader;
use crate::sample::{check_box, choose, fill_uniform, Mode};

/// Reusable buffers for [`Policy::act_with`].
#[derive(Debug, Clone, Default)]
pub struct ActScratch {
    candidates: Vec<f32>,
    cache: FlowCache,
}

/// A deployable flow policy: metadata plus the agent's edge-flow network.
#[derive(Debug, Clone)]
pub struct Policy {
    header: PolicyHeader,
    net: FlowNet,
    engine: crate::par::Engine,
    /// bf16 copy of the hidden weights, made on the first bf16 decision.
    bf16: std::sync::OnceLock<Option<crate::flow_net::Bf16Weights>>,
}

impl PartialEq for Policy {
    fn eq(&self, other: &Self) -> bool {
        self.header == other.header && self.net == other.net
    }
}

impl Policy {
    /// Pairs a header with a network, checking that they agree.
    pub fn new(header: PolicyHeader, net: FlowNet) -> Result<Self> {
        check_len("action_low (act_dim)", header.act_dim, header.action_low.len())?;
        check_box(&header.action_low, &header.action_high)?;
        check_len("network obs_dim", header.obs_dim, net.obs_dim)?;
        check_len("network act_dim", header.act_dim, net.act_dim)?;
        if net.hidden() != header.hidden.as_slice() {
            return Err(Error::Config(format!("network hidden {:?} disagrees with the header's hidden {:?}", net.hidden(), header.hidden)));
        }
        Ok(Self { header, net, engine: crate::par::Engine::default(), bf16: std::sync::OnceLock::new() })
    }

    /// The policy of `agent` of `task` running `net` on the action box of `spec`, at flow
    /// version `version` (its header taken from the network and the spec).
    pub fn for_agent(task: &str, agent: usize, spec: &crate::AgentSpec, net: FlowNet, version: u64) -> Result<Self> {
        let header = PolicyHeader {
            task: task.to_owned(),
            agent,
            obs_dim: spec.obs_dim,
            act_dim: spec.act_dim,
            action_low: spec.action_low.clone(),
            action_high: spec.action_high.clone(),
            hidden: net.hidden().to_vec(),
            version,
        };
        Self::new(header, net)
    }

    /// Sets how decisions are computed (threads, bf16 on AMX); bf16 falls back to f32 on a
    /// CPU without AMX-BF16 ([`crate::par::bf16_available`]).
    pub fn set_engine(&mut self, engine: crate::par::Engine) {
        self.engine = crate::par::Engine { threads: engine.threads.max(1), bf16: engine.bf16 && crate::par::bf16_available() };
    }

    /// How decisions are computed.
    pub fn engine(&self) -> crate::par::Engine {
        self.engine
    }

    /// The header (task, agent, dimensions, box, widths, version).
    pub fn header(&self) -> &PolicyHeader {
        &self.header
    }
    /// The flow network.
    pub fn net(&self) -> &FlowNet {
        &self.net
    }

    /// Error naming the first field where this policy and the node disagree.
    pub fn check_matches(&self, task: &str, agent: usize, obs_dim: usize, act_dim: usize) -> Result<()> {
        self.header.check_matches(task, agent, obs_dim, act_dim)
    }

    /// Flow sampling over `k` uniform candidates (allocates; see [`Policy::act_with`]).
    pub fn act(&self, obs: &[f32], k: usize, mode: Mode, rng: &mut impl Rng) -> Result<Vec<f32>> {
        self.act_with(obs, k, mode, rng, &mut ActScratch::default())
    }

    /// Flow sampling with reusable buffers: K candidates uniform in the box, one batched
    /// forward pass, then a softmax draw (Sample) or the argmax (Greedy).
    pub fn act_with(&self, obs: &[f32], k: usize, mode: Mode, rng: &mut impl Rng, scratch: &mut ActScratch) -> Result<Vec<f32>> {
        if k == 0 {
            return Err(Error::Config("number of candidates k must be at least 1, got 0".into()));
        }
        let ad = self.header.act_dim;
        scratch.candidates.resize(k * ad, 0.0);
        fill_uniform(&self.header.action_low, &self.header.action_high, &mut scratch.candidates, rng);
        let ActScratch { candidates, cache } = scratch;
        let idx = self.choose_among(obs, candidates, mode, rng, cache)?;
        Ok(candidates[idx * ad..(idx + 1) * ad].to_vec())
    }

    /// Index of the chosen candidate among `candidates` (`k x act_dim`) for `obs`.
    pub fn choose_among(&self, obs: &[f32], candidates: &[f32], mode: Mode, rng: &mut impl Rng, cache: &mut FlowCache) -> Result<usize> {
        let (od, ad) = (self.header.obs_dim, self.header.act_dim);
        check_len("observation (obs_dim)", od, obs.len())?;
        check_finite("observation", obs)?;
        let k = candidates.len() / ad.max(1);
        if k == 0 {
            return Err(Error::Config("no candidate actions".into()));
        }
        check_len("candidates (k * act_dim)", k * ad, candidates.len())?;
        check_finite("candidates", candidates)?;
        let bf16 = if self.engine.bf16 { self.bf16.get_or_init(|| self.net.bf16_weights()).as_ref() } else { None };
        self.net.log_flow_shared_obs_with(obs, candidates, cache, self.engine.threads.max(1), bf16);
        Ok(choose(&cache.log_f, mode, rng))
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::{Rng, SeedableRng};
    use rand_chacha::ChaCha8Rng;

    pub(crate) fn tiny_policy(seed: u64, hidden: &[usize]) -> Policy {
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let net = FlowNet::new(3, 2, hidden, &mut rng);
        let meta = PolicyHeader {
            task: "line".into(),
            agent: 1,
            obs_dim: 3,
            act_dim: 2,
            action_low: vec![-1.0, 0.0],
            action_high: vec![1.0, 2.0],
            hidden: hidden.to_vec(),
            version: 7,
        };
        Policy::new(meta, net).unwrap()
    }

    #[test]
    fn sampling_frequencies_follow_softmax_of_log_flow() {
        let mut p = tiny_policy(11, &[8, 8]);
        // Sharpen the flows so the softmax is far from uniform.
        let n = p.net.mlp.params().len();
        p.net.mlp.params_mut()[n - 9..].iter_mut().for_each(|w| *w *= 6.0);
        let mut rng = ChaCha8Rng::seed_from_u64(12);
        let k = 5;
        let mut cands = vec![0.0; k * 2];
        fill_uniform(&[-1.0, 0.0], &[1.0, 2.0], &mut cands, &mut rng);
        let obs = [0.3, -0.2, 0.9];
        let log_f = p.net.log_flow(&obs.repeat(k), &cands).unwrap();
        let max = log_f.iter().cloned().fold(f32::NEG_INFINITY, f32::max);
        let z: f64 = log_f.iter().map(|l| ((l - max) as f64).exp()).sum();
        let mut counts = vec![0usize; k];
        let mut cache = FlowCache::default();
        let draws = 20_000;
        for _ in 0..draws {
            counts[p.choose_among(&obs, &cands, Mode::Sample, &mut rng, &mut cache).unwrap()] += 1;
        }
        for i in 0..k {
            let q = ((log_f[i] - max) as f64).exp() / z;
            let f = counts[i] as f64 / draws as f64;
            assert!((f - q).abs() < 4.0 * (q * (1.0 - q) / draws as f64).sqrt() + 2e-3, "{i}: {f} vs {q}");
        }
        let g = p.choose_among(&obs, &cands, Mode::Greedy, &mut rng, &mut cache).unwrap();
        assert_eq!(log_f[g], max);
    }

    #[test]
    fn bf16_sampling_distribution_matches_f32() {
        // Same candidates, f32 and bf16 (AMX) log-flows: the two softmax distributions
        // over K = 1000 candidates must be close in total variation. bf16 keeps 8 bits of
        // mantissa (relative error <= 2^-9 per input), so with 256-term sums the
        // log-flows move by ~1e-2 at most and TV stays well under 0.05; a wrong kernel
        // (layout, missing rows) gives TV near 1 or NaN.
        let mut rng = ChaCha8Rng::seed_from_u64(21);
        let net = FlowNet::new(18, 2, &[256, 256], &mut rng);
        let Some(bw) = net.bf16_weights() else {
            eprintln!("no AMX here: skipped");
            return;
        };
        let mut net = net;
        // Sharper flows than at init (output weights x 30, bias -3: log F ~ z, spread of
        // several units), so the softmax is far from uniform.
        let n = net.mlp.params().len();
        net.mlp.params_mut()[n - 257..n - 1].iter_mut().for_each(|w| *w *= 30.0);
        net.mlp.params_mut()[n - 1] = -3.0;
        // Actions matter more (first-layer action columns x 10).
        for j in 0..256 {
            net.mlp.params_mut()[j * 20 + 18] *= 10.0;
            net.mlp.params_mut()[j * 20 + 19] *= 10.0;
        }
        let bw2 = net.bf16_weights().unwrap();
        drop(bw);
        for trial in 0..3 {
            let k = 1000 + trial * 7; // also rows that are not a multiple of 32
            let obs: Vec<f32> = (0..18).map(|_| rng.gen_range(-1.0..1.0)).collect();
            let mut cands = vec![0.0; k * 2];
            fill_uniform(&[-1.0, -1.0], &[1.0, 1.0], &mut cands, &mut rng);
            let mut c32 = FlowCache::default();
            net.log_flow_shared_obs(&obs, &cands, &mut c32, 1);
            let p32 = crate::decomposition::individual_policy(&c32.log_f);
            for threads in [1, 2] {
                let mut cb = FlowCache::default();
                net.log_flow_shared_obs_with(&obs, &cands, &mut cb, threads, Some(&bw2));
                let pb = crate::decomposition::individual_policy(&cb.log_f);
                let tv: f64 = 0.5 * p32.iter().zip(&pb).map(|(a, b)| (a - b).abs()).sum::<f64>();
                let max_dl = c32.log_f.iter().zip(&cb.log_f).map(|(a, b)| (a - b).abs()).fold(0.0f32, f32::max);
                let top = p32.iter().cloned().fold(0.0, f64::max);
                assert!(tv < 0.05 && max_dl < 0.1, "trial {trial} x{threads}: TV {tv}, max |dlogF| {max_dl}, top p {top}");
                assert!(top > 5.0 / k as f64, "softmax should be far from uniform: top {top}");
            }
        }
        // Through the policy, with the switch on.
        let spec = crate::AgentSpec { obs_dim: 18, act_dim: 2, action_low: vec![-1.0; 2], action_high: vec![1.0; 2] };
        let mut p = Policy::for_agent("t", 0, &spec, net, 0).unwrap();
        p.set_engine(crate::par::Engine { threads: 1, bf16: true });
        let a = p.act(&[0.1; 18], 1000, Mode::Sample, &mut rng).unwrap();
        assert!(a.iter().all(|x| (-1.0..=1.0).contains(x)));
    }

    #[test]
    fn act_rejects_garbage_and_stays_in_box() {
        let p = tiny_policy(13, &[4]);
        let mut rng = ChaCha8Rng::seed_from_u64(14);
        let a = p.act(&[0.0, 1.0, 2.0], 100, Mode::Sample, &mut rng).unwrap();
        assert!((-1.0..=1.0).contains(&a[0]) && (0.0..=2.0).contains(&a[1]));
        assert!(matches!(p.act(&[0.0, 1.0], 10, Mode::Sample, &mut rng), Err(Error::Length { .. })));
        assert!(matches!(p.act(&[0.0, f32::NAN, 1.0], 10, Mode::Greedy, &mut rng), Err(Error::NonFinite { .. })));
        assert!(p.act(&[0.0, 0.0, f32::INFINITY], 10, Mode::Greedy, &mut rng).is_err());
        assert!(p.act(&[0.0; 3], 0, Mode::Greedy, &mut rng).is_err());
    }

    #[test]
    fn check_matches_names_the_mismatch() {
        let p = tiny_policy(15, &[4]);
        assert!(p.check_matches("line", 1, 3, 2).is_ok());
        let e = p.check_matches("line", 0, 3, 2).unwrap_err().to_string();
        assert_eq!(e, "policy is for agent 1, this node is agent 0");
        let e = p.check_matches("line", 1, 4, 2).unwrap_err().to_string();
        assert_eq!(e, "policy is for obs_dim 3, this node is obs_dim 4");
        assert!(p.check_matches("nav", 1, 3, 2).unwrap_err().to_string().contains("task"));
    }
}

#[cfg(test)]
mod timing {
    use super::*;
    use rand::SeedableRng;
    use rand_chacha::ChaCha8Rng;

    /// Prints the time of one K = 1000, hidden [256, 256] decision (run with --ignored --nocapture).
    #[test]
    #[ignore]
    fn decision_time_k1000_h256() {
        let mut rng = ChaCha8Rng::seed_from_u64(1);
        let net = FlowNet::new(10, 2, &[256, 256], &mut rng);
        let spec = crate::AgentSpec { obs_dim: 10, act_dim: 2, action_low: vec![-1.0; 2], action_high: vec![1.0; 2] };
        let p = Policy::for_agent("t", 0, &spec, net, 0).unwrap();
        let mut s = ActScratch::default();
        let obs = [0.1f32; 10];
        p.act_with(&obs, 1000, Mode::Sample, &mut rng, &mut s).unwrap();
        let n = 500;
        let t0 = std::time::Instant::now();
        for _ in 0..n {
            p.act_with(&obs, 1000, Mode::Sample, &mut rng, &mut s).unwrap();
        }
        eprintln!("decision K=1000 h=256: {:.3} ms", t0.elapsed().as_secs_f64() * 1e3 / n as f64);
    }
}
