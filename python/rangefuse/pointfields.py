"""Per-point attributes: rangefuse's names in memory, the standard names in files.

In memory (:class:`rangefuse.io.PointCloud.fields`) colours are one ``rgb`` ``(N, 3)`` uint8
field (``rgba`` ``(N, 4)`` with alpha; LAS keeps its 16-bit ``uint16``), normals one
``normals`` ``(N, 3)`` float field, and scalars keep their names (``intensity``, ...).

In files they get the names other tools look for:

- PLY and XYZ/CSV: ``red green blue [alpha]`` as uchar, ``nx ny nz``;
- PCD: PCL's packed ``rgb`` (the bytes ``0x00RRGGBB`` of a ``uint32`` stored as ``F 4``, so
  that PCL's ``PointXYZRGB`` reads it) or ``rgba`` (``0xAARRGGBB`` as ``U 4``), and
  ``normal_x normal_y normal_z``.

Other ``(N, k)`` fields become ``name_0 ... name_{k-1}``.
"""

from __future__ import annotations

from typing import Dict, Mapping

import numpy as np

from .errors import InvalidInputError

__all__ = ["from_file_fields", "pack_rgb", "to_file_fields", "unpack_rgb"]

_NORMAL_NAMES = {"ply": ("nx", "ny", "nz"), "pcd": ("normal_x", "normal_y", "normal_z")}
_COLOUR_NAMES = ("red", "green", "blue", "alpha")


def pack_rgb(colours: np.ndarray) -> np.ndarray:
    """Pack ``(N, 3)`` RGB or ``(N, 4)`` RGBA uint8 colours into PCL's ``(N,)`` uint32
    ``0xAARRGGBB`` (alpha 0 for RGB)."""
    c = colours.astype(np.uint32)
    a = c[:, 3] if c.shape[1] == 4 else np.zeros(len(c), np.uint32)
    return (a << 24) | (c[:, 0] << 16) | (c[:, 1] << 8) | c[:, 2]


def unpack_rgb(packed: np.ndarray, *, alpha: bool = False) -> np.ndarray:
    """PCL's packed colours (``(N,)`` float32 or uint32 holding ``0xAARRGGBB``) as ``(N, 3)``
    RGB or, with ``alpha``, ``(N, 4)`` RGBA uint8."""
    u = np.ascontiguousarray(packed).view(np.uint32)
    channels = [(u >> 16) & 0xFF, (u >> 8) & 0xFF, u & 0xFF] + ([u >> 24] if alpha else [])
    return np.column_stack(channels).astype(np.uint8)


def _as_colours(name: str, value: np.ndarray, width: int) -> np.ndarray:
    if value.ndim != 2 or value.shape[1] != width:
        raise InvalidInputError(f"field `{name}` must have shape (N, {width}), got {value.shape}")
    if value.dtype == np.uint8:
        return value
    if value.dtype.kind not in "iu" or (value.size and (value.min() < 0 or value.max() > 255)):
        raise InvalidInputError(
            f"field `{name}` must hold integer colours 0-255 (uint8), got {value.dtype}"
            + (f" in [{value.min()}, {value.max()}]" if value.size else "")
        )
    return value.astype(np.uint8)


def to_file_fields(fields: Mapping[str, np.ndarray], n: int, fmt: str) -> Dict[str, np.ndarray]:
    """The ``(N,)`` columns a file of format ``fmt`` ("ply", "pcd" or "text") holds for
    ``fields``, in order, under the standard names (module docstring).

    Raises
    ------
    InvalidInputError
        A field whose length is not ``n``, colours that are not integers 0-255, normals that
        are not ``(N, 3)``.
    """
    out: Dict[str, np.ndarray] = {}
    for name, arr in fields.items():
        a = np.asarray(arr)
        if a.shape[:1] != (n,):
            raise InvalidInputError(f"field `{name}` has shape {a.shape}, expected ({n}, ...)")
        if name in ("rgb", "rgba") and a.ndim == 2:
            c = _as_colours(name, a, 3 if name == "rgb" else 4)
            if fmt == "pcd":
                packed = pack_rgb(c)
                out[name] = packed.view(np.float32) if name == "rgb" else packed
            else:
                out.update(zip(_COLOUR_NAMES, c.T))
        elif name == "normals":
            if a.ndim != 2 or a.shape[1] != 3:
                raise InvalidInputError(f"field `normals` must have shape (N, 3), got {a.shape}")
            if fmt == "pcd":  # PCL's PointNormal layout: float32 unit vectors
                out.update(zip(_NORMAL_NAMES["pcd"], a.T.astype(np.float32)))
            else:
                out.update(zip(_NORMAL_NAMES["ply"], a.T))
        elif a.ndim == 1:
            out[name] = a
        else:
            for j in range(a.shape[1]):
                out[f"{name}_{j}"] = a[:, j]
    return out


def _take(fields: Dict[str, np.ndarray], names: tuple) -> np.ndarray | None:
    if all(k in fields and np.ndim(fields[k]) == 1 for k in names):
        return np.column_stack([fields.pop(k) for k in names])
    return None


def from_file_fields(fields: Mapping[str, np.ndarray]) -> Dict[str, np.ndarray]:
    """The in-memory fields of the columns a file held: ``red green blue [alpha]`` and packed
    ``rgb`` / ``rgba`` become ``rgb`` / ``rgba`` uint8 (16-bit colours stay uint16), ``nx ny
    nz`` and ``normal_x normal_y normal_z`` become ``normals``; the rest is kept."""
    out = dict(fields)
    for key in ("rgb", "rgba"):
        v = out.get(key)
        if v is not None and v.ndim == 1 and v.dtype.itemsize == 4 and v.dtype.kind in "fiu":
            out[key] = unpack_rgb(v, alpha=key == "rgba")
    for names, key in ((_COLOUR_NAMES, "rgba"), (_COLOUR_NAMES[:3], "rgb")):
        if key in out:
            continue
        c = _take(out, names)
        if c is not None:
            if c.dtype.kind == "f" and np.all((c == np.round(c)) & (c >= 0) & (c <= 65535)):
                c = c.astype(np.uint16)  # colours read back from a text file
            if c.dtype.kind in "iu" and (c.size == 0 or c.max() <= 255):
                c = c.astype(np.uint8)
            out[key] = c
    for names in _NORMAL_NAMES.values():
        if "normals" not in out:
            nrm = _take(out, names)
            if nrm is not None:
                out["normals"] = nrm
    return out
