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
from typing import Any, Dict, List, Optional, Tuple, Union

import numpy as np

from . import _core
from ._validate import as_matrix4, as_points, check_num_threads
from .camera import Intrinsics, as_intrinsics
from .errors import FileFormatError, InvalidInputError, InvalidTypeError
from .io import PathLike, write_text_atomic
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
    ../shared/notes/sensor-facts.md section 3), with the calibrated focal length ``fx``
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
    (../shared/notes/sensor-facts.md section 5; the image is taken as undistorted).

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
    t = as_matrix4(t_device_reference, "t_device_reference")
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
    t = as_matrix4(t_device_mesh, "t_device_mesh")
    return _core.mesh_depth(
        mesh.vertices, mesh.triangles, t, k.fx, k.fy, k.cx, k.cy, k.width, k.height,
        float(min_depth), check_num_threads(num_threads),
    )  # fmt: skip


# --------------------------------------------------------------------------------------------
# frame stacks (Rust, Welford)


@dataclasses.dataclass(frozen=True)
class FrameStats:
    """Per-pixel statistics of a stack of depth frames.

    Attributes
    ----------
    count : ndarray, (H, W) uint32
        Valid readings per pixel.
    mean, std : ndarray, (H, W) float64
        Mean depth and its sample standard deviation, metres; NaN where masked.
    frames : int
        Frames in the stack.
    min_count : int
        Pixels with fewer valid readings are masked.
    """

    count: np.ndarray
    mean: np.ndarray
    std: np.ndarray
    frames: int
    min_count: int

    @property
    def valid(self) -> np.ndarray:
        """Unmasked pixels, (H, W) bool."""
        return np.isfinite(self.mean)


def stack_statistics(
    frames: Iterable[np.ndarray],
    *,
    depth_scale: Optional[float] = None,
    min_count: Optional[int] = None,
    num_threads: Optional[int] = None,
) -> FrameStats:
    """Fold depth frames, one at a time, into per-pixel counts, means and standard deviations.

    Parameters
    ----------
    frames : iterable of ndarray, (H, W) uint16, float32 or float64
        The frames, read lazily (a generator keeps one frame in memory). 0, NaN and inf are no
        reading.
    depth_scale : float, optional
        Metres per stored unit; default 0.001 for uint16 (millimetres), 1 for floats (metres).
    min_count : int, optional
        Pixels with fewer valid readings are masked; default: every frame (the paper's rule).
    num_threads : int, optional

    Returns
    -------
    FrameStats

    Raises
    ------
    InvalidInputError
        No frames, a frame that is not 2-D, frames of different sizes (the frame's index and
        both shapes named), ``min_count`` < 1.
    """
    threads = check_num_threads(num_threads)
    stack = None
    shape = None
    n = 0
    for i, f in enumerate(frames):
        if not isinstance(f, np.ndarray):
            raise InvalidTypeError(f"frame {i} must be a numpy array, got {type(f).__name__}")
        if f.ndim != 2:
            raise InvalidInputError(f"frame {i} must be an (H, W) depth image, got shape {f.shape}")
        if stack is None:
            shape = f.shape
            stack = _core.FrameStack(f.shape[1], f.shape[0], threads)
        elif f.shape != shape:
            raise InvalidInputError(
                f"frames of different sizes in one stack: frame {i} is {f.shape}, the first "
                f"was {shape}"
            )
        if f.dtype == np.uint16:
            stack.push_u16(f, 0.001 if depth_scale is None else float(depth_scale))
        elif f.dtype == np.float32:
            stack.push_f32(f, 1.0 if depth_scale is None else float(depth_scale))
        elif f.dtype == np.float64:
            stack.push_f64(f, 1.0 if depth_scale is None else float(depth_scale))
        else:
            raise InvalidTypeError(
                f"frame {i} must be uint16 (mm), float32 or float64 (m), got dtype {f.dtype}"
            )
        n += 1
    if stack is None:
        raise InvalidInputError("`frames` is empty: no depth frame to fold")
    m = n if min_count is None else int(min_count)
    if m < 1:
        raise InvalidInputError(f"`min_count` must be >= 1, got {min_count}")
    count, mean, std = stack.statistics(m)
    return FrameStats(count, mean, std, n, m)


def depth_frame_paths(folder: PathLike) -> List[Path]:
    """The depth images of a folder (``*.png``, ``*.tif``, ``*.tiff``, ``*.pgm``), sorted by
    name."""
    d = Path(folder)
    if not d.is_dir():
        raise FileFormatError(f"{d}: not a folder of depth frames")
    paths = sorted(p for p in d.iterdir() if p.suffix.lower() in (".png", ".tif", ".tiff", ".pgm"))
    if not paths:
        raise FileFormatError(f"{d}: no depth images (PNG/TIFF/PGM) in the folder")
    return paths


def read_depth_frames(paths: Sequence[PathLike]) -> Iterable[np.ndarray]:
    """Yield the 16-bit depth frames of ``paths`` one at a time ((H, W) uint16, millimetres)."""
    import cv2

    first = None
    for p in paths:
        img = cv2.imread(str(p), cv2.IMREAD_UNCHANGED)
        if img is None:
            raise FileFormatError(f"{p}: not a readable image")
        if img.ndim != 2 or img.dtype != np.uint16:
            raise FileFormatError(
                f"{p}: a depth frame must be a 16-bit one-channel image (millimetres), got "
                f"{img.dtype} of shape {img.shape}"
            )
        if first is None:
            first = (p, img.shape)
        elif img.shape != first[1]:
            raise InvalidInputError(
                f"frames of different sizes in one stack: {p} is {img.shape}, {first[0]} was "
                f"{first[1]}"
            )
        yield img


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


def compare(
    reference: SyntheticDepth,
    stats: FrameStats,
    *,
    intervals_m: Sequence[Tuple[float, float]] = DEFAULT_INTERVALS_M,
    max_spread_m: float = 0.05,
    bin_m: float = 0.25,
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

    Returns
    -------
    Comparison
    """
    if reference.depth.shape != stats.mean.shape:
        raise InvalidInputError(
            f"the synthetic depth image is {reference.depth.shape} but the frames are "
            f"{stats.mean.shape}: the intrinsics do not fit the frames' size"
        )
    z_ref = reference.depth
    ok = np.isfinite(z_ref) & stats.valid & ~(reference.spread > max_spread_m)
    diff = np.where(ok, z_ref - stats.mean, np.nan)
    d = diff[ok]
    numbers: Dict[str, Any] = {
        "pixels": int(z_ref.size),
        "reference_pixels": int(np.isfinite(z_ref).sum()),
        "device_valid_pixels": int(stats.valid.sum()),
        "valid_pixels": int(ok.sum()),
        "valid_share": float(ok.sum() / z_ref.size),
        "device_valid_share": float(stats.valid.sum() / z_ref.size),
    }
    if d.size == 0:
        numbers.update(mean_difference_m=None, std_difference_m=None)
        return Comparison(diff, ok, numbers)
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
        """The numbers of ``report.json``'s ``results``."""
        out = {"frames": self.stats.frames, "min_count": self.stats.min_count}
        out.update(self.comparison.numbers)
        return out

    def report(self, command: str = "evaluate") -> Report:
        """A :class:`~rangefuse.report.Report` of this result."""
        rep = Report(command)
        rep.parameters = dict(self.parameters)
        rep.parameters["intrinsics"] = self.intrinsics.to_dict()
        rep.parameters["t_device_reference"] = self.t_device_reference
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
            f"Frames: {r['frames']} (pixels kept with at least {r['min_count']} valid readings).",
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
        paths = evaluation_figures(self, out)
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
    depth_scale: Optional[float] = None,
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
        From :func:`rangefuse.coregister`.
    frames : folder path or iterable of (H, W) depth images
        A folder of 16-bit PNGs in millimetres (0 invalid), or arrays (see
        :func:`stack_statistics`).
    intrinsics : Intrinsics or dict
        The device's; its size must be the frames'.
    min_count, depth_scale, num_threads
        See :func:`stack_statistics`.
    nearest, front_tolerance_m, max_spread_m, intervals_m
        See :func:`synthetic_depth` and :func:`compare`. By default each reference pixel is the
        mean of its front surface (within 5 cm of its nearest point); ``front_tolerance_m=None``
        gives the paper's plain mean of every point in the pixel.

    Returns
    -------
    EvaluationResult
    """
    from .ptx import as_reference_scan

    k = as_intrinsics(intrinsics)
    times: Dict[str, float] = {}
    t0 = time.perf_counter()
    if isinstance(reference, np.ndarray):
        pts = as_points(reference, "reference")
    else:
        pts = as_reference_scan(reference).points()
    times["read_reference"] = time.perf_counter() - t0
    t0 = time.perf_counter()
    synth = synthetic_depth(
        pts,
        t_device_reference,
        k,
        nearest=nearest,
        front_tolerance_m=front_tolerance_m,
        num_threads=num_threads,
    )
    times["synthetic_depth"] = time.perf_counter() - t0
    t0 = time.perf_counter()
    if isinstance(frames, (str, Path)):
        frames = read_depth_frames(depth_frame_paths(frames))
    stats = stack_statistics(
        frames, depth_scale=depth_scale, min_count=min_count, num_threads=num_threads
    )
    if stats.mean.shape != k.shape:
        raise InvalidInputError(
            f"`intrinsics` are for images of (height, width) = {k.shape}, but the frames are "
            f"{stats.mean.shape}"
        )
    times["frame_stack"] = time.perf_counter() - t0
    t0 = time.perf_counter()
    comp = compare(synth, stats, intervals_m=intervals_m, max_spread_m=max_spread_m)
    times["compare"] = time.perf_counter() - t0
    params = {
        "min_count": stats.min_count,
        "nearest": nearest,
        "front_tolerance_m": front_tolerance_m,
        "max_spread_m": max_spread_m,
        "intervals_m": [list(i) for i in intervals_m],
        "reference_points": int(pts.shape[0]),
    }
    return EvaluationResult(synth, stats, comp, k, np.asarray(t_device_reference), times, params)


# --------------------------------------------------------------------------------------------
# figures


def _image_panel(fig, ax, img, title, label, cmap="viridis", vmin=None, vmax=None):
    m = ax.imshow(img, cmap=cmap, vmin=vmin, vmax=vmax, interpolation="nearest")
    ax.set_title(title, fontsize=10)
    ax.set_xlabel("column (px)")
    ax.set_ylabel("row (px)")
    fig.colorbar(m, ax=ax, shrink=0.8, label=label)


def evaluation_figures(result: EvaluationResult, out_dir: PathLike) -> Dict[str, Path]:
    """The paper's Figures 4-12 for one device, as PNGs in ``out_dir``."""
    from .figures import _pyplot, save_figure

    plt = _pyplot()
    out = Path(out_dir)
    st, cmp_, syn = result.stats, result.comparison, result.synthetic
    paths: Dict[str, Path] = {}
    fig, ax = plt.subplots(figsize=(6, 4.6))
    _image_panel(fig, ax, syn.depth, "synthetic depth image of the reference (eq. 1)", "depth (m)")
    paths["synthetic_depth"] = save_figure(fig, out / "synthetic_depth.png")
    fig, ax = plt.subplots(figsize=(6, 4.6))
    _image_panel(fig, ax, st.count, f"valid readings per pixel ({st.frames} frames)", "frames",
                 cmap="gray", vmin=0, vmax=st.frames)  # fmt: skip
    paths["valid_count"] = save_figure(fig, out / "valid_count.png")
    for name, img, title, label in (
        ("mean_depth", st.mean, "mean depth", "depth (m)"),
        ("std_depth", st.std, "standard deviation of the depth", "std (m)"),
    ):
        fig, (a, b) = plt.subplots(1, 2, figsize=(11.5, 4.2))
        fig.subplots_adjust(wspace=0.45)
        fin = img[np.isfinite(img)]
        hi = float(np.percentile(fin, 99)) if fin.size else 1.0
        _image_panel(fig, a, img, title, label, vmin=0 if name == "std_depth" else None,
                     vmax=hi if name == "std_depth" else None)  # fmt: skip
        b.hist(fin, bins=80, range=(0, hi) if name == "std_depth" else None, color="0.3")
        b.set_xlabel(label)
        b.set_ylabel("pixels")
        b.set_title(f"histogram of the {title}", fontsize=10)
        paths[name] = save_figure(fig, out / f"{name}.png")
    d = cmp_.difference
    fin = d[np.isfinite(d)]
    # Colours clipped at the median plus 6 robust standard deviations, so that the noise shows;
    # the histogram spans the central 99% of the differences, tails included.
    med = float(np.median(fin)) if fin.size else 0.0
    mad = 1.4826 * float(np.median(np.abs(fin - med))) if fin.size else 0.01
    lim = max(0.01, abs(med) + 6.0 * mad)
    lo, hi = np.percentile(fin, [0.5, 99.5]) if fin.size else (-lim, lim)
    fig, (a, b) = plt.subplots(1, 2, figsize=(11.5, 4.2))
    fig.subplots_adjust(wspace=0.45)
    _image_panel(fig, a, d, f"depth difference (reference - device), colours +-{100 * lim:.1f} cm",
                 "dz (m)", cmap="RdBu", vmin=-lim, vmax=lim)  # fmt: skip
    b.hist(fin, bins=100, range=(float(lo), float(hi) + 1e-9), color="0.3", log=True)
    b.set_xlabel("depth difference (m)")
    b.set_ylabel("pixels (log)")
    b.set_title("histogram of the depth difference", fontsize=10)
    paths["depth_difference"] = save_figure(fig, out / "depth_difference.png")
    z = st.mean[cmp_.valid]
    for name, y, key, ylabel in (
        ("density_difference", d[cmp_.valid], "difference_by_depth", "depth difference (m)"),
        ("density_std", st.std[cmp_.valid], "std_by_depth", "standard deviation (m)"),
    ):
        fig, ax = plt.subplots(figsize=(6.4, 4.4))
        ok = np.isfinite(y)
        if ok.sum() > 1:
            from matplotlib.colors import LogNorm

            # The central 96% of the values, padded: a few edge pixels metres off would
            # otherwise squeeze the bulk into one row of bins.
            ylo, yhi = np.percentile(y[ok], [2, 98])
            pad = 0.5 * max(yhi - ylo, 1e-3)
            ax.hist2d(z[ok], y[ok], bins=(80, 80), range=[[z.min(), z.max() + 1e-9],
                      [ylo - pad, yhi + pad]], cmap="Blues", cmin=1, norm=LogNorm())  # fmt: skip
            curve = cmp_.numbers.get(key, {})
            ax.plot(curve.get("depth_m", []), curve.get("mean_m", []), "r-", lw=2, label="mean")
            ax.plot(curve.get("depth_m", []), curve.get("median_m", []), "--", color="orange",
                    lw=1.5, label="median")  # fmt: skip
            ax.set_ylim(ylo - pad, yhi + pad)
            ax.legend(loc="upper left")
        ax.set_xlabel("depth z (m)")
        ax.set_ylabel(ylabel)
        ax.set_title(f"density of depth vs {ylabel.split(' (')[0]}", fontsize=10)
        paths[name] = save_figure(fig, out / f"{name}.png")
    return paths


def coreg_figures(result: Any, out_dir: PathLike) -> Dict[str, Path]:
    """The control points of a co-registration: ``matches.png`` (both images side by side,
    used matches green, rejected red) and ``residuals.png`` (reprojection residuals of the used
    control points, scaled)."""
    from .figures import _pyplot, save_figure

    plt = _pyplot()
    out = Path(out_dir)
    cp = result.control_points
    dev, ref = result.device_image, result.reference_image
    h = max(dev.shape[0], ref.shape[0])
    canvas = np.zeros((h, dev.shape[1] + ref.shape[1]), dtype=np.uint8)
    canvas[: dev.shape[0], : dev.shape[1]] = dev
    canvas[: ref.shape[0], dev.shape[1] :] = ref
    fig, ax = plt.subplots(figsize=(12, 12 * h / canvas.shape[1] + 0.6))
    ax.imshow(canvas, cmap="gray", interpolation="nearest")
    off = dev.shape[1]
    for mask, colour, lw in ((~cp.inliers, "red", 0.3), (cp.inliers, "lime", 0.4)):
        idx = np.flatnonzero(mask)
        if idx.size > 400:
            idx = idx[np.linspace(0, idx.size - 1, 400).astype(int)]
        for i in idx:
            ax.plot([cp.uv_device[i, 0], cp.uv_reference[i, 0] + off],
                    [cp.uv_device[i, 1], cp.uv_reference[i, 1]], "-", color=colour, lw=lw)  # fmt: skip
    ax.set_title(
        f"control points: {result.control_points_matched} matched, "
        f"{result.control_points_available} with a 3D point, {result.control_points_used} used "
        f"(green); device left, reference grid right", fontsize=10,
    )  # fmt: skip
    ax.axis("off")
    paths = {"matches": save_figure(fig, out / "matches.png")}
    from .coregistration import reprojection_residuals

    used = cp.inliers
    pts = cp.points_reference[used]
    fig, (a, b) = plt.subplots(1, 2, figsize=(11, 4.2))
    a.imshow(dev, cmap="gray", interpolation="nearest")
    if pts.shape[0]:
        import cv2

        t = result.t_device_reference
        k = result.intrinsics
        proj, _ = cv2.projectPoints(pts, cv2.Rodrigues(t[:3, :3])[0], t[:3, 3], k.matrix,
                                    np.asarray(k.distortion or []))  # fmt: skip
        proj = proj.reshape(-1, 2)
        r = cp.uv_device[used] - proj
        a.quiver(proj[:, 0], proj[:, 1], r[:, 0], r[:, 1], color="yellow", scale=0.05,
                 scale_units="xy", angles="xy", width=0.002)  # fmt: skip
        res = reprojection_residuals(pts, cp.uv_device[used], t, k)
        b.hist(res, bins=40, color="0.3")
    a.set_title("reprojection residuals (x20)", fontsize=10)
    a.axis("off")
    b.set_xlabel("reprojection error (px)")
    b.set_ylabel("control points")
    b.set_title(f"RMS {result.reprojection_error_px:.3f} px", fontsize=10)
    paths["residuals"] = save_figure(fig, out / "residuals.png")
    return paths
