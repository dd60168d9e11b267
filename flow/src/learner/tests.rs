use super::*;
use rand::Rng;

fn line_config(seed: u64) -> LearnerConfig {
    let agent = AgentSpec { obs_dim: 2, act_dim: 1, action_low: vec![-1.0], action_high: vec![1.0] };
    let mut c = LearnerConfig::new("line", vec![agent.clone(), agent], seed);
    c.hidden = vec![16, 16];
    c.inverse_hidden = vec![16];
    c.loss.k_hat = 8;
    c
}

fn random_episode(rng: &mut ChaCha8Rng) -> EpisodeData {
    let mut obs = Vec::new();
    let mut actions = Vec::new();
    let mut xs = Vec::new();
    for _ in 0..2 {
        let mut x = 0.0f32;
        let mut o = vec![vec![0.0, 0.0]];
        let mut a = Vec::new();
        for t in 0..2 {
            let u: f32 = rng.gen_range(-1.0..1.0);
            x += u;
            a.push(vec![u]);
            o.push(vec![x, (t + 1) as f32]);
        }
        xs.push(x);
        obs.push(o);
        actions.push(a);
    }
    EpisodeData { obs, actions, rewards: vec![0.0, 1.0 + xs[0].abs() * xs[1].abs()] }
}

#[test]
fn checkpoint_resumes_exactly() {
    let mut rng = ChaCha8Rng::seed_from_u64(51);
    let batch: Vec<EpisodeData> = (0..4).map(|_| random_episode(&mut rng)).collect();
    let mut a = Learner::new(line_config(5)).unwrap();
    a.train_inverse(&batch).unwrap();
    a.train_flows(&batch).unwrap();
    let mut b = Learner::from_bytes(&a.to_bytes()).unwrap();
    for _ in 0..3 {
        let (ia, ib) = (a.train_inverse(&batch).unwrap(), b.train_inverse(&batch).unwrap());
        assert_eq!(ia.to_bits(), ib.to_bits());
        let (sa, sb) = (a.train_flows(&batch).unwrap(), b.train_flows(&batch).unwrap());
        assert_eq!(sa, sb);
    }
    assert_eq!(a.policy(1).unwrap(), b.policy(1).unwrap());
    assert_eq!(a.version(), 4);
    assert!(matches!(Learner::from_bytes(&a.policy(0).unwrap().to_bytes()), Err(Error::WrongFormat { .. })));
    assert!(Learner::from_bytes(&a.to_bytes()[..100]).is_err());
}

#[test]
fn policy_carries_meta_and_checks_agent() {
    let l = Learner::new(line_config(6)).unwrap();
    let p = l.policy(1).unwrap();
    assert_eq!(p.header().agent, 1);
    assert_eq!(p.header().hidden, vec![16, 16]);
    assert!(p.check_matches("line", 1, 2, 1).is_ok());
    assert!(l.policy(2).is_err());
    let mut bad = line_config(1);
    bad.agents[0].action_low = vec![2.0];
    assert!(Learner::new(bad).is_err());
}
