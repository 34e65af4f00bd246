"""Recordings: write a sensor's frames to a folder as they come, replay them as a Sensor, and
read libfreenect's fakenect recordings and the TUM RGB-D format.

A rangefuse recording is a folder::

    device.json        the sensor's info(): model, serial and, for a Kinect, bcdDevice, the
                       zero-plane block and constant shift in fakenect's layout
                       (``reg_info.zero_plane_info``, ``const_shift``), intrinsics
    calibration.json   optional: a calibration (rangefuse.capture.calibration JSON)
    index.jsonl        one JSON object per frame, appended after the frame's files are written
    depth/000000.png   depth in millimetres, 16-bit PNG (0 = no reading)
    raw/000000.png     the raw 11-bit disparity, 16-bit PNG (Kinect)
    rgb/000000.png     colour, 8-bit PNG
    ir/000000.png      the Kinect's IR image, 16-bit PNG (when streaming IR)
    profiles/000000.npy  laser profiles: (M, 3) float64 points in the scanner frame

A frame's files are written under temporary names, its index line is appended, flushed and
fsync'ed, and only then are the files renamed into place (Ctrl-C held back over those steps),
so a recording cut by a crash or an unplugged cable is readable up to its last whole frame and
holds no frame file its index does not list: a torn last index line is ignored (and counted),
and a frame whose files are missing or damaged later is dropped with a log line (or raises,
``on_missing="error"``). ``report.json`` (written by ``rangefuse capture`` when the recording
ends, Ctrl-C included) says the recording is finished; a writer removes it first.

fakenect (libfreenect's ``fakenect/record.c`` and ``fakenect/fakenect.c``): ``INDEX.txt``
lists ``d-<wallclock>-<timestamp>.pgm`` (raw 11-bit depth, a ``P5 640 480 65535`` header and then
**little-endian** uint16, against the PGM rule), ``r-...ppm`` (RGB) and ``a-...dump``
(accelerometer) files; an optional ``device.json`` holds the registration and zero-plane data.

TUM RGB-D (Sturm et al.): ``rgb.txt`` and ``depth.txt`` list ``timestamp filename`` lines
(``#`` comments); depth PNGs are uint16 with depth_m = value / 5000.
"""

from __future__ import annotations

import contextlib
import json
import logging
import os
import re
import secrets
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Dict, List, Optional

import numpy as np

from ..camera import Intrinsics
from ..errors import EndOfStream, FileFormatError, InvalidInputError
from ..io import (
    PathLike,
    deferred_interrupt,
    read_json,
    remove_stale_temporaries,
)
from .base import SensorBase

__all__ = [
    "FakenectReplay",
    "RecordedFrame",
    "Recording",
    "RecordingWriter",
    "ReplaySensor",
    "TumReplay",
    "read_fakenect_depth",
    "read_pnm",
    "record",
]

log = logging.getLogger("rangefuse.capture")

INDEX = "index.jsonl"
DEVICE = "device.json"
CALIBRATION = "calibration.json"
REPORT = "report.json"
#: The per-frame folders of a recording and the frame files' names in them.
FRAME_DIRS = ("depth", "raw", "rgb", "ir", "profiles")
_FRAME_FILE = re.compile(r"^\d{6}\.(png|npy)$")


@dataclass(frozen=True)
class RecordedFrame:
    """An RGB-D frame read back from a recording (rangefuse, fakenect or TUM).

    Attributes
    ----------
    index : int
        0, 1, ... in replay order (frames dropped as damaged are skipped, not renumbered).
    timestamp_ns : int
        As recorded (rangefuse: the sensor's; fakenect: the wall clock; TUM: the file's).
    depth_mm : ndarray, (H, W) uint16
        Millimetres, 0 = no reading.
    rgb : ndarray, (H, W, 3) uint8 or None
    depth_raw : ndarray, (H, W) uint16 or None
        Raw disparity when the source has it.
    intrinsics : Intrinsics or None
        Of the depth camera, when known.
    extra : dict
        The index entry (device timestamps, file names).
    ir : ndarray, (H', W) uint16 or None
        The IR image when the recording has one (a Kinect streaming IR).
    """

    index: int
    timestamp_ns: int
    depth_mm: np.ndarray
    rgb: Optional[np.ndarray]
    depth_raw: Optional[np.ndarray] = None
    intrinsics: Optional[Intrinsics] = None
    extra: Dict[str, Any] = field(default_factory=dict)
    ir: Optional[np.ndarray] = None

    @property
    def depth(self) -> np.ndarray:
        """Depth in metres, (H, W) float32, 0 = invalid."""
        return self.depth_mm.astype(np.float32) / np.float32(1000.0)


@dataclass(frozen=True)
class RecordedProfile:
    """A laser profile read back: ``points`` (M, 3) float64 scanner frame, ``units``."""

    index: int
    timestamp_ns: int
    stage_position_m: float
    points: np.ndarray
    units: str


# --- writing ---------------------------------------------------------------------------------
def _imwrite(path: Path, image: np.ndarray) -> None:
    """Write ``image`` as PNG at ``path`` (a frame's temporary file)."""
    import cv2

    if not cv2.imwrite(str(path), image):
        raise FileFormatError(f"{path}: OpenCV could not write the PNG")


def _remove_frame_files(folder: Path) -> None:
    """Remove the frame files of a recording (its per-frame folders' ``NNNNNN.png|npy``)."""
    for sub in FRAME_DIRS:
        d = folder / sub
        if not d.is_dir():
            continue
        for f in d.iterdir():
            if _FRAME_FILE.match(f.name) and f.is_file():
                f.unlink()


class RecordingWriter:
    """Writes frames into a recording folder, one whole frame at a time.

    A frame's files are written under temporary names, then its index line is appended (and
    fsync'ed), then the files are renamed into place, with Ctrl-C held back over those last
    steps: a frame file exists only once its index line does, so a process killed at any
    moment leaves no frame file the index does not list (only temporary files, which the next
    writer into the folder removes).

    Parameters
    ----------
    out_dir : path
        Created if needed. A folder that already holds an index is refused unless
        ``overwrite`` (as fakenect-record refuses to overwrite its INDEX.txt); with
        ``overwrite`` the old recording (index, report.json, calibration.json, every frame
        file) is removed first.
    kind : {"rgbd", "laser_line"}
    device : dict
        The sensor's ``info()`` (written as device.json).
    calibration : dict, optional
        Written as calibration.json.
    overwrite : bool
    """

    def __init__(
        self,
        out_dir: PathLike,
        *,
        kind: str = "rgbd",
        device: Optional[Dict[str, Any]] = None,
        calibration: Optional[Dict[str, Any]] = None,
        overwrite: bool = False,
    ) -> None:
        from ..report import write_json

        if kind not in ("rgbd", "laser_line"):
            raise InvalidInputError(f"`kind` must be 'rgbd' or 'laser_line', got {kind!r}")
        self.dir = Path(out_dir)
        index = self.dir / INDEX
        if index.exists() and not overwrite:
            raise InvalidInputError(
                f"`out_dir` {self.dir} already holds a recording ({INDEX}); choose another "
                "folder or pass overwrite"
            )
        self.dir.mkdir(parents=True, exist_ok=True)
        remove_stale_temporaries(self.dir, depth=1)
        # report.json first: from here on the folder does not claim to be a finished recording
        for name in (REPORT, INDEX, CALIBRATION):
            if (self.dir / name).is_file():
                (self.dir / name).unlink()
        _remove_frame_files(self.dir)
        self.kind = kind
        meta = {"format": "rangefuse.recording", "version": 1, "kind": kind}
        meta.update(device or {})
        # A Kinect's calibration also at the top level, in fakenect's device.json layout
        # (reg_info.zero_plane_info, const_shift), so fakenect-aware tools find it.
        meta.update((device or {}).get("device_calibration") or {})
        write_json(self.dir / DEVICE, meta)
        if calibration is not None:
            write_json(self.dir / CALIBRATION, calibration)
        self._fh = open(index, "w", encoding="utf-8")
        self.frames = 0

    def _append(self, entry: Dict[str, Any]) -> None:
        self._fh.write(json.dumps(entry, separators=(",", ":")) + "\n")
        self._fh.flush()
        os.fsync(self._fh.fileno())
        self.frames += 1

    def write(self, frame: Any) -> Dict[str, Any]:
        """Write one frame (a :class:`~rangefuse.capture.kinect.KinectCapture`, a simulated
        :class:`~rangefuse.simulate.KinectFrame`, a :class:`RecordedFrame`, or a laser profile
        with ``points``); returns its index entry."""
        i = self.frames
        entry: Dict[str, Any] = {
            "index": i,
            "timestamp_ns": int(getattr(frame, "timestamp_ns", 0)),
            "wallclock_s": time.time(),
        }
        staged: List[tuple] = []  # (temporary, final) paths of this frame's files
        try:
            if self.kind == "laser_line":
                self._stage_profile(frame, f"{i:06d}", entry, staged)
            else:
                self._stage_rgbd(frame, f"{i:06d}", entry, staged)
            with deferred_interrupt():
                self._append(entry)
                for tmp, dest in staged:
                    os.replace(tmp, dest)
                staged = []
        finally:
            for tmp, _ in staged:  # not committed: remove what was written of the frame
                with contextlib.suppress(OSError):
                    tmp.unlink()
        return entry

    def _temporary(self, rel: str, staged: List[tuple]) -> Path:
        dest = self.dir / rel
        dest.parent.mkdir(parents=True, exist_ok=True)
        tmp = dest.with_name(f".{dest.stem}.{os.getpid()}-{secrets.token_hex(4)}.tmp{dest.suffix}")
        staged.append((tmp, dest))
        return tmp

    def _stage_profile(self, frame: Any, name: str, entry: Dict[str, Any], staged: list) -> None:
        pts = np.asarray(frame.points, dtype=np.float64)
        rel = f"profiles/{name}.npy"
        with open(self._temporary(rel, staged), "wb") as fh:
            np.save(fh, np.ascontiguousarray(pts), allow_pickle=False)
            fh.flush()
            os.fsync(fh.fileno())
        entry.update(
            profile=rel,
            points=int(pts.shape[0]),
            stage_position_m=float(getattr(frame, "stage_position_m", 0.0)),
            units=str(getattr(frame, "units", "m")),
        )

    def _stage_rgbd(self, frame: Any, name: str, entry: Dict[str, Any], staged: list) -> None:
        import cv2

        depth_mm = np.asarray(frame.depth_mm)
        if depth_mm.dtype != np.uint16 or depth_mm.ndim != 2:
            raise InvalidInputError(f"`frame.depth_mm` must be 2-D uint16, got {depth_mm.dtype}")
        images = {"depth": depth_mm}
        raw = getattr(frame, "depth_raw", None)
        if raw is None:
            raw = getattr(frame, "raw_disparity", None)
        if raw is not None:
            images["raw"] = np.asarray(raw, dtype=np.uint16)
        ir = getattr(frame, "ir", None)
        if ir is not None:
            images["ir"] = np.asarray(ir, dtype=np.uint16)
        rgb = getattr(frame, "rgb", None)
        if rgb is not None:
            images["rgb"] = cv2.cvtColor(rgb, cv2.COLOR_RGB2BGR)
        for key, img in images.items():
            rel = f"{key}/{name}.png"
            _imwrite(self._temporary(rel, staged), img)
            entry[key] = rel
        for key in ("depth_timestamp", "video_timestamp"):
            v = getattr(frame, key, None)
            if v is not None:
                entry[key] = int(v)

    def close(self) -> None:
        """Close the index (frames already written stay readable either way)."""
        if not self._fh.closed:
            self._fh.close()

    def __enter__(self) -> "RecordingWriter":
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def record(
    sensor: Any,
    out_dir: PathLike,
    frames: int,
    *,
    calibration: Optional[Dict[str, Any]] = None,
    overwrite: bool = False,
    progress: Any = None,
) -> Dict[str, Any]:
    """Read ``frames`` frames from an open ``sensor`` into a recording at ``out_dir``.

    Stops early at :class:`EndOfStream`; on any :class:`SensorError` (unplugged, timeout) the
    frames written so far stay whole and the error is re-raised after the index is closed.
    ``progress`` is called with each index entry. Returns ``{"frames": n, "seconds": t}``.
    """
    if isinstance(frames, bool) or not isinstance(frames, int) or frames < 1:
        raise InvalidInputError(f"`frames` must be an int >= 1, got {frames!r}")
    kind = getattr(sensor, "kind", "rgbd")
    t0 = time.perf_counter()
    with RecordingWriter(
        out_dir,
        kind="laser_line" if kind == "laser_line" else "rgbd",
        device=sensor.info(),
        calibration=calibration,
        overwrite=overwrite,
    ) as w:
        for _ in range(frames):
            try:
                f = sensor.read()
            except EndOfStream:
                break
            entry = w.write(f)
            if progress is not None:
                progress(entry)
        n = w.frames
    return {"frames": n, "seconds": time.perf_counter() - t0}


# --- reading ---------------------------------------------------------------------------------
class Recording:
    """A rangefuse recording folder, read up to its last whole frame.

    Attributes
    ----------
    device : dict
        device.json.
    calibration : dict or None
    entries : list of dict
        The index entries.
    torn_lines : int
        Index lines that were not whole (a crash while appending): ignored.
    """

    def __init__(self, path: PathLike) -> None:
        self.dir = Path(path)
        if not self.dir.is_dir():
            raise FileFormatError(f"{self.dir}: not a recording folder (no such directory)")
        index = self.dir / INDEX
        if not index.exists():
            raise FileFormatError(f"{self.dir}: not a rangefuse recording (no {INDEX})")
        self.device = read_json(self.dir / DEVICE) if (self.dir / DEVICE).exists() else {}
        cal = self.dir / CALIBRATION
        self.calibration = read_json(cal) if cal.exists() else None
        for name, doc in ((DEVICE, self.device), (CALIBRATION, self.calibration)):
            if doc is not None and not isinstance(doc, dict):
                raise FileFormatError(f"{self.dir / name}: not a JSON object")
        self.kind = self.device.get("kind", "rgbd")
        self.entries: List[Dict[str, Any]] = []
        self.torn_lines = 0
        text = index.read_bytes().decode("utf-8", errors="replace")
        lines = text.split("\n")
        for k, line in enumerate(lines):
            if not line.strip():
                continue
            whole = k < len(lines) - 1  # followed by a newline
            try:
                e = json.loads(line) if whole else None
            except ValueError:
                e = None
            if not isinstance(e, dict) or "index" not in e:
                self.torn_lines += 1
                log.warning("%s: index line %d is not whole: ignored", index, k + 1)
                continue
            self.entries.append(e)

    def __len__(self) -> int:
        return len(self.entries)

    def intrinsics(self) -> Optional[Intrinsics]:
        """The depth camera's intrinsics from device.json or calibration.json, if recorded."""
        for src in (self.calibration or {}, self.device.get("calibration") or {}):
            d = src.get("depth_intrinsics") if isinstance(src, dict) else None
            if d:
                return Intrinsics.from_dict(d)
        return None

    def load(self, i: int) -> Any:
        """Frame ``i`` of the index; :class:`FileFormatError` if its files are missing or
        damaged, or its index entry lacks a field."""
        e = self.entries[i]
        try:
            return self._load(e)
        except (KeyError, TypeError, ValueError, OverflowError) as exc:
            raise FileFormatError(
                f"{self.dir / INDEX}: the entry of frame {e.get('index')!r} is damaged "
                f"({type(exc).__name__}: {exc})"
            ) from exc

    def _load(self, e: Dict[str, Any]) -> Any:
        if self.kind == "laser_line":
            p = self.dir / e["profile"]
            try:
                with open(p, "rb") as fh:
                    pts = np.load(fh, allow_pickle=False)
            except (OSError, ValueError, EOFError) as exc:
                raise FileFormatError(f"{p}: frame {e['index']} is missing or damaged") from exc
            return RecordedProfile(
                e["index"], e["timestamp_ns"], e.get("stage_position_m", 0.0), pts,
                e.get("units", "m"),
            )  # fmt: skip
        depth = _read_png(self.dir / e["depth"], np.uint16, 2, e["index"])
        raw = _read_png(self.dir / e["raw"], np.uint16, 2, e["index"]) if "raw" in e else None
        rgb = None
        if "rgb" in e:
            import cv2

            bgr = _read_png(self.dir / e["rgb"], np.uint8, 3, e["index"])
            rgb = cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB)
        ir = _read_png(self.dir / e["ir"], np.uint16, 2, e["index"]) if "ir" in e else None
        return RecordedFrame(e["index"], int(e["timestamp_ns"]), depth, rgb, raw,
                             self.intrinsics(), dict(e), ir)  # fmt: skip


def _read_png(p: Path, dtype: Any, ndim: int, index: int) -> np.ndarray:
    import cv2

    try:
        img = cv2.imread(str(p), cv2.IMREAD_UNCHANGED) if p.exists() else None
    except ValueError:  # a name from an index file holding a NUL byte
        img = None
    if img is None or img.dtype != dtype or img.ndim != ndim:
        raise FileFormatError(f"{p}: frame {index} is missing or damaged")
    return img


class _ReplayBase(SensorBase):
    kind = "rgbd"

    def __init__(self, *, on_missing: str = "skip", loop: bool = False) -> None:
        super().__init__()
        if on_missing not in ("skip", "error"):
            raise InvalidInputError(f"`on_missing` must be 'skip' or 'error', got {on_missing!r}")
        self.on_missing = on_missing
        self.loop = bool(loop)
        self._pos = 0
        self.dropped = 0

    def _count(self) -> int:
        raise NotImplementedError

    def _load(self, i: int) -> Any:
        raise NotImplementedError

    def _read(self) -> Any:
        n = self._count()
        tried = 0
        while True:
            if self._pos >= n:
                if not self.loop or n == 0 or tried >= n:
                    raise EndOfStream(f"`{self.name}`: end of the recording ({n} frames)")
                self._pos = 0
            i = self._pos
            self._pos += 1
            tried += 1
            try:
                return self._load(i)
            except FileFormatError as exc:
                if self.on_missing == "error":
                    raise
                self.dropped += 1
                log.warning("%s: frame dropped: %s", self.name, exc)

    def __len__(self) -> int:
        return self._count()


class ReplaySensor(_ReplayBase):
    """Replays a rangefuse recording through the :class:`Sensor` interface.

    Parameters
    ----------
    path : path
        The recording folder.
    on_missing : {"skip", "error"}
        A frame whose files are missing or damaged: skipped (counted in :attr:`dropped`, logged
        to the ``rangefuse.capture`` logger) or :class:`FileFormatError`.
    loop : bool
        Start again at the end.
    """

    name = "replay"

    def __init__(self, path: PathLike, *, on_missing: str = "skip", loop: bool = False) -> None:
        super().__init__(on_missing=on_missing, loop=loop)
        self.recording = Recording(path)
        self.kind = "laser_line" if self.recording.kind == "laser_line" else "rgbd"

    def _count(self) -> int:
        return len(self.recording)

    def _load(self, i: int) -> Any:
        return self.recording.load(i)

    def info(self) -> Dict[str, Any]:
        """device.json, with the replay's path."""
        d = dict(self.recording.device)
        d.setdefault("model", "replay")
        d.setdefault("serial", None)
        d["calibration"] = self.recording.calibration or d.get("calibration")
        d["replay_of"] = str(self.recording.dir)
        return d


# --- fakenect ----------------------------------------------------------------------------------
def read_pnm(path: PathLike, *, little_endian_16bit: bool = False) -> np.ndarray:
    """Read a binary PGM (P5) or PPM (P6).

    Parameters
    ----------
    path : path
    little_endian_16bit : bool
        16-bit samples are little-endian (fakenect and NYU depth files) instead of the PGM rule's
        big-endian.

    Returns
    -------
    ndarray
        (H, W) or (H, W, 3), uint8 or uint16.
    """
    p = Path(path)
    try:
        data = p.read_bytes()
    except OSError as exc:
        raise FileFormatError(f"{p}: cannot be read ({exc.strerror})") from exc
    except ValueError as exc:  # a name from an index file holding a NUL byte
        raise FileFormatError(f"{p!r}: not a file name ({exc})") from exc
    tokens: List[bytes] = []
    pos = 0
    while len(tokens) < 4:
        while pos < len(data) and data[pos : pos + 1].isspace():
            pos += 1
        if data[pos : pos + 1] == b"#":
            while pos < len(data) and data[pos] not in b"\r\n":
                pos += 1
            continue
        start = pos
        while pos < len(data) and not data[pos : pos + 1].isspace():
            pos += 1
        if start == pos:
            raise FileFormatError(f"{p}: truncated PNM header")
        tokens.append(data[start:pos])
    pos += 1  # the single whitespace after maxval
    magic = tokens[0]
    try:
        w, h, maxval = (int(t) for t in tokens[1:])
    except ValueError as exc:
        raise FileFormatError(f"{p}: bad PNM header {tokens}") from exc
    if magic not in (b"P5", b"P6") or w < 1 or h < 1 or not (0 < maxval < 65536):
        raise FileFormatError(f"{p}: not a binary PGM/PPM ({magic!r} {w}x{h} max {maxval})")
    ch = 3 if magic == b"P6" else 1
    wide = maxval > 255
    dtype = np.dtype("<u2" if little_endian_16bit else ">u2") if wide else np.dtype(np.uint8)
    need = w * h * ch * dtype.itemsize
    if len(data) - pos < need:
        raise FileFormatError(f"{p}: truncated: {len(data) - pos} of {need} pixel bytes")
    arr = np.frombuffer(data, dtype, count=w * h * ch, offset=pos).astype(
        np.uint16 if wide else np.uint8
    )
    return arr.reshape((h, w, 3) if ch == 3 else (h, w))


def read_fakenect_depth(path: PathLike) -> np.ndarray:
    """A fakenect depth file as raw 11-bit disparity, (480, 640) uint16 (little-endian samples
    despite the P5 header; 2047 = none)."""
    return read_pnm(path, little_endian_16bit=True)


class FakenectReplay(_ReplayBase):
    """Replays a libfreenect fakenect recording (INDEX.txt + PGM/PPM files) as RGB-D frames.

    Each depth file gives one frame, paired with the latest RGB file before it in the index (or
    the first after it). Depth in mm comes from device.json's zero plane and constant shift
    when the recording has one (libfreenect >= 0.6); without it (0.5.x recordings) the raw
    values are converted with Burrus's fit ``1/z = -0.0030711016 raw + 3.3309495161`` and
    :meth:`info` says so.
    """

    name = "fakenect"

    def __init__(self, path: PathLike, *, on_missing: str = "skip", loop: bool = False) -> None:
        super().__init__(on_missing=on_missing, loop=loop)
        from .kinect import DeviceCalibration

        self.dir = Path(path)
        index = self.dir / "INDEX.txt"
        if not index.exists():
            raise FileFormatError(f"{self.dir}: not a fakenect recording (no INDEX.txt)")
        self.depth_files: List[tuple[str, float, int]] = []
        rgb: List[tuple[int, str]] = []
        self.skipped_lines = 0
        for line in index.read_text(encoding="utf-8", errors="replace").splitlines():
            name = line.strip()
            if not name:
                continue
            parts = name.rsplit(".", 1)[0].split("-")
            try:
                kind, wall, ts = parts[0], float(parts[1]), int(parts[2])
                if not (np.isfinite(wall) and abs(wall) < 1e10):
                    raise ValueError("wall clock out of range")
            except (IndexError, ValueError):
                self.skipped_lines += 1
                log.warning("%s: index line %r is not <type>-<wallclock>-<timestamp>", index, name)
                continue
            if kind == "d":
                self.depth_files.append((name, wall, ts))
            elif kind == "r":
                rgb.append((len(self.depth_files), name))
        self._rgb = rgb
        self.calibration: Optional[Any] = None
        dj = self.dir / "device.json"
        if dj.exists():
            self.calibration = DeviceCalibration.from_dict(read_json(dj))
            self._lut = self.calibration.depth_mm_table()
        else:
            from ..simulate import kinect_disparity_to_depth

            z = kinect_disparity_to_depth(np.arange(2048))
            self._lut = np.where((z > 0) & (z <= 10.0), np.rint(z * 1000), 0).astype(np.uint16)

    def _count(self) -> int:
        return len(self.depth_files)

    def _rgb_for(self, i: int) -> Optional[str]:
        before = [n for k, n in self._rgb if k <= i]
        if before:
            return before[-1]
        return self._rgb[0][1] if self._rgb else None

    def _load(self, i: int) -> RecordedFrame:
        name, wall, ts = self.depth_files[i]
        raw = read_fakenect_depth(self.dir / name)
        if raw.ndim != 2:
            raise FileFormatError(f"{self.dir / name}: a depth file must be a P5 image")
        rgb = None
        rname = self._rgb_for(i)
        if rname is not None:
            try:
                rgb = read_pnm(self.dir / rname)
            except FileFormatError as exc:
                log.warning("%s: RGB file unusable, frame kept without colour: %s", self.name, exc)
        mm = self._lut[np.minimum(raw, 2047)]
        intr = self.calibration.intrinsics() if self.calibration is not None else None
        return RecordedFrame(i, int(round(wall * 1e9)), mm, rgb, raw, intr,
                             {"depth": name, "rgb": rname, "depth_timestamp": ts})  # fmt: skip

    def info(self) -> Dict[str, Any]:
        """Model, the device calibration if recorded, the depth model used."""
        return {
            "model": "Kinect v1 (fakenect recording)",
            "serial": None,
            "calibration": self.calibration.to_dict() if self.calibration is not None else None,
            "depth_model": "zero plane (device.json)"
            if self.calibration is not None
            else "Burrus fit (no device.json)",
            "replay_of": str(self.dir),
        }


# --- TUM RGB-D -------------------------------------------------------------------------------
def _tum_list(p: Path) -> List[tuple[float, str]]:
    if not p.exists():
        raise FileFormatError(f"{p}: missing (a TUM RGB-D folder has rgb.txt and depth.txt)")
    out = []
    for k, line in enumerate(p.read_text(encoding="utf-8", errors="replace").splitlines(), 1):
        s = line.strip()
        if not s or s.startswith("#"):
            continue
        parts = s.split()
        try:
            t = float(parts[0])
            out.append((t, parts[1]))
        except (IndexError, ValueError) as exc:
            raise FileFormatError(f"{p}:{k}: expected `timestamp filename`") from exc
        if not np.isfinite(t) or abs(t) > 1e10:
            raise FileFormatError(f"{p}:{k}: timestamp {parts[0]} is not a time in seconds")
    return out


class TumReplay(_ReplayBase):
    """Replays a TUM RGB-D sequence folder (rgb.txt, depth.txt, rgb/, depth/).

    Each depth image is paired with the RGB image nearest in time if within ``max_dt_s``
    (default 0.02 s), else without colour. Depth PNGs hold value = 5000 x metres.

    Parameters
    ----------
    path : path
    intrinsics : Intrinsics, optional
        The TUM camera's (the folder does not say which camera it is).
    max_dt_s : float
    """

    name = "tum"
    DEPTH_SCALE = 5000.0

    def __init__(
        self,
        path: PathLike,
        *,
        intrinsics: Optional[Intrinsics] = None,
        max_dt_s: float = 0.02,
        on_missing: str = "skip",
        loop: bool = False,
    ) -> None:
        super().__init__(on_missing=on_missing, loop=loop)
        self.dir = Path(path)
        self.depth_list = _tum_list(self.dir / "depth.txt")
        rgb_path = self.dir / "rgb.txt"
        self.rgb_list = _tum_list(rgb_path) if rgb_path.exists() else []
        self.intrinsics = intrinsics
        self.max_dt_s = float(max_dt_s)
        self._rgb_t = np.array([t for t, _ in self.rgb_list])

    def _count(self) -> int:
        return len(self.depth_list)

    def _load(self, i: int) -> RecordedFrame:
        import cv2

        t, name = self.depth_list[i]
        d = _read_png(self.dir / name, np.uint16, 2, i)
        mm = np.rint(d.astype(np.float64) * (1000.0 / self.DEPTH_SCALE)).astype(np.uint16)
        rgb = None
        rname = None
        if self._rgb_t.size:
            j = int(np.argmin(np.abs(self._rgb_t - t)))
            if abs(self._rgb_t[j] - t) <= self.max_dt_s:
                rname = self.rgb_list[j][1]
                rgb = cv2.cvtColor(_read_png(self.dir / rname, np.uint8, 3, i), cv2.COLOR_BGR2RGB)
        extra = {"depth": name, "rgb": rname, "depth_png_max": int(d.max())}
        return RecordedFrame(i, int(round(t * 1e9)), mm, rgb, None, self.intrinsics, extra)

    def info(self) -> Dict[str, Any]:
        """Model (TUM RGB-D), the intrinsics if given."""
        return {
            "model": "TUM RGB-D sequence",
            "serial": None,
            "calibration": {"depth_intrinsics": self.intrinsics.to_dict()}
            if self.intrinsics
            else None,
            "replay_of": str(self.dir),
        }
