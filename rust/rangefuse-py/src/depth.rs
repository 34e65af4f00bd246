//! Binding of the depth-image kernels (`rangefuse_core::depth`).

use numpy::{PyArray1, PyArray2, PyReadonlyArray2, PyUntypedArrayMethods};
use pyo3::prelude::*;
use rangefuse_core::depth as core;

use crate::convert::{flat_to_numpy, points_from_numpy, points_to_numpy, vec_to_numpy};
use crate::errors::IntoPyResult;

type DepthOut<'py> = (Bound<'py, PyArray2<f64>>, Bound<'py, PyArray1<u32>>);

fn run<'py, T: core::DepthValue + numpy::Element>(
    py: Python<'py>,
    depth: &PyReadonlyArray2<'_, T>,
    k: core::Intrinsics,
    settings: core::DepthSettings,
) -> PyResult<DepthOut<'py>> {
    let (height, width) = (depth.shape()[0], depth.shape()[1]);
    // One copy (row-major: `as_slice` also accepts Fortran order); the GIL is released for the
    // kernel.
    let owned: Vec<T> = match depth.as_slice() {
        Ok(s) if depth.is_c_contiguous() => s.to_vec(),
        _ => depth.as_array().iter().copied().collect(),
    };
    let out = py.detach(|| core::depth_to_points(&owned, width, height, &k, &settings)).py_err()?;
    Ok((points_to_numpy(py, out.points), vec_to_numpy(py, out.pixels)))
}

// rustfmt re-indents attribute continuations inside macros on every run.
#[rustfmt::skip]
macro_rules! depth_to_points_fn {
    ($name:ident, $t:ty) => {
        /// `(points (N, 3) float64, pixel index v * width + u (N,) uint32)`.
        #[pyfunction]
        #[pyo3(signature = (depth, fx, fy, cx, cy, depth_scale=1.0, min_depth=0.0,
                            max_depth=f64::INFINITY, stride=1, num_threads=None))]
        #[allow(clippy::too_many_arguments)]
        fn $name<'py>(
            py: Python<'py>,
            depth: PyReadonlyArray2<'_, $t>,
            fx: f64,
            fy: f64,
            cx: f64,
            cy: f64,
            depth_scale: f64,
            min_depth: f64,
            max_depth: f64,
            stride: usize,
            num_threads: Option<usize>,
        ) -> PyResult<DepthOut<'py>> {
            let k = core::Intrinsics { fx, fy, cx, cy };
            let s = core::DepthSettings { depth_scale, min_depth, max_depth, stride, num_threads };
            run(py, &depth, k, s)
        }
    };
}

depth_to_points_fn!(depth_to_points_f32, f32);
depth_to_points_fn!(depth_to_points_f64, f64);
depth_to_points_fn!(depth_to_points_u16, u16);

/// `(N, 3)` float64 of `[u, v, z]`; NaN `u, v` for points with `z <= 0`.
#[pyfunction]
#[pyo3(signature = (points, fx, fy, cx, cy, num_threads=None))]
fn project_points<'py>(
    py: Python<'py>,
    points: PyReadonlyArray2<'_, f64>,
    fx: f64,
    fy: f64,
    cx: f64,
    cy: f64,
    num_threads: Option<usize>,
) -> PyResult<Bound<'py, PyArray2<f64>>> {
    let pts = points_from_numpy("points", &points)?;
    let k = core::Intrinsics { fx, fy, cx, cy };
    let uvz = py.detach(|| core::project_points(&pts, &k, num_threads)).py_err()?;
    let n = uvz.len();
    Ok(flat_to_numpy(py, uvz.into_iter().flatten().collect(), n, 3))
}

pub fn register(m: &Bound<'_, PyModule>) -> PyResult<()> {
    m.add_function(wrap_pyfunction!(depth_to_points_f32, m)?)?;
    m.add_function(wrap_pyfunction!(depth_to_points_f64, m)?)?;
    m.add_function(wrap_pyfunction!(depth_to_points_u16, m)?)?;
    m.add_function(wrap_pyfunction!(project_points, m)?)?;
    Ok(())
}
