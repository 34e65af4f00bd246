"""Organized range grids (the Cyberware laser-stripe scans of the Stanford repository).

An ASCII PLY with an ``element range_grid`` lists its vertices, then one line per grid cell:
``0`` for an empty cell, or ``1 <vertex index>``. :func:`read_range_grid` reads both with one
numpy parse of the vertex block and one pass over the grid lines (0.27 s for a bunny scan,
where a generic PLY reader parses every grid line as a list: 2.1-2.7 s); it is also the path
:func:`rangefuse.io.read_points` takes for such a file.
"""

from __future__ import annotations

import os
from dataclasses import dataclass, field
from pathlib import Path
from typing import Dict, List, Union

import numpy as np

from .errors import FileFormatError

PathLike = Union[str, "os.PathLike[str]"]

__all__ = ["RangeGrid", "read_range_grid"]


@dataclass(frozen=True)
class RangeGrid:
    """An organized range scan: ``points`` (N, 3) float64, ``index`` (rows, cols) int64 (the
    point at each grid cell, -1 where the scanner had no return), the file's ``obj_info``
    (the scanner's metadata, e.g. ``echo_lgincr``: the stage step) and ``fields``, the
    vertices' other properties (``confidence``, ``intensity``: (N,) float64) by name."""

    points: np.ndarray
    index: np.ndarray
    obj_info: Dict[str, str]
    fields: Dict[str, np.ndarray] = field(default_factory=dict)

    @property
    def valid(self) -> np.ndarray:
        """(rows, cols) bool: cells with a point."""
        return self.index >= 0

    def grid_points(self) -> np.ndarray:
        """(rows, cols, 3) float64, NaN in empty cells."""
        out = np.full(self.index.shape + (3,), np.nan)
        ok = self.valid
        out[ok] = self.points[self.index[ok]]
        return out


def read_range_grid(path: PathLike) -> RangeGrid:
    """Read an ASCII PLY range image with an ``element range_grid`` (the Stanford 3D Scanning
    Repository's Cyberware scans: ``obj_info num_cols/num_rows``, one list of 0 or 1 vertex
    indices per cell, row-major).

    Raises
    ------
    FileFormatError
        Not an ASCII PLY, no range grid, a grid of the wrong size, an index out of range.
    """
    p = Path(path)
    try:
        text = p.read_text(encoding="latin-1")
    except OSError as exc:
        raise FileFormatError(f"{p}: cannot be read ({exc.strerror})") from exc
    head, sep, body = text.partition("end_header\n")
    if not sep or not head.startswith("ply"):
        raise FileFormatError(f"{p}: not a PLY file")
    info: Dict[str, str] = {}
    n_vert = n_grid = None
    vprops: List[str] = []
    cur = None
    for line in head.splitlines():
        w = line.split()
        if not w:
            continue
        if w[0] == "format" and w[1:2] != ["ascii"]:
            raise FileFormatError(f"{p}: only ASCII range-grid PLYs are read, got {w[1:2]}")
        if w[0] == "obj_info" and len(w) >= 3:
            info[w[1]] = " ".join(w[2:])
        elif w[0] == "element":
            cur = w[1]
            if cur == "vertex":
                n_vert = int(w[2])
            elif cur == "range_grid":
                n_grid = int(w[2])
        elif w[0] == "property" and cur == "vertex":
            vprops.append(w[-1])
    if n_vert is None or n_grid is None:
        raise FileFormatError(f"{p}: no `vertex` and `range_grid` elements: not a range image")
    try:
        cols, rows = int(info["num_cols"]), int(info["num_rows"])
    except (KeyError, ValueError) as exc:
        raise FileFormatError(f"{p}: no obj_info num_cols/num_rows") from exc
    if cols * rows != n_grid:
        raise FileFormatError(f"{p}: range_grid has {n_grid} cells, num_cols x num_rows = "
                              f"{cols * rows}")  # fmt: skip
    lines = body.splitlines()
    if len(lines) < n_vert + n_grid:
        raise FileFormatError(f"{p}: truncated: {len(lines)} of {n_vert + n_grid} data lines")
    try:
        xyz = [vprops.index(c) for c in ("x", "y", "z")]
        table = np.array(" ".join(lines[:n_vert]).split(), dtype=np.float64)
        table = table.reshape(n_vert, len(vprops))
        vert = table[:, xyz]
    except ValueError as exc:
        raise FileFormatError(f"{p}: bad vertex data ({exc})") from exc
    index = np.full(n_grid, -1, dtype=np.int64)
    for k, line in enumerate(lines[n_vert : n_vert + n_grid]):
        if line[:1] != "0":
            w = line.split()
            if len(w) >= 2 and w[0] != "0":
                index[k] = int(w[1])
    if index.max(initial=-1) >= n_vert:
        raise FileFormatError(f"{p}: the range grid refers to a vertex that does not exist")
    others = {n: table[:, i] for i, n in enumerate(vprops) if n not in ("x", "y", "z")}
    return RangeGrid(vert, index.reshape(rows, cols), info, others)
