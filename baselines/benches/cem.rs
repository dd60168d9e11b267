//! Milliseconds per [`cem_actions`] call (the TD target's CEM over one agent's utility, the
//! whole batch of next observations) at the grid's shapes, on 1 and 2 threads; the minimum
//! and the median of the calls, so that the minimum shows the code on a busy machine:
//!
//!     cargo bench -p macfn-baselines --bench cem [-- --quick]
//!
//! Shapes: food-collection-sparse N = 3 (obs 20, action 5, hidden [64, 64], 32 episodes of
//! T = 25: 800 observations), reacher-2x1-sparse (obs 11, action 1, hidden [400, 400], 2
//! episodes of T = 50: 100 observations); 64 samples, 6 elites, 2 iterations. Numbers:
//! BENCHMARKS.md, "CEM target utilities".

use std::time::Instant;

use macfn_baselines::cem::{cem_actions, CemScratch};
use macfn_baselines::config::CemConfig;
use macfn_baselines::nets::QNet;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

fn main() {
    let quick = std::env::args().any(|a| a == "--quick");
    let cfg = CemConfig { samples: 64, elites: 6, iterations: 2 };
    println!("| shape | threads | ms per call, min | median |");
    println!("|---|---:|---:|---:|");
    for (name, od, ad, hidden, b) in [("food-collection N=3", 20, 5, vec![64, 64], 800), ("reacher-2x1", 11, 1, vec![400, 400], 100)] {
        let mut rng = ChaCha8Rng::seed_from_u64(1);
        let q = QNet::new(od, ad, &hidden, &mut rng);
        let obs: Vec<f32> = (0..b * od).map(|_| rng.gen_range(-1.0..1.0)).collect();
        let (low, high) = (vec![-1.0; ad], vec![1.0; ad]);
        for threads in [1, 2] {
            let mut s = CemScratch::default();
            let mut times = Vec::new();
            let start = Instant::now();
            while start.elapsed().as_secs_f64() < if quick { 1.0 } else { 5.0 } || times.len() < 5 {
                let t = Instant::now();
                std::hint::black_box(cem_actions(&q, &obs, &low, &high, &cfg, threads, &mut rng, &mut s));
                times.push(t.elapsed().as_secs_f64() * 1e3);
            }
            times.sort_by(f64::total_cmp);
            println!("| {name} | {threads} | {:.2} | {:.2} |", times[0], times[times.len() / 2]);
        }
    }
}
