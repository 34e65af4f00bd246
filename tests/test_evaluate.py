"""Range cameras' depth, the synthetic depth image, frame stacks and the comparison with the
reference, against the simulation's truth and a real Kinect frame."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np
import pytest
from rangefuse import InvalidInputError, InvalidTypeError, evaluate
from rangefuse.evaluation import (
    compare,
    kinect_raw_to_depth,
    mesh_depth,
    radial_to_depth,
    read_depth_frames,
    stack_statistics,
    synthetic_depth,
)
from test_coreg import coregistered, simulation

DATA = Path(__file__).parent / "data"


# ---- range cameras -----------------------------------------------------------------------


def nyu_raw() -> np.ndarray:
    data = (DATA / "NYU_depth.pgm").read_bytes()
    assert data[:17] == b"P5 640 480 65535\n"
    return np.frombuffer(data[17:], dtype="<u2").reshape(480, 640)


def test_kinect_raw_to_depth_on_the_nyu_frame():
    raw = nyu_raw()
    # Open3D's NYU conversion: depth = 351.3 / (1092.5 - d), i.e. 8 b f = 351.3, doff = 1092.5.
    fx = 585.6
    z = kinect_raw_to_depth(raw, fx=fx, baseline_m=351.3 / (8 * fx), doff=1092.5)
    ok = (raw < 2047) & (np.arange(640) < 632)[None, :]
    np.testing.assert_allclose(z[ok], 351.3 / (1092.5 - raw[ok].astype(float)), rtol=1e-12)
    assert np.all(z[raw == 2047] == 0) and np.all(z[:, 632:] == 0)
    assert np.median(z[z > 0]) == pytest.approx(3.27, abs=0.01)  # SOURCE.md's median
    assert 0.5 < z[z > 0].min() and z.max() < 10
    # The real frame's 8 right columns never hold data: the band the paper drops.
    assert np.all(raw[:, 632:] == 2047)
    # Burrus's fit (the simulator's) agrees within 5% over the frame's depths.
    from rangefuse.simulate import kinect_disparity_to_depth

    zb = kinect_disparity_to_depth(raw)
    both = (z > 0) & (zb > 0)
    assert np.median(np.abs(zb[both] / z[both] - 1)) < 0.05


def test_kinect_raw_to_depth_rejects_bad_calibration():
    raw = np.full((4, 16), 900, dtype=np.uint16)
    with pytest.raises(InvalidInputError, match="baseline_m"):
        kinect_raw_to_depth(raw, fx=580.0, baseline_m=-0.07, doff=1090.0)
    with pytest.raises(InvalidInputError, match="band_px"):
        kinect_raw_to_depth(raw, fx=580.0, baseline_m=0.07, doff=1090.0, band_px=16)
    beyond = np.full((2, 16), 1200, dtype=np.uint16)  # raw >= doff: beyond infinity
    assert np.all(kinect_raw_to_depth(beyond, fx=580.0, baseline_m=0.07, doff=1090.0) == 0)


def test_radial_to_depth_matches_the_tof_model():
    sim = simulation("tof", 0)
    f = sim.frame(0)
    z = radial_to_depth(f.distance, sim.intrinsics)
    ok = f.distance > 0
    np.testing.assert_allclose(z[ok], f.depth[ok], rtol=1e-6)
    assert np.all(z[~ok] == 0)
    with pytest.raises(InvalidInputError, match="intrinsics"):
        radial_to_depth(f.distance[:, :100], sim.intrinsics)


# ---- synthetic depth image ---------------------------------------------------------------


def _numpy_synthetic(points, t, k, nearest=False):
    q = points @ t[:3, :3].T + t[:3, 3]
    front = q[:, 2] > 0
    q = q[front]
    u = np.floor(k.fx * q[:, 0] / q[:, 2] + k.cx + 0.5).astype(np.int64)
    v = np.floor(k.fy * q[:, 1] / q[:, 2] + k.cy + 0.5).astype(np.int64)
    inside = (u >= 0) & (u < k.width) & (v >= 0) & (v < k.height)
    pix = v[inside] * k.width + u[inside]
    z = q[inside, 2]
    n = np.bincount(pix, minlength=k.width * k.height)
    if nearest:
        out = np.full(k.width * k.height, np.inf)
        np.minimum.at(out, pix, z)
    else:
        with np.errstate(invalid="ignore"):
            out = np.bincount(pix, weights=z, minlength=k.width * k.height) / n
    out[n == 0] = np.nan
    return out.reshape(k.shape), n.reshape(k.shape)


def test_synthetic_depth_is_the_mean_of_the_points_in_each_pixel():
    sim = simulation("kinect", 0)
    pts = sim.scan.points()
    t = sim.t_device_reference
    for nearest in (False, True):
        s = synthetic_depth(pts, t, sim.intrinsics, nearest=nearest)
        ref, n = _numpy_synthetic(pts, t, sim.intrinsics, nearest)
        np.testing.assert_array_equal(s.count, n)
        np.testing.assert_allclose(s.depth, ref, rtol=1e-12, equal_nan=True)
    # One and two threads give the same bits, in every mode.
    for mode in ({}, {"nearest": True}, {"front_tolerance_m": 0.05}):
        a = synthetic_depth(pts, t, sim.intrinsics, num_threads=1, **mode)
        b = synthetic_depth(pts, t, sim.intrinsics, num_threads=2, **mode)
        assert a.depth.tobytes() == b.depth.tobytes(), mode
        assert a.spread.tobytes() == b.spread.tobytes(), mode
        np.testing.assert_array_equal(a.count, b.count)


def test_mesh_depth_is_the_ray_cast_of_the_surface():
    """The simulated terrain's surface mesh drawn into the Kinect equals the simulator's own
    ray cast (the frame's ``truth_depth``) at the pixel centres: measured median 1.4e-7 m,
    90% within 1e-6 m, 98.2% within 1 mm (the rest: edges, where the mesh's height field
    joins the box tops to the ground through the wall)."""
    from rangefuse import simulate

    scene = simulate.terrain_scene(0)
    frame = simulate.KinectV1().capture(scene, 0)
    z = mesh_depth(scene.surface_mesh(), np.linalg.inv(frame.t_world_kinect), frame.intrinsics)
    truth = frame.truth_depth.astype(np.float64)
    both = np.isfinite(z) & (truth > 0)
    assert both.mean() > 0.99
    d = np.abs(z - truth)[both]
    assert np.percentile(d, 90) < 1e-5
    assert np.mean(d < 1e-3) > 0.97
    one = mesh_depth(scene.surface_mesh(), np.linalg.inv(frame.t_world_kinect), frame.intrinsics,
                     num_threads=1)  # fmt: skip
    assert one.tobytes() == mesh_depth(
        scene.surface_mesh(), np.linalg.inv(frame.t_world_kinect), frame.intrinsics,
        num_threads=2,
    ).tobytes()  # fmt: skip


def test_mesh_depth_rejects_bad_input_by_name():
    from rangefuse.camera import Intrinsics

    k = Intrinsics(fx=100.0, fy=100.0, cx=31.5, cy=23.5, width=64, height=48)
    v = np.array([[-1.0, -1, 2], [1, -1, 2], [0, 1, 2]])
    with pytest.raises(InvalidInputError, match="triangles"):
        mesh_depth((v, np.array([[0, 1, 3]])), np.eye(4), k)
    with pytest.raises(InvalidInputError, match="distortion"):
        mesh_depth(
            (v, np.array([[0, 1, 2]])),
            np.eye(4),
            dataclasses.replace(k, distortion=(0.1, 0.0, 0.0, 0.0)),
        )
    with pytest.raises(InvalidTypeError, match="mesh"):
        mesh_depth(v, np.eye(4), k)
    with pytest.raises(InvalidInputError, match="t_device_mesh"):
        mesh_depth((v, np.array([[0, 1, 2]])), np.eye(3), k)


def _random_view(k, n: int, seed: int) -> np.ndarray:
    """``n`` points 0.5-6 m in front of camera ``k``, over its image and 10 px beyond."""
    rng = np.random.default_rng(seed)
    z = rng.uniform(0.5, 6.0, n)
    u = rng.uniform(-10, k.width + 10, n)
    v = rng.uniform(-10, k.height + 10, n)
    return np.column_stack([(u - k.cx) / k.fx * z, (v - k.cy) / k.fy * z, z])


def test_synthetic_depth_reads_float32_and_any_memory_order_as_the_float64_copy():
    from rangefuse import Intrinsics

    k = Intrinsics(125.0, 125.0, 80.0, 60.0, 160, 120)  # about 10 points a pixel
    pts = _random_view(k, 200_000, 2)
    t = np.eye(4)
    t[:3, 3] = [0.1, -0.05, 0.3]
    want = synthetic_depth(pts, t, k)
    assert (want.count > 1).sum() > 10_000
    p32 = pts.astype(np.float32)
    wide = synthetic_depth(p32.astype(np.float64), t, k)
    strided = np.zeros((len(pts), 5))
    strided[:, 1:4] = pts
    for name, arr, ref in [
        ("float32", p32, wide),
        ("Fortran order", np.asfortranarray(pts), want),
        ("strided view", strided[:, 1:4], want),
        ("read-only", np.frombuffer(pts.tobytes(), dtype=np.float64).reshape(-1, 3), want),
        ("list", pts[:1000].tolist(), synthetic_depth(pts[:1000], t, k)),
    ]:
        got = synthetic_depth(arr, t, k)
        assert got.depth.tobytes() == ref.depth.tobytes(), name
        np.testing.assert_array_equal(got.count, ref.count)
    # float32 rounding moves some points by up to ~1e-7 relative: the images barely differ.
    same = np.isfinite(want.depth) & np.isfinite(wide.depth) & (want.count == wide.count)
    assert same.mean() > 0.5 * np.isfinite(want.depth).mean()
    assert np.nanmax(np.abs(want.depth - wide.depth)[same]) < 1e-5


def test_synthetic_depth_releases_the_gil():
    import threading
    import time

    from rangefuse import Intrinsics

    k = Intrinsics(500.0, 500.0, 320.0, 240.0, 640, 480)
    pts = _random_view(k, 2_000_000, 4)
    ticks: list = []
    stop = threading.Event()

    def tick() -> None:
        while not stop.is_set():
            ticks.append(time.perf_counter())

    worker = threading.Thread(target=tick)
    worker.start()
    calls = []
    try:
        for _ in range(3):
            t0 = time.perf_counter()
            synthetic_depth(pts, np.eye(4), k, num_threads=1)
            calls.append((t0, time.perf_counter()))
    finally:
        stop.set()
        worker.join()
    # With the GIL held through the call, no Python code could run in the middle of it.
    inside = [sum(a + 0.2 * (b - a) < s < b - 0.2 * (b - a) for s in ticks) for a, b in calls]
    assert max(inside) > 0, inside


def test_front_mean_leaves_out_hidden_points():
    from rangefuse import Intrinsics

    k = Intrinsics(100.0, 100.0, 1.5, 0.0, 3, 1)
    # Pixel 0: a surface at 2.00-2.02 m and a point 1 m behind it; pixel 2: one surface.
    pts = np.array([[-0.03, 0, 2.0], [-0.03, 0, 2.02], [-0.045, 0, 3.0], [0.0, 0, 4.0]])
    plain = synthetic_depth(pts, np.eye(4), k)
    front = synthetic_depth(pts, np.eye(4), k, front_tolerance_m=0.05)
    assert plain.depth[0, 0] == pytest.approx((2.0 + 2.02 + 3.0) / 3)
    assert front.depth[0, 0] == pytest.approx(2.01) and front.count[0, 0] == 2
    assert front.spread[0, 0] == pytest.approx(0.02) and plain.spread[0, 0] == pytest.approx(1.0)
    assert front.depth[0, 2] == plain.depth[0, 2] == 4.0 and np.isnan(front.depth[0, 1])
    with pytest.raises(InvalidInputError, match="front_tolerance"):
        synthetic_depth(pts, np.eye(4), k, front_tolerance_m=-1.0)


def test_synthetic_depth_applies_opencv_distortion():
    import cv2
    from rangefuse import Intrinsics

    k = Intrinsics(
        500.0, 500.0, 320.0, 240.0, 640, 480, distortion=(-0.2, 0.05, 0.001, -0.002, 0.01)
    )
    rng = np.random.default_rng(1)
    pts = np.column_stack(
        [rng.uniform(-1, 1, 2000), rng.uniform(-0.7, 0.7, 2000), rng.uniform(2, 3, 2000)]
    )
    s = synthetic_depth(pts, np.eye(4), k)
    uv, _ = cv2.projectPoints(pts, np.zeros(3), np.zeros(3), k.matrix, np.array(k.distortion))
    uv = np.floor(uv.reshape(-1, 2) + 0.5).astype(int)
    inside = (uv[:, 0] >= 0) & (uv[:, 0] < 640) & (uv[:, 1] >= 0) & (uv[:, 1] < 480)
    hit = np.zeros((480, 640), dtype=int)
    np.add.at(hit, (uv[inside, 1], uv[inside, 0]), 1)
    np.testing.assert_array_equal(s.count, hit)


def test_synthetic_depth_rejects_bad_input():
    from rangefuse import Intrinsics

    k = Intrinsics(500.0, 500.0, 320.0, 240.0, 640, 480)
    with pytest.raises(InvalidInputError, match="t_device_reference"):
        synthetic_depth(np.ones((3, 3)), np.diag([2.0, 1, 1, 1]), k)
    with pytest.raises(InvalidInputError, match="points"):
        synthetic_depth(np.ones((3, 2)), np.eye(4), k)
    with pytest.raises(InvalidInputError, match="points"):
        synthetic_depth(np.ones((3, 2), dtype=np.float32), np.eye(4), k)
    with pytest.raises(InvalidInputError, match="points"):
        synthetic_depth(np.ones(3), np.eye(4), k)
    with pytest.raises(InvalidTypeError, match="points"):
        synthetic_depth(np.ones((3, 3), dtype=np.int32), np.eye(4), k)
    bad = np.ones((100_000, 3))
    bad[77_777, 1] = np.inf
    with pytest.raises(InvalidInputError, match="77777"):
        synthetic_depth(bad, np.eye(4), k, num_threads=2)
    # The binding itself, called directly.
    from rangefuse import _core

    with pytest.raises(InvalidTypeError, match="points"):
        _core.synthetic_depth(np.ones((3, 3), dtype=np.int64), np.eye(4), 1, 1, 0, 0, 2, 2, [])
    with pytest.raises(InvalidInputError, match="points"):
        _core.synthetic_depth(np.ones((3, 4), dtype=np.float32), np.eye(4), 1, 1, 0, 0, 2, 2, [])


# ---- frame stacks ------------------------------------------------------------------------


def test_stack_statistics_match_numpy_and_mask_incomplete_pixels():
    rng = np.random.default_rng(5)
    frames = rng.normal(2000, 15, (25, 48, 64)).round().astype(np.uint16)
    frames[rng.random(frames.shape) < 0.05] = 0
    s = stack_statistics(iter(list(frames)), min_count=20)
    m = frames.astype(float) * 0.001
    valid = frames > 0
    n = valid.sum(axis=0)
    mean = np.where(valid, m, 0).sum(axis=0) / n
    std = np.sqrt(np.where(valid, (m - mean) ** 2, 0).sum(axis=0) / (n - 1))
    np.testing.assert_array_equal(s.count, n)
    keep = n >= 20
    np.testing.assert_allclose(s.mean[keep], mean[keep], rtol=1e-12)
    np.testing.assert_allclose(s.std[keep], std[keep], rtol=1e-9)
    assert np.all(np.isnan(s.mean[~keep])) and s.frames == 25
    assert stack_statistics(list(frames)).valid.sum() == (n == 25).sum()  # default: all frames
    half = stack_statistics(list(frames), min_count_share=0.5)
    assert half.min_count == 13 and half.valid.sum() == (n >= 13).sum()


def test_stack_statistics_read_frames_in_any_memory_order():
    rng = np.random.default_rng(6)
    frames = rng.uniform(1.0, 3.0, (6, 40, 50))
    want = stack_statistics(list(frames), min_count=1)
    np.testing.assert_allclose(want.mean, frames.mean(axis=0), rtol=1e-12)
    wide = np.zeros((6, 40, 150))
    wide[:, :, ::3] = frames
    for name, views in [
        ("Fortran order", [np.asfortranarray(f) for f in frames]),
        ("strided", list(wide[:, :, ::3])),
    ]:
        got = stack_statistics(views, min_count=1)
        np.testing.assert_array_equal(got.mean, want.mean, err_msg=name)
        np.testing.assert_array_equal(got.std, want.std, err_msg=name)


def test_frames_of_different_sizes_are_refused(tmp_path):
    frames = [
        np.ones((48, 64), np.uint16),
        np.ones((48, 64), np.uint16),
        np.ones((48, 60), np.uint16),
    ]
    with pytest.raises(InvalidInputError, match=r"frame 2 is \(48, 60\), the first was \(48, 64\)"):
        stack_statistics(frames)
    from rangefuse import io

    for i, f in enumerate(frames):
        io.write_png(tmp_path / f"f{i}.png", f)
    with pytest.raises(InvalidInputError, match=r"f2.png is \(48, 60\)"):
        stack_statistics(read_depth_frames(sorted(tmp_path.glob("*.png"))))
    with pytest.raises(InvalidInputError, match="empty"):
        stack_statistics([])


# ---- the comparison against the simulation's noise and shift ------------------------------


def test_tof_depth_difference_is_the_simulated_shift_and_noise():
    sim = simulation("tof", 1)
    r = coregistered("tof", 1)
    n_frames = 40
    ev = evaluate(sim.scan, r.t_device_reference, (sim.depth_mm(i) for i in range(n_frames)),
                  sim.intrinsics)  # fmt: skip
    res = ev.results()
    assert res["frames"] == n_frames and res["valid_pixels"] > 25_000
    k = sim.intrinsics
    v, u = np.mgrid[0 : k.height, 0 : k.width]
    norm = np.sqrt(1 + ((u - k.cx) / k.fx) ** 2 + ((v - k.cy) / k.fy) ** 2)
    m = sim.model
    ok = ev.comparison.valid
    # The model adds offset_m to the radial distance: z grows by offset_m / norm.
    resid = ev.comparison.difference[ok] + m.offset_m / norm[ok]
    assert abs(np.median(resid)) < 0.002
    # Per-pixel noise: sigma_m on the distance, sigma_m / norm on z (and mm rounding).
    expect = np.sqrt((m.sigma_m / norm[ok]) ** 2 + 0.001**2 / 12)
    assert np.median(ev.stats.std[ok] / expect) == pytest.approx(1.0, abs=0.08)
    within = {(s["low_m"], s["high_m"]): s["share"] for s in res["shares_within"]}
    assert within[(-0.05, 0.05)] > 0.8


def test_kinect_depth_noise_grows_with_the_square_of_depth():
    sim = simulation("kinect", 1)
    r = coregistered("kinect", 1)
    ev = evaluate(sim.scan, r.t_device_reference, (sim.depth_mm(i) for i in range(30)),
                  sim.intrinsics)  # fmt: skip
    res = ev.results()
    assert res["valid_pixels"] > 40_000
    # No systematic shift in the Kinect model: the median difference is within a few mm.
    assert abs(res["median_difference_m"]) < 0.004
    curve = ev.comparison.numbers["std_by_depth"]  # in curves.npz, not report.json
    for z, s in zip(curve["depth_m"], curve["median_m"]):
        if 1.5 <= z <= 4.5:
            expect = np.hypot(sim.model.depth_noise_std(z), 0.001 / np.sqrt(12))
            assert s == pytest.approx(expect, rel=0.2), (z, s, expect)


def test_evaluate_writes_figures_and_reports(tmp_path):
    sim = simulation("tof", 0)
    r = coregistered("tof", 0)
    ev = evaluate(
        sim.scan, r.t_device_reference, [sim.depth_mm(i) for i in range(5)], sim.intrinsics
    )
    paths = ev.write(tmp_path)
    for name in ("synthetic_depth", "valid_count", "mean_depth", "std_depth", "depth_difference",
                 "density_difference", "density_std"):  # fmt: skip
        assert paths[name].stat().st_size > 5_000
    from rangefuse.report import read_report

    doc = read_report(tmp_path / "report.json")
    assert doc["command"] == "evaluate" and doc["results"]["frames"] == 5
    assert "| pixels compared |" in (tmp_path / "report.md").read_text()
    assert not list(tmp_path.glob(".*.tmp*"))  # atomic writes leave no temporary files


def test_intrinsics_must_fit_the_frames():
    from rangefuse import Intrinsics

    sim = simulation("tof", 0)
    k = Intrinsics(150.0, 150.0, 99.5, 99.5, 200, 200)
    with pytest.raises(InvalidInputError, match=r"\(200, 200\).*\(204, 204\)"):
        evaluate(sim.scan, sim.t_device_reference, [sim.depth_mm(0)], k)


def test_compare_refuses_images_of_another_size():
    sim = simulation("tof", 0)
    synth = synthetic_depth(sim.scan.points(), sim.t_device_reference, sim.intrinsics)
    stats = stack_statistics([np.ones((10, 10), np.uint16)])
    with pytest.raises(InvalidInputError, match="do not fit"):
        compare(synth, stats)


# ---- what the reference saw ----------------------------------------------------------------


def _dropouts(frames, share: float, seed: int):
    rng = np.random.default_rng(seed)
    for f in frames:
        f = f.copy()
        f[rng.random(f.shape) < share] = 0
        yield f


@pytest.mark.parametrize("device", ["kinect", "tof"])
def test_evaluate_at_the_true_pose_compares_what_both_saw(device):
    sim = simulation(device, 0)
    n = 20
    frames = _dropouts((sim.depth_mm(i) for i in range(n)), 0.02, seed=4)
    ev = evaluate(sim.scan, sim.t_device_reference, frames, sim.intrinsics)
    r = ev.results()
    assert r["surface"] == "mesh" and r["min_count"] == 18  # 90% of the frames
    # Most of what the device measured is compared; the rest the scanner did not see.
    assert r["compared_share_of_device"] >= 0.8, r
    assert r["not_seen_by_reference_pixels"] > 0
    shift = 0.0
    if device == "tof":
        # The ToF model adds offset_m to the radial distance (z grows by offset_m / norm).
        k = sim.intrinsics
        v, u = np.mgrid[0 : k.height, 0 : k.width]
        norm = np.sqrt(1 + ((u - k.cx) / k.fx) ** 2 + ((v - k.cy) / k.fy) ** 2)
        shift = -float(np.mean((sim.model.offset_m / norm)[ev.comparison.valid]))
    # The ToF model measures each pixel's central ray: with the reference's depth edges left
    # out (its surface stops one scanner step short of every edge), the mean is the shift within
    # the noise. The Kinect's correlation window smears its own edges: a few mm of its mean.
    tol = 0.001 if device == "tof" else 0.005
    assert abs(r["mean_difference_m"] - shift) < tol, (r["mean_difference_m"], shift)
    assert abs(r["median_difference_m"] - shift) < 0.005
    assert r["mixed_reference_pixels"] > 0


def test_points_behind_a_box_are_in_the_scanners_shadow():
    from rangefuse.visibility import NO_RETURN, SEEN, SHADOW, scanner_visibility

    # A wall at x = 5 m on a 1-degree grid, and a box face at x = 2 m in front of its middle.
    az = np.radians(np.arange(20, -21, -1.0))
    el = np.radians(np.arange(15, -16, -1.0))
    a, e = np.meshgrid(az, el)
    ray = np.stack([np.cos(e) * np.cos(a), np.cos(e) * np.sin(a), np.sin(e)], axis=2)
    dist = np.where((np.abs(a) < np.radians(5)) & (np.abs(e) < np.radians(5)), 2.0, 5.0)
    xyz = ray * (dist / ray[..., 0])[..., None]
    valid = np.ones(a.shape, bool)
    valid[:, :3] = False  # no return in the first columns
    pts = np.array([
        [5.0, 0.0, 0.0],      # the wall behind the box: shadow
        [2.0, 0.05, 0.02],    # the box face: seen
        [5.0, 1.2, 0.3],      # the wall beside the box: seen
        [3.5, 0.1, 0.0],      # between box and wall, behind the box: shadow
        [5.0, 4.5, 0.0],      # azimuth 42 degrees: outside the scan
        [5.0, 1.75, 0.0],     # azimuth 19.3 degrees: cells without a return
    ])  # fmt: skip
    got = scanner_visibility(pts, xyz, valid, tolerance_m=0.05)
    assert got.tolist() == [SHADOW, SEEN, SEEN, SHADOW, NO_RETURN, NO_RETURN]


def test_settings_that_select_nothing_are_errors():
    sim = simulation("tof", 0)
    frames = [sim.depth_mm(i) for i in range(4)]
    t, k = sim.t_device_reference, sim.intrinsics
    with pytest.raises(InvalidInputError, match=r"`min_count` = 5 is more than the 4 frames"):
        evaluate(sim.scan, t, frames, k, min_count=5)
    with pytest.raises(InvalidInputError, match="max_spread_m"):
        evaluate(sim.scan, t, frames, k, max_spread_m=-0.01)
    with pytest.raises(InvalidInputError, match="min_count_share"):
        evaluate(sim.scan, t, frames, k, min_count_share=0.0)
    far = t.copy()
    far[2, 3] -= 100.0  # the scan 100 m behind the camera: nothing to compare
    with pytest.raises(InvalidInputError, match="no pixel to compare"):
        evaluate(sim.scan, far, frames, k)
