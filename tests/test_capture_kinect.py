"""The Kinect v1 driver and the stream assembler, without hardware.

The driver runs unchanged against the simulated device (a pyusb backend answering the USB
protocol); the assembler is fed packet streams built here, with loss, reordering and damage.
"""

from __future__ import annotations

import struct

import cv2
import numpy as np
import pytest

from rangefuse import _core
from rangefuse.capture import (
    UDEV_RULE,
    DeviceCalibration,
    KinectAudioMotor,
    KinectV1Device,
    SensorError,
    SimulatedKinectBackend,
    depth_mm_table,
)
from rangefuse.capture.simdevice import ZeroPlane, zero_plane_disparity_model
from rangefuse.errors import InvalidInputError
from rangefuse.simulate import pack_depth_11bit, rgb_to_bayer, terrain_scene, unpack_depth_11bit

DEPTH_BYTES, BAYER_BYTES = 422_400, 307_200


@pytest.fixture(scope="module")
def scene():
    return terrain_scene(3)


def _packets(data: bytes, base: int, payload: int, seq0: int, ts: int) -> list[bytes]:
    n = -(-len(data) // payload)
    out = []
    for i in range(n):
        pos = 1 if i == 0 else (5 if i == n - 1 else 2)
        hdr = struct.pack("<2sBBBBHI", b"RB", 0, base | pos, 0, (seq0 + i) & 0xFF, 0, ts)
        out.append(hdr + data[i * payload : (i + 1) * payload])
    return out


def _frames(rng, k: int, nbytes: int) -> list[bytes]:
    return [rng.integers(0, 256, nbytes, dtype=np.uint8).tobytes() for _ in range(k)]


# --- the assembler (Rust core through the binding) -------------------------------------------
def test_assembler_rebuilds_frames_with_packet_counts_of_the_protocol(rng):
    frames = _frames(rng, 3, DEPTH_BYTES)
    pk = []
    for j, f in enumerate(frames):
        pk += _packets(f, 0x70, 1748, 242 * j + 200, 1000 + j)
    assert len(pk) == 3 * 242  # 422 400 bytes in 1748-byte payloads (sensor-facts 1.4)
    a = _core.KinectStreamAssembler("depth", DEPTH_BYTES)
    got = [r for p in pk if (r := a.push(p)) is not None]
    assert [g[0] for g in got] == frames
    assert [g[1] for g in got] == [1000, 1001, 1002]
    assert a.stats()["dropped_frames"] == 0


@pytest.mark.parametrize("fault", ["loss", "reorder", "corrupt", "truncate", "duplicate"])
def test_assembler_drops_exactly_the_damaged_frames(rng, fault):
    frames = _frames(rng, 6, BAYER_BYTES)
    streams = [_packets(f, 0x80, 1908, 162 * j, j) for j, f in enumerate(frames)]
    assert all(len(s) == 162 for s in streams)
    damaged = {1, 4}
    for j in damaged:
        s = streams[j]
        i = int(rng.integers(1, 160))
        if fault == "loss":
            del s[i]
        elif fault == "reorder":
            s[i], s[i + 1] = s[i + 1], s[i]
        elif fault == "corrupt":
            s[i] = b"XB" + s[i][2:]
        elif fault == "truncate":
            s[i] = s[i][:700]
        else:
            s.insert(i, s[i])
    a = _core.KinectStreamAssembler("video", BAYER_BYTES)
    got = [r for s in streams for p in s if (r := a.push(p)) is not None]
    st = a.stats()
    want = [f for j, f in enumerate(frames) if j not in damaged]
    # Every frame returned is byte-exact; each damaged frame is dropped and counted. A frame
    # whose end packet is the one damaged may take the next start with it, never more.
    assert all(g[0] in frames for g in got)
    assert [g[0] for g in got] == want
    assert st["dropped_frames"] == len(damaged)
    assert st["frames"] == len(want)


def test_assembler_random_loss_never_returns_a_wrong_frame(rng):
    frames = _frames(rng, 20, DEPTH_BYTES)
    pk = [p for j, f in enumerate(frames) for p in _packets(f, 0x70, 1748, 242 * j, j)]
    keep = rng.random(len(pk)) > 0.002
    a = _core.KinectStreamAssembler("depth", DEPTH_BYTES)
    got = [r for p, k in zip(pk, keep) if k and (r := a.push(p)) is not None]
    st = a.stats()
    lost = int((~keep).sum())
    assert st["lost_packets"] == lost
    assert all(frames[ts] == data for data, ts in got)
    assert st["frames"] + st["dropped_frames"] <= 20
    assert st["frames"] >= 20 - lost - 1


def test_push_slots_reads_libusb_transfer_layout(rng):
    f = _frames(rng, 1, BAYER_BYTES)[0]
    pk = _packets(f, 0x80, 1908, 7, 5)
    slot = 1920
    buf = bytearray(slot * len(pk))
    for i, p in enumerate(pk):
        buf[i * slot : i * slot + len(p)] = p
    a = _core.KinectStreamAssembler("video", BAYER_BYTES)
    out = a.push_slots(bytes(buf), slot, [len(p) for p in pk])
    assert out == [(f, 5)]
    with pytest.raises(InvalidInputError, match="lengths"):
        a.push_slots(bytes(buf), slot, [slot + 1])
    with pytest.raises(InvalidInputError, match="stream"):
        _core.KinectStreamAssembler("audio", 10)
    with pytest.raises(InvalidInputError, match="frame_len"):
        _core.KinectStreamAssembler("depth", 0)


def test_unpack_matches_the_numpy_reference(rng):
    raw = rng.integers(0, 2048, (480, 640)).astype(np.uint16)
    packed = pack_depth_11bit(raw)
    assert len(packed) == DEPTH_BYTES
    assert np.array_equal(_core.unpack_kinect_depth(packed, 640, 480, 11), raw)
    assert np.array_equal(unpack_depth_11bit(_core.pack_kinect_depth(raw.ravel(), 11)), raw)
    r10 = (raw & 0x3FF).astype(np.uint16)
    p10 = _core.pack_kinect_depth(r10.ravel(), 10)
    assert len(p10) == 384_000
    bits = np.unpackbits(np.frombuffer(p10, np.uint8)).reshape(-1, 10)
    ref = (bits.astype(np.uint16) @ (1 << np.arange(9, -1, -1)).astype(np.uint16)).reshape(480, 640)
    assert np.array_equal(ref, r10)
    assert np.array_equal(_core.unpack_kinect_depth(p10, 640, 480, 10), r10)
    with pytest.raises(InvalidInputError, match="data"):
        _core.unpack_kinect_depth(packed[:-1], 640, 480, 11)
    with pytest.raises(InvalidInputError, match="bits"):
        _core.unpack_kinect_depth(packed, 640, 480, 12)


# --- the device's calibration ------------------------------------------------------------------
def test_depth_table_is_libfreenects_formula_and_linear_in_inverse_depth():
    zp = ZeroPlane()
    zpd = {k: getattr(zp, k) for k in ("dcmos_emitter_distance", "reference_distance",
                                       "reference_pixel_size")}  # fmt: skip
    lut = depth_mm_table(zpd, zp.const_shift)
    assert lut.shape == (2048,) and lut.dtype == np.uint16 and lut[2047] == 0
    # libfreenect: the reference distance (120 cm) where raw/4 - shift - 0.375 = 0.
    r0 = 4 * (zp.const_shift + 0.375)
    i = int(np.floor(r0))
    assert lut[i] < 1200 < lut[i + 1]
    a, b = zero_plane_disparity_model(zp)
    raw = np.arange(400, 1050)
    z_mm = 1000.0 / (a * raw + b)
    ok = lut[raw] > 0
    assert ok.sum() > 600
    assert np.abs(lut[raw][ok] - z_mm[ok]).max() <= 0.5 + 1e-9
    assert np.all(np.diff(lut[raw][ok].astype(int)) >= 0)
    # Beyond the emitter's infinity and past 10 m there is no reading.
    assert lut[1500] == 0 and lut[2000] == 0


def test_device_calibration_round_trips_the_fakenect_layout():
    cal = DeviceCalibration(267, {"dcmos_emitter_distance": 7.5, "dcmos_rcmos_distance": 2.4,
                                  "reference_distance": 120.0, "reference_pixel_size": 0.1042},
                            200, {"start_lines": 0, "end_lines": 0, "cropping_lines": 0},
                            b"\x01\x02")  # fmt: skip
    d = cal.to_dict()
    assert d["reg_info"]["zero_plane_info"]["reference_distance"] == 120.0
    assert d["const_shift"] == 200 and d["bcdDevice"] == 267
    back = DeviceCalibration.from_dict(d)
    assert back == cal and back.model == "1414"
    assert np.array_equal(back.depth_mm_table(), cal.depth_mm_table())
    with pytest.raises(InvalidInputError):
        DeviceCalibration.from_dict({"const_shift": 1})


# --- the driver against the simulated device ----------------------------------------------------
def test_driver_streams_the_simulated_scene_exactly(scene):
    be = SimulatedKinectBackend(scene, seed=5)
    truth = be.truth_sensor()
    truth.open()
    with KinectV1Device(backend=be) as k:
        info = k.info()
        frames = [k.read() for _ in range(3)]
    assert info["bcdDevice"] == 0x010B and info["model"] == "Kinect v1 1414"
    assert info["device_calibration"]["const_shift"] == 200
    assert info["serial"] == "A000000000000005"
    for f in frames:
        t = truth.read()
        assert np.array_equal(f.depth_raw, t.raw_disparity)
        # mm from the device's own zero plane equals the simulated depth (rounding only).
        valid = t.raw_disparity < 2047
        assert valid.mean() > 0.8
        err = np.abs(f.depth_mm[valid].astype(float) - t.depth[valid] * 1000.0)
        assert err.max() <= 0.5 + 1e-3
        assert np.all(f.depth_mm[~valid] == 0)
        # Bayer demosaiced by OpenCV with the Kinect's GRBG layout: colours not swapped.
        ref = cv2.cvtColor(rgb_to_bayer(t.rgb), cv2.COLOR_BayerGB2RGB)
        assert np.array_equal(f.rgb, ref)
        diff = np.abs(f.rgb.astype(int) - t.rgb.astype(int))[8:-8, 8:-8]
        assert np.median(diff) <= 6
    assert frames[1].depth_timestamp > frames[0].depth_timestamp
    # The device's intrinsics (from the zero plane) give the simulated points.
    f, t = frames[0], truth.model
    assert abs(f.intrinsics.fx - t.intrinsics.fx) < 1e-9 and f.intrinsics.cx == 320.0


def test_driver_counts_drops_under_loss_reorder_and_corruption(scene):
    be = SimulatedKinectBackend(scene, seed=6, loss_rate=0.002, reorder_rate=0.001,
                                corrupt_rate=0.001)  # fmt: skip
    truth = be.truth_sensor()
    truth.open()
    with KinectV1Device(backend=be, video=False) as k:
        got = [k.read() for _ in range(6)]
        st = k.stats()
    served = be.frames_served["depth"]
    refs = [truth.read().raw_disparity for _ in range(served + 1)]
    faults = sum(be.faults.values())
    assert faults > 0
    # Every frame delivered is one the device sent, byte for byte, in order.
    idx = [next(i for i, r in enumerate(refs) if np.array_equal(r, f.depth_raw)) for f in got]
    assert idx == sorted(idx) and len(set(idx)) == len(idx)
    lost = st["depth"]["dropped_frames"] + st["transport"]["inconsistent_transfers"]
    assert lost > 0
    assert idx[-1] >= 5


def test_10bit_mode(scene):
    be = SimulatedKinectBackend(scene, seed=7)
    truth = be.truth_sensor()
    truth.open()
    with KinectV1Device(backend=be, depth_bits=10, video=False) as k:
        f = k.read()
    assert be.registers[0x12] == 0x02
    assert np.array_equal(f.depth_raw, np.minimum(truth.read().raw_disparity, 1023))


def test_register_writes_follow_libfreenect(scene):
    be = SimulatedKinectBackend(scene, seed=8)
    k = KinectV1Device(backend=be)
    k.open()
    regs = dict(be.registers)
    k.close()
    want = {0x105: 0, 0x12: 3, 0x13: 1, 0x14: 0x1E, 0x17: 0, 0x0C: 0, 0x0D: 1, 0x0E: 0x1E,
            0x05: 1, 0x47: 0, 0x06: 2}  # fmt: skip
    assert {r: regs[r] for r in want} == want
    # Closing stops both streams.
    assert be.registers[0x06] == 0 and be.registers[0x05] == 0


def test_motor_tilt_led_and_accelerometer(scene):
    be = SimulatedKinectBackend(scene, seed=9)
    with KinectV1Device(backend=be, video=False) as k:
        m = k.motor()
        m.set_tilt(12.5)
        m.set_led("blink_green")
        s = m.state()
        m.set_tilt(80)
        s2 = m.state()
        with pytest.raises(InvalidInputError, match="led"):
            m.set_led("purple")
        with pytest.raises(InvalidInputError):
            m.set_tilt(float("nan"))
    assert be.led == 4 and s.tilt_deg == 12.5 and s2.tilt_deg == 31.0
    assert np.linalg.norm(s.accel_g) == pytest.approx(1.0, abs=0.01)
    assert s.status == "stopped"


def test_model_1473_has_no_motor_device_and_a_longer_fixed_reply(scene):
    be = SimulatedKinectBackend(scene, seed=1, model="1473")
    assert not [d for d in be.enumerate_devices() if d.desc.idProduct == 0x02B0]
    with KinectV1Device(backend=be, video=False) as k:
        assert k.calibration.model == "1473/K4W"
        k.read()
        m = k.motor()  # through the audio device instead (tests at the end of this file)
        assert isinstance(m, KinectAudioMotor) and m.device.idProduct == 0x02AD


def test_kinect_for_windows_streams_on_alternate_setting_1(scene):
    be = SimulatedKinectBackend(scene, seed=3, model="k4w")
    truth = be.truth_sensor()
    truth.open()
    with KinectV1Device(backend=be, video=False) as k:
        f = k.read()
        assert be.alt == 1 and k.calibration.model == "1473/K4W"
    assert np.array_equal(f.depth_raw, truth.read().raw_disparity)


# --- bad input and faults --------------------------------------------------------------------
def test_no_device_says_so_with_the_udev_rule():
    with pytest.raises(SensorError, match="no Kinect") as e:
        KinectV1Device(backend=SimulatedKinectBackend(present=False)).open()
    assert UDEV_RULE in str(e.value) and 'ATTR{idProduct}=="02ae"' in UDEV_RULE


def test_permission_denied_gives_the_udev_rule(scene):
    with pytest.raises(SensorError, match="permission") as e:
        KinectV1Device(backend=SimulatedKinectBackend(scene, permission_denied=True)).open()
    assert UDEV_RULE in str(e.value)


def test_a_mute_device_times_out_instead_of_hanging(scene):
    k = KinectV1Device(backend=SimulatedKinectBackend(scene, mute=True), command_timeout_s=0.2)
    with pytest.raises(SensorError, match="stopped answering"):
        k.open()
    assert not k.is_open


def test_a_device_that_stalls_mid_stream_times_out(scene):
    be = SimulatedKinectBackend(scene, seed=2, stall_after_frames=2)
    with KinectV1Device(backend=be, video=False, timeout_s=5.0) as k:
        k.read()  # the first read also renders the scene
        k.timeout_s = 0.3
        with pytest.raises(SensorError, match="stopped sending frames|timeout"):
            for _ in range(5):
                k.read()


def test_unplug_mid_stream_is_a_clear_error(scene):
    be = SimulatedKinectBackend(scene, seed=2, unplug_after_frames=2)
    k = KinectV1Device(backend=be, video=False)
    k.open()
    got = []
    with pytest.raises(SensorError, match="disconnected"):
        for _ in range(5):
            got.append(k.read())
    k.close()  # closing an unplugged device does not raise
    assert 1 <= len(got) <= 2


def test_bad_arguments():
    with pytest.raises(InvalidInputError, match="depth_bits"):
        KinectV1Device(depth_bits=12)
    with pytest.raises(InvalidInputError, match="transport"):
        KinectV1Device(transport="serial")
    with pytest.raises(InvalidInputError, match="timeout_s"):
        KinectV1Device(timeout_s=0)
    with pytest.raises(InvalidInputError, match="usb1"):
        KinectV1Device(backend=SimulatedKinectBackend(), transport="usb1").open()


def test_usb1_transport_reports_a_missing_device():
    from rangefuse.capture.transport import Usb1Transport

    ok, why = Usb1Transport.available()
    if not ok:
        pytest.skip(f"python-libusb1 path not exercised: {why}")
    t = Usb1Transport(bus=250, address=127)
    with pytest.raises(SensorError, match="no Kinect camera"):
        t.start({0x82: _core.KinectStreamAssembler("depth", DEPTH_BYTES)})
    t.stop()
    t.stop()  # twice is fine


class _FakeTransfer:
    """A finished libusb isochronous transfer, as python-libusb1 hands it to a callback."""

    def __init__(self, status, ep, packets, slot, statuses=None):
        self.status, self.ep, self.slot = status, ep, slot
        self.buf = bytearray(slot * len(packets))
        for i, p in enumerate(packets):
            self.buf[i * slot : i * slot + len(p)] = p
        self.setup = [{"length": slot, "actual_length": len(p), "status": s}
                      for p, s in zip(packets, statuses or [0] * len(packets))]  # fmt: skip
        self.submitted = 0

    def getStatus(self):  # noqa: N802 - python-libusb1's names
        return self.status

    def getUserData(self):  # noqa: N802
        return self.ep

    def getISOSetupList(self):  # noqa: N802
        return self.setup

    def getBuffer(self):  # noqa: N802
        return self.buf

    def submit(self):
        self.submitted += 1

    def isSubmitted(self):  # noqa: N802
        return False


def test_usb1_callback_assembles_resubmits_and_reports_unplug(rng):
    usb1 = pytest.importorskip("usb1", reason="python-libusb1 not installed")
    from rangefuse.capture.transport import Usb1Transport

    f = _frames(rng, 1, BAYER_BYTES)[0]
    pk = _packets(f, 0x80, 1908, 0, 42)
    t = Usb1Transport(1, 2)
    t._asm = {0x81: _core.KinectStreamAssembler("video", BAYER_BYTES)}
    t._slot = {0x81: 1920}
    t._ctx = type("Ctx", (), {"handleEventsTimeout": lambda self, tv=0: None})()
    transfers = [_FakeTransfer(usb1.TRANSFER_COMPLETED, 0x81, pk[k : k + 16], 1920)
                 for k in range(0, len(pk), 16)]  # fmt: skip
    for tr in transfers:
        t._done(tr)
    assert all(tr.submitted == 1 for tr in transfers)  # every transfer goes back in the queue
    assert t.poll(0.0) == [(0x81, f, 42)]
    # A packet with an error status counts as empty: the frame it was part of is dropped.
    pk2 = _packets(f, 0x80, 1908, 162, 43)
    st = [0] * 16
    st[5] = usb1.TRANSFER_ERROR
    t._done(_FakeTransfer(usb1.TRANSFER_COMPLETED, 0x81, pk2[:16], 1920, st))
    for k in range(16, len(pk2), 16):
        t._done(_FakeTransfer(usb1.TRANSFER_COMPLETED, 0x81, pk2[k : k + 16], 1920))
    assert t.poll(0.0) == [] and t.stats()["packet_errors"] == 1
    assert t._asm[0x81].stats()["dropped_frames"] == 1
    cancelled = _FakeTransfer(usb1.TRANSFER_CANCELLED, 0x81, [], 1920)
    t._done(cancelled)
    assert cancelled.submitted == 0
    t._done(_FakeTransfer(usb1.TRANSFER_NO_DEVICE, 0x81, [], 1920))
    with pytest.raises(SensorError, match="disconnected"):
        t.poll(0.0)


def test_ir_stream_for_calibrating_the_depth_camera(scene, tmp_path):
    from rangefuse.capture import ReplaySensor, record

    be = SimulatedKinectBackend(scene, seed=12)
    truth = be.truth_sensor()
    truth.open()
    with KinectV1Device(backend=be, video="ir") as k:
        f = k.read()
        assert be.registers[0x05] == 0x03 and be.registers[0x1A] == 0x01
        assert f.rgb is None and f.ir.shape == (488, 640) and f.ir.dtype == np.uint16
        record(k, tmp_path / "rec", 2)
    t = truth.read()
    assert np.array_equal(f.ir, SimulatedKinectBackend.ir_image(t.rgb))
    assert f.ir.max() <= 1023
    with ReplaySensor(tmp_path / "rec") as r:
        g = r.read()
    assert g.ir is not None and g.ir.shape == (488, 640) and g.rgb is None
    with pytest.raises(InvalidInputError, match="video"):
        KinectV1Device(video="uyvy")


# --- models 1473 / K4W: the motor through the audio device (bulk commands) ---------------------
def _alt_blocks(be):
    """(tag, cmd, arg1, arg2) of the commands the simulated audio device received."""
    return list(be.audio_commands)


@pytest.mark.parametrize("model, pid", [("1473", 0x02AD), ("k4w", 0x02C3)])
def test_audio_motor_tilt_led_and_accelerometer_round_trip(scene, model, pid):
    be = SimulatedKinectBackend(scene, seed=11, model=model)
    with KinectV1Device(backend=be, video=False) as k:
        m = k.motor()
        assert isinstance(m, KinectAudioMotor) and m.device.idProduct == pid
        level = m.state()
        m.set_tilt(12.4)  # whole degrees on this device: 12
        s = m.state()
        m.set_tilt(-80)  # clamped to -31, as the 1414's motor
        s2 = m.state()
        leds = {}
        for name in ("off", "green", "red", "yellow", "blink_green"):
            m.set_led(name)
            leds[name] = be.led
        with pytest.raises(InvalidInputError, match="led"):
            m.set_led("blink_red_yellow")  # no such LED state on this device
        with pytest.raises(InvalidInputError, match="led"):
            m.set_led("purple")
        with pytest.raises(InvalidInputError, match="degrees"):
            m.set_tilt(float("nan"))
        m.close()
    # A level device reads gravity along -y: 819 counts per g.
    assert level.accel_counts == (0, -819, 0) and level.tilt_deg == 0.0
    assert s.tilt_deg == 12.0 and s2.tilt_deg == -31.0
    t = np.radians(12.0)
    assert s.accel_counts == (0, round(-819 * np.cos(t)), round(819 * np.sin(t)))
    assert np.linalg.norm(s.accel_g) == pytest.approx(1.0, abs=0.01)
    assert s.status == "unknown"
    # libfreenect's LED mapping (src/tilt.c): 1 off, 2 blink green, 3 green, 4 red; yellow -> green.
    assert leds == {"off": 1, "green": 3, "red": 4, "yellow": 3, "blink_green": 2}
    blocks = _alt_blocks(be)
    # Tags count up from 0, one per command; nothing is sent for rejected arguments.
    assert [b[0] for b in blocks] == list(range(len(blocks))) and len(blocks) == 10
    state, tilt, led = 0x8032, 0x803B, 0x10
    assert [b[1] for b in blocks] == [state, tilt, state, tilt, state] + [led] * 5
    # The state request is 16 bytes (no arg2) with arg1 = 104, the reply size; tilt and LED 20.
    assert blocks[0][2:] == (0x68, None)
    assert blocks[1][2:] == (0, 12) and blocks[3][2:] == (0, -31)


@pytest.mark.parametrize("model, pid", [("1473", 0x02AD), ("k4w", 0x02BE)])
def test_audio_motor_without_firmware_says_to_load_it(scene, model, pid):
    be = SimulatedKinectBackend(scene, seed=12, model=model, audio_firmware=False)
    k = KinectV1Device(backend=be, video=False)
    with k, pytest.raises(SensorError, match="firmware") as e:
        k.motor()
    msg = str(e.value)
    assert "audios.bin" in msg and "libfreenect" in msg and f"{pid:04x}" in msg
    assert "1 interface" in msg
    assert be.audio_commands == []  # nothing was sent to a device in its bootloader


@pytest.mark.parametrize("fault, match", [("bad_status", "refused .* status 1"),
                                          ("bad_magic", "bad status magic")])  # fmt: skip
def test_audio_motor_bad_status_reply_is_an_error(scene, fault, match):
    be = SimulatedKinectBackend(scene, seed=13, model="1473", audio_fault=fault)
    with KinectV1Device(backend=be, video=False) as k:
        m = k.motor()
        with pytest.raises(SensorError, match=match):
            m.set_tilt(10)
        with pytest.raises(SensorError, match=match):
            m.set_led("red")
        with pytest.raises(SensorError, match=match):
            m.state()
    assert [b[1] for b in be.audio_commands] == [0x803B, 0x10, 0x8032]


def test_audio_motor_that_does_not_answer_times_out(scene):
    be = SimulatedKinectBackend(scene, seed=14, model="1473", audio_fault="mute")
    with KinectV1Device(backend=be, video=False) as k:
        m = k.motor()
        with pytest.raises(SensorError, match="stopped answering.*timeout"):
            m.set_tilt(5)
        with pytest.raises(SensorError, match="stopped answering.*timeout"):
            m.state()
        be.unplugged = True
        with pytest.raises(SensorError, match="disconnected"):
            m.set_led("green")
        be.unplugged = False


def test_usb1_queue_sizes_follow_the_operating_system(monkeypatch):
    import sys

    from rangefuse.capture.transport import QUEUE_BY_OS, Usb1Transport, queue_for
    from rangefuse.errors import InvalidInputError

    # libfreenect's queues; each within its rule: packets x transfers <= 1000, packets % 8 == 0
    for plat, (transfers, packets) in QUEUE_BY_OS.items():
        assert queue_for(plat) == (transfers, packets)
        assert transfers * packets <= 1000 and packets % 8 == 0
        monkeypatch.setattr(sys, "platform", plat)
        t = Usb1Transport(1, 2)
        assert (t.transfers, t.packets) == (transfers, packets)
    assert queue_for("freebsd14") == QUEUE_BY_OS["linux"]
    assert (Usb1Transport(1, 2, transfers=3, packets=64).transfers) == 3
    with pytest.raises(InvalidInputError, match="multiple of 8"):
        Usb1Transport(1, 2, packets=12)


def test_libusb_package_serves_both_usb_packages_where_the_system_has_none(monkeypatch):
    """Without a system libusb-1.0, pyusb's backend and python-libusb1 both load the one the
    libusb-package wheel holds; with one, the system's is kept."""
    libusb_package = pytest.importorskip("libusb_package")
    import usb.backend.libusb1 as pyusb_libusb1
    import usb1

    from rangefuse.capture import libusb

    lib = libusb.packaged_library()
    assert lib is not None and lib == str(libusb_package.get_library_path())
    real = pyusb_libusb1.get_backend
    asked = []

    def no_system(find_library=None):
        asked.append(find_library)
        return None if find_library is None else real(find_library=find_library)

    monkeypatch.setattr(pyusb_libusb1, "get_backend", no_system)
    backend = libusb.pyusb_backend()
    assert backend is not None and asked[0] is None and asked[1]("usb-1.0") == lib
    loaded = []
    monkeypatch.setattr(usb1, "loadLibrary", lambda cdll: loaded.append(cdll._name))
    monkeypatch.setattr(libusb, "system_library", lambda: None)
    assert libusb.load_for_usb1() == lib and loaded == [lib]
    monkeypatch.setattr(libusb, "system_library", lambda: "libusb-1.0.so.0")
    assert libusb.load_for_usb1() is None and loaded == [lib]  # the system's is kept
