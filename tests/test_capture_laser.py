"""The laser line scanner's chain on simulated stripe images with exact truth, and the
Stanford (Cyberware laser-stripe) scans' organized range grids."""

from __future__ import annotations

import logging
from pathlib import Path

import cv2
import numpy as np
import pytest

from rangefuse.capture import (
    LaserLineCapture,
    LaserPlane,
    ReplaySensor,
    SensorError,
    StageMotion,
    calibrate_laser_plane,
    fit_plane,
    record,
    stripe_centres,
    triangulate,
)
from rangefuse.capture.laser import FrameRejected, detect_stripe, read_range_grid
from rangefuse.errors import DegenerateInputError, EndOfStream, FileFormatError, InvalidInputError
from rangefuse.simulate import (
    StripeRig,
    demo_heights,
    heightfield_surface,
    plane_surface,
    render_chessboard,
)

DATA = Path(__file__).parent / "data"
GROUND = 0.5  # the relief's ground, metres in front of the camera


def _rot(axis, deg):
    return cv2.Rodrigues(np.asarray(axis, float) / np.linalg.norm(axis) * np.radians(deg))[0]


def _board_views(rig, rng, poses):
    views = []
    for ax, deg, t in poses:
        tcb = np.eye(4)
        tcb[:3, :3], tcb[:3, 3] = _rot(ax, deg), t
        board, alb = render_chessboard(rig.intrinsics, tcb, (9, 6), 0.025)
        off = np.clip(np.rint(board + rng.normal(0, 2, board.shape)), 0, 255).astype(np.uint8)
        on = rig.render(plane_surface(tcb[:3, 3], tcb[:3, 2]), rng, albedo=alb, base_image=board)
        views.append((off, on.image))
    return views


POSES = [((1, 0, 0), 20, (-0.1, -0.06, 0.45)), ((0, 1, 0), -25, (-0.1, -0.06, 0.5)),
         ((1, 1, 0), 15, (-0.08, -0.07, 0.55)), ((1, 0, 0), -15, (-0.1, -0.05, 0.48))]  # fmt: skip


@pytest.fixture(scope="module")
def rig():
    return StripeRig()


@pytest.fixture(scope="module")
def calibrated_plane(rig):
    views = _board_views(rig, np.random.default_rng(5), POSES)
    cal = calibrate_laser_plane(views, rig.intrinsics, pattern_size=(9, 6), square_size_m=0.025)
    return cal


@pytest.mark.parametrize("method", ["gaussian", "cog"])
def test_stripe_centres_within_a_tenth_of_a_pixel(rig, method):
    errs = {0.7: [], 0.4: []}
    for lo in errs:
        rng = np.random.default_rng(1)
        for s in (0.03, 0.07, 0.12, 0.15):
            surf = heightfield_surface(demo_heights, GROUND, s)
            # Albedo varying along the stripe: the centre must not depend on brightness.
            mid, amp = (1 + lo) / 2, (1 - lo) / 2
            im = rig.render(surf, rng, albedo=lambda p, m=mid, a=amp: m + a * np.sin(40 * p[:, 0]))
            c = stripe_centres(im.image, method=method)
            truth = np.isfinite(im.centre_v)
            assert np.isfinite(c[truth]).mean() > 0.99
            ok = np.isfinite(c) & truth
            errs[lo].append(c[ok] - im.centre_v[ok])
    # The stripe really moves over the relief (tens of pixels): not a flat line.
    assert np.nanmax(im.centre_v) - np.nanmin(im.centre_v) > 0.5
    e7, e4 = np.concatenate(errs[0.7]), np.concatenate(errs[0.4])
    # Peak 126-180 grey levels over noise 2 (SNR >= 60): every column within 0.1 px.
    assert np.abs(e7).max() < 0.1, (np.abs(e7).max(), method)
    assert np.sqrt(np.mean(e7**2)) < 0.03 and abs(e7.mean()) < 0.01
    # Peak down to 72 (SNR 36): 99 % of the columns within 0.1 px.
    assert np.percentile(np.abs(e4), 99) < 0.1 and np.sqrt(np.mean(e4**2)) < 0.04


def test_columns_without_a_stripe_are_rejected(rig):
    rng = np.random.default_rng(2)
    surf = heightfield_surface(demo_heights, GROUND, 0.07)
    # The stripe is blocked over columns 200-299 (albedo 0 there).
    u = np.arange(640)
    im = rig.render(surf, rng, albedo=lambda p: np.where((u >= 200) & (u < 300), 0.0, 1.0))
    c = stripe_centres(im.image)
    assert np.all(np.isnan(c[200:300]))
    assert np.isfinite(c[:200]).all() and np.isfinite(c[300:]).all()
    blank = np.clip(rng.normal(12, 2, (480, 640)), 0, 255).astype(np.uint8)
    assert np.all(np.isnan(stripe_centres(blank)))
    assert np.all(np.isnan(stripe_centres(blank, method="cog")))
    with pytest.raises(InvalidInputError, match="method"):
        stripe_centres(blank, method="steger")
    with pytest.raises(InvalidInputError, match="background"):
        stripe_centres(blank, background=blank[:10])
    with pytest.raises(InvalidInputError, match="image"):
        stripe_centres(np.zeros((4, 4, 2)))
    with pytest.raises(InvalidInputError, match="NaN"):
        stripe_centres(np.full((40, 40), np.nan))
    with pytest.raises(InvalidInputError, match="max_width_px"):
        detect_stripe(blank, max_width_px=-1)
    with pytest.raises(InvalidInputError, match="unknown stripe setting"):
        detect_stripe(blank, widht=3)


def test_laser_plane_from_simulated_chessboard_views(rig, calibrated_plane):
    cal = calibrated_plane
    assert cal.views_used == [0, 1, 2, 3]
    assert cal.plane.angle_deg(rig.plane) < 0.1
    assert abs(cal.plane.d - rig.plane.d) < 0.0005
    assert cal.rms_m < 0.0005
    # Each board pose from solvePnP is the one rendered.
    for (ax, deg, t), pose in zip(POSES, cal.board_poses):
        assert np.linalg.norm(pose[:3, 3] - t) < 0.002
        assert np.abs(pose[:3, :3] - _rot(ax, deg)).max() < 0.01


def test_one_board_pose_cannot_fix_the_plane(rig):
    v = _board_views(rig, np.random.default_rng(6), POSES[:1])
    with pytest.raises(DegenerateInputError, match="2 usable"):
        calibrate_laser_plane(v, rig.intrinsics)
    with pytest.raises(DegenerateInputError, match="collinear"):
        calibrate_laser_plane(v + v, rig.intrinsics)


def test_fit_plane_rejects_outliers(rng):
    n = np.array([0.2, -0.3, 0.9])
    plane = LaserPlane(n, 0.4)
    a = np.cross(plane.normal, [1.0, 0.0, 0.0])
    a /= np.linalg.norm(a)
    b = np.cross(plane.normal, a)
    uv = rng.uniform(-1, 1, (500, 2))
    pts = plane.normal * plane.d + uv[:, :1] * a + uv[:, 1:] * b
    pts += rng.normal(0, 1e-4, (500, 1)) * plane.normal
    pts[:20] += 0.05 * plane.normal
    fit, inl = fit_plane(pts)
    assert fit.angle_deg(plane) < 0.05 and abs(fit.d - plane.d) < 1e-4
    assert not inl[:20].any() and inl[20:].mean() > 0.97


def _scan_frames(rig, folder: Path, rng, step=0.004, stop=0.2):
    folder.mkdir(parents=True, exist_ok=True)
    positions = np.arange(0.0, stop + 1e-9, step)
    for k, s in enumerate(positions):
        img = rig.render(heightfield_surface(demo_heights, GROUND, float(s)), rng).image
        cv2.imwrite(str(folder / f"{k:04d}.png"), cv2.cvtColor(img, cv2.COLOR_GRAY2BGR))
    return positions


def test_reconstructed_heights_within_the_papers_2_to_3_mm(tmp_path, rig, calibrated_plane):
    pos = _scan_frames(rig, tmp_path / "frames", np.random.default_rng(3), step=0.008)
    sensor = LaserLineCapture(tmp_path / "frames", rig.intrinsics, calibrated_plane.plane,
                              StageMotion(step_m=0.008))  # fmt: skip
    scan = sensor.scan()
    assert scan.frames == pos.size and scan.empty_frames == 0
    x, y, z = scan.points.T
    h_est = GROUND - z
    h_true = demo_heights(x, y)
    err = np.abs(h_est - h_true)
    # The relief is really there (the 4 cm hill, the 2.5 cm ridge), and it is measured.
    assert h_true.max() > 0.035
    assert err.max() < 0.002, err.max()
    assert np.median(err) < 0.0005
    assert np.all(np.diff(scan.profile) >= 0)


def test_stage_positions_from_a_file_and_object_motion(tmp_path, rig):
    rng = np.random.default_rng(4)
    pos = _scan_frames(rig, tmp_path / "f", rng, step=0.05, stop=0.15)
    (tmp_path / "stage.csv").write_text("frame,position_m\n" + "".join(
        f"{k},{p:.6f}\n" for k, p in enumerate(pos)))  # fmt: skip
    st = StageMotion.from_file(tmp_path / "stage.csv")
    assert np.allclose(st.positions_m, pos)
    scan = LaserLineCapture(tmp_path / "f", rig.intrinsics, rig.plane, st).scan()
    x, y, z = scan.points.T
    assert np.abs((GROUND - z) - demo_heights(x, y)).max() < 0.002
    obj = StageMotion(step_m=0.05, moving="object")
    scan2 = LaserLineCapture(tmp_path / "f", rig.intrinsics, rig.plane, obj).scan()
    assert np.allclose(scan2.points[:, 1], scan.points[:, 1] - 2 * pos[scan.profile])
    # More frames than positions: the scan ends with the file.
    short = StageMotion(positions_m=pos[:2])
    assert LaserLineCapture(tmp_path / "f", rig.intrinsics, rig.plane, short).scan().frames == 2
    (tmp_path / "bad.txt").write_text("0.0\nabc\n")
    with pytest.raises(FileFormatError, match="not a number"):
        StageMotion.from_file(tmp_path / "bad.txt")
    with pytest.raises(InvalidInputError, match="step_m"):
        StageMotion()


def test_video_file_input_and_recording(tmp_path, rig):
    frames = _scan_frames(rig, tmp_path / "f", np.random.default_rng(7), step=0.02, stop=0.16)
    path = tmp_path / "scan.avi"
    first = cv2.imread(str(tmp_path / "f" / "0000.png"))
    vw = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"MJPG"), 30, (640, 480))
    if not vw.isOpened():
        pytest.skip("this OpenCV build cannot write an MJPG AVI")
    for k in range(frames.size):
        vw.write(cv2.imread(str(tmp_path / "f" / f"{k:04d}.png")))
    vw.release()
    assert first is not None
    sensor = LaserLineCapture(path, rig.intrinsics, rig.plane, StageMotion(step_m=0.02))
    with sensor:
        rec = record(sensor, tmp_path / "rec", 100)
    assert rec["frames"] == frames.size
    with ReplaySensor(tmp_path / "rec") as r:
        assert r.kind == "laser_line"
        profiles = []
        while True:
            try:
                profiles.append(r.read())
            except EndOfStream:
                break
    pts = np.vstack([p.points for p in profiles])
    # JPEG compression costs some accuracy; still within the paper's 2-3 mm.
    err = np.abs((GROUND - pts[:, 2]) - demo_heights(pts[:, 0], pts[:, 1]))
    assert np.percentile(err, 99) < 0.003
    assert profiles[3].stage_position_m == pytest.approx(0.06)


def test_a_video_with_no_stripe(tmp_path, rig, caplog):
    d = tmp_path / "dark"
    d.mkdir()
    rng = np.random.default_rng(8)
    for k in range(4):
        dark = np.clip(rng.normal(12, 2, (480, 640)), 0, 255).astype(np.uint8)
        cv2.imwrite(str(d / f"{k}.png"), dark)
    sensor = LaserLineCapture(d, rig.intrinsics, rig.plane, StageMotion(step_m=0.01))
    with caplog.at_level(logging.WARNING, logger="rangefuse.capture"):
        with pytest.raises(DegenerateInputError, match="no laser stripe"):
            sensor.scan()
    assert sensor.empty_frames == 4
    assert sum("no stripe" in m for m in caplog.messages) == 4


def test_bad_sources(tmp_path, rig):
    st = StageMotion(step_m=0.01)
    with pytest.raises(SensorError, match="no such"):
        LaserLineCapture(tmp_path / "none.avi", rig.intrinsics, rig.plane, st).open()
    with pytest.raises(SensorError, match="no images"):
        LaserLineCapture(tmp_path, rig.intrinsics, rig.plane, st).open()
    (tmp_path / "junk.avi").write_bytes(b"not a video")
    with pytest.raises(SensorError, match="cannot open"):
        LaserLineCapture(tmp_path / "junk.avi", rig.intrinsics, rig.plane, st).open()
    with pytest.raises(InvalidInputError, match="plane"):
        LaserLineCapture(tmp_path, rig.intrinsics, "plane", st)


def test_triangulation_is_the_ray_plane_intersection(rig):
    plane = rig.plane
    u = np.array([0.0, 100.5, 319.5, 639.0])
    v = np.array([239.5, 200.0, 250.0, 100.0])
    x, keep = triangulate(u, v, rig.intrinsics, plane)
    assert keep.all()
    assert np.abs(plane.distance(x)).max() < 1e-12
    k = rig.intrinsics
    assert np.allclose(k.fx * x[:, 0] / x[:, 2] + k.cx, u)
    assert np.allclose(k.fy * x[:, 1] / x[:, 2] + k.cy, v)


def test_stanford_scan_is_an_organized_range_grid():
    g = read_range_grid(DATA / "bun000.ply")
    assert g.index.shape == (400, 512)  # num_rows x num_cols
    assert g.valid.sum() == len(g.points) == 40256
    assert np.unique(g.index[g.valid]).size == len(g.points)  # each vertex in one cell
    gp = g.grid_points()
    # Columns are stage positions of the Cyberware scanner: x steps by echo_lgincr (0.5 mm).
    dx = gp[:, 1:, 0] - gp[:, :-1, 0]
    assert float(g.obj_info["echo_lgincr"]) == 0.0005
    assert np.nanmedian(dx) == pytest.approx(0.0005, abs=1e-9)
    # Neighbouring cells hold neighbouring surface points (sub-millimetre apart).
    d = np.linalg.norm(gp[:, 1:] - gp[:, :-1], axis=2)
    assert np.nanmedian(d) < 0.001
    with pytest.raises(FileFormatError):
        read_range_grid(DATA / "bun.conf")


def test_cli_laser_simulated_and_from_files(tmp_path):
    import json
    import subprocess
    import sys

    out = tmp_path / "scan"
    cmd = [sys.executable, "-m", "rangefuse.cli", "capture", "laser", "--simulated",
           "--frames", "6", "--out", str(out), "-q"]  # fmt: skip
    proc = subprocess.run(cmd, capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0, proc.stderr
    rep = json.loads((out / "report.json").read_text())
    assert rep["results"]["frames"] == 6 and rep["results"]["points"] > 3000
    assert (out / "scan.ply").exists()
    # The same frames through --source and a calibration file.
    rig = StripeRig()
    cal = {"intrinsics": rig.intrinsics.to_dict(), "laser_plane": rig.plane.to_dict()}
    (tmp_path / "laser.json").write_text(json.dumps(cal))
    cmd = [sys.executable, "-m", "rangefuse.cli", "capture", "laser", "--source",
           str(out / "frames"), "--calibration", str(tmp_path / "laser.json"), "--step",
           "0.002", "--out", str(tmp_path / "scan2"), "-q"]  # fmt: skip
    proc = subprocess.run(cmd, capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0, proc.stderr
    rep2 = json.loads((tmp_path / "scan2" / "report.json").read_text())
    assert rep2["results"]["points"] == rep["results"]["points"]
    cmd = [sys.executable, "-m", "rangefuse.cli", "capture", "laser", "--source",
           str(out / "frames"), "--out", str(tmp_path / "scan3")]  # fmt: skip
    proc = subprocess.run(cmd, capture_output=True, text=True, timeout=120)
    assert proc.returncode == 2 and "calibration" in proc.stderr


# --- the stripe among reflections, second lines and degraded frames --------------------------
def _right_or_empty(c, truth, tol=1.0):
    """Every column with a reported centre is within ``tol`` px of the true line."""
    rep = np.isfinite(c)
    assert not (rep & ~np.isfinite(truth)).any()
    err = np.abs(c[rep] - truth[rep])
    assert err.max(initial=0) <= tol, err.max()
    return err


def _frame(rig, seed, s=0.07):
    rng = np.random.default_rng(seed)
    return rig.render(heightfield_surface(demo_heights, GROUND, s), rng)


def _soft_rect(shape, u0, u1, v0, v1, level):
    vv, uu = np.mgrid[0 : shape[0], 0 : shape[1]].astype(float)
    fu = 0.5 * (np.tanh((uu - u0) / 1.5) - np.tanh((uu - u1) / 1.5))
    fv = 0.5 * (np.tanh((vv - v0) / 1.5) - np.tanh((vv - v1) / 1.5))
    return level * fu * fv


def test_a_specular_patch_does_not_take_the_line_s_place(rig):
    im = _frame(rig, 11)
    v = np.nanmedian(im.centre_v)
    # A saturated 40 x 100 px highlight 120 px from the line, as shiny parts give.
    img = im.image.astype(float) + _soft_rect(im.image.shape, 250, 350, v + 100, v + 140, 400.0)
    img = np.clip(img, 0, 255).astype(np.uint8)
    det = detect_stripe(img)
    err = _right_or_empty(det.centres, im.centre_v)
    # The line is found in the patch's columns too, and as well as elsewhere.
    assert np.isfinite(det.centres[250:350]).mean() > 0.95
    assert np.sqrt(np.mean(err**2)) < 0.05
    # The patch outshines the line in its 100 columns; the line is taken all the same.
    assert det.counts["outshone"] >= 95
    assert np.all(det.confidence[np.isfinite(det.centres)] > 0.5)


def test_a_second_line_is_rejected_and_an_equal_one_leaves_the_columns_empty(rig):
    im = _frame(rig, 12)
    prof = im.image.astype(float) - rig.background
    for ratio, expect_empty in ((0.3, False), (1.0, True)):
        second = np.zeros_like(prof)
        second[60:, 200:420] = ratio * prof[:-60, 200:420]  # the line's reflection, 60 px down
        img = np.clip(im.image + second, 0, 255).astype(np.uint8)
        det = detect_stripe(img)
        _right_or_empty(det.centres, im.centre_v)
        inside = np.isfinite(det.centres[205:415]).mean()
        outside = np.isfinite(det.centres[:190]).mean()
        assert outside > 0.99
        if expect_empty:
            # Two equally plausible lines: neither is guessed.
            assert inside == 0.0 and det.counts["ambiguous"] >= 200
        else:
            assert inside > 0.99 and det.counts["second_lines"] >= 200


def test_bayer_raw_frames_of_a_colour_camera(rig):
    im = _frame(rig, 13)
    g = im.image.astype(float)
    laser = g - rig.background
    raw = np.empty_like(g)
    # RGGB: a red laser (a little into green), grey ambient light.
    raw[0::2, 0::2] = g[0::2, 0::2]
    raw[0::2, 1::2] = rig.background + 0.1 * laser[0::2, 1::2]
    raw[1::2, 0::2] = rig.background + 0.1 * laser[1::2, 0::2]
    raw[1::2, 1::2] = rig.background + 0.02 * laser[1::2, 1::2]
    raw = np.clip(np.rint(raw), 0, 255).astype(np.uint8)
    det = detect_stripe(raw, bayer="RGGB")
    err = _right_or_empty(det.centres, im.centre_v)
    assert np.isfinite(det.centres).mean() > 0.99
    assert np.sqrt(np.mean(err**2)) < 0.15
    with pytest.raises(InvalidInputError, match="bayer"):
        detect_stripe(raw, bayer="RGBG")
    with pytest.raises(InvalidInputError, match="uint8 or uint16"):
        detect_stripe(raw.astype(float), bayer="RGGB")


def test_motion_blurred_and_interlaced_frames_are_rejected(rig):
    im = _frame(rig, 14)
    blurred = cv2.blur(im.image, (1, 25))
    with pytest.raises(FrameRejected, match="motion blur") as exc:
        detect_stripe(blurred)
    assert exc.value.reason == "motion_blur"
    # A mild blur (5 px) is a wider line with the same centre: accepted, and right.
    mild = detect_stripe(cv2.blur(im.image, (1, 5)))
    err = _right_or_empty(mild.centres, im.centre_v)
    assert np.isfinite(mild.centres).mean() > 0.99 and np.sqrt(np.mean(err**2)) < 0.1
    # The two fields of an interlaced frame exposed 3 cm of stage apart, over the hill.
    other = _frame(rig, 15, s=0.1)
    inter = im.image.copy()
    inter[1::2] = other.image[1::2]
    assert np.nanmax(np.abs(other.centre_v - im.centre_v)) > 3
    with pytest.raises(FrameRejected, match="interlaced") as exc:
        detect_stripe(inter)
    assert exc.value.reason == "interlaced"


def test_the_scanner_counts_rejected_frames(tmp_path, rig):
    im = _frame(rig, 18)
    cv2.imwrite(str(tmp_path / "0.png"), im.image)
    cv2.imwrite(str(tmp_path / "1.png"), cv2.blur(im.image, (1, 25)))
    sensor = LaserLineCapture(tmp_path, rig.intrinsics, rig.plane, StageMotion(step_m=0.01))
    with sensor:
        good, bad = sensor.read(), sensor.read()
    assert good.rejected is None and len(good.points) > 600
    assert np.all(good.confidence[np.isfinite(good.centres)] > 0.5)
    assert bad.rejected == "motion_blur" and len(bad.points) == 0
    assert sensor.rejected_frames == {"motion_blur": 1} and sensor.empty_frames == 1


def test_line_width_changing_across_the_image(rig):
    thin = StripeRig(stripe_sigma_px=0.45)
    wide = StripeRig(stripe_sigma_px=2.1)
    a, b = _frame(thin, 16), _frame(wide, 16)
    img = a.image.copy()
    img[:, 320:] = b.image[:, 320:]  # FWHM 1.1 px on the left, 4.9 px on the right
    det = detect_stripe(img)
    err = _right_or_empty(det.centres, a.centre_v)
    assert np.isfinite(det.centres).mean() > 0.99
    assert np.sqrt(np.mean(err**2)) < 0.1
    assert np.nanmedian(det.width_px[:300]) < 2.0 < 4.0 < np.nanmedian(det.width_px[340:])


def test_an_occlusion_gap_and_a_step(rig):
    im = _frame(rig, 17)
    img = im.image.copy()
    img[:, 280:340] = 10  # an object in front of the line
    # The line beyond the gap 25 px lower (a depth step): a track of its own.
    truth = im.centre_v.copy()
    truth[280:340] = np.nan
    img[25:, 340:] = im.image[:-25, 340:]
    truth[340:] += 25
    det = detect_stripe(img)
    _right_or_empty(det.centres, truth)
    assert np.isnan(det.centres[280:340]).all()
    assert np.isfinite(det.centres[:280]).mean() > 0.99
    assert np.isfinite(det.centres[340:]).mean() > 0.99
