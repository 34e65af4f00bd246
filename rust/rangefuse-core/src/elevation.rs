//! Global 2.5D registration of two levelled clouds by correlating their elevation images.
//!
//! Terrain seen from above is a height field. Once each cloud is levelled on its own ground
//! plane (z = elevation above the ground, x-y on it), the clouds differ by a yaw about z and an
//! x-y offset only, whatever their extents or principal frames. [`register_elevation`] finds
//! them: it rasterises each cloud into an elevation image (the mean elevation per cell, with a
//! mask of the cells that hold points) and scores every placement of the moving image on the
//! fixed one by the masked normalised cross-correlation of the two (Padfield, "Masked object
//! registration in the Fourier domain", IEEE TIP 2012), which compares only the cells both
//! images hold, so occlusion shadows and a partial footprint do not bias it.
//!
//! 1. A yaw sweep over the whole circle at a coarse cell: for each yaw, the correlation at
//!    every x-y shift at once by FFT (6 transforms of the padded images per yaw, in parallel
//!    over the yaws);
//! 2. the best few yaws (local maxima over the circle) are refined at finer cells and yaw
//!    steps, each around its own peak (a direct sum over a few cells of shift);
//! 3. the last level's peak is placed between cells and yaw steps by parabolas through it and
//!    its neighbours.

use std::sync::Arc;

use rayon::prelude::*;
use rustfft::num_complex::Complex;
use rustfft::{Fft, FftPlanner};

use crate::error::{Error, Result};
use crate::points::{require_positive, validate_points, Point3};
use crate::pool::run_in_pool;

/// The most cells an elevation image may hold (a cell far too small for the cloud's extent is
/// refused instead of allocating gigabytes).
pub const MAX_CELLS: usize = 16_000_000;

/// The mean elevation of points in the cells of a regular x-y grid (row = y, column = x).
#[derive(Debug, Clone, PartialEq)]
pub struct ElevationImage {
    /// x, y of the corner of cell `(0, 0)`, data units.
    pub origin: [f64; 2],
    /// Edge of a cell, data units.
    pub cell: f64,
    /// Rows (along y).
    pub rows: usize,
    /// Columns (along x).
    pub cols: usize,
    /// Row-major mean z of each cell's points, 0 where none, data units.
    pub height: Vec<f64>,
    /// Row-major: whether the cell holds a point.
    pub valid: Vec<bool>,
}

impl ElevationImage {
    /// The image of `points` (weighted by `weights`, all 1 when `None`) turned by `yaw`
    /// radians about the z axis through `pivot` (x, y), over the cells that cover them.
    ///
    /// # Errors
    /// Fewer than 1 point, non-finite points, `cell` not finite and > 0, more than
    /// [`MAX_CELLS`] cells, `weights` of another length than `points`.
    ///
    /// ```
    /// use rangefuse_core::elevation::ElevationImage;
    /// let pts = [[0.0, 0.0, 1.0], [0.5, 0.0, 3.0], [2.5, 1.5, 2.0]];
    /// let img = ElevationImage::from_points(&pts, None, 1.0, 0.0, [0.0, 0.0]).unwrap();
    /// assert_eq!((img.rows, img.cols), (2, 3));
    /// assert_eq!(img.height[0], 2.0); // the mean of the first two
    /// assert!(img.valid[5] && !img.valid[1]);
    /// ```
    pub fn from_points(
        points: &[Point3],
        weights: Option<&[f64]>,
        cell: f64,
        yaw: f64,
        pivot: [f64; 2],
    ) -> Result<Self> {
        Self::from_points_anchored(points, weights, cell, yaw, pivot, [0.0, 0.0])
    }

    /// As [`ElevationImage::from_points`], with the grid's cell corners on `anchor + k cell`
    /// (x, y) instead of on `k cell`: a moving image placed on a fixed one at a predicted offset
    /// then has its cells on the fixed image's, whatever the offset's fraction of a cell.
    ///
    /// # Errors
    /// As [`ElevationImage::from_points`].
    pub fn from_points_anchored(
        points: &[Point3],
        weights: Option<&[f64]>,
        cell: f64,
        yaw: f64,
        pivot: [f64; 2],
        anchor: [f64; 2],
    ) -> Result<Self> {
        validate_points("points", points, 1)?;
        let cell = require_positive("cell", cell)?;
        if let Some(w) = weights {
            if w.len() != points.len() {
                return Err(Error::ShapeMismatch {
                    arg: "weights",
                    expected: format!("({},)", points.len()),
                    got: format!("({},)", w.len()),
                });
            }
        }
        let (s, c) = yaw.sin_cos();
        let xy: Vec<[f64; 2]> = points
            .iter()
            .map(|p| {
                let (x, y) = (p[0] - pivot[0], p[1] - pivot[1]);
                [c * x - s * y + pivot[0], s * x + c * y + pivot[1]]
            })
            .collect();
        let (mut lo, mut hi) = ([f64::INFINITY; 2], [f64::NEG_INFINITY; 2]);
        for q in &xy {
            for k in 0..2 {
                lo[k] = lo[k].min(q[k]);
                hi[k] = hi[k].max(q[k]);
            }
        }
        let origin = [
            anchor[0] + ((lo[0] - anchor[0]) / cell).floor() * cell,
            anchor[1] + ((lo[1] - anchor[1]) / cell).floor() * cell,
        ];
        let cols = ((hi[0] - origin[0]) / cell).floor() as usize + 1;
        let rows = ((hi[1] - origin[1]) / cell).floor() as usize + 1;
        if rows.saturating_mul(cols) > MAX_CELLS {
            return Err(Error::InvalidParameter {
                arg: "cell",
                value: cell,
                expected: "large enough for at most 16M cells over the cloud's extent",
            });
        }
        let mut sum = vec![0.0; rows * cols];
        let mut wsum = vec![0.0; rows * cols];
        for (i, (q, p)) in xy.iter().zip(points).enumerate() {
            let w = weights.map_or(1.0, |w| w[i]);
            let col = (((q[0] - origin[0]) / cell).floor() as usize).min(cols - 1);
            let row = (((q[1] - origin[1]) / cell).floor() as usize).min(rows - 1);
            sum[row * cols + col] += w * p[2];
            wsum[row * cols + col] += w;
        }
        let valid: Vec<bool> = wsum.iter().map(|&w| w > 0.0).collect();
        let height =
            sum.iter().zip(&wsum).map(|(&s, &w)| if w > 0.0 { s / w } else { 0.0 }).collect();
        Ok(Self { origin, cell, rows, cols, height, valid })
    }

    /// The number of cells holding points.
    pub fn valid_count(&self) -> usize {
        self.valid.iter().filter(|&&v| v).count()
    }
}

/// The mean point of each occupied cell of a grid of `cell` (and its point count): a light
/// stand-in for a dense cloud, to be turned and rasterised at every yaw.
fn cell_means(points: &[Point3], cell: f64) -> Result<(Vec<Point3>, Vec<f64>)> {
    let img = ElevationImage::from_points(points, None, cell, 0.0, [0.0, 0.0])?;
    let n = img.rows * img.cols;
    let mut acc = vec![[0.0f64; 4]; n];
    for p in points {
        let col = (((p[0] - img.origin[0]) / cell).floor() as usize).min(img.cols - 1);
        let row = (((p[1] - img.origin[1]) / cell).floor() as usize).min(img.rows - 1);
        let a = &mut acc[row * img.cols + col];
        a[0] += p[0];
        a[1] += p[1];
        a[2] += p[2];
        a[3] += 1.0;
    }
    let kept: Vec<&[f64; 4]> = acc.iter().filter(|a| a[3] > 0.0).collect();
    let pts = kept.iter().map(|a| [a[0] / a[3], a[1] / a[3], a[2] / a[3]]).collect();
    Ok((pts, kept.iter().map(|a| a[3]).collect()))
}

/// Settings of [`register_elevation`]. Lengths are in the points' units.
#[derive(Debug, Clone, PartialEq)]
pub struct ElevationSettings {
    /// Cell of the full yaw sweep (default 0.02: 2 cm, a few cells across a 5 cm object).
    pub coarse_cell: f64,
    /// Yaw step of the full sweep, degrees (default 3: at 0.4 m from the centre a half step
    /// moves a point by 1 cm, half a coarse cell).
    pub coarse_yaw_step_deg: f64,
    /// The refinement levels: `(cell, yaw step in degrees)`, each searching its own yaw
    /// +- the previous level's step and x-y +- 3 of its cells around the previous peak
    /// (default `[(0.01, 1.0), (0.005, 0.25)]`); the last level runs twice, the second time
    /// around its own result.
    pub levels: Vec<(f64, f64)>,
    /// How many yaws of the sweep (its best local maxima over the circle) are refined (4).
    pub hypotheses: usize,
    /// A placement counts only where the images share at least this share of the moving
    /// image's valid cells (default 0.3, the fusion's `min_overlap`).
    pub min_overlap: f64,
    /// Threads of the call's own pool (`None`: the caller's pool).
    pub num_threads: Option<usize>,
}

impl Default for ElevationSettings {
    fn default() -> Self {
        Self {
            coarse_cell: 0.02,
            coarse_yaw_step_deg: 3.0,
            levels: vec![(0.01, 1.0), (0.005, 0.25)],
            hypotheses: 4,
            min_overlap: 0.3,
            num_threads: None,
        }
    }
}

/// One hypothesis of [`register_elevation`]: `fixed_xy = R(yaw) moving_xy + offset`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ElevationMatch {
    /// Rotation about z, radians, in `(-pi, pi]`.
    pub yaw: f64,
    /// x-y translation, data units.
    pub offset: [f64; 2],
    /// The masked normalised cross-correlation at the placement (-1 to 1).
    pub ncc: f64,
    /// The cells both images hold there, over the moving image's valid cells (0 to 1).
    pub overlap: f64,
    /// `ncc * overlap`, by which placements are ranked: the correlation says how well the
    /// shared cells agree, the overlap how much of the moving cloud that agreement explains (a
    /// half-overlapping placement that lays one object on a look-alike and the rest on flat
    /// ground correlates as well as the true one, which explains all of the cloud).
    pub score: f64,
}

/// A peak of the correlation: a shift of the moving image on the fixed one, in cells.
#[derive(Debug, Clone, Copy)]
struct Peak {
    shift: [f64; 2],
    ncc: f64,
    overlap: f64,
}

impl Peak {
    fn score(&self) -> f64 {
        self.ncc * self.overlap
    }
}

/// The masked NCC from the six correlation sums at one shift; `None` below `min_n` cells or
/// where either side is flat over the overlap.
#[inline]
fn ncc_of(n: f64, sf: f64, sg: f64, sff: f64, sgg: f64, sfg: f64, min_n: f64) -> Option<f64> {
    if n < min_n.max(3.0) {
        return None;
    }
    let vf = sff - sf * sf / n;
    let vg = sgg - sg * sg / n;
    // Variances below rounding of the sums are no signal (a flat overlap).
    let tiny = 1e-12 * (sff.abs() + sgg.abs() + 1e-300);
    if vf <= tiny || vg <= tiny {
        return None;
    }
    Some(((sfg - sf * sg / n) / (vf * vg).sqrt()).clamp(-1.0, 1.0))
}

/// Row-and-column FFTs of a padded image in place (`rows x cols`, row-major).
struct Fft2 {
    rows: usize,
    cols: usize,
    row_fwd: Arc<dyn Fft<f64>>,
    row_inv: Arc<dyn Fft<f64>>,
    col_fwd: Arc<dyn Fft<f64>>,
    col_inv: Arc<dyn Fft<f64>>,
}

impl Fft2 {
    fn new(rows: usize, cols: usize) -> Self {
        let mut p = FftPlanner::new();
        Self {
            rows,
            cols,
            row_fwd: p.plan_fft_forward(cols),
            row_inv: p.plan_fft_inverse(cols),
            col_fwd: p.plan_fft_forward(rows),
            col_inv: p.plan_fft_inverse(rows),
        }
    }

    fn run(&self, data: &mut [Complex<f64>], inverse: bool) {
        let (r, c) = (self.rows, self.cols);
        let (rf, cf) =
            if inverse { (&self.row_inv, &self.col_inv) } else { (&self.row_fwd, &self.col_fwd) };
        rf.process(data);
        let mut t = vec![Complex::new(0.0, 0.0); r * c];
        for i in 0..r {
            for j in 0..c {
                t[j * r + i] = data[i * c + j];
            }
        }
        cf.process(&mut t);
        for i in 0..r {
            for j in 0..c {
                data[i * c + j] = t[j * r + i];
            }
        }
    }

    /// The spectrum of a real image placed at the corner of the padded grid.
    fn forward(&self, img: &[f64], img_rows: usize, img_cols: usize) -> Vec<Complex<f64>> {
        let mut d = vec![Complex::new(0.0, 0.0); self.rows * self.cols];
        for i in 0..img_rows {
            for j in 0..img_cols {
                d[i * self.cols + j] = Complex::new(img[i * img_cols + j], 0.0);
            }
        }
        self.run(&mut d, false);
        d
    }
}

/// The smallest n >= `n` whose factors are 2, 3 and 5 (sizes rustfft transforms fastest).
fn fast_len(n: usize) -> usize {
    let mut m = n.max(1);
    loop {
        let mut k = m;
        for f in [2, 3, 5] {
            while k.is_multiple_of(f) {
                k /= f;
            }
        }
        if k == 1 {
            return m;
        }
        m += 1;
    }
}

/// The fixed image's spectra (of f, its mask and f^2), shared by every yaw of a sweep.
struct FixedSpectra {
    fft: Fft2,
    f: Vec<Complex<f64>>,
    m: Vec<Complex<f64>>,
    ff: Vec<Complex<f64>>,
}

impl FixedSpectra {
    fn new(fixed: &ElevationImage, max_rows: usize, max_cols: usize) -> Self {
        let rows = fast_len(fixed.rows + max_rows);
        let cols = fast_len(fixed.cols + max_cols);
        let fft = Fft2::new(rows, cols);
        let (f, m, ff) = masked_parts(fixed);
        let (r, c) = (fixed.rows, fixed.cols);
        Self { f: fft.forward(&f, r, c), m: fft.forward(&m, r, c), ff: fft.forward(&ff, r, c), fft }
    }

    /// The best shift of `moving` (the masked NCC at every shift at once).
    fn best_shift(
        &self,
        fixed: &ElevationImage,
        moving: &ElevationImage,
        min_overlap: f64,
    ) -> Option<Peak> {
        let fft = &self.fft;
        let (g, mg, gg) = masked_parts(moving);
        let (r, c) = (moving.rows, moving.cols);
        let (gs, ms, ggs) = (fft.forward(&g, r, c), fft.forward(&mg, r, c), fft.forward(&gg, r, c));
        // Two real correlations per inverse transform: IFFT(A + iB) = a + i b.
        let i = Complex::new(0.0, 1.0);
        let pair =
            |a: &[Complex<f64>], b: &[Complex<f64>], x: &[Complex<f64>], y: &[Complex<f64>]| {
                let mut d: Vec<Complex<f64>> =
                    (0..a.len()).map(|k| a[k] * b[k].conj() + i * (x[k] * y[k].conj())).collect();
                fft.run(&mut d, true);
                d
            };
        let n_sfg = pair(&self.m, &ms, &self.f, &gs); // re: N, im: Sfg
        let sf_sg = pair(&self.f, &ms, &self.m, &gs); // re: Sf, im: Sg
        let sff_sgg = pair(&self.ff, &ms, &self.m, &ggs); // re: Sff, im: Sgg
        let scale = 1.0 / (fft.rows * fft.cols) as f64;
        let min_n = min_overlap * moving.valid_count() as f64;
        let mut best: Option<Peak> = None;
        // Shifts from -(moving extent - 1) to the fixed extent - 1; negative ones wrap.
        for dr in -(moving.rows as i64 - 1)..fixed.rows as i64 {
            for dc in -(moving.cols as i64 - 1)..fixed.cols as i64 {
                let k = (dr.rem_euclid(fft.rows as i64) as usize) * fft.cols
                    + dc.rem_euclid(fft.cols as i64) as usize;
                let n = (n_sfg[k].re * scale).round();
                let v = ncc_of(
                    n,
                    sf_sg[k].re * scale,
                    sf_sg[k].im * scale,
                    sff_sgg[k].re * scale,
                    sff_sgg[k].im * scale,
                    n_sfg[k].im * scale,
                    min_n,
                );
                if let Some(v) = v {
                    let overlap = n / moving.valid_count().max(1) as f64;
                    if best.is_none_or(|b| v * overlap > b.score()) {
                        best = Some(Peak { shift: [dc as f64, dr as f64], ncc: v, overlap });
                    }
                }
            }
        }
        best
    }
}

/// (f with 0 outside the mask, the mask as 0/1, f^2).
fn masked_parts(img: &ElevationImage) -> (Vec<f64>, Vec<f64>, Vec<f64>) {
    let m: Vec<f64> = img.valid.iter().map(|&v| f64::from(u8::from(v))).collect();
    let f: Vec<f64> = img.height.iter().zip(&m).map(|(h, m)| h * m).collect();
    let ff = f.iter().map(|x| x * x).collect();
    (f, m, ff)
}

/// The masked NCC of `moving` placed at integer `shift` (cells: column, row) on `fixed`, by a
/// direct sum over the moving image's valid cells.
fn ncc_at(
    fixed: &ElevationImage,
    moving: &ElevationImage,
    shift: [i64; 2],
    min_n: f64,
) -> Option<Peak> {
    let (mut n, mut sf, mut sg, mut sff, mut sgg, mut sfg) = (0.0, 0.0, 0.0, 0.0, 0.0, 0.0);
    for r in 0..moving.rows {
        let fr = r as i64 + shift[1];
        if fr < 0 || fr >= fixed.rows as i64 {
            continue;
        }
        for c in 0..moving.cols {
            let fc = c as i64 + shift[0];
            let k = r * moving.cols + c;
            if fc < 0 || fc >= fixed.cols as i64 || !moving.valid[k] {
                continue;
            }
            let kf = fr as usize * fixed.cols + fc as usize;
            if !fixed.valid[kf] {
                continue;
            }
            let (f, g) = (fixed.height[kf], moving.height[k]);
            n += 1.0;
            sf += f;
            sg += g;
            sff += f * f;
            sgg += g * g;
            sfg += f * g;
        }
    }
    let v = ncc_of(n, sf, sg, sff, sgg, sfg, min_n)?;
    Some(Peak {
        shift: [shift[0] as f64, shift[1] as f64],
        ncc: v,
        overlap: n / moving.valid_count().max(1) as f64,
    })
}

/// The vertex of the parabola through `(-1, a)`, `(0, b)`, `(1, c)`, within +- 0.5 (0 when
/// `b` is not a maximum).
fn parabola_vertex(a: f64, b: f64, c: f64) -> f64 {
    let d = a - 2.0 * b + c;
    if d < 0.0 && b >= a && b >= c {
        (0.5 * (a - c) / d).clamp(-0.5, 0.5)
    } else {
        0.0
    }
}

/// `fixed_xy = R(yaw) moving_xy + offset` of the moving image (made at `yaw` about `pivot`)
/// placed at `shift` cells on the fixed one.
fn offset_of(
    fixed: &ElevationImage,
    moving: &ElevationImage,
    yaw: f64,
    pivot: [f64; 2],
    shift: [f64; 2],
) -> [f64; 2] {
    // A moving point turned about the pivot, q = R (p - pivot) + pivot, lands on the fixed
    // grid at q - moving.origin + fixed.origin + shift * cell.
    let (s, c) = yaw.sin_cos();
    let rp = [c * pivot[0] - s * pivot[1], s * pivot[0] + c * pivot[1]];
    [
        pivot[0] - rp[0] - moving.origin[0] + fixed.origin[0] + shift[0] * fixed.cell,
        pivot[1] - rp[1] - moving.origin[1] + fixed.origin[1] + shift[1] * fixed.cell,
    ]
}

/// The corner of a moving image's grid (made at `yaw` about `pivot`) that puts its cells on
/// the fixed image's cells when it is placed at `offset` (`fixed_xy = R moving_xy + offset`).
fn anchor_for(fixed: &ElevationImage, yaw: f64, pivot: [f64; 2], offset: [f64; 2]) -> [f64; 2] {
    // From offset_of: offset = pivot - R pivot - moving.origin + fixed.origin + shift * cell,
    // an integer shift when moving.origin = fixed.origin + pivot - R pivot - offset (mod cell).
    let (s, c) = yaw.sin_cos();
    let rp = [c * pivot[0] - s * pivot[1], s * pivot[0] + c * pivot[1]];
    [fixed.origin[0] + pivot[0] - rp[0] - offset[0], fixed.origin[1] + pivot[1] - rp[1] - offset[1]]
}

fn wrap_angle(a: f64) -> f64 {
    let t = a.rem_euclid(std::f64::consts::TAU);
    if t > std::f64::consts::PI {
        t - std::f64::consts::TAU
    } else {
        t
    }
}

/// Yaw and x-y offset hypotheses between two levelled clouds, the best first (see the module
/// docs): `fixed_xy = R(yaw) moving_xy + offset`, the elevations (z) compared as they are.
///
/// Returns at most `settings.hypotheses` matches; none when no placement shares
/// `settings.min_overlap` of the moving image's cells with a fixed image that varies there.
///
/// # Errors
/// Fewer than 3 points in either cloud, non-finite points, cells or steps not finite and > 0,
/// a cell too small for the clouds' extent, `hypotheses` = 0, `min_overlap` outside (0, 1],
/// `num_threads` = 0.
///
/// ```
/// use rangefuse_core::elevation::{register_elevation, ElevationSettings};
/// // A field of bumps, and a part of it turned by 100 degrees and moved.
/// let h = |x: f64, y: f64| 0.05 * ((7.0 * x).sin() * (5.0 * y).cos()).max(0.0);
/// let mut fixed = Vec::new();
/// for i in 0..200 { for j in 0..200 {
///     let (x, y) = (i as f64 * 0.005, j as f64 * 0.005);
///     fixed.push([x, y, h(x, y)]);
/// } }
/// let (yaw, t) = (100f64.to_radians(), [0.3, -0.2]);
/// let (s, c) = yaw.sin_cos();
/// let moving: Vec<[f64; 3]> = fixed.iter().filter(|p| p[0] > 0.2 && p[0] < 0.7 && p[1] > 0.3)
///     .map(|p| { // the inverse of fixed = R moving + t
///         let (x, y) = (p[0] - t[0], p[1] - t[1]);
///         [c * x + s * y, -s * x + c * y, p[2]]
///     }).collect();
/// let m = register_elevation(&fixed, &moving, &ElevationSettings::default()).unwrap();
/// assert!((m[0].yaw - yaw).abs() < 0.5f64.to_radians());
/// assert!((m[0].offset[0] - t[0]).abs() < 0.01 && (m[0].offset[1] - t[1]).abs() < 0.01);
/// ```
pub fn register_elevation(
    fixed: &[Point3],
    moving: &[Point3],
    settings: &ElevationSettings,
) -> Result<Vec<ElevationMatch>> {
    validate_points("fixed", fixed, 3)?;
    validate_points("moving", moving, 3)?;
    require_positive("coarse_cell", settings.coarse_cell)?;
    require_positive("coarse_yaw_step_deg", settings.coarse_yaw_step_deg)?;
    for &(cell, step) in &settings.levels {
        require_positive("levels.cell", cell)?;
        require_positive("levels.yaw_step_deg", step)?;
    }
    if settings.hypotheses == 0 {
        return Err(Error::InvalidParameter { arg: "hypotheses", value: 0.0, expected: ">= 1" });
    }
    if !(settings.min_overlap > 0.0 && settings.min_overlap <= 1.0) {
        return Err(Error::InvalidParameter {
            arg: "min_overlap",
            value: settings.min_overlap,
            expected: "in (0, 1]",
        });
    }
    run_in_pool(settings.num_threads, || register_in_pool(fixed, moving, settings))?
}

fn register_in_pool(
    fixed: &[Point3],
    moving: &[Point3],
    s: &ElevationSettings,
) -> Result<Vec<ElevationMatch>> {
    let n = moving.len() as f64;
    let pivot = [
        moving.iter().map(|p| p[0]).sum::<f64>() / n,
        moving.iter().map(|p| p[1]).sum::<f64>() / n,
    ];
    // The moving cloud as cell means at half of each level's cell, turned at every yaw.
    let light = |cell: f64| cell_means(moving, 0.5 * cell);
    let (mc, mw) = light(s.coarse_cell)?;
    let fixed_c = ElevationImage::from_points(fixed, None, s.coarse_cell, 0.0, [0.0, 0.0])?;
    // The moving image's extent at any yaw fits in the square of its diagonal.
    let ext = ElevationImage::from_points(&mc, Some(&mw), s.coarse_cell, 0.0, pivot)?;
    let diag = ((ext.rows * ext.rows + ext.cols * ext.cols) as f64).sqrt().ceil() as usize + 2;
    let spectra = FixedSpectra::new(&fixed_c, diag, diag);
    let steps = (360.0 / s.coarse_yaw_step_deg).round().max(1.0) as usize;
    let step = std::f64::consts::TAU / steps as f64;
    let sweep: Vec<Option<Peak>> = (0..steps)
        .into_par_iter()
        .map(|k| {
            let yaw = k as f64 * step;
            let img =
                ElevationImage::from_points(&mc, Some(&mw), s.coarse_cell, yaw, pivot).ok()?;
            spectra.best_shift(&fixed_c, &img, s.min_overlap)
        })
        .collect();
    // Local maxima over the circle, the best first.
    let score = |k: usize| sweep[k].map_or(f64::NEG_INFINITY, |p| p.score());
    let mut maxima: Vec<usize> = (0..steps)
        .filter(|&k| {
            let v = score(k);
            v > f64::NEG_INFINITY
                && v >= score((k + steps - 1) % steps)
                && v >= score((k + 1) % steps)
        })
        .collect();
    maxima.sort_by(|&a, &b| score(b).total_cmp(&score(a)));
    maxima.truncate(s.hypotheses);
    // The last level once more, around its own result: its yaws are then scored on cells in
    // phase with the placement it found rather than the one the level before predicted.
    let mut levels: Vec<(f64, f64)> = s.levels.clone();
    if let Some(&last) = levels.last() {
        levels.push(last);
    }
    let level_clouds: Vec<(Vec<Point3>, Vec<f64>, ElevationImage)> = levels
        .iter()
        .map(|&(cell, _)| {
            let (p, w) = light(cell)?;
            let f = ElevationImage::from_points(fixed, None, cell, 0.0, [0.0, 0.0])?;
            Ok((p, w, f))
        })
        .collect::<Result<_>>()?;
    let mut out: Vec<ElevationMatch> = maxima
        .par_iter()
        .filter_map(|&k| {
            let p0 = sweep[k]?;
            let yaw0 = k as f64 * step;
            let img =
                ElevationImage::from_points(&mc, Some(&mw), s.coarse_cell, yaw0, pivot).ok()?;
            let mut offset = offset_of(&fixed_c, &img, yaw0, pivot, p0.shift);
            let (mut yaw, mut best) = (yaw0, p0);
            let mut prev_step = s.coarse_yaw_step_deg.to_radians();
            for (li, &(cell, ystep_deg)) in levels.iter().enumerate() {
                let (lp, lw, fimg) = &level_clouds[li];
                let ystep = ystep_deg.to_radians();
                let nyaw = (prev_step / ystep).ceil() as i64;
                let mut row: Vec<(f64, Peak, [f64; 2])> = Vec::new();
                for j in -nyaw..=nyaw {
                    let y = yaw + j as f64 * ystep;
                    // The moving grid's corners where the current offset puts the fixed
                    // grid's: every yaw is scored at that same placement, on cells in phase
                    // with the fixed ones (a grid of its own put each yaw's best integer shift
                    // a different fraction of a cell off; at 5 mm cells the misregistration
                    // of the objects' edges outweighed a quarter degree of yaw, and the sweep
                    // settled up to 0.85 degrees off).
                    let anchor = anchor_for(fimg, y, pivot, offset);
                    let Ok(img) =
                        ElevationImage::from_points_anchored(lp, Some(lw), cell, y, pivot, anchor)
                    else {
                        continue;
                    };
                    // The previous offset predicts this image's shift on the fixed grid.
                    let zero = offset_of(fimg, &img, y, pivot, [0.0, 0.0]);
                    let pred = [(offset[0] - zero[0]) / cell, (offset[1] - zero[1]) / cell];
                    let min_n = s.min_overlap * img.valid_count() as f64;
                    let mut grid = [[f64::NEG_INFINITY; 7]; 7];
                    let mut top: Option<(Peak, usize, usize)> = None;
                    for (a, g) in grid.iter_mut().enumerate() {
                        for (b, v) in g.iter_mut().enumerate() {
                            let sh = [
                                pred[0].round() as i64 + b as i64 - 3,
                                pred[1].round() as i64 + a as i64 - 3,
                            ];
                            if let Some(pk) = ncc_at(fimg, &img, sh, min_n) {
                                *v = pk.score();
                                if top.is_none_or(|t| pk.score() > t.0.score()) {
                                    top = Some((pk, a, b));
                                }
                            }
                        }
                    }
                    let Some((mut pk, a, b)) = top else { continue };
                    if (1..6).contains(&a) && (1..6).contains(&b) {
                        pk.shift[0] += parabola_vertex(grid[a][b - 1], grid[a][b], grid[a][b + 1]);
                        pk.shift[1] += parabola_vertex(grid[a - 1][b], grid[a][b], grid[a + 1][b]);
                    }
                    row.push((y, pk, offset_of(fimg, &img, y, pivot, pk.shift)));
                }
                let bi = (0..row.len())
                    .max_by(|&a, &b| row[a].1.score().total_cmp(&row[b].1.score()))?;
                yaw = row[bi].0;
                best = row[bi].1;
                offset = row[bi].2;
                if li + 1 == levels.len() && bi > 0 && bi + 1 < row.len() {
                    // Between yaw steps: the parabola's vertex, with the offset interpolated.
                    let f = parabola_vertex(
                        row[bi - 1].1.score(),
                        row[bi].1.score(),
                        row[bi + 1].1.score(),
                    );
                    let other = if f < 0.0 { &row[bi - 1] } else { &row[bi + 1] };
                    yaw += f * ystep;
                    for (o, t) in offset.iter_mut().zip(other.2) {
                        *o += f.abs() * (t - *o);
                    }
                }
                prev_step = ystep;
            }
            Some(ElevationMatch {
                yaw: wrap_angle(yaw),
                offset,
                ncc: best.ncc,
                overlap: best.overlap,
                score: best.score(),
            })
        })
        .collect();
    out.sort_by(|a, b| b.score.total_cmp(&a.score));
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A field of boxes and domes on a gently rippled ground, sampled every `step`.
    fn field(step: f64, x0: f64, x1: f64, y0: f64, y1: f64) -> Vec<Point3> {
        let h = |x: f64, y: f64| {
            let mut z = 0.002 * (20.0 * x).sin();
            if (0.2..0.3).contains(&x) && (0.1..0.25).contains(&y) {
                z = 0.08;
            }
            let r2 = (x - 0.6).powi(2) + (y - 0.5).powi(2);
            if r2 < 0.06f64.powi(2) {
                z = z.max(0.06 - r2 / 0.12);
            }
            if (0.45..0.5).contains(&x) && (0.15..0.4).contains(&y) {
                z = 0.05;
            }
            z
        };
        let mut v = Vec::new();
        let (nx, ny) = (((x1 - x0) / step) as usize, ((y1 - y0) / step) as usize);
        for i in 0..nx {
            for j in 0..ny {
                let (x, y) = (x0 + i as f64 * step, y0 + j as f64 * step);
                v.push([x, y, h(x, y)]);
            }
        }
        v
    }

    fn moved(p: &[Point3], yaw: f64, t: [f64; 2]) -> Vec<Point3> {
        let (s, c) = yaw.sin_cos();
        p.iter()
            .map(|q| {
                let (x, y) = (q[0] - t[0], q[1] - t[1]);
                [c * x + s * y, -s * x + c * y, q[2]]
            })
            .collect()
    }

    #[test]
    fn any_yaw_and_offset_of_a_part() {
        let fixed = field(0.004, 0.0, 0.9, 0.0, 0.7);
        let part = field(0.002, 0.15, 0.7, 0.05, 0.6);
        for deg in [0.0, 47.0, 133.0, 181.5, 270.0, 359.0] {
            let (yaw, t) = (f64::to_radians(deg), [1.5, -2.0]);
            let m =
                register_elevation(&fixed, &moved(&part, yaw, t), &ElevationSettings::default())
                    .unwrap();
            let dy = wrap_angle(m[0].yaw - yaw).abs().to_degrees();
            // A start for ICP: at most 0.5 deg off on this field (measured at 47 and 359 deg;
            // the fixed cloud's 4 mm sampling in 5 mm cells places the objects' edges to a few
            // mm), well inside ICP's capture range.
            assert!(dy < 0.6, "yaw {deg}: off by {dy} deg");
            // The part's placement, at its centre: the offset itself is of the origin, 2.5 m
            // away, where each 0.1 deg of yaw moves it by 4 mm.
            let mp = moved(&part, yaw, t);
            let n = mp.len() as f64;
            let c = [
                mp.iter().map(|p| p[0]).sum::<f64>() / n,
                mp.iter().map(|p| p[1]).sum::<f64>() / n,
            ];
            let place = |y: f64, o: [f64; 2]| {
                let (s, co) = y.sin_cos();
                [co * c[0] - s * c[1] + o[0], s * c[0] + co * c[1] + o[1]]
            };
            let (a, b) = (place(m[0].yaw, m[0].offset), place(yaw, t));
            let e = ((a[0] - b[0]).powi(2) + (a[1] - b[1]).powi(2)).sqrt();
            assert!(e < 0.003, "yaw {deg}: the part's centre off by {e}");
            assert!(m[0].ncc > 0.9 && m[0].overlap > 0.9);
        }
    }

    #[test]
    fn flat_clouds_give_no_hypothesis() {
        let flat: Vec<Point3> =
            field(0.01, 0.0, 0.5, 0.0, 0.5).iter().map(|p| [p[0], p[1], 0.0]).collect();
        let m = register_elevation(&flat, &flat, &ElevationSettings::default()).unwrap();
        assert!(m.is_empty());
    }

    #[test]
    fn same_result_for_any_thread_count() {
        let fixed = field(0.005, 0.0, 0.9, 0.0, 0.7);
        let part = moved(&field(0.003, 0.1, 0.6, 0.1, 0.6), 1.0, [0.2, 0.1]);
        let one = ElevationSettings { num_threads: Some(1), ..Default::default() };
        let two = ElevationSettings { num_threads: Some(2), ..Default::default() };
        assert_eq!(
            register_elevation(&fixed, &part, &one).unwrap(),
            register_elevation(&fixed, &part, &two).unwrap()
        );
    }

    #[test]
    fn bad_input_is_refused() {
        let p = field(0.05, 0.0, 0.5, 0.0, 0.5);
        let bad = ElevationSettings { coarse_cell: 0.0, ..Default::default() };
        assert!(matches!(
            register_elevation(&p, &p, &bad),
            Err(Error::InvalidParameter { arg: "coarse_cell", .. })
        ));
        let tiny = ElevationSettings { coarse_cell: 1e-6, ..Default::default() };
        assert!(register_elevation(&p, &p, &tiny).is_err());
        let nan = vec![[f64::NAN, 0.0, 0.0]; 5];
        assert!(matches!(
            register_elevation(&nan, &p, &Default::default()),
            Err(Error::NonFinite { arg: "fixed", .. })
        ));
        let zero = ElevationSettings { num_threads: Some(0), ..Default::default() };
        assert!(register_elevation(&p, &p, &zero).is_err());
    }

    #[test]
    fn fast_lengths() {
        assert_eq!(fast_len(7), 8);
        assert_eq!(fast_len(31), 32);
        assert_eq!(fast_len(121), 125);
    }
}
