"""What the reference scanner saw: its scan grid as a surface, and the scanner's shadow.

A terrestrial scanner and a range camera see a room from different places. Where the camera
looks at a face the scanner could not see (the side of a box, the floor behind it), a depth
image made of the scan's points shows whatever lies behind: the comparison would hold the
camera's box against the scanner's wall. Two things follow from the geometry of the scan:

- **The surface**: neighbouring cells of the scan grid join into triangles (``grid_mesh`` of
  the core), except across a depth edge (an edge longer than ``max_edge_m``), and the mesh is
  drawn into the camera with a z-buffer (``mesh_depth``): each pixel sees the first surface
  its ray meets, so a background never shows through a foreground.
- **The depth edges**: the surface stops at the scanner's samples, one grid step short of
  where an edge really is, and a camera elsewhere sees through that step: its ray may meet the
  chair in the scene and the wall in the mesh. The open cells at depth edges
  (:func:`reference_gaps`) mark where; the comparison leaves out the pixels within one scanner
  step of them whose surface lies behind what is around them (``evaluate``'s mixed pixels).
- **The shadow**: the scanner measured, along each of its rays, the range of the first
  surface. A point the camera measured that lies farther along the scanner's ray than that
  range (by more than a tolerance) is hidden from the scanner: it is "not seen by the
  reference" and is not compared. So is a point whose ray falls outside the scan or onto cells
  without a return.

The scanner's ray of a point is found from its azimuth and elevation in the scanner's frame,
interpolated on the grid's own angles (the median azimuth of each column and elevation of each
row, measured from the points).
"""

from __future__ import annotations

from typing import Optional

import numpy as np

from . import _core
from .errors import DegenerateInputError, InvalidInputError
from .geometry import Mesh

__all__ = [
    "NO_RETURN",
    "SEEN",
    "SHADOW",
    "reference_gaps",
    "reference_surface",
    "scan_angles",
    "scanner_visibility",
]

#: :func:`scanner_visibility`'s classes.
SEEN, SHADOW, NO_RETURN = 0, 1, 2


def reference_surface(xyz: np.ndarray, valid: np.ndarray, max_edge_m: float) -> Mesh:
    """The scan grid's surface: neighbouring valid cells joined into triangles, none with an
    edge of ``max_edge_m`` or longer (depth edges stay open).

    Parameters
    ----------
    xyz : ndarray, (rows, cols, 3) float64
        The grid, scanner frame, metres.
    valid : ndarray, (rows, cols) bool
    max_edge_m : float

    Returns
    -------
    Mesh
        Vertices are the valid cells' points (row-major), scanner frame.
    """
    if not (np.isfinite(max_edge_m) and max_edge_m > 0):
        raise InvalidInputError(f"`max_edge_m` must be finite and > 0, got {max_edge_m}")
    pts = np.ascontiguousarray(xyz[valid], dtype=np.float64)
    index = np.full(valid.shape, -1, dtype=np.int64)
    index[valid] = np.arange(pts.shape[0])
    tri = _core.grid_mesh(pts, index, float(max_edge_m))
    if tri.shape[0] == 0:
        raise DegenerateInputError(
            f"the reference scan's grid gives no triangle with edges under {max_edge_m} m"
        )
    return Mesh(pts, tri)


def reference_gaps(xyz: np.ndarray, valid: np.ndarray, max_edge_m: float) -> Optional[Mesh]:
    """The grid cells that :func:`reference_surface` leaves open at a depth edge, as triangles.

    A scanner samples a depth edge on both sides: its last sample on the foreground and its
    first on the background lie one grid step apart, and the edge itself is somewhere between
    them. The surface stops at the samples, so the band between them is a hole through which a
    camera elsewhere sees the background, where it may well see the foreground (a camera ray
    through that band meets the chair in the scene, the wall in the mesh). Joined into
    triangles, the open cells fill exactly the wedge of space between the two samples: a ray
    that meets one of them before the surface passes where the scan does not say what is there.

    Parameters
    ----------
    xyz, valid, max_edge_m
        As :func:`reference_surface`.

    Returns
    -------
    Mesh or None
        The open cells whose corners all have a return (two triangles a cell of four, one a
        cell of three), scanner frame; None when there is none.
    """
    rows, cols = valid.shape
    if rows < 2 or cols < 2:
        return None
    pts = np.ascontiguousarray(xyz[valid], dtype=np.float64)
    index = np.full(valid.shape, -1, dtype=np.int64)
    index[valid] = np.arange(pts.shape[0])
    lim = float(max_edge_m) ** 2
    # Bands of cell rows keep the temporaries small on scans of tens of millions of points.
    band = max(1, 2_000_000 // cols)
    tris = [_open_cells(index[r0 : r0 + band + 1], pts, lim) for r0 in range(0, rows - 1, band)]
    tri = np.concatenate(tris).astype(np.uint32)
    if tri.shape[0] == 0:
        return None
    return Mesh(pts, tri)


def _open_cells(index: np.ndarray, pts: np.ndarray, lim: float) -> np.ndarray:
    """The open cells' triangles of a band of grid rows ``index`` (point indices, -1 none)."""
    a, b, c, d = (q.ravel() for q in (index[:-1, :-1], index[1:, :-1], index[1:, 1:],
                                      index[:-1, 1:]))  # fmt: skip

    def short(i: np.ndarray, j: np.ndarray) -> np.ndarray:
        ok = (i >= 0) & (j >= 0)
        dd = np.sum((pts[np.maximum(i, 0)] - pts[np.maximum(j, 0)]) ** 2, axis=1)
        return ok & (dd < lim)

    ab, bc, cd, da, ac, bd = short(a, b), short(b, c), short(c, d), short(d, a), short(a, c), \
        short(b, d)  # fmt: skip
    # The surface's triangles per cell, as `grid_mesh` of the core emits them.
    n_surface = np.where(ac, (ab & bc).astype(int) + (cd & da), np.where(bd, (ab & da).astype(int)
                         + (bc & cd), 0))  # fmt: skip
    n_valid = sum((q >= 0).astype(int) for q in (a, b, c, d))
    four = (n_valid == 4) & (n_surface < 2)
    three = (n_valid == 3) & (n_surface == 0)
    tris = [np.column_stack([a[four], b[four], c[four]]),
            np.column_stack([a[four], c[four], d[four]])]  # fmt: skip
    if three.any():
        q = np.column_stack([a[three], b[three], c[three], d[three]])
        tris.append(np.sort(q, axis=1)[:, 1:])  # the three corners with a return (-1 sorts first)
    return np.concatenate(tris).reshape(-1, 3)


def _line_medians(values: np.ndarray, valid: np.ndarray, axis: int) -> np.ndarray:
    v = np.where(valid, values, np.nan)
    with np.errstate(all="ignore"):
        import warnings

        with warnings.catch_warnings():
            warnings.simplefilter("ignore", RuntimeWarning)
            med = np.nanmedian(v, axis=axis)
    idx = np.arange(med.size)
    ok = np.isfinite(med)
    if ok.sum() < 2:
        raise DegenerateInputError(
            "the reference scan has fewer than 2 rows or columns with a return"
        )
    return np.interp(idx, idx[ok], med[ok])


def scan_angles(xyz: np.ndarray, valid: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The grid's angles from its points: elevation of each row ``(rows,)`` and azimuth of each
    column ``(cols,)`` (unwrapped), radians; rows and columns without a return interpolated."""
    el = np.arctan2(xyz[..., 2], np.hypot(xyz[..., 0], xyz[..., 1]))
    az = np.arctan2(xyz[..., 1], xyz[..., 0])
    row_el = _line_medians(el, valid, axis=1)
    # Azimuth medians per column, taken relative to the scan's middle column to avoid the wrap.
    mid = valid.shape[1] // 2
    ref = np.nanmedian(np.where(valid[:, mid], az[:, mid], np.nan)) if valid[:, mid].any() else 0.0
    rel = np.angle(np.exp(1j * (az - ref)))
    col_az = _line_medians(rel, valid, axis=0)
    return row_el, np.unwrap(col_az) + ref


def _fractional(values: np.ndarray, grid: np.ndarray) -> np.ndarray:
    """Fractional index of ``values`` in a monotone ``grid`` (NaN outside it)."""
    idx = np.arange(grid.size, dtype=np.float64)
    g, i = (grid, idx) if grid[-1] > grid[0] else (grid[::-1], idx[::-1])
    out = np.interp(values, g, i, left=np.nan, right=np.nan)
    return out


def scanner_visibility(
    points_scanner: np.ndarray,
    xyz: np.ndarray,
    valid: np.ndarray,
    *,
    tolerance_m: float = 0.1,
    angles: Optional[tuple[np.ndarray, np.ndarray]] = None,
) -> np.ndarray:
    """Whether the scanner saw each point: :data:`SEEN`, :data:`SHADOW` (behind the range the
    scanner measured along the point's ray) or :data:`NO_RETURN` (outside the scan, or on
    cells without a return).

    Parameters
    ----------
    points_scanner : ndarray, (M, 3) float64
        Points in the scanner's frame, metres (e.g. a camera's pixels moved by the inverse
        pose).
    xyz, valid : ndarray, (rows, cols, 3) float64 and (rows, cols) bool
        The scan grid (oriented: row 0 at the top).
    tolerance_m : float
        A point is in the shadow when it lies this much beyond the scanner's range, metres.
    angles : (row_elevation, column_azimuth), optional
        :func:`scan_angles` of the grid, if already computed.

    Returns
    -------
    ndarray, (M,) uint8
    """
    if not (np.isfinite(tolerance_m) and tolerance_m >= 0):
        raise InvalidInputError(f"`tolerance_m` must be finite and >= 0, got {tolerance_m}")
    p = np.asarray(points_scanner, dtype=np.float64).reshape(-1, 3)
    row_el, col_az = angles if angles is not None else scan_angles(xyz, valid)
    rng = np.linalg.norm(p, axis=1)
    el = np.arctan2(p[:, 2], np.hypot(p[:, 0], p[:, 1]))
    az = np.arctan2(p[:, 1], p[:, 0])
    # Bring each azimuth to the branch of the grid's (unwrapped) azimuths.
    centre = 0.5 * (col_az[0] + col_az[-1])
    az = centre + np.angle(np.exp(1j * (az - centre)))
    fr = _fractional(el, row_el)
    fc = _fractional(az, col_az)
    out = np.full(p.shape[0], NO_RETURN, dtype=np.uint8)
    inside = np.isfinite(fr) & np.isfinite(fc)
    r_grid = np.where(valid, np.linalg.norm(xyz, axis=2), 0.0)
    rows, cols = valid.shape
    r0 = np.clip(np.floor(fr[inside]).astype(np.int64), 0, rows - 1)
    c0 = np.clip(np.floor(fc[inside]).astype(np.int64), 0, cols - 1)
    r1, c1 = np.minimum(r0 + 1, rows - 1), np.minimum(c0 + 1, cols - 1)
    # The farthest of the 4 cells around the ray: at a depth edge a point is in the shadow only
    # when it lies behind all of them.
    far = np.maximum.reduce([r_grid[r0, c0], r_grid[r0, c1], r_grid[r1, c0], r_grid[r1, c1]])
    idx = np.flatnonzero(inside)
    has = far > 0
    out[idx[has]] = np.where(rng[idx[has]] > far[has] + tolerance_m, SHADOW, SEEN)
    return out
