//! `rangefuse._core`: the pyo3 binding of rangefuse-core.
//!
//! Each function checks shapes, copies the numpy input into owned Rust data, runs the core with
//! the GIL released (`py.detach`), and converts the result back. No algorithm lives here.

use pyo3::prelude::*;

mod capture;
mod convert;
mod coreg;
mod depth;
mod elevation;
mod errors;
mod geometry;
mod global;
mod nn;
mod ptx;
mod registration;
mod segment;
mod window;

/// The compiled module; users import from `rangefuse`, never from here.
#[pymodule]
fn _core(m: &Bound<'_, PyModule>) -> PyResult<()> {
    m.add("__version__", env!("CARGO_PKG_VERSION"))?;
    nn::register(m)?;
    registration::register(m)?;
    geometry::register(m)?;
    depth::register(m)?;
    segment::register(m)?;
    coreg::register(m)?;
    capture::register(m)?;
    window::register(m)?;
    global::register_module(m)?;
    elevation::register(m)?;
    ptx::register(m)?;
    Ok(())
}
