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
from rangefuse.errors import FileFormatError, InvalidInputError, InvalidTypeError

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


# --- the public functions' arguments ----------------------------------------------------------
# Each bad argument of fuse, icp, segment, evaluate and coregister raises one rangefuse error
# that names it and the problem, before any stage runs on it.
@pytest.fixture(scope="module")
def pts():
    return np.random.default_rng(2).uniform(0, 1, (500, 3))


class _Frame:
    """A Kinect frame as fuse() reads one: ``depth``, ``intrinsics`` and ``depth_scale``."""

    def __init__(self, depth, intrinsics, depth_scale=1.0):
        self.depth, self.intrinsics, self.depth_scale = depth, intrinsics, depth_scale


@pytest.mark.parametrize(
    "scale, exc, words",
    [(0.0, InvalidInputError, "`kinect.depth_scale` must be finite and > 0, got 0.0"),
     (float("nan"), InvalidInputError, "`kinect.depth_scale` must be finite and > 0"),
     ("0.001", InvalidTypeError, "`kinect.depth_scale` must be a number")],
)  # fmt: skip
def test_fuse_names_a_bad_depth_scale(pts, scale, exc, words):
    from rangefuse import Intrinsics, fuse

    k = Intrinsics(fx=50, fy=50, cx=16, cy=12, width=32, height=24)
    with pytest.raises(exc) as e:
        fuse(_Frame(np.full((24, 32), 1000.0), k, scale), pts)
    assert words in str(e.value)


def test_fuse_names_the_depth_image_and_its_valid_pixels(pts):
    from rangefuse import Intrinsics, fuse

    k = Intrinsics(fx=50, fy=50, cx=16, cy=12, width=32, height=24)
    with pytest.raises(InvalidInputError, match=r"`kinect.depth`: `depth` has shape \(10, 10\)"):
        fuse(_Frame(np.ones((10, 10)), k), pts)
    depth = np.zeros((24, 32))
    depth[:5, :10] = 1.0  # 50 pixels
    with pytest.raises(InvalidInputError, match="`kinect.depth` has 50 valid pixels.*100"):
        fuse(_Frame(depth, k), pts)


@pytest.mark.parametrize("n", [0, 1, 5, 99])
def test_fuse_names_a_cloud_too_small(pts, n):
    from rangefuse import fuse

    with pytest.raises(InvalidInputError, match=f"`laser` has {n} points; fusing needs at least"):
        fuse(pts, pts[:n])
    with pytest.raises(InvalidInputError, match=f"`kinect` has {n} points"):
        fuse(pts[:n], pts)


def test_fuse_names_identical_and_overflowing_points(pts):
    from rangefuse import DegenerateInputError, fuse

    with pytest.raises(DegenerateInputError, match="`laser`: all 500 points are identical"):
        fuse(pts, np.broadcast_to(pts[:1], pts.shape).copy())
    with pytest.raises(InvalidInputError, match="`kinect` has 500 point.*beyond 1e\\+150"):
        fuse(pts * 1e200, pts)
    # squares of 1e-200 underflow: the RMS size is taken scaled, and the ratio named
    with pytest.raises(InvalidInputError, match="the laser cloud is 1e\\+200x the size"):
        fuse(pts * 1e-200, pts)


@pytest.mark.parametrize(
    "init, words",
    [(np.where(np.eye(4) > 0, np.nan, 0.0), "`align.init` holds NaN or inf"),
     (np.diag([2.0, 2, 2, 1]), "`align.init` is not a rigid transform.*lengths 2, 2, 2"),
     (np.diag([-1.0, 1, 1, 1]), "`align.init` is not a rigid transform.*det -1"),
     (np.eye(3), r"`align.init` must have shape \(4, 4\)")],
)  # fmt: skip
def test_fuse_names_a_bad_initial_transform(pts, init, words):
    from rangefuse import FusionConfig, fuse

    cfg = FusionConfig().replace(**{"align.initial": "given", "align.init": init.tolist()})
    with pytest.raises(InvalidInputError, match=words):
        fuse(pts, pts, cfg)


def test_fuse_refuses_an_initial_transform_it_would_ignore(pts):
    from rangefuse import FusionConfig, fuse

    cfg = FusionConfig().replace(**{"align.init": np.eye(4).tolist()})  # initial stays "pca"
    with pytest.raises(InvalidInputError, match="`align.init` is given but `align.initial`"):
        fuse(pts, pts, cfg)


def test_fuse_checks_a_config_built_without_the_loader(pts):
    import dataclasses

    from rangefuse import FusionConfig, fuse

    cfg = FusionConfig()
    bad = dataclasses.replace(cfg, align=dataclasses.replace(cfg.align, max_rmse_m=-1.0))
    with pytest.raises(InvalidInputError, match="config `align.max_rmse_m` must be > 0"):
        fuse(pts, pts, bad)
    with pytest.raises(InvalidTypeError, match="`num_threads` must be an int, got str"):
        fuse(pts, pts, dataclasses.replace(cfg, num_threads="2"))
    with pytest.raises(InvalidInputError, match="`align.voxel_sizes_m` must be a non-empty"):
        FusionConfig.from_dict({"align": {"voxel_sizes_m": [0.02, float("nan")]}})


@pytest.mark.parametrize(
    "mask, exc, words",
    [(np.full((4, 4), 0.5), InvalidInputError, "`mask` is a float array holding NaN or fract"),
     (np.full((4, 4), "a"), InvalidTypeError, "`mask` must be a bool or numeric array"),
     (np.ones(4, bool), InvalidInputError, r"`mask` must be a 2-D \(H, W\) mask")],
)  # fmt: skip
def test_masks_must_be_masks(pts, mask, exc, words):
    from rangefuse import fuse, segment

    with pytest.raises(exc, match=words):
        fuse(pts, pts, mask=mask)
    with pytest.raises(exc, match=words):
        segment(np.zeros((4, 4)), n_classes=2, mask=mask)


def test_icp_refuses_a_target_of_one_repeated_point():
    from rangefuse import DegenerateInputError, icp

    g = np.linspace(-1, 1, 20)
    x, y = np.meshgrid(g, g)
    src = np.column_stack([x.ravel(), y.ravel(), 0.1 * np.sin(3 * x.ravel())])
    # GICP once "converged" onto such a target, with 9 of 400 points paired
    for method in ("gicp", "point_to_point", "point_to_plane"):
        with pytest.raises(DegenerateInputError, match="`target`: all 400 points are identical"):
            icp(src, np.zeros_like(src), max_correspondence_distance=0.5, method=method)


def test_segment_names_values_beyond_float32():
    from rangefuse import segment

    img = np.random.default_rng(0).uniform(0, 1, (8, 8))
    with pytest.raises(InvalidInputError, match="`image` has a value beyond float32's range"):
        segment(img * 1e200, n_classes=2)
    with pytest.raises(InvalidInputError, match="`depth`.*outside the float32 range"):
        segment(img, img * 1e-200 + 1e-200, n_classes=2)  # inverse depth would be 1e200


def test_evaluate_names_its_arguments():
    from rangefuse import evaluate

    k = {"fx": 50, "fy": 50, "cx": 16, "cy": 12, "width": 32, "height": 24}
    ref = np.random.default_rng(0).uniform(1, 2, (100, 3))
    frames = [np.full((24, 32), 1500, np.uint16)] * 2
    nan_t = np.where(np.eye(4) > 0, np.nan, 0.0)
    with pytest.raises(InvalidInputError, match="`t_device_reference` holds NaN"):
        evaluate(ref, nan_t, frames, k)
    with pytest.raises(InvalidInputError, match="`t_device_reference` is not a rigid"):
        evaluate(ref, np.diag([2.0, 2, 2, 1]), frames, k)
    bad = ref.copy()
    bad[3, 1] = np.nan
    with pytest.raises(InvalidInputError, match="`reference` has 1 non-finite point.*row 3"):
        evaluate(bad, np.eye(4), frames, k)
    with pytest.raises(InvalidInputError, match=r"`intervals_m`\[1\] = \(0.1, -0.1\)"):
        evaluate(ref, np.eye(4), frames, k, intervals_m=[(-0.1, 0.1), (0.1, -0.1)])
    with pytest.raises(InvalidInputError, match=r"`intervals_m`\[0\]"):
        evaluate(ref, np.eye(4), frames, k, intervals_m=[(float("nan"), 0.1)])
    for name in ("surface_max_edge_m", "front_tolerance_m", "shadow_tolerance_m", "depth_scale"):
        with pytest.raises(InvalidTypeError, match=f"`{name}` must be a number, got str"):
            evaluate(ref, np.eye(4), frames, k, **{name: "0.1"})


def test_frame_stacks_refuse_mixed_units_and_empty_frames():
    from rangefuse.framestack import stack_statistics

    mm = np.full((4, 5), 1500, np.uint16)
    with pytest.raises(InvalidInputError, match="frame 1 is float64, the first was uint16"):
        stack_statistics([mm, mm / 1000.0])
    with pytest.raises(InvalidInputError, match=r"frame 0 must be an \(H, W\) depth image"):
        stack_statistics([np.zeros((0, 5), np.uint16)])
    with pytest.raises(InvalidTypeError, match="`min_count` must be an int"):
        stack_statistics([mm, mm], min_count=1.5)
    with pytest.raises(InvalidTypeError, match="`min_count_share` must be a number"):
        stack_statistics([mm, mm], min_count_share="0.5")


def _grid():
    from rangefuse.ptx import ReferenceScan

    rng = np.random.default_rng(0)
    return ReferenceScan(rng.uniform(1, 2, (24, 32, 3)), rng.uniform(0, 1, (24, 32)).astype("f4"))


@pytest.mark.parametrize(
    "image, exc, words",
    [(np.where(np.eye(24, 32) > 0, np.nan, 0.5), InvalidInputError, "`device_image` has a non-"),
     (np.full((24, 32), 300.0), InvalidInputError, r"intensities in \[0, 1\].*got \[300, 300\]"),
     (np.zeros((24, 32), np.int64), InvalidTypeError, "`device_image` must be uint8, uint16"),
     (np.zeros((24, 32), complex), InvalidTypeError, "got dtype complex128")],
)  # fmt: skip
def test_coregister_names_a_bad_device_image(image, exc, words):
    from rangefuse import coregister

    k = {"fx": 50, "fy": 50, "cx": 16, "cy": 12, "width": 32, "height": 24}
    with pytest.raises(exc, match=words):
        coregister(_grid(), image, k)


@pytest.mark.parametrize(
    "kwargs, exc, words",
    [({"seed": -1}, InvalidInputError, "`seed` must be >= 0"),
     ({"seed": "a"}, InvalidTypeError, "`seed` must be an int"),
     ({"control_points": (np.zeros((8, 3)), np.zeros((8, 2)))}, InvalidInputError,
      r"uv_device must have shape \(N, 2\), got \(8, 3\)"),
     ({"control_points": (np.zeros((8, 2)), np.full((8, 2), np.nan))}, InvalidInputError,
      "uv_reference holds NaN"),
     ({"control_points": (np.zeros((8, 2)), np.zeros((7, 2)))}, InvalidInputError,
      "differ in shape"),
     ({"control_points": np.zeros((8, 4))}, InvalidTypeError, "a CSV path or a pair")],
)  # fmt: skip
def test_coregister_names_bad_control_points_and_seeds(kwargs, exc, words):
    from rangefuse import coregister

    k = {"fx": 50, "fy": 50, "cx": 16, "cy": 12, "width": 32, "height": 24}
    with pytest.raises(exc, match=words):
        coregister(_grid(), np.zeros((24, 32), np.uint8), k, **kwargs)


def test_a_float_rgb_intensity_image_reads_as_its_8_bit_twin():
    import cv2
    from rangefuse.coregistration import match_keypoints

    rng = np.random.default_rng(0)
    rgb = cv2.GaussianBlur(rng.integers(0, 256, (120, 160, 3)).astype(np.uint8), (5, 5), 1.5)
    grey = cv2.cvtColor(rgb, cv2.COLOR_RGB2GRAY)
    want = match_keypoints(grey[:, 8:], grey[:, :-8])
    got = match_keypoints((rgb / 255.0)[:, 8:], grey[:, :-8])  # once all zeros: no match
    assert len(want[0]) > 20
    np.testing.assert_array_equal(got[0], want[0])
    np.testing.assert_array_equal(got[1], want[1])


def test_intrinsics_arguments_are_checked_where_given(pts):
    from rangefuse import fuse, segment

    with pytest.raises(InvalidTypeError, match="`kinect_intrinsics` must be an Intrinsics"):
        fuse(pts, pts, kinect_intrinsics="k.json")  # was ignored without a mask
    with pytest.raises(InvalidTypeError, match="`intrinsics` must be an Intrinsics"):
        segment(np.zeros((4, 4)), n_classes=2, intrinsics="k.json")
