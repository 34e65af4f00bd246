//! numpy <-> Rust conversions. Inputs are copied once into owned data so that the GIL can be
//! released while the core runs.

use std::borrow::Cow;

use numpy::ndarray::Array2;
use numpy::{IntoPyArray, PyArray1, PyArray2, PyReadonlyArray2, PyUntypedArrayMethods};
use pyo3::prelude::*;
use rangefuse_core::transform::Matrix4x4;
use rangefuse_core::Point3;

use crate::errors::InvalidInputError;

/// The array's elements in C order as an owned vector (one copy, element by element only when
/// the array is not C-contiguous).
pub fn owned_vec<T, D>(array: &numpy::PyReadonlyArray<'_, T, D>) -> Vec<T>
where
    T: numpy::Element + Copy,
    D: numpy::ndarray::Dimension,
{
    // `as_slice` also accepts Fortran order (memory column by column): row-major only.
    match array.as_slice() {
        Ok(s) if array.is_c_contiguous() => s.to_vec(),
        _ => array.as_array().iter().copied().collect(),
    }
}

/// An `(N, 3)` array's rows as points, naming `arg` if the shape is wrong: the array's own
/// memory when it is C-contiguous (no copy: 2.7M points are 65 MB; the slice is `Send`, so the
/// kernel can run without the GIL), else a row-major copy.
pub fn point_rows<'a, T: numpy::Element + Copy>(
    arg: &str,
    array: &'a PyReadonlyArray2<'_, T>,
) -> PyResult<Cow<'a, [[T; 3]]>> {
    let shape = array.shape();
    if shape[1] != 3 {
        return Err(InvalidInputError::new_err(format!(
            "`{arg}` must have shape (N, 3), got ({}, {})",
            shape[0], shape[1]
        )));
    }
    // `as_slice` also accepts a Fortran-ordered array, whose memory runs down the columns.
    Ok(match array.as_slice() {
        Ok(flat) if array.is_c_contiguous() => Cow::Borrowed(flat.as_chunks::<3>().0),
        _ => Cow::Owned(array.as_array().rows().into_iter().map(|r| [r[0], r[1], r[2]]).collect()),
    })
}

/// Copies an `(N, 3)` float64 array into points, naming `arg` if the shape is wrong.
pub fn points_from_numpy(arg: &str, array: &PyReadonlyArray2<'_, f64>) -> PyResult<Vec<Point3>> {
    Ok(point_rows(arg, array)?.into_owned())
}

/// Copies a `(4, 4)` float64 array into a row-major matrix.
pub fn matrix4_from_numpy(arg: &str, array: &PyReadonlyArray2<'_, f64>) -> PyResult<Matrix4x4> {
    let shape = array.shape();
    if shape != [4, 4] {
        return Err(InvalidInputError::new_err(format!(
            "`{arg}` must have shape (4, 4), got ({}, {})",
            shape[0], shape[1]
        )));
    }
    let a = array.as_array();
    let mut m = [[0.0; 4]; 4];
    for (i, row) in m.iter_mut().enumerate() {
        for (j, v) in row.iter_mut().enumerate() {
            *v = a[(i, j)];
        }
    }
    Ok(m)
}

/// Points as a new `(N, 3)` float64 array.
pub fn points_to_numpy<'py>(py: Python<'py>, points: Vec<Point3>) -> Bound<'py, PyArray2<f64>> {
    let n = points.len();
    let flat: Vec<f64> = points.into_iter().flatten().collect();
    Array2::from_shape_vec((n, 3), flat).expect("n * 3 values").into_pyarray(py)
}

/// A flat row-major buffer as a new `(rows, cols)` array.
pub fn flat_to_numpy<'py, T: numpy::Element>(
    py: Python<'py>,
    flat: Vec<T>,
    rows: usize,
    cols: usize,
) -> Bound<'py, PyArray2<T>> {
    Array2::from_shape_vec((rows, cols), flat).expect("rows * cols values").into_pyarray(py)
}

/// A vector as a new 1-D array.
pub fn vec_to_numpy<'py, T: numpy::Element>(py: Python<'py>, v: Vec<T>) -> Bound<'py, PyArray1<T>> {
    v.into_pyarray(py)
}

/// A row-major 4x4 matrix as a new `(4, 4)` array.
pub fn matrix4_to_numpy<'py>(py: Python<'py>, m: &Matrix4x4) -> Bound<'py, PyArray2<f64>> {
    flat_to_numpy(py, m.iter().flatten().copied().collect(), 4, 4)
}
