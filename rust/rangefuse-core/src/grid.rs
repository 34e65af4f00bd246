//! The cells of a regular x-y grid (the fusion pipeline's ground grid) that points fall in.
//!
//! The fusion pipeline draws its fine regions, footprints and occlusion shadows on a grid on
//! the ground plane and looks clouds of up to a few million points up in it several times per
//! call. [`grid_cells`] maps every point, through an optional rigid transform (only its x and
//! y are computed), to the flat index `row * cols + col` of its cell in one parallel pass; the
//! same arithmetic in numpy took ten passes over the array (about 20 ms per million points).

use nalgebra::Isometry3;
use rayon::prelude::*;

use crate::error::{Error, Result};
use crate::points::Point3;
use crate::pool::run_in_pool;

/// Points per parallel task of [`grid_cells`].
const CHUNK: usize = 16 * 1024;

/// A regular grid on the x-y plane: row = y, column = x, cell `(0, 0)` at `origin`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct CellGrid {
    /// x, y of the corner of cell `(0, 0)`, data units.
    pub origin: [f64; 2],
    /// Edge of a cell, data units, > 0.
    pub cell: f64,
    /// Rows (along y), >= 1.
    pub rows: usize,
    /// Columns (along x), >= 1.
    pub cols: usize,
}

impl CellGrid {
    /// A grid, checked: a finite origin, a finite `cell > 0`, at least one row and column, and
    /// a cell count that fits an `i64`.
    ///
    /// ```
    /// use rangefuse_core::grid::CellGrid;
    /// assert!(CellGrid::new([0.0, 0.0], 0.005, 10, 20).is_ok());
    /// assert!(CellGrid::new([0.0, 0.0], 0.0, 10, 20).is_err());
    /// ```
    pub fn new(origin: [f64; 2], cell: f64, rows: usize, cols: usize) -> Result<Self> {
        if !(cell.is_finite() && cell > 0.0) {
            return Err(Error::InvalidParameter {
                arg: "cell",
                value: cell,
                expected: "finite, > 0",
            });
        }
        if let Some(&o) = origin.iter().find(|o| !o.is_finite()) {
            return Err(Error::InvalidParameter { arg: "origin", value: o, expected: "finite" });
        }
        let fits = rows.checked_mul(cols).is_some_and(|n| n > 0 && i64::try_from(n).is_ok());
        if !fits {
            return Err(Error::InvalidParameter {
                arg: "shape",
                value: rows as f64 * cols as f64,
                expected: "rows, cols >= 1 with rows * cols < 2^63",
            });
        }
        Ok(Self { origin, cell, rows, cols })
    }

    /// The flat index `row * cols + col` of the cell holding `(x, y)`, or -1 when the point
    /// lies outside the grid or is not finite. A point on a cell's lower edge belongs to it
    /// (`floor((x - origin_x) / cell)`, the same rounding as numpy's).
    ///
    /// ```
    /// use rangefuse_core::grid::CellGrid;
    /// let g = CellGrid::new([0.0, 0.0], 1.0, 2, 3).unwrap();
    /// assert_eq!(g.index_of(2.5, 1.0), 5);
    /// assert_eq!(g.index_of(3.0, 0.0), -1);
    /// assert_eq!(g.index_of(f64::NAN, 0.0), -1);
    /// ```
    #[inline]
    pub fn index_of(&self, x: f64, y: f64) -> i64 {
        let c = ((x - self.origin[0]) / self.cell).floor();
        let r = ((y - self.origin[1]) / self.cell).floor();
        // NaN fails every comparison and lands outside.
        if c >= 0.0 && c < self.cols as f64 && r >= 0.0 && r < self.rows as f64 {
            r as i64 * self.cols as i64 + c as i64
        } else {
            -1
        }
    }
}

/// The flat cell index (see [`CellGrid::index_of`]) of every point, after `t` when given;
/// -1 for points outside the grid. The output is in input order and does not depend on the
/// thread count.
///
/// ```
/// use nalgebra::{Isometry3, Vector3};
/// use rangefuse_core::grid::{grid_cells, CellGrid};
/// let g = CellGrid::new([0.0, 0.0], 1.0, 2, 2).unwrap();
/// let t = Isometry3::translation(1.0, 0.0, 0.0);
/// let idx = grid_cells(&[[0.5, 0.5, 9.0], [0.5, 1.5, 0.0]], Some(&t), &g, Some(1)).unwrap();
/// assert_eq!(idx, vec![1, 3]);
/// ```
pub fn grid_cells(
    points: &[Point3],
    t: Option<&Isometry3<f64>>,
    grid: &CellGrid,
    num_threads: Option<usize>,
) -> Result<Vec<i64>> {
    // Only the first two rows of the transform are needed.
    let (r, o) = match t {
        Some(t) => (*t.rotation.to_rotation_matrix().matrix(), t.translation.vector),
        None => (nalgebra::Matrix3::identity(), nalgebra::Vector3::zeros()),
    };
    let xy = |p: &Point3| {
        (
            r[(0, 0)] * p[0] + r[(0, 1)] * p[1] + r[(0, 2)] * p[2] + o[0],
            r[(1, 0)] * p[0] + r[(1, 1)] * p[1] + r[(1, 2)] * p[2] + o[1],
        )
    };
    run_in_pool(num_threads, || {
        let mut out = vec![-1i64; points.len()];
        out.par_chunks_mut(CHUNK).zip(points.par_chunks(CHUNK)).for_each(|(dst, src)| {
            for (d, p) in dst.iter_mut().zip(src) {
                let (x, y) = xy(p);
                *d = grid.index_of(x, y);
            }
        });
        out
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::{Translation3, UnitQuaternion, Vector3};

    #[test]
    fn matches_the_transformed_floor_rule_and_is_thread_count_independent() {
        let g = CellGrid::new([-1.0, -2.0], 0.1, 40, 30).unwrap();
        let t = Isometry3::from_parts(
            Translation3::new(0.2, -0.3, 0.5),
            UnitQuaternion::from_axis_angle(&Vector3::z_axis(), 0.3),
        );
        let pts: Vec<Point3> = (0..50_000)
            .map(|i| {
                let f = i as f64;
                [(f * 0.37).sin() * 2.0, (f * 0.11).cos() * 3.0, (f * 0.05).sin()]
            })
            .collect();
        let a = grid_cells(&pts, Some(&t), &g, Some(1)).unwrap();
        let b = grid_cells(&pts, Some(&t), &g, Some(2)).unwrap();
        assert_eq!(a, b);
        let mut outside = 0;
        for (p, &i) in pts.iter().zip(&a) {
            let q = t * nalgebra::Point3::new(p[0], p[1], p[2]);
            let c = ((q.x + 1.0) / 0.1).floor();
            let r = ((q.y + 2.0) / 0.1).floor();
            if (0.0..30.0).contains(&c) && (0.0..40.0).contains(&r) {
                assert_eq!(i, r as i64 * 30 + c as i64);
            } else {
                assert_eq!(i, -1);
                outside += 1;
            }
        }
        assert!(outside > 0 && outside < pts.len());
    }

    #[test]
    fn rejects_bad_grids_and_marks_non_finite_points_outside() {
        assert!(CellGrid::new([0.0, f64::NAN], 1.0, 1, 1).is_err());
        assert!(CellGrid::new([0.0, 0.0], f64::INFINITY, 1, 1).is_err());
        assert!(CellGrid::new([0.0, 0.0], 1.0, 0, 1).is_err());
        assert!(CellGrid::new([0.0, 0.0], 1.0, usize::MAX, 2).is_err());
        let g = CellGrid::new([0.0, 0.0], 1.0, 1, 1).unwrap();
        let idx =
            grid_cells(&[[f64::NAN, 0.5, 0.0], [0.5, f64::INFINITY, 0.0]], None, &g, None).unwrap();
        assert_eq!(idx, vec![-1, -1]);
        assert!(grid_cells(&[], None, &g, Some(0)).is_err());
    }
}
