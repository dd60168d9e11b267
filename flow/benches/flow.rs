//! Flow-core benchmarks: matmul rate, decision latency, training throughput.
//!
//!     CARGO_TARGET_DIR=/tmp/target-flow cargo bench -p macfn-flow --bench flow [-- --quick]
//!
//! Prints a table and one `RESULT key value` line per number (read by
//! benches/flow_bench.sh, which runs the PyTorch peer benches/flow_torch.py with the same
//! shapes and prints the ratios). Decision: one agent, K uniform candidates in [-1, 1]^2,
//! hidden [256, 256], flow sampling (Mode::Sample). Training: `Learner::train_flows` on
//! 2 agents (obs 18, act 2), 128 random episodes x 12 steps, 99 + 1 samples, hidden 256,
//! inverse hidden [256, 256, 256] (its forward pass for the parents is part of the update).

use std::time::Instant;

use macfn_flow::{
    batch::EpisodeData,
    par,
    policy::{ActScratch, Policy},
    AgentSpec, FlowNet, Learner, LearnerConfig, Mode, PolicyHeader,
};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

const ACT: usize = 2;
const HID: usize = 256;

fn quantile(v: &mut [f64], q: f64) -> f64 {
    v.sort_by(|a, b| a.partial_cmp(b).unwrap());
    v[((v.len() - 1) as f64 * q).round() as usize]
}

/// Median GFLOP/s of C = A B, (m x k) (k x n), on `threads` threads.
#[allow(unsafe_code)]
fn matmul_rate(m: usize, k: usize, n: usize, threads: usize) -> f64 {
    let a = vec![0.5f32; m * k];
    let b = vec![0.25f32; k * n];
    let mut c = vec![0.0f32; m * n];
    let par = if threads > 1 { gemm_common::Parallelism::Rayon(threads) } else { gemm_common::Parallelism::None };
    let pool = rayon::ThreadPoolBuilder::new().num_threads(threads).build().unwrap();
    let mut times = Vec::new();
    for it in 0..60 {
        let t = Instant::now();
        // SAFETY: contiguous row-major buffers of exactly the given shapes; the kernel
        // computes C^T = B^T A^T into the column-major view of C, as the library's own entry does.
        pool.install(|| unsafe {
            gemm_f32::gemm::f32::get_gemm_fn()(
                n,
                m,
                k,
                c.as_mut_ptr(),
                n as isize,
                1,
                false,
                b.as_ptr(),
                n as isize,
                1,
                a.as_ptr(),
                k as isize,
                1,
                0.0,
                1.0,
                false,
                false,
                false,
                par,
            )
        });
        if it >= 10 {
            times.push(t.elapsed().as_secs_f64());
        }
    }
    std::hint::black_box(&c);
    2.0 * (m * k * n) as f64 / quantile(&mut times, 0.5) / 1e9
}

fn policy(obs_dim: usize) -> Policy {
    let mut rng = ChaCha8Rng::seed_from_u64(1);
    let net = FlowNet::new(obs_dim, ACT, &[HID, HID], &mut rng);
    let meta = PolicyHeader {
        task: "bench".into(),
        agent: 0,
        obs_dim,
        act_dim: ACT,
        action_low: vec![-1.0; ACT],
        action_high: vec![1.0; ACT],
        hidden: vec![HID, HID],
        version: 0,
    };
    Policy::new(meta, net).unwrap()
}

/// (median, p99) seconds of one decision.
fn decision(obs_dim: usize, k: usize, threads: usize, iters: usize) -> (f64, f64) {
    decision_prec(obs_dim, k, threads, iters, false)
}

fn decision_prec(obs_dim: usize, k: usize, threads: usize, iters: usize, bf16: bool) -> (f64, f64) {
    let mut p = policy(obs_dim);
    p.set_engine(par::Engine { threads, bf16 });
    let mut rng = ChaCha8Rng::seed_from_u64(2);
    let mut s = ActScratch::default();
    let obs: Vec<f32> = (0..obs_dim).map(|_| rng.gen_range(-1.0..1.0)).collect();
    for _ in 0..20 {
        p.act_with(&obs, k, Mode::Sample, &mut rng, &mut s).unwrap();
    }
    let mut times = Vec::with_capacity(iters);
    for _ in 0..iters {
        let t = Instant::now();
        std::hint::black_box(p.act_with(&obs, k, Mode::Sample, &mut rng, &mut s).unwrap());
        times.push(t.elapsed().as_secs_f64());
    }
    (quantile(&mut times, 0.5), quantile(&mut times, 0.99))
}

/// FLOPs of one decision with the folded first layer (what this code computes).
fn decision_flops(obs_dim: usize, k: usize) -> f64 {
    2.0 * (obs_dim * HID + k * (ACT * HID + HID * HID + HID)) as f64
}

fn random_episode(rng: &mut ChaCha8Rng, n_agents: usize, obs_dim: usize, t_len: usize) -> EpisodeData {
    let mut obs = Vec::new();
    let mut actions = Vec::new();
    for _ in 0..n_agents {
        obs.push((0..=t_len).map(|_| (0..obs_dim).map(|_| rng.gen_range(-1.0..1.0)).collect()).collect());
        actions.push((0..t_len).map(|_| (0..ACT).map(|_| rng.gen_range(-1.0..1.0)).collect()).collect());
    }
    let mut rewards = vec![0.0; t_len];
    rewards[t_len - 1] = rng.gen_range(0.1..2.0);
    EpisodeData { obs, actions, rewards }
}

struct Train {
    per_update: f64,
    phases: [f64; 8],
}

const PHASES: [&str; 8] = ["sampling", "parents(G fwd)", "fill inputs", "forward F", "loss+dlogF", "backward F", "reduce grads", "adam"];

fn training(n_agents: usize, k_hat: usize, threads: usize, reps: usize) -> Train {
    let (obs_dim, batch, t_len) = (18, 128, 12);
    let spec = AgentSpec { obs_dim, act_dim: ACT, action_low: vec![-1.0; ACT], action_high: vec![1.0; ACT] };
    let mut cfg = LearnerConfig::new("bench", vec![spec; n_agents], 3);
    cfg.loss.k_hat = k_hat;
    cfg.loss.threads = threads;
    let mut l = Learner::new(cfg).unwrap();
    let mut rng = ChaCha8Rng::seed_from_u64(4);
    let eps: Vec<EpisodeData> = (0..batch).map(|_| random_episode(&mut rng, n_agents, obs_dim, t_len)).collect();
    l.train_flows(&eps).unwrap();
    let mut times = Vec::new();
    let mut phases = [0.0f64; 8];
    for _ in 0..reps {
        let t = Instant::now();
        l.train_flows(&eps).unwrap();
        times.push(t.elapsed().as_secs_f64());
        let (p, adam) = l.last_times();
        for (acc, v) in phases.iter_mut().zip([p.sampling, p.parents, p.fill, p.forward, p.loss, p.backward, p.reduce, adam]) {
            *acc += v / reps as f64;
        }
    }
    Train { per_update: quantile(&mut times, 0.5), phases }
}

fn load() -> String {
    std::fs::read_to_string("/proc/loadavg").map(|s| s.split_whitespace().take(3).collect::<Vec<_>>().join(" ")).unwrap_or_default()
}

fn main() {
    let quick = std::env::args().any(|a| a == "--quick");
    let iters = if quick { 100 } else { 400 };
    let reps = if quick { 2 } else { 4 };
    let max_threads = std::thread::available_parallelism().map(|n| n.get()).unwrap_or(1).min(2);
    let thread_counts: Vec<usize> = (1..=max_threads).collect();
    println!("# macfn-flow bench (load {})", load());

    println!("\n## matmul 1000x256 * 256x256 (gemm crate, f32)");
    let mut rate = vec![0.0; max_threads + 1];
    for &t in &thread_counts {
        rate[t] = matmul_rate(1000, 256, 256, t);
        println!("threads {t}: {:.1} GFLOP/s", rate[t]);
        println!("RESULT rust.matmul.t{t} {:.3}", rate[t]);
    }

    println!("\n## decision, K = 1000, hidden 256, act 2 (ms; bound = FLOPs / matmul rate)");
    println!("| obs | threads | median | p99 | bound |");
    for obs_dim in [4, 18, 30] {
        for &t in &thread_counts {
            let (med, p99) = decision(obs_dim, 1000, t, iters);
            let bound = decision_flops(obs_dim, 1000) / (rate[t] * 1e9);
            println!("| {obs_dim} | {t} | {:.3} | {:.3} | {:.3} |", med * 1e3, p99 * 1e3, bound * 1e3);
            println!("RESULT rust.decision.o{obs_dim}.t{t}.median_ms {:.4}", med * 1e3);
            println!("RESULT rust.decision.o{obs_dim}.t{t}.p99_ms {:.4}", p99 * 1e3);
        }
    }
    println!("\n## decision, bf16 on AMX (hidden 256x256 layer), K = 1000 (ms)");
    println!("| obs | threads | median | p99 |");
    for obs_dim in [4, 18, 30] {
        for &t in &thread_counts {
            let (med, p99) = decision_prec(obs_dim, 1000, t, iters, true);
            println!("| {obs_dim} | {t} | {:.3} | {:.3} |", med * 1e3, p99 * 1e3);
            println!("RESULT rust.decision_bf16.o{obs_dim}.t{t}.median_ms {:.4}", med * 1e3);
            println!("RESULT rust.decision_bf16.o{obs_dim}.t{t}.p99_ms {:.4}", p99 * 1e3);
        }
    }
    println!("\n## decision vs K (obs 18)");
    println!("| K | threads | median ms | p99 ms |");
    for k in [100, 1000, 10000] {
        for &t in &thread_counts {
            let (med, p99) = decision(18, k, t, if k > 1000 { iters / 4 } else { iters });
            let (mb, _) = decision_prec(18, k, t, if k > 1000 { iters / 4 } else { iters }, true);
            println!("| {k} | {t} | {:.3} | {:.3} | bf16 median {:.3} |", med * 1e3, p99 * 1e3, mb * 1e3);
            println!("RESULT rust.decisionK.k{k}.t{t}.median_ms {:.4}", med * 1e3);
            println!("RESULT rust.decisionK_bf16.k{k}.t{t}.median_ms {:.4}", mb * 1e3);
        }
    }

    println!("\n## training update, 2 agents, 128 episodes x 12 steps, 99 + 1 samples (load {})", load());
    for &t in &thread_counts {
        let r = training(2, 99, t, reps);
        println!("threads {t}: {:.3} s/update = {:.3} updates/s", r.per_update, 1.0 / r.per_update);
        println!("RESULT rust.train.n2.t{t}.s {:.4}", r.per_update);
        for (name, v) in PHASES.iter().zip(r.phases) {
            println!("    {name:<16} {:8.1} ms", v * 1e3);
            println!("RESULT rust.train.n2.t{t}.phase.{} {:.5}", name.split('(').next().unwrap().replace([' ', '+'], "_"), v);
        }
    }
    let t = max_threads;
    println!("\n## training vs N (threads {t}, 99 + 1 samples)");
    for n in [3, 5, 8] {
        let r = training(n, 99, t, 1);
        println!("N {n}: {:.3} s/update", r.per_update);
        println!("RESULT rust.train.n{n}.t{t}.s {:.4}", r.per_update);
    }
    println!("\n## training vs K_hat (N 2, threads {t})");
    for k in [49, 199] {
        let r = training(2, k, t, 1);
        println!("K_hat {k}: {:.3} s/update", r.per_update);
        println!("RESULT rust.train.k{k}.t{t}.s {:.4}", r.per_update);
    }
    println!("\n# done (load {})", load());
}
