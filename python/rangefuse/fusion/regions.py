"""Stage 2, the fine regions: where the laser replaces the Kinect.

The terrain paper's criterion (section 2.3): Kinect points more than 4 cm above the ground
plane, or an external mask over the Kinect depth image, grown into regions on the ground grid
with a buffer band (:func:`rangefuse.ground.grow_fine_regions`). :func:`describe_regions` gives
each region's area, boxes and height; :func:`one_sided_cells` the cells next to what only one
sensor saw (the alignment's refinement rounds leave them out).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any, List, Optional, Tuple

import numpy as np

from ..errors import InvalidInputError
from ..ground import FineConfig, disk, grow_fine_regions
from .inputs import SensorData
from .kinect_frame import KinectFrame


@dataclass(frozen=True)
class FineRegion:
    """One fine region (after the buffer), on the ground grid.

    Attributes
    ----------
    id : int
        >= 1 (0 is the coarse rest).
    area_m2 : float
    bbox_ground_m : (xmin, ymin, xmax, ymax)
        On the ground frame, metres: where a laser scanner sent to this region must scan.
    bbox_kinect_m : (6,) float
        ``(xmin, ymin, zmin, xmax, ymax, zmax)`` of the region's Kinect points, Kinect frame.
    kinect_points : int
        Kinect points inside it.
    max_elevation_m : float
    """

    id: int
    area_m2: float
    bbox_ground_m: Tuple[float, float, float, float]
    bbox_kinect_m: Tuple[float, float, float, float, float, float]
    kinect_points: int
    max_elevation_m: float


@dataclass(frozen=True)
class FineRegions:
    """The fine regions on the Kinect's ground grid.

    Attributes
    ----------
    labels : (rows, cols) int32
        0 = coarse, k >= 1 = fine region k (after the buffer band).
    seed_cells : (rows, cols) bool
        The cells that were fine before the buffer (elevation or mask).
    kinect_seed : (N,) bool
        Kinect points that met the criterion themselves.
    kinect_in : (N,) bool
        Kinect points inside a region (after the buffer).
    regions : list of FineRegion
    """

    labels: np.ndarray
    seed_cells: np.ndarray
    kinect_seed: np.ndarray
    kinect_in: np.ndarray
    regions: List[FineRegion]


def find_fine_regions(
    frame: KinectFrame, cfg: FineConfig, mask: Optional[np.ndarray] = None
) -> FineRegions:
    """The fine regions of the Kinect's cloud on its ground grid (``frame.grid``).

    A Kinect point is fine where it stands more than ``cfg.threshold_m`` above the ground
    (``cfg.method`` = "elevation", the paper's 4 cm), where ``mask`` (an image over the Kinect
    depth image) says so ("mask"), or everywhere ("all"); the regions grow from the cells where
    most points are fine (:func:`rangefuse.ground.grow_fine_regions`).

    Parameters
    ----------
    frame : KinectFrame
    cfg : FineConfig
    mask : (H, W) array, optional
        Non-zero = fine, over the Kinect depth image (with ``cfg.method`` = "mask").

    Returns
    -------
    FineRegions
    """
    pg = frame.points_ground
    if cfg.method == "all":
        seed = np.ones(len(pg), dtype=bool)
    elif cfg.method == "mask":
        seed = _mask_to_points(mask, frame.data)
    else:
        seed = pg[:, 2] > cfg.threshold_m
    labels, seed_cells = grow_fine_regions(frame.grid, frame.cells, seed, cfg)
    kinect_in = frame.grid.lookup(labels, frame.cells) > 0
    return FineRegions(labels, seed_cells, seed, kinect_in, describe_regions(labels, frame))


def check_fine_regions(fine: FineRegions, frame: KinectFrame, cfg: FineConfig, notes: Any) -> None:
    """Refuse fine regions that select nothing (nothing for the laser to add); note a warning
    (on ``notes``, a :class:`rangefuse.fusion.result.Notes`) where they select over 95% of the
    Kinect's points."""
    what = f"`fine.threshold_m` = {cfg.threshold_m} m" if cfg.method == "elevation" else "the mask"
    if fine.labels.max() == 0:
        top = float(frame.points_ground[:, 2].max())
        raise InvalidInputError(
            f"{what} selects no fine region in the Kinect cloud (highest point "
            f"{top:.3g} m above the ground): nothing for the laser to add"
        )
    share = float(np.mean(fine.kinect_in))
    if cfg.method != "all" and share > 0.95:
        notes.warn(
            f"{what} selects {100 * share:.0f}% of the Kinect cloud: the output is the laser "
            "scan nearly everywhere"
        )


def _mask_to_points(mask: Optional[np.ndarray], kinect: SensorData) -> np.ndarray:
    if mask is None:
        raise InvalidInputError('`fine.method` = "mask" needs a mask (fuse(mask=...), --mask)')
    m = np.asarray(mask)
    if m.ndim != 2:
        raise InvalidInputError(f"`mask` must be a 2-D image, got shape {m.shape}")
    m = m != 0
    if kinect.pixel_index is not None and kinect.grid_shape is not None:
        if m.shape != tuple(kinect.grid_shape):
            raise InvalidInputError(
                f"`mask` has shape {m.shape} but the Kinect depth image is "
                f"{tuple(kinect.grid_shape)}"
            )
        return m.ravel()[kinect.pixel_index]
    if kinect.intrinsics is not None:
        from ..depth import project_points

        k = kinect.intrinsics
        if m.shape != k.shape:
            raise InvalidInputError(
                f"`mask` has shape {m.shape} but the Kinect intrinsics are for {k.shape}"
            )
        uvz = project_points(kinect.points, k)
        u = np.rint(uvz[:, 0])
        v = np.rint(uvz[:, 1])
        ok = np.isfinite(u) & (u >= 0) & (u < k.width) & (v >= 0) & (v < k.height)
        out = np.zeros(kinect.points.shape[0], dtype=bool)
        out[ok] = m[v[ok].astype(np.int64), u[ok].astype(np.int64)]
        return out
    raise InvalidInputError(
        "`mask` needs to know the Kinect pixel of each point: give a depth image, an organized "
        "cloud, or the Kinect intrinsics (--intrinsics)"
    )


def describe_regions(labels: np.ndarray, frame: KinectFrame) -> List[FineRegion]:
    """Area, bounding boxes, counts and height of each fine region (``labels`` on
    ``frame.grid``)."""
    n = int(labels.max())
    if n == 0:
        return []
    grid, kinect_ground = frame.grid, frame.points_ground
    lab_pts = grid.lookup(labels, frame.cells)
    rows, cols = np.nonzero(labels)
    lab_cells = labels[rows, cols]
    out = []
    for k in range(1, n + 1):
        sel = lab_cells == k
        r, c = rows[sel], cols[sel]
        x0 = grid.origin[0] + c.min() * grid.cell_m
        x1 = grid.origin[0] + (c.max() + 1) * grid.cell_m
        y0 = grid.origin[1] + r.min() * grid.cell_m
        y1 = grid.origin[1] + (r.max() + 1) * grid.cell_m
        pts = lab_pts == k
        if pts.any():
            kp = frame.points[pts]
            bbox = (*kp.min(axis=0), *kp.max(axis=0))
            top = float(kinect_ground[pts, 2].max())
        else:
            bbox = (math.nan,) * 6
            top = math.nan
        out.append(
            FineRegion(
                k,
                float(sel.sum() * grid.cell_m**2),
                (x0, y0, x1, y1),
                tuple(float(b) for b in bbox),
                int(pts.sum()),
                top,
            )  # fmt: skip
        )
    return out


def one_sided_cells(
    frame: KinectFrame,
    laser: np.ndarray,
    t_ground_laser: np.ndarray,
    margin_m: float,
    num_threads: Optional[int] = None,
) -> Tuple[np.ndarray, np.ndarray]:
    """The cells of ``frame.grid`` within ``margin_m`` of a cell that only one sensor saw.

    Inside the area the two clouds cover together (their union, closed over 3 cm), a cell
    with points of one sensor only is an occlusion shadow of the other or the edge of a
    footprint; ICP pairs next to such cells have no true partner and pull sideways.

    Parameters
    ----------
    frame : KinectFrame
    laser : (L, 3) float64, metres, laser frame
    t_ground_laser : (4, 4) float64
        Laser points into the ground frame (they are never materialised there).
    margin_m : float
    num_threads : int, optional

    Returns
    -------
    bad : (rows, cols) bool
        The cells near one-sided ones.
    laser_cells : (L,) int64
        The cell of each laser point (-1 outside the grid).
    """
    import cv2

    grid, cell_m = frame.grid, frame.grid.cell_m
    kc = frame.occupied
    las_idx = grid.index(laser, t_ground_laser, num_threads)
    lc = grid.count(las_idx) > 0
    area = cv2.morphologyEx(
        (kc | lc).astype(np.uint8), cv2.MORPH_CLOSE, disk(int(round(0.03 / cell_m)))
    ).astype(bool)
    one_sided = area & ~(kc & lc)
    bad = cv2.dilate(one_sided.astype(np.uint8), disk(int(round(margin_m / cell_m)))).astype(bool)
    return bad, las_idx


__all__ = [
    "FineRegion",
    "FineRegions",
    "check_fine_regions",
    "describe_regions",
    "find_fine_regions",
    "one_sided_cells",
]
