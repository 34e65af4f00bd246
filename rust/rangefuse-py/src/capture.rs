//! Binding of the Kinect v1 stream assembly and depth unpacking (`rangefuse_core::kinect_stream`).

use numpy::{PyArray2, PyReadonlyArray1};
use pyo3::prelude::*;
use pyo3::types::{PyBytes, PyDict};
use rangefuse_core::kinect_stream as core;

use crate::convert::flat_to_numpy;
use crate::errors::{IntoPyResult, InvalidInputError};

type FrameOut<'py> = (Bound<'py, PyBytes>, u32);

fn frame_out(py: Python<'_>, f: core::AssembledFrame) -> FrameOut<'_> {
    (PyBytes::new(py, &f.data), f.timestamp)
}

/// Assembles the packets of one Kinect stream ("depth" or "video") into frames.
#[pyclass(module = "rangefuse._core")]
pub struct KinectStreamAssembler {
    inner: core::FrameAssembler,
}

#[pymethods]
impl KinectStreamAssembler {
    #[new]
    #[pyo3(signature = (stream, frame_len, payload_len=None))]
    fn new(stream: &str, frame_len: usize, payload_len: Option<usize>) -> PyResult<Self> {
        let kind = match stream {
            "depth" => core::StreamKind::Depth,
            "video" => core::StreamKind::Video,
            _ => {
                return Err(InvalidInputError::new_err(format!(
                    "`stream` must be 'depth' or 'video', got {stream:?}"
                )))
            }
        };
        let pl = payload_len.unwrap_or(kind.payload_len());
        Ok(Self { inner: core::FrameAssembler::with_payload_len(kind, frame_len, pl).py_err()? })
    }

    #[getter]
    fn frame_len(&self) -> usize {
        self.inner.frame_len()
    }

    /// `(frame bytes, end-packet timestamp)` when `packet` completes a frame, else None.
    fn push<'py>(&mut self, py: Python<'py>, packet: &[u8]) -> Option<FrameOut<'py>> {
        self.inner.push(packet).map(|f| frame_out(py, f))
    }

    /// Every packet of an isochronous transfer (packet i at byte i * slot_len, lengths[i]
    /// bytes); the frames completed, in order.
    fn push_slots<'py>(
        &mut self,
        py: Python<'py>,
        buffer: &[u8],
        slot_len: usize,
        lengths: Vec<usize>,
    ) -> PyResult<Vec<FrameOut<'py>>> {
        let frames = self.inner.push_slots(buffer, slot_len, &lengths).py_err()?;
        Ok(frames.into_iter().map(|f| frame_out(py, f)).collect())
    }

    /// The counters: packets, empty_packets, bad_packets, unsynced_packets, lost_packets,
    /// frames, dropped_frames.
    fn stats<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyDict>> {
        let s = self.inner.stats();
        let d = PyDict::new(py);
        d.set_item("packets", s.packets)?;
        d.set_item("empty_packets", s.empty_packets)?;
        d.set_item("bad_packets", s.bad_packets)?;
        d.set_item("unsynced_packets", s.unsynced_packets)?;
        d.set_item("lost_packets", s.lost_packets)?;
        d.set_item("frames", s.frames)?;
        d.set_item("dropped_frames", s.dropped_frames)?;
        Ok(d)
    }
}

/// `(height, width)` uint16 from MSB-first packed depth (`bits` 10 or 11).
#[pyfunction]
fn unpack_kinect_depth<'py>(
    py: Python<'py>,
    data: &[u8],
    width: usize,
    height: usize,
    bits: u32,
) -> PyResult<Bound<'py, PyArray2<u16>>> {
    let n = width.checked_mul(height).ok_or_else(|| {
        InvalidInputError::new_err(format!("`width` x `height` overflows: {width} x {height}"))
    })?;
    let v = match bits {
        11 => py.detach(|| core::unpack_11bit(data, n)),
        10 => py.detach(|| core::unpack_10bit(data, n)),
        _ => {
            return Err(InvalidInputError::new_err(format!("`bits` must be 10 or 11, got {bits}")))
        }
    }
    .py_err()?;
    Ok(flat_to_numpy(py, v, height, width))
}

/// MSB-first packed bytes of uint16 `values` (`bits` 10 or 11).
#[pyfunction]
fn pack_kinect_depth<'py>(
    py: Python<'py>,
    values: PyReadonlyArray1<'_, u16>,
    bits: u32,
) -> PyResult<Bound<'py, PyBytes>> {
    let v: Vec<u16> = values.as_array().iter().copied().collect();
    let out = py.detach(|| core::pack_bits(&v, bits)).py_err()?;
    Ok(PyBytes::new(py, &out))
}

/// LZF-decompressed `data`, exactly `out_len` bytes (PCD `binary_compressed`).
#[pyfunction]
fn lzf_decompress<'py>(
    py: Python<'py>,
    data: &[u8],
    out_len: usize,
) -> PyResult<Bound<'py, PyBytes>> {
    let out = py.detach(|| rangefuse_core::lzf_decompress(data, out_len)).py_err()?;
    Ok(PyBytes::new(py, &out))
}

pub fn register(m: &Bound<'_, PyModule>) -> PyResult<()> {
    m.add_class::<KinectStreamAssembler>()?;
    m.add_function(wrap_pyfunction!(lzf_decompress, m)?)?;
    m.add_function(wrap_pyfunction!(unpack_kinect_depth, m)?)?;
    m.add_function(wrap_pyfunction!(pack_kinect_depth, m)?)?;
    Ok(())
}
