use super::*;
use rand::Rng;
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;

use crate::flow_net::log_softplus;

/// Exact parents for translation dynamics on obs = [x (act_dim values)..., t]:
/// G([x', t'], a) = [x' - a, t' - 1].
pub(crate) struct Translation;

impl Parents for Translation {
    fn parents(&mut self, _agent: usize, o_next: &[f32], a: &[f32], out: &mut Vec<f32>) -> Result<()> {
        // One action dimension per agent in these tests: obs = [x, t].
        out.clear();
        out.extend_from_slice(o_next);
        for (p, act) in out.chunks_exact_mut(2).zip(a) {
            p[0] -= act;
            p[1] -= 1.0;
        }
        Ok(())
    }
}

fn spec(low: f32, high: f32) -> AgentSpec {
    AgentSpec { obs_dim: 2, act_dim: 1, action_low: vec![low], action_high: vec![high] }
}

/// Random episode on the line: x_{t+1} = x_t + a_t, obs = [x, t].
fn episode(rng: &mut ChaCha8Rng, specs: &[AgentSpec], t_len: usize, rewards: Vec<f32>) -> EpisodeData {
    let mut obs = Vec::new();
    let mut actions = Vec::new();
    for s in specs {
        let mut x = 0.0f32;
        let mut o = vec![vec![x, 0.0]];
        let mut a = Vec::new();
        for t in 0..t_len {
            let u = s.action_low[0] + (s.action_high[0] - s.action_low[0]) * rng.gen::<f32>();
            x += u;
            a.push(vec![u]);
            o.push(vec![x, (t + 1) as f32]);
        }
        obs.push(o);
        actions.push(a);
    }
    EpisodeData { obs, actions, rewards }
}

/// A network with F(o, a) = softplus(b) everywhere (last layer weights zero).
fn constant_flow(bias: f32, rng: &mut ChaCha8Rng) -> FlowNet {
    let mut net = FlowNet::new(2, 1, &[4], rng);
    let n = net.mlp.params().len();
    let p = net.mlp.params_mut();
    p[n - 5..n - 1].iter_mut().for_each(|w| *w = 0.0);
    p[n - 1] = bias;
    net
}

fn loss_of(specs: &[AgentSpec], flows: &[FlowNet], eps: &[EpisodeData], cfg: &LossConfig, seed: u64) -> (LossStats, Vec<Vec<f32>>) {
    let mut grads: Vec<Vec<f32>> = flows.iter().map(|f| vec![0.0; f.mlp.params().len()]).collect();
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let s = flow_matching_loss(specs, flows, &mut Translation, eps, cfg, &mut rng, &mut LossWorkspace::default(), &mut grads).unwrap();
    (s, grads)
}

#[test]
fn zero_for_exact_flow_matching_and_positive_when_perturbed() {
    // Constant edge flows c_i: every Monte Carlo sum is exactly mu(A^i) c_i, so
    // In(s_t) = Out(s_t) = prod_i mu(A^i) c_i at t < T (R = 0 there), and the terminal
    // condition holds iff R(s_T) = prod_i mu(A^i) c_i (the reward is matched unscaled).
    let mut rng = ChaCha8Rng::seed_from_u64(41);
    let specs = [spec(-1.0, 1.0), spec(0.0, 3.0)];
    let (b0, b1) = (0.3f32, -0.8f32);
    let flows = [constant_flow(b0, &mut rng), constant_flow(b1, &mut rng)];
    let c: f64 = 2.0 * (log_softplus(b0) as f64).exp() * 3.0 * (log_softplus(b1) as f64).exp();
    let eps: Vec<EpisodeData> = (0..3).map(|_| episode(&mut rng, &specs, 3, vec![0.0, 0.0, c as f32])).collect();
    for include_observed in [true, false] {
        let cfg = LossConfig { k_hat: 7, include_observed, ..LossConfig::default() };
        let (s, g) = loss_of(&specs, &flows, &eps, &cfg, 1);
        assert!(s.loss < 1e-10, "{s:?}");
        assert!(g.iter().flatten().all(|g| g.abs() < 1e-5));
        assert!((s.mean_log_inflow - s.mean_log_outflow).abs() < 1e-6);
        // Perturbed reward: only the terminal part grows.
        let mut bad = eps.clone();
        bad[1].rewards[2] *= 3.0;
        let (s, _) = loss_of(&specs, &flows, &bad, &cfg, 1);
        assert!(s.terminal > 1e-3 && s.non_terminal < 1e-10, "{s:?}");
        // A reward at a non-terminal state breaks the non-terminal balance.
        let mut bad = eps.clone();
        bad[0].rewards[0] = 1.0;
        let (s, _) = loss_of(&specs, &flows, &bad, &cfg, 1);
        assert!(s.non_terminal > 1e-3, "{s:?}");
    }
    // Perturbed network: the first layer now matters.
    let mut f2 = flows.clone();
    let n = f2[0].mlp.params().len();
    f2[0].mlp.params_mut()[n - 5] = 1.0;
    let (s, _) = loss_of(&specs, &f2, &eps, &LossConfig { k_hat: 7, ..LossConfig::default() }, 1);
    assert!(s.loss > 1e-4, "{s:?}");
}

#[test]
fn gradient_matches_finite_differences() {
    let mut rng = ChaCha8Rng::seed_from_u64(42);
    let specs = [spec(-1.0, 1.0), spec(-0.5, 1.5)];
    let mut flows = vec![FlowNet::new(2, 1, &[6, 5], &mut rng), FlowNet::new(2, 1, &[6, 5], &mut rng)];
    // Scale the output layer so flows span a few orders of magnitude around eps.
    for f in &mut flows {
        let n = f.mlp.params().len();
        f.mlp.params_mut()[n - 6..].iter_mut().for_each(|w| *w *= 4.0);
    }
    let eps = vec![episode(&mut rng, &specs, 3, vec![0.0, 0.4, 2.5]), episode(&mut rng, &specs, 2, vec![0.0, 0.0])];
    for inflow in [Inflow::InverseParents, Inflow::ObservedEdge] {
        let cfg = LossConfig { k_hat: 5, eps: 0.5, inflow, ..LossConfig::default() };
        check_gradient(&specs, &mut flows, &eps, &cfg);
    }
}

fn check_gradient(specs: &[AgentSpec], flows: &mut [FlowNet], eps: &[EpisodeData], cfg: &LossConfig) {
    let (s, g) = loss_of(specs, flows, eps, cfg, 7);
    assert!(s.loss > 0.0 && s.states == 5);
    assert!(((s.terminal + s.non_terminal) - s.loss).abs() < 1e-6);
    let h = 1e-3f32;
    let mut checked = 0;
    for i in 0..2 {
        for k in 0..g[i].len() {
            let p0 = flows[i].mlp.params()[k];
            flows[i].mlp.params_mut()[k] = p0 + h;
            let lp = loss_of(specs, flows, eps, cfg, 7).0.loss as f64;
            flows[i].mlp.params_mut()[k] = p0 - h;
            let lm = loss_of(specs, flows, eps, cfg, 7).0.loss as f64;
            flows[i].mlp.params_mut()[k] = p0;
            let fd = (lp - lm) / (2.0 * h as f64);
            let an = g[i][k] as f64;
            assert!((fd - an).abs() < 2e-3 + 2e-2 * fd.abs().max(an.abs()), "{:?} agent {i} param {k}: fd {fd} vs {an}", cfg.inflow);
            checked += 1;
        }
    }
    assert!(checked > 50);
}

#[test]
fn k_hat_rules_and_bad_inputs() {
    let cfg = LossConfig { k_hat_rule: KHatRule::LogNK { k: 1000 }, ..LossConfig::default() };
    assert_eq!(cfg.k_hat(2), 10); // log2 1000 = 9.97
    assert_eq!(cfg.k_hat(10), 3);
    assert_eq!(cfg.k_hat(1), 1000);
    assert_eq!(LossConfig::default().k_hat(3), 99);
    let mut rng = ChaCha8Rng::seed_from_u64(43);
    let specs = [spec(-1.0, 1.0)];
    let flows = [FlowNet::new(2, 1, &[4], &mut rng)];
    let mut grads = vec![vec![0.0; flows[0].mlp.params().len()]];
    let mut ep = episode(&mut rng, &specs, 2, vec![0.0, 1.0]);
    ep.rewards[1] = -1.0;
    let r = flow_matching_loss(&specs, &flows, &mut Translation, &[ep.clone()], &LossConfig::default(), &mut rng, &mut LossWorkspace::default(), &mut grads);
    assert!(matches!(r, Err(Error::Episode { episode: 0, .. })), "{r:?}");
    ep.rewards[1] = 1.0;
    ep.obs[0].pop();
    let r = flow_matching_loss(&specs, &flows, &mut Translation, &[ep], &LossConfig::default(), &mut rng, &mut LossWorkspace::default(), &mut grads);
    assert!(r.unwrap_err().to_string().contains("need 3 observations"));
    let bad = LossConfig { eps: 0.0, ..LossConfig::default() };
    assert!(bad.validate(1).is_err());
}

/// r(x) of one agent: two sharp bumps at +-1.2 over a small floor; R = r(x_1) r(x_2).
fn bump(x: f32) -> f32 {
    let g = |m: f32| (-(x - m) * (x - m) / (2.0 * 0.3 * 0.3)).exp();
    0.1 + 20.0 * (g(1.2) + g(-1.2))
}

const BINS: usize = 8;

/// Bin masses over 8 bins of width 0.5 on [-2, 2] of a density (midpoint rule).
fn bin_masses(density: impl Fn(f32) -> f64) -> Vec<f64> {
    let mut m: Vec<f64> = (0..BINS).map(|b| (0..200).map(|j| density(-2.0 + 0.5 * b as f32 + 0.5 * (j as f32 + 0.5) / 200.0)).sum::<f64>()).collect();
    let z: f64 = m.iter().sum();
    m.iter_mut().for_each(|x| *x /= z);
    m
}

fn tv(p: &[f64], q: &[f64]) -> f64 {
    0.5 * p.iter().zip(q).map(|(a, b)| (a - b).abs()).sum::<f64>()
}

/// Density of x_2 = a_1 + a_2 for uniform a_t in [-1, 1]: the triangle (2 - |x|) / 4.
fn triangle(x: f32) -> f64 {
    f64::from((2.0 - x.abs()).max(0.0)) / 4.0
}

/// Terminal marginals (8 bins per agent) of flow sampling after training on the two-agent
/// line task (x_{t+1} = x_t + a_t, a in [-1, 1], T = 2, obs = [x, t], R = bump(x_1) bump(x_2)).
fn trained_terminal_marginals(cfg: LossConfig, steps: usize) -> [[f64; BINS]; 2] {
    use crate::adam::{Adam, AdamConfig};
    use crate::policy::Policy;
    use crate::sample::Mode;
    let mut rng = ChaCha8Rng::seed_from_u64(61);
    let specs = [spec(-1.0, 1.0), spec(-1.0, 1.0)];
    let mut flows: Vec<FlowNet> = (0..2).map(|_| FlowNet::new(2, 1, &[64, 64], &mut rng)).collect();
    let mut adams: Vec<Adam> = flows.iter().map(|f| Adam::new(AdamConfig::with_lr(1e-3), f.mlp.params().len())).collect();
    let policies = |flows: &[FlowNet]| -> Vec<Policy> {
        flows
            .iter()
            .enumerate()
            .map(|(i, f)| {
                let spec = AgentSpec { obs_dim: 2, act_dim: 1, action_low: vec![-1.0], action_high: vec![1.0] };
                Policy::for_agent("line", i, &spec, f.clone(), 0).unwrap()
            })
            .collect()
    };
    let rollout = |pols: Option<&[Policy]>, k: usize, rng: &mut ChaCha8Rng| -> EpisodeData {
        let mut obs = vec![vec![vec![0.0f32, 0.0]]; 2];
        let mut actions = vec![Vec::new(); 2];
        for t in 0..2 {
            for i in 0..2 {
                let o = obs[i][t].clone();
                let a = match pols {
                    Some(p) => p[i].act(&o, k, Mode::Sample, rng).unwrap(),
                    None => vec![rng.gen_range(-1.0f32..1.0)],
                };
                obs[i].push(vec![o[0] + a[0], (t + 1) as f32]);
                actions[i].push(a);
            }
        }
        let r = bump(obs[0][2][0]) * bump(obs[1][2][0]);
        EpisodeData { obs, actions, rewards: vec![0.0, r] }
    };
    let mut ws = LossWorkspace::default();
    let mut grads: Vec<Vec<f32>> = flows.iter().map(|f| vec![0.0; f.mlp.params().len()]).collect();
    for step in 0..steps {
        let pols = if step % 20 == 0 || step < 100 { None } else { Some(policies(&flows)) };
        let batch: Vec<EpisodeData> = (0..32).map(|j| rollout(if j % 2 == 0 { None } else { pols.as_deref() }, 32, &mut rng)).collect();
        grads.iter_mut().for_each(|g| g.iter_mut().for_each(|x| *x = 0.0));
        match cfg.objective {
            Objective::FlowMatching => flow_matching_loss(&specs, &flows, &mut Translation, &batch, &cfg, &mut rng, &mut ws, &mut grads),
            Objective::TrajectoryBalance => trajectory_balance_loss(&specs, &flows, &batch, &cfg, &mut rng, &mut ws, &mut grads),
        }
        .unwrap();
        for ((f, a), g) in flows.iter_mut().zip(&mut adams).zip(&mut grads) {
            a.step(f.mlp.params_mut(), g);
        }
    }
    let pols = policies(&flows);
    let n = 4000;
    let mut hist = [[0.0f64; BINS]; 2];
    for _ in 0..n {
        let ep = rollout(Some(&pols), 512, &mut rng);
        for i in 0..2 {
            let b = (((ep.obs[i][2][0] + 2.0) / 0.5).floor() as usize).min(BINS - 1);
            hist[i][b] += 1.0 / n as f64;
        }
    }
    hist
}

/// The flow-matching config of the line-task proportionality tests.
fn line_cfg(inflow: Inflow) -> LossConfig {
    LossConfig { k_hat: 16, inflow, ..LossConfig::default() }
}

/// The learned terminal marginals against the target of the measure the loss uses, with
/// negative controls: samplers proportional to R^0.5 and R^2 over the same base measure,
/// and R over the other base measure, must all fall outside the band the learner meets.
/// Decentralised policies make the agents independent and R = r(x_1) r(x_2) factorises,
/// so each agent's marginal of R^beta w.r.t. a base density b is proportional to r^beta b.
fn check_proportional(name: &str, cfg: LossConfig, steps: usize, base: fn(f32) -> f64, other_base: fn(f32) -> f64) -> (f64, f64) {
    let target = bin_masses(|x| f64::from(bump(x)) * base(x));
    let controls = [
        ("R^0.5", bin_masses(|x| f64::from(bump(x)).sqrt() * base(x))),
        ("R^2", bin_masses(|x| f64::from(bump(x)).powi(2) * base(x))),
        ("R over the other base measure", bin_masses(|x| f64::from(bump(x)) * other_base(x))),
        ("uniform policy", bin_masses(triangle)),
    ];
    // Half the nearest control's distance: a sampler that passes is closer to the target
    // than to halfway to any of the controls.
    let band = 0.5 * controls.iter().map(|(_, c)| tv(c, &target)).fold(f64::INFINITY, f64::min);
    for (what, c) in &controls {
        assert!(tv(c, &target) > band, "{name}: control {what} is within the band");
    }
    let hist = trained_terminal_marginals(cfg, steps);
    let tv_learned = 0.5 * (tv(&hist[0], &target) + tv(&hist[1], &target));
    let report: Vec<String> = controls.iter().map(|(w, c)| format!("{w} {:.3}", tv(c, &target))).collect();
    eprintln!("{name}: TV learned {tv_learned:.3}, band {band:.3}; controls {report:?}; hist {hist:?}, target {target:?}");
    (tv_learned, band)
}

/// The paper's inflow (integral over inverse parents, here exact translation parents):
/// with translation dynamics the state-flow density obeys p_{t+1}(x') = int p_t(x' - a)
/// pi(a | x' - a) da = In(x') / Z, so the terminal density w.r.t. Lebesgue measure on the
/// reachable [-2, 2] is proportional to r. The other base measure is the uniform policy's
/// terminal density (uniform action sequences weighted by R).
///
/// It does not get there: measured TV 0.143, 0.167, 0.168, 0.184 after
/// 400, 1500, 4000, 6000 steps (the observed-edge inflow: 0.138, 0.122, 0.056, 0.044), as far
/// from the target as the controls (0.12-0.16). The inflow integrates F over parents that
/// never occur (x_1 - a at t = 0 for every a but x_1; parents outside the reachable set at
/// t = 1), where nothing trains F. This test pins that known limitation: when it starts
/// failing, the paper's inflow has been made to work; turn it into the positive check.
#[test]
fn inverse_parent_flow_matching_misses_its_target_with_a_fixed_start() {
    // 400 steps suffice: it is as far from the target then as after 6000.
    let (tv_learned, band) = check_proportional("inverse parents", line_cfg(Inflow::InverseParents), 400, |_| 1.0, triangle);
    assert!(tv_learned > band, "inverse parents: TV learned {tv_learned:.3} is now within {band:.3}: make this the positive test");
}

/// The observed-edge inflow: action sequences with density proportional to R, i.e. the
/// terminal marginal proportional to r times the uniform policy's triangle.
#[test]
fn observed_edge_flow_matching_samples_r_over_uniform_action_sequences() {
    // Measured: TV 0.044 against a band of 0.061 (controls 0.12-0.41).
    let (tv_learned, band) = check_proportional("observed edge", line_cfg(Inflow::ObservedEdge), 6000, triangle, |_| 1.0);
    assert!(tv_learned < band, "observed edge: TV learned {tv_learned:.3} not below {band:.3}");
}

/// The loss written out with plain loops in f64 (one network call per row, exact
/// translation parents), drawing the uniform samples in the documented order: per
/// episode, per agent, the inflow actions (T * K_hat) then the outflow actions
/// ((T - 1) * K_hat). A wrong parent row, index or scale in the real loss shows here.
fn naive_loss(specs: &[AgentSpec], flows: &[FlowNet], episodes: &[EpisodeData], cfg: &LossConfig, seed: u64) -> f64 {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let n = specs.len();
    let k = cfg.k_hat(n);
    let edge = cfg.inflow == Inflow::ObservedEdge;
    let k_in = if edge { 0 } else { k };
    let flow = |i: usize, o: &[f32], a: f32| -> f64 { f64::from(flows[i].log_flow(o, &[a]).unwrap()[0]).exp() };
    let (mut total, mut states) = (0.0f64, 0usize);
    for ep in episodes {
        let t_len = ep.len();
        // draws[i] = (inflow actions, outflow actions)
        let mut draws = Vec::new();
        for s in specs {
            let (lo, hi) = (s.action_low[0], s.action_high[0]);
            let u_in: Vec<f32> = (0..t_len * k_in).map(|_| lo + (hi - lo) * rng.gen::<f32>()).collect();
            let u_out: Vec<f32> = (0..(t_len - 1) * k).map(|_| lo + (hi - lo) * rng.gen::<f32>()).collect();
            draws.push((u_in, u_out));
        }
        for t in 1..=t_len {
            let (mut inflow, mut outflow) = (1.0f64, 1.0f64);
            for i in 0..n {
                let vol = f64::from(specs[i].action_high[0] - specs[i].action_low[0]);
                let o = &ep.obs[i][t];
                let observed_in = flow(i, &ep.obs[i][t - 1], ep.actions[i][t - 1][0]);
                if edge {
                    inflow *= observed_in;
                } else {
                    let mut sum = 0.0;
                    for kk in 0..k {
                        let a = draws[i].0[(t - 1) * k + kk];
                        let parent = [o[0] - a, o[1] - 1.0];
                        sum += flow(i, &parent, a);
                    }
                    let mut m = k as f64;
                    if cfg.include_observed {
                        sum += observed_in;
                        m += 1.0;
                    }
                    inflow *= vol * sum / m;
                }
                if t < t_len {
                    let mut sum = 0.0;
                    for kk in 0..k {
                        sum += flow(i, o, draws[i].1[(t - 1) * k + kk]);
                    }
                    let mut m = k as f64;
                    if cfg.include_observed {
                        sum += flow(i, o, ep.actions[i][t][0]);
                        m += 1.0;
                    }
                    outflow *= vol * sum / m;
                }
            }
            let r = f64::from(ep.rewards[t - 1]);
            let out = if t < t_len { r + outflow } else { r };
            let eps = f64::from(cfg.eps);
            total += ((eps + inflow).ln() - (eps + out).ln()).powi(2);
            states += 1;
        }
    }
    total / states as f64
}

#[test]
fn loss_matches_a_naive_f64_implementation() {
    let mut rng = ChaCha8Rng::seed_from_u64(47);
    let specs = [spec(-1.0, 1.0), spec(-0.5, 2.5)];
    let mut flows = vec![FlowNet::new(2, 1, &[8, 6], &mut rng), FlowNet::new(2, 1, &[8, 6], &mut rng)];
    for f in &mut flows {
        let n = f.mlp.params().len();
        f.mlp.params_mut()[n - 7..].iter_mut().for_each(|w| *w *= 3.0);
    }
    // Episodes of lengths 1 to 4 with rewards at non-terminal states too.
    let eps: Vec<EpisodeData> = (0..11)
        .map(|e| {
            let t_len = 1 + e % 4;
            let rewards = (0..t_len).map(|t| if t + 1 == t_len { 0.5 + e as f32 * 0.3 } else { 0.1 * (t % 2) as f32 }).collect();
            episode(&mut rng, &specs, t_len, rewards)
        })
        .collect();
    let mut checked = 0;
    for inflow in [Inflow::InverseParents, Inflow::ObservedEdge] {
        for include_observed in [true, false] {
            for eps_value in [0.01f32, 0.7] {
                let cfg = LossConfig { k_hat: 6, include_observed, eps: eps_value, inflow, threads: 2, ..LossConfig::default() };
                let (s, _) = loss_of(&specs, &flows, &eps, &cfg, 9);
                let naive = naive_loss(&specs, &flows, &eps, &cfg, 9);
                assert!(s.loss > 1e-3, "{s:?}");
                assert!(
                    (f64::from(s.loss) - naive).abs() < 1e-4 * naive.max(1e-3),
                    "{inflow:?}, observed {include_observed}, eps {eps_value}: loss {} vs naive {naive}",
                    s.loss
                );
                checked += 1;
            }
        }
    }
    assert_eq!(checked, 8);
}

#[test]
fn result_does_not_depend_on_thread_count() {
    // More episodes than one chunk, with inverse networks as parents (row blocks) and
    // with the exact translation parents.
    let mut rng = ChaCha8Rng::seed_from_u64(77);
    let specs = [spec(-1.0, 1.0), spec(-0.5, 1.5)];
    let flows = vec![FlowNet::new(2, 1, &[12, 10], &mut rng), FlowNet::new(2, 1, &[12, 10], &mut rng)];
    let mut inverses: Vec<InverseNet> = (0..2).map(|_| InverseNet::new(2, 1, &[8], crate::adam::AdamConfig::with_lr(1e-3), &mut rng)).collect();
    let eps: Vec<EpisodeData> =
        (0..3 * CHUNK_EPISODES + 1).map(|e| episode(&mut rng, &specs, 2 + e % 3, vec![0.0, 0.5, 1.5, 0.7][..2 + e % 3].to_vec())).collect();
    let mut results = Vec::new();
    for threads in [1, 2, 3] {
        let cfg = LossConfig { k_hat: 300, threads, ..LossConfig::default() };
        let mut grads: Vec<Vec<f32>> = flows.iter().map(|f| vec![0.0; f.mlp.params().len()]).collect();
        let mut g2 = grads.clone();
        let s = flow_matching_loss(&specs, &flows, &mut Translation, &eps, &cfg, &mut ChaCha8Rng::seed_from_u64(3), &mut LossWorkspace::default(), &mut grads)
            .unwrap();
        let s2 =
            flow_matching_loss(&specs, &flows, inverses.as_mut_slice(), &eps, &cfg, &mut ChaCha8Rng::seed_from_u64(3), &mut LossWorkspace::default(), &mut g2)
                .unwrap();
        results.push((s, grads, s2, g2));
    }
    assert!(results[0].0.loss > 0.0 && results[0].2.loss > 0.0);
    for r in &results[1..] {
        assert_eq!(r, &results[0]);
    }
}

/// Agents of the Lemma 4 tests: action boxes of different shapes and volumes.
fn lemma4_boxes() -> Vec<(Vec<f32>, Vec<f32>)> {
    vec![(vec![-1.0, 0.0], vec![2.0, 0.5]), (vec![0.0], vec![1.0]), (vec![-0.5], vec![0.5])]
}

/// int over [low, high] of exp(w . a) da, in closed form.
fn exp_integral(w: &[f64], low: &[f32], high: &[f32]) -> f64 {
    w.iter().zip(low.iter().zip(high)).map(|(&w, (&l, &h))| ((w * h as f64).exp() - (w * l as f64).exp()) / w).product()
}

/// Mean, and root mean square error against `truth`, of `reps` draws of an estimator
/// made with `k` samples per agent.
fn estimator_stats(reps: usize, k: usize, truth: f64, rng: &mut ChaCha8Rng, mut estimate: impl FnMut(usize, &mut ChaCha8Rng) -> f64) -> (f64, f64, f64) {
    let xs: Vec<f64> = (0..reps).map(|_| estimate(k, rng)).collect();
    let mean = xs.iter().sum::<f64>() / reps as f64;
    let sd = (xs.iter().map(|x| (x - mean).powi(2)).sum::<f64>() / (reps - 1) as f64).sqrt();
    let rms = (xs.iter().map(|x| (x - truth).powi(2)).sum::<f64>() / reps as f64).sqrt();
    (mean, sd, rms)
}

/// Lemma 4 and Theorem 1 for one estimator: at K = 16 and K = 256 samples per agent the
/// mean of 4000 estimates is within 4 standard errors of the truth (unbiased), and the
/// RMS error at 256 is 1/4 of that at 16 (1 / sqrt(K)) within a band of -20 %/+25 %
/// (the RMS of 4000 draws is itself uncertain by a few per cent).
fn check_unbiased_and_sqrt_k(name: &str, truth: f64, mut estimate: impl FnMut(usize, &mut ChaCha8Rng) -> f64) -> Vec<f64> {
    let mut rng = ChaCha8Rng::seed_from_u64(44);
    let reps = 4000;
    let mut rms = Vec::new();
    for k in [16usize, 256] {
        let (mean, sd, r) = estimator_stats(reps, k, truth, &mut rng, &mut estimate);
        let se = sd / (reps as f64).sqrt();
        assert!((mean - truth).abs() < 4.0 * se, "{name}, K = {k}: mean {mean} vs true {truth} (standard error {se}): biased");
        rms.push(r);
    }
    let ratio = rms[0] / rms[1];
    assert!((3.2..=5.0).contains(&ratio), "{name}: RMS error {} at K = 16, {} at K = 256: ratio {ratio}, 1/sqrt(K) gives 4", rms[0], rms[1]);
    rms
}

/// Uniform actions of one agent: `k x dim`.
fn uniform_rows(low: &[f32], high: &[f32], k: usize, rng: &mut ChaCha8Rng) -> Vec<f32> {
    let mut a = vec![0.0; k * low.len()];
    crate::sample::fill_uniform(low, high, &mut a, rng);
    a
}

#[test]
fn lemma4_outflow_and_inflow_estimators_are_unbiased_with_error_like_one_over_sqrt_k() {
    // Analytic flows F_i(o, a) = exp(c_i . o + w_i . a) and translation dynamics
    // o' = o + a (obs dim = action dim), whose exact parent is G*(o', a) = o' - a.
    let boxes = lemma4_boxes();
    let c: Vec<Vec<f64>> = vec![vec![0.3, -0.2], vec![0.5], vec![-0.4]];
    let w: Vec<Vec<f64>> = vec![vec![0.8, -1.5], vec![2.0], vec![-1.0]];
    let o: Vec<Vec<f32>> = vec![vec![0.4, -1.0], vec![1.5], vec![0.2]];
    let log_f = |i: usize, obs: &[f32], a: &[f32]| -> f32 {
        let co: f64 = c[i].iter().zip(obs).map(|(c, &o)| c * o as f64).sum();
        let wa: f64 = w[i].iter().zip(a).map(|(w, &a)| w * a as f64).sum();
        (co + wa) as f32
    };
    let dot = |c: &[f64], o: &[f32]| -> f64 { c.iter().zip(o).map(|(c, &o)| c * o as f64).sum() };
    // Outflow of s = (o^1, o^2, o^3): prod_i exp(c_i . o^i) int exp(w_i . a) da.
    let true_out: f64 = (0..3).map(|i| dot(&c[i], &o[i]).exp() * exp_integral(&w[i], &boxes[i].0, &boxes[i].1)).product();
    // Inflow of s' = o: prod_i exp(c_i . o^i) int exp((w_i - c_i) . a) da.
    let true_in: f64 = (0..3)
        .map(|i| {
            let wc: Vec<f64> = w[i].iter().zip(&c[i]).map(|(w, c)| w - c).collect();
            dot(&c[i], &o[i]).exp() * exp_integral(&wc, &boxes[i].0, &boxes[i].1)
        })
        .product();
    // The estimators as the loss forms them: sum over agents of `log_integral`.
    let outflow = |k: usize, rng: &mut ChaCha8Rng| -> f64 {
        (0..3)
            .map(|i| {
                let (lo, hi) = &boxes[i];
                let a = uniform_rows(lo, hi, k, rng);
                let lf: Vec<f32> = a.chunks_exact(lo.len()).map(|a| log_f(i, &o[i], a)).collect();
                log_integral(&lf, crate::sample::log_volume(lo, hi))
            })
            .sum::<f64>()
            .exp()
    };
    let inflow = |k: usize, rng: &mut ChaCha8Rng| -> f64 {
        (0..3)
            .map(|i| {
                let (lo, hi) = &boxes[i];
                let a = uniform_rows(lo, hi, k, rng);
                let lf: Vec<f32> = a
                    .chunks_exact(lo.len())
                    .map(|a| {
                        let parent: Vec<f32> = o[i].iter().zip(a).map(|(o, a)| o - a).collect();
                        log_f(i, &parent, a)
                    })
                    .collect();
                log_integral(&lf, crate::sample::log_volume(lo, hi))
            })
            .sum::<f64>()
            .exp()
    };
    let out_rms = check_unbiased_and_sqrt_k("outflow", true_out, outflow);
    check_unbiased_and_sqrt_k("inflow", true_in, inflow);

    // The test can fail: dividing by M + 1 instead of M (the reference code's scale
    // with the observed edge left out) biases the estimate by (M / (M + 1))^3 at K = 16.
    let mut rng = ChaCha8Rng::seed_from_u64(45);
    let biased = |k: usize, rng: &mut ChaCha8Rng| outflow(k, rng) * (k as f64 / (k + 1) as f64).powi(3);
    let (mean, sd, _) = estimator_stats(4000, 16, true_out, &mut rng, biased);
    assert!((mean - true_out).abs() > 4.0 * sd / 4000f64.sqrt(), "the 4-standard-error band does not see a 17 % bias");
    // ... and too few samples show as a wrong error rate: 16 vs 64 gives 2, not 4.
    let (_, _, rms64) = estimator_stats(4000, 64, true_out, &mut rng, outflow);
    assert!(!(3.2..=5.0).contains(&(out_rms[0] / rms64)), "the 1/sqrt(K) band accepts a ratio of K 4x apart");
}

#[test]
fn lemma4_estimator_on_flow_networks_matches_quadrature() {
    // Two agents with random flow networks, 1-D boxes; the joint outflow integral is the
    // product of the agents' integrals (flow decomposition), each computed by the midpoint
    // rule on 20000 points.
    let mut rng = ChaCha8Rng::seed_from_u64(46);
    let boxes = [(-1.0f32, 1.0f32), (0.0, 3.0)];
    let nets: Vec<FlowNet> = (0..2).map(|_| FlowNet::new(2, 1, &[16, 16], &mut rng)).collect();
    let o = [[0.3f32, 0.5], [-0.7, 0.1]];
    let n_q = 20_000;
    let truth: f64 = (0..2)
        .map(|i| {
            let (lo, hi) = boxes[i];
            let h = (hi - lo) as f64 / n_q as f64;
            let a: Vec<f32> = (0..n_q).map(|q| (lo as f64 + (q as f64 + 0.5) * h) as f32).collect();
            let obs: Vec<f32> = (0..n_q).flat_map(|_| o[i]).collect();
            nets[i].log_flow(&obs, &a).unwrap().iter().map(|&l| (l as f64).exp() * h).sum::<f64>()
        })
        .product();
    let estimate = |k: usize, rng: &mut ChaCha8Rng| -> f64 {
        (0..2)
            .map(|i| {
                let (lo, hi) = boxes[i];
                let a = uniform_rows(&[lo], &[hi], k, rng);
                let obs: Vec<f32> = (0..k).flat_map(|_| o[i]).collect();
                log_integral(&nets[i].log_flow(&obs, &a).unwrap(), crate::sample::log_volume(&[lo], &[hi]))
            })
            .sum::<f64>()
            .exp()
    };
    check_unbiased_and_sqrt_k("flow networks", truth, estimate);
}

/// Trajectory balance written out with plain loops in f64, drawing the uniform samples in
/// the documented order (per episode, per agent, T * K_hat): log Z fitted to the batch, the
/// loss the variance of log P_F - log(eps + R).
fn naive_balance(specs: &[AgentSpec], flows: &[FlowNet], episodes: &[EpisodeData], cfg: &LossConfig, seed: u64) -> f64 {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let k = cfg.k_hat(specs.len());
    let flow = |i: usize, o: &[f32], a: f32| -> f64 { f64::from(flows[i].log_flow(o, &[a]).unwrap()[0]).exp() };
    let mut a = Vec::new();
    for ep in episodes {
        let mut log_pf = 0.0;
        for (i, s) in specs.iter().enumerate() {
            let (lo, hi) = (s.action_low[0], s.action_high[0]);
            let u: Vec<f32> = (0..ep.len() * k).map(|_| lo + (hi - lo) * rng.gen::<f32>()).collect();
            for t in 0..ep.len() {
                let o = &ep.obs[i][t];
                let taken = flow(i, o, ep.actions[i][t][0]);
                let mut sum: f64 = (0..k).map(|kk| flow(i, o, u[t * k + kk])).sum();
                let mut m = k as f64;
                if cfg.include_observed {
                    sum += taken;
                    m += 1.0;
                }
                let integral = f64::from(hi - lo) * sum / m;
                log_pf += (taken / integral).ln();
            }
        }
        a.push(log_pf - (f64::from(cfg.eps) + f64::from(*ep.rewards.last().unwrap())).ln());
    }
    let mean = a.iter().sum::<f64>() / a.len() as f64;
    a.iter().map(|x| (x - mean).powi(2)).sum::<f64>() / a.len() as f64
}

fn balance_of(specs: &[AgentSpec], flows: &[FlowNet], eps: &[EpisodeData], cfg: &LossConfig, seed: u64) -> (LossStats, Vec<Vec<f32>>) {
    let mut grads: Vec<Vec<f32>> = flows.iter().map(|f| vec![0.0; f.mlp.params().len()]).collect();
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let s = trajectory_balance_loss(specs, flows, eps, cfg, &mut rng, &mut LossWorkspace::default(), &mut grads).unwrap();
    (s, grads)
}

fn terminal_rewards(t_len: usize, r: f32) -> Vec<f32> {
    (0..t_len).map(|t| if t + 1 == t_len { r } else { 0.0 }).collect()
}

#[test]
fn trajectory_balance_matches_a_naive_f64_implementation_and_finite_differences() {
    let mut rng = ChaCha8Rng::seed_from_u64(53);
    let specs = [spec(-1.0, 1.0), spec(-0.5, 2.5)];
    let mut flows = vec![FlowNet::new(2, 1, &[8, 6], &mut rng), FlowNet::new(2, 1, &[8, 6], &mut rng)];
    for f in &mut flows {
        let n = f.mlp.params().len();
        f.mlp.params_mut()[n - 7..].iter_mut().for_each(|w| *w *= 3.0);
    }
    // More episodes than one chunk, lengths 1 to 4, one reward of 0 (eps carries it).
    let eps: Vec<EpisodeData> = (0..CHUNK_EPISODES + 3)
        .map(|e| {
            let t_len = 1 + e % 4;
            episode(&mut rng, &specs, t_len, terminal_rewards(t_len, if e == 4 { 0.0 } else { 0.2 + 0.4 * e as f32 }))
        })
        .collect();
    // Few rows for the finite differences, so that no ReLU kink lies within h of a row.
    let few: Vec<EpisodeData> = [3, 1, 2].iter().map(|&t| episode(&mut rng, &specs, t, terminal_rewards(t, 0.3 * t as f32))).collect();
    for include_observed in [true, false] {
        for eps_value in [0.01f32, 0.7] {
            let base = LossConfig { k_hat: 6, include_observed, eps: eps_value, objective: Objective::TrajectoryBalance, ..LossConfig::default() };
            let (s, g) = balance_of(&specs, &flows, &eps, &LossConfig { threads: 1, ..base.clone() }, 9);
            let naive = naive_balance(&specs, &flows, &eps, &base, 9);
            assert!(s.loss > 1e-2 && s.states == eps.len(), "{s:?}");
            assert!((f64::from(s.loss) - naive).abs() < 1e-4 * naive, "observed {include_observed}, eps {eps_value}: loss {} vs naive {naive}", s.loss);
            // The same result on 3 threads.
            assert_eq!(balance_of(&specs, &flows, &eps, &LossConfig { threads: 3, ..base.clone() }, 9), (s, g));
            // The gradient against central differences of the naive loss.
            let cfg = LossConfig { k_hat: 3, ..base };
            let (s, g) = balance_of(&specs, &flows, &few, &cfg, 4);
            assert!(s.loss > 1e-3, "{s:?}");
            let h = 1e-3f32;
            let l0 = naive_balance(&specs, &flows, &few, &cfg, 4);
            let mut fl = flows.clone();
            let (mut checked, mut kinked) = (0, 0);
            for i in 0..2 {
                for k in 0..g[i].len() {
                    let p0 = fl[i].mlp.params()[k];
                    fl[i].mlp.params_mut()[k] = p0 + h;
                    let lp = naive_balance(&specs, &fl, &few, &cfg, 4);
                    fl[i].mlp.params_mut()[k] = p0 - h;
                    let lm = naive_balance(&specs, &fl, &few, &cfg, 4);
                    fl[i].mlp.params_mut()[k] = p0;
                    let (fwd, bwd) = ((lp - l0) / f64::from(h), (l0 - lm) / f64::from(h));
                    // A ReLU kink within h of some row makes the one-sided slopes disagree:
                    // no finite difference is meaningful there.
                    if (fwd - bwd).abs() > 2e-3 + 1e-2 * fwd.abs().max(bwd.abs()) {
                        kinked += 1;
                        continue;
                    }
                    let fd = 0.5 * (fwd + bwd);
                    let an = f64::from(g[i][k]);
                    assert!(
                        (fd - an).abs() < 2e-3 + 2e-2 * fd.abs().max(an.abs()),
                        "observed {include_observed}, eps {eps_value}, agent {i} param {k}: finite difference {fd} ({fwd} / {bwd}) vs analytic {an}"
                    );
                    checked += 1;
                }
            }
            let total: usize = g.iter().map(Vec::len).sum();
            assert!(checked >= total * 9 / 10, "only {checked} of {total} parameters checked ({kinked} at kinks)");
        }
    }
}

#[test]
fn trajectory_balance_refuses_what_it_cannot_fit() {
    let mut rng = ChaCha8Rng::seed_from_u64(5);
    let specs = [spec(-1.0, 1.0)];
    let flows = vec![FlowNet::new(2, 1, &[4], &mut rng)];
    let cfg = LossConfig { k_hat: 3, objective: Objective::TrajectoryBalance, ..LossConfig::default() };
    let mut grads = vec![vec![0.0; flows[0].mlp.params().len()]];
    let mut run =
        |eps: &[EpisodeData], cfg: &LossConfig| trajectory_balance_loss(&specs, &flows, eps, cfg, &mut rng, &mut LossWorkspace::default(), &mut grads);
    let one = episode(&mut ChaCha8Rng::seed_from_u64(1), &specs, 3, vec![0.0, 0.0, 1.0]);
    let along = episode(&mut ChaCha8Rng::seed_from_u64(2), &specs, 3, vec![0.0, 0.5, 1.0]);
    let err = run(std::slice::from_ref(&one), &cfg).unwrap_err().to_string();
    assert!(err.contains("at least 2"), "{err}");
    let err = run(&[one.clone(), along], &cfg).unwrap_err().to_string();
    assert!(err.contains("episode 1") && err.contains("last step only"), "{err}");
    let fm = LossConfig { objective: Objective::FlowMatching, ..cfg };
    let err = run(&[one.clone(), one], &fm).unwrap_err().to_string();
    assert!(err.contains("objective"), "{err}");
}

/// Trajectory balance on the line task: the observed edge's target (R over uniform action
/// sequences), with the same networks, data and steps.
#[test]
fn trajectory_balance_samples_r_over_uniform_action_sequences() {
    let cfg = LossConfig { k_hat: 16, objective: Objective::TrajectoryBalance, ..LossConfig::default() };
    let (tv_learned, band) = check_proportional("trajectory balance", cfg, 6000, triangle, |_| 1.0);
    assert!(tv_learned < band, "trajectory balance: TV learned {tv_learned:.3} not below {band:.3}");
}
