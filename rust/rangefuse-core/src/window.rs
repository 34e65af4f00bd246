//! The fusion's window refinement: a depth camera's pixels fitted onto a scan's surface seen
//! through the camera's averaging window.
//!
//! The Kinect v1 averages disparity over a correlation window (9 x 9 pixels), which moves its
//! depth edges. [`window_refine`] makes the laser's surface from the scanner's own grid of
//! profiles x angles ([`grid_mesh`]), and at each step draws it into the Kinect's image
//! ([`crate::raster::mesh_depth`]), averages it in inverse depth over the same window of valid
//! pixels ([`box_mean`], OpenCV's normalised box filter with replicated borders) and fits the
//! Kinect's pixels onto that model pixel for pixel ([`window_normal_equations`]: projective
//! point-to-plane pairs, as in KinectFusion, Newcombe et al. 2011), all in one call.

use nalgebra::{Matrix6, Vector6};

use crate::depth::Intrinsics;
use crate::error::{Error, Result};
use crate::points::{require_positive, validate_points, Point3};
use crate::pool::{chunked_reduce, run_in_pool};
use crate::raster::mesh_depth;
use crate::render::DeviceCamera;
use crate::transform::Matrix4x4;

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

/// The mean of each pixel's `k x k` box (`k` odd), borders replicated: OpenCV's normalised box
/// filter on a float32 image (`cv2.blur(img, (k, k), borderType=BORDER_REPLICATE)`), whose sums
/// run in float64 along the rows, then down the columns, and whose means are rounded to float32.
///
/// # Errors
/// `img` not `width * height` pixels, an even or zero `k`.
///
/// ```
/// use rangefuse_core::window::box_mean;
/// let img = [0.0, 0.0, 9.0, 0.0, 0.0, 0.0];
/// // 3 x 3 boxes over a 3 x 2 image (borders replicated): the 9 counts up to 4 times.
/// let m = box_mean(&img, 3, 2, 3).unwrap();
/// assert_eq!(m, vec![0.0, 2.0, 4.0, 0.0, 1.0, 2.0]);
/// ```
pub fn box_mean(img: &[f32], width: usize, height: usize, k: usize) -> Result<Vec<f32>> {
    if width.checked_mul(height) != Some(img.len()) || width == 0 {
        return Err(Error::ShapeMismatch {
            arg: "img",
            expected: format!("({height}, {width})"),
            got: format!("{} pixels", img.len()),
        });
    }
    if k.is_multiple_of(2) {
        return Err(Error::InvalidParameter { arg: "k", value: k as f64, expected: "odd" });
    }
    let r = (k / 2) as isize;
    let clamp = |i: isize, n: usize| i.clamp(0, n as isize - 1) as usize;
    let mut rows = vec![0.0f64; img.len()];
    for (src, dst) in img.chunks_exact(width).zip(rows.chunks_exact_mut(width)) {
        let at = |x: isize| f64::from(src[clamp(x, width)]);
        let mut s: f64 = (-r..=r).map(at).sum();
        dst[0] = s;
        for x in 1..width as isize {
            s += at(x + r) - at(x - 1 - r);
            dst[x as usize] = s;
        }
    }
    let scale = 1.0 / (k * k) as f64;
    let mut out = vec![0.0f32; img.len()];
    let row = |y: isize| clamp(y, height) * width;
    for x in 0..width {
        // OpenCV's column sums: the first k - 1 rows, then per output row add the newest and,
        // after writing, take the oldest off.
        let mut sum: f64 = (-r..r).map(|y| rows[row(y) + x]).sum();
        for y in 0..height as isize {
            let s0 = sum + rows[row(y + r) + x];
            out[y as usize * width + x] = (s0 * scale) as f32;
            sum = s0 - rows[row(y - r) + x];
        }
    }
    Ok(out)
}

/// The constants of [`window_refine`], with the window's side, the residual gate and the step
/// budget (the fusion's `align.kinect_window_px`, `align.max_correspondence_distance_m` and
/// `align.window_iterations`).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct WindowSettings {
    /// Side of the camera's averaging window, pixels (odd; 1 = none). Default 9, the Kinect
    /// v1's correlation window (ROS kinect_calibration/technical).
    pub window_px: usize,
    /// Pixels whose residual is this large or larger are left out, metres. Default 0.01.
    pub gate: f64,
    /// Steps at most. Default 8.
    pub max_steps: usize,
    /// A pixel's model takes part when the surface covers this share of the valid pixels in
    /// its window. Default 0.95.
    pub min_cover: f32,
    /// ... and its window holds this share of valid pixels. Default 0.6 (the simulated Kinect
    /// gives no reading below it: `rangefuse.simulate.KinectV1.min_window_fill`).
    pub min_fill: f32,
    /// Converged when a step turns by less than this, radians (default 1e-4, 0.006 deg), ...
    pub step_rad: f64,
    /// ... and moves by less than this, metres (default 2e-5): the iterate wanders by about
    /// 0.005 deg between rasterisations.
    pub step_m: f64,
    /// Fewer pixels in a step fail the refinement. Default 1000.
    pub min_pixels: usize,
    /// A step whose 6 x 6 system has a larger condition number fails it (the pixels do not
    /// constrain all six degrees of freedom). Default 1e12.
    pub max_condition: f64,
}

impl Default for WindowSettings {
    fn default() -> Self {
        WindowSettings {
            window_px: 9,
            gate: 0.01,
            max_steps: 8,
            min_cover: 0.95,
            min_fill: 0.6,
            step_rad: 1e-4,
            step_m: 2e-5,
            min_pixels: 1000,
            max_condition: 1e12,
        }
    }
}

/// How [`window_refine`] ended.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum WindowStop {
    /// Converged: the last step was small.
    SmallStep,
    /// Converged: the last step undid the one before (pixels switching across an edge as the
    /// model moves); half of it was taken, the fixed point between the two.
    TwoCycle,
    /// The grid forms no triangle.
    NoSurface,
    /// A step had fewer than `min_pixels` pixels.
    TooFewPixels,
    /// A step's system was too ill-conditioned.
    Unconstrained,
    /// `max_steps` steps without converging.
    NoConvergence,
}

impl WindowStop {
    /// Whether the refinement converged (its transform is to be kept).
    pub fn converged(self) -> bool {
        matches!(self, WindowStop::SmallStep | WindowStop::TwoCycle)
    }

    /// A short name: "small_step", "two_cycle", "no_surface", "too_few_pixels",
    /// "unconstrained", "no_convergence".
    pub fn name(self) -> &'static str {
        match self {
            WindowStop::SmallStep => "small_step",
            WindowStop::TwoCycle => "two_cycle",
            WindowStop::NoSurface => "no_surface",
            WindowStop::TooFewPixels => "too_few_pixels",
            WindowStop::Unconstrained => "unconstrained",
            WindowStop::NoConvergence => "no_convergence",
        }
    }
}

/// What [`window_refine`] did.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct WindowRefinement {
    /// The refined transform when it converged, else the one given.
    pub t_camera_mesh: Matrix4x4,
    /// How it ended.
    pub stop: WindowStop,
    /// Steps taken (0 without a surface).
    pub steps: usize,
    /// Pixels in the last step.
    pub pixels: usize,
    /// RMS of the last step's residuals, metres (NaN without a step or a pixel).
    pub rmse: f64,
}

/// The twist `(omega, v)` to apply after a step, and whether to stop there: the step itself,
/// and stop, when it is small; half of it, and stop, when it undoes the last step (a two-cycle:
/// the fixed point between the two); else the step, and go on.
fn increment(
    step: &Vector6<f64>,
    prev: Option<&Vector6<f64>>,
    s: &WindowSettings,
) -> (Vector6<f64>, Option<WindowStop>) {
    let small = |x: &Vector6<f64>| {
        x.fixed_rows::<3>(0).norm() < s.step_rad && x.fixed_rows::<3>(3).norm() < s.step_m
    };
    if small(step) {
        return (*step, Some(WindowStop::SmallStep));
    }
    if let Some(p) = prev {
        if small(&(step + p)) {
            return (step / 2.0, Some(WindowStop::TwoCycle));
        }
    }
    (*step, None)
}

/// `[R | t]` of a rotation vector (axis times angle, radians) and a translation: OpenCV's
/// Rodrigues formula `R = cos(a) I + (1 - cos(a)) r r^T + sin(a) [r]x`.
fn twist_matrix(xi: &Vector6<f64>) -> Matrix4x4 {
    let (w, v) = ([xi[0], xi[1], xi[2]], [xi[3], xi[4], xi[5]]);
    let a = (w[0] * w[0] + w[1] * w[1] + w[2] * w[2]).sqrt();
    let mut m =
        [[1.0, 0.0, 0.0, v[0]], [0.0, 1.0, 0.0, v[1]], [0.0, 0.0, 1.0, v[2]], [0.0, 0.0, 0.0, 1.0]];
    if a < f64::EPSILON {
        return m;
    }
    let r = [w[0] / a, w[1] / a, w[2] / a];
    let (c, s) = (a.cos(), a.sin());
    let skew = [[0.0, -r[2], r[1]], [r[2], 0.0, -r[0]], [-r[1], r[0], 0.0]];
    for i in 0..3 {
        for j in 0..3 {
            let eye = if i == j { 1.0 } else { 0.0 };
            m[i][j] = c * eye + (1.0 - c) * r[i] * r[j] + s * skew[i][j];
        }
    }
    m
}

fn mat_mul(a: &Matrix4x4, b: &Matrix4x4) -> Matrix4x4 {
    let mut out = [[0.0; 4]; 4];
    for (i, row) in out.iter_mut().enumerate() {
        for (j, cell) in row.iter_mut().enumerate() {
            *cell = (0..4).map(|k| a[i][k] * b[k][j]).sum();
        }
    }
    out
}

/// Refines `t_camera_mesh` (the scan's points into the camera frame) so that the camera's
/// pixels meet the scan's surface seen through the camera's averaging window.
///
/// The surface is the scan's grid ([`grid_mesh`] of `points`, `grid`, `max_edge`). Each step
/// draws it at the pixel centres ([`mesh_depth`]), averages it in inverse depth over the
/// `window_px` box of the camera's valid pixels where it covers `min_cover` of them (and the
/// box holds `min_fill` valid pixels), and solves the linearised point-to-plane fit of the
/// camera's pixels onto that model ([`window_normal_equations`]); the model is drawn again
/// at each step, until a step is small or undoes the last one ([`WindowStop`]).
///
/// `depth` is the camera's image (`width * height`, metres along the optical axis, 0 where no
/// reading). All steps run in one rayon pool of `num_threads` (the caller's without); the
/// result does not depend on the thread count.
///
/// # Errors
/// Those of [`grid_mesh`], [`mesh_depth`] and [`window_normal_equations`]; a `depth` image of
/// another size than the camera's; an even `window_px`.
///
/// ```
/// use rangefuse_core::depth::Intrinsics;
/// use rangefuse_core::render::DeviceCamera;
/// use rangefuse_core::transform::IDENTITY;
/// use rangefuse_core::window::{window_refine, WindowSettings, WindowStop};
/// // A 40 x 40 grid over a plane at z = 1 and a camera that sees the plane at z = 1 too:
/// // the first step is zero.
/// let pts: Vec<[f64; 3]> =
///     (0..1600).map(|i| [(i % 40) as f64 * 0.05 - 1.0, (i / 40) as f64 * 0.05 - 1.0, 1.0]).collect();
/// let grid: Vec<i64> = (0..1600).collect();
/// let cam = DeviceCamera::pinhole(Intrinsics { fx: 50.0, fy: 50.0, cx: 31.5, cy: 23.5 }, 64, 48);
/// let depth = vec![1.0; 64 * 48];
/// let s = WindowSettings { min_pixels: 100, ..WindowSettings::default() };
/// let r = window_refine(&pts, &grid, 40, 40, 0.1, &IDENTITY, &depth, &cam, &s, None).unwrap();
/// assert_eq!(r.stop, WindowStop::Unconstrained); // a plane fixes only 3 of 6 degrees of freedom
/// ```
#[allow(clippy::too_many_arguments)]
pub fn window_refine(
    points: &[Point3],
    grid: &[i64],
    rows: usize,
    cols: usize,
    max_edge: f64,
    t_camera_mesh: &Matrix4x4,
    depth: &[f64],
    camera: &DeviceCamera,
    settings: &WindowSettings,
    num_threads: Option<usize>,
) -> Result<WindowRefinement> {
    let s = settings;
    let (w, h) = (camera.width, camera.height);
    if w.checked_mul(h) != Some(depth.len()) {
        return Err(Error::ShapeMismatch {
            arg: "depth",
            expected: format!("({h}, {w}), the camera's size"),
            got: format!("{} pixels", depth.len()),
        });
    }
    if s.window_px.is_multiple_of(2) {
        return Err(Error::InvalidParameter {
            arg: "window_px",
            value: s.window_px as f64,
            expected: "odd",
        });
    }
    let tri = grid_mesh(points, grid, rows, cols, max_edge)?;
    let failed = |stop, steps, pixels, rmse| WindowRefinement {
        t_camera_mesh: *t_camera_mesh,
        stop,
        steps,
        pixels,
        rmse,
    };
    if tri.is_empty() {
        return Ok(failed(WindowStop::NoSurface, 0, 0, f64::NAN));
    }
    run_in_pool(num_threads, || {
        let valid: Vec<bool> = depth.iter().map(|&z| z > 0.0).collect();
        let as_f32 = |b: &[bool]| b.iter().map(|&v| f32::from(u8::from(v))).collect::<Vec<f32>>();
        let box_valid = box_mean(&as_f32(&valid), w, h, s.window_px)?;
        let k = camera.intrinsics;
        let mut t = *t_camera_mesh;
        let mut prev: Option<Vector6<f64>> = None;
        let (mut pixels, mut rmse) = (0, f64::NAN);
        for step_no in 1..=s.max_steps {
            let z = mesh_depth(points, &tri, &t, camera, 1e-6, None)?;
            let seen: Vec<bool> = valid.iter().zip(&z).map(|(&v, &z)| v && z.is_finite()).collect();
            let inv: Vec<f32> = seen
                .iter()
                .zip(&z)
                .map(|(&s, &z)| if s { (1.0 / z) as f32 } else { 0.0 })
                .collect();
            let (box_seen, box_inv) =
                (box_mean(&as_f32(&seen), w, h, s.window_px)?, box_mean(&inv, w, h, s.window_px)?);
            let model: Vec<f64> = (0..w * h)
                .map(|i| {
                    let ok = valid[i]
                        && box_seen[i] >= s.min_cover * box_valid[i]
                        && box_valid[i] >= s.min_fill
                        && box_inv[i] > 0.0;
                    if ok {
                        f64::from(box_seen[i] / box_inv[i])
                    } else {
                        0.0
                    }
                })
                .collect();
            let ne = window_normal_equations(&model, depth, w, h, &k, s.gate, None)?;
            pixels = ne.count;
            rmse = if pixels > 0 { (ne.sum_r2 / pixels as f64).sqrt() } else { f64::NAN };
            if pixels < s.min_pixels {
                return Ok(failed(WindowStop::TooFewPixels, step_no, pixels, rmse));
            }
            let ata = Matrix6::from_fn(|i, j| ne.ata[i][j]);
            let sv = ata.singular_values();
            let condition = sv.max() / sv.min(); // inf or NaN when singular
            if condition.is_nan() || condition > s.max_condition {
                return Ok(failed(WindowStop::Unconstrained, step_no, pixels, rmse));
            }
            let Some(step) = ata.lu().solve(&Vector6::from_column_slice(&ne.atr)) else {
                return Ok(failed(WindowStop::Unconstrained, step_no, pixels, rmse));
            };
            let (inc, stop) = increment(&step, prev.as_ref(), s);
            t = mat_mul(&twist_matrix(&inc), &t);
            if let Some(stop) = stop {
                return Ok(WindowRefinement {
                    t_camera_mesh: t,
                    stop,
                    steps: step_no,
                    pixels,
                    rmse,
                });
            }
            prev = Some(step);
        }
        Ok(failed(WindowStop::NoConvergence, s.max_steps, pixels, rmse))
    })?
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

    #[test]
    fn the_step_rule_stops_on_small_steps_and_halves_a_two_cycle() {
        let s = WindowSettings::default();
        let big = Vector6::new(1e-3, 0.0, 2e-3, 1e-4, 0.0, 0.0);
        let small = Vector6::new(1e-5, 0.0, 0.0, 1e-6, 0.0, 0.0);
        assert_eq!(increment(&small, Some(&big), &s), (small, Some(WindowStop::SmallStep)));
        // Undoing the last step: half-way, and stop.
        let back = -big + small;
        assert_eq!(increment(&back, Some(&big), &s), (back / 2.0, Some(WindowStop::TwoCycle)));
        assert_eq!(increment(&big, Some(&big), &s), (big, None)); // on in the same direction
        assert_eq!(increment(&big, None, &s), (big, None));
    }

    #[test]
    fn twists_are_rodrigues_rotations() {
        let m = twist_matrix(&Vector6::new(0.0, 0.0, std::f64::consts::FRAC_PI_2, 1.0, 2.0, 3.0));
        let want = [[0.0, -1.0, 0.0, 1.0], [1.0, 0.0, 0.0, 2.0], [0.0, 0.0, 1.0, 3.0]];
        for (row, w) in m.iter().zip(&want) {
            for (a, b) in row.iter().zip(w) {
                assert!((a - b).abs() < 1e-15, "{m:?}");
            }
        }
        assert_eq!(twist_matrix(&Vector6::zeros())[0], [1.0, 0.0, 0.0, 0.0]);
    }

    #[test]
    fn box_means_replicate_the_border() {
        // A 5 x 4 ramp along x: interior 3 x 3 means are the centre value; at x = 0 the
        // replicated column weighs twice.
        let (w, h) = (5, 4);
        let img: Vec<f32> = (0..w * h).map(|i| (i % w) as f32).collect();
        let m = box_mean(&img, w, h, 3).unwrap();
        assert_eq!(m[w + 2], 2.0);
        assert!((m[w] - 1.0 / 3.0).abs() < 1e-7); // (0 + 0 + 1) / 3
        assert!(matches!(box_mean(&img, w, h, 2), Err(Error::InvalidParameter { arg: "k", .. })));
        assert!(matches!(box_mean(&img, 4, 4, 3), Err(Error::ShapeMismatch { arg: "img", .. })));
    }

    /// A smooth relief seen by a camera whose depth is the surface itself, the surface moved
    /// away: the refinement brings the transform back.
    #[test]
    fn a_moved_surface_is_brought_back() {
        let k = Intrinsics { fx: 120.0, fy: 120.0, cx: 63.5, cy: 47.5 };
        let cam = DeviceCamera::pinhole(k, 128, 96);
        let n = 161;
        let height =
            |x: f64, y: f64| 1.0 + 0.04 * (8.0 * x).sin() * (6.0 * y + 0.5).cos() + 0.1 * x * y;
        let pts: Vec<[f64; 3]> = (0..n * n)
            .map(|i| {
                let (x, y) = ((i % n) as f64 * 0.005 - 0.4, (i / n) as f64 * 0.005 - 0.4);
                [x, y, height(x, y)]
            })
            .collect();
        let grid: Vec<i64> = (0..(n * n) as i64).collect();
        let tri = grid_mesh(&pts, &grid, n, n, 0.2).unwrap();
        let truth = crate::transform::IDENTITY;
        let z = mesh_depth(&pts, &tri, &truth, &cam, 1e-6, None).unwrap();
        let depth: Vec<f64> = z.iter().map(|&z| if z.is_finite() { z } else { 0.0 }).collect();
        let start = twist_matrix(&Vector6::new(2e-3, -1e-3, 3e-3, 2e-3, -1e-3, 1e-3));
        let s = WindowSettings { window_px: 1, max_steps: 20, ..WindowSettings::default() };
        let r = window_refine(&pts, &grid, n, n, 0.2, &start, &depth, &cam, &s, Some(2)).unwrap();
        assert!(r.stop.converged(), "{r:?}");
        for (row, want) in r.t_camera_mesh.iter().zip(&truth) {
            for (a, b) in row.iter().zip(want) {
                assert!((a - b).abs() < 2e-4, "{:?}", r.t_camera_mesh);
            }
        }
        let one = window_refine(&pts, &grid, n, n, 0.2, &start, &depth, &cam, &s, Some(1)).unwrap();
        assert_eq!(one, r);
    }
}
