"""Recordings: frame-by-frame atomic writes, replay as a Sensor, fakenect and TUM readers."""

from __future__ import annotations

import json
import logging
import subprocess
import sys
from pathlib import Path

import cv2
import numpy as np
import pytest
from conftest import SHARED_DATA, needs_shared_data

from rangefuse.capture import (
    FakenectReplay,
    KinectV1Device,
    Recording,
    RecordingWriter,
    ReplaySensor,
    SensorError,
    SimulatedKinectBackend,
    TumReplay,
    read_fakenect_depth,
    read_pnm,
    record,
)
from rangefuse.errors import EndOfStream, FileFormatError, InvalidInputError
from rangefuse.simulate import terrain_scene

DATA = Path(__file__).parent / "data"


@pytest.fixture(scope="module")
def scene():
    return terrain_scene(4)


def _replay_all(path, **kw):
    out = []
    with ReplaySensor(path, **kw) as r:
        while True:
            try:
                out.append(r.read())
            except EndOfStream:
                return out, r


def test_unplugged_mid_stream_recording_stays_readable_to_its_last_whole_frame(tmp_path, scene):
    be = SimulatedKinectBackend(scene, seed=11, unplug_after_frames=4)
    truth = be.truth_sensor()
    truth.open()
    dev = KinectV1Device(backend=be)
    dev.open()
    with pytest.raises(SensorError, match="disconnected"):
        record(dev, tmp_path / "rec", 10)
    dev.close()
    frames, r = _replay_all(tmp_path / "rec")
    assert 2 <= len(frames) <= 4 and r.dropped == 0
    for f in frames:
        t = truth.read()
        assert np.array_equal(f.depth_raw, t.raw_disparity)
        valid = t.raw_disparity < 2047
        assert np.abs(f.depth_mm[valid] - t.depth[valid] * 1000.0).max() <= 0.5 + 1e-3
        assert f.rgb.shape == (480, 640, 3) and f.rgb.dtype == np.uint8
    info = r.info()
    # The device's calibration, as fakenect records it (reg_info.zero_plane_info, const_shift).
    assert info["reg_info"]["zero_plane_info"]["reference_distance"] == 120.0
    assert info["const_shift"] == 200 and info["bcdDevice"] == 0x010B
    assert frames[0].intrinsics is not None and frames[0].intrinsics.cx == 320.0
    # The fusion pipeline takes a replayed frame as its Kinect input (depth + intrinsics):
    # its points are the simulated surface's, within the depth noise.
    from rangefuse.fusion import as_sensor_data

    data = as_sensor_data(frames[-1], "kinect", "m")
    t = be.truth_sensor()
    t.open()
    truth_pts = t.read().truth_points()
    assert abs(len(data.points) - len(truth_pts)) < 0.01 * len(truth_pts)
    assert abs(np.median(data.points[:, 2]) - np.median(truth_pts[:, 2])) < 0.005
    # No temporary files are left behind.
    assert not list((tmp_path / "rec").rglob("*.tmp*"))


def test_a_crash_while_writing_a_frame_leaves_the_earlier_frames_whole(tmp_path, monkeypatch):
    import rangefuse.capture.recording as recmod

    rng = np.random.default_rng(0)
    frames = [
        recmod.RecordedFrame(i, i * 33_000_000, rng.integers(0, 4000, (48, 64)).astype(np.uint16),
                             rng.integers(0, 255, (48, 64, 3)).astype(np.uint8))
        for i in range(4)
    ]  # fmt: skip
    real = recmod._imwrite
    calls = {"n": 0}

    def failing(path, image):
        calls["n"] += 1
        if calls["n"] == 6:  # frame 2's colour image
            raise OSError("disk full")
        return real(path, image)

    monkeypatch.setattr(recmod, "_imwrite", failing)
    w = RecordingWriter(tmp_path / "rec", device={"model": "test"})
    with pytest.raises(OSError, match="disk full"):
        for f in frames:
            w.write(f)
    w.close()
    got, r = _replay_all(tmp_path / "rec")
    assert len(got) == 2
    for g, f in zip(got, frames):
        assert np.array_equal(g.depth_mm, f.depth_mm) and np.array_equal(g.rgb, f.rgb)
    assert not list((tmp_path / "rec").rglob("*.tmp*"))
    # frame 2's depth image was written before its colour image failed: not left behind
    assert sorted(p.name for p in (tmp_path / "rec" / "depth").iterdir()) == [
        "000000.png",
        "000001.png",
    ]


def test_torn_index_line_missing_and_truncated_frames(tmp_path, caplog):
    rng = np.random.default_rng(1)
    with RecordingWriter(tmp_path / "rec", device={"model": "test"}) as w:
        for i in range(5):
            d = rng.integers(0, 4000, (32, 40)).astype(np.uint16)
            w.write(type("F", (), {"depth_mm": d, "timestamp_ns": i})())
    rec = tmp_path / "rec"
    with open(rec / "index.jsonl", "a") as fh:
        fh.write('{"index": 5, "timestamp_ns": 5, "dep')  # a crash while appending
    (rec / "depth" / "000001.png").unlink()
    data = (rec / "depth" / "000003.png").read_bytes()
    (rec / "depth" / "000003.png").write_bytes(data[: len(data) // 2])
    assert Recording(rec).torn_lines == 1 and len(Recording(rec)) == 5
    with caplog.at_level(logging.WARNING, logger="rangefuse.capture"):
        got, r = _replay_all(rec)
    assert [g.index for g in got] == [0, 2, 4]
    assert r.dropped == 2
    assert sum("frame dropped" in m for m in caplog.messages) == 2
    with pytest.raises(FileFormatError, match="000001"):
        _replay_all(rec, on_missing="error")


def test_writer_refuses_to_overwrite_and_checks_input(tmp_path):
    RecordingWriter(tmp_path, device={}).close()
    with pytest.raises(InvalidInputError, match="already holds"):
        RecordingWriter(tmp_path, device={})
    with pytest.raises(InvalidInputError, match="kind"):
        RecordingWriter(tmp_path / "x", kind="audio")
    with pytest.raises(FileFormatError, match="no such directory"):
        Recording(tmp_path / "nothing")
    with pytest.raises(InvalidInputError, match="frames"):
        record(ReplaySensor(tmp_path), tmp_path / "y", 0)


def test_loop_replays_again(tmp_path):
    with RecordingWriter(tmp_path / "r", device={}) as w:
        for i in range(2):
            w.write(type("F", (), {"depth_mm": np.full((4, 8), i, np.uint16), "timestamp_ns": i})())
    with ReplaySensor(tmp_path / "r", loop=True) as r:
        idx = [r.read().index for _ in range(5)]
    assert idx == [0, 1, 0, 1, 0]


# --- fakenect ----------------------------------------------------------------------------------
def _write_fakenect(d: Path, raws, rgbs, device_json=None):
    d.mkdir(parents=True, exist_ok=True)
    lines = []
    for i, (raw, rgb) in enumerate(zip(raws, rgbs)):
        wall = 1000.0 + i / 30
        rn = f"r-{wall + 0.001:.6f}-{5000 + i}.ppm"
        (d / rn).write_bytes(b"P6 640 480 255\n" + rgb.tobytes())
        dn = f"d-{wall:.6f}-{5000 + i}.pgm"
        (d / dn).write_bytes(b"P5 640 480 65535\n" + raw.astype("<u2").tobytes())
        an = f"a-{wall + 0.002:.6f}-{5000 + i}.dump"
        (d / an).write_bytes(bytes(12))
        lines += [rn, dn, an]
    (d / "INDEX.txt").write_text("\n".join(lines) + "\n")
    if device_json is not None:
        (d / "device.json").write_text(json.dumps(device_json))


def test_fakenect_recording_little_endian_depth_and_device_json(tmp_path):
    rng = np.random.default_rng(2)
    raws = [rng.integers(600, 1000, (480, 640)).astype(np.uint16) for _ in range(3)]
    raws[0][:10] = 2047
    rgbs = [rng.integers(0, 255, (480, 640, 3)).astype(np.uint8) for _ in range(3)]
    dev = {"reg_info": {"zero_plane_info": {"dcmos_emitter_distance": 7.5,
                                            "dcmos_rcmos_distance": 2.4,
                                            "reference_distance": 120.0,
                                            "reference_pixel_size": 0.1042}},
           "const_shift": 200}  # fmt: skip
    _write_fakenect(tmp_path / "fk", raws, rgbs, dev)
    with FakenectReplay(tmp_path / "fk") as r:
        got = [r.read() for _ in range(3)]
        info = r.info()
        with pytest.raises(EndOfStream):
            r.read()
    assert info["depth_model"].startswith("zero plane")
    from rangefuse.capture import depth_mm_table

    lut = depth_mm_table(dev["reg_info"]["zero_plane_info"], 200)
    for g, raw, rgb in zip(got, raws, rgbs):
        assert np.array_equal(g.depth_raw, raw)
        assert np.array_equal(g.depth_mm, lut[raw])
        assert np.array_equal(g.rgb, rgb)
    assert np.all(got[0].depth_mm[:10] == 0)
    assert got[1].extra["depth_timestamp"] == 5001
    # A standard (big-endian) PGM reader would byte-swap the samples.
    be = read_pnm(tmp_path / "fk" / got[0].extra["depth"])
    assert be.max() > 2047


def test_fakenect_without_device_json_and_with_damage(tmp_path, caplog):
    rng = np.random.default_rng(3)
    raws = [rng.integers(600, 1000, (480, 640)).astype(np.uint16) for _ in range(3)]
    rgbs = [np.zeros((480, 640, 3), np.uint8)] * 3
    _write_fakenect(tmp_path / "fk", raws, rgbs)
    names = (tmp_path / "fk" / "INDEX.txt").read_text().split()
    d1 = tmp_path / "fk" / [n for n in names if n.startswith("d-")][1]
    d1.write_bytes(d1.read_bytes()[:1000])  # truncated depth frame
    with caplog.at_level(logging.WARNING, logger="rangefuse.capture"):
        with FakenectReplay(tmp_path / "fk") as r:
            got = []
            while True:
                try:
                    got.append(r.read())
                except EndOfStream:
                    break
    assert [g.index for g in got] == [0, 2] and r.dropped == 1
    assert any("truncated" in m for m in caplog.messages)
    assert r.info()["depth_model"].startswith("Burrus")
    # Burrus: 1/z = -0.0030711016 raw + 3.3309495161 (1/m).
    z = 1000.0 / (-0.0030711016 * raws[0].astype(float) + 3.3309495161)
    assert np.abs(got[0].depth_mm - z).max() <= 0.5 + 1e-6
    with pytest.raises(FileFormatError, match="INDEX"):
        FakenectReplay(tmp_path)


@needs_shared_data("open3d-rgbd-tum-nyu-sun")
def test_real_nyu_depth_is_little_endian_raw_disparity():
    raw = read_fakenect_depth(SHARED_DATA / "open3d-rgbd-tum-nyu-sun" / "NYU_depth.pgm")
    assert raw.shape == (480, 640)
    # SOURCE.md: values 839-2047, 2047 invalid (a big-endian read would exceed 2047).
    assert raw.min() == 839 and raw.max() == 2047
    color = read_pnm(SHARED_DATA / "open3d-rgbd-tum-nyu-sun" / "NYU_color.ppm")
    assert color.shape == (480, 640, 3)


def test_pnm_errors(tmp_path):
    (tmp_path / "a.pgm").write_bytes(b"P5 640 480 65535\n" + bytes(100))
    with pytest.raises(FileFormatError, match="truncated"):
        read_pnm(tmp_path / "a.pgm")
    (tmp_path / "b.pgm").write_bytes(b"P2 2 2 255\n1 2 3 4")
    with pytest.raises(FileFormatError, match="binary"):
        read_pnm(tmp_path / "b.pgm")
    with pytest.raises(FileFormatError):
        read_pnm(tmp_path / "none.pgm")


# --- TUM RGB-D ---------------------------------------------------------------------------------
def test_tum_real_depth_frame(tmp_path):
    d = tmp_path / "tum"
    (d / "depth").mkdir(parents=True)
    (d / "rgb").mkdir()
    (d / "depth" / "1.000000.png").write_bytes((DATA / "TUM_depth.png").read_bytes())
    rgb = np.full((480, 640, 3), (10, 20, 30), np.uint8)
    cv2.imwrite(str(d / "rgb" / "1.010000.png"), rgb)
    (d / "depth.txt").write_text("# depth maps\n# file\n# timestamp filename\n"
                                 "1.000000 depth/1.000000.png\n")  # fmt: skip
    (d / "rgb.txt").write_text("# colour\n1.010000 rgb/1.010000.png\n")
    with TumReplay(d) as r:
        f = r.read()
    raw = cv2.imread(str(DATA / "TUM_depth.png"), cv2.IMREAD_UNCHANGED)
    assert raw.dtype == np.uint16
    valid = raw > 0
    m = raw[valid] / 5000.0
    # SOURCE.md's range 1.5-7.3 m is that of the central 98 % (1st-99th percentile).
    lo, hi = np.percentile(m, [1, 99])
    assert 1.45 < lo < 1.55 and 7.25 < hi < 7.4
    assert np.abs(f.depth_mm[valid] / 1000.0 - m).max() <= 0.0005 + 1e-9
    assert np.all(f.depth_mm[~valid] == 0)
    assert f.timestamp_ns == 1_000_000_000
    assert np.array_equal(f.rgb[0, 0], [30, 20, 10])  # BGR on disk, RGB in the frame
    # Too far apart in time: no colour.
    with TumReplay(d, max_dt_s=0.005) as r:
        assert r.read().rgb is None
    with pytest.raises(FileFormatError, match="depth.txt"):
        TumReplay(tmp_path)


def test_cli_records_a_simulated_kinect(tmp_path):
    out = tmp_path / "rec"
    proc = subprocess.run(
        [sys.executable, "-m", "rangefuse.cli", "capture", "kinect", "--simulated", "--frames",
         "3", "--out", str(out), "-q"],
        capture_output=True, text=True, timeout=120,
    )  # fmt: skip
    assert proc.returncode == 0, proc.stderr
    rep = json.loads((out / "report.json").read_text())
    assert rep["results"]["frames"] == 3 and rep["command"] == "capture"
    assert rep["results"]["stream_stats"]["depth"]["dropped_frames"] == 0
    frames, _ = _replay_all(out)
    assert len(frames) == 3
    proc = subprocess.run(
        [sys.executable, "-m", "rangefuse.cli", "capture", "kinect", "--udev-rule"],
        capture_output=True, text=True, timeout=60,
    )  # fmt: skip
    assert proc.returncode == 0 and "045e" in proc.stdout


def test_every_source_is_a_sensor(tmp_path, scene):
    from rangefuse.capture import LaserLineCapture, LaserPlane, Sensor, StageMotion
    from rangefuse.camera import Intrinsics

    with RecordingWriter(tmp_path / "r", device={}) as w:
        w.write(type("F", (), {"depth_mm": np.zeros((4, 8), np.uint16), "timestamp_ns": 0})())
    _write_fakenect(tmp_path / "fk", [np.zeros((480, 640), np.uint16)],
                    [np.zeros((480, 640, 3), np.uint8)])  # fmt: skip
    (tmp_path / "tum").mkdir()
    (tmp_path / "tum" / "depth.txt").write_text("")
    sources = [
        KinectV1Device(backend=SimulatedKinectBackend(scene)),
        ReplaySensor(tmp_path / "r"),
        FakenectReplay(tmp_path / "fk"),
        TumReplay(tmp_path / "tum"),
        LaserLineCapture(tmp_path, Intrinsics(500, 500, 320, 240, 640, 480),
                         LaserPlane([0, -1, 0.3], 0.1), StageMotion(step_m=0.001)),
    ]  # fmt: skip
    for s in sources:
        assert isinstance(s, Sensor)
        assert {"model", "serial", "calibration"} <= set(s.info())
        with pytest.raises(SensorError, match="not open"):
            s.read()
