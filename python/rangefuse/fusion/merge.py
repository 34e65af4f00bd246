"""Stages 7-8, fusion and surface: Kinect outside the fine regions, laser inside; the mesh.

Each fused point keeps its source (:data:`KINECT`, :data:`LASER`), its uncertainty from its
sensor's error model and its region; the seam between the two lies on the ground inside the
buffer band, where both sensors agree (:func:`seam_quality` measures it). The surface is the 2.5D
Delaunay triangulation of the fused points in the ground frame (x-y on the ground plane).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any, Dict, Tuple

import numpy as np

from ..errors import InvalidInputError
from ..geometry import apply_transform as _transform
from ..geometry import invert_transform as _inv
from ..ground import GroundGrid
from .config import FusionConfig, SurfaceConfig
from .kinect_frame import KinectFrame, kinect_sigma

KINECT: int = 0
"""Source label of Kinect points in fused clouds."""
LASER: int = 1
"""Source label of laser points in fused clouds."""


@dataclass(frozen=True)
class Merged:
    """The fused cloud.

    Attributes
    ----------
    points : (M, 3) float64, metres
        The fused points, Kinect frame.
    points_ground : (M, 3) float64, metres
        The same in the ground frame.
    source : (M,) uint8
        :data:`KINECT` or :data:`LASER`.
    sigma_m : (M,) float64
        Each point's standard uncertainty from its sensor's error model, metres.
    region : (M,) int32
        The fine region of each point (0 = coarse).
    laser_cells : (rows, cols) bool
        The cells where the fused points come from the laser.
    kinect_used, laser_used, kinect_replaced : int
        Kinect points kept, laser points taken (before the voxel averaging), Kinect points
        dropped for the laser's.
    seam : dict
        :func:`seam_quality`.
    """

    points: np.ndarray
    points_ground: np.ndarray
    source: np.ndarray
    sigma_m: np.ndarray
    region: np.ndarray
    laser_cells: np.ndarray
    kinect_used: int
    laser_used: int
    kinect_replaced: int
    seam: Dict[str, float]


def merge(
    frame: KinectFrame,
    laser_kinect: np.ndarray,
    laser_ground: np.ndarray,
    laser_cells: np.ndarray,
    labels: np.ndarray,
    cfg: FusionConfig,
) -> Merged:
    """Kinect outside the fine regions, laser inside where it saw; the seam on the ground.

    Parameters
    ----------
    frame : KinectFrame
    laser_kinect, laser_ground : (L, 3) float64, metres
        The aligned laser points in the Kinect frame and in the ground frame.
    laser_cells : (L,) int64
        Their cells on ``frame.grid`` (-1 outside).
    labels : (rows, cols) int32
        The fine regions on ``frame.grid``.
    cfg : FusionConfig

    Returns
    -------
    Merged
    """
    grid, kin_g, kin_idx = frame.grid, frame.points_ground, frame.cells
    las_k, las_g, las_idx = laser_kinect, laser_ground, laser_cells
    t_ground_kinect = frame.t_ground_kinect
    fine = labels > 0
    laser_cnt = grid.count(las_idx)
    # The laser's footprint: the cells it hit. Its occlusion shadows inside a fine region keep
    # the Kinect's points, so the fused surface has holes only where neither sensor saw.
    use_laser = fine & (laser_cnt > 0)
    las_front_ok = np.ones(len(las_g), dtype=bool)
    tol = cfg.merge.front_tolerance_m
    if tol > 0:
        # A z-buffer per cell: the front-most surface of each sensor (highest elevation).
        def front(pts: np.ndarray, idx: np.ndarray) -> np.ndarray:
            inside = idx >= 0
            top = np.full(grid.size, -np.inf)
            np.maximum.at(top, idx[inside], pts[inside, 2])
            return top.reshape(grid.shape)

        lf, kf = front(las_g, las_idx), front(kin_g, kin_idx)
        use_laser &= lf >= kf - tol
        las_front_ok = las_g[:, 2] >= grid.lookup(lf, las_idx) - tol
    kin_in = grid.lookup(use_laser, kin_idx)
    step = cfg.merge.kinect_edge_step_m
    if step > 0:
        import cv2

        inside = kin_idx >= 0
        flat = kin_idx[inside]
        hi = np.full(grid.size, -np.inf)
        lo = np.full(grid.size, np.inf)
        np.maximum.at(hi, flat, kin_g[inside, 2])
        np.minimum.at(lo, flat, kin_g[inside, 2])
        k3 = np.ones((3, 3), np.uint8)
        hi3 = cv2.dilate(
            np.where(np.isfinite(hi), hi, -1e9).reshape(grid.shape).astype(np.float32), k3
        )
        lo3 = cv2.erode(
            np.where(np.isfinite(lo), lo, 1e9).reshape(grid.shape).astype(np.float32), k3
        )
        # inside the regions only: the seam band on the ground keeps the Kinect's points
        interior = cv2.erode(fine.astype(np.uint8), k3, iterations=3).astype(bool)
        edge = (hi3 - lo3 > step) & (hi3 > -1e8) & interior & ~use_laser
        kin_in |= grid.lookup(edge, kin_idx)
    las_in = grid.lookup(use_laser, las_idx) & las_front_ok
    if not las_in.any():
        raise InvalidInputError(
            "no laser point falls inside a fine region: the laser scan does not cover what the "
            "Kinect found (check the alignment and the fine-region settings)"
        )
    lp, l_sigma = laser_surface(las_k[las_in], cfg)
    # voxel means at the regions' border may fall just outside: they stay out
    keep = grid.lookup(use_laser, grid.index(lp, t_ground_kinect))
    lp, l_sigma = lp[keep], l_sigma[keep]
    if step > 0 and len(lp):
        kin_in |= window_mixtures(frame, kin_in, fine, _transform(t_ground_kinect, lp), cfg)
    kp = frame.points[~kin_in]
    points = np.concatenate([kp, lp])
    source = np.concatenate([np.full(len(kp), KINECT, np.uint8), np.full(len(lp), LASER, np.uint8)])
    # Error models: the Kinect's along its view rays (Khoshelham & Elberink 2012), from each
    # point's depth and range; the laser's from its surface fit.
    k_sigma = kinect_sigma(frame, cfg.merge.kinect_sigma_k_per_m, np.flatnonzero(~kin_in))
    sigma = np.concatenate([k_sigma, l_sigma])
    pg = _transform(t_ground_kinect, points)
    pg_idx = grid.index(pg)
    region = grid.lookup(labels, pg_idx).astype(np.int32)
    seam = seam_quality(pg, pg_idx, source, grid, fine, cfg.fine.threshold_m)
    return Merged(
        points, pg, source, sigma, region, use_laser, len(kp), int(las_in.sum()),
        int(kin_in.sum()), seam,
    )  # fmt: skip


def window_mixtures(
    frame: KinectFrame,
    replaced: np.ndarray,
    fine: np.ndarray,
    laser_ground: np.ndarray,
    cfg: FusionConfig,
) -> np.ndarray:
    """The Kinect points inside the fine regions whose correlation window reaches a surface the
    laser saw at another height: mixtures of the two, not measurements of either.

    The Kinect v1 averages disparity over its correlation window (``align.kinect_window_px``,
    9 px), so a reading within half a window of a step is a blend of both sides: the smeared
    edges of a box seen by the Kinect lie between its top and the ground. Where the laser did
    not see (its occlusion shadow beside a wall) the fusion keeps the Kinect's points; those
    within half a window, on the ground, of a laser point more than ``merge.kinect_edge_step_m``
    above or below them are such blends and are dropped (the surface there is known to
    neither sensor). Half a window on the ground is half the window in pixels times the
    Kinect's pixel footprint, the median distance between neighbouring Kinect points.

    Parameters
    ----------
    frame : KinectFrame
    replaced : (N,) bool
        The Kinect points already replaced by the laser's.
    fine : (rows, cols) bool
        The fine cells.
    laser_ground : (M, 3) float64, metres
        The fused laser points in the ground frame.
    cfg : FusionConfig

    Returns
    -------
    (N,) bool
        The Kinect points to drop.
    """
    from ..neighbors import KdTree

    out = np.zeros(len(frame.points), dtype=bool)
    cand = np.flatnonzero(~replaced & frame.grid.lookup(fine, frame.cells))
    if len(cand) == 0 or len(laser_ground) == 0:
        return out
    sub = frame.points[:: max(1, len(frame.points) // 5000)]
    d, _ = frame.tree.query(sub, k=2)
    footprint = float(np.median(np.asarray(d)[:, 1]))
    radius = 0.5 * cfg.align.kinect_window_px * footprint
    if not radius > 0:
        return out
    flat = np.column_stack([laser_ground[:, :2], np.zeros(len(laser_ground))])
    kg = frame.points_ground[cand]
    nb = KdTree(flat).query_radius(np.column_stack([kg[:, :2], np.zeros(len(kg))]), radius)
    cnt = nb.counts()
    has = cnt > 0
    if not has.any():
        return out
    dz = np.abs(laser_ground[nb.indices, 2] - np.repeat(kg[:, 2], cnt))
    starts = nb.offsets[:-1][has]
    worst = np.zeros(len(cand))
    worst[has] = np.maximum.reduceat(dz, starts)
    out[cand[worst > cfg.merge.kinect_edge_step_m]] = True
    return out


def laser_surface(points: np.ndarray, cfg: FusionConfig) -> Tuple[np.ndarray, np.ndarray]:
    """The laser's points inside the fine regions as estimates of the surface, and their
    uncertainty.

    Each laser sample carries the scanner's noise along its ray; the surface is smooth over a
    few sample spacings, so a sample alone is a worse estimate of it than a fit of its
    neighbourhood. The samples are first averaged per voxel (``merge.laser_voxel_m``; a mean of
    n samples has the noise sigma / sqrt(n)), then each mean is projected onto a robust
    weighted plane of its ``merge.laser_fit_neighbors`` nearest means, each weighted by its
    sample count (:func:`rangefuse.surface_fit.fit_surface`: samples across a step get no
    weight, a sample off its own plane stays). Its uncertainty is the plane's, propagated from
    the noise (``merge.laser_sigma_m``, or estimated from the samples' residuals when 0).

    Parameters
    ----------
    points : (L, 3) float64, metres
        The laser's points inside the fine regions, Kinect frame.
    cfg : FusionConfig

    Returns
    -------
    points : (M, 3) float64, metres
    sigma : (M,) float64, metres
    """
    from ..geometry import voxel_downsample
    from ..surface_fit import fit_surface

    m = cfg.merge
    lp = np.asarray(points, dtype=np.float64)
    counts = np.ones(len(lp))
    if m.laser_voxel_m > 0 and len(lp):
        lp, c, _ = voxel_downsample(lp, m.laser_voxel_m, return_index=True)
        counts = c.astype(np.float64)
    stated = m.laser_sigma_m if m.laser_sigma_m > 0 else None
    k = m.laser_fit_neighbors
    if 0 < k < 8:
        raise InvalidInputError(f"`merge.laser_fit_neighbors` = {k}: 0 (off) or at least 8")
    if k == 0 or len(lp) < k:
        s0 = stated if stated is not None else math.nan
        return lp, s0 / np.sqrt(counts)
    fit = fit_surface(lp, counts, k=k, noise_sigma=stated, num_threads=cfg.num_threads)
    return fit.points, fit.sigma


def seam_quality(
    pg: np.ndarray,
    pg_idx: np.ndarray,
    source: np.ndarray,
    grid: GroundGrid,
    fine: np.ndarray,
    threshold_m: float,
) -> Dict[str, float]:
    """Step and gap at the seam, the fine regions' boundary, measured on the ground.

    ``step_mm``: median elevation of the laser points in the seam's inner cell ring minus that
    of the Kinect points in its outer ring (ground points only). ``gap_p95_mm``: 95th
    percentile, over the fused points of both rings, of the distance across the ground to the
    nearest fused point of the other ring. ``empty_band_cells``: share of the two rings' cells
    that hold no fused point although the Kinect saw them. ``pg``: the fused points in the
    ground frame, ``pg_idx`` their cells, ``fine`` the fine cells, ``threshold_m`` the fine
    threshold (ground points are those within half of it of the plane).
    """
    import cv2

    from ..neighbors import KdTree

    u8 = fine.astype(np.uint8)
    k3 = np.ones((3, 3), np.uint8)
    inner = fine & ~cv2.erode(u8, k3).astype(bool)
    outer = cv2.dilate(u8, k3).astype(bool) & ~fine
    on_ground = np.abs(pg[:, 2]) < 0.5 * threshold_m
    li = grid.lookup(inner, pg_idx)
    ko = grid.lookup(outer, pg_idx)
    out: Dict[str, float] = {
        "inner_laser_points": int(np.sum(li & (source == LASER))),
        "outer_kinect_points": int(np.sum(ko & (source == KINECT))),
    }
    if li.sum() < 10 or ko.sum() < 10:
        out.update(step_mm=math.nan, gap_p95_mm=math.nan, empty_band_cells=math.nan)
        return out
    lg = li & on_ground & (source == LASER)
    kg = ko & on_ground & (source == KINECT)
    if lg.sum() >= 10 and kg.sum() >= 10:
        out["step_mm"] = 1000.0 * float(np.median(pg[lg, 2]) - np.median(pg[kg, 2]))
    else:
        out["step_mm"] = math.nan

    def flat(sel: np.ndarray) -> np.ndarray:
        return np.column_stack([pg[sel, :2], np.zeros(int(sel.sum()))])

    d1, _ = KdTree(flat(ko)).query(flat(li))
    d2, _ = KdTree(flat(li)).query(flat(ko))
    out["gap_p95_mm"] = 1000.0 * float(np.percentile(np.concatenate([d1, d2]), 95))
    band = inner | outer
    filled = grid.count(pg_idx) > 0
    out["empty_band_cells"] = float(np.sum(band & ~filled)) / max(1, int(band.sum()))
    return out


def surface(
    merged: Merged, t_ground_kinect: np.ndarray, cfg: SurfaceConfig
) -> Tuple[Any, np.ndarray]:
    """The fused surface: the 2.5D Delaunay triangulation of the fused points in the ground
    frame (triangles with an edge over ``cfg.max_edge_length_m`` on the ground dropped), its
    vertices back in the Kinect frame; returns ``(Mesh, (V,) uint8 source of each vertex)``."""
    from ..geometry import delaunay_2_5d

    pg = merged.points_ground
    mel = cfg.max_edge_length_m
    mesh_g = delaunay_2_5d(pg, max_edge_length=mel if mel > 0 else None)
    return _mesh_in_kinect(mesh_g, t_ground_kinect, pg, merged.source)


def _mesh_in_kinect(
    mesh_g: Any, t_ground_kinect: np.ndarray, pg: np.ndarray, source: np.ndarray
) -> Tuple[Any, np.ndarray]:
    """The ground-frame mesh with its vertices back in the Kinect frame, and vertex labels."""
    from ..geometry import Mesh
    from ..neighbors import KdTree

    vg = np.asarray(mesh_g.vertices)
    voi = getattr(mesh_g, "vertex_of_input", None)
    if vg.shape == pg.shape and np.array_equal(vg, pg):
        vsrc = source
    elif voi is not None and len(voi) == len(source):
        vsrc = np.zeros(len(vg), dtype=source.dtype)
        voi = np.asarray(voi)
        vsrc[voi[::-1]] = source[::-1]  # the first input point of each vertex names it
    else:  # duplicates merged: label each vertex by its nearest fused point
        _, idx = KdTree(pg).query(vg)
        vsrc = source[idx]
    vk = _transform(_inv(t_ground_kinect), vg)
    return Mesh(vk, np.asarray(mesh_g.triangles, dtype=np.uint32)), vsrc


__all__ = ["KINECT", "LASER", "Merged", "laser_surface", "merge", "seam_quality", "surface"]
