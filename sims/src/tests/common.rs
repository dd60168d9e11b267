//! The fixtures' text format (`key numbers...` lines, sims/tests/make_food_fixture.py) and
//! the comparison of the tests.

use crate::mpe;

#[derive(Default)]
pub struct Case {
    pub name: String,
    pub n: usize,
    pub agents: Vec<f64>,
    pub foods: Vec<f64>,
    pub obs: Vec<Vec<Vec<f64>>>,
    pub states: Vec<Vec<f64>>,
    pub actions: Vec<Vec<Vec<f64>>>,
    pub rewards: Vec<f64>,
}

fn nums(it: std::str::SplitWhitespace) -> Vec<f64> {
    it.map(|x| x.parse().unwrap_or_else(|_| panic!("not a number: {x}"))).collect()
}

/// The cases of `tests/data/<file>` (written by make_food_fixture.py).
pub fn load(file: &str) -> Vec<Case> {
    let path = format!("{}/tests/data/{file}", env!("CARGO_MANIFEST_DIR"));
    let text = std::fs::read_to_string(&path).expect("the fixture (made by sims/tests/make_food_fixture.py)");
    let mut cases: Vec<Case> = Vec::new();
    for line in text.lines().filter(|l| !l.starts_with('#') && !l.is_empty()) {
        let mut w = line.split_whitespace();
        let key = w.next().expect("a key");
        if key == "case" {
            let name = w.next().expect("name").to_string();
            let n: usize = w.next().expect("n").parse().expect("n");
            cases.push(Case {
                name,
                n,
                obs: vec![vec![Vec::new(); n]; mpe::T + 1],
                states: vec![Vec::new(); mpe::T + 1],
                actions: vec![vec![Vec::new(); n]; mpe::T],
                rewards: vec![f64::NAN; mpe::T],
                ..Case::default()
            });
            continue;
        }
        let c = cases.last_mut().expect("a case line first");
        let idx = |w: &mut std::str::SplitWhitespace| -> usize { w.next().expect("index").parse().expect("index") };
        match key {
            "agents" => c.agents = nums(w),
            "foods" => c.foods = nums(w),
            "obs" => {
                let (t, i) = (idx(&mut w), idx(&mut w));
                c.obs[t][i] = nums(w);
            }
            "state" => {
                let t = idx(&mut w);
                c.states[t] = nums(w);
            }
            "action" => {
                let (t, i) = (idx(&mut w), idx(&mut w));
                c.actions[t][i] = nums(w);
            }
            "reward" => {
                let t = idx(&mut w);
                c.rewards[t] = nums(w)[0];
            }
            _ => panic!("unknown record {key}"),
        }
    }
    cases
}

pub fn pairs(v: &[f64]) -> Vec<[f64; 2]> {
    v.chunks(2).map(|p| [p[0], p[1]]).collect()
}

pub fn close(what: &str, got: &[f64], want: &[f64]) {
    assert_eq!(got.len(), want.len(), "{what}: length");
    for (k, (g, w)) in got.iter().zip(want).enumerate() {
        assert!((g - w).abs() < 1e-4, "{what}[{k}]: rust {g} python {w}\n rust   {got:?}\n python {want:?}");
    }
}
