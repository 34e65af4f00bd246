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

/// Points per chunk of [`synthetic_depth`]'s binning pass. Fixed, not taken from the thread
/// count, so that every pixel sums its points in the order they were given whatever the pool.
const RENDER_CHUNK: usize = 1 << 15;

/// The most accumulator cells in one band of image rows: 2^14 cells of 32 bytes, 512 KiB, within
/// a core's L2 cache, so that accumulating a band's points is not bound by memory latency as a
/// pass over the whole image's cells (10 MB for VGA) is.
const BAND_MAX_CELLS: usize = 1 << 14;

/// The rotation, translation and camera of one [`synthetic_depth`] call, and the banding of its
/// image: the per-point work.
struct Binner {
    rm: nalgebra::Matrix3<f64>,
    tr: nalgebra::Vector3<f64>,
    cam: DeviceCamera,
    min_depth: f64,
    /// Image width, pixels.
    width: u32,
    /// Rows per band = 2^band_shift.
    band_shift: u32,
    bands: usize,
}

/// One chunk's points that fell in the image, grouped by band of rows (a counting sort), in
/// point order within each band.
#[derive(Default)]
struct BinnedChunk {
    /// The point's pixel, counted from its band's first pixel.
    pixel: Vec<u32>,
    /// The point's depth in the device frame.
    depth: Vec<f64>,
    /// Band `b`'s points are `start[b]..start[b + 1]`.
    start: Vec<usize>,
    /// Index in the chunk of the first point with a non-finite coordinate (the chunk's binning
    /// stops there).
    first_non_finite: Option<usize>,
}

impl BinnedChunk {
    /// Band `band`'s points: `(pixel within the band, depth)`, in point order.
    fn band(&self, band: usize) -> impl Iterator<Item = (&u32, &f64)> {
        let range = match (self.start.get(band), self.start.get(band + 1)) {
            (Some(&a), Some(&b)) => a..b,
            _ => 0..0,
        };
        let pixel = self.pixel.get(range.clone()).unwrap_or_default();
        pixel.iter().zip(self.depth.get(range).unwrap_or_default())
    }
}

impl Binner {
    /// `(band, pixel within the band, depth)` of a finite point in the reference frame, or
    /// `None` when it falls outside the image or nearer than `min_depth`, or is not finite.
    /// `DISTORTED = false` skips the distortion model (all coefficients zero), with the same
    /// arithmetic as [`DeviceCamera::project`].
    #[inline(always)]
    fn bin<const DISTORTED: bool>(&self, p: [f64; 3]) -> Option<(u32, u32, f64)> {
        let q = self.rm * nalgebra::Vector3::new(p[0], p[1], p[2]) + self.tr;
        let z = q.z;
        // A NaN or infinite coordinate makes z NaN or infinite (every coordinate enters z, and
        // inf * 0 is NaN), so this one test also keeps non-finite points out.
        if !(z > self.min_depth && z < f64::INFINITY) {
            return None;
        }
        let (u, v) = if DISTORTED {
            self.cam.project(&[q.x, q.y, z])
        } else {
            let k = &self.cam.intrinsics;
            (k.fx * (q.x / z) + k.cx, k.fy * (q.y / z) + k.cy)
        };
        // Nearest pixel centre: floor(u + 0.5), which for a non-negative value is the truncating
        // cast (no call to floor, absent from baseline x86-64); NaN fails both tests.
        let (x, y) = (u + 0.5, v + 0.5);
        let (w, h) = (self.cam.width as f64, self.cam.height as f64);
        if !(x >= 0.0 && x < w && y >= 0.0 && y < h) {
            return None;
        }
        // Exact: 0 <= x < width <= 2^32 (`check_size`), and so for y.
        let (col, row) = (x as u32, y as u32);
        let band = row >> self.band_shift;
        // < width * 2^band_shift, at most max(2^14, width) cells: within u32.
        let local = (row - (band << self.band_shift)) * self.width + col;
        Some((band, local, z))
    }

    /// Bins one chunk: projects every point into `scratch`, counts the points per band, then
    /// places them band by band (a counting sort, stable: point order within each band).
    fn bin_chunk<T: Copy + Into<f64>, const DISTORTED: bool>(
        &self,
        points: &[[T; 3]],
        scratch: &mut Vec<(u32, u32, f64)>,
    ) -> BinnedChunk {
        if scratch.len() < points.len() {
            scratch.resize(points.len(), (0, 0, 0.0));
        }
        let mut start = vec![0usize; self.bands + 1];
        let mut first_non_finite = None;
        let mut hits = 0;
        for (i, p) in points.iter().enumerate() {
            let p: [f64; 3] = [p[0].into(), p[1].into(), p[2].into()];
            match self.bin::<DISTORTED>(p) {
                Some(hit) => {
                    if let (Some(n), Some(slot)) =
                        (start.get_mut(hit.0 as usize + 1), scratch.get_mut(hits))
                    {
                        *n += 1;
                        *slot = hit;
                        hits += 1;
                    }
                }
                None if !p.iter().all(|c| c.is_finite()) => {
                    first_non_finite = Some(i);
                    break;
                }
                None => {}
            }
        }
        for b in 0..self.bands {
            start[b + 1] += start[b];
        }
        let total = start[self.bands];
        let (mut pixel, mut depth) = (vec![0u32; total], vec![0.0f64; total]);
        let mut next = start.clone();
        for &(band, local, z) in scratch.iter().take(hits) {
            // `band < bands` (counted above), and each band's slots are exactly its count.
            let k = next[band as usize];
            next[band as usize] = k + 1;
            pixel[k] = local;
            depth[k] = z;
        }
        BinnedChunk { pixel, depth, start, first_non_finite }
    }
}

/// Transforms reference points into the device frame, projects them with the device's camera
/// and makes a depth image: each pixel the mean (or the nearest) of the depths of the points in
/// it (equation 1 of the co-registration paper).
///
/// `points` are in the reference frame (e.g. the scanner's), as `f64` or `f32` coordinates
/// (`f32` is widened to `f64` point by point: the same image as the widened copy would give);
/// `t_device_reference` maps them into the device's camera frame. A point lands in the pixel
/// whose centre is nearest to its projection.
///
/// Points are binned in fixed chunks of the input, in parallel, each chunk sorted by bands of
/// image rows; then the bands are accumulated in parallel, each over the chunks in order. Every
/// pixel therefore sums its points in input order, whatever the thread count: the images are
/// the same bits for 1 or many threads (and as a serial pass over the points would give).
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
/// // f32 coordinates: the same image.
/// let pts32 = [[0.0f32, 0.0, 1.0], [0.0, 0.0, 3.0], [2.0, 0.0, 2.0]];
/// assert_eq!(synthetic_depth(&pts32, &IDENTITY, &cam, &front).unwrap(), img);
/// ```
pub fn synthetic_depth<T: Copy + Send + Sync + Into<f64>>(
    points: &[[T; 3]],
    t_device_reference: &Matrix4x4,
    camera: &DeviceCamera,
    settings: &RenderSettings,
) -> Result<SyntheticDepth> {
    camera.validate()?;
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
    let (width, height) = (camera.width, camera.height);
    let band_shift = (BAND_MAX_CELLS / width).max(1).ilog2();
    let binner = Binner {
        // The rotation as a matrix: 9 multiplications per point instead of a quaternion's.
        rm: t.rotation.to_rotation_matrix().into_inner(),
        tr: t.translation.vector,
        cam: *camera,
        min_depth: settings.min_depth,
        // Below 2^32 (`validate`).
        width: width as u32,
        band_shift,
        bands: ((height - 1) >> band_shift) + 1,
    };
    let band_cells = width << band_shift;
    let distorted = camera.distortion.iter().any(|&c| c != 0.0);
    let n_pix = width * height;
    let mode = settings.pixel_depth;
    run_in_pool(settings.num_threads, || {
        let chunks: Vec<BinnedChunk> = if distorted {
            points
                .par_chunks(RENDER_CHUNK)
                .map_init(Vec::new, |s, c| binner.bin_chunk::<T, true>(c, s))
                .collect()
        } else {
            points
                .par_chunks(RENDER_CHUNK)
                .map_init(Vec::new, |s, c| binner.bin_chunk::<T, false>(c, s))
                .collect()
        };
        if let Some(index) = chunks
            .iter()
            .enumerate()
            .find_map(|(c, b)| b.first_non_finite.map(|i| c * RENDER_CHUNK + i))
        {
            return Err(Error::NonFinite { arg: "points", index });
        }
        let mut depth = vec![f64::NAN; n_pix];
        let mut count = vec![0u32; n_pix];
        let mut spread = vec![f64::NAN; n_pix];
        depth
            .par_chunks_mut(band_cells)
            .zip(count.par_chunks_mut(band_cells))
            .zip(spread.par_chunks_mut(band_cells))
            .enumerate()
            .for_each_init(
                || (Vec::new(), Vec::new()),
                |(cells, front), (band, ((d, n), s))| {
                    let cells = accumulate_band(&chunks, band, d.len(), mode, cells, front);
                    for (((c, d), n), s) in cells.iter().zip(d).zip(n).zip(s) {
                        if c.count == 0 {
                            continue;
                        }
                        *d = match mode {
                            PixelDepth::Nearest => c.lo,
                            _ => c.sum / f64::from(c.count),
                        };
                        *n = c.count;
                        *s = c.hi - c.lo;
                    }
                },
            );
        Ok(SyntheticDepth { width, height, depth, count, spread })
    })?
}

/// Accumulates band `band`'s points of every chunk, in chunk order, into `cells` (reset to
/// `n_cells` empty cells first); with `FrontMean`, a second pass puts the points within the
/// tolerance of their pixel's nearest into `front`, the cells returned.
fn accumulate_band<'a>(
    chunks: &'a [BinnedChunk],
    band: usize,
    n_cells: usize,
    mode: PixelDepth,
    cells: &'a mut Vec<Cell>,
    front: &'a mut Vec<Cell>,
) -> &'a [Cell] {
    cells.clear();
    cells.resize(n_cells, Cell::EMPTY);
    for chunk in chunks {
        for (&p, &z) in chunk.band(band) {
            if let Some(c) = cells.get_mut(p as usize) {
                c.add(z);
            }
        }
    }
    let PixelDepth::FrontMean { tolerance } = mode else {
        return cells;
    };
    front.clear();
    front.resize(n_cells, Cell::EMPTY);
    for chunk in chunks {
        for (&p, &z) in chunk.band(band) {
            if let (Some(f), Some(c)) = (front.get_mut(p as usize), cells.get(p as usize)) {
                if z <= c.lo + tolerance {
                    f.add(z);
                }
            }
        }
    }
    front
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
                    .num_threads(crate::pool::capped_threads(k))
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
        for pixel_depth in
            [PixelDepth::Mean, PixelDepth::Nearest, PixelDepth::FrontMean { tolerance: 0.1 }]
        {
            let one = RenderSettings { pixel_depth, num_threads: Some(1), ..Default::default() };
            let two = RenderSettings { pixel_depth, num_threads: Some(2), ..Default::default() };
            let a = synthetic_depth(&pts, &IDENTITY, &cam, &one).unwrap();
            let b = synthetic_depth(&pts, &IDENTITY, &cam, &two).unwrap();
            assert_eq!(a.count, b.count);
            assert!(same_bits(&a.depth, &b.depth) && same_bits(&a.spread, &b.spread));
        }
    }

    /// The image by one serial pass over the points, pixel by pixel as the doc states it: the
    /// banded, chunked kernel must give the same bits.
    fn serial_reference(
        pts: &[Point3],
        t: &Matrix4x4,
        cam: &DeviceCamera,
        s: &RenderSettings,
    ) -> SyntheticDepth {
        let iso = isometry_from_matrix("t", t).unwrap();
        let (rm, tr) = (iso.rotation.to_rotation_matrix().into_inner(), iso.translation.vector);
        let n = cam.width * cam.height;
        let pixel_of = |p: &Point3| {
            let q = rm * nalgebra::Vector3::new(p[0], p[1], p[2]) + tr;
            if !(q.z > s.min_depth) {
                return None;
            }
            let (u, v) = cam.project(&[q.x, q.y, q.z]);
            let (ui, vi) = ((u + 0.5).floor(), (v + 0.5).floor());
            let inside = ui >= 0.0 && ui < cam.width as f64 && vi >= 0.0 && vi < cam.height as f64;
            inside.then(|| (vi as usize * cam.width + ui as usize, q.z))
        };
        let mut cells = vec![Cell::EMPTY; n];
        for (i, z) in pts.iter().filter_map(pixel_of) {
            cells[i].add(z);
        }
        if let PixelDepth::FrontMean { tolerance } = s.pixel_depth {
            let mut front = vec![Cell::EMPTY; n];
            for (i, z) in pts.iter().filter_map(pixel_of) {
                if z <= cells[i].lo + tolerance {
                    front[i].add(z);
                }
            }
            cells = front;
        }
        let depth = cells.iter().map(|c| match (c.count, s.pixel_depth) {
            (0, _) => f64::NAN,
            (_, PixelDepth::Nearest) => c.lo,
            (k, _) => c.sum / f64::from(k),
        });
        SyntheticDepth {
            width: cam.width,
            height: cam.height,
            depth: depth.collect(),
            count: cells.iter().map(|c| c.count).collect(),
            spread: cells
                .iter()
                .map(|c| if c.count == 0 { f64::NAN } else { c.hi - c.lo })
                .collect(),
        }
    }

    fn same_bits(a: &[f64], b: &[f64]) -> bool {
        a.len() == b.len() && a.iter().zip(b).all(|(x, y)| x.to_bits() == y.to_bits())
    }

    #[test]
    fn banded_image_equals_one_serial_pass_for_every_mode_size_and_thread_count() {
        let mut r = lcg(11);
        // A rotated, shifted pose; points spread beyond the image, some behind the camera,
        // many sharing pixels (several per pixel at these sizes).
        let mut t = crate::transform::matrix_from_isometry(&nalgebra::Isometry3::new(
            nalgebra::Vector3::new(0.1, -0.2, 0.3),
            nalgebra::Vector3::new(0.05, 0.2, -0.1),
        ));
        t[3] = [0.0, 0.0, 0.0, 1.0];
        let pts: Vec<Point3> = (0..100_000)
            .map(|_| [(r() - 0.5) * 6.0, (r() - 0.5) * 4.0, -0.5 + 5.0 * r()])
            .collect();
        let sizes = [(640, 480), (204, 204), (1, 1), (7, 1000), (20_000, 3)];
        let modes =
            [PixelDepth::Mean, PixelDepth::Nearest, PixelDepth::FrontMean { tolerance: 0.3 }];
        for (w, h) in sizes {
            // About 0.6 rad of view across and down, whatever the aspect.
            let (fx, fy) = (w as f64 / 1.2, h as f64 / 1.2);
            let k = Intrinsics { fx, fy, cx: w as f64 / 2.0, cy: h as f64 / 2.0 };
            let mut cam = DeviceCamera::pinhole(k, w, h);
            for distortion in [[0.0; 5], [-0.2, 0.05, 0.001, -0.002, 0.01]] {
                cam.distortion = distortion;
                for mode in modes {
                    let reference = serial_reference(
                        &pts,
                        &t,
                        &cam,
                        &RenderSettings { pixel_depth: mode, min_depth: 0.2, num_threads: None },
                    );
                    assert!(reference.count.iter().any(|&c| c > 1));
                    for threads in [1, 3] {
                        let s = RenderSettings {
                            pixel_depth: mode,
                            min_depth: 0.2,
                            num_threads: Some(threads),
                        };
                        let img = synthetic_depth(&pts, &t, &cam, &s).unwrap();
                        let what = format!("{w}x{h} {mode:?} {distortion:?} {threads} threads");
                        assert_eq!(img.count, reference.count, "{what}");
                        assert!(same_bits(&img.depth, &reference.depth), "{what}");
                        assert!(same_bits(&img.spread, &reference.spread), "{what}");
                    }
                }
            }
        }
    }

    #[test]
    fn f32_points_give_the_image_of_their_f64_widening() {
        let mut r = lcg(5);
        let pts: Vec<[f32; 3]> = (0..100_000)
            .map(|_| [(r() - 0.5) as f32 * 4.0, (r() - 0.5) as f32 * 3.0, 1.0 + 4.0 * r() as f32])
            .collect();
        let wide: Vec<Point3> =
            pts.iter().map(|p| [f64::from(p[0]), f64::from(p[1]), f64::from(p[2])]).collect();
        let cam = DeviceCamera::pinhole(K, 640, 480);
        let s = RenderSettings::default();
        let a = synthetic_depth(&pts, &IDENTITY, &cam, &s).unwrap();
        let b = synthetic_depth(&wide, &IDENTITY, &cam, &s).unwrap();
        assert_eq!(a.count, b.count);
        assert!(same_bits(&a.depth, &b.depth) && same_bits(&a.spread, &b.spread));
        assert!(a.count.iter().filter(|&&c| c > 0).count() > 50_000);
    }

    #[test]
    fn the_first_non_finite_point_is_named_whichever_chunk_it_is_in() {
        let cam = DeviceCamera::pinhole(K, 640, 480);
        let s = RenderSettings { num_threads: Some(2), ..Default::default() };
        let base: Vec<Point3> = (0..200_000).map(|i| [0.0, 0.0, 1.0 + i as f64 * 1e-5]).collect();
        // inf * 0 (x of a point seen straight on) and NaN, behind the camera and in view; the
        // first in input order is reported, not the first chunk's to finish.
        for (bad, index, later) in [
            ([f64::INFINITY, 0.0, 1.0], 150_000, Some(190_000)),
            ([0.0, f64::NAN, 1.0], 40_000, Some(41_000)),
            ([0.0, 0.0, f64::NEG_INFINITY], 199_999, None),
            ([1.0, 1.0, f64::INFINITY], 0, Some(100_000)),
            ([1e308, 0.0, -1.0], 7, None),
        ] {
            let mut pts = base.clone();
            pts[index] = bad;
            if let Some(j) = later {
                pts[j] = [f64::NAN; 3];
            }
            let got = synthetic_depth(&pts, &IDENTITY, &cam, &s);
            if bad.iter().all(|c| c.is_finite()) {
                assert!(got.is_ok()); // large but finite: simply outside the image
            } else {
                assert!(
                    matches!(got, Err(Error::NonFinite { arg: "points", index: i }) if i == index),
                    "{bad:?} at {index}: {got:?}"
                );
            }
        }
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
            synthetic_depth::<f64>(&[], &IDENTITY, &cam, &bad),
            Err(Error::InvalidParameter { arg: "min_depth", .. })
        ));
        let mut d = cam;
        d.distortion[0] = f64::INFINITY;
        assert!(synthetic_depth::<f64>(&[], &IDENTITY, &d, &s).is_err());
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
