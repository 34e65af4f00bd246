"""Stage 5, the window refinement: the laser's surface seen through the Kinect's window.

The Kinect v1 averages disparity over a 9x9 correlation window, which moves its depth edges;
:func:`window_refine` fits the Kinect's pixels onto the laser's own grid surface
(:func:`grid_mesh`, its steps' walls placed along the laser's rays: :func:`step_edges`) seen
through that window. :func:`window_available` says whether the inputs allow it.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Optional, Tuple

import numpy as np

from ..errors import InvalidInputError
from ..geometry import apply_transform as _transform
from ..geometry import invert_transform as _inv
from .config import AlignConfig
from .inputs import SensorData


@dataclass(frozen=True)
class WindowRefinement:
    """What :func:`window_refine` did.

    Attributes
    ----------
    applied : bool
        Whether it ran, converged, and its transform was kept.
    reason : str
        Why it did not run or was not kept ("" when applied).
    iterations : int
    converged : bool
    pixels : int
        Kinect pixels in the last step.
    rmse_m : float
        RMS of the last step's residuals (Kinect depth minus the windowed laser surface, along
        the surface normal), metres; NaN when it did not run.
    spacing_px : float
        The laser grid's coarser spacing in Kinect pixels at the median depth (NaN if unknown).
    stop : str
        How the steps ended: "small_step" or "two_cycle" (converged: the last step was small,
        or undid the one before, of which half was taken, the fixed point between the two),
        "no_surface", "too_few_pixels" (under 1000), "unconstrained" (a condition number over
        1e12), "no_convergence"; "" when it did not run.
    """

    applied: bool
    reason: str
    iterations: int = 0
    converged: bool = False
    pixels: int = 0
    rmse_m: float = math.nan
    spacing_px: float = math.nan
    stop: str = ""


#: Grid neighbours whose heights above the ground differ by more than _STEP_MIN_M straddle a
#: step (a box's edge); they are moved together when the edge lies within _STEP_MAX_XY_M of
#: the higher one on the ground (farther apart, the scanner did not see where it is).
_STEP_MIN_M = 0.01
_STEP_MAX_XY_M = 0.006
#: A step's sample lies on a wall when the next sample beyond it continues the step (lower
#: past the lower side, higher past the higher) by at least _WALL_MIN_DZ_M, three sigma of the
#: simulated scanner's 1 mm noise along its rays, at a slope steeper than 60 degrees.
_WALL_MIN_DZ_M = 0.003
_WALL_MAX_RUN = math.tan(math.radians(30.0))  # horizontal over vertical


def _on_wall(pg: np.ndarray, k: np.ndarray, beyond: np.ndarray, sign: float) -> np.ndarray:
    """Whether samples ``k`` lie on a wall that goes on, ``sign`` = -1 down or +1 up, to the
    samples ``beyond`` (-1: none) (ground-frame points ``pg``)."""
    ok = beyond >= 0
    b = np.where(ok, beyond, 0)
    rise = (pg[b, 2] - pg[k, 2]) * sign
    run = np.hypot(pg[b, 0] - pg[k, 0], pg[b, 1] - pg[k, 1])
    return ok & (rise >= _WALL_MIN_DZ_M) & (run <= _WALL_MAX_RUN * rise)


def step_edges(
    points: np.ndarray,
    g: np.ndarray,
    t_ground_points: np.ndarray,
    rays: Optional[np.ndarray] = None,
) -> np.ndarray:
    """The points with the two sides of each step moved, on the ground, to where the samples
    put its edge, so that the grid's mesh has a vertical wall there.

    A step is a pair of grid neighbours, a higher sample ``p`` and a lower ``q``. Joined as
    they are, a top would end at its last sample, on average half a spacing inside the true
    edge wherever the wall was not sampled (the camera sees the top end there). The edge lies
    between ``p`` and the first place where the scanner looked past the top:

    - ``q``, or, with the ``rays`` (``(N, 3)``, sensor frame), the point where ``q``'s ray
      passed ``p``'s height, whichever is nearer. Behind a wall turned away from the laser
      (its own shadow) the ray to ``q`` crossed the top's height up to ``h tan(a)`` before
      ``q``, and the edge is before that. Both samples move to the middle of that bracket,
      where the edge is on average.
    - Where one side lies on a wall the laser sampled (:func:`_on_wall`), the edge is that
      sample's: the top ends above a wall sample, the ground at a wall's foot. The other side
      moves to it.

    A sample in several steps (a corner) moves to the mean of their edges. Measured on
    simulated scans at a 2 mm stage step (290k points, about one Kinect pixel apart), the
    window refinement with these edges: 39 of seeds 0-39 within 0.05 deg / 0.5 mm; with
    midpoints of ``p`` and ``q`` alone, 7 of seeds 0-9 (benches/README.md, fusion)."""
    pg = _transform(t_ground_points, points)
    d = None if rays is None else rays @ t_ground_points[:3, :3].T
    rows, cols = g.shape
    pad = np.full((rows + 2, cols + 2), -1, dtype=np.int64)  # the cells beyond each pair
    pad[1:-1, 1:-1] = g
    # Heights on the grid (NaN where empty): steps are found on them, and the few step pairs
    # (some 10^4 on a 1M-point grid) then handled as lists.
    zg = np.full(g.shape, np.nan)
    zg[g >= 0] = pg[g[g >= 0], 2]
    # Each sample moves to the mean of its steps' edges: a corner sample straddles a step
    # along the profile and one across profiles, and the two moves added would overshoot (a
    # ground sample behind a 5 cm box at 22 deg went 40 mm, 18 mm into the box).
    edge_sum = np.zeros((len(pg), 2))
    edges = np.zeros(len(pg))
    for dr, dc in ((1, 0), (0, 1)):
        with np.errstate(invalid="ignore"):  # NaN (an empty cell): no step
            r, c = np.nonzero(np.abs(zg[dr:, dc:] - zg[: rows - dr, : cols - dc]) > _STEP_MIN_M)
        i, j = g[r, c], g[r + dr, c + dc]
        before, after = pad[r - dr + 1, c - dc + 1], pad[r + 2 * dr + 1, c + 2 * dc + 1]
        i_up = pg[i, 2] > pg[j, 2]
        hi, lo = np.where(i_up, i, j), np.where(i_up, j, i)
        hi_beyond, lo_beyond = np.where(i_up, before, after), np.where(i_up, after, before)
        top = pg[hi, :2]
        far = pg[lo, :2]
        if d is not None:
            down = d[lo, 2] < -0.1  # rays within 84 degrees of straight down
            s = np.zeros(len(lo))
            s[down] = (pg[hi[down], 2] - pg[lo[down], 2]) / d[lo[down], 2]
            passed = far + s[:, None] * d[lo, :2]
            u = far - top
            nearer = np.einsum("ij,ij->i", passed - top, u) < np.einsum("ij,ij->i", u, u)
            far = np.where((nearer & down)[:, None], passed, far)
        edge = (top + far) / 2
        lo_wall = _on_wall(pg, lo, lo_beyond, -1.0)
        hi_wall = _on_wall(pg, hi, hi_beyond, 1.0)
        edge = np.where(hi_wall[:, None], top, edge)
        edge = np.where(lo_wall[:, None], pg[lo, :2], edge)
        keep = lo_wall | hi_wall | (np.hypot(*(far - top).T) < _STEP_MAX_XY_M)
        for side in (hi[keep], lo[keep]):
            np.add.at(edge_sum, side, edge[keep])
            np.add.at(edges, side, 1.0)
    moved = edges > 0
    pg[moved, :2] = edge_sum[moved] / edges[moved, None]
    return _transform(_inv(t_ground_points), pg)


def scan_lattice(pix: np.ndarray, shape: Tuple[int, int]) -> np.ndarray:
    """The point index in each cell of an organised scan's grid, ``(rows, cols)`` int64, -1
    where none (``pix``: each point's row-major cell, ``shape``: the grid's)."""
    g = np.full(shape[0] * shape[1], -1, dtype=np.int64)
    g[pix] = np.arange(len(pix))
    return g.reshape(shape)


def _grid_spacing_m(points: np.ndarray, g: np.ndarray, lag: int = 16) -> float:
    """The coarser of the grid's spacings along its rows and its columns: the median distance
    between points ``lag`` cells apart, over ``lag`` (neighbours' distances are mostly the
    scanner's noise: 1.1 mm for a 0.55 mm stage step with 2-3 mm noise)."""
    out = []
    rows, cols = g[:, ::8], g[::8]  # every 8th line is plenty for a median
    for a, b in ((rows[:-lag], rows[lag:]), (cols[:, :-lag], cols[:, lag:])):
        both = (a >= 0) & (b >= 0)
        i, j = a[both], b[both]
        if len(i):
            sub = slice(None, None, max(1, len(i) // 100_000))
            d = np.linalg.norm(points[i[sub]] - points[j[sub]], axis=1)
            out.append(float(np.median(d)) / lag)
    return max(out) if out else math.inf


def grid_mesh(points: np.ndarray, g: np.ndarray, max_edge_m: float) -> np.ndarray:
    """Triangles ``(M, 3) uint32`` joining the grid neighbours of an organised scan (``g``:
    ``(rows, cols)`` point indices, -1 where none; Rust): two per cell of four points, one where
    a corner is missing, none with an edge of ``max_edge_m`` or longer, so that the gaps the
    scanner did not see stay open. A line scanner's grid is its own surface: walls where it saw
    them, no joins across what it did not see."""
    from .. import _core

    pts = np.ascontiguousarray(points, dtype=np.float64)
    return _core.grid_mesh(pts, np.ascontiguousarray(g, dtype=np.int64), float(max_edge_m))


@dataclass(frozen=True)
class WindowCheck:
    """What :func:`window_available` found.

    Attributes
    ----------
    why : str
        Why :func:`window_refine` cannot run ("" when it can).
    spacing_px : float
        The laser grid's coarser spacing in Kinect pixels at the median depth (NaN: no grid).
    grid : (rows, cols) int64 or None
        The laser's point index in each grid cell, -1 where none.
    """

    why: str
    spacing_px: float = math.nan
    grid: Optional[np.ndarray] = None


def window_available(kinect: SensorData, laser: SensorData, cfg: AlignConfig) -> WindowCheck:
    """Whether :func:`window_refine` can run on these inputs under ``cfg``, and why not."""
    if cfg.window_refine == "off":
        return WindowCheck("align.window_refine is off")
    if cfg.kinect_window_px % 2 == 0:
        raise InvalidInputError(f"`align.kinect_window_px` must be odd, got {cfg.kinect_window_px}")
    k = kinect.intrinsics
    if kinect.pixel_index is None or kinect.grid_shape is None or k is None:
        return WindowCheck("the Kinect input is a cloud, not a depth image")
    if any(c != 0 for c in getattr(k, "distortion", ())):
        return WindowCheck("the Kinect's intrinsics have lens distortion")
    if laser.pixel_index is None or laser.grid_shape is None:
        return WindowCheck("the laser scan is not a grid of profiles x angles")
    g = scan_lattice(laser.pixel_index, laser.grid_shape)
    pixel_m = float(np.median(kinect.points[:, 2])) / k.fx
    spacing_px = _grid_spacing_m(laser.points, g) / pixel_m
    if cfg.window_refine == "auto" and not spacing_px < cfg.window_max_spacing_px:
        why = (
            f"the laser grid's spacing is {spacing_px:.2f} Kinect pixels, over "
            f"align.window_max_spacing_px = {cfg.window_max_spacing_px}"
        )
        return WindowCheck(why, spacing_px)
    return WindowCheck("", spacing_px, g)


def window_refine(
    kinect: SensorData,
    laser: SensorData,
    t_kinect_laser: np.ndarray,
    cfg: AlignConfig,
    num_threads: Optional[int] = None,
    checked: Optional[WindowCheck] = None,
    t_ground_kinect: Optional[np.ndarray] = None,
) -> Tuple[np.ndarray, WindowRefinement]:
    """Refine ``t_kinect_laser`` against the laser's surface seen through the Kinect's window.

    The Kinect v1 averages disparity over a correlation window (9x9 pixels), which moves its
    depth edges; the box walls are what fixes the rotation about the optical axis, so ICP
    between the two clouds settles where the smoothed edges pull it: 0.07-0.13 deg off on
    simulated scenes whose Kinect without the window gives 0.02-0.05 deg (benches/README.md,
    fusion). Here the laser scan's own grid is the surface (:func:`grid_mesh`), sampled at
    the Kinect's pixel centres (:func:`rangefuse.evaluation.mesh_depth`), averaged in inverse
    depth over the same window of valid Kinect pixels, and each step is the linearised
    point-to-plane fit of the Kinect's pixels onto that model, pixel for pixel (projective
    pairs, as in KinectFusion: Newcombe et al. 2011), residuals over
    ``cfg.max_correspondence_distance_m`` left out. The model is drawn again at each step. The
    steps run in the Rust core, in one call (``rangefuse_core::window::window_refine``): a
    step that turns by under 1e-4 rad (0.006 deg) and moves by under 0.02 mm ends them
    (the iterate wanders by about 0.005 deg between rasterisations), and so does one that undoes
    the last (half of it is taken).

    With ``t_ground_kinect`` (the ground frame: which way is up), the two sides of each step in
    the laser grid first move, on the ground, to where the samples and the laser's rays put
    its edge (:func:`step_edges`).
    ``checked`` is :func:`window_available`'s answer when the caller has it. Returns
    ``(t_kinect_laser, WindowRefinement)``; the input transform where it does not apply,
    fails or does not converge in ``cfg.window_iterations`` steps.
    """
    check = window_available(kinect, laser, cfg) if checked is None else checked
    spacing_px, g = check.spacing_px, check.grid
    if check.why or g is None:
        return t_kinect_laser, WindowRefinement(False, check.why, spacing_px=spacing_px)
    from .. import _core
    from .._validate import check_num_threads

    threads = check_num_threads(num_threads)
    k = kinect.intrinsics
    h, w = kinect.grid_shape
    verts = np.ascontiguousarray(laser.points, dtype=np.float64)
    if t_ground_kinect is not None:
        t_ground_laser = t_ground_kinect @ t_kinect_laser
        verts = np.ascontiguousarray(step_edges(verts, g, t_ground_laser, laser.rays))
    flat = np.zeros(h * w)
    flat[kinect.pixel_index] = kinect.points[:, 2]
    t, stop, steps, pixels, rmse = _core.window_refine(
        verts, np.ascontiguousarray(g, dtype=np.int64), float(cfg.window_max_edge_m),
        np.ascontiguousarray(t_kinect_laser, dtype=np.float64), flat.reshape(h, w),
        k.fx, k.fy, k.cx, k.cy, int(cfg.kinect_window_px),
        float(cfg.max_correspondence_distance_m), int(cfg.window_iterations), threads,
    )  # fmt: skip
    if stop in ("small_step", "two_cycle"):
        return t, WindowRefinement(True, "", steps, True, pixels, rmse, spacing_px, stop)
    why = {
        "no_surface": "the laser grid forms no triangle",
        "too_few_pixels": f"only {pixels} Kinect pixels meet the laser surface",
        "unconstrained": "the pixels do not constrain all six degrees of freedom",
        "no_convergence": f"it did not converge in {steps} steps",
    }[stop]
    return t_kinect_laser, WindowRefinement(
        False, why, steps, False, pixels, rmse, spacing_px, stop
    )


__all__ = [
    "WindowCheck",
    "WindowRefinement",
    "grid_mesh",
    "scan_lattice",
    "step_edges",
    "window_available",
    "window_refine",
]
