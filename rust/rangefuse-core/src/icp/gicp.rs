//! Generalised ICP (Segal, Haehnel and Thrun, "Generalized-ICP", RSS 2009): each pair's
//! residual is weighted by the inverse of the sum of the two points' local covariances.
//!
//! Each covariance is regularised to a plane (Segal et al., Sec. III-B; the "plane"
//! regularisation of fast_gicp and small_gicp): its eigenvalues are replaced by
//! `(eps, 1, 1)` with `eps` = [`GICP_PLANE_EPSILON`], keeping the eigenvectors. With the unit
//! normal `n` (the eigenvector of the smallest eigenvalue) that matrix is `I - (1 - eps) n n^T`:
//! the other two eigenvectors span the plane orthogonal to `n`, whose projector is
//! `I - n n^T`. So only the normals are stored, and the 3x3 weight of a pair is the inverse of
//! `2 I - (1 - eps) (n_t n_t^T + m m^T)` with `m = R n_s`, the source normal at the current
//! rotation. A point whose neighbourhood spans no plane keeps the isotropic `I`.
//!
//! The step linearises the update `p -> R (p - c) + c + t` as in point-to-plane: with
//! `R ~ I + [w]x`, the residual `r = p - q` of a pair moves by `-[p - c]x w + t`, so
//! `J = [-[p - c]x / radius, I]` with `x = (w radius, t)`, and Gauss-Newton solves
//! `(sum J^T M J) x = -sum J^T M r`, holding `M` at the current rotation (as small_gicp does).

use nalgebra::{Matrix3, Vector3};

use super::solve::{correspondence, find_pairs, transform_parts, NnMemo, PassInput, PlaneSums};
use crate::points::Point3;
use crate::pool::chunked_reduce;

/// The smallest eigenvalue of a plane-regularised covariance, relative to the other two (the
/// value small_gicp and fast_gicp use, and Open3D's default `epsilon`).
pub const GICP_PLANE_EPSILON: f64 = 1e-3;

/// The plane-regularised covariance of a point with unit normal `normal`,
/// `I - (1 - eps) n n^T` (eigenvalues `eps` along `n`, 1 across it); the identity for the zero
/// normal (a neighbourhood with no plane).
///
/// ```
/// use rangefuse_core::icp::{gicp_covariance, GICP_PLANE_EPSILON};
/// let c = gicp_covariance(&[0.0, 0.0, 1.0]);
/// assert_eq!(c[(0, 0)], 1.0);
/// assert!((c[(2, 2)] - GICP_PLANE_EPSILON).abs() < 1e-15);
/// assert_eq!(gicp_covariance(&[0.0; 3]), nalgebra::Matrix3::identity());
/// ```
pub fn gicp_covariance(normal: &Point3) -> Matrix3<f64> {
    let n = Vector3::new(normal[0], normal[1], normal[2]);
    if n == Vector3::zeros() {
        return Matrix3::identity();
    }
    Matrix3::identity() - (1.0 - GICP_PLANE_EPSILON) * n * n.transpose()
}

/// `[v]x`, the matrix of `u -> v x u`.
#[inline]
fn skew(v: &Vector3<f64>) -> Matrix3<f64> {
    Matrix3::new(0.0, -v.z, v.y, v.z, 0.0, -v.x, -v.y, v.x, 0.0)
}

/// One GICP pass: correspondences at the current transform and the Gauss-Newton sums.
/// `source_normals` are in the source frame (zero where undefined), `input.normals` the
/// target's.
pub(super) fn gicp_pass(
    input: &PassInput<'_>,
    source_normals: &[Point3],
    memo: &mut [NnMemo],
) -> PlaneSums {
    find_pairs(input, memo);
    let memo = &*memo;
    let (r, tr) = transform_parts(input.t);
    let c = input.centre;
    let inv_radius = 1.0 / input.radius;
    chunked_reduce(
        input.source.len(),
        PlaneSums::default,
        |mut acc, i| {
            let (Some(s), Some(ns)) = (input.source.get(i), source_normals.get(i)) else {
                return acc;
            };
            let p = r * Vector3::new(s[0], s[1], s[2]) + tr;
            let Some((j, q, sq)) = correspondence(input, memo, i) else { return acc };
            acc.stats.sq_dist += sq;
            acc.stats.count += 1;
            let Some(nt) = input.normals.get(j) else { return acc };
            let w = input.kernel.weight(sq.sqrt());
            if w <= 0.0 {
                return acc;
            }
            let ns = r * Vector3::new(ns[0], ns[1], ns[2]);
            let cov = gicp_covariance(nt) + gicp_covariance(&[ns.x, ns.y, ns.z]);
            // The sum of two covariances with eigenvalues >= eps is positive definite.
            let Some(m) = cov.try_inverse() else { return acc };
            let m = w * m;
            acc.stats.active += 1;
            let res = p - q;
            let a = -skew(&(p - c)) * inv_radius;
            let ma = m * a;
            let ata = a.transpose() * ma;
            let mr = m * res;
            let atr = a.transpose() * mr;
            // Blocks of J^T M J with J = [a | I]: [[a^T M a, a^T M], [M a, M]].
            let block = |row: usize, col: usize| -> f64 {
                match (row < 3, col < 3) {
                    (true, true) => ata[(row, col)],
                    (true, false) => ma[(col - 3, row)],
                    (false, true) => ma[(row - 3, col)],
                    (false, false) => m[(row - 3, col - 3)],
                }
            };
            let mut k = 0;
            for row in 0..6 {
                for col in row..6 {
                    acc.h[k] += block(row, col);
                    k += 1;
                }
                acc.b[row] += if row < 3 { atr[row] } else { mr[row - 3] };
            }
            acc
        },
        PlaneSums::combine,
    )
}
