//! Branch-free `f32` helpers the kernels share: lane-parallel sums and dot products with an
//! `f64` result, a masked keep, and `ln` / `exp` approximations whose loops vectorise.

/// `x` where `mask` is all ones, +0 where it is 0.
#[inline]
pub(crate) fn keep(x: f32, mask: u32) -> f32 {
    f32::from_bits(x.to_bits() & mask)
}

/// `sum a_j b_j c_j` over a chunk, in sixteen `f32` lanes, then `f64`.
pub(crate) fn dot3(a: &[f32], b: &[f32], c: &[f32]) -> f64 {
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
pub(crate) fn dot(a: &[f32], b: &[f32]) -> f64 {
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
pub(crate) fn sum(a: &[f32]) -> f64 {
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
pub(crate) fn ln_positive(x: f32) -> f32 {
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
pub(crate) const EXP_CUTOFF: f32 = -60.0;

/// `exp(x)` for `x <= 0` in `f32`, to about 3e-7 relative error, and exactly 0 below
/// [`EXP_CUTOFF`]: `2^n e^y` with `n` the nearest integer of `x / ln 2`, `y = x - n ln 2` by
/// Cody and Waite's two-part reduction (so `|y| <= 0.35` is exact to f32 rounding) and a
/// degree-6 Taylor polynomial of `e^y` (remainder below 1.3e-7). Branch-free, so the loop over
/// the pixels vectorises; the softmax spends most of its time here.
#[inline]
pub(crate) fn exp_nonpositive(x: f32) -> f32 {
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
mod tests {
    use super::*;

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
}
