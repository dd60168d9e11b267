//! Threads of the library's parallel passes (decisions and the loss), as values: a
//! [`crate::policy::Policy`] decides on its [`Engine`]'s threads, the loss runs on
//! [`crate::loss::LossConfig::threads`]. Nothing here reads the environment; a binary that
//! offers `MACFN_THREADS` or `MACFN_BF16` reads them once and passes the values in.
//! Results of the loss do not depend on the thread count (work is split into fixed chunks
//! whose gradients are summed in a fixed order); a decision's log-flows do not either (rows
//! are split, each row is computed the same way).

use std::sync::OnceLock;

/// The machine's available parallelism (at least 1).
pub fn default_threads() -> usize {
    std::thread::available_parallelism().map(|n| n.get()).unwrap_or(1)
}

/// Whether this CPU and OS can run the bf16 decision path (AMX-BF16 tiles, Linux).
pub fn bf16_available() -> bool {
    crate::amx::available()
}

/// How a policy computes its decisions.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Engine {
    /// Threads of one decision (rows of candidates split between them); at least 1.
    pub threads: usize,
    /// Run the hidden 256-wide layers in bf16 on AMX where the CPU has it (inputs rounded
    /// to bf16, f32 accumulation; sampling distribution tested against f32); ignored (f32)
    /// where [`bf16_available`] is false.
    pub bf16: bool,
}

impl Default for Engine {
    /// One thread, f32: exactly the trained network.
    fn default() -> Self {
        Self { threads: 1, bf16: false }
    }
}

const MAX_POOLS: usize = 64;

/// A rayon pool with exactly `n` workers (cached; `n` clamped to 1..=64).
pub(crate) fn pool(n: usize) -> &'static rayon::ThreadPool {
    static POOLS: [OnceLock<rayon::ThreadPool>; MAX_POOLS] = [const { OnceLock::new() }; MAX_POOLS];
    let n = n.clamp(1, MAX_POOLS);
    POOLS[n - 1].get_or_init(|| rayon::ThreadPoolBuilder::new().num_threads(n).thread_name(|i| format!("macfn-flow-{i}")).build().expect("rayon thread pool"))
}

/// Runs `f` on every one of `jobs` on `threads` threads (in order on the calling thread when
/// one thread or one job).
pub(crate) fn run<J: Send>(threads: usize, jobs: Vec<J>, f: impl Fn(J) + Sync + Send) {
    if threads <= 1 || jobs.len() <= 1 {
        jobs.into_iter().for_each(f);
    } else {
        use rayon::prelude::*;
        pool(threads).install(|| jobs.into_par_iter().for_each(f));
    }
}
