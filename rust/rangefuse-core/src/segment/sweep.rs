//! The V-step sweep: the energy of the current state, the softmax of the memberships and the
//! statistics of the new memberships, fused into one pass over the pixels.

use rayon::prelude::*;

use super::{check_biased, to_f32, Derived, MixtureTerms, SufficientStats, SweepInputs};
use crate::error::{Error, Result};
use crate::fastmath::{exp_nonpositive, keep, ln_positive, sum};
use crate::pool::{run_in_pool, REDUCE_CHUNK};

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
/// `REDUCE_CHUNK` pixels: entry `j` holds chunk `j` of every plane.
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
pub(super) struct Kernel {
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

impl Kernel {
    pub(super) fn new(t: &MixtureTerms, biased: &[bool], lambda: f32) -> Self {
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
    pub(super) fn cost(&self, i: usize, f: &[f32], gb: f32, gb2: f32) -> f32 {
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
