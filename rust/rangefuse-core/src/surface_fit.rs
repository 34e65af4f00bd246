//! A sampled surface denoised by robust local plane fits (a moving-least-squares projection).
//!
//! Each sample of a scanned surface carries the scanner's noise along its ray; the surface itself
//! is smooth over a few sample spacings. The best estimate of the surface at a sample is then a
//! fit of its neighbourhood, not the sample alone: a weighted least-squares plane through the `k`
//! nearest samples, with each sample projected onto its own plane (Alexa et al., "Computing and
//! rendering point set surfaces", IEEE TVCG 9(1), 2003). A plane fitted to `n` samples of noise
//! `sigma` places the surface to about `sigma / sqrt(n)` near their centroid; what it costs is the
//! surface's curvature over the neighbourhood (`r^2 / (2 R)` for a radius `r` on a sphere of
//! radius `R`: 0.05 mm for a 3 mm neighbourhood on a 10 cm dome).
//!
//! Steps and edges are where a plane does not fit: the samples across a box's edge lie on
//! another surface. The fit is therefore robust (Fleishman, Cohen-Or and Silva, "Robust moving
//! least-squares fitting with sharp features", SIGGRAPH 2005, use the same idea): it starts from
//! the nearest half of the neighbourhood, then reweights every neighbour by Tukey's biweight of
//! its residual in units of its own noise (4.685 sigma, the constant of 95 % efficiency on
//! Gaussian noise), so that samples of another surface get no weight. A sample that is itself
//! an outlier of its plane (a wall sample next to a top, an isolated edge sample) is left where
//! it is. The noise is the caller's, or estimated from the data: the median absolute residual of
//! every sample to its first plane, scaled to a standard deviation (1.4826 MAD).
//!
//! Each input point may stand for several samples (a voxel mean of `n` samples has the noise
//! `sigma / sqrt(n)`): its weight is that count. Results do not depend on the thread count.

use nalgebra::{Matrix3, Vector3};
use rayon::prelude::*;

use crate::error::{Error, Result};
use crate::nn::{KdTree, KnnCursor, NearestNeighbors, Neighbor, KNN_CHUNK};
use crate::normals::{normal_from_covariance, spatially_sorted, unsort};
use crate::points::{validate_points, Point3};
use crate::pool::run_in_pool;

/// Tukey's biweight constant: 95 % efficiency on Gaussian residuals.
pub const TUKEY_C: f64 = 4.685;

/// The least number of neighbours of a fit (a plane needs three; fewer than eight fit noise).
pub const MIN_FIT_NEIGHBORS: usize = 8;

/// The settings of [`fit_surface`].
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SurfaceFitSettings {
    /// Neighbours of each fit, the point itself included (at least [`MIN_FIT_NEIGHBORS`]).
    pub k: usize,
    /// The noise of one sample along the surface normal, data units; `None`: estimated.
    pub noise_sigma: Option<f64>,
    /// Reweighting rounds after the first fit.
    pub iterations: usize,
}

impl Default for SurfaceFitSettings {
    fn default() -> Self {
        SurfaceFitSettings { k: 24, noise_sigma: None, iterations: 3 }
    }
}

/// What [`fit_surface`] returns, one entry per input point, in input order.
#[derive(Debug, Clone, PartialEq)]
pub struct SurfaceFit {
    /// Each point projected onto its plane (unmoved where `moved` is false).
    pub points: Vec<Point3>,
    /// The unit normal of each point's plane (`[0, 0, 0]` where none was fitted).
    pub normals: Vec<Point3>,
    /// The standard uncertainty of each output point along its normal, data units: the
    /// propagated noise of the plane at the point (the sample's own noise where unmoved).
    pub sigma: Vec<f64>,
    /// Whether the point was projected.
    pub moved: Vec<bool>,
    /// The noise of one sample used (given or estimated), data units.
    pub noise_sigma: f64,
}

/// Projects each point onto a robust weighted plane of its `k` nearest neighbours.
///
/// `weights[i] > 0` is the number of samples point `i` stands for (1 for raw samples).
///
/// ```
/// use rangefuse_core::surface_fit::{fit_surface, SurfaceFitSettings};
/// // a noisy plane z = 0 (a fixed pseudo-random pattern, uniform in [-1, 1))
/// let noise = |i: u64| ((i * 2_654_435_761 % 4_294_967_296) >> 16) as f64 % 1000.0 / 500.0 - 1.0;
/// let pts: Vec<[f64; 3]> =
///     (0..400u64).map(|i| [(i % 20) as f64, (i / 20) as f64, noise(i)]).collect();
/// let w = vec![1.0; pts.len()];
/// let s = SurfaceFitSettings { k: 24, noise_sigma: Some(0.6), iterations: 3 };
/// let fit = fit_surface(&pts, &w, &s, Some(1)).unwrap();
/// let rms = |p: &[[f64; 3]]| (p.iter().map(|q| q[2] * q[2]).sum::<f64>() / 400.0).sqrt();
/// assert!(rms(&fit.points) < 0.5 * rms(&pts));
/// ```
pub fn fit_surface(
    points: &[Point3],
    weights: &[f64],
    settings: &SurfaceFitSettings,
    num_threads: Option<usize>,
) -> Result<SurfaceFit> {
    check(points, weights, settings)?;
    run_in_pool(num_threads, || {
        let (order, sorted) = spatially_sorted(points);
        let w: Vec<f64> = order.iter().map(|&i| weights[i as usize]).collect();
        let tree = KdTree::new(&sorted)?;
        let fit = fit_sorted(&tree, &sorted, &w, settings);
        Ok(SurfaceFit {
            points: unsort(&order, fit.points),
            normals: unsort(&order, fit.normals),
            sigma: unsort(&order, fit.sigma),
            moved: unsort(&order, fit.moved),
            noise_sigma: fit.noise_sigma,
        })
    })?
}

fn check(points: &[Point3], weights: &[f64], s: &SurfaceFitSettings) -> Result<()> {
    validate_points("points", points, MIN_FIT_NEIGHBORS)?;
    if weights.len() != points.len() {
        return Err(Error::ShapeMismatch {
            arg: "weights",
            expected: format!("({},)", points.len()),
            got: format!("({},)", weights.len()),
        });
    }
    if let Some(i) = weights.iter().position(|w| !(w.is_finite() && *w > 0.0)) {
        return Err(Error::InvalidParameter {
            arg: "weights",
            value: weights[i],
            expected: "finite and > 0 (the samples each point stands for)",
        });
    }
    if s.k < MIN_FIT_NEIGHBORS || s.k > points.len() {
        return Err(Error::InvalidParameter {
            arg: "k",
            value: s.k as f64,
            expected: "between 8 and the number of points",
        });
    }
    if let Some(sig) = s.noise_sigma {
        if !(sig.is_finite() && sig > 0.0) {
            return Err(Error::InvalidParameter {
                arg: "noise_sigma",
                value: sig,
                expected: "finite and > 0, or None to estimate it",
            });
        }
    }
    if s.iterations > 100 {
        return Err(Error::InvalidParameter {
            arg: "iterations",
            value: s.iterations as f64,
            expected: "at most 100",
        });
    }
    Ok(())
}

/// A plane: centroid and unit normal.
#[derive(Clone, Copy)]
struct Plane {
    c: Vector3<f64>,
    n: Vector3<f64>,
}

/// The weighted least-squares plane of `pts` (None where they span no plane).
fn weighted_plane(pts: &[Vector3<f64>], w: &[f64]) -> Option<(Plane, f64)> {
    let sw: f64 = w.iter().sum();
    if sw.is_nan() || sw <= 0.0 {
        return None;
    }
    let c = pts.iter().zip(w).fold(Vector3::zeros(), |a, (p, wi)| a + p * *wi) / sw;
    let mut cov = Matrix3::zeros();
    for (p, wi) in pts.iter().zip(w) {
        let d = p - c;
        cov += d * d.transpose() * *wi;
    }
    cov /= sw;
    let (n, _) = normal_from_covariance(&cov);
    let n = Vector3::new(n[0], n[1], n[2]);
    (n.norm() > 0.5).then_some((Plane { c, n }, sw))
}

/// Per-point output of a fit.
#[derive(Clone, Copy, Default)]
struct One {
    point: Point3,
    normal: Point3,
    sigma: f64,
    moved: bool,
}

struct Fitted {
    points: Vec<Point3>,
    normals: Vec<Point3>,
    sigma: Vec<f64>,
    moved: Vec<bool>,
    noise_sigma: f64,
}

/// The neighbourhood of each point: indices and the smooth spatial weight
/// `(1 - (d / h)^2)^2` (h just beyond the k-th neighbour), times the point's count.
fn neighbourhoods(tree: &KdTree, pts: &[Point3], w: &[f64], k: usize) -> Vec<(u32, f64)> {
    pts.par_chunks(KNN_CHUNK)
        .flat_map_iter(|chunk| {
            let (mut cursor, mut buf) = (KnnCursor::default(), Vec::<Neighbor>::with_capacity(k));
            let mut out = Vec::with_capacity(chunk.len() * k);
            for q in chunk {
                cursor.nearest_k(tree, q, k, &mut buf);
                let h2 = buf.last().map_or(0.0, |n| n.sq_dist) * (1.0 + 1e-6) + 1e-300;
                out.extend(buf.iter().map(|n| {
                    let s = 1.0 - n.sq_dist / h2;
                    (n.index as u32, s * s * w[n.index])
                }));
            }
            out
        })
        .collect()
}

fn fit_sorted(tree: &KdTree, pts: &[Point3], w: &[f64], s: &SurfaceFitSettings) -> Fitted {
    let k = s.k.min(tree.len());
    let nb = neighbourhoods(tree, pts, w, k);
    let v = |i: usize| Vector3::new(pts[i][0], pts[i][1], pts[i][2]);
    // The first plane of each point: its nearest half, less likely to reach across an edge.
    let first: Vec<Option<Plane>> = (0..pts.len())
        .into_par_iter()
        .map(|i| {
            let hood = &nb[i * k..i * k + k / 2];
            let p: Vec<Vector3<f64>> = hood.iter().map(|&(j, _)| v(j as usize)).collect();
            let ws: Vec<f64> = hood.iter().map(|&(_, x)| x).collect();
            weighted_plane(&p, &ws).map(|t| t.0)
        })
        .collect();
    let noise = s.noise_sigma.unwrap_or_else(|| estimate_noise(&first, pts, w, &nb, k));
    let ones: Vec<One> = (0..pts.len())
        .into_par_iter()
        .map(|i| fit_one(i, first[i], &nb[i * k..(i + 1) * k], pts, w, noise, s.iterations))
        .collect();
    Fitted {
        points: ones.iter().map(|o| o.point).collect(),
        normals: ones.iter().map(|o| o.normal).collect(),
        sigma: ones.iter().map(|o| o.sigma).collect(),
        moved: ones.iter().map(|o| o.moved).collect(),
        noise_sigma: noise,
    }
}

/// 1.4826 times the median of each point's residual to its first plane, in units of one sample
/// (times `sqrt(count)`), corrected for the point's own pull on the plane (`1 - w_i / sum w`).
fn estimate_noise(
    first: &[Option<Plane>],
    pts: &[Point3],
    w: &[f64],
    nb: &[(u32, f64)],
    k: usize,
) -> f64 {
    let mut r: Vec<f64> = (0..pts.len())
        .into_par_iter()
        .filter_map(|i| {
            let pl = first[i]?;
            let hood = &nb[i * k..i * k + k / 2];
            let sw: f64 = hood.iter().map(|&(_, x)| x).sum();
            let own = hood.iter().find(|&&(j, _)| j as usize == i).map_or(0.0, |&(_, x)| x);
            let lev = (1.0 - own / sw).max(1e-3);
            let p = Vector3::new(pts[i][0], pts[i][1], pts[i][2]);
            Some(((p - pl.c).dot(&pl.n)).abs() * w[i].sqrt() / lev.sqrt())
        })
        .collect();
    if r.is_empty() {
        return f64::MIN_POSITIVE;
    }
    let mid = r.len() / 2;
    let (_, m, _) = r.select_nth_unstable_by(mid, |a, b| a.total_cmp(b));
    (1.4826 * *m).max(f64::MIN_POSITIVE)
}

/// The robust plane of point `i` (Tukey reweighting from `start`) and its projection.
fn fit_one(
    i: usize,
    start: Option<Plane>,
    hood: &[(u32, f64)],
    pts: &[Point3],
    w: &[f64],
    noise: f64,
    iterations: usize,
) -> One {
    let v = |j: usize| Vector3::new(pts[j][0], pts[j][1], pts[j][2]);
    let unmoved = One { point: pts[i], normal: [0.0; 3], sigma: noise / w[i].sqrt(), moved: false };
    let Some(mut plane) = start else { return unmoved };
    let p: Vec<Vector3<f64>> = hood.iter().map(|&(j, _)| v(j as usize)).collect();
    // each neighbour's noise: one sample's over the square root of its count
    let sd: Vec<f64> = hood.iter().map(|&(j, _)| noise / w[j as usize].sqrt()).collect();
    let mut ww = vec![0.0; hood.len()];
    let mut fitted = None;
    for _ in 0..iterations.max(1) {
        for (m, (&(_, ws), q)) in hood.iter().zip(&p).enumerate() {
            let u = (q - plane.c).dot(&plane.n) / (TUKEY_C * sd[m]);
            ww[m] = if u.abs() < 1.0 { ws * (1.0 - u * u).powi(2) } else { 0.0 };
        }
        match weighted_plane(&p, &ww) {
            Some(t) => {
                plane = t.0;
                fitted = Some(t);
            }
            None => return unmoved,
        }
    }
    let Some((plane, sw)) = fitted else { return unmoved };
    let pi = v(i);
    let r = (pi - plane.c).dot(&plane.n);
    if r.abs() >= TUKEY_C * noise / w[i].sqrt() {
        return unmoved; // an outlier of its own plane: another surface's sample
    }
    let q = pi - plane.n * r;
    One {
        point: [q.x, q.y, q.z],
        normal: [plane.n.x, plane.n.y, plane.n.z],
        sigma: plane_sigma(&p, &ww, &sd, &plane, &pi, sw),
        moved: true,
    }
}

/// The standard uncertainty of the plane's offset at `at`: the weighted mean's at the centroid
/// plus the tilt's along the direction from the centroid to `at` (first-order propagation of
/// each neighbour's noise `sd` through the weighted fit).
fn plane_sigma(
    p: &[Vector3<f64>],
    ww: &[f64],
    sd: &[f64],
    plane: &Plane,
    at: &Vector3<f64>,
    sw: f64,
) -> f64 {
    let mut off = at - plane.c;
    off -= plane.n * off.dot(&plane.n);
    let rho = off.norm();
    let u = if rho > 0.0 { off / rho } else { Vector3::zeros() };
    let (mut var_c, mut num, mut den) = (0.0, 0.0, 0.0);
    for ((q, &wm), &s) in p.iter().zip(ww).zip(sd) {
        let t = (q - plane.c).dot(&u);
        var_c += wm * wm * s * s;
        num += wm * wm * s * s * t * t;
        den += wm * t * t;
    }
    let var_slope = if den > 0.0 { num / (den * den) } else { 0.0 };
    (var_c / (sw * sw) + rho * rho * var_slope).sqrt()
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;
    use rand::{Rng, SeedableRng};
    use rand_chacha::ChaCha8Rng;

    fn noisy_step(noise: f64, seed: u64) -> (Vec<Point3>, Vec<f64>) {
        // a 2 x 2 cm patch sampled every 0.5 mm, a 5 mm high step at x = 0
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let mut p = Vec::new();
        let mut truth = Vec::new();
        for i in 0..40 {
            for j in 0..40 {
                let (x, y) = (-0.01 + 0.0005 * i as f64, -0.01 + 0.0005 * j as f64);
                let z = if x > 0.0 { 0.005 } else { 0.0 };
                let e: f64 = (0..12).map(|_| rng.random::<f64>()).sum::<f64>() - 6.0;
                p.push([x, y, z + noise * e]);
                truth.push(z);
            }
        }
        (p, truth)
    }

    #[test]
    fn denoises_a_step_without_rounding_it() {
        let (p, truth) = noisy_step(0.0002, 1);
        let w = vec![1.0; p.len()];
        let fit = fit_surface(&p, &w, &SurfaceFitSettings::default(), Some(2)).unwrap();
        let rms = |q: &[Point3]| {
            (q.iter().zip(&truth).map(|(a, t)| (a[2] - t).powi(2)).sum::<f64>() / q.len() as f64)
                .sqrt()
        };
        let (before, after) = (rms(&p), rms(&fit.points));
        assert!(after < 0.45 * before, "{before} -> {after}");
        // the estimated noise is the true one (0.2 mm) within 25 % (measured: 15 % low)
        assert!((fit.noise_sigma / 0.0002 - 1.0).abs() < 0.25, "{}", fit.noise_sigma);
        // no point moved across the step
        for (a, t) in fit.points.iter().zip(&truth) {
            assert!((a[2] - t).abs() < 0.0015);
        }
    }

    #[test]
    fn the_same_for_any_thread_count() {
        let (p, _) = noisy_step(0.0002, 2);
        let w: Vec<f64> = (0..p.len()).map(|i| 1.0 + (i % 3) as f64).collect();
        let s = SurfaceFitSettings::default();
        assert_eq!(fit_surface(&p, &w, &s, Some(1)), fit_surface(&p, &w, &s, Some(2)));
    }

    #[test]
    fn bad_input_is_an_error() {
        let (p, _) = noisy_step(0.0002, 3);
        let w = vec![1.0; p.len()];
        let s = SurfaceFitSettings::default();
        assert!(fit_surface(&p[..5], &w[..5], &s, None).is_err());
        assert!(fit_surface(&p, &w[..10], &s, None).is_err());
        let mut bad = w.clone();
        bad[3] = 0.0;
        assert!(fit_surface(&p, &bad, &s, None).is_err());
        let s2 = SurfaceFitSettings { k: 4, ..s };
        assert!(fit_surface(&p, &w, &s2, None).is_err());
        let s3 = SurfaceFitSettings { noise_sigma: Some(f64::NAN), ..s };
        assert!(fit_surface(&p, &w, &s3, None).is_err());
    }
}
