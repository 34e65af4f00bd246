"""rangefuse.icp: the binding contract, bad input, the GIL, properties and the bunny scans."""

from __future__ import annotations

import threading

import numpy as np
import pytest
import rangefuse
from conftest import load_bunny, transform_error
from hypothesis import given, settings
from hypothesis import strategies as st
from rangefuse import InvalidInputError, InvalidTypeError
from rangefuse.registration import IcpHistory, IcpResult
from scipy.spatial.transform import Rotation


def surface(n: int, seed: int, noise: float = 0.0) -> np.ndarray:
    """``n`` random samples of a wavy 2.5D surface over a 1 m x 1 m square (metres)."""
    rng = np.random.default_rng(seed)
    xy = rng.uniform(-0.5, 0.5, (n, 2))
    z = 0.05 * np.sin(6 * xy[:, 0]) * np.cos(5 * xy[:, 1]) + 0.02 * np.sin(
        13 * xy[:, 0] + 7 * xy[:, 1]
    )
    return np.column_stack([xy, z + rng.normal(0.0, noise, n) if noise else z])


def rigid(angle_deg: float, axis, t) -> np.ndarray:
    m = np.eye(4)
    axis = np.asarray(axis, dtype=float)
    m[:3, :3] = Rotation.from_rotvec(
        np.radians(angle_deg) * axis / np.linalg.norm(axis)
    ).as_matrix()
    m[:3, 3] = t
    return m


def apply(t: np.ndarray, p: np.ndarray) -> np.ndarray:
    return p @ t[:3, :3].T + t[:3, 3]


@pytest.fixture(scope="module")
def pair() -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(source, target, t_true): the source is the target seen from a moved sensor."""
    target = surface(5000, 1)
    t_true = rigid(4.0, [0.3, -0.5, 1.0], [0.03, -0.02, 0.01])
    return apply(np.linalg.inv(t_true), target), target, t_true


# --------------------------------------------------------------------------------------------
# the result


@pytest.mark.parametrize("method", ["point_to_plane", "point_to_point"])
def test_result_contract(pair, method):
    source, target, t_true = pair
    r = rangefuse.icp(
        source, target, method=method, max_correspondence_distance=0.2, max_iterations=200
    )
    assert isinstance(r, IcpResult) and isinstance(r.history, IcpHistory)
    assert r.t_target_source.shape == (4, 4) and r.t_target_source.dtype == np.float64
    assert isinstance(r.rmse, float) and isinstance(r.fitness, float)
    assert isinstance(r.iterations, int) and isinstance(r.converged, bool)
    assert r.converged and r.stop_reason == "converged"
    deg, dist = transform_error(r.t_target_source, t_true)
    assert deg < 1e-4 and dist < 1e-6
    assert r.fitness == 1.0 and r.rmse < 1e-6
    h = r.history
    assert len(h) == r.iterations + 1
    for arr, dtype in [(h.rmse, np.float64), (h.fitness, np.float64), (h.level, np.int64)]:
        assert arr.shape == (len(h),) and arr.dtype == dtype
    assert h.num_correspondences.dtype == np.int64
    assert (h.rmse[-1], h.fitness[-1]) == (r.rmse, r.fitness)
    assert np.all(h.level == 0)
    assert "converged=True" in repr(r) and "rmse=" in repr(r)
    assert isinstance(r.conditioning, float) and 1e-3 < r.conditioning <= 1.0
    with pytest.raises(AttributeError):
        r.rmse = 0.0  # frozen


def test_float32_fortran_and_lists_are_converted(pair):
    source, target, _ = pair
    ref = rangefuse.icp(
        source.astype(np.float32).astype(np.float64),
        target,
        max_correspondence_distance=0.2,
    )
    f32 = rangefuse.icp(
        np.asfortranarray(source.astype(np.float32)), target, max_correspondence_distance=0.2
    )
    np.testing.assert_array_equal(f32.t_target_source, ref.t_target_source)
    fortran = rangefuse.icp(
        np.asfortranarray(source), np.asfortranarray(target), max_correspondence_distance=0.2
    )
    base = rangefuse.icp(source, target, max_correspondence_distance=0.2)
    np.testing.assert_array_equal(fortran.t_target_source, base.t_target_source)
    small = rangefuse.icp(source[:50].tolist(), target.tolist(), max_correspondence_distance=0.2)
    assert small.t_target_source.shape == (4, 4)


def test_init_is_used(pair):
    source, target, t_true = pair
    r = rangefuse.icp(
        source, target, max_correspondence_distance=0.2, init=t_true, max_iterations=0
    )
    np.testing.assert_allclose(r.t_target_source, t_true, atol=1e-12)
    assert r.iterations == 0 and not r.converged and r.stop_reason == "max_iterations"
    assert r.rmse < 1e-9


def test_results_do_not_depend_on_num_threads():
    target = surface(40_000, 2, noise=0.001)
    source = apply(
        np.linalg.inv(rigid(3.0, [1, 0, 1], [0.02, 0.01, 0.0])), surface(40_000, 3, 0.001)
    )
    for method in ["point_to_plane", "point_to_point"]:
        kw = dict(
            method=method, max_correspondence_distance=0.1, robust="huber", voxel_sizes=[0.02, 0.01]
        )
        a = rangefuse.icp(source, target, num_threads=1, **kw)
        b = rangefuse.icp(source, target, num_threads=2, **kw)
        np.testing.assert_array_equal(a.t_target_source, b.t_target_source)
        np.testing.assert_array_equal(a.history.rmse, b.history.rmse)


@pytest.mark.parametrize("robust", ["huber", "tukey", ("huber", 0.005), ("tukey", 0.02)])
def test_robust_kernels_recover_the_transform(pair, robust):
    source, target, t_true = pair
    r = rangefuse.icp(
        source, target, max_correspondence_distance=0.2, robust=robust, max_iterations=100
    )
    deg, dist = transform_error(r.t_target_source, t_true)
    assert deg < 1e-3 and dist < 1e-5, (robust, r)


def test_pyramid_history_runs_coarse_to_fine(pair):
    source, target, t_true = pair
    r = rangefuse.icp(
        source, target, max_correspondence_distance=0.02, voxel_sizes=[0.04, 0.02, 0.01]
    )
    levels = r.history.level
    assert levels[0] == 0 and levels[-1] == 2 and np.all(np.diff(levels) >= 0)
    deg, dist = transform_error(r.t_target_source, t_true)
    assert deg < 0.05 and dist < 0.001
    # Explicit per-level distances are accepted too.
    r2 = rangefuse.icp(
        source, target, max_correspondence_distance=[0.2, 0.1, 0.05], voxel_sizes=[0.04, 0.02, 0.01]
    )
    assert transform_error(r2.t_target_source, t_true)[0] < 0.05
    # An empty pyramid is no pyramid.
    r3 = rangefuse.icp(source, target, max_correspondence_distance=0.2, voxel_sizes=[])
    assert np.all(r3.history.level == 0)


def test_given_target_normals_are_used(pair):
    source, target, t_true = pair
    normals = rangefuse.estimate_normals(target, viewpoint=(0, 0, 5))
    r = rangefuse.icp(source, target, max_correspondence_distance=0.2, target_normals=normals)
    assert transform_error(r.t_target_source, t_true)[0] < 1e-4
    # Normals that are all zero give no plane to slide on: no transform is claimed, and the
    # pairs within the gate are there, so the cause is the geometry (degenerate), not them.
    flat = rangefuse.icp(
        source, target, max_correspondence_distance=0.2, target_normals=np.zeros_like(target)
    )
    assert not flat.converged and flat.stop_reason == "degenerate"


# --------------------------------------------------------------------------------------------
# runs that cannot continue are results, not errors


@pytest.mark.parametrize("method, needed", [("point_to_plane", 6), ("point_to_point", 3)])
def test_too_few_correspondences_is_reported(pair, method, needed):
    source, target, _ = pair
    r = rangefuse.icp(source + [5.0, 0, 0], target, method=method, max_correspondence_distance=0.05)
    assert not r.converged and r.stop_reason == "too_few_correspondences"
    assert r.fitness == 0.0 and np.isnan(r.rmse) and r.iterations == 0
    assert f"{needed} needed" in r.message
    np.testing.assert_array_equal(r.t_target_source, np.eye(4))


def test_a_plane_slid_along_itself_is_degenerate_not_a_guess():
    g = np.linspace(0, 0.6, 60)
    x, y = np.meshgrid(g, g)
    plane = np.column_stack([x.ravel(), y.ravel(), np.zeros(x.size)])
    r = rangefuse.icp(plane + [0.05, 0.03, 0.0], plane, max_correspondence_distance=0.1)
    assert not r.converged and r.stop_reason == "degenerate"
    assert "rank-deficient" in r.message and r.conditioning <= 1e-6
    np.testing.assert_array_equal(r.t_target_source, np.eye(4))


def test_max_iterations_is_not_converged(pair):
    source, target, _ = pair
    r = rangefuse.icp(
        source, target, method="point_to_point", max_correspondence_distance=0.2, max_iterations=1
    )
    assert r.iterations == 1 and not r.converged and r.stop_reason == "max_iterations"


# --------------------------------------------------------------------------------------------
# bad input: each raises and names the argument

GOOD = surface(200, 4)
NAN_ROW = GOOD.copy()
NAN_ROW[17, 1] = np.nan
INF_ROW = GOOD.copy()
INF_ROW[3, 0] = np.inf
SCALED = np.diag([1.5, 1.0, 1.0, 1.0])
REFLECTION = np.diag([1.0, 1.0, -1.0, 1.0])
BAD_LAST_ROW = np.eye(4)
BAD_LAST_ROW[3, 0] = 0.5
NAN_INIT = np.eye(4)
NAN_INIT[0, 3] = np.nan


@pytest.mark.parametrize(
    "kwargs, exc, name",
    [
        (dict(source=np.zeros((0, 3))), InvalidInputError, "source"),
        (dict(target=np.zeros((0, 3))), InvalidInputError, "target"),
        (dict(source=GOOD[:5]), InvalidInputError, "source"),  # point-to-plane needs 6
        (dict(source=GOOD[:2], method="point_to_point"), InvalidInputError, "source"),
        (dict(target=GOOD[:2]), InvalidInputError, "target"),
        (dict(source=NAN_ROW), InvalidInputError, "source"),
        (dict(target=INF_ROW), InvalidInputError, "target"),
        (dict(source=GOOD[:, :2]), InvalidInputError, "source"),
        (dict(target=GOOD.ravel()), InvalidInputError, "target"),
        (dict(source=GOOD.astype(np.int64)), InvalidTypeError, "source"),
        (dict(target=GOOD.astype(complex)), InvalidTypeError, "target"),
        (dict(max_correspondence_distance=0.0), InvalidInputError, "max_correspondence_distance"),
        (dict(max_correspondence_distance=-1.0), InvalidInputError, "max_correspondence_distance"),
        (
            dict(max_correspondence_distance=np.nan),
            InvalidInputError,
            "max_correspondence_distance",
        ),
        (
            dict(max_correspondence_distance=np.inf),
            InvalidInputError,
            "max_correspondence_distance",
        ),
        (dict(max_correspondence_distance="far"), InvalidTypeError, "max_correspondence_distance"),
        (
            dict(max_correspondence_distance=[0.1, 0.05]),
            InvalidInputError,
            "max_correspondence_distance",
        ),
        (
            dict(max_correspondence_distance=[0.1], voxel_sizes=[0.02, 0.01]),
            InvalidInputError,
            "max_correspondence_distance",
        ),
        (dict(init=SCALED), InvalidInputError, "init"),
        (dict(init=REFLECTION), InvalidInputError, "init"),
        (dict(init=BAD_LAST_ROW), InvalidInputError, "init"),
        (dict(init=NAN_INIT), InvalidInputError, "init"),
        (dict(init=np.eye(3)), InvalidInputError, "init"),
        (dict(init=np.full((4, 4), "a")), InvalidTypeError, "init"),
        (dict(voxel_sizes=[0.01, 0.02]), InvalidInputError, "voxel_sizes"),
        (dict(voxel_sizes=[0.01, 0.01]), InvalidInputError, "voxel_sizes"),
        (dict(voxel_sizes=[0.02, -0.01]), InvalidInputError, "voxel_sizes"),
        (dict(voxel_sizes=[0.0]), InvalidInputError, "voxel_sizes"),
        (dict(voxel_sizes=0.01), InvalidTypeError, "voxel_sizes"),
        (dict(method="point_to_surface"), InvalidInputError, "method"),
        (dict(robust="cauchy"), InvalidInputError, "robust"),
        (dict(robust=("tukey", -1.0)), InvalidInputError, "robust"),
        (dict(robust=("tukey", 0.0)), InvalidInputError, "robust"),
        (dict(robust=3), InvalidTypeError, "robust"),
        (dict(max_iterations=-1), InvalidInputError, "max_iterations"),
        (dict(max_iterations=2.5), InvalidTypeError, "max_iterations"),
        (dict(num_threads=0), InvalidInputError, "num_threads"),
        (dict(num_threads="2"), InvalidTypeError, "num_threads"),
        (dict(target_normals=GOOD[:10]), InvalidInputError, "target_normals"),
        (dict(target_normals=NAN_ROW), InvalidInputError, "target_normals"),
        (dict(relative_rmse=-1e-6), InvalidInputError, "relative_rmse"),
        (dict(relative_rotation=np.nan), InvalidInputError, "relative_rotation"),
        (dict(relative_translation="x"), InvalidTypeError, "relative_translation"),
        (dict(normal_neighbors=2), InvalidInputError, "normal_neighbors"),
    ],
)
def test_bad_input_raises_naming_the_argument(kwargs, exc, name):
    args = dict(source=GOOD, target=GOOD, max_correspondence_distance=0.1)
    args.update(kwargs)
    source, target = args.pop("source"), args.pop("target")
    with pytest.raises(exc, match=name):
        rangefuse.icp(source, target, **args)


def test_bad_input_is_a_value_or_type_error():
    with pytest.raises(ValueError):
        rangefuse.icp(GOOD, GOOD, max_correspondence_distance=-1)
    with pytest.raises(TypeError):
        rangefuse.icp(GOOD.astype(np.int32), GOOD, max_correspondence_distance=0.1)


# --------------------------------------------------------------------------------------------
# the GIL


def test_gil_is_released_during_a_long_icp():
    target = surface(200_000, 5, noise=0.001)
    source = apply(np.linalg.inv(rigid(5.0, [0, 0, 1], [0.03, 0, 0])), surface(200_000, 6, 0.001))
    counter = {"n": 0}
    stop = threading.Event()

    def count() -> None:
        while not stop.is_set():
            counter["n"] += 1

    worker = threading.Thread(target=count)
    worker.start()
    try:
        before = counter["n"]
        r = rangefuse.icp(
            source,
            target,
            method="point_to_point",
            max_correspondence_distance=0.1,
            max_iterations=30,
            relative_rmse=0.0,
            relative_rotation=0.0,
            relative_translation=0.0,
        )
        during = counter["n"] - before
    finally:
        stop.set()
        worker.join()
    assert r.iterations == 30
    # With the GIL held for the whole call, the counting thread could not run at all.
    assert during > 10_000, during


# --------------------------------------------------------------------------------------------
# property: random rigid motions are recovered


@settings(max_examples=25, deadline=None)
@given(
    axis=st.tuples(*[st.floats(-1, 1)] * 3).filter(lambda a: np.linalg.norm(a) > 0.1),
    angle=st.floats(0.0, 10.0),
    t=st.tuples(*[st.floats(-0.05, 0.05)] * 3),
    method=st.sampled_from(["point_to_plane", "point_to_point"]),
)
def test_random_rigid_motions_are_recovered(axis, angle, t, method):
    target = _PROPERTY_TARGET
    t_true = rigid(angle, axis, t)
    # The source: the target from a moved sensor, with 0.5 mm of fresh noise.
    noisy = target + np.random.default_rng(7).normal(0.0, 0.0005, target.shape)
    source = apply(np.linalg.inv(t_true), noisy)
    r = rangefuse.icp(
        source, target, method=method, max_correspondence_distance=0.2, max_iterations=200
    )
    deg, dist = transform_error(r.t_target_source, t_true)
    assert r.converged, r
    assert deg < 0.05 and dist < 0.0005, (deg, dist, r)


_PROPERTY_TARGET = surface(5000, 8)


# --------------------------------------------------------------------------------------------
# real data: the Stanford bunny, bun045 onto bun000 from the identity

BUNNY_SETTINGS = {
    # Plain point-to-plane with a 1 cm gate converges from the identity (34 degrees off).
    "p2plane_1cm": dict(method="point_to_plane", max_correspondence_distance=0.01),
    # A voxel pyramid: faster, and the finest level rejects more of the non-overlap.
    "p2plane_pyramid": dict(
        method="point_to_plane",
        max_correspondence_distance=0.002,
        voxel_sizes=[0.008, 0.004, 0.002, 0.001],
    ),
    "p2p_pyramid": dict(
        method="point_to_point",
        max_correspondence_distance=[0.05, 0.02, 0.01, 0.005, 0.002],
        voxel_sizes=[0.01, 0.005, 0.003, 0.002, 0.001],
        max_iterations=100,
    ),
}


@pytest.mark.filterwarnings("ignore:loadtxt:UserWarning")  # plyfile on the empty range-grid rows
@pytest.mark.parametrize("name", sorted(BUNNY_SETTINGS))
def test_bunny_045_onto_000_from_the_identity(name):
    source, t_ref_045 = load_bunny("bun045")
    target, t_ref_000 = load_bunny("bun000")
    np.testing.assert_allclose(t_ref_000, np.eye(4), atol=1e-12)
    r = rangefuse.icp(source, target, **BUNNY_SETTINGS[name])
    deg, dist = transform_error(r.t_target_source, t_ref_045)
    print(f"bunny {name}: {deg:.4f} deg, {dist * 1000:.3f} mm, {r}")
    assert r.converged, r
    assert deg < 0.5 and dist < 0.001, (deg, dist)
