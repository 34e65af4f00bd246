"""The orientation of a scan grid, read from its points.

A terrestrial scanner sweeps its beam up and down (elevation) while it turns (azimuth); its
export keeps the grid, but files disagree on the order: a PTX column may run from the bottom
of the sweep up or from the top down, the columns may follow the scanner's turn either way,
and a file may even hold the grid transposed. The points say which: in the scanner's frame
(z along the turning axis) a cell's elevation is ``atan2(z, hypot(x, y))`` and its azimuth
``atan2(y, x)``, so the axis along which the elevation steps is the sweep, and the signs of the
steps give the directions. :func:`orient_grid` puts any order into the view from the scanner:
row 0 at the top (highest elevation), columns left to right as seen from the scanner looking
out (decreasing azimuth, azimuth counter-clockwise about +z).

The median step over neighbouring valid cells decides, so dropouts, noise and a few mixed
pixels at depth edges do not; a grid too small or too empty to show a step keeps the file's
layout (each PTX column a sweep, bottom up) and says so.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Optional

import numpy as np

__all__ = ["GridOrder", "detect_grid_order", "orient_grid", "oriented_copy"]

#: Lines sampled along each axis to measure the steps (enough for a stable median).
_SAMPLE_LINES = 96


@dataclass(frozen=True)
class GridOrder:
    """How a stored grid ``g[a, b]`` becomes the image ``img[row, col]``.

    Attributes
    ----------
    elevation_axis : int
        The stored axis along which the elevation steps (0 or 1); it becomes the rows.
    rows_flipped : bool
        The elevation axis runs upwards in the file (bottom up) and is reversed.
    columns_flipped : bool
        The azimuth axis runs with increasing azimuth (right to left seen from the scanner)
        and is reversed.
    source : str
        ``"points"`` (measured), ``"override"`` (given by the caller) or ``"assumed"`` (the
        points showed no step: the file's layout taken as it is documented).
    elevation_step_deg, azimuth_step_deg : float
        The median steps measured along the image's rows and columns after orientation,
        degrees (NaN when not measured); negative as the image runs (down, and to the right).
    """

    elevation_axis: int
    rows_flipped: bool
    columns_flipped: bool
    source: str
    elevation_step_deg: float = float("nan")
    azimuth_step_deg: float = float("nan")

    def to_dict(self) -> dict:
        """Plain data for a report."""
        return {
            "transposed": self.elevation_axis == 0,
            "rows": "bottom-up" if self.rows_flipped else "top-down",
            "columns": "right-to-left" if self.columns_flipped else "left-to-right",
            "from": self.source,
            "elevation_step_deg": self.elevation_step_deg,
            "azimuth_step_deg": self.azimuth_step_deg,
        }


def _steps(xyz: np.ndarray, valid: np.ndarray, axis: int) -> tuple[float, float, int]:
    """Median elevation and azimuth steps (radians) between valid neighbours along ``axis`` of
    a sample of lines, and how many pairs they came from."""
    n_other = xyz.shape[1 - axis]
    pick = np.unique(np.linspace(0, n_other - 1, min(_SAMPLE_LINES, n_other)).astype(int))
    if axis == 0:
        g, ok = xyz[:, pick], valid[:, pick]
    else:
        g, ok = xyz[pick].transpose(1, 0, 2), valid[pick].T
    el = np.arctan2(g[..., 2], np.hypot(g[..., 0], g[..., 1]))
    az = np.arctan2(g[..., 1], g[..., 0])
    pair = ok[1:] & ok[:-1]
    if not pair.any():
        return 0.0, 0.0, 0
    d_el = (el[1:] - el[:-1])[pair]
    d_az = np.angle(np.exp(1j * (az[1:] - az[:-1])[pair]))  # wrapped into (-pi, pi]
    return float(np.median(d_el)), float(np.median(d_az)), int(pair.sum())


def detect_grid_order(
    xyz: np.ndarray,
    valid: np.ndarray,
    *,
    elevation_axis: Optional[int] = None,
    rows_bottom_up: Optional[bool] = None,
    columns_right_to_left: Optional[bool] = None,
    default_elevation_axis: int = 1,
) -> GridOrder:
    """The :class:`GridOrder` of a stored grid ``xyz[a, b]`` (scanner frame).

    Parameters
    ----------
    xyz : ndarray, (A, B, 3) float64
        The grid as stored, scanner frame, metres.
    valid : ndarray, (A, B) bool
        Cells with a return.
    elevation_axis, rows_bottom_up, columns_right_to_left : optional
        Overrides; each one given replaces what the points say about it.
    default_elevation_axis : int
        The format's documented sweep axis (1 for PTX: each column's points are one sweep).

    Returns
    -------
    GridOrder
    """
    a_el0, a_az0, n0 = _steps(xyz, valid, 0) if xyz.shape[0] > 1 else (0.0, 0.0, 0)
    a_el1, a_az1, n1 = _steps(xyz, valid, 1) if xyz.shape[1] > 1 else (0.0, 0.0, 0)
    measured = (n0 > 0 or n1 > 0) and max(abs(a_el0), abs(a_el1)) > 0
    overrides = (elevation_axis, rows_bottom_up, columns_right_to_left)
    if elevation_axis is None:
        # The sweep is the axis along which the elevation changes more than the azimuth.
        ratio0 = abs(a_el0) - abs(a_az0)
        ratio1 = abs(a_el1) - abs(a_az1)
        elevation_axis = (0 if ratio0 > ratio1 else 1) if measured else default_elevation_axis
    el_step, az_step = (a_el0, a_az1) if elevation_axis == 0 else (a_el1, a_az0)
    if rows_bottom_up is None:
        rows_bottom_up = bool(el_step > 0) if el_step != 0 else True
    if columns_right_to_left is None:
        columns_right_to_left = bool(az_step > 0)
    source = (
        "override"
        if all(o is not None for o in overrides)
        else ("points" if measured else "assumed")
    )
    e = abs(el_step) if measured else float("nan")
    a = abs(az_step) if measured else float("nan")
    return GridOrder(
        int(elevation_axis), bool(rows_bottom_up), bool(columns_right_to_left), source,
        -float(np.degrees(e)), -float(np.degrees(a)),
    )  # fmt: skip


def orient_grid(grid: np.ndarray, order: GridOrder) -> np.ndarray:
    """A stored grid ``(A, B, ...)`` as the image of :class:`GridOrder` ``order``: a view
    (transposed and flipped, not copied)."""
    g = grid if order.elevation_axis == 0 else np.swapaxes(grid, 0, 1)
    if order.rows_flipped:
        g = g[::-1]
    if order.columns_flipped:
        g = g[:, ::-1]
    return g


def oriented_copy(
    grid: np.ndarray, order: GridOrder, num_threads: Optional[int] = None
) -> np.ndarray:
    """:func:`orient_grid` of a C-contiguous stored grid ``(A, B, ...)`` as a new C-contiguous
    array, copied cell by cell in the Rust core (in parallel; numpy's copy of the strided view
    walks the file's columns across the image and is several times slower on large scans)."""
    from . import _core

    g = np.ascontiguousarray(grid)
    a, b = g.shape[:2]
    cell = g.dtype.itemsize * int(np.prod(g.shape[2:], dtype=np.int64))
    flat = _core.orient_grid(g.reshape(-1).view(np.uint8), a, b, cell, order.elevation_axis,
                             order.rows_flipped, order.columns_flipped, num_threads)  # fmt: skip
    shape = (a, b) if order.elevation_axis == 0 else (b, a)
    return flat.view(g.dtype).reshape(shape + g.shape[2:])
