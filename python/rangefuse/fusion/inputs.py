"""Stage 1, the inputs: each sensor's data as points in metres in its own frame.

A Kinect input is an ``(N, 3)`` array, a :class:`rangefuse.io.PointCloud`, or a depth image with
its camera (:class:`DepthInput`, a Kinect frame); a laser input an array, a cloud, or a line
scan whose points carry their profile and angle (then its grid of profiles x angles and each
point's ray are kept for the window refinement). :func:`check_scales` refuses two clouds whose
sizes point to a units mistake.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Optional, Tuple

import numpy as np

from .._validate import MAX_COORDINATE
from ..errors import DegenerateInputError, InvalidInputError, RangefuseError
from .config import FusionConfig, InputConfig

#: The fewest points a cloud given to the fusion may have: below this no surface is aligned
#: or meshed (each normal of the point-to-plane ICP is fitted to 20 neighbours, the ground
#: plane and the PCA frame to many more), so fewer points is the cause to report, not what a
#: later stage trips over.
MIN_CLOUD_POINTS = 100


def rms_size(p: np.ndarray) -> float:
    """RMS distance of the points from their centroid (a scale-free size of a cloud), from at
    most about 100k evenly spaced points (a units check needs no more: 93 ms on a 1M + 300k
    pair from all points)."""
    p = p[:: max(1, len(p) // 100_000)]
    d = p - p.mean(axis=0)
    s = float(np.abs(d).max())  # scaled first: squares of 1e-200 underflow to 0
    return 0.0 if s == 0 else s * float(np.sqrt(np.mean(np.sum((d / s) ** 2, axis=1))))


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
    sensor_at_origin : bool
        The points came from a depth image: the sensor is the frame's origin.
    """

    points: np.ndarray
    pixel_index: Optional[np.ndarray] = None
    grid_shape: Optional[Tuple[int, int]] = None
    intrinsics: Any = None
    name: str = ""
    rays: Optional[np.ndarray] = None
    sensor_at_origin: bool = False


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
    big = (np.abs(data.points) > MAX_COORDINATE).any(axis=1)
    if big.any():
        raise InvalidInputError(
            f"`{name}` has {int(big.sum())} point(s) beyond {MAX_COORDINATE:g} m from the "
            f"origin (after units), the first at row {int(np.argmax(big))}: their squared "
            "distances overflow"
        )
    if len(data.points) < MIN_CLOUD_POINTS:
        raise InvalidInputError(
            f"`{name}` has {len(data.points)} points; fusing needs at least {MIN_CLOUD_POINTS}"
        )
    return data


def _as_sensor_data(value: Any, name: str, units: str, intrinsics: Any) -> SensorData:
    from .._validate import as_points, check_positive
    from ..io import PointCloud, unit_scale

    scale = unit_scale(units, f"{name}_units")
    if isinstance(value, PointCloud):
        return SensorData(
            as_points(value.points, name, min_count=0) * scale,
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
        from ..camera import as_intrinsics
        from ..depth import depth_to_points

        k = as_intrinsics(value.intrinsics, f"{name}.intrinsics")
        dscale = check_positive(getattr(value, "depth_scale", 1.0), f"{name}.depth_scale")
        try:
            pts, pix = depth_to_points(np.asarray(value.depth), k, depth_scale=dscale * scale)
        except RangefuseError as exc:  # the message names `depth`: say whose
            raise type(exc)(f"`{name}.depth`: {exc}") from exc
        if len(pts) < MIN_CLOUD_POINTS:
            raise InvalidInputError(
                f"`{name}.depth` has {len(pts)} valid pixels (finite and > 0); fusing needs at "
                f"least {MIN_CLOUD_POINTS}"
            )
        return SensorData(pts, pix[:, 0] * k.width + pix[:, 1], k.shape, k, name, None, True)
    if hasattr(value, "points") and not isinstance(value, np.ndarray):
        own_units = getattr(value, "units", None)
        pts = value.points() if callable(value.points) else value.points
        s = unit_scale(own_units, f"{name}.units") if isinstance(own_units, str) else scale
        p = as_points(pts, name, min_count=0) * s
        pix, shape = _scan_grid(value, len(p))
        rays = _fan_rays(value) if pix is not None else None
        return SensorData(p, pix, shape, intrinsics, name, rays)
    return SensorData(as_points(value, name, min_count=0) * scale, None, None, intrinsics, name)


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


def check_scales(kinect: np.ndarray, laser: np.ndarray, cfg: InputConfig) -> float:
    """The laser/Kinect size ratio; raises where it points to a units mistake."""
    for which, p in (("kinect", kinect), ("laser", laser)):
        if not np.ptp(p, axis=0).any():  # the RMS size of equal points rounds to ~1e-13
            raise DegenerateInputError(f"`{which}`: all {len(p)} points are identical")
    sk, sl = rms_size(kinect), rms_size(laser)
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
        times = f"{f:.0f}" if f < 1e6 else f"{f:.3g}"
        raise InvalidInputError(
            f"the {big} cloud is {times}x the size of the {small} cloud "
            f"(RMS size {max(sk, sl):.4g} "
            f"vs {min(sk, sl):.4g} m after units): different units?{hint}"
        )
    return ratio


def check_config(cfg: FusionConfig) -> FusionConfig:
    """``cfg`` with every setting checked as the loader checks a file's (a config built with
    ``FusionConfig(...)`` or ``dataclasses.replace`` skips those checks), and ``align.init``
    a finite rigid transform wherever ``align.initial`` = "given" reads it; raises
    :class:`InvalidInputError` naming the setting."""
    from .. import config as _config
    from .._validate import as_rigid, check_count

    if not isinstance(cfg, FusionConfig):
        from ..errors import InvalidTypeError

        raise InvalidTypeError(f"`config` must be a FusionConfig, got {type(cfg).__name__}")
    cfg = _config.from_dict(type(cfg), _config.to_dict(cfg))
    if cfg.num_threads is not None:
        check_count(cfg.num_threads, "num_threads")
    a = cfg.align
    if a.initial == "given":
        if a.init is None:
            raise InvalidInputError('`align.init` must be given when `align.initial` = "given"')
        as_rigid(a.init, "align.init")
    elif a.init is not None:
        raise InvalidInputError(
            f'`align.init` is given but `align.initial` = "{a.initial}" ignores it: set '
            '`align.initial` = "given" to start from it'
        )
    return cfg


def read_inputs(
    kinect: Any, laser: Any, cfg: InputConfig, kinect_intrinsics: Any, notes: Any
) -> Tuple[SensorData, SensorData, float]:
    """Both inputs in metres (:func:`as_sensor_data`) and their size ratio (:func:`check_scales`;
    a ratio beyond 10 either way is noted as a warning on ``notes``, a
    :class:`rangefuse.fusion.result.Notes`); returns ``(kinect, laser, ratio)``."""
    if kinect_intrinsics is not None:
        from ..camera import as_intrinsics

        kinect_intrinsics = as_intrinsics(kinect_intrinsics, "kinect_intrinsics")
    kin = as_sensor_data(kinect, "kinect", cfg.kinect_units, intrinsics=kinect_intrinsics)
    las = as_sensor_data(laser, "laser", cfg.laser_units)
    ratio = check_scales(kin.points, las.points, cfg)
    if not (0.1 <= ratio <= 10):
        notes.warn(f"the laser cloud's size is {ratio:.3g}x the Kinect cloud's")
    return kin, las, ratio


__all__ = [
    "MIN_CLOUD_POINTS",
    "DepthInput",
    "SensorData",
    "as_sensor_data",
    "check_config",
    "check_scales",
    "read_inputs",
    "rms_size",
]
