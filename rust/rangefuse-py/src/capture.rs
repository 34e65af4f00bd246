//! Placeholder: filled by its owner this session.

use pyo3::prelude::*;

/// Adds this module's functions to `_core`.
pub fn register(_m: &Bound<'_, PyModule>) -> PyResult<()> {
    Ok(())
}
