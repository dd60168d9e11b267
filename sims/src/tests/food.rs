//! `crate::mpe::FoodCollection` against the Python env: episodes of
//! sim_bridge/macfn_bridge/envs/mpe.py (mpe2 simple_spread physics) with fixed layouts and
//! fixed actions, dumped by `make_food_fixture.py` into data/food_fixture.txt, replayed here;
//! every observation, state and reward must match to 1e-4.

use crate::{mpe, FoodCollection, Sim};

use super::common::{close, load, pairs};

#[test]
fn replays_the_python_env() {
    let cases = load("food_fixture.txt");
    assert_eq!(cases.len(), 5, "the fixture's cases");
    let mut contact = false;
    for c in &cases {
        let mut sim = FoodCollection::new(c.n);
        sim.set_layout(&pairs(&c.agents), &pairs(&c.foods));
        for t in 0..=mpe::T {
            for i in 0..c.n {
                close(&format!("{} obs t={t} agent {i}", c.name), &sim.observe_f64(i), &c.obs[t][i]);
                // the f32 observation of the trait is the same numbers
                let o32: Vec<f64> = sim.observe(i).into_iter().map(f64::from).collect();
                close(&format!("{} f32 obs t={t} agent {i}", c.name), &o32, &c.obs[t][i]);
            }
            close(&format!("{} state t={t}", c.name), &sim.state_f64(), &c.states[t]);
            if t < mpe::T {
                // f32 actions through the trait, as the trainer sends them
                let a: Vec<Vec<f32>> = c.actions[t].iter().map(|a| a.iter().map(|&x| x as f32).collect()).collect();
                let r = sim.step(&a);
                assert!((r - c.rewards[t]).abs() < 1e-4, "{} reward t={t}: rust {r} python {}", c.name, c.rewards[t]);
                let p = sim.agents();
                contact |= (0..c.n).any(|a| (a + 1..c.n).any(|b| ((p[a][0] - p[b][0]).powi(2) + (p[a][1] - p[b][1]).powi(2)).sqrt() < 2.0 * mpe::AGENT_SIZE));
            }
        }
        assert!(c.rewards[mpe::T - 1] > 0.0 && c.rewards[..mpe::T - 1].iter().all(|&r| r == 0.0), "{}: sparse reward", c.name);
    }
    assert!(contact, "the fixture exercises the contact forces");
}

/// The fixture has seen and hidden slots, so the view radius is tested both ways.
#[test]
fn fixture_covers_seen_and_hidden_entities() {
    let cases = load("food_fixture.txt");
    let (mut seen, mut hidden) = (0, 0);
    for c in &cases {
        for o in c.obs.iter().flatten() {
            for s in (4..o.len() - 1).step_by(3) {
                if o[s] == 1.0 {
                    seen += 1
                } else {
                    hidden += 1
                }
            }
        }
    }
    assert!(seen > 100 && hidden > 100, "seen {seen} hidden {hidden}");
}

/// Random layouts: inside [-1, 1]^2, agents at rest, t = 0; the info matches the bridge's dims.
#[test]
fn reset_draws_layouts_in_the_box() {
    use rand::SeedableRng;
    let mut sim = FoodCollection::new(3);
    let info = sim.info();
    assert_eq!((info.obs_dims[0], info.state_dim, info.action_dims[0], info.episode_len), (20, 19, 5, 25));
    assert_eq!(info.obs_labels[0].len(), 20);
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(1);
    let r = crate::rollout(&mut sim, &mut rng, |i, _, rng| crate::uniform(&info, i, rng));
    assert_eq!(r.states.len(), mpe::T + 1);
    assert!(r.states[0].iter().take(12).enumerate().all(|(k, &x)| if k % 4 < 2 { x.abs() <= 1.0 } else { x == 0.0 }));
    assert!(r.ret > 0.0 && r.ret <= 6.0);
}

/// A state restored with `set_state` continues exactly like the original.
#[test]
fn set_state_restores_the_episode() {
    use rand::SeedableRng;
    let mut sim = FoodCollection::new(3);
    let info = sim.info();
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(5);
    sim.reset(&mut rng);
    let act = |rng: &mut rand_chacha::ChaCha8Rng| (0..3).map(|i| crate::uniform(&info, i, rng)).collect::<Vec<_>>();
    for _ in 0..7 {
        sim.step(&act(&mut rng));
    }
    let mut copy = FoodCollection::new(3);
    copy.set_state(&sim.state_f64());
    assert_eq!(copy.t(), 7);
    for _ in 7..mpe::T {
        let a = act(&mut rng);
        assert_eq!(sim.step(&a), copy.step(&a));
        assert_eq!(sim.state_f64(), copy.state_f64());
    }
}
