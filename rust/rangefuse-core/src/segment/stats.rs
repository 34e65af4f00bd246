//! The sufficient statistics of the parameter steps (`docs/segmentation_model.rst`), summed over
//! fixed chunks of pixels in order.

use rayon::prelude::*;

use super::check_lengths;
use crate::error::{Error, Result};
use crate::fastmath::{dot, dot3, sum};
use crate::pool::{run_in_pool, REDUCE_CHUNK};

/// The sums over the pixels, weighted by the new memberships, from which the weight, mean and
/// covariance steps follow in closed form. Class-major, `f64`.
///
/// With `a_c(x) = Gb(x)` on a biased channel and 1 on the others:
/// `weight[i] = sum v_i`, `weight_gb[i] = sum v_i Gb`, `weight_gb2[i] = sum v_i Gb2`,
/// `f_a[i][d][c] = sum v_i f_d a_c` and `f_f[i][c][d] = sum v_i f_c f_d` (only the diagonals
/// when the covariance is diagonal).
///
/// ```
/// use rangefuse_core::segment::SufficientStats;
/// let s = SufficientStats::zeros(2, 3);
/// assert_eq!(s.f_a.len(), 2 * 3 * 3);
/// ```
#[derive(Debug, Clone, PartialEq)]
pub struct SufficientStats {
    /// `K`.
    pub classes: usize,
    /// `C`.
    pub channels: usize,
    /// `sum v_i`, `K` values.
    pub weight: Vec<f64>,
    /// `sum v_i Gb`, `K` values.
    pub weight_gb: Vec<f64>,
    /// `sum v_i Gb2`, `K` values.
    pub weight_gb2: Vec<f64>,
    /// `sum v_i f_d a_c`, `K * C * C` values, index `i * C * C + d * C + c`.
    pub f_a: Vec<f64>,
    /// `sum v_i f_c f_d`, `K * C * C` values, index `i * C * C + c * C + d`.
    pub f_f: Vec<f64>,
}

impl SufficientStats {
    /// All sums 0.
    pub fn zeros(classes: usize, channels: usize) -> Self {
        let kcc = classes * channels * channels;
        Self {
            classes,
            channels,
            weight: vec![0.0; classes],
            weight_gb: vec![0.0; classes],
            weight_gb2: vec![0.0; classes],
            f_a: vec![0.0; kcc],
            f_f: vec![0.0; kcc],
        }
    }

    pub(super) fn add(mut self, other: &Self) -> Self {
        let pairs = [
            (&mut self.weight, &other.weight),
            (&mut self.weight_gb, &other.weight_gb),
            (&mut self.weight_gb2, &other.weight_gb2),
            (&mut self.f_a, &other.f_a),
            (&mut self.f_f, &other.f_f),
        ];
        for (a, b) in pairs {
            for (x, y) in a.iter_mut().zip(b) {
                *x += *y;
            }
        }
        self
    }

    /// Adds the sums of one chunk: `w[i]` the memberships of class `i`, `fs[d]` channel `d`.
    pub(super) fn accumulate(
        &mut self,
        w: &[&[f32]],
        fs: &[&[f32]],
        gb: &[f32],
        gb2: &[f32],
        biased: &[bool],
        diagonal: bool,
    ) {
        let c = self.channels;
        let cc = c * c;
        for (i, &wi) in w.iter().enumerate() {
            self.weight[i] += sum(wi);
            self.weight_gb[i] += dot(wi, gb);
            self.weight_gb2[i] += dot(wi, gb2);
            for d in 0..c {
                let (lo, hi) = if diagonal { (d, d + 1) } else { (0, c) };
                // sum v f_d a_e does not depend on e beyond a_e: once per kind.
                let fa_biased =
                    if biased[lo..hi].iter().any(|&b| b) { dot3(wi, fs[d], gb) } else { 0.0 };
                let fa_plain =
                    if biased[lo..hi].iter().any(|&b| !b) { dot(wi, fs[d]) } else { 0.0 };
                for e in lo..hi {
                    self.f_a[i * cc + d * c + e] += if biased[e] { fa_biased } else { fa_plain };
                    self.f_f[i * cc + d * c + e] += dot3(wi, fs[d], fs[e]);
                }
            }
        }
    }
}

/// The images [`membership_stats`] reads; the layouts of [`super::SweepInputs`].
///
/// ```
/// use rangefuse_core::segment::StatsInputs;
/// let (f, ones, mask, v) = ([0.3f32, 0.6], [1.0f32; 2], [1u8; 2], [1.0f32, 0.0, 0.0, 1.0]);
/// let input = StatsInputs { features: &f, gb: &ones, gb2: &ones, mask: &mask, memberships: &v };
/// assert_eq!(input.gb.len(), 2);
/// ```
#[derive(Debug, Clone, Copy)]
pub struct StatsInputs<'a> {
    /// `f`, `(C, N)` channel planes.
    pub features: &'a [f32],
    /// `G*b`, `(N,)`.
    pub gb: &'a [f32],
    /// `G*(b^2)`, `(N,)`.
    pub gb2: &'a [f32],
    /// 1 = included, `(N,)`; excluded pixels add nothing.
    pub mask: &'a [u8],
    /// `v`, `(K, N)` class planes.
    pub memberships: &'a [f32],
}

/// The [`SufficientStats`] of given memberships (e.g. the hard memberships of a k-means
/// start), over the included pixels: the sums [`super::membership_sweep`] returns for its new
/// memberships, in the same chunks and order.
///
/// `classes` is `K`; the number of channels is `biased.len()`; `diagonal` keeps only the
/// diagonal sums. Thread-count independent.
///
/// ```
/// use rangefuse_core::segment::{membership_stats, StatsInputs};
/// // Two pixels (0.2 and 0.6), one in each class.
/// let (f, ones, mask, v) = ([0.2f32, 0.6], [1.0f32; 2], [1u8; 2], [1.0f32, 0.0, 0.0, 1.0]);
/// let input = StatsInputs { features: &f, gb: &ones, gb2: &ones, mask: &mask, memberships: &v };
/// let s = membership_stats(&input, 2, &[true], true, None).unwrap();
/// assert_eq!(s.weight, vec![1.0, 1.0]);
/// assert!((s.f_a[1] - 0.6).abs() < 1e-6 && (s.f_f[0] - 0.04).abs() < 1e-6);
/// ```
pub fn membership_stats(
    input: &StatsInputs<'_>,
    classes: usize,
    biased: &[bool],
    diagonal: bool,
    num_threads: Option<usize>,
) -> Result<SufficientStats> {
    let (k, c) = (classes, biased.len());
    if k == 0 {
        return Err(Error::InvalidParameter {
            arg: "n_classes",
            value: 0.0,
            expected: "a whole number >= 1",
        });
    }
    let n = input.gb.len();
    check_lengths(
        &[
            ("features", input.features.len(), n * c, "(C, N)"),
            ("gb2", input.gb2.len(), n, "(N,)"),
            ("mask", input.mask.len(), n, "(N,)"),
            ("memberships", input.memberships.len(), n * k, "(K, N)"),
        ],
        n,
        c,
        k,
    )?;
    let partials: Vec<SufficientStats> = run_in_pool(num_threads, || {
        (0..n.div_ceil(REDUCE_CHUNK))
            .into_par_iter()
            .map(|chunk| {
                let (start, end) = (chunk * REDUCE_CHUNK, ((chunk + 1) * REDUCE_CHUNK).min(n));
                let mask = &input.mask[start..end];
                let fs: Vec<&[f32]> =
                    (0..c).map(|d| &input.features[d * n + start..d * n + end]).collect();
                let w: Vec<Vec<f32>> = (0..k)
                    .map(|i| {
                        let v = &input.memberships[i * n + start..i * n + end];
                        v.iter().zip(mask).map(|(&x, &m)| if m != 0 { x } else { 0.0 }).collect()
                    })
                    .collect();
                let wr: Vec<&[f32]> = w.iter().map(|x| x.as_slice()).collect();
                let mut s = SufficientStats::zeros(k, c);
                let (gb, gb2) = (&input.gb[start..end], &input.gb2[start..end]);
                s.accumulate(&wr, &fs, gb, gb2, biased, diagonal);
                s
            })
            .collect()
    })?;
    Ok(partials.iter().fold(SufficientStats::zeros(k, c), |a, b| a.add(b)))
}
