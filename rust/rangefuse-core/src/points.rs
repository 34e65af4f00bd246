//! Point sets as the core sees them: slices of `[x, y, z]` in `f64`, checked once at the door.

use crate::error::{Error, Result};

/// A point or vector in 3D, `[x, y, z]`, in the units of the data (metres unless said).
pub type Point3 = [f64; 3];

/// The largest coordinate magnitude the core accepts.
///
/// Squared distances and covariances multiply two coordinate differences: at `1e150` a
/// difference is at most `2e150` and the sum of three squares `1.2e301`, below `f64::MAX`
/// (`1.8e308`); at `1e200` they overflow to infinity.
pub const MAX_COORDINATE: f64 = 1e150;

/// Checks that `points` has at least `min` points and that every coordinate is finite and
/// within [`MAX_COORDINATE`].
///
/// `arg` is the name of the argument, used in the error.
///
/// ```
/// use rangefuse_core::points::validate_points;
/// assert!(validate_points("source", &[[0.0, 0.0, 0.0]], 1).is_ok());
/// assert!(validate_points("source", &[[f64::NAN, 0.0, 0.0]], 1).is_err());
/// assert!(validate_points("source", &[[1e200, 0.0, 0.0]], 1).is_err());
/// ```
pub fn validate_points(arg: &'static str, points: &[Point3], min: usize) -> Result<()> {
    if points.len() < min {
        return Err(Error::TooFewPoints { arg, min, got: points.len() });
    }
    if let Some(index) = points.iter().position(|p| !p.iter().all(|c| c.is_finite())) {
        return Err(Error::NonFinite { arg, index });
    }
    if let Some(index) = points.iter().position(|p| p.iter().any(|c| c.abs() > MAX_COORDINATE)) {
        return Err(Error::CoordinateTooLarge { arg, index, limit: MAX_COORDINATE });
    }
    Ok(())
}

/// Checks that a scalar parameter is finite and strictly positive.
///
/// ```
/// use rangefuse_core::points::require_positive;
/// assert!(require_positive("voxel_size", 0.01).is_ok());
/// assert!(require_positive("voxel_size", 0.0).is_err());
/// ```
pub fn require_positive(arg: &'static str, value: f64) -> Result<f64> {
    if value.is_finite() && value > 0.0 {
        Ok(value)
    } else {
        Err(Error::InvalidParameter { arg, value, expected: "finite and > 0" })
    }
}

/// The squared Euclidean distance between two points.
#[inline]
pub fn sq_dist(a: &Point3, b: &Point3) -> f64 {
    let d = [a[0] - b[0], a[1] - b[1], a[2] - b[2]];
    d[0] * d[0] + d[1] * d[1] + d[2] * d[2]
}
