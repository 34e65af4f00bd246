//! Synthetic depth images of a reference point cloud, and per-pixel statistics of frame stacks.
//!
//! The co-registration paper (Weinmann/Jutzi et al., "image-based co-registration of range
//! imaging data", section 4.2, equation 1): once `t_device_reference` is known, the reference
//! scanner's points are transformed into the device's camera frame and projected through the
//! device's calibration matrix, `x = K [R | t] X`; a pixel that receives several points takes
//! their mean depth. [`synthetic_depth`] does this (or keeps the nearest point, as a z-buffer
//! would), and [`FrameStack`] folds a sequence of the device's depth frames, one at a time, into
//! per-pixel counts of valid readings, mean and standard deviation (Welford's online update:
//! B. P. Welford, Technometrics 4(3), 1962; never all frames in memory).
//!
//! Camera frame: x right, y down, z along the optical axis (OpenCV's). Pixel `(u, v)` is column
//! `u`, row `v`, centred at integer coordinates; images are row-major, index `v * width + u`.

use rayon::prelude::*;

use crate::depth::{DepthValue, Intrinsics};
use crate::error::{Error, Result};
use crate::points::Point3;
use crate::pool::run_in_pool;
use crate::transform::{isometry_from_matrix, Matrix4x4};

/// Which depth a pixel of a synthetic depth image takes when several points fall in it.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub enum PixelDepth {
    /// The mean depth of the points in the pixel (the paper's equation 1). Default.
    #[default]
    Mean,
    /// The smallest depth in the pixel (a z-buffer: the surface in front).
    Nearest,
    /// The mean of the points within `tolerance` (the points' units) behind the nearest one:
    /// the front surface's mean, leaving out reference points that the device cannot see
    /// because something nearer hides them (the reference saw them from elsewhere).
    FrontMean {
        /// Depth band behind the nearest point, >= 0.
        tolerance: f64,
    },
}

/// A device camera for [`synthetic_depth`]: pinhole intrinsics, image size, and OpenCV's
/// distortion coefficients `[k1, k2, p1, p2, k3]` (all zero for none).
///
/// ```
/// use rangefuse_core::depth::Intrinsics;
/// use rangefuse_core::render::DeviceCamera;
/// let cam = DeviceCamera::pinhole(Intrinsics { fx: 580.0, fy: 580.0, cx: 319.5, cy: 239.5 }, 640, 480);
/// assert!(cam.validate().is_ok());
/// ```
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct DeviceCamera {
    /// Focal lengths and principal point, pixels.
    pub intrinsics: Intrinsics,
    /// Image width, pixels.
    pub width: usize,
    /// Image height, pixels.
    pub height: usize,
    /// OpenCV's `k1, k2, p1, p2, k3` (radial and tangential), applied to normalised coordinates.
    pub distortion: [f64; 5],
}

impl DeviceCamera {
    /// A camera without lens distortion.
    ///
    /// ```
    /// use rangefuse_core::depth::Intrinsics;
    /// use rangefuse_core::render::DeviceCamera;
    /// let k = Intrinsics { fx: 1.0, fy: 1.0, cx: 0.0, cy: 0.0 };
    /// assert_eq!(DeviceCamera::pinhole(k, 2, 2).distortion, [0.0; 5]);
    /// ```
    pub fn pinhole(intrinsics: Intrinsics, width: usize, height: usize) -> Self {
        Self { intrinsics, width, height, distortion: [0.0; 5] }
    }

    /// Checks the intrinsics, a size of at least 1 x 1 and below 2^32 pixels, finite
    /// distortion.
    ///
    /// ```
    /// use rangefuse_core::depth::Intrinsics;
    /// use rangefuse_core::render::DeviceCamera;
    /// let k = Intrinsics { fx: 1.0, fy: 1.0, cx: 0.0, cy: 0.0 };
    /// assert!(DeviceCamera::pinhole(k, 0, 2).validate().is_err());
    /// ```
    pub fn validate(&self) -> Result<()> {
        self.intrinsics.validate()?;
        check_size(self.width, self.height)?;
        if let Some(&v) = self.distortion.iter().find(|v| !v.is_finite()) {
            return Err(Error::InvalidParameter {
                arg: "distortion",
                value: v,
                expected: "finite",
            });
        }
        Ok(())
    }

    /// The pixel `(u, v)` (continuous, pixels) of a camera-frame point with `z > 0`.
    ///
    /// ```
    /// use rangefuse_core::depth::Intrinsics;
    /// use rangefuse_core::render::DeviceCamera;
    /// let cam = DeviceCamera::pinhole(Intrinsics { fx: 2.0, fy: 2.0, cx: 0.5, cy: 0.5 }, 2, 2);
    /// assert_eq!(cam.project(&[0.5, 0.5, 2.0]), (1.0, 1.0));
    /// ```
    #[inline]
    pub fn project(&self, p: &Point3) -> (f64, f64) {
        let (x, y) = (p[0] / p[2], p[1] / p[2]);
        let [k1, k2, p1, p2, k3] = self.distortion;
        let (xd, yd) = if k1 == 0.0 && k2 == 0.0 && p1 == 0.0 && p2 == 0.0 && k3 == 0.0 {
            (x, y)
        } else {
            // OpenCV's camera model (calib3d, "Detailed description"): radial k1, k2, k3 and
            // tangential p1, p2 on the normalised coordinates.
            let r2 = x * x + y * y;
            let radial = 1.0 + r2 * (k1 + r2 * (k2 + r2 * k3));
            (
                x * radial + 2.0 * p1 * x * y + p2 * (r2 + 2.0 * x * x),
                y * radial + p1 * (r2 + 2.0 * y * y) + 2.0 * p2 * x * y,
            )
        };
        let k = &self.intrinsics;
        (k.fx * xd + k.cx, k.fy * yd + k.cy)
    }
}

fn check_size(width: usize, height: usize) -> Result<usize> {
    let n = width.checked_mul(height).filter(|&n| n >= 1 && n <= u32::MAX as usize);
    n.ok_or_else(|| Error::ShapeMismatch {
        arg: "shape",
        expected: "(height, width) with 1 <= height * width < 2^32".into(),
        got: format!("({height}, {width})"),
    })
}

/// How [`synthetic_depth`] fills its pixels.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct RenderSettings {
    /// Mean (default) or nearest point per pixel.
    pub pixel_depth: PixelDepth,
    /// Points at a depth below this (device frame, the points' units) are dropped; default 0
    /// (everything in front of the camera).
    pub min_depth: f64,
    /// Threads of the call's own pool; `None` runs in the caller's pool.
    pub num_threads: Option<usize>,
}

impl Default for RenderSettings {
    fn default() -> Self {
        Self { pixel_depth: PixelDepth::Mean, min_depth: 0.0, num_threads: None }
    }
}

/// One pixel's accumulators, together so that a point touches one cache line.
#[derive(Debug, Clone, Copy)]
struct Cell {
    sum: f64,
    lo: f64,
    hi: f64,
    count: u32,
}

impl Cell {
    const EMPTY: Cell = Cell { sum: 0.0, lo: f64::INFINITY, hi: f64::NEG_INFINITY, count: 0 };

    #[inline]
    fn add(&mut self, z: f64) {
        self.sum += z;
        self.lo = self.lo.min(z);
        self.hi = self.hi.max(z);
        self.count += 1;
    }
}

/// A synthetic depth image: row-major, `height x width`.
#[derive(Debug, Clone, PartialEq)]
pub struct SyntheticDepth {
    /// Image width, pixels.
    pub width: usize,
    /// Image height, pixels.
    pub height: usize,
    /// The depth per pixel (mean or nearest, the points' units); NaN where no point fell.
    pub depth: Vec<f64>,
    /// How many points the pixel's depth is made of (with `FrontMean`, those of the front).
    pub count: Vec<u32>,
    /// The largest minus the smallest of those depths (0 for one point, NaN for none): a pixel
    /// straddling a depth edge mixes surfaces and shows a large spread.
    pub spread: Vec<f64>,
}

/// Transforms reference points into the device frame, projects them with the device's camera
/// and makes a depth image: each pixel the mean (or the nearest) of the depths of the points in
/// it (equation 1 of the co-registration paper).
///
/// `points` are in the reference frame (e.g. the scanner's), `t_device_reference` maps them into
/// the device's camera frame. A point lands in the pixel whose centre is nearest to its
/// projection. The projection runs in parallel, the accumulation in point order, so the result
/// does not depend on the thread count.
///
/// ```
/// use rangefuse_core::depth::Intrinsics;
/// use rangefuse_core::render::{synthetic_depth, DeviceCamera, PixelDepth, RenderSettings};
/// use rangefuse_core::transform::IDENTITY;
/// let cam = DeviceCamera::pinhole(Intrinsics { fx: 1.0, fy: 1.0, cx: 0.0, cy: 0.0 }, 2, 1);
/// let pts = [[0.0, 0.0, 1.0], [0.0, 0.0, 3.0], [2.0, 0.0, 2.0]];
/// let img = synthetic_depth(&pts, &IDENTITY, &cam, &RenderSettings::default()).unwrap();
/// assert_eq!(img.depth, vec![2.0, 2.0]); // pixel 0: mean of 1 and 3; pixel 1: one point
/// assert_eq!(img.count, vec![2, 1]);
/// assert_eq!(img.spread, vec![2.0, 0.0]);
/// let near = RenderSettings { pixel_depth: PixelDepth::Nearest, ..Default::default() };
/// assert_eq!(synthetic_depth(&pts, &IDENTITY, &cam, &near).unwrap().depth, vec![1.0, 2.0]);
/// let front = RenderSettings {
///     pixel_depth: PixelDepth::FrontMean { tolerance: 0.5 },
///     ..Default::default()
/// };
/// let img = synthetic_depth(&pts, &IDENTITY, &cam, &front).unwrap();
/// assert_eq!((img.depth[0], img.count[0]), (1.0, 1)); // the point at 3 is hidden behind 1
/// ```
pub fn synthetic_depth(
    points: &[Point3],
    t_device_reference: &Matrix4x4,
    camera: &DeviceCamera,
    settings: &RenderSettings,
) -> Result<SyntheticDepth> {
    camera.validate()?;
    // The finiteness check of `validate_points`, in parallel (it is a pass over every point).
    if let Some(index) = run_in_pool(settings.num_threads, || {
        points.par_iter().position_first(|p| !p.iter().all(|c| c.is_finite()))
    })? {
        return Err(Error::NonFinite { arg: "points", index });
    }
    if !(settings.min_depth.is_finite() && settings.min_depth >= 0.0) {
        return Err(Error::InvalidParameter {
            arg: "min_depth",
            value: settings.min_depth,
            expected: "finite and >= 0",
        });
    }
    if let PixelDepth::FrontMean { tolerance } = settings.pixel_depth {
        if !(tolerance.is_finite() && tolerance >= 0.0) {
            return Err(Error::InvalidParameter {
                arg: "front_tolerance",
                value: tolerance,
                expected: "finite and >= 0",
            });
        }
    }
    let t = isometry_from_matrix("t_device_reference", t_device_reference)?;
    // The rotation as a matrix: 9 multiplications per point instead of a quaternion's.
    let rm = t.rotation.to_rotation_matrix().into_inner();
    let tr = t.translation.vector;
    let cam = *camera;
    let n_pix = cam.width * cam.height;
    let min_depth = settings.min_depth;
    let (w, h) = (cam.width as f64, cam.height as f64);
    // Per point: its pixel (u32::MAX when it falls outside) and its device-frame depth.
    let (pixel, depth_of): (Vec<u32>, Vec<f64>) = run_in_pool(settings.num_threads, || {
        points
            .par_iter()
            .with_min_len(4096)
            .map(|p| {
                let q = rm * nalgebra::Vector3::new(p[0], p[1], p[2]) + tr;
                let z = q.z;
                if z.is_nan() || z <= min_depth {
                    return (u32::MAX, z);
                }
                let (u, v) = cam.project(&[q.x, q.y, z]);
                // Nearest pixel centre; `floor(x + 0.5)` is exact for the image's range.
                let (ui, vi) = ((u + 0.5).floor(), (v + 0.5).floor());
                if ui >= 0.0 && ui < w && vi >= 0.0 && vi < h {
                    ((vi as usize * cam.width + ui as usize) as u32, z)
                } else {
                    (u32::MAX, z)
                }
            })
            .unzip()
    })?;
    // Accumulated in point order, one pass: each pixel's sum does not depend on the thread
    // count. (Bucketing the points by bands of rows to accumulate the bands in parallel was
    // measured slower on this 2-core machine: 240 ms against 114 ms for 2.7M points.)
    let mut cells = vec![Cell::EMPTY; n_pix];
    for (&pix, &z) in pixel.iter().zip(&depth_of) {
        if let Some(c) = cells.get_mut(pix as usize) {
            c.add(z);
        }
    }
    if let PixelDepth::FrontMean { tolerance } = settings.pixel_depth {
        // A second pass over the points, again in point order: only those near the front.
        let mut front = vec![Cell::EMPTY; n_pix];
        for (&pix, &z) in pixel.iter().zip(&depth_of) {
            if let (Some(f), Some(c)) = (front.get_mut(pix as usize), cells.get(pix as usize)) {
                if z <= c.lo + tolerance {
                    f.add(z);
                }
            }
        }
        cells = front;
    }
    let depth = cells
        .iter()
        .map(|c| match (c.count, settings.pixel_depth) {
            (0, _) => f64::NAN,
            (_, PixelDepth::Nearest) => c.lo,
            (n, _) => c.sum / f64::from(n),
        })
        .collect();
    let count = cells.iter().map(|c| c.count).collect();
    let spread = cells.iter().map(|c| if c.count == 0 { f64::NAN } else { c.hi - c.lo }).collect();
    Ok(SyntheticDepth { width: cam.width, height: cam.height, depth, count, spread })
}

/// Per-pixel statistics of a stack of depth frames, folded one frame at a time.
///
/// Each [`push`](FrameStack::push) updates, for every pixel with a valid reading (finite,
/// positive), the count, the running mean and the sum of squared deviations (Welford's update), so a
/// stack of any length needs three images of memory. Pixels are independent, so the result does
/// not depend on the thread count.
///
/// ```
/// use rangefuse_core::render::FrameStack;
/// let mut stack = FrameStack::new(2, 1, None).unwrap();
/// stack.push(&[1.0f64, 0.0], 1.0).unwrap();
/// stack.push(&[3.0f64, 5.0], 1.0).unwrap();
/// let s = stack.statistics(2).unwrap();
/// assert_eq!(s.count, vec![2, 1]);
/// assert_eq!(s.mean[0], 2.0);
/// assert!((s.std[0] - 2f64.sqrt()).abs() < 1e-12); // sample standard deviation
/// assert!(s.mean[1].is_nan()); // one valid frame of the two asked: masked
/// ```
#[derive(Debug)]
pub struct FrameStack {
    width: usize,
    height: usize,
    frames: usize,
    count: Vec<u32>,
    mean: Vec<f64>,
    m2: Vec<f64>,
    pool: Option<rayon::ThreadPool>,
}

/// The result of [`FrameStack::statistics`]: row-major `height x width` images.
#[derive(Debug, Clone, PartialEq)]
pub struct StackStatistics {
    /// Frames pushed.
    pub frames: usize,
    /// Valid readings per pixel (all pixels, masked or not).
    pub count: Vec<u32>,
    /// Mean depth (depth units after `depth_scale`); NaN where masked.
    pub mean: Vec<f64>,
    /// Sample standard deviation (divisor n - 1); NaN where masked or with fewer than 2
    /// readings.
    pub std: Vec<f64>,
}

impl FrameStack {
    /// An empty stack of `width x height` frames; `num_threads` gives it a pool of its own.
    ///
    /// ```
    /// use rangefuse_core::render::FrameStack;
    /// assert!(FrameStack::new(640, 480, Some(2)).is_ok());
    /// assert!(FrameStack::new(0, 480, None).is_err());
    /// ```
    pub fn new(width: usize, height: usize, num_threads: Option<usize>) -> Result<Self> {
        let n = check_size(width, height)?;
        let pool = match num_threads {
            None => None,
            Some(0) => {
                return Err(Error::InvalidParameter {
                    arg: "num_threads",
                    value: 0.0,
                    expected: "None or a whole number >= 1",
                })
            }
            Some(k) => Some(
                rayon::ThreadPoolBuilder::new()
                    .num_threads(k)
                    .build()
                    .map_err(|e| Error::ThreadPool { num_threads: k, reason: e.to_string() })?,
            ),
        };
        Ok(Self {
            width,
            height,
            frames: 0,
            count: vec![0; n],
            mean: vec![0.0; n],
            m2: vec![0.0; n],
            pool,
        })
    }

    /// `(height, width)` of the frames.
    ///
    /// ```
    /// use rangefuse_core::render::FrameStack;
    /// assert_eq!(FrameStack::new(4, 3, None).unwrap().shape(), (3, 4));
    /// ```
    pub fn shape(&self) -> (usize, usize) {
        (self.height, self.width)
    }

    /// Frames pushed so far.
    ///
    /// ```
    /// use rangefuse_core::render::FrameStack;
    /// assert_eq!(FrameStack::new(4, 3, None).unwrap().frames(), 0);
    /// ```
    pub fn frames(&self) -> usize {
        self.frames
    }

    /// Folds one row-major frame into the statistics; each value times `depth_scale` is a
    /// depth, and a value that is 0, negative, NaN or infinite is no reading.
    ///
    /// ```
    /// use rangefuse_core::render::FrameStack;
    /// let mut stack = FrameStack::new(2, 1, None).unwrap();
    /// stack.push(&[1000u16, 0], 0.001).unwrap();
    /// assert!(stack.push(&[1u16, 2, 3], 0.001).is_err()); // wrong size
    /// assert_eq!(stack.statistics(1).unwrap().mean[0], 1.0);
    /// ```
    pub fn push<T: DepthValue>(&mut self, frame: &[T], depth_scale: f64) -> Result<()> {
        if frame.len() != self.count.len() {
            return Err(Error::ShapeMismatch {
                arg: "frame",
                expected: format!("({}, {}), the stack's first frame", self.height, self.width),
                got: format!("{} values", frame.len()),
            });
        }
        if !(depth_scale.is_finite() && depth_scale > 0.0) {
            return Err(Error::InvalidParameter {
                arg: "depth_scale",
                value: depth_scale,
                expected: "finite and > 0",
            });
        }
        let width = self.width;
        let (count, mean, m2) = (&mut self.count, &mut self.mean, &mut self.m2);
        let mut fold = move || {
            count
                .par_chunks_mut(width)
                .zip(mean.par_chunks_mut(width))
                .zip(m2.par_chunks_mut(width))
                .zip(frame.par_chunks(width))
                .for_each(|(((c, m), s), f)| welford_row(c, m, s, f, depth_scale));
        };
        match &self.pool {
            Some(pool) => pool.install(fold),
            None => fold(),
        }
        self.frames += 1;
        Ok(())
    }

    /// The statistics so far; pixels with fewer than `min_count` valid readings (at least 1)
    /// are masked (NaN mean and standard deviation).
    ///
    /// ```
    /// use rangefuse_core::render::FrameStack;
    /// let stack = FrameStack::new(1, 1, None).unwrap();
    /// assert!(stack.statistics(0).is_err());
    /// ```
    pub fn statistics(&self, min_count: u32) -> Result<StackStatistics> {
        if min_count == 0 {
            return Err(Error::InvalidParameter {
                arg: "min_count",
                value: 0.0,
                expected: "a whole number >= 1",
            });
        }
        let keep = |i: usize| self.count[i] >= min_count;
        let mean = (0..self.count.len()).map(|i| if keep(i) { self.mean[i] } else { f64::NAN });
        let std = (0..self.count.len()).map(|i| {
            let n = self.count[i];
            if keep(i) && n >= 2 {
                (self.m2[i] / f64::from(n - 1)).sqrt()
            } else {
                f64::NAN
            }
        });
        Ok(StackStatistics {
            frames: self.frames,
            count: self.count.clone(),
            mean: mean.collect(),
            std: std.collect(),
        })
    }
}

fn welford_row<T: DepthValue>(c: &mut [u32], m: &mut [f64], s: &mut [f64], f: &[T], scale: f64) {
    for (((c, m), s), value) in c.iter_mut().zip(m.iter_mut()).zip(s.iter_mut()).zip(f) {
        let x = value.to_f64() * scale;
        if !(x > 0.0 && x.is_finite()) {
            continue;
        }
        *c += 1;
        let delta = x - *m;
        *m += delta / f64::from(*c);
        *s += delta * (x - *m);
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::transform::IDENTITY;

    const K: Intrinsics = Intrinsics { fx: 580.0, fy: 580.0, cx: 319.5, cy: 239.5 };

    fn lcg(seed: u64) -> impl FnMut() -> f64 {
        let mut s = seed;
        move || {
            s = s.wrapping_mul(6364136223846793005).wrapping_add(1442695040888963407);
            (s >> 11) as f64 / (1u64 << 53) as f64
        }
    }

    #[test]
    fn a_plane_renders_at_its_depth_and_the_mean_is_of_the_points_in_the_pixel() {
        // A fronto-parallel plane at z = 2 sampled densely: every pixel's mean is 2.
        let mut r = lcg(1);
        let pts: Vec<Point3> =
            (0..400_000).map(|_| [(r() - 0.5) * 2.4, (r() - 0.5) * 1.8, 2.0]).collect();
        let cam = DeviceCamera::pinhole(K, 640, 480);
        let img = synthetic_depth(&pts, &IDENTITY, &cam, &RenderSettings::default()).unwrap();
        let filled: Vec<usize> = (0..640 * 480).filter(|&i| img.count[i] > 0).collect();
        assert!(filled.len() > 200_000);
        assert!(filled.iter().all(|&i| (img.depth[i] - 2.0).abs() < 1e-12));
        assert_eq!(img.count.iter().map(|&c| c as usize).sum::<usize>(), {
            pts.iter()
                .filter(|p| {
                    let (u, v) = cam.project(p);
                    (-0.5..639.5).contains(&u) && (-0.5..479.5).contains(&v)
                })
                .count()
        });
    }

    #[test]
    fn transform_moves_points_into_the_device_frame() {
        // The point (0, 0, 1) in the reference frame, seen from a device 1 m behind it.
        let mut t = IDENTITY;
        t[2][3] = 1.0;
        let cam = DeviceCamera::pinhole(Intrinsics { fx: 1.0, fy: 1.0, cx: 0.0, cy: 0.0 }, 1, 1);
        let img =
            synthetic_depth(&[[0.0, 0.0, 1.0]], &t, &cam, &RenderSettings::default()).unwrap();
        assert_eq!(img.depth, vec![2.0]);
        let mut bad = IDENTITY;
        bad[0][0] = 2.0;
        assert!(matches!(
            synthetic_depth(&[[0.0, 0.0, 1.0]], &bad, &cam, &RenderSettings::default()),
            Err(Error::NotRigid { arg: "t_device_reference", .. })
        ));
    }

    #[test]
    fn distortion_matches_the_opencv_model_at_a_known_point() {
        let mut cam =
            DeviceCamera::pinhole(Intrinsics { fx: 100.0, fy: 100.0, cx: 0.0, cy: 0.0 }, 10, 10);
        cam.distortion = [0.1, 0.0, 0.0, 0.0, 0.0];
        // x = 0.5, r^2 = 0.25: x_d = 0.5 * (1 + 0.025) = 0.5125.
        let (u, v) = cam.project(&[0.5, 0.0, 1.0]);
        assert!((u - 51.25).abs() < 1e-12 && v == 0.0);
    }

    #[test]
    fn thread_count_does_not_change_the_image() {
        let mut r = lcg(7);
        let pts: Vec<Point3> =
            (0..300_000).map(|_| [(r() - 0.5) * 4.0, (r() - 0.5) * 3.0, 1.0 + 4.0 * r()]).collect();
        let cam = DeviceCamera::pinhole(K, 640, 480);
        let one = RenderSettings { num_threads: Some(1), ..Default::default() };
        let two = RenderSettings { num_threads: Some(2), ..Default::default() };
        let a = synthetic_depth(&pts, &IDENTITY, &cam, &one).unwrap();
        let b = synthetic_depth(&pts, &IDENTITY, &cam, &two).unwrap();
        assert_eq!(a.count, b.count);
        assert!(a.depth.iter().zip(&b.depth).all(|(x, y)| x.to_bits() == y.to_bits()));
    }

    #[test]
    fn bad_input_is_named() {
        let cam = DeviceCamera::pinhole(K, 640, 480);
        let s = RenderSettings::default();
        assert!(matches!(
            synthetic_depth(&[[f64::NAN, 0.0, 1.0]], &IDENTITY, &cam, &s),
            Err(Error::NonFinite { arg: "points", index: 0 })
        ));
        let bad = RenderSettings { min_depth: -1.0, ..s };
        assert!(matches!(
            synthetic_depth(&[], &IDENTITY, &cam, &bad),
            Err(Error::InvalidParameter { arg: "min_depth", .. })
        ));
        let mut d = cam;
        d.distortion[0] = f64::INFINITY;
        assert!(synthetic_depth(&[], &IDENTITY, &d, &s).is_err());
    }

    #[test]
    fn welford_matches_the_two_pass_statistics() {
        let (w, h, n) = (31, 7, 50);
        let mut r = lcg(3);
        let frames: Vec<Vec<f32>> = (0..n)
            .map(|_| {
                (0..w * h)
                    .map(|i| if r() < 0.1 { 0.0 } else { 1.0 + i as f32 * 0.01 + r() as f32 })
                    .collect()
            })
            .collect();
        let mut stack = FrameStack::new(w, h, Some(2)).unwrap();
        for f in &frames {
            stack.push(f, 1.0).unwrap();
        }
        let s = stack.statistics(1).unwrap();
        for i in 0..w * h {
            let vals: Vec<f64> =
                frames.iter().map(|f| f64::from(f[i])).filter(|&v| v > 0.0).collect();
            let m = vals.iter().sum::<f64>() / vals.len() as f64;
            let var = vals.iter().map(|v| (v - m).powi(2)).sum::<f64>() / (vals.len() - 1) as f64;
            assert_eq!(s.count[i] as usize, vals.len());
            assert!((s.mean[i] - m).abs() < 1e-12);
            assert!((s.std[i] - var.sqrt()).abs() < 1e-12);
        }
        assert_eq!(s.frames, n);
        // Fewer valid readings than asked: masked.
        let strict = stack.statistics(n as u32).unwrap();
        for i in 0..w * h {
            assert_eq!(strict.mean[i].is_nan(), (s.count[i] as usize) < n);
        }
    }

    #[test]
    fn frames_of_another_size_are_refused() {
        let mut stack = FrameStack::new(4, 4, None).unwrap();
        assert!(matches!(
            stack.push(&[1.0f64; 15], 1.0),
            Err(Error::ShapeMismatch { arg: "frame", .. })
        ));
        assert!(matches!(
            stack.push(&[1.0f64; 16], 0.0),
            Err(Error::InvalidParameter { arg: "depth_scale", .. })
        ));
        assert!(FrameStack::new(4, 4, Some(0)).is_err());
    }
}
