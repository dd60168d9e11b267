//! Updates per second of every baseline at the grid's shapes, on 1 and 2 threads (the CEM
//! methods split their TD targets' forward passes; the others do not use the threads):
//!
//!     cargo bench -p macfn-baselines --bench updates [-- --quick] [METHOD ...] [food|reacher]
//!
//! Shapes: food-collection-sparse N = 3 (obs 20, action 5, state 19, T = 25) with the MPE
//! settings, reacher-2x1-sparse (obs 8 and 11, action 1, state 11, T = 50) with the MaMuJoCo
//! settings. Random episodes fill the replay (the cost of an update does not depend on the
//! values). Numbers and machine: BENCHMARKS.md, "Experiment grid".

use std::time::Instant;

use macfn_baselines::{BaselineConfig, BaselineLearner, Family, Method, TaskSpec};
use macfn_flow::{batch::EpisodeData, AgentSpec};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

struct Shape {
    name: &'static str,
    family: Family,
    obs: Vec<usize>,
    act: usize,
    state: usize,
    len: usize,
}

fn task(s: &Shape) -> TaskSpec {
    let agents = s.obs.iter().map(|&o| AgentSpec { obs_dim: o, act_dim: s.act, action_low: vec![-1.0; s.act], action_high: vec![1.0; s.act] }).collect();
    TaskSpec { task: s.name.into(), agents, state_dim: s.state, state_scale: vec![1.0; s.state], obs_scale: s.obs.iter().map(|&o| vec![1.0; o]).collect() }
}

fn episode(rng: &mut ChaCha8Rng, s: &Shape) -> (EpisodeData, Vec<Vec<f32>>) {
    let v = |rng: &mut ChaCha8Rng, n: usize| -> Vec<f32> { (0..n).map(|_| rng.gen_range(-1.0..1.0)).collect() };
    let obs = s.obs.iter().map(|&o| (0..=s.len).map(|_| v(rng, o)).collect()).collect();
    let actions = s.obs.iter().map(|_| (0..s.len).map(|_| v(rng, s.act)).collect()).collect();
    let rewards = (0..s.len).map(|k| if k + 1 == s.len { rng.gen_range(0.0..2.0) } else { 0.0 }).collect();
    let states = (0..=s.len).map(|_| v(rng, s.state)).collect();
    (EpisodeData { obs, actions, rewards }, states)
}

fn main() {
    let args: Vec<String> = std::env::args().skip(1).filter(|a| a != "--bench").collect();
    let quick = args.iter().any(|a| a == "--quick");
    let names: Vec<&String> = args.iter().filter(|a| !a.starts_with("--")).collect();
    // Shape filters are words of the shapes' names; the other names are methods.
    let (shape_words, only): (Vec<&String>, Vec<&String>) = names.into_iter().partition(|a| ["food", "reacher"].contains(&a.as_str()));
    let shapes = [
        Shape { name: "food-collection-sparse N=3 (MPE settings)", family: Family::Mpe, obs: vec![20; 3], act: 5, state: 19, len: 25 },
        Shape { name: "reacher-2x1-sparse (MaMuJoCo settings)", family: Family::Mamujoco, obs: vec![8, 11], act: 1, state: 11, len: 50 },
    ];
    println!(
        "# {} cores, load {}",
        std::thread::available_parallelism().map(|n| n.get()).unwrap_or(1),
        std::fs::read_to_string("/proc/loadavg").unwrap_or_default().trim()
    );
    println!("| shape | method | threads | updates/s |");
    println!("|---|---|---:|---:|");
    for s in shapes.iter().filter(|s| shape_words.is_empty() || shape_words.iter().any(|w| s.name.starts_with(w.as_str()))) {
        let t = task(s);
        for method in Method::ALL.into_iter().filter(|m| only.is_empty() || only.iter().any(|o| o.as_str() == m.name())) {
            let config = BaselineConfig::reference_in(s.family, method);
            let threads: &[usize] = if method.has_actor() { &[1] } else { &[1, 2] };
            for &threads in threads {
                let mut l = BaselineLearner::new(t.clone(), config.clone(), 0).expect("a valid learner");
                l.set_threads(threads);
                let mut rng = ChaCha8Rng::seed_from_u64(1);
                for _ in 0..64 {
                    let (ep, st) = episode(&mut rng, s);
                    l.add_episode(&ep, &st).expect("episodes of the task's shape");
                }
                l.train(2).expect("warm-up updates");
                let budget = if quick { 0.5 } else { 3.0 };
                let (start, mut n) = (Instant::now(), 0usize);
                while start.elapsed().as_secs_f64() < budget || n < 3 {
                    l.train(1).expect("an update");
                    n += 1;
                }
                println!("| {} | {} | {threads} | {:.1} |", s.name, method.name(), n as f64 / start.elapsed().as_secs_f64());
            }
        }
    }
}
