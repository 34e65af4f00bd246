"""A simulated survey site: one terrain scene, many overlapping Kinect + laser pairs over it,
with the truth (the scene's surface and each Kinect's pose).

The rig stops on a grid (rows visited alternately left to right and right to left, as a rig
sweeps a site), each stop turned by a few degrees, ``height_m`` above the ground. The scene is
the sandy ground of :func:`rangefuse.simulate.terrain_scene` over the whole site with boxes
placed near each stop (so that each pair has fine regions for its laser, and each overlap
carries relief for the registration); the laser scans the fine regions its Kinect sees.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass
from pathlib import Path
from typing import List, Sequence, Tuple

import numpy as np

from ..camera import KINECT_V1_DEPTH_INTRINSICS
from ..errors import InvalidInputError
from ..io import PathLike, write_points, write_text_atomic
from ..simulate import (
    KinectV1,
    LaserLineScanner,
    SceneObject,
    TerrainScene,
    look_down_pose,
    terrain_scene,
)
from .pairs import format_pose

#: Box heights drawn from (metres): two below the 4 cm fine threshold, four above (as
#: :func:`rangefuse.simulate.terrain_scene`'s "objects" scene).
BOX_HEIGHTS_M = (0.02, 0.03, 0.05, 0.07, 0.10, 0.14)


@dataclass(frozen=True)
class SimulatedSite:
    """What :func:`simulated_site` returns.

    Attributes
    ----------
    scene : TerrainScene
        The site (world frame, metres, z up).
    t_world_kinect : list of (4, 4) float64
        Each pair's true Kinect pose.
    kinect : list of (N, 3) float64
        Each pair's Kinect cloud in its camera frame, metres.
    laser : list of (L, 3) float64
        Each pair's laser cloud in its scanner frame, metres.
    bad : tuple of int
        The pairs whose laser scan is of another site (they must fail the trust check).
    """

    scene: TerrainScene
    t_world_kinect: List[np.ndarray]
    kinect: List[np.ndarray]
    laser: List[np.ndarray]
    bad: Tuple[int, ...] = ()


def stops(
    n_pairs: int, spacing_m: Tuple[float, float], seed: int, yaw_deg: float = 0.0
) -> List[Tuple[float, ...]]:
    """``(x, y, yaw_deg)`` of each stop: a grid of ``ceil(sqrt(n))`` columns in snake order."""
    cols = max(1, math.ceil(math.sqrt(n_pairs)))
    rows = math.ceil(n_pairs / cols)
    rng = np.random.default_rng([seed, 19])
    out = []
    for k in range(n_pairs):
        r, c = divmod(k, cols)
        c = c if r % 2 == 0 else cols - 1 - c
        x = (c - (cols - 1) / 2) * spacing_m[0]
        y = (r - (rows - 1) / 2) * spacing_m[1]
        out.append((x, y, float(rng.uniform(-yaw_deg, yaw_deg))))
    return out


def _boxes(
    centres: Sequence[Tuple[float, ...]], per_stop: int, reach: Tuple[float, float], seed: int
) -> List[SceneObject]:
    """``per_stop`` boxes near each stop, none touching another (rejection sampling)."""
    rng = np.random.default_rng([seed, 23])
    objects: List[SceneObject] = []
    for x, y, _ in centres:
        placed, tries = 0, 0
        while placed < per_stop and tries < 200:
            tries += 1
            size = tuple(float(v) for v in rng.uniform(0.06, 0.20, 2))
            c = (
                x + float(rng.uniform(-reach[0], reach[0])),
                y + float(rng.uniform(-reach[1], reach[1])),
            )
            r = 0.5 * math.hypot(*size) + 0.03
            if any(math.dist(c, o.center) < r + 0.5 * math.hypot(*o.size) for o in objects):
                continue
            i = len(objects)
            h = BOX_HEIGHTS_M[int(rng.integers(2, len(BOX_HEIGHTS_M)))] if placed == 0 else (
                BOX_HEIGHTS_M[int(rng.integers(0, len(BOX_HEIGHTS_M)))]
            )  # fmt: skip
            colour = tuple(int(v) for v in rng.integers(60, 220, 3))
            yaw = float(rng.uniform(0, math.pi))
            objects.append(SceneObject(i + 1, f"box-{i + 1}", c, size, yaw, -0.01, h, colour))
            placed += 1
    return objects


def simulated_site(
    n_pairs: int = 6,
    *,
    seed: int = 0,
    spacing_m: Tuple[float, float] = (0.45, 0.35),
    height_m: float = 1.0,
    view: float = 1.0,
    stage_step_m: float = 0.003,
    boxes_per_stop: int = 2,
    bad: Sequence[int] = (),
) -> SimulatedSite:
    """Simulate a site of ``n_pairs`` overlapping pairs (see the module docstring).

    Parameters
    ----------
    n_pairs : int
        Stops of the rig (>= 1).
    seed : int
        Seeds the ground, the boxes, the turns and the sensors' noise.
    spacing_m : (float, float)
        Between stops along x and y, metres (the default overlaps neighbours by about half a
        Kinect footprint at 1 m).
    height_m : float
        The Kinect's height above the ground, metres.
    view : float
        The share of the Kinect's 640 x 480 image kept, centred (0.5: the middle 320 x 240,
        a quarter of the footprint at the full pixel density; for quick runs).
    stage_step_m : float
        The laser stage's step, metres.
    boxes_per_stop : int
        Boxes placed near each stop (the first one above the fine threshold).
    bad : sequence of int
        Pairs whose laser scan is taken of another site (a wrong file in the pairs list).

    Returns
    -------
    SimulatedSite
    """
    if isinstance(n_pairs, bool) or not isinstance(n_pairs, int) or n_pairs < 1:
        raise InvalidInputError(f"`n_pairs` must be an int >= 1, got {n_pairs!r}")
    bad = tuple(int(b) for b in bad)
    if any(not 0 <= b < n_pairs for b in bad):
        raise InvalidInputError(f"`bad` must name pairs in 0..{n_pairs - 1}, got {bad}")
    where = stops(n_pairs, spacing_m, seed)
    intr = _cropped(view)
    half = (0.55 * view * height_m, 0.42 * view * height_m)  # the footprint's half-sides
    xs = [p[0] for p in where]
    ys = [p[1] for p in where]
    extent = (
        min(xs) - 2 * half[0],
        max(xs) + 2 * half[0],
        min(ys) - 2 * half[1],
        max(ys) + 2 * half[1],
    )
    ground = terrain_scene(seed, kind="flat", extent=extent)
    reach = (0.45 * half[0], 0.45 * half[1])
    scene = dataclasses.replace(
        ground, kind="objects", objects=_boxes(where, boxes_per_stop, reach, seed)
    )
    other = dataclasses.replace(
        ground, kind="objects", objects=_boxes(where, boxes_per_stop, reach, seed + 1)
    )
    poses, kin, las = [], [], []
    for k, (x, y, yaw) in enumerate(where):
        t = look_down_pose(height_m, x_m=x, y_m=y, yaw_deg=yaw)
        km = KinectV1(intrinsics=intr, t_world_kinect=t, invalid_band_px=0)
        frame = km.capture(scene, seed + 2 * k)
        kin.append(np.asarray(frame.points(), dtype=np.float64))
        lm = LaserLineScanner(t_world_kinect=t, stage_step_m=stage_step_m)
        seen = scene if k not in bad else other
        regions = [r for r in seen.fine_regions() if _meets(r, x, y, half)]
        local = dataclasses.replace(
            seen, extent=(x - half[0], x + half[0], y - half[1], y + half[1])
        )
        las.append(np.asarray(lm.scan(local, seed + 2 * k + 1, regions).points_m, dtype=np.float64))
        poses.append(t)
    return SimulatedSite(scene, poses, kin, las, bad)


def _cropped(view: float):
    """The Kinect's depth camera with only the middle ``view`` of its image (same pixels)."""
    if not (0 < view <= 1):
        raise InvalidInputError(f"`view` must be in (0, 1], got {view}")
    k = dataclasses.replace(KINECT_V1_DEPTH_INTRINSICS, distortion=())
    w, h = max(16, round(k.width * view)), max(16, round(k.height * view))
    return dataclasses.replace(
        k, cx=k.cx - (k.width - w) / 2, cy=k.cy - (k.height - h) / 2, width=w, height=h
    )


def _meets(region: Sequence[float], x: float, y: float, half: Tuple[float, float]) -> bool:
    """Whether a fine region's box meets a stop's footprint (the laser scans what the Kinect
    sees, so that both find the same fine regions)."""
    return (
        region[0] < x + half[0] and region[2] > x - half[0]
        and region[1] < y + half[1] and region[3] > y - half[1]
    )  # fmt: skip


def write_site(site: SimulatedSite, folder: PathLike, *, poses: bool = False) -> Path:
    """Write the site's clouds (PLY, metres) and its ``pairs.csv`` into ``folder``; with
    ``poses``, the pairs file gives each pair's true pose (else the pairs are chained).
    Returns the pairs file's path."""
    root = Path(folder)
    root.mkdir(parents=True, exist_ok=True)
    lines = ["name,kinect,laser" + (",pose" if poses else "")]
    for k, (kin, las) in enumerate(zip(site.kinect, site.laser)):
        name = f"stop-{k:02d}"
        write_points(root / f"{name}-kinect.ply", kin, units="m")
        write_points(root / f"{name}-laser.ply", las, units="m")
        row = f"{name},{name}-kinect.ply,{name}-laser.ply"
        lines.append(row + (f",{format_pose(site.t_world_kinect[k])}" if poses else ""))
    return write_text_atomic(root / "pairs.csv", "\n".join(lines) + "\n")


__all__ = ["BOX_HEIGHTS_M", "SimulatedSite", "simulated_site", "stops", "write_site"]
