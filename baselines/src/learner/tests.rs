//! Gradient checks of every method's losses against central finite differences (through the
//! critics, the mixer's hypernetworks, dQ/da and the actors' tanh), and determinism.

use super::*;
use crate::config::QmixConfig;
use crate::testing::{central_diff, close};
use rand::Rng;

/// Two agents with different widths (obs 3 and 2, actions 1 and 2), state 4, T = 3.
pub(super) fn task() -> TaskSpec {
    TaskSpec {
        task: "tiny".into(),
        agents: vec![
            AgentSpec { obs_dim: 3, act_dim: 1, action_low: vec![-1.0], action_high: vec![1.0] },
            AgentSpec { obs_dim: 2, act_dim: 2, action_low: vec![0.0, -2.0], action_high: vec![1.0, 2.0] },
        ],
        state_dim: 4,
        state_scale: vec![1.0, 2.0, 1.0, 0.5],
        obs_scale: vec![vec![1.0, 4.0, 1.0], vec![0.5, 1.0]],
    }
}

pub(super) fn tiny_config(method: Method) -> BaselineConfig {
    let mut c = BaselineConfig::reference(method);
    // Per-agent critics: the tiny task's agents differ in width (`shared_learner` shares).
    c.shared_critic = false;
    c.hidden = vec![5, 4];
    c.batch_episodes = 2;
    if let Some(q) = &mut c.qmix {
        *q = QmixConfig { embed_dim: 3, hypernet_layers: q.hypernet_layers, hypernet_embed: 4 };
    }
    c
}

pub(super) fn random_episode(rng: &mut ChaCha8Rng, t: &TaskSpec) -> (EpisodeData, Vec<Vec<f32>>) {
    let len = 3;
    let obs = t.agents.iter().map(|a| (0..=len).map(|_| (0..a.obs_dim).map(|_| rng.gen_range(-1.0..1.0)).collect()).collect()).collect();
    let actions =
        t.agents.iter().map(|a| (0..len).map(|_| a.action_low.iter().zip(&a.action_high).map(|(&l, &h)| rng.gen_range(l..h)).collect()).collect()).collect();
    let rewards = (0..len).map(|k| if k + 1 == len { rng.gen_range(0.0..2.0) } else { 0.0 }).collect();
    let states = (0..=len).map(|_| (0..t.state_dim).map(|_| rng.gen_range(-1.0..1.0)).collect()).collect();
    (EpisodeData { obs, actions, rewards }, states)
}

pub(super) fn learner(method: Method, seed: u64) -> BaselineLearner {
    let t = task();
    let mut l = BaselineLearner::new(t.clone(), tiny_config(method), seed).unwrap();
    let mut rng = ChaCha8Rng::seed_from_u64(seed + 100);
    for _ in 0..4 {
        let (ep, st) = random_episode(&mut rng, &t);
        l.add_episode(&ep, &st).unwrap();
    }
    l
}

/// The critic group's networks (critics, then the mixer's), mutable.
fn critic_mlps(l: &mut BaselineLearner) -> Vec<&mut Mlp> {
    let mut v: Vec<&mut Mlp> = l.critics.iter_mut().map(|c| &mut c.mlp).collect();
    if let Some(m) = &mut l.mixer {
        v.extend(m.mlps_mut());
    }
    v
}

fn set_param(mlp: &mut Mlp, k: usize, v: f64) {
    mlp.params_mut()[k] = v as f32;
}

/// The critic group's gradient of the TD loss against central differences, network by network.
fn check_critic_grads(mut l: BaselineLearner, label: &str) {
    let mut batch = Batch::default();
    l.replay.sample(6, &mut l.rng, &mut batch).unwrap();
    let y = l.td_targets(&batch);
    l.critic_grads(&batch, &y);
    let grads = l.critic_opt.grads.clone();
    let n_nets = grads.len();
    assert_eq!(n_nets, critic_mlps(&mut l).len());
    for net in 0..n_nets {
        let base: Vec<f64> = critic_mlps(&mut l)[net].params().iter().map(|&v| f64::from(v)).collect();
        let loss = |p: &[f64]| -> f64 {
            let mut c = l.clone();
            for (k, v) in p.iter().enumerate() {
                set_param(critic_mlps(&mut c)[net], k, *v);
            }
            f64::from(c.critic_grads(&batch, &y).critic_loss)
        };
        for k in 0..base.len() {
            close(grads[net][k], central_diff(&loss, &base, k, 1e-3), &format!("{label} critic net {net} param {k}"));
        }
    }
}

/// The actors' gradient of the policy loss (with a visible regulariser) against central differences.
fn check_actor_grads(mut l: BaselineLearner, label: &str) {
    l.config.actor_reg = 0.3;
    l.config.actor_reg_pre_tanh = 0.2;
    let mut batch = Batch::default();
    l.replay.sample(6, &mut l.rng, &mut batch).unwrap();
    l.actor_grads(&batch);
    let grads = l.actor_opt.as_ref().unwrap().grads.clone();
    for i in 0..l.actors.len() {
        let base: Vec<f64> = l.actors[i].mlp.params().iter().map(|&v| f64::from(v)).collect();
        let loss = |p: &[f64]| -> f64 {
            let mut c = l.clone();
            for (k, v) in p.iter().enumerate() {
                set_param(&mut c.actors[i].mlp, k, *v);
            }
            f64::from(c.actor_grads(&batch))
        };
        for k in 0..base.len() {
            close(grads[i][k], central_diff(&loss, &base, k, 1e-3), &format!("{label} actor {i} param {k}"));
        }
    }
}

#[test]
fn critic_and_mixer_gradients_match_finite_differences() {
    for method in Method::ALL {
        check_critic_grads(learner(method, 1), &format!("{method:?}"));
    }
}

#[test]
fn actor_gradients_match_finite_differences() {
    for method in [Method::Iddpg, Method::Maddpg, Method::Facmac] {
        check_actor_grads(learner(method, 2), &format!("{method:?}"));
    }
}

/// A learner with one critic shared by two agents of one width (obs 3, actions 2).
fn shared_learner(method: Method, seed: u64) -> BaselineLearner {
    let mut t = task();
    t.agents[0] = t.agents[1].clone();
    t.agents[0].obs_dim = 3;
    t.agents[1].obs_dim = 3;
    t.obs_scale = vec![vec![1.0, 4.0, 1.0], vec![0.5, 1.0, 2.0]];
    let mut c = tiny_config(method);
    c.shared_critic = true;
    let mut l = BaselineLearner::new(t.clone(), c, seed).unwrap();
    let mut rng = ChaCha8Rng::seed_from_u64(seed + 100);
    for _ in 0..4 {
        let (ep, st) = random_episode(&mut rng, &t);
        l.add_episode(&ep, &st).unwrap();
    }
    l
}

#[test]
fn a_shared_critic_is_one_network_whose_gradient_sums_every_agents() {
    for method in [Method::Iddpg, Method::Facmac] {
        let l = shared_learner(method, 3);
        assert_eq!((l.critics.len(), l.critics_target.len(), l.actors.len()), (1, 1, 2), "{method:?}");
        check_critic_grads(l.clone(), &format!("{method:?} shared"));
        check_actor_grads(l.clone(), &format!("{method:?} shared"));
        // Training runs, and the checkpoint holds the one critic.
        let mut l = l;
        l.train(2).unwrap();
        let back = BaselineLearner::from_bytes(&l.to_bytes()).unwrap();
        assert_eq!(back.critics[0].mlp.params(), l.critics[0].mlp.params(), "{method:?}");
    }
    // Agents of different widths cannot share; nor can the CEM methods, whose utilities are the policies.
    let mut c = tiny_config(Method::Iddpg);
    c.shared_critic = true;
    let e = BaselineLearner::new(task(), c, 0).unwrap_err().to_string();
    assert!(e.contains("shared_critic: needs agents of one width"), "{e}");
    let mut c = tiny_config(Method::Covdn);
    c.shared_critic = true;
    assert!(c.validate().unwrap_err().to_string().contains("shared_critic: applies to IDDPG and FACMAC"));
    // When off, absent from the written copy (as in copies made before the key existed).
    assert!(!tiny_config(Method::Facmac).to_toml().contains("shared_critic"));
    let mut c = tiny_config(Method::Facmac);
    c.shared_critic = true;
    assert!(c.to_toml().contains("shared_critic = true"));
}

#[test]
fn td_targets_follow_the_bellman_backup() {
    // With gamma = 0 the target is the reward; at done it is the reward for any gamma.
    for method in Method::ALL {
        let mut l = learner(method, 3);
        let mut batch = Batch::default();
        l.replay.sample(12, &mut l.rng, &mut batch).unwrap();
        let y = l.td_targets(&batch);
        let width = y.len() / batch.b;
        assert_eq!(width, if method == Method::Iddpg { 2 } else { 1 });
        for (k, v) in y.iter().enumerate() {
            if batch.done[k / width] == 1.0 {
                assert_eq!(*v, batch.reward[k / width], "{method:?}");
            }
        }
        l.config.gamma = 0.0;
        let y0 = l.td_targets(&batch);
        assert!(y0.iter().enumerate().all(|(k, v)| *v == batch.reward[k / width]));
    }
}

#[test]
fn training_is_deterministic_per_seed() {
    for method in Method::ALL {
        let mut a = learner(method, 4);
        let mut b = learner(method, 4);
        let mut c = learner(method, 5);
        // The thread count of the CEM passes does not change the updates.
        a.set_threads(3);
        b.set_threads(1);
        for l in [&mut a, &mut b, &mut c] {
            let s = l.train(3).unwrap();
            assert!(s.critic_loss.is_finite() && s.updates == 3);
        }
        let bits = |l: &BaselineLearner| -> Vec<u32> {
            let mut v: Vec<u32> = l.critics.iter().chain(&l.critics_target).flat_map(|c| c.mlp.params().iter().map(|x| x.to_bits())).collect();
            v.extend(l.actors.iter().flat_map(|a| a.mlp.params().iter().map(|x| x.to_bits())));
            v.extend(mixer_mlps(&l.mixer).into_iter().flat_map(|m| m.params().iter().map(|x| x.to_bits())));
            v
        };
        assert_eq!(bits(&a), bits(&b), "{method:?}");
        assert_ne!(bits(&a), bits(&c), "{method:?}");
        assert_eq!(a.version(), 3);
        // The policy kind follows the method.
        let p = a.policy(1).unwrap();
        assert_eq!(p.kind(), if method.has_actor() { crate::policy::KIND_ACTOR } else { crate::policy::KIND_UTILITY });
        assert_eq!(p.meta().method, method);
        assert!(a.policy(2).is_err());
    }
}

#[test]
fn soft_updates_move_targets_by_tau() {
    let mut l = learner(Method::Facmac, 6);
    l.config.tau = 0.25;
    let before: Vec<f32> = l.critics_target[0].mlp.params().to_vec();
    l.train(1).unwrap();
    let online = l.critics[0].mlp.params();
    for ((t, b), o) in l.critics_target[0].mlp.params().iter().zip(&before).zip(online) {
        assert!((t - (0.75 * b + 0.25 * o)).abs() < 1e-6);
    }
}

#[test]
fn empty_replay_and_bad_tasks_are_errors() {
    let mut l = BaselineLearner::new(task(), tiny_config(Method::Covdn), 0).unwrap();
    assert!(matches!(l.train(1), Err(Error::EmptyReplay)));
    let mut t = task();
    t.agents[0].action_low = vec![2.0];
    assert!(BaselineLearner::new(t, tiny_config(Method::Covdn), 0).is_err());
    let mut t = task();
    t.state_scale = vec![1.0, 0.0, 1.0, 1.0];
    assert!(BaselineLearner::new(t, tiny_config(Method::Maddpg), 0).unwrap_err().to_string().contains("state_scale"));
    let mut t = task();
    t.state_dim = 0;
    assert!(BaselineLearner::new(t, tiny_config(Method::Iddpg), 0).is_err());
}

#[test]
fn probe_corners_gradient_and_saturation() {
    let t = task();
    let elems: usize = t.agents.iter().map(|a| a.act_dim).sum();
    for method in Method::ALL {
        let mut l = learner(method, 3);
        let mut rng = ChaCha8Rng::seed_from_u64(7);
        let (ep, st) = random_episode(&mut rng, &t);
        let p = l.probe(&ep, &st).unwrap();
        assert_eq!(p.q_taken.len(), ep.len());
        // The corners are the taken Q of an episode whose actions are at the corner.
        let mut low = ep.clone();
        for (acts, a) in low.actions.iter_mut().zip(&t.agents) {
            acts.iter_mut().for_each(|x| *x = a.action_low.clone());
        }
        let pl = l.probe(&low, &st).unwrap();
        assert_eq!(pl.q_taken, p.q_low, "{method:?}");
        // dQ/da (mean over the action elements) against moving every action element at t.
        for step in 0..ep.len() {
            let q_at = |h: f64| -> f64 {
                let mut e = ep.clone();
                e.actions.iter_mut().for_each(|acts| acts[step].iter_mut().for_each(|x| *x += h as f32));
                f64::from(l.probe(&e, &st).unwrap().q_taken[step])
            };
            let fd = (q_at(1e-3) - q_at(-1e-3)) / 2e-3 / elems as f64;
            close(p.dq_da[step], fd, &format!("{method:?} dQ/da at t={step}"));
        }
        assert!((0.0..=1.0).contains(&p.saturated));
        if method.has_actor() {
            // A huge output bias saturates every actor output.
            for a in &mut l.actors {
                let np = a.mlp.params().len();
                let ad = a.act_dim();
                a.mlp.params_mut()[np - ad..].iter_mut().for_each(|b| *b = 50.0);
            }
            let ps = l.probe(&ep, &st).unwrap();
            assert_eq!(ps.saturated, 1.0, "{method:?}");
            assert!(ps.mean_abs_z > 40.0, "{method:?}: {}", ps.mean_abs_z);
        } else {
            assert_eq!(p.saturated, 0.0);
        }
    }
}
