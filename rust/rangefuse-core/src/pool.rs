//! Thread pools owned by the call, and reductions whose result does not depend on them.
//!
//! The library never builds rayon's global pool: a call that is given `num_threads` runs in a
//! pool of its own, and a call given `None` runs in whatever pool the caller is already in
//! (rayon's global pool by default).

use rayon::prelude::*;

use crate::error::{Error, Result};

/// The most threads a call's pool may have: far above any machine's cores, far below what
/// the threads' stacks would take in memory.
pub const MAX_THREADS: usize = 1024;

/// Runs `f` in a pool of `num_threads` threads (1 to [`MAX_THREADS`]), or in the current
/// pool when `None`.
///
/// ```
/// use rangefuse_core::pool::run_in_pool;
/// let n = run_in_pool(Some(2), || rayon::current_num_threads()).unwrap();
/// assert_eq!(n, 2);
/// assert!(run_in_pool(Some(0), || ()).is_err());
/// assert!(run_in_pool(Some(usize::MAX), || ()).is_err());
/// ```
pub fn run_in_pool<R: Send>(num_threads: Option<usize>, f: impl FnOnce() -> R + Send) -> Result<R> {
    match num_threads {
        None => Ok(f()),
        Some(0) => Err(Error::InvalidParameter {
            arg: "num_threads",
            value: 0.0,
            expected: "None or a whole number >= 1",
        }),
        Some(n) if n > MAX_THREADS => Err(Error::InvalidParameter {
            arg: "num_threads",
            value: n as f64,
            expected: "None or a whole number from 1 to 1024",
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
