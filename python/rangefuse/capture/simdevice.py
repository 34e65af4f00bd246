"""A simulated Kinect v1 behind pyusb: a custom ``usb.backend.IBackend``.

pyusb accepts any object implementing ``usb.backend.IBackend`` as ``usb.core.find(...,
backend=...)`` (pyusb's ``usb/backend/__init__.py`` and its ``tests/test_find.py``). This
one enumerates a Kinect v1 camera (045E:02AE) and, for model 1414, its motor (045E:02B0), and
answers at the USB boundary exactly what the real device answers there:

- vendor control transfers carrying the camera's "GM" commands (read/write register, fixed
  parameters with the zero-plane block, algorithm parameters: pad info, registration table,
  constant shift), replying "RB" with the command and tag echoed; the first poll for a reply
  returns nothing, as a busy device does;
- isochronous reads on 0x82 (depth) and 0x81 (video) once the stream registers are written, filled
  as libusb fills them: packet *i* of a transfer at byte ``i * wMaxPacketSize``, the call returning
  only the byte total (pyusb's iso_read in ``usb/backend/libusb1.py``). Each packet is a 12-byte
  header plus payload cut from frames of a :class:`rangefuse.simulate.SimulatedKinect` (the raw
  disparity packed with the device's 11- or 10-bit layout, the colour image as its GRBG Bayer
  mosaic);
- the motor's tilt, LED and state requests; string descriptors (serial numbers);
- on models 1473 and K4W, the NUI audio device (045E:02AD; K4W 02C3 with its firmware, 02BE
  without) instead of a motor device: with its firmware loaded it shows 2 interfaces and
  answers the motor's bulk commands on endpoints 0x01/0x81 (tilt 0x803B, LED 0x10, state
  0x8032 with a 104-byte reply, each followed by a 12-byte status; libfreenect's ``src/tilt.c``,
  libfreenect ``src/tilt.c``); without it, 1 interface and no answers. No firmware is involved:
  the simulation only changes the descriptors.

Faults for tests: packet loss, reordering, corrupt headers, a device unplugged after some
frames (every call then fails with ENODEV, as libusb reports a vanished device), a device that
stops answering (control replies never come, iso reads time out), permission denied at
open (EACCES), and an audio device that does not answer, or answers with a bad status or
magic.

The simulated device's zero-plane parameters define its disparity model: the scene is sampled
with ``1/z = a raw + b`` where ``a, b`` follow from the zero plane and constant shift through
libfreenect's depth formula (``src/registration.c``), so that a driver converting raw values with
the device's own calibration recovers the simulated depths.
"""

from __future__ import annotations

import array
import errno
import math
import struct
from collections import deque
from dataclasses import dataclass, field
from typing import Any, Deque, Dict, Iterator, List, Optional, Tuple

import numpy as np

from ..camera import Intrinsics
from ..errors import InvalidInputError, MissingDependencyError

try:  # pyusb is a runtime dependency; its backend module loads no native library
    from usb.backend import IBackend as _IBackend
except ImportError:  # pragma: no cover
    _IBackend = object  # type: ignore[misc,assignment]

__all__ = ["SimulatedKinectBackend", "ZeroPlane", "zero_plane_disparity_model"]

VENDOR_MICROSOFT = 0x045E
PID_CAMERA = 0x02AE
PID_MOTOR = 0x02B0
PID_CAMERA_K4W = 0x02BF
PID_AUDIO = 0x02AD
PID_AUDIO_K4W, PID_AUDIO_K4W_FIRMWARE = 0x02BE, 0x02C3  # libfreenect freenect_internal.h
AUDIO_CMD_MAGIC, AUDIO_REPLY_MAGIC = 0x06022009, 0x0A6FE000

#: The default zero-plane block: typical values of a Kinect v1 (reference distance 120 cm,
#: reference pixel size 0.1042 mm, emitter distance 7.5 cm, cmos distance 2.4 cm; the values
#: libfreenect-based tools commonly print; an assumption, not one device's dump).
DEFAULT_ZERO_PLANE = {
    "dcmos_emitter_distance": 7.5,
    "dcmos_rcmos_distance": 2.4,
    "reference_distance": 120.0,
    "reference_pixel_size": 0.1042,
}
DEFAULT_CONST_SHIFT = 200


@dataclass(frozen=True)
class ZeroPlane:
    """The zero-plane block of the fixed-parameters reply (floats, the device's units: cm for
    distances, mm for the pixel size) and the constant shift."""

    dcmos_emitter_distance: float = DEFAULT_ZERO_PLANE["dcmos_emitter_distance"]
    dcmos_rcmos_distance: float = DEFAULT_ZERO_PLANE["dcmos_rcmos_distance"]
    reference_distance: float = DEFAULT_ZERO_PLANE["reference_distance"]
    reference_pixel_size: float = DEFAULT_ZERO_PLANE["reference_pixel_size"]
    const_shift: int = DEFAULT_CONST_SHIFT


def zero_plane_disparity_model(zp: ZeroPlane) -> tuple[float, float]:
    """``(a, b)`` in 1/m with ``1/z = a raw + b``, equivalent to libfreenect's depth formula.

    libfreenect (``src/registration.c``): ``m = zpps (raw/4 - cs - 0.375)``,
    ``depth_mm = 10 zpd D / (D - m)``, hence ``1/depth_mm = 1/(10 zpd) - m / (10 zpd D)``,
    linear in raw.
    """
    zpd, zpps, dd = zp.reference_distance, zp.reference_pixel_size, zp.dcmos_emitter_distance
    a_mm = -zpps / (40.0 * zpd * dd)
    b_mm = 1.0 / (10.0 * zpd) + zpps * (zp.const_shift + 0.375) / (10.0 * zpd * dd)
    return a_mm * 1000.0, b_mm * 1000.0


def device_intrinsics(zp: ZeroPlane) -> Intrinsics:
    """The depth camera's pinhole model implied by the zero plane, as libfreenect's
    camera-to-world uses it: ``x = (u - 320) * 2 zpps z / zpd`` (``src/registration.c``), i.e.
    ``f = zpd / (2 zpps)`` px (zpd in cm, zpps in mm give px at VGA), principal point (320, 240)."""
    f = zp.reference_distance / (2.0 * zp.reference_pixel_size)
    return Intrinsics(f, f, 320.0, 240.0, 640, 480)


# --- descriptors: every field pyusb copies (usb/core.py) ------------------------------------
@dataclass
class _EndpointDesc:
    bEndpointAddress: int
    wMaxPacketSize: int
    bmAttributes: int = 1  # isochronous
    bLength: int = 7
    bDescriptorType: int = 5
    bInterval: int = 1
    bRefresh: int = 0
    bSynchAddress: int = 0
    extra_descriptors: list = field(default_factory=list)


@dataclass
class _InterfaceDesc:
    bNumEndpoints: int
    bInterfaceNumber: int = 0
    bAlternateSetting: int = 0
    bLength: int = 9
    bDescriptorType: int = 4
    bInterfaceClass: int = 0xFF
    bInterfaceSubClass: int = 0xFF
    bInterfaceProtocol: int = 0xFF
    iInterface: int = 0
    extra_descriptors: list = field(default_factory=list)


@dataclass
class _ConfigDesc:
    bNumInterfaces: int = 1
    bLength: int = 9
    bDescriptorType: int = 2
    wTotalLength: int = 32
    bConfigurationValue: int = 1
    iConfiguration: int = 0
    bmAttributes: int = 0xC0
    bMaxPower: int = 250
    extra_descriptors: list = field(default_factory=list)


@dataclass
class _DeviceDesc:
    idProduct: int
    bcdDevice: int
    address: int
    serial: str
    product: str
    idVendor: int = VENDOR_MICROSOFT
    bLength: int = 18
    bDescriptorType: int = 1
    bcdUSB: int = 0x0200
    bDeviceClass: int = 0
    bDeviceSubClass: int = 0
    bDeviceProtocol: int = 0
    bMaxPacketSize0: int = 64
    iManufacturer: int = 1
    iProduct: int = 2
    iSerialNumber: int = 3
    bNumConfigurations: int = 1
    bus: int = 1
    port_number: int = 1
    port_numbers: tuple = (1, 1)
    speed: int = 3  # high speed


class _Handle:
    def __init__(self, dev: "_SimDevice") -> None:
        self.dev = dev


def _usb_error(msg: str, code: int) -> Exception:
    import usb.core

    if code == errno.ETIMEDOUT:
        return usb.core.USBTimeoutError(msg, error_code=-7, errno=errno.ETIMEDOUT)
    return usb.core.USBError(msg, errno=code)


class _PacketStream:
    """Endless packets of one stream: frame after frame, 12-byte header + payload."""

    def __init__(self, base: int, payload_len: int, frames: Iterator[bytes], tick: int) -> None:
        self.base, self.payload_len, self.frames, self.tick = base, payload_len, frames, tick
        self.seq = 0
        self.timestamp = 0
        self.frames_sent = 0
        self._pending: List[bytes] = []

    def _fill(self) -> None:
        data = next(self.frames)
        n = math.ceil(len(data) / self.payload_len)
        self.timestamp = (self.timestamp + self.tick) & 0xFFFFFFFF
        for i in range(n):
            pos = 1 if i == 0 else (5 if i == n - 1 else 2)
            # magic, pad, flag, unknown, seq, unknown(2), timestamp (u32 LE): libfreenect's layout
            hdr = struct.pack(
                "<2sBBBBHI", b"RB", 0, self.base | pos, 0, self.seq & 0xFF, 0, self.timestamp
            )
            self.seq += 1
            chunk = data[i * self.payload_len : (i + 1) * self.payload_len]
            self._pending.append(hdr + chunk)
        self.frames_sent += 1

    def next_packet(self) -> bytes:
        if not self._pending:
            self._fill()
        return self._pending.pop(0)


class _SimDevice:
    def __init__(self, desc: _DeviceDesc, kind: str, endpoints: List[_EndpointDesc],
                 n_interfaces: int = 1) -> None:  # fmt: skip
        self.desc = desc
        self.kind = kind  # "camera", "motor" or "audio"
        self.endpoints = endpoints  # all on interface 0
        self.intf = _InterfaceDesc(bNumEndpoints=len(endpoints))
        self.config = _ConfigDesc(bNumInterfaces=n_interfaces)


class SimulatedKinectBackend(_IBackend):
    """A pyusb backend serving one simulated Kinect v1 (see the module docstring).

    Parameters
    ----------
    scene : rangefuse.simulate.TerrainScene, optional
        What the device sees; default ``terrain_scene(seed)``.
    seed : int
        Seeds the scene (when not given), the sensor noise and the faults.
    model : {"1414", "1473", "k4w"}
        1414 (bcdDevice 0x010B) has a motor device; 1473 has none (and a 334-byte fixed
        parameters reply) but an audio device (045E:02AD) that carries the motor's commands;
        "k4w" is a Kinect for Windows camera (045E:02BF) that streams only on alternate
        setting 1 of interface 0, with its audio device (02C3, or 02BE without firmware).
    zero_plane : ZeroPlane, optional
        The device's calibration block; default :data:`DEFAULT_ZERO_PLANE`.
    loss_rate, reorder_rate, corrupt_rate : float
        Per-packet probabilities of dropping a packet, swapping it with the next one, and
        damaging its header (bad magic or another stream's flag).
    unplug_after_frames : int, optional
        After this many depth frames have been served, the device is gone (ENODEV everywhere).
    stall_after_frames : int, optional
        After this many depth frames, iso reads time out and command replies never come.
    mute : bool
        The camera never replies to commands (a device that does not answer).
    permission_denied : bool
        Opening fails with EACCES (no udev rule).
    present : bool
        False: no device is enumerated.
    audio_firmware : bool
        Models 1473 / k4w: the audio device has its firmware loaded (2 interfaces, answers the
        motor commands); False: 1 interface, as it comes up (bootloader), no answers.
    audio_fault : {None, "mute", "bad_status", "bad_magic"}
        The audio device accepts commands but never answers (bulk reads time out), or answers
        every command with status 1, or with a wrong status magic.
    """

    def __init__(
        self,
        scene: Any = None,
        *,
        seed: int = 0,
        model: str = "1414",
        zero_plane: Optional[ZeroPlane] = None,
        loss_rate: float = 0.0,
        reorder_rate: float = 0.0,
        corrupt_rate: float = 0.0,
        unplug_after_frames: Optional[int] = None,
        stall_after_frames: Optional[int] = None,
        mute: bool = False,
        permission_denied: bool = False,
        present: bool = True,
        audio_firmware: bool = True,
        audio_fault: Optional[str] = None,
    ) -> None:
        if _IBackend is object:  # pragma: no cover - pyusb is a dependency
            raise MissingDependencyError("the simulated Kinect needs pyusb (pip install pyusb)")
        if model not in ("1414", "1473", "k4w"):
            raise InvalidInputError(f"`model` must be '1414', '1473' or 'k4w', got {model!r}")
        for name, v in (("loss_rate", loss_rate), ("reorder_rate", reorder_rate),
                        ("corrupt_rate", corrupt_rate)):  # fmt: skip
            if not (0.0 <= v < 1.0):
                raise InvalidInputError(f"`{name}` must be in [0, 1), got {v}")
        if audio_fault not in (None, "mute", "bad_status", "bad_magic"):
            raise InvalidInputError(
                f"`audio_fault` must be None, 'mute', 'bad_status' or 'bad_magic', got "
                f"{audio_fault!r}"
            )
        self.seed = int(seed)
        self.model = model
        zp = zero_plane if zero_plane is not None else ZeroPlane()
        # The device sends 32-bit floats: the model uses the values as the driver receives them.
        self.zero_plane = ZeroPlane(
            *(float(np.float32(getattr(zp, k))) for k in (
                "dcmos_emitter_distance", "dcmos_rcmos_distance", "reference_distance",
                "reference_pixel_size")),
            const_shift=int(zp.const_shift),
        )  # fmt: skip
        self.loss_rate, self.reorder_rate, self.corrupt_rate = loss_rate, reorder_rate, corrupt_rate
        self.unplug_after_frames = unplug_after_frames
        self.stall_after_frames = stall_after_frames
        self.mute = mute
        self.permission_denied = permission_denied
        self.present = present
        self._scene = scene
        self._rng = np.random.default_rng([self.seed, 0x5D5])
        self.unplugged = False
        self.stalled = False
        self.registers: Dict[int, int] = {}
        self.tilt_half_deg = 0
        self.led = 0
        self.audio_firmware = bool(audio_firmware)
        self.audio_fault = audio_fault
        #: The motor commands the audio device received: (tag, cmd, arg1, arg2 or None).
        self.audio_commands: List[Tuple[int, int, int, Optional[int]]] = []
        self._audio_out: Deque[bytes] = deque()
        self._reply: Optional[bytes] = None
        self._reply_polls = 0
        self._sensor: Any = None
        self._streams: Dict[int, _PacketStream] = {}
        self._held: Dict[int, bytes] = {}
        self.frames_served = {"depth": 0, "video": 0}
        self.packets_served = {"depth": 0, "video": 0}
        self.faults = {"lost": 0, "reordered": 0, "corrupted": 0}
        serial = f"A00{self.seed:013d}"
        # K4W (045E:02BF) streams on alternate setting 1; its setting 0 carries no endpoints
        # here (an assumption: the stored sources only say libfreenect selects setting 1).
        self.alt_streaming = 1 if model == "k4w" else 0
        self.alt = 0
        self._camera = _SimDevice(
            _DeviceDesc(PID_CAMERA_K4W if model == "k4w" else PID_CAMERA,
                        0x010B if model == "1414" else 0x010F, 2,
                        serial if model == "1414" else "0" * 16, "Xbox NUI Camera"),
            "camera",
            [_EndpointDesc(0x81, 1920), _EndpointDesc(0x82, 1760)],
        )  # fmt: skip
        self._devices = [self._camera]
        if model == "1414":
            self._devices.append(
                _SimDevice(_DeviceDesc(PID_MOTOR, 0x0100, 3, serial, "Xbox NUI Motor"), "motor", [])
            )
        else:
            # The audio device: bulk OUT 0x01 / IN 0x81 on interface 0 (libfreenect src/tilt.c);
            # with the firmware loaded a second interface appears (its audio streams are not
            # simulated). K4W changes its id with the firmware (02BE -> 02C3).
            pid = PID_AUDIO
            if model == "k4w":
                pid = PID_AUDIO_K4W_FIRMWARE if self.audio_firmware else PID_AUDIO_K4W
            self._devices.append(
                _SimDevice(_DeviceDesc(pid, 0x0100, 4, serial, "Xbox NUI Audio"), "audio",
                           [_EndpointDesc(0x01, 512, bmAttributes=2),
                            _EndpointDesc(0x81, 512, bmAttributes=2)],
                           n_interfaces=2 if self.audio_firmware else 1)
            )  # fmt: skip

    # --- the simulation behind the streams ------------------------------------------------
    def disparity_model(self) -> tuple[float, float]:
        """``(a, b)`` of the served disparities (from the zero plane)."""
        return zero_plane_disparity_model(self.zero_plane)

    def truth_sensor(self) -> Any:
        """A fresh :class:`rangefuse.simulate.SimulatedKinect` identical to the one whose frames
        are served (frame ``i`` of the depth stream is its frame ``i``): ground truth for tests.
        The scene is built once and shared."""
        from ..simulate import KinectV1, SimulatedKinect, terrain_scene

        if self._scene is None:
            self._scene = terrain_scene(self.seed)
        a, b = self.disparity_model()
        km = KinectV1(intrinsics=device_intrinsics(self.zero_plane), disparity_a=a, disparity_b=b)
        return SimulatedKinect(self._scene, km, seed=self.seed)

    def sensor(self) -> Any:
        """The :class:`rangefuse.simulate.SimulatedKinect` being served (opened on first use)."""
        if self._sensor is None:
            self._sensor = self.truth_sensor()
            self._sensor.open()
        return self._sensor

    def _depth_frames(self) -> Iterator[bytes]:
        from .._core import pack_kinect_depth

        bits = 11 if self.registers.get(0x12, 3) == 3 else 10
        s = self.sensor()
        while True:
            f = s.read()
            raw = f.raw_disparity.ravel()
            if bits == 10:
                raw = np.minimum(raw, 1023).astype(np.uint16)
            self._video_next = f
            yield pack_kinect_depth(np.ascontiguousarray(raw, dtype=np.uint16), bits)
            self.frames_served["depth"] += 1

    def _video_frames(self) -> Iterator[bytes]:
        from ..simulate import rgb_to_bayer

        s = self.sensor()
        while True:
            f = getattr(self, "_video_next", None)
            if f is None:
                f = s.read()
            yield rgb_to_bayer(f.rgb).tobytes()
            self.frames_served["video"] += 1

    @staticmethod
    def ir_image(rgb: np.ndarray) -> np.ndarray:
        """The simulated IR frame of a colour frame: its luminance scaled to 10 bits, 640x488
        (the last row repeated 8 times), (488, 640) uint16. A stand-in (no speckle), enough to
        check the IR stream's format and to calibrate on boards."""
        lum = rgb.astype(np.float64) @ np.array([0.299, 0.587, 0.114])
        ir = np.clip(np.rint(lum * 4.0), 0, 1023).astype(np.uint16)
        return np.vstack([ir, np.repeat(ir[-1:], 8, axis=0)])

    def _ir_frames(self) -> Iterator[bytes]:
        from .._core import pack_kinect_depth

        s = self.sensor()
        while True:
            f = getattr(self, "_video_next", None)
            if f is None:
                f = s.read()
            yield pack_kinect_depth(self.ir_image(f.rgb).ravel(), 10)
            self.frames_served["video"] += 1

    # --- IBackend: enumeration and descriptors ------------------------------------------
    def enumerate_devices(self):  # noqa: D102
        return list(self._devices) if self.present else []

    def get_device_descriptor(self, dev):  # noqa: D102
        return dev.desc

    def get_configuration_descriptor(self, dev, config):  # noqa: D102
        if config != 0:
            raise IndexError("configuration index out of range")
        return dev.config

    def _n_alts(self, dev: _SimDevice) -> int:
        return 1 + (self.alt_streaming if dev.kind == "camera" else 0)

    def _endpoints(self, dev: _SimDevice, alt: int, intf: int = 0) -> List[_EndpointDesc]:
        if intf != 0:
            return []  # the audio device's second interface: its streams are not simulated
        return dev.endpoints if alt == (self.alt_streaming if dev.kind == "camera" else 0) else []

    def get_interface_descriptor(self, dev, intf, alt, config):  # noqa: D102
        if not (0 <= intf < dev.config.bNumInterfaces) or config != 0:
            raise IndexError("interface index out of range")
        if not (0 <= alt < (self._n_alts(dev) if intf == 0 else 1)):
            raise IndexError("interface index out of range")
        n = len(self._endpoints(dev, alt, intf))
        return _InterfaceDesc(bNumEndpoints=n, bInterfaceNumber=intf, bAlternateSetting=alt)

    def get_endpoint_descriptor(self, dev, ep, intf, alt, config):  # noqa: D102
        ok = 0 <= intf < dev.config.bNumInterfaces and 0 <= alt < self._n_alts(dev)
        eps = self._endpoints(dev, alt, intf) if ok else []
        if config != 0 or not (0 <= ep < len(eps)):
            raise IndexError("endpoint index out of range")
        return eps[ep]

    def get_parent(self, dev):  # noqa: D102
        return None

    def _check(self, dev: _SimDevice) -> None:
        if self.unplugged:
            raise _usb_error("No such device (it may have been disconnected)", errno.ENODEV)

    def open_device(self, dev):  # noqa: D102
        self._check(dev)
        if self.permission_denied:
            raise _usb_error("Access denied (insufficient permissions)", errno.EACCES)
        if dev.kind == "camera":
            # Ray-cast the scene now, before the driver's timed exchanges begin: the real
            # device has its frames ready; the simulation should not look like a slow device.
            self.sensor()
        return _Handle(dev)

    def close_device(self, dev_handle):  # noqa: D102
        pass

    def set_configuration(self, dev_handle, config_value):  # noqa: D102
        self._check(dev_handle.dev)

    def get_configuration(self, dev_handle):  # noqa: D102
        self._check(dev_handle.dev)
        return 1

    def set_interface_altsetting(self, dev_handle, intf, altsetting):  # noqa: D102
        self._check(dev_handle.dev)
        if intf != 0 or not (0 <= altsetting < self._n_alts(dev_handle.dev)):
            raise _usb_error("Invalid parameter (no such alternate setting)", errno.EINVAL)
        self.alt = altsetting

    def claim_interface(self, dev_handle, intf):  # noqa: D102
        self._check(dev_handle.dev)
        if not (0 <= intf < dev_handle.dev.config.bNumInterfaces):
            raise _usb_error("Entity not found (no such interface)", errno.ENOENT)

    def release_interface(self, dev_handle, intf):  # noqa: D102
        pass

    def is_kernel_driver_active(self, dev_handle, intf):  # noqa: D102
        return False

    def detach_kernel_driver(self, dev_handle, intf):  # noqa: D102
        pass

    def attach_kernel_driver(self, dev_handle, intf):  # noqa: D102
        pass

    def reset_device(self, dev_handle):  # noqa: D102
        pass

    def clear_halt(self, dev_handle, ep):  # noqa: D102
        pass

    # --- control transfers --------------------------------------------------------------
    def ctrl_transfer(self, dev_handle, bmRequestType, bRequest, wValue, wIndex, data, timeout):  # noqa: D102,N803
        dev = dev_handle.dev
        self._check(dev)
        if bmRequestType == 0x80 and bRequest == 6 and (wValue >> 8) == 3:
            return self._string_descriptor(dev, wValue & 0xFF, data)
        if dev.kind == "motor":
            return self._motor(bmRequestType, bRequest, wValue, data)
        if dev.kind == "audio":
            raise _usb_error("Pipe error (request not supported)", errno.EPIPE)
        if bmRequestType == 0x40 and bRequest == 0:
            if self.stalled:
                raise _usb_error("Operation timed out", errno.ETIMEDOUT)
            self._command(bytes(data))
            return len(data)
        if bmRequestType == 0xC0 and bRequest == 0:
            if self.stalled:
                raise _usb_error("Operation timed out", errno.ETIMEDOUT)
            # The first poll finds the device still busy (libfreenect polls until a reply).
            if self._reply is None or self.mute or self._reply_polls == 0:
                self._reply_polls += 1
                return 0
            n = min(len(self._reply), len(data))
            data[:n] = array.array("B", self._reply[:n])
            self._reply = None
            return n
        raise _usb_error("Pipe error (request not supported)", errno.EPIPE)

    def _string_descriptor(self, dev: _SimDevice, index: int, data) -> int:
        if index == 0:
            payload = struct.pack("<BBH", 4, 3, 0x0409)
        else:
            text = {1: "Microsoft", 2: dev.desc.product, 3: dev.desc.serial}.get(index, "")
            enc = text.encode("utf-16-le")
            payload = bytes([2 + len(enc), 3]) + enc
        n = min(len(payload), len(data))
        data[:n] = array.array("B", payload[:n])
        return n

    def _command(self, msg: bytes) -> None:
        if len(msg) < 8 or msg[:2] != b"GM":
            self._reply = None
            return
        length_words, cmd, tag = struct.unpack_from("<HHH", msg, 2)
        words = struct.unpack_from(f"<{length_words}H", msg, 8) if length_words else ()
        payload = b""
        if cmd == 0x02 and words:  # read register: 4 bytes, value in the 2nd word
            payload = struct.pack("<HH", 0, self.registers.get(words[0], 0))
        elif cmd == 0x03 and len(words) >= 2:  # write register
            reg, value = words[0], words[1]
            self.registers[reg] = value
            self._on_register(reg, value)
            payload = struct.pack("<H", 0)
        elif cmd == 0x04:  # fixed parameters: zero plane at byte 94 of the reply payload
            size = 322 if self.model == "1414" else 334
            buf = bytearray(size)
            zp = self.zero_plane
            struct.pack_into(
                "<4f", buf, 94, zp.dcmos_emitter_distance, zp.dcmos_rcmos_distance,
                zp.reference_distance, zp.reference_pixel_size,
            )  # fmt: skip
            payload = bytes(buf)
        elif cmd == 0x16 and words:  # algorithm parameters
            param = words[0]
            if param == 0x00:
                payload = struct.pack("<HH", 0, self.zero_plane.const_shift)
            elif param == 0x41:
                payload = struct.pack("<HHHH", 0, 0, 0, 0)  # pad info: no padding
            elif param == 0x40:
                payload = bytes(2) + bytes((i * 7) & 0xFF for i in range(116))
            else:
                payload = bytes(4)
        elif cmd == 0x95 and len(words) >= 3:  # CMOS register
            payload = struct.pack("<HHH", 0, 0, words[2] if words[1] & 0x8000 else 0)
        else:
            payload = bytes(2)
        self._reply = struct.pack("<2sHHH", b"RB", len(payload) // 2, cmd, tag) + payload
        self._reply_polls = 0

    def _on_register(self, reg: int, value: int) -> None:
        # Stream starts and stops (libfreenect src/cameras.c).
        if reg == 0x06:
            if value == 2:
                self._streams[0x82] = _PacketStream(0x70, 1748, self._depth_frames(), 2_000_000)
            else:
                self._streams.pop(0x82, None)
        elif reg == 0x05:
            if value == 1:
                self._streams[0x81] = _PacketStream(0x80, 1908, self._video_frames(), 2_000_000)
            elif value == 3:
                self._streams[0x81] = _PacketStream(0x80, 1908, self._ir_frames(), 2_000_000)
            else:
                self._streams.pop(0x81, None)

    def _gravity_counts(self) -> Tuple[int, int, int]:
        # Gravity in the device frame for the current tilt: 819 counts per g (level: (0, -819, 0)).
        t = math.radians(self.tilt_half_deg / 2.0)
        return 0, int(round(-819 * math.cos(t))), int(round(819 * math.sin(t)))

    def _motor(self, bm: int, req: int, value: int, data) -> int:
        if bm == 0x40 and req == 0x31:
            v = value - 0x10000 if value >= 0x8000 else value
            self.tilt_half_deg = max(-62, min(62, v))
            return 0
        if bm == 0x40 and req == 0x06:
            self.led = value
            return 0
        if bm == 0xC0 and req == 0x32:
            ax, ay, az = self._gravity_counts()
            state = struct.pack(">2shhhbB", b"\0\0", ax, ay, az, self.tilt_half_deg, 0)
            n = min(len(state), len(data))
            data[:n] = array.array("B", state[:n])
            return n
        raise _usb_error("Pipe error (request not supported)", errno.EPIPE)

    # --- isochronous reads ----------------------------------------------------------------
    def iso_read(self, dev_handle, ep, intf, buff, timeout):  # noqa: D102
        self._check(dev_handle.dev)
        if self.stalled:
            raise _usb_error("Operation timed out", errno.ETIMEDOUT)
        if self.alt != self.alt_streaming:
            raise _usb_error("Pipe error (endpoint not in the current alternate setting)",
                             errno.EPIPE)  # fmt: skip
        stream = self._streams.get(ep)
        if stream is None:
            return 0  # stream not started: empty packets
        slot = next(e.wMaxPacketSize for e in dev_handle.dev.endpoints if e.bEndpointAddress == ep)
        name = "depth" if ep == 0x82 else "video"
        view = memoryview(buff).cast("B")
        total = 0
        n_slots = len(view) // slot
        for i in range(n_slots):
            if ep == 0x82:
                served = self.frames_served["depth"]
                if self.unplug_after_frames is not None and served >= self.unplug_after_frames:
                    self.unplugged = True
                    raise _usb_error("No such device (it may have been disconnected)", errno.ENODEV)
                if self.stall_after_frames is not None and served >= self.stall_after_frames:
                    self.stalled = True
                    raise _usb_error("Operation timed out", errno.ETIMEDOUT)
            pkt = self._held.pop(ep, None) or stream.next_packet()
            r = self._rng.random(3)
            if r[0] < self.loss_rate:
                self.faults["lost"] += 1
                continue
            if r[1] < self.reorder_rate and ep not in self._held:
                self._held[ep] = pkt  # sent after the next one
                pkt = stream.next_packet()
                self.faults["reordered"] += 1
            if r[2] < self.corrupt_rate:
                b = bytearray(pkt)
                b[0 if self._rng.random() < 0.5 else 3] ^= 0x5A
                pkt = bytes(b)
                self.faults["corrupted"] += 1
            view[i * slot : i * slot + len(pkt)] = pkt
            if len(pkt) < slot:
                view[i * slot + len(pkt) : (i + 1) * slot] = bytes(slot - len(pkt))
            total += len(pkt)
            self.packets_served[name] += 1
        return total

    # --- bulk transfers: the audio device's motor commands (1473 / K4W) -------------------
    def bulk_write(self, dev_handle, ep, intf, data, timeout):  # noqa: D102
        dev = dev_handle.dev
        self._check(dev)
        if dev.kind != "audio" or ep != 0x01:
            raise _usb_error("Pipe error (no such bulk endpoint)", errno.EPIPE)
        self._audio_command(bytes(data))
        return len(data)

    def bulk_read(self, dev_handle, ep, intf, buff, timeout):  # noqa: D102
        dev = dev_handle.dev
        self._check(dev)
        if dev.kind != "audio" or ep != 0x81:
            raise _usb_error("Pipe error (no such bulk endpoint)", errno.EPIPE)
        if not self._audio_out:
            # Nothing to send: libusb gives up when the transfer's timeout expires.
            raise _usb_error("Operation timed out", errno.ETIMEDOUT)
        msg = self._audio_out.popleft()
        view = memoryview(buff).cast("B")
        if len(msg) > len(view):
            raise _usb_error("Overflow (the reply is longer than the buffer)", errno.EOVERFLOW)
        view[: len(msg)] = msg
        return len(msg)

    def _audio_command(self, msg: bytes) -> None:
        # Without its firmware the device does not know these commands: no answer.
        if not self.audio_firmware or self.audio_fault == "mute" or len(msg) < 16:
            return
        magic, tag, arg1, cmd = struct.unpack_from("<4I", msg)
        if magic != AUDIO_CMD_MAGIC:
            return
        arg2 = struct.unpack_from("<i", msg, 16)[0] if len(msg) >= 20 else None
        self.audio_commands.append((tag, cmd, arg1, arg2))
        status = 0
        if cmd == 0x803B and arg2 is not None:  # tilt, whole degrees
            self.tilt_half_deg = 2 * max(-31, min(31, arg2))
        elif cmd == 0x10 and arg2 is not None:  # LED: the audio device's own codes 1..4
            if 1 <= arg2 <= 4:
                self.led = arg2
            else:
                status = 1
        elif cmd == 0x8032 and arg1 == 0x68:  # state: 104 bytes, then the status
            state = bytearray(0x68)
            struct.pack_into("<4i", state, 16, *self._gravity_counts(), self.tilt_half_deg // 2)
            self._audio_out.append(bytes(state))
        else:
            status = 1  # an unknown command (the real device's answer is not documented)
        if self.audio_fault == "bad_status":
            status = 1
        magic_out = 0x0BADF00D if self.audio_fault == "bad_magic" else AUDIO_REPLY_MAGIC
        self._audio_out.append(struct.pack("<3I", magic_out, tag, status))
