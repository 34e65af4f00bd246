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

type SweepOut<'py> = (Bound<'py, PyArray2<f32>>, f64, f64, f64, Bound<'py, PyArray2<f64>>, u64);

/// One V-step: `(memberships (N, K) float32, cost_sum, new_entropy, coupling_sum,
/// stats (K, 3 + 2 C^2) float64 [weight, weight_gb, weight_gb2, f_a (C*C), f_f (C*C)],
/// labels_changed)`.
#[pyfunction]
#[pyo3(signature = (features, gb, gb2, mask, memberships, coupling, coupling_scale, terms,
                    biased, lam, num_threads=None))]
#[allow(clippy::too_many_arguments)]
fn segment_sweep<'py>(
    py: Python<'py>,
    features: PyReadonlyArray2<'_, f32>,
    gb: PyReadonlyArray1<'_, f32>,
    gb2: PyReadonlyArray1<'_, f32>,
    mask: PyReadonlyArray1<'_, u8>,
    memberships: PyReadonlyArray2<'_, f32>,
    coupling: PyReadonlyArray2<'_, f32>,
    coupling_scale: Option<PyReadonlyArray1<'_, f32>>,
    terms: &Bound<'_, PyDict>,
    biased: Vec<bool>,
    lam: f64,
    num_threads: Option<usize>,
) -> PyResult<SweepOut<'py>> {
    let (n, c) = (features.shape()[0], features.shape()[1]);
    let k = memberships.shape()[1];
    let t = terms_from_dict(terms, k, c)?;
    let (f, gb, gb2, m) = (owned_vec(&features), owned_vec(&gb), owned_vec(&gb2), owned_vec(&mask));
    let (v, cpl) = (owned_vec(&memberships), owned_vec(&coupling));
    let scale: Option<Vec<f32>> = coupling_scale.as_ref().map(owned_vec);
    let out = py
        .detach(|| {
            let input = core::SweepInputs {
                features: &f,
                gb: &gb,
                gb2: &gb2,
                mask: &m,
                memberships: &v,
                coupling: &cpl,
                coupling_scale: scale.as_deref(),
            };
            core::membership_sweep(&input, &t, &biased, lam, num_threads)
        })
        .py_err()?;
    let s = &out.stats;
    let cc = c * c;
    let mut stats = Vec::with_capacity(k * (3 + 2 * cc));
    for i in 0..k {
        stats.extend([s.weight[i], s.weight_gb[i], s.weight_gb2[i]]);
        stats.extend_from_slice(&s.f_a[i * cc..(i + 1) * cc]);
        stats.extend_from_slice(&s.f_f[i * cc..(i + 1) * cc]);
    }
    Ok((
        flat_to_numpy(py, out.memberships, n, k),
        out.cost_sum,
        out.new_entropy,
        out.coupling_sum,
        flat_to_numpy(py, stats, k, 3 + 2 * cc),
        out.labels_changed,
    ))
}

type BiasOut<'py> = (Bound<'py, PyArray1<f32>>, Bound<'py, PyArray1<f32>>);

/// `(num (N,) float32, den (N,) float32)` of the bias step.
#[pyfunction]
#[pyo3(signature = (features, memberships, mask, terms, biased, num_threads=None))]
fn segment_bias_terms<'py>(
    py: Python<'py>,
    features: PyReadonlyArray2<'_, f32>,
    memberships: PyReadonlyArray2<'_, f32>,
    mask: PyReadonlyArray1<'_, u8>,
    terms: &Bound<'_, PyDict>,
    biased: Vec<bool>,
    num_threads: Option<usize>,
) -> PyResult<BiasOut<'py>> {
    let c = features.shape()[1];
    let k = memberships.shape()[1];
    let t = terms_from_dict(terms, k, c)?;
    let (f, v, m) = (owned_vec(&features), owned_vec(&memberships), owned_vec(&mask));
    let (num, den) =
        py.detach(|| core::bias_terms(&f, &v, &m, &t, &biased, num_threads)).py_err()?;
    Ok((vec_to_numpy(py, num), vec_to_numpy(py, den)))
}

/// Adds this module's functions to `_core`.
pub fn register(m: &Bound<'_, PyModule>) -> PyResult<()> {
    m.add_function(wrap_pyfunction!(segment_sweep, m)?)?;
    m.add_function(wrap_pyfunction!(segment_bias_terms, m)?)?;
    Ok(())
}
