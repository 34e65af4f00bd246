//! Binding of the global registration by elevation images (`rangefuse_core::elevation`).

use numpy::{PyArray2, PyReadonlyArray2};
use pyo3::prelude::*;
use rangefuse_core::elevation as core;

use crate::convert::{flat_to_numpy, points_from_numpy};
use crate::errors::IntoPyResult;

/// `(K, 6)` float64 hypotheses, the best first, one row each: yaw (rad), offset x, offset y,
/// ncc, overlap, score (ncc * overlap), with `fixed_xy = R(yaw) moving_xy + offset`.
#[pyfunction]
#[pyo3(signature = (
    fixed, moving, coarse_cell=0.02, coarse_yaw_step_deg=3.0,
    levels=vec![(0.01, 1.0), (0.005, 0.25)], hypotheses=4, min_overlap=0.3, num_threads=None,
))]
#[allow(clippy::too_many_arguments)]
fn register_elevation<'py>(
    py: Python<'py>,
    fixed: PyReadonlyArray2<'_, f64>,
    moving: PyReadonlyArray2<'_, f64>,
    coarse_cell: f64,
    coarse_yaw_step_deg: f64,
    levels: Vec<(f64, f64)>,
    hypotheses: usize,
    min_overlap: f64,
    num_threads: Option<usize>,
) -> PyResult<Bound<'py, PyArray2<f64>>> {
    let f = points_from_numpy("fixed", &fixed)?;
    let m = points_from_numpy("moving", &moving)?;
    let settings = core::ElevationSettings {
        coarse_cell,
        coarse_yaw_step_deg,
        levels,
        hypotheses,
        min_overlap,
        num_threads,
    };
    let out = py.detach(|| core::register_elevation(&f, &m, &settings)).py_err()?;
    let n = out.len();
    let flat: Vec<f64> = out
        .iter()
        .flat_map(|h| [h.yaw, h.offset[0], h.offset[1], h.ncc, h.overlap, h.score])
        .collect();
    Ok(flat_to_numpy(py, flat, n, 6))
}

pub fn register(m: &Bound<'_, PyModule>) -> PyResult<()> {
    m.add_function(wrap_pyfunction!(register_elevation, m)?)
}
