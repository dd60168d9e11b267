//! `crate::mpe::PredatorPrey` against the Python env (predator-prey-sparse on mpe2's
//! simple_tag physics, with the bridge's scripted prey): episodes with fixed layouts and
//! actions from `make_food_fixture.py` (data/prey_fixture.txt), matched to 1e-4.

use crate::{mpe, PredatorPrey, Sim};

use super::common::{close, load, pairs};

#[test]
fn replays_the_python_env() {
    let cases = load("prey_fixture.txt");
    assert_eq!(cases.len(), 3, "the fixture's cases");
    let mut touched = false;
    for c in &cases {
        let mut sim = PredatorPrey::new(c.n);
        let bodies = pairs(&c.agents);
        sim.set_layout(&bodies[..c.n], bodies[c.n], &pairs(&c.foods));
        assert_eq!(sim.info().obs_dims[0], 2 * c.n + 11);
        for t in 0..=mpe::T {
            for i in 0..c.n {
                close(&format!("{} obs t={t} predator {i}", c.name), &sim.observe_f64(i), &c.obs[t][i]);
            }
            close(&format!("{} state t={t}", c.name), &sim.state_f64(), &c.states[t]);
            if t < mpe::T {
                let a: Vec<Vec<f32>> = c.actions[t].iter().map(|a| a.iter().map(|&x| x as f32).collect()).collect();
                let r = sim.step(&a);
                assert!((r - c.rewards[t]).abs() < 1e-4, "{} reward t={t}: rust {r} python {}", c.name, c.rewards[t]);
                let q = sim.prey();
                touched |= sim.predators().iter().any(|p| ((p[0] - q[0]).powi(2) + (p[1] - q[1]).powi(2)).sqrt() < mpe::PREDATOR_SIZE + mpe::PREY_SIZE);
            }
        }
    }
    assert!(touched, "the fixture exercises predator-prey contact");
}

/// The scripted prey flees the nearest predator and is pushed back inside near the edge.
#[test]
fn prey_flees_and_stays_inside() {
    let a = mpe::prey_action([0.0, 0.0], &[[0.5, 0.0], [0.0, 0.9]]);
    assert_eq!(a, [0.0, 1.0, 0.0, 0.0, 0.0], "away from (0.5, 0): -x at full force");
    let a = mpe::prey_action([0.95, 0.0], &[[0.5, 0.0]]);
    assert!(a[1] > 0.0 && a[2] == 0.0, "at x = 0.95 the push inwards beats fleeing +x: {a:?}");
}
