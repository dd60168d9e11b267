//! Thread count of the library's parallel passes (decisions and the loss).
//!
//! Default: `MACFN_THREADS` from the environment if set, else the machine's available
//! parallelism. Results of the loss do not depend on the thread count (work is split into
//! fixed chunks whose gradients are summed in a fixed order); a decision's log-flows do not
//! either (rows are split, each row is computed the same way).

use std::sync::atomic::{AtomicUsize, Ordering};
use std::sync::OnceLock;

static THREADS: AtomicUsize = AtomicUsize::new(0);
/// 0 = not read yet, 1 = off, 2 = on.
static BF16: AtomicUsize = AtomicUsize::new(0);

/// Let decisions ([`crate::policy::Policy::act`]) run their hidden 256-wide layers in bf16
/// on AMX where the CPU has it (inputs rounded to bf16, f32 accumulation; sampling
/// distribution tested against f32). Default: off (f32), or `MACFN_BF16=1`.
pub fn set_bf16_decisions(on: bool) {
    BF16.store(if on { 2 } else { 1 }, Ordering::Relaxed);
}

/// Whether this CPU and OS can run the bf16 decision path (AMX-BF16 tiles, Linux).
pub fn bf16_available() -> bool {
    crate::amx::available()
}

/// Whether decisions use the bf16 path (when the CPU allows it).
pub fn bf16_decisions() -> bool {
    match BF16.load(Ordering::Relaxed) {
        0 => {
            let on = std::env::var("MACFN_BF16").map(|v| v == "1").unwrap_or(false);
            set_bf16_decisions(on);
            on
        }
        v => v == 2,
    }
}

/// Set the number of threads (at least 1) for later calls.
pub fn set_threads(n: usize) {
    THREADS.store(n.max(1), Ordering::Relaxed);
}

/// The number of threads the library uses.
pub fn threads() -> usize {
    match THREADS.load(Ordering::Relaxed) {
        0 => {
            let n = std::env::var("MACFN_THREADS")
                .ok()
                .and_then(|v| v.parse::<usize>().ok())
                .unwrap_or_else(|| std::thread::available_parallelism().map(|n| n.get()).unwrap_or(1))
                .max(1);
            THREADS.store(n, Ordering::Relaxed);
            n
        }
        n => n,
    }
}

const MAX_POOLS: usize = 64;

/// A rayon pool with exactly `n` workers (cached; `n` clamped to 1..=64).
pub(crate) fn pool(n: usize) -> &'static rayon::ThreadPool {
    static POOLS: [OnceLock<rayon::ThreadPool>; MAX_POOLS] = [const { OnceLock::new() }; MAX_POOLS];
    let n = n.clamp(1, MAX_POOLS);
    POOLS[n - 1].get_or_init(|| rayon::ThreadPoolBuilder::new().num_threads(n).thread_name(|i| format!("macfn-flow-{i}")).build().expect("rayon thread pool"))
}
