//! Binding of the PTX reader (`rangefuse_core::ptx`).

use std::path::PathBuf;

use numpy::{PyArray1, PyArray2, PyReadonlyArray1};
use pyo3::prelude::*;
use pyo3::types::PyDict;
use rangefuse_core::ptx as core;

use crate::convert::{flat_to_numpy, matrix4_to_numpy, vec_to_numpy};
use crate::errors::{IntoPyResult, InvalidInputError};

fn header_dict<'py>(py: Python<'py>, h: &core::PtxHeader) -> PyResult<Bound<'py, PyDict>> {
    let d = PyDict::new(py);
    d.set_item("columns", h.columns)?;
    d.set_item("rows", h.rows)?;
    d.set_item("scanner_position", h.scanner_position.to_vec())?;
    d.set_item("scanner_axes", h.scanner_axes.iter().map(|a| a.to_vec()).collect::<Vec<_>>())?;
    d.set_item("t_registered_scanner", matrix4_to_numpy(py, &h.t_registered_scanner))?;
    d.set_item("first_line", h.first_line)?;
    d.set_item("width", h.width)?;
    Ok(d)
}

type Points<'py> = (
    Bound<'py, PyDict>,
    Bound<'py, PyArray2<f64>>,
    Bound<'py, PyArray1<f32>>,
    Option<Bound<'py, PyArray2<u8>>>,
    Vec<Bound<'py, PyDict>>,
);

/// `(header, xyz (N, 3) float64, intensity (N,) float32, rgb (N, 3) uint8 or None, headers)`
/// of scan `scan` of a PTX file, points in the file's order.
#[pyfunction]
#[pyo3(signature = (path, scan=0, num_threads=None))]
fn read_ptx(
    py: Python<'_>,
    path: PathBuf,
    scan: usize,
    num_threads: Option<usize>,
) -> PyResult<Points<'_>> {
    let (s, headers) = py.detach(|| core::read_ptx(&path, scan, num_threads)).py_err()?;
    let n = s.intensity.len();
    let rgb = (!s.rgb.is_empty()).then(|| flat_to_numpy(py, s.rgb, n, 3));
    let all = headers.iter().map(|h| header_dict(py, h)).collect::<PyResult<Vec<_>>>()?;
    Ok((
        header_dict(py, &s.header)?,
        flat_to_numpy(py, s.xyz, n, 3),
        vec_to_numpy(py, s.intensity),
        rgb,
        all,
    ))
}

/// Every scan's header of a PTX file (dicts), the point lines counted, not parsed.
#[pyfunction]
fn ptx_headers(py: Python<'_>, path: PathBuf) -> PyResult<Vec<Bound<'_, PyDict>>> {
    let headers = py.detach(|| core::ptx_headers(&path)).py_err()?;
    headers.iter().map(|h| header_dict(py, h)).collect()
}

/// The cells of a stored grid (`data`: the grid's bytes, `a x b` cells of `cell_bytes` each, the
/// second axis contiguous) in the image order, as a new flat byte array (`rows x cols` cells).
#[pyfunction]
#[pyo3(signature = (data, a, b, cell_bytes, elevation_axis, rows_flipped, columns_flipped,
                    num_threads=None))]
#[allow(clippy::too_many_arguments)]
fn orient_grid<'py>(
    py: Python<'py>,
    data: PyReadonlyArray1<'_, u8>,
    a: usize,
    b: usize,
    cell_bytes: usize,
    elevation_axis: usize,
    rows_flipped: bool,
    columns_flipped: bool,
    num_threads: Option<usize>,
) -> PyResult<Bound<'py, PyArray1<u8>>> {
    let order = core::GridOrder { elevation_axis, rows_flipped, columns_flipped };
    let bytes = data.as_slice().map_err(|_| {
        InvalidInputError::new_err("`data` must be a contiguous uint8 array (the grid's bytes)")
    })?;
    let out =
        py.detach(|| core::orient_grid(bytes, (a, b), cell_bytes, order, num_threads)).py_err()?;
    Ok(vec_to_numpy(py, out))
}

/// Adds this module's functions to `_core`.
pub fn register(m: &Bound<'_, PyModule>) -> PyResult<()> {
    m.add_function(wrap_pyfunction!(read_ptx, m)?)?;
    m.add_function(wrap_pyfunction!(ptx_headers, m)?)?;
    m.add_function(wrap_pyfunction!(orient_grid, m)?)?;
    Ok(())
}
