"""A Kinect v1 driver in Python: pyusb for discovery and control, python-libusb1 for the streams.

What it does, as libfreenect does it (OpenKinect/libfreenect 0.7.5: ``src/freenect_internal.h``,
``src/flags.c``, ``src/cameras.c``, ``src/usb_libusb10.c``, ``src/registration.c``):

- **Discovery** by USB ids: the camera 045E:02AE (Kinect for Windows: 02BF), the motor
  045E:02B0 (``src/freenect_internal.h``). A camera whose ``bcdDevice`` is 0x010B is the
  original model 1414, the only one with a motor device; anything else is a 1473 or K4W.
- **Commands** ("GM" out, "RB" back) as vendor control transfers on endpoint 0: an 8-byte
  header (magic, payload length in 16-bit words, command, tag) then the payload, all little
  endian; the reply is polled until it has a length other than 0 and 512 and is checked for
  magic, command, tag and length (``src/flags.c``). Every poll loop has a deadline: a device that
  stops answering gives :class:`SensorError` after ``command_timeout_s``, never a hang.
- **Calibration at open**: pad info (0x16/0x41), the fixed parameters (0x04) with the
  zero-plane block at byte 94, the registration table (0x16/0x40) and the constant shift
  (0x16/0x00). Depth in millimetres comes from these through libfreenect's formula
  (``src/registration.c``): ``x = raw/4 - const_shift - 0.375``,
  ``m = x * reference_pixel_size``, ``mm = 10 (m * reference_distance / (emitter_dist - m) +
  reference_distance)``, a 2048-entry table; 2047 and values beyond the range give 0.
- **Streams**: the register writes that start depth (11-bit 0x12=3, 10-bit 0x12=2) and Bayer
  RGB (``src/cameras.c``), after the isochronous transfers are queued; frames assembled in the
  Rust core (:mod:`rangefuse._core`, ``KinectStreamAssembler``), depth unpacked MSB first, Bayer
  demosaiced by OpenCV (``COLOR_BayerGB2RGB`` for the Kinect's GRBG layout, as in
  ``src/cameras.c``).
- **Motor** (model 1414): tilt (``0x40/0x31``, 2 x degrees, clamped to +-31), LED
  (``0x40/0x06``), state (``0xC0/0x32``: accelerometer big-endian, 819 counts per g; tilt in
  half degrees; status) (``src/tilt.c``).

- **Motor** (models 1473 and Kinect for Windows): no motor device; the NUI audio device (045E:02AD;
  K4W 02BE, 02C3, 02BB) carries tilt, LED and state as little-endian command blocks on bulk endpoint
  0x01 (magic 0x06022009, tag, arg1, cmd, arg2), each answered on 0x81 by a 12-byte status (magic
  0x0A6FE000, tag, status 0 = OK) (libfreenect ``src/tilt.c``). It does so only once its firmware
  (``audios.bin``, not redistributable) is loaded, which shows as 2 or more interfaces: rangefuse
  does not upload it (libfreenect's loader does) and :meth:`KinectV1Device.motor` says so when it is
  missing.
"""

from __future__ import annotations

import errno
import logging
import struct
import time
from collections import deque
from dataclasses import dataclass, field
from typing import Any, Deque, Dict, List, Optional, Tuple

import numpy as np

from ..camera import Intrinsics
from ..errors import InvalidInputError, MissingDependencyError, SensorError
from .base import SensorBase

__all__ = [
    "KINECT_PRODUCT_IDS",
    "UDEV_RULE",
    "DeviceCalibration",
    "KinectAudioMotor",
    "KinectCapture",
    "KinectMotor",
    "KinectV1Device",
    "MotorState",
    "depth_mm_table",
    "find_kinects",
]

log = logging.getLogger("rangefuse.capture")

VENDOR_MICROSOFT = 0x045E
PID_CAMERA, PID_CAMERA_K4W, PID_MOTOR = 0x02AE, 0x02BF, 0x02B0
# The NUI audio device; K4W: 02BE as it starts (bootloader), 02C3 with the SDK's firmware, 02BB
# with the beta SDK's firmware, said not to do motor control (libfreenect freenect_internal.h).
PID_AUDIO, PID_AUDIO_K4W = 0x02AD, (0x02BE, 0x02C3, 0x02BB)
KINECT_PRODUCT_IDS = {"camera": PID_CAMERA, "camera_k4w": PID_CAMERA_K4W, "motor": PID_MOTOR,
                      "audio": PID_AUDIO}  # fmt: skip
AUDIO_PRODUCT_IDS = (PID_AUDIO, *PID_AUDIO_K4W)
# Motor commands through the audio device (libfreenect src/tilt.c).
AUDIO_CMD_MAGIC, AUDIO_REPLY_MAGIC = 0x06022009, 0x0A6FE000
EP_AUDIO_OUT, EP_AUDIO_IN = 0x01, 0x81
AUDIO_CMD_TILT, AUDIO_CMD_LED, AUDIO_CMD_STATE = 0x803B, 0x10, 0x8032
AUDIO_STATE_BYTES = 0x68  # 104, also the state command's arg1
BCD_MODEL_1414 = 0x010B
EP_VIDEO, EP_DEPTH = 0x81, 0x82
DEPTH_FRAME_BYTES = {11: 640 * 480 * 11 // 8, 10: 640 * 480 * 10 // 8}
BAYER_FRAME_BYTES = 640 * 480
IR_FRAME_BYTES = 640 * 488 * 10 // 8  # IR VGA is 640x488, 10-bit packed (libfreenect src/cameras.c)
DEPTH_MM_MAX = 10000  # libfreenect's FREENECT_DEPTH_MM_MAX_VALUE

#: The udev rule that lets a normal user open the Kinect's USB devices (Linux). Install it as
#: /etc/udev/rules.d/51-kinect.rules, then reload udev and replug the Kinect.
UDEV_RULE = """\
# /etc/udev/rules.d/51-kinect.rules: Kinect v1 (Xbox 360 1414/1473, Kinect for Windows)
SUBSYSTEM=="usb", ATTR{idVendor}=="045e", ATTR{idProduct}=="02ae", MODE="0666"
SUBSYSTEM=="usb", ATTR{idVendor}=="045e", ATTR{idProduct}=="02b0", MODE="0666"
SUBSYSTEM=="usb", ATTR{idVendor}=="045e", ATTR{idProduct}=="02ad", MODE="0666"
SUBSYSTEM=="usb", ATTR{idVendor}=="045e", ATTR{idProduct}=="02bf", MODE="0666"
SUBSYSTEM=="usb", ATTR{idVendor}=="045e", ATTR{idProduct}=="02be", MODE="0666"
SUBSYSTEM=="usb", ATTR{idVendor}=="045e", ATTR{idProduct}=="02c2", MODE="0666"
SUBSYSTEM=="usb", ATTR{idVendor}=="045e", ATTR{idProduct}=="02c3", MODE="0666"
SUBSYSTEM=="usb", ATTR{idVendor}=="045e", ATTR{idProduct}=="02bb", MODE="0666"
# then: sudo udevadm control --reload-rules && sudo udevadm trigger  (and replug the Kinect)
"""

_LEDS = {"off": 0, "green": 1, "red": 2, "yellow": 3, "blink_green": 4, "blink_red_yellow": 6}
_TILT_STATUS = {0: "stopped", 1: "at_limit", 4: "moving"}
# The 1414's LED codes (above) -> the audio device's: 1 off, 2 blink green, 3 solid green,
# 4 solid red; yellow shows as green, as libfreenect maps it (src/tilt.c fnusb_set_led_alt).
# The 1414's blink red/yellow (6) has no counterpart.
_LEDS_AUDIO = {0: 1, 1: 3, 2: 4, 3: 3, 4: 2, 5: 2}


def _import_usb() -> Any:
    try:
        import usb.core
        import usb.util
    except ImportError as exc:  # pragma: no cover - pyusb is a dependency
        raise MissingDependencyError("the Kinect driver needs pyusb: pip install pyusb") from exc
    return usb


def _no_backend_hint(exc: Exception) -> SensorError:
    return SensorError(
        f"no USB backend: pyusb could not load the libusb-1.0 library ({exc}). Install it "
        "(pip install 'rangefuse[usb]', which brings it for every platform; or Debian/Ubuntu: "
        "apt install libusb-1.0-0; macOS: brew install libusb), and on Windows a WinUSB or "
        "libusbK driver from Zadig"
    )


def find_kinects(backend: Any = None) -> List[Any]:
    """The Kinect v1 cameras on the system (``usb.core.Device`` objects), in bus order.

    Parameters
    ----------
    backend : usb.backend.IBackend, optional
        pyusb's default (libusb-1.0) when None; a
        :class:`rangefuse.capture.simdevice.SimulatedKinectBackend` for a simulated device.
    """
    usb = _import_usb()
    if backend is None:
        from .libusb import pyusb_backend

        backend = pyusb_backend()  # the system's libusb-1.0, else libusb-package's
    try:
        found = usb.core.find(
            find_all=True,
            backend=backend,
            custom_match=lambda d: (
                d.idVendor == VENDOR_MICROSOFT and d.idProduct in (PID_CAMERA, PID_CAMERA_K4W)
            ),
        )
        return list(found)
    except usb.core.NoBackendError as exc:
        raise _no_backend_hint(exc) from exc


def _usb_fault(exc: Exception, what: str) -> SensorError:
    code = getattr(exc, "errno", None)
    if code == errno.EACCES:
        return SensorError(
            f"no permission to open the Kinect ({exc}): install the udev rule "
            f"(`rangefuse capture kinect --udev-rule` prints it) or run as root:\n{UDEV_RULE}"
        )
    if code in (errno.ENODEV, errno.ENOENT, errno.ESHUTDOWN):
        return SensorError(f"the Kinect was disconnected during {what} ({exc})")
    if code == errno.ETIMEDOUT or type(exc).__name__ == "USBTimeoutError":
        return SensorError(f"the Kinect stopped answering during {what} (timeout: {exc})")
    return SensorError(f"USB error during {what}: {exc}")


# --- the device's own calibration ---------------------------------------------------------
@dataclass(frozen=True)
class DeviceCalibration:
    """What the camera reports about itself at open (libfreenect's ``src/flags.c`` and
    ``src/registration.c``).

    Attributes
    ----------
    bcd_device : int
        USB ``bcdDevice`` (0x010B = model 1414).
    zero_plane : dict
        ``dcmos_emitter_distance``, ``dcmos_rcmos_distance``, ``reference_distance`` (cm) and
        ``reference_pixel_size`` (mm), as floats from the fixed-parameters reply.
    const_shift : int
        From algorithm parameter 0x00.
    pad_info : dict
        ``start_lines``, ``end_lines``, ``cropping_lines``.
    registration_table : bytes
        The raw registration-parameter reply (0x16/0x40), kept unparsed for the record.
    """

    bcd_device: int
    zero_plane: Dict[str, float]
    const_shift: int
    pad_info: Dict[str, int] = field(default_factory=dict)
    registration_table: bytes = b""

    @property
    def model(self) -> str:
        """ "1414" or "1473/K4W" from ``bcdDevice``."""
        return "1414" if self.bcd_device == BCD_MODEL_1414 else "1473/K4W"

    def depth_mm_table(self) -> np.ndarray:
        """Raw 11-bit value -> depth in mm, (2048,) uint16 (:func:`depth_mm_table`)."""
        return depth_mm_table(self.zero_plane, self.const_shift)

    def intrinsics(self) -> Intrinsics:
        """The depth camera as libfreenect's camera-to-world sees it: ``f = reference_distance
        / (2 reference_pixel_size)`` px, principal point (320, 240) (libfreenect's
        ``src/registration.c``)."""
        zp = self.zero_plane
        f = zp["reference_distance"] / (2.0 * zp["reference_pixel_size"])
        return Intrinsics(f, f, 320.0, 240.0, 640, 480)

    def to_dict(self) -> Dict[str, Any]:
        """The fakenect ``device.json`` layout (``reg_info`` with nested ``pad_info`` and
        ``zero_plane_info``, top-level ``const_shift``) plus ``bcdDevice`` and the table."""
        return {
            "bcdDevice": self.bcd_device,
            "model": self.model,
            "reg_info": {"pad_info": dict(self.pad_info), "zero_plane_info": dict(self.zero_plane)},
            "const_shift": self.const_shift,
            "registration_table_hex": self.registration_table.hex(),
        }

    @classmethod
    def from_dict(cls, d: Dict[str, Any]) -> "DeviceCalibration":
        """Read :meth:`to_dict`'s form or a fakenect ``device.json``."""
        try:
            reg = d.get("reg_info", {})
            zp = {k: float(v) for k, v in reg["zero_plane_info"].items()}
            for k in ("dcmos_emitter_distance", "reference_distance", "reference_pixel_size"):
                if k not in zp:
                    raise KeyError(k)
            return cls(
                bcd_device=int(d.get("bcdDevice", 0)),
                zero_plane=zp,
                const_shift=int(d["const_shift"]),
                pad_info={k: int(v) for k, v in reg.get("pad_info", {}).items()},
                registration_table=bytes.fromhex(d.get("registration_table_hex", "")),
            )
        except (KeyError, TypeError, ValueError, AttributeError) as exc:
            raise InvalidInputError(f"device calibration lacks or mangles {exc}") from exc


def depth_mm_table(zero_plane: Dict[str, float], const_shift: int) -> np.ndarray:
    """libfreenect's raw-to-millimetre table (``src/registration.c``).

    Parameters
    ----------
    zero_plane : dict
        ``dcmos_emitter_distance`` (cm), ``reference_distance`` (cm), ``reference_pixel_size``
        (mm).
    const_shift : int

    Returns
    -------
    ndarray, (2048,) uint16
        Depth in mm for each raw value; 0 for 2047, for values beyond the emitter's infinity and
        above 10 000 mm.
    """
    zpd = float(zero_plane["reference_distance"])
    zpps = float(zero_plane["reference_pixel_size"])
    dd = float(zero_plane["dcmos_emitter_distance"])
    raw = np.arange(2048, dtype=np.float64)
    x = (raw - 4.0 * const_shift) / 4.0 - 0.375
    m = x * zpps
    with np.errstate(divide="ignore", invalid="ignore"):
        mm = 10.0 * (m * zpd / (dd - m) + zpd)
    ok = (dd - m > 0) & np.isfinite(mm) & (mm > 0) & (mm <= DEPTH_MM_MAX)
    out = np.where(ok, np.rint(mm), 0).astype(np.uint16)
    out[2047] = 0
    return out


# --- frames ---------------------------------------------------------------------------------
@dataclass(frozen=True)
class KinectCapture:
    """One frame from a Kinect v1 (live, simulated device, or replayed recording).

    Attributes
    ----------
    index : int
        0, 1, ... in the order read.
    timestamp_ns : int
        Host clock (``time.monotonic_ns``) when the depth frame completed.
    depth_raw : ndarray, (480, 640) uint16
        Raw disparity (11-bit: 0..2047, 2047 = none; 10-bit: 0..1023).
    depth_mm : ndarray, (480, 640) uint16
        Depth in millimetres from the device's calibration; 0 = no reading. In the 10-bit mode
        all 0: the device's table converts 11-bit values only.
    rgb : ndarray, (480, 640, 3) uint8 or None
        The colour image (RGB order), not registered to depth; None without the video stream.
    depth_timestamp, video_timestamp : int or None
        The device's own 32-bit clock of the frames (end-packet timestamps); its tick rate is
        not documented in our sources.
    intrinsics : Intrinsics
        Of the depth camera.
    ir : ndarray, (488, 640) uint16 or None
        The IR camera's image (10-bit, 0..1023) when streaming ``video="ir"`` (for calibrating
        the depth camera on chessboards; cover the projector for a speckle-free image).
    """

    index: int
    timestamp_ns: int
    depth_raw: np.ndarray
    depth_mm: np.ndarray
    rgb: Optional[np.ndarray]
    depth_timestamp: Optional[int]
    video_timestamp: Optional[int]
    intrinsics: Intrinsics
    ir: Optional[np.ndarray] = None

    @property
    def depth(self) -> np.ndarray:
        """Depth in metres, (480, 640) float32, 0 = invalid (as simulated frames)."""
        return self.depth_mm.astype(np.float32) / np.float32(1000.0)


@dataclass(frozen=True)
class MotorState:
    """The motor device's state: ``accel_counts`` (3,) int (x, y, z; 819 per g), ``accel_g``
    (3,) float, ``tilt_deg`` (float, None when the device reports -128 = unknown) and
    ``status`` ("stopped", "at_limit", "moving" or the raw code)."""

    accel_counts: Tuple[int, int, int]
    accel_g: Tuple[float, float, float]
    tilt_deg: Optional[float]
    status: str


def _tilt_degrees(degrees: float) -> float:
    d = float(degrees)
    if not np.isfinite(d):
        raise InvalidInputError(f"`degrees` must be finite, got {degrees}")
    return max(-31.0, min(31.0, d))


def _led_code(led: str | int) -> int:
    code = _LEDS.get(led) if isinstance(led, str) else int(led)
    if code is None or not (0 <= code <= 6):
        raise InvalidInputError(f"`led` must be one of {sorted(_LEDS)} or 0..6, got {led!r}")
    return code


class KinectMotor:
    """Tilt, LED and accelerometer of a model 1414 (motor device 045E:02B0)."""

    def __init__(self, device: Any, timeout_ms: int = 500) -> None:
        self.device = device
        self.timeout_ms = int(timeout_ms)

    def close(self) -> None:
        """Release the motor device (pyusb's resources; the device keeps its tilt)."""
        _import_usb().util.dispose_resources(self.device)

    def _ctrl(self, *args: Any) -> Any:
        usb = _import_usb()
        try:
            return self.device.ctrl_transfer(*args, timeout=self.timeout_ms)
        except usb.core.USBError as exc:
            raise _usb_fault(exc, "a motor command") from exc

    def set_tilt(self, degrees: float) -> None:
        """Ask for a tilt in degrees relative to the horizon (clamped to [-31, 31])."""
        half = int(round(_tilt_degrees(degrees) * 2))
        self._ctrl(0x40, 0x31, half & 0xFFFF, 0, b"")

    def set_led(self, led: str | int) -> None:
        """Set the LED: "off", "green", "red", "yellow", "blink_green", "blink_red_yellow"."""
        self._ctrl(0x40, 0x06, _led_code(led), 0, b"")

    def state(self) -> MotorState:
        """Read the accelerometer and tilt."""
        data = bytes(self._ctrl(0xC0, 0x32, 0, 0, 10))
        if len(data) < 10:
            raise SensorError(f"the motor's state reply is {len(data)} bytes, expected 10")
        x, y, z, tilt, status = struct.unpack_from(">hhhbB", data, 2)
        return MotorState(
            (x, y, z),
            (x / 819.0, y / 819.0, z / 819.0),
            None if tilt == -128 else tilt / 2.0,
            _TILT_STATUS.get(status, str(status)),
        )


class KinectAudioMotor:
    """Tilt, LED and accelerometer of a model 1473 or Kinect for Windows, through the NUI audio
    device (045E:02AD; K4W 02BE / 02C3 / 02BB) once its firmware is loaded.

    The same interface as :class:`KinectMotor`. Each command is a block of little-endian u32
    (magic 0x06022009, tag, arg1, cmd, arg2) written to bulk endpoint 0x01 of interface 0; the
    device answers on bulk endpoint 0x81, after the state data for a state request, with a
    12-byte status (magic 0x0A6FE000, tag, status 0 = OK) (libfreenect
    ``src/tilt.c``). Every transfer has a timeout (libfreenect uses 100-250 ms): a device that
    does not answer gives :class:`SensorError`, never a hang.

    Parameters
    ----------
    device : usb.core.Device
        The audio device.
    timeout_ms : int
        Timeout of each bulk transfer.

    Raises
    ------
    SensorError
        When the device shows fewer than 2 interfaces: its firmware (``audios.bin``) is not
        loaded, and rangefuse does not upload it.
    """

    def __init__(self, device: Any, timeout_ms: int = 250) -> None:
        usb = _import_usb()
        self.device = device
        self.timeout_ms = int(timeout_ms)
        self._tag = 0
        try:
            n_intf = int(device.get_active_configuration().bNumInterfaces)
        except usb.core.USBError as exc:
            raise _usb_fault(exc, "opening the audio device (motor)") from exc
        if n_intf < 2:
            usb.util.dispose_resources(device)
            raise SensorError(
                f"the Kinect's audio device ({device.idVendor:04x}:{device.idProduct:04x}) shows "
                f"{n_intf} interface(s): its firmware is not loaded, and on models 1473 and "
                "Kinect for Windows the motor, LED and accelerometer answer only after it is. "
                "Load the audio firmware (audios.bin, which may not be redistributed, so "
                "rangefuse does not ship or upload it) first, e.g. with libfreenect's loader "
                "(freenect-fwloader, or opening the Kinect once with libfreenect's audio "
                "support), then call motor() again"
            )
        if device.idProduct == PID_AUDIO_K4W[2]:
            log.warning(
                "Kinect: K4W audio device 02BB (beta SDK firmware) may not do motor control"
            )
        try:
            usb.util.claim_interface(device, 0)
        except usb.core.USBError as exc:
            usb.util.dispose_resources(device)
            raise _usb_fault(exc, "claiming the audio device's interface 0") from exc

    def close(self) -> None:
        """Release the audio device's interface (the device keeps its tilt and LED)."""
        _import_usb().util.dispose_resources(self.device)

    def _read(self, what: str) -> bytes:
        usb = _import_usb()
        try:
            return bytes(self.device.read(EP_AUDIO_IN, 512, timeout=self.timeout_ms))
        except usb.core.USBError as exc:
            raise _usb_fault(exc, what) from exc

    @staticmethod
    def _check_status(reply: bytes, cmd: int, tag: int) -> None:
        if len(reply) != 12:
            raise SensorError(
                f"motor command {cmd:#06x}: the audio device's status reply is {len(reply)} "
                "bytes, expected 12"
            )
        magic, r_tag, status = struct.unpack("<3I", reply)
        if magic != AUDIO_REPLY_MAGIC:
            raise SensorError(
                f"motor command {cmd:#06x}: bad status magic {magic:#010x} from the audio device "
                f"(expected {AUDIO_REPLY_MAGIC:#010x})"
            )
        if r_tag != tag:  # libfreenect does not check the tag either: warn only
            log.warning("Kinect audio: status for tag %d, expected %d", r_tag, tag)
        if status != 0:
            raise SensorError(
                f"the audio device refused motor command {cmd:#06x} (tag {tag}): status {status}"
            )

    def _command(self, cmd: int, arg1: int, arg2: int, n_send: int = 20,
                 reply_bytes: int = 0) -> bytes:  # fmt: skip
        """One command: write the block, read ``reply_bytes`` of data (if any), then the
        status; returns the data."""
        usb = _import_usb()
        tag = self._tag
        self._tag = (self._tag + 1) & 0xFFFFFFFF
        block = struct.pack("<5I", AUDIO_CMD_MAGIC, tag, arg1, cmd, arg2 & 0xFFFFFFFF)[:n_send]
        what = f"motor command {cmd:#06x} to the audio device"
        try:
            sent = self.device.write(EP_AUDIO_OUT, block, timeout=self.timeout_ms)
        except usb.core.USBError as exc:
            raise _usb_fault(exc, what) from exc
        if sent != len(block):
            raise SensorError(f"{what}: sent {sent} of {len(block)} bytes")
        data = b""
        if reply_bytes:
            data = self._read(f"the reply to {what}")
            if len(data) == 12 and struct.unpack_from("<I", data)[0] == AUDIO_REPLY_MAGIC:
                self._check_status(data, cmd, tag)  # a status instead of data: a refusal
            if len(data) < reply_bytes:
                raise SensorError(f"{what}: the reply is {len(data)} bytes, expected {reply_bytes}")
        self._check_status(self._read(f"the status of {what}"), cmd, tag)
        return data

    def set_tilt(self, degrees: float) -> None:
        """Ask for a tilt in degrees relative to the horizon (clamped to [-31, 31]; this
        device takes whole degrees, so it is rounded)."""
        self._command(AUDIO_CMD_TILT, 0, int(round(_tilt_degrees(degrees))))

    def set_led(self, led: str | int) -> None:
        """Set the LED: "off", "green", "red", "yellow" (shows green on this device, as in
        libfreenect), "blink_green". "blink_red_yellow" does not exist here: InvalidInputError."""
        code = _led_code(led)
        if code not in _LEDS_AUDIO:
            raise InvalidInputError(
                f"`led` {led!r}: the 1473 / Kinect for Windows LED has no blinking red/yellow; "
                "use off, green, red, yellow or blink_green"
            )
        self._command(AUDIO_CMD_LED, 0, _LEDS_AUDIO[code])

    def state(self) -> MotorState:
        """Read the accelerometer and tilt (command 0x8032: 104 bytes, x, y, z and tilt as
        signed 32-bit little-endian at bytes 16, 20, 24, 28; tilt in whole degrees). The
        counts are taken at the 1414's 819 per g, as libfreenect does (its source notes the
        units as not worked out). The reply has no known tilt status: ``status`` is
        "unknown"."""
        data = self._command(AUDIO_CMD_STATE, AUDIO_STATE_BYTES, 0, n_send=16,
                             reply_bytes=AUDIO_STATE_BYTES)  # fmt: skip
        x, y, z, tilt = struct.unpack_from("<4i", data, 16)
        return MotorState((x, y, z), (x / 819.0, y / 819.0, z / 819.0), float(tilt), "unknown")


class KinectV1Device(SensorBase):
    """A Kinect v1 (Xbox 360 1414 / 1473, Kinect for Windows) as a :class:`Sensor`.

    Parameters
    ----------
    backend : usb.backend.IBackend, optional
        pyusb's libusb-1.0 backend when None; a
        :class:`~rangefuse.capture.simdevice.SimulatedKinectBackend` runs this same code against
        a simulated device.
    index : int
        Which Kinect, when several are plugged in.
    depth_bits : {11, 10}
    video : {True, "bayer", "ir", False, None}
        The video endpoint's stream: RGB (Bayer, demosaiced; True means "bayer"), the IR camera
        (640x488, 10-bit), or none.
    transport : {"auto", "usb1", "pyusb"}
        "auto": python-libusb1's queued asynchronous transfers for a real device, pyusb for a
        custom backend (see :mod:`rangefuse.capture.transport`).
    timeout_s : float
        :meth:`read` raises :class:`SensorError` when no frame completes within this time.
    command_timeout_s : float
        Deadline of one camera command (reply polling).
    """

    name = "kinect-v1"
    kind = "rgbd"

    def __init__(
        self,
        *,
        backend: Any = None,
        index: int = 0,
        depth_bits: int = 11,
        video: Any = True,
        transport: str = "auto",
        timeout_s: float = 2.0,
        command_timeout_s: float = 1.0,
    ) -> None:
        super().__init__()
        if depth_bits not in (10, 11):
            raise InvalidInputError(f"`depth_bits` must be 10 or 11, got {depth_bits}")
        if transport not in ("auto", "usb1", "pyusb"):
            raise InvalidInputError(f"`transport` must be auto, usb1 or pyusb, got {transport!r}")
        for nm, v in (("timeout_s", timeout_s), ("command_timeout_s", command_timeout_s)):
            if not (np.isfinite(v) and v > 0):
                raise InvalidInputError(f"`{nm}` must be > 0, got {v}")
        self.backend = backend
        self.index = int(index)
        self.depth_bits = depth_bits
        mode = {True: "bayer", False: None, None: None}.get(video, video)  # type: ignore[call-overload]
        if mode not in ("bayer", "ir", None):
            raise InvalidInputError(f"`video` must be 'bayer', 'ir' or None, got {video!r}")
        self.video_mode: Optional[str] = mode
        self.video = mode is not None
        self.transport_kind = transport
        self.timeout_s = float(timeout_s)
        self.command_timeout_s = float(command_timeout_s)
        self.device: Any = None
        self.calibration: Optional[DeviceCalibration] = None
        self.serial: Optional[str] = None
        self._tag = 0
        self._transport: Any = None
        self._asm: Dict[int, Any] = {}
        self._depth_q: Deque[Tuple[bytes, int, int]] = deque()
        self._video_last: Optional[Tuple[bytes, int]] = None
        self._lut: Optional[np.ndarray] = None
        self._next = 0
        self._streaming = False
        #: Depth frames kept while the caller is not reading; older ones are dropped (counted
        #: in :attr:`host_dropped_frames`).
        self.max_queued_frames = 8
        self.host_dropped_frames = 0

    # --- camera command protocol ---------------------------------------------------------
    def command(self, cmd: int, words: Tuple[int, ...] = ()) -> bytes:
        """Send one "GM" command and return the reply's payload (bytes after the 8-byte
        header), checked for magic, command, tag and length (libfreenect's ``src/flags.c``)."""
        usb = _import_usb()
        tag = self._tag
        payload = struct.pack(f"<{len(words)}H", *words)
        msg = struct.pack("<2sHHH", b"GM", len(words), cmd, tag) + payload
        ms = max(1, int(self.command_timeout_s * 1000))
        try:
            sent = self.device.ctrl_transfer(0x40, 0, 0, 0, msg, timeout=ms)
        except usb.core.USBError as exc:
            raise _usb_fault(exc, f"command {cmd:#04x}") from exc
        if sent != len(msg):
            raise SensorError(f"command {cmd:#04x}: sent {sent} of {len(msg)} bytes")
        deadline = time.monotonic() + self.command_timeout_s
        pause = 1e-4
        while True:
            try:
                reply = bytes(self.device.ctrl_transfer(0xC0, 0, 0, 0, 0x200, timeout=ms))
            except usb.core.USBError as exc:
                raise _usb_fault(exc, f"the reply to command {cmd:#04x}") from exc
            if len(reply) not in (0, 0x200):
                break
            if time.monotonic() > deadline:
                raise SensorError(
                    f"the Kinect stopped answering: no reply to command {cmd:#04x} within "
                    f"{self.command_timeout_s:g} s (timeout)"
                )
            time.sleep(pause)
            pause = min(pause * 2, 0.01)
        if len(reply) < 8 or reply[:2] != b"RB":
            raise SensorError(f"command {cmd:#04x}: the reply is not an RB message")
        n_words, r_cmd, r_tag = struct.unpack_from("<HHH", reply, 2)
        if r_cmd != cmd or r_tag != tag or n_words != (len(reply) - 8) // 2:
            raise SensorError(
                f"command {cmd:#04x} tag {tag}: the reply is for command {r_cmd:#04x} tag "
                f"{r_tag} with {n_words} words in {len(reply) - 8} bytes"
            )
        self._tag = (self._tag + 1) & 0xFFFF
        return reply[8:]

    def read_register(self, reg: int) -> int:
        """A camera register's value (command 0x02)."""
        r = self.command(0x02, (reg,))
        if len(r) < 4:
            raise SensorError(f"read register {reg:#06x}: {len(r)}-byte reply, expected 4")
        return struct.unpack_from("<H", r, 2)[0]

    def write_register(self, reg: int, value: int) -> None:
        """Write a camera register (command 0x03)."""
        r = self.command(0x03, (reg, value))
        if r != b"\0\0":
            log.warning("Kinect: write register %#06x=%#06x replied %s", reg, value, r.hex())

    # --- open / close --------------------------------------------------------------------
    def _open(self) -> None:
        usb = _import_usb()
        cams = find_kinects(self.backend)
        if not cams:
            raise SensorError(
                "no Kinect v1 found (USB 045E:02AE / 02BF). Is it plugged in and powered (the "
                "Xbox Kinect needs its mains adapter)? On Linux a normal user also needs the "
                f"udev rule (`rangefuse capture kinect --udev-rule` prints it):\n{UDEV_RULE}"
            )
        if self.index >= len(cams):
            raise SensorError(f"Kinect index {self.index} requested, {len(cams)} found")
        dev = cams[self.index]
        self.device = dev
        try:
            if dev.is_kernel_driver_active(0):  # the in-kernel gspca_kinect driver
                dev.detach_kernel_driver(0)
        except NotImplementedError:
            pass
        except usb.core.USBError as exc:
            raise _usb_fault(exc, "open") from exc
        try:
            self.serial = usb.util.get_string(dev, dev.iSerialNumber) if dev.iSerialNumber else None
        except (usb.core.USBError, ValueError, NotImplementedError):
            self.serial = None
        self._tag = 0
        try:
            self.calibration = self._read_calibration(dev.bcdDevice)
            self._lut = self.calibration.depth_mm_table()
            self._start_streams()
        except BaseException:
            usb.util.dispose_resources(dev)  # a failed open leaves nothing claimed
            raise

    def _read_calibration(self, bcd: int) -> DeviceCalibration:
        pad = self.command(0x16, (0x41, 0, 1, 30, 0))
        pad_info = {}
        if len(pad) >= 8:
            s, e, c = struct.unpack_from("<HHH", pad, 2)
            pad_info = {"start_lines": s, "end_lines": e, "cropping_lines": c}
        fixed = self.command(0x04, (0, 0, 0, 0, 0))
        if len(fixed) < 94 + 16:
            raise SensorError(f"fixed parameters reply is {len(fixed)} bytes, expected >= 110")
        ed, rd, zpd, zpps = struct.unpack_from("<4f", fixed, 94)
        zero_plane = {
            "dcmos_emitter_distance": float(ed),
            "dcmos_rcmos_distance": float(rd),
            "reference_distance": float(zpd),
            "reference_pixel_size": float(zpps),
        }
        if not all(np.isfinite(v) and v > 0 for v in (ed, zpd, zpps)):
            raise SensorError(f"the Kinect reported an unusable zero plane: {zero_plane}")
        reg = self.command(0x16, (0x40, 0, 1, 30, 0))
        shift = self.command(0x16, (0x00, 0, 1, 30, 0))
        if len(shift) < 4:
            raise SensorError(f"constant shift reply is {len(shift)} bytes, expected 4")
        return DeviceCalibration(
            bcd_device=int(bcd),
            zero_plane=zero_plane,
            const_shift=struct.unpack_from("<H", shift, 2)[0],
            pad_info=pad_info,
            registration_table=bytes(reg),
        )

    def _make_transport(self) -> Any:
        from .transport import PyusbTransport, Usb1Transport

        kind = self.transport_kind
        # K4W cameras stream on alternate setting 1 of interface 0 (libfreenect src/usb_libusb10.c).
        alt = 1 if self.device.idProduct == PID_CAMERA_K4W else 0
        if kind == "auto":
            kind = "pyusb" if self.backend is not None else "usb1"
        if kind == "usb1":
            if self.backend is not None:
                raise InvalidInputError(
                    "`transport`='usb1' reaches real devices only; a custom pyusb backend needs "
                    "transport='pyusb'"
                )
            ok, why = Usb1Transport.available()
            if not ok:
                raise SensorError(f"cannot stream from the Kinect: {why}")
            return Usb1Transport(self.device.bus, self.device.address,
                                 product_id=self.device.idProduct, alt_setting=alt)  # fmt: skip
        return PyusbTransport(self.device, alt_setting=alt)

    def _start_streams(self) -> None:
        from .._core import KinectStreamAssembler

        self._asm = {EP_DEPTH: KinectStreamAssembler("depth", DEPTH_FRAME_BYTES[self.depth_bits])}
        if self.video:
            n = IR_FRAME_BYTES if self.video_mode == "ir" else BAYER_FRAME_BYTES
            self._asm[EP_VIDEO] = KinectStreamAssembler("video", n)
        self._transport = self._make_transport()
        # libfreenect queues the transfers first, then writes the registers (cameras.c).
        self._transport.start(dict(self._asm))
        self._streaming = True
        try:
            w = self.write_register
            w(0x105, 0x00)  # projector auto-cycle off
            w(0x06, 0x00)  # depth stream stop/reset
            w(0x12, 0x03 if self.depth_bits == 11 else 0x02)
            w(0x13, 0x01)  # 640x480
            w(0x14, 0x1E)  # 30 fps
            w(0x06, 0x02)  # depth stream start
            w(0x17, 0x00)  # no horizontal flip
            if self.video_mode == "bayer":
                w(0x0C, 0x00)  # Bayer
                w(0x0D, 0x01)  # 640x480
                w(0x0E, 0x1E)  # 30 fps
                w(0x05, 0x01)  # video stream start
                w(0x47, 0x00)
            elif self.video_mode == "ir":
                w(0x19, 0x00)  # IR format
                w(0x1A, 0x01)  # 640x488
                w(0x1B, 0x1E)  # 30 fps
                w(0x105, 0x00)
                w(0x05, 0x03)  # video stream start, IR
                w(0x48, 0x00)
        except BaseException:
            self._stop_streams()
            raise

    def _stop_streams(self) -> None:
        if not self._streaming:
            return
        self._streaming = False
        for reg in (0x05, 0x06) if self.video else (0x06,):
            try:
                self.write_register(reg, 0x00)
            except SensorError:
                break  # unplugged or stalled: nothing to stop
        if self._transport is not None:
            self._transport.stop()

    def _close(self) -> None:
        try:
            self._stop_streams()
        finally:
            if self.device is not None:
                usb = _import_usb()
                usb.util.dispose_resources(self.device)
            self._depth_q.clear()
            self._video_last = None

    # --- frames ----------------------------------------------------------------------------
    def _read(self) -> KinectCapture:
        deadline = time.monotonic() + self.timeout_s
        while not self._depth_q or (self.video and self._video_last is None):
            if time.monotonic() > deadline:
                missing = "depth" if not self._depth_q else "video"
                raise SensorError(
                    f"the Kinect stopped sending frames: no {missing} frame within "
                    f"{self.timeout_s:g} s (timeout); stream stats {self.stats()}"
                )
            for ep, data, ts in self._transport.poll(0.05):
                if ep == EP_DEPTH:
                    if len(self._depth_q) >= self.max_queued_frames:
                        # The caller reads slower than 30 fps: keep the newest frames.
                        self._depth_q.popleft()
                        self.host_dropped_frames += 1
                        log.warning("Kinect: read() is slower than the stream: a frame dropped")
                    self._depth_q.append((data, ts, time.monotonic_ns()))
                else:
                    self._video_last = (data, ts)
        return self._decode(*self._depth_q.popleft())

    def _decode(self, data: bytes, ts: int, host_ns: int) -> KinectCapture:
        import cv2

        from .._core import unpack_kinect_depth

        raw = unpack_kinect_depth(data, 640, 480, self.depth_bits)
        assert self._lut is not None
        # The 10-bit mode's values are not the 11-bit disparities the table is for.
        mm = self._lut[raw] if self.depth_bits == 11 else np.zeros_like(raw)
        rgb = ir = vts = None
        if self._video_last is not None:
            vdata, vts = self._video_last
            if self.video_mode == "ir":
                ir = unpack_kinect_depth(vdata, 640, 488, 10)
            else:
                bayer = np.frombuffer(vdata, np.uint8).reshape(480, 640)
                rgb = cv2.cvtColor(bayer, cv2.COLOR_BayerGB2RGB)
        i = self._next
        self._next += 1
        assert self.calibration is not None
        k = self.calibration.intrinsics()
        return KinectCapture(i, host_ns, raw, mm, rgb, ts, vts, k, ir)

    def stats(self) -> Dict[str, Any]:
        """Counters of the assemblers (per stream) and of the transport."""
        out: Dict[str, Any] = {}
        for ep, asm in self._asm.items():
            out["depth" if ep == EP_DEPTH else "video"] = asm.stats()
        if self._transport is not None:
            out["transport"] = {"name": self._transport.name, **self._transport.stats()}
        out["host_dropped_frames"] = self.host_dropped_frames
        return out

    def info(self) -> Dict[str, Any]:
        """Model, serial, bcdDevice, the device calibration (fakenect layout), intrinsics."""
        cal = self.calibration
        return {
            "model": f"Kinect v1 {cal.model}" if cal else "Kinect v1",
            "serial": self.serial,
            "bcdDevice": cal.bcd_device if cal else None,
            "device_calibration": cal.to_dict() if cal else None,
            "calibration": {"depth_intrinsics": cal.intrinsics().to_dict()} if cal else None,
            "depth_bits": self.depth_bits,
            "video": self.video_mode,
            "transport": self._transport.name if self._transport is not None else None,
        }

    # --- motor ----------------------------------------------------------------------------
    def motor(self) -> KinectMotor | KinectAudioMotor:
        """The motor: model 1414's motor device (:class:`KinectMotor`), or on models 1473 and
        Kinect for Windows the audio device (:class:`KinectAudioMotor`, which needs the audio
        firmware loaded); paired by bus, as libfreenect's sibling search. Both have
        ``set_tilt``, ``set_led``, ``state`` and ``close``."""
        if self.device is None or self.calibration is None:
            raise SensorError("open the Kinect first")
        usb = _import_usb()
        if self.calibration.model != "1414":
            audios = list(
                usb.core.find(find_all=True, backend=self.backend, custom_match=lambda d: (
                    d.idVendor == VENDOR_MICROSOFT and d.idProduct in AUDIO_PRODUCT_IDS))
            )  # fmt: skip
            pick = [a for a in audios if a.bus == self.device.bus] or audios
            if not pick:
                raise SensorError(
                    "this Kinect (bcdDevice %#06x, model 1473 or K4W) has no motor device: its "
                    "motor and LED go through its audio device (045E:02AD; K4W 02BE/02C3/02BB), "
                    "and none was found" % self.calibration.bcd_device
                )
            return KinectAudioMotor(pick[0])
        motors = list(
            usb.core.find(find_all=True, backend=self.backend, idVendor=VENDOR_MICROSOFT,
                          idProduct=PID_MOTOR)
        )  # fmt: skip
        same_bus = [m for m in motors if m.bus == self.device.bus]
        pick = same_bus or motors
        if not pick:
            raise SensorError("no Kinect motor device (045E:02B0) found")
        return KinectMotor(pick[0])
