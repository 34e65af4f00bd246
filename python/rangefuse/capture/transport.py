"""Moving the Kinect's isochronous streams from USB into the frame assemblers.

Two transports, one contract (:class:`StreamTransport`): ``start(assemblers)`` with one
:class:`rangefuse._core.KinectStreamAssembler` per endpoint (0x82 depth, 0x81 video),
``poll(timeout_s)`` returning the frames completed so far as ``(endpoint, bytes, device
timestamp)``, ``stop()``.

- :class:`Usb1Transport` is the one for real devices. The streams need about 7 300 depth and 4 900
  video packets a second at 30 fps (242 and 162 packets a frame; libfreenect's
  ``src/usb_libusb10.h``), and packets are lost whenever no transfer is queued. python-libusb1
  (``import usb1``, the ``libusb1`` package) submits many asynchronous isochronous transfers at once
  (per endpoint 16 transfers of 16 packets on Linux, 8 of 32 on Windows, 4 of 128 on macOS:
  libfreenect's queues, :data:`QUEUE_BY_OS`) and reports each packet's
  ``actual_length``; the completion callback hands the whole transfer to the Rust assembler in one
  call and resubmits it.
- :class:`PyusbTransport` reads through pyusb's ``Device.read`` on the iso endpoint. pyusb
  submits one synchronous transfer per call and returns only the byte total (its libusb1
  backend's ``_IsoTransferHandler``), so it loses packets between calls
  on real hardware and cannot tell packet lengths. It recovers them from the headers (every
  start or middle packet is full; an end packet carries the rest of the frame) and checks the
  sum against the total; a transfer that does not add up is skipped whole, and the assembler
  counts the frame it breaks. It exists for the simulated device (a pyusb backend, so the
  real driver code runs in tests) and as a fallback where libusb1's async API is unusable.
"""

from __future__ import annotations

import array
import errno
import logging
import time
from collections import deque
from typing import Any, Deque, Dict, List, Optional, Protocol, Tuple

from ..errors import MissingDependencyError, SensorError

__all__ = ["QUEUE_BY_OS", "PyusbTransport", "StreamTransport", "Usb1Transport", "iso_slot_len",
           "queue_for"]  # fmt: skip

log = logging.getLogger("rangefuse.capture")

#: Endpoints of the camera's interface 0 (libfreenect's src/usb_libusb10.c).
EP_VIDEO, EP_DEPTH = 0x81, 0x82
_PAYLOAD = {EP_DEPTH: 1748, EP_VIDEO: 1908}
_HEADER = 12

Frames = List[Tuple[int, bytes, int]]

#: Isochronous queue per operating system, ``(transfers in flight, packets per transfer)`` per
#: endpoint: libfreenect's ``src/usb_libusb10.h`` (its rule: packets x transfers <= 1000,
#: packets a multiple of 8). macOS's USB stack drops packets with many small transfers and
#: wants few large ones; Windows (WinUSB/libusbK) 32 x 8; Linux 16 x 16.
QUEUE_BY_OS: Dict[str, Tuple[int, int]] = {"darwin": (4, 128), "win32": (8, 32), "linux": (16, 16)}


def queue_for(platform: Optional[str] = None) -> Tuple[int, int]:
    """``(transfers, packets)`` for ``platform`` (default ``sys.platform``; others: Linux's).

    Examples
    --------
    >>> queue_for("darwin"), queue_for("win32"), queue_for("freebsd13")
    ((4, 128), (8, 32), (16, 16))
    """
    import sys

    plat = sys.platform if platform is None else platform
    return QUEUE_BY_OS.get(plat, QUEUE_BY_OS["linux"])


class StreamTransport(Protocol):
    """What the Kinect driver needs from a transport."""

    name: str

    def start(self, assemblers: Dict[int, Any]) -> None:
        """Begin moving packets of each endpoint into its assembler."""

    def poll(self, timeout_s: float) -> Frames:
        """Frames completed since the last call, waiting at most ``timeout_s`` for events."""

    def stop(self) -> None:
        """Stop and release everything (safe to call twice)."""

    def stats(self) -> Dict[str, int]:
        """Transport-level counters."""


def iso_slot_len(w_max_packet_size: int) -> int:
    """Bytes per isochronous packet slot from ``wMaxPacketSize``: bits 0-10 the size, bits
    11-12 the extra transactions per microframe (USB 2.0 spec, 9.6.6)."""
    return (w_max_packet_size & 0x7FF) * (1 + ((w_max_packet_size >> 11) & 0x3))


def _disconnected(exc: Exception) -> SensorError:
    return SensorError(f"the Kinect was disconnected ({exc}); frames read so far are kept")


class PyusbTransport:
    """Synchronous iso reads through pyusb (see the module docstring).

    Parameters
    ----------
    device : usb.core.Device
        The camera, opened by the driver.
    packets_per_read : int
        Slots per transfer (default 16).
    read_timeout_ms : int
        Timeout of one read.
    """

    name = "pyusb"

    def __init__(
        self,
        device: Any,
        *,
        packets_per_read: int = 16,
        read_timeout_ms: int = 200,
        alt_setting: int = 0,
    ):
        self.device = device
        self.alt_setting = int(alt_setting)
        self.packets_per_read = int(packets_per_read)
        self.read_timeout_ms = int(read_timeout_ms)
        self._asm: Dict[int, Any] = {}
        self._slot: Dict[int, int] = {}
        self._end_len: Dict[int, int] = {}
        self._stats = {"transfers": 0, "inconsistent_transfers": 0, "timeouts": 0}

    def start(self, assemblers: Dict[int, Any]) -> None:  # noqa: D102
        import usb.util

        cfg = self.device.get_active_configuration()
        if self.alt_setting:
            # Kinect for Windows streams on interface 0, alternate setting 1 (libfreenect).
            self.device.set_interface_altsetting(interface=0, alternate_setting=self.alt_setting)
        intf = cfg[(0, self.alt_setting)]
        for ep, asm in assemblers.items():
            desc = usb.util.find_descriptor(intf, bEndpointAddress=ep)
            if desc is None:
                raise SensorError(f"the camera has no endpoint {ep:#04x}")
            self._slot[ep] = iso_slot_len(desc.wMaxPacketSize)
            rest = asm.frame_len % _PAYLOAD[ep]
            self._end_len[ep] = _HEADER + (rest if rest else _PAYLOAD[ep])
            self._asm[ep] = asm

    def _lengths(self, ep: int, buf: memoryview, n: int) -> Optional[List[int]]:
        slot, full, end = self._slot[ep], _HEADER + _PAYLOAD[ep], self._end_len[ep]
        out = []
        for i in range(n):
            o = i * slot
            if buf[o] != 0x52 or buf[o + 1] != 0x42:  # no "RB": an empty slot (or damage)
                out.append(0)
                continue
            pos = buf[o + 3] & 0x0F
            if pos in (1, 2):
                out.append(full)
            elif pos == 5:
                out.append(end)
            else:
                return None
        return out

    def poll(self, timeout_s: float) -> Frames:  # noqa: D102
        import usb.core

        frames: Frames = []
        for ep, asm in self._asm.items():
            slot = self._slot[ep]
            buf = array.array("B", bytes(slot * self.packets_per_read))
            try:
                total = self.device.read(ep, buf, self.read_timeout_ms)
            except usb.core.USBTimeoutError:
                self._stats["timeouts"] += 1
                continue
            except usb.core.USBError as exc:
                if exc.errno in (errno.ENODEV, errno.ENOENT, errno.ESHUTDOWN, errno.EPIPE):
                    raise _disconnected(exc) from exc
                raise SensorError(f"isochronous read on {ep:#04x} failed: {exc}") from exc
            self._stats["transfers"] += 1
            mv = memoryview(buf)
            lens = self._lengths(ep, mv, self.packets_per_read)
            if lens is None or sum(lens) != total:
                # Packet boundaries cannot be trusted: skip the transfer; the next packet's
                # sequence number makes the assembler drop (and count) the frame.
                self._stats["inconsistent_transfers"] += 1
                continue
            for data, ts in asm.push_slots(buf.tobytes(), slot, lens):
                frames.append((ep, data, ts))
        return frames

    def stop(self) -> None:  # noqa: D102
        self._asm.clear()

    def stats(self) -> Dict[str, int]:  # noqa: D102
        return dict(self._stats)


class Usb1Transport:
    """Queued asynchronous isochronous transfers through python-libusb1.

    Parameters
    ----------
    bus, address : int
        The camera's USB bus number and device address (as pyusb found it).
    transfers, packets : int, optional
        Transfers kept in flight per endpoint and packets per transfer (default: this operating
        system's, :func:`queue_for`: 16 x 16 on Linux, 8 x 32 on Windows, 4 x 128 on macOS).
    vendor_id, product_id : int
        Checked against the device opened.
    """

    name = "usb1"

    def __init__(
        self,
        bus: int,
        address: int,
        *,
        transfers: Optional[int] = None,
        packets: Optional[int] = None,
        vendor_id: int = 0x045E,
        product_id: int = 0x02AE,
        alt_setting: int = 0,
    ) -> None:
        self.alt_setting = int(alt_setting)
        self.bus, self.address = int(bus), int(address)
        default_transfers, default_packets = queue_for()
        self.transfers = int(default_transfers if transfers is None else transfers)
        self.packets = int(default_packets if packets is None else packets)
        if self.transfers < 1 or self.packets < 1 or self.packets % 8:
            from ..errors import InvalidInputError

            raise InvalidInputError(
                f"`transfers` must be >= 1 and `packets` a positive multiple of 8, got "
                f"{self.transfers} and {self.packets}"
            )
        self.vendor_id, self.product_id = vendor_id, product_id
        self._ctx: Any = None
        self._handle: Any = None
        self._claimed = False
        self._live: List[Any] = []
        self._asm: Dict[int, Any] = {}
        self._slot: Dict[int, int] = {}
        self._out: Deque[Tuple[int, bytes, int]] = deque()
        self._error: Optional[str] = None
        self._stopping = False
        self._stats = {"transfers": 0, "failed_transfers": 0, "packet_errors": 0}

    @staticmethod
    def available() -> Tuple[bool, str]:
        """``(True, "")`` when python-libusb1 imports and the libusb-1.0 library loads, else
        ``(False, why)``."""
        try:
            import usb1
        except ImportError as exc:
            return False, f"python-libusb1 is not installed ({exc}): pip install libusb1"
        from .libusb import load_for_usb1

        try:
            load_for_usb1()  # libusb-package's library where the system has none
            with usb1.USBContext():
                pass
        except Exception as exc:  # OSError when libusb-1.0 is missing
            return False, f"the libusb-1.0 library could not be loaded ({exc})"
        return True, ""

    def _open(self) -> None:
        try:
            import usb1
        except ImportError as exc:
            raise MissingDependencyError(
                "Kinect streaming needs python-libusb1: pip install libusb1"
            ) from exc
        from .libusb import load_for_usb1

        try:
            load_for_usb1()
            ctx = usb1.USBContext()
            ctx.open()
        except Exception as exc:
            raise SensorError(f"libusb-1.0 could not be initialised: {exc}") from exc
        self._ctx = ctx
        dev = None
        for d in ctx.getDeviceIterator(skip_on_error=True):
            if d.getBusNumber() == self.bus and d.getDeviceAddress() == self.address:
                dev = d
                break
        if dev is None or (dev.getVendorID(), dev.getProductID()) != (
            self.vendor_id,
            self.product_id,
        ):
            raise SensorError(
                f"no Kinect camera at bus {self.bus} address {self.address} for libusb1 "
                "(unplugged?)"
            )
        try:
            self._handle = dev.open()
        except usb1.USBErrorAccess as exc:
            from .kinect import UDEV_RULE

            raise SensorError(
                f"no permission to open the Kinect ({exc}); install this udev rule:\n{UDEV_RULE}"
            ) from exc
        try:
            if self._handle.kernelDriverActive(0):
                self._handle.detachKernelDriver(0)
        except usb1.USBErrorNotSupported:
            pass
        self._handle.claimInterface(0)
        self._claimed = True
        if self.alt_setting:
            # Kinect for Windows streams on interface 0, alternate setting 1 (libfreenect).
            self._handle.setInterfaceAltSetting(0, self.alt_setting)

    def start(self, assemblers: Dict[int, Any]) -> None:  # noqa: D102
        import usb1

        self._open()
        dev = self._handle.getDevice()
        for ep, asm in assemblers.items():
            self._asm[ep] = asm
            # libfreenect asks libusb for the endpoint's max iso packet size, 1920 if unknown.
            try:
                size = dev.getMaxISOPacketSize(ep)
            except usb1.USBError:
                size = 0
            self._slot[ep] = size if size > 0 else 1920
            for _ in range(self.transfers):
                t = self._handle.getTransfer(iso_packets=self.packets)
                t.setIsochronous(ep, self._slot[ep] * self.packets, callback=self._done,
                                 user_data=ep)  # fmt: skip
                t.submit()
                self._live.append(t)

    def _done(self, transfer: Any) -> None:
        import usb1

        status = transfer.getStatus()
        ep = transfer.getUserData()
        if status == usb1.TRANSFER_COMPLETED:
            self._stats["transfers"] += 1
            setup = transfer.getISOSetupList()
            lens = []
            for s in setup:
                ok = s["status"] == usb1.TRANSFER_COMPLETED
                self._stats["packet_errors"] += 0 if ok else 1
                lens.append(s["actual_length"] if ok else 0)
            asm = self._asm.get(ep)
            if asm is not None:
                buf = bytes(transfer.getBuffer())
                for data, ts in asm.push_slots(buf, self._slot[ep], lens):
                    self._out.append((ep, data, ts))
        elif status == usb1.TRANSFER_NO_DEVICE:
            self._error = "the Kinect was disconnected"
            return
        elif status == usb1.TRANSFER_CANCELLED:
            return
        else:
            # libfreenect resubmits on other errors too (spurious errors on some hosts).
            self._stats["failed_transfers"] += 1
        if not self._stopping:
            try:
                transfer.submit()
            except usb1.USBErrorNoDevice:
                self._error = "the Kinect was disconnected"
            except usb1.USBError as exc:
                self._error = f"resubmitting an isochronous transfer failed: {exc}"

    def poll(self, timeout_s: float) -> Frames:  # noqa: D102
        if self._ctx is None:
            raise SensorError("the transport is not started")
        if not self._out and self._error is None:
            try:
                self._ctx.handleEventsTimeout(tv=max(0.0, float(timeout_s)))
            except Exception as exc:
                raise SensorError(f"libusb event handling failed: {exc}") from exc
        if self._error is not None and not self._out:
            raise SensorError(f"{self._error}; frames read so far are kept")
        out = list(self._out)
        self._out.clear()
        return out

    def stop(self) -> None:  # noqa: D102
        self._stopping = True
        for t in self._live:
            try:
                if t.isSubmitted():
                    t.cancel()
            except Exception:  # already gone with the device
                pass
        deadline = time.monotonic() + 1.0
        while self._ctx is not None and any(_submitted(t) for t in self._live):
            if time.monotonic() > deadline:
                log.warning("Kinect: isochronous transfers still pending after 1 s at stop")
                break
            try:
                self._ctx.handleEventsTimeout(tv=0.05)
            except Exception:
                break
        self._live.clear()
        if self._handle is not None:
            try:
                if self._claimed:
                    self._handle.releaseInterface(0)
                self._handle.close()
            except Exception:
                pass
            self._handle = None
        if self._ctx is not None:
            try:
                self._ctx.close()
            except Exception:
                pass
            self._ctx = None

    def stats(self) -> Dict[str, int]:  # noqa: D102
        return dict(self._stats)


def _submitted(t: Any) -> bool:
    try:
        return bool(t.isSubmitted())
    except Exception:
        return False
