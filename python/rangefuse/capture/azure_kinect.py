"""Azure Kinect recordings (the Matroska files of ``k4arecorder``) replayed as a :class:`Sensor`.

An Azure Kinect recording holds a ``COLOR`` track (MJPG, or raw), a ``DEPTH`` track (16-bit
millimetres, ``b16g``), an ``IR`` track (16-bit active IR), an IMU track, and the device's
factory calibration as the attachment ``calibration.json``; the track and file tags name the
modes (``K4A_DEPTH_MODE``, ``K4A_COLOR_MODE``) and the device (``K4A_DEVICE_SERIAL_NUMBER``).
``k4arecorder`` writes the images of one capture side by side with one timestamp, so a capture
is read as the run of packets that follow one another in the file up to the next depth image.

Reading needs PyAV (FFmpeg's libraries), an optional extra: ``pip install 'rangefuse[azure]'``.
The intrinsics come from the embedded calibration, converted for the recorded modes by
:func:`rangefuse.capture.calibration_formats.read_azure_kinect_calibration`.
"""

from __future__ import annotations

import json
import tempfile
from fractions import Fraction
from pathlib import Path
from typing import Any, Dict, Iterator, Optional

import numpy as np

from ..errors import EndOfStream, FileFormatError, MissingDependencyError
from ..io import PathLike
from .base import SensorBase
from .recording import RecordedFrame

__all__ = ["AzureKinectReplay"]


def _av(path: Path) -> Any:
    try:
        import av
    except ImportError:
        raise MissingDependencyError(
            f"{path}: reading an Azure Kinect recording needs PyAV: pip install 'rangefuse[azure]'"
        ) from None
    return av


class AzureKinectReplay(SensorBase):
    """Replays an Azure Kinect recording (``.mkv``) as time-of-flight RGB-D frames.

    Each :meth:`read` gives a :class:`~rangefuse.capture.recording.RecordedFrame`:
    ``depth_mm`` (H, W) uint16 (0 = no reading), ``ir`` (H, W) uint16 when recorded, ``rgb``
    (H', W', 3) uint8 (the colour image, decoded) when recorded, ``intrinsics`` of the depth
    camera in the recorded depth mode, and ``timestamp_ns`` the capture's time in the file
    (the device clock, nanoseconds).

    Parameters
    ----------
    path : str or PathLike
        The ``.mkv`` file.

    Raises
    ------
    FileFormatError
        Not a readable Matroska file, or one without a ``DEPTH`` track (naming the file).
    MissingDependencyError
        PyAV is not installed.
    """

    name = "azure-kinect-replay"
    kind = "tof"

    def __init__(self, path: PathLike) -> None:
        super().__init__()
        self.path = Path(path)
        av = _av(self.path)
        try:
            with av.open(str(self.path)) as container:
                self._tags = dict(container.metadata)
                tracks = {s.metadata.get("title"): s for s in container.streams}
                if "DEPTH" not in tracks:
                    raise FileFormatError(
                        f"{self.path}: not an Azure Kinect recording (no DEPTH track; tracks: "
                        f"{', '.join(str(t) for t in tracks)})"
                    )
                self.depth_mode = tracks["DEPTH"].metadata.get("K4A_DEPTH_MODE", "NFOV_UNBINNED")
                color = tracks.get("COLOR")
                self.color_mode = color.metadata.get("K4A_COLOR_MODE") if color else None
                attachment = next((s for s in container.streams if s.type == "attachment"), None)
                self._calibration_json = bytes(attachment.data) if attachment is not None else b""
        except av.error.FFmpegError as exc:  # type: ignore[attr-defined]
            raise FileFormatError(f"{self.path}: not a readable Matroska file ({exc})") from exc
        self.calibration = self._read_calibration()
        self._container: Any = None
        self._packets: Optional[Iterator[Any]] = None
        self._index = 0

    def _read_calibration(self) -> Any:
        """The embedded factory calibration for the recorded modes (None without one)."""
        from .calibration_formats import read_azure_kinect_calibration

        if not self._calibration_json:
            return None
        resolution = (self.color_mode or "MJPG_720P").split("_")[-1]
        with tempfile.TemporaryDirectory() as tmp:
            p = Path(tmp) / "calibration.json"
            p.write_bytes(self._calibration_json)
            try:
                return read_azure_kinect_calibration(
                    p, depth_mode=self.depth_mode, color_resolution=resolution
                )
            except (FileFormatError, ValueError) as exc:
                raise FileFormatError(f"{self.path}: the embedded calibration: {exc}") from exc

    def info(self) -> Dict[str, Any]:
        """The recording's device tags, modes and calibration."""
        cal = self.calibration
        return {
            "model": "azure-kinect",
            "serial": self._tags.get("K4A_DEVICE_SERIAL_NUMBER"),
            "depth_mode": self.depth_mode,
            "color_mode": self.color_mode,
            "calibration": None if cal is None else json.loads(json.dumps(cal.to_dict())),
            "replay_of": str(self.path),
        }

    def _open(self) -> None:
        av = _av(self.path)
        self._container = av.open(str(self.path))
        streams = [s for s in self._container.streams.video
                   if s.metadata.get("title") in ("DEPTH", "IR", "COLOR")]  # fmt: skip
        self._packets = iter(self._container.demux(*streams))
        self._pending: Dict[str, Any] = {}
        self._index = 0

    def _close(self) -> None:
        if self._container is not None:
            self._container.close()
        self._container = self._packets = None

    def _read(self) -> RecordedFrame:
        assert self._packets is not None
        for packet in self._packets:
            if packet.size == 0 or packet.pts is None:
                continue  # the demuxer's flush packets
            title = packet.stream.metadata.get("title")
            if title == "DEPTH" and "DEPTH" in self._pending:
                frame = self._frame(self._pending)  # the next capture begins
                self._pending = {}
                self._pending[title] = packet_image(packet, title, self.path)
                return frame
            self._pending[title] = packet_image(packet, title, self.path)
        if "DEPTH" in self._pending:
            frame, self._pending = self._frame(self._pending), {}
            return frame
        raise EndOfStream(f"`{self.name}`: end of the recording {self.path} ({self._index} frames)")

    def _frame(self, images: Dict[str, Any]) -> RecordedFrame:
        pts, depth = images["DEPTH"]
        rgb = images["COLOR"][1] if "COLOR" in images else None
        ir = images["IR"][1] if "IR" in images else None
        intr = self.calibration.depth if self.calibration is not None else None
        frame = RecordedFrame(self._index, pts, depth, rgb, None, intr,
                              {"depth_mode": self.depth_mode}, ir)  # fmt: skip
        self._index += 1
        return frame


def packet_image(packet: Any, title: str, path: Path) -> tuple:
    """``(timestamp_ns, image)`` of one packet: uint16 for DEPTH and IR, RGB uint8 for COLOR."""
    ns = int(Fraction(packet.pts) * Fraction(packet.time_base) * 1_000_000_000)
    frames = packet.decode()
    if not frames:
        raise FileFormatError(f"{path}: a {title} packet at {ns} ns decodes to no image")
    img = frames[0].to_ndarray(format="rgb24") if title == "COLOR" else frames[0].to_ndarray()
    if title != "COLOR" and img.dtype != np.uint16:
        raise FileFormatError(f"{path}: the {title} track is {img.dtype}, not 16-bit")
    return ns, np.ascontiguousarray(img)
