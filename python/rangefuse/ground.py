"""The ground: its plane, a grid of cells on it, and the fine regions raised above it.

The terrain paper (Singh et al., "Range Data Fusion for Accurate Surface Generation from
Heterogeneous Range Scanners", section 2.3) finds the ground of the Kinect's cloud as a plane
(RANSAC, refined by least squares) and calls *fine* what stands more than 4 cm above it; the
fusion (:mod:`rangefuse.fusion`) and the segmentation (:mod:`rangefuse.segmentation`) share
these pieces:

- :func:`fit_ground_plane`: the plane and the ground frame built on it (:class:`GroundPlane`);
- :class:`GroundGrid`: a regular grid of cells on the ground plane (flat cell indices in Rust);
- :func:`grow_fine_regions`: the fine cells of a grid, closed, cleaned of specks and grown by a
  buffer band into labelled regions.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Optional, Tuple

import numpy as np

from .config import setting
from .errors import DegenerateInputError, InvalidInputError
from .upside import UpSide, choose_up


@dataclass(frozen=True)
class GroundConfig:
    """The ground plane of the Kinect cloud."""

    method: str = setting(
        "ransac",
        "ransac: the plane with the most inliers, refined by least squares on them.\n"
        "camera: no plane; the Kinect's optical axis is 'up' (for non-terrain scans).",
        choices=("ransac", "camera"),
    )
    inlier_distance_m: float = setting(
        0.01, "RANSAC inlier band, metres (about 3 sigma of the Kinect's noise at 1-2 m).",
        minimum=0.0, exclusive_minimum=True,
    )  # fmt: skip
    iterations: int = setting(400, "RANSAC hypotheses.", minimum=1)
    sample_size: int = setting(
        20000, "Points drawn for the RANSAC hypotheses and votes.", minimum=3
    )
    seed: int = setting(0, "Seed of the RANSAC draws (the result is deterministic).")
    up: Optional[list] = setting(
        None,
        "The up direction in the Kinect cloud's frame, 3 numbers (any length): the side\n"
        "of the ground plane it points to is up. Unset: found from the data (rangefuse.upside).",
    )
    kinect_origin: Optional[list] = setting(
        None,
        "The Kinect's position in its cloud's frame, 3 numbers in the Kinect input's units:\n"
        "the sensor sees the ground from above, so its side of the plane is up (with `up`\n"
        "unset). Unset: a depth image's camera, else the relief, else the origin off the plane.",
    )


@dataclass(frozen=True)
class FineConfig:
    """The fine regions: where the laser replaces the Kinect."""

    method: str = setting(
        "elevation",
        "elevation: Kinect points higher than threshold_m above the ground, grown by buffer_m.\n"
        "mask: an image mask over the Kinect depth image (fuse(mask=...), --mask), grown too.\n"
        "all: everywhere the laser saw (for scans without a ground, e.g. the bunny).",
        choices=("elevation", "mask", "all"),
    )
    threshold_m: float = setting(
        0.04, "Elevation above the ground that makes a point fine, metres (the paper: 4 cm).",
        minimum=0.0, exclusive_minimum=True,
    )  # fmt: skip
    buffer_m: float = setting(
        0.03, "Band added around each fine region on the ground, metres, so that the laser\n"
        "covers the objects' edges and the seam lies on flat ground.", minimum=0.0,
    )  # fmt: skip
    cell_m: float = setting(
        0.005, "Cell of the ground grid on which regions are drawn, metres.",
        minimum=0.0, exclusive_minimum=True,
    )  # fmt: skip
    min_region_area_m2: float = setting(
        0.0004, "Fine regions smaller than this (before the buffer) are dropped as noise, m^2.",
        minimum=0.0,
    )  # fmt: skip


@dataclass(frozen=True)
class GroundPlane:
    """The ground plane of the Kinect cloud and the ground frame built on it.

    Attributes
    ----------
    normal : (3,) float64
        Unit normal in the Kinect frame, pointing towards the sensor (up).
    offset_m : float
        ``normal . p + offset_m = 0`` on the plane (Kinect frame, metres).
    t_ground_kinect : (4, 4) float64
        Kinect points into the ground frame: z = elevation above the plane, x-y on it.
    inlier_fraction : float
        Share of the Kinect points within the inlier band.
    inlier_rms_m : float
        RMS distance of those inliers from the plane, metres.
    up : UpSide or None
        Which rule chose the up side (:func:`rangefuse.upside.choose_up`; None for the
        "camera" method).
    """

    normal: np.ndarray
    offset_m: float
    t_ground_kinect: np.ndarray
    inlier_fraction: float
    inlier_rms_m: float
    up: Optional[UpSide] = None


def plane_frame(normal: np.ndarray, origin: np.ndarray) -> np.ndarray:
    z = normal / np.linalg.norm(normal)
    ref = np.array([1.0, 0.0, 0.0]) if abs(z[0]) < 0.9 else np.array([0.0, 1.0, 0.0])
    x = ref - z * (ref @ z)
    x /= np.linalg.norm(x)
    y = np.cross(z, x)
    t = np.eye(4)
    t[:3, :3] = np.vstack([x, y, z])
    t[:3, 3] = -t[:3, :3] @ origin
    return t


def fit_ground_plane(
    points: np.ndarray,
    cfg: GroundConfig,
    *,
    name: str = "kinect",
    sensor_at_origin: bool = False,
    origin_scale: float = 1.0,
    strict: bool = False,
) -> GroundPlane:
    """Fit the ground plane of a cloud and choose its up side.

    RANSAC over random triples of a subsample, voting on the subsample; the winner is refined
    by least squares (the smallest principal axis) on all its inliers, twice. The up side comes
    from :func:`rangefuse.upside.choose_up`: ``cfg.up``, ``cfg.kinect_origin``, the camera of a
    depth image, the relief (points more than two inlier bands off the plane), the origin.

    Parameters
    ----------
    points : (N, 3) float64, metres
    cfg : GroundConfig
    name : str
        The cloud's name, for messages.
    sensor_at_origin : bool
        The cloud is in its sensor's frame (it came from a depth image).
    origin_scale : float
        Metres per unit of ``cfg.kinect_origin`` (the Kinect input's units).
    strict : bool
        Raise :class:`rangefuse.errors.InvalidInputError` when no rule decides; otherwise the
        origin's side is taken (the convention for a cloud in its sensor's frame).
    """
    n = points.shape[0]
    if cfg.method == "camera":
        # Up = towards the camera (-z of the optical frame); elevation from the farthest points.
        normal = np.array([0.0, 0.0, -1.0])
        z_far = float(np.percentile(points[:, 2], 99.0))
        origin = np.array([0.0, 0.0, z_far])
        t = plane_frame(normal, origin)
        return GroundPlane(normal, z_far, t, 0.0, float("nan"))
    rng = np.random.default_rng(cfg.seed)
    sample = points[rng.choice(n, size=min(n, cfg.sample_size), replace=False)]
    m = sample.shape[0]
    thr = cfg.inlier_distance_m
    best_count, best = -1, None
    for start in range(0, cfg.iterations, 100):
        k = min(100, cfg.iterations - start)
        tri = sample[rng.integers(0, m, size=(k, 3))]
        nrm = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
        length = np.linalg.norm(nrm, axis=1)
        ok = length > 1e-12
        if not ok.any():
            continue
        nrm = nrm[ok] / length[ok, None]
        d = -np.sum(nrm * tri[ok, 0], axis=1)
        # one row per hypothesis, in place (a one-off timing of 100 hypotheses on 20k points:
        # 4.6 ms against 8.8 ms for `(np.abs(sample @ nrm.T + d) < thr).sum(axis=0)`)
        dist = nrm @ sample.T
        dist += d[:, None]
        np.abs(dist, out=dist)
        counts = np.count_nonzero(dist < thr, axis=1)
        i = int(np.argmax(counts))
        if counts[i] > best_count:
            best_count, best = int(counts[i]), (nrm[i], d[i])
    if best is None:
        raise DegenerateInputError("`kinect`: all points are collinear; no ground plane fits")
    normal, d = best

    def signed(normal: np.ndarray, d: float) -> np.ndarray:
        return points[:, 0] * normal[0] + points[:, 1] * normal[1] + points[:, 2] * normal[2] + d

    for _ in range(2):
        inl = np.abs(signed(normal, d)) < thr
        if inl.sum() < 3:
            break
        q = points[inl]
        c = q.mean(axis=0)
        # the smallest principal axis: the eigenvector of the 3x3 scatter (an SVD of the
        # (N, 3) inliers took 36 ms per call on 250k points)
        qc = q - c
        _, vecs = np.linalg.eigh(qc.T @ qc)
        normal = vecs[:, 0]
        d = -float(normal @ c)
    up = choose_up(
        points, normal, d, relief_m=2.0 * thr, name=name, stated_up=cfg.up,
        stated_origin=None if cfg.kinect_origin is None
        else origin_scale * np.asarray(cfg.kinect_origin, dtype=np.float64),
        sensor_at_origin=sensor_at_origin, allow_both=not strict,
    )  # fmt: skip
    if up.rule == "both tried":  # undecided, not strict: the origin's side, as for a sensor frame
        a, b = (up.relief_below, up.relief_above) if d < 0 else (up.relief_above, up.relief_below)
        up = UpSide(d < 0, "origin's side (undecided)", a, b)
    if up.flip:
        normal, d = -normal, -d
    dist = signed(normal, d)
    inl = np.abs(dist) < thr
    if inl.sum() < 3:
        raise DegenerateInputError("`kinect`: no ground plane found (fewer than 3 inliers)")
    origin = points[inl].mean(axis=0)
    origin = origin - normal * (origin @ normal + d)
    return GroundPlane(
        normal,
        float(d),
        plane_frame(normal, origin),
        float(inl.mean()),
        float(np.sqrt(np.mean(dist[inl] ** 2))),
        up,
    )


@dataclass(frozen=True)
class GroundGrid:
    """A regular grid on the ground plane (ground frame x-y), row = y, column = x.

    Attributes
    ----------
    origin : (2,) float64, metres
        Ground x, y of the corner of cell (0, 0).
    cell_m : float
    shape : (rows, cols)
    """

    origin: np.ndarray
    cell_m: float
    shape: Tuple[int, int]

    @classmethod
    def covering(cls, xy: np.ndarray, cell_m: float, pad_m: float) -> GroundGrid:
        lo = xy.min(axis=0) - pad_m
        hi = xy.max(axis=0) + pad_m
        cols = int(math.ceil((hi[0] - lo[0]) / cell_m)) + 1
        rows = int(math.ceil((hi[1] - lo[1]) / cell_m)) + 1
        if rows * cols > 25_000_000:
            raise InvalidInputError(
                f"`fine.cell_m` = {cell_m} m gives a {rows} x {cols} ground grid over "
                f"{hi[0] - lo[0]:.3g} x {hi[1] - lo[1]:.3g} m: is `kinect_units` right?"
            )
        return cls(lo, cell_m, (rows, cols))

    def index(
        self, points: np.ndarray, t: Optional[np.ndarray] = None, num_threads: Optional[int] = None
    ) -> np.ndarray:
        """The flat cell index ``row * cols + col`` of each point, -1 outside the grid.

        Parameters
        ----------
        points : (N, 2) or (N, 3) float64
            Ground x-y (a third column is ignored), or any frame's points with ``t``.
        t : (4, 4) float64, optional
            Rigid transform of ``points`` into the ground frame (only x and y are computed).

        Returns
        -------
        (N,) int64
        """
        from . import _core

        p = np.asarray(points, dtype=np.float64)
        if p.ndim == 2 and p.shape[1] == 2:
            p = np.column_stack([p, np.zeros(len(p))])
        tt = None if t is None else np.ascontiguousarray(t, dtype=np.float64)
        rows, cols = self.shape
        return _core.grid_cells(
            p, tt, float(self.origin[0]), float(self.origin[1]), float(self.cell_m), rows, cols,
            num_threads,
        )  # fmt: skip

    def _as_index(self, where: np.ndarray) -> np.ndarray:
        w = np.asarray(where)
        return w if w.ndim == 1 and w.dtype.kind == "i" else self.index(w)

    def lookup(self, image: np.ndarray, where: np.ndarray) -> np.ndarray:
        """``image[cell of each point]``, False/0 outside the grid; ``where`` is ground x-y
        ``(N, 2)`` or an :meth:`index`."""
        idx = self._as_index(where)
        out = image.reshape(-1)[idx]
        out[idx < 0] = 0
        return out

    def count(self, where: np.ndarray) -> np.ndarray:
        """Points per cell, ``(rows, cols)`` int64; ``where`` as in :meth:`lookup`."""
        idx = self._as_index(where)
        return np.bincount(idx[idx >= 0], minlength=self.size).reshape(self.shape)

    @property
    def size(self) -> int:
        return self.shape[0] * self.shape[1]

    @property
    def extent(self) -> Tuple[float, float, float, float]:
        """(xmin, xmax, ymin, ymax) of the grid, metres (for images)."""
        x0, y0 = self.origin
        return (x0, x0 + self.shape[1] * self.cell_m, y0, y0 + self.shape[0] * self.cell_m)


def disk(radius_cells: int) -> np.ndarray:
    """A disk of ``radius_cells`` cells as a ``(2r + 1, 2r + 1)`` uint8 structuring element."""
    r = max(0, int(radius_cells))
    yy, xx = np.mgrid[-r : r + 1, -r : r + 1]
    return (xx * xx + yy * yy <= r * r).astype(np.uint8)


def grow_fine_regions(
    grid: GroundGrid, cells: np.ndarray, seed: np.ndarray, cfg: FineConfig
) -> Tuple[np.ndarray, np.ndarray]:
    """The fine regions on ``grid`` from the points that are fine themselves.

    A cell is fine where most of its points are (isolated noisy points seed nothing); with
    ``cfg.method`` other than "all", the fine cells are closed (3 x 3), regions under
    ``cfg.min_region_area_m2`` dropped, and the rest grown by ``cfg.buffer_m`` on the ground.

    Parameters
    ----------
    grid : GroundGrid
    cells : (N,) int64
        The cell of each point (:meth:`GroundGrid.index`; -1 outside the grid).
    seed : (N,) bool
        The points that meet the criterion themselves (elevation above ``cfg.threshold_m``, a
        mask, or all).
    cfg : FineConfig

    Returns
    -------
    labels : (rows, cols) int32
        0 = coarse, k >= 1 = fine region k (after the buffer band).
    seed_cells : (rows, cols) bool
        The cells that were fine before the buffer.
    """
    import cv2

    total = grid.count(cells)
    fine = grid.count(cells[seed])
    seed_cells = (fine > 0) & (2 * fine >= total)
    seed_u8 = seed_cells.astype(np.uint8)
    if cfg.method != "all":
        seed_u8 = cv2.morphologyEx(seed_u8, cv2.MORPH_CLOSE, np.ones((3, 3), np.uint8))
        n, lab, stats, _ = cv2.connectedComponentsWithStats(seed_u8, connectivity=8)
        min_cells = cfg.min_region_area_m2 / cfg.cell_m**2
        small = np.flatnonzero(stats[:, cv2.CC_STAT_AREA] < min_cells)
        small = small[small > 0]
        if small.size:
            seed_u8[np.isin(lab, small)] = 0
    seed_cells = seed_u8.astype(bool)
    grown = seed_u8
    r = int(round(cfg.buffer_m / cfg.cell_m))
    if r > 0 and cfg.method != "all":
        grown = cv2.dilate(seed_u8, disk(r))
    _, labels = cv2.connectedComponents(grown, connectivity=8)
    return labels.astype(np.int32), seed_cells


__all__ = [
    "FineConfig",
    "GroundConfig",
    "GroundGrid",
    "GroundPlane",
    "disk",
    "fit_ground_plane",
    "grow_fine_regions",
    "plane_frame",
]
