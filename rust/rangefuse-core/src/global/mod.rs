//! Global registration: two clouds aligned in any relative pose, with no initial guess.
//!
//! The pipeline of Rusu et al. 2009 and Open3D's global registration tutorial, each stage in
//! parallel: both clouds are voxel-downsampled, given normals and FPFH descriptors
//! ([`crate::fpfh`]); descriptors are matched with mutual and ratio filters ([`matching`]);
//! RANSAC with edge-length and distance checks finds the motion the most matches agree on
//! ([`ransac`]); point-to-plane ICP on the downsampled clouds decides between the distinct
//! hypotheses, and point-to-plane ICP at full resolution with a gate of two point spacings
//! refines the winner ([`crate::icp`]). Every
//! stage that cannot vouch for its output is an error ([`Error::RegistrationFailed`] or
//! [`Error::Degenerate`]) with the numbers it measured, never a guess.

pub mod matching;
pub mod ransac;

pub use matching::{match_features, Correspondence, MatchSettings, DEFAULT_RATIO};
pub use ransac::distinct;
pub use ransac::{kabsch, ransac, Hypothesis, RansacResult, RansacSettings};

use nalgebra::{Isometry3, Vector3};
use rayon::prelude::*;

use crate::error::{Error, Result};
use crate::filter::voxel_downsample;
use crate::fpfh::{feature_neighbourhoods, fpfh_from_neighbourhoods, Fpfh};
use crate::icp::{icp, IcpMethod, IcpSettings, StopReason};
use crate::nn::{KdTree, NearestNeighbors, Neighbor};
use crate::normals::normals_with;
use crate::points::{require_positive, validate_points, Point3};
use crate::pool::run_in_pool;
use crate::transform::matrix_from_isometry;

/// The default voxel size over the median nearest-neighbour spacing of the clouds: about
/// 2,000-4,000 downsampled points per object scan, where FPFH with a radius of five voxels
/// still sees the shape's larger features.
pub const VOXEL_SPACING_FACTOR: f64 = 8.0;

/// At most this many downsampled points per cloud when the voxel size is the default: a larger
/// cloud (a wide lidar scene) gets a coarser voxel, in proportion to the square root of the
/// excess (a surface's voxel count scales as the inverse square of the voxel).
pub const MAX_FEATURE_POINTS: usize = 20_000;

/// The fewest downsampled points per cloud that registration accepts.
pub const MIN_FEATURE_POINTS: usize = 30;

/// The fewest filtered feature matches RANSAC is run on.
pub const MIN_MATCHES: usize = 10;

/// The fewest matches the best hypothesis must explain.
pub const MIN_INLIERS: usize = 8;

/// How registration runs; [`RegisterSettings::default`] gives the documented defaults.
#[derive(Debug, Clone, PartialEq)]
pub struct RegisterSettings {
    /// Voxel edge of the feature stage, data units; `None` (the default): [`default_voxel_size`].
    pub voxel_size: Option<f64>,
    /// Neighbours of each downsampled point's normal (default 20).
    pub normal_neighbors: usize,
    /// FPFH radius in voxels (default 5, Open3D's tutorial value).
    pub feature_radius_factor: f64,
    /// At most this many neighbours per FPFH (default 100, as Open3D's tutorial).
    pub max_feature_neighbors: Option<usize>,
    /// The matching filters.
    pub matching: MatchSettings,
    /// RANSAC inlier distance in voxels (default 1.5, Open3D's tutorial value).
    pub ransac_distance_factor: f64,
    /// Most RANSAC hypotheses (default 100,000).
    pub max_hypotheses: usize,
    /// RANSAC confidence (default 0.999).
    pub confidence: f64,
    /// Each distinct RANSAC hypothesis is refined by ICP on the downsampled clouds; the one
    /// with the highest fitness wins, and a distinct refined motion whose fitness exceeds this
    /// fraction of the winner's is an ambiguous match and an error (default 0.9).
    pub max_ambiguity: f64,
    /// The least ICP conditioning accepted (default 1e-2; see
    /// [`crate::icp::IcpResult::conditioning`]): below it some motion is barely constrained by
    /// the surfaces (a sphere's rotations, a plane's or a cylinder's slides), and the result
    /// along it cannot be vouched for.
    pub min_conditioning: f64,
    /// The coarse ICP's correspondence distance (on the downsampled clouds), in voxels
    /// (default 2).
    pub icp_distance_factor: f64,
    /// The fine ICP's correspondence distance (full resolution, from the coarse winner), in
    /// median point spacings (default 2). Once the clouds are aligned to within about a
    /// spacing, every pair of the overlap is closer than this, and a point beyond the
    /// overlap's border, whose nearest target point lies sideways, is dropped instead of
    /// pulling the border (a gate of voxels left 0.4-3 degrees on the bunny scans 90 degrees
    /// apart).
    pub fine_distance_factor: f64,
    /// Most ICP iterations (default 50).
    pub icp_max_iterations: usize,
    /// The least ICP fitness (share of full-resolution source points within the ICP distance
    /// of the target at the result) accepted (default 0.1).
    pub min_fitness: f64,
    /// Where each cloud's sensor was, to orient its normals towards; `None` (the default):
    /// each normal points to the concave side of its FPFH neighbourhood (towards the
    /// neighbourhood's centroid), which needs no frame.
    pub source_viewpoint: Option<Point3>,
    /// See `source_viewpoint`.
    pub target_viewpoint: Option<Point3>,
    /// The RANSAC seed (default 0).
    pub seed: u64,
    /// Threads of the call's pool; `None` runs in the caller's pool.
    pub num_threads: Option<usize>,
}

impl Default for RegisterSettings {
    fn default() -> Self {
        Self {
            voxel_size: None,
            normal_neighbors: 20,
            feature_radius_factor: 5.0,
            max_feature_neighbors: Some(100),
            matching: MatchSettings::default(),
            ransac_distance_factor: 1.5,
            max_hypotheses: 100_000,
            confidence: 0.999,
            max_ambiguity: 0.9,
            min_conditioning: 1e-2,
            icp_distance_factor: 2.0,
            fine_distance_factor: 2.0,
            icp_max_iterations: 50,
            min_fitness: 0.1,
            source_viewpoint: None,
            target_viewpoint: None,
            seed: 0,
            num_threads: None,
        }
    }
}

/// The global method that produced the initial alignment.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum GlobalMethod {
    /// RANSAC over FPFH matches.
    Ransac,
}

/// The outcome of [`register`].
#[derive(Debug, Clone, PartialEq)]
pub struct RegisterResult {
    /// Maps source points into the target frame.
    pub t_target_source: Isometry3<f64>,
    /// Share of the source points within the fine ICP distance of the target at the result.
    pub fitness: f64,
    /// RMS distance of those points, data units.
    pub rmse: f64,
    /// The global stage's motion, before ICP.
    pub t_global: Isometry3<f64>,
    /// Which global method ran.
    pub global_method: GlobalMethod,
    /// RANSAC hypotheses drawn.
    pub hypotheses: usize,
    /// Hypotheses that passed the checks and were scored.
    pub scored_hypotheses: usize,
    /// Feature matches after the filters.
    pub matches: usize,
    /// Matches the global motion explains.
    pub inliers: usize,
    /// Distinct hypotheses refined by the coarse ICP (the winner included).
    pub candidates: usize,
    /// The downsampled ICP fitness of the winner.
    pub coarse_fitness: f64,
    /// The downsampled ICP fitness of the best refined motion distinct from the winner (0
    /// when there was none).
    pub runner_up_fitness: f64,
    /// The voxel size used, data units.
    pub voxel_size: f64,
    /// The median nearest-neighbour spacing of the clouds, data units.
    pub spacing: f64,
    /// Downsampled points of (source, target).
    pub feature_points: (usize, usize),
    /// ICP updates.
    pub icp_iterations: usize,
    /// Whether ICP passed a convergence test.
    pub icp_converged: bool,
    /// ICP's conditioning (see [`crate::icp::IcpResult::conditioning`]).
    pub conditioning: f64,
}

/// The default voxel size of [`register`]: [`VOXEL_SPACING_FACTOR`] times [`median_spacing`].
///
/// ```
/// use rangefuse_core::global::default_voxel_size;
/// let grid: Vec<[f64; 3]> = (0..400).map(|i| [(i % 20) as f64 * 0.01, (i / 20) as f64 * 0.01, 0.0]).collect();
/// assert!((default_voxel_size(&grid, &grid).unwrap() - 0.08).abs() < 1e-9);
/// ```
pub fn default_voxel_size(source: &[Point3], target: &[Point3]) -> Result<f64> {
    Ok(VOXEL_SPACING_FACTOR * median_spacing(source, target)?)
}

/// The median nearest-neighbour distance of both clouds' points (up to 4,096 points of each,
/// evenly strided; coincident points skipped), data units.
///
/// ```
/// use rangefuse_core::global::median_spacing;
/// let line: Vec<[f64; 3]> = (0..100).map(|i| [i as f64 * 0.5, 0.0, 0.0]).collect();
/// assert_eq!(median_spacing(&line, &line).unwrap(), 0.5);
/// ```
pub fn median_spacing(source: &[Point3], target: &[Point3]) -> Result<f64> {
    validate_points("source", source, 2)?;
    validate_points("target", target, 2)?;
    let mut spacings = Vec::new();
    for (arg, cloud) in [("source", source), ("target", target)] {
        let tree = KdTree::new_named(arg, cloud)?;
        let step = (cloud.len() / 4096).max(1);
        let mut out = Vec::new();
        for p in cloud.iter().step_by(step) {
            tree.nearest_k(p, 2, &mut out);
            if let Some(n) = out.get(1) {
                if n.sq_dist > 0.0 {
                    spacings.push(n.sq_dist.sqrt());
                }
            }
        }
    }
    if spacings.is_empty() {
        return Err(Error::Degenerate {
            arg: "source",
            reason: "every point coincides with its nearest neighbour: no spacing to choose \
                     voxel_size from"
                .into(),
        });
    }
    spacings.sort_by(f64::total_cmp);
    Ok(spacings[spacings.len() / 2])
}

/// Registers `source` onto `target` from any relative pose (see the module docs).
///
/// ```
/// use nalgebra::{Isometry3, Vector3};
/// use rangefuse_core::global::{register, RegisterSettings};
/// use rangefuse_core::transform::transform_points;
/// // A bumpy, asymmetric surface patch and a copy moved far away and turned over.
/// let target: Vec<[f64; 3]> = (0..6400)
///     .map(|i| {
///         let (x, y) = ((i % 80) as f64 * 0.0125, (i / 80) as f64 * 0.0125);
///         [x, y, 0.15 * (4.0 * x + 1.0).sin() * (3.0 * y).cos() + 0.1 * (9.0 * x * y).sin()]
///     })
///     .collect();
/// let t = Isometry3::new(Vector3::new(2.0, -1.0, 0.5), Vector3::new(2.5, 0.3, -1.0));
/// let source = transform_points(&t.inverse(), &target);
/// let r = register(&source, &target, &RegisterSettings::default()).unwrap();
/// assert!((r.t_target_source.translation.vector - t.translation.vector).norm() < 1e-3);
/// ```
pub fn register(
    source: &[Point3],
    target: &[Point3],
    settings: &RegisterSettings,
) -> Result<RegisterResult> {
    validate_points("source", source, MIN_FEATURE_POINTS)?;
    validate_points("target", target, MIN_FEATURE_POINTS)?;
    validate(settings)?;
    run_in_pool(settings.num_threads, || register_in_pool(source, target, settings))?
}

fn validate(s: &RegisterSettings) -> Result<()> {
    if let Some(v) = s.voxel_size {
        require_positive("voxel_size", v)?;
    }
    require_positive("feature_radius_factor", s.feature_radius_factor)?;
    require_positive("ransac_distance_factor", s.ransac_distance_factor)?;
    require_positive("icp_distance_factor", s.icp_distance_factor)?;
    require_positive("fine_distance_factor", s.fine_distance_factor)?;
    let unit = |arg: &'static str, v: f64| {
        if (0.0..=1.0).contains(&v) {
            Ok(())
        } else {
            Err(Error::InvalidParameter { arg, value: v, expected: "in [0, 1]" })
        }
    };
    unit("min_fitness", s.min_fitness)?;
    unit("max_ambiguity", s.max_ambiguity)?;
    unit("min_conditioning", s.min_conditioning)?;
    if s.normal_neighbors < crate::normals::MIN_NORMAL_NEIGHBORS {
        return Err(Error::InvalidParameter {
            arg: "normal_neighbors",
            value: s.normal_neighbors as f64,
            expected: ">= 3",
        });
    }
    for (arg, v) in
        [("source_viewpoint", s.source_viewpoint), ("target_viewpoint", s.target_viewpoint)]
    {
        if v.is_some_and(|v| !v.iter().all(|c| c.is_finite())) {
            return Err(Error::NonFinite { arg, index: 0 });
        }
    }
    Ok(())
}

/// One cloud's feature stage: downsampled points, their unit normals and descriptors.
struct Features {
    points: Vec<Point3>,
    normals: Vec<Point3>,
    descriptors: Vec<Fpfh>,
}

fn register_in_pool(
    source: &[Point3],
    target: &[Point3],
    s: &RegisterSettings,
) -> Result<RegisterResult> {
    let spacing = median_spacing(source, target)?;
    let (voxel, src_down, tgt_down) = match s.voxel_size {
        Some(v) => {
            let (a, b) =
                rayon::join(|| voxel_downsample(source, v), || voxel_downsample(target, v));
            (v, a?, b?)
        }
        None => capped_voxel(source, target, VOXEL_SPACING_FACTOR * spacing)?,
    };
    let (src, tgt) = rayon::join(
        || features("source", src_down, voxel, s.source_viewpoint, s),
        || features("target", tgt_down, voxel, s.target_viewpoint, s),
    );
    let (src, tgt) = (src?, tgt?);
    let matches = match_features(&src.descriptors, &tgt.descriptors, &s.matching)?;
    if matches.len() < MIN_MATCHES {
        return Err(Error::RegistrationFailed {
            reason: format!(
                "{} feature matches survived the mutual and ratio filters ({MIN_MATCHES} \
                 needed) at voxel_size {voxel:.5}: the clouds are too featureless, or do not \
                 overlap",
                matches.len()
            ),
        });
    }
    let rs = RansacSettings {
        max_correspondence_distance: s.ransac_distance_factor * voxel,
        max_iterations: s.max_hypotheses,
        confidence: s.confidence,
        seed: s.seed,
        ..RansacSettings::new(1.0)
    };
    let r = ransac(&src.points, &tgt.points, &matches, &rs)?;
    check_global(&r, matches.len())?;
    let coarse = decide(&src.points, &tgt, &r, voxel, s)?;
    let mut icp_settings =
        IcpSettings::new(IcpMethod::PointToPlane, s.fine_distance_factor * spacing);
    icp_settings.max_iterations = s.icp_max_iterations;
    icp_settings.normal_neighbors = s.normal_neighbors;
    let fine = icp(source, target, &matrix_from_isometry(&coarse.winner), None, &icp_settings)?;
    if matches!(fine.stop_reason, StopReason::TooFewCorrespondences { .. } | StopReason::Degenerate)
    {
        return Err(Error::RegistrationFailed {
            reason: format!(
                "ICP from the global alignment stopped: {:?} (conditioning {:.2e}): the \
                 geometry does not fix every degree of freedom",
                fine.stop_reason, fine.conditioning
            ),
        });
    }
    if !(fine.conditioning >= s.min_conditioning) {
        return Err(Error::RegistrationFailed {
            reason: format!(
                "ICP's conditioning is {:.2e} (min_conditioning {:.0e}): some motion is barely \
                 constrained by the surfaces (a sphere's rotation, a plane's slide), so the \
                 result cannot be vouched for",
                fine.conditioning, s.min_conditioning
            ),
        });
    }
    if !(fine.fitness >= s.min_fitness) {
        return Err(Error::RegistrationFailed {
            reason: format!(
                "only {:.1} % of the source points lie within {:.5} of the target after ICP \
                 (min_fitness {:.1} %): the global alignment is wrong or the overlap too small",
                100.0 * fine.fitness,
                icp_settings.max_correspondence_distance,
                100.0 * s.min_fitness
            ),
        });
    }
    Ok(RegisterResult {
        t_target_source: fine.t_target_source,
        fitness: fine.fitness,
        rmse: fine.rmse,
        t_global: coarse.winner,
        global_method: GlobalMethod::Ransac,
        hypotheses: r.hypotheses,
        scored_hypotheses: r.scored,
        matches: matches.len(),
        inliers: r.best.inliers,
        candidates: coarse.candidates,
        coarse_fitness: coarse.fitness,
        runner_up_fitness: coarse.runner_up_fitness,
        voxel_size: voxel,
        spacing,
        feature_points: (src.points.len(), tgt.points.len()),
        icp_iterations: fine.iterations,
        icp_converged: fine.converged,
        conditioning: fine.conditioning,
    })
}

/// The global stage's error: too few inliers for any motion.
fn check_global(r: &RansacResult, matches: usize) -> Result<()> {
    if r.best.inliers < MIN_INLIERS {
        return Err(Error::RegistrationFailed {
            reason: format!(
                "the best of {} RANSAC hypotheses explains {} of {matches} feature matches \
                 ({MIN_INLIERS} needed): the clouds are too featureless, or do not overlap",
                r.hypotheses, r.best.inliers
            ),
        });
    }
    Ok(())
}

/// The coarse stage's choice among the distinct RANSAC hypotheses.
struct Coarse {
    winner: Isometry3<f64>,
    fitness: f64,
    runner_up_fitness: f64,
    candidates: usize,
}

/// Refines each distinct hypothesis with point-to-plane ICP on the downsampled clouds (gate
/// `icp_distance_factor` voxels) and keeps the motion the most source points agree with.
///
/// RANSAC scores a motion by the feature matches it explains, a few hundred votes from noisy
/// descriptors; ICP scores it by the whole surface. Hypotheses that converge to the same motion
/// are one; two distinct converged motions with near-equal fitness (above `max_ambiguity` of
/// the winner's) are an ambiguity the surfaces do not resolve (a symmetric object), an error.
fn decide(
    source: &[Point3],
    target: &Features,
    r: &RansacResult,
    voxel: f64,
    s: &RegisterSettings,
) -> Result<Coarse> {
    let mut settings = IcpSettings::new(IcpMethod::PointToPlane, s.icp_distance_factor * voxel);
    settings.max_iterations = s.icp_max_iterations;
    settings.normal_neighbors = s.normal_neighbors.min(target.points.len());
    let hypotheses: Vec<Isometry3<f64>> =
        std::iter::once(&r.best).chain(&r.others).map(|h| h.t_target_source).collect();
    let refined: Vec<(Isometry3<f64>, f64)> = hypotheses
        .par_iter()
        .map(|h| {
            // The feature stage's target normals (same neighbours; the sign does not enter
            // the point-to-plane residual).
            let normals = Some(target.normals.as_slice());
            let out = icp(source, &target.points, &matrix_from_isometry(h), normals, &settings)?;
            let usable = !matches!(
                out.stop_reason,
                StopReason::TooFewCorrespondences { .. } | StopReason::Degenerate
            );
            Ok((out.t_target_source, if usable { out.fitness } else { 0.0 }))
        })
        .collect::<Result<_>>()?;
    // The winner: highest fitness, ties to the better RANSAC rank.
    let (best, &(winner, fitness)) = refined
        .iter()
        .enumerate()
        .max_by(|a, b| a.1 .1.total_cmp(&b.1 .1).then(b.0.cmp(&a.0)))
        .ok_or_else(|| Error::RegistrationFailed { reason: "no RANSAC hypothesis".into() })?;
    let rs = RansacSettings::new(s.ransac_distance_factor * voxel);
    let sample: Vec<Vector3<f64>> =
        source.iter().step_by((source.len() / 256).max(1)).map(|p| Vector3::from(*p)).collect();
    let runner_up_fitness = refined
        .iter()
        .enumerate()
        .filter(|&(i, (t, _))| i != best && ransac::distinct(&winner, t, &sample, &rs))
        .map(|(_, &(_, f))| f)
        .fold(0.0f64, f64::max);
    if fitness > 0.0 && runner_up_fitness > s.max_ambiguity * fitness {
        return Err(Error::RegistrationFailed {
            reason: format!(
                "ambiguous: two distinct motions fit {:.1} % and {:.1} % of the downsampled \
                 source (max_ambiguity {}): the surface is symmetric or repetitive at this \
                 voxel_size",
                100.0 * fitness,
                100.0 * runner_up_fitness,
                s.max_ambiguity
            ),
        });
    }
    Ok(Coarse { winner, fitness, runner_up_fitness, candidates: refined.len() })
}

/// `voxel`, made coarser when either cloud would keep more than [`MAX_FEATURE_POINTS`], with
/// both clouds downsampled to it.
fn capped_voxel(
    source: &[Point3],
    target: &[Point3],
    voxel: f64,
) -> Result<(f64, Vec<Point3>, Vec<Point3>)> {
    let mut v = voxel;
    let down = |v: f64| -> Result<(Vec<Point3>, Vec<Point3>)> {
        let (a, b) = rayon::join(|| voxel_downsample(source, v), || voxel_downsample(target, v));
        Ok((a?, b?))
    };
    for _ in 0..4 {
        let (a, b) = down(v)?;
        let most = a.len().max(b.len());
        if most <= MAX_FEATURE_POINTS {
            return Ok((v, a, b));
        }
        v *= (most as f64 / MAX_FEATURE_POINTS as f64).sqrt() * 1.05;
    }
    let (a, b) = down(v)?;
    Ok((v, a, b))
}

/// Normals (oriented) and FPFH of one downsampled cloud.
fn features(
    arg: &'static str,
    points: Vec<Point3>,
    voxel: f64,
    viewpoint: Option<Point3>,
    s: &RegisterSettings,
) -> Result<Features> {
    if points.len() < MIN_FEATURE_POINTS {
        return Err(Error::Degenerate {
            arg,
            reason: format!(
                "{} points remain at voxel_size {voxel:.5} ({MIN_FEATURE_POINTS} needed): the \
                 cloud is too small for registration at this voxel size",
                points.len()
            ),
        });
    }
    let tree = KdTree::new_named(arg, &points)?;
    let k = s.normal_neighbors.min(points.len());
    let mut normals = normals_with(&tree, &points, k, viewpoint).normals;
    let radius = s.feature_radius_factor * voxel;
    // One neighbourhood query per point serves both the orientation and the descriptors.
    let neighbourhoods = feature_neighbourhoods(&tree, radius, s.max_feature_neighbors);
    if viewpoint.is_none() {
        orient_to_neighbourhood(tree.points(), &mut normals, &neighbourhoods);
    }
    let descriptors = fpfh_from_neighbourhoods(tree.points(), &normals, &neighbourhoods);
    let distinct = descriptors.iter().filter(|f| f.iter().any(|&v| v != 0.0)).count();
    if distinct < MIN_FEATURE_POINTS {
        return Err(Error::Degenerate {
            arg,
            reason: format!(
                "{distinct} of {} downsampled points have a surface normal and neighbours \
                 within the feature radius {radius:.5} ({MIN_FEATURE_POINTS} needed)",
                points.len()
            ),
        });
    }
    Ok(Features { points, normals, descriptors })
}

/// Flips each normal to point towards the centroid of its feature neighbourhood: on a curved
/// surface that is the concave side (the centre of curvature), the same side in any frame, so
/// two scans of one surface agree without knowing where either sensor was.
fn orient_to_neighbourhood(
    points: &[Point3],
    normals: &mut [Point3],
    neighbourhoods: &[Vec<Neighbor>],
) {
    normals.par_iter_mut().zip(neighbourhoods).enumerate().for_each(|(i, (n, out))| {
        if out.is_empty() {
            return;
        }
        let p = Vector3::from(points[i]);
        let c = out.iter().map(|nb| Vector3::from(points[nb.index])).sum::<Vector3<f64>>()
            / out.len() as f64;
        if Vector3::from(*n).dot(&(c - p)) < 0.0 {
            *n = [-n[0], -n[1], -n[2]];
        }
    });
}
