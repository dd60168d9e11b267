//! Milliseconds per [`cem_actions`] call (the TD target's CEM over one agent's utility, the
//! whole batch of next observations) at the grid's shapes, on 1 and 2 threads; the minimum
//! and the median of the calls, so that the minimum shows the code on a busy machine:
//!
//!     cargo bench -p macfn-baselines --bench cem [-- --quick] [--calls N] [food|reacher] [1|2]
//!
//! `--calls N` makes exactly N calls per row (for `perf stat`'s task-clock, which a busy
//! machine does not inflate); the words pick shapes and thread counts.
//!
//! Shapes: food-collection-sparse N = 3 (obs 20, action 5, hidden [64, 64], 32 episodes of
//! T = 25: 800 observations), reacher-2x1-sparse (obs 11, action 1, hidden [400, 400], 2
//! episodes of T = 50: 100 observations); 64 samples, 6 elites, 2 iterations. Numbers:
//! BENCHMARKS.md, "CEM target utilities".

use std::time::Instant;

use macfn_baselines::cem::{cem_actions, CemScratch};
use macfn_baselines::config::CemConfig;
use macfn_baselines::nets::QNet;
use macfn_flow::mlp::{Mlp, MlpCache};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

fn main() {
    let args: Vec<String> = std::env::args().skip(1).collect();
    let quick = args.iter().any(|a| a == "--quick");
    let calls: Option<usize> = args.iter().position(|a| a == "--calls").and_then(|i| args.get(i + 1)).and_then(|n| n.parse().ok());
    let picked = |word: &str, all: &[&str]| !args.iter().any(|a| all.contains(&a.as_str())) || args.iter().any(|a| a == word);
    let cfg = CemConfig { samples: 64, elites: 6, iterations: 2 };
    println!("| shape | threads | ms per call, min | median |");
    println!("|---|---:|---:|---:|");
    let shapes = [("food", "food-collection N=3", 20, 5, vec![64, 64], 800), ("reacher", "reacher-2x1", 11, 1, vec![400, 400], 100)];
    for (_, name, od, ad, hidden, b) in shapes.into_iter().filter(|s| picked(s.0, &["food", "reacher"])) {
        let mut rng = ChaCha8Rng::seed_from_u64(1);
        let q = QNet::new(od, ad, &hidden, &mut rng);
        let obs: Vec<f32> = (0..b * od).map(|_| rng.gen_range(-1.0..1.0)).collect();
        let (low, high) = (vec![-1.0; ad], vec![1.0; ad]);
        for threads in [1, 2].into_iter().filter(|t| picked(&t.to_string(), &["1", "2"])) {
            let mut s = CemScratch::default();
            let mut times = Vec::new();
            let start = Instant::now();
            let more = |done: usize| match calls {
                Some(n) => done < n,
                None => start.elapsed().as_secs_f64() < if quick { 1.0 } else { 5.0 } || done < 5,
            };
            while more(times.len()) {
                let t = Instant::now();
                std::hint::black_box(cem_actions(&q, &obs, &low, &high, &cfg, threads, &mut rng, &mut s));
                times.push(t.elapsed().as_secs_f64() * 1e3);
            }
            times.sort_by(f64::total_cmp);
            println!("| {name} | {threads} | {:.2} | {:.2} |", times[0], times[times.len() / 2]);
        }
    }
    layer_rate();
}

/// GFLOP/s of the food shape's 64 x 64 hidden layer alone (`Mlp` [64, 64] on 1024 rows already
/// in its input: the flow crate's matrix kernel and the bias pass), best of 2000: the rate the
/// CEM's largest product can run at.
fn layer_rate() {
    let mut rng = ChaCha8Rng::seed_from_u64(2);
    let layer = Mlp::new(&[64, 64], &mut rng);
    let mut cache = MlpCache::default();
    layer.input_mut(&mut cache, 1024).iter_mut().for_each(|v| *v = rng.gen_range(-1.0..1.0));
    let best = (0..2000)
        .map(|_| {
            let t = Instant::now();
            std::hint::black_box(layer.forward_cached(&mut cache));
            t.elapsed().as_secs_f64()
        })
        .fold(f64::MAX, f64::min);
    println!("\n64 x 64 layer on 1024 rows: {:.1} GFLOP/s (best of 2000)", 2.0 * 1024.0 * 64.0 * 64.0 / best / 1e9);
}
