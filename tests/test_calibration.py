"""Camera and stereo calibration on real chessboards, and the Kinect's RGB<->depth mapping."""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np
import pytest
from conftest import SHARED_DATA, needs_shared_data

from rangefuse.camera import KINECT_V1_DEPTH_INTRINSICS, KINECT_V1_RGB_INTRINSICS, Intrinsics
from rangefuse.capture import (
    CameraCalibration,
    KinectCalibration,
    StereoCalibration,
    calibrate_camera,
    find_chessboard,
    load_calibration,
    save_calibration,
    stereo_calibrate,
)
from rangefuse.capture.calibration import board_points, stereo_calibrate_from_points
from rangefuse.errors import DegenerateInputError, FileFormatError, InvalidInputError

BOARDS = Path(__file__).parent / "data" / "chessboard"
LEFT = sorted(BOARDS.glob("left*.jpg"))
RIGHT = sorted(BOARDS.glob("right*.jpg"))


def _angle_deg(r: np.ndarray) -> float:
    return float(np.degrees(np.arccos(np.clip((np.trace(r) - 1) / 2, -1, 1))))


@pytest.fixture(scope="module")
def left_cal():
    return calibrate_camera(LEFT, (9, 6), 0.025)


def test_real_boards_give_opencvs_own_calibration(left_cal):
    assert len(LEFT) == 8 and left_cal.views_used == list(range(8))
    fs = cv2.FileStorage(str(BOARDS / "left_intrinsics.yml"), cv2.FILE_STORAGE_READ)
    k_ref = fs.getNode("camera_matrix").mat()
    ext = fs.getNode("extrinsic_parameters").mat()  # 13 views: left01..09, 11..14
    fs.release()
    k = left_cal.intrinsics
    # OpenCV's result from all 13 views: fx = fy = 535.92, cx 342.28, cy 235.57.
    assert abs(k.fx - k_ref[0, 0]) / k_ref[0, 0] < 0.01
    assert abs(k.fy - k_ref[1, 1]) / k_ref[1, 1] < 0.01
    assert abs(k.cx - k_ref[0, 2]) < 3 and abs(k.cy - k_ref[1, 2]) < 3
    assert left_cal.rms_px < 0.6
    # The board poses agree with OpenCV's per-view extrinsics (first 8 views).
    for t, e in zip(left_cal.t_camera_board, ext[:8]):
        assert np.linalg.norm(t[:3, 3] - e[3:]) < 0.004
        assert _angle_deg(cv2.Rodrigues(e[:3])[0].T @ t[:3, :3]) < 0.5


def test_stereo_on_real_pairs_is_consistent_with_each_views_poses(left_cal):
    s = stereo_calibrate(LEFT, RIGHT, (9, 6), 0.025, intrinsics_a=left_cal.intrinsics)
    assert s.views_used == list(range(8)) and s.rms_px < 0.8
    t_ra = s.t_b_a
    # A horizontal stereo rig: the baseline along x, a few cm, little rotation.
    assert 0.05 < abs(t_ra[0, 3]) < 0.15 and np.hypot(t_ra[1, 3], t_ra[2, 3]) < 0.01
    assert _angle_deg(t_ra[:3, :3]) < 2.0
    # Each view's right-camera board pose (solvePnP alone) = t_b_a @ left pose.
    obj = board_points((9, 6), 0.025)
    kr = s.intrinsics_b
    for i, tl in zip(s.views_used, left_cal.t_camera_board):
        c = find_chessboard(RIGHT[i])
        ok, rv, tv = cv2.solvePnP(obj, c, kr.matrix, np.asarray(kr.distortion))
        assert ok
        pred = t_ra @ tl
        assert np.linalg.norm(pred[:3, 3] - tv.ravel()) < 0.005
        assert _angle_deg(cv2.Rodrigues(rv)[0].T @ pred[:3, :3]) < 1.0


def test_stereo_recovers_a_known_transform_from_synthetic_corners(rng):
    ka = Intrinsics(580.0, 580.0, 320.0, 240.0, 640, 480)
    kb = Intrinsics(530.0, 527.0, 328.0, 268.0, 640, 480, (0.1, -0.2, 0.001, 0.0005, 0.1))
    t_ba = np.eye(4)
    t_ba[:3, :3] = cv2.Rodrigues(np.radians([0.8, -1.2, 0.5]))[0]
    t_ba[:3, 3] = [-0.025, 0.002, -0.004]  # the Kinect's ~2.5 cm IR-to-RGB offset
    obj = board_points((9, 6), 0.03)
    oa, ia, ib = [], [], []
    for _ in range(8):
        rv = np.radians(rng.uniform(-25, 25, 3))
        tv = np.array([rng.uniform(-0.15, 0.0), rng.uniform(-0.1, 0.0), rng.uniform(0.7, 1.2)])
        pa, _ = cv2.projectPoints(obj, rv, tv, ka.matrix, np.zeros(5))
        tb = t_ba @ np.vstack([np.hstack([cv2.Rodrigues(rv)[0], tv[:, None]]), [0, 0, 0, 1]])
        pb, _ = cv2.projectPoints(obj, cv2.Rodrigues(tb[:3, :3])[0], tb[:3, 3], kb.matrix,
                                  np.asarray(kb.distortion))  # fmt: skip
        oa.append(obj)
        ia.append(pa + rng.normal(0, 0.1, pa.shape))
        ib.append(pb + rng.normal(0, 0.1, pb.shape))
    s = stereo_calibrate_from_points(oa, ia, ib, ka, kb)
    assert np.linalg.norm(s.t_b_a[:3, 3] - t_ba[:3, 3]) < 0.001
    assert _angle_deg(s.t_b_a[:3, :3].T @ t_ba[:3, :3]) < 0.05
    assert s.rms_px < 0.2


def test_too_few_views_and_bad_images(tmp_path):
    with pytest.raises(DegenerateInputError, match="3 views"):
        calibrate_camera(LEFT[:2])
    blank = np.zeros((480, 640), np.uint8)
    assert find_chessboard(blank) is None
    with pytest.raises(DegenerateInputError):
        calibrate_camera([blank] * 4)
    with pytest.raises(FileFormatError):
        calibrate_camera([tmp_path / "none.jpg"])
    with pytest.raises(InvalidInputError, match="pair up"):
        stereo_calibrate(LEFT[:3], RIGHT[:2])
    with pytest.raises(InvalidInputError, match="pattern_size"):
        board_points((1, 6), 0.025)


def test_json_round_trips(tmp_path, left_cal):
    kc = KinectCalibration(KINECT_V1_DEPTH_INTRINSICS, KINECT_V1_RGB_INTRINSICS, np.eye(4),
                           {"const_shift": 200})  # fmt: skip
    for obj, cls in ((kc, KinectCalibration), (left_cal, CameraCalibration)):
        save_calibration(tmp_path / "c.json", obj)
        back = load_calibration(tmp_path / "c.json")
        assert isinstance(back, cls)
    assert back.intrinsics == left_cal.intrinsics
    s = StereoCalibration(KINECT_V1_DEPTH_INTRINSICS, KINECT_V1_RGB_INTRINSICS, np.eye(4), 0.3, [0])
    save_calibration(tmp_path / "s.json", s)
    assert np.array_equal(load_calibration(tmp_path / "s.json").t_b_a, np.eye(4))
    (tmp_path / "bad.json").write_text('{"type": "kinect", "rgb_intrinsics": {}}')
    with pytest.raises((FileFormatError, InvalidInputError)):
        load_calibration(tmp_path / "bad.json")
    (tmp_path / "x.json").write_text("[1, 2]")
    with pytest.raises(FileFormatError, match="type"):
        load_calibration(tmp_path / "x.json")
    with pytest.raises(InvalidInputError, match="rigid"):
        KinectCalibration(KINECT_V1_DEPTH_INTRINSICS, KINECT_V1_RGB_INTRINSICS, 2 * np.eye(4))


@needs_shared_data("kinect-v1-calibration-rgbdemo")
def test_rgbdemo_calibration_file():
    kc = KinectCalibration.from_rgbdemo_yaml(
        SHARED_DATA / "kinect-v1-calibration-rgbdemo" / "kinect_calibration.yml"
    )
    assert kc.depth == KINECT_V1_DEPTH_INTRINSICS and kc.rgb == KINECT_V1_RGB_INTRINSICS
    assert 0.02 < np.linalg.norm(kc.t_rgb_depth[:3, 3]) < 0.03  # |T| ~ 2.5 cm (SOURCE.md)


@pytest.fixture(scope="module")
def kinect_cal():
    t = np.eye(4)
    t[:3, :3] = cv2.Rodrigues(np.radians([0.5, -1.0, 0.3]))[0]
    t[:3, 3] = [-0.025, 0.001, 0.003]
    return KinectCalibration(KINECT_V1_DEPTH_INTRINSICS, KINECT_V1_RGB_INTRINSICS, t)


def _tilted_plane_depth(k: Intrinsics) -> np.ndarray:
    """Depth (m) of the plane z = 1.0 + 0.3 x seen by camera k (exact, lens distortion undone)."""
    from rangefuse.capture.laser import pixel_rays

    v, u = np.mgrid[0 : k.height, 0 : k.width]
    r = pixel_rays(u.ravel(), v.ravel(), k)
    t = 1.0 / (r[:, 2] - 0.3 * r[:, 0])
    return (r[:, 2] * t).reshape(k.shape)


def test_depth_to_rgb_pixels_matches_an_independent_projection(kinect_cal):
    depth = _tilted_plane_depth(kinect_cal.depth)
    depth[:5] = 0  # no reading
    mu, mv = kinect_cal.depth_to_rgb_pixels(depth)
    assert np.all(np.isnan(mu[:5]))
    # Independently: undistort the depth pixel, back-project, move, project with distortion.
    kd, kr = kinect_cal.depth, kinect_cal.rgb
    pix = np.array([[100.0, 50.0], [320.0, 240.0], [600.0, 400.0]])
    und = cv2.undistortPoints(pix.reshape(-1, 1, 2), kd.matrix, np.asarray(kd.distortion))
    xy = und.reshape(-1, 2)
    z = depth[pix[:, 1].astype(int), pix[:, 0].astype(int)]
    p = np.column_stack([xy * z[:, None], z])
    t = kinect_cal.t_rgb_depth
    q = p @ t[:3, :3].T + t[:3, 3]
    ref, _ = cv2.projectPoints(q, np.zeros(3), np.zeros(3), kr.matrix, np.asarray(kr.distortion))
    got = np.column_stack([mu[pix[:, 1].astype(int), pix[:, 0].astype(int)],
                           mv[pix[:, 1].astype(int), pix[:, 0].astype(int)]])  # fmt: skip
    assert np.abs(got - ref.reshape(-1, 2)).max() < 1e-3


def test_rgb_and_masks_carried_into_the_depth_image(kinect_cal):
    depth = _tilted_plane_depth(kinect_cal.depth)
    kr = kinect_cal.rgb
    v, u = np.mgrid[0 : kr.height, 0 : kr.width]
    # An RGB "image" holding its own coordinates: registered, it must hold the mapping.
    coords = np.stack([u, v, np.zeros_like(u)], -1).astype(np.float32)
    reg = kinect_cal.register_rgb_to_depth(coords, depth)
    mu, mv = kinect_cal.depth_to_rgb_pixels(depth)
    inside = (mu > 1) & (mu < kr.width - 2) & (mv > 1) & (mv < kr.height - 2)
    assert inside.mean() > 0.7
    assert np.abs(reg[..., 0][inside] - mu[inside]).max() < 1e-3
    assert np.abs(reg[..., 1][inside] - mv[inside]).max() < 1e-3
    # A segmentation mask of the colour image, carried to the depth image.
    mask = np.zeros(kr.shape, bool)
    mask[200:300, 250:400] = True
    m = kinect_cal.map_rgb_mask_to_depth(mask, depth)
    iu, iv = np.rint(mu), np.rint(mv)
    want = inside & (iu >= 250) & (iu < 400) & (iv >= 200) & (iv < 300)
    assert np.array_equal(m[inside], want[inside]) and m.sum() > 10_000
    with pytest.raises(InvalidInputError, match="mask"):
        kinect_cal.map_rgb_mask_to_depth(mask[:10], depth)
    with pytest.raises(InvalidInputError, match="depth_m"):
        kinect_cal.depth_to_rgb_pixels(depth[:10])


def test_depth_registered_into_the_rgb_image(kinect_cal):
    depth = _tilted_plane_depth(kinect_cal.depth)
    d_rgb = kinect_cal.register_depth_to_rgb(depth)
    filled = d_rgb > 0
    assert filled.mean() > 0.6
    # The plane in the RGB frame: x_rgb = R x_d + T; check the filled pixels lie on it.
    from rangefuse.capture.laser import pixel_rays

    v, u = np.nonzero(filled)
    r = pixel_rays(u, v, kinect_cal.rgb)
    p_rgb = r * d_rgb[v, u][:, None].astype(np.float64)
    t_inv = np.linalg.inv(kinect_cal.t_rgb_depth)
    p_d = p_rgb @ t_inv[:3, :3].T + t_inv[:3, 3]
    resid = p_d[:, 2] - (1.0 + 0.3 * p_d[:, 0])
    # Each RGB pixel takes a depth sample that lands within half a pixel of its centre.
    assert np.percentile(np.abs(resid), 99) < 0.002


def test_identity_registration_of_a_simulated_frame():
    from rangefuse.simulate import KinectV1, terrain_scene

    f = KinectV1().capture(terrain_scene(1), seed=0)
    kc = KinectCalibration(f.intrinsics, f.intrinsics, np.eye(4))
    reg = kc.register_rgb_to_depth(f.rgb, f.depth)
    valid = f.depth > 0
    assert np.array_equal(reg[valid], f.rgb[valid])
    assert np.all(reg[~valid] == 0)


def test_laser_scanner_frame_in_the_kinect_depth_frame(kinect_cal, rng):
    from rangefuse.capture.calibration import t_kinect_laser

    t_rgb_laser = np.eye(4)
    t_rgb_laser[:3, :3] = cv2.Rodrigues(np.radians([2.0, -14.0, 1.0]))[0]
    t_rgb_laser[:3, 3] = [0.12, 0.13, 0.01]
    p_laser = rng.normal(size=(10, 3))
    t = t_kinect_laser(t_rgb_laser, kinect_cal)
    p_depth = p_laser @ t[:3, :3].T + t[:3, 3]
    # Into RGB directly, or through the depth frame: the same points.
    t_rd = kinect_cal.t_rgb_depth
    via = p_depth @ t_rd[:3, :3].T + t_rd[:3, 3]
    direct = p_laser @ t_rgb_laser[:3, :3].T + t_rgb_laser[:3, 3]
    assert np.abs(via - direct).max() < 1e-12
    with pytest.raises(InvalidInputError, match="t_rgb_lasercam"):
        t_kinect_laser(np.eye(3), kinect_cal)
