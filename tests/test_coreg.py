"""Co-registration: control points, 3D interpolation, pose against the simulation's truth,
bad input, and the `rangefuse coreg` command."""

from __future__ import annotations

import functools
import json

import numpy as np
import pytest
from conftest import transform_error
from rangefuse import DegenerateInputError, FileFormatError, InvalidInputError, coregister
from rangefuse.coregistration import (
    SIFT_OFFSET_PX,
    CoregConfig,
    estimate_pose,
    interpolate_grid_points,
    match_keypoints,
    read_control_points,
    reprojection_residuals,
)
from rangefuse.simulate import coreg_simulation

MAX_ROTATION_DEG = 0.05
MAX_TRANSLATION_M = 0.002
MAX_REPROJECTION_PX = 0.4


#: The simulated experiments the tests use (seeds differ in room, device pose and noise).
CASES = [("kinect", 0), ("kinect", 1), ("tof", 0), ("tof", 1), ("tof", 2)]


@functools.cache
def simulation(device: str, seed: int):
    """One simulated experiment, built once per test session (test_evaluate reuses them)."""
    return coreg_simulation(seed, device)


@functools.cache
def coregistered(device: str, seed: int):
    sim = simulation(device, seed)
    return coregister(sim.scan, sim.intensity_image(0), sim.intrinsics, seed=seed)


@pytest.fixture(scope="module")
def sims():
    return {k: simulation(*k) for k in CASES}


@pytest.fixture(scope="module")
def results():
    return {k: coregistered(*k) for k in CASES}


@pytest.mark.parametrize("device, seed", CASES)
def test_pose_matches_the_truth(sims, results, device, seed):
    sim, r = sims[(device, seed)], results[(device, seed)]
    rot, trans = transform_error(r.t_device_reference, sim.t_device_reference)
    assert rot < MAX_ROTATION_DEG, (rot, trans)
    assert trans < MAX_TRANSLATION_M, (rot, trans)
    assert r.reprojection_error_px < MAX_REPROJECTION_PX
    # Table 1's numbers: matched >= available >= used, most available ones used.
    assert r.control_points_matched >= r.control_points_available >= r.control_points_used
    assert r.control_points_used >= 100
    assert r.control_points_used >= 0.8 * r.control_points_available


def test_refinement_is_not_worse_than_ransac_alone(sims, results):
    ref = [
        transform_error(r.t_device_reference, sims[k].t_device_reference)
        for k, r in results.items()
    ]
    ran = [transform_error(r.t_device_reference_ransac, sims[k].t_device_reference)
           for k, r in results.items()]  # fmt: skip
    assert np.median([e[1] for e in ref]) < np.median([e[1] for e in ran])
    assert np.median([e[0] for e in ref]) < np.median([e[0] for e in ran])


@pytest.mark.parametrize("key", [("kinect", 0), ("tof", 1)])
def test_half_wrong_matches_are_rejected(sims, results, key):
    sim, r = sims[key], results[key]
    cp = r.control_points
    obj = cp.points_reference[cp.usable]
    img = cp.uv_device[cp.usable]
    rng = np.random.default_rng(7)
    n = obj.shape[0]
    # As many wrong pairs as right ones: 3D points paired with other points' pixels.
    wrong_obj = obj[rng.permutation(n)]
    wrong_img = img[rng.permutation(n)] + rng.normal(0, 30, (n, 2))
    pose = estimate_pose(np.vstack([obj, wrong_obj]), np.vstack([img, wrong_img]), sim.intrinsics)
    rot, trans = transform_error(pose.t_device_reference, sim.t_device_reference)
    assert rot < MAX_ROTATION_DEG and trans < MAX_TRANSLATION_M, (rot, trans)
    assert pose.reprojection_error_px < MAX_REPROJECTION_PX
    # Wrong pairs that happen to fall within the threshold are rare.
    assert pose.inliers[n:].mean() < 0.02
    assert pose.inliers[:n].mean() > 0.85


def hand_points(sim, count: int, seed: int = 3) -> np.ndarray:
    """ "Hand-measured" control points, (count, 4) u_device, v_device, u_reference, v_reference:
    grid positions on flat surfaces, projected with the true pose and measured with 0.3 px error
    in the device image."""
    scan, t, k = sim.scan, sim.t_device_reference, sim.intrinsics
    rng = np.random.default_rng(seed)
    rows, cols = scan.shape
    out = []
    while len(out) < count:
        rr, cc = int(rng.integers(2, rows - 3)), int(rng.integers(2, cols - 3))
        uv_r = np.array([[cc + rng.uniform(0, 1), rr + rng.uniform(0, 1)]])
        p, ok = interpolate_grid_points(scan.xyz, scan.valid, uv_r)
        if not ok[0]:
            continue
        q = p[0] @ t[:3, :3].T + t[:3, 3]
        u, v = k.fx * q[0] / q[2] + k.cx, k.fy * q[1] / q[2] + k.cy
        if q[2] > 0 and 0 <= u < k.width and 0 <= v < k.height:
            out.append([u + rng.normal(0, 0.3), v + rng.normal(0, 0.3), *uv_r[0]])
    return np.array(out)


def write_csv(path, rows: np.ndarray):
    lines = ["u_device, v_device, u_reference, v_reference"]
    lines += [", ".join(f"{v:.3f}" for v in r) for r in rows]
    path.write_text("\n".join(lines) + "\n")
    return path


def test_semi_automatic_control_points_from_csv(sims, tmp_path):
    sim = sims[("tof", 0)]
    t, k = sim.t_device_reference, sim.intrinsics
    csv = write_csv(tmp_path / "points.csv", hand_points(sim, 60))
    uv_d, uv_ref = read_control_points(csv)
    assert uv_d.shape == uv_ref.shape == (60, 2)
    r = coregister(sim.scan, sim.intensity_image(0), k, control_points=csv)
    assert r.control_points.source == "csv"
    rot, trans = transform_error(r.t_device_reference, t)
    assert rot < 0.1 and trans < 0.01, (rot, trans)
    assert r.reprojection_error_px < 0.5


def test_sift_offset_is_what_opencv_reports():
    import cv2

    sift = cv2.SIFT_create()
    y, x = np.mgrid[0:128, 0:128]
    offsets = []
    for (cx, cy), s in zip([(50.3, 60.7), (80.0, 40.0), (33.5, 70.25)] * 2, [3.0] * 3 + [5.0] * 3):
        img = (40 + 180 * np.exp(-((x - cx) ** 2 + (y - cy) ** 2) / (2 * s**2))).astype(np.uint8)
        pts = np.array([kp.pt for kp in sift.detect(img, None)]).reshape(-1, 2)
        assert pts.shape[0] >= 1
        offsets.append(pts[np.argmin(np.linalg.norm(pts - [cx, cy], axis=1))] - [cx, cy])
    assert np.abs(np.mean(offsets, axis=0) - SIFT_OFFSET_PX).max() < 0.05
    # match_keypoints removes it: an image against itself shifted by 3 px gives 3 px.
    rng = np.random.default_rng(0)
    base = cv2.GaussianBlur(rng.uniform(0, 255, (160, 200)), (0, 0), 2.5)
    base = cv2.normalize(base, None, 0, 255, cv2.NORM_MINMAX).astype(np.uint8)
    uv_a, uv_b = match_keypoints(base[:, 3:], base[:, :-3])
    assert uv_a.shape[0] > 20
    np.testing.assert_allclose(np.median(uv_b - uv_a, axis=0), [3.0, 0.0], atol=0.05)


def test_interpolation_is_bilinear_on_a_plane_and_rejects_edges():
    rows, cols = 20, 30
    r, c = np.meshgrid(np.arange(rows), np.arange(cols), indexing="ij")
    xyz = np.stack([c * 0.01, r * 0.01, 2.0 + 0.003 * c + 0.001 * r], axis=2).astype(float)
    valid = np.ones((rows, cols), dtype=bool)
    uv = np.array([[10.25, 5.5], [3.0, 3.0], [0.2, 5.0]])
    p, ok = interpolate_grid_points(xyz, valid, uv)
    assert ok.tolist() == [True, True, False]  # the last one lacks a 4x4 neighbourhood
    np.testing.assert_allclose(p[0], [0.1025, 0.055, 2.0 + 0.003 * 10.25 + 0.001 * 5.5])
    step = xyz.copy()
    step[:, 15:, 2] += 0.5  # a depth edge between columns 14 and 15
    _, ok = interpolate_grid_points(step, valid, np.array([[14.5, 8.0], [8.0, 8.0]]))
    assert ok.tolist() == [False, True]
    holes = valid.copy()
    holes[8, 9] = False
    _, ok = interpolate_grid_points(xyz, holes, np.array([[8.5, 8.5]]))
    assert not ok[0]


# ---- bad input ---------------------------------------------------------------------------


def test_too_few_control_points(sims):
    sim = sims[("tof", 0)]
    obj = np.random.default_rng(0).uniform(1, 3, (5, 3))
    with pytest.raises(DegenerateInputError, match="too few control points: 5 usable"):
        estimate_pose(obj, np.zeros((5, 2)) + [[1, 2]], sim.intrinsics)


def test_control_points_on_a_line(sims):
    sim = sims[("tof", 0)]
    s = np.linspace(0, 1, 20)[:, None]
    obj = np.array([1.0, 2.0, 5.0]) + s * [0.3, -0.1, 0.5]
    img = np.column_stack([20 + 100 * s[:, 0], 30 + 50 * s[:, 0] ** 2])
    with pytest.raises(DegenerateInputError, match="lie on a line"):
        estimate_pose(obj, img, sim.intrinsics)


def test_intrinsics_that_do_not_fit_the_image(sims):
    sim = sims[("tof", 0)]
    img = sim.intensity_image(0)
    with pytest.raises(InvalidInputError, match=r"intrinsics.*\(204, 204\).*\(204, 200\)"):
        coregister(sim.scan, img[:, :200], sim.intrinsics)


def test_bad_control_point_csv(tmp_path):
    p = tmp_path / "p.csv"
    p.write_text("u_device, v_device, u_reference, v_reference\n1, 2, 3, 4\n1, 2, 3\n")
    with pytest.raises(FileFormatError, match=r"p.csv:3: expected 4 finite numbers"):
        read_control_points(p)


def test_residuals_mark_points_behind_the_camera(sims):
    sim = sims[("tof", 0)]
    res = reprojection_residuals(np.array([[0.0, 0.0, -1.0]]), np.zeros((1, 2)), np.eye(4),
                                 sim.intrinsics)  # fmt: skip
    assert np.isinf(res[0])


def test_config_is_validated():
    from rangefuse.config import from_dict

    with pytest.raises(InvalidInputError, match="ratio"):
        from_dict(CoregConfig, {"ratio": 1.5})


# ---- the command line --------------------------------------------------------------------


def test_coreg_and_evaluate_commands_on_simulated_files(tmp_path):
    from rangefuse.cli import main

    out = tmp_path / "coreg"
    assert (
        main(
            [
                "coreg",
                "--simulated",
                "tof",
                "--frames",
                "12",
                "--seed",
                "1",
                "--out",
                str(out),
                "-q",
            ]
        )
        == 0
    )
    rep = json.loads((out / "report.json").read_text())
    res = rep["results"]
    assert rep["command"] == "coreg"
    assert np.asarray(res["t_device_scanner"]).shape == (4, 4)
    assert res["reprojection_error_px"] < MAX_REPROJECTION_PX
    assert res["control_points_available"] >= res["control_points_used"] >= 100
    assert rep["trust"]["trusted"] is True
    assert np.asarray(res["t_device_registered"]).shape == (4, 4)
    # The control points go beside the report, not into it.
    assert (out / "report.json").stat().st_size < 20_000
    table = (out / "control_points.csv").read_text().splitlines()
    assert len(table) == res["control_points_matched"] + 1
    assert res["simulation_error"]["rotation_deg"] < MAX_ROTATION_DEG
    assert res["simulation_error"]["translation_mm"] < 1000 * MAX_TRANSLATION_M
    assert (out / "matches.png").stat().st_size > 10_000 and (out / "residuals.png").exists()
    inp = out / "inputs"
    # The same files through the file interface (the command-line contract).
    out2 = tmp_path / "coreg2"
    args = ["coreg", "--reference", str(inp / "scan.ptx"),
            "--intensity", str(inp / "intensity.png"),
            "--intrinsics", str(inp / "intrinsics.json"), "--out", str(out2), "-q"]  # fmt: skip
    assert main(args) == 0
    t2 = np.asarray(json.loads((out2 / "report.json").read_text())["results"]["t_device_scanner"])
    np.testing.assert_allclose(t2, res["t_device_scanner"], atol=1e-9)
    ev = tmp_path / "eval"
    args = ["evaluate", "--reference", str(inp / "scan.ptx"), "--pose", str(out / "report.json"),
            "--frames", str(inp / "depth"), "--intrinsics", str(inp / "intrinsics.json"),
            "--out", str(ev), "-q"]  # fmt: skip
    assert main(args) == 0
    erep = json.loads((ev / "report.json").read_text())["results"]
    assert erep["frames"] == 12 and erep["valid_pixels"] > 20_000
    assert erep["min_count"] == 11 and erep["surface"] == "mesh"
    assert erep["compared_share_of_device"] > 0.8
    # The ToF model's shift: +2 cm radial, so the reference is about 2 cm nearer.
    assert -0.024 < erep["median_difference_m"] < -0.016
    for name in ("synthetic_depth", "valid_count", "mean_depth", "std_depth", "depth_difference",
                 "density_difference", "density_std"):  # fmt: skip
        assert (ev / f"{name}.png").stat().st_size > 5_000
    assert "depth difference" in (ev / "report.md").read_text()
    assert (ev / "images.npz").exists() and (ev / "curves.npz").exists()
    # Settings that select nothing are an error, and nothing is written.
    bad = tmp_path / "bad"
    assert main(args[:-3] + ["--out", str(bad), "--min-count", "13", "-q"]) == 2
    assert not bad.exists()


def test_coreg_command_untrusted_pose_exits_3_unless_allowed(sims, tmp_path, capsys):
    from rangefuse import write_ptx
    from rangefuse.cli import main
    from rangefuse.io import write_png

    sim = sims[("kinect", 0)]
    inp = tmp_path / "in"
    write_ptx(inp / "scan.ptx", sim.scan)
    write_png(inp / "intensity.png", sim.intensity_image(0))
    (inp / "intrinsics.json").write_text(json.dumps(sim.intrinsics.to_dict()))
    for i in range(3):
        write_png(inp / "depth" / f"f{i}.png", sim.depth_mm(i))
    csv = write_csv(inp / "swapped.csv", hand_points(sim, 60, seed=13)[:, [2, 3, 0, 1]])
    args = ["coreg", "--reference", str(inp / "scan.ptx"),
            "--intensity", str(inp / "intensity.png"),
            "--intrinsics", str(inp / "intrinsics.json"), "--points", str(csv),
            "--depth", str(inp / "depth"), "-q"]  # fmt: skip
    assert main(args + ["--out", str(tmp_path / "a")]) == 3
    assert not (tmp_path / "a").exists()
    assert "rangefuse: error: the pose is not trusted" in capsys.readouterr().err
    import warnings

    with warnings.catch_warnings():
        warnings.simplefilter("always")  # shown by the command, not raised (pytest's "error")
        assert main(args + ["--out", str(tmp_path / "b"), "--allow-untrusted"]) == 0
    assert "rangefuse: warning: the pose is not trusted" in capsys.readouterr().err
    rep = json.loads((tmp_path / "b" / "report.json").read_text())
    assert rep["trust"]["trusted"] is False and rep["trust"]["reasons"]


def test_coreg_command_reports_missing_inputs(tmp_path, capsys):
    from rangefuse.cli import main

    assert main(["coreg", "--out", str(tmp_path)]) == 2
    assert "--reference, --intensity, --intrinsics" in capsys.readouterr().err


# ---- the scan read from a file in any order ---------------------------------------------------


@pytest.mark.parametrize(
    "key, order",
    [
        (("tof", 0), dict(rows_bottom_up=False)),  # each column from the top of the sweep down
        (("tof", 0), dict(rows_bottom_up=True, columns_right_to_left=True)),
        (("kinect", 1), dict(rows_bottom_up=False, transposed=True)),
    ],
)
def test_pose_from_a_ptx_in_any_order(sims, tmp_path, key, order):
    from rangefuse import write_ptx

    sim = sims[key]
    t_reg = np.eye(4)
    t_reg[:3, :3] = [[0.0, -1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 1.0]]
    t_reg[:3, 3] = [12.0, -3.5, 101.25]
    p = write_ptx(tmp_path / "scan.ptx", sim.scan, t_registered_scanner=t_reg, **order)
    r = coregister(p, sim.intensity_image(0), sim.intrinsics, seed=key[1],
                   depth=sim.depth_mm(0))  # fmt: skip
    rot, trans = transform_error(r.t_device_scanner, sim.t_device_reference)
    assert rot < MAX_ROTATION_DEG and trans < MAX_TRANSLATION_M, (rot, trans)
    assert r.reprojection_error_px < MAX_REPROJECTION_PX
    assert r.trust.trusted, r.trust.reasons
    assert r.trust.depth_checked > 20 and r.trust.depth_agreeing_share > 0.9
    # The registered frame's pose: the header's matrix undone.
    np.testing.assert_allclose(r.t_device_registered @ t_reg, r.t_device_scanner, atol=1e-9)
    assert r.results()["scan"]["grid_order"]["from"] == "points"


# ---- the trust check --------------------------------------------------------------------------


def test_csv_with_half_its_points_wrong(sims, tmp_path):
    sim = sims[("kinect", 0)]
    good = hand_points(sim, 40, seed=11)
    rng = np.random.default_rng(12)
    k, (rows, cols) = sim.intrinsics, sim.scan.shape
    wrong = np.column_stack([rng.uniform(0, k.width, 40), rng.uniform(0, k.height, 40),
                             rng.uniform(3, cols - 4, 40),
                             rng.uniform(3, rows - 4, 40)])  # fmt: skip
    csv = write_csv(tmp_path / "half.csv", rng.permutation(np.vstack([good, wrong])))
    r = coregister(sim.scan, sim.intensity_image(0), k, control_points=csv,
                   depth=sim.depth_mm(0))  # fmt: skip
    rot, trans = transform_error(r.t_device_scanner, sim.t_device_reference)
    assert rot < 0.1 and trans < 0.005, (rot, trans)
    assert r.trust.trusted, r.trust.reasons


def test_swapped_csv_columns_are_not_trusted(sims, tmp_path):
    from rangefuse import RegistrationError

    sim = sims[("kinect", 0)]
    pts = hand_points(sim, 60, seed=13)
    csv = write_csv(tmp_path / "swapped.csv", pts[:, [2, 3, 0, 1]])
    with pytest.raises(RegistrationError, match="not trusted"):
        coregister(sim.scan, sim.intensity_image(0), sim.intrinsics, control_points=csv,
                   depth=sim.depth_mm(0))  # fmt: skip
    from rangefuse.coregistration import CoregWarning

    with pytest.warns(CoregWarning, match="not trusted"):
        r = coregister(sim.scan, sim.intensity_image(0), sim.intrinsics, control_points=csv,
                       depth=sim.depth_mm(0), config=CoregConfig(on_untrusted="warn"))  # fmt: skip
    assert not r.trust.trusted and r.report().trust["trusted"] is False


def test_shuffled_pairs_are_not_trusted(sims):
    from rangefuse import RegistrationError

    sim, r = sims[("tof", 1)], coregistered("tof", 1)
    assert r.trust.trusted and r.trust.shuffled_inliers * 3 < r.control_points_used
    cp = r.control_points
    rng = np.random.default_rng(2)
    uv_d = cp.uv_device[rng.permutation(cp.uv_device.shape[0])]
    with pytest.raises((RegistrationError, DegenerateInputError)):
        coregister(sim.scan, sim.intensity_image(0), sim.intrinsics,
                   control_points=(uv_d, cp.uv_reference))  # fmt: skip


def test_pose_uncertainty_is_the_scatter_of_poses_under_pixel_noise():
    from rangefuse import Intrinsics
    from rangefuse.coregistration import pose_uncertainty

    k = Intrinsics(500.0, 500.0, 320.0, 240.0, 640, 480)
    rng = np.random.default_rng(21)
    z = rng.uniform(2.0, 6.0, 60)
    uv = np.column_stack([rng.uniform(0, 640, 60), rng.uniform(0, 480, 60)])
    obj = np.column_stack([(uv[:, 0] - k.cx) / k.fx * z, (uv[:, 1] - k.cy) / k.fy * z, z])
    import cv2

    from rangefuse.geometry import transform_from_rotvec

    errs, stds = [], []
    for _ in range(60):
        noisy = uv + rng.normal(0, 0.5, uv.shape)
        rvec, tvec = cv2.solvePnPRefineLM(
            obj, noisy, k.matrix, None, np.zeros((3, 1)), np.zeros((3, 1))
        )
        t = transform_from_rotvec(rvec, tvec)
        errs.append(transform_error(t, np.eye(4)))
        stds.append(pose_uncertainty(obj, noisy, t, k))
    rot = np.array(errs)[:, 0]
    trans = np.array(errs)[:, 1]
    s_rot, s_trans = np.median(np.array(stds), axis=0)
    # The stated 1-sigma is along the worst axis; the error's norm spans up to three axes.
    assert s_rot <= np.sqrt(np.mean(rot**2)) <= np.sqrt(3) * s_rot * 1.2, (rot, s_rot)
    assert s_trans <= np.sqrt(np.mean(trans**2)) <= np.sqrt(3) * s_trans * 1.2, (trans, s_trans)
