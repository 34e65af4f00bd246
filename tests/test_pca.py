"""The principal frame and pca_align: against numpy, equivariance, and the bunny scans."""

from __future__ import annotations

import warnings

import numpy as np
import pytest
import rangefuse
from conftest import load_bunny, quaternion_matrix, transform_error
from hypothesis import given, settings
from hypothesis import strategies as st
from rangefuse import DegenerateInputError, InvalidInputError, InvalidTypeError, PrincipalFrame


def skewed_cloud(n: int, seed: int) -> np.ndarray:
    """Anisotropic (std 3, 2, 1) and skewed along each axis, so the frame is well defined."""
    g = np.random.default_rng(seed).standard_normal((n, 3))
    return g * [3.0, 2.0, 1.0] + 0.3 * g**2 * [1.0, 1.0, 1.0]


def test_frame_matches_numpy_eigh(rng):
    pts = rng.standard_normal((5000, 3)) @ np.array([[3, 0.5, 0], [0, 1.5, 0.2], [0, 0, 0.4]])
    f = rangefuse.principal_frame(pts)
    assert isinstance(f, PrincipalFrame)
    assert f.centroid.shape == (3,) and f.axes.shape == (3, 3) and f.variances.shape == (3,)
    assert f.t_frame_input.shape == (4, 4)
    np.testing.assert_allclose(f.centroid, pts.mean(axis=0), atol=1e-12)
    w, v = np.linalg.eigh(np.cov(pts.T, bias=True))
    np.testing.assert_allclose(f.variances, w[::-1], rtol=1e-10)
    # Same axes up to sign, right-handed, orthonormal.
    np.testing.assert_allclose(np.abs(np.sum(f.axes * v[:, ::-1], axis=0)), 1.0, atol=1e-10)
    assert np.linalg.det(f.axes) == pytest.approx(1.0, abs=1e-12)
    np.testing.assert_allclose(f.axes.T @ f.axes, np.eye(3), atol=1e-12)
    # t_frame_input maps into the frame, where the variances are those of the coordinates.
    framed = pts @ f.t_frame_input[:3, :3].T + f.t_frame_input[:3, 3]
    np.testing.assert_allclose(framed, f.to_frame(pts), atol=1e-10)
    np.testing.assert_allclose(framed.var(axis=0), f.variances, rtol=1e-10)
    np.testing.assert_allclose(framed.mean(axis=0), 0.0, atol=1e-10)


def random_rotation(qx: float, qy: float, qz: float, qw: float) -> np.ndarray:
    return quaternion_matrix(qx, qy, qz, qw)


quaternions = st.tuples(*[st.floats(-1, 1) for _ in range(4)]).filter(
    lambda q: sum(c * c for c in q) > 0.01
)


@settings(max_examples=30, deadline=None)
@given(q=quaternions, t=st.tuples(*[st.floats(-100, 100) for _ in range(3)]))
def test_frame_is_equivariant_under_rotation(q, t):
    pts = skewed_cloud(3000, 1)
    r = random_rotation(*q)
    f = rangefuse.principal_frame(pts)
    g = rangefuse.principal_frame(pts @ r.T + t)
    # The axes rotate with the cloud: the skewness sign convention makes it exact.
    np.testing.assert_allclose(g.axes, r @ f.axes, atol=1e-8)
    np.testing.assert_allclose(g.variances, f.variances, rtol=1e-9)
    np.testing.assert_allclose(g.centroid, r @ f.centroid + t, atol=1e-8)
    # So the framed clouds coincide.
    np.testing.assert_allclose(g.to_frame(pts @ r.T + t), f.to_frame(pts), atol=1e-7)


def test_axes_are_ordered_by_variance_for_an_axis_aligned_box(rng):
    pts = rng.random((20000, 3)) * [1.0, 5.0, 0.2]
    f = rangefuse.principal_frame(pts)
    np.testing.assert_allclose(np.abs(f.axes), [[0, 1, 0], [1, 0, 0], [0, 0, 1]], atol=0.05)
    np.testing.assert_allclose(f.variances, np.array([25, 1, 0.04]) / 12, rtol=0.05)


def bunny_pair(rng: np.random.Generator, angle_deg: float, axis: np.ndarray):
    with warnings.catch_warnings():
        # plyfile's ASCII header parsing calls numpy.loadtxt on an empty list, which warns with
        # numpy 2.x; pytest turns warnings into errors.
        warnings.filterwarnings("ignore", message="loadtxt: input contained no data")
        pts, _ = load_bunny("bun000")
    src = pts[rng.random(len(pts)) < 0.7]
    tgt = pts[rng.random(len(pts)) < 0.7]
    axis = axis / np.linalg.norm(axis)
    half = np.radians(angle_deg) / 2
    r = quaternion_matrix(*(axis * np.sin(half)), np.cos(half))
    t_true = np.eye(4)
    t_true[:3, :3] = r
    t_true[:3, 3] = [0.3, -0.1, 0.05]
    tgt = tgt @ r.T + t_true[:3, 3] + rng.normal(0, 2e-4, tgt.shape)
    return src, tgt, t_true


@pytest.mark.parametrize(
    "angle, axis", [(120, [0.3, 1.0, 0.2]), (170, [1.0, 0.0, 0.0]), (90, [0.0, 0.0, 1.0])]
)
def test_pca_align_recovers_a_large_rotation_of_the_bunny(rng, angle, axis):
    # Two different random 70 % subsets of one scan, one rotated and noisy: PCA alignment
    # must land within a few degrees, close enough for ICP to take over.
    src, tgt, t_true = bunny_pair(rng, angle, np.array(axis))
    t = rangefuse.pca_align(src, tgt)
    assert t.shape == (4, 4) and t.dtype == np.float64
    np.testing.assert_allclose(t[3], [0, 0, 0, 1])
    deg, dist = transform_error(t, t_true)
    assert deg < 3.0, deg
    assert dist < 0.005, dist  # 5 mm on a 15 cm bunny


def test_pca_align_is_exact_for_an_exact_copy():
    pts = skewed_cloud(2000, 3)
    r = quaternion_matrix(0.2, -0.7, 0.4, 0.5)
    t_true = np.eye(4)
    t_true[:3, :3], t_true[:3, 3] = r, [1.0, 2.0, 3.0]
    t = rangefuse.pca_align(pts, pts @ r.T + [1.0, 2.0, 3.0], num_threads=1)
    np.testing.assert_allclose(t, t_true, atol=1e-9)


@pytest.mark.parametrize(
    "points, exc",
    [
        (np.zeros((0, 3)), InvalidInputError),
        (np.zeros((2, 3)), InvalidInputError),
        (np.zeros((5, 4)), InvalidInputError),
        (np.array([[0.0, 0, 0], [1, 1, 1], [np.nan, 0, 0]]), InvalidInputError),
        (np.array([[0.0, 0, 0], [1, 1, 1], [0, -np.inf, 0]]), InvalidInputError),
        (np.zeros((5, 3), dtype=np.int64), InvalidTypeError),
        (np.full((10, 3), 7.0), DegenerateInputError),
    ],
)
def test_bad_points_raise(points, exc):
    with pytest.raises(exc, match="points"):
        rangefuse.principal_frame(points)


def test_pca_align_names_the_bad_argument(rng):
    good = rng.random((50, 3))
    with pytest.raises(DegenerateInputError, match="source"):
        rangefuse.pca_align(np.ones((10, 3)), good)
    with pytest.raises(DegenerateInputError, match="target"):
        rangefuse.pca_align(good, np.ones((10, 3)))
    with pytest.raises(InvalidInputError, match="target"):
        rangefuse.pca_align(good, good[:2])
    with pytest.raises(InvalidInputError, match="source"):
        rangefuse.pca_align(np.vstack([good, [[np.nan, 0, 0]]]), good)
    with pytest.raises(InvalidInputError, match="num_threads"):
        rangefuse.pca_align(good, good, num_threads=0)


def test_transform_points_matches_the_matrix_product_and_checks_rigidity(rng):
    from rangefuse import InvalidInputError, transform_points

    q, _ = np.linalg.qr(rng.normal(size=(3, 3)))
    q *= np.sign(np.linalg.det(q))
    t = np.eye(4)
    t[:3, :3], t[:3, 3] = q, [0.5, -2.0, 3.0]
    p = rng.normal(size=(1000, 3))
    np.testing.assert_allclose(transform_points(t, p), p @ q.T + t[:3, 3], atol=1e-12)
    np.testing.assert_allclose(transform_points(t, p.astype(np.float32)), p @ q.T + t[:3, 3],
                               atol=1e-5)  # fmt: skip
    assert transform_points(t, np.empty((0, 3))).shape == (0, 3)
    bad = t.copy()
    bad[:3, :3] *= 2.0
    with pytest.raises(InvalidInputError, match="t_target_source.*not a rigid"):
        transform_points(bad, p)
    with pytest.raises(InvalidInputError, match="points"):
        transform_points(t, p[:, :2])


def test_large_clouds_transform_in_the_core_like_numpy(rng):
    # geometry.apply_transform hands clouds of >= 50k float64 points to the core's parallel
    # loop; it must agree with numpy (to rounding: the sums associate differently) for C-ordered
    # and strided input, and not depend on the thread count.
    from rangefuse import _core
    from rangefuse.geometry import apply_rotation, apply_transform

    q, _ = np.linalg.qr(rng.normal(size=(3, 3)))
    t = np.eye(4)
    t[:3, :3] = q * np.sign(np.linalg.det(q))
    t[:3, 3] = rng.normal(size=3)
    p = rng.normal(size=(60_000, 3)) * 5.0
    want = apply_rotation(t[:3, :3], p) + t[:3, 3]
    got = apply_transform(t, p)
    np.testing.assert_allclose(got, want, rtol=0, atol=1e-13)
    wide = np.column_stack([p, np.zeros(len(p))])[:, :3]  # not C-contiguous
    assert np.array_equal(apply_transform(t, wide), got)
    assert np.array_equal(_core.apply_transform(p, t, 1), got)
    assert np.array_equal(apply_transform(t, p[:100]), want[:100])  # the numpy path


def test_core_reads_fortran_ordered_arrays_row_by_row():
    # rust-numpy's as_slice also accepts Fortran order (memory column by column): the binding
    # must read such arrays by rows, as numpy indexes them.
    from rangefuse import _core

    p = np.arange(30, dtype=np.float64).reshape(10, 3) * 0.1
    f = np.asfortranarray(p)
    assert np.array_equal(_core.voxel_downsample(f, 100.0)[0], _core.voxel_downsample(p, 100.0)[0])
    np.testing.assert_allclose(_core.voxel_downsample(f, 100.0)[0], [[1.35, 1.45, 1.55]])
    assert np.array_equal(_core.apply_transform(f, np.eye(4)), p)
    d = np.arange(1.0, 13.0).reshape(3, 4)
    a = _core.depth_to_points_f64(np.asfortranarray(d), 1.0, 1.0, 0.0, 0.0)[0]
    assert np.array_equal(a, _core.depth_to_points_f64(d, 1.0, 1.0, 0.0, 0.0)[0])
