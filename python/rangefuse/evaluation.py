"""Measuring a range camera against a reference scanner, once co-registered (the co-registration
paper's sections 4.2 to 6).

1. **Range cameras' depth**: a Kinect's raw 11-bit disparity to depth with its calibrated focal
   length, baseline and disparity offset (:func:`kinect_raw_to_depth`), a time-of-flight camera's
   radial distance to z-depth (:func:`radial_to_depth`).
2. **Synthetic depth image** (the paper's equation 1, :func:`synthetic_depth`): the reference
   points moved into the device frame by ``t_device_reference`` and projected with the device's
   intrinsics; each pixel the mean depth of the points in it (a Rust kernel).
3. **Frame stacks** (:func:`stack_statistics`): 100 or more frames of the still device folded one
   at a time (Welford) into per-pixel counts of valid readings, mean and standard deviation;
   pixels with fewer valid frames than asked are masked (the paper keeps pixels with all 100).
4. **Comparison** (:func:`compare`): the depth difference ``dz = z_reference - mean device
   depth`` per pixel (the paper's absolute accuracy), the standard deviation of the device's
   depth (its relative accuracy), the shares of pixels within intervals, histograms, and the
   density of depth against depth difference and against standard deviation with binned mean
   curves (its Figures 5 to 12).

:func:`evaluate` runs 2-4 and returns an :class:`EvaluationResult`, whose
:meth:`~EvaluationResult.write` saves the figures, ``report.json`` and ``report.md``.
"""

from __future__ import annotations

import dataclasses
import math
import time
from collections.abc import Iterable, Sequence
from pathlib import Path
from typing import Any, Dict, Optional, Tuple, Union

import numpy as np

from . import _core
from ._validate import (
    as_points,
    as_rigid,
    check_nonnegative,
    check_num_threads,
)
from .camera import Intrinsics, as_intrinsics
from .errors import InvalidInputError, InvalidTypeError
from .framestack import FrameStats, depth_frame_paths, read_depth_frames, stack_statistics
from .geometry import apply_transform
from .io import PathLike, atomic_path, write_text_atomic
from .report import Report

__all__ = [
    "Comparison",
    "EvaluationResult",
    "FrameStats",
    "SyntheticDepth",
    "compare",
    "depth_frame_paths",
    "evaluate",
    "kinect_raw_to_depth",
    "mesh_depth",
    "radial_to_depth",
    "read_depth_frames",
    "stack_statistics",
    "synthetic_depth",
]

#: The paper's intervals of depth difference (metres) and a few finer ones.
DEFAULT_INTERVALS_M: Tuple[Tuple[float, float], ...] = (
    (-0.01, 0.01),
    (-0.05, 0.05),
    (-0.1, 0.1),
    (-1.0, 0.0),
    (-3.0, 0.0),
)

KINECT_RAW_INVALID = 2047

#: Comparison numbers that are arrays: written to ``curves.npz``, not ``report.json``.
_ARRAY_KEYS = ("difference_by_depth", "std_by_depth", "difference_histogram")


# --------------------------------------------------------------------------------------------
# range cameras' depth


def kinect_raw_to_depth(
    raw: np.ndarray,
    *,
    fx: float,
    baseline_m: float,
    doff: float,
    band_px: int = 8,
) -> np.ndarray:
    """Depth (metres) from a Kinect v1's raw 11-bit disparity.

    ``z = 8 b f / (doff - kd)`` (ROS kinect_calibration/technical, Konolige and Mihelich: the
    raw value ``kd`` is 8 times the disparity subtracted from the offset ``doff``;
    Khoshelham and Elberink, Sensors 12(2), 2012), with the calibrated focal length ``fx``
    (pixels), baseline (metres) and offset. Raw 2047 (libfreenect's no-reading value), raw
    values at or beyond ``doff`` (beyond infinity) and the ``band_px`` columns on the right, where
    the correlation window never yields data (the co-registration paper's 8-pixel band), are 0.

    Parameters
    ----------
    raw : ndarray, (H, W) integer
        Values 0-2047.
    fx, baseline_m, doff : float
        Calibration; e.g. Open3D's NYU conversion ``351.3 / (1092.5 - kd)`` is ``8 b f = 351.3``
        and ``doff = 1092.5``.
    band_px : int
        Width of the invalid band on the right (8; 0 keeps every column).

    Returns
    -------
    ndarray, (H, W) float64, metres; 0 = invalid.
    """
    r = np.asarray(raw)
    if r.ndim != 2:
        raise InvalidInputError(f"`raw` must be an (H, W) image, got shape {r.shape}")
    if r.dtype.kind not in "ui":
        raise InvalidTypeError(f"`raw` must be an integer image, got dtype {r.dtype}")
    for name, v in (("fx", fx), ("baseline_m", baseline_m), ("doff", doff)):
        if not (
            isinstance(v, (int, float, np.floating, np.integer)) and math.isfinite(v) and v > 0
        ):
            raise InvalidInputError(f"`{name}` must be finite and > 0, got {v}")
    if isinstance(band_px, bool) or not isinstance(band_px, (int, np.integer)):
        raise InvalidTypeError(f"`band_px` must be an int, got {type(band_px).__name__}")
    if not (0 <= band_px < r.shape[1]):
        raise InvalidInputError(f"`band_px` must be in [0, width), got {band_px}")
    kd = r.astype(np.float64)
    den = float(doff) - kd
    ok = (r < KINECT_RAW_INVALID) & (den > 0)
    z = np.zeros(r.shape)
    z[ok] = 8.0 * float(baseline_m) * float(fx) / den[ok]
    if band_px:
        z[:, r.shape[1] - band_px :] = 0.0
    return z


def radial_to_depth(
    distance: np.ndarray, intrinsics: Union[Intrinsics, Dict[str, Any]]
) -> np.ndarray:
    """z-depth from a time-of-flight camera's radial distance along each pixel's ray.

    ``z = r / sqrt(1 + x_n^2 + y_n^2)`` with ``x_n = (u - cx) / fx``, ``y_n = (v - cy) / fy``
    (the ray's angle to the optical axis; the image is taken as undistorted).

    Parameters
    ----------
    distance : ndarray, (H, W) float, any length unit; 0 or NaN = invalid
    intrinsics : Intrinsics or dict, of size (H, W)

    Returns
    -------
    ndarray, (H, W) float64, the units of ``distance``; 0 where invalid.
    """
    k = as_intrinsics(intrinsics)
    d = np.asarray(distance, dtype=np.float64)
    if d.shape != k.shape:
        raise InvalidInputError(
            f"`distance` has shape {d.shape} but `intrinsics` are for (height, width) = {k.shape}"
        )
    v, u = np.mgrid[0 : k.height, 0 : k.width]
    norm = np.sqrt(1.0 + ((u - k.cx) / k.fx) ** 2 + ((v - k.cy) / k.fy) ** 2)
    out = d / norm
    out[~(d > 0) | ~np.isfinite(d)] = 0.0
    return out


# --------------------------------------------------------------------------------------------
# synthetic depth image (Rust)


@dataclasses.dataclass(frozen=True)
class SyntheticDepth:
    """The reference scan as the device would see it.

    Attributes
    ----------
    depth : ndarray, (H, W) float64
        Mean (or nearest) depth of the reference points per pixel, metres; NaN where none.
    count : ndarray, (H, W) uint32
        Points per pixel.
    spread : ndarray, (H, W) float64
        Largest minus smallest depth in the pixel (NaN where none): large where a pixel mixes
        surfaces at a depth edge.
    """

    depth: np.ndarray
    count: np.ndarray
    spread: np.ndarray


def synthetic_depth(
    points: np.ndarray,
    t_device_reference: np.ndarray,
    intrinsics: Union[Intrinsics, Dict[str, Any]],
    *,
    nearest: bool = False,
    front_tolerance_m: Optional[float] = None,
    min_depth: float = 0.0,
    num_threads: Optional[int] = None,
) -> SyntheticDepth:
    """The synthetic depth image of reference points (the co-registration paper's equation 1).

    Parameters
    ----------
    points : ndarray, (N, 3) float64 or float32
        Reference points (the scanner's frame), metres. Read in place, without a copy, when
        C-contiguous (float32 is widened point by point: the image of the float64 copy).
    t_device_reference : ndarray, (4, 4)
        Maps them into the device's camera frame (x right, y down, z forward).
    intrinsics : Intrinsics or dict
        The device's camera; its distortion (0, 4 or 5 OpenCV coefficients) is applied.
    nearest : bool
        Take the nearest point per pixel instead of the mean.
    front_tolerance_m : float, optional
        Average only the points within this of the pixel's nearest one (metres): the front
        surface. The reference saw the scene from elsewhere, so a device pixel may also receive
        points the device cannot see (behind a chair, say); the paper's plain mean (``None``,
        the default) mixes them in.
    min_depth : float
        Points nearer than this (device frame, metres) are dropped.
    num_threads : int, optional

    Returns
    -------
    SyntheticDepth
    """
    k = as_intrinsics(intrinsics)
    native = (np.dtype(np.float64), np.dtype(np.float32))
    if isinstance(points, np.ndarray) and points.dtype in native and points.ndim == 2:
        pts = points  # the kernel reads it as it is (copying only a non-contiguous one)
        if pts.shape[1] != 3:
            raise InvalidInputError(f"`points` must have shape (N, 3), got {pts.shape}")
    else:
        pts = as_points(points, "points", min_count=0)
    t = as_rigid(t_device_reference, "t_device_reference")
    if len(k.distortion) not in (0, 4, 5):
        raise InvalidInputError(
            f"`intrinsics.distortion` must hold 0, 4 or 5 coefficients, got {len(k.distortion)}"
        )
    depth, count, spread = _core.synthetic_depth(
        pts, t, k.fx, k.fy, k.cx, k.cy, k.width, k.height, list(k.distortion),
        bool(nearest), None if front_tolerance_m is None else float(front_tolerance_m),
        float(min_depth), check_num_threads(num_threads),
    )  # fmt: skip
    return SyntheticDepth(depth, count, spread)


def mesh_depth(
    mesh: Any,
    t_device_mesh: np.ndarray,
    intrinsics: Union[Intrinsics, Dict[str, Any]],
    *,
    min_depth: float = 1e-6,
    num_threads: Optional[int] = None,
) -> np.ndarray:
    """The depth image of a mesh, sampled at the pixel centres (a z-buffer rasteriser, Rust).

    Each pixel takes the depth of the first triangle its central ray meets, as a ray cast would:
    unlike :func:`synthetic_depth` of points, whose front surface takes every pixel it touches
    (an edge moves by up to half a pixel), the edges fall where the surface is.

    Parameters
    ----------
    mesh : rangefuse.Mesh or (vertices, triangles)
        In the reference frame; vertices in metres.
    t_device_mesh : ndarray, (4, 4)
        Maps the vertices into the device's camera frame (x right, y down, z forward).
    intrinsics : Intrinsics or dict
        The device's camera, without distortion (a mesh is rasterised through a pinhole).
    min_depth : float
        Triangles with a vertex nearer than this (metres, > 0) are left out.
    num_threads : int, optional

    Returns
    -------
    ndarray, (H, W) float64
        Depth along the optical axis, metres; NaN where no triangle covers the pixel centre.
    """
    from .geometry import as_mesh

    mesh = as_mesh(mesh)
    k = as_intrinsics(intrinsics)
    if any(c != 0 for c in k.distortion):
        raise InvalidInputError(
            "`intrinsics.distortion` must be empty or zero: a mesh is rasterised through a "
            "pinhole camera (undistort the device's images first)"
        )
    t = as_rigid(t_device_mesh, "t_device_mesh")
    return _core.mesh_depth(
        mesh.vertices, mesh.triangles, t, k.fx, k.fy, k.cx, k.cy, k.width, k.height,
        float(min_depth), check_num_threads(num_threads),
    )  # fmt: skip


# --------------------------------------------------------------------------------------------
# comparison


@dataclasses.dataclass(frozen=True)
class Comparison:
    """Reference against device, per pixel (arrays (H, W), metres).

    Attributes
    ----------
    difference : ndarray
        ``z_reference - mean device depth``; NaN where either is missing.
    valid : ndarray, bool
        Pixels compared.
    numbers : dict
        ``valid_pixels``, ``valid_share``, ``mean_difference_m``, ``std_difference_m``,
        ``median_difference_m``, ``rmse_m``, ``median_std_m``, ``shares_within``, the binned
        curves and the histograms.
    """

    difference: np.ndarray
    valid: np.ndarray
    numbers: Dict[str, Any]


def _binned(x: np.ndarray, y: np.ndarray, edges: np.ndarray) -> Dict[str, Any]:
    idx = np.digitize(x, edges) - 1
    centres, means, medians, counts = [], [], [], []
    for b in range(edges.size - 1):
        m = idx == b
        if m.sum() >= 20:
            centres.append(0.5 * (edges[b] + edges[b + 1]))
            means.append(float(np.mean(y[m])))
            medians.append(float(np.median(y[m])))
            counts.append(int(m.sum()))
    return {"depth_m": centres, "mean_m": means, "median_m": medians, "pixels": counts}


def check_intervals(intervals_m: Any) -> None:
    """Raise unless ``intervals_m`` is a sequence of ``(low, high)`` finite numbers with
    ``low < high`` (metres of depth difference)."""
    if len(intervals_m) == 0:
        return
    try:
        arr = np.asarray(intervals_m, dtype=np.float64)
    except (TypeError, ValueError) as exc:
        raise InvalidInputError(
            f"`intervals_m` must be a sequence of (low, high) numbers, got {intervals_m!r}"
        ) from exc
    if arr.ndim != 2 or arr.shape[1] != 2:
        raise InvalidInputError(
            f"`intervals_m` must be a sequence of (low, high) pairs, got shape {arr.shape}"
        )
    bad = ~np.isfinite(arr).all(axis=1) | (arr[:, 0] >= arr[:, 1])
    if bad.any():
        i = int(np.argmax(bad))
        raise InvalidInputError(
            f"`intervals_m`[{i}] = {tuple(intervals_m[i])}: each interval must be finite with "
            "low < high"
        )


def compare(
    reference: SyntheticDepth,
    stats: FrameStats,
    *,
    intervals_m: Sequence[Tuple[float, float]] = DEFAULT_INTERVALS_M,
    max_spread_m: float = 0.05,
    bin_m: float = 0.25,
    not_seen: Optional[np.ndarray] = None,
) -> Comparison:
    """Compare the synthetic reference depth with the device's mean depth, pixel by pixel.

    Parameters
    ----------
    reference : SyntheticDepth
    stats : FrameStats
        Of the same image size.
    intervals_m : sequence of (low, high)
        Report the share of compared pixels with ``low <= dz <= high`` for each (metres).
    max_spread_m : float
        Reference pixels whose points spread more than this in depth mix surfaces and are left
        out (``inf`` keeps them).
    bin_m : float
        Depth bins of the mean curves (Figures 11 and 12), metres.
    not_seen : ndarray, (H, W) bool, optional
        Device pixels the reference scanner did not see (its shadow, no return): left out and
        counted.

    Returns
    -------
    Comparison

    Raises
    ------
    InvalidInputError
        Images of different sizes, a negative ``max_spread_m``, or settings that leave no pixel
        to compare (the counts of each mask named).
    """
    check_nonnegative(max_spread_m, "max_spread_m", allow_inf=True)
    check_intervals(intervals_m)
    if reference.depth.shape != stats.mean.shape:
        raise InvalidInputError(
            f"the synthetic depth image is {reference.depth.shape} but the frames are "
            f"{stats.mean.shape}: the intrinsics do not fit the frames' size"
        )
    z_ref = reference.depth
    hidden = np.zeros(z_ref.shape, bool) if not_seen is None else np.asarray(not_seen, bool)
    dev = stats.valid
    ok = np.isfinite(z_ref) & dev & ~(reference.spread > max_spread_m) & ~hidden
    diff = np.where(ok, z_ref - stats.mean, np.nan)
    d = diff[ok]
    n_dev = int(dev.sum())
    numbers: Dict[str, Any] = {
        "compared_share_of_device": float(ok.sum() / max(n_dev, 1)),
        "pixels": int(z_ref.size),
        "reference_pixels": int(np.isfinite(z_ref).sum()),
        "device_valid_pixels": n_dev,
        "not_seen_by_reference_pixels": int((dev & hidden).sum()),
        "no_reference_surface_pixels": int((dev & ~hidden & ~np.isfinite(z_ref)).sum()),
        "mixed_reference_pixels": int((dev & ~hidden & (reference.spread > max_spread_m)).sum()),
        "valid_pixels": int(ok.sum()),
        "valid_share": float(ok.sum() / z_ref.size),
        "device_valid_share": float(n_dev / z_ref.size),
    }
    if d.size == 0:
        raise InvalidInputError(
            f"no pixel to compare: of {z_ref.size} pixels, {n_dev} have enough device readings "
            f"(min_count {stats.min_count} of {stats.frames} frames), "
            f"{numbers['not_seen_by_reference_pixels']} of those were not seen by the "
            f"reference, {numbers['no_reference_surface_pixels']} have no reference surface, "
            f"{numbers['mixed_reference_pixels']} mix reference depths over max_spread_m = "
            f"{max_spread_m}"
        )
    z = stats.mean[ok]
    s = stats.std[ok]
    numbers.update(
        mean_difference_m=float(d.mean()),
        std_difference_m=float(d.std(ddof=1)) if d.size > 1 else 0.0,
        median_difference_m=float(np.median(d)),
        mad_difference_m=float(1.4826 * np.median(np.abs(d - np.median(d)))),
        rmse_m=float(np.sqrt(np.mean(d**2))),
        mean_std_m=float(np.nanmean(s)) if np.isfinite(s).any() else None,
        median_std_m=float(np.nanmedian(s)) if np.isfinite(s).any() else None,
        max_std_m=float(np.nanmax(s)) if np.isfinite(s).any() else None,
        depth_range_m=[float(z.min()), float(z.max())],
        shares_within=[
            {"low_m": float(lo), "high_m": float(hi), "pixels": int(((d >= lo) & (d <= hi)).sum()),
             "share": float(((d >= lo) & (d <= hi)).mean())}
            for lo, hi in intervals_m
        ],
    )  # fmt: skip
    edges = np.arange(math.floor(z.min() / bin_m) * bin_m, z.max() + bin_m, bin_m)
    numbers["difference_by_depth"] = _binned(z, d, edges)
    fin = np.isfinite(s)
    numbers["std_by_depth"] = _binned(z[fin], s[fin], edges)
    lo, hi = np.percentile(d, [0.5, 99.5])
    h, e = np.histogram(d, bins=60, range=(float(lo), float(hi) + 1e-12))
    numbers["difference_histogram"] = {"edges_m": e, "counts": h}
    return Comparison(diff, ok, numbers)


# --------------------------------------------------------------------------------------------
# the whole evaluation


def write_npz_atomic(path: PathLike, arrays: Dict[str, np.ndarray]) -> Path:
    """Write named arrays as a compressed ``.npz``, atomically; returns the path."""
    with atomic_path(path) as tmp, open(tmp, "wb") as fh:
        np.savez_compressed(fh, **arrays)
    return Path(path)


@dataclasses.dataclass
class EvaluationResult:
    """The result of :func:`evaluate`."""

    synthetic: SyntheticDepth
    stats: FrameStats
    comparison: Comparison
    intrinsics: Intrinsics
    t_device_reference: np.ndarray
    timings_s: Dict[str, float]
    parameters: Dict[str, Any]

    def results(self) -> Dict[str, Any]:
        """The numbers of ``report.json``'s ``results`` (the curves and histogram go to
        ``curves.npz`` and the per-pixel images to ``images.npz`` beside it)."""
        nums = dict(self.comparison.numbers)
        out = {"compared_share_of_device": nums.pop("compared_share_of_device", None),
               "frames": self.stats.frames, "min_count": self.stats.min_count,
               "surface": self.parameters.get("surface")}  # fmt: skip
        for key in _ARRAY_KEYS:
            nums.pop(key, None)
        out.update(nums)
        out["arrays"] = {"curves": "curves.npz", "images": "images.npz"}
        return out

    def arrays(self) -> Dict[str, Dict[str, np.ndarray]]:
        """What ``write`` puts into ``curves.npz`` and ``images.npz``."""
        nums = self.comparison.numbers
        curves: Dict[str, np.ndarray] = {}
        for key in ("difference_by_depth", "std_by_depth"):
            for name, v in (nums.get(key) or {}).items():
                curves[f"{key}.{name}"] = np.asarray(v)
        hist = nums.get("difference_histogram") or {}
        for name, v in hist.items():
            curves[f"difference_histogram.{name}"] = np.asarray(v)
        images = {
            "reference_depth_m": self.synthetic.depth,
            "device_mean_m": self.stats.mean,
            "device_std_m": self.stats.std,
            "device_count": self.stats.count,
            "difference_m": self.comparison.difference,
            "compared": self.comparison.valid,
        }
        return {"curves": curves, "images": images}

    def report(self, command: str = "evaluate") -> Report:
        """A :class:`~rangefuse.report.Report` of this result."""
        rep = Report(command)
        rep.parameters = dict(self.parameters)
        rep.parameters["intrinsics"] = self.intrinsics.to_dict()
        rep.parameters["t_device_scanner"] = self.t_device_reference
        rep.timings_s = dict(self.timings_s)
        rep.results = self.results()
        return rep

    def markdown(self) -> str:
        """A short ``report.md``: the table of the main numbers."""
        r = self.results()

        def mm(v: Any) -> str:
            return "n/a" if v is None else f"{1000 * v:.1f} mm"

        lines = [
            "# rangefuse evaluate",
            "",
            f"Compared: {100 * r['compared_share_of_device']:.1f}% of the "
            f"{r['device_valid_pixels']} pixels the device measured "
            f"({r['not_seen_by_reference_pixels']} not seen by the "
            f"reference, {r['mixed_reference_pixels']} at the reference's depth edges).",
            "",
            f"Frames: {r['frames']} (pixels kept with at least {r['min_count']} valid readings); "
            f"reference surface: {r['surface']}.",
            "",
            "| quantity | value |",
            "| --- | --- |",
            f"| pixels compared | {r['valid_pixels']} ({100 * r['valid_share']:.1f}% of "
            f"{r['pixels']}) |",
            f"| device pixels with enough readings | {r['device_valid_pixels']} |",
            f"| mean depth difference (reference - device) | {mm(r.get('mean_difference_m'))} |",
            f"| median depth difference | {mm(r.get('median_difference_m'))} |",
            f"| standard deviation of the depth difference | {mm(r.get('std_difference_m'))} |",
            f"| median per-pixel standard deviation of the device depth | "
            f"{mm(r.get('median_std_m'))} |",
        ]
        if r.get("depth_range_m"):
            a, b = r["depth_range_m"]
            lines.append(f"| device depth range | {a:.2f} - {b:.2f} m |")
        for s in r.get("shares_within", []):
            lines.append(
                f"| within [{s['low_m']:g}, {s['high_m']:g}] m | {s['pixels']} "
                f"({100 * s['share']:.1f}%) |"
            )
        lines += [
            "",
            "Figures: `synthetic_depth.png` (Fig. 4), `valid_count.png` (Fig. 5), "
            "`mean_depth.png` (Figs 6, 8), `std_depth.png` (Figs 7, 9), "
            "`depth_difference.png` (Fig. 10), `density_difference.png` (Fig. 11), "
            "`density_std.png` (Fig. 12).",
            "",
        ]
        return "\n".join(lines)

    def write(self, out_dir: PathLike, report: Optional[Report] = None) -> Dict[str, Path]:
        """Write the figures, ``report.md`` and ``report.json`` (last) into ``out_dir``."""
        out = Path(out_dir)
        from .evaluation_figures import evaluation_figures

        paths = evaluation_figures(self, out)
        arrays = self.arrays()
        for name in ("curves", "images"):
            paths[name] = write_npz_atomic(out / f"{name}.npz", arrays[name])
        paths["report_md"] = write_text_atomic(out / "report.md", self.markdown())
        paths["report"] = (report or self.report()).write(out / "report.json")
        return paths


def evaluate(
    reference: Any,
    t_device_reference: np.ndarray,
    frames: Union[PathLike, Iterable[np.ndarray]],
    intrinsics: Union[Intrinsics, Dict[str, Any]],
    *,
    min_count: Optional[int] = None,
    min_count_share: float = 0.9,
    depth_scale: Optional[float] = None,
    surface: str = "auto",
    surface_max_edge_m: float = 0.15,
    shadow_tolerance_m: float = 0.1,
    nearest: bool = False,
    front_tolerance_m: Optional[float] = 0.05,
    max_spread_m: float = 0.05,
    intervals_m: Sequence[Tuple[float, float]] = DEFAULT_INTERVALS_M,
    num_threads: Optional[int] = None,
) -> EvaluationResult:
    """Compare a co-registered range camera's frame stack with the reference scan.

    Parameters
    ----------
    reference : ReferenceScan, a PTX/E57 path, a ScanGrid, or (N, 3) points
        The reference (scanner frame, metres).
    t_device_reference : ndarray, (4, 4)
        ``t_device_scanner`` from :func:`rangefuse.coregister`: maps the scan's own frame (not
        the registered one) into the device's.
    frames : folder path or iterable of (H, W) depth images
        A folder of 16-bit PNGs in millimetres (0 invalid), or arrays (see
        :func:`stack_statistics`).
    intrinsics : Intrinsics or dict
        The device's; its size must be the frames'.
    min_count, min_count_share, depth_scale, num_threads
        See :func:`stack_statistics` (default: a pixel needs 90 % of the frames).
    surface : {"auto", "mesh", "points"}
        ``"mesh"``: the reference's scan grid as a surface, drawn with a z-buffer, the
        scanner's shadow masked (:mod:`rangefuse.visibility`) and the pixels within one scanner
        step of a depth edge, where the scan does not say which side the device sees, left out
        as mixed (their spread over ``max_spread_m``); ``"points"``: the paper's
        synthetic depth image of the points (equation 1), without a shadow mask. ``"auto"``:
        the mesh when the reference is a grid and the camera has no distortion.
    surface_max_edge_m, shadow_tolerance_m : float
        The mesh's longest edge (longer ones are depth edges, left open) and how far beyond the
        scanner's range a device point is in its shadow, metres.
    nearest, front_tolerance_m, max_spread_m, intervals_m
        See :func:`synthetic_depth` and :func:`compare` (``nearest`` and ``front_tolerance_m``
        are of the points surface; ``max_spread_m`` of both).

    Returns
    -------
    EvaluationResult

    Raises
    ------
    InvalidInputError
        Settings out of range (``min_count`` above the number of frames, negative spreads or
        tolerances), a surface the reference or the camera cannot give, no pixel to compare.
    """
    from .ptx import as_reference_scan

    k = as_intrinsics(intrinsics)
    if surface not in ("auto", "mesh", "points"):
        raise InvalidInputError(f"`surface` must be 'auto', 'mesh' or 'points', got {surface!r}")
    check_nonnegative(shadow_tolerance_m, "shadow_tolerance_m")
    check_nonnegative(max_spread_m, "max_spread_m", allow_inf=True)
    if not (check_nonnegative(surface_max_edge_m, "surface_max_edge_m", allow_inf=True) > 0):
        raise InvalidInputError(f"`surface_max_edge_m` must be > 0, got {surface_max_edge_m!r}")
    if front_tolerance_m is not None:
        check_nonnegative(front_tolerance_m, "front_tolerance_m")
    check_intervals(intervals_m)
    t = as_rigid(t_device_reference, "t_device_reference")
    times: Dict[str, float] = {}
    t0 = time.perf_counter()
    scan = None if isinstance(reference, np.ndarray) else as_reference_scan(reference)
    pts = as_points(reference, "reference") if scan is None else scan.points()
    bad = ~np.isfinite(pts).all(axis=1)
    if bad.any():
        raise InvalidInputError(
            f"`reference` has {int(bad.sum())} non-finite point(s), the first at row "
            f"{int(np.argmax(bad))}"
        )
    distorted = any(c != 0 for c in k.distortion)
    if surface == "auto":
        surface = "mesh" if scan is not None and not distorted else "points"
    elif surface == "mesh" and (scan is None or distorted):
        raise InvalidInputError(
            "`surface='mesh'` needs a reference on its scan grid and a camera without distortion "
            "(undistort the frames first), got "
            + ("points without a grid" if scan is None else "distortion coefficients")
        )
    times["read_reference"] = time.perf_counter() - t0
    t0 = time.perf_counter()
    if isinstance(frames, (str, Path)):
        frames = read_depth_frames(depth_frame_paths(frames))
    stats = stack_statistics(frames, depth_scale=depth_scale, min_count=min_count,
                             min_count_share=min_count_share, num_threads=num_threads)  # fmt: skip
    if stats.mean.shape != k.shape:
        raise InvalidInputError(
            f"`intrinsics` are for images of (height, width) = {k.shape}, but the frames are "
            f"{stats.mean.shape}"
        )
    times["frame_stack"] = time.perf_counter() - t0
    t0 = time.perf_counter()
    not_seen = None
    if surface == "mesh":
        from .visibility import (
            SEEN,
            reference_gaps,
            reference_surface,
            scan_angles,
            scanner_visibility,
        )

        mesh = reference_surface(scan.xyz, scan.valid, surface_max_edge_m)
        z = mesh_depth(mesh, t, k, num_threads=num_threads)
        gaps = reference_gaps(scan.xyz, scan.valid, surface_max_edge_m)
        angles = scan_angles(scan.xyz, scan.valid)
        step = float(max(np.median(np.abs(np.diff(a))) for a in angles))
        spread = _gap_spread(z, gaps, t, k, step, max_spread_m, num_threads)
        synth = SyntheticDepth(z, np.isfinite(z).astype(np.uint32), spread)
        times["render_surface"] = time.perf_counter() - t0
        t0 = time.perf_counter()
        dev = stats.valid
        cam = depth_points(stats.mean, k, dev)
        vis = scanner_visibility(
            apply_transform(np.linalg.inv(t), cam), scan.xyz, scan.valid,
            tolerance_m=shadow_tolerance_m, angles=angles,
        )  # fmt: skip
        not_seen = np.zeros(k.shape, dtype=bool)
        not_seen[dev] = vis != SEEN
        times["shadow"] = time.perf_counter() - t0
    else:
        synth = synthetic_depth(pts, t, k, nearest=nearest, front_tolerance_m=front_tolerance_m,
                                num_threads=num_threads)  # fmt: skip
        times["synthetic_depth"] = time.perf_counter() - t0
    t0 = time.perf_counter()
    comp = compare(synth, stats, intervals_m=intervals_m, max_spread_m=max_spread_m,
                   not_seen=not_seen)  # fmt: skip
    times["compare"] = time.perf_counter() - t0
    params = {
        "min_count": stats.min_count,
        "min_count_share": None if min_count is not None else min_count_share,
        "surface": surface,
        "surface_max_edge_m": surface_max_edge_m if surface == "mesh" else None,
        "shadow_tolerance_m": shadow_tolerance_m if surface == "mesh" else None,
        "nearest": nearest if surface == "points" else None,
        "front_tolerance_m": front_tolerance_m if surface == "points" else None,
        "max_spread_m": max_spread_m,
        "intervals_m": [list(i) for i in intervals_m],
        "reference_points": int(pts.shape[0]),
    }
    return EvaluationResult(synth, stats, comp, k, t, times, params)


def _gap_spread(z: np.ndarray, gaps: Any, t: np.ndarray, k: Intrinsics, step_rad: float,
                visible_m: float, num_threads: Optional[int]) -> np.ndarray:  # fmt: skip
    """How far the surface of each pixel of the surface image ``z`` lies behind a depth edge
    that the scan leaves open near its ray (the spread of a mixed pixel; 0 where no edge is
    near, NaN without a surface).

    The surface stops at the scanner's samples, but the edge it samples lies anywhere within
    one scanner step beyond them (:func:`~rangefuse.visibility.reference_gaps`): a device
    pixel whose ray passes within that step of an open edge may see the foreground where the
    surface shows the background. Two places are open: the edges themselves where the device
    sees them (the corners and edge midpoints of the open cells, projected, no more than
    ``visible_m`` behind the surface there), and the open cells that come before the surface
    along a pixel's ray (seen across the depth edge from elsewhere). A pixel whose centre lies
    within one scanner step (its angle times the focal length) of either takes the depth of its
    surface behind the nearest of them as its spread.
    """
    spread = np.where(np.isfinite(z), 0.0, np.nan)
    if gaps is None:
        return spread
    h, w = z.shape
    reach = step_rad * max(k.fx, k.fy)
    r = math.ceil(reach) + 1
    offsets = [(dx, dy) for dy in range(-r, r + 1) for dx in range(-r, r + 1)]
    lo = np.full(z.shape, np.inf)

    def spread_from(uf: np.ndarray, vf: np.ndarray, depth: np.ndarray) -> None:
        # The nearest open depth within `reach` of each pixel centre (pixel centres at integers).
        iu, iv = np.rint(uf).astype(np.int64), np.rint(vf).astype(np.int64)
        for dx, dy in offsets:
            pu, pv = iu + dx, iv + dy
            ok = (pu >= 0) & (pu < w) & (pv >= 0) & (pv < h)
            ok &= np.hypot(pu - uf, pv - vf) <= reach
            np.minimum.at(lo, (pv[ok], pu[ok]), depth[ok])

    zg = mesh_depth(gaps, t, k, num_threads=num_threads)
    fv, fu = np.nonzero(np.isfinite(zg) & ~(z <= zg))
    spread_from(fu.astype(np.float64), fv.astype(np.float64), zg[fv, fu])
    tri = gaps.triangles.astype(np.int64)
    v = gaps.vertices
    mids = 0.5 * (v[tri] + v[np.roll(tri, 1, axis=1)]).reshape(-1, 3)
    q = apply_transform(t, np.vstack([v[np.unique(tri)], mids]))
    q = q[q[:, 2] > 1e-6]
    uf = k.fx * q[:, 0] / q[:, 2] + k.cx
    vf = k.fy * q[:, 1] / q[:, 2] + k.cy
    iu, iv = np.rint(uf).astype(np.int64), np.rint(vf).astype(np.int64)
    inside = (iu >= 0) & (iu < w) & (iv >= 0) & (iv < h)
    seen = np.zeros(q.shape[0], dtype=bool)
    seen[inside] = ~(q[inside, 2] > z[iv[inside], iu[inside]] + visible_m)
    spread_from(uf[seen], vf[seen], q[seen, 2])
    m = np.isfinite(lo) & np.isfinite(z)
    spread[m] = np.maximum(z[m] - lo[m], 0.0)
    return spread


def depth_points(depth: np.ndarray, intrinsics: Intrinsics, mask: np.ndarray) -> np.ndarray:
    """The camera-frame points of the ``mask`` pixels of a z-depth image (metres), (M, 3), in
    row-major pixel order; through the camera's distortion when it has one."""
    import cv2

    k = intrinsics
    v, u = np.nonzero(mask)
    z = depth[v, u]
    uv = np.column_stack([u, v]).astype(np.float64)
    if any(c != 0 for c in k.distortion):
        n = cv2.undistortPoints(uv.reshape(-1, 1, 2), k.matrix, np.asarray(k.distortion))
        xy = n.reshape(-1, 2)
    else:
        xy = np.column_stack([(uv[:, 0] - k.cx) / k.fx, (uv[:, 1] - k.cy) / k.fy])
    return np.column_stack([xy * z[:, None], z])
