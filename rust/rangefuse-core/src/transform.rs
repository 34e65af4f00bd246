//! Rigid transforms: 4x4 row-major matrices at the API, `nalgebra::Isometry3` inside.
//!
//! Names carry frames: `t_target_source` maps points given in the source frame into the
//! target frame, `p_target = t_target_source * p_source`.

use nalgebra::{Isometry3, Matrix3, Rotation3, Translation3, UnitQuaternion, Vector3};

use crate::error::{Error, Result};
use crate::points::Point3;

/// A 4x4 homogeneous matrix, row-major: `m[row][col]`.
pub type Matrix4x4 = [[f64; 4]; 4];

/// How far from orthonormal a rotation block may be before it is rejected.
pub const RIGIDITY_TOLERANCE: f64 = 1e-6;

/// Turns a 4x4 matrix into a rigid transform, rejecting anything that is not one.
///
/// The rotation block must satisfy `|R^T R - I| <= 1e-6` entrywise and `det R > 0`; the last row
/// must be `[0, 0, 0, 1]`. The rotation is re-orthonormalised so that tiny rounding in a
/// user-supplied matrix does not accumulate.
///
/// ```
/// use rangefuse_core::transform::{isometry_from_matrix, IDENTITY};
/// assert!(isometry_from_matrix("init", &IDENTITY).is_ok());
/// let mut scaled = IDENTITY;
/// scaled[0][0] = 2.0;
/// assert!(isometry_from_matrix("init", &scaled).is_err());
/// ```
pub fn isometry_from_matrix(arg: &'static str, m: &Matrix4x4) -> Result<Isometry3<f64>> {
    if m.iter().flatten().any(|v| !v.is_finite()) {
        return Err(Error::NotRigid { arg, reason: "it holds NaN or inf".into() });
    }
    let last = m[3];
    if last[0].abs() > RIGIDITY_TOLERANCE
        || last[1].abs() > RIGIDITY_TOLERANCE
        || last[2].abs() > RIGIDITY_TOLERANCE
        || (last[3] - 1.0).abs() > RIGIDITY_TOLERANCE
    {
        return Err(Error::NotRigid {
            arg,
            reason: format!("the last row is {last:?}, not [0, 0, 0, 1]"),
        });
    }
    let r = Matrix3::from_fn(|i, j| m[i][j]);
    let deviation = (r.transpose() * r - Matrix3::identity()).abs().max();
    if deviation > RIGIDITY_TOLERANCE {
        return Err(Error::NotRigid {
            arg,
            reason: format!(
                "the rotation block is not orthonormal (|R^T R - I| = {deviation:.3e})"
            ),
        });
    }
    if r.determinant() < 0.0 {
        return Err(Error::NotRigid {
            arg,
            reason: "the rotation block is a reflection (det < 0)".into(),
        });
    }
    let rotation = UnitQuaternion::from_rotation_matrix(&Rotation3::from_matrix_unchecked(r));
    Ok(Isometry3::from_parts(Translation3::new(m[0][3], m[1][3], m[2][3]), rotation))
}

/// The 4x4 identity.
pub const IDENTITY: Matrix4x4 =
    [[1.0, 0.0, 0.0, 0.0], [0.0, 1.0, 0.0, 0.0], [0.0, 0.0, 1.0, 0.0], [0.0, 0.0, 0.0, 1.0]];

/// Writes a rigid transform as a 4x4 row-major matrix.
///
/// ```
/// use nalgebra::Isometry3;
/// use rangefuse_core::transform::{matrix_from_isometry, IDENTITY};
/// assert_eq!(matrix_from_isometry(&Isometry3::identity()), IDENTITY);
/// ```
pub fn matrix_from_isometry(t: &Isometry3<f64>) -> Matrix4x4 {
    let h = t.to_homogeneous();
    let mut m = [[0.0; 4]; 4];
    for (i, row) in m.iter_mut().enumerate() {
        for (j, v) in row.iter_mut().enumerate() {
            *v = h[(i, j)];
        }
    }
    m
}

/// Applies `t` to one point.
#[inline]
pub fn transform_point(t: &Isometry3<f64>, p: &Point3) -> Point3 {
    let q = t * nalgebra::Point3::new(p[0], p[1], p[2]);
    [q.x, q.y, q.z]
}

/// Applies `t` to every point.
///
/// ```
/// use nalgebra::{Isometry3, Vector3};
/// use rangefuse_core::transform::transform_points;
/// let t = Isometry3::translation(1.0, 0.0, 0.0);
/// assert_eq!(transform_points(&t, &[[0.0, 0.0, 0.0]]), vec![[1.0, 0.0, 0.0]]);
/// ```
pub fn transform_points(t: &Isometry3<f64>, points: &[Point3]) -> Vec<Point3> {
    use rayon::prelude::*;
    points.par_iter().map(|p| transform_point(t, p)).collect()
}

/// Applies the 4x4 matrix `m` (its top three rows: rotation and translation; not checked for
/// rigidity) to every point in parallel, `m[i][0] x + m[i][1] y + m[i][2] z + m[i][3]` summed
/// left to right. The output does not depend on the thread count.
///
/// ```
/// use rangefuse_core::transform::apply_matrix;
/// let mut m = [[0.0; 4]; 4];
/// m[0][1] = 1.0; m[1][0] = -1.0; m[2][2] = 1.0; m[0][3] = 0.5; m[3][3] = 1.0;
/// let out = apply_matrix(&m, &[[1.0, 2.0, 3.0]], Some(1)).unwrap();
/// assert_eq!(out, vec![[2.5, -1.0, 3.0]]);
/// ```
pub fn apply_matrix(
    m: &Matrix4x4,
    points: &[Point3],
    num_threads: Option<usize>,
) -> crate::Result<Vec<Point3>> {
    use rayon::prelude::*;
    let row = |i: usize, p: &Point3| m[i][0] * p[0] + m[i][1] * p[1] + m[i][2] * p[2] + m[i][3];
    crate::pool::run_in_pool(num_threads, || {
        points.par_iter().with_min_len(4096).map(|p| [row(0, p), row(1, p), row(2, p)]).collect()
    })
}

/// The rotation angle of `t` in radians and the length of its translation.
///
/// ```
/// use nalgebra::{Isometry3, Vector3};
/// use rangefuse_core::transform::rotation_translation_error;
/// let t = Isometry3::new(Vector3::new(0.0, 0.0, 2.0), Vector3::new(0.0, 0.0, 0.1));
/// let (angle, dist) = rotation_translation_error(&t);
/// assert!((angle - 0.1).abs() < 1e-12 && (dist - 2.0).abs() < 1e-12);
/// ```
pub fn rotation_translation_error(t: &Isometry3<f64>) -> (f64, f64) {
    (t.rotation.angle(), t.translation.vector.norm())
}

/// A vector as a point array.
#[inline]
pub fn to_array(v: &Vector3<f64>) -> Point3 {
    [v.x, v.y, v.z]
}
