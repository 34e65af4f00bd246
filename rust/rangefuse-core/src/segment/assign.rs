//! The nearest of the k-means centres for every pixel (the start's labels).

use rayon::prelude::*;

use super::to_f32;
use crate::error::{Error, Result};
use crate::pool::{run_in_pool, REDUCE_CHUNK};

/// The nearest of `K` centres (squared Euclidean distance) of each included pixel: `points`
/// are `(C, N)` planes, `centres` `K * C` values (centre-major), the result `(N,)` labels
/// `0..K`, -1 where `mask` is 0. Ties go to the lower label. Runs in a pool of `num_threads`.
///
/// ```
/// use rangefuse_core::segment::nearest_centres;
/// // Three 1-channel pixels, centres 0.0 and 1.0.
/// let lab = nearest_centres(&[0.1, 0.9, 0.4], &[1, 1, 0], &[0.0, 1.0], None).unwrap();
/// assert_eq!(lab, vec![0, 1, -1]);
/// ```
pub fn nearest_centres(
    points: &[f32],
    mask: &[u8],
    centres: &[f64],
    num_threads: Option<usize>,
) -> Result<Vec<i32>> {
    let n = mask.len();
    if n == 0 || !points.len().is_multiple_of(n) || points.is_empty() {
        return Err(Error::ShapeMismatch {
            arg: "points",
            expected: format!("(C, N) planes, C >= 1, N = {n}"),
            got: format!("{} values", points.len()),
        });
    }
    let c = points.len() / n;
    if centres.is_empty() || !centres.len().is_multiple_of(c) {
        return Err(Error::ShapeMismatch {
            arg: "centres",
            expected: format!("(K, C) values, K >= 1, C = {c}"),
            got: format!("{} values", centres.len()),
        });
    }
    if let Some(index) = centres.iter().position(|x| !x.is_finite()) {
        return Err(Error::NonFinite { arg: "centres", index });
    }
    let k = centres.len() / c;
    let cen = to_f32(centres);
    let mut out = vec![-1i32; n];
    run_in_pool(num_threads, || {
        out.par_chunks_mut(REDUCE_CHUNK).enumerate().for_each(|(chunk, lab)| {
            let start = chunk * REDUCE_CHUNK;
            let len = lab.len();
            let mut best = vec![f32::INFINITY; len];
            let mut best_i = vec![0.0f32; len];
            let mut d2 = vec![0.0f32; len];
            for j in 0..k {
                d2.fill(0.0);
                for d in 0..c {
                    let m = cen[j * c + d];
                    let p = &points[d * n + start..d * n + start + len];
                    for (o, &x) in d2.iter_mut().zip(p) {
                        let t = x - m;
                        *o += t * t;
                    }
                }
                let fj = j as f32;
                for ((b, bi), &x) in best.iter_mut().zip(best_i.iter_mut()).zip(&d2) {
                    // Arithmetic blend, not a select: a select becomes a conditional store,
                    // which does not vectorise.
                    let lt = f32::from(u8::from(x < *b));
                    *bi += lt * (fj - *bi);
                    *b = b.min(x);
                }
            }
            for ((l, &bi), &m) in lab.iter_mut().zip(&best_i).zip(&mask[start..start + len]) {
                *l = if m != 0 { bi as i32 } else { -1 };
            }
        })
    })?;
    Ok(out)
}
