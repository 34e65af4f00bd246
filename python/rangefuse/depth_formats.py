"""Depth-image encodings of the common RGB-D data sets, and the checks that catch a wrong one.

A depth PNG is a 16-bit integer per pixel whose meaning the file does not say. The presets
(``--depth-format``):

``kinect-mm``
    millimetres (a Kinect's registered depth, libfreenect's ``FREENECT_DEPTH_MM``, Azure
    Kinect, RealSense at its default scale); 0 = no reading.
``tum``
    the TUM RGB-D benchmark (Sturm et al.): value = 5000 x metres; 0 = no reading.
``sun``
    SUN RGB-D (Song et al.): millimetres with the 16 bits rotated left by 3, so
    ``mm = (v >> 3) | (v << 13)`` (16-bit); 0 = no reading.
``nyu-raw``
    NYU Depth V2's raw Kinect v1 frames (Silberman et al.): 11-bit disparity in a PGM whose
    header says big-endian samples but which stores them little-endian (as libfreenect's
    fakenect does), depth_m = 351.3 / (1092.5 - d), Open3D's NYU conversion; 2047 = none.

Without a preset and without an explicit scale, an image is read as millimetres after three
checks, each an error naming the file and the preset that reads it: an 8-bit image is not a
depth image; a 16-bit PGM whose samples fit 11 bits only when byte-swapped is a raw disparity
(nyu-raw); an image of 16 or more distinct values whose low 3 bits are all 000 or 001 is
bit-rotated (sun: of true millimetres 1 value in 4 is); and a median depth beyond 10 m
(libfreenect's ``FREENECT_DEPTH_MM_MAX_VALUE``, past every structured-light and ToF camera's
range) is not millimetres (tum reads 5000 per metre).
"""

from __future__ import annotations

from pathlib import Path
from typing import Dict, Optional

import numpy as np

from .errors import FileFormatError, InvalidInputError

#: The presets and what each reads (see the module docstring).
DEPTH_FORMATS: Dict[str, str] = {
    "kinect-mm": "16-bit millimetres (Kinect, Azure Kinect, RealSense)",
    "tum": "TUM RGB-D: 16-bit, 5000 per metre",
    "sun": "SUN RGB-D: 16-bit millimetres, bits rotated left by 3",
    "nyu-raw": "NYU Depth V2 raw: Kinect v1 11-bit disparity, little-endian PGM",
}

#: The farthest median depth (m) a millimetre image is believed to hold.
MAX_MEDIAN_M = 10.0

# NYU Depth V2's raw-disparity conversion (Open3D's RGBDImageFactory): depth_m = A / (B - d).
_NYU_A, _NYU_B = 351.3, 1092.5
_KINECT_NO_DISPARITY = 2047


def check_depth_format(depth_format: Optional[str], option: str = "depth_format") -> None:
    """Raise InvalidInputError unless ``depth_format`` is None or one of DEPTH_FORMATS."""
    if depth_format is not None and depth_format not in DEPTH_FORMATS:
        raise InvalidInputError(
            f"`{option}` must be one of {', '.join(DEPTH_FORMATS)}, got {depth_format!r}"
        )


def _hint(fmt: str) -> str:
    return f"`--depth-format {fmt}` (depth_format={fmt!r}) reads it"


def read_pgm16_little_endian(p: Path) -> np.ndarray:
    """A P5 PGM's samples read as little-endian uint16 (the fakenect / NYU raw layout)."""
    from .capture.recording import read_pnm

    img = read_pnm(p, little_endian_16bit=True)
    if img.ndim != 2 or img.dtype != np.uint16:
        raise FileFormatError(f"{p}: nyu-raw needs a 16-bit one-channel PGM, got {img.dtype}")
    return img


def decode(p: Path, img: np.ndarray, depth_format: str) -> np.ndarray:
    """The depth in metres (float64, 0 = none) of the integer image ``img`` in a preset."""
    v = img.astype(np.uint32)
    if depth_format == "kinect-mm":
        return v * 0.001
    if depth_format == "tum":
        return v / 5000.0
    if depth_format == "sun":
        return (((v >> 3) | (v << 13)) & 0xFFFF) * 0.001
    if depth_format == "nyu-raw":
        if v.max(initial=0) > _KINECT_NO_DISPARITY:
            raise FileFormatError(
                f"{p}: values up to {int(v.max())} are not 11-bit Kinect disparities (nyu-raw)"
            )
        d = v.astype(np.float64)
        ok = (d < _KINECT_NO_DISPARITY) & (d < _NYU_B)
        out = np.zeros(d.shape)
        out[ok] = _NYU_A / (_NYU_B - d[ok])
        return out
    raise InvalidInputError(f"`depth_format` must be one of {', '.join(DEPTH_FORMATS)}")


def check_unlabelled(p: Path, img: np.ndarray) -> None:
    """The checks of an image read as millimetres by default (see the module docstring)."""
    if img.dtype == np.uint8 or img.dtype == np.int8:
        raise FileFormatError(
            f"{p}: an 8-bit image is not a depth image (depth images are 16-bit PNG/TIFF, or "
            "NPY in metres)"
        )
    if img.dtype != np.uint16:
        return
    if p.suffix.lower() in (".pgm", ".pnm"):
        swapped = img.byteswap()
        if img.max(initial=0) > _KINECT_NO_DISPARITY >= swapped.max(initial=0):
            raise FileFormatError(
                f"{p}: byte-swapped samples that fit 11 bits: a raw Kinect disparity stored "
                f"little-endian (NYU Depth V2 raw, fakenect); {_hint('nyu-raw')}"
            )
    valid = img[img > 0]
    # Rotated left by 3, a value's low 3 bits are the millimetres' top 3 bits: 0 below 8.2 m,
    # 1 up to 16.4 m (beyond every depth camera's range). Of true millimetres the low 3 bits
    # are 0 or 1 for one distinct value in 4: all of 16 or more distinct values is the
    # rotation (true millimetres do that with a probability below 1e-9).
    distinct = np.unique(valid)
    share8 = float(np.mean((distinct & 7) <= 1)) if distinct.size else 0.0
    if distinct.size >= 16 and share8 >= 0.99:
        raise FileFormatError(
            f"{p}: {100 * share8:.0f}% of the depth values end in the bits 000 or 001: "
            f"millimetres with their bits rotated (SUN RGB-D); {_hint('sun')}, "
            "`--depth-format kinect-mm` reads it as millimetres"
        )
    if valid.size and float(np.median(valid)) * 0.001 > MAX_MEDIAN_M:
        med = float(np.median(valid)) * 0.001
        raise FileFormatError(
            f"{p}: median depth {med:.1f} m if millimetres, beyond {MAX_MEDIAN_M:g} m: not "
            f"millimetres? A TUM RGB-D image (5000 per metre): {_hint('tum')}; or give "
            "`--depth-scale` (metres per unit)"
        )


__all__ = ["DEPTH_FORMATS", "MAX_MEDIAN_M", "check_depth_format", "check_unlabelled", "decode"]
