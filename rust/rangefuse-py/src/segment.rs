//! Binding of the segmentation kernels (`rangefuse_core::segment`).

use numpy::{PyArray1, PyArray2, PyReadonlyArray1, PyReadonlyArray2, PyUntypedArrayMethods};
use pyo3::prelude::*;
use pyo3::types::PyDict;
use rangefuse_core::segment as core;

use crate::convert::{flat_to_numpy, owned_vec, vec_to_numpy};
use crate::errors::{IntoPyResult, InvalidInputError};

/// The per-class terms from a dict of float64 arrays (see `MixtureTerms`).
fn terms_from_dict(
    d: &Bound<'_, PyDict>,
    classes: usize,
    channels: usize,
) -> PyResult<core::MixtureTerms> {
    let get = |key: &str| -> PyResult<Vec<f64>> {
        let item = d
            .get_item(key)?
            .ok_or_else(|| InvalidInputError::new_err(format!("`terms` lacks `{key}`")))?;
        let arr: PyReadonlyArray1<'_, f64> = item.extract()?;
        Ok(owned_vec(&arr))
    };
    let diagonal: bool = match d.get_item("diagonal")? {
        Some(v) => v.extract()?,
        None => return Err(InvalidInputError::new_err("`terms` lacks `diagonal`")),
    };
    Ok(core::MixtureTerms {
        classes,
        channels,
        diagonal,
        precision: get("precision")?,
        means: get("means")?,
        log_norm: get("log_norm")?,
    })
}

/// The statistics as one `(K, 3 + 2 C^2)` array: weight, weight_gb, weight_gb2, f_a, f_f.
fn stats_to_numpy<'py>(py: Python<'py>, s: &core::SufficientStats) -> Bound<'py, PyArray2<f64>> {
    let (k, cc) = (s.classes, s.channels * s.channels);
    let mut stats = Vec::with_capacity(k * (3 + 2 * cc));
    for i in 0..k {
        stats.extend([s.weight[i], s.weight_gb[i], s.weight_gb2[i]]);
        stats.extend_from_slice(&s.f_a[i * cc..(i + 1) * cc]);
        stats.extend_from_slice(&s.f_f[i * cc..(i + 1) * cc]);
    }
    flat_to_numpy(py, stats, k, 3 + 2 * cc)
}

type SweepOut<'py> = (Bound<'py, PyArray2<f32>>, f64, f64, f64, Bound<'py, PyArray2<f64>>, u64);
type BiasOut<'py> = (Bound<'py, PyArray2<f32>>, Bound<'py, PyArray2<f32>>);

/// One image for the segmentation's iterations: the features `(C, N)` planes, the mask `(N,)`,
/// the image width and the coupling's per-pixel scale `(N,)`, copied once into owned data, so
/// that each sweep copies only what changes (the memberships, the coupling, the filtered
/// bias).
#[pyclass(frozen, module = "rangefuse._core")]
pub struct SegmentFrame {
    features: Vec<f32>,
    channels: usize,
    mask: Vec<u8>,
    width: usize,
    coupling_scale: Option<Vec<f32>>,
}

#[pymethods]
impl SegmentFrame {
    #[new]
    #[pyo3(signature = (features, mask, width, coupling_scale=None))]
    fn new(
        features: PyReadonlyArray2<'_, f32>,
        mask: PyReadonlyArray1<'_, u8>,
        width: usize,
        coupling_scale: Option<PyReadonlyArray1<'_, f32>>,
    ) -> PyResult<Self> {
        Ok(Self {
            features: owned_vec(&features),
            channels: features.shape()[0],
            mask: owned_vec(&mask),
            width,
            coupling_scale: coupling_scale.as_ref().map(owned_vec),
        })
    }

    /// One V-step (memberships and coupling `(K, N)` planes): `(memberships (K, N) float32,
    /// cost_sum, new_entropy, coupling_sum, stats (K, 3 + 2 C^2) float64 [weight, weight_gb,
    /// weight_gb2, f_a (C*C), f_f (C*C)], labels_changed)`.
    #[pyo3(signature = (gb, gb2, memberships, coupling, terms, biased, lam, num_threads=None))]
    #[allow(clippy::too_many_arguments)]
    fn sweep<'py>(
        &self,
        py: Python<'py>,
        gb: PyReadonlyArray1<'_, f32>,
        gb2: PyReadonlyArray1<'_, f32>,
        memberships: PyReadonlyArray2<'_, f32>,
        coupling: PyReadonlyArray2<'_, f32>,
        terms: &Bound<'_, PyDict>,
        biased: Vec<bool>,
        lam: f64,
        num_threads: Option<usize>,
    ) -> PyResult<SweepOut<'py>> {
        let (k, n) = (memberships.shape()[0], memberships.shape()[1]);
        let t = terms_from_dict(terms, k, self.channels)?;
        let (gb, gb2) = (owned_vec(&gb), owned_vec(&gb2));
        let (v, cpl) = (owned_vec(&memberships), owned_vec(&coupling));
        let out = py
            .detach(|| {
                let input = core::SweepInputs {
                    features: &self.features,
                    gb: &gb,
                    gb2: &gb2,
                    mask: &self.mask,
                    memberships: &v,
                    coupling: &cpl,
                    coupling_scale: self.coupling_scale.as_deref(),
                };
                core::membership_sweep(&input, &t, &biased, lam, num_threads)
            })
            .py_err()?;
        Ok((
            flat_to_numpy(py, out.memberships, k, n),
            out.cost_sum,
            out.new_entropy,
            out.coupling_sum,
            stats_to_numpy(py, &out.stats),
            out.labels_changed,
        ))
    }

    /// The statistics `(K, 3 + 2 C^2)` float64 of given memberships `(K, N)` (the layout of
    /// `sweep`'s).
    #[pyo3(signature = (gb, gb2, memberships, biased, diagonal, num_threads=None))]
    #[allow(clippy::too_many_arguments)]
    fn stats<'py>(
        &self,
        py: Python<'py>,
        gb: PyReadonlyArray1<'_, f32>,
        gb2: PyReadonlyArray1<'_, f32>,
        memberships: PyReadonlyArray2<'_, f32>,
        biased: Vec<bool>,
        diagonal: bool,
        num_threads: Option<usize>,
    ) -> PyResult<Bound<'py, PyArray2<f64>>> {
        let k = memberships.shape()[0];
        let (gb, gb2, v) = (owned_vec(&gb), owned_vec(&gb2), owned_vec(&memberships));
        let s = py
            .detach(|| {
                let input = core::StatsInputs {
                    features: &self.features,
                    gb: &gb,
                    gb2: &gb2,
                    mask: &self.mask,
                    memberships: &v,
                };
                core::membership_stats(&input, k, &biased, diagonal, num_threads)
            })
            .py_err()?;
        Ok(stats_to_numpy(py, &s))
    }

    /// `(num, den)` of the bias step, block means over `factor` x `factor` blocks: each
    /// `(H / factor, width / factor)` float32.
    #[pyo3(signature = (memberships, terms, biased, factor, num_threads=None))]
    fn bias_terms<'py>(
        &self,
        py: Python<'py>,
        memberships: PyReadonlyArray2<'_, f32>,
        terms: &Bound<'_, PyDict>,
        biased: Vec<bool>,
        factor: usize,
        num_threads: Option<usize>,
    ) -> PyResult<BiasOut<'py>> {
        let k = memberships.shape()[0];
        let t = terms_from_dict(terms, k, self.channels)?;
        let height = self.mask.len().checked_div(self.width).unwrap_or(0);
        let blocks = core::Blocks { width: self.width, height, factor };
        let v = owned_vec(&memberships);
        let (num, den) = py
            .detach(|| {
                core::bias_terms(&self.features, &v, &self.mask, &t, &biased, blocks, num_threads)
            })
            .py_err()?;
        let (rows, cols) = blocks.shape().py_err()?;
        Ok((flat_to_numpy(py, num, rows, cols), flat_to_numpy(py, den, rows, cols)))
    }
}

/// `(N,)` int32: the nearest centre (`(K, C)` float64) of each included pixel of `points`
/// `(C, N)`, -1 where `mask` is 0.
#[pyfunction]
#[pyo3(signature = (points, mask, centres, num_threads=None))]
fn segment_nearest<'py>(
    py: Python<'py>,
    points: PyReadonlyArray2<'_, f32>,
    mask: PyReadonlyArray1<'_, u8>,
    centres: PyReadonlyArray2<'_, f64>,
    num_threads: Option<usize>,
) -> PyResult<Bound<'py, PyArray1<i32>>> {
    if centres.shape()[1] != points.shape()[0] {
        return Err(InvalidInputError::new_err(format!(
            "`centres` must be (K, {}), got {:?}",
            points.shape()[0],
            centres.shape()
        )));
    }
    let (p, m, cen) = (owned_vec(&points), owned_vec(&mask), owned_vec(&centres));
    let lab = py.detach(|| core::nearest_centres(&p, &m, &cen, num_threads)).py_err()?;
    Ok(vec_to_numpy(py, lab))
}

/// Adds this module's functions to `_core`.
pub fn register(m: &Bound<'_, PyModule>) -> PyResult<()> {
    m.add_class::<SegmentFrame>()?;
    m.add_function(wrap_pyfunction!(segment_nearest, m)?)?;
    Ok(())
}
