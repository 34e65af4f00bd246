"""A laser line scanner: a camera, a laser line and a moving stage.

The chain (../shared/notes/sensor-facts.md, section 4):

1. **Frames** from OpenCV's ``VideoCapture`` (a camera index or a video file) or a folder of
   images (sorted by name).
2. **Stripe centre per image column**, sub-pixel: the column's background (its median, or a
   laser-off image) is subtracted, the peak found, and the centre taken as the centre of gravity
   of the intensity above a threshold (``method="cog"``) or the vertex of a parabola fitted to
   the log intensity, i.e. a Gaussian fit (``method="gaussian"``). Columns whose peak is below
   ``min_peak`` have no stripe and give NaN.
3. **Laser-plane calibration** from checkerboard views: each view's board pose by
   ``cv2.findChessboardCorners`` and ``cv2.solvePnP``; the stripe pixels on the board are
   intersected with the board's plane; a plane ``n . X = d`` is fitted to all of them
   (centroid and SVD, with outlier rejection), as Horus does
   (``src/horus/engine/calibration/laser_triangulation.py``). Views must differ in orientation.
4. **Ray-plane triangulation**: for the undistorted pixel, ``r = ((u - cx)/fx, (v - cy)/fy, 1)``
   and ``X = (d / (n . r)) r`` in the camera frame.
5. **Stage motion** gives the third axis: a fixed step or positions read from a file, along a
   direction ``v`` of the camera frame; the scanner frame is the camera frame at stage position
   0, so a point X seen at position s is ``X + s v`` when the sensor moves (``X - s v`` when the
   object moves).
"""

from __future__ import annotations

import logging
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Dict, List, Optional, Sequence, Tuple, Union

import numpy as np

from ..camera import Intrinsics, as_intrinsics
from ..errors import (
    DegenerateInputError,
    EndOfStream,
    FileFormatError,
    InvalidInputError,
    SensorError,
)
from ..io import PathLike
from .base import SensorBase

__all__ = [
    "LaserLineCapture",
    "LaserPlane",
    "LaserPlaneCalibration",
    "LaserScanResult",
    "RangeGrid",
    "StageMotion",
    "StripeProfile",
    "calibrate_laser_plane",
    "fit_plane",
    "pixel_rays",
    "read_range_grid",
    "stripe_centres",
    "triangulate",
]

log = logging.getLogger("rangefuse.capture")

IMAGE_SUFFIXES = (".png", ".jpg", ".jpeg", ".bmp", ".tif", ".tiff", ".pgm", ".ppm")


@dataclass(frozen=True)
class LaserPlane:
    """The laser's plane in the camera frame: points X with ``normal . X = d`` (metres).

    ``normal`` is a unit (3,) float64 vector oriented so that ``d >= 0``.
    """

    normal: np.ndarray
    d: float

    def __post_init__(self) -> None:
        n = np.asarray(self.normal, dtype=np.float64).reshape(-1)
        if n.shape != (3,) or not np.all(np.isfinite(n)) or np.linalg.norm(n) < 1e-12:
            raise InvalidInputError(f"`normal` must be a finite non-zero 3-vector, got {n}")
        d = float(self.d)
        if not np.isfinite(d):
            raise InvalidInputError(f"`d` must be finite, got {d}")
        scale = np.linalg.norm(n)
        n, d = n / scale, d / scale
        if d < 0:
            n, d = -n, -d
        object.__setattr__(self, "normal", n)
        object.__setattr__(self, "d", d)

    @classmethod
    def through(cls, point: Sequence[float], normal: Sequence[float]) -> "LaserPlane":
        """The plane through ``point`` with ``normal`` (camera frame, metres)."""
        n = np.asarray(normal, dtype=np.float64)
        return cls(n, float(n @ np.asarray(point, dtype=np.float64)))

    def distance(self, points: np.ndarray) -> np.ndarray:
        """Signed distances of (N, 3) points to the plane, metres."""
        return np.asarray(points, dtype=np.float64) @ self.normal - self.d

    def angle_deg(self, other: "LaserPlane") -> float:
        """The angle between the two planes' normals, degrees."""
        c = abs(float(self.normal @ other.normal))
        return float(np.degrees(np.arccos(min(1.0, c))))

    def to_dict(self) -> Dict[str, Any]:
        """``{"normal": [3], "d_m": float}``."""
        return {"normal": self.normal.tolist(), "d_m": self.d}

    @classmethod
    def from_dict(cls, d: Dict[str, Any]) -> "LaserPlane":
        """The inverse of :meth:`to_dict`."""
        try:
            return cls(np.asarray(d["normal"], dtype=np.float64), float(d["d_m"]))
        except (KeyError, TypeError, ValueError) as exc:
            raise InvalidInputError(f"a laser plane needs `normal` and `d_m`: {exc}") from exc


# --- stripe centres ---------------------------------------------------------------------------
def _to_gray(image: np.ndarray, channel: Union[str, int]) -> np.ndarray:
    a = np.asarray(image)
    if a.ndim == 2:
        return a.astype(np.float64)
    if a.ndim != 3 or a.shape[2] not in (3, 4):
        raise InvalidInputError(f"`image` must be (H, W) or (H, W, 3), got shape {a.shape}")
    if channel == "gray":
        return a[..., :3].astype(np.float64).mean(axis=2)
    # OpenCV images are BGR: red is channel 2 (a red laser, as Horus segments the red channel).
    idx = (
        {"red": 2, "green": 1, "blue": 0}.get(channel, channel)
        if isinstance(channel, str)
        else channel
    )
    if not isinstance(idx, int) or not (0 <= idx < a.shape[2]):
        raise InvalidInputError(
            f"`channel` must be red/green/blue/gray or an index, got {channel!r}"
        )
    return a[..., idx].astype(np.float64)


def stripe_centres(
    image: np.ndarray,
    *,
    background: Optional[np.ndarray] = None,
    method: str = "gaussian",
    min_peak: float = 20.0,
    window: int = 7,
    rel_threshold: float = 0.15,
    channel: Union[str, int] = "red",
) -> np.ndarray:
    """The laser stripe's row in each column, sub-pixel.

    Parameters
    ----------
    image : ndarray, (H, W) or (H, W, 3) (BGR), any numeric dtype
        A frame with the laser on; the stripe runs across the columns.
    background : ndarray, optional
        The same view with the laser off: subtracted (as Horus does). Without it each column's
        median is subtracted.
    method : {"gaussian", "cog"}
        Gaussian fit (a weighted least-squares parabola on the log intensity of the pixels above
        the threshold, refined by Gauss-Newton least squares on the intensities over the whole
        window) or the centre of gravity of the intensity above the threshold.
    min_peak : float
        Columns whose background-subtracted peak is below this have no stripe (NaN).
    window : int
        Half-height of the window around the peak, pixels (it must hold the stripe's profile).
    rel_threshold : float
        Pixels below ``rel_threshold * peak`` are left out (0 < rel_threshold < 1).
    channel : {"red", "green", "blue", "gray"} or int
        For colour images.

    Returns
    -------
    ndarray, (W,) float64
        The stripe centre's row (pixel centres at integers), NaN where there is no stripe.
    """
    if method not in ("gaussian", "cog"):
        raise InvalidInputError(f"`method` must be 'gaussian' or 'cog', got {method!r}")
    if not (0.0 < rel_threshold < 1.0):
        raise InvalidInputError(f"`rel_threshold` must be in (0, 1), got {rel_threshold}")
    if isinstance(window, bool) or not isinstance(window, (int, np.integer)) or window < 1:
        raise InvalidInputError(f"`window` must be an int >= 1, got {window!r}")
    if not (np.isfinite(min_peak) and min_peak > 0):
        raise InvalidInputError(f"`min_peak` must be > 0, got {min_peak}")
    img = _to_gray(image, channel)
    if background is not None:
        bg = _to_gray(background, channel)
        if bg.shape != img.shape:
            raise InvalidInputError(
                f"`background` must have the image's shape {img.shape}, got {bg.shape}"
            )
        img = img - bg
    else:
        img = img - np.median(img, axis=0, keepdims=True)
    h, w = img.shape
    cols = np.arange(w)
    peak_row = np.argmax(img, axis=0)
    peak = img[peak_row, cols]
    win = int(window)
    rows = peak_row[None, :] + np.arange(-win, win + 1)[:, None]  # (2win+1, W)
    inside = (rows >= 0) & (rows < h)
    vals = np.where(inside, img[np.clip(rows, 0, h - 1), cols[None, :]], 0.0)
    thr = rel_threshold * peak
    use = inside & (vals > thr[None, :])
    rf = rows.astype(np.float64)
    if method == "cog":
        wgt = np.where(use, vals - thr[None, :], 0.0)
        s = wgt.sum(axis=0)
        with np.errstate(invalid="ignore", divide="ignore"):
            centre = (wgt * rf).sum(axis=0) / s
        ok = s > 0
    else:
        # ln I = a v^2 + b v + c around the peak; weights I^2 (var(ln I) ~ sigma^2 / I^2).
        x = rf - peak_row[None, :]  # centred for conditioning
        with np.errstate(divide="ignore", invalid="ignore"):
            y = np.where(use, np.log(np.where(use, vals, 1.0)), 0.0)
        wgt = np.where(use, vals**2, 0.0)
        s0, s1, s2 = wgt.sum(0), (wgt * x).sum(0), (wgt * x**2).sum(0)
        s3, s4 = (wgt * x**3).sum(0), (wgt * x**4).sum(0)
        t0, t1, t2 = (wgt * y).sum(0), (wgt * x * y).sum(0), (wgt * x**2 * y).sum(0)
        m = np.stack(
            [np.stack([s4, s3, s2], -1), np.stack([s3, s2, s1], -1), np.stack([s2, s1, s0], -1)],
            -2,
        )  # (W, 3, 3)
        rhs = np.stack([t2, t1, t0], -1)
        npts = use.sum(0)
        good = npts >= 3
        det = np.linalg.det(m)
        good &= np.abs(det) > 1e-12 * np.maximum(1.0, np.abs(s0) ** 3)
        coef = np.zeros((w, 3))
        if np.any(good):
            coef[good] = np.linalg.solve(m[good], rhs[good][..., None])[..., 0]
        a, b = coef[:, 0], coef[:, 1]
        good &= a < 0
        with np.errstate(invalid="ignore", divide="ignore"):
            off = -b / (2 * a)
        good &= np.abs(off) <= win
        # Refine by least squares on the intensities themselves (the maximum-likelihood fit
        # under Gaussian pixel noise), a few Gauss-Newton steps from the log-parabola's vertex:
        # I = A exp(-(x - c)^2 / (2 s^2)) over the whole window.
        with np.errstate(invalid="ignore", divide="ignore", over="ignore"):
            s2 = np.where(good, -1.0 / (2.0 * a), 1.0)
            c = np.where(good, off, 0.0)
            amp = np.where(good, np.exp(coef[:, 2] - b**2 / (4 * a)), 1.0)
            sw = np.where(inside, 1.0, 0.0)
            for _ in range(4):
                sd = np.sqrt(np.maximum(s2, 1e-6))
                dx = x - c[None, :]
                g = np.exp(-(dx**2) / (2 * sd[None, :] ** 2))
                r = (vals - amp[None, :] * g) * sw
                ja = g * sw
                jc = amp[None, :] * g * dx / sd[None, :] ** 2 * sw
                js = amp[None, :] * g * dx**2 / sd[None, :] ** 3 * sw
                jj = np.stack([ja, jc, js], -1)  # (rows, W, 3)
                h_ = np.einsum("rwi,rwj->wij", jj, jj)
                gr = np.einsum("rwi,rw->wi", jj, r)
                solvable = good & (np.abs(np.linalg.det(h_)) > 1e-12)
                step = np.zeros((w, 3))
                if np.any(solvable):
                    step[solvable] = np.linalg.solve(h_[solvable], gr[solvable][..., None])[..., 0]
                amp = amp + step[:, 0]
                c = c + step[:, 1]
                sd = sd + step[:, 2]
                s2 = sd**2
            refined = good & np.isfinite(c) & (np.abs(c) <= win) & (amp > 0)
        centre = peak_row + np.where(refined, c, off)
        ok = good
    ok &= peak >= min_peak
    return np.where(ok, centre, np.nan)


# --- geometry --------------------------------------------------------------------------------
def pixel_rays(u: np.ndarray, v: np.ndarray, intrinsics: Intrinsics) -> np.ndarray:
    """Rays ``((x_n, y_n, 1))`` of pixels (u, v) after undistortion, (N, 3) float64."""
    k = as_intrinsics(intrinsics)
    uv = np.column_stack([np.asarray(u, np.float64).ravel(), np.asarray(v, np.float64).ravel()])
    if k.distortion:
        import cv2

        xy = cv2.undistortPoints(uv.reshape(-1, 1, 2), k.matrix, np.asarray(k.distortion))
        xy = xy.reshape(-1, 2)
    else:
        xy = np.column_stack([(uv[:, 0] - k.cx) / k.fx, (uv[:, 1] - k.cy) / k.fy])
    return np.column_stack([xy, np.ones(len(xy))])


def triangulate(
    u: np.ndarray, v: np.ndarray, intrinsics: Intrinsics, plane: LaserPlane
) -> Tuple[np.ndarray, np.ndarray]:
    """Intersect the pixels' rays with the laser plane.

    Parameters
    ----------
    u, v : ndarray, (N,)
        Pixel column and row (sub-pixel).
    intrinsics : Intrinsics
        Of the laser camera (its distortion is undone).
    plane : LaserPlane

    Returns
    -------
    points : ndarray, (N', 3) float64
        Camera frame, metres, in front of the camera.
    keep : ndarray, (N,) bool
        Which pixels gave a point (rays not parallel to the plane, depth > 0).
    """
    r = pixel_rays(u, v, intrinsics)
    nr = r @ plane.normal
    with np.errstate(divide="ignore", invalid="ignore"):
        t = plane.d / nr
    keep = np.isfinite(t) & (np.abs(nr) > 1e-9) & (t > 0)
    return r[keep] * t[keep, None], keep


def fit_plane(
    points: np.ndarray, *, iterations: int = 3, reject_sigma: float = 3.0
) -> Tuple[LaserPlane, np.ndarray]:
    """Least-squares plane through (N, 3) points (centroid + SVD), refitted ``iterations`` times
    without the points farther than ``reject_sigma`` robust sigmas (1.4826 x MAD).

    Returns ``(plane, inlier mask (N,) bool)``; :class:`DegenerateInputError` for fewer than 3
    points or (nearly) collinear ones.
    """
    p = np.asarray(points, dtype=np.float64)
    if p.ndim != 2 or p.shape[1] != 3:
        raise InvalidInputError(f"`points` must have shape (N, 3), got {p.shape}")
    keep = np.all(np.isfinite(p), axis=1)
    if keep.sum() < 3:
        raise DegenerateInputError(f"`points`: a plane needs >= 3 finite points, got {keep.sum()}")
    plane = None
    for _ in range(max(1, iterations) + 1):
        q = p[keep]
        c = q.mean(axis=0)
        _, s, vt = np.linalg.svd(q - c, full_matrices=False)
        if s[1] < 1e-6 * max(s[0], 1e-300):
            raise DegenerateInputError(
                "`points` are (nearly) collinear: the plane is undetermined (use board poses "
                "that differ in orientation or distance)"
            )
        n = vt[2]
        plane = LaserPlane(n, float(n @ c))
        dist = np.abs(plane.distance(p))
        mad = np.median(dist[keep])
        sigma = max(1.4826 * mad, 1e-12)
        new = np.all(np.isfinite(p), axis=1) & (dist <= reject_sigma * sigma)
        if new.sum() < 3 or np.array_equal(new, keep):
            break
        keep = new
    assert plane is not None
    return plane, keep


@dataclass(frozen=True)
class LaserPlaneCalibration:
    """Result of :func:`calibrate_laser_plane`.

    ``plane`` (camera frame), ``rms_m`` (RMS distance of the inlier points to it), ``points``
    (N, 3) the board-plane points used, ``inliers`` (N,) bool, ``views_used`` (indices),
    ``board_poses`` (list of (4, 4) t_camera_board).
    """

    plane: LaserPlane
    rms_m: float
    points: np.ndarray
    inliers: np.ndarray
    views_used: List[int]
    board_poses: List[np.ndarray]

    def to_dict(self) -> Dict[str, Any]:
        """JSON form (the plane, rms, counts)."""
        return {
            "laser_plane": self.plane.to_dict(),
            "rms_m": self.rms_m,
            "n_points": int(self.inliers.sum()),
            "views_used": list(self.views_used),
        }


def calibrate_laser_plane(
    views: Sequence[Tuple[np.ndarray, np.ndarray]],
    intrinsics: Intrinsics,
    *,
    pattern_size: Tuple[int, int] = (9, 6),
    square_size_m: float = 0.025,
    method: str = "gaussian",
    min_peak: float = 20.0,
) -> LaserPlaneCalibration:
    """Calibrate the laser plane from checkerboard views.

    Parameters
    ----------
    views : sequence of (board_image, laser_image)
        Each pair is one board pose: the board with the laser off (its pose) and with the laser
        on (the stripe across it). Images (H, W) or (H, W, 3) uint8.
    intrinsics : Intrinsics
        The camera's (e.g. from :func:`rangefuse.capture.calibration.calibrate_camera`).
    pattern_size : (columns, rows)
        Inner corners of the board.
    square_size_m : float
    method, min_peak
        As :func:`stripe_centres`.

    Returns
    -------
    LaserPlaneCalibration

    Raises
    ------
    DegenerateInputError
        Fewer than two usable views, or all their stripe points on one line (the board poses
        did not differ in orientation).
    """
    import cv2

    from .calibration import board_points, find_chessboard

    k = as_intrinsics(intrinsics)
    obj = board_points(pattern_size, square_size_m)
    dist = np.asarray(k.distortion if k.distortion else np.zeros(5))
    pts: List[np.ndarray] = []
    used: List[int] = []
    poses: List[np.ndarray] = []
    for i, (board_img, laser_img) in enumerate(views):
        corners = find_chessboard(board_img, pattern_size)
        if corners is None:
            log.warning("laser-plane calibration: no %s board in view %d: skipped", pattern_size, i)
            continue
        ok, rvec, tvec = cv2.solvePnP(obj, corners, k.matrix, dist)
        if not ok:
            continue
        rot, _ = cv2.Rodrigues(rvec)
        t_cb = np.eye(4)
        t_cb[:3, :3], t_cb[:3, 3] = rot, tvec.ravel()
        board = LaserPlane.through(tvec.ravel(), rot[:, 2])
        v = stripe_centres(laser_img, background=board_img, method=method, min_peak=min_peak)
        u = np.flatnonzero(np.isfinite(v)).astype(np.float64)
        vv = v[np.isfinite(v)]
        # Only the stripe on the board: inside the hull of the outer corners.
        hull = cv2.convexHull(corners.reshape(-1, 2).astype(np.float32))
        inside = np.array(
            [cv2.pointPolygonTest(hull, (float(a), float(b)), False) > 0 for a, b in zip(u, vv)],
            dtype=bool,
        )
        if inside.sum() < 10:
            log.warning("laser-plane calibration: view %d has %d stripe pixels on the board", i,
                        int(inside.sum()))  # fmt: skip
            continue
        x, _ = triangulate(u[inside], vv[inside], k, board)
        pts.append(x)
        used.append(i)
        poses.append(t_cb)
    if len(used) < 2:
        raise DegenerateInputError(
            f"`views`: the laser plane needs >= 2 usable board views, got {len(used)}"
        )
    allp = np.vstack(pts)
    # Each view gives one line; the lines must be told apart from their own noise, otherwise
    # the tilt of the plane about them is left to the noise (the same pose twice, or poses
    # whose stripes fall on one line).
    line_rms = []
    for x in pts:
        _, sv, _ = np.linalg.svd(x - x.mean(axis=0), full_matrices=False)
        line_rms.append(float(np.hypot(sv[1], sv[2]) / np.sqrt(len(x))))
    _, sv, _ = np.linalg.svd(allp - allp.mean(axis=0), full_matrices=False)
    spread = float(sv[1] / np.sqrt(len(allp)))
    if spread < 10.0 * float(np.median(line_rms)):
        raise DegenerateInputError(
            f"`views`: the stripe lines of the {len(used)} views are (nearly) collinear "
            f"(spread {spread * 1e3:.3f} mm vs line noise {np.median(line_rms) * 1e3:.3f} mm): "
            "use board poses that differ in orientation or distance"
        )
    plane, inl = fit_plane(allp)
    rms = float(np.sqrt(np.mean(plane.distance(allp[inl]) ** 2)))
    return LaserPlaneCalibration(plane, rms, allp, inl, used, poses)


# --- stage -------------------------------------------------------------------------------------
@dataclass(frozen=True)
class StageMotion:
    """How the stage moves between frames.

    Parameters
    ----------
    direction : (3,) array
        Unit direction of the motion in the camera frame (normalised here).
    step_m : float, optional
        Fixed step between frames, metres.
    positions_m : (K,) array, optional
        The position at each frame (e.g. from an encoder log); overrides ``step_m``.
    moving : {"sensor", "object"}
        Which of the two the stage carries.
    """

    direction: Tuple[float, float, float] = (0.0, 1.0, 0.0)
    step_m: Optional[float] = None
    positions_m: Optional[np.ndarray] = None
    moving: str = "sensor"

    def __post_init__(self) -> None:
        d = np.asarray(self.direction, dtype=np.float64)
        if d.shape != (3,) or not np.all(np.isfinite(d)) or np.linalg.norm(d) < 1e-12:
            raise InvalidInputError(f"`direction` must be a finite non-zero 3-vector, got {d}")
        object.__setattr__(self, "direction", tuple(d / np.linalg.norm(d)))
        if self.moving not in ("sensor", "object"):
            raise InvalidInputError(f"`moving` must be 'sensor' or 'object', got {self.moving!r}")
        if self.positions_m is not None:
            p = np.asarray(self.positions_m, dtype=np.float64).ravel()
            if p.size == 0 or not np.all(np.isfinite(p)):
                raise InvalidInputError("`positions_m` must be a non-empty finite array")
            object.__setattr__(self, "positions_m", p)
        elif self.step_m is None or not (np.isfinite(self.step_m) and self.step_m != 0):
            raise InvalidInputError("give `step_m` (finite, non-zero) or `positions_m`")

    @classmethod
    def from_file(cls, path: PathLike, **kw: Any) -> "StageMotion":
        """Positions from a text file: one number per line (metres) or CSV/whitespace rows
        whose last column is the position; ``#`` comments and a header line are skipped."""
        p = Path(path)
        try:
            lines = p.read_text(encoding="utf-8").splitlines()
        except OSError as exc:
            raise FileFormatError(f"{p}: cannot be read ({exc.strerror})") from exc
        vals = []
        for k, line in enumerate(lines, 1):
            s = line.split("#", 1)[0].strip()
            if not s:
                continue
            last = s.replace(",", " ").split()[-1]
            try:
                vals.append(float(last))
            except ValueError:
                if not vals and k <= 1:
                    continue  # a header
                raise FileFormatError(f"{p}:{k}: not a number: {last!r}") from None
        if not vals:
            raise FileFormatError(f"{p}: no stage positions")
        return cls(positions_m=np.asarray(vals), **kw)

    def position(self, k: int) -> float:
        """The stage position at frame ``k``, metres; :class:`EndOfStream` past the file's end."""
        if self.positions_m is not None:
            if k >= self.positions_m.size:
                raise EndOfStream(f"the stage file has {self.positions_m.size} positions")
            return float(self.positions_m[k])
        assert self.step_m is not None
        return k * float(self.step_m)

    def to_scanner(self, points: np.ndarray, s: float) -> np.ndarray:
        """Camera-frame points seen at position ``s`` into the scanner frame."""
        sign = 1.0 if self.moving == "sensor" else -1.0
        return points + sign * s * np.asarray(self.direction)


# --- the sensor ---------------------------------------------------------------------------------
@dataclass(frozen=True)
class StripeProfile:
    """One frame of a laser line scan.

    ``points`` (M, 3) float64 in the scanner frame (metres); ``pixels`` (M, 2) float64 (u, v)
    of the stripe; ``centres`` (W,) float64 per column (NaN = none); ``stage_position_m``.
    """

    index: int
    timestamp_ns: int
    stage_position_m: float
    points: np.ndarray
    pixels: np.ndarray
    centres: np.ndarray
    units: str = "m"


@dataclass(frozen=True)
class LaserScanResult:
    """A whole scan: ``points`` (N, 3) scanner frame metres, ``profile`` (N,) int32 frame of
    each point, ``stage_positions_m`` (K,), ``frames`` read, ``empty_frames`` (no stripe)."""

    points: np.ndarray
    profile: np.ndarray
    stage_positions_m: np.ndarray
    frames: int
    empty_frames: int


class LaserLineCapture(SensorBase):
    """A camera-plus-laser-line scanner on a stage, as a :class:`Sensor` of laser profiles.

    Parameters
    ----------
    source : int, path
        A camera index, a video file, or a folder of images (sorted by name).
    intrinsics : Intrinsics
        Of the camera.
    plane : LaserPlane
        The calibrated laser plane (camera frame).
    stage : StageMotion
    method, min_peak, window, channel
        As :func:`stripe_centres`.
    min_columns : int
        A frame with fewer stripe columns counts as empty (logged, counted in
        :attr:`empty_frames`; its profile has no points).
    timeout_s : float
        A live camera that delivers no frame for this long raises :class:`SensorError`.
    """

    name = "laser-line"
    kind = "laser_line"

    def __init__(
        self,
        source: Union[int, PathLike],
        intrinsics: Intrinsics,
        plane: LaserPlane,
        stage: StageMotion,
        *,
        method: str = "gaussian",
        min_peak: float = 20.0,
        window: int = 7,
        channel: Union[str, int] = "red",
        min_columns: int = 10,
        timeout_s: float = 2.0,
    ) -> None:
        super().__init__()
        self.source = source
        self.intrinsics = as_intrinsics(intrinsics)
        if not isinstance(plane, LaserPlane):
            raise InvalidInputError(f"`plane` must be a LaserPlane, got {type(plane).__name__}")
        if not isinstance(stage, StageMotion):
            raise InvalidInputError(f"`stage` must be a StageMotion, got {type(stage).__name__}")
        self.plane, self.stage = plane, stage
        self.method, self.min_peak, self.window, self.channel = method, min_peak, window, channel
        stripe_centres(np.zeros((3, 3)), method=method, min_peak=min_peak, window=window)
        self.min_columns = int(min_columns)
        self.timeout_s = float(timeout_s)
        self._cap: Any = None
        self._files: Optional[List[Path]] = None
        self._next = 0
        self.empty_frames = 0
        self._t0 = 0

    def _open(self) -> None:
        import cv2

        self._next, self.empty_frames = 0, 0
        self._t0 = time.monotonic_ns()
        src = self.source
        if not isinstance(src, (int, np.integer)) and Path(src).is_dir():
            files = sorted(p for p in Path(src).iterdir() if p.suffix.lower() in IMAGE_SUFFIXES)
            if not files:
                raise SensorError(
                    f"{src}: the folder holds no images ({', '.join(IMAGE_SUFFIXES)})"
                )
            self._files = files
            return
        if not isinstance(src, (int, np.integer)) and not Path(src).exists():
            raise SensorError(f"{src}: no such video file or folder")
        cap = cv2.VideoCapture(int(src) if isinstance(src, (int, np.integer)) else str(src))
        if not cap.isOpened():
            cap.release()
            raise SensorError(f"OpenCV cannot open {src!r} (no camera with that index, or an "
                              "unreadable video)")  # fmt: skip
        self._cap = cap

    def _close(self) -> None:
        if self._cap is not None:
            self._cap.release()
            self._cap = None
        self._files = None

    def _grab(self) -> np.ndarray:
        import cv2

        if self._files is not None:
            if self._next >= len(self._files):
                raise EndOfStream(f"`{self.name}`: all {len(self._files)} images read")
            img = cv2.imread(str(self._files[self._next]), cv2.IMREAD_UNCHANGED)
            if img is None:
                raise SensorError(f"{self._files[self._next]}: not a readable image")
            return img
        deadline = time.monotonic() + self.timeout_s
        while True:
            ok, img = self._cap.read()
            if ok and img is not None:
                return img
            if not isinstance(self.source, (int, np.integer)):
                raise EndOfStream(f"`{self.name}`: end of the video after {self._next} frames")
            if time.monotonic() > deadline:
                raise SensorError(f"camera {self.source} delivered no frame in {self.timeout_s} s")

    def _read(self) -> StripeProfile:
        k = self._next
        s = self.stage.position(k)
        img = self._grab()
        self._next += 1
        v = stripe_centres(img, method=self.method, min_peak=self.min_peak, window=self.window,
                           channel=self.channel)  # fmt: skip
        cols = np.flatnonzero(np.isfinite(v))
        ts = time.monotonic_ns() - self._t0
        if cols.size < self.min_columns:
            self.empty_frames += 1
            log.warning("%s: frame %d has no stripe (%d columns): no points", self.name, k,
                        cols.size)  # fmt: skip
            z = np.zeros((0, 3))
            return StripeProfile(k, ts, s, z, np.zeros((0, 2)), v)
        u = cols.astype(np.float64)
        x, keep = triangulate(u, v[cols], self.intrinsics, self.plane)
        pix = np.column_stack([u, v[cols]])[keep]
        return StripeProfile(k, ts, s, self.stage.to_scanner(x, s), pix, v)

    def scan(self, max_frames: Optional[int] = None) -> LaserScanResult:
        """Read every frame (or ``max_frames``) into one point cloud.

        Raises
        ------
        DegenerateInputError
            No frame had a stripe (wrong exposure, laser off, wrong channel).
        """
        pts, prof, pos = [], [], []
        opened = not self.is_open
        self.open()
        try:
            while max_frames is None or len(pos) < max_frames:
                try:
                    p = self.read()
                except EndOfStream:
                    break
                pts.append(p.points)
                prof.append(np.full(len(p.points), p.index, np.int32))
                pos.append(p.stage_position_m)
        finally:
            if opened:
                self.close()
        n = len(pos)
        if n == 0 or sum(len(a) for a in pts) == 0:
            raise DegenerateInputError(
                f"`source` {self.source!r}: no laser stripe found in any of {n} frames "
                f"(min_peak {self.min_peak}, channel {self.channel!r})"
            )
        return LaserScanResult(np.vstack(pts), np.concatenate(prof), np.asarray(pos), n,
                               self.empty_frames)  # fmt: skip

    def info(self) -> Dict[str, Any]:
        """Model, source, the calibration (intrinsics, plane, stage)."""
        st = self.stage
        return {
            "model": "laser line scanner",
            "serial": None,
            "source": str(self.source),
            "calibration": {
                "intrinsics": self.intrinsics.to_dict(),
                "laser_plane": self.plane.to_dict(),
                "stage": {
                    "direction": list(st.direction),
                    "step_m": st.step_m,
                    "positions_m": None if st.positions_m is None else st.positions_m.tolist(),
                    "moving": st.moving,
                },
            },
            "stripe": {"method": self.method, "min_peak": self.min_peak, "window": self.window},
        }


# --- organized range grids (Cyberware / Stanford scans) ----------------------------------------
@dataclass(frozen=True)
class RangeGrid:
    """An organized range scan: ``points`` (N, 3) float64, ``index`` (rows, cols) int64 (the
    point at each grid cell, -1 where the scanner had no return), and the file's ``obj_info``
    (the scanner's metadata, e.g. ``echo_lgincr``: the stage step)."""

    points: np.ndarray
    index: np.ndarray
    obj_info: Dict[str, str]

    @property
    def valid(self) -> np.ndarray:
        """(rows, cols) bool: cells with a point."""
        return self.index >= 0

    def grid_points(self) -> np.ndarray:
        """(rows, cols, 3) float64, NaN in empty cells."""
        out = np.full(self.index.shape + (3,), np.nan)
        ok = self.valid
        out[ok] = self.points[self.index[ok]]
        return out


def read_range_grid(path: PathLike) -> RangeGrid:
    """Read an ASCII PLY range image with an ``element range_grid`` (the Stanford 3D Scanning
    Repository's Cyberware scans: ``obj_info num_cols/num_rows``, one list of 0 or 1 vertex
    indices per cell, row-major).

    Raises
    ------
    FileFormatError
        Not an ASCII PLY, no range grid, a grid of the wrong size, an index out of range.
    """
    p = Path(path)
    try:
        text = p.read_text(encoding="latin-1")
    except OSError as exc:
        raise FileFormatError(f"{p}: cannot be read ({exc.strerror})") from exc
    head, sep, body = text.partition("end_header\n")
    if not sep or not head.startswith("ply"):
        raise FileFormatError(f"{p}: not a PLY file")
    info: Dict[str, str] = {}
    n_vert = n_grid = None
    vprops: List[str] = []
    cur = None
    for line in head.splitlines():
        w = line.split()
        if not w:
            continue
        if w[0] == "format" and w[1:2] != ["ascii"]:
            raise FileFormatError(f"{p}: only ASCII range-grid PLYs are read, got {w[1:2]}")
        if w[0] == "obj_info" and len(w) >= 3:
            info[w[1]] = " ".join(w[2:])
        elif w[0] == "element":
            cur = w[1]
            if cur == "vertex":
                n_vert = int(w[2])
            elif cur == "range_grid":
                n_grid = int(w[2])
        elif w[0] == "property" and cur == "vertex":
            vprops.append(w[-1])
    if n_vert is None or n_grid is None:
        raise FileFormatError(f"{p}: no `vertex` and `range_grid` elements: not a range image")
    try:
        cols, rows = int(info["num_cols"]), int(info["num_rows"])
    except (KeyError, ValueError) as exc:
        raise FileFormatError(f"{p}: no obj_info num_cols/num_rows") from exc
    if cols * rows != n_grid:
        raise FileFormatError(f"{p}: range_grid has {n_grid} cells, num_cols x num_rows = "
                              f"{cols * rows}")  # fmt: skip
    lines = body.splitlines()
    if len(lines) < n_vert + n_grid:
        raise FileFormatError(f"{p}: truncated: {len(lines)} of {n_vert + n_grid} data lines")
    try:
        xyz = [vprops.index(c) for c in ("x", "y", "z")]
        vert = np.array(" ".join(lines[:n_vert]).split(), dtype=np.float64)
        vert = vert.reshape(n_vert, len(vprops))[:, xyz]
    except ValueError as exc:
        raise FileFormatError(f"{p}: bad vertex data ({exc})") from exc
    index = np.full(n_grid, -1, dtype=np.int64)
    for k, line in enumerate(lines[n_vert : n_vert + n_grid]):
        if line[:1] != "0":
            w = line.split()
            if len(w) >= 2 and w[0] != "0":
                index[k] = int(w[1])
    if index.max(initial=-1) >= n_vert:
        raise FileFormatError(f"{p}: the range grid refers to a vertex that does not exist")
    return RangeGrid(vert, index.reshape(rows, cols), info)
