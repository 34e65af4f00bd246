//! Binding of the window refinement's kernels (`rangefuse_core::window`).

use numpy::{PyArray1, PyArray2, PyReadonlyArray2, PyUntypedArrayMethods};
use pyo3::prelude::*;
use rangefuse_core::depth::Intrinsics;
use rangefuse_core::render::DeviceCamera;
use rangefuse_core::window as core;

use crate::convert::{flat_to_numpy, matrix4_from_numpy, matrix4_to_numpy, owned_vec, point_rows};
use crate::errors::{IntoPyResult, InvalidInputError};

/// `(M, 3) uint32` triangles of an organised scan's grid (`grid`: `(rows, cols)` int64 point
/// indices, -1 where none).
#[pyfunction]
fn grid_mesh<'py>(
    py: Python<'py>,
    points: PyReadonlyArray2<'_, f64>,
    grid: PyReadonlyArray2<'_, i64>,
    max_edge: f64,
) -> PyResult<Bound<'py, PyArray2<u32>>> {
    let pts = point_rows("points", &points)?;
    let (rows, cols) = (grid.shape()[0], grid.shape()[1]);
    let g = owned_vec(&grid);
    let tri = py.detach(|| core::grid_mesh(&pts, &g, rows, cols, max_edge)).py_err()?;
    let n = tri.len();
    Ok(flat_to_numpy(py, tri.into_iter().flatten().collect(), n, 3))
}

/// `(ata (6, 6), atr (6,), count, sum_r2)` of one projective point-to-plane step.
#[pyfunction]
#[pyo3(signature = (model, depth, fx, fy, cx, cy, gate, num_threads=None))]
#[allow(clippy::too_many_arguments)]
fn window_normal_equations<'py>(
    py: Python<'py>,
    model: PyReadonlyArray2<'_, f64>,
    depth: PyReadonlyArray2<'_, f64>,
    fx: f64,
    fy: f64,
    cx: f64,
    cy: f64,
    gate: f64,
    num_threads: Option<usize>,
) -> PyResult<(Bound<'py, PyArray2<f64>>, Bound<'py, PyArray1<f64>>, usize, f64)> {
    let (h, w) = (model.shape()[0], model.shape()[1]);
    if depth.shape() != model.shape() {
        // The core checks only the pixel count: a transposed image would pass it.
        return Err(InvalidInputError::new_err(format!(
            "`depth` must have the shape of `model` {:?}, got {:?}",
            model.shape(),
            depth.shape()
        )));
    }
    let (m, d) = (owned_vec(&model), owned_vec(&depth));
    let k = Intrinsics { fx, fy, cx, cy };
    let ne = py
        .detach(|| core::window_normal_equations(&m, &d, w, h, &k, gate, num_threads))
        .py_err()?;
    Ok((
        flat_to_numpy(py, ne.ata.iter().flatten().copied().collect(), 6, 6),
        PyArray1::from_vec(py, ne.atr.to_vec()),
        ne.count,
        ne.sum_r2,
    ))
}

/// The refined transform, how the steps ended, the steps, the pixels and the RMS residual.
type Refined<'py> = (Bound<'py, PyArray2<f64>>, &'static str, usize, usize, f64);

/// `(t_camera_mesh (4, 4), stop, steps, pixels, rmse)` of the window refinement of an organised
/// scan (`points`, `grid`) against a depth image (`rangefuse_core::window::window_refine`).
#[pyfunction]
#[pyo3(signature = (points, grid, max_edge, t_camera_mesh, depth, fx, fy, cx, cy, window_px,
                    gate, max_steps, num_threads=None))]
#[allow(clippy::too_many_arguments)]
fn window_refine<'py>(
    py: Python<'py>,
    points: PyReadonlyArray2<'_, f64>,
    grid: PyReadonlyArray2<'_, i64>,
    max_edge: f64,
    t_camera_mesh: PyReadonlyArray2<'_, f64>,
    depth: PyReadonlyArray2<'_, f64>,
    fx: f64,
    fy: f64,
    cx: f64,
    cy: f64,
    window_px: usize,
    gate: f64,
    max_steps: usize,
    num_threads: Option<usize>,
) -> PyResult<Refined<'py>> {
    let pts = point_rows("points", &points)?;
    let (rows, cols) = (grid.shape()[0], grid.shape()[1]);
    let g = owned_vec(&grid);
    let t = matrix4_from_numpy("t_camera_mesh", &t_camera_mesh)?;
    let (h, w) = (depth.shape()[0], depth.shape()[1]);
    let d = owned_vec(&depth);
    let camera = DeviceCamera::pinhole(Intrinsics { fx, fy, cx, cy }, w, h);
    let settings = core::WindowSettings { window_px, gate, max_steps, ..Default::default() };
    let r = py
        .detach(|| {
            core::window_refine(
                &pts,
                &g,
                rows,
                cols,
                max_edge,
                &t,
                &d,
                &camera,
                &settings,
                num_threads,
            )
        })
        .py_err()?;
    Ok((matrix4_to_numpy(py, &r.t_camera_mesh), r.stop.name(), r.steps, r.pixels, r.rmse))
}

/// Adds this module's functions to `_core`.
pub fn register(m: &Bound<'_, PyModule>) -> PyResult<()> {
    m.add_function(wrap_pyfunction!(grid_mesh, m)?)?;
    m.add_function(wrap_pyfunction!(window_normal_equations, m)?)?;
    m.add_function(wrap_pyfunction!(window_refine, m)?)?;
    Ok(())
}
