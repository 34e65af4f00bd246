//! Thread pools owned by the call, and reductions whose result does not depend on them.
//!
//! The library never builds rayon's global pool: a call that is given `num_threads` runs in a
//! pool of its own, and a call given `None` runs in whatever pool the caller is already in
//! (rayon's global pool by default).

use rayon::prelude::*;

use crate::error::{Error, Result};

/// The number of threads the machine can run at once (the process's CPU affinity and cgroup
/// quota included, as `std::thread::available_parallelism` reads them); 1 when unknown.
///
/// ```
/// assert!(rangefuse_core::pool::machine_parallelism() >= 1);
/// ```
pub fn machine_parallelism() -> usize {
    std::thread::available_parallelism().map_or(1, |n| n.get())
}

/// `num_threads` capped at [`machine_parallelism`]: more threads than cores only add the cost of
/// building them and of their contention (10,000 threads made a 1,600-point call take two
/// minutes), and the results do not depend on the count anyway.
///
/// ```
/// use rangefuse_core::pool::{capped_threads, machine_parallelism};
/// assert_eq!(capped_threads(1), 1);
/// assert_eq!(capped_threads(10_000), machine_parallelism());
/// ```
pub fn capped_threads(num_threads: usize) -> usize {
    num_threads.min(machine_parallelism())
}

/// Runs `f` in a pool of `num_threads` threads (capped at [`machine_parallelism`]), or in the
/// current pool when `None`.
///
/// ```
/// use rangefuse_core::pool::{machine_parallelism, run_in_pool};
/// let n = run_in_pool(Some(2), || rayon::current_num_threads()).unwrap();
/// assert_eq!(n, 2.min(machine_parallelism()));
/// let n = run_in_pool(Some(10_000), || rayon::current_num_threads()).unwrap();
/// assert_eq!(n, machine_parallelism());
/// assert!(run_in_pool(Some(0), || ()).is_err());
/// ```
pub fn run_in_pool<R: Send>(num_threads: Option<usize>, f: impl FnOnce() -> R + Send) -> Result<R> {
    match num_threads.map(|n| if n == 0 { 0 } else { capped_threads(n) }) {
        None => Ok(f()),
        Some(0) => Err(Error::InvalidParameter {
            arg: "num_threads",
            value: 0.0,
            expected: "None or a whole number >= 1",
        }),
        Some(n) => rayon::ThreadPoolBuilder::new()
            .num_threads(n)
            .build()
            .map_err(|e| Error::ThreadPool { num_threads: n, reason: e.to_string() })
            .map(|pool| pool.install(f)),
    }
}

/// The number of items one task of a [`chunked_reduce`] folds.
pub const REDUCE_CHUNK: usize = 2048;

/// Folds the indices `0..n` in fixed chunks of [`REDUCE_CHUNK`] in parallel, then combines the
/// chunk results in order, so that a floating-point sum is the same for any thread count.
///
/// ```
/// use rangefuse_core::pool::chunked_reduce;
/// let s = chunked_reduce(10_000, || 0.0f64, |acc, i| acc + i as f64, |a, b| a + b);
/// assert_eq!(s, (0..10_000).map(|i| i as f64).sum::<f64>());
/// ```
pub fn chunked_reduce<A: Send>(
    n: usize,
    identity: impl Fn() -> A + Sync,
    fold: impl Fn(A, usize) -> A + Sync,
    combine: impl Fn(A, A) -> A,
) -> A {
    let chunks = n.div_ceil(REDUCE_CHUNK);
    let partials: Vec<A> = (0..chunks)
        .into_par_iter()
        .map(|c| {
            let end = ((c + 1) * REDUCE_CHUNK).min(n);
            (c * REDUCE_CHUNK..end).fold(identity(), &fold)
        })
        .collect();
    partials.into_iter().fold(identity(), combine)
}
