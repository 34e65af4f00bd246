//! Binding of the geometry kernels: principal frame, PCA alignment, 2.5D Delaunay, point-to-mesh
//! distance, voxel downsampling and statistical outlier removal.

use numpy::{PyArray1, PyArray2, PyReadonlyArray1, PyReadonlyArray2, PyUntypedArrayMethods};
use pyo3::prelude::*;
use rangefuse_core::grid::{self, CellGrid};
use rangefuse_core::mesh::{DelaunaySettings, DuplicatePolicy, EdgeMetric};
use rangefuse_core::surface_fit::{self, SurfaceFitSettings};
use rangefuse_core::transform::{apply_matrix, isometry_from_matrix, matrix_from_isometry};
use rangefuse_core::{filter, mesh, mesh_distance, pca};

use crate::convert::{
    flat_to_numpy, matrix4_from_numpy, matrix4_to_numpy, point_rows, points_from_numpy,
    points_to_numpy, vec_to_numpy,
};
use crate::errors::{IntoPyResult, InvalidInputError};

type F64Array1<'py> = Bound<'py, PyArray1<f64>>;
type F64Array2<'py> = Bound<'py, PyArray2<f64>>;
type U32Array1<'py> = Bound<'py, PyArray1<u32>>;
type U32Array2<'py> = Bound<'py, PyArray2<u32>>;

/// `(centroid (3,), axes (3, 3), variances (3,), t_frame_input (4, 4))`.
#[pyfunction]
fn principal_frame<'py>(
    py: Python<'py>,
    points: PyReadonlyArray2<'_, f64>,
) -> PyResult<(F64Array1<'py>, F64Array2<'py>, F64Array1<'py>, F64Array2<'py>)> {
    let pts = points_from_numpy("points", &points)?;
    let f = py.detach(|| pca::principal_frame(&pts)).py_err()?;
    let axes: Vec<f64> = (0..9).map(|i| f.axes[(i / 3, i % 3)]).collect();
    Ok((
        vec_to_numpy(py, f.centroid.to_vec()),
        flat_to_numpy(py, axes, 3, 3),
        vec_to_numpy(py, f.variances.to_vec()),
        matrix4_to_numpy(py, &matrix_from_isometry(&f.t_frame_input)),
    ))
}

/// `(t_target_source (4, 4), candidate_residuals (4,), chosen)`.
#[pyfunction]
#[pyo3(signature = (source, target, num_threads=None))]
fn pca_align<'py>(
    py: Python<'py>,
    source: PyReadonlyArray2<'_, f64>,
    target: PyReadonlyArray2<'_, f64>,
    num_threads: Option<usize>,
) -> PyResult<(F64Array2<'py>, F64Array1<'py>, usize)> {
    let src = points_from_numpy("source", &source)?;
    let tgt = points_from_numpy("target", &target)?;
    let r = py.detach(|| pca::pca_align_detailed(&src, &tgt, num_threads)).py_err()?;
    let t = matrix4_to_numpy(py, &matrix_from_isometry(&r.t_target_source));
    Ok((t, vec_to_numpy(py, r.candidate_residuals.to_vec()), r.chosen))
}

/// `(vertices (N, 3), triangles (M, 3) uint32, vertex_of_input (P,) uint32,
/// duplicates_merged, triangles_dropped)`.
#[pyfunction]
#[pyo3(signature = (points, max_edge_length, edge_metric, duplicates, merge_distance,
    num_threads=None))]
#[allow(clippy::type_complexity)]
fn delaunay_2_5d<'py>(
    py: Python<'py>,
    points: PyReadonlyArray2<'_, f64>,
    max_edge_length: Option<f64>,
    edge_metric: &str,
    duplicates: &str,
    merge_distance: f64,
    num_threads: Option<usize>,
) -> PyResult<(F64Array2<'py>, U32Array2<'py>, U32Array1<'py>, usize, usize)> {
    let pts = points_from_numpy("points", &points)?;
    let settings = DelaunaySettings {
        max_edge_length,
        edge_metric: parse_edge_metric(edge_metric)?,
        duplicates: parse_duplicates(duplicates)?,
        merge_distance,
    };
    let r = py.detach(|| mesh::delaunay_2_5d(&pts, &settings, num_threads)).py_err()?;
    let m = r.mesh.triangles.len();
    let tris = flat_to_numpy(py, r.mesh.triangles.into_iter().flatten().collect(), m, 3);
    let verts = points_to_numpy(py, r.mesh.vertices);
    Ok((verts, tris, vec_to_numpy(py, r.vertex_of_input), r.duplicates_merged, r.triangles_dropped))
}

fn parse_edge_metric(name: &str) -> PyResult<EdgeMetric> {
    match name {
        "xy" => Ok(EdgeMetric::Xy),
        "3d" => Ok(EdgeMetric::Xyz),
        other => Err(InvalidInputError::new_err(format!(
            "`edge_metric` must be \"xy\" or \"3d\", got {other:?}"
        ))),
    }
}

fn parse_duplicates(name: &str) -> PyResult<DuplicatePolicy> {
    match name {
        "first" => Ok(DuplicatePolicy::First),
        "mean" => Ok(DuplicatePolicy::Mean),
        other => Err(InvalidInputError::new_err(format!(
            "`duplicates` must be \"first\" or \"mean\", got {other:?}"
        ))),
    }
}

/// Copies an `(M, 3)` uint32 array of triangles.
fn triangles_from_numpy(array: &PyReadonlyArray2<'_, u32>) -> PyResult<Vec<[u32; 3]>> {
    let shape = array.shape();
    if shape[1] != 3 {
        return Err(InvalidInputError::new_err(format!(
            "`triangles` must have shape (M, 3), got ({}, {})",
            shape[0], shape[1]
        )));
    }
    Ok(array.as_array().rows().into_iter().map(|r| [r[0], r[1], r[2]]).collect())
}

/// A triangle mesh prepared for distance queries (a BVH over its triangles).
#[pyclass(frozen, module = "rangefuse._core")]
pub struct MeshIndex {
    inner: mesh_distance::MeshIndex,
}

#[pymethods]
impl MeshIndex {
    #[new]
    fn new(
        py: Python<'_>,
        vertices: PyReadonlyArray2<'_, f64>,
        triangles: PyReadonlyArray2<'_, u32>,
    ) -> PyResult<Self> {
        let v = points_from_numpy("vertices", &vertices)?;
        let t = triangles_from_numpy(&triangles)?;
        let inner = py.detach(|| mesh_distance::MeshIndex::new(v, t)).py_err()?;
        Ok(Self { inner })
    }

    /// `(distances (P,), signed_distances (P,), closest_points (P, 3), triangle_indices (P,)
    /// uint32, vertical_offsets (P,) or None)`.
    #[pyo3(signature = (points, vertical=false, num_threads=None))]
    #[allow(clippy::type_complexity)]
    fn distances<'py>(
        &self,
        py: Python<'py>,
        points: PyReadonlyArray2<'_, f64>,
        vertical: bool,
        num_threads: Option<usize>,
    ) -> PyResult<(
        F64Array1<'py>,
        F64Array1<'py>,
        F64Array2<'py>,
        U32Array1<'py>,
        Option<F64Array1<'py>>,
    )> {
        let q = points_from_numpy("points", &points)?;
        let r = py.detach(|| self.inner.distances(&q, vertical, num_threads)).py_err()?;
        Ok((
            vec_to_numpy(py, r.distances),
            vec_to_numpy(py, r.signed_distances),
            points_to_numpy(py, r.closest_points),
            vec_to_numpy(py, r.triangle_indices),
            r.vertical_offsets.map(|v| vec_to_numpy(py, v)),
        ))
    }
}

/// `(points (V, 3), counts (V,) uint32, voxel_of_input (N,) uint32)`.
#[pyfunction]
#[pyo3(signature = (points, voxel_size, num_threads=None))]
fn voxel_downsample<'py>(
    py: Python<'py>,
    points: PyReadonlyArray2<'_, f64>,
    voxel_size: f64,
    num_threads: Option<usize>,
) -> PyResult<(F64Array2<'py>, U32Array1<'py>, U32Array1<'py>)> {
    let pts = points_from_numpy("points", &points)?;
    let r =
        py.detach(|| filter::voxel_downsample_detailed(&pts, voxel_size, num_threads)).py_err()?;
    Ok((
        points_to_numpy(py, r.points),
        vec_to_numpy(py, r.counts),
        vec_to_numpy(py, r.voxel_of_input),
    ))
}

/// `(points (N, 3), normals (N, 3), sigma (N,), moved (N,) bool, noise_sigma)`.
#[pyfunction]
#[pyo3(signature = (points, weights, k, noise_sigma=None, iterations=3, num_threads=None))]
#[allow(clippy::type_complexity)]
fn fit_surface<'py>(
    py: Python<'py>,
    points: PyReadonlyArray2<'_, f64>,
    weights: PyReadonlyArray1<'_, f64>,
    k: usize,
    noise_sigma: Option<f64>,
    iterations: usize,
    num_threads: Option<usize>,
) -> PyResult<(F64Array2<'py>, F64Array2<'py>, F64Array1<'py>, Bound<'py, PyArray1<bool>>, f64)> {
    let pts = points_from_numpy("points", &points)?;
    let w = crate::convert::owned_vec(&weights);
    let s = SurfaceFitSettings { k, noise_sigma, iterations };
    let r = py.detach(|| surface_fit::fit_surface(&pts, &w, &s, num_threads)).py_err()?;
    Ok((
        points_to_numpy(py, r.points),
        points_to_numpy(py, r.normals),
        vec_to_numpy(py, r.sigma),
        vec_to_numpy(py, r.moved),
        r.noise_sigma,
    ))
}

/// `(inlier (N,) bool, mean_distances (N,), threshold)`.
#[pyfunction]
#[pyo3(signature = (points, k, std_ratio, num_threads=None))]
fn remove_statistical_outliers<'py>(
    py: Python<'py>,
    points: PyReadonlyArray2<'_, f64>,
    k: usize,
    std_ratio: f64,
    num_threads: Option<usize>,
) -> PyResult<(Bound<'py, PyArray1<bool>>, F64Array1<'py>, f64)> {
    let pts = points_from_numpy("points", &points)?;
    let r = py
        .detach(|| filter::remove_statistical_outliers(&pts, k, std_ratio, num_threads))
        .py_err()?;
    Ok((vec_to_numpy(py, r.inlier), vec_to_numpy(py, r.mean_distances), r.threshold))
}

/// `(N,)` int64: the flat cell index `row * cols + col` of each point (after `t`), -1 outside.
#[pyfunction]
#[pyo3(signature = (points, t, origin_x, origin_y, cell, rows, cols, num_threads=None))]
#[allow(clippy::too_many_arguments)]
fn grid_cells<'py>(
    py: Python<'py>,
    points: PyReadonlyArray2<'_, f64>,
    t: Option<PyReadonlyArray2<'_, f64>>,
    origin_x: f64,
    origin_y: f64,
    cell: f64,
    rows: usize,
    cols: usize,
    num_threads: Option<usize>,
) -> PyResult<Bound<'py, PyArray1<i64>>> {
    let t = match t {
        Some(m) => Some(isometry_from_matrix("t", &matrix4_from_numpy("t", &m)?).py_err()?),
        None => None,
    };
    let g = CellGrid::new([origin_x, origin_y], cell, rows, cols).py_err()?;
    let pts = point_rows("points", &points)?;
    let idx = py.detach(|| grid::grid_cells(&pts, t.as_ref(), &g, num_threads)).py_err()?;
    Ok(vec_to_numpy(py, idx))
}

/// `(N, 3)` float64: `t` (4, 4; top three rows used, not checked) applied to each point.
#[pyfunction]
#[pyo3(signature = (points, t, num_threads=None))]
fn apply_transform<'py>(
    py: Python<'py>,
    points: PyReadonlyArray2<'_, f64>,
    t: PyReadonlyArray2<'_, f64>,
    num_threads: Option<usize>,
) -> PyResult<F64Array2<'py>> {
    let m = matrix4_from_numpy("t", &t)?;
    let pts = point_rows("points", &points)?;
    let out = py.detach(|| apply_matrix(&m, &pts, num_threads)).py_err()?;
    Ok(points_to_numpy(py, out))
}

pub fn register(m: &Bound<'_, PyModule>) -> PyResult<()> {
    m.add_function(wrap_pyfunction!(grid_cells, m)?)?;
    m.add_function(wrap_pyfunction!(apply_transform, m)?)?;
    m.add_function(wrap_pyfunction!(principal_frame, m)?)?;
    m.add_function(wrap_pyfunction!(pca_align, m)?)?;
    m.add_function(wrap_pyfunction!(delaunay_2_5d, m)?)?;
    m.add_class::<MeshIndex>()?;
    m.add_function(wrap_pyfunction!(voxel_downsample, m)?)?;
    m.add_function(wrap_pyfunction!(fit_surface, m)?)?;
    m.add_function(wrap_pyfunction!(remove_statistical_outliers, m)?)
}
