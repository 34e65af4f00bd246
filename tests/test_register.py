"""Global registration and FPFH: the bunny scans from any start, FPFH's invariance and its
agreement with Open3D, clear errors on clouds that cannot be registered."""

from __future__ import annotations

import numpy as np
import pytest

import rangefuse
from rangefuse.errors import DegenerateInputError, InvalidInputError, RegistrationError

from conftest import load_bunny, rotation_angle_deg


def pose_error(t_est: np.ndarray, t_true: np.ndarray, source: np.ndarray) -> tuple[float, float]:
    """(rotation error in degrees, translation error at the source's centroid in metres): the
    translation of the frames' origins would add the rotation error times the distance of a
    moved scan's origin from its points."""
    c = source.mean(axis=0)
    moved = lambda t: t[:3, :3] @ c + t[:3, 3]  # noqa: E731
    rot = rotation_angle_deg(t_true[:3, :3].T @ t_est[:3, :3])
    return rot, float(np.linalg.norm(moved(t_est) - moved(t_true)))


def random_rotation(rng: np.random.Generator) -> np.ndarray:
    """A rotation drawn uniformly (a normalised Gaussian quaternion)."""
    q = rng.normal(size=4)
    x, y, z, w = q / np.linalg.norm(q)
    return np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
            [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
            [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
        ]
    )


@pytest.fixture(scope="module")
def bunny() -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """bun045 (source), bun000 (target) and the true t_target_source."""
    src, t_ref_src = load_bunny("bun045")
    tgt, t_ref_tgt = load_bunny("bun000")
    return src, tgt, np.linalg.inv(t_ref_tgt) @ t_ref_src


def test_bunny_from_the_identity(bunny):
    src, tgt, t_true = bunny
    r = rangefuse.register(src, tgt)
    rot, trans = pose_error(r.t_target_source, t_true, src)
    assert rot < 0.5 and trans < 1e-3, (rot, trans, r)
    assert r.global_method == "ransac" and r.hypotheses > 0 and r.inliers >= 8
    assert r.fitness > 0.5 and r.runner_up_fitness < 0.9 * r.coarse_fitness


@pytest.mark.parametrize("seed", [1, 2])
def test_bunny_under_random_rotations(bunny, seed):
    src, tgt, t_true = bunny
    rng = np.random.default_rng(seed)
    move = np.eye(4)
    move[:3, :3] = random_rotation(rng)
    move[:3, 3] = rng.uniform(-0.5, 0.5, 3)
    moved = src @ move[:3, :3].T + move[:3, 3]
    r = rangefuse.register(moved, tgt)
    rot, trans = pose_error(r.t_target_source, t_true @ np.linalg.inv(move), moved)
    assert rot < 0.5 and trans < 1e-3, (seed, rot, trans, r)


def test_results_do_not_depend_on_the_thread_count(bunny):
    src, tgt, _ = bunny
    a = rangefuse.register(src, tgt, num_threads=1)
    b = rangefuse.register(src, tgt, num_threads=2)
    assert a.hypotheses == b.hypotheses and a.inliers == b.inliers
    np.testing.assert_allclose(a.t_target_source, b.t_target_source, atol=1e-12)


def test_too_small_clouds_are_an_error(bunny):
    src, tgt, _ = bunny
    with pytest.raises(InvalidInputError, match="source.*at least 30"):
        rangefuse.register(src[:20], tgt)
    with pytest.raises(DegenerateInputError, match="points remain at voxel_size 0.05"):
        rangefuse.register(src, tgt[::1000], voxel_size=0.05)


def test_featureless_clouds_are_an_error(rng):
    g = np.linspace(0.0, 1.0, 60)
    x, y = np.meshgrid(g, g)
    plane = np.column_stack([x.ravel(), y.ravel(), np.zeros(x.size)])
    plane += rng.normal(0, 1e-4, plane.shape)
    with pytest.raises(RegistrationError, match="registration failed"):
        rangefuse.register(plane, plane[::-1] + [0.3, 0.1, 0.0])
    sphere = rng.normal(size=(4000, 3))
    sphere /= np.linalg.norm(sphere, axis=1, keepdims=True)
    with pytest.raises(RegistrationError, match="registration failed"):
        rangefuse.register(sphere, sphere @ random_rotation(rng).T)


def test_bad_arguments_name_themselves(bunny):
    src, tgt, _ = bunny
    with pytest.raises(InvalidInputError, match="voxel_size"):
        rangefuse.register(src, tgt, voxel_size=0.0)
    with pytest.raises(InvalidInputError, match="source_viewpoint"):
        rangefuse.register(src, tgt, source_viewpoint=(0.0, np.nan, 0.0))
    with pytest.raises(InvalidInputError, match="confidence"):
        rangefuse.register(src, tgt, confidence=1.0)


# --- FPFH ---------------------------------------------------------------------------------


@pytest.fixture(scope="module")
def bunny_features_input() -> tuple[np.ndarray, np.ndarray]:
    pts, _ = load_bunny("bun000")
    down = rangefuse.voxel_downsample(pts, 0.004)
    normals = rangefuse.estimate_normals(down, 20, viewpoint=(0.0, 0.0, 1.0))
    return down, normals


def assert_same_descriptors(f: np.ndarray, g: np.ndarray) -> None:
    """Equal but for ties: the scans' points lie on a 0.5 mm grid, so some pairs sit exactly
    on a bin edge or a tie of the Darboux frame, and rounding moves them one bin (at most a
    few units in a block of 100); nine in ten descriptors agree to 0.1, and each is the
    nearest of its counterpart (the typical distance between neighbours' descriptors is 15)."""
    from scipy.spatial import cKDTree

    worst = np.abs(f - g).max(axis=1)
    assert np.percentile(worst, 90) < 0.1, np.percentile(worst, [50, 90, 99])
    assert worst.max() < 10.0, worst.max()
    own = cKDTree(g).query(f)[1] == np.arange(len(f))
    assert own.mean() > 0.99, own.mean()


def test_fpfh_is_invariant_under_rigid_motion(bunny_features_input, rng):
    pts, normals = bunny_features_input
    f = rangefuse.fpfh(pts, normals, 0.0213)
    assert f.shape == (len(pts), 33) and f.dtype == np.float32
    r = random_rotation(rng)
    g = rangefuse.fpfh(pts @ r.T + [1.0, -2.0, 3.0], normals @ r.T, 0.0213)
    assert_same_descriptors(f, g)
    # Each 11-bin block of a point with neighbours sums to 200 (SPFH 100 + neighbours 100).
    has = f.sum(axis=1) > 0
    np.testing.assert_allclose(f[has].reshape(-1, 3, 11).sum(axis=2), 200.0, rtol=1e-4)


def test_fpfh_matches_open3d(bunny_features_input):
    try:
        import open3d as o3d
    except Exception as exc:  # noqa: BLE001 - missing, or missing a system library
        pytest.skip(f"open3d not importable: {exc}")
    pts, normals = bunny_features_input
    pcd = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(pts))
    pcd.normals = o3d.utility.Vector3dVector(normals)
    theirs = np.asarray(
        o3d.pipelines.registration.compute_fpfh_feature(
            pcd, o3d.geometry.KDTreeSearchParamRadius(0.0213)
        ).data
    ).T
    assert_same_descriptors(rangefuse.fpfh(pts, normals, 0.0213), theirs)


def test_fpfh_bad_input():
    p = np.zeros((10, 3))
    with pytest.raises(InvalidInputError, match="normals"):
        rangefuse.fpfh(p, p[:5], 1.0)
    with pytest.raises(InvalidInputError, match="radius"):
        rangefuse.fpfh(p, p, -1.0)
