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
//! * [`bias_terms`]: the per-pixel numerator and denominator of the bias step, which the caller
//!   filters (`b = G*num / G*den`).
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
//! Layouts: images are row-major and flattened; the features are pixel-major `(N, C)`, the
//! memberships and the coupling `(N, K)`. Every reduction runs over fixed chunks of
//! [`REDUCE_CHUNK`] pixels combined in order, so the sums do not depend on the thread count.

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

/// The images one sweep reads, all row-major over the same `N` pixels.
///
/// ```
/// use rangefuse_core::segment::SweepInputs;
/// let f = [0.3f32, 0.6];
/// let ones = [1.0f32; 2];
/// let mask = [1u8; 2];
/// let v = [1.0f32, 0.0, 0.0, 1.0];
/// let c = [0.0f32; 4];
/// let input = SweepInputs {
///     features: &f, gb: &ones, gb2: &ones, mask: &mask, memberships: &v, coupling: &c, coupling_scale: None,
/// };
/// assert_eq!(input.pixels(), 2);
/// ```
#[derive(Debug, Clone, Copy)]
pub struct SweepInputs<'a> {
    /// `f`, `(N, C)` pixel-major: the channels of each pixel.
    pub features: &'a [f32],
    /// `G*b`, the filtered bias, `(N,)`.
    pub gb: &'a [f32],
    /// `G*(b^2)`, `(N,)`.
    pub gb2: &'a [f32],
    /// 1 where the pixel takes part, 0 where it is excluded (no depth reading, outside a
    /// region of interest), `(N,)`. Excluded pixels get memberships 0.
    pub mask: &'a [u8],
    /// The current memberships `v`, `(N, K)`, each row on the simplex (0 at excluded pixels).
    pub memberships: &'a [f32],
    /// The regulariser's coupling at the current memberships, `(N, K)`, before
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
            ("features", self.features.len(), n * c, "(N, C)"),
            ("gb2", self.gb2.len(), n, "(N,)"),
            ("mask", self.mask.len(), n, "(N,)"),
            ("memberships", self.memberships.len(), n * k, "(N, K)"),
            ("coupling", self.coupling.len(), n * k, "(N, K)"),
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
        for (arg, got, expected, shape) in lengths {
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
}

/// What one [`membership_sweep`] returns.
#[derive(Debug, Clone, PartialEq)]
pub struct SweepResult {
    /// The new memberships `v'`, `(N, K)` row-major: the softmax of the logits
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
    let partials: Vec<Partial> = run_in_pool(num_threads, || {
        out.par_chunks_mut(REDUCE_CHUNK * k)
            .enumerate()
            .map(|(chunk, dst)| kern.sweep_chunk(input, chunk * REDUCE_CHUNK, dst))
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

/// The per-pixel numerator and denominator of the bias step (note, section 2 (B) and 3):
/// `num = m sum_i v_i (h_i . f - beta_i)`, `den = m sum_i v_i alpha_i`, so that the exact
/// minimiser over the bias is `b = G*num / G*den`.
///
/// with `h_i = S_i P mu_i`, `beta_i = (P mu_i)' S_i (Q mu_i)`, `alpha_i = (P mu_i)' S_i (P mu_i)`.
/// `features` is `(N, C)`, `memberships` `(N, K)`, `mask` `(N,)`, `biased` one flag per
/// channel. Returns `(num, den)`, `N` values each.
///
/// ```
/// use rangefuse_core::segment::{bias_terms, MixtureTerms};
/// let t = MixtureTerms::diagonal_grey(&[0.5], &[0.01], &[1.0]);
/// // A pixel of 0.6 in a class of mean 0.5: the pixel alone asks for b = 1.2.
/// let (num, den) = bias_terms(&[0.6], &[1.0], &[1], &t, &[true], None).unwrap();
/// assert!((num[0] / den[0] - 1.2).abs() < 1e-5);
/// ```
pub fn bias_terms(
    features: &[f32],
    memberships: &[f32],
    mask: &[u8],
    terms: &MixtureTerms,
    biased: &[bool],
    num_threads: Option<usize>,
) -> Result<(Vec<f32>, Vec<f32>)> {
    terms.validate()?;
    check_biased(biased, terms.channels)?;
    let (k, c) = (terms.classes, terms.channels);
    let n = mask.len();
    for (arg, got, expected) in
        [("features", features.len(), n * c), ("memberships", memberships.len(), n * k)]
    {
        if got != expected {
            return Err(Error::ShapeMismatch {
                arg,
                expected: format!("{expected} values (N = {n}, C = {c}, K = {k})"),
                got: format!("{got} values"),
            });
        }
    }
    let d = Derived::new(terms, biased);
    let (h, beta, alpha) = (to_f32(&d.h), to_f32(&d.beta), to_f32(&d.alpha));
    let mut num = vec![0.0f32; n];
    let mut den = vec![0.0f32; n];
    run_in_pool(num_threads, || {
        num.par_chunks_mut(REDUCE_CHUNK).zip(den.par_chunks_mut(REDUCE_CHUNK)).enumerate().for_each(
            |(chunk, (num, den))| {
                let start = chunk * REDUCE_CHUNK;
                for (j, (nu, de)) in num.iter_mut().zip(den.iter_mut()).enumerate() {
                    let x = start + j;
                    if mask[x] == 0 {
                        continue;
                    }
                    let f = &features[x * c..(x + 1) * c];
                    let v = &memberships[x * k..(x + 1) * k];
                    let (mut a, mut b) = (0.0f32, 0.0f32);
                    for i in 0..k {
                        let hi = &h[i * c..(i + 1) * c];
                        let hf: f32 = hi.iter().zip(f).map(|(p, q)| p * q).sum();
                        a += v[i] * (hf - beta[i]);
                        b += v[i] * alpha[i];
                    }
                    *nu = a;
                    *de = b;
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

    /// The costs `d_i + log_norm_i` of class `i` over a chunk, features in structure-of-arrays
    /// form (`fs[d * len + j]`), `varb = Gb2 - Gb^2`, written to `out` (vectorisable loops
    /// over the pixels); `r` is scratch of `C * len` values.
    fn costs(
        &self,
        i: usize,
        fs: &[f32],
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
        for d in 0..c {
            let mu = self.means[i * c + d];
            let fd = &fs[d * len..(d + 1) * len];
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

    fn sweep_chunk(&self, input: &SweepInputs<'_>, start: usize, dst: &mut [f32]) -> Partial {
        let (k, c) = (self.k, self.c);
        let len = dst.len() / k;
        let end = start + len;
        let mut p = Partial::new(k, c);
        // Structure of arrays: [channel or class][pixel of the chunk].
        let mut fs = vec![0.0f32; c * len];
        let mut vs = vec![0.0f32; k * len];
        let mut logit = vec![0.0f32; k * len];
        let mut cost = vec![0.0f32; len];
        let m: Vec<f32> =
            input.mask[start..end].iter().map(|&b| f32::from(u8::from(b != 0))).collect();
        let scale: Vec<f32> = match input.coupling_scale {
            Some(sc) => sc[start..end].to_vec(),
            None => vec![1.0; len],
        };
        for (j, px) in input.features[start * c..end * c].chunks_exact(c).enumerate() {
            for (d, &x) in px.iter().enumerate() {
                fs[d * len + j] = x;
            }
        }
        for (j, px) in input.memberships[start * k..end * k].chunks_exact(k).enumerate() {
            for (i, &x) in px.iter().enumerate() {
                vs[i * len + j] = x;
            }
        }
        let cpl_in = &input.coupling[start * k..end * k];
        let (gb, gb2) = (&input.gb[start..end], &input.gb2[start..end]);
        let varb: Vec<f32> = gb.iter().zip(gb2).map(|(&g, &g2)| (g2 - g * g).max(0.0)).collect();
        let mut r = vec![0.0f32; c * len];
        let lam = self.lambda;
        let (mut data, mut coupling) = (Lanes::default(), Lanes::default());
        for i in 0..k {
            self.costs(i, &fs, gb, &varb, &mut r, &mut cost);
            let li = &mut logit[i * len..(i + 1) * len];
            let vi = &vs[i * len..(i + 1) * len];
            for j in 0..len {
                let ci = scale[j] * cpl_in[j * k + i];
                li[j] = lam * ci - cost[j];
                data.add(j, m[j] * vi[j] * cost[j]);
                coupling.add(j, m[j] * vi[j] * ci);
            }
        }
        p.data = data.total();
        p.coupling = coupling.total();
        // Softmax over the classes (eq. (4)'s minimiser), the largest logit subtracted first.
        let mut best = vec![f32::NEG_INFINITY; len];
        for i in 0..k {
            for (b, &l) in best.iter_mut().zip(&logit[i * len..(i + 1) * len]) {
                *b = b.max(l);
            }
        }
        let mut z = vec![0.0f32; len];
        let mut zl = vec![0.0f32; len];
        for i in 0..k {
            let li = &mut logit[i * len..(i + 1) * len];
            for (((l, &b), zj), zlj) in
                li.iter_mut().zip(&best).zip(z.iter_mut()).zip(zl.iter_mut())
            {
                let x = *l - b;
                let e = exp_nonpositive(x);
                *zj += e;
                *zlj += e * x;
                *l = e;
            }
        }
        let mut entropy = 0.0f64;
        for j in 0..len {
            if m[j] == 0.0 {
                z[j] = f32::INFINITY; // memberships 0
                continue;
            }
            // log v'_i = (l_i - best) - ln z, so sum v' log v' = zl / z - ln z.
            entropy += f64::from(zl[j] / z[j] - z[j].ln());
            z[j] = 1.0 / z[j];
        }
        p.entropy = entropy;
        // New memberships (SoA in `logit`), then back to (N, K) with the label changes.
        for i in 0..k {
            for (e, &inv) in logit[i * len..(i + 1) * len].iter_mut().zip(&z) {
                *e = if inv.is_finite() { *e * inv } else { 0.0 };
            }
        }
        for (j, out) in dst.chunks_exact_mut(k).enumerate() {
            let (mut old_best, mut new_best) = (0usize, 0usize);
            for (i, o) in out.iter_mut().enumerate() {
                *o = logit[i * len + j];
                if vs[i * len + j] > vs[old_best * len + j] {
                    old_best = i;
                }
                if *o > logit[new_best * len + j] {
                    new_best = i;
                }
            }
            if m[j] != 0.0 && old_best != new_best {
                p.changed += 1;
            }
        }
        // Statistics of the new memberships.
        let s = &mut p.stats;
        let cc = c * c;
        let mut wf = vec![0.0f32; len];
        for i in 0..k {
            let w = &logit[i * len..(i + 1) * len];
            s.weight[i] = sum(w);
            s.weight_gb[i] = dot(w, gb);
            s.weight_gb2[i] = dot(w, gb2);
            for d in 0..c {
                let fd = &fs[d * len..(d + 1) * len];
                for ((o, &a), &b) in wf.iter_mut().zip(w).zip(fd) {
                    *o = a * b;
                }
                let range: Vec<usize> = if self.diagonal { vec![d] } else { (0..c).collect() };
                for e in range {
                    let fe = &fs[e * len..(e + 1) * len];
                    s.f_a[i * cc + d * c + e] =
                        if self.biased[e] { dot(&wf, gb) } else { sum(&wf) };
                    s.f_f[i * cc + d * c + e] = dot(&wf, fe);
                }
            }
        }
        p
    }
}

/// Sixteen running `f32` sums folded in a fixed order (vectorisable, and the same result for
/// any thread count since chunks are fixed).
#[derive(Default)]
struct Lanes([f32; LANES]);

const LANES: usize = 16;

impl Lanes {
    #[inline]
    fn add(&mut self, j: usize, x: f32) {
        self.0[j % LANES] += x;
    }

    fn total(&self) -> f64 {
        self.0.iter().map(|&x| f64::from(x)).sum()
    }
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
        for x in 0..n {
            if mask[x] == 0 {
                assert!(v[2 * x] == 0.0 && v[2 * x + 1] == 0.0);
                continue;
            }
            assert!((v[2 * x] + v[2 * x + 1] - 1.0).abs() < 1e-6);
            for i in 0..2 {
                let vi = f64::from(v[2 * x + i]);
                w[i] += vi;
                for d in 0..2 {
                    for e in 0..2 {
                        let ae = if biased[e] { f64::from(gb[x]) } else { 1.0 };
                        fa[i * 4 + d * 2 + e] += vi * f64::from(f[x * 2 + d]) * ae;
                        ff[i * 4 + d * 2 + e] +=
                            vi * f64::from(f[x * 2 + d]) * f64::from(f[x * 2 + e]);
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
        let b1 = bias_terms(&f, &v, &mask, &t, &biased, Some(1)).unwrap();
        let b2 = bias_terms(&f, &v, &mask, &t, &biased, Some(2)).unwrap();
        assert_eq!(b1, b2);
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
        let (num, den) = bias_terms(&f, &[1.0], &[1], &t, &biased, None).unwrap();
        assert!((num[0] / den[0] - 1.5).abs() < 1e-4, "{}", num[0] / den[0]);
        let (num, den) = bias_terms(&f, &[1.0], &[0], &t, &biased, None).unwrap();
        assert_eq!((num[0], den[0]), (0.0, 0.0));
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
        assert!(matches!(
            bias_terms(&f, &v, &mask, &t, &[true, true], None),
            Err(Error::ShapeMismatch { arg: "biased", .. })
        ));
        assert!(matches!(
            membership_sweep(&input, &neg, &[true], 0.0, None),
            Err(Error::NonFinite { arg: "terms.log_norm", index: 1 })
        ));
        assert!(matches!(
            bias_terms(&f, &short, &mask, &t, &[true], None),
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
