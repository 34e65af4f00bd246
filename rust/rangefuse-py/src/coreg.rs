//! Binding of the synthetic depth images (of points, `rangefuse_core::render`; of a mesh,
//! `rangefuse_core::raster`) and the frame-stack statistics.

use numpy::{PyArray2, PyReadonlyArray2};
use pyo3::prelude::*;
use rangefuse_core::depth::Intrinsics;
use rangefuse_core::render as core;

use crate::convert::{flat_to_numpy, matrix4_from_numpy, owned_vec, point_rows};
use crate::errors::{IntoPyResult, InvalidInputError};

pyo3::import_exception!(rangefuse.errors, InvalidTypeError);

type Image<'py, T> = Bound<'py, PyArray2<T>>;

/// `(depth (H, W) float64 NaN where empty, count (H, W) uint32, spread (H, W) float64)`.
#[pyfunction]
#[pyo3(signature = (points, t_device_reference, fx, fy, cx, cy, width, height, distortion,
                    nearest=false, front_tolerance=None, min_depth=0.0, num_threads=None))]
#[allow(clippy::too_many_arguments)]
fn synthetic_depth<'py>(
    py: Python<'py>,
    points: &Bound<'py, PyAny>,
    t_device_reference: PyReadonlyArray2<'_, f64>,
    fx: f64,
    fy: f64,
    cx: f64,
    cy: f64,
    width: usize,
    height: usize,
    distortion: Vec<f64>,
    nearest: bool,
    front_tolerance: Option<f64>,
    min_depth: f64,
    num_threads: Option<usize>,
) -> PyResult<(Image<'py, f64>, Image<'py, u32>, Image<'py, f64>)> {
    let t = matrix4_from_numpy("t_device_reference", &t_device_reference)?;
    let mut dist = [0.0; 5];
    match distortion.len() {
        0 => {}
        4 | 5 => dist[..distortion.len()].copy_from_slice(&distortion),
        n => {
            return Err(InvalidInputError::new_err(format!(
                "`distortion` must hold 0, 4 or 5 coefficients (k1, k2, p1, p2[, k3]), got {n}"
            )))
        }
    }
    let camera = core::DeviceCamera {
        intrinsics: Intrinsics { fx, fy, cx, cy },
        width,
        height,
        distortion: dist,
    };
    let pixel_depth = match (nearest, front_tolerance) {
        (true, _) => core::PixelDepth::Nearest,
        (false, Some(tolerance)) => core::PixelDepth::FrontMean { tolerance },
        (false, None) => core::PixelDepth::Mean,
    };
    let settings = core::RenderSettings { pixel_depth, min_depth, num_threads };
    // Read in place, without the GIL (the borrow keeps numpy from handing the array out as
    // writeable meanwhile); float32 is widened point by point in the core.
    let img = if let Ok(a) = points.extract::<PyReadonlyArray2<'_, f64>>() {
        let pts = point_rows("points", &a)?;
        py.detach(|| core::synthetic_depth(&pts, &t, &camera, &settings))
    } else if let Ok(a) = points.extract::<PyReadonlyArray2<'_, f32>>() {
        let pts = point_rows("points", &a)?;
        py.detach(|| core::synthetic_depth(&pts, &t, &camera, &settings))
    } else {
        return Err(InvalidTypeError::new_err(
            "`points` must be a 2-D float64 or float32 array of shape (N, 3)",
        ));
    }
    .py_err()?;
    Ok((
        flat_to_numpy(py, img.depth, height, width),
        flat_to_numpy(py, img.count, height, width),
        flat_to_numpy(py, img.spread, height, width),
    ))
}

/// `(H, W) float64`: the depth of the first triangle each pixel centre's ray meets, NaN where
/// none (a pinhole camera; `rangefuse_core::raster::mesh_depth`).
#[pyfunction]
#[pyo3(signature = (vertices, triangles, t_camera_mesh, fx, fy, cx, cy, width, height,
                    min_depth=1e-6, num_threads=None))]
#[allow(clippy::too_many_arguments)]
fn mesh_depth<'py>(
    py: Python<'py>,
    vertices: PyReadonlyArray2<'_, f64>,
    triangles: PyReadonlyArray2<'_, u32>,
    t_camera_mesh: PyReadonlyArray2<'_, f64>,
    fx: f64,
    fy: f64,
    cx: f64,
    cy: f64,
    width: usize,
    height: usize,
    min_depth: f64,
    num_threads: Option<usize>,
) -> PyResult<Image<'py, f64>> {
    let t = matrix4_from_numpy("t_camera_mesh", &t_camera_mesh)?;
    let camera = core::DeviceCamera::pinhole(Intrinsics { fx, fy, cx, cy }, width, height);
    let v = point_rows("vertices", &vertices)?;
    let tri = point_rows("triangles", &triangles)?;
    let depth = py
        .detach(|| {
            rangefuse_core::raster::mesh_depth(&v, &tri, &t, &camera, min_depth, num_threads)
        })
        .py_err()?;
    Ok(flat_to_numpy(py, depth, height, width))
}

/// Per-pixel count, mean and standard deviation of depth frames, folded one at a time.
#[pyclass(module = "rangefuse._core")]
pub struct FrameStack {
    inner: core::FrameStack,
}

#[pymethods]
impl FrameStack {
    #[new]
    #[pyo3(signature = (width, height, num_threads=None))]
    fn new(width: usize, height: usize, num_threads: Option<usize>) -> PyResult<Self> {
        Ok(Self { inner: core::FrameStack::new(width, height, num_threads).py_err()? })
    }

    /// `(height, width)`.
    #[getter]
    fn shape(&self) -> (usize, usize) {
        self.inner.shape()
    }

    /// Frames pushed so far.
    #[getter]
    fn frames(&self) -> usize {
        self.inner.frames()
    }

    fn push_u16(
        &mut self,
        py: Python<'_>,
        frame: PyReadonlyArray2<'_, u16>,
        depth_scale: f64,
    ) -> PyResult<()> {
        let f = owned_vec(&frame);
        let inner = &mut self.inner;
        py.detach(|| inner.push(&f, depth_scale)).py_err()
    }

    fn push_f32(
        &mut self,
        py: Python<'_>,
        frame: PyReadonlyArray2<'_, f32>,
        depth_scale: f64,
    ) -> PyResult<()> {
        let f = owned_vec(&frame);
        let inner = &mut self.inner;
        py.detach(|| inner.push(&f, depth_scale)).py_err()
    }

    fn push_f64(
        &mut self,
        py: Python<'_>,
        frame: PyReadonlyArray2<'_, f64>,
        depth_scale: f64,
    ) -> PyResult<()> {
        let f = owned_vec(&frame);
        let inner = &mut self.inner;
        py.detach(|| inner.push(&f, depth_scale)).py_err()
    }

    /// `(count (H, W) uint32, mean (H, W) float64, std (H, W) float64)`; NaN where masked.
    fn statistics<'py>(
        &self,
        py: Python<'py>,
        min_count: u32,
    ) -> PyResult<(Image<'py, u32>, Image<'py, f64>, Image<'py, f64>)> {
        let (h, w) = self.inner.shape();
        let s = self.inner.statistics(min_count).py_err()?;
        Ok((
            flat_to_numpy(py, s.count, h, w),
            flat_to_numpy(py, s.mean, h, w),
            flat_to_numpy(py, s.std, h, w),
        ))
    }
}

/// Adds this module's functions to `_core`.
pub fn register(m: &Bound<'_, PyModule>) -> PyResult<()> {
    m.add_function(wrap_pyfunction!(synthetic_depth, m)?)?;
    m.add_function(wrap_pyfunction!(mesh_depth, m)?)?;
    m.add_class::<FrameStack>()?;
    Ok(())
}
