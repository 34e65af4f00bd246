//! The one place where core errors become Python exceptions.
//!
//! The exception classes are defined in Python (`rangefuse.errors`), so that they can inherit
//! from both `RangefuseError` and the matching builtin (`ValueError`, `TypeError`).

use pyo3::PyErr;
use rangefuse_core::Error;

pyo3::import_exception!(rangefuse.errors, RangefuseError);
pyo3::import_exception!(rangefuse.errors, InvalidInputError);
pyo3::import_exception!(rangefuse.errors, DegenerateInputError);
pyo3::import_exception!(rangefuse.errors, RegistrationError);
pyo3::import_exception!(rangefuse.errors, FileFormatError);

/// Maps a core error to its Python exception: bad input to `ValueError` subclasses, everything
/// else to `RangefuseError`.
pub fn to_py(err: Error) -> PyErr {
    let msg = err.to_string();
    match err {
        Error::TooFewPoints { .. }
        | Error::NonFinite { .. }
        | Error::CoordinateTooLarge { .. }
        | Error::ShapeMismatch { .. }
        | Error::InvalidParameter { .. }
        | Error::NotRigid { .. }
        | Error::IndexOutOfRange { .. }
        | Error::CorruptData { .. } => InvalidInputError::new_err(msg),
        Error::Degenerate { .. } => DegenerateInputError::new_err(msg),
        Error::RegistrationFailed { .. } => RegistrationError::new_err(msg),
        Error::FileFormat { .. } | Error::Io { .. } => FileFormatError::new_err(msg),
        Error::ThreadPool { .. } => RangefuseError::new_err(msg),
        // The core enum is non_exhaustive: a variant added later is still reported.
        _ => RangefuseError::new_err(msg),
    }
}

/// A `Result` whose error is already a Python exception.
pub trait IntoPyResult<T> {
    /// Maps the error with [`to_py`].
    fn py_err(self) -> pyo3::PyResult<T>;
}

impl<T> IntoPyResult<T> for rangefuse_core::Result<T> {
    fn py_err(self) -> pyo3::PyResult<T> {
        self.map_err(to_py)
    }
}
