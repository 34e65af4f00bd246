//! Unit tests of the segmentation kernels.
#![allow(clippy::unwrap_used, clippy::needless_range_loop)]

use super::sweep::Kernel;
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
        let m =
            nalgebra::DVector::from_fn(
                3,
                |d, _| {
                    if biased[d] {
                        b * means[i][d]
                    } else {
                        means[i][d]
                    }
                },
            );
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
    let t = MixtureTerms::diagonal_grey(&[0.2, 0.5, 0.8], &[0.02, 0.03, 0.01], &[0.2, 0.5, 0.3]);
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
                    ff[i * 4 + d * 2 + e] += vi * f64::from(f[d * n + x]) * f64::from(f[e * n + x]);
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
