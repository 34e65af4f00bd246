"""Kinect v1 stream assembly: can the host keep up with both streams at 30 fps?

What is timed (median of --repeats runs, frames per second; 30 fps per stream is the target):

- **depth**: 242 packets of a 640x480 11-bit frame, delivered as libusb delivers them (16-packet
  isochronous transfers, 1760-byte slots), pushed into the Rust assembler one transfer per call
  (``push_slots``, as rangefuse's python-libusb1 callback does), then unpacked (Rust) and
  converted to millimetres with the device's table (numpy LUT);
- **video**: 162 packets of a 640x480 Bayer frame (1920-byte slots), assembled, then demosaiced by
  OpenCV (``COLOR_BayerGB2RGB``);
- **both**: one depth and one video frame, i.e. one 30 fps tick of the device;
- **per-packet**: the same with one ``push`` call per packet (the pyusb-path granularity);
- **numpy peer**: a pure-Python assembler (sequence checks, ``b"".join``) and numpy unpacking
  (``rangefuse.simulate.unpack_depth_11bit``: unpackbits and a matrix product), i.e. what a
  driver without the Rust core would do;
- **driver on the simulated device**: ``KinectV1Device`` reading through pyusb from
  :class:`rangefuse.capture.simdevice.SimulatedKinectBackend` (includes simulating each frame
  and serving packets from Python, so it is the simulator's speed, not the driver's).

    python benches/bench_capture.py [--repeats 7] [--json out.json]
"""

from __future__ import annotations

import argparse
import json
import statistics
import struct
import sys
import time
from typing import Callable, Dict, List

import cv2
import numpy as np

from rangefuse import _core
from rangefuse.capture import KinectV1Device, SimulatedKinectBackend, depth_mm_table
from rangefuse.simulate import unpack_depth_11bit

DEPTH_BYTES, BAYER_BYTES = 422_400, 307_200


def packets(data: bytes, base: int, payload: int) -> List[bytes]:
    n = -(-len(data) // payload)
    out = []
    for i in range(n):
        pos = 1 if i == 0 else (5 if i == n - 1 else 2)
        hdr = struct.pack("<2sBBBBHI", b"RB", 0, base | pos, 0, i & 0xFF, 0, 1)
        out.append(hdr + data[i * payload : (i + 1) * payload])
    return out


def transfers(pk: List[bytes], slot: int, per: int = 16) -> List[tuple]:
    """The packets laid out as libusb fills a transfer: packet i at i * slot."""
    out = []
    for k in range(0, len(pk), per):
        chunk = pk[k : k + per]
        buf = bytearray(slot * len(chunk))
        for i, p in enumerate(chunk):
            buf[i * slot : i * slot + len(p)] = p
        out.append((bytes(buf), [len(p) for p in chunk]))
    return out


def reseq(pk: List[bytes], start: int) -> List[bytes]:
    return [p[:5] + bytes([(start + i) & 0xFF]) + p[6:] for i, p in enumerate(pk)]


class PyAssembler:
    """The numpy peer: libfreenect's rules in Python (any gap drops the frame)."""

    def __init__(self, base: int, frame_len: int) -> None:
        self.base, self.frame_len = base, frame_len
        self.parts: List[bytes] = []
        self.last = None
        self.on = False

    def push(self, p: bytes):
        if len(p) < 12 or p[:2] != b"RB" or p[3] & 0xF0 != self.base:
            return None
        pos, seq = p[3] & 0x0F, p[5]
        if self.last is not None and (seq - self.last - 1) & 0xFF:
            self.on, self.parts = False, []
        self.last = seq
        if pos == 1:
            self.on, self.parts = True, []
        elif not self.on:
            return None
        self.parts.append(p[12:])
        if pos == 5:
            self.on = False
            data = b"".join(self.parts)
            return data if len(data) == self.frame_len else None
        return None


def median_fps(fn: Callable[[], int], repeats: int, frames_per_call: int = 1) -> float:
    fn()  # warm up
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        n = fn()
        times.append((time.perf_counter() - t0) / max(n, 1))
    return frames_per_call / statistics.median(times)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeats", type=int, default=7)
    ap.add_argument("--frames", type=int, default=10, help="frames per timed run")
    ap.add_argument("--json", metavar="FILE")
    ap.add_argument("--no-device", action="store_true", help="skip the simulated-device row")
    a = ap.parse_args(argv)
    rng = np.random.default_rng(0)
    raw = rng.integers(500, 1100, 640 * 480).astype(np.uint16)
    depth = _core.pack_kinect_depth(raw, 11)
    bayer = rng.integers(0, 256, BAYER_BYTES, dtype=np.uint8).tobytes()
    dpk, vpk = packets(depth, 0x70, 1748), packets(bayer, 0x80, 1908)
    assert (len(dpk), len(vpk)) == (242, 162)
    nf = a.frames
    dstream = [reseq(dpk, 242 * k) for k in range(nf)]
    vstream = [reseq(vpk, 162 * k) for k in range(nf)]
    dtr = [transfers(s, 1760) for s in dstream]
    vtr = [transfers(s, 1920) for s in vstream]
    zp = {
        "dcmos_emitter_distance": 7.5,
        "reference_distance": 120.0,
        "reference_pixel_size": 0.1042,
    }
    lut = depth_mm_table(zp, 200)

    def depth_slots() -> int:
        asm, n = _core.KinectStreamAssembler("depth", DEPTH_BYTES), 0
        for fr in dtr:
            for buf, lens in fr:
                for data, _ in asm.push_slots(buf, 1760, lens):
                    mm = lut[_core.unpack_kinect_depth(data, 640, 480, 11)]
                    n += int(mm.shape[0] > 0)
        return n

    def video_slots() -> int:
        asm, n = _core.KinectStreamAssembler("video", BAYER_BYTES), 0
        for fr in vtr:
            for buf, lens in fr:
                for data, _ in asm.push_slots(buf, 1920, lens):
                    img = np.frombuffer(data, np.uint8).reshape(480, 640)
                    n += int(cv2.cvtColor(img, cv2.COLOR_BayerGB2RGB).shape[0] > 0)
        return n

    def both_slots() -> int:
        return min(depth_slots(), video_slots())

    def depth_packets() -> int:
        asm, n = _core.KinectStreamAssembler("depth", DEPTH_BYTES), 0
        for s in dstream:
            for p in s:
                r = asm.push(p)
                if r is not None:
                    n += int(lut[_core.unpack_kinect_depth(r[0], 640, 480, 11)].size > 0)
        return n

    def depth_numpy() -> int:
        asm, n = PyAssembler(0x70, DEPTH_BYTES), 0
        for s in dstream:
            for p in s:
                d = asm.push(p)
                if d is not None:
                    n += int(lut[unpack_depth_11bit(d)].size > 0)
        return n

    rows: Dict[str, float] = {}
    rows["depth: assemble (push_slots) + unpack + mm"] = median_fps(depth_slots, a.repeats)
    rows["video: assemble (push_slots) + Bayer demosaic"] = median_fps(video_slots, a.repeats)
    # both_slots returns frame pairs: the time of one depth and one video frame each.
    rows["both streams: frame pairs per second"] = median_fps(both_slots, a.repeats)
    rows["depth, one push per packet"] = median_fps(depth_packets, a.repeats)
    rows["depth, numpy peer (Python assembler + numpy unpack)"] = median_fps(depth_numpy, a.repeats)
    # Check the paths agree before trusting their speed.
    asm = _core.KinectStreamAssembler("depth", DEPTH_BYTES)
    out = [r for buf, lens in dtr[0] for r in asm.push_slots(buf, 1760, lens)]
    assert np.array_equal(_core.unpack_kinect_depth(out[0][0], 640, 480, 11).ravel(), raw)
    assert np.array_equal(unpack_depth_11bit(out[0][0]).ravel(), raw)
    if not a.no_device:
        be = SimulatedKinectBackend(seed=0)
        with KinectV1Device(backend=be) as k:
            k.read()
            t0 = time.perf_counter()
            for _ in range(nf):
                k.read()
            rows["driver on the simulated device (incl. simulation)"] = nf / (
                time.perf_counter() - t0
            )
    w = max(len(k) for k in rows)
    print(f"{'path':<{w}}  frames/s  x 30 fps")
    for k, v in rows.items():
        print(f"{k:<{w}}  {v:8.1f}  {v / 30:7.1f}")
    if a.json:
        with open(a.json, "w") as fh:
            json.dump({"frames_per_s": rows, "repeats": a.repeats, "frames": nf}, fh, indent=2)
    return 0


if __name__ == "__main__":
    sys.exit(main())
