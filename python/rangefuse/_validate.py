"""Argument checks shared by the public functions: shapes and dtypes, named in the errors."""

from __future__ import annotations

import os
import warnings
from typing import Any, Optional

import numpy as np

from .errors import InvalidInputError, InvalidTypeError
from .interop import point_array

_FLOAT_KINDS = (np.float64, np.float32)

#: The largest coordinate magnitude the core accepts (``points::MAX_COORDINATE``): squared
#: distances and covariances multiply two coordinate differences, and beyond 1e150 they
#: overflow f64.
MAX_COORDINATE = 1e150


def as_points(value: Any, name: str, *, min_count: int = 1) -> np.ndarray:
    """Return ``value`` as a C-contiguous ``(N, 3)`` float64 array, converted at most once.

    Accepts float64 or float32 in any memory order, and the point objects of
    :mod:`rangefuse.interop`. Finiteness is checked in the core, which reports the first bad row.
    """
    converted = point_array(value)  # Open3D / trimesh / rangefuse objects, __array__
    if converted is not None:
        value = converted
    if isinstance(value, np.ndarray):
        arr = value
    else:
        try:
            arr = np.asarray(value)
        except Exception as exc:  # ragged lists and the like
            raise InvalidInputError(f"`{name}` cannot be read as an (N, 3) array: {exc}") from exc
    if arr.dtype.type not in _FLOAT_KINDS:
        if arr.dtype.kind in "iu" and not isinstance(value, np.ndarray):
            arr = arr.astype(np.float64)  # plain Python lists of ints are fine
        else:
            raise InvalidTypeError(
                f"`{name}` must be a float64 or float32 array, got dtype {arr.dtype}"
            )
    if arr.ndim != 2 or arr.shape[1] != 3:
        raise InvalidInputError(f"`{name}` must have shape (N, 3), got {arr.shape}")
    if arr.shape[0] < min_count:
        raise InvalidInputError(
            f"`{name}` must have at least {min_count} point{'s' if min_count > 1 else ''}, "
            f"got {arr.shape[0]}"
        )
    return np.ascontiguousarray(arr, dtype=np.float64)


def as_matrix4(value: Any, name: str) -> np.ndarray:
    """Return ``value`` as a C-contiguous ``(4, 4)`` float64 array."""
    arr = np.asarray(value)
    if arr.dtype.kind not in "fiu":
        raise InvalidTypeError(f"`{name}` must be a numeric (4, 4) array, got dtype {arr.dtype}")
    if arr.shape != (4, 4):
        raise InvalidInputError(f"`{name}` must have shape (4, 4), got {arr.shape}")
    return np.ascontiguousarray(arr, dtype=np.float64)


def as_rigid(value: Any, name: str) -> np.ndarray:
    """A finite rigid ``(4, 4)`` transform (orthonormal rotation with det +1, last row
    ``0 0 0 1``) as float64, or raise naming ``name`` and what is wrong."""
    m = as_matrix4(value, name)
    if not np.all(np.isfinite(m)):
        raise InvalidInputError(f"`{name}` holds NaN or inf")
    if np.abs(m[3] - [0, 0, 0, 1]).max() > 1e-9:
        raise InvalidInputError(f"`{name}`: the last row must be 0 0 0 1, got {m[3].tolist()}")
    r = m[:3, :3]
    gram = r.T @ r
    det = float(np.linalg.det(r))
    if np.abs(gram - np.eye(3)).max() > 1e-6 or det < 0:
        lengths = ", ".join(f"{v:.6g}" for v in np.sqrt(np.clip(np.diag(gram), 0, None)))
        raise InvalidInputError(
            f"`{name}` is not a rigid transform: its rotation's columns have lengths {lengths} "
            f"and det {det:.6g} (a rotation's: 1, 1, 1 and det 1; scale and mirroring are not "
            "rigid)"
        )
    return m


def machine_parallelism() -> int:
    """The CPUs this process may run on (its affinity mask where the OS has one), at least 1."""
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except (AttributeError, OSError):
        return max(1, os.cpu_count() or 1)


def check_num_threads(num_threads: Optional[int]) -> Optional[int]:
    """``None`` (use the caller's pool) or a whole number >= 1, capped at the machine's
    parallelism with a :class:`RuntimeWarning` (more threads than CPUs only cost their
    creation and contention; the results do not depend on the count)."""
    if num_threads is None:
        return None
    if isinstance(num_threads, bool) or not isinstance(num_threads, (int, np.integer)):
        raise InvalidTypeError(
            f"`num_threads` must be None or an int, got {type(num_threads).__name__}"
        )
    if num_threads < 1:
        raise InvalidInputError(f"`num_threads` must be None or >= 1, got {num_threads}")
    cap = machine_parallelism()
    if num_threads > cap:
        warnings.warn(
            f"`num_threads` = {num_threads} exceeds the {cap} CPUs this process can use; "
            f"running with {cap}",
            RuntimeWarning,
            stacklevel=3,
        )
        return cap
    return int(num_threads)


def check_positive(value: Any, name: str) -> float:
    """A finite float > 0 (a number: not a string that parses as one)."""
    if isinstance(value, (str, bytes, bool)) or value is None:
        raise InvalidTypeError(f"`{name}` must be a number, got {type(value).__name__}")
    try:
        v = float(value)
    except (TypeError, ValueError) as exc:
        raise InvalidTypeError(f"`{name}` must be a number, got {type(value).__name__}") from exc
    if not np.isfinite(v) or v <= 0:
        raise InvalidInputError(f"`{name}` must be finite and > 0, got {value}")
    return v


def check_count(value: Any, name: str, *, minimum: int = 1) -> int:
    """A whole number >= ``minimum``."""
    if isinstance(value, bool) or not isinstance(value, (int, np.integer)):
        raise InvalidTypeError(f"`{name}` must be an int, got {type(value).__name__}")
    if value < minimum:
        raise InvalidInputError(f"`{name}` must be >= {minimum}, got {value}")
    return int(value)


def check_nonnegative(value: Any, name: str, *, allow_inf: bool = False) -> float:
    """A float >= 0 (a number: not a string that parses as one); ``inf`` only with
    ``allow_inf``."""
    if isinstance(value, (str, bytes, bool)) or value is None:
        raise InvalidTypeError(f"`{name}` must be a number, got {type(value).__name__}")
    try:
        v = float(value)
    except (TypeError, ValueError) as exc:
        raise InvalidTypeError(f"`{name}` must be a number, got {type(value).__name__}") from exc
    if np.isnan(v) or v < 0 or (np.isinf(v) and not allow_inf):
        finite = "" if allow_inf else "finite and "
        raise InvalidInputError(f"`{name}` must be {finite}>= 0, got {value}")
    return v


def as_mask(value: Any, name: str) -> np.ndarray:
    """A 2-D mask as bool (non-zero = set) from a bool or integer array, or a float one of
    whole numbers (0/1, 0/255: a mask read from an image); a float with fractions or NaN is a
    weight or probability map, whose threshold is the caller's to choose."""
    m = np.asarray(value)
    if m.dtype.kind not in "biuf":
        raise InvalidTypeError(f"`{name}` must be a bool or numeric array, got dtype {m.dtype}")
    if m.ndim != 2:
        raise InvalidInputError(f"`{name}` must be a 2-D (H, W) mask, got shape {m.shape}")
    if m.dtype.kind == "f" and not (np.isfinite(m).all() and (m == np.rint(m)).all()):
        raise InvalidInputError(
            f"`{name}` is a float array holding NaN or fractions (a weight, not a mask): give a "
            "bool mask (e.g. `weights > 0.5`)"
        )
    return m != 0
