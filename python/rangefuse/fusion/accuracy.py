"""Accuracy against a known surface: simulated scenes' truth, a reference scan."""

from __future__ import annotations

import math
from typing import Any, Dict, Optional, Tuple

import numpy as np

from ..geometry import apply_transform as _transform
from ..geometry import invert_transform as _inv
from .result import FusionResult


def surface_heights(
    vertices: np.ndarray,
    triangles: np.ndarray,
    origin: np.ndarray,
    spacing: float,
    shape: Tuple[int, int],
) -> np.ndarray:
    """Heights of a 2.5D mesh (z over x-y) at the nodes of a regular grid, ``(rows, cols)``.

    Node ``(r, c)`` is at ``origin + (c, r) * spacing``. Each triangle is rasterised over the
    nodes of its bounding box (barycentric test); where triangles overlap in x-y (near-vertical
    walls), the highest one counts. NaN where no triangle covers a node.
    """
    rows, cols = shape
    p = vertices[triangles.astype(np.int64)]  # (T, 3, 3)
    lo = np.ceil((p[:, :, :2].min(axis=1) - origin) / spacing).astype(np.int64)
    hi = np.floor((p[:, :, :2].max(axis=1) - origin) / spacing).astype(np.int64)
    lo = np.maximum(lo, 0)
    hi = np.minimum(hi, [cols - 1, rows - 1])
    w = np.maximum(hi[:, 0] - lo[:, 0] + 1, 0)
    h = np.maximum(hi[:, 1] - lo[:, 1] + 1, 0)
    n = w * h
    out = np.full(rows * cols, -np.inf)
    tri = np.repeat(np.arange(len(p)), n)
    if tri.size == 0:
        return np.full(shape, np.nan)
    k = np.arange(tri.size) - np.repeat(np.cumsum(n) - n, n)
    cx = lo[tri, 0] + k % w[tri]
    cy = lo[tri, 1] + k // w[tri]
    qx = origin[0] + cx * spacing
    qy = origin[1] + cy * spacing
    a, b, c = p[tri, 0], p[tri, 1], p[tri, 2]
    det = (b[:, 0] - a[:, 0]) * (c[:, 1] - a[:, 1]) - (c[:, 0] - a[:, 0]) * (b[:, 1] - a[:, 1])
    good = np.abs(det) > 1e-18
    with np.errstate(divide="ignore", invalid="ignore"):
        l1 = ((qx - a[:, 0]) * (c[:, 1] - a[:, 1]) - (c[:, 0] - a[:, 0]) * (qy - a[:, 1])) / det
        l2 = ((b[:, 0] - a[:, 0]) * (qy - a[:, 1]) - (qx - a[:, 0]) * (b[:, 1] - a[:, 1])) / det
    eps = -1e-9
    inside = good & (l1 >= eps) & (l2 >= eps) & (l1 + l2 <= 1 - eps)
    z = a[:, 2] + l1 * (b[:, 2] - a[:, 2]) + l2 * (c[:, 2] - a[:, 2])
    np.maximum.at(out, cy[inside] * cols + cx[inside], z[inside])
    out[~np.isfinite(out)] = np.nan
    return out.reshape(shape)


def surface_errors(
    result: FusionResult,
    height: Any,
    t_truth_kinect: np.ndarray,
    *,
    truth_mesh: Any = None,
    kinect_points: Optional[np.ndarray] = None,
    spacing_m: float = 0.002,
    wall_margin_m: float = 0.003,
    wall_step_m: float = 0.005,
) -> Dict[str, Any]:
    """Vertical errors of the fused surface and of the Kinect's own surface against the truth.

    Both surfaces are 2.5D meshes (the fused one is ``result.mesh``; the Kinect-only one is the
    same Delaunay triangulation of the Kinect points alone) taken in the truth frame (z up) and
    sampled on a regular x-y grid; the error at a grid point is the mesh height minus the true
    height there. Samples are split into ``fine`` (cells where the laser was used),
    ``coarse`` (outside the fine regions) and ``seam`` (two cells either side of the seam).

    Parameters
    ----------
    result : FusionResult
    height : callable ``height(x, y) -> z``
        The true surface's height in the truth frame (metres, z up), vectorised.
    t_truth_kinect : (4, 4)
        Kinect-frame points into the truth frame.
    truth_mesh : Mesh, optional
        The true surface as a mesh: adds point distances (``mesh_distance``) of the fused and
        the Kinect points, ``<part>_fused_dist_rms_mm`` / ``<part>_kinect_dist_rms_mm``.
    kinect_points : (N, 3), optional
        The Kinect input in metres (default: recovered from ``result.kinect_ground``).
    spacing_m : float
        Grid spacing of the samples, metres.
    wall_margin_m, wall_step_m : float
        Samples within ``wall_margin_m`` (x-y) of a rise of the true surface by more than
        ``wall_step_m`` are near a wall: reported as ``fine_walls`` and left out of the rest.

    Returns
    -------
    dict
        ``<part>_fused_vrms_mm``, ``<part>_kinect_vrms_mm`` (RMS vertical error, mm),
        ``<part>_samples``, and ``vertical_improvement`` = fine Kinect / fine fused.
    """
    import cv2

    from ..geometry import delaunay_2_5d, mesh_distance

    if kinect_points is None:
        kinect_points = _transform(_inv(result.t_ground_kinect), result.kinect_ground)
    grid = result.grid
    fine = result.labels > 0
    u8 = fine.astype(np.uint8)
    k3 = np.ones((3, 3), np.uint8)
    band = (cv2.dilate(u8, k3, iterations=2) & (1 - cv2.erode(u8, k3, iterations=2))).astype(bool)
    mel = result.config.surface.max_edge_length_m
    kin_mesh = delaunay_2_5d(result.kinect_ground, max_edge_length=mel if mel > 0 else None)
    t_tk = np.asarray(t_truth_kinect, dtype=np.float64)
    fused_v = _transform(t_tk, np.asarray(result.mesh.vertices))
    kin_v = _transform(t_tk @ _inv(result.t_ground_kinect), np.asarray(kin_mesh.vertices))
    # samples: a regular grid in truth x-y over the Kinect's footprint
    kt = _transform(t_tk, kinect_points)
    lo, hi = kt[:, :2].min(axis=0), kt[:, :2].max(axis=0)
    shape = (int((hi[1] - lo[1]) / spacing_m) + 1, int((hi[0] - lo[0]) / spacing_m) + 1)
    gx, gy = np.meshgrid(
        lo[0] + spacing_m * np.arange(shape[1]), lo[1] + spacing_m * np.arange(shape[0])
    )
    xy = np.column_stack([gx.ravel(), gy.ravel()])
    z_true = height(xy[:, 0], xy[:, 1])
    tris_f = np.asarray(result.mesh.triangles)
    z_fused = surface_heights(fused_v, tris_f, lo, spacing_m, shape).ravel()
    z_kin = surface_heights(kin_v, np.asarray(kin_mesh.triangles), lo, spacing_m, shape).ravel()
    # which part each sample lies in: through the ground frame
    t_gt = result.t_ground_kinect @ _inv(t_tk)
    sg = _transform(t_gt, np.column_stack([xy, z_true]))[:, :2]
    ok = np.isfinite(z_fused) & np.isfinite(z_kin)
    # Samples next to a vertical wall of the true surface: a 2.5D surface cannot follow a
    # wall, so there the vertical error measures the wall's horizontal placement times its
    # height. They are reported apart (``*_walls``) and left out of the other parts.
    near_wall = np.zeros(len(xy), dtype=bool)
    if wall_margin_m > 0:
        m = wall_margin_m
        hs = [height(xy[:, 0] + dx, xy[:, 1] + dy) for dx, dy in
              ((m, 0), (-m, 0), (0, m), (0, -m), (m, m), (-m, -m), (m, -m), (-m, m))]  # fmt: skip
        hs = np.stack([z_true, *hs])
        near_wall = (hs.max(axis=0) - hs.min(axis=0)) > wall_step_m
    out: Dict[str, Any] = {}
    parts = (
        ("fine", result.laser_cells, ~near_wall), ("coarse", ~fine, ~near_wall),
        ("seam", band, ~near_wall), ("fine_walls", result.laser_cells, near_wall),
    )  # fmt: skip
    for name, cells, keep in parts:
        sel = ok & keep & grid.lookup(cells, sg)
        n = int(sel.sum())
        out[f"{name}_samples"] = n
        for who, z in (("fused", z_fused), ("kinect", z_kin)):
            err = z[sel] - z_true[sel]
            out[f"{name}_{who}_vrms_mm"] = (
                1000.0 * float(np.sqrt(np.mean(err**2))) if n else math.nan
            )
    out["vertical_improvement"] = out["fine_kinect_vrms_mm"] / out["fine_fused_vrms_mm"]
    if truth_mesh is not None:
        fused_g = result.points_ground
        kin_g = result.kinect_ground
        for name, cells in (("fine", result.laser_cells), ("coarse", ~fine), ("seam", band)):
            for who, pts_k, pts_g in (
                ("fused", result.points, fused_g),
                ("kinect", kinect_points, kin_g),
            ):
                sel = grid.lookup(cells, pts_g[:, :2])
                if not sel.any():
                    out[f"{name}_{who}_dist_rms_mm"] = math.nan
                    continue
                d = np.asarray(mesh_distance(truth_mesh, _transform(t_tk, pts_k[sel])).distances)
                out[f"{name}_{who}_dist_rms_mm"] = 1000.0 * float(np.sqrt(np.mean(d**2)))
    return out


__all__ = ["surface_errors", "surface_heights"]
