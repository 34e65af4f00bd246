//! One ICP pass: correspondences and the normal equations accumulated together, then the step.
//!
//! Both metrics parametrise the update as a rotation about the current source centroid `c`
//! in the target frame followed by a translation, `p -> R (p - c) + c + t`, which keeps the
//! rotation and translation columns apart however far the data sit from the origin.

use nalgebra::{
    Isometry3, Matrix3, Matrix6, Rotation3, SymmetricEigen, Translation3, UnitQuaternion, Vector3,
    Vector6, SVD,
};

use super::gate::GateGrid;
use super::{RobustKernel, DEGENERACY_RATIO};
use crate::nn::{KdTree, NearestNeighbors};
use crate::points::Point3;
use crate::pool::chunked_reduce;
use rayon::prelude::*;

/// What a pass needs: the level's clouds, the current transform, the gate and the kernel.
pub(super) struct PassInput<'a> {
    pub source: &'a [Point3],
    pub tree: &'a KdTree,
    pub normals: &'a [Point3],
    pub t: &'a Isometry3<f64>,
    /// The current source centroid in the target frame.
    pub centre: Vector3<f64>,
    /// The RMS distance of the source points to their centroid, data units, > 0.
    pub radius: f64,
    pub sq_gate: f64,
    /// Rejects queries with no target point within the gate before the tree search.
    pub grid: Option<&'a GateGrid>,
    pub kernel: RobustKernel,
}

/// The statistics every pass reports.
#[derive(Debug, Clone, Copy, Default)]
pub(super) struct PassStats {
    /// Sum of squared Euclidean distances of the correspondences within the gate.
    pub sq_dist: f64,
    /// Correspondences within the gate.
    pub count: usize,
    /// Correspondences within the gate with a non-zero weight.
    pub active: usize,
    /// Correspondences within the gate whose target point has a plane (point-to-plane; for
    /// point-to-point, every one): those a robust kernel may weigh.
    pub planar: usize,
}

impl PassStats {
    fn add(&mut self, o: &PassStats) {
        self.sq_dist += o.sq_dist;
        self.count += o.count;
        self.active += o.active;
        self.planar += o.planar;
    }

    /// The RMS distance of the correspondences, NaN when there is none.
    pub fn rmse(&self) -> f64 {
        if self.count == 0 {
            f64::NAN
        } else {
            (self.sq_dist / self.count as f64).sqrt()
        }
    }
}

/// The current transform as a matrix and a vector, so that the inner loop does no
/// quaternion arithmetic.
pub(super) fn transform_parts(t: &Isometry3<f64>) -> (Matrix3<f64>, Vector3<f64>) {
    (*t.rotation.to_rotation_matrix().matrix(), t.translation.vector)
}

/// What the last tree search found for one source point, reused while it provably still
/// holds, and this pass's correspondence.
///
/// A search at position `a` finds the nearest target point `q1` and the distance `d2` to the
/// second nearest. When the point has moved to `p`, every other target point lies at least
/// `d2 - |p - a|` from it (triangle inequality), so `q1` is still the nearest whenever
/// `|p - q1| < d2 - |p - a|`: the search is skipped and the answer is exactly the one the
/// search would give. Late ICP iterations move the points by micrometres, and most searches
/// are skipped.
#[derive(Debug, Clone, Copy)]
pub(super) struct NnMemo {
    at: [f64; 3],
    nearest: u32,
    second: f64,
    /// This pass's correspondence (`NONE`: no target point within the gate).
    pair: u32,
    sq: f64,
}

impl NnMemo {
    const NONE: u32 = u32::MAX;
    /// Nothing searched yet.
    pub const EMPTY: NnMemo =
        NnMemo { at: [0.0; 3], nearest: Self::NONE, second: 0.0, pair: Self::NONE, sq: 0.0 };
}

/// Points per parallel task of [`find_pairs`].
const PAIR_CHUNK: usize = 4096;

/// The squared distance in the order of the tree's own metric, so that a reused pair reports
/// the same value as a search.
#[inline]
fn sq(a: &[f64; 3], b: &[f64; 3]) -> f64 {
    let (x, y, z) = (a[0] - b[0], a[1] - b[1], a[2] - b[2]);
    x * x + y * y + z * z
}

/// The correspondence of every source point at the current transform, into `memo` (one entry
/// per source point, kept between the passes of a level).
pub(super) fn find_pairs(input: &PassInput<'_>, memo: &mut [NnMemo]) {
    let (r, tr) = transform_parts(input.t);
    let targets = input.tree.points();
    memo.par_chunks_mut(PAIR_CHUNK).zip(input.source.par_chunks(PAIR_CHUNK)).for_each(
        |(memo, source)| {
            let mut two = Vec::with_capacity(2);
            for (m, s) in memo.iter_mut().zip(source) {
                let v = r * Vector3::new(s[0], s[1], s[2]) + tr;
                let p = [v.x, v.y, v.z];
                if let Some(q) = targets.get(m.nearest as usize) {
                    let d1 = sq(&p, q);
                    if d1.sqrt() < m.second - sq(&p, &m.at).sqrt() {
                        (m.pair, m.sq) =
                            if d1 <= input.sq_gate { (m.nearest, d1) } else { (NnMemo::NONE, 0.0) };
                        continue;
                    }
                }
                m.pair = NnMemo::NONE;
                m.nearest = NnMemo::NONE;
                if input.grid.is_some_and(|g| !g.may_have_match(&p)) {
                    continue;
                }
                input.tree.nearest_k(&p, 2, &mut two);
                let Some(first) = two.first() else { continue };
                m.at = p;
                m.nearest = first.index as u32;
                m.second = two.get(1).map_or(f64::INFINITY, |n| n.sq_dist.sqrt());
                if first.sq_dist <= input.sq_gate {
                    (m.pair, m.sq) = (m.nearest, first.sq_dist);
                }
            }
        },
    );
}

/// This pass's correspondence of source point `i`: the target index, its coordinates and the
/// squared distance; `None` outside the gate.
#[inline]
pub(super) fn correspondence(
    input: &PassInput<'_>,
    memo: &[NnMemo],
    i: usize,
) -> Option<(usize, Vector3<f64>, f64)> {
    let m = memo.get(i)?;
    let q = input.tree.points().get(m.pair as usize)?;
    Some((m.pair as usize, Vector3::new(q[0], q[1], q[2]), m.sq))
}

/// The update `p -> R (p - c) + c + t` as an isometry.
fn about_centre(rotation: UnitQuaternion<f64>, c: Vector3<f64>, t: Vector3<f64>) -> Isometry3<f64> {
    Isometry3::from_parts(Translation3::from(c + t), rotation) * Translation3::from(-c)
}

/// The outcome of one solve: the update, `None` when the system is rank-deficient, and the
/// system's conditioning (see [`super::IcpResult::conditioning`]).
#[derive(Debug, Clone, Copy)]
pub(super) struct Step {
    pub update: Option<Isometry3<f64>>,
    pub conditioning: f64,
}

impl Step {
    const DEGENERATE: Step = Step { update: None, conditioning: 0.0 };
}

/// Point-to-point sums, with both points relative to the centre.
#[derive(Debug, Clone, Copy, Default)]
pub(super) struct PointSums {
    pub stats: PassStats,
    w: f64,
    sa: Vector3<f64>,
    sb: Vector3<f64>,
    sab: Matrix3<f64>,
}

impl PointSums {
    fn combine(mut self, o: PointSums) -> PointSums {
        self.stats.add(&o.stats);
        self.w += o.w;
        self.sa += o.sa;
        self.sb += o.sb;
        self.sab += o.sab;
        self
    }

    /// The weighted Kabsch step; no update when the correspondences do not determine a
    /// rotation (collinear or coincident points). The conditioning is the ratio of the middle
    /// to the largest singular value of the centred cross-covariance.
    ///
    /// Arun, Huang and Blostein 1987 with the reflection fix of Umeyama 1991 (Eq. 39-40): for
    /// the centred cross-covariance `H = U S V^T`, `R = V diag(1, 1, sign det(V U^T)) U^T`.
    pub fn step(&self, centre: Vector3<f64>) -> Step {
        if self.w.is_nan() || self.w <= 0.0 {
            return Step::DEGENERATE;
        }
        let ma = self.sa / self.w;
        let mb = self.sb / self.w;
        let h = self.sab / self.w - ma * mb.transpose();
        let svd = SVD::new(h, true, true);
        let (Some(u), Some(v_t)) = (svd.u, svd.v_t) else { return Step::DEGENERATE };
        let mut s: [f64; 3] = svd.singular_values.into();
        s.sort_by(|a, b| b.total_cmp(a));
        let conditioning = if s[0] > 0.0 { s[1] / s[0] } else { 0.0 };
        // NaN fails the comparison and is rejected too.
        if conditioning.is_nan() || conditioning <= DEGENERACY_RATIO {
            return Step { update: None, conditioning };
        }
        let v = v_t.transpose();
        let d = (v * u.transpose()).determinant().signum();
        let r = v * Matrix3::from_diagonal(&Vector3::new(1.0, 1.0, d)) * u.transpose();
        let rotation = UnitQuaternion::from_rotation_matrix(&Rotation3::from_matrix_unchecked(r));
        Step { update: Some(about_centre(rotation, centre, mb - rotation * ma)), conditioning }
    }
}

/// One point-to-point pass: correspondences at the current transform and the Kabsch sums.
pub(super) fn point_pass(input: &PassInput<'_>, memo: &mut [NnMemo]) -> PointSums {
    find_pairs(input, memo);
    let memo = &*memo;
    let (r, tr) = transform_parts(input.t);
    let c = input.centre;
    chunked_reduce(
        input.source.len(),
        PointSums::default,
        |mut acc, i| {
            let Some(s) = input.source.get(i) else { return acc };
            let p = r * Vector3::new(s[0], s[1], s[2]) + tr;
            let Some((_, q, sq)) = correspondence(input, memo, i) else { return acc };
            let w = input.kernel.weight(sq.sqrt());
            acc.stats.sq_dist += sq;
            acc.stats.count += 1;
            acc.stats.planar += 1;
            if w > 0.0 {
                let (a, b) = (p - c, q - c);
                acc.stats.active += 1;
                acc.w += w;
                acc.sa += w * a;
                acc.sb += w * b;
                acc.sab += (w * a) * b.transpose();
            }
            acc
        },
        PointSums::combine,
    )
}

/// Point-to-plane sums: the upper triangle of `J^T W J` and `J^T W r`, with the rotation
/// columns divided by the source radius so that all six columns are in data units.
#[derive(Debug, Clone, Copy, Default)]
pub(super) struct PlaneSums {
    pub stats: PassStats,
    pub h: [f64; 21],
    pub b: [f64; 6],
}

impl PlaneSums {
    pub(super) fn combine(mut self, o: PlaneSums) -> PlaneSums {
        self.stats.add(&o.stats);
        for (a, b) in self.h.iter_mut().zip(o.h.iter()) {
            *a += b;
        }
        for (a, b) in self.b.iter_mut().zip(o.b.iter()) {
            *a += b;
        }
        self
    }

    /// The Gauss-Newton step; no update when the system is rank-deficient. The conditioning is
    /// the ratio of the smallest to the largest eigenvalue of the scaled normal equations.
    ///
    /// Linearising `R ~ I + [w]x` (Low 2004, "Linear least-squares optimization for
    /// point-to-plane ICP surface registration", Sec. 2), the residual of a correspondence is
    /// `r + w . ((p - c) x n) + t . n`, so `H x = -b` with `x = (w radius, t)`. The system is
    /// called rank-deficient when its eigenvalues spread by more than `1 / DEGENERACY_RATIO`.
    pub fn step(&self, centre: Vector3<f64>, radius: f64) -> Step {
        let mut h = Matrix6::zeros();
        let mut k = 0;
        for i in 0..6 {
            for j in i..6 {
                h[(i, j)] = self.h[k];
                h[(j, i)] = self.h[k];
                k += 1;
            }
        }
        let eig = SymmetricEigen::new(h);
        let (max, min) = (eig.eigenvalues.max(), eig.eigenvalues.min());
        let conditioning = if max > 0.0 { min.max(0.0) / max } else { 0.0 };
        // NaN sums fail the comparison and are rejected too.
        if conditioning.is_nan() || conditioning <= DEGENERACY_RATIO {
            return Step { update: None, conditioning };
        }
        let Some(chol) = h.cholesky() else { return Step { update: None, conditioning } };
        let x = chol.solve(&-Vector6::from(self.b));
        if !x.iter().all(|v| v.is_finite()) {
            return Step { update: None, conditioning };
        }
        let w = Vector3::new(x[0], x[1], x[2]) / radius;
        let t = Vector3::new(x[3], x[4], x[5]);
        Step {
            update: Some(about_centre(UnitQuaternion::from_scaled_axis(w), centre, t)),
            conditioning,
        }
    }
}

/// One point-to-plane pass: correspondences at the current transform and the Gauss-Newton
/// sums.
pub(super) fn plane_pass(input: &PassInput<'_>, memo: &mut [NnMemo]) -> PlaneSums {
    find_pairs(input, memo);
    let memo = &*memo;
    let (r, tr) = transform_parts(input.t);
    let c = input.centre;
    let inv_radius = 1.0 / input.radius;
    chunked_reduce(
        input.source.len(),
        PlaneSums::default,
        |mut acc, i| {
            let Some(s) = input.source.get(i) else { return acc };
            let p = r * Vector3::new(s[0], s[1], s[2]) + tr;
            let Some((j, q, sq)) = correspondence(input, memo, i) else { return acc };
            acc.stats.sq_dist += sq;
            acc.stats.count += 1;
            let Some(n) = input.normals.get(j) else { return acc };
            let n = Vector3::new(n[0], n[1], n[2]);
            if n == Vector3::zeros() {
                // No plane at this target point: the correspondence constrains nothing.
                return acc;
            }
            acc.stats.planar += 1;
            let res = n.dot(&(p - q));
            let w = input.kernel.weight(res);
            if w > 0.0 {
                acc.stats.active += 1;
                let rot = (p - c).cross(&n) * inv_radius;
                let jac = [rot.x, rot.y, rot.z, n.x, n.y, n.z];
                let mut k = 0;
                for a in 0..6 {
                    let wa = w * jac[a];
                    for &jb in &jac[a..] {
                        acc.h[k] += wa * jb;
                        k += 1;
                    }
                    acc.b[a] += wa * res;
                }
            }
            acc
        },
        PlaneSums::combine,
    )
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The pairs of `find_pairs`, reused or searched, equal a brute-force search at every
    /// transform of a sequence with small and large moves.
    #[test]
    fn reused_pairs_equal_a_fresh_search() {
        let cloud = |n: usize, phase: f64| -> Vec<Point3> {
            (0..n)
                .map(|i| {
                    let f = i as f64 + phase;
                    [(f * 0.618).fract(), (f * 0.414).fract(), 0.05 * (f * 0.7).sin()]
                })
                .collect()
        };
        let target = cloud(3000, 0.0);
        let source = cloud(800, 0.5);
        let tree = KdTree::new(&target).unwrap();
        let mut memo = vec![NnMemo::EMPTY; source.len()];
        let mut reused = 0;
        for (k, step) in [0.0, 1e-4, 1e-5, 2e-2, 1e-6, 0.3, 1e-7].iter().enumerate() {
            let t = Isometry3::from_parts(
                Translation3::new(*step, -0.5 * step, 0.0),
                UnitQuaternion::from_euler_angles(0.0, 0.0, 2.0 * step),
            );
            let gate = 0.02;
            let input = PassInput {
                source: &source,
                tree: &tree,
                normals: &[],
                t: &t,
                centre: Vector3::zeros(),
                radius: 1.0,
                sq_gate: gate * gate,
                grid: None,
                kernel: RobustKernel::None,
            };
            let before: Vec<[f64; 3]> = memo.iter().map(|m| m.at).collect();
            find_pairs(&input, &mut memo);
            for (i, s) in source.iter().enumerate() {
                let p = t * nalgebra::Point3::new(s[0], s[1], s[2]);
                let p = [p.x, p.y, p.z];
                let (j, d) = target
                    .iter()
                    .enumerate()
                    .map(|(j, q)| (j, sq(&p, q)))
                    .min_by(|a, b| a.1.total_cmp(&b.1))
                    .unwrap();
                let want = if d <= gate * gate { j as u32 } else { NnMemo::NONE };
                assert_eq!(memo[i].pair, want, "point {i} at step {k}");
                if want != NnMemo::NONE {
                    assert!((memo[i].sq - d).abs() <= 1e-15);
                }
                if k > 0 && memo[i].at == before[i] {
                    reused += 1;
                }
            }
        }
        assert!(reused > source.len(), "only {reused} pairs reused");
    }
}
