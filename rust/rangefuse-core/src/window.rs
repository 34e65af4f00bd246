//! Kernels of the fusion's window refinement: the surface of an organised scan, and the
//! normal equations of one projective point-to-plane step.
//!
//! The refinement (Python, `rangefuse.fusion.window_refine`) draws the laser's surface into
//! the Kinect's image ([`crate::raster::mesh_depth`]), averages it over the Kinect's
//! correlation window (OpenCV's box filter) and fits the Kinect's pixels onto that model pixel
//! for pixel. [`grid_mesh`] makes the surface from the scanner's own grid of profiles x angles,
//! [`window_normal_equations`] sums one step's 6 x 6 system.

use crate::depth::Intrinsics;
use crate::error::{Error, Result};
use crate::points::{require_positive, validate_points, Point3};
use crate::pool::{chunked_reduce, run_in_pool};

/// The triangles joining the neighbours of an organised scan: `grid` holds, row-major over
/// `rows x cols` cells, the index of the point in each cell or -1. A cell of four points gives
/// two triangles (split along its a-c diagonal, or along b-d where a-c is too long); a cell
/// with one corner missing, one; no triangle keeps an edge of `max_edge` or longer, so the gaps
/// the scanner did not see stay open.
///
/// # Errors
/// `grid` not `rows * cols` long, an index out of range (other than -1), non-finite points,
/// `max_edge` not finite and > 0.
///
/// ```
/// use rangefuse_core::window::grid_mesh;
/// let pts = [[0.0, 0.0, 0.0], [0.0, 1.0, 0.0], [1.0, 1.0, 0.0], [1.0, 0.0, 0.0]];
/// // Cell (0, 0) = a, (1, 0) = b, (1, 1) = c, (0, 1) = d.
/// let grid = [0, 3, 1, 2];
/// assert_eq!(grid_mesh(&pts, &grid, 2, 2, 2.0).unwrap(), vec![[0, 1, 2], [0, 2, 3]]);
/// assert!(grid_mesh(&pts, &grid, 2, 2, 1.2).unwrap().is_empty()); // the diagonals are 1.41
/// ```
pub fn grid_mesh(
    points: &[Point3],
    grid: &[i64],
    rows: usize,
    cols: usize,
    max_edge: f64,
) -> Result<Vec<[u32; 3]>> {
    validate_points("points", points, 0)?;
    let max_edge = require_positive("max_edge", max_edge)?;
    if rows.checked_mul(cols) != Some(grid.len()) {
        return Err(Error::ShapeMismatch {
            arg: "grid",
            expected: format!("{rows} x {cols} = rows x cols cells"),
            got: format!("{} cells", grid.len()),
        });
    }
    let n = points.len();
    if let Some(&i) = grid.iter().find(|&&i| i < -1 || i >= n as i64) {
        return Err(Error::IndexOutOfRange { arg: "grid", index: i.max(0) as usize, len: n });
    }
    let limit = max_edge * max_edge;
    let at = |r: usize, c: usize| -> Option<u32> {
        let i = grid[r * cols + c];
        (i >= 0).then_some(i as u32)
    };
    let short = |i: Option<u32>, j: Option<u32>| -> bool {
        match (i, j) {
            (Some(i), Some(j)) => {
                let (p, q) = (points[i as usize], points[j as usize]);
                (p[0] - q[0]).powi(2) + (p[1] - q[1]).powi(2) + (p[2] - q[2]).powi(2) < limit
            }
            _ => false,
        }
    };
    let mut out = Vec::new();
    for r in 0..rows.saturating_sub(1) {
        for c in 0..cols.saturating_sub(1) {
            let (a, b, cc, d) = (at(r, c), at(r + 1, c), at(r + 1, c + 1), at(r, c + 1));
            let (ab, bc, cd, da) = (short(a, b), short(b, cc), short(cc, d), short(d, a));
            if short(a, cc) {
                if ab && bc {
                    out.push([a.unwrap(), b.unwrap(), cc.unwrap()]);
                }
                if cd && da {
                    out.push([a.unwrap(), cc.unwrap(), d.unwrap()]);
                }
            } else if short(b, d) {
                if ab && da {
                    out.push([a.unwrap(), b.unwrap(), d.unwrap()]);
                }
                if bc && cd {
                    out.push([b.unwrap(), cc.unwrap(), d.unwrap()]);
                }
            }
        }
    }
    Ok(out)
}

/// One projective point-to-plane step's sums: `ata` (6 x 6), `atr` (6), the pixels used and
/// the sum of their squared residuals.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct NormalEquations {
    /// `sum a a^T` over the pixels, `a = [q x n, n]`.
    pub ata: [[f64; 6]; 6],
    /// `sum a r`.
    pub atr: [f64; 6],
    /// Pixels that took part.
    pub count: usize,
    /// `sum r^2`, metres squared.
    pub sum_r2: f64,
}

/// The normal equations of moving a model surface onto a depth camera's pixels, pixel for
/// pixel: at each interior pixel where the model (`model`, depth along the optical axis, 0 or
/// NaN for none) and its four neighbours exist and the camera has a reading (`depth` > 0), `q`
/// is the model's point on the pixel's ray, `n` its normal from the neighbours, `p` the
/// camera's point, and `r = n . (p - q)`; pixels with `|r| >= gate` are left out. The step
/// `xi = (omega, v)` solving `ata xi = atr` moves the model by `q -> q + omega x q + v`.
/// Summed in fixed chunks: the result does not depend on the thread count.
///
/// # Errors
/// Images not `width * height`, a non-positive or non-finite gate, bad intrinsics,
/// `num_threads` = 0.
///
/// ```
/// use rangefuse_core::depth::Intrinsics;
/// use rangefuse_core::window::window_normal_equations;
/// // A model plane at z = 2 and a camera that sees it 1 mm nearer: r = -1 mm everywhere.
/// let k = Intrinsics { fx: 10.0, fy: 10.0, cx: 2.0, cy: 2.0 };
/// let model = vec![2.0; 25];
/// let depth = vec![1.999; 25];
/// let ne = window_normal_equations(&model, &depth, 5, 5, &k, 0.01, None).unwrap();
/// assert_eq!(ne.count, 9);
/// assert!((ne.sum_r2 / 9.0 - 1e-6).abs() < 1e-12);
/// ```
pub fn window_normal_equations(
    model: &[f64],
    depth: &[f64],
    width: usize,
    height: usize,
    intrinsics: &Intrinsics,
    gate: f64,
    num_threads: Option<usize>,
) -> Result<NormalEquations> {
    let gate = require_positive("gate", gate)?;
    intrinsics.validate()?;
    for (arg, img) in [("model", model), ("depth", depth)] {
        if width.checked_mul(height) != Some(img.len()) {
            return Err(Error::ShapeMismatch {
                arg,
                expected: format!("({height}, {width})"),
                got: format!("{} pixels", img.len()),
            });
        }
    }
    let k = *intrinsics;
    let point = |i: usize, z: f64| -> Point3 {
        let (u, v) = ((i % width) as f64, (i / width) as f64);
        [(u - k.cx) / k.fx * z, (v - k.cy) / k.fy * z, z]
    };
    let has = |z: f64| z.is_finite() && z > 0.0;
    let zero = || NormalEquations { ata: [[0.0; 6]; 6], atr: [0.0; 6], count: 0, sum_r2: 0.0 };
    run_in_pool(num_threads, || {
        chunked_reduce(
            width * height,
            zero,
            |mut acc, i| {
                let (u, v) = (i % width, i / width);
                if u == 0 || v == 0 || u + 1 == width || v + 1 == height {
                    return acc;
                }
                let (zq, zp) = (model[i], depth[i]);
                let near = [model[i - 1], model[i + 1], model[i - width], model[i + width]];
                if !(has(zq) && has(zp) && near.iter().all(|&z| has(z))) {
                    return acc;
                }
                let q = point(i, zq);
                let (l, r) = (point(i - 1, near[0]), point(i + 1, near[1]));
                let (up, down) = (point(i - width, near[2]), point(i + width, near[3]));
                let du = [r[0] - l[0], r[1] - l[1], r[2] - l[2]];
                let dv = [down[0] - up[0], down[1] - up[1], down[2] - up[2]];
                let mut n = cross(&du, &dv);
                let len = (n[0] * n[0] + n[1] * n[1] + n[2] * n[2]).sqrt();
                if !(len > 0.0) {
                    return acc;
                }
                n = [n[0] / len, n[1] / len, n[2] / len];
                let p = point(i, zp);
                let res = n[0] * (p[0] - q[0]) + n[1] * (p[1] - q[1]) + n[2] * (p[2] - q[2]);
                if !(res.abs() < gate) {
                    return acc;
                }
                let qn = cross(&q, &n);
                let a = [qn[0], qn[1], qn[2], n[0], n[1], n[2]];
                for (row, &ar) in acc.ata.iter_mut().zip(&a) {
                    for (cell, &ac) in row.iter_mut().zip(&a) {
                        *cell += ar * ac;
                    }
                }
                for (cell, &ar) in acc.atr.iter_mut().zip(&a) {
                    *cell += ar * res;
                }
                acc.count += 1;
                acc.sum_r2 += res * res;
                acc
            },
            |mut a, b| {
                for (ra, rb) in a.ata.iter_mut().zip(&b.ata) {
                    ra.iter_mut().zip(rb).for_each(|(x, y)| *x += y);
                }
                a.atr.iter_mut().zip(&b.atr).for_each(|(x, y)| *x += y);
                a.count += b.count;
                a.sum_r2 += b.sum_r2;
                a
            },
        )
    })
}

#[inline]
fn cross(a: &Point3, b: &Point3) -> Point3 {
    [a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0]]
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_missing_corner_leaves_one_triangle_and_a_gap_none() {
        let pts = [[0.0, 0.0, 0.0], [0.0, 1.0, 0.0], [1.0, 1.0, 0.0]];
        // a = 0, b = 1, c = 2, d missing.
        assert_eq!(grid_mesh(&pts, &[0, -1, 1, 2], 2, 2, 2.0).unwrap(), vec![[0, 1, 2]]);
        let far = [[0.0, 0.0, 0.0], [0.0, 1.0, 0.0], [1.0, 1.0, 5.0], [1.0, 0.0, 0.0]];
        // c is 5 above: a-c is too long, b-d is not, but a b d is the only triangle left.
        assert_eq!(grid_mesh(&far, &[0, 3, 1, 2], 2, 2, 2.0).unwrap(), vec![[0, 1, 3]]);
    }

    #[test]
    fn grid_errors_name_the_argument() {
        let pts = [[0.0; 3]; 2];
        assert!(matches!(
            grid_mesh(&pts, &[0, 1, -1], 2, 2, 1.0),
            Err(Error::ShapeMismatch { arg: "grid", .. })
        ));
        assert!(matches!(
            grid_mesh(&pts, &[0, 1, 2, -1], 2, 2, 1.0),
            Err(Error::IndexOutOfRange { arg: "grid", .. })
        ));
        assert!(matches!(
            grid_mesh(&pts, &[0, 1, -1, -1], 2, 2, 0.0),
            Err(Error::InvalidParameter { arg: "max_edge", .. })
        ));
    }

    #[test]
    fn a_plane_moved_along_its_normal_has_that_residual_everywhere() {
        // A tilted model plane; the camera sees it moved by (1, -2, 3) mm, of which only the
        // part along the normal shows; the sums do not depend on the thread count.
        let k = Intrinsics { fx: 50.0, fy: 50.0, cx: 15.5, cy: 11.5 };
        let (w, h) = (32, 24);
        let plane = |n: [f64; 3], d: f64| -> Vec<f64> {
            (0..w * h)
                .map(|i| {
                    let (u, v) = ((i % w) as f64, (i / w) as f64);
                    let ray = [(u - k.cx) / k.fx, (v - k.cy) / k.fy, 1.0];
                    d / (n[0] * ray[0] + n[1] * ray[1] + n[2] * ray[2])
                })
                .collect()
        };
        let n = {
            let m = [0.2f64, -0.1, 1.0];
            let l = (m[0] * m[0] + m[1] * m[1] + m[2] * m[2]).sqrt();
            [m[0] / l, m[1] / l, m[2] / l]
        };
        let shift = [0.001, -0.002, 0.003];
        let offset = n[0] * shift[0] + n[1] * shift[1] + n[2] * shift[2];
        let model = plane(n, 2.0);
        let depth = plane(n, 2.0 + offset);
        let ne = window_normal_equations(&model, &depth, w, h, &k, 0.01, Some(2)).unwrap();
        assert_eq!(ne.count, (w - 2) * (h - 2));
        // Every residual is the offset along the normal.
        assert!((ne.sum_r2 / ne.count as f64 - offset * offset).abs() < 1e-12);
        let one = window_normal_equations(&model, &depth, w, h, &k, 0.01, Some(1)).unwrap();
        assert_eq!(one, ne);
    }
}
