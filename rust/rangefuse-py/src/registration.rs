//! Binding of ICP and normal estimation.

use numpy::{PyArray1, PyArray2, PyArray3, PyArrayMethods, PyReadonlyArray2};
use pyo3::prelude::*;
use pyo3::types::PyDict;
use rangefuse_core::icp::{self as core, IcpMethod, IcpSettings, RobustKernel, StopReason};
use rangefuse_core::normals;
use rangefuse_core::transform::{matrix_from_isometry, IDENTITY};

use crate::convert::{
    flat_to_numpy, matrix4_from_numpy, matrix4_to_numpy, points_from_numpy, points_to_numpy,
    vec_to_numpy,
};
use crate::errors::{IntoPyResult, InvalidInputError};

/// ICP of `source` onto `target`; returns a dict with the fields of `rangefuse.IcpResult`
/// (`history_*` arrays for the history).
#[pyfunction]
#[pyo3(signature = (source, target, method, max_correspondence_distance, max_iterations, init,
    robust_kernel, robust_scale, voxel_sizes, level_distances, relative_rmse, relative_rotation,
    relative_translation, target_normals, normal_neighbors, num_threads))]
#[allow(clippy::too_many_arguments)]
fn icp<'py>(
    py: Python<'py>,
    source: PyReadonlyArray2<'_, f64>,
    target: PyReadonlyArray2<'_, f64>,
    method: &str,
    max_correspondence_distance: f64,
    max_iterations: usize,
    init: Option<PyReadonlyArray2<'_, f64>>,
    robust_kernel: &str,
    robust_scale: Option<f64>,
    voxel_sizes: Option<Vec<f64>>,
    level_distances: Option<Vec<f64>>,
    relative_rmse: f64,
    relative_rotation: f64,
    relative_translation: f64,
    target_normals: Option<PyReadonlyArray2<'_, f64>>,
    normal_neighbors: usize,
    num_threads: Option<usize>,
) -> PyResult<Bound<'py, PyDict>> {
    let src = points_from_numpy("source", &source)?;
    let tgt = points_from_numpy("target", &target)?;
    let init = init.map(|m| matrix4_from_numpy("init", &m)).transpose()?.unwrap_or(IDENTITY);
    let normals = target_normals.map(|n| points_from_numpy("target_normals", &n)).transpose()?;
    let mut s = IcpSettings {
        max_iterations,
        relative_rmse,
        relative_rotation,
        relative_translation,
        normal_neighbors,
        num_threads,
        ..IcpSettings::new(parse_method(method)?, max_correspondence_distance)
    };
    if let Some(v) = voxel_sizes {
        s = s.with_voxel_pyramid(&v, level_distances.as_deref()).py_err()?;
    }
    s.robust_kernel = parse_kernel(robust_kernel, robust_scale, s.max_correspondence_distance)?;
    let r = py.detach(|| core::icp(&src, &tgt, &init, normals.as_deref(), &s)).py_err()?;
    result_to_dict(py, &r)
}

fn parse_method(method: &str) -> PyResult<IcpMethod> {
    match method {
        "point_to_point" => Ok(IcpMethod::PointToPoint),
        "point_to_plane" => Ok(IcpMethod::PointToPlane),
        "gicp" => Ok(IcpMethod::Gicp),
        other => Err(InvalidInputError::new_err(format!(
            "`method` must be \"point_to_plane\", \"point_to_point\" or \"gicp\", got {other:?}"
        ))),
    }
}

/// The kernel named `name`; without a scale, the documented default for `finest_distance`.
fn parse_kernel(name: &str, scale: Option<f64>, finest_distance: f64) -> PyResult<RobustKernel> {
    match (name, scale) {
        ("none", _) => Ok(RobustKernel::None),
        ("huber", Some(k)) => Ok(RobustKernel::Huber(k)),
        ("huber", None) => Ok(RobustKernel::default_huber(finest_distance)),
        ("tukey", Some(k)) => Ok(RobustKernel::Tukey(k)),
        ("tukey", None) => Ok(RobustKernel::default_tukey(finest_distance)),
        (other, _) => Err(InvalidInputError::new_err(format!(
            "`robust` must be None, \"huber\" or \"tukey\", got {other:?}"
        ))),
    }
}

fn result_to_dict<'py>(py: Python<'py>, r: &core::IcpResult) -> PyResult<Bound<'py, PyDict>> {
    let d = PyDict::new(py);
    d.set_item("t_target_source", matrix4_to_numpy(py, &matrix_from_isometry(&r.t_target_source)))?;
    d.set_item("rmse", r.rmse)?;
    d.set_item("fitness", r.fitness)?;
    d.set_item("iterations", r.iterations)?;
    d.set_item("converged", r.converged)?;
    d.set_item("conditioning", r.conditioning)?;
    let (reason, found, needed) = match r.stop_reason {
        StopReason::Converged => ("converged", 0, 0),
        StopReason::MaxIterations => ("max_iterations", 0, 0),
        StopReason::TooFewCorrespondences { found, needed } => {
            ("too_few_correspondences", found, needed)
        }
        StopReason::Degenerate => ("degenerate", 0, 0),
    };
    d.set_item("stop_reason", reason)?;
    d.set_item("found", found)?;
    d.set_item("needed", needed)?;
    let h = &r.history;
    d.set_item("history_level", vec_to_numpy(py, h.iter().map(|s| s.level as i64).collect()))?;
    d.set_item("history_rmse", vec_to_numpy(py, h.iter().map(|s| s.rmse).collect()))?;
    d.set_item("history_fitness", vec_to_numpy(py, h.iter().map(|s| s.fitness).collect()))?;
    let counts = h.iter().map(|s| s.num_correspondences as i64).collect();
    d.set_item("history_num_correspondences", vec_to_numpy(py, counts))?;
    Ok(d)
}

/// Unit normals `(N, 3)` facing `viewpoint` and the surface variation `(N,)`.
#[pyfunction]
#[pyo3(signature = (points, k, viewpoint, num_threads=None))]
#[allow(clippy::type_complexity)]
fn estimate_normals<'py>(
    py: Python<'py>,
    points: PyReadonlyArray2<'_, f64>,
    k: usize,
    viewpoint: [f64; 3],
    num_threads: Option<usize>,
) -> PyResult<(Bound<'py, PyArray2<f64>>, Bound<'py, PyArray1<f64>>)> {
    let pts = points_from_numpy("points", &points)?;
    let n = py.detach(|| normals::estimate_normals(&pts, k, viewpoint, num_threads)).py_err()?;
    Ok((points_to_numpy(py, n.normals), vec_to_numpy(py, n.curvature)))
}

/// The covariance of each point's `k` nearest neighbours, `(N, 3, 3)`.
#[pyfunction]
#[pyo3(signature = (points, k, num_threads=None))]
fn local_covariances<'py>(
    py: Python<'py>,
    points: PyReadonlyArray2<'_, f64>,
    k: usize,
    num_threads: Option<usize>,
) -> PyResult<Bound<'py, PyArray3<f64>>> {
    let pts = points_from_numpy("points", &points)?;
    let covs = py.detach(|| normals::local_covariances(&pts, k, num_threads)).py_err()?;
    let n = covs.len();
    let flat: Vec<f64> = covs.into_iter().flatten().flatten().collect();
    let arr = flat_to_numpy(py, flat, n, 9);
    arr.reshape([n, 3, 3])
}

pub fn register(m: &Bound<'_, PyModule>) -> PyResult<()> {
    m.add_function(wrap_pyfunction!(icp, m)?)?;
    m.add_function(wrap_pyfunction!(estimate_normals, m)?)?;
    m.add_function(wrap_pyfunction!(local_covariances, m)?)?;
    Ok(())
}
