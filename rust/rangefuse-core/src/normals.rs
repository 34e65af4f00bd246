//! Surface normals and local covariances from the k nearest neighbours of each point.
//!
//! The normal of a point is the eigenvector of the smallest eigenvalue of the covariance of its
//! k nearest neighbours (the point itself included): the direction in which the neighbourhood
//! is thinnest (Hoppe et al., "Surface reconstruction from unorganized points", SIGGRAPH 1992,
//! Sec. 3.2). Its sign is chosen so that it points towards a viewpoint, the sensor position.
//! Each point's result depends only on its own neighbourhood, so the output is the same for any
//! thread count.

use nalgebra::{Matrix3, SymmetricEigen, Vector3};
use rayon::prelude::*;

use crate::error::{Error, Result};
use crate::nn::{map_knn, KdTree, NearestNeighbors, Neighbor};
use crate::points::{validate_points, Point3};
use crate::pool::run_in_pool;

/// The number of neighbours used when the caller does not choose (Open3D's and small_gicp's
/// usual k).
pub const DEFAULT_NORMAL_NEIGHBORS: usize = 20;

/// The fewest neighbours that span a plane.
pub const MIN_NORMAL_NEIGHBORS: usize = 3;

/// A symmetric 3x3 covariance, row-major, in squared data units.
pub type Covariance = [[f64; 3]; 3];

/// Unit normals and the surface variation of each point.
#[derive(Debug, Clone, PartialEq)]
pub struct SurfaceNormals {
    /// One unit normal per point, facing the viewpoint; `[0, 0, 0]` where the neighbourhood
    /// spans no plane (all neighbours identical or collinear).
    pub normals: Vec<Point3>,
    /// Surface variation `l0 / (l0 + l1 + l2)` of the covariance eigenvalues `l0 <= l1 <= l2`
    /// (Pauly, Gross and Kobbelt, "Efficient simplification of point-sampled surfaces", 2002,
    /// Sec. 3.1): 0 on a plane, at most 1/3 for an isotropic blob. NaN where the normal is the
    /// zero vector.
    pub curvature: Vec<f64>,
}

/// The covariance of each point's `k` nearest neighbours (itself included), normalised by `k`.
///
/// `points` must be finite and at least `k` with `3 <= k`. The result has one covariance per
/// point, in squared data units.
///
/// ```
/// use rangefuse_core::normals::local_covariances;
/// let pts: Vec<[f64; 3]> = (0..100).map(|i| [(i % 10) as f64, (i / 10) as f64, 0.0]).collect();
/// let covs = local_covariances(&pts, 8, None).unwrap();
/// assert_eq!(covs.len(), 100);
/// assert!(covs.iter().all(|c| c[2][2].abs() < 1e-12)); // flat in z
/// ```
pub fn local_covariances(
    points: &[Point3],
    k: usize,
    num_threads: Option<usize>,
) -> Result<Vec<Covariance>> {
    check_points_and_k(points, k)?;
    run_in_pool(num_threads, || {
        let (order, sorted) = spatially_sorted(points);
        let tree = KdTree::new(&sorted)?;
        Ok(unsort(&order, local_covariances_with(&tree, &sorted, k)))
    })?
}

/// Estimates oriented unit normals and the surface variation from `k` nearest neighbours.
///
/// Each normal is flipped so that it points from its point towards `viewpoint` (the sensor
/// position, in the frame of the points).
///
/// ```
/// use rangefuse_core::normals::estimate_normals;
/// let pts: Vec<[f64; 3]> = (0..100).map(|i| [(i % 10) as f64, (i / 10) as f64, 0.0]).collect();
/// let n = estimate_normals(&pts, 8, [0.0, 0.0, -5.0], None).unwrap();
/// assert!(n.normals.iter().all(|v| (v[2] + 1.0).abs() < 1e-12)); // facing the viewpoint
/// assert!(n.curvature.iter().all(|c| c.abs() < 1e-12));
/// ```
pub fn estimate_normals(
    points: &[Point3],
    k: usize,
    viewpoint: Point3,
    num_threads: Option<usize>,
) -> Result<SurfaceNormals> {
    check_points_and_k(points, k)?;
    if !viewpoint.iter().all(|c| c.is_finite()) {
        return Err(Error::NonFinite { arg: "viewpoint", index: 0 });
    }
    run_in_pool(num_threads, || {
        let (order, sorted) = spatially_sorted(points);
        let tree = KdTree::new(&sorted)?;
        let n = normals_with(&tree, &sorted, k, Some(viewpoint));
        Ok(SurfaceNormals {
            normals: unsort(&order, n.normals),
            curvature: unsort(&order, n.curvature),
        })
    })?
}

/// [`local_covariances`] over an index the caller already built, in the current rayon pool.
///
/// `index` must index `points` themselves; `k` is clamped to `1..=index.len()`.
///
/// ```
/// use rangefuse_core::normals::local_covariances_with;
/// use rangefuse_core::KdTree;
/// let pts = [[0.0, 0.0, 0.0], [1.0, 0.0, 0.0], [0.0, 1.0, 0.0]];
/// let tree = KdTree::new(&pts).unwrap();
/// let covs = local_covariances_with(&tree, &pts, 3);
/// assert!((covs[0][0][0] - 2.0 / 9.0).abs() < 1e-12);
/// ```
pub fn local_covariances_with(
    index: &impl NearestNeighbors,
    points: &[Point3],
    k: usize,
) -> Vec<Covariance> {
    let k = k.clamp(1, index.len().max(1));
    map_knn(index, points, k, |_, neighbours| {
        let c = neighbourhood_covariance(neighbour_points(points, neighbours));
        [
            [c[(0, 0)], c[(0, 1)], c[(0, 2)]],
            [c[(1, 0)], c[(1, 1)], c[(1, 2)]],
            [c[(2, 0)], c[(2, 1)], c[(2, 2)]],
        ]
    })
}

/// Normals and surface variation over an index the caller already built, in the current rayon
/// pool; `viewpoint = None` leaves the sign of each normal as the eigen-solver gives it.
///
/// `index` must index `points` themselves; `k` is clamped to `1..=index.len()`.
///
/// ```
/// use rangefuse_core::normals::normals_with;
/// use rangefuse_core::KdTree;
/// let pts = [[0.0, 0.0, 1.0], [1.0, 0.0, 1.0], [0.0, 1.0, 1.0], [1.0, 1.0, 1.0]];
/// let tree = KdTree::new(&pts).unwrap();
/// let n = normals_with(&tree, &pts, 4, Some([0.0, 0.0, 0.0]));
/// assert!((n.normals[0][2] + 1.0).abs() < 1e-12);
/// ```
pub fn normals_with(
    index: &impl NearestNeighbors,
    points: &[Point3],
    k: usize,
    viewpoint: Option<Point3>,
) -> SurfaceNormals {
    let k = k.clamp(1, index.len().max(1));
    let per_point: Vec<(Point3, f64)> = map_knn(index, points, k, |p, neighbours| {
        let (mut n, curvature) =
            normal_from_covariance(&neighbourhood_covariance(neighbour_points(points, neighbours)));
        if let Some(v) = viewpoint {
            let towards = [v[0] - p[0], v[1] - p[1], v[2] - p[2]];
            if n[0] * towards[0] + n[1] * towards[1] + n[2] * towards[2] < 0.0 {
                n = [-n[0], -n[1], -n[2]];
            }
        }
        (n, curvature)
    });
    let (normals, curvature) = per_point.into_iter().unzip();
    SurfaceNormals { normals, curvature }
}

/// The unit normal (eigenvector of the smallest eigenvalue) and surface variation of a
/// covariance; the zero vector and NaN when the covariance spans no plane.
///
/// A covariance spans no plane when its middle eigenvalue is below `1e-12` of its largest
/// (collinear or identical neighbours), where the smallest eigenvector is arbitrary.
///
/// ```
/// use nalgebra::Matrix3;
/// use rangefuse_core::normals::normal_from_covariance;
/// let (n, c) = normal_from_covariance(&Matrix3::from_diagonal(&[1.0, 2.0, 0.5].into()));
/// assert!((n[2].abs() - 1.0).abs() < 1e-12 && (c - 0.5 / 3.5).abs() < 1e-12);
/// let (n, c) = normal_from_covariance(&Matrix3::zeros());
/// assert_eq!(n, [0.0; 3]);
/// assert!(c.is_nan());
/// ```
pub fn normal_from_covariance(cov: &Matrix3<f64>) -> (Point3, f64) {
    if let Some(out) = closed_form_normal(cov) {
        return out;
    }
    let eig = SymmetricEigen::new(*cov);
    let mut order = [0usize, 1, 2];
    order.sort_by(|&a, &b| eig.eigenvalues[a].total_cmp(&eig.eigenvalues[b]));
    let [l0, l1, l2] = order.map(|i| eig.eigenvalues[i].max(0.0));
    if l2.is_nan() || l2 <= 0.0 || l1 <= 1e-12 * l2 {
        return ([0.0; 3], f64::NAN);
    }
    let v: Vector3<f64> = eig.eigenvectors.column(order[0]).normalize();
    ([v.x, v.y, v.z], l0 / (l0 + l1 + l2))
}

/// The normal and surface variation in closed form, for the well-separated case; `None` when
/// the iterative solver should decide (a near-double smallest eigenvalue, a degenerate or
/// non-finite covariance).
///
/// The eigenvalues by the trigonometric solution of the characteristic cubic (Smith 1961,
/// "Eigenvalues of a symmetric 3 x 3 matrix", Comm. ACM 4(4)); the eigenvector of the smallest
/// as the largest cross product of two rows of `C - l0 I`, which spans its null space when
/// `l0` is simple. Accepted only when that cross product is large against the matrix' scale
/// (`l1 - l0` not tiny next to `l2`), where its direction is accurate to a few ulps times
/// `l2 / (l1 - l0)`; the rest, about none of the neighbourhoods of a surface, go to nalgebra.
fn closed_form_normal(c: &Matrix3<f64>) -> Option<(Point3, f64)> {
    let q = (c[(0, 0)] + c[(1, 1)] + c[(2, 2)]) / 3.0;
    let p1 = c[(0, 1)].powi(2) + c[(0, 2)].powi(2) + c[(1, 2)].powi(2);
    let p2 = (c[(0, 0)] - q).powi(2) + (c[(1, 1)] - q).powi(2) + (c[(2, 2)] - q).powi(2) + 2.0 * p1;
    let p = (p2 / 6.0).sqrt();
    if !(p.is_finite() && q.is_finite()) || p <= 1e-12 * q.abs() {
        return None;
    }
    let b = (c - Matrix3::from_diagonal_element(q)) / p;
    let r = (b.determinant() / 2.0).clamp(-1.0, 1.0);
    let phi = r.acos() / 3.0;
    let l2 = q + 2.0 * p * phi.cos();
    let l0 = q + 2.0 * p * (phi + 2.0 * std::f64::consts::FRAC_PI_3).cos();
    let l1 = 3.0 * q - l2 - l0;
    let (l0, l1, l2) = (l0.max(0.0), l1.max(0.0), l2.max(0.0));
    if l2 <= 0.0 || l1 <= 1e-12 * l2 || l1 - l0 <= 1e-6 * l2 {
        return None;
    }
    let m = c - Matrix3::from_diagonal_element(l0);
    let rows = [m.row(0).transpose(), m.row(1).transpose(), m.row(2).transpose()];
    let cands = [rows[0].cross(&rows[1]), rows[0].cross(&rows[2]), rows[1].cross(&rows[2])];
    let best = cands.iter().max_by(|a, b| a.norm_squared().total_cmp(&b.norm_squared()))?;
    // |best| is about (l1 - l0)(l2 - l0) for a simple l0: demand most of it.
    if best.norm_squared() <= (0.25 * (l1 - l0) * (l2 - l0)).powi(2) {
        return None;
    }
    let v = best.normalize();
    // The smallest eigenvalue again as the Rayleigh quotient of its vector: the cubic's root
    // carries an absolute error of order eps * trace, its quotient one of order eps * l2.
    let l0 = (v.dot(&(c * v))).max(0.0);
    Some(([v.x, v.y, v.z], l0 / (l0 + l1 + l2)))
}

/// The neighbours' coordinates; `points` is the indexed set, so every index is in range (a
/// mismatched index would only drop neighbours, never panic).
fn neighbour_points<'a>(
    points: &'a [Point3],
    neighbours: &'a [Neighbor],
) -> impl Iterator<Item = Point3> + Clone + 'a {
    neighbours.iter().filter_map(move |n| points.get(n.index).copied())
}

/// The covariance of a small point set, normalised by its size; two passes (mean, then
/// centred second moments) so that far-from-origin data keeps its precision.
fn neighbourhood_covariance(points: impl Iterator<Item = Point3> + Clone) -> Matrix3<f64> {
    let mut mean = Vector3::zeros();
    let mut count = 0usize;
    for p in points.clone() {
        mean += Vector3::from(p);
        count += 1;
    }
    if count == 0 {
        return Matrix3::zeros();
    }
    mean /= count as f64;
    let mut cov = Matrix3::zeros();
    for p in points {
        let d = Vector3::from(p) - mean;
        cov += d * d.transpose();
    }
    cov / count as f64
}

/// A permutation that puts nearby points next to each other: the points sorted by their
/// Morton (Z-order) code on a 2^21 grid over their bounding box, ties by index.
///
/// Queries in this order walk the k-d tree and the point arrays coherently, which matters for
/// clouds stored in random order (a sampled terrain); the sort is deterministic.
pub(crate) fn morton_order(points: &[Point3]) -> Vec<u32> {
    let mut lo = [f64::INFINITY; 3];
    let mut hi = [f64::NEG_INFINITY; 3];
    for p in points {
        for a in 0..3 {
            lo[a] = lo[a].min(p[a]);
            hi[a] = hi[a].max(p[a]);
        }
    }
    let cells = ((1u64 << 21) - 1) as f64;
    let scale: Vec<f64> =
        (0..3).map(|a| if hi[a] > lo[a] { cells / (hi[a] - lo[a]) } else { 0.0 }).collect();
    let mut keys: Vec<(u64, u32)> = points
        .par_iter()
        .enumerate()
        .map(|(i, p)| {
            let q = |a: usize| (((p[a] - lo[a]) * scale[a]) as u64).min((1 << 21) - 1);
            (spread_bits(q(0)) | spread_bits(q(1)) << 1 | spread_bits(q(2)) << 2, i as u32)
        })
        .collect();
    keys.par_sort_unstable();
    keys.into_iter().map(|(_, i)| i).collect()
}

/// Spreads the low 21 bits of `v` to every third bit (the Morton interleave of one axis).
fn spread_bits(v: u64) -> u64 {
    let mut x = v & 0x1f_ffff;
    x = (x | x << 32) & 0x001f_0000_0000_ffff;
    x = (x | x << 16) & 0x001f_0000_ff00_00ff;
    x = (x | x << 8) & 0x100f_00f0_0f00_f00f;
    x = (x | x << 4) & 0x10c3_0c30_c30c_30c3;
    x = (x | x << 2) & 0x1249_2492_4924_9249;
    x
}

/// The Morton permutation and the points in that order.
pub(crate) fn spatially_sorted(points: &[Point3]) -> (Vec<u32>, Vec<Point3>) {
    let order = morton_order(points);
    let sorted = order.iter().map(|&i| points[i as usize]).collect();
    (order, sorted)
}

/// Puts values computed in `order` back in the input order.
pub(crate) fn unsort<T: Copy + Default>(order: &[u32], values: Vec<T>) -> Vec<T> {
    let mut out = vec![T::default(); values.len()];
    for (&i, v) in order.iter().zip(values) {
        out[i as usize] = v;
    }
    out
}

/// The checks shared by the public entry points.
fn check_points_and_k(points: &[Point3], k: usize) -> Result<()> {
    validate_points("points", points, MIN_NORMAL_NEIGHBORS)?;
    if k < MIN_NORMAL_NEIGHBORS || k > points.len() {
        return Err(Error::InvalidParameter {
            arg: "k",
            value: k as f64,
            expected: "between 3 and the number of points",
        });
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    #![allow(clippy::unwrap_used)]

    use super::*;

    /// A Fibonacci sphere: `n` nearly uniform points of radius `r` about `c`.
    fn sphere(n: usize, r: f64, c: Point3) -> Vec<Point3> {
        let golden = std::f64::consts::PI * (3.0 - 5f64.sqrt());
        (0..n)
            .map(|i| {
                let z = 1.0 - 2.0 * (i as f64 + 0.5) / n as f64;
                let s = (1.0 - z * z).sqrt();
                let a = golden * i as f64;
                [c[0] + r * s * a.cos(), c[1] + r * s * a.sin(), c[2] + r * z]
            })
            .collect()
    }

    fn dot(a: &Point3, b: &Point3) -> f64 {
        a[0] * b[0] + a[1] * b[1] + a[2] * b[2]
    }

    #[test]
    fn tilted_plane_normals_match_the_analytic_normal_and_face_the_viewpoint() {
        // z = 0.3 x - 0.2 y + 5 on a jittered grid: the normal is (-0.3, 0.2, 1) normalised.
        let pts: Vec<Point3> = (0..2500)
            .map(|i| {
                let (x, y) =
                    ((i % 50) as f64 * 0.02, (i / 50) as f64 * 0.02 + 0.003 * (i % 7) as f64);
                [x, y, 0.3 * x - 0.2 * y + 5.0]
            })
            .collect();
        let len = (0.09f64 + 0.04 + 1.0).sqrt();
        let truth = [-0.3 / len, 0.2 / len, 1.0 / len];
        let up = estimate_normals(&pts, 20, [0.5, 0.5, 100.0], Some(2)).unwrap();
        let down = estimate_normals(&pts, 20, [0.5, 0.5, -100.0], Some(2)).unwrap();
        for (u, d) in up.normals.iter().zip(&down.normals) {
            assert!(dot(u, &truth) > 1.0 - 1e-12, "{u:?}");
            assert!(dot(d, &truth) < -1.0 + 1e-12, "{d:?}");
        }
        assert!(up.curvature.iter().all(|c| c.abs() < 1e-12));
    }

    #[test]
    fn sphere_normals_are_radial_and_face_the_centre_viewpoint() {
        let c = [1.0, -2.0, 0.5];
        let pts = sphere(20_000, 0.3, c);
        let out = estimate_normals(&pts, 12, c, None).unwrap();
        let mut worst = 1.0f64;
        let mut mean = 0.0;
        for (p, n) in pts.iter().zip(&out.normals) {
            let radial = [(p[0] - c[0]) / 0.3, (p[1] - c[1]) / 0.3, (p[2] - c[2]) / 0.3];
            // Facing the centre means pointing inwards.
            let cos = -dot(n, &radial);
            worst = worst.min(cos);
            mean += cos / pts.len() as f64;
        }
        // 12 neighbours span about 3 degrees of arc; the fitted plane is normal to the radius
        // through the neighbourhood's centroid, which lies off the point by a fraction of that.
        assert!(worst > 1.0 - 1e-4, "worst cosine {worst}"); // 0.8 degree
        assert!(mean > 1.0 - 1e-5, "mean cosine {mean}"); // 0.26 degree
                                                          // Surface variation of a sphere patch grows with the patch size; small and positive.
        assert!(out.curvature.iter().all(|&k| k > 0.0 && k < 1e-3));
    }

    #[test]
    fn covariances_match_a_brute_force_neighbourhood() {
        let pts = sphere(500, 1.0, [0.0; 3]);
        let covs = local_covariances(&pts, 10, Some(1)).unwrap();
        for (i, p) in pts.iter().enumerate().step_by(37) {
            let mut d: Vec<(f64, usize)> =
                pts.iter().enumerate().map(|(j, q)| (crate::points::sq_dist(p, q), j)).collect();
            d.sort_by(|a, b| a.0.total_cmp(&b.0).then(a.1.cmp(&b.1)));
            let nb: Vec<Point3> = d[..10].iter().map(|&(_, j)| pts[j]).collect();
            let mean: Vec<f64> =
                (0..3).map(|a| nb.iter().map(|q| q[a]).sum::<f64>() / 10.0).collect();
            for a in 0..3 {
                for b in 0..3 {
                    let c: f64 =
                        nb.iter().map(|q| (q[a] - mean[a]) * (q[b] - mean[b])).sum::<f64>() / 10.0;
                    assert!((covs[i][a][b] - c).abs() < 1e-14, "{i} {a} {b}");
                }
            }
        }
    }

    #[test]
    fn results_do_not_depend_on_the_thread_count() {
        let pts = sphere(30_000, 1.0, [0.2, 0.0, 0.0]);
        let a = estimate_normals(&pts, 20, [0.0; 3], Some(1)).unwrap();
        let b = estimate_normals(&pts, 20, [0.0; 3], Some(2)).unwrap();
        assert_eq!(a, b);
    }

    #[test]
    fn the_closed_form_agrees_with_the_iterative_solver() {
        use rand::{Rng, SeedableRng};
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(3);
        let mut closed = 0;
        for i in 0..20_000 {
            // Random rotations of spreads from isotropic to flat, plus exact repeats.
            let s: [f64; 3] = [rng.random_range(0.5..2.0), rng.random_range(0.0..2.0), 0.0];
            let flat = [1.0, 1e-2, 1e-4, 1e-8, 1.0][i % 5];
            let d = Vector3::new(s[0] * s[0], s[1] * s[1], (flat * s[0]).powi(2));
            let axis = Vector3::new(rng.random(), rng.random(), rng.random::<f64>() + 0.1);
            let rot =
                nalgebra::Rotation3::from_scaled_axis(axis.normalize() * rng.random::<f64>() * 3.0);
            let c = rot.matrix() * Matrix3::from_diagonal(&d) * rot.matrix().transpose();
            let eig = SymmetricEigen::new(c);
            let mut order = [0usize, 1, 2];
            order.sort_by(|&a, &b| eig.eigenvalues[a].total_cmp(&eig.eigenvalues[b]));
            let Some((n, curv)) = closed_form_normal(&c) else { continue };
            closed += 1;
            let v = eig.eigenvectors.column(order[0]).normalize();
            let [l0, l1, l2] = order.map(|k| eig.eigenvalues[k].max(0.0));
            let gap = (l1 - l0) / l2;
            let cos = (n[0] * v.x + n[1] * v.y + n[2] * v.z).abs();
            assert!(1.0 - cos < 1e-18 / gap.powi(2) + 1e-13, "{c:?}: {n:?} vs {v:?}");
            assert!((curv - l0 / (l0 + l1 + l2)).abs() < 1e-14, "{curv} {l0} {l1} {l2}");
        }
        assert!(closed > 15_000, "{closed} of 20000 in closed form");
    }

    #[test]
    fn neighbourhoods_without_a_plane_get_the_zero_normal() {
        let mut pts = vec![[1.0, 2.0, 3.0]; 30];
        pts.extend((0..30).map(|i| [10.0 + i as f64, 0.0, 0.0])); // a line
        let out = estimate_normals(&pts, 5, [0.0; 3], None).unwrap();
        assert!(out.normals.iter().all(|n| *n == [0.0; 3]));
        assert!(out.curvature.iter().all(|c| c.is_nan()));
    }

    #[test]
    fn bad_input_is_an_error_naming_the_argument() {
        let pts = sphere(50, 1.0, [0.0; 3]);
        let arg = |e: Error| match e {
            Error::InvalidParameter { arg, .. }
            | Error::NonFinite { arg, .. }
            | Error::TooFewPoints { arg, .. } => arg,
            other => panic!("{other:?}"),
        };
        assert_eq!(arg(estimate_normals(&pts, 2, [0.0; 3], None).unwrap_err()), "k");
        assert_eq!(arg(estimate_normals(&pts, 51, [0.0; 3], None).unwrap_err()), "k");
        assert_eq!(arg(local_covariances(&pts, 0, None).unwrap_err()), "k");
        let nan_view = [f64::NAN, 0.0, 0.0];
        assert_eq!(arg(estimate_normals(&pts, 5, nan_view, None).unwrap_err()), "viewpoint");
        let mut bad = pts.clone();
        bad[3][2] = f64::INFINITY;
        assert_eq!(arg(estimate_normals(&bad, 5, [0.0; 3], None).unwrap_err()), "points");
        assert_eq!(arg(local_covariances(&pts[..2], 3, None).unwrap_err()), "points");
        assert_eq!(arg(estimate_normals(&pts, 5, [0.0; 3], Some(0)).unwrap_err()), "num_threads");
    }
}
