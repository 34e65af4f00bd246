//! Binding of FPFH and global registration.

use numpy::{PyArray2, PyReadonlyArray2};
use pyo3::prelude::*;
use pyo3::types::PyDict;
use rangefuse_core::fpfh as core_fpfh;
use rangefuse_core::global::{self, GlobalMethod, MatchSettings, RegisterSettings};
use rangefuse_core::transform::matrix_from_isometry;

use crate::convert::{flat_to_numpy, matrix4_to_numpy, points_from_numpy};
use crate::errors::IntoPyResult;

/// The `(N, 33)` FPFH descriptors (float32) of `points` with unit `normals`.
#[pyfunction]
#[pyo3(signature = (points, normals, radius, max_neighbors=None, num_threads=None))]
fn fpfh<'py>(
    py: Python<'py>,
    points: PyReadonlyArray2<'_, f64>,
    normals: PyReadonlyArray2<'_, f64>,
    radius: f64,
    max_neighbors: Option<usize>,
    num_threads: Option<usize>,
) -> PyResult<Bound<'py, PyArray2<f32>>> {
    let pts = points_from_numpy("points", &points)?;
    let nor = points_from_numpy("normals", &normals)?;
    let f =
        py.detach(|| core_fpfh::fpfh(&pts, &nor, radius, max_neighbors, num_threads)).py_err()?;
    let n = f.len();
    Ok(flat_to_numpy(py, f.into_iter().flatten().collect(), n, core_fpfh::FPFH_DIM))
}

/// Global then local registration; a dict with the fields of `rangefuse.RegistrationResult`.
#[pyfunction]
#[pyo3(signature = (source, target, voxel_size, feature_radius_factor, max_feature_neighbors,
    mutual_filter, ratio, ransac_distance_factor, max_hypotheses, confidence, max_ambiguity,
    min_conditioning, icp_distance_factor, fine_distance_factor, icp_max_iterations, min_fitness, source_viewpoint, target_viewpoint,
    normal_neighbors, seed, num_threads))]
#[allow(clippy::too_many_arguments)]
fn register<'py>(
    py: Python<'py>,
    source: PyReadonlyArray2<'_, f64>,
    target: PyReadonlyArray2<'_, f64>,
    voxel_size: Option<f64>,
    feature_radius_factor: f64,
    max_feature_neighbors: Option<usize>,
    mutual_filter: bool,
    ratio: f64,
    ransac_distance_factor: f64,
    max_hypotheses: usize,
    confidence: f64,
    max_ambiguity: f64,
    min_conditioning: f64,
    icp_distance_factor: f64,
    fine_distance_factor: f64,
    icp_max_iterations: usize,
    min_fitness: f64,
    source_viewpoint: Option<[f64; 3]>,
    target_viewpoint: Option<[f64; 3]>,
    normal_neighbors: usize,
    seed: u64,
    num_threads: Option<usize>,
) -> PyResult<Bound<'py, PyDict>> {
    let src = points_from_numpy("source", &source)?;
    let tgt = points_from_numpy("target", &target)?;
    let s = RegisterSettings {
        voxel_size,
        normal_neighbors,
        feature_radius_factor,
        max_feature_neighbors,
        matching: MatchSettings { mutual: mutual_filter, ratio },
        ransac_distance_factor,
        max_hypotheses,
        confidence,
        max_ambiguity,
        min_conditioning,
        icp_distance_factor,
        fine_distance_factor,
        icp_max_iterations,
        min_fitness,
        source_viewpoint,
        target_viewpoint,
        seed,
        num_threads,
    };
    let r = py.detach(|| global::register(&src, &tgt, &s)).py_err()?;
    let d = PyDict::new(py);
    d.set_item("t_target_source", matrix4_to_numpy(py, &matrix_from_isometry(&r.t_target_source)))?;
    d.set_item("t_global", matrix4_to_numpy(py, &matrix_from_isometry(&r.t_global)))?;
    d.set_item("fitness", r.fitness)?;
    d.set_item("rmse", r.rmse)?;
    d.set_item(
        "global_method",
        match r.global_method {
            GlobalMethod::Ransac => "ransac",
        },
    )?;
    d.set_item("hypotheses", r.hypotheses)?;
    d.set_item("scored_hypotheses", r.scored_hypotheses)?;
    d.set_item("matches", r.matches)?;
    d.set_item("inliers", r.inliers)?;
    d.set_item("candidates", r.candidates)?;
    d.set_item("coarse_fitness", r.coarse_fitness)?;
    d.set_item("runner_up_fitness", r.runner_up_fitness)?;
    d.set_item("voxel_size", r.voxel_size)?;
    d.set_item("spacing", r.spacing)?;
    d.set_item("feature_points", r.feature_points)?;
    d.set_item("icp_iterations", r.icp_iterations)?;
    d.set_item("icp_converged", r.icp_converged)?;
    d.set_item("conditioning", r.conditioning)?;
    Ok(d)
}

pub fn register_module(m: &Bound<'_, PyModule>) -> PyResult<()> {
    m.add_function(wrap_pyfunction!(fpfh, m)?)?;
    m.add_function(wrap_pyfunction!(register, m)?)?;
    Ok(())
}
