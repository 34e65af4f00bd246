"""A simulated site's survey against its truth: each pair's pose, and the surface's height.

The site frame of a chained survey is the first placed pair's ground frame; it is tied to the
world by that one pair's true pose (as a survey is tied to one control point), so the other
pairs' pose errors are the chain's and the adjustment's. The surface is sampled tile by tile on
a regular x-y grid (one tile in memory at a time); samples within ``wall_margin_m`` of a rise of
the true surface by more than ``wall_step_m`` (box walls) are left out, as in
:func:`rangefuse.fusion.surface_errors`.
"""

from __future__ import annotations

from typing import Any, Dict, Sequence

import numpy as np

from ..fusion.accuracy import surface_heights
from ..geometry import apply_transform, invert_transform
from .stitch import read_tile
from .tiles import TileOutcome


def pose_errors(
    t_site_kinect: Dict[int, np.ndarray], t_world_kinect: Sequence[np.ndarray], root: int
) -> Dict[str, Any]:
    """Each placed pair's pose error (translation mm, rotation deg) with the site tied to the
    world by pair ``root``; returns ``t_world_site`` too."""
    t_world_site = t_world_kinect[root] @ invert_transform(t_site_kinect[root])
    per = {}
    for i, t in sorted(t_site_kinect.items()):
        d = invert_transform(t_world_kinect[i]) @ t_world_site @ t
        ang = np.degrees(np.arccos(np.clip((np.trace(d[:3, :3]) - 1) / 2, -1, 1)))
        per[i] = {
            "translation_mm": float(1000 * np.linalg.norm(d[:3, 3])),
            "rotation_deg": float(ang),
        }
    worst = max((v["translation_mm"] for v in per.values()), default=0.0)
    return {"tied_to_pair": root, "per_pair": per, "max_translation_mm": worst,
            "t_world_site": t_world_site}  # fmt: skip


def surface_error(
    tiles: Sequence[TileOutcome],
    scene: Any,
    t_world_site: np.ndarray,
    *,
    spacing_m: float = 0.005,
    wall_margin_m: float = 0.005,
    wall_step_m: float = 0.005,
) -> Dict[str, Any]:
    """Vertical errors of the site surface against ``scene.height`` (mm): ``rms_mm``,
    ``median_abs_mm``, ``p95_abs_mm``, ``samples``, and the ground / object split."""
    errs, on_obj = [], []
    for t in tiles:
        if t.triangles == 0:
            continue
        v, tri, _, _ = read_tile(t.path)
        vw = apply_transform(t_world_site, v)
        x0, y0, x1, y1 = t.core
        # The tile's nodes in the site frame; heights compared in the world frame, which is the
        # site frame turned about z and shifted (both z up) up to the ground plane's tilt.
        lo = np.floor(vw[:, :2].min(axis=0) / spacing_m) * spacing_m
        hi = vw[:, :2].max(axis=0)
        shape = (int((hi[1] - lo[1]) / spacing_m) + 1, int((hi[0] - lo[0]) / spacing_m) + 1)
        h = surface_heights(vw, tri, lo, spacing_m, shape)
        gy, gx = np.mgrid[0 : shape[0], 0 : shape[1]]
        qx, qy = lo[0] + gx * spacing_m, lo[1] + gy * spacing_m
        q_site = apply_transform(invert_transform(t_world_site), np.column_stack(
            [qx.ravel(), qy.ravel(), np.zeros(qx.size)]))  # fmt: skip
        mine = (
            (q_site[:, 0] >= x0) & (q_site[:, 0] < x1) & (q_site[:, 1] >= y0) & (q_site[:, 1] < y1)
        )
        ok = mine & np.isfinite(h.ravel())
        truth = scene.height(qx.ravel()[ok], qy.ravel()[ok])
        near_wall = np.zeros(ok.sum(), dtype=bool)
        for dx, dy in ((1, 0), (-1, 0), (0, 1), (0, -1)):
            nb = scene.height(
                qx.ravel()[ok] + dx * wall_margin_m, qy.ravel()[ok] + dy * wall_margin_m
            )
            near_wall |= np.abs(nb - truth) > wall_step_m
        keep = ~near_wall
        errs.append((h.ravel()[ok] - truth)[keep])
        on_obj.append((scene.labels(qx.ravel()[ok], qy.ravel()[ok]) > 0)[keep])
    e = np.concatenate(errs) if errs else np.zeros(0)
    obj = np.concatenate(on_obj) if on_obj else np.zeros(0, bool)

    def stats(a: np.ndarray) -> Dict[str, float]:
        if a.size == 0:
            return {"samples": 0}
        return {"samples": int(a.size), "rms_mm": float(1000 * np.sqrt(np.mean(a**2))),
                "median_abs_mm": float(1000 * np.median(np.abs(a))),
                "p95_abs_mm": float(1000 * np.percentile(np.abs(a), 95)),
                "bias_mm": float(1000 * np.mean(a))}  # fmt: skip

    return {
        "spacing_m": spacing_m,
        "all": stats(e),
        "ground": stats(e[~obj]),
        "objects": stats(e[obj]),
    }


__all__ = ["pose_errors", "surface_error"]
