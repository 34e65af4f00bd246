//! Per-pixel arithmetic of the RGB-D segmentation: a local Gaussian mixture with a smooth
//! multiplicative bias field under the convex (log-sum) relaxation, with an edge-weighted
//! regulariser (section 2.2 of the terrain paper, Singh et al. 2015; the closed forms are in
//! `../shared/notes/gmm-segmentation.md`, sections 1-3).
//!
//! The Gaussian filters of the model (shared by all classes) run outside, in OpenCV; what is
//! left is the arithmetic over the classes at each pixel, fused here into two passes over the
//! image, in `f32` with `f64` sums:
//!
//! * [`membership_sweep`]: the energy of the current state, the V-step (the softmax that the
//!   log-sum lemma, eq. (3)-(4) with the typo of eq. (3) corrected, gives as the exact minimiser
//!   over the simplex) and the sufficient statistics of the weight, mean and covariance steps
//!   under the new memberships;
//! * [`bias_terms`]: the numerator and denominator of the bias step, averaged over the blocks
//!   of the window's downsampling, which the caller filters (`b = G*num / G*den`);
//!
//! and, for the start, [`nearest_centres`] (the k-means labels of every pixel) and
//! [`membership_stats`] (the statistics of given, e.g. hard, memberships).
//!
//! Notation (per pixel `x`, class `i`, channels `c, d`): features `f(x)` (`C` channels, of
//! which the *biased* ones are multiplied by the bias `b`), `Gb = G*b` and `Gb2 = G*b^2`, the
//! class precision `S_i` (the inverse covariance), `P` the projector on the biased channels and
//! `Q = I - P`. The local data term of the note's section 3,
//! `d_i = sum_y G(y - x) (f - M(y) mu_i)' S_i (f - M(y) mu_i) / 2 + log_norm_i` with
//! `M(y) = b(y) P + Q`, is evaluated in the cancellation-free form
//! `d_i = 0.5 [r' S_i r + (Gb2 - Gb^2) alpha_i] + log_norm_i`, `r = f - (Gb P + Q) mu_i`,
//! `alpha_i = (P mu_i)' S_i (P mu_i)` and `log_norm_i = 0.5 log det(2 pi Sigma_i) - log w_i`
//! (expanding the square instead loses the class's few nats in float32 when a precision is
//! large: a depth channel's is).
//!
//! Layouts: images are row-major and flattened; multi-channel ones are planes, the features
//! `(C, N)` and the memberships and the coupling `(K, N)`, so that every loop runs over
//! contiguous pixels and vectorises (the pixel-major `(N, K)` layout of the first version spent
//! a third of the sweep transposing and in scalar loops). Every reduction runs over fixed
//! chunks of [`REDUCE_CHUNK`] pixels combined in order, so the sums do not depend on the thread
//! count.

use rayon::prelude::*;

use crate::error::{Error, Result};
use crate::pool::{run_in_pool, REDUCE_CHUNK};

/// The per-class terms of the local data term, for `classes` classes over `channels` channels.
///
/// All vectors are class-major: `precision[i * C * C + c * C + d]`, `means[i * C + c]`. With
/// `diagonal` set, only the diagonal of each precision is read (a diagonal covariance).
///
/// ```
/// use rangefuse_core::segment::MixtureTerms;
/// // One grey channel, biased; two classes with means 0.3 and 0.6, variances 0.01.
/// let t = MixtureTerms::diagonal_grey(&[0.3, 0.6], &[0.01, 0.01], &[0.5, 0.5]);
/// assert_eq!((t.classes, t.channels), (2, 1));
/// assert!(t.validate().is_ok());
/// ```
#[derive(Debug, Clone, PartialEq)]
pub struct MixtureTerms {
    /// Number of classes `K`, >= 1.
    pub classes: usize,
    /// Number of channels `C`, >= 1.
    pub channels: usize,
    /// Read only the diagonal of each precision matrix.
    pub diagonal: bool,
    /// `S_i`, the inverse covariance of each class, `K * C * C` values (row-major blocks).
    pub precision: Vec<f64>,
    /// `mu_i`, the class means of the bias-free image, `K * C` values.
    pub means: Vec<f64>,
    /// `0.5 log det(2 pi Sigma_i) - log w_i`, nats, `K` values.
    pub log_norm: Vec<f64>,
}

impl MixtureTerms {
    /// The terms of a one-channel (grey, biased) mixture with the given means, variances and
    /// weights, one value per class (a convenience for tests and examples).
    ///
    /// ```
    /// use rangefuse_core::segment::MixtureTerms;
    /// let t = MixtureTerms::diagonal_grey(&[0.5], &[0.04], &[1.0]);
    /// assert!((t.precision[0] - 25.0).abs() < 1e-12);
    /// ```
    pub fn diagonal_grey(means: &[f64], variances: &[f64], weights: &[f64]) -> Self {
        let k = means.len();
        let at = |v: &[f64], i: usize| v.get(i).copied().unwrap_or(f64::NAN);
        Self {
            classes: k,
            channels: 1,
            diagonal: true,
            precision: (0..k).map(|i| 1.0 / at(variances, i)).collect(),
            means: means.to_vec(),
            log_norm: (0..k)
                .map(|i| {
                    0.5 * (2.0 * std::f64::consts::PI * at(variances, i)).ln() - at(weights, i).ln()
                })
                .collect(),
        }
    }

    /// Checks the lengths and that every term is finite.
    ///
    /// ```
    /// use rangefuse_core::segment::MixtureTerms;
    /// let mut t = MixtureTerms::diagonal_grey(&[0.5], &[0.04], &[1.0]);
    /// t.log_norm[0] = f64::NAN;
    /// assert!(t.validate().is_err());
    /// ```
    pub fn validate(&self) -> Result<()> {
        let (k, c) = (self.classes, self.channels);
        if k == 0 {
            return Err(Error::InvalidParameter {
                arg: "n_classes",
                value: 0.0,
                expected: "a whole number >= 1",
            });
        }
        if c == 0 {
            return Err(Error::ShapeMismatch {
                arg: "features",
                expected: "at least one channel".into(),
                got: "0 channels".into(),
            });
        }
        let lengths: [(&'static str, usize, usize); 3] = [
            ("terms.precision", self.precision.len(), k * c * c),
            ("terms.means", self.means.len(), k * c),
            ("terms.log_norm", self.log_norm.len(), k),
        ];
        for (arg, got, expected) in lengths {
            if got != expected {
                return Err(Error::ShapeMismatch {
                    arg,
                    expected: format!("{expected} values"),
                    got: format!("{got} values"),
                });
            }
        }
        let all: [(&'static str, &Vec<f64>); 3] = [
            ("terms.precision", &self.precision),
            ("terms.means", &self.means),
            ("terms.log_norm", &self.log_norm),
        ];
        for (arg, values) in all {
            if let Some(index) = values.iter().position(|v| !v.is_finite()) {
                return Err(Error::NonFinite { arg, index });
            }
        }
        Ok(())
    }
}

/// The images one sweep reads, all row-major over the same `N` pixels; the multi-channel ones
/// as planes (`(C, N)` or `(K, N)`: all of plane 0, then all of plane 1, ...), so that every
/// loop over the pixels runs over contiguous memory.
///
/// ```
/// use rangefuse_core::segment::SweepInputs;
/// let f = [0.3f32, 0.6];
/// let ones = [1.0f32; 2];
/// let mask = [1u8; 2];
/// let v = [1.0f32, 0.0, 0.0, 1.0]; // class 0 plane, then class 1 plane
/// let c = [0.0f32; 4];
/// let input = SweepInputs {
///     features: &f, gb: &ones, gb2: &ones, mask: &mask, memberships: &v, coupling: &c, coupling_scale: None,
/// };
/// assert_eq!(input.pixels(), 2);
/// ```
#[derive(Debug, Clone, Copy)]
pub struct SweepInputs<'a> {
    /// `f`, `(C, N)` channel planes: `features[c * N + x]` is channel `c` at pixel `x`.
    pub features: &'a [f32],
    /// `G*b`, the filtered bias, `(N,)`.
    pub gb: &'a [f32],
    /// `G*(b^2)`, `(N,)`.
    pub gb2: &'a [f32],
    /// 1 where the pixel takes part, 0 where it is excluded (no depth reading, outside a
    /// region of interest), `(N,)`. Excluded pixels get memberships 0.
    pub mask: &'a [u8],
    /// The current memberships `v`, `(K, N)` class planes, each pixel on the simplex (0 at
    /// excluded pixels).
    pub memberships: &'a [f32],
    /// The regulariser's coupling at the current memberships, `(K, N)` class planes, before
    /// `coupling_scale`: with `c_i(x) = coupling_scale(x) coupling_i(x)`, the V-step adds
    /// `lambda c_i` to the logits and the energy gets `-lambda/2 sum v_i c_i` (plus a constant
    /// the caller adds). For the symmetric edge term `c_i = 2 s (k*(s v_i))`, `s = sqrt(e)`.
    pub coupling: &'a [f32],
    /// The per-pixel factor of the coupling, `(N,)` (`2 s` for the symmetric edge term);
    /// `None` means 1.
    pub coupling_scale: Option<&'a [f32]>,
}

impl SweepInputs<'_> {
    /// The number of pixels `N` (the length of `gb`).
    pub fn pixels(&self) -> usize {
        self.gb.len()
    }

    fn validate(&self, terms: &MixtureTerms) -> Result<()> {
        let n = self.pixels();
        let (k, c) = (terms.classes, terms.channels);
        let lengths: [(&'static str, usize, usize, &'static str); 5] = [
            ("features", self.features.len(), n * c, "(C, N)"),
            ("gb2", self.gb2.len(), n, "(N,)"),
            ("mask", self.mask.len(), n, "(N,)"),
            ("memberships", self.memberships.len(), n * k, "(K, N)"),
            ("coupling", self.coupling.len(), n * k, "(K, N)"),
        ];
        if let Some(sc) = self.coupling_scale {
            if sc.len() != n {
                return Err(Error::ShapeMismatch {
                    arg: "coupling_scale",
                    expected: format!("(N,) = {n} values"),
                    got: format!("{} values", sc.len()),
                });
            }
        }
        check_lengths(&lengths, n, c, k)
    }
}

fn check_lengths(
    lengths: &[(&'static str, usize, usize, &'static str)],
    n: usize,
    c: usize,
    k: usize,
) -> Result<()> {
    for &(arg, got, expected, shape) in lengths {
        if got != expected {
            return Err(Error::ShapeMismatch {
                arg,
                expected: format!("{shape} = {expected} values (N = {n}, C = {c}, K = {k})"),
                got: format!("{got} values"),
            });
        }
    }
    Ok(())
}

/// The sums over the pixels, weighted by the new memberships, from which the weight, mean and
/// covariance steps follow in closed form (note, section 3). Class-major, `f64`.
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

    fn add(mut self, other: &Self) -> Self {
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
    fn accumulate(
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

/// What one [`membership_sweep`] returns.
#[derive(Debug, Clone, PartialEq)]
pub struct SweepResult {
    /// The new memberships `v'`, `(K, N)` class planes: the softmax of the logits
    /// `log w_i - d_i + lambda c_i` at each included pixel, 0 at excluded ones.
    pub memberships: Vec<f32>,
    /// At the *input* memberships: `sum_x sum_i v_i (d_i + log_norm_i)`, nats (the data term
    /// of eq. (13), the bias inside `d_i`). The entropy term of the input memberships is the
    /// previous sweep's [`SweepResult::new_entropy`] (0 for hard memberships).
    pub cost_sum: f64,
    /// `sum_x sum_i v'_i log v'_i` of the *new* memberships, nats (computed from the logits,
    /// without a logarithm per class).
    pub new_entropy: f64,
    /// At the input memberships: `sum_x sum_i v_i c_i` (the caller's regulariser energy is a
    /// constant minus half of it).
    pub coupling_sum: f64,
    /// The statistics of the new memberships `v'`.
    pub stats: SufficientStats,
    /// Included pixels whose hard label (the arg-max) changed from the input memberships.
    pub labels_changed: u64,
}

/// One V-step of the alternating minimisation (eq. (15) of the terrain paper), fused with the
/// energy of the current state and the statistics of the parameter steps.
///
/// `biased` flags the channels the bias multiplies (`C` values). Runs in a pool of
/// `num_threads` threads (or the caller's pool); the result does not depend on the thread
/// count.
///
/// ```
/// use rangefuse_core::segment::{membership_sweep, MixtureTerms, SweepInputs};
/// // Two grey pixels, two classes with means 0.3 and 0.6: each pixel goes to its class.
/// let t = MixtureTerms::diagonal_grey(&[0.3, 0.6], &[0.005, 0.005], &[0.5, 0.5]);
/// let f = [0.31f32, 0.58];
/// let ones = [1.0f32; 2];
/// let mask = [1u8; 2];
/// let v = [0.5f32; 4];
/// let c = [0.0f32; 4];
/// let input = SweepInputs {
///     features: &f, gb: &ones, gb2: &ones, mask: &mask, memberships: &v, coupling: &c, coupling_scale: None,
/// };
/// let out = membership_sweep(&input, &t, &[true], 0.0, None).unwrap();
/// // Planes: v'[class 0] = out[0..2], v'[class 1] = out[2..4].
/// assert!(out.memberships[0] > 0.99 && out.memberships[3] > 0.99);
/// assert!((out.stats.weight[0] + out.stats.weight[1] - 2.0).abs() < 1e-6);
/// ```
pub fn membership_sweep(
    input: &SweepInputs<'_>,
    terms: &MixtureTerms,
    biased: &[bool],
    lambda: f64,
    num_threads: Option<usize>,
) -> Result<SweepResult> {
    terms.validate()?;
    input.validate(terms)?;
    check_biased(biased, terms.channels)?;
    if !(lambda.is_finite() && lambda >= 0.0) {
        return Err(Error::InvalidParameter {
            arg: "lambda",
            value: lambda,
            expected: "finite and >= 0",
        });
    }
    let n = input.pixels();
    let k = terms.classes;
    let kern = Kernel::new(terms, biased, lambda as f32);
    let mut out = vec![0.0f32; n * k];
    let chunks = plane_chunks(&mut out, n);
    let partials: Vec<Partial> = run_in_pool(num_threads, || {
        chunks
            .into_par_iter()
            .enumerate()
            .map(|(chunk, mut dst)| kern.sweep_chunk(input, chunk * REDUCE_CHUNK, &mut dst))
            .collect()
    })?;
    let mut total = Partial::new(k, terms.channels);
    for p in &partials {
        total.data += p.data;
        total.entropy += p.entropy;
        total.coupling += p.coupling;
        total.changed += p.changed;
        total.stats = total.stats.add(&p.stats);
    }
    Ok(SweepResult {
        memberships: out,
        cost_sum: total.data,
        new_entropy: total.entropy,
        coupling_sum: total.coupling,
        stats: total.stats,
        labels_changed: total.changed,
    })
}

/// The planes of `out` (`out.len() / n` planes of `n` values) cut into chunks of
/// [`REDUCE_CHUNK`] pixels: entry `j` holds chunk `j` of every plane.
fn plane_chunks(out: &mut [f32], n: usize) -> Vec<Vec<&mut [f32]>> {
    let mut per_chunk: Vec<Vec<&mut [f32]>> =
        (0..n.div_ceil(REDUCE_CHUNK)).map(|_| Vec::new()).collect();
    if n == 0 {
        return per_chunk;
    }
    for plane in out.chunks_mut(n) {
        for (slot, part) in per_chunk.iter_mut().zip(plane.chunks_mut(REDUCE_CHUNK)) {
            slot.push(part);
        }
    }
    per_chunk
}

/// The images [`membership_stats`] reads; the layouts of [`SweepInputs`].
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
/// start), over the included pixels: the sums [`membership_sweep`] returns for its new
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

/// The numerator and denominator of the bias step (note, section 2 (B) and 3), per pixel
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

fn check_biased(biased: &[bool], channels: usize) -> Result<()> {
    if biased.len() != channels {
        return Err(Error::ShapeMismatch {
            arg: "biased",
            expected: format!("{channels} flags (one per channel)"),
            got: format!("{} flags", biased.len()),
        });
    }
    Ok(())
}

/// Per-class products of the precision and the split means, in `f64`: `h_i = S P mu_i`,
/// `alpha_i = (P mu_i)' S (P mu_i)`, `beta_i = (P mu_i)' S (Q mu_i)`.
struct Derived {
    h: Vec<f64>,
    alpha: Vec<f64>,
    beta: Vec<f64>,
}

impl Derived {
    fn new(t: &MixtureTerms, biased: &[bool]) -> Self {
        let (k, c) = (t.classes, t.channels);
        let mut out = Self { h: vec![0.0; k * c], alpha: vec![0.0; k], beta: vec![0.0; k] };
        for i in 0..k {
            let s = &t.precision[i * c * c..(i + 1) * c * c];
            let mu = &t.means[i * c..(i + 1) * c];
            let entry = |d: usize, e: usize| {
                if t.diagonal && d != e {
                    0.0
                } else {
                    s[d * c + e]
                }
            };
            for d in 0..c {
                for e in 0..c {
                    let (pd, pe) = (biased[d], biased[e]);
                    let se = entry(d, e);
                    if pe {
                        out.h[i * c + d] += se * mu[e];
                    }
                    if pd && pe {
                        out.alpha[i] += mu[d] * se * mu[e];
                    }
                    if pd && !pe {
                        out.beta[i] += mu[d] * se * mu[e];
                    }
                }
            }
        }
        out
    }
}

/// Per-chunk partial sums.
struct Partial {
    data: f64,
    entropy: f64,
    coupling: f64,
    changed: u64,
    stats: SufficientStats,
}

impl Partial {
    fn new(k: usize, c: usize) -> Self {
        Self {
            data: 0.0,
            entropy: 0.0,
            coupling: 0.0,
            changed: 0,
            stats: SufficientStats::zeros(k, c),
        }
    }
}

/// The terms converted once to `f32`, and the settings of a sweep.
struct Kernel {
    k: usize,
    c: usize,
    diagonal: bool,
    precision: Vec<f32>,
    means: Vec<f32>,
    alpha: Vec<f32>,
    log_norm: Vec<f32>,
    biased: Vec<bool>,
    lambda: f32,
}

fn to_f32(v: &[f64]) -> Vec<f32> {
    v.iter().map(|&x| x as f32).collect()
}

impl Kernel {
    fn new(t: &MixtureTerms, biased: &[bool], lambda: f32) -> Self {
        Self {
            k: t.classes,
            c: t.channels,
            diagonal: t.diagonal,
            precision: to_f32(&t.precision),
            means: to_f32(&t.means),
            alpha: to_f32(&Derived::new(t, biased).alpha),
            log_norm: to_f32(&t.log_norm),
            biased: biased.to_vec(),
            lambda,
        }
    }

    /// `d_i + log_norm_i` at one pixel (the negative log of the class's local likelihood times
    /// its weight), nats: the scalar reference of [`Kernel::costs`].
    #[cfg(test)]
    fn cost(&self, i: usize, f: &[f32], gb: f32, gb2: f32) -> f32 {
        let c = self.c;
        let mu = &self.means[i * c..(i + 1) * c];
        let s = &self.precision[i * c * c..(i + 1) * c * c];
        let r: Vec<f32> =
            (0..c).map(|d| f[d] - if self.biased[d] { gb } else { 1.0 } * mu[d]).collect();
        let mut quad = 0.0f32;
        for d in 0..c {
            for e in 0..c {
                if !self.diagonal || d == e {
                    quad += r[d] * s[d * c + e] * r[e];
                }
            }
        }
        0.5 * (quad + (gb2 - gb * gb) * self.alpha[i]) + self.log_norm[i]
    }

    /// The costs `d_i + log_norm_i` of class `i` over a chunk (`fs[d]` the chunk of channel
    /// `d`), `varb = Gb2 - Gb^2`, written to `out` (vectorisable loops over the pixels); `r`
    /// is scratch of `C * len` values.
    fn costs(
        &self,
        i: usize,
        fs: &[&[f32]],
        gb: &[f32],
        varb: &[f32],
        r: &mut [f32],
        out: &mut [f32],
    ) {
        let (c, len) = (self.c, out.len());
        let alpha = self.alpha[i];
        for (o, &vb) in out.iter_mut().zip(varb) {
            *o = vb * alpha;
        }
        let s = &self.precision[i * c * c..(i + 1) * c * c];
        if self.diagonal {
            // One pass per channel, the residual not stored.
            for (d, &fd) in fs.iter().enumerate() {
                let (mu, sdd) = (self.means[i * c + d], s[d * c + d]);
                if self.biased[d] {
                    for ((o, &f), &g) in out.iter_mut().zip(fd).zip(gb) {
                        let x = f - g * mu;
                        *o += sdd * x * x;
                    }
                } else {
                    for (o, &f) in out.iter_mut().zip(fd) {
                        let x = f - mu;
                        *o += sdd * x * x;
                    }
                }
            }
            let ln = self.log_norm[i];
            for o in out.iter_mut() {
                *o = 0.5 * *o + ln;
            }
            return;
        }
        for (d, &fd) in fs.iter().enumerate() {
            let mu = self.means[i * c + d];
            let rd = &mut r[d * len..(d + 1) * len];
            if self.biased[d] {
                for ((x, &f), &g) in rd.iter_mut().zip(fd).zip(gb) {
                    *x = f - g * mu;
                }
            } else {
                for (x, &f) in rd.iter_mut().zip(fd) {
                    *x = f - mu;
                }
            }
            let sdd = s[d * c + d];
            for (o, &x) in out.iter_mut().zip(rd.iter()) {
                *o += sdd * x * x;
            }
        }
        if !self.diagonal {
            for d in 0..c {
                for e in (d + 1)..c {
                    // S is symmetric: the two off-diagonal entries at once.
                    let sde = s[d * c + e] + s[e * c + d];
                    let (rd, re) = (&r[d * len..(d + 1) * len], &r[e * len..(e + 1) * len]);
                    for ((o, &x), &y) in out.iter_mut().zip(rd).zip(re) {
                        *o += sde * x * y;
                    }
                }
            }
        }
        let ln = self.log_norm[i];
        for o in out.iter_mut() {
            *o = 0.5 * *o + ln;
        }
    }

    /// One chunk of pixels `start..start + len`; `dst[i]` is the chunk of class `i`'s plane
    /// of the new memberships. Every loop runs over the pixels of one plane (contiguous).
    fn sweep_chunk(
        &self,
        input: &SweepInputs<'_>,
        start: usize,
        dst: &mut [&mut [f32]],
    ) -> Partial {
        let (k, c) = (self.k, self.c);
        let n = input.pixels();
        let len = dst.first().map_or(0, |p| p.len());
        let end = start + len;
        let mut p = Partial::new(k, c);
        let fs: Vec<&[f32]> = (0..c).map(|d| &input.features[d * n + start..d * n + end]).collect();
        let vs: Vec<&[f32]> =
            (0..k).map(|i| &input.memberships[i * n + start..i * n + end]).collect();
        // All ones where included, 0 where excluded: `keep` ANDs a value with it (branch-free,
        // and an excluded pixel's inf or NaN becomes 0, which a product by 0 would not).
        let m: Vec<u32> =
            input.mask[start..end].iter().map(|&b| u32::from(b != 0) * u32::MAX).collect();
        let (gb, gb2) = (&input.gb[start..end], &input.gb2[start..end]);
        let varb: Vec<f32> = gb.iter().zip(gb2).map(|(&g, &g2)| (g2 - g * g).max(0.0)).collect();
        let mut r = vec![0.0f32; c * len];
        let mut cost = vec![0.0f32; len];
        let mut ci = vec![0.0f32; len];
        let mut t = vec![0.0f32; len];
        let ones = if input.coupling_scale.is_none() { vec![1.0f32; len] } else { Vec::new() };
        let lam = self.lambda;
        let (mut data, mut coupling) = (0.0f64, 0.0f64);
        for i in 0..k {
            self.costs(i, &fs, gb, &varb, &mut r, &mut cost);
            let cp = &input.coupling[i * n + start..i * n + end];
            let sc: &[f32] = match input.coupling_scale {
                Some(sc) => &sc[start..end],
                None => &ones,
            };
            // The logits, and the data and coupling terms of the input memberships (an excluded
            // pixel adds nothing: `keep`, not a product, since its cost may be inf).
            let vi = vs[i];
            for ((((((l, td), tc), &x), &s), &co), (&v, &mj)) in dst[i]
                .iter_mut()
                .zip(t.iter_mut())
                .zip(ci.iter_mut())
                .zip(cp)
                .zip(sc)
                .zip(&cost)
                .zip(vi.iter().zip(&m))
            {
                let cx = s * x;
                *l = lam * cx - co;
                *td = keep(v * co, mj);
                *tc = keep(v * cx, mj);
            }
            data += sum(&t);
            coupling += sum(&ci);
        }
        p.data = data;
        p.coupling = coupling;
        // Softmax over the classes (eq. (4)'s minimiser), the largest logit subtracted first.
        let mut best = dst[0].to_vec();
        for l in dst.iter().skip(1) {
            for (b, &x) in best.iter_mut().zip(l.iter()) {
                *b = b.max(x);
            }
        }
        let mut z = vec![0.0f32; len];
        let mut zl = vec![0.0f32; len];
        for l in dst.iter_mut() {
            for (((l, &b), zj), zlj) in l.iter_mut().zip(&best).zip(z.iter_mut()).zip(zl.iter_mut())
            {
                let x = *l - b;
                let e = exp_nonpositive(x);
                *zj += e;
                *zlj += e * x;
                *l = e;
            }
        }
        // log v'_i = (l_i - best) - ln z, so sum v' log v' = zl / z - ln z; z >= 1 (the
        // leading class contributes e^0).
        for (((o, zj), &zlj), &mj) in t.iter_mut().zip(z.iter_mut()).zip(&zl).zip(&m) {
            let zz = zj.max(1.0);
            *o = keep(zlj / zz - ln_positive(zz), mj);
            *zj = keep(1.0 / zz, mj);
        }
        p.entropy = sum(&t);
        for l in dst.iter_mut() {
            for (e, &inv) in l.iter_mut().zip(&z) {
                *e *= inv;
            }
        }
        // Label changes: the arg-max (the first of equal values) of the input and of the new
        // memberships.
        p.changed = {
            let (mut ov, mut oi) = (vs[0].to_vec(), vec![0.0f32; len]);
            let (nv, ni) = (&mut best, &mut t);
            nv.copy_from_slice(&dst[0][..]);
            ni.fill(0.0);
            for i in 1..k {
                let fi = i as f32;
                for ((b, bi), &x) in ov.iter_mut().zip(oi.iter_mut()).zip(vs[i]) {
                    let gt = f32::from(u8::from(x > *b));
                    *bi += gt * (fi - *bi);
                    *b = b.max(x);
                }
                for ((b, bi), &x) in nv.iter_mut().zip(ni.iter_mut()).zip(dst[i].iter()) {
                    let gt = f32::from(u8::from(x > *b));
                    *bi += gt * (fi - *bi);
                    *b = b.max(x);
                }
            }
            let n_changed: u32 =
                oi.iter().zip(ni.iter()).zip(&m).map(|((a, b), &mj)| u32::from(a != b) & mj).sum();
            u64::from(n_changed)
        };
        // Statistics of the new memberships.
        let w: Vec<&[f32]> = dst.iter().map(|x| &x[..]).collect();
        p.stats.accumulate(&w, &fs, gb, gb2, &self.biased, self.diagonal);
        p
    }
}

/// `x` where `mask` is all ones, +0 where it is 0.
#[inline]
fn keep(x: f32, mask: u32) -> f32 {
    f32::from_bits(x.to_bits() & mask)
}

/// `sum a_j b_j c_j` over a chunk, in sixteen `f32` lanes, then `f64`.
fn dot3(a: &[f32], b: &[f32], c: &[f32]) -> f64 {
    let mut acc = [0.0f32; LANES];
    let n = a.len().min(b.len()).min(c.len()) / LANES * LANES;
    for ((x, y), z) in
        a[..n].chunks_exact(LANES).zip(b[..n].chunks_exact(LANES)).zip(c[..n].chunks_exact(LANES))
    {
        for l in 0..LANES {
            acc[l] += x[l] * y[l] * z[l];
        }
    }
    let mut total: f64 = acc.iter().map(|&x| f64::from(x)).sum();
    for ((x, y), z) in a[n..].iter().zip(&b[n..]).zip(&c[n..]) {
        total += f64::from(x * y * z);
    }
    total
}

/// `sum a_j b_j` over a chunk, in sixteen `f32` lanes, then `f64`.
fn dot(a: &[f32], b: &[f32]) -> f64 {
    let mut acc = [0.0f32; LANES];
    let n = a.len().min(b.len()) / LANES * LANES;
    for (x, y) in a[..n].chunks_exact(LANES).zip(b[..n].chunks_exact(LANES)) {
        for l in 0..LANES {
            acc[l] += x[l] * y[l];
        }
    }
    let mut total: f64 = acc.iter().map(|&x| f64::from(x)).sum();
    for (x, y) in a[n..].iter().zip(&b[n..]) {
        total += f64::from(x * y);
    }
    total
}

/// Sixteen running `f32` sums, folded in a fixed order (vectorisable, and the same result for
/// any thread count since chunks are fixed).
const LANES: usize = 16;

/// `sum a_j` over a chunk, in sixteen `f32` lanes, then `f64`.
fn sum(a: &[f32]) -> f64 {
    let mut acc = [0.0f32; LANES];
    let n = a.len() / LANES * LANES;
    for x in a[..n].chunks_exact(LANES) {
        for l in 0..LANES {
            acc[l] += x[l];
        }
    }
    let mut total: f64 = acc.iter().map(|&x| f64::from(x)).sum();
    for x in &a[n..] {
        total += f64::from(*x);
    }
    total
}

/// `ln(x)` for a normal positive `x` in `f32`, to about 1e-7 absolute error for `x` near 1
/// and 2e-7 relative elsewhere: `x = 2^e m` with `m` in `[sqrt(1/2), sqrt(2))`, and
/// `ln m = 2 atanh(s)`, `s = (m - 1) / (m + 1)`, `|s| <= 0.172`, by its series to `s^9`
/// (remainder below 1e-9). Branch-free, so the loop over the pixels vectorises (the softmax's
/// entropy takes one logarithm per pixel).
#[inline]
fn ln_positive(x: f32) -> f32 {
    let bits = x.to_bits();
    let e = ((bits >> 23) & 0xff) as i32 - 127;
    let m = f32::from_bits((bits & 0x007f_ffff) | 0x3f80_0000);
    let big = m > std::f32::consts::SQRT_2;
    let m = if big { 0.5 * m } else { m };
    let e = if big { e + 1 } else { e };
    let s = (m - 1.0) / (m + 1.0);
    let s2 = s * s;
    let series =
        s * (2.0 + s2 * (2.0 / 3.0 + s2 * (2.0 / 5.0 + s2 * (2.0 / 7.0 + s2 * (2.0 / 9.0)))));
    e as f32 * std::f32::consts::LN_2 + series
}

/// Below this logit gap a class's membership is exactly 0 (`e^-60 = 8.7e-27` next to the
/// leading class's 1). Keeping such values would make the products of the statistics
/// subnormal, which costs a microcode assist per operation on x86 (measured here: 3-10x slower
/// sweeps).
const EXP_CUTOFF: f32 = -60.0;

/// `exp(x)` for `x <= 0` in `f32`, to about 3e-7 relative error, and exactly 0 below
/// [`EXP_CUTOFF`]: `2^n e^y` with `n` the nearest integer of `x / ln 2`, `y = x - n ln 2` by
/// Cody and Waite's two-part reduction (so `|y| <= 0.35` is exact to f32 rounding) and a
/// degree-6 Taylor polynomial of `e^y` (remainder below 1.3e-7). Branch-free, so the loop over
/// the pixels vectorises; the softmax spends most of its time here.
#[inline]
fn exp_nonpositive(x: f32) -> f32 {
    // ln 2 split so that n * LN2_HI is exact for |n| < 2^15.
    const LN2_HI: f32 = 0.693_359_4;
    const LN2_LO: f32 = -2.121_944_4e-4;
    let keep = x >= EXP_CUTOFF; // false for NaN too
    let xc = x.max(EXP_CUTOFF);
    // Round half down by truncation (xc <= 0): no call to `roundf` on targets without SSE4.1.
    let ni = (xc * std::f32::consts::LOG2_E - 0.5) as i32;
    let n = ni as f32;
    let y = (xc - n * LN2_HI) - n * LN2_LO;
    let p = 1.0
        + y * (1.0
            + y * (0.5
                + y * (1.0 / 6.0 + y * (1.0 / 24.0 + y * (1.0 / 120.0 + y * (1.0 / 720.0))))));
    // n is in [-87, 0]: a normal power of two.
    let e = p * f32::from_bits(((ni + 127) as u32) << 23);
    if keep {
        e
    } else {
        0.0
    }
}

#[cfg(test)]
#[allow(clippy::unwrap_used, clippy::needless_range_loop)]
mod tests {
    use super::*;

    /// A deterministic pseudo-random sequence in [0, 1) (no rand in the unit tests).
    fn lcg(n: usize, seed: u64) -> Vec<f32> {
        let mut s = seed.wrapping_mul(6364136223846793005).wrapping_add(1442695040888963407);
        (0..n)
            .map(|_| {
                s = s.wrapping_mul(6364136223846793005).wrapping_add(1442695040888963407);
                ((s >> 40) as f32) / (1u64 << 24) as f32
            })
            .collect()
    }

    /// Full-covariance terms of a `c`-channel mixture, from means, covariances and weights,
    /// with the channels in `biased` multiplied by the bias.
    fn terms_full(
        means: &[Vec<f64>],
        covs: &[Vec<f64>],
        weights: &[f64],
        biased: &[bool],
        diagonal: bool,
    ) -> MixtureTerms {
        let k = means.len();
        let c = means[0].len();
        let _ = biased; // the kernels take the flags separately
        let mut t = MixtureTerms {
            classes: k,
            channels: c,
            diagonal,
            precision: vec![],
            means: vec![],
            log_norm: vec![],
        };
        for i in 0..k {
            let sigma = nalgebra::DMatrix::from_row_slice(c, c, &covs[i]);
            let s = sigma.clone().try_inverse().expect("invertible test covariance");
            t.precision.extend(s.transpose().iter());
            t.means.extend_from_slice(&means[i]);
            let det = (sigma * (2.0 * std::f64::consts::PI)).determinant();
            t.log_norm.push(0.5 * det.ln() - weights[i].ln());
        }
        t
    }

    #[test]
    fn cost_matches_the_direct_local_gaussian() {
        // With Gb = b and Gb2 = b^2 (a constant bias), d_i is the negative log-density of
        // N(M mu_i, Sigma_i) at f, minus log w_i.
        let means = vec![vec![0.4, 0.5, 2.0], vec![0.7, 0.2, 1.0]];
        let covs = vec![
            vec![0.02, 0.005, 0.001, 0.005, 0.03, 0.0, 0.001, 0.0, 0.1],
            vec![0.01, 0.0, 0.0, 0.0, 0.02, 0.0, 0.0, 0.0, 0.05],
        ];
        let biased = [true, true, false];
        let t = terms_full(&means, &covs, &[0.3, 0.7], &biased, false);
        let kern = Kernel::new(&t, &biased, 0.0);
        let f = [0.5f32, 0.45, 1.7];
        let b = 1.3f64;
        for i in 0..2 {
            let sigma = nalgebra::DMatrix::from_row_slice(3, 3, &covs[i]);
            let s = sigma.clone().try_inverse().unwrap();
            let m = nalgebra::DVector::from_fn(3, |d, _| {
                if biased[d] {
                    b * means[i][d]
                } else {
                    means[i][d]
                }
            });
            let r = nalgebra::DVector::from_fn(3, |d, _| f64::from(f[d])) - m;
            let det = (sigma * (2.0 * std::f64::consts::PI)).determinant();
            let w = [0.3, 0.7][i];
            let direct = 0.5 * r.dot(&(&s * &r)) + 0.5 * det.ln() - f64::ln(w);
            let got = kern.cost(i, &f, b as f32, (b * b) as f32);
            assert!((f64::from(got) - direct).abs() < 1e-4, "class {i}: {got} vs {direct}");
        }
    }

    #[test]
    fn softmax_is_the_exact_minimiser_and_energy_is_the_relaxed_one() {
        // Lemma 1 (eq. (3) with log alpha): at the softmax, sum v (d + log v) equals
        // -log sum exp(-d), and any other point of the simplex is higher.
        let t =
            MixtureTerms::diagonal_grey(&[0.2, 0.5, 0.8], &[0.02, 0.03, 0.01], &[0.2, 0.5, 0.3]);
        let f = [0.45f32];
        let one = [1.0f32];
        let mask = [1u8];
        let zero = [0.0f32; 3];
        let uniform = [1.0f32 / 3.0; 3];
        let input = SweepInputs {
            features: &f,
            gb: &one,
            gb2: &one,
            mask: &mask,
            memberships: &uniform,
            coupling: &zero,
            coupling_scale: None,
        };
        let first = membership_sweep(&input, &t, &[true], 0.0, None).unwrap();
        let v = first.memberships.clone();
        let input2 = SweepInputs { memberships: &v, ..input };
        let second = membership_sweep(&input2, &t, &[true], 0.0, None).unwrap();
        let kern = Kernel::new(&t, &[true], 0.0);
        let lse = -(0..3).map(|i| (-f64::from(kern.cost(i, &f, 1.0, 1.0))).exp()).sum::<f64>().ln();
        let uniform_entropy = -(3.0f64).ln();
        let e_first = first.cost_sum + uniform_entropy;
        let e_second = second.cost_sum + first.new_entropy;
        assert!((e_second - lse).abs() < 1e-5, "{e_second} vs {lse}");
        assert!(e_first > e_second);
        assert!((second.new_entropy - first.new_entropy).abs() < 1e-6);
        // The sweep at the optimum returns the same memberships.
        for (a, b) in second.memberships.iter().zip(&v) {
            assert!((a - b).abs() < 1e-6);
        }
    }

    #[test]
    fn statistics_are_the_weighted_sums() {
        let n = 5000;
        let c = 2;
        let f: Vec<f32> = lcg(n * c, 3);
        let gb: Vec<f32> = lcg(n, 4).iter().map(|x| 0.8 + 0.4 * x).collect();
        let gb2: Vec<f32> = gb.iter().map(|x| x * x * 1.01).collect();
        let mask: Vec<u8> = (0..n).map(|i| u8::from(i % 7 != 0)).collect();
        let v0 = vec![0.5f32; n * 2];
        let cpl = vec![0.0f32; n * 2];
        let biased = [true, false];
        let t = terms_full(
            &[vec![0.3, 0.4], vec![0.7, 0.6]],
            &[vec![0.02, 0.004, 0.004, 0.03], vec![0.03, 0.0, 0.0, 0.02]],
            &[0.5, 0.5],
            &biased,
            false,
        );
        let input = SweepInputs {
            features: &f,
            gb: &gb,
            gb2: &gb2,
            mask: &mask,
            memberships: &v0,
            coupling: &cpl,
            coupling_scale: None,
        };
        let out = membership_sweep(&input, &t, &biased, 0.0, Some(1)).unwrap();
        let v = &out.memberships;
        let mut w = [0.0f64; 2];
        let mut fa = [0.0f64; 8];
        let mut ff = [0.0f64; 8];
        // Planes: channel d of pixel x at d * n + x, class i at i * n + x.
        for x in 0..n {
            if mask[x] == 0 {
                assert!(v[x] == 0.0 && v[n + x] == 0.0);
                continue;
            }
            assert!((v[x] + v[n + x] - 1.0).abs() < 1e-6);
            for i in 0..2 {
                let vi = f64::from(v[i * n + x]);
                w[i] += vi;
                for d in 0..2 {
                    for e in 0..2 {
                        let ae = if biased[e] { f64::from(gb[x]) } else { 1.0 };
                        fa[i * 4 + d * 2 + e] += vi * f64::from(f[d * n + x]) * ae;
                        ff[i * 4 + d * 2 + e] +=
                            vi * f64::from(f[d * n + x]) * f64::from(f[e * n + x]);
                    }
                }
            }
        }
        for i in 0..2 {
            assert!((out.stats.weight[i] - w[i]).abs() < 1e-6 * n as f64);
        }
        for j in 0..8 {
            assert!((out.stats.f_a[j] - fa[j]).abs() < 1e-4, "f_a[{j}]");
            assert!((out.stats.f_f[j] - ff[j]).abs() < 1e-4, "f_f[{j}]");
        }
        // The same sums from the memberships alone (the start's statistics), in any pool.
        let given = StatsInputs { features: &f, gb: &gb, gb2: &gb2, mask: &mask, memberships: v };
        for threads in [1, 2, 3] {
            let again = membership_stats(&given, 2, &biased, false, Some(threads)).unwrap();
            assert_eq!(again, out.stats);
        }
    }

    #[test]
    fn coupling_pulls_towards_the_neighbours_class() {
        let t = MixtureTerms::diagonal_grey(&[0.3, 0.6], &[0.01, 0.01], &[0.5, 0.5]);
        let f = [0.44f32]; // slightly closer to class 0
        let one = [1.0f32];
        let mask = [1u8];
        let v = [0.5f32, 0.5];
        let cpl = [0.0f32, 1.0]; // the neighbours belong to class 1
        let input = SweepInputs {
            features: &f,
            gb: &one,
            gb2: &one,
            mask: &mask,
            memberships: &v,
            coupling: &cpl,
            coupling_scale: None,
        };
        let free = membership_sweep(&input, &t, &[true], 0.0, None).unwrap();
        let pulled = membership_sweep(&input, &t, &[true], 2.0, None).unwrap();
        assert!(free.memberships[0] > 0.5 && pulled.memberships[1] > 0.5);
        assert!((pulled.coupling_sum - 0.5).abs() < 1e-6);
    }

    #[test]
    fn results_do_not_depend_on_the_thread_count() {
        let n = 40_000;
        let f = lcg(n * 3, 7);
        let gb: Vec<f32> = lcg(n, 8).iter().map(|x| 0.9 + 0.2 * x).collect();
        let gb2: Vec<f32> = gb.iter().map(|x| x * x).collect();
        let mask = vec![1u8; n];
        let v = lcg(n * 2, 9);
        let cpl = lcg(n * 2, 10);
        let biased = [true, true, false];
        let t = terms_full(
            &[vec![0.3, 0.4, 0.5], vec![0.7, 0.6, 0.2]],
            &vec![vec![0.02, 0.0, 0.0, 0.0, 0.03, 0.0, 0.0, 0.0, 0.05]; 2],
            &[0.4, 0.6],
            &biased,
            true,
        );
        let input = SweepInputs {
            features: &f,
            gb: &gb,
            gb2: &gb2,
            mask: &mask,
            memberships: &v,
            coupling: &cpl,
            coupling_scale: None,
        };
        let one = membership_sweep(&input, &t, &biased, 0.5, Some(1)).unwrap();
        let two = membership_sweep(&input, &t, &biased, 0.5, Some(2)).unwrap();
        let three = membership_sweep(&input, &t, &biased, 0.5, Some(3)).unwrap();
        assert_eq!(one, two);
        assert_eq!(one, three);
        for factor in [1, 4] {
            let blocks = Blocks { width: 200, height: 200, factor };
            let b1 = bias_terms(&f, &v, &mask, &t, &biased, blocks, Some(1)).unwrap();
            let b2 = bias_terms(&f, &v, &mask, &t, &biased, blocks, Some(2)).unwrap();
            assert_eq!(b1, b2);
        }
        let cen = [0.2, 0.5, 0.1, 0.8, 0.4, 0.6, 0.5, 0.5, 0.5];
        let l1 = nearest_centres(&f, &mask, &cen, Some(1)).unwrap();
        assert_eq!(l1, nearest_centres(&f, &mask, &cen, Some(3)).unwrap());
    }

    #[test]
    fn bias_terms_give_the_least_squares_gain() {
        // One class, f = 1.5 mu on every biased channel: b = 1.5 whatever the precision.
        let biased = [true, true, false];
        let t = terms_full(
            &[vec![0.4, 0.2, 3.0]],
            &[vec![0.02, 0.01, 0.0, 0.01, 0.03, 0.0, 0.0, 0.0, 0.5]],
            &[1.0],
            &biased,
            false,
        );
        let f = [0.6f32, 0.3, 3.0];
        let one = Blocks { width: 1, height: 1, factor: 1 };
        let (num, den) = bias_terms(&f, &[1.0], &[1], &t, &biased, one, None).unwrap();
        assert!((num[0] / den[0] - 1.5).abs() < 1e-4, "{}", num[0] / den[0]);
        let (num, den) = bias_terms(&f, &[1.0], &[0], &t, &biased, one, None).unwrap();
        assert_eq!((num[0], den[0]), (0.0, 0.0));
    }

    #[test]
    fn bias_terms_of_blocks_are_the_block_means() {
        // 12 x 8 pixels in 4 x 4 blocks, two classes over (r, g, depth), some pixels excluded.
        let (w, h, k) = (12usize, 8usize, 2usize);
        let n = w * h;
        let biased = [true, true, false];
        let t = terms_full(
            &[vec![0.3, 0.4, 1.0], vec![0.7, 0.6, 2.0]],
            &vec![vec![0.02, 0.004, 0.0, 0.004, 0.03, 0.0, 0.0, 0.0, 0.5]; 2],
            &[0.4, 0.6],
            &biased,
            false,
        );
        let f = lcg(n * 3, 21);
        let mut v = lcg(n * k, 22);
        for x in 0..n {
            let s = v[x] + v[n + x];
            v[x] /= s;
            v[n + x] /= s;
        }
        let mask: Vec<u8> = (0..n).map(|x| u8::from(x % 5 != 0)).collect();
        let px = Blocks { width: w, height: h, factor: 1 };
        let (num1, den1) = bias_terms(&f, &v, &mask, &t, &biased, px, None).unwrap();
        let blocks = Blocks { width: w, height: h, factor: 4 };
        let (num4, den4) = bias_terms(&f, &v, &mask, &t, &biased, blocks, None).unwrap();
        assert_eq!((num4.len(), blocks.shape().unwrap()), (6, (2, 3)));
        for (by, bx) in (0..2).flat_map(|a| (0..3).map(move |b| (a, b))) {
            let (mut sn, mut sd) = (0.0f64, 0.0f64);
            for y in by * 4..by * 4 + 4 {
                for x in bx * 4..bx * 4 + 4 {
                    sn += f64::from(num1[y * w + x]);
                    sd += f64::from(den1[y * w + x]);
                }
            }
            let j = by * 3 + bx;
            assert!((f64::from(num4[j]) - sn / 16.0).abs() < 1e-4 * (1.0 + sn.abs()));
            assert!((f64::from(den4[j]) - sd / 16.0).abs() < 1e-4 * (1.0 + sd.abs()));
        }
        assert!(matches!(
            bias_terms(&f, &v, &mask, &t, &biased, Blocks { width: w, height: h, factor: 3 }, None),
            Err(Error::InvalidParameter { arg: "factor", .. })
        ));
        assert!(matches!(
            bias_terms(&f, &v, &mask, &t, &biased, Blocks { width: w, height: 4, factor: 1 }, None),
            Err(Error::ShapeMismatch { arg: "mask", .. })
        ));
    }

    #[test]
    fn nearest_centres_match_the_brute_force() {
        let n = 5000;
        let c = 3;
        let pts = lcg(n * c, 31);
        let mask: Vec<u8> = (0..n).map(|x| u8::from(x % 11 != 3)).collect();
        let cen = [0.2, 0.2, 0.2, 0.8, 0.5, 0.1, 0.4, 0.9, 0.6, 0.5, 0.5, 0.5];
        let lab = nearest_centres(&pts, &mask, &cen, Some(2)).unwrap();
        for x in 0..n {
            if mask[x] == 0 {
                assert_eq!(lab[x], -1);
                continue;
            }
            let d: Vec<f64> = (0..4)
                .map(|j| (0..c).map(|d| (f64::from(pts[d * n + x]) - cen[j * c + d]).powi(2)).sum())
                .collect();
            let best = d.iter().copied().fold(f64::INFINITY, f64::min);
            // The chosen centre is the nearest up to f32 rounding.
            assert!(d[lab[x] as usize] <= best + 1e-6, "pixel {x}");
        }
        assert!(matches!(
            nearest_centres(&pts, &mask, &cen[..11], None),
            Err(Error::ShapeMismatch { arg: "centres", .. })
        ));
        assert!(matches!(
            nearest_centres(&pts[..10], &mask, &cen, None),
            Err(Error::ShapeMismatch { arg: "points", .. })
        ));
        assert!(matches!(
            nearest_centres(&pts, &mask, &[f64::NAN, 0.0, 0.0], None),
            Err(Error::NonFinite { arg: "centres", index: 0 })
        ));
    }

    #[test]
    fn fast_ln_is_accurate() {
        for i in 0..=20_000 {
            let x = 1.0 + i as f32 * 0.0031; // the softmax's z is in [1, K]
            let (got, want) = (ln_positive(x), f64::from(x).ln());
            assert!((f64::from(got) - want).abs() < 2e-7 * want.max(1.0), "ln({x}): {got}");
        }
        let (r, s) = (std::f32::consts::FRAC_1_SQRT_2, std::f32::consts::SQRT_2);
        for x in [1e-30f32, 1e-3, 0.37, r * 0.9999, r * 1.0001, s * 0.9999, s * 1.0001, 3.0e20] {
            let (got, want) = (ln_positive(x), f64::from(x).ln());
            assert!((f64::from(got) - want).abs() < 2e-7 * want.abs().max(1.0), "ln({x}): {got}");
        }
        assert_eq!(ln_positive(1.0), 0.0);
    }

    #[test]
    fn fast_exp_is_accurate() {
        for i in 0..=13_000 {
            let x = -(i as f32) * 0.0045;
            let (got, want) = (exp_nonpositive(x), f64::from(x).exp());
            assert!(((f64::from(got) - want) / want).abs() < 4e-7, "exp({x}): {got} vs {want}");
        }
        assert_eq!(exp_nonpositive(0.0), 1.0);
        assert_eq!(exp_nonpositive(-60.5), 0.0);
        assert_eq!(exp_nonpositive(f32::NEG_INFINITY), 0.0);
        assert_eq!(exp_nonpositive(f32::NAN), 0.0);
    }

    #[test]
    fn coupling_scale_multiplies_the_coupling() {
        let t = MixtureTerms::diagonal_grey(&[0.3, 0.6], &[0.01, 0.01], &[0.5, 0.5]);
        let f = [0.44f32];
        let one = [1.0f32];
        let mask = [1u8];
        let v = [0.5f32, 0.5];
        let half = [0.0f32, 0.5];
        let full = [0.0f32, 1.0];
        let two = [2.0f32];
        let a = SweepInputs {
            features: &f,
            gb: &one,
            gb2: &one,
            mask: &mask,
            memberships: &v,
            coupling: &half,
            coupling_scale: Some(&two),
        };
        let b = SweepInputs { coupling: &full, coupling_scale: None, ..a };
        let ra = membership_sweep(&a, &t, &[true], 1.5, None).unwrap();
        let rb = membership_sweep(&b, &t, &[true], 1.5, None).unwrap();
        assert_eq!(ra, rb);
        let bad = SweepInputs { coupling_scale: Some(&[]), ..a };
        assert!(matches!(
            membership_sweep(&bad, &t, &[true], 1.5, None),
            Err(Error::ShapeMismatch { arg: "coupling_scale", .. })
        ));
    }

    #[test]
    fn rejects_bad_input() {
        let t = MixtureTerms::diagonal_grey(&[0.3, 0.6], &[0.01, 0.01], &[0.5, 0.5]);
        let f = [0.3f32, 0.6];
        let one = [1.0f32; 2];
        let mask = [1u8; 2];
        let v = [0.5f32; 4];
        let input = SweepInputs {
            features: &f,
            gb: &one,
            gb2: &one,
            mask: &mask,
            memberships: &v,
            coupling: &v,
            coupling_scale: None,
        };
        let short = [0.5f32; 3];
        let bad = SweepInputs { memberships: &short, ..input };
        assert!(matches!(
            membership_sweep(&bad, &t, &[true], 0.0, None),
            Err(Error::ShapeMismatch { arg: "memberships", .. })
        ));
        assert!(matches!(
            membership_sweep(&input, &t, &[true, false], 0.0, None),
            Err(Error::ShapeMismatch { arg: "biased", .. })
        ));
        assert!(matches!(
            membership_sweep(&input, &t, &[true], f64::NAN, None),
            Err(Error::InvalidParameter { arg: "lambda", .. })
        ));
        let neg = MixtureTerms::diagonal_grey(&[0.3, 0.6], &[0.01, 0.01], &[0.5, -0.5]);
        let px = Blocks { width: 2, height: 1, factor: 1 };
        assert!(matches!(
            bias_terms(&f, &v, &mask, &t, &[true, true], px, None),
            Err(Error::ShapeMismatch { arg: "biased", .. })
        ));
        assert!(matches!(
            membership_sweep(&input, &neg, &[true], 0.0, None),
            Err(Error::NonFinite { arg: "terms.log_norm", index: 1 })
        ));
        assert!(matches!(
            bias_terms(&f, &short, &mask, &t, &[true], px, None),
            Err(Error::ShapeMismatch { arg: "memberships", .. })
        ));
        assert!(matches!(
            membership_sweep(&input, &t, &[true], 0.0, Some(0)),
            Err(Error::InvalidParameter { arg: "num_threads", .. })
        ));
    }

    #[test]
    fn empty_image_is_fine() {
        let t = MixtureTerms::diagonal_grey(&[0.3], &[0.01], &[1.0]);
        let input = SweepInputs {
            features: &[],
            gb: &[],
            gb2: &[],
            mask: &[],
            memberships: &[],
            coupling: &[],
            coupling_scale: None,
        };
        let out = membership_sweep(&input, &t, &[true], 0.0, None).unwrap();
        assert!(out.memberships.is_empty() && out.cost_sum == 0.0);
    }
}
