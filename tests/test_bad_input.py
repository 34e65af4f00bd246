"""Input that used to give a silently wrong answer or an error naming the wrong cause: each
now reads right or fails with one error naming the file or option and the real problem."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from conftest import SHARED_DATA, needs_shared_data
from rangefuse import io as rio
from rangefuse.cli import EXIT_USAGE, build_parser, main
from rangefuse.errors import FileFormatError, InvalidInputError

SHARED = SHARED_DATA / "open3d-rgbd-tum-nyu-sun"
needs_shared = needs_shared_data("open3d-rgbd-tum-nyu-sun")


def _err(capsys) -> str:
    return capsys.readouterr().err


# --- --threads -------------------------------------------------------------------------------
@pytest.mark.parametrize("command", ["fuse", "demo"])
def test_threads_reaches_the_pipeline_config(command):
    from rangefuse.commands.fuse import config_from_args

    extra = ["--kinect", "k.ply", "--laser", "l.ply", "--out", "o"] if command == "fuse" else []
    args = build_parser().parse_args([command, *extra, "--threads", "3"])
    assert config_from_args(args).num_threads == 3


# --- depth images ------------------------------------------------------------------------------
def _png(path: Path, img: np.ndarray) -> Path:
    import cv2

    cv2.imwrite(str(path), img)
    return path


def test_an_8_bit_png_is_not_a_depth_image(tmp_path, capsys):
    p = _png(tmp_path / "d8.png", np.full((8, 8), 120, np.uint8))
    with pytest.raises(FileFormatError, match="8-bit"):
        rio.read_depth_image(p)
    with pytest.raises(FileFormatError, match="8-bit"):
        rio.read_depth_image(p, scale=0.001)
    img = _png(tmp_path / "img.png", np.full((8, 8, 3), 90, np.uint8))
    code = main(["segment", "--image", str(img), "--depth", str(p), "--out", str(tmp_path / "o")])
    assert code == EXIT_USAGE
    err = _err(capsys)
    assert "d8.png" in err and "8-bit" in err
    assert not (tmp_path / "o").exists()


def test_depth_scale_zero_is_named(tmp_path, capsys):
    p = _png(tmp_path / "d.png", np.full((8, 8), 1200, np.uint16))
    intr = tmp_path / "k.json"
    intr.write_text(json.dumps({"fx": 5, "fy": 5, "cx": 4, "cy": 4, "width": 8, "height": 8}))
    code = main(["fuse", "--kinect", str(p), "--intrinsics", str(intr), "--laser", str(p),
                 "--depth-scale", "0", "--out", str(tmp_path / "o")])  # fmt: skip
    assert code == EXIT_USAGE and "--depth-scale" in _err(capsys)
    with pytest.raises(InvalidInputError, match="scale"):
        rio.read_depth_image(p, scale=0.0)


def test_depth_format_presets_on_synthetic_encodings(tmp_path):
    mm = np.array([[0, 1000, 2500], [8000, 9000, 1234]], np.uint16)
    tum = _png(tmp_path / "tum.png", (mm.astype(np.uint32) * 5).astype(np.uint16))
    got = rio.read_depth_image(tum, depth_format="tum")
    np.testing.assert_allclose(got[mm > 0], mm[mm > 0] / 1000.0)
    v = mm.astype(np.uint32)
    sun = _png(tmp_path / "sun.png", (((v << 3) | (v >> 13)) & 0xFFFF).astype(np.uint16))
    got = rio.read_depth_image(sun, depth_format="sun")
    np.testing.assert_allclose(got[mm > 0], mm[mm > 0] / 1000.0)
    raw = np.array([[2047, 700], [900, 1000]], "<u2")
    nyu = tmp_path / "nyu.pgm"
    nyu.write_bytes(b"P5 2 2 65535\n" + raw.tobytes())
    got = rio.read_depth_image(nyu, depth_format="nyu-raw")
    assert np.isnan(got[0, 0])
    np.testing.assert_allclose(got[raw < 2047], 351.3 / (1092.5 - raw[raw < 2047]))
    with pytest.raises(InvalidInputError, match="not both"):
        rio.read_depth_image(tum, scale=0.001, depth_format="tum")
    with pytest.raises(InvalidInputError, match="depth_format"):
        rio.read_depth_image(tum, depth_format="kinect")


def test_unlabelled_images_of_another_encoding_are_refused_with_the_preset(tmp_path):
    rng = np.random.default_rng(0)
    mm = rng.integers(1100, 7000, (20, 20)).astype(np.uint32)
    sun = _png(tmp_path / "sun.png", (((mm << 3) | (mm >> 13)) & 0xFFFF).astype(np.uint16))
    with pytest.raises(FileFormatError, match="sun.png.*depth-format sun"):
        rio.read_depth_image(sun)
    # the user who says millimetres gets millimetres
    assert np.nanmax(rio.read_depth_image(sun, depth_format="kinect-mm")) > 8.0
    tum = _png(tmp_path / "tum.png", (mm * 5 + 1).astype(np.uint16))
    with pytest.raises(FileFormatError, match="tum.png.*depth-format tum"):
        rio.read_depth_image(tum)
    raw = rng.integers(600, 1100, (20, 20)).astype("<u2")
    pgm = tmp_path / "raw.pgm"
    pgm.write_bytes(b"P5 20 20 65535\n" + raw.tobytes())
    with pytest.raises(FileFormatError, match="raw.pgm.*depth-format nyu-raw"):
        rio.read_depth_image(pgm)
    ok = _png(tmp_path / "mm.png", mm.astype(np.uint16))  # true millimetres read as before
    np.testing.assert_allclose(rio.read_depth_image(ok), mm / 1000.0)


@needs_shared
@pytest.mark.parametrize(
    "name, fmt, p1, p50, p99",
    # SOURCE.md: TUM 1.5-7.3 m, SUN 1.1-8.8 m (1st-99th percentiles), NYU median 3.27 m
    [("TUM_depth.png", "tum", 1.5, None, 7.3), ("SUN_depth.png", "sun", 1.1, None, 8.8),
     ("NYU_depth.pgm", "nyu-raw", None, 3.27, None)],
)  # fmt: skip
def test_the_real_data_sets_read_right_with_their_preset_and_are_refused_without(
    name, fmt, p1, p50, p99
):
    d = rio.read_depth_image(SHARED / name, depth_format=fmt)
    got = np.percentile(d[np.isfinite(d)], [1, 50, 99])
    for want, value in zip((p1, p50, p99), got):
        if want is not None:
            assert value == pytest.approx(want, abs=0.05)
    with pytest.raises(FileFormatError, match=f"{name}.*depth-format {fmt}"):
        rio.read_depth_image(SHARED / name)


# --- fuse's inputs --------------------------------------------------------------------------------
@pytest.fixture(scope="module")
def clouds(tmp_path_factory):
    d = tmp_path_factory.mktemp("clouds")
    rng = np.random.default_rng(1)
    rio.write_points(d / "k.ply", rng.uniform(0, 1, (500, 3)))
    rio.write_points(d / "l5.ply", rng.uniform(0, 1, (5, 3)))
    return d


def _fuse(d: Path, tmp_path: Path, *extra: str) -> int:
    return main(["fuse", "--kinect", str(d / "k.ply"), "--laser", str(d / "l5.ply"),
                 "--out", str(tmp_path / "o"), "-q", *extra])  # fmt: skip


def test_a_five_point_laser_cloud_is_named_as_too_small(clouds, tmp_path, capsys):
    assert _fuse(clouds, tmp_path) == EXIT_USAGE
    err = _err(capsys)
    assert "--laser" in err and "l5.ply" in err and "5 valid points" in err
    assert "units" not in err


@pytest.mark.parametrize(
    "matrix, words",
    [("nan 0 0 0\n0 1 0 0\n0 0 1 0\n0 0 0 1\n", ("--init", "NaN")),
     ("2 0 0 0\n0 2 0 0\n0 0 2 0\n0 0 0 1\n", ("--init", "not a rigid")),
     ("eye\n", ("init.txt",))],
)  # fmt: skip
def test_init_matrices_are_checked_and_named(clouds, tmp_path, capsys, matrix, words):
    (tmp_path / "init.txt").write_text(matrix)
    assert _fuse(clouds, tmp_path, "--init", str(tmp_path / "init.txt")) == EXIT_USAGE
    err = _err(capsys)
    assert all(w in err for w in words), err
    assert "`points`" not in err


def test_intrinsics_errors_name_the_file(tmp_path, capsys):
    bad = tmp_path / "intr.json"
    bad.write_text(json.dumps({"fx": 5, "fy": 5}))
    img = _png(tmp_path / "img.png", np.full((8, 8, 3), 90, np.uint8))
    code = main(["segment", "--image", str(img), "--intrinsics", str(bad),
                 "--out", str(tmp_path / "o")])  # fmt: skip
    assert code == EXIT_USAGE
    assert "intr.json" in _err(capsys)


def test_a_pose_that_is_not_numbers_is_a_file_error(tmp_path):
    from rangefuse.commands.evaluate import read_pose
    from rangefuse.report import Report

    Report("coreg", results={"t_device_reference": "eye"}).write(tmp_path / "pose.json")
    with pytest.raises(FileFormatError, match="pose.json"):
        read_pose(str(tmp_path / "pose.json"))


def test_multi_line_errors_are_printed_whole(tmp_path, capsys, monkeypatch):
    import rangefuse.capture.kinect as kin
    from rangefuse.errors import SensorError

    class NoDevice:
        def __init__(self, **kwargs):
            raise SensorError(f"no Kinect v1 found: the udev rule:\n{kin.UDEV_RULE}")

    monkeypatch.setattr(kin, "KinectV1Device", NoDevice)
    assert main(["capture", "kinect", "--out", str(tmp_path / "rec")]) != 0
    assert 'ATTR{idVendor}=="045e"' in _err(capsys)


# --- the core's entry points ----------------------------------------------------------------------
def test_num_threads_out_of_range_is_an_input_error_or_capped():
    from rangefuse import KdTree

    tree = KdTree(np.random.default_rng(0).uniform(0, 1, (50, 3)))
    with pytest.raises(InvalidInputError, match="num_threads"):
        tree.query(np.zeros((1, 3)), num_threads=0)
    want = tree.query(np.zeros((1, 3)))
    for n in (2**64, 10**6):  # more threads than CPUs: capped, with a warning (no overflow)
        with pytest.warns(RuntimeWarning, match="num_threads"):
            got = tree.query(np.zeros((1, 3)), num_threads=n)
        np.testing.assert_array_equal(got[1], want[1])


def test_coordinates_that_overflow_squared_distances_are_refused():
    from rangefuse import KdTree

    pts = np.random.default_rng(0).uniform(-1, 1, (50, 3)) * 1e200
    with pytest.raises(InvalidInputError, match="1e150"):
        KdTree(pts)
    tree = KdTree(pts * 1e-51)  # 1e149: accepted, and the distances are finite
    d, _ = tree.query(pts[:5] * 1e-51)
    assert np.isfinite(d).all()


def test_icp_arguments_are_checked():
    from rangefuse import icp

    rng = np.random.default_rng(0)
    tgt = rng.uniform(0, 1, (30, 3))
    with pytest.raises(InvalidInputError, match="normal_neighbors.*30"):
        icp(tgt, tgt, max_correspondence_distance=0.1, normal_neighbors=50)
    with pytest.raises(TypeError, match="max_correspondence_distance"):
        icp(tgt, tgt, max_correspondence_distance="0.1")


def test_a_collinear_target_is_degenerate_not_a_perfect_fit_without_pairs():
    from rangefuse import icp

    line = np.column_stack([np.linspace(0, 1, 200), np.zeros(200), np.zeros(200)])
    r = icp(line + [0, 0.001, 0], line, max_correspondence_distance=0.05)
    # pairs within the gate (fitness 1) but no plane on a line: the geometry fixes no pose
    assert r.stop_reason == "degenerate" and not r.converged
