"""The terrain paper's fusion pipeline: a Kinect cloud and a laser scan -> one accurate surface.

Sections 2.3 and 3 of the terrain paper (Singh et al., "Range Data Fusion for Accurate Surface
Generation from Heterogeneous Range Scanners"; ../shared/papers/000_7cf9e1f5bf28c168.txt):

1. inputs: the Kinect cloud (or depth image) and the laser cloud, each in its own frame, in
   metres (``units`` converts);
2. ground and fine regions: the ground plane (RANSAC, refined by least squares) of the Kinect
   cloud; *fine* where the elevation above it exceeds 4 cm (the paper's threshold), grown into
   regions with a buffer band on the ground; or an external mask over the Kinect depth image;
3. common frame: the PCA principal frames of both clouds (``pca_align``);
4. alignment: ICP in that frame, coarse to fine, and a trust check of the result;
5. fusion: Kinect points outside the fine regions, laser points inside (where the laser saw);
   the seam lies on the ground inside the buffer band, where both sensors agree;
6. surface: 2.5D Delaunay of the fused points in the ground frame (x-y on the ground plane).

:func:`fuse` runs it; :class:`FusionConfig` holds every setting; :class:`FusionResult` holds
the outputs and writes them (:meth:`FusionResult.write`).
"""

from __future__ import annotations

import dataclasses
import math
import warnings
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Dict, Iterator, List, Optional, Sequence, Tuple, Union

import numpy as np

from . import config as _config
from .config import setting
from .errors import DegenerateInputError, InvalidInputError, RegistrationError
from .geometry import apply_rotation
from .geometry import apply_transform as _transform
from .geometry import invert_transform as _inv
from .geometry import transform_from_rotvec
from .ground import (
    FineConfig,
    GroundConfig,
    GroundGrid,
    GroundPlane,
    fit_ground_plane,
    grow_fine_regions,
)
from .ground import disk as _disk
from .progress import Stages

KINECT: int = 0
"""Source label of Kinect points in fused clouds."""
LASER: int = 1
"""Source label of laser points in fused clouds."""

#: The timed stages; "icp" includes the PCA common frame and initial alignment; "window" is
#: the window refinement (see :func:`window_refine`; about 0 s when it does not apply).
STAGES = ("inputs", "ground", "fine_regions", "icp", "window", "trust", "fusion", "surface")


class FusionWarning(UserWarning):
    """The pipeline ran but something in its inputs or result deserves a look."""


# --------------------------------------------------------------------------------------------
# configuration: one dataclass per stage


@dataclass(frozen=True)
class InputConfig:
    """Units of the two inputs."""

    kinect_units: str = setting(
        "m", "Units of the Kinect cloud's coordinates.", choices=("m", "cm", "mm", "um", "ft")
    )
    laser_units: str = setting(
        "m", "Units of the laser cloud's coordinates.", choices=("m", "cm", "mm", "um", "ft")
    )
    max_scale_ratio: float = setting(
        30.0,
        "The clouds' sizes (RMS distance from their centroids) may differ by at most this factor;\n"
        "beyond it the inputs are refused (a ratio near 1000 means one is in mm, the other in m).",
        minimum=1.0,
    )


@dataclass(frozen=True)
class AlignConfig:
    """The common frame and the ICP alignment of the laser cloud onto the Kinect cloud."""

    initial: str = setting(
        "pca",
        "pca: the paper's common frame (principal axes of each cloud, sign ambiguity resolved\n"
        "by the lowest residual). identity: the clouds are already roughly aligned. given: init.",
        choices=("pca", "identity", "given"),
    )
    init: Optional[list] = setting(
        None, 'With initial = "given": t_kinect_laser as 4 rows of 4 numbers (metres).'
    )
    method: str = setting(
        "point_to_plane", "ICP error metric.", choices=("point_to_plane", "point_to_point")
    )
    voxel_sizes_m: list = setting(
        [0.02, 0.008],
        "Coarse-to-fine voxel sizes of the first ICP pass, metres; the refinement rounds then\n"
        "run at `refine_voxel_sizes_m` (a first pass down to 3 mm cost 1.2 s and changed\n"
        "nothing the refinement does not redo: seeds 0-4 measured 0.040 deg / 0.40 mm at worst\n"
        "without it, 0.043 deg / 0.45 mm with it).",
    )
    max_correspondence_distance_m: float = setting(
        0.01, "Pairs farther apart are ignored at the finest level, metres; coarser levels\n"
        "scale it by their voxel size over the finest one (0.067 m at 2 cm voxels).",
        minimum=0.0, exclusive_minimum=True,
    )  # fmt: skip
    max_iterations: int = setting(50, "ICP iterations per level.", minimum=1)
    direction: str = setting(
        "kinect_to_laser",
        "kinect_to_laser: the Kinect points are moved onto the laser surface (whose sharp edges\n"
        "and normals make the better target: measured 0.1-0.2 mm against 0.7-1.8 mm the other\n"
        "way on simulated scenes). laser_to_kinect: the reverse.",
        choices=("kinect_to_laser", "laser_to_kinect"),
    )
    refine_rounds: int = setting(
        1, "Refinement rounds after the coarse-to-fine ICP, each on the points away from what\n"
        "only one sensor saw (occlusion shadows, the edges of the laser's footprint); a second\n"
        "round cost ~0.5 s on 1M laser points and did not help (simulated seeds 0-9: seed 5\n"
        "0.133 deg / 0.60 mm with two, 0.127 / 0.52 with one; seed 6 0.52 mm, 0.49 mm).", minimum=0,
    )  # fmt: skip
    refine_hole_margin_m: float = setting(
        0.03, "Points closer than this (on the ground) to a cell that only one sensor saw are\n"
        "left out of the refinement, metres: pairs there pull the alignment sideways.",
        minimum=0.0,
    )  # fmt: skip
    refine_voxel_sizes_m: list = setting(
        [0.003],
        "Voxel pyramid of each refinement round, metres (levels at the finest voxel of\n"
        "`voxel_sizes_m` reuse its averaged clouds and normals).",
    )
    refine_max_correspondence_distance_m: float = setting(
        0.006, "Pair distance at the finest refinement level, metres.",
        minimum=0.0, exclusive_minimum=True,
    )  # fmt: skip
    window_refine: str = setting(
        "auto",
        "Refine against the laser's surface seen through the Kinect's correlation window\n"
        "(see fusion.window_refine), in place of the ICP refinement rounds. auto: when the\n"
        "Kinect came as a depth image (no distortion) and the laser scan as a grid of profiles\n"
        "x angles spaced under `window_max_spacing_px` Kinect pixels; on: whatever the spacing;\n"
        "off: never (ICP refinement rounds only).",
        choices=("auto", "on", "off"),
    )
    kinect_window_px: int = setting(
        9, "Side of the box over which the Kinect averages disparity, pixels (odd; 1 = none):\n"
        "its 9x9 correlation window (ROS kinect_calibration/technical).", minimum=1,
    )  # fmt: skip
    window_iterations: int = setting(8, "Window refinement steps at most.", minimum=1)
    window_max_edge_m: float = setting(
        0.04, "Laser grid neighbours farther apart than this are not joined into the surface\n"
        "(the gaps the scanner did not see stay open), metres. Once a step's samples move to its\n"
        "edge, a ground sample behind a wall lies a laser shadow away from its next neighbour\n"
        "(h tan a: 2 cm for a 5 cm box at 22 deg), and that ground must stay joined. Simulated\n"
        "seeds 0-39 at a 2 mm stage step within 0.05 deg / 0.5 mm: 35 with 2 cm, 38 with 3 cm,\n"
        "39 with 4 cm.",
        minimum=0.0, exclusive_minimum=True,
    )  # fmt: skip
    window_max_spacing_px: float = setting(
        3.0, "auto refines only when the laser grid's coarser spacing is under this many Kinect\n"
        "pixels (at the median depth). Measured on simulated scenes against ICP alone, within\n"
        "0.05 deg / 0.5 mm: a 0.55 mm stage step (1.0 px) 20 of 20 seeds (ICP 9), 2 mm (1.2 px)\n"
        "39 of 40 (ICP 31), 4 mm (2.4 px) 4 of 5 (ICP 3); 8 mm (4.7 px) 0 of 5 at 1.1-2.5 mm\n"
        "(ICP 1, 0.2-2.6 mm).", minimum=0.0, exclusive_minimum=True,
    )  # fmt: skip
    robust: str = setting(
        "none", "Robust kernel of the ICP residuals.", choices=("none", "huber", "tukey")
    )
    min_fitness: float = setting(
        0.5, "Trust: at least this share of laser points must have a Kinect point nearby.",
        minimum=0.0, maximum=1.0,
    )  # fmt: skip
    min_fine_fitness: float = setting(
        0.5, "Trust: the same share among the laser's fine (raised) points: the objects match.",
        minimum=0.0, maximum=1.0,
    )  # fmt: skip
    min_overlap: float = setting(
        0.3, "Trust: share of the laser's ground footprint that the Kinect also covers.",
        minimum=0.0, maximum=1.0,
    )  # fmt: skip
    max_rmse_m: float = setting(
        0.01, "Trust: largest acceptable alignment RMS error, metres.",
        minimum=0.0, exclusive_minimum=True,
    )  # fmt: skip
    on_untrusted: str = setting(
        "raise", "raise: an untrusted alignment raises RegistrationError. warn: fuse anyway,\n"
        "with a FusionWarning and trust.trusted = false in the report.", choices=("raise", "warn"),
    )  # fmt: skip


@dataclass(frozen=True)
class MergeConfig:
    """Fusing the two clouds, and each sensor's error model."""

    laser_voxel_m: float = setting(
        0.002, "Laser points inside the fine regions are averaged on this voxel grid, metres\n"
        "(0 keeps every point).", minimum=0.0,
    )  # fmt: skip
    kinect_sigma_k_per_m: float = setting(
        1.43e-3, "Kinect depth noise model sigma = k * z^2 (z in metres): 1.4 mm at 1 m\n"
        "(Khoshelham & Elberink 2012; ../shared/notes/sensor-facts.md).", minimum=0.0,
    )  # fmt: skip
    laser_sigma_m: float = setting(
        0.0025, "Laser scanner noise, metres (the paper: 2-3 mm).", minimum=0.0
    )
    kinect_edge_step_m: float = setting(
        0.01, "0: off. > 0: inside the fine regions, where the laser did not see, drop the Kinect\n"
        "points of cells whose 3x3 neighbourhood spans more than this in elevation (the\n"
        "Kinect's depth edges are smeared by its correlation window), metres.", minimum=0.0,
    )  # fmt: skip
    front_tolerance_m: float = setting(
        0.0, "0: off (terrain). > 0: keep, per ground cell, only the laser points within this of\n"
        "the laser's front-most (highest) one, and use the laser in a cell only if that front is\n"
        "within this of the Kinect's: for objects seen from different sides (the bunny), where\n"
        "the laser may see surfaces hidden from the Kinect, metres.", minimum=0.0,
    )  # fmt: skip


@dataclass(frozen=True)
class SurfaceConfig:
    """The 2.5D Delaunay surface."""

    max_edge_length_m: float = setting(
        0.006, "Triangles with an edge longer than this on the ground (x-y) are dropped, so that\n"
        "occlusion shadows stay open instead of being bridged, metres; 0 keeps all.",
        minimum=0.0,
    )  # fmt: skip


@dataclass(frozen=True)
class OutputConfig:
    """What `rangefuse fuse` writes."""

    frame: str = setting(
        "kinect", "Frame of the written cloud and mesh: the Kinect's, or the ground frame\n"
        "(x-y on the ground plane, z = elevation).", choices=("kinect", "ground"),
    )  # fmt: skip
    figures: bool = setting(True, "Write the PNG figures.")
    obj: bool = setting(True, "Write mesh.obj beside mesh.ply.")


@_config.register("fuse")
@dataclass(frozen=True)
class FusionConfig(_config.Settings):
    """Settings of the terrain fusion pipeline (rangefuse fuse / rangefuse.fuse)."""

    inputs: InputConfig = field(default_factory=InputConfig, metadata={"doc": "Inputs."})
    ground: GroundConfig = field(default_factory=GroundConfig, metadata={"doc": "Ground plane."})
    fine: FineConfig = field(default_factory=FineConfig, metadata={"doc": "Fine regions."})
    align: AlignConfig = field(default_factory=AlignConfig, metadata={"doc": "Alignment."})
    merge: MergeConfig = field(default_factory=MergeConfig, metadata={"doc": "Fusion."})
    surface: SurfaceConfig = field(default_factory=SurfaceConfig, metadata={"doc": "Surface."})
    output: OutputConfig = field(default_factory=OutputConfig, metadata={"doc": "Outputs."})
    num_threads: Optional[int] = setting(
        None, "Threads of the core's kernels (unset: all cores).", minimum=1
    )


# --------------------------------------------------------------------------------------------
# small geometry helpers


def _rms_size(p: np.ndarray) -> float:
    """RMS distance of the points from their centroid (a scale-free size of a cloud), from at
    most about 100k evenly spaced points (a units check needs no more: 93 ms on a 1M + 300k
    pair from all points)."""
    p = p[:: max(1, len(p) // 100_000)]
    return float(np.sqrt(np.mean(np.sum((p - p.mean(axis=0)) ** 2, axis=1))))


# --------------------------------------------------------------------------------------------
# stage 1: inputs


@dataclass(frozen=True)
class DepthInput:
    """A depth image and its camera, as a Kinect input of :func:`fuse`.

    Attributes
    ----------
    depth : (H, W) float64, metres
        0 or NaN where the pixel has no reading.
    intrinsics : Intrinsics
        The depth camera (its ``(height, width)`` equals ``depth.shape``).
    """

    depth: np.ndarray
    intrinsics: Any


@dataclass
class SensorData:
    """One input cloud in metres, in its sensor's frame.

    Attributes
    ----------
    points : (N, 3) float64, metres
    pixel_index : (N,) int64 or None
        Row-major pixel of each point in the depth image / organized grid it came from.
    grid_shape : (height, width) or None
    intrinsics : Intrinsics or None
        The camera, when known (maps points to pixels for masks).
    name : str
        "kinect" or "laser", for messages.
    rays : (N, 3) float64 or None
        Unit direction of the ray that measured each point, from the sensor towards it, in the
        sensor's frame (a line scan's fan: :func:`_fan_rays`).
    """

    points: np.ndarray
    pixel_index: Optional[np.ndarray] = None
    grid_shape: Optional[Tuple[int, int]] = None
    intrinsics: Any = None
    name: str = ""
    rays: Optional[np.ndarray] = None


def as_sensor_data(value: Any, name: str, units: str, *, intrinsics: Any = None) -> SensorData:
    """Normalise an input: an ``(N, 3)`` array, a :class:`rangefuse.io.PointCloud`, an object
    with ``depth`` and ``intrinsics`` (a Kinect frame: converted by ``depth_to_points``), or one
    with ``points`` (and optionally ``units``: a laser scan)."""

    data = _as_sensor_data(value, name, units, intrinsics)
    bad = ~np.isfinite(data.points).all(axis=1)
    if bad.any():
        raise InvalidInputError(
            f"`{name}` has {int(bad.sum())} non-finite point(s), the first at row "
            f"{int(np.argmax(bad))}"
        )
    return data


def _as_sensor_data(value: Any, name: str, units: str, intrinsics: Any) -> SensorData:
    from ._validate import as_points
    from .io import PointCloud, unit_scale

    scale = unit_scale(units, f"{name}_units")
    if isinstance(value, PointCloud):
        return SensorData(
            as_points(value.points, name, min_count=3) * scale,
            value.pixel_index,
            value.grid_shape,
            intrinsics,
            name,
        )
    if (
        hasattr(value, "depth")
        and hasattr(value, "intrinsics")
        and not isinstance(value, np.ndarray)
    ):
        from .depth import depth_to_points

        depth = np.asarray(value.depth)
        k = value.intrinsics
        dscale = float(getattr(value, "depth_scale", 1.0)) * scale
        pts, pix = depth_to_points(depth, k, depth_scale=dscale)
        if pts.shape[0] < 3:
            raise InvalidInputError(f"`{name}`: the depth image has fewer than 3 valid pixels")
        return SensorData(pts, pix[:, 0] * k.width + pix[:, 1], k.shape, k, name)
    if hasattr(value, "points") and not isinstance(value, np.ndarray):
        own_units = getattr(value, "units", None)
        pts = value.points() if callable(value.points) else value.points
        s = unit_scale(own_units, f"{name}.units") if isinstance(own_units, str) else scale
        p = as_points(pts, name, min_count=3) * s
        pix, shape = _scan_grid(value, len(p))
        rays = _fan_rays(value) if pix is not None else None
        return SensorData(p, pix, shape, intrinsics, name, rays)
    return SensorData(as_points(value, name, min_count=3) * scale, None, None, intrinsics, name)


def _scan_grid(scan: Any, n: int) -> Tuple[Optional[np.ndarray], Optional[Tuple[int, int]]]:
    """``(pixel_index, (profiles, angles))`` of a line scan whose points carry ``profile``
    and ``angle_deg`` on a regular angular grid (a :class:`rangefuse.simulate.LaserScan`);
    ``(None, None)`` for anything else."""
    prof, ang = getattr(scan, "profile", None), getattr(scan, "angle_deg", None)
    if prof is None or ang is None:
        return None, None
    prof, ang = np.asarray(prof), np.asarray(ang, dtype=np.float64)
    if prof.shape != (n,) or ang.shape != (n,) or not np.issubdtype(prof.dtype, np.integer):
        return None, None
    if not np.isfinite(ang).all():
        return None, None
    # The angular step from a subsample, then every angle checked against it (O(n): sorting
    # all of a 1M-point scan's angles took most of a second).
    steps = np.diff(np.unique(ang[:: max(1, n // 50_000)]))
    if len(steps) == 0 or not steps.min() > 0:
        return None, None
    step = float(steps.min())
    a0 = float(ang.min())
    col = np.rint((ang - a0) / step)
    if np.max(np.abs(col * step - (ang - a0))) > 0.01 * step:
        return None, None
    row = prof.astype(np.int64) - int(prof.min())
    shape = (int(row.max()) + 1, int(col.max()) + 1)
    pix = row * shape[1] + col.astype(np.int64)
    seen = np.zeros(shape[0] * shape[1], dtype=bool)
    seen[pix] = True
    if int(np.count_nonzero(seen)) != n:  # two points in one cell: not a grid
        return None, None
    return pix, shape


def _fan_rays(scan: Any) -> np.ndarray:
    """The ray of each point of a line scan (:func:`_scan_grid` accepted it): the fan turns
    ``angle_deg`` from the scanner's z axis towards its +x (the convention of
    :class:`rangefuse.simulate.LaserScan`), ``(sin a, 0, cos a)``."""
    a = np.radians(np.asarray(scan.angle_deg, dtype=np.float64))
    return np.stack([np.sin(a), np.zeros_like(a), np.cos(a)], axis=1)


# --------------------------------------------------------------------------------------------
# stage 2: ground plane and fine regions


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


def find_fine_regions(
    kinect: SensorData,
    ground: GroundPlane,
    cfg: FineConfig,
    mask: Optional[np.ndarray] = None,
    kinect_ground: Optional[np.ndarray] = None,
) -> Tuple[GroundGrid, np.ndarray, np.ndarray, np.ndarray]:
    """The fine regions on the ground grid (``kinect_ground``: the Kinect points already in the
    ground frame, when the caller has them).

    Returns
    -------
    grid : GroundGrid
    labels : (rows, cols) int32
        0 = coarse, k >= 1 = fine region k (after the buffer band).
    seed_cells : (rows, cols) bool
        The cells that were fine before the buffer (elevation or mask).
    kinect_seed : (N,) bool
        Kinect points that met the criterion themselves.
    """

    pg = (
        _transform(ground.t_ground_kinect, kinect.points)
        if kinect_ground is None
        else kinect_ground
    )
    grid = GroundGrid.covering(pg[:, :2], cfg.cell_m, cfg.buffer_m + 2 * cfg.cell_m)
    if cfg.method == "all":
        seed = np.ones(len(pg), dtype=bool)
    elif cfg.method == "mask":
        seed = _mask_to_points(mask, kinect)
    else:
        seed = pg[:, 2] > cfg.threshold_m
    labels, seed_cells = grow_fine_regions(grid, grid.index(pg), seed, cfg)
    return grid, labels, seed_cells, seed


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
        from .depth import project_points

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


def describe_regions(
    labels: np.ndarray, grid: GroundGrid, kinect: SensorData, kinect_ground: np.ndarray
) -> List[FineRegion]:
    """Area, bounding boxes, counts and height of each fine region."""
    n = int(labels.max())
    if n == 0:
        return []
    lab_pts = grid.lookup(labels, kinect_ground[:, :2])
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
            kp = kinect.points[pts]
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


# --------------------------------------------------------------------------------------------
# stages 3-4: common frame and ICP


@dataclass(frozen=True)
class TrustVerdict:
    """Whether the alignment can be trusted, and why not.

    Attributes
    ----------
    trusted : bool
    reasons : list of str
        Empty when trusted.
    fitness : float
        Share of laser points with a Kinect point within max(3 RMS errors, 2 grid cells).
    fine_fitness : float
        The same among laser points above the fine threshold (the objects line up), or NaN.
    overlap : float
        Share of the laser's ground footprint cells that hold Kinect points too.
    rmse_m : float
        The final alignment's RMS error, metres: of the last refinement that ran (the window
        refinement's residual when it applied, else ICP's).
    converged : bool
        Of the last refinement that ran.
    scale_ratio : float
        RMS size of the laser cloud over that of the Kinect cloud (before alignment).
    """

    trusted: bool
    reasons: List[str]
    fitness: float
    fine_fitness: float
    overlap: float
    rmse_m: float
    converged: bool
    scale_ratio: float


def check_scales(kinect: np.ndarray, laser: np.ndarray, cfg: InputConfig) -> float:
    """The laser/Kinect size ratio; raises where it points to a units mistake."""
    sk, sl = _rms_size(kinect), _rms_size(laser)
    if sk <= 0 or sl <= 0:
        which = "kinect" if sk <= 0 else "laser"
        raise DegenerateInputError(f"`{which}`: all points are identical")
    ratio = sl / sk
    if ratio > cfg.max_scale_ratio or ratio < 1.0 / cfg.max_scale_ratio:
        big, small = ("laser", "kinect") if ratio > 1 else ("kinect", "laser")
        f = max(ratio, 1 / ratio)
        hint = ""
        if 300 <= f <= 3000:
            hint = (
                f" A ratio near 1000 means one cloud is in mm and the other in m: set "
                f"`{big}_units` (--{big}-units mm)."
            )
        raise InvalidInputError(
            f"the {big} cloud is {f:.0f}x the size of the {small} cloud "
            f"(RMS size {max(sk, sl):.4g} "
            f"vs {min(sk, sl):.4g} m after units): different units?{hint}"
        )
    return ratio


def _icp_robust(name: str) -> Optional[str]:
    return None if name == "none" else name


def initial_alignments(
    laser: np.ndarray,
    kinect: np.ndarray,
    cfg: AlignConfig,
    kinect_fine: Optional[np.ndarray] = None,
) -> Iterator[Tuple[str, np.ndarray]]:
    """Candidate ``t_kinect_laser`` to start ICP from, the likelier first, each computed when
    asked for.

    With ``initial = "pca"`` and ``kinect_fine`` (the Kinect's points in the fine regions), a
    second candidate maps the laser's principal frame onto theirs: a laser that scanned only
    the fine regions (the slow sensor where it is needed) has the principal frame of those, not
    of the whole scene. It comes first when the laser cloud is under 0.75x the Kinect's size.
    """
    if cfg.initial == "identity":
        yield "identity", np.eye(4)
        return
    if cfg.initial == "given":
        if cfg.init is None:
            raise InvalidInputError('`align.init` must be given when `align.initial` = "given"')
        from ._validate import as_matrix4

        yield "given", as_matrix4(np.asarray(cfg.init, dtype=float), "align.init")
        return
    from .geometry import pca_align

    whole = ("pca", lambda: np.asarray(pca_align(laser, kinect), dtype=np.float64))
    order = [whole]
    if kinect_fine is not None and 100 <= len(kinect_fine) <= 0.9 * len(kinect):
        fine = ("pca_fine", lambda: np.asarray(pca_align(laser, kinect_fine), dtype=np.float64))
        order = [fine, whole] if _rms_size(laser) < 0.75 * _rms_size(kinect) else [whole, fine]
    for name, make in order:
        yield name, make()


def _one_sided_cells(
    kin_g: np.ndarray,
    laser: np.ndarray,
    t_ground_laser: np.ndarray,
    cell_m: float,
    margin_m: float,
    num_threads: Optional[int] = None,
) -> Tuple[GroundGrid, np.ndarray, np.ndarray]:
    """The ground cells within ``margin_m`` of a cell that only one sensor saw.

    Inside the area the two clouds cover together (their union, closed over 3 cm), a cell
    with points of one sensor only is an occlusion shadow of the other or the edge of a
    footprint; ICP pairs next to such cells have no true partner and pull sideways. Returns
    the grid (over ``kin_g``'s x-y), the (H, W) bool image of those cells, and the cell index
    of each laser point (``laser`` mapped by ``t_ground_laser``, never materialised).
    """
    import cv2

    grid = GroundGrid.covering(kin_g[:, :2], cell_m, 2 * cell_m)
    kc = grid.count(kin_g) > 0
    las_idx = grid.index(laser, t_ground_laser, num_threads)
    lc = grid.count(las_idx) > 0
    area = cv2.morphologyEx(
        (kc | lc).astype(np.uint8), cv2.MORPH_CLOSE, _disk(int(round(0.03 / cell_m)))
    ).astype(bool)
    one_sided = area & ~(kc & lc)
    bad = cv2.dilate(one_sided.astype(np.uint8), _disk(int(round(margin_m / cell_m)))).astype(bool)
    return grid, bad, las_idx


def align_clouds(
    laser: np.ndarray,
    kinect: np.ndarray,
    cfg: AlignConfig,
    *,
    t_ground_kinect: Optional[np.ndarray] = None,
    kinect_ground: Optional[np.ndarray] = None,
    kinect_fine: Optional[np.ndarray] = None,
    cell_m: float = 0.005,
    num_threads: Optional[int] = None,
) -> Tuple[np.ndarray, Any, np.ndarray]:
    """ICP between the laser and the Kinect clouds in the Kinect's principal frame.

    The paper's common frame (section 2.3): both clouds go into the Kinect's principal frame
    (the laser through the PCA initial alignment), where ICP runs coarse to fine; then
    ``cfg.refine_rounds`` rounds on the points away from one-sided cells (see
    :func:`_one_sided_cells`; needs ``t_ground_kinect``; ``kinect_ground``, the Kinect points
    mapped by it, saves the transform when the caller has them). ``kinect_fine``, the Kinect's
    points in the fine regions, adds a start for a laser scan of those regions only (see
    :func:`initial_alignments`); the next start is tried only while the last one leaves less
    than ``cfg.min_fitness`` of the laser points on the Kinect's surface, and the best so is
    taken.

    Both clouds are voxel-averaged once, on the finest voxel of ``cfg.voxel_sizes_m`` and on
    one grid (the Kinect's principal frame), and the laser's normals are estimated once on
    them; every level at that voxel (the last one of the pyramid and of each refinement round)
    reuses them, the coarser levels run ICP's own pyramid on the averaged clouds.
    (Re-averaging and re-estimating the normals per call and per level took ~1.2 s per finest
    level on ~165k averaged laser points, on the loaded 2-core machine.) That voxel is the
    finest of ``cfg.voxel_sizes_m`` and, when refinement rounds run, ``cfg.refine_voxel_sizes_m``.

    Returns ``(t_kinect_laser, icp_result_of_the_last_run, t_pca_kinect)``.
    """
    from .geometry import principal_frame, voxel_downsample
    from .registration import estimate_normals, icp

    t_pca_kinect = np.asarray(principal_frame(kinect).t_frame_input, dtype=np.float64)
    kin_c = _transform(t_pca_kinect, kinect)
    inv_f = _inv(t_pca_kinect)
    inits = initial_alignments(laser, kinect, cfg, kinect_fine)
    finest = [float(v) for v in cfg.voxel_sizes_m]
    if cfg.refine_rounds > 0 and t_ground_kinect is not None:
        finest += [float(v) for v in cfg.refine_voxel_sizes_m]
    base = min(finest) if finest and min(finest) > 0 else 0.0
    kin_d = np.asarray(voxel_downsample(kin_c, base, num_threads=num_threads)) if base else kin_c
    want_normals = cfg.method == "point_to_plane" and cfg.direction == "kinect_to_laser"
    lz: Dict[str, Any] = {}

    def average_laser(t_kl: np.ndarray, normals: bool) -> None:
        """Average the laser once, on the Kinect's grid (in the principal frame, placed by the
        first ``t_kl``), back in the laser frame; and its normals when first asked for.

        Measured on simulated seed 4: 0.023 deg against 0.084 deg when averaged in the laser's
        own frame; re-averaging at every refinement round left ICP creeping (50 iterations,
        not converged, on seed 3).
        """
        if not base:
            lz.update(t=t_kl, las=laser, nrm=None)
        elif lz.get("t") is None:
            t_cl = t_pca_kinect @ t_kl
            avg = np.asarray(
                voxel_downsample(_transform(t_cl, laser), base, num_threads=num_threads)
            )
            lz.update(t=t_kl, las=_transform(_inv(t_cl), avg), nrm=None)
        if normals and want_normals and lz["nrm"] is None:
            lz["nrm"] = np.asarray(
                estimate_normals(lz["las"], num_threads=num_threads), dtype=np.float64
            )

    def icp_call(
        src: np.ndarray,
        tgt: np.ndarray,
        init: Optional[np.ndarray],
        voxels: Sequence[float],
        dist: float,
        normals: Optional[np.ndarray],
    ) -> Any:
        return icp(
            src, tgt, method=cfg.method, max_correspondence_distance=dist,
            max_iterations=cfg.max_iterations, init=init, robust=_icp_robust(cfg.robust),
            voxel_sizes=list(voxels) or None, target_normals=normals, num_threads=num_threads,
        )  # fmt: skip

    def run_level(
        keep: Optional[Tuple[GroundGrid, np.ndarray]],
        ks: np.ndarray,
        t_kl: np.ndarray,
        voxels: Sequence[float],
        dist: float,
        normals: bool,
    ) -> Tuple[np.ndarray, Any]:
        """One ICP call from ``t_kl`` on the averaged points: the Kinect's ``ks`` (bool mask),
        the laser's outside the ``keep = (grid, bad cells)`` (all without)."""
        average_laser(t_kl, normals)
        las_d, nrm_d = lz["las"], lz["nrm"]
        ls = np.ones(len(las_d), dtype=bool)
        if keep is not None and t_ground_kinect is not None:
            ls = ~keep[0].lookup(keep[1], keep[0].index(las_d, t_ground_kinect @ t_kl))
        las, kin = las_d[ls], kin_d[ks]
        if cfg.direction == "laser_to_kinect":
            res = icp_call(las, kin, t_pca_kinect @ t_kl, voxels, dist, None)
            return inv_f @ np.asarray(res.t_target_source), res
        t_cl = t_pca_kinect @ t_kl
        tn = apply_rotation(t_cl[:3, :3], nrm_d[ls]) if normals and nrm_d is not None else None
        res = icp_call(kin, _transform(t_cl, las), None, voxels, dist, tn)
        return inv_f @ _inv(np.asarray(res.t_target_source)) @ t_cl, res

    def run(
        keep: Optional[Tuple[GroundGrid, np.ndarray]],
        ks: np.ndarray,
        t_kl: np.ndarray,
        voxels: Sequence[float],
        dist: float,
    ) -> Tuple[np.ndarray, Any]:
        """The pyramid ``voxels`` from ``t_kl``; ``dist`` applies at its finest level."""
        coarse = [v for v in voxels if v > base * (1 + 1e-9)]
        fine = len(coarse) < len(voxels) or not voxels
        res = None
        if coarse:
            finest = min(voxels)
            t_kl, res = run_level(keep, ks, t_kl, coarse, dist * coarse[-1] / finest, False)
            if fine and not res.converged and res.iterations == 0:
                return t_kl, res
        if fine:
            t_kl, res = run_level(keep, ks, t_kl, [], dist, True)
        return t_kl, res

    all_k = np.ones(len(kin_d), dtype=bool)
    tree: List[Any] = []

    def laser_fitness(t_kl: np.ndarray, rmse: float) -> float:
        """The share of (up to 20k) laser points with a Kinect point within max(3 RMS
        errors, 1 cm): the candidates' common score (ICP's own fitness counts Kinect points,
        most of which a laser scan of the fine regions only does not cover)."""
        from .neighbors import KdTree

        if not tree:
            tree.append(KdTree(kinect))
        sub = _transform(t_kl, laser[:: max(1, len(laser) // 20000)])
        d, _ = tree[0].query(sub, num_threads=num_threads)
        return float(np.mean(d < max(3.0 * rmse, 0.01)))

    best: Optional[Tuple[Tuple[float, bool, float], np.ndarray, Any]] = None
    for i, (_, t0) in enumerate(inits):
        t_kl, res = run(None, all_k, t0, cfg.voxel_sizes_m, cfg.max_correspondence_distance_m)
        if i == 0 and res.converged and res.fitness >= cfg.min_fitness:
            best = ((1.0, True, 0.0), t_kl, res)  # the likelier start worked: no other
            break
        score = (laser_fitness(t_kl, res.rmse), bool(res.converged), -float(res.rmse))
        if best is None or score > best[0]:
            best = (score, t_kl, res)
        if score[0] >= cfg.min_fitness:
            break  # on the Kinect's surface, converged or not (the refinement goes on)
    assert best is not None
    _, t_kl, res = best
    refine = t_ground_kinect is not None and cfg.refine_rounds > 0
    finer = bool(base) and min(cfg.voxel_sizes_m, default=0.0) > base

    def fine_pass(t_kl: np.ndarray) -> Tuple[np.ndarray, Any]:
        """The first pass's last step at the finest voxel, on all points."""
        return run(None, all_k, t_kl, [base], cfg.max_correspondence_distance_m)

    if refine and finer and not res.converged and res.iterations > 0:
        # The coarse pass crept to its iteration cap (seed 7 of the simulated scenes at 8 mm):
        # finish it at the finest voxel before refining.
        t_kl, res = fine_pass(t_kl)
        finer = False
    if not (refine and res.converged):
        return t_kl, res, t_pca_kinect
    kin_g = _transform(t_ground_kinect, kinect) if kinect_ground is None else kinect_ground
    kin_dg = _transform(t_ground_kinect @ inv_f, kin_d)

    def refined(t_kl: np.ndarray, res: Any) -> Tuple[np.ndarray, Any]:
        for _ in range(cfg.refine_rounds):
            grid, bad, las_idx = _one_sided_cells(
                kin_g, laser, t_ground_kinect @ t_kl, cell_m, cfg.refine_hole_margin_m,
                num_threads,
            )  # fmt: skip
            ks = ~grid.lookup(bad, kin_dg)
            if ks.sum() < 100 or np.sum(~grid.lookup(bad, las_idx)) < 100:
                break
            t_new, res_new = run(
                (grid, bad),
                ks,
                t_kl,
                cfg.refine_voxel_sizes_m,
                cfg.refine_max_correspondence_distance_m,
            )
            if not res_new.converged and res_new.iterations == 0:
                break
            t_kl, res = t_new, res_new
        return t_kl, res

    t_ref, res_ref = refined(t_kl, res)
    if res_ref.converged or not finer:
        return t_ref, res_ref, t_pca_kinect
    # The refinement crept (no convergence) from the coarse pass: take the first pass down to
    # the finest voxel on all points, as a better start, and refine again.
    t_fine, res_fine = fine_pass(t_kl)
    if res_fine.converged:
        return (*refined(t_fine, res_fine), t_pca_kinect)
    return t_ref, res_ref, t_pca_kinect


# --------------------------------------------------------------------------------------------
# the window refinement

#: Window refinement: a pixel's model takes part when the laser surface covers this share of
#: the Kinect's valid pixels in its window, ...
_WINDOW_COVER = 0.95
#: ... and its window holds this share of valid Kinect pixels (the simulated Kinect gives no
#: reading below 0.6: `simulate.KinectV1.min_window_fill`).
_WINDOW_FILL = 0.6
#: Converged when a step turns by less than this (rad, 0.006 deg) and moves by less than
#: _WINDOW_STEP_M: the iterate wanders by about 0.005 deg between rasterisations.
_WINDOW_STEP_RAD = 1e-4
_WINDOW_STEP_M = 2e-5


def _small_step(step: np.ndarray) -> bool:
    return bool(
        np.linalg.norm(step[:3]) < _WINDOW_STEP_RAD and np.linalg.norm(step[3:]) < _WINDOW_STEP_M
    )


def _window_increment(step: np.ndarray, prev: Optional[np.ndarray]) -> Tuple[np.ndarray, bool]:
    """The twist ``(omega, v)`` to apply after a window step, and whether to stop there: the
    step itself, and stop when it is small; half of it, and stop, when it undoes the last step
    (a two-cycle: pixels switching across an edge as the model moves, the fixed point between
    the two); else the step, and go on."""
    if _small_step(step):
        return step, True
    if prev is not None and _small_step(step + prev):
        return step / 2, True
    return step, False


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
    """

    applied: bool
    reason: str
    iterations: int = 0
    converged: bool = False
    pixels: int = 0
    rmse_m: float = math.nan
    spacing_px: float = math.nan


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


def _step_edges(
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
    midpoints of ``p`` and ``q`` alone, 7 of seeds 0-9 (benches/README.md, session 5)."""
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


def _grid(pix: np.ndarray, shape: Tuple[int, int]) -> np.ndarray:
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
    from . import _core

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
        raise InvalidInputError(
            f"`align.kinect_window_px` must be odd, got {cfg.kinect_window_px}"
        )
    k = kinect.intrinsics
    if kinect.pixel_index is None or kinect.grid_shape is None or k is None:
        return WindowCheck("the Kinect input is a cloud, not a depth image")
    if any(c != 0 for c in getattr(k, "distortion", ())):
        return WindowCheck("the Kinect's intrinsics have lens distortion")
    if laser.pixel_index is None or laser.grid_shape is None:
        return WindowCheck("the laser scan is not a grid of profiles x angles")
    g = _grid(laser.pixel_index, laser.grid_shape)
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
    session 4). Here the laser scan's own grid is the surface (:func:`grid_mesh`), sampled at
    the Kinect's pixel centres (:func:`rangefuse.evaluation.mesh_depth`), averaged in inverse
    depth over the same window of valid Kinect pixels, and each step is the linearised
    point-to-plane fit of the Kinect's pixels onto that model, pixel for pixel (projective
    pairs, as in KinectFusion: Newcombe et al. 2011), residuals over
    ``cfg.max_correspondence_distance_m`` left out. The model is drawn again at each step.

    With ``t_ground_kinect`` (the ground frame: which way is up), the two sides of each step in
    the laser grid first move, on the ground, to where the samples and the laser's rays put
    its edge (:func:`_step_edges`).
    ``checked`` is :func:`window_available`'s answer when the caller has it. Returns
    ``(t_kinect_laser, WindowRefinement)``; the input transform where it does not apply,
    fails or does not converge in ``cfg.window_iterations`` steps.
    """
    import cv2

    check = window_available(kinect, laser, cfg) if checked is None else checked
    spacing_px, g = check.spacing_px, check.grid
    if check.why or g is None:
        return t_kinect_laser, WindowRefinement(False, check.why, spacing_px=spacing_px)
    k = kinect.intrinsics
    h, w = kinect.grid_shape
    verts = np.ascontiguousarray(laser.points, dtype=np.float64)
    if t_ground_kinect is not None:
        t_ground_laser = t_ground_kinect @ t_kinect_laser
        verts = np.ascontiguousarray(_step_edges(verts, g, t_ground_laser, laser.rays))
    tri = grid_mesh(verts, g, cfg.window_max_edge_m)
    if len(tri) == 0:
        return t_kinect_laser, WindowRefinement(
            False, "the laser grid forms no triangle", spacing_px=spacing_px
        )
    from . import _core
    from ._validate import check_num_threads

    threads = check_num_threads(num_threads)
    flat = np.zeros(h * w)
    flat[kinect.pixel_index] = kinect.points[:, 2]
    depth = flat.reshape(h, w)
    valid = depth > 0
    win = (cfg.kinect_window_px, cfg.kinect_window_px)
    border = cv2.BORDER_REPLICATE
    # float32 boxes: inverse depths near 1/m to 1e-7 relative, well under the noise.
    box_valid = cv2.blur(valid.astype(np.float32), win, borderType=border)
    t = np.asarray(t_kinect_laser, dtype=np.float64)
    n_used, rmse, it = 0, math.nan, 0
    prev: Optional[np.ndarray] = None
    for it in range(1, cfg.window_iterations + 1):
        z = _core.mesh_depth(verts, tri, t, k.fx, k.fy, k.cx, k.cy, w, h, 1e-6, threads)
        seen = valid & np.isfinite(z)
        inv = np.zeros((h, w), dtype=np.float32)
        np.divide(1.0, z, out=inv, where=seen, casting="unsafe")
        box_seen = cv2.blur(seen.astype(np.float32), win, borderType=border)
        box_inv = cv2.blur(inv, win, borderType=border)
        ok = valid & (box_seen >= _WINDOW_COVER * box_valid) & (box_valid >= _WINDOW_FILL)
        ok &= box_inv > 0
        model = np.zeros((h, w))
        np.divide(box_seen, box_inv, out=model, where=ok)
        ata, atr, n_used, sum_r2 = _core.window_normal_equations(
            model, depth, k.fx, k.fy, k.cx, k.cy, cfg.max_correspondence_distance_m, threads
        )
        rmse = math.sqrt(sum_r2 / n_used) if n_used else math.nan
        if n_used < 1000:
            return t_kinect_laser, WindowRefinement(
                False, f"only {n_used} Kinect pixels meet the laser surface", it, False,
                n_used, rmse, spacing_px,
            )  # fmt: skip
        if np.linalg.cond(ata) > 1e12:
            return t_kinect_laser, WindowRefinement(
                False, "the pixels do not constrain all six degrees of freedom", it, False,
                n_used, rmse, spacing_px,
            )  # fmt: skip
        step = np.linalg.solve(ata, atr)
        inc, stop = _window_increment(step, prev)
        t = transform_from_rotvec(inc[:3], inc[3:]) @ t
        if stop:
            return t, WindowRefinement(True, "", it, True, n_used, rmse, spacing_px)
        prev = step
    return t_kinect_laser, WindowRefinement(
        False, f"it did not converge in {it} steps", it, False, n_used, rmse, spacing_px
    )


# --------------------------------------------------------------------------------------------
# the result


@dataclass
class FusionResult:
    """Everything :func:`fuse` produced.

    Attributes
    ----------
    t_kinect_laser : (4, 4) float64
        Laser points (metres) into the Kinect frame (metres).
    t_ground_kinect : (4, 4) float64
        Kinect points into the ground frame (z = elevation above the ground plane).
    icp : IcpResult
        The final ICP result (in the Kinect's principal frame; ``rmse`` in metres).
    trust : TrustVerdict
    points : (M, 3) float64, metres
        The fused cloud, in the Kinect frame.
    source : (M,) uint8
        :data:`KINECT` (0) or :data:`LASER` (1) for each fused point.
    sigma_m : (M,) float64
        Each point's standard uncertainty from its sensor's error model, metres.
    region : (M,) int32
        The fine region of each fused point (0 = coarse).
    mesh : Mesh
        The surface, vertices in the Kinect frame (metres), ``triangles`` (T, 3) uint32.
    mesh_source : (V,) uint8
        Source label of each mesh vertex.
    regions : list of FineRegion
    grid : GroundGrid
    labels : (rows, cols) int32
        The fine regions on the ground grid.
    laser_cells : (rows, cols) bool
        The cells where fused points come from the laser.
    kinect_ground, laser_ground : (N, 3), (L, 3) float64
        Both inputs in the ground frame (the laser aligned), for figures and checks.
    counts : dict
    seam : dict
        ``step_mm`` (median laser minus Kinect elevation across the seam, on the ground) and
        ``gap_p95_mm`` (95th percentile distance from seam laser points to the nearest Kinect
        point on the other side, on the ground plane).
    timings_s : dict of str -> float
    config : FusionConfig
    warnings : list of str
    window : WindowRefinement
        What the window refinement did (see :func:`window_refine`).
    """

    t_kinect_laser: np.ndarray
    t_ground_kinect: np.ndarray
    icp: Any
    trust: TrustVerdict
    points: np.ndarray
    source: np.ndarray
    sigma_m: np.ndarray
    region: np.ndarray
    mesh: Any
    mesh_source: np.ndarray
    regions: List[FineRegion]
    grid: GroundGrid
    labels: np.ndarray
    laser_cells: np.ndarray
    kinect_ground: np.ndarray
    laser_ground: np.ndarray
    kinect_seed: np.ndarray
    counts: Dict[str, Any]
    seam: Dict[str, float]
    timings_s: Dict[str, float]
    config: FusionConfig
    warnings: List[str] = field(default_factory=list)
    window: WindowRefinement = field(default_factory=lambda: WindowRefinement(False, "not run"))

    @property
    def points_ground(self) -> np.ndarray:
        """The fused cloud in the ground frame, ``(M, 3)`` metres."""
        return _transform(self.t_ground_kinect, self.points)

    @property
    def alignment_rmse_m(self) -> float:
        """The final alignment's RMS error, metres: the window refinement's residual when it
        applied (Kinect pixels against the windowed laser surface), else ICP's
        (``trust.rmse_m``)."""
        return self.trust.rmse_m

    def output_transform(self) -> np.ndarray:
        """The transform from the Kinect frame into the configured output frame."""
        return self.t_ground_kinect if self.config.output.frame == "ground" else np.eye(4)

    def results_dict(self) -> Dict[str, Any]:
        """The ``results`` section of report.json."""
        icp = self.icp
        return {
            "t_kinect_laser_m": self.t_kinect_laser,
            "t_ground_kinect_m": self.t_ground_kinect,
            "output_frame": self.config.output.frame,
            "alignment": {
                "rmse_mm": 1000.0 * self.alignment_rmse_m,
                "icp_rmse_mm": 1000.0 * float(icp.rmse),
                "fitness": float(self.trust.fitness),
                "icp_fitness": float(icp.fitness),
                "iterations": int(icp.iterations),
                "converged": bool(icp.converged),
                "stop_reason": str(getattr(icp, "stop_reason", "")),
                "window": dataclasses.asdict(self.window),
            },
            "counts": self.counts,
            "regions": [dataclasses.asdict(r) for r in self.regions],
            "seam": self.seam,
            "mesh": {
                "vertices": int(len(self.mesh.vertices)),
                "triangles": int(len(self.mesh.triangles)),
            },
        }

    def report(self, command: str = "fuse") -> Any:
        """A :class:`rangefuse.report.Report` of this run (not yet written)."""
        from .report import Report

        rep = Report(command)
        rep.parameters = self.config.to_dict()
        rep.timings_s = dict(self.timings_s)
        rep.results = self.results_dict()
        rep.trust = dataclasses.asdict(self.trust)
        rep.warnings = list(self.warnings)
        return rep

    def write(
        self, out_dir: Union[str, Path], *, report: Any = None, quiet: bool = True
    ) -> Dict[str, Path]:
        """Write mesh.ply, mesh.obj, fused.ply, the figures and report.json into ``out_dir``.

        Every file is written atomically; report.json comes last, so its presence means the
        run's outputs are complete. Returns the paths written, by name.
        """
        import time

        from .io import write_mesh, write_points

        out = Path(out_dir)
        out.mkdir(parents=True, exist_ok=True)
        t_out = self.output_transform()
        paths: Dict[str, Path] = {}
        t0 = time.perf_counter()
        verts = _transform(t_out, np.asarray(self.mesh.vertices))
        tris = np.asarray(self.mesh.triangles)
        paths["mesh.ply"] = write_mesh(
            out / "mesh.ply", verts, tris, vertex_fields={"source": self.mesh_source}
        )
        if self.config.output.obj:
            paths["mesh.obj"] = write_mesh(out / "mesh.obj", verts, tris)
        paths["fused.ply"] = write_points(
            out / "fused.ply",
            _transform(t_out, self.points),
            {"source": self.source, "sigma_m": self.sigma_m, "region": self.region},
        )
        t1 = time.perf_counter()
        if self.config.output.figures:
            from .figures import fusion_figures

            paths.update(fusion_figures(self, out))
        t2 = time.perf_counter()
        rep = report if report is not None else self.report()
        rep.timings_s["write_files"] = t1 - t0
        if self.config.output.figures:
            rep.timings_s["write_figures"] = t2 - t1
        rep.results["files"] = sorted([*paths, "report.json"])
        paths["report.json"] = rep.write(out / "report.json")
        return paths


# --------------------------------------------------------------------------------------------
# the pipeline


def fuse(
    kinect: Any,
    laser: Any,
    config: Optional[FusionConfig] = None,
    *,
    mask: Optional[np.ndarray] = None,
    kinect_intrinsics: Any = None,
    progress: bool = False,
) -> FusionResult:
    """Fuse a Kinect cloud and a laser scan into one surface (the terrain paper, section 2.3).

    Parameters
    ----------
    kinect : (N, 3) float array, rangefuse.io.PointCloud, or a Kinect frame
        The Kinect's points in its camera frame (units: ``config.inputs.kinect_units``), or an
        object with ``depth`` (H, W) and ``intrinsics`` (converted with ``depth_to_points``).
    laser : (L, 3) float array, rangefuse.io.PointCloud, or a laser scan
        The laser scanner's points in its own frame (units: ``config.inputs.laser_units``, or
        the scan's own ``units``).
    config : FusionConfig, optional
        Every setting (defaults: the paper's 4 cm threshold, a 3 cm buffer, ...).
    mask : (H, W) bool array, optional
        Fine-region mask over the Kinect depth image (with ``config.fine.method = "mask"``;
        giving a mask with the default method switches to it).
    kinect_intrinsics : Intrinsics, optional
        The Kinect depth camera, to map a mask onto an unorganized cloud.
    progress : bool
        Show a progress bar of the stages on stderr.

    Returns
    -------
    FusionResult

    Raises
    ------
    InvalidInputError
        Bad arrays, units that cannot be right (a size ratio near 1000), a mask of the wrong
        size, a threshold that selects no Kinect point, a laser scan outside the fine regions.
    RegistrationError
        The alignment is not trustworthy (low fitness, not converged, barely overlapping
        clouds, large RMS error) and ``config.align.on_untrusted`` is "raise".
    """
    cfg = config if config is not None else FusionConfig()
    if not isinstance(cfg, FusionConfig):
        from .errors import InvalidTypeError

        raise InvalidTypeError(f"`config` must be a FusionConfig, got {type(cfg).__name__}")
    if mask is not None and cfg.fine.method == "elevation":
        cfg = cfg.replace(**{"fine.method": "mask"})
    notes: List[str] = []

    def warn(msg: str) -> None:
        notes.append(msg)
        warnings.warn(msg, FusionWarning, stacklevel=3)

    threads = cfg.num_threads
    with Stages(STAGES, quiet=not progress, desc="fuse") as st:
        with st.stage("inputs"):
            kin = as_sensor_data(
                kinect, "kinect", cfg.inputs.kinect_units, intrinsics=kinect_intrinsics
            )
            las = as_sensor_data(laser, "laser", cfg.inputs.laser_units)
            ratio = check_scales(kin.points, las.points, cfg.inputs)
            if not (0.1 <= ratio <= 10):
                warn(f"the laser cloud's size is {ratio:.3g}x the Kinect cloud's")

        with st.stage("ground"):
            ground = fit_ground_plane(kin.points, cfg.ground)
            kin_g = _transform(ground.t_ground_kinect, kin.points)
            if cfg.ground.method == "ransac":
                below = float(np.mean(kin_g[:, 2] < -cfg.fine.threshold_m))
                if below > 0.05:
                    warn(
                        f"{100 * below:.0f}% of the Kinect points lie more than "
                        f"{cfg.fine.threshold_m} m below the fitted ground plane: is it the ground?"
                    )

        with st.stage("fine_regions"):
            grid, labels, seed_cells, kin_seed = find_fine_regions(
                kin, ground, cfg.fine, mask, kinect_ground=kin_g
            )
            in_fine = grid.lookup(labels, kin_g[:, :2]) > 0
            fine_share = float(np.mean(in_fine))
            what = (
                f"`fine.threshold_m` = {cfg.fine.threshold_m} m"
                if cfg.fine.method == "elevation"
                else "the mask"
            )
            if labels.max() == 0:
                top = float(kin_g[:, 2].max())
                raise InvalidInputError(
                    f"{what} selects no fine region in the Kinect cloud (highest point "
                    f"{top:.3g} m above the ground): nothing for the laser to add"
                )
            if cfg.fine.method != "all" and fine_share > 0.95:
                warn(
                    f"{what} selects {100 * fine_share:.0f}% of the Kinect cloud: the output is "
                    "the laser scan nearly everywhere"
                )
            regions = describe_regions(labels, grid, kin, kin_g)

        def align(a_cfg: AlignConfig) -> Tuple[np.ndarray, Any, np.ndarray]:
            return align_clouds(
                las.points, kin.points, a_cfg, t_ground_kinect=ground.t_ground_kinect,
                kinect_ground=kin_g, kinect_fine=kin.points[in_fine],
                cell_m=cfg.fine.cell_m, num_threads=threads,
            )  # fmt: skip

        with st.stage("icp"):
            checked = window_available(kin, las, cfg.align)
            # The window refinement takes the place of ICP's refinement rounds.
            no_rounds = dataclasses.replace(cfg.align, refine_rounds=0)
            t_kl, icp_res, _ = align(cfg.align if checked.why else no_rounds)

        with st.stage("window"):
            t_kl, window = window_refine(
                kin, las, t_kl, cfg.align, threads, checked, ground.t_ground_kinect
            )
            if not window.applied and not checked.why:
                # It was meant to replace the ICP refinement rounds: run those after all
                # (the whole alignment again; rare: 2 of 6 fine-regions-only scans).
                warn(f"the window refinement did not apply ({window.reason}): ICP refines")
                t_kl, icp_res, _ = align(cfg.align)

        with st.stage("trust"):
            las_k = _transform(t_kl, las.points)
            las_g = _transform(ground.t_ground_kinect, las_k)
            kin_idx, las_idx = grid.index(kin_g), grid.index(las_g)
            trust = _trust(kin, kin_idx, las_k, las_g, las_idx, grid, icp_res, ratio, cfg, window)
            if not trust.trusted:
                msg = "the alignment cannot be trusted: " + "; ".join(trust.reasons)
                if cfg.align.on_untrusted == "raise":
                    raise RegistrationError(
                        msg
                        + ' (set align.on_untrusted = "warn", --allow-untrusted, to fuse anyway)'
                    )
                warn(msg)

        with st.stage("fusion"):
            merged = _merge(
                kin, kin_g, kin_idx, las_k, las_g, las_idx, grid, labels, cfg,
                ground.t_ground_kinect,
            )  # fmt: skip
            if merged["laser_used"] == 0:
                raise InvalidInputError(
                    "no laser point falls inside a fine region: the laser scan does not cover "
                    "what the Kinect found (check the alignment and the fine-region settings)"
                )

        with st.stage("surface"):
            from .geometry import delaunay_2_5d

            pg = merged["points_ground"]
            mel = cfg.surface.max_edge_length_m
            mesh_g = delaunay_2_5d(pg, max_edge_length=mel if mel > 0 else None)
            mesh, mesh_src = _mesh_in_kinect(mesh_g, ground.t_ground_kinect, pg, merged["source"])

    counts = {
        "kinect_input": int(len(kin.points)),
        "laser_input": int(len(las.points)),
        "kinect_used": int(merged["kinect_used"]),
        "laser_used_raw": int(merged["laser_used"]),
        "laser_used": int(np.sum(merged["source"] == LASER)),
        "kinect_replaced": int(merged["kinect_replaced"]),
        "kinect_fine_seed": int(kin_seed.sum()),
        "fused": int(len(merged["points"])),
        "fine_regions": len(regions),
        "fine_area_m2": float((labels > 0).sum() * grid.cell_m**2),
        "laser_area_m2": float(merged["laser_cells"].sum() * grid.cell_m**2),
        "per_region": [
            {
                "id": r.id,
                "kinect": int(np.sum((merged["region"] == r.id) & (merged["source"] == KINECT))),
                "laser": int(np.sum((merged["region"] == r.id) & (merged["source"] == LASER))),
            }
            for r in regions
        ],
    }
    return FusionResult(
        t_kinect_laser=t_kl,
        t_ground_kinect=ground.t_ground_kinect,
        icp=icp_res,
        trust=trust,
        points=merged["points"],
        source=merged["source"],
        sigma_m=merged["sigma"],
        region=merged["region"],
        mesh=mesh,
        mesh_source=mesh_src,
        regions=regions,
        grid=grid,
        labels=labels,
        laser_cells=merged["laser_cells"],
        kinect_ground=kin_g,
        laser_ground=las_g,
        kinect_seed=kin_seed,
        counts=counts,
        seam=merged["seam"],
        timings_s=dict(st.timings_s),
        config=cfg,
        warnings=notes,
        window=window,
    )


def _trust(
    kin: SensorData,
    kin_idx: np.ndarray,
    las_k: np.ndarray,
    las_g: np.ndarray,
    las_idx: np.ndarray,
    grid: GroundGrid,
    icp_res: Any,
    ratio: float,
    cfg: FusionConfig,
    window: Optional[WindowRefinement] = None,
) -> TrustVerdict:
    from .neighbors import KdTree

    a = cfg.align
    reasons = []
    # The last refinement decides: an applied window refinement converged (else it is not
    # kept), and its residual is the alignment's RMS error.
    last = window if window is not None and window.applied else None
    converged = last is not None or bool(icp_res.converged)
    rmse = float(last.rmse_m if last is not None else icp_res.rmse)
    if not converged:
        reasons.append(f"ICP did not converge ({getattr(icp_res, 'stop_reason', '')})")
    if rmse > a.max_rmse_m:
        reasons.append(f"RMS error {1000 * rmse:.1f} mm > {1000 * a.max_rmse_m:.1f} mm")
    # Fitness measured the same way whichever way ICP ran: the share of laser points with a
    # Kinect point within max(3 of ICP's RMS errors, the point pairs' scale, 2 grid cells).
    tree = KdTree(kin.points)
    tol = max(3.0 * float(icp_res.rmse), 2.0 * cfg.fine.cell_m)
    sub = las_k[:: max(1, len(las_k) // 50000)]
    d, _ = tree.query(sub, num_threads=cfg.num_threads)
    fitness = float(np.mean(d < tol))
    if fitness < a.min_fitness:
        reasons.append(f"fitness {fitness:.2f} < {a.min_fitness}")
    kin_cells = grid.count(kin_idx) > 0
    las_cells = grid.count(las_idx) > 0
    n_las_cells = max(1, int(las_cells.sum()) + int(np.any(las_idx < 0)))
    overlap = float((las_cells & kin_cells).sum()) / n_las_cells
    if overlap < a.min_overlap:
        reasons.append(f"the clouds barely overlap ({100 * overlap:.0f}% of the laser's footprint)")
    fine_fitness = math.nan
    if cfg.fine.method == "elevation":
        raised = las_g[:, 2] > cfg.fine.threshold_m
        if raised.sum() >= 10:
            sub = las_k[raised][:: max(1, int(raised.sum()) // 20000)]
            d, _ = tree.query(sub, num_threads=cfg.num_threads)
            fine_fitness = float(np.mean(d < tol))
            if fine_fitness < a.min_fine_fitness:
                reasons.append(
                    f"only {100 * fine_fitness:.0f}% of the laser's raised points meet the "
                    f"Kinect's (min {100 * a.min_fine_fitness:.0f}%): the objects do not line up"
                )
        else:
            reasons.append("the laser scan holds no point above the fine threshold")
    return TrustVerdict(
        not reasons, reasons, fitness, fine_fitness, overlap,
        rmse, converged, float(ratio),
    )  # fmt: skip


def _merge(
    kin: SensorData,
    kin_g: np.ndarray,
    kin_idx: np.ndarray,
    las_k: np.ndarray,
    las_g: np.ndarray,
    las_idx: np.ndarray,
    grid: GroundGrid,
    labels: np.ndarray,
    cfg: FusionConfig,
    t_ground_kinect: np.ndarray,
) -> Dict[str, Any]:
    """Kinect outside the fine regions, laser inside where it saw; the seam on the ground."""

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
    lp = las_k[las_in]
    if cfg.merge.laser_voxel_m > 0 and len(lp):
        from .geometry import voxel_downsample

        lp = np.asarray(_voxel_points(voxel_downsample(lp, cfg.merge.laser_voxel_m)))
        # voxel means at the regions' border may fall just outside: they stay out
        lp = lp[grid.lookup(use_laser, grid.index(lp, t_ground_kinect))]
    kp = kin.points[~kin_in]
    points = np.concatenate([kp, lp])
    source = np.concatenate([np.full(len(kp), KINECT, np.uint8), np.full(len(lp), LASER, np.uint8)])
    # Error models: Kinect sigma = k z^2 along its optical axis (Khoshelham & Elberink 2012);
    # the laser's is constant (the paper: 2-3 mm).
    sigma = np.concatenate(
        [cfg.merge.kinect_sigma_k_per_m * kp[:, 2] ** 2, np.full(len(lp), cfg.merge.laser_sigma_m)]
    )
    pg = _transform(t_ground_kinect, points)
    pg_idx = grid.index(pg)
    region = grid.lookup(labels, pg_idx).astype(np.int32)
    seam = _seam(pg, pg_idx, source, grid, fine, cfg)
    return {
        "points": points, "points_ground": pg, "source": source, "sigma": sigma, "region": region,
        "laser_cells": use_laser, "kinect_used": len(kp), "laser_used": int(las_in.sum()),
        "kinect_replaced": int(kin_in.sum()), "seam": seam,
    }  # fmt: skip


def _voxel_points(v: Any) -> np.ndarray:
    """The points of a voxel_downsample result (an array, a tuple or an object)."""
    if isinstance(v, np.ndarray):
        return v
    if isinstance(v, tuple):
        return v[0]
    return v.points


def _seam(
    pg: np.ndarray,
    pg_idx: np.ndarray,
    source: np.ndarray,
    grid: GroundGrid,
    fine: np.ndarray,
    cfg: FusionConfig,
) -> Dict[str, float]:
    """Step and gap at the seam, the fine regions' boundary, measured on the ground.

    ``step_mm``: median elevation of the laser points in the seam's inner cell ring minus that
    of the Kinect points in its outer ring (ground points only). ``gap_p95_mm``: 95th
    percentile, over the fused points of both rings, of the distance across the ground to the
    nearest fused point of the other ring. ``empty_band_cells``: share of the two rings' cells
    that hold no fused point although the Kinect saw them.
    """
    import cv2

    from .neighbors import KdTree

    u8 = fine.astype(np.uint8)
    k3 = np.ones((3, 3), np.uint8)
    inner = fine & ~cv2.erode(u8, k3).astype(bool)
    outer = cv2.dilate(u8, k3).astype(bool) & ~fine
    on_ground = np.abs(pg[:, 2]) < 0.5 * cfg.fine.threshold_m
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


def _mesh_in_kinect(
    mesh_g: Any, t_ground_kinect: np.ndarray, pg: np.ndarray, source: np.ndarray
) -> Tuple[Any, np.ndarray]:
    """The ground-frame mesh with its vertices back in the Kinect frame, and vertex labels."""
    from .geometry import Mesh
    from .neighbors import KdTree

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


# --------------------------------------------------------------------------------------------
# evaluation against a known surface (simulated scenes, the bunny)


def _surface_heights(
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

    from .geometry import delaunay_2_5d, mesh_distance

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
    z_fused = _surface_heights(fused_v, tris_f, lo, spacing_m, shape).ravel()
    z_kin = _surface_heights(kin_v, np.asarray(kin_mesh.triangles), lo, spacing_m, shape).ravel()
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


__all__ = [
    "AlignConfig",
    "DepthInput",
    "FineConfig",
    "FineRegion",
    "FusionConfig",
    "FusionResult",
    "FusionWarning",
    "GroundConfig",
    "GroundGrid",
    "GroundPlane",
    "InputConfig",
    "KINECT",
    "LASER",
    "MergeConfig",
    "OutputConfig",
    "SurfaceConfig",
    "TrustVerdict",
    "find_fine_regions",
    "fit_ground_plane",
    "fuse",
    "surface_errors",
]
