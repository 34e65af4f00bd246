//! The bias step's numerator and denominator, averaged over the blocks of the window's
//! downsampling.

use rayon::prelude::*;

use super::{check_biased, check_lengths, to_f32, Derived, MixtureTerms};
use crate::error::{Error, Result};
use crate::pool::run_in_pool;

/// An image of `width` x `height` pixels, cut into square blocks of `factor` x `factor`
/// pixels (`factor` divides both sizes; 1 = every pixel its own block).
///
/// ```
/// use rangefuse_core::segment::Blocks;
/// let b = Blocks { width: 640, height: 480, factor: 4 };
/// assert_eq!(b.shape().unwrap(), (120, 160));
/// assert!(Blocks { width: 10, height: 4, factor: 4 }.shape().is_err());
/// ```
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Blocks {
    /// Image width, pixels.
    pub width: usize,
    /// Image height, pixels.
    pub height: usize,
    /// Block side, pixels (>= 1, divides `width` and `height`).
    pub factor: usize,
}

impl Blocks {
    /// `(rows, columns)` of blocks, or an error naming `factor` if it does not divide the size.
    pub fn shape(&self) -> Result<(usize, usize)> {
        let f = self.factor;
        if f == 0 || !self.width.is_multiple_of(f) || !self.height.is_multiple_of(f) {
            return Err(Error::InvalidParameter {
                arg: "factor",
                value: f as f64,
                expected: "a whole number >= 1 that divides the image's width and height",
            });
        }
        Ok((self.height / f, self.width / f))
    }
}

/// The numerator and denominator of the bias step (the B step), per pixel
/// `num = m sum_i v_i (h_i . f - beta_i)`, `den = m sum_i v_i alpha_i`, averaged over the
/// blocks of `blocks` (the block mean `D` of the window `U G D`: the caller filters the
/// block images, and `b = G*num / G*den` is the exact minimiser over the bias),
///
/// with `h_i = S_i P mu_i`, `beta_i = (P mu_i)' S_i (Q mu_i)`, `alpha_i = (P mu_i)' S_i (P mu_i)`.
/// `features` are `(C, N)` planes, `memberships` `(K, N)` planes, `mask` `(N,)` with
/// `N = width * height`, `biased` one flag per channel. Returns `(num, den)`, each
/// `(height / factor, width / factor)` row-major. Thread-count independent.
///
/// ```
/// use rangefuse_core::segment::{bias_terms, Blocks, MixtureTerms};
/// let t = MixtureTerms::diagonal_grey(&[0.5], &[0.01], &[1.0]);
/// // A pixel of 0.6 in a class of mean 0.5: the pixel alone asks for b = 1.2.
/// let one = Blocks { width: 1, height: 1, factor: 1 };
/// let (num, den) = bias_terms(&[0.6], &[1.0], &[1], &t, &[true], one, None).unwrap();
/// assert!((num[0] / den[0] - 1.2).abs() < 1e-5);
/// // Four pixels in one 2 x 2 block: their mean.
/// let b = Blocks { width: 2, height: 2, factor: 2 };
/// let f = [0.6f32, 0.6, 0.4, 0.4];
/// let (num, den) = bias_terms(&f, &[1.0; 4], &[1; 4], &t, &[true], b, None).unwrap();
/// assert!(num.len() == 1 && (num[0] / den[0] - 1.0).abs() < 1e-5);
/// ```
pub fn bias_terms(
    features: &[f32],
    memberships: &[f32],
    mask: &[u8],
    terms: &MixtureTerms,
    biased: &[bool],
    blocks: Blocks,
    num_threads: Option<usize>,
) -> Result<(Vec<f32>, Vec<f32>)> {
    terms.validate()?;
    check_biased(biased, terms.channels)?;
    let (k, c) = (terms.classes, terms.channels);
    let n = mask.len();
    let (w, f) = (blocks.width, blocks.factor);
    if blocks.width * blocks.height != n {
        return Err(Error::ShapeMismatch {
            arg: "mask",
            expected: format!("width * height = {} values", blocks.width * blocks.height),
            got: format!("{n} values"),
        });
    }
    let (rows, cols) = blocks.shape()?;
    check_lengths(
        &[
            ("features", features.len(), n * c, "(C, N)"),
            ("memberships", memberships.len(), n * k, "(K, N)"),
        ],
        n,
        c,
        k,
    )?;
    let d = Derived::new(terms, biased);
    let (h, beta, alpha) = (to_f32(&d.h), to_f32(&d.beta), to_f32(&d.alpha));
    let mut num = vec![0.0f32; rows * cols];
    let mut den = vec![0.0f32; rows * cols];
    let inv_area = 1.0 / (f * f) as f32;
    run_in_pool(num_threads, || {
        if cols == 0 {
            return;
        }
        num.par_chunks_mut(cols).zip(den.par_chunks_mut(cols)).enumerate().for_each(
            |(row, (num, den))| {
                let (mut a, mut b, mut t) = (vec![0.0f32; w], vec![0.0f32; w], vec![0.0f32; w]);
                for y in row * f..(row + 1) * f {
                    let start = y * w;
                    a.fill(0.0);
                    b.fill(0.0);
                    for i in 0..k {
                        t.fill(-beta[i]);
                        for dd in 0..c {
                            let hd = h[i * c + dd];
                            if hd != 0.0 {
                                let fd = &features[dd * n + start..dd * n + start + w];
                                for (x, &q) in t.iter_mut().zip(fd) {
                                    *x += hd * q;
                                }
                            }
                        }
                        let vi = &memberships[i * n + start..i * n + start + w];
                        let al = alpha[i];
                        for (((aa, bb), &x), &v) in a.iter_mut().zip(b.iter_mut()).zip(&t).zip(vi) {
                            *aa += v * x;
                            *bb += v * al;
                        }
                    }
                    let m = &mask[start..start + w];
                    for (((nu, de), (pa, pb)), pm) in num
                        .iter_mut()
                        .zip(den.iter_mut())
                        .zip(a.chunks_exact(f).zip(b.chunks_exact(f)))
                        .zip(m.chunks_exact(f))
                    {
                        for ((&x, &y), &q) in pa.iter().zip(pb).zip(pm) {
                            if q != 0 {
                                *nu += x;
                                *de += y;
                            }
                        }
                    }
                }
                for (x, y) in num.iter_mut().zip(den.iter_mut()) {
                    *x *= inv_area;
                    *y *= inv_area;
                }
            },
        )
    })?;
    Ok((num, den))
}
