//! The principal frame of a point set (PCA), and the initial alignment of two point sets from
//! their frames.
//!
//! This is the terrain paper's common reference frame (Singh, Venkatesh and Dutta, "Range Data
//! Fusion for Accurate Surface Generation from Heterogeneous Range Scanners", ICINCO 2015,
//! section 2.3): "the largest variance of the data is defined as first coordinate (i.e. first
//! principle component) and so on", and both range data sets are transformed into it before ICP.

use nalgebra::{
    Isometry3, Matrix3, Rotation3, SymmetricEigen, Translation3, UnitQuaternion, Vector3,
};
use rayon::prelude::*;

use crate::error::{Error, Result};
use crate::nn::{KdTree, NearestNeighbors};
use crate::points::{validate_points, Point3};
use crate::pool::{chunked_reduce, run_in_pool};
use crate::transform::transform_point;

/// The principal frame of a point set: its centroid and the eigenvectors of its covariance.
///
/// `axes` holds the principal axes as columns, in the input frame, ordered by decreasing
/// variance and right-handed (`det = +1`). `variances` are the eigenvalues of the covariance
/// `(1 / N) sum (p - c)(p - c)^T` (divided by `N`, so they equal the variance of the
/// coordinates in the frame, like `numpy.var`), in squared data units. `t_frame_input` maps
/// input points into the frame: `p_frame = axes^T (p - centroid)`.
///
/// The sign of each eigenvector is arbitrary; it is fixed by the data, so that the frame is
/// equivariant under rotations of the input: the first two axes point where the third central
/// moment of the projections is positive (a skewness sign, in the spirit of Bro, Acar and
/// Kolda, "Resolving the sign ambiguity in the singular value decomposition", J. Chemometrics
/// 22, 2008), and the third is their cross product. Where a skewness is zero to rounding (a
/// symmetric cloud) the axis's largest component is made positive instead, which is
/// deterministic but not equivariant. For collinear points the second and third axes are an
/// arbitrary (deterministic) orthonormal completion.
#[derive(Debug, Clone, PartialEq)]
pub struct PrincipalFrame {
    /// The mean of the points, in data units.
    pub centroid: Point3,
    /// The principal axes as the columns of a rotation matrix, in the input frame.
    pub axes: Matrix3<f64>,
    /// The variances along the axes, decreasing, in squared data units.
    pub variances: [f64; 3],
    /// The rigid transform that maps input points into the frame.
    pub t_frame_input: Isometry3<f64>,
}

/// The principal frame of `points` (at least 3 finite points, not all identical).
///
/// ```
/// use rangefuse_core::pca::principal_frame;
/// // An elongated cloud along y: the first axis is +-y, with variance 1.25 (of 0, 1, 2, 3 / 1).
/// let pts = [[0.0, 0.0, 0.0], [0.1, 1.0, 0.0], [0.0, 2.0, 0.1], [0.0, 3.0, 0.0]];
/// let f = principal_frame(&pts).unwrap();
/// assert!(f.axes[(1, 0)].abs() > 0.99);
/// assert!((f.variances[0] - 1.25).abs() < 0.01);
/// assert!((f.axes.determinant() - 1.0).abs() < 1e-12);
/// ```
pub fn principal_frame(points: &[Point3]) -> Result<PrincipalFrame> {
    principal_frame_named("points", points)
}

/// [`principal_frame`], naming the argument `arg` in errors.
pub fn principal_frame_named(arg: &'static str, points: &[Point3]) -> Result<PrincipalFrame> {
    validate_points(arg, points, 3)?;
    let n = points.len();
    let p0 = points[0];
    // The mean of offsets from the first point, then moments about the mean: the two-pass
    // scheme keeps precision for data far from the origin (georeferenced coordinates).
    let off = chunked_reduce(
        n,
        || [0.0; 3],
        |mut a, i| {
            for k in 0..3 {
                a[k] += points[i][k] - p0[k];
            }
            a
        },
        add3,
    );
    let inv_n = 1.0 / n as f64;
    let c = [p0[0] + off[0] * inv_n, p0[1] + off[1] * inv_n, p0[2] + off[2] * inv_n];
    let m = chunked_reduce(
        n,
        || [0.0; 6],
        |mut a, i| {
            let d = sub(&points[i], &c);
            a[0] += d[0] * d[0];
            a[1] += d[0] * d[1];
            a[2] += d[0] * d[2];
            a[3] += d[1] * d[1];
            a[4] += d[1] * d[2];
            a[5] += d[2] * d[2];
            a
        },
        |mut a, b| {
            for k in 0..6 {
                a[k] += b[k];
            }
            a
        },
    );
    let cov = Matrix3::new(m[0], m[1], m[2], m[1], m[3], m[4], m[2], m[4], m[5]) * inv_n;
    if !cov.iter().all(|v| v.is_finite()) {
        return Err(Error::Degenerate {
            arg,
            reason: "the coordinates are too large: their squared spread overflows f64".into(),
        });
    }
    let eig = SymmetricEigen::new(cov);
    let mut order = [0usize, 1, 2];
    order.sort_by(|&i, &j| eig.eigenvalues[j].total_cmp(&eig.eigenvalues[i]));
    let variances = order.map(|i| eig.eigenvalues[i].max(0.0));

    let scale = c.iter().fold(0.0f64, |s, v| s.max(v.abs()));
    let spread = variances[0].sqrt();
    if spread.is_nan() || spread <= 64.0 * f64::EPSILON * scale {
        return Err(Error::Degenerate {
            arg,
            reason: "all points are identical (to rounding), so they have no principal axes".into(),
        });
    }

    let mut a1 = eig.eigenvectors.column(order[0]).normalize();
    let mut a2 = eig.eigenvectors.column(order[1]).into_owned();
    // Re-orthonormalise: the eigen solver's vectors are orthogonal only to rounding.
    a2 = (a2 - a1 * a1.dot(&a2)).normalize();
    let moments = chunked_reduce(
        n,
        || [0.0; 2],
        |mut a, i| {
            let d = Vector3::from(sub(&points[i], &c));
            a[0] += d.dot(&a1).powi(3);
            a[1] += d.dot(&a2).powi(3);
            a
        },
        |a, b| [a[0] + b[0], a[1] + b[1]],
    );
    orient(&mut a1, moments[0] * inv_n, variances[0]);
    orient(&mut a2, moments[1] * inv_n, variances[1]);
    let a3 = a1.cross(&a2);
    let axes = Matrix3::from_columns(&[a1, a2, a3]);

    let r_frame_input =
        UnitQuaternion::from_rotation_matrix(&Rotation3::from_matrix_unchecked(axes.transpose()));
    let t = -(r_frame_input * Vector3::from(c));
    let t_frame_input = Isometry3::from_parts(Translation3::from(t), r_frame_input);
    Ok(PrincipalFrame { centroid: c, axes, variances, t_frame_input })
}

/// Flips `axis` so that the third central moment `m3` of the projections on it is positive,
/// or, where `m3` is zero to rounding, so that its largest component is positive.
fn orient(axis: &mut Vector3<f64>, m3: f64, variance: f64) {
    let sd = variance.sqrt();
    let negligible = m3.abs() <= 1e-9 * sd * sd * sd;
    let flip = if negligible {
        let k = axis.iamax();
        axis[k] < 0.0
    } else {
        m3 < 0.0
    };
    if flip {
        *axis = -*axis;
    }
}

fn add3(a: [f64; 3], b: [f64; 3]) -> [f64; 3] {
    [a[0] + b[0], a[1] + b[1], a[2] + b[2]]
}

fn sub(a: &Point3, b: &Point3) -> [f64; 3] {
    [a[0] - b[0], a[1] - b[1], a[2] - b[2]]
}

/// How many source points [`pca_align`] scores each candidate rotation with.
pub const PCA_ALIGN_SAMPLES: usize = 4096;

/// The result of [`pca_align_detailed`].
#[derive(Debug, Clone, PartialEq)]
pub struct PcaAlignment {
    /// Maps source points into the target frame.
    pub t_target_source: Isometry3<f64>,
    /// The median nearest-neighbour distance of the sampled source points to the target
    /// under each candidate, in data units. Candidate 0 keeps the axes of the two frames as
    /// they are; candidates 1, 2, 3 flip the signs of axes (2, 3), (1, 3) and (1, 2).
    pub candidate_residuals: [f64; 4],
    /// The index of the chosen candidate (the lowest residual; the lowest index on ties).
    pub chosen: usize,
}

/// An initial `t_target_source` that maps the principal frame of `source` onto that of
/// `target`.
///
/// See [`pca_align_detailed`] for how the sign ambiguity of the axes is resolved.
///
/// ```
/// use nalgebra::{Isometry3, Vector3};
/// use rangefuse_core::pca::pca_align;
/// use rangefuse_core::transform::transform_points;
/// let source: Vec<[f64; 3]> = (0..400)
///     .map(|i| {
///         let t = i as f64 / 400.0;
///         [4.0 * t, (7.0 * t).sin() + t * t, 0.3 * (13.0 * t).cos()]
///     })
///     .collect();
/// let t_true = Isometry3::new(Vector3::new(1.0, -2.0, 0.5), Vector3::new(0.3, 2.0, -0.4));
/// let target = transform_points(&t_true, &source);
/// let t = pca_align(&source, &target).unwrap();
/// assert!((t.inverse() * t_true).rotation.angle() < 1e-6);
/// ```
pub fn pca_align(source: &[Point3], target: &[Point3]) -> Result<Isometry3<f64>> {
    Ok(pca_align_detailed(source, target, None)?.t_target_source)
}

/// [`pca_align`] with the score of each candidate, run in a pool of `num_threads` threads
/// (the caller's pool when `None`).
///
/// The principal axes are defined up to sign, so the frames leave four proper rotations
/// (sign flips of pairs of axes, which keep `det = +1`). Each is scored by the **median**
/// distance from up to [`PCA_ALIGN_SAMPLES`] evenly spaced source points, mapped into the
/// target frame, to their nearest target point, and the lowest wins. The median, not the mean,
/// because two scans of a scene overlap only in part: source points outside the overlap have
/// large distances under every candidate, and the median ignores them as long as at least half
/// of the source overlaps the target, while a wrong flip moves most points far from the target.
/// Frames of clouds with (nearly) equal variances along two axes are ill-defined around the
/// third, and no flip can repair that: ICP must then start from elsewhere.
///
/// ```
/// use rangefuse_core::pca::pca_align_detailed;
/// let pts: Vec<[f64; 3]> =
///     (0..200).map(|i| [i as f64, (i as f64 * 0.1).sin() * 5.0, (i * i) as f64 * 1e-3]).collect();
/// let r = pca_align_detailed(&pts, &pts, Some(1)).unwrap();
/// assert_eq!(r.chosen, 0);
/// assert!(r.candidate_residuals[0] < 1e-9);
/// ```
pub fn pca_align_detailed(
    source: &[Point3],
    target: &[Point3],
    num_threads: Option<usize>,
) -> Result<PcaAlignment> {
    // Validate both before any work, so the first bad argument is reported.
    validate_points("source", source, 3)?;
    validate_points("target", target, 3)?;
    run_in_pool(num_threads, || {
        let fs = principal_frame_named("source", source)?;
        let ft = principal_frame_named("target", target)?;
        let tree = KdTree::new_named("target", target)?;
        let m = source.len().min(PCA_ALIGN_SAMPLES);
        let sample: Vec<Point3> = (0..m).map(|i| source[i * source.len() / m]).collect();
        let flips = [[1.0, 1.0, 1.0], [1.0, -1.0, -1.0], [-1.0, 1.0, -1.0], [-1.0, -1.0, 1.0]];
        let mut candidates = Vec::with_capacity(4);
        let mut candidate_residuals = [0.0; 4];
        for (slot, f) in flips.iter().enumerate() {
            let d = Matrix3::from_diagonal(&Vector3::new(f[0], f[1], f[2]));
            let r = ft.axes * d * fs.axes.transpose();
            let rot = UnitQuaternion::from_rotation_matrix(&Rotation3::from_matrix_unchecked(r));
            let t = Vector3::from(ft.centroid) - rot * Vector3::from(fs.centroid);
            let iso = Isometry3::from_parts(Translation3::from(t), rot);
            let mut dists: Vec<f64> = sample
                .par_iter()
                .map(|p| tree.nearest_one(&transform_point(&iso, p)).sq_dist)
                .collect();
            candidate_residuals[slot] = median(&mut dists).sqrt();
            candidates.push(iso);
        }
        let mut chosen = 0;
        for k in 1..4 {
            if candidate_residuals[k] < candidate_residuals[chosen] {
                chosen = k;
            }
        }
        Ok(PcaAlignment { t_target_source: candidates[chosen], candidate_residuals, chosen })
    })?
}

/// The median of a non-empty slice (the mean of the two middle values for even lengths).
fn median(v: &mut [f64]) -> f64 {
    let n = v.len();
    let (_, upper, _) = v.select_nth_unstable_by(n / 2, f64::total_cmp);
    let upper = *upper;
    if n % 2 == 1 {
        upper
    } else {
        let lower = v[..n / 2].iter().copied().fold(f64::NEG_INFINITY, f64::max);
        0.5 * (lower + upper)
    }
}

#[cfg(test)]
#[allow(clippy::unwrap_used, clippy::needless_range_loop)]
mod tests {
    use super::*;
    use crate::transform::transform_points;
    use rand::{Rng, SeedableRng};
    use rand_chacha::ChaCha8Rng;
    use rand_distr::{Distribution, Normal};

    /// An anisotropic, skewed Gaussian-like cloud with known axes (x, y, z with standard
    /// deviations 3, 2, 1, made skewed by squaring part of it).
    fn skewed_cloud(n: usize, seed: u64) -> Vec<Point3> {
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let g = Normal::new(0.0, 1.0).unwrap();
        (0..n)
            .map(|_| {
                let (a, b, c): (f64, f64, f64) =
                    (g.sample(&mut rng), g.sample(&mut rng), g.sample(&mut rng));
                [3.0 * a + 0.4 * a * a, 2.0 * b + 0.3 * b * b, c + 0.2 * c * c]
            })
            .collect()
    }

    fn angle_between_rotations(a: &Matrix3<f64>, b: &Matrix3<f64>) -> f64 {
        let r = a.transpose() * b;
        ((r.trace() - 1.0) / 2.0).clamp(-1.0, 1.0).acos()
    }

    #[test]
    fn known_axes_and_variances() {
        // Points on a box lattice with spacings chosen so that var(x) > var(y) > var(z).
        let mut pts = Vec::new();
        for i in 0..10 {
            for j in 0..7 {
                for k in 0..4 {
                    pts.push([i as f64 * 0.5 + 10.0, j as f64 * 0.4 - 3.0, k as f64 * 0.2 + 1.0]);
                }
            }
        }
        let f = principal_frame(&pts).unwrap();
        // Lattice variances: spacing^2 (n^2 - 1) / 12.
        let expect = [0.25 * 99.0 / 12.0, 0.16 * 48.0 / 12.0, 0.04 * 15.0 / 12.0];
        for k in 0..3 {
            assert!((f.variances[k] - expect[k]).abs() < 1e-12, "{:?}", f.variances);
            assert!((f.axes[(k, k)].abs() - 1.0).abs() < 1e-12);
        }
        let c = [10.0 + 2.25, -3.0 + 1.2, 1.3];
        for k in 0..3 {
            assert!((f.centroid[k] - c[k]).abs() < 1e-12);
        }
        assert!((f.axes.determinant() - 1.0).abs() < 1e-12);
        // The frame maps the centroid to the origin and the axes to the basis.
        let o = transform_point(&f.t_frame_input, &f.centroid);
        assert!(o.iter().all(|v| v.abs() < 1e-12));
        let framed = transform_points(&f.t_frame_input, &pts);
        let var_x = framed.iter().map(|p| p[0] * p[0]).sum::<f64>() / pts.len() as f64;
        assert!((var_x - expect[0]).abs() < 1e-12);
    }

    #[test]
    fn frame_is_equivariant_under_rotation() {
        let pts = skewed_cloud(20_000, 7);
        let f = principal_frame(&pts).unwrap();
        let mut rng = ChaCha8Rng::seed_from_u64(8);
        for _ in 0..5 {
            let axis = Vector3::new(rng.random(), rng.random(), rng.random::<f64>() - 0.5);
            let t = Isometry3::new(Vector3::new(5.0, -1.0, 2.0), axis.normalize() * 2.5);
            let g = principal_frame(&transform_points(&t, &pts)).unwrap();
            let rotated = t.rotation.to_rotation_matrix().matrix() * f.axes;
            assert!((rotated - g.axes).abs().max() < 1e-9, "{rotated} {}", g.axes);
            for k in 0..3 {
                assert!((f.variances[k] - g.variances[k]).abs() < 1e-9 * f.variances[0]);
            }
            let c = transform_point(&t, &f.centroid);
            for k in 0..3 {
                assert!((c[k] - g.centroid[k]).abs() < 1e-9);
            }
        }
    }

    #[test]
    fn far_from_origin_keeps_precision() {
        let base = [500_000.0, 5_000_000.0, 300.0];
        let local = skewed_cloud(5000, 9);
        let far: Vec<Point3> =
            local.iter().map(|p| [p[0] + base[0], p[1] + base[1], p[2] + base[2]]).collect();
        let a = principal_frame(&local).unwrap();
        let b = principal_frame(&far).unwrap();
        for k in 0..3 {
            assert!((a.variances[k] - b.variances[k]).abs() < 1e-6 * a.variances[0]);
        }
        assert!(angle_between_rotations(&a.axes, &b.axes) < 1e-6);
    }

    #[test]
    fn planar_and_collinear_clouds_give_frames() {
        let plane: Vec<Point3> =
            (0..100).map(|i| [(i % 10) as f64 * 2.0, (i / 10) as f64, 0.0]).collect();
        let f = principal_frame(&plane).unwrap();
        assert!(f.variances[2].abs() < 1e-12);
        assert!((f.axes[(2, 2)].abs() - 1.0).abs() < 1e-12);
        let line: Vec<Point3> = (0..10).map(|i| [i as f64, 2.0 * i as f64, 0.0]).collect();
        let f = principal_frame(&line).unwrap();
        assert!((f.axes.determinant() - 1.0).abs() < 1e-12);
        assert!(
            (f.axes.column(0).dot(&Vector3::new(1.0, 2.0, 0.0).normalize()).abs() - 1.0).abs()
                < 1e-12
        );
    }

    #[test]
    fn degenerate_inputs_are_errors() {
        assert!(matches!(
            principal_frame(&[[0.0; 3], [1.0; 3]]),
            Err(Error::TooFewPoints { arg: "points", min: 3, got: 2 })
        ));
        assert!(matches!(
            principal_frame(&[[1.5, 2.0, -3.0]; 10]),
            Err(Error::Degenerate { arg: "points", .. })
        ));
        assert!(matches!(
            principal_frame(&[[0.0; 3], [1.0, f64::NAN, 0.0], [2.0; 3]]),
            Err(Error::NonFinite { arg: "points", index: 1 })
        ));
        let ok: Vec<Point3> = (0..10).map(|i| [i as f64, (i * i) as f64, 0.0]).collect();
        assert!(matches!(
            pca_align(&ok, &[[1.0; 3]; 5]),
            Err(Error::Degenerate { arg: "target", .. })
        ));
        assert!(matches!(pca_align(&ok[..2], &ok), Err(Error::TooFewPoints { arg: "source", .. })));
    }

    #[test]
    fn pca_align_recovers_large_rotations_of_partial_noisy_copies() {
        let cloud = skewed_cloud(30_000, 11);
        let mut rng = ChaCha8Rng::seed_from_u64(12);
        let noise = Normal::new(0.0, 0.01).unwrap();
        for trial in 0..6 {
            let axis = Vector3::new(rng.random::<f64>() - 0.5, rng.random(), rng.random());
            let angle = 2.0 + 0.15 * trial as f64; // 115 to 160 degrees
            let t_true = Isometry3::new(Vector3::new(3.0, 4.0, -5.0), axis.normalize() * angle);
            // Two different random 70 % subsets with noise.
            let source: Vec<Point3> =
                cloud.iter().filter(|_| rng.random::<f64>() < 0.7).copied().collect();
            let kept: Vec<Point3> =
                cloud.iter().filter(|_| rng.random::<f64>() < 0.7).copied().collect();
            let target: Vec<Point3> = kept
                .iter()
                .map(|p| {
                    let q = transform_point(&t_true, p);
                    let e: [f64; 3] = std::array::from_fn(|_| noise.sample(&mut rng));
                    [q[0] + e[0], q[1] + e[1], q[2] + e[2]]
                })
                .collect();
            let r = pca_align_detailed(&source, &target, Some(2)).unwrap();
            let err = (r.t_target_source.inverse() * t_true).rotation.angle().to_degrees();
            assert!(err < 2.0, "trial {trial}: {err} degrees, {r:?}");
            let winner = r.candidate_residuals[r.chosen];
            for (k, &res) in r.candidate_residuals.iter().enumerate() {
                if k != r.chosen {
                    assert!(res > 2.0 * winner, "{r:?}");
                }
            }
        }
    }

    #[test]
    fn pca_align_flip_search_repairs_undecided_signs() {
        // A cloud symmetric under p -> -p (a point reflection, not a rotation) has zero third
        // moments along every axis, so the skewness convention cannot orient its axes and the
        // frames of a rotated copy may disagree in sign. The cloud is still not symmetric
        // under any 180-degree rotation, so exactly one candidate is right.
        let q = skewed_cloud(4000, 14);
        let pts: Vec<Point3> =
            q.iter().copied().chain(q.iter().map(|p| [-p[0], -p[1], -p[2]])).collect();
        let mut rng = ChaCha8Rng::seed_from_u64(15);
        let mut flips_needed = 0;
        for _ in 0..8 {
            let axis = Vector3::new(rng.random::<f64>() - 0.5, rng.random::<f64>() - 0.5, 1.0);
            let t_true = Isometry3::new(Vector3::new(0.0, 1.0, 2.0), axis.normalize() * 2.2);
            let target = transform_points(&t_true, &pts);
            let r = pca_align_detailed(&pts, &target, None).unwrap();
            let err = (r.t_target_source.inverse() * t_true).rotation.angle().to_degrees();
            assert!(err < 1e-6, "{err} degrees, {r:?}");
            flips_needed += usize::from(r.chosen != 0);
        }
        assert!(flips_needed > 0, "no trial exercised the flip search");
    }

    #[test]
    fn results_do_not_depend_on_thread_count() {
        let pts = skewed_cloud(50_000, 13);
        let a = run_in_pool(Some(1), || principal_frame(&pts)).unwrap().unwrap();
        let b = run_in_pool(Some(2), || principal_frame(&pts)).unwrap().unwrap();
        assert_eq!(a, b);
    }
}
