//! Iterative closest point: rigid alignment of a source point set onto a target point set.
//!
//! Three error metrics (Besl and McKay 1992 point-to-point with the closed-form Kabsch/Umeyama
//! step; Chen and Medioni 1992 point-to-plane with a 6x6 Gauss-Newton step; Segal et al. 2009
//! generalised ICP, plane-to-plane, with a 6x6 Gauss-Newton step), optional robust
//! kernels applied as IRLS weights, and an optional coarse-to-fine voxel pyramid. Each
//! iteration finds every source point's nearest target point in the target's k-d tree (built
//! once per level) and accumulates the normal equations in the same parallel pass, with
//! [`crate::pool::chunked_reduce`], so the result is bit-identical for any thread count.
//! Queries run in Morton order, and a bitmap of the target's cells (dilated by one cell of
//! the gate's size) skips the tree search of points with no target point within the gate,
//! which a k-d tree answers slowly (far from the surface), without changing any result.
//!
//! The result tells the truth: `rmse` and `fitness` are measured at the returned transform,
//! `converged` is true only when a convergence test passed, and a run that cannot continue
//! (too few correspondences, a rank-deficient system) says so in `stop_reason` instead of
//! returning a guess; `conditioning` tells how well the geometry fixes every degree of freedom.

mod gate;
mod gicp;
mod level;
mod solve;

pub use gicp::{gicp_covariance, GICP_PLANE_EPSILON};

use nalgebra::Isometry3;

use crate::error::{Error, Result};
use crate::points::{require_positive, validate_points, Point3};
use crate::pool::run_in_pool;
use crate::transform::{isometry_from_matrix, Matrix4x4};

use level::Level;

/// The error metric minimised at each iteration.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum IcpMethod {
    /// Sum of squared distances between corresponding points; closed-form step (Kabsch).
    PointToPoint,
    /// Sum of squared distances from each source point to the tangent plane of its target
    /// point; Gauss-Newton step. Needs target normals (estimated when not given).
    PointToPlane,
    /// Generalised ICP (Segal, Haehnel and Thrun, "Generalized-ICP", RSS 2009): the
    /// Mahalanobis distance of each pair under the sum of both points' local covariances,
    /// each regularised to a plane as small_gicp and fast_gicp do; Gauss-Newton step.
    /// Covariances come from `normal_neighbors` neighbours in each cloud (`target_normals`
    /// are not used).
    Gicp,
}

impl IcpMethod {
    /// The fewest correspondences that determine a rigid transform with this metric.
    ///
    /// ```
    /// use rangefuse_core::icp::IcpMethod;
    /// assert_eq!(IcpMethod::PointToPoint.min_correspondences(), 3);
    /// assert_eq!(IcpMethod::PointToPlane.min_correspondences(), 6);
    /// assert_eq!(IcpMethod::Gicp.min_correspondences(), 3);
    /// ```
    pub fn min_correspondences(self) -> usize {
        match self {
            IcpMethod::PointToPoint | IcpMethod::Gicp => 3,
            IcpMethod::PointToPlane => 6,
        }
    }
}

/// A robust kernel, applied as iteratively reweighted least squares (IRLS) weights on the
/// residuals (the point distance for point-to-point, the plane distance for point-to-plane).
///
/// Scales are in data units and hold at the finest level; coarser pyramid levels scale them by
/// the ratio of their correspondence distance to the finest one.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum RobustKernel {
    /// Plain least squares: every correspondence within the distance gate has weight 1.
    None,
    /// Huber: weight 1 for `|r| <= k`, `k / |r|` beyond (Huber 1964).
    Huber(f64),
    /// Tukey's biweight: `(1 - (r / k)^2)^2` for `|r| <= k`, 0 beyond (Beaton and Tukey 1974).
    Tukey(f64),
}

/// Huber's scale as a fraction of the correspondence distance when none is given: with the
/// gate at about 4 noise sigmas, `k = 1.345 sigma` (Huber's 95 % efficiency constant) is about
/// a third of it.
pub const DEFAULT_HUBER_SCALE_RATIO: f64 = 1.0 / 3.0;

/// Tukey's scale as a fraction of the correspondence distance when none is given: the weight
/// falls smoothly to zero at the gate.
pub const DEFAULT_TUKEY_SCALE_RATIO: f64 = 1.0;

impl RobustKernel {
    /// Huber with `k` = [`DEFAULT_HUBER_SCALE_RATIO`] times `max_correspondence_distance`.
    ///
    /// ```
    /// use rangefuse_core::icp::RobustKernel;
    /// let RobustKernel::Huber(k) = RobustKernel::default_huber(0.03) else { unreachable!() };
    /// assert!((k - 0.01).abs() < 1e-15);
    /// ```
    pub fn default_huber(max_correspondence_distance: f64) -> Self {
        RobustKernel::Huber(max_correspondence_distance * DEFAULT_HUBER_SCALE_RATIO)
    }

    /// Tukey with `k` = [`DEFAULT_TUKEY_SCALE_RATIO`] times `max_correspondence_distance`.
    ///
    /// ```
    /// use rangefuse_core::icp::RobustKernel;
    /// assert_eq!(RobustKernel::default_tukey(0.02), RobustKernel::Tukey(0.02));
    /// ```
    pub fn default_tukey(max_correspondence_distance: f64) -> Self {
        RobustKernel::Tukey(max_correspondence_distance * DEFAULT_TUKEY_SCALE_RATIO)
    }

    /// The IRLS weight of a residual `r` (data units).
    ///
    /// ```
    /// use rangefuse_core::icp::RobustKernel;
    /// assert_eq!(RobustKernel::Huber(1.0).weight(2.0), 0.5);
    /// assert_eq!(RobustKernel::Tukey(1.0).weight(2.0), 0.0);
    /// assert_eq!(RobustKernel::None.weight(2.0), 1.0);
    /// ```
    #[inline]
    pub fn weight(&self, r: f64) -> f64 {
        match *self {
            RobustKernel::None => 1.0,
            RobustKernel::Huber(k) => {
                let a = r.abs();
                if a <= k {
                    1.0
                } else {
                    k / a
                }
            }
            RobustKernel::Tukey(k) => {
                let u = r / k;
                if u.abs() <= 1.0 {
                    let s = 1.0 - u * u;
                    s * s
                } else {
                    0.0
                }
            }
        }
    }

    /// The same kernel with its scale multiplied by `factor`.
    fn scaled(self, factor: f64) -> Self {
        match self {
            RobustKernel::None => RobustKernel::None,
            RobustKernel::Huber(k) => RobustKernel::Huber(k * factor),
            RobustKernel::Tukey(k) => RobustKernel::Tukey(k * factor),
        }
    }
}

/// One level of the coarse-to-fine pyramid: both clouds are replaced by their voxel means.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PyramidLevel {
    /// Edge of the voxel grid, data units, > 0.
    pub voxel_size: f64,
    /// Correspondences farther apart than this are ignored at this level, data units, > 0.
    pub max_correspondence_distance: f64,
}

/// How to run ICP; build with [`IcpSettings::new`] and change fields as needed.
#[derive(Debug, Clone, PartialEq)]
pub struct IcpSettings {
    /// The error metric.
    pub method: IcpMethod,
    /// Correspondences farther apart than this (Euclidean, data units) are ignored; used when
    /// `pyramid` is empty, and as the reference scale of the robust kernel. Must be > 0.
    pub max_correspondence_distance: f64,
    /// Most updates per level (default 50).
    pub max_iterations: usize,
    /// The robust kernel (default [`RobustKernel::None`]).
    pub robust_kernel: RobustKernel,
    /// Converged when the RMSE changed by at most this fraction of its previous value with the
    /// same number of correspondences (default `1e-6`).
    pub relative_rmse: f64,
    /// Converged when the last update rotated by at most this many radians and moved the
    /// source centroid by at most `relative_translation` (default `1e-6` rad).
    pub relative_rotation: f64,
    /// See `relative_rotation`; data units (default `1e-6`).
    pub relative_translation: f64,
    /// Coarse-to-fine levels, voxel sizes strictly decreasing; empty (the default) runs once
    /// at full resolution with `max_correspondence_distance`.
    pub pyramid: Vec<PyramidLevel>,
    /// Neighbours for the target normals when they are estimated (default 20).
    pub normal_neighbors: usize,
    /// Threads of the call's pool; `None` runs in the caller's pool.
    pub num_threads: Option<usize>,
}

impl IcpSettings {
    /// Settings with the documented defaults for a metric and a correspondence distance.
    ///
    /// ```
    /// use rangefuse_core::icp::{IcpMethod, IcpSettings};
    /// let s = IcpSettings::new(IcpMethod::PointToPlane, 0.01);
    /// assert_eq!(s.max_iterations, 50);
    /// assert!(s.pyramid.is_empty());
    /// ```
    pub fn new(method: IcpMethod, max_correspondence_distance: f64) -> Self {
        Self {
            method,
            max_correspondence_distance,
            max_iterations: 50,
            robust_kernel: RobustKernel::None,
            relative_rmse: 1e-6,
            relative_rotation: 1e-6,
            relative_translation: 1e-6,
            pyramid: Vec::new(),
            normal_neighbors: crate::normals::DEFAULT_NORMAL_NEIGHBORS,
            num_threads: None,
        }
    }

    /// Sets a voxel pyramid; the level distances are `distances` when given (one per voxel
    /// size), else `max_correspondence_distance` scaled by `voxel_size / finest voxel_size`, so
    /// that the finest level uses `max_correspondence_distance` itself.
    ///
    /// ```
    /// use rangefuse_core::icp::{IcpMethod, IcpSettings};
    /// let s = IcpSettings::new(IcpMethod::PointToPlane, 0.01)
    ///     .with_voxel_pyramid(&[0.004, 0.002], None)
    ///     .unwrap();
    /// assert_eq!(s.pyramid[0].max_correspondence_distance, 0.02);
    /// assert_eq!(s.pyramid[1].max_correspondence_distance, 0.01);
    /// ```
    pub fn with_voxel_pyramid(
        mut self,
        voxel_sizes: &[f64],
        distances: Option<&[f64]>,
    ) -> Result<Self> {
        if let Some(d) = distances {
            if d.len() != voxel_sizes.len() {
                return Err(Error::ShapeMismatch {
                    arg: "max_correspondence_distance",
                    expected: format!("one distance per voxel size ({})", voxel_sizes.len()),
                    got: format!("{} distances", d.len()),
                });
            }
        }
        let finest = voxel_sizes.last().copied().unwrap_or(1.0);
        self.pyramid = voxel_sizes
            .iter()
            .enumerate()
            .map(|(i, &v)| PyramidLevel {
                voxel_size: v,
                max_correspondence_distance: match distances {
                    Some(d) => d[i],
                    None => self.max_correspondence_distance * v / finest,
                },
            })
            .collect();
        if let Some(last) = distances.and_then(|d| d.last()) {
            self.max_correspondence_distance = *last;
        }
        self.validate()?;
        Ok(self)
    }

    /// Checks every field; the errors name the Python argument.
    ///
    /// ```
    /// use rangefuse_core::icp::{IcpMethod, IcpSettings};
    /// assert!(IcpSettings::new(IcpMethod::PointToPoint, 0.0).validate().is_err());
    /// ```
    pub fn validate(&self) -> Result<()> {
        require_positive("max_correspondence_distance", self.max_correspondence_distance)?;
        let nonneg = |arg: &'static str, v: f64| {
            if v.is_finite() && v >= 0.0 {
                Ok(())
            } else {
                Err(Error::InvalidParameter { arg, value: v, expected: "finite and >= 0" })
            }
        };
        nonneg("relative_rmse", self.relative_rmse)?;
        nonneg("relative_rotation", self.relative_rotation)?;
        nonneg("relative_translation", self.relative_translation)?;
        match self.robust_kernel {
            RobustKernel::None => {}
            RobustKernel::Huber(k) | RobustKernel::Tukey(k) => {
                require_positive("robust", k)?;
            }
        }
        if self.normal_neighbors < crate::normals::MIN_NORMAL_NEIGHBORS {
            return Err(Error::InvalidParameter {
                arg: "normal_neighbors",
                value: self.normal_neighbors as f64,
                expected: ">= 3",
            });
        }
        let mut previous = f64::INFINITY;
        for level in &self.pyramid {
            require_positive("voxel_sizes", level.voxel_size)?;
            if level.voxel_size >= previous {
                return Err(Error::InvalidParameter {
                    arg: "voxel_sizes",
                    value: level.voxel_size,
                    expected: "strictly decreasing (coarse to fine)",
                });
            }
            previous = level.voxel_size;
        }
        for level in &self.pyramid {
            require_positive("max_correspondence_distance", level.max_correspondence_distance)?;
        }
        Ok(())
    }

    /// The levels to run: the pyramid, or one full-resolution level.
    fn levels(&self) -> Vec<(Option<f64>, f64)> {
        if self.pyramid.is_empty() {
            vec![(None, self.max_correspondence_distance)]
        } else {
            self.pyramid
                .iter()
                .map(|l| (Some(l.voxel_size), l.max_correspondence_distance))
                .collect()
        }
    }
}

/// Why the iterations stopped.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum StopReason {
    /// A convergence test passed at the last level.
    Converged,
    /// The last level used all its iterations without passing a convergence test.
    MaxIterations,
    /// Fewer correspondences within the distance gate than the metric needs.
    TooFewCorrespondences {
        /// Correspondences found (with a non-zero weight).
        found: usize,
        /// Correspondences the metric needs (3 or 6).
        needed: usize,
    },
    /// The normal equations are rank-deficient: the geometry does not determine every degree
    /// of freedom (a plane, a line, a sphere), so no transform is claimed.
    Degenerate,
}

/// The state at one evaluation of the correspondences.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct IterationStats {
    /// Pyramid level (0 when there is no pyramid).
    pub level: usize,
    /// RMS Euclidean distance of the correspondences within the gate, data units (NaN when
    /// there is none).
    pub rmse: f64,
    /// Correspondences within the gate over the number of source points of the level.
    pub fitness: f64,
    /// Correspondences within the gate.
    pub num_correspondences: usize,
}

/// The outcome of [`icp`].
#[derive(Debug, Clone, PartialEq)]
pub struct IcpResult {
    /// Maps source points into the target frame: `p_target = t_target_source * p_source`.
    pub t_target_source: Isometry3<f64>,
    /// RMS distance of the inlier correspondences at `t_target_source`, data units.
    pub rmse: f64,
    /// Inlier fraction of the (last level's) source points at `t_target_source`.
    pub fitness: f64,
    /// Updates applied, over all levels.
    pub iterations: usize,
    /// Whether the last level passed a convergence test.
    pub converged: bool,
    /// Why the iterations stopped.
    pub stop_reason: StopReason,
    /// How well the last solve's correspondences fix every degree of freedom, in `[0, 1]`:
    /// point-to-plane, the smallest over the largest eigenvalue of the normal equations (rotation
    /// columns scaled by the source radius); point-to-point, the middle over the largest
    /// singular value of the cross-covariance. At most [`DEGENERACY_RATIO`] is `Degenerate`;
    /// below about `1e-3` a direction is barely constrained (a noisy plane slid along itself:
    /// the normals' tilt from noise is all that constrains it), and the transform along it
    /// should not be trusted. NaN when no solve happened.
    pub conditioning: f64,
    /// One entry per evaluation: before each update and once at the returned transform, so
    /// the last entry matches `rmse` and `fitness`.
    pub history: Vec<IterationStats>,
}

/// The ratio of the smallest to the largest eigenvalue of the (scaled) normal equations below
/// which a system is called rank-deficient: along that direction the residuals change by less
/// than a thousandth of what they change along the best-determined one.
pub const DEGENERACY_RATIO: f64 = 1e-6;

/// Aligns `source` onto `target`, starting from `init` (a rigid 4x4 `t_target_source`).
///
/// `target_normals` (one per target point, normalised here) are used by point-to-plane
/// instead of estimating them from `settings.normal_neighbors` neighbours; point-to-point
/// ignores them. Bad input is an error; a run that cannot continue is an `Ok` result with
/// `converged = false` and the reason.
///
/// ```
/// use nalgebra::{Isometry3, Vector3};
/// use rangefuse_core::icp::{icp, IcpMethod, IcpSettings};
/// use rangefuse_core::transform::{transform_points, IDENTITY};
/// let target: Vec<[f64; 3]> = (0..400)
///     .map(|i| {
///         let (x, y) = ((i % 20) as f64 * 0.05, (i / 20) as f64 * 0.05);
///         [x, y, 0.1 * (3.0 * x).sin() * (2.0 * y).cos()]
///     })
///     .collect();
/// let t_true = Isometry3::new(Vector3::new(0.01, -0.02, 0.005), Vector3::new(0.0, 0.0, 0.02));
/// let source = transform_points(&t_true.inverse(), &target);
/// let r = icp(&source, &target, &IDENTITY, None, &IcpSettings::new(IcpMethod::PointToPlane, 0.1))
///     .unwrap();
/// assert!(r.converged);
/// assert!((r.t_target_source.translation.vector - t_true.translation.vector).norm() < 1e-6);
/// ```
pub fn icp(
    source: &[Point3],
    target: &[Point3],
    init: &Matrix4x4,
    target_normals: Option<&[Point3]>,
    settings: &IcpSettings,
) -> Result<IcpResult> {
    let needed = settings.method.min_correspondences();
    validate_points("source", source, needed)?;
    validate_points("target", target, 3)?;
    settings.validate()?;
    let init = isometry_from_matrix("init", init)?;
    if let Some(n) = target_normals {
        if n.len() != target.len() {
            return Err(Error::ShapeMismatch {
                arg: "target_normals",
                expected: format!("({}, 3), one per target point", target.len()),
                got: format!("({}, 3)", n.len()),
            });
        }
        validate_points("target_normals", n, 0)?;
    }
    run_in_pool(settings.num_threads, || {
        run_levels(source, target, init, target_normals, settings)
    })?
}

/// Runs every level in turn, carrying the transform from coarse to fine.
fn run_levels(
    source: &[Point3],
    target: &[Point3],
    init: Isometry3<f64>,
    target_normals: Option<&[Point3]>,
    settings: &IcpSettings,
) -> Result<IcpResult> {
    let levels = settings.levels();
    let finest_distance = levels.last().map_or(settings.max_correspondence_distance, |l| l.1);
    let mut t = init;
    let mut history = Vec::new();
    let mut iterations = 0;
    let mut stop = StopReason::MaxIterations;
    let mut conditioning = f64::NAN;
    for (index, &(voxel, distance)) in levels.iter().enumerate() {
        let kernel = settings.robust_kernel.scaled(distance / finest_distance);
        let level = Level::prepare(source, target, target_normals, voxel, settings)?;
        let run = level.run(index, &mut t, distance, kernel, settings, &mut history);
        iterations += run.iterations;
        stop = run.stop;
        if !run.conditioning.is_nan() {
            conditioning = run.conditioning;
        }
        if matches!(stop, StopReason::TooFewCorrespondences { .. } | StopReason::Degenerate) {
            break;
        }
    }
    let last = history.last().copied().unwrap_or(IterationStats {
        level: 0,
        rmse: f64::NAN,
        fitness: 0.0,
        num_correspondences: 0,
    });
    Ok(IcpResult {
        t_target_source: t,
        rmse: last.rmse,
        fitness: last.fitness,
        iterations,
        converged: stop == StopReason::Converged,
        stop_reason: stop,
        conditioning,
        history,
    })
}

#[cfg(test)]
mod tests;
