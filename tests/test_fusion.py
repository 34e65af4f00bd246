"""The terrain fusion pipeline against ground truth: simulated scenes (several seeds), the bunny
as real laser-stripe data, and every kind of bad input."""

from __future__ import annotations

import dataclasses
import warnings

import numpy as np
import pytest
import rangefuse
from conftest import load_bunny, transform_error
from rangefuse import simulate
from rangefuse.errors import InvalidInputError, RegistrationError
from rangefuse.fusion import (
    KINECT,
    LASER,
    DepthInput,
    FusionConfig,
    FusionWarning,
    fuse,
    surface_errors,
)

SEEDS = (0, 1, 2)
_CACHE: dict = {}


def _run(seed: int):
    if seed not in _CACHE:
        pair = simulate.kinect_laser_pair(seed)
        cfg = FusionConfig().replace(**{"inputs.laser_units": pair.laser.units})
        res = fuse(pair.kinect, pair.laser, cfg)
        err = surface_errors(
            res, pair.scene.height, pair.kinect.t_world_kinect,
            truth_mesh=pair.scene.surface_mesh(),
        )  # fmt: skip
        _CACHE[seed] = (pair, res, err)
    return _CACHE[seed]


# ---- accuracy on simulated scenes -------------------------------------------------------------


@pytest.mark.parametrize("seed", SEEDS)
def test_transform_recovered(seed):
    pair, res, _ = _run(seed)
    deg, dist = transform_error(res.t_kinect_laser, pair.t_kinect_laser)
    assert deg < 0.05, f"rotation error {deg:.4f} deg"
    assert dist < 0.5e-3, f"translation error {1000 * dist:.3f} mm"
    assert res.trust.trusted and res.trust.converged and res.window.applied


_MISSED = "the one miss of seeds 0-39 (benches/README.md, fusion): 0.065 deg / 0.21 mm"


@pytest.mark.parametrize(
    "seed", [*range(3, 20), pytest.param(24, marks=pytest.mark.xfail(strict=True, reason=_MISSED))]
)
def test_transform_recovered_on_more_seeds(seed):
    """The target of 0.05 deg / 0.5 mm on more seeds. Measured with the window refinement on
    seeds 0-19: 0.001-0.049 deg, 0.05-0.45 mm; on seeds 0-39 39 within target, seed 24 missed
    (0.065 deg / 0.21 mm). ICP alone: 31 of 40 (seed 5 at 0.127 deg / 0.52 mm)."""
    pair = simulate.kinect_laser_pair(seed)
    cfg = FusionConfig().replace(
        **{"inputs.laser_units": pair.laser.units, "align.on_untrusted": "warn"}
    )
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", FusionWarning)
        res = fuse(pair.kinect, pair.laser, cfg)
    deg, dist = transform_error(res.t_kinect_laser, pair.t_kinect_laser)
    assert deg < 0.05 and dist < 0.5e-3, (deg, 1000 * dist)
    assert res.trust.trusted and res.trust.converged and res.window.applied


def _fuse_quietly(pair, **settings):
    cfg = FusionConfig().replace(
        **{"inputs.laser_units": pair.laser.units, "align.on_untrusted": "warn", **settings}
    )
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", FusionWarning)
        return fuse(pair.kinect, pair.laser, cfg)


def test_icps_miss_is_the_kinects_window_smoothing():
    """ICP alone misses the target on seed 5 with the default Kinect model (0.127 deg /
    0.52 mm), which the window refinement models; the same scene and laser scan with a Kinect
    whose depth is not averaged over the 9x9 correlation window (noise and disparity steps
    kept) is within it with ICP alone: measured 0.046 deg / 0.21 mm. The bias came from the
    smoothed depth edges, not from the aligner."""
    pair = simulate.kinect_laser_pair(5)
    sharp = simulate.KinectV1(correlation_window=1).capture(pair.scene, 5)
    res = _fuse_quietly(dataclasses.replace(pair, kinect=sharp), **{"align.window_refine": "off"})
    assert not res.window.applied
    deg, dist = transform_error(res.t_kinect_laser, pair.t_kinect_laser)
    assert deg < 0.05 and dist < 0.5e-3, (deg, 1000 * dist)


@pytest.mark.parametrize("seed", range(6))
def test_laser_scan_of_the_fine_regions_only_is_aligned(seed):
    """A laser scan of the fine regions only (+2 cm) starts from the principal frame of the
    Kinect's fine-region points, not of the whole scene's (which left seeds 0-3 174-180 deg
    off). Measured on seeds 0-5: 0.014-0.068 deg and 0.08-0.56 mm; seeds 0, 1, 2 and 5 are
    within the fusion target (0.05 deg / 0.5 mm), so this checks the start, not the target."""
    pair = simulate.kinect_laser_pair(seed, laser_regions="fine")
    res = _fuse_quietly(pair)
    deg, dist = transform_error(res.t_kinect_laser, pair.t_kinect_laser)
    assert deg < 0.3 and dist < 5e-3, (deg, 1000 * dist)


@pytest.mark.parametrize("seed", range(10))
def test_transform_recovered_with_a_1m_point_laser_scan(seed):
    """The speed case (a VGA frame and ~1M laser points, a 0.55 mm stage step): the
    window refinement replaces ICP's refinement rounds. Measured 0.002-0.035 deg and
    0.04-0.19 mm on seeds 0-9 (0-19: all within target), where ICP alone gave 0.004-0.098 deg
    and 0.08-1.30 mm (within target on 3 of 10)."""
    pair = simulate.kinect_laser_pair(seed, stage_step_m=0.55e-3)
    res = _fuse_quietly(pair)
    assert res.window.applied and res.window.converged, res.window
    deg, dist = transform_error(res.t_kinect_laser, pair.t_kinect_laser)
    assert deg < 0.05 and dist < 0.5e-3, (deg, 1000 * dist)
    assert res.trust.trusted and res.trust.converged
    rep = res.report().to_dict()
    assert rep["results"]["alignment"]["window"]["applied"] is True
    assert "window" in rep["timings_s"]


def test_window_refinement_says_why_it_did_not_apply():
    pair, res, _ = _run(0)
    # The default 2 mm stage step: 1.2 Kinect pixels, under the 3 px limit.
    assert res.window.applied and 1.0 < res.window.spacing_px < 1.4, res.window
    cfg = FusionConfig().replace(**{"inputs.laser_units": pair.laser.units})
    coarse = fuse(pair.kinect, pair.laser, cfg.replace(**{"align.window_max_spacing_px": 1.0}))
    assert not coarse.window.applied and "spacing" in coarse.window.reason
    cloud = fuse(pair.kinect.points(), pair.laser, cfg)
    assert not cloud.window.applied and "depth image" in cloud.window.reason
    unorganised = fuse(pair.kinect, pair.laser.points, cfg.replace(**{"align.window_refine": "on"}))
    assert not unorganised.window.applied and "grid" in unorganised.window.reason
    with pytest.raises(InvalidInputError, match="kinect_window_px"):
        fuse(pair.kinect, pair.laser, cfg.replace(**{"align.kinect_window_px": 8}))


@pytest.mark.xfail(
    strict=True,
    reason="from the global stage's start (the default) the window refinement does not converge "
    "in 8 steps on this pair and the result is refused, 0.10 deg / 2.2 mm off; from the PCA "
    "start alone (align.initial = pca) it ends in the two-cycle within target",
)
def test_window_refinement_ends_a_two_cycle_half_way():
    """On this pair (a laser scan of the fine regions only at a 0.55 mm stage step, seed 3) the
    window refinement's steps settle into a two-cycle (pixels switching across an edge as the
    model moves) and it stops half-way, converged, within target (measured 0.025 deg /
    0.33 mm after 8 steps). Without the rule it ran out of steps and ICP refined: 0.126 deg /
    5.87 mm, untrusted. (The rule itself: the core's window tests.)"""
    pair = simulate.kinect_laser_pair(3, stage_step_m=0.55e-3, laser_regions="fine")
    res = _fuse_quietly(pair)
    assert res.window.stop == "two_cycle", res.window
    assert res.trust.trusted
    assert res.window.applied and res.window.converged, res.window
    deg, dist = transform_error(res.t_kinect_laser, pair.t_kinect_laser)
    assert deg < 0.05 and dist < 0.5e-3, (deg, 1000 * dist)


def test_window_refinement_is_one_core_call_with_the_python_steps_numbers():
    """The core's refinement (one call) against the same steps written with OpenCV and numpy
    on the same input: the transforms agree to rounding."""
    import cv2
    from rangefuse import _core
    from rangefuse.fusion.window import scan_lattice, step_edges

    pair, res, _ = _run(0)
    kin = rangefuse.fusion.as_sensor_data(pair.kinect, "kinect", "m")
    las = rangefuse.fusion.as_sensor_data(pair.laser, "laser", pair.laser.units)
    k, (h, w) = kin.intrinsics, kin.grid_shape
    g = scan_lattice(las.pixel_index, las.grid_shape)
    t0 = res.t_kinect_laser @ rangefuse.geometry.transform_from_rotvec([0, 0, 2e-3], [1e-3, 0, 0])
    verts = np.ascontiguousarray(step_edges(las.points, g, res.t_ground_kinect @ t0, las.rays))
    flat = np.zeros(h * w)
    flat[kin.pixel_index] = kin.points[:, 2]
    depth = flat.reshape(h, w)
    a = res.config.align
    t_core, stop, steps, pixels, rmse = _core.window_refine(
        verts, g, a.window_max_edge_m, t0, depth, k.fx, k.fy, k.cx, k.cy, 9,
        a.max_correspondence_distance_m, 8,
    )  # fmt: skip
    assert stop in ("small_step", "two_cycle"), stop
    # the same steps with OpenCV's box filter and numpy's solver
    tri = _core.grid_mesh(verts, g, a.window_max_edge_m)
    valid = depth > 0
    blur = lambda img: cv2.blur(img, (9, 9), borderType=cv2.BORDER_REPLICATE)  # noqa: E731
    small = lambda s: np.linalg.norm(s[:3]) < 1e-4 and np.linalg.norm(s[3:]) < 2e-5  # noqa: E731
    box_valid = blur(valid.astype(np.float32))
    t, prev = t0, None
    for it in range(1, 9):
        z = _core.mesh_depth(verts, tri, t, k.fx, k.fy, k.cx, k.cy, w, h)
        seen = valid & np.isfinite(z)
        inv = np.where(seen, 1.0 / np.where(seen, z, 1.0), 0.0).astype(np.float32)
        box_seen, box_inv = blur(seen.astype(np.float32)), blur(inv)
        ok = valid & (box_seen >= 0.95 * box_valid) & (box_valid >= 0.6) & (box_inv > 0)
        model = np.where(ok, box_seen / np.where(ok, box_inv, 1), 0).astype(np.float64)
        ata, atr, n, sum_r2 = _core.window_normal_equations(
            model, depth, k.fx, k.fy, k.cx, k.cy, a.max_correspondence_distance_m
        )
        step = np.linalg.solve(ata, atr)
        ended = "small_step" if small(step) else None
        if ended is None and prev is not None and small(step + prev):
            ended, step = "two_cycle", step / 2
        t = rangefuse.geometry.transform_from_rotvec(step[:3], step[3:]) @ t
        if ended:
            break
        prev = step
    assert (ended, it, n) == (stop, steps, pixels)
    assert rmse == pytest.approx(np.sqrt(sum_r2 / n), rel=1e-12)
    np.testing.assert_allclose(t_core, t, atol=1e-12)
    deg, dist = transform_error(t_core, res.t_kinect_laser)
    assert deg < 0.02 and dist < 0.2e-3, (deg, dist)  # back where the pipeline ended


def test_window_normal_equations_want_images_of_one_shape():
    from rangefuse import _core

    model = np.full((4, 6), 2.0)
    with pytest.raises(InvalidInputError, match="depth"):  # same pixel count, transposed
        _core.window_normal_equations(model, model.T.copy(), 10.0, 10.0, 2.0, 2.0, 0.01)


def _box_scan(x0=0.10, x1=0.20, h=0.05, head=0.8, step_deg=0.1125, rows=3):
    """A noise-free line scan of a box (x in [x0, x1], height h, vertical walls) on flat
    ground, in the ground frame: a fan in the x-z plane from a head ``head`` above the
    ground, one profile every 2 mm along y. Returns points, grid, rays."""
    angles = np.radians(np.arange(0, int(20 / step_deg)) * step_deg)
    pts, rays = [], []
    for r in range(rows):
        for a in angles:
            d = np.array([np.sin(a), 0.0, -np.cos(a)])
            x_top = (head - h) * np.tan(a)
            if x0 <= x_top <= x1:
                z = h  # the top
                x = x_top
            elif x_top < x0 and head * np.tan(a) >= x0:
                z, x = head - x0 / np.tan(a), x0  # the wall facing the head
            else:
                z, x = 0.0, head * np.tan(a)  # the ground (shadowed ones hit the top above)
            pts.append([x, 0.002 * r, z])
            rays.append(d)
    g = np.arange(len(pts)).reshape(rows, len(angles))
    return np.array(pts), g, np.array(rays)


def test_step_edges_follow_the_scanners_rays_and_walls():
    """Past the far wall (the laser's own shadow) the first ground sample is 13 mm beyond the
    edge; through its ray the edge is bracketed to one ray spacing (1.5 mm) and both samples
    move to the middle. At the near wall, which the fan samples every 13 mm in height, the
    top's first sample and the ground's last, each over 1 cm from the nearest wall sample
    (steps), move onto the wall."""
    from rangefuse.fusion.window import step_edges

    h = 0.051
    pts, g, rays = _box_scan(x0=0.09, x1=0.20, h=h)
    eye = np.eye(4)
    moved = step_edges(pts, g, eye, rays)
    plain = step_edges(pts, g, eye)
    for row in g:
        z = pts[row, 2]
        top = np.flatnonzero(z == h)
        last_top, first_top, shadow_ground = row[top[-1]], row[top[0]], row[top[-1] + 1]
        assert pts[shadow_ground, 0] - 0.20 > 0.012  # the shadow
        assert abs(moved[last_top, 0] - 0.20) < 0.8e-3
        assert moved[shadow_ground, 0] == pytest.approx(moved[last_top, 0])
        # without the rays the two are 13 mm apart: left where they are
        assert plain[last_top, 0] == pts[last_top, 0]
        # the near wall: its samples stay; the top's first sample and the ground's last move
        wall = np.flatnonzero((z > 0) & (z < h))
        assert len(wall) >= 2 and np.allclose(moved[row[wall], 0], 0.09)
        assert h - z[wall].max() > 0.01 and z[wall].min() > 0.01
        assert moved[first_top, 0] == pytest.approx(0.09)
        assert moved[row[wall[0] - 1], 0] == pytest.approx(0.09)
    np.testing.assert_array_equal(moved[:, 1:], pts[:, 1:])  # only x moved, no height


@pytest.mark.parametrize("seed", SEEDS)
def test_alignment_rms_at_the_noise_level(seed):
    _, res, _ = _run(seed)
    # The final alignment's residual: the window refinement's, Kinect depth against the
    # laser's surface seen through the window (measured 1.7 mm: the Kinect's noise, 1.4 mm at
    # 1 m, and its 2.9 mm disparity steps); the paper reports ~3.2 mm.
    assert res.window.applied and res.alignment_rmse_m == res.window.rmse_m
    assert res.alignment_rmse_m < 3.5e-3
    assert res.icp.fitness > 0.7


@pytest.mark.parametrize("seed", SEEDS)
def test_fused_surface_is_better_in_fine_regions_and_nowhere_worse(seed):
    _, res, err = _run(seed)
    assert err["fine_samples"] > 10000
    # vertical RMS error against the true surface (height at each point's x-y)
    assert err["fine_kinect_vrms_mm"] / err["fine_fused_vrms_mm"] >= 3.0, err
    # nowhere worse: the coarse part is the Kinect's own points; the seam band is no worse
    assert err["coarse_fused_vrms_mm"] <= err["coarse_kinect_vrms_mm"] * 1.001
    assert err["seam_fused_vrms_mm"] <= err["seam_kinect_vrms_mm"] * 1.05
    # and by distance of the points to the true surface (mesh_distance): the laser's samples
    # fitted to their local planes, against the Kinect's points there (measured on seeds 0-2:
    # see benches/README.md, "Accuracy of the fused fine regions")
    assert err["fine_kinect_dist_rms_mm"] / err["fine_fused_dist_rms_mm"] >= 3.0, err


@pytest.mark.parametrize("seed", SEEDS)
def test_no_step_or_gap_at_the_seam(seed):
    _, res, _ = _run(seed)
    assert abs(res.seam["step_mm"]) < 1.0  # both sensors agree on the ground at the seam
    # the two sides meet: a gap would leave empty cells; nearest points across the seam are
    # within two grid cells (the rings are one 5 mm cell wide each)
    assert res.seam["gap_p95_mm"] < 2000 * res.config.fine.cell_m
    assert res.seam["empty_band_cells"] < 0.02


def test_fine_regions_cover_the_raised_objects():
    pair, res, _ = _run(0)
    grid = res.grid
    # Every object above 4 cm has its footprint inside a fine region where the laser is used.
    for obj in pair.scene.fine_objects():
        c = np.array([[*obj.center, 0.0]])
        ck = np.linalg.inv(pair.kinect.t_world_kinect) @ np.append(c[0], 1.0)
        cg = (res.t_ground_kinect @ ck)[:2]
        assert grid.lookup(res.laser_cells, cg[None])[0], obj.name
    # and objects below the threshold stay coarse
    for obj in pair.scene.objects:
        if obj.height < 0.035:
            ck = np.linalg.inv(pair.kinect.t_world_kinect) @ np.array([*obj.center, 0.0, 1.0])
            cg = (res.t_ground_kinect @ ck)[:2]
            assert not grid.lookup(res.labels > 0, cg[None])[0], obj.name
    # every region holds a fine object (objects closer than twice the buffer share a region)
    t_gw = res.t_ground_kinect @ np.linalg.inv(pair.kinect.t_world_kinect)
    centres = [(t_gw @ np.array([*o.center, 0.0, 1.0]))[:2] for o in pair.scene.fine_objects()]
    ids = {int(grid.lookup(res.labels, c[None])[0]) for c in centres}
    assert ids == set(range(1, res.counts["fine_regions"] + 1))


def test_uncertainty_follows_each_error_model():
    pair, res, _ = _run(0)
    cfg = res.config.merge
    k = res.source == KINECT
    # the Kinect's along its view rays: k z^2 in depth, over cos(theta) = z / r along the ray
    z, r = res.points[k, 2], np.linalg.norm(res.points[k], axis=1)
    np.testing.assert_allclose(res.sigma_m[k], cfg.kinect_sigma_k_per_m * z * r)
    # the laser's from its surface fit: below one sample's noise (1 mm), above zero
    sl = res.sigma_m[~k]
    assert np.all(np.isfinite(sl)) and np.all(sl > 0)
    assert 0.05e-3 < np.median(sl) < 0.5 * simulate.LaserLineScanner().sigma_m, np.median(sl)
    assert set(np.unique(res.source)) == {KINECT, LASER}
    assert np.all(res.region[res.source == LASER] > 0)


def test_outputs_written_atomically(tmp_path):
    _, res, _ = _run(0)
    paths = res.write(tmp_path / "out")
    names = sorted(p.name for p in (tmp_path / "out").iterdir())
    assert names == sorted(paths)  # no temporary file left beside them
    assert {"mesh.ply", "fused.ply", "report.json", "overview.png"} <= set(names)
    assert "mesh.obj" not in names  # only on request (output.obj)
    fused = rangefuse.io.read_points(tmp_path / "out" / "fused.ply")
    np.testing.assert_array_equal(fused.fields["source"], res.source)
    np.testing.assert_allclose(fused.points, res.points)
    mesh = rangefuse.io.read_mesh(tmp_path / "out" / "mesh.ply")
    assert len(mesh.triangles) == len(res.mesh.triangles)
    rep = rangefuse.report.read_report(tmp_path / "out" / "report.json")
    assert rep["command"] == "fuse"
    assert rep["trust"]["trusted"] is True
    assert rep["results"]["alignment"]["rmse_mm"] == pytest.approx(1000 * res.alignment_rmse_m)
    np.testing.assert_allclose(rep["results"]["t_kinect_laser_m"], res.t_kinect_laser)
    assert set(rep["timings_s"]) >= {"ground", "icp", "fusion", "surface", "write_files"}
    assert rep["parameters"]["fine"]["threshold_m"] == 0.04


def test_depth_image_input_equals_frame_input():
    pair, res, _ = _run(0)
    depth = np.where(pair.kinect.depth > 0, pair.kinect.depth, np.nan).astype(np.float64)
    cfg = res.config
    res2 = fuse(DepthInput(depth, pair.kinect.intrinsics), pair.laser, cfg)
    np.testing.assert_allclose(res2.t_kinect_laser, res.t_kinect_laser, atol=1e-9)


def test_external_mask_selects_the_regions():
    pair, res, _ = _run(0)
    fine_ids = [o.id for o in pair.scene.fine_objects()]
    mask = np.isin(pair.kinect.labels, fine_ids)
    res_m = fuse(pair.kinect, pair.laser, res.config, mask=mask)
    assert res_m.config.fine.method == "mask"
    assert res_m.counts["fine_regions"] == res.counts["fine_regions"]
    # the same objects become fine as with the elevation threshold
    overlap = np.sum(res_m.laser_cells & res.laser_cells) / np.sum(res.laser_cells)
    assert overlap > 0.8
    bad = np.zeros((10, 10), bool)
    with pytest.raises(InvalidInputError, match="mask"):
        fuse(pair.kinect, pair.laser, res.config, mask=bad)


def test_laser_in_millimetres():
    pair = simulate.kinect_laser_pair(0, units="mm")
    assert pair.laser.units == "mm"
    # the scan says its units: used as they are
    res = fuse(pair.kinect, pair.laser)
    deg, dist = transform_error(res.t_kinect_laser, pair.t_kinect_laser)
    assert deg < 0.05 and dist < 0.5e-3
    # bare millimetre coordinates taken as metres: refused, with the hint
    with pytest.raises(InvalidInputError, match=r"mm.*m.*laser_units"):
        fuse(pair.kinect, pair.laser.points)


def _header(path) -> str:
    with open(path, "rb") as fh:
        return fh.read(4096).split(b"end_header")[0].decode("ascii")


def test_writing_advances_the_progress_per_file(tmp_path, monkeypatch):
    """With quiet=False every file written is a stage of the progress bar, report.json last."""
    import rangefuse.progress

    seen = []

    class Recording(rangefuse.progress.Stages):
        def __init__(self, names=None, **kw):
            super().__init__(names, **kw)
            seen.append((list(names or []), kw.get("quiet"), self))

    monkeypatch.setattr(rangefuse.progress, "Stages", Recording)
    _, res, _ = _run(0)
    paths = res.write(tmp_path / "out", quiet=False)
    ((names, quiet, st),) = seen
    assert quiet is False and names[-1] == "report.json"
    assert list(st.timings_s) == names and sorted(names) == sorted(paths)


def test_millimetres_in_millimetres_out(tmp_path):
    """Clouds in mm give a mesh and a fused cloud in mm, whose headers say so, and a report
    with the transforms in mm and in metres, consistent with the same run in metres."""
    from plyfile import PlyData

    pair = simulate.kinect_laser_pair(0)
    kin_m, las_m = pair.kinect.points(), np.asarray(pair.laser.points)
    cfg = FusionConfig().replace(**{"output.figures": False})
    res_m = fuse(kin_m, las_m, cfg)
    mm = {"inputs.kinect_units": "mm", "inputs.laser_units": "mm"}
    res = fuse(kin_m * 1000, las_m * 1000, cfg.replace(**mm, **{"output.obj": True}))
    res.write(tmp_path)
    for name in ("mesh.ply", "fused.ply"):
        assert "comment units: mm" in _header(tmp_path / name).splitlines(), name
    assert "# units: mm" in (tmp_path / "mesh.obj").read_text().splitlines()[:4]
    ply = PlyData.read(str(tmp_path / "mesh.ply"), known_list_len={"face": {"vertex_indices": 3}})
    v = np.column_stack([ply["vertex"][c] for c in "xyz"])
    np.testing.assert_allclose(v, 1000 * res.mesh.vertices, rtol=1e-12)
    # the same surface as the metre run's (the clouds differ by the rounding of x 1000)
    ptp_m = np.ptp(res_m.mesh.vertices, axis=0)
    np.testing.assert_allclose(np.ptp(v, axis=0), 1000 * ptp_m, rtol=1e-6)
    fused = rangefuse.io.read_points(tmp_path / "fused.ply")
    np.testing.assert_allclose(fused.points, 1000 * res.points, rtol=1e-12)
    np.testing.assert_allclose(fused.fields["sigma_mm"], 1000 * res.sigma_m)
    rep = rangefuse.report.read_report(tmp_path / "report.json")["results"]
    rep_m = res_m.report().to_dict()["results"]
    assert rep["units"] == {"output": "mm", "kinect_input": "mm", "laser_input": "mm"}
    assert "t_kinect_laser_mm" not in rep_m and rep_m["units"]["output"] == "m"
    for name in ("t_kinect_laser", "t_ground_kinect"):
        t_m = np.asarray(rep_m[f"{name}_m"])
        np.testing.assert_allclose(rep[f"{name}_m"], t_m, atol=1e-7)
        t_mm = np.asarray(rep[f"{name}_mm"])
        np.testing.assert_allclose(t_mm[:3, :3], t_m[:3, :3], atol=1e-7)
        np.testing.assert_allclose(t_mm[:3, 3], 1000 * t_m[:3, 3], atol=1e-4)


# ---- bad input ------------------------------------------------------------------------------


def test_clouds_that_do_not_overlap_are_not_fused():
    a = simulate.kinect_laser_pair(0)
    b = simulate.kinect_laser_pair(5)  # another scene: other objects elsewhere
    # On the way the window refinement does not converge either, and says so (a warning).
    with warnings.catch_warnings():
        warnings.filterwarnings("ignore", "the window refinement", FusionWarning)
        with pytest.raises(RegistrationError, match="cannot be trusted"):
            fuse(a.kinect, b.laser)
        cfg = FusionConfig().replace(**{"align.on_untrusted": "warn"})
        with pytest.warns(FusionWarning, match="cannot be trusted"):
            res = fuse(a.kinect, b.laser, cfg)
    assert not res.trust.trusted and res.trust.reasons


def test_threshold_that_selects_nothing():
    pair, res, _ = _run(0)
    cfg = res.config.replace(**{"fine.threshold_m": 0.5})
    with pytest.raises(InvalidInputError, match=r"fine.threshold_m.*selects no fine region"):
        fuse(pair.kinect, pair.laser, cfg)


def test_mask_that_selects_everything_warns():
    pair, res, _ = _run(0)
    mask = np.ones(pair.kinect.depth.shape, bool)
    with pytest.warns(FusionWarning, match="selects 100%"):
        fuse(pair.kinect, pair.laser, res.config, mask=mask)


def test_threshold_must_be_positive():
    with pytest.raises(InvalidInputError, match=r"fine\.threshold_m"):
        FusionConfig.from_dict({"fine": {"threshold_m": -0.01}})
    with pytest.raises(InvalidInputError, match=r"unknown config key `fine\.treshold_m`"):
        FusionConfig.from_dict({"fine": {"treshold_m": 0.05}})
    with pytest.raises(InvalidInputError, match=r"align\.on_untrusted"):
        FusionConfig.from_dict({"align": {"on_untrusted": "ignore"}})


def test_config_file_round_trip(tmp_path):
    from rangefuse import config

    text = config.dump_toml(FusionConfig())
    assert text.count("\n# ") >= 30  # every key has its comment
    (tmp_path / "c.toml").write_text(text.replace("threshold_m = 0.04", "threshold_m = 0.05"))
    cfg = FusionConfig.load(tmp_path / "c.toml")
    assert cfg.fine.threshold_m == 0.05
    assert cfg.replace(**{"fine.threshold_m": 0.04}) == FusionConfig()


def test_degenerate_inputs():
    rng = np.random.default_rng(0)
    good = rng.normal(size=(100, 3))
    with pytest.raises(InvalidInputError):
        fuse(np.zeros((2, 3)), good)
    with pytest.raises(InvalidInputError):
        fuse(np.ones((100, 3)), good)
    with pytest.raises(InvalidInputError, match="laser"):
        fuse(good, np.full((100, 3), np.nan))


# ---- real laser-stripe data: the Stanford bunny -------------------------------------------


def _kinect_like(points: np.ndarray, rng: np.random.Generator, t_kinect_scan: np.ndarray):
    """A Kinect-like copy of a scan: every 3rd point, noise along the viewing ray growing with
    the square of the range (sigma = 1.43e-3 z^2, Khoshelham & Elberink 2012), moved into a
    Kinect frame 1.2 m from the bunny (so sigma ~ 2 mm)."""
    p = points[::3] @ t_kinect_scan[:3, :3].T + t_kinect_scan[:3, 3]
    r = np.linalg.norm(p, axis=1)
    sigma = 1.43e-3 * p[:, 2] ** 2
    return p * (1 + rng.normal(size=len(p)) * sigma / r)[:, None], p


def test_bunny_fusion_recovers_the_transform_and_improves_the_surface():
    with warnings.catch_warnings():  # plyfile warns on the scans' empty range-grid rows
        warnings.simplefilter("ignore", UserWarning)
        laser, _ = load_bunny("bun000")
        scan45, t_ref_45 = load_bunny("bun045")
    rng = np.random.default_rng(7)
    # The Kinect's camera 1.2 m in front of the bunny, looking at it (z forward), turned a bit.
    c, s = np.cos(0.3), np.sin(0.3)
    t_kinect_45 = np.eye(4)
    # turned 180 degrees about x (looking back at the bunny), then 0.3 rad about y
    t_kinect_45[:3, :3] = np.array([[c, 0, s], [0, 1, 0], [-s, 0, c]]) @ np.diag([1, -1, -1.0])
    t_kinect_45[:3, 3] = [0.02, 0.1, 1.2]
    kinect, clean = _kinect_like(scan45, rng, t_kinect_45)
    t_true = t_kinect_45 @ np.linalg.inv(t_ref_45)  # bun000 (laser) points -> Kinect frame
    cfg = FusionConfig.from_dict(
        {
            "ground": {"method": "camera"},
            "fine": {"method": "all", "cell_m": 0.002, "buffer_m": 0.0},
            "align": {"voxel_sizes_m": [0.01, 0.004, 0.0015], "min_fine_fitness": 0.0,
                      "refine_rounds": 0,  # its one-sided-cell test is for terrain on a grid
                      "max_correspondence_distance_m": 0.003},
            "merge": {"laser_voxel_m": 0.0, "front_tolerance_m": 0.003},
            "surface": {"max_edge_length_m": 0.005},
        }
    )  # fmt: skip
    res = fuse(kinect, laser, cfg)
    deg, dist = transform_error(res.t_kinect_laser, t_true)
    assert deg < 0.2 and dist < 0.5e-3, (deg, dist)
    # Distances to the original (noise-free) scan's surface, as a mesh over its range grid.
    # The surfaces seen from the Kinect: each mesh's front-most height over a 0.5 mm grid in
    # the result's ground frame (up = towards the camera), against the original (noise-free)
    # scan's, where all three have a surface.
    from rangefuse.fusion.accuracy import surface_heights
    from rangefuse.geometry import apply_transform

    g = res.t_ground_kinect
    meshes = {
        "truth": rangefuse.delaunay_2_5d(clean, max_edge_length=0.005),
        "kinect": rangefuse.delaunay_2_5d(kinect, max_edge_length=0.005),
        "fused": res.mesh,
    }
    lo = apply_transform(g, clean)[:, :2].min(axis=0)
    hi = apply_transform(g, clean)[:, :2].max(axis=0)
    shape = (int((hi[1] - lo[1]) / 5e-4) + 1, int((hi[0] - lo[0]) / 5e-4) + 1)
    z = {
        k: surface_heights(apply_transform(g, np.asarray(m.vertices)), np.asarray(m.triangles), lo,
                            5e-4, shape)
        for k, m in meshes.items()
    }  # fmt: skip
    ok = np.isfinite(z["truth"]) & np.isfinite(z["kinect"]) & np.isfinite(z["fused"])
    assert ok.sum() > 10000
    e_k = np.abs(z["kinect"][ok] - z["truth"][ok])
    e_f = np.abs(z["fused"][ok] - z["truth"][ok])
    # Measured: median 0.16 vs 0.87 mm, 90th percentile 1.3 vs 2.2 mm. (The RMS is worse,
    # 4.0 vs 2.1 mm: at the bunny's silhouettes the laser, 45 degrees away, adds surfaces that
    # fold the 2.5D mesh; the report says so.)
    assert np.median(e_f) < np.median(e_k) / 2, (np.median(e_f), np.median(e_k))
    assert np.percentile(e_f, 90) < np.percentile(e_k, 90), (
        np.percentile(e_f, 90), np.percentile(e_k, 90))  # fmt: skip
    assert np.sum(res.source == LASER) > 0.5 * len(res.points)


def test_replace_names_an_unknown_key_or_table():
    with pytest.raises(InvalidInputError, match="unknown config table `alig`"):
        FusionConfig().replace(**{"alig.refine_rounds": 1})
    with pytest.raises(InvalidInputError, match="align.refine_round"):
        FusionConfig().replace(**{"align.refine_round": 1})
    assert FusionConfig().replace(align__refine_rounds=3).align.refine_rounds == 3


def test_ground_grid_index_matches_the_floor_rule(rng):
    # GroundGrid.index (Rust) against the numpy arithmetic it replaced, with and without a
    # transform, and its lookups and counts.
    from rangefuse.geometry import apply_transform
    from rangefuse.ground import GroundGrid

    grid = GroundGrid(np.array([-0.3, -0.2]), 0.005, (80, 120))
    pts = rng.uniform(-0.5, 0.5, size=(20_000, 3))
    t = np.eye(4)
    c, s = np.cos(0.4), np.sin(0.4)
    t[:2, :2] = [[c, -s], [s, c]]
    t[:3, 3] = [0.01, -0.02, 0.3]
    xy = apply_transform(t, pts)[:, :2]
    cell = np.floor((xy - grid.origin) / grid.cell_m).astype(np.int64)
    inside = (cell[:, 0] >= 0) & (cell[:, 0] < 120) & (cell[:, 1] >= 0) & (cell[:, 1] < 80)
    want = np.where(inside, cell[:, 1] * 120 + cell[:, 0], -1)
    got = grid.index(pts, t)
    # a point within rounding of a cell edge may fall either side
    near_edge = np.any(np.abs(np.round((xy - grid.origin) / grid.cell_m) - (xy - grid.origin)
                              / grid.cell_m) < 1e-9, axis=1)  # fmt: skip
    assert np.array_equal(got[~near_edge], want[~near_edge])
    assert 0 < inside.sum() < len(pts)
    assert np.array_equal(grid.index(xy), got)
    img = np.arange(80 * 120).reshape(80, 120) + 1
    assert np.array_equal(grid.lookup(img, got), np.where(got >= 0, got + 1, 0))
    assert grid.count(got).sum() == inside.sum()
    with pytest.raises(InvalidInputError, match="rigid"):
        grid.index(pts, 2 * t)
