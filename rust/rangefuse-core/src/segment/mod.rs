//! Per-pixel arithmetic of the RGB-D segmentation: a local Gaussian mixture with a smooth
//! multiplicative bias field under the convex (log-sum) relaxation, with an edge-weighted
//! regulariser (section 2.2 of the terrain paper, Singh et al. 2015; the closed forms are in
//! `docs/segmentation_model.rst`).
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
//! `Q = I - P`. The local data term of the vector case,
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
//! chunks of [`crate::pool::REDUCE_CHUNK`] pixels combined in order, so the sums do not depend
//! on the thread count.
//!
//! The module's files: `sweep.rs` (the V-step sweep), `stats.rs` (the sufficient statistics),
//! `bias.rs` (the bias step's terms), `assign.rs` (the nearest centres of the start); the
//! branch-free float helpers the kernels share are in `fastmath.rs`.

mod assign;
mod bias;
mod stats;
mod sweep;
#[cfg(test)]
mod tests;

pub use assign::nearest_centres;
pub use bias::{bias_terms, Blocks};
pub use stats::{membership_stats, StatsInputs, SufficientStats};
pub use sweep::{membership_sweep, SweepResult};

use crate::error::{Error, Result};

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

fn to_f32(v: &[f64]) -> Vec<f32> {
    v.iter().map(|&x| x as f32).collect()
}
