//! Depth images of a triangle mesh, sampled at the pixel centres: a z-buffer rasteriser.
//!
//! [`crate::render::synthetic_depth`] gives each pixel the points that fall inside it, so the
//! front surface takes every pixel it touches and a depth edge moves by up to half a pixel. A
//! mesh sampled at the pixel centres has no such shift: each pixel sees the surface its central
//! ray meets first, as a ray cast would. The fusion's window refinement needs this: it compares
//! a depth camera that averages over a window of pixels (the Kinect v1's correlation window)
//! with the laser surface put through the same window, and half a pixel at the edges is the
//! whole of the error it is there to remove.
//!
//! A triangle's inverse depth is affine in the image (a plane through the camera's centre
//! projects that way), so screen-space barycentric coordinates interpolate `1/z` exactly.
//!
//! Camera frame: x right, y down, z along the optical axis (OpenCV's); pixel `(u, v)` is centred
//! at integer coordinates; images are row-major, index `v * width + u`.

use rayon::prelude::*;

use crate::error::{Error, Result};
use crate::points::{validate_points, Point3};
use crate::pool::run_in_pool;
use crate::render::DeviceCamera;
use crate::transform::{isometry_from_matrix, transform_point, Matrix4x4};

/// A vertex in the image: `(u, v, 1/z)`; `1/z` is NaN for a vertex nearer than the near plane.
type Projected = [f64; 3];

/// The depth along the optical axis of the first surface each pixel centre's ray meets, for a
/// mesh whose vertices `t_camera_mesh` maps into the camera frame; NaN where no triangle covers
/// the pixel centre. Triangles with a vertex nearer than `min_depth` (> 0) are skipped.
///
/// The triangles are split among the threads, each with its own depth buffer, and the buffers
/// are merged by the minimum: the result does not depend on the thread count.
///
/// # Errors
/// A camera with distortion (a mesh is rasterised through a pinhole), bad intrinsics or size,
/// non-finite vertices, a triangle index out of range, a `min_depth` that is not finite and
/// > 0, a transform that is not rigid, or `num_threads` = 0.
///
/// ```
/// use rangefuse_core::depth::Intrinsics;
/// use rangefuse_core::raster::mesh_depth;
/// use rangefuse_core::render::DeviceCamera;
/// use rangefuse_core::transform::IDENTITY;
/// // A square at z = 2 covering the whole 4 x 4 image.
/// let v = [[-10.0, -10.0, 2.0], [10.0, -10.0, 2.0], [10.0, 10.0, 2.0], [-10.0, 10.0, 2.0]];
/// let t = [[0, 1, 2], [0, 2, 3]];
/// let cam = DeviceCamera::pinhole(Intrinsics { fx: 2.0, fy: 2.0, cx: 1.5, cy: 1.5 }, 4, 4);
/// let depth = mesh_depth(&v, &t, &IDENTITY, &cam, 1e-6, None).unwrap();
/// assert!(depth.iter().all(|&z| (z - 2.0).abs() < 1e-12));
/// ```
pub fn mesh_depth(
    vertices: &[Point3],
    triangles: &[[u32; 3]],
    t_camera_mesh: &Matrix4x4,
    camera: &DeviceCamera,
    min_depth: f64,
    num_threads: Option<usize>,
) -> Result<Vec<f64>> {
    camera.validate()?;
    if let Some(&k) = camera.distortion.iter().find(|&&k| k != 0.0) {
        return Err(Error::InvalidParameter {
            arg: "distortion",
            value: k,
            expected: "0 (a mesh is rasterised through a pinhole camera)",
        });
    }
    if !(min_depth.is_finite() && min_depth > 0.0) {
        return Err(Error::InvalidParameter {
            arg: "min_depth",
            value: min_depth,
            expected: "finite and > 0",
        });
    }
    validate_points("vertices", vertices, 0)?;
    let n = vertices.len();
    if let Some(&i) = triangles.iter().flatten().find(|&&i| i as usize >= n) {
        return Err(Error::IndexOutOfRange { arg: "triangles", index: i as usize, len: n });
    }
    let iso = isometry_from_matrix("t_camera_mesh", t_camera_mesh)?;
    let (w, h) = (camera.width, camera.height);
    let k = camera.intrinsics;
    run_in_pool(num_threads, || {
        let projected: Vec<Projected> = vertices
            .par_iter()
            .map(|p| {
                let c = transform_point(&iso, p);
                if c[2] >= min_depth {
                    [k.fx * c[0] / c[2] + k.cx, k.fy * c[1] / c[2] + k.cy, 1.0 / c[2]]
                } else {
                    [f64::NAN; 3]
                }
            })
            .collect();
        // A few chunks per thread: enough to balance, few enough that the buffers stay cheap.
        let pieces = 4 * rayon::current_num_threads().max(1);
        let chunk = triangles.len().div_ceil(pieces).max(1024);
        let buffer = triangles
            .par_chunks(chunk)
            .map(|part| {
                let mut zbuf = vec![f64::INFINITY; w * h];
                for t in part {
                    let abc = t.map(|i| projected[i as usize]);
                    draw_triangle(&abc, w, h, &mut zbuf);
                }
                zbuf
            })
            .reduce_with(|mut a, b| {
                a.iter_mut().zip(&b).for_each(|(x, &y)| *x = x.min(y));
                a
            })
            .unwrap_or_else(|| vec![f64::INFINITY; w * h]);
        buffer.into_iter().map(|z| if z.is_finite() { z } else { f64::NAN }).collect()
    })
}

/// Writes the triangle's depth at every pixel centre it covers into `zbuf` where it is nearer.
/// A centre on a shared edge counts for both triangles (the minimum decides).
#[inline]
fn draw_triangle(abc: &[Projected; 3], w: usize, h: usize, zbuf: &mut [f64]) {
    let [a, b, c] = *abc;
    if !(a[2].is_finite() && b[2].is_finite() && c[2].is_finite()) {
        return;
    }
    let area = (b[0] - a[0]) * (c[1] - a[1]) - (c[0] - a[0]) * (b[1] - a[1]);
    if area == 0.0 || !area.is_finite() {
        return;
    }
    let (umin, umax) = (a[0].min(b[0]).min(c[0]), a[0].max(b[0]).max(c[0]));
    let (vmin, vmax) = (a[1].min(b[1]).min(c[1]), a[1].max(b[1]).max(c[1]));
    // Pixel centres inside the bounding box, clipped to the image (casts of values already
    // clamped to [0, size - 1] are exact).
    if umax < 0.0 || vmax < 0.0 || umin > (w - 1) as f64 || vmin > (h - 1) as f64 {
        return;
    }
    let (u0, u1) = (umin.ceil().max(0.0) as usize, umax.floor().min((w - 1) as f64) as usize);
    let (v0, v1) = (vmin.ceil().max(0.0) as usize, vmax.floor().min((h - 1) as f64) as usize);
    let inv_area = 1.0 / area;
    for v in v0..=v1 {
        let y = v as f64;
        for u in u0..=u1 {
            let x = u as f64;
            let la = ((b[0] - x) * (c[1] - y) - (c[0] - x) * (b[1] - y)) * inv_area;
            let lb = ((c[0] - x) * (a[1] - y) - (a[0] - x) * (c[1] - y)) * inv_area;
            let lc = 1.0 - la - lb;
            if la < 0.0 || lb < 0.0 || lc < 0.0 {
                continue;
            }
            let inv_z = la * a[2] + lb * b[2] + lc * c[2];
            if inv_z > 0.0 {
                let cell = &mut zbuf[v * w + u];
                *cell = cell.min(1.0 / inv_z);
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::depth::Intrinsics;
    use crate::transform::IDENTITY;

    fn camera(w: usize, h: usize) -> DeviceCamera {
        DeviceCamera::pinhole(Intrinsics { fx: 100.0, fy: 100.0, cx: 31.5, cy: 23.5 }, w, h)
    }

    /// A tilted plane z = 2 + 0.1 x, as two triangles larger than the view.
    fn plane() -> (Vec<Point3>, Vec<[u32; 3]>) {
        let z = |x: f64| 2.0 + 0.1 * x;
        let v = vec![
            [-5.0, -5.0, z(-5.0)],
            [5.0, -5.0, z(5.0)],
            [5.0, 5.0, z(5.0)],
            [-5.0, 5.0, z(-5.0)],
        ];
        (v, vec![[0, 1, 2], [0, 2, 3]])
    }

    #[test]
    fn a_plane_is_sampled_exactly_at_the_pixel_centres() {
        let cam = camera(64, 48);
        let (v, t) = plane();
        let d = mesh_depth(&v, &t, &IDENTITY, &cam, 1e-6, Some(2)).unwrap();
        for row in 0..48 {
            for col in 0..64 {
                // The ray (x/z, y/z) = ((u - cx)/fx, ...) meets z = 2 + 0.1 x at z = 2 / (1 - 0.1 rx).
                let rx = (col as f64 - 31.5) / 100.0;
                let want = 2.0 / (1.0 - 0.1 * rx);
                assert!((d[row * 64 + col] - want).abs() < 1e-12, "{row} {col}");
            }
        }
    }

    #[test]
    fn the_nearer_surface_wins_and_an_edge_falls_between_pixel_centres() {
        let cam = camera(64, 48);
        let (mut v, mut t) = plane();
        // A box top at z = 1 whose left edge projects to u = 40.3: pixel 40 misses it, 41 does
        // not (the centre of pixel u looks along x/z = (u - 31.5) / 100).
        let x0 = (40.3 - 31.5) / 100.0;
        v.extend([[x0, -5.0, 1.0], [5.0, -5.0, 1.0], [5.0, 5.0, 1.0], [x0, 5.0, 1.0]]);
        t.extend([[4, 5, 6], [4, 6, 7]]);
        let d = mesh_depth(&v, &t, &IDENTITY, &cam, 1e-6, None).unwrap();
        assert_eq!(d[10 * 64 + 41], 1.0);
        assert!(d[10 * 64 + 40] > 2.0);
    }

    #[test]
    fn uncovered_pixels_are_nan_and_threads_do_not_change_the_image() {
        let cam = camera(64, 48);
        let v = vec![[0.0, 0.0, 1.0], [0.1, 0.0, 1.0], [0.0, 0.1, 1.0]];
        let t = vec![[0, 1, 2]];
        let one = mesh_depth(&v, &t, &IDENTITY, &cam, 1e-6, Some(1)).unwrap();
        let two = mesh_depth(&v, &t, &IDENTITY, &cam, 1e-6, Some(2)).unwrap();
        assert_eq!(
            one.iter().filter(|z| z.is_finite()).count(),
            two.iter().filter(|z| z.is_finite()).count()
        );
        assert!(one.iter().zip(&two).all(|(a, b)| a == b || (a.is_nan() && b.is_nan())));
        assert!(one[0].is_nan());
        assert_eq!(one[24 * 64 + 32], 1.0);
    }

    #[test]
    fn bad_input_is_an_error_naming_the_argument() {
        let cam = camera(8, 8);
        let v = vec![[0.0, 0.0, 1.0]; 3];
        let bad = mesh_depth(&v, &[[0, 1, 3]], &IDENTITY, &cam, 1e-6, None);
        assert!(matches!(bad, Err(Error::IndexOutOfRange { arg: "triangles", index: 3, len: 3 })));
        let mut distorted = cam;
        distorted.distortion[0] = 0.1;
        let bad = mesh_depth(&v, &[[0, 1, 2]], &IDENTITY, &distorted, 1e-6, None);
        assert!(matches!(bad, Err(Error::InvalidParameter { arg: "distortion", .. })));
        let bad = mesh_depth(&v, &[[0, 1, 2]], &IDENTITY, &cam, 0.0, None);
        assert!(matches!(bad, Err(Error::InvalidParameter { arg: "min_depth", .. })));
        let nan = vec![[f64::NAN, 0.0, 1.0]; 3];
        assert!(matches!(
            mesh_depth(&nan, &[[0, 1, 2]], &IDENTITY, &cam, 1e-6, None),
            Err(Error::NonFinite { arg: "vertices", .. })
        ));
    }
}
