"""The scanner: frames from a camera, a video or a folder, one stripe profile each, the stage."""

from __future__ import annotations

import dataclasses
import logging
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Dict, List, Optional, Tuple, Union

import numpy as np

from ...camera import Intrinsics, as_intrinsics
from ...errors import (
    DegenerateInputError,
    EndOfStream,
    FileFormatError,
    InvalidInputError,
    SensorError,
)
from ...io import PathLike
from ..base import SensorBase
from .geometry import triangulate
from .plane import LaserPlane
from .stripe import FrameRejected, StripeSettings, detect_stripe

__all__ = ["LaserLineCapture", "LaserScanResult", "StageMotion", "StripeProfile"]

log = logging.getLogger("rangefuse.capture")

IMAGE_SUFFIXES = (".png", ".jpg", ".jpeg", ".bmp", ".tif", ".tiff", ".pgm", ".ppm")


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
    of the stripe; ``centres`` (W,) float64 per column (NaN = none); ``stage_position_m``;
    ``confidence`` (W,) float64 in [0, 1] per column (``1 - best rival / the stripe``: 1 where
    nothing else line-like was in the column, 0 where no stripe; None for a profile read from
    elsewhere); ``rejected``: why the whole frame was rejected (``"motion_blur"``,
    ``"interlaced"``), else None.
    """

    index: int
    timestamp_ns: int
    stage_position_m: float
    points: np.ndarray
    pixels: np.ndarray
    centres: np.ndarray
    units: str = "m"
    confidence: Optional[np.ndarray] = None
    rejected: Optional[str] = None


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
        Fields of :class:`StripeSettings` (kept as arguments of their own).
    stripe : StripeSettings, optional
        Every other setting of the stripe detector (``bayer`` for raw colour frames,
        ``max_width_px``, ...); the four arguments above override its fields.
    min_columns : int
        A frame with fewer stripe columns counts as empty (logged, counted in
        :attr:`empty_frames`; its profile has no points). A motion-blurred or interlaced frame
        is empty too, and counted in :attr:`rejected_frames` by reason.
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
        window: int = 9,
        channel: Union[str, int] = "red",
        stripe: Optional[StripeSettings] = None,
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
        if stripe is not None and not isinstance(stripe, StripeSettings):
            raise InvalidInputError(
                f"`stripe` must be a StripeSettings, got {type(stripe).__name__}"
            )
        self.stripe = dataclasses.replace(
            stripe or StripeSettings(),
            method=method,
            min_peak=min_peak,
            window=window,
            channel=channel,
        )
        self.rejected_frames: Dict[str, int] = {}
        self.min_columns = int(min_columns)
        self.timeout_s = float(timeout_s)
        self._cap: Any = None
        self._files: Optional[List[Path]] = None
        self._next = 0
        self.empty_frames = 0
        self._t0 = 0

    def _open(self) -> None:
        import cv2

        self._next, self.empty_frames, self.rejected_frames = 0, 0, {}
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
        ts = time.monotonic_ns() - self._t0
        try:
            det = detect_stripe(img, settings=self.stripe)
        except FrameRejected as exc:
            self.empty_frames += 1
            self.rejected_frames[exc.reason] = self.rejected_frames.get(exc.reason, 0) + 1
            log.warning("%s: frame %d rejected: %s", self.name, k, exc)
            nan = np.full(img.shape[1], np.nan)
            return StripeProfile(k, ts, s, np.zeros((0, 3)), np.zeros((0, 2)), nan,
                                 confidence=np.zeros(nan.size), rejected=exc.reason)  # fmt: skip
        v = det.centres
        cols = np.flatnonzero(np.isfinite(v))
        if cols.size < self.min_columns:
            self.empty_frames += 1
            log.warning("%s: frame %d has no stripe (%d columns): no points", self.name, k,
                        cols.size)  # fmt: skip
            z = np.zeros((0, 3))
            return StripeProfile(k, ts, s, z, np.zeros((0, 2)), v, confidence=det.confidence)
        u = cols.astype(np.float64)
        x, keep = triangulate(u, v[cols], self.intrinsics, self.plane)
        pix = np.column_stack([u, v[cols]])[keep]
        return StripeProfile(k, ts, s, self.stage.to_scanner(x, s), pix, v,
                             confidence=det.confidence)  # fmt: skip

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
            "stripe": {k: v for k, v in dataclasses.asdict(self.stripe).items()},
        }
