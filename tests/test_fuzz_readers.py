"""Property tests of every reader on mutated valid files: each either reads (and what it reads
is well-formed) or raises a rangefuse error; never another exception, a hang or a crash.

The valid files are written here from fixed data (the corpus: the same bytes every run);
hypothesis mutates them (flipped bytes, cuts, insertions, repeated chunks, changed header
numbers) with ``derandomize=True``, so CI runs the same cases every time and a failure is
reproduced by running the test again. ``RANGEFUSE_FUZZ_EXAMPLES`` raises the number of cases
per reader (default 25, seconds in all).
"""

from __future__ import annotations

import json
import os
import re
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from rangefuse import io as rio
from rangefuse.errors import RangefuseError

EXAMPLES = int(os.environ.get("RANGEFUSE_FUZZ_EXAMPLES", "25"))
FUZZ = settings(
    max_examples=EXAMPLES,
    derandomize=True,
    deadline=None,
    database=None,
    suppress_health_check=[HealthCheck.function_scoped_fixture, HealthCheck.too_slow],
)


@st.composite
def mutations(draw, data: bytes):
    """``data`` with one to four mutations; header-sized files are mutated anywhere."""
    b = bytearray(data)
    for _ in range(draw(st.integers(1, 4))):
        n = len(b)
        kind = draw(st.sampled_from(["flip", "cut", "insert", "repeat", "number", "truncate"]))
        i = draw(st.integers(0, max(0, n - 1)))
        if kind == "flip" and n:
            b[i] ^= 1 << draw(st.integers(0, 7))
        elif kind == "cut" and n:
            del b[i : i + draw(st.integers(1, 64))]
        elif kind == "insert":
            b[i:i] = draw(st.binary(min_size=1, max_size=16))
        elif kind == "repeat" and n:
            b[i:i] = b[i : i + draw(st.integers(1, 200))]
        elif kind == "truncate":
            del b[i:]
        elif kind == "number":  # a header number replaced (counts, sizes, dimensions)
            nums = list(re.finditer(rb"\d+", bytes(b[:2048])))
            if nums:
                m = nums[draw(st.integers(0, len(nums) - 1))]
                v = draw(st.sampled_from([b"0", b"1", b"-1", b"7", b"65536", b"99999999999"]))
                b[m.start() : m.end()] = v
    return bytes(b)


def _reads_or_raises_ours(fn, *args, **kwargs):
    try:
        return fn(*args, **kwargs)
    except RangefuseError:
        return None


def _cloud_ok(pc) -> None:
    if pc is None:
        return
    assert pc.points.ndim == 2 and pc.points.shape[1] == 3 and len(pc) > 0
    assert np.isfinite(pc.points).all()
    for v in pc.fields.values():
        assert v.shape[0] == len(pc)


# --- the corpus --------------------------------------------------------------------------------
def _points(n=40):
    rng = np.random.default_rng(7)
    return rng.uniform(-1, 1, (n, 3)), rng.integers(0, 255, n).astype(np.uint8)


@pytest.fixture(scope="module")
def corpus(tmp_path_factory):
    d = tmp_path_factory.mktemp("corpus")
    pts, inten = _points()
    files = {}
    for name, kw in [("a.ply", {}), ("a.xyz", {}), ("a.csv", {}), ("a.pcd", {}),
                     ("b.pcd", {"fmt": "pcd"})]:  # fmt: skip
        rio.write_points(d / name, pts, {"intensity": inten}, **kw)
        files[name] = (d / name).read_bytes()
    from plyfile import PlyData, PlyElement

    v = np.zeros(len(pts), dtype=[("x", "f4"), ("y", "f4"), ("z", "f4")])
    v["x"], v["y"], v["z"] = pts.T
    PlyData([PlyElement.describe(v, "vertex")], text=True).write(str(d / "ascii.ply"))
    files["ascii.ply"] = (d / "ascii.ply").read_bytes()
    # binary_compressed PCD, as PCL writes it (LZF literal runs only: valid LZF)
    body = b"".join(pts[:, k].astype("<f4").tobytes() for k in range(3))
    chunks = [body[i : i + 32] for i in range(0, len(body), 32)]
    lzf = b"".join(bytes([len(c) - 1]) + c for c in chunks)
    head = (
        f"VERSION 0.7\nFIELDS x y z\nSIZE 4 4 4\nTYPE F F F\nCOUNT 1 1 1\nWIDTH {len(pts)}\n"
        f"HEIGHT 1\nVIEWPOINT 0 0 0 1 0 0 0\nPOINTS {len(pts)}\nDATA binary_compressed\n"
    )
    files["c.pcd"] = head.encode() + np.array([len(lzf), len(body)], "<u4").tobytes() + lzf
    return d, files


# --- point clouds ------------------------------------------------------------------------------
@pytest.mark.parametrize("name", ["a.ply", "ascii.ply", "a.xyz", "a.csv", "a.pcd", "c.pcd"])
def test_point_cloud_readers_on_mutated_files(corpus, tmp_path, name):
    d, files = corpus
    data = files[name]
    assert len(rio.read_points(_put(tmp_path, name, data))) == 40  # the seed file reads

    @FUZZ
    @given(mutations(data))
    def check(blob):
        _cloud_ok(_reads_or_raises_ours(rio.read_points, _put(tmp_path, name, blob)))

    check()


def _put(folder: Path, name: str, blob: bytes) -> Path:
    p = folder / name
    p.write_bytes(blob)
    return p


def test_ply_header_count_smaller_than_its_data_is_an_error(corpus, tmp_path):
    _, files = corpus
    for name in ("a.ply", "ascii.ply"):
        blob = files[name].replace(b"element vertex 40", b"element vertex 30")
        with pytest.raises(RangefuseError, match="smaller than the data"):
            rio.read_points(_put(tmp_path, name, blob))


def test_ply_of_the_wrong_byte_order_is_named(corpus, tmp_path):
    _, files = corpus
    blob = files["a.ply"].replace(b"binary_little_endian", b"binary_big_endian")
    with pytest.raises(RangefuseError, match="byte order"):
        rio.read_points(_put(tmp_path, "a.ply", blob))


# --- PTX -----------------------------------------------------------------------------------------
def test_ptx_reader_on_mutated_files(tmp_path):
    from rangefuse.ptx import read_ptx

    rows = ["4", "3", "0 0 0", "1 0 0", "0 1 0", "0 0 1", "1 0 0 0", "0 1 0 0", "0 0 1 0",
            "0 0 0 1"]  # fmt: skip
    rng = np.random.default_rng(3)
    for _ in range(12):
        x, y, z = rng.uniform(1, 3, 3)
        rows.append(f"{x:.4f} {y:.4f} {z:.4f} {rng.uniform(0, 1):.3f}")
    data = ("\n".join(rows) + "\n").encode()
    assert read_ptx(_put(tmp_path, "s.ptx", data)).xyz.shape[:2] in ((3, 4), (4, 3))

    @FUZZ
    @given(mutations(data))
    def check(blob):
        _reads_or_raises_ours(read_ptx, _put(tmp_path, "s.ptx", blob))

    check()


# --- depth images ---------------------------------------------------------------------------------
def test_depth_image_reader_on_mutated_files(tmp_path):
    import cv2

    depth = np.tile(np.arange(800, 800 + 24 * 7, 7, dtype=np.uint16), (16, 1))
    ok, png = cv2.imencode(".png", depth)
    data = png.tobytes()
    assert np.nanmax(rio.read_depth_image(_put(tmp_path, "d.png", data))) < 2

    @FUZZ
    @given(mutations(data), st.sampled_from([None, "kinect-mm", "tum", "sun"]))
    def check(blob, fmt):
        d = _reads_or_raises_ours(rio.read_depth_image, _put(tmp_path, "d.png", blob),
                                  depth_format=fmt)  # fmt: skip
        if d is not None:
            assert d.ndim == 2 and d.dtype == np.float64 and not (d <= 0).any()

    check()


def test_pgm_readers_on_mutated_files(tmp_path):
    from rangefuse.capture.recording import read_fakenect_depth, read_pnm

    raw = np.arange(900, 900 + 12 * 10, dtype="<u2").reshape(10, 12)
    data = b"P5 12 10 65535\n" + raw.tobytes()
    assert (read_fakenect_depth(_put(tmp_path, "d.pgm", data)) == raw).all()

    @FUZZ
    @given(mutations(data))
    def check(blob):
        p = _put(tmp_path, "d.pgm", blob)
        _reads_or_raises_ours(read_pnm, p)
        _reads_or_raises_ours(rio.read_depth_image, p, depth_format="nyu-raw")
        _reads_or_raises_ours(rio.read_depth_image, p)

    check()


# --- recordings: rangefuse, fakenect, TUM ---------------------------------------------------------
def _replay_all(sensor):
    """Frames read until the end or a rangefuse error."""
    n = 0
    with sensor:
        for _ in range(64):
            try:
                f = sensor.read()
            except RangefuseError:
                break
            assert f.depth_mm.dtype == np.uint16 and f.depth_mm.ndim == 2
            n += 1
    return n


def test_recording_reader_on_mutated_index_and_device_files(tmp_path):
    from rangefuse.capture.recording import RecordingWriter, ReplaySensor

    rec = tmp_path / "rec"
    with RecordingWriter(rec, device={"model": "test"}) as w:
        for i in range(3):
            w.write(type("F", (), {"depth_mm": np.full((6, 8), 900 + i, np.uint16),
                                   "timestamp_ns": i})())  # fmt: skip
    index, device = (rec / "index.jsonl").read_bytes(), (rec / "device.json").read_bytes()

    @FUZZ
    @given(mutations(index), st.booleans())
    def check(blob, on_device):
        (rec / "index.jsonl").write_bytes(index if on_device else blob)
        (rec / "device.json").write_bytes(blob if on_device else device)
        s = _reads_or_raises_ours(ReplaySensor, rec)
        if s is not None:
            _replay_all(s)

    check()


def test_fakenect_reader_on_mutated_recordings(tmp_path):
    from rangefuse.capture.recording import FakenectReplay

    rec = tmp_path / "fk"
    rec.mkdir()
    raw = np.full((480, 640), 700, dtype="<u2")
    (rec / "d-1.5-100.pgm").write_bytes(b"P5 640 480 65535\n" + raw.tobytes())
    (rec / "r-1.4-90.ppm").write_bytes(b"P6 2 2 255\n" + bytes(12))
    index = b"r-1.4-90.ppm\nd-1.5-100.pgm\na-1.6-100.dump\n"
    assert _replay_all(FakenectReplay(_put(rec, "INDEX.txt", index).parent)) == 1

    # found by a 400-case run: a NUL byte in a listed name (open() raises ValueError)
    nul = b"r-1.4-90.\x00ppm\nd-1.5-100.pgm\na-1.6-100.dump\n"
    assert _replay_all(FakenectReplay(_put(rec, "INDEX.txt", nul).parent)) == 1

    @FUZZ
    @given(mutations(index))
    def check(blob):
        s = _reads_or_raises_ours(FakenectReplay, _put(rec, "INDEX.txt", blob).parent)
        if s is not None:
            _replay_all(s)

    check()


def test_tum_reader_on_mutated_lists(tmp_path):
    import cv2
    from rangefuse.capture.recording import TumReplay

    (tmp_path / "depth").mkdir()
    cv2.imwrite(str(tmp_path / "depth" / "1.png"), np.full((6, 8), 5000, np.uint16))
    lst = b"# depth maps\n# file\n# timestamp filename\n1.0 depth/1.png\n"
    with TumReplay(_put(tmp_path, "depth.txt", lst).parent) as s:
        assert (s.read().depth_mm == 1000).all()

    @FUZZ
    @given(mutations(lst))
    def check(blob):
        s = _reads_or_raises_ours(TumReplay, _put(tmp_path, "depth.txt", blob).parent)
        if s is not None:
            _replay_all(s)

    check()


# --- calibration and intrinsics JSON --------------------------------------------------------------
def test_calibration_and_intrinsics_json_on_mutated_files(tmp_path):
    from rangefuse.camera import Intrinsics
    from rangefuse.capture.calibration import load_calibration, save_calibration

    k = Intrinsics(fx=525.0, fy=525.0, cx=319.5, cy=239.5, width=640, height=480)
    intr = json.dumps(k.to_dict()).encode()
    from rangefuse.capture.calibration import CameraCalibration

    cal = CameraCalibration(k, 0.2, [np.eye(4)], [0], (640, 480))
    save_calibration(tmp_path / "cal.json", cal)
    cdata = (tmp_path / "cal.json").read_bytes()

    @FUZZ
    @given(mutations(intr), mutations(cdata))
    def check(a, b):
        p = _put(tmp_path, "k.json", a)
        _reads_or_raises_ours(lambda: Intrinsics.from_dict(rio.read_json(p)))
        _reads_or_raises_ours(load_calibration, _put(tmp_path, "cal.json", b))

    check()
