//! One level of the pyramid: its (downsampled) clouds, the target's tree and normals, and the
//! iteration loop.

use nalgebra::{Isometry3, Vector3};

use super::gate::GateGrid;
use super::gicp::gicp_pass;
use super::solve::{plane_pass, point_pass, NnMemo, PassInput, PassStats};
use super::{IcpMethod, IcpSettings, IterationStats, RobustKernel, StopReason};
use crate::error::{Error, Result};
use crate::filter::voxel_downsample_detailed;
use crate::nn::KdTree;
use crate::normals::{morton_order, normals_with};
use crate::points::Point3;

/// The clouds of one level, with everything that stays fixed while it iterates.
pub(super) struct Level {
    source: Vec<Point3>,
    tree: KdTree,
    /// Unit target normals (zero where undefined); empty for point-to-point.
    normals: Vec<Point3>,
    /// Unit source normals in the source frame (zero where undefined), GICP's only.
    source_normals: Vec<Point3>,
    centroid: Vector3<f64>,
    radius: f64,
}

/// How a level ended.
pub(super) struct LevelRun {
    pub iterations: usize,
    pub stop: StopReason,
    /// The conditioning of the last solve (NaN when there was none).
    pub conditioning: f64,
}

impl Level {
    /// Downsamples both clouds when `voxel` is given, builds the target's tree once, and
    /// estimates (or averages the given) target normals for point-to-plane.
    pub fn prepare(
        source: &[Point3],
        target: &[Point3],
        target_normals: Option<&[Point3]>,
        voxel: Option<f64>,
        settings: &IcpSettings,
    ) -> Result<Self> {
        let plane = settings.method == IcpMethod::PointToPlane;
        let gicp = settings.method == IcpMethod::Gicp;
        let given = target_normals.filter(|_| plane);
        let (source, target, given) = match voxel {
            None => (source.to_vec(), target.to_vec(), given.map(normalised)),
            Some(v) => {
                let s = voxel_downsample_detailed(source, v, None).map_err(pyramid_arg)?;
                let t = voxel_downsample_detailed(target, v, None).map_err(pyramid_arg)?;
                let given = given.map(|n| voxel_normals(n, &t.voxel_of_input, t.points.len()));
                (s.points, t.points, given)
            }
        };
        // Both clouds in Morton order, so that consecutive queries and their answers are
        // neighbours in memory (about 1.8x faster on a 100k terrain stored in random order).
        // The order is a function of the input alone, so results stay deterministic; it enters
        // them only through ties between equidistant target points and the rounding of sums.
        let source = permuted(&source, &morton_order(&source));
        let target_order = morton_order(&target);
        let tree = KdTree::new_named("target", &permuted(&target, &target_order))?;
        let k = settings.normal_neighbors;
        let normals = match (plane || gicp, given) {
            (false, _) => Vec::new(),
            (true, Some(n)) => permuted(&n, &target_order),
            (true, None) => normals_with(&tree, tree.points(), k, None).normals,
        };
        let source_normals = if gicp {
            // The source's own tree, for its covariances only (GICP needs both clouds').
            let source_tree = KdTree::new_named("source", &source)?;
            normals_with(&source_tree, &source, k, None).normals
        } else {
            Vec::new()
        };
        let (centroid, radius) = centroid_and_radius(&source);
        Ok(Self { source, tree, normals, source_normals, centroid, radius })
    }

    /// Iterates at this level from `t`, appending one entry per evaluation to `history`.
    ///
    /// Each round evaluates the correspondences at `t`, then stops (converged, too few
    /// correspondences, out of iterations) or solves and applies one update, so the last
    /// evaluation is always at the transform left in `t`.
    pub fn run(
        &self,
        index: usize,
        t: &mut Isometry3<f64>,
        distance: f64,
        kernel: RobustKernel,
        settings: &IcpSettings,
        history: &mut Vec<IterationStats>,
    ) -> LevelRun {
        let needed = settings.method.min_correspondences();
        let n = self.source.len().max(1) as f64;
        let mut previous: Option<PassStats> = None;
        let mut last_step: Option<(f64, f64)> = None;
        // The transforms of the last few evaluations, newest last, for the cycle test.
        let mut recent: Vec<Isometry3<f64>> = Vec::with_capacity(CYCLE_MEMORY + 1);
        let mut iterations = 0;
        let mut conditioning = f64::NAN;
        let grid = GateGrid::new(self.tree.points(), distance);
        let mut memo = vec![NnMemo::EMPTY; self.source.len()];
        loop {
            let input = PassInput {
                source: &self.source,
                tree: &self.tree,
                normals: &self.normals,
                t,
                centre: moved_point(t, &self.centroid),
                radius: self.radius,
                sq_gate: distance * distance,
                grid: grid.as_ref(),
                kernel,
            };
            let (stats, step) = match settings.method {
                IcpMethod::PointToPoint => {
                    let sums = point_pass(&input, &mut memo);
                    (sums.stats, (sums.stats.active >= needed).then(|| sums.step(input.centre)))
                }
                IcpMethod::PointToPlane => {
                    let sums = plane_pass(&input, &mut memo);
                    let step = (sums.stats.active >= needed)
                        .then(|| sums.step(input.centre, input.radius));
                    (sums.stats, step)
                }
                IcpMethod::Gicp => {
                    let sums = gicp_pass(&input, &self.source_normals, &mut memo);
                    let step = (sums.stats.active >= needed)
                        .then(|| sums.step(input.centre, input.radius));
                    (sums.stats, step)
                }
            };
            history.push(IterationStats {
                level: index,
                rmse: stats.rmse(),
                fitness: stats.count as f64 / n,
                num_correspondences: stats.count,
            });
            let stop = if stats.active < needed && stats.count >= needed && stats.planar < needed {
                // Pairs within the gate, but their target points have no plane (a line, a
                // point): the geometry fixes no pose, whatever the gate.
                Some(StopReason::Degenerate)
            } else if stats.active < needed {
                Some(StopReason::TooFewCorrespondences { found: stats.active, needed })
            } else if converged(settings, last_step, previous.as_ref(), &stats)
                || revisits(settings, &recent, t, &input.centre)
            {
                Some(StopReason::Converged)
            } else if iterations >= settings.max_iterations {
                Some(StopReason::MaxIterations)
            } else {
                None
            };
            if let Some(stop) = stop {
                return LevelRun { iterations, stop, conditioning };
            }
            let Some(step) = step else {
                return LevelRun { iterations, stop: StopReason::Degenerate, conditioning };
            };
            conditioning = step.conditioning;
            let Some(delta) = step.update else {
                return LevelRun { iterations, stop: StopReason::Degenerate, conditioning };
            };
            let moved = (moved_point(&delta, &input.centre) - input.centre).norm();
            last_step = Some((delta.rotation.angle(), moved));
            if recent.len() == CYCLE_MEMORY {
                recent.remove(0);
            }
            recent.push(*t);
            *t = delta * *t;
            iterations += 1;
            previous = Some(stats);
        }
    }
}

/// Evaluations remembered for the cycle test.
const CYCLE_MEMORY: usize = 4;

/// Whether `t` returns, within the step tolerances, to the transform of an evaluation two to
/// [`CYCLE_MEMORY`] iterations back: the iteration has entered a cycle (seen on simulated
/// terrain at an 8 mm voxel level, where the correspondences repeat every three iterations and
/// the RMSE cycles through three values 1e-5 apart), and no further iteration can improve it.
/// The test one iteration back is the small-step test of [`converged`].
fn revisits(
    settings: &IcpSettings,
    recent: &[Isometry3<f64>],
    t: &Isometry3<f64>,
    centre: &Vector3<f64>,
) -> bool {
    let n = recent.len();
    recent.iter().take(n.saturating_sub(1)).any(|old| {
        let d = t * old.inverse();
        let moved = (moved_point(&d, centre) - centre).norm();
        d.rotation.angle() <= settings.relative_rotation && moved <= settings.relative_translation
    })
}

/// The convergence tests: the last update was small in rotation and in translation, or the
/// RMSE changed by a negligible fraction with the same correspondence count.
fn converged(
    settings: &IcpSettings,
    last_step: Option<(f64, f64)>,
    previous: Option<&PassStats>,
    stats: &PassStats,
) -> bool {
    let small_step = last_step.is_some_and(|(angle, moved)| {
        angle <= settings.relative_rotation && moved <= settings.relative_translation
    });
    let flat_rmse = previous.is_some_and(|p| {
        let (a, b) = (p.rmse(), stats.rmse());
        p.count == stats.count && (a - b).abs() <= settings.relative_rmse * a
    });
    small_step || flat_rmse
}

/// `t` applied to a position (an `Isometry3 * Vector3` would only rotate it).
fn moved_point(t: &Isometry3<f64>, p: &Vector3<f64>) -> Vector3<f64> {
    t.transform_point(&nalgebra::Point3::from(*p)).coords
}

/// The centroid of a non-empty point set and the RMS distance to it (1 when all points
/// coincide, so that the scaling stays finite; such a set is degenerate anyway).
fn centroid_and_radius(points: &[Point3]) -> (Vector3<f64>, f64) {
    let Some(first) = points.first() else { return (Vector3::zeros(), 1.0) };
    let o = Vector3::new(first[0], first[1], first[2]);
    let mut sum = Vector3::zeros();
    for p in points {
        sum += Vector3::new(p[0], p[1], p[2]) - o;
    }
    let c = o + sum / points.len() as f64;
    let mut sq = 0.0;
    for p in points {
        sq += (Vector3::new(p[0], p[1], p[2]) - c).norm_squared();
    }
    let radius = (sq / points.len() as f64).sqrt();
    (c, if radius > 0.0 { radius } else { 1.0 })
}

/// `points` in the order `order` (a permutation of its indices).
fn permuted(points: &[Point3], order: &[u32]) -> Vec<Point3> {
    order.iter().filter_map(|&i| points.get(i as usize).copied()).collect()
}

/// Unit copies of the given normals; zero vectors stay zero (no plane there).
fn normalised(normals: &[Point3]) -> Vec<Point3> {
    normals.iter().map(unit_or_zero).collect()
}

fn unit_or_zero(n: &Point3) -> Point3 {
    let len = (n[0] * n[0] + n[1] * n[1] + n[2] * n[2]).sqrt();
    if len > 0.0 {
        [n[0] / len, n[1] / len, n[2] / len]
    } else {
        [0.0; 3]
    }
}

/// The mean given normal of each voxel, each normal first flipped to agree with the first one
/// of its voxel (a normal's sign carries no information in point-to-plane), then normalised.
fn voxel_normals(normals: &[Point3], voxel_of_input: &[u32], voxels: usize) -> Vec<Point3> {
    let mut sums = vec![[0.0f64; 3]; voxels];
    let mut seen = vec![false; voxels];
    for (n, &v) in normals.iter().zip(voxel_of_input) {
        let n = unit_or_zero(n);
        let Some(s) = sums.get_mut(v as usize) else { continue };
        let first = !seen[v as usize];
        seen[v as usize] = true;
        let sign = if first || s[0] * n[0] + s[1] * n[1] + s[2] * n[2] >= 0.0 { 1.0 } else { -1.0 };
        for (a, b) in s.iter_mut().zip(n) {
            *a += sign * b;
        }
    }
    sums.iter().map(unit_or_zero).collect()
}

/// Errors of the downsampling name `voxel_sizes`, the argument the caller gave.
fn pyramid_arg(e: Error) -> Error {
    match e {
        Error::InvalidParameter { value, expected, .. } => {
            Error::InvalidParameter { arg: "voxel_sizes", value, expected }
        }
        other => other,
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::icp::IcpMethod;

    #[test]
    fn a_return_to_an_older_transform_is_a_cycle_the_previous_one_is_not() {
        let s = IcpSettings::new(IcpMethod::PointToPlane, 0.01);
        let at = |x: f64, yaw: f64| {
            Isometry3::new(Vector3::new(x, 0.0, 0.0), Vector3::new(0.0, 0.0, yaw))
        };
        let recent = [at(0.0, 0.0), at(1e-3, 1e-4), at(2e-3, 2e-4)];
        let c = Vector3::new(0.5, 0.5, 0.0);
        // back to the first of three: a 3-cycle
        assert!(revisits(&s, &recent, &at(1e-9, 0.0), &c));
        // the newest one is the small-step test's business, not this one's
        assert!(!revisits(&s, &recent, &at(2e-3, 2e-4), &c));
        // near but beyond the tolerances
        assert!(!revisits(&s, &recent, &at(1e-5, 0.0), &c));
        assert!(!revisits(&s, &recent, &at(0.0, 1e-5), &c));
        assert!(!revisits(&s, &[], &at(0.0, 0.0), &c));
    }
}
