"""The simulator against its own ground truth and the sensor models it claims."""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pytest
import rangefuse as rf
from rangefuse import simulate as sim
from rangefuse.capture import EndOfStream, Sensor, SensorError
from rangefuse.simulate.scene import FINE_THRESHOLD_M


@pytest.fixture(scope="module")
def pair() -> sim.SimulatedPair:
    return sim.kinect_laser_pair(0)


@pytest.fixture(scope="module")
def flat_1m() -> tuple[sim.KinectV1, sim.KinectFrame]:
    scene = sim.terrain_scene(0, kind="flat", roughness_m=0.0)
    model = sim.KinectV1(dropout_rate=0.0)
    return model, model.capture(scene, 0)


def _interior(shape, border=12, band=8):
    m = np.zeros(shape, bool)
    m[border:-border, border : -(border + band)] = True
    return m


# --- scenes ----------------------------------------------------------------------------------
def test_scene_is_deterministic_by_seed():
    a, b, c = sim.terrain_scene(3), sim.terrain_scene(3), sim.terrain_scene(4)
    assert a.objects == b.objects
    assert a.objects != c.objects
    x = np.linspace(-0.5, 0.5, 101)
    assert np.array_equal(a.height(x, x), b.height(x, x))
    assert not np.array_equal(a.ground_height(x, x), c.ground_height(x, x))


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_scene_kinds_match_the_paper(seed):
    objs = sim.terrain_scene(seed, kind="objects").objects
    heights = [o.height for o in objs]
    assert any(h < FINE_THRESHOLD_M for h in heights) and any(h > FINE_THRESHOLD_M for h in heights)
    log = sim.terrain_scene(seed, kind="log").objects
    assert [o.name for o in log] == ["aluminium-log"]
    ply = sim.terrain_scene(seed, kind="plywood")
    sticks = [o for o in ply.objects if o.name.startswith("stick")]
    assert len(sticks) == 15
    # Every stick stands on the board: its base is the board's top, and the board is under it.
    board = ply.objects[0]
    for s in sticks:
        assert s.base == board.height
        assert board.contains(np.array(s.footprint[:, 0]), np.array(s.footprint[:, 1])).all()


@pytest.mark.parametrize("kind", ["log", "plywood"])
def test_every_kind_is_seen_by_both_sensors(kind):
    p = sim.kinect_laser_pair(2, kind=kind)
    assert p.kinect.valid.mean() > 0.9 and p.laser.points.shape[0] > 200_000
    ids = {o.id for o in p.scene.objects}
    assert ids <= set(np.unique(p.kinect.labels).tolist())
    assert ids <= set(np.unique(p.laser.labels).tolist())


def test_tilted_kinect_sees_the_same_surface():
    scene = sim.terrain_scene(0)
    pose = sim.look_down_pose(1.1, x_m=0.05, yaw_deg=20.0, tilt_deg=8.0)
    f = sim.KinectV1(t_world_kinect=pose).capture(scene, 0)
    w = f.points_world()
    resid = w[:, 2] - scene.height(w[:, 0], w[:, 1])
    assert np.median(np.abs(resid)) < 0.002


def test_truth_queries_agree():
    scene = sim.terrain_scene(1, roughness_m=0.002)
    for o in scene.objects:
        cx, cy = o.center
        assert scene.height(cx, cy) == o.height
        assert scene.labels(cx, cy) == o.id
        assert bool(scene.fine_mask(cx, cy)) == (o.height > 0.04)
    # The ground is a few mm rough, zero mean, with the asked standard deviation.
    x, y = np.meshgrid(np.linspace(-0.6, 0.6, 600), np.linspace(-0.45, 0.45, 450))
    g = scene.ground_height(x, y)
    assert abs(g.mean()) < 0.001 and 0.0012 < g.std() < 0.0028 and np.abs(g).max() < 0.01
    lab = scene.labels(x, y)
    assert np.array_equal(lab == 0, scene.height(x, y) == g)


def test_surface_grid_and_mesh():
    scene = sim.terrain_scene(0)
    xs, ys, z = scene.surface_grid(0.005)
    assert z.shape == (ys.size, xs.size)
    assert xs[0] == scene.extent[0] and xs[-1] == pytest.approx(scene.extent[1])
    mesh = scene.surface_mesh(0.005)
    v = np.asarray(mesh.vertices)
    t = np.asarray(mesh.triangles)
    assert v.shape == (xs.size * ys.size, 3) and t.shape == (2 * (xs.size - 1) * (ys.size - 1), 3)
    np.testing.assert_array_equal(v[:, 2], z.ravel())


# --- Kinect ----------------------------------------------------------------------------------
def test_kinect_frame_contract(pair):
    f = pair.kinect
    assert f.depth.shape == (480, 640) and f.depth.dtype == np.float32
    assert f.raw_disparity.dtype == np.uint16 and f.rgb.shape == (480, 640, 3)
    assert f.rgb.dtype == np.uint8
    # 2047 and 0 mark the same pixels, and raw values reproduce the depth through the model.
    assert np.array_equal(f.raw_disparity == sim.KINECT_RAW_INVALID, f.depth == 0)
    back = sim.kinect_disparity_to_depth(f.raw_disparity).astype(np.float32)
    assert np.array_equal(back, f.depth)
    # The 8-pixel band on the right never has data; the column next to it does.
    assert np.all(f.raw_disparity[:, -8:] == 2047)
    assert np.count_nonzero(f.depth[:, -9]) > 400
    assert f.valid.mean() > 0.9


def test_kinect_truth_images(pair):
    f = pair.kinect
    mm = f.depth_mm
    assert mm.dtype == np.uint16 and np.array_equal(mm > 0, f.valid)
    assert np.abs(mm[f.valid] / 1000.0 - f.depth[f.valid]).max() <= 0.0005
    elev = f.truth_elevation()
    fine = elev > FINE_THRESHOLD_M
    # The true fine mask in the image: the tops of the tall boxes, nothing of the low ones.
    for o in pair.scene.objects:
        top = (f.labels == o.id) & (np.abs(elev - o.height) < 1e-6)
        assert top.sum() > 100
        assert fine[top].all() == (o.height > FINE_THRESHOLD_M)
    assert not fine[f.labels == 0].any()


def test_kinect_capture_is_deterministic(pair):
    again = sim.KinectV1().capture(pair.scene, 0)
    assert np.array_equal(again.depth, pair.kinect.depth)
    assert np.array_equal(again.rgb, pair.kinect.rgb)
    other = sim.KinectV1().capture(pair.scene, 1)
    assert not np.array_equal(other.depth, pair.kinect.depth)


@pytest.mark.parametrize("height", [1.0, 2.0])
def test_kinect_noise_follows_the_square_of_depth(height):
    scene = sim.terrain_scene(0, kind="flat", roughness_m=0.0)
    model = sim.KinectV1(t_world_kinect=sim.look_down_pose(height), dropout_rate=0.0)
    f = model.capture(scene, 5)
    m = _interior(f.depth.shape) & f.valid
    err = (f.depth - f.truth_depth)[m].astype(np.float64)
    expected = model.depth_noise_std(height)
    # Khoshelham and Elberink's |a| z^2 sigma_d, with the rounding's 1/12.
    assert np.std(err) == pytest.approx(expected, rel=0.08)
    assert abs(np.mean(err)) < 0.15 * expected
    # About 1.8 mm at 1 m and 7 mm at 2 m: "a few mm" growing quadratically.
    assert {1.0: (0.0012, 0.0025), 2.0: (0.005, 0.009)}[height][0] < np.std(err)
    assert np.std(err) < {1.0: (0.0012, 0.0025), 2.0: (0.005, 0.009)}[height][1]


def test_model_noise_reaches_4cm_at_5m():
    assert sim.KinectV1().depth_noise_std(5.0, quantised=False) == pytest.approx(0.038, abs=0.003)


def test_quantisation_steps_are_visible(flat_1m):
    model, f = flat_1m
    levels = np.unique(f.depth[f.valid].astype(np.float64))
    steps = np.diff(levels)
    assert len(levels) >= 5
    # Consecutive depth levels are one raw step apart: |a| z^2 (3.1 mm at 1 m), never finer.
    np.testing.assert_allclose(steps, [model.depth_resolution(z) for z in levels[:-1]], rtol=0.02)


def test_dropouts_and_shadows(pair, flat_1m):
    _, flat = flat_1m
    m = _interior(flat.depth.shape)
    assert np.mean(~flat.valid[m]) < 0.001  # no dropouts asked, a plane: nothing lost
    f = pair.kinect
    lost = m & ~f.valid & (f.truth_depth > 0)
    # Projector shadows and grazing walls beside the boxes; the random dropouts alone are 0.2 %.
    assert lost.mean() > 0.01
    near_box = np.zeros_like(lost)
    for o in pair.scene.objects:
        near_box |= f.labels == o.id
    import cv2

    near_box = cv2.dilate(near_box.astype(np.uint8), np.ones((25, 25), np.uint8)).astype(bool)
    assert lost[near_box].mean() > 10 * lost[~near_box].mean()


def test_lateral_smoothing_blurs_edges(pair):
    sharp = replace(sim.KinectV1(), correlation_window=1, sigma_disparity=0.0, dropout_rate=0.0)
    soft = replace(sharp, correlation_window=9)
    a = sharp.capture(pair.scene, 0)
    b = soft.capture(pair.scene, 0)
    ok = a.valid & b.valid
    big_a = np.count_nonzero(np.abs(a.depth - a.truth_depth)[ok] > 0.01)
    big_b = np.count_nonzero(np.abs(b.depth - b.truth_depth)[ok] > 0.01)
    assert big_a < 50  # window 1: only quantisation, a few mm
    assert big_b > 2000  # window 9: edges smeared over several pixels


def test_kinect_points_lie_on_the_true_surface(pair):
    f = pair.kinect
    pts, _pix = f.points_and_pixels()
    assert len(pts) == np.count_nonzero(f.valid)
    w = rf.simulate._geometry.transform(f.t_world_kinect, pts)
    resid = w[:, 2] - pair.scene.height(w[:, 0], w[:, 1])
    assert np.median(np.abs(resid)) < 0.002
    assert np.percentile(np.abs(resid), 90) < 0.006


def test_rgb_has_objects_and_non_uniform_lighting(pair):
    f = pair.kinect
    b = f.bias_field
    assert b.max() / b.min() == pytest.approx(math.exp(1.2), rel=0.01)
    ground = f.labels == 0
    lum = f.rgb.astype(np.float64).mean(axis=2)
    # The ground's brightness follows the bias field (the lighting is visible) ...
    assert np.corrcoef(lum[ground], b[ground])[0, 1] > 0.6
    # ... and each object's mean colour, with the lighting divided out, is its own.
    corrected = f.rgb / b[..., None]
    for o in pair.scene.objects:
        sel = f.labels == o.id
        if sel.sum() < 200:
            continue
        mean = np.median(corrected[sel], axis=0)
        assert np.abs(mean / mean.sum() - np.array(o.color) / sum(o.color)).max() < 0.06


def test_simulated_kinect_sensor_streams_noisy_frames(pair):
    s = sim.SimulatedKinect(pair.scene, seed=0, max_frames=12)
    assert isinstance(s, Sensor)
    assert s.kind == "rgbd" and "calibration" in s.info()
    with pytest.raises(SensorError):
        s.read()
    with s:
        frames = [s.read() for _ in range(12)]
        with pytest.raises(EndOfStream):
            s.read()
    assert not s.is_open
    assert np.array_equal(frames[0].depth, pair.kinect.depth)
    assert [f.index for f in frames] == list(range(12))
    assert frames[1].timestamp_ns > frames[0].timestamp_ns
    stack = np.stack([f.depth for f in frames]).astype(np.float64)
    both = (stack > 0).all(axis=0) & _interior(stack.shape[1:]) & (pair.kinect.labels == 0)
    per_pixel = stack[:, both].std(axis=0, ddof=1)
    z = np.median(stack[0][both])
    assert np.sqrt(np.mean(per_pixel**2)) == pytest.approx(
        sim.KinectV1().depth_noise_std(z), rel=0.15
    )


def test_11bit_packing_matches_libfreenect(pair):
    v = np.array([0, 2047, 1, 1024, 683, 1365, 5, 2000], np.uint16)
    r = np.frombuffer(sim.pack_depth_11bit(v), np.uint8).astype(int)
    assert len(r) == 11
    # libfreenect's unrolled unpacking of 8 pixels from 11 bytes (sensor-facts.md, 1.5).
    p = [
        r[0] << 3 | r[1] >> 5,
        (r[1] << 6 | r[2] >> 2) & 0x7FF,
        (r[2] << 9 | r[3] << 1 | r[4] >> 7) & 0x7FF,
        (r[4] << 4 | r[5] >> 4) & 0x7FF,
        (r[5] << 7 | r[6] >> 1) & 0x7FF,
        (r[6] << 10 | r[7] << 2 | r[8] >> 6) & 0x7FF,
        (r[8] << 5 | r[9] >> 3) & 0x7FF,
        (r[9] << 8 | r[10]) & 0x7FF,
    ]
    assert p == v.tolist()
    frame = pair.kinect.raw_disparity
    data = sim.pack_depth_11bit(frame)
    assert len(data) == 422_400
    assert np.array_equal(sim.unpack_depth_11bit(data), frame)
    with pytest.raises(rf.InvalidInputError, match="raw"):
        sim.pack_depth_11bit(np.array([2048] * 8))


def test_bayer_mosaic_decodes_with_opencv(pair):
    import cv2

    flat = np.empty((6, 8, 3), np.uint8)
    flat[...] = (200, 50, 20)
    back = cv2.cvtColor(sim.rgb_to_bayer(flat), cv2.COLOR_BayerGB2RGB)
    assert np.array_equal(back[1:-1, 1:-1], flat[1:-1, 1:-1])
    mosaic = sim.rgb_to_bayer(pair.kinect.rgb)
    assert mosaic.shape == (480, 640) and mosaic[0, 1] == pair.kinect.rgb[0, 1, 0]


# --- laser -----------------------------------------------------------------------------------
def test_laser_noise_and_distance_to_truth(pair):
    s = pair.laser
    assert s.points.shape[0] > 200_000 and s.units == "m"
    err = np.linalg.norm(s.points - s.truth_points, axis=1)
    # sigma = 1 mm along the ray: the RMS of the 3D error is sigma.
    assert np.sqrt(np.mean(err**2)) == pytest.approx(0.001, rel=0.03)
    # Vertical distance to the true surface, on horizontal faces.
    tw = rf.simulate._geometry.transform(s.t_world_laser, s.truth_points)
    mw = s.points_world()
    h_truth = pair.scene.height(tw[:, 0], tw[:, 1])
    h_meas = pair.scene.height(mw[:, 0], mw[:, 1])
    same_face = (pair.scene.labels(tw[:, 0], tw[:, 1]) == s.labels) & (
        pair.scene.labels(mw[:, 0], mw[:, 1]) == s.labels
    )
    flat = (np.abs(tw[:, 2] - h_truth) < 1e-4) & same_face  # not on a wall
    assert flat.mean() > 0.95
    rms = np.sqrt(np.mean((mw[flat, 2] - h_meas[flat]) ** 2))
    assert 0.0005 < rms < 0.003  # the paper: about +-2-3 mm


def test_sensors_against_the_true_surface_mesh(pair):
    mesh = pair.scene.surface_mesh(0.002)
    laser = pair.laser
    tf = rf.simulate._geometry.transform

    def rms(points_world):
        d = np.asarray(rf.mesh_distance(mesh, points_world).distances)
        return float(np.sqrt(np.mean(d**2)))

    # The ray caster and the mesh describe the same surface (the mesh's 2 mm cells aside).
    assert rms(tf(laser.t_world_laser, laser.truth_points)) < 0.0003
    # The paper's scanner: about +-2-3 mm; our sigma of 1 mm along the ray.
    assert 0.0005 < rms(laser.points_world()) < 0.003
    # The Kinect at 1 m: noise, quantisation and blurred edges, clearly worse than the laser.
    k = rms(pair.kinect.points_world())
    assert 0.0015 < k < 0.006 and k > 1.5 * rms(laser.points_world())


def test_laser_fan_geometry_and_angular_step(pair):
    s = pair.laser
    lm = sim.LaserLineScanner()
    assert np.allclose(np.diff(s.stage_positions_m), lm.stage_step_m)
    # The fan angle of each point, seen from the head at (0, stage, z_head) in the scanner frame.
    z_head = s.t_world_laser[2, 3] - lm.head_height_m
    t = s.truth_points
    ang = np.degrees(np.arctan2(t[:, 0], t[:, 2] - z_head))
    np.testing.assert_allclose(ang, s.angle_deg, atol=1e-9)
    np.testing.assert_allclose(t[:, 1], s.stage_positions_m[s.profile], atol=1e-9)
    steps = np.round(s.angle_deg / 0.1125, 6)
    assert np.all(steps == np.round(steps))
    one = s.angle_deg[s.profile == 100]
    assert np.min(np.diff(one)) == pytest.approx(0.1125)


def test_laser_occlusion_behind_a_tall_box():
    scene = sim.terrain_scene(0, box_heights_m=[0.14])
    seen = sim.LaserLineScanner().scan(scene, 0)
    assert seen.n_occluded > 1000
    # With the camera at the laser there is no triangulation baseline and nothing is hidden.
    none = sim.LaserLineScanner(camera_offset_m=0.0).scan(scene, 0)
    assert none.n_occluded == 0 and none.points.shape[0] == seen.points.shape[0] + seen.n_occluded
    # The hidden spots lie on the ground next to the box, on the side away from the camera.
    gone = {tuple(r) for r in np.round(none.truth_points, 9)} - {
        tuple(r) for r in np.round(seen.truth_points, 9)
    }
    g = rf.simulate._geometry.transform(seen.t_world_laser, np.array(sorted(gone)))
    box = scene.objects[0]
    d = np.hypot(g[:, 0] - box.center[0], g[:, 1] - box.center[1])
    assert np.median(d) < 0.5 * np.hypot(*box.size) + 0.05


def test_scanner_frame_relation_is_t_kinect_laser(pair):
    t = pair.t_kinect_laser
    r = t[:3, :3]
    np.testing.assert_allclose(r.T @ r, np.eye(3), atol=1e-12)
    assert math.degrees(math.atan2(r[0, 1], r[0, 0])) == pytest.approx(13.99, abs=0.01)
    np.testing.assert_allclose(r, sim.PAPER_R_KINECT_LASER, atol=2e-4)
    np.testing.assert_allclose(t[:3, 3], [0.1194117, 0.1279851, 0.0])
    np.testing.assert_allclose(pair.kinect.t_world_kinect @ t, pair.laser.t_world_laser)
    # Laser points mapped by the truth land on the Kinect's true depth at their pixels.
    s = pair.laser
    pk = rf.simulate._geometry.transform(t, s.truth_points)
    uvz = rf.project_points(pk, pair.kinect.intrinsics)
    u, v = np.rint(uvz[:, 0]).astype(int), np.rint(uvz[:, 1]).astype(int)
    inside = (u >= 0) & (u < 640) & (v >= 0) & (v < 480)
    td = pair.kinect.truth_depth[v[inside], u[inside]]
    assert np.median(np.abs(td - uvz[inside, 2])) < 0.002


def test_laser_units_and_regions(pair):
    mm = sim.kinect_laser_pair(0, units="mm").laser
    np.testing.assert_allclose(mm.points / 1000.0, pair.laser.points, atol=1e-12)
    np.testing.assert_allclose(mm.points_m, pair.laser.points)
    fine = sim.kinect_laser_pair(0, laser_regions="fine").laser
    boxes = pair.scene.fine_regions()
    w = rf.simulate._geometry.transform(fine.t_world_laser, fine.truth_points)
    inside = np.zeros(len(w), bool)
    for x0, y0, x1, y1 in boxes:
        inside |= (w[:, 0] >= x0) & (w[:, 0] <= x1) & (w[:, 1] >= y0) & (w[:, 1] <= y1)
    assert inside.all()
    assert 0 < len(w) < 0.5 * len(pair.laser.points)
    # Every fine object was scanned.
    assert {o.id for o in pair.scene.fine_objects()} <= {int(i) for i in np.unique(fine.labels)}


def test_kinect_boxes_to_regions(pair):
    # The Kinect-frame bounding box of a tall box's true points maps onto its world footprint.
    f = pair.kinect
    obj = pair.scene.fine_objects()[-1]
    truth = np.where(f.labels == obj.id, f.truth_depth, 0).astype(np.float32)
    pts, _ = rf.depth_to_points(truth, f.intrinsics)
    box = (*pts.min(axis=0), *pts.max(axis=0))
    ((x0, y0, x1, y1),) = sim.kinect_boxes_to_regions([box], f.t_world_kinect)
    bx0, by0, bx1, by1 = obj.bounding_box
    assert abs(x0 - bx0) < 0.003 and abs(x1 - bx1) < 0.003
    assert abs(y0 - by0) < 0.003 and abs(y1 - by1) < 0.003
    with pytest.raises(rf.InvalidInputError, match="boxes"):
        sim.kinect_boxes_to_regions([(0, 0, 1)], f.t_world_kinect)


def test_simulated_laser_sensor_replays_the_scan(pair):
    s = sim.SimulatedLaserScanner(pair.scene, seed=1)
    assert isinstance(s, Sensor) and s.kind == "laser_line"
    with s:
        profiles = []
        while True:
            try:
                profiles.append(s.read())
            except EndOfStream:
                break
    pts = np.concatenate([p.points for p in profiles])
    np.testing.assert_array_equal(pts, pair.laser.points)
    assert len(profiles) == pair.laser.stage_positions_m.size


# --- terrestrial scanner and time-of-flight camera ---------------------------------------
def test_tls_grid_geometry_and_noise(pair):
    tls = sim.TerrestrialScanner()
    g = tls.scan(pair.scene, 0)
    rows, cols = g.shape
    assert (rows, cols) == (g.elevation_deg.size, g.azimuth_deg.size)
    # A 0.14 degree grid, rows top to bottom, columns left to right (azimuth decreasing).
    np.testing.assert_allclose(np.diff(g.elevation_deg), -0.14, atol=1e-9)
    np.testing.assert_allclose(np.diff(g.azimuth_deg), -0.14, atol=1e-9)
    v = g.valid
    assert v.mean() > 0.95
    # Each point lies on its cell's ray, at the measured range.
    az, el = np.meshgrid(np.radians(g.azimuth_deg), np.radians(g.elevation_deg))
    ray = np.stack([np.cos(el) * np.cos(az), np.cos(el) * np.sin(az), np.sin(el)], axis=-1)
    np.testing.assert_allclose(g.xyz[v], ray[v] * g.range_m[v][:, None], atol=1e-12)
    err = (g.range_m - g.truth_range_m)[v]
    assert np.std(err) == pytest.approx(tls.sigma_range_m, rel=0.05)
    w = rf.simulate._geometry.transform(g.t_world_scanner, g.points())
    resid = w[:, 2] - pair.scene.height(w[:, 0], w[:, 1])
    assert np.median(np.abs(resid)) < 0.003
    assert g.intensity[v].min() >= 0 and g.intensity[v].max() <= 1
    assert not np.array_equal(g.range_m, tls.scan(pair.scene, 1).range_m)


def test_tof_noise_shift_and_radial_distance(pair):
    cam = sim.ToFCamera()
    assert cam.intrinsics.shape == (204, 204)
    assert cam.ambiguity_range_m == pytest.approx(7.49, abs=0.01)
    f = cam.capture(pair.scene, 0)
    m = f.valid & _interior(f.distance.shape, border=4, band=0)
    err = (f.distance - f.truth_distance)[m].astype(np.float64)
    assert np.mean(err) == pytest.approx(cam.offset_m, abs=0.001)
    assert np.std(err) == pytest.approx(cam.sigma_m, rel=0.05)
    # z-depth from the radial distance: the back-projected points are distance from the camera.
    pts, pix = rf.depth_to_points(f.depth, f.intrinsics)
    np.testing.assert_allclose(
        np.linalg.norm(pts, axis=1), f.distance[pix[:, 0], pix[:, 1]], rtol=1e-5
    )
    s = sim.SimulatedToF(pair.scene, seed=0, max_frames=2)
    assert isinstance(s, Sensor) and s.kind == "tof"
    with s:
        a, b = s.read(), s.read()
        with pytest.raises(EndOfStream):
            s.read()
    assert np.array_equal(a.distance, f.distance) and not np.array_equal(a.distance, b.distance)


def test_tof_wraps_beyond_the_ambiguity_range():
    scene = sim.terrain_scene(0, kind="flat", roughness_m=0.0)
    cam = sim.ToFCamera(
        t_world_tof=sim.look_down_pose(8.0), sigma_m=0.0, offset_m=0.0, min_amplitude=0.0
    )
    f = cam.capture(scene, 0)
    centre = f.distance[102, 102]
    assert centre == pytest.approx(8.0 - cam.ambiguity_range_m, abs=0.01)


# --- bad input -------------------------------------------------------------------------------
def test_bad_input_names_the_argument():
    scene = sim.terrain_scene(0)
    with pytest.raises(rf.InvalidInputError, match="kind"):
        sim.terrain_scene(0, kind="sand")
    with pytest.raises(rf.InvalidTypeError, match="seed"):
        sim.terrain_scene("0")
    with pytest.raises(rf.InvalidInputError, match="roughness_m"):
        sim.terrain_scene(0, roughness_m=-1)
    with pytest.raises(rf.InvalidInputError, match="correlation_window"):
        sim.KinectV1(correlation_window=4)
    with pytest.raises(rf.InvalidInputError, match="t_world_kinect"):
        sim.KinectV1(t_world_kinect=np.diag([2.0, 1.0, 1.0, 1.0]))
    with pytest.raises(rf.InvalidInputError, match="t_world_kinect"):
        sim.KinectV1(t_world_kinect=np.ones((3, 3)))
    with pytest.raises(rf.InvalidInputError, match="sigma_disparity"):
        sim.KinectV1(sigma_disparity=float("nan"))
    with pytest.raises(rf.InvalidTypeError, match="scene"):
        sim.KinectV1().capture("scene", 0)
    with pytest.raises(rf.InvalidInputError, match="units"):
        sim.LaserLineScanner(units="cm")
    with pytest.raises(rf.InvalidInputError, match="stage_step_m"):
        sim.LaserLineScanner(stage_step_m=-0.001)
    with pytest.raises(rf.InvalidInputError, match="regions"):
        sim.LaserLineScanner().scan(scene, 0, regions=[(0, 0, 1)])
    with pytest.raises(rf.InvalidInputError, match="regions"):
        sim.LaserLineScanner().scan(scene, 0, regions=[(0.2, 0, 0.1, 1)])
    with pytest.raises(rf.InvalidInputError, match="laser_regions"):
        sim.kinect_laser_pair(0, laser_regions="coarse")
    with pytest.raises(rf.InvalidInputError, match="resolution_m"):
        scene.surface_grid(-1.0)


def test_every_seed_places_its_objects_apart():
    # Greedy placement used to wall itself in on seeds 6, 22 and 24 (an error, no scene).
    for seed in range(40):
        scene = sim.terrain_scene(seed)
        centres = [(o.center, 0.5 * np.hypot(*o.size)) for o in scene.objects]
        for i, (ci, ri) in enumerate(centres):
            for cj, rj in centres[i + 1 :]:
                assert np.hypot(ci[0] - cj[0], ci[1] - cj[1]) > ri + rj, seed
