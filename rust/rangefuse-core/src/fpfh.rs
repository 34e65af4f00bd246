//! Fast Point Feature Histograms (Rusu, Blodow and Beetz, "Fast Point Feature Histograms (FPFH)
//! for 3D registration", ICRA 2009): a 33-bin descriptor of the surface around each point,
//! invariant to rigid motions.
//!
//! For a point `p` and each neighbour `q` within `radius`, the pair's normals are compared in
//! a Darboux frame (Sec. III of the paper): the point whose normal makes the smaller angle with
//! the line joining them is the frame's origin `s` (the other is `t`, `d = p_t - p_s`),
//! `u = n_s`, `v = d x u / |d x u|`, `w = u x v`, and the three angles are
//! `theta = atan2(w . n_t, u . n_t)` in `[-pi, pi]`, `alpha = v . n_t` and
//! `phi = u . d / |d|` in `[-1, 1]`. Each is binned into 11 equal bins; a point's simplified
//! histogram (SPFH) counts its pairs with its own neighbours, scaled to sum to 100 per angle.
//! The FPFH adds to a point's SPFH its neighbours' SPFHs weighted by the inverse squared
//! distance, each 11-bin block of that sum scaled to 100: Open3D's convention (the paper
//! weights by the inverse distance), kept so that the features can be compared with Open3D's.
//! Only distances and angles between normals enter, so the features are invariant under
//! rotations and translations of the points with their normals; flipping a normal changes
//! them, which is why the normals must be oriented consistently (e.g. towards the sensor).

use nalgebra::Vector3;
use rayon::prelude::*;

use crate::error::{Error, Result};
use crate::nn::{KdTree, NearestNeighbors, Neighbor};
use crate::points::{require_positive, validate_points, Point3};
use crate::pool::run_in_pool;

/// Bins per angle.
pub const FPFH_BINS_PER_ANGLE: usize = 11;

/// The length of one FPFH descriptor: three angles of [`FPFH_BINS_PER_ANGLE`] bins.
pub const FPFH_DIM: usize = 3 * FPFH_BINS_PER_ANGLE;

/// One FPFH descriptor: bins 0-10 `theta`, 11-21 `alpha`, 22-32 `phi` (Open3D's order).
pub type Fpfh = [f32; FPFH_DIM];

/// The FPFH descriptor of every point from its neighbours within `radius` (at most
/// `max_neighbors` nearest of them when given), in parallel.
///
/// `normals` are unit normals, one per point, oriented consistently; a zero normal (no plane
/// there) takes part in no pair. A point with no neighbour of a defined normal gets the zero
/// descriptor. The result does not depend on the thread count.
///
/// ```
/// use rangefuse_core::fpfh::fpfh;
/// // A sphere: every point's neighbourhood looks alike, so all descriptors are close.
/// let pts: Vec<[f64; 3]> = (0..2000)
///     .map(|i| {
///         let z = 1.0 - 2.0 * (i as f64 + 0.5) / 2000.0;
///         let a = i as f64 * 2.399963;
///         let r = (1.0 - z * z).sqrt();
///         [r * a.cos(), r * a.sin(), z]
///     })
///     .collect();
/// let f = fpfh(&pts, &pts, 0.3, None, None).unwrap(); // unit normals = the points
/// assert_eq!(f.len(), 2000);
/// let sum: f32 = f[0].iter().sum();
/// assert!((sum - 600.0).abs() < 1e-2); // SPFH 300 + neighbours 300
/// ```
pub fn fpfh(
    points: &[Point3],
    normals: &[Point3],
    radius: f64,
    max_neighbors: Option<usize>,
    num_threads: Option<usize>,
) -> Result<Vec<Fpfh>> {
    validate_points("points", points, 1)?;
    if normals.len() != points.len() {
        return Err(Error::ShapeMismatch {
            arg: "normals",
            expected: format!("({}, 3), one per point", points.len()),
            got: format!("({}, 3)", normals.len()),
        });
    }
    validate_points("normals", normals, 0)?;
    require_positive("radius", radius)?;
    if max_neighbors == Some(0) {
        return Err(Error::InvalidParameter {
            arg: "max_neighbors",
            value: 0.0,
            expected: "None or >= 1",
        });
    }
    let normals: Vec<Point3> = normals.iter().map(unit_or_zero).collect();
    run_in_pool(num_threads, || {
        let tree = KdTree::new_named("points", points)?;
        Ok(fpfh_with(&tree, &normals, radius, max_neighbors))
    })?
}

/// [`fpfh`] over a tree the caller built on the points, with unit (or zero) normals, in the
/// current rayon pool.
pub fn fpfh_with(
    tree: &KdTree,
    normals: &[Point3],
    radius: f64,
    max_neighbors: Option<usize>,
) -> Vec<Fpfh> {
    let neighbourhoods = feature_neighbourhoods(tree, radius, max_neighbors);
    fpfh_from_neighbourhoods(tree.points(), normals, &neighbourhoods)
}

/// Each indexed point's neighbours within `radius` (at most `max_neighbors` nearest of them
/// besides the point itself when given), closest first, in the current rayon pool: the
/// neighbourhoods [`fpfh_with`] uses, for a caller that needs them for more than the features.
///
/// ```
/// use rangefuse_core::fpfh::{feature_neighbourhoods, fpfh_from_neighbourhoods, fpfh_with};
/// use rangefuse_core::nn::KdTree;
/// let pts: Vec<[f64; 3]> = (0..400).map(|i| [(i % 20) as f64, (i / 20) as f64, 0.0]).collect();
/// let tree = KdTree::new(&pts).unwrap();
/// let near = feature_neighbourhoods(&tree, 1.5, Some(8));
/// assert_eq!(near[210].len(), 9); // itself and its 8 grid neighbours
/// let up = vec![[0.0, 0.0, 1.0]; pts.len()];
/// assert_eq!(fpfh_from_neighbourhoods(&pts, &up, &near), fpfh_with(&tree, &up, 1.5, Some(8)));
/// ```
pub fn feature_neighbourhoods(
    tree: &KdTree,
    radius: f64,
    max_neighbors: Option<usize>,
) -> Vec<Vec<Neighbor>> {
    tree.points()
        .par_iter()
        .map(|p| {
            let mut out = Vec::new();
            match max_neighbors {
                // The query point itself is among its nearest: ask for one more.
                Some(k) => tree.nearest_k_within(p, k + 1, radius * radius, &mut out),
                None => tree.within_radius(p, radius, &mut out),
            }
            out
        })
        .collect()
}

/// The FPFH of every point from given neighbourhoods (`neighbourhoods[i]` indexes `points`;
/// `i` itself may be among them), with unit (or zero) normals, in the current rayon pool.
pub fn fpfh_from_neighbourhoods(
    points: &[Point3],
    normals: &[Point3],
    neighbourhoods: &[Vec<Neighbor>],
) -> Vec<Fpfh> {
    let spfh: Vec<[f64; FPFH_DIM]> = (0..points.len())
        .into_par_iter()
        .map(|i| simplified_histogram(points, normals, i, &neighbourhoods[i]))
        .collect();
    (0..points.len())
        .into_par_iter()
        .map(|i| {
            let mut sum = [0.0f64; FPFH_DIM];
            let mut block = [0.0f64; 3];
            for n in &neighbourhoods[i] {
                if n.index == i || n.sq_dist <= 0.0 {
                    continue;
                }
                let inv = 1.0 / n.sq_dist;
                for (j, (s, h)) in sum.iter_mut().zip(&spfh[n.index]).enumerate() {
                    let v = h * inv;
                    *s += v;
                    block[j / FPFH_BINS_PER_ANGLE] += v;
                }
            }
            let mut out = [0.0f32; FPFH_DIM];
            for (j, o) in out.iter_mut().enumerate() {
                let b = block[j / FPFH_BINS_PER_ANGLE];
                let scaled = if b > 0.0 { sum[j] * 100.0 / b } else { 0.0 };
                *o = (spfh[i][j] + scaled) as f32;
            }
            out
        })
        .collect()
}

/// The SPFH of point `i` from its neighbourhood (which may include `i` itself).
fn simplified_histogram(
    points: &[Point3],
    normals: &[Point3],
    i: usize,
    neighbours: &[Neighbor],
) -> [f64; FPFH_DIM] {
    let mut h = [0.0f64; FPFH_DIM];
    let n_i = normals[i];
    if n_i == [0.0; 3] {
        return h;
    }
    let mut bins: Vec<[usize; 3]> = Vec::with_capacity(neighbours.len());
    for n in neighbours {
        if n.index == i {
            continue;
        }
        let n_j = normals[n.index];
        if n_j == [0.0; 3] {
            continue;
        }
        if let Some(f) = pair_features(&points[i], &n_i, &points[n.index], &n_j) {
            bins.push(feature_bins(f));
        }
    }
    if bins.is_empty() {
        return h;
    }
    let increment = 100.0 / bins.len() as f64;
    for b in bins {
        h[b[0]] += increment;
        h[FPFH_BINS_PER_ANGLE + b[1]] += increment;
        h[2 * FPFH_BINS_PER_ANGLE + b[2]] += increment;
    }
    h
}

/// `(theta, alpha, phi)` of a pair of oriented points in the Darboux frame; `None` for
/// coincident points or a normal along the joining line (no frame).
pub fn pair_features(p1: &Point3, n1: &Point3, p2: &Point3, n2: &Point3) -> Option<[f64; 3]> {
    let (p1, n1, p2, n2) =
        (Vector3::from(*p1), Vector3::from(*n1), Vector3::from(*p2), Vector3::from(*n2));
    let mut d = p2 - p1;
    let len = d.norm();
    if len == 0.0 {
        return None;
    }
    let (c1, c2) = (n1.dot(&d) / len, n2.dot(&d) / len);
    // The origin is the point whose normal is closer to the line: the smaller angle, the
    // larger |cos| (acos falls monotonically, so the cosines are compared directly).
    let (u, nt, phi) = if c1.abs().min(1.0) < c2.abs().min(1.0) {
        d = -d;
        (n2, n1, -c2)
    } else {
        (n1, n2, c1)
    };
    let v = d.cross(&u);
    let vn = v.norm();
    if vn == 0.0 {
        return None;
    }
    let v = v / vn;
    let w = u.cross(&v);
    Some([w.dot(&nt).atan2(u.dot(&nt)), v.dot(&nt), phi])
}

/// The bin of each angle: `theta` over `[-pi, pi]`, `alpha` and `phi` over `[-1, 1]`.
fn feature_bins(f: [f64; 3]) -> [usize; 3] {
    let bins = FPFH_BINS_PER_ANGLE as f64;
    let bin = |x: f64| -> usize { (x.max(0.0).floor() as usize).min(FPFH_BINS_PER_ANGLE - 1) };
    [
        bin(bins * (f[0] + std::f64::consts::PI) / (2.0 * std::f64::consts::PI)),
        bin(bins * (f[1] + 1.0) * 0.5),
        bin(bins * (f[2] + 1.0) * 0.5),
    ]
}

fn unit_or_zero(n: &Point3) -> Point3 {
    let len = (n[0] * n[0] + n[1] * n[1] + n[2] * n[2]).sqrt();
    if len > 0.0 {
        [n[0] / len, n[1] / len, n[2] / len]
    } else {
        [0.0; 3]
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::{Rotation3, Vector3};

    fn bumpy(n: usize) -> (Vec<Point3>, Vec<Point3>) {
        let side = (n as f64).sqrt() as usize;
        let mut pts = Vec::new();
        let mut nor = Vec::new();
        for i in 0..side {
            for j in 0..side {
                let (x, y) = (i as f64 / side as f64, j as f64 / side as f64);
                let z = 0.1 * (7.0 * x).sin() * (5.0 * y).cos();
                let (dx, dy) = (
                    0.7 * (7.0 * x).cos() * (5.0 * y).cos(),
                    -0.5 * (7.0 * x).sin() * (5.0 * y).sin(),
                );
                let g = Vector3::new(-dx, -dy, 1.0).normalize();
                pts.push([x, y, z]);
                nor.push([g.x, g.y, g.z]);
            }
        }
        (pts, nor)
    }

    #[test]
    fn features_are_invariant_under_rigid_motion() {
        let (pts, nor) = bumpy(900);
        let f = fpfh(&pts, &nor, 0.12, None, None).unwrap();
        let r = Rotation3::from_euler_angles(0.7, -1.1, 2.3);
        let t = Vector3::new(3.0, -2.0, 0.5);
        let moved: Vec<Point3> = pts.iter().map(|p| (r * Vector3::from(*p) + t).into()).collect();
        let moved_n: Vec<Point3> = nor.iter().map(|n| (r * Vector3::from(*n)).into()).collect();
        let g = fpfh(&moved, &moved_n, 0.12, None, Some(2)).unwrap();
        let mut worst = 0.0f32;
        for (a, b) in f.iter().zip(&g) {
            let d: f32 = a.iter().zip(b).map(|(x, y)| (x - y).abs()).sum();
            worst = worst.max(d);
        }
        // A pair whose angle sits on a bin edge may move by one bin under rounding.
        let moved_bins = f.iter().zip(&g).filter(|(a, b)| a != b).count();
        assert!(moved_bins < f.len() / 20, "{moved_bins} of {} descriptors changed", f.len());
        assert!(worst < 60.0, "worst L1 change {worst}");
    }

    #[test]
    fn pair_features_of_parallel_normals_on_a_plane_are_centred() {
        let f =
            pair_features(&[0.0; 3], &[0.0, 0.0, 1.0], &[1.0, 0.0, 0.0], &[0.0, 0.0, 1.0]).unwrap();
        assert!(f.iter().all(|v| v.abs() < 1e-12));
        assert!(pair_features(&[0.0; 3], &[0.0, 0.0, 1.0], &[0.0; 3], &[0.0, 0.0, 1.0]).is_none());
    }

    #[test]
    fn bad_input_is_an_error() {
        let pts = [[0.0; 3], [1.0, 0.0, 0.0]];
        assert!(matches!(
            fpfh(&pts, &pts[..1], 1.0, None, None),
            Err(Error::ShapeMismatch { arg: "normals", .. })
        ));
        assert!(fpfh(&pts, &pts, 0.0, None, None).is_err());
        assert!(fpfh(&[], &[], 1.0, None, None).is_err());
    }
}
