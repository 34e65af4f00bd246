"""The laser's surface fit (a robust moving-least-squares projection) and the Kinect's noise
along its view rays, against ground truth."""

from __future__ import annotations

import numpy as np
import pytest
from rangefuse.errors import InvalidInputError
from rangefuse.fusion.inputs import SensorData
from rangefuse.fusion.kinect_frame import kinect_frame, kinect_sigma, view_geometry
from rangefuse.ground import FineConfig, GroundConfig, fit_ground_plane
from rangefuse.surface_fit import fit_surface


def _step(noise: float, seed: int = 0):
    """A 4 x 4 cm patch sampled every 0.5 mm with a 5 mm step at x = 2 cm, noise along z."""
    rng = np.random.default_rng(seed)
    x, y = np.meshgrid(np.arange(0, 0.04, 0.0005), np.arange(0, 0.04, 0.0005))
    z = np.where(x > 0.02, 0.005, 0.0).ravel()
    p = np.column_stack([x.ravel(), y.ravel(), z + rng.normal(0, noise, x.size)])
    return p, z


def test_fit_reduces_the_noise_and_keeps_the_step():
    p, z = _step(0.0002)
    fit = fit_surface(p, num_threads=2)
    before = np.sqrt(np.mean((p[:, 2] - z) ** 2))
    after = np.sqrt(np.mean((fit.points[:, 2] - z) ** 2))
    assert after < 0.45 * before, (before, after)  # measured 0.20 -> 0.07 mm
    assert np.abs(fit.points[:, 2] - z).max() < 1.5e-3  # nothing pulled across the step
    assert 0.75 * 0.0002 < fit.noise_sigma < 1.25 * 0.0002
    # each point's stated uncertainty matches its actual error (within a factor of 2)
    ratio = np.sqrt(np.mean((fit.points[:, 2] - z) ** 2)) / np.sqrt(np.mean(fit.sigma**2))
    assert 0.5 < ratio < 2.0, ratio
    # the planes are the true ones, to their noise (24 samples 0.2 mm off within 1.4 mm: a few
    # degrees), away from the patch's border and the step
    x, y = p[:, 0], p[:, 1]
    inner = (np.minimum(x, 0.04 - x) > 0.003) & (np.minimum(y, 0.04 - y) > 0.003)
    inner &= np.abs(x - 0.02) > 0.003
    tilt = np.degrees(np.arccos(np.abs(fit.normals[inner, 2])))
    assert np.median(tilt) < 10.0, np.median(tilt)  # measured 6.5 deg


def test_weights_are_sample_counts():
    # a voxel mean of n samples has the noise sigma / sqrt(n): stated noise, stated counts
    p, z = _step(0.0002, seed=1)
    w = np.full(len(p), 4.0)
    a = fit_surface(p, w, noise_sigma=0.0004)
    b = fit_surface(p, noise_sigma=0.0002)
    np.testing.assert_allclose(a.points, b.points, atol=1e-12)
    assert a.noise_sigma == 0.0004


def test_fit_is_the_same_for_any_thread_count():
    p, _ = _step(0.0003, seed=2)
    a, b = fit_surface(p, num_threads=1), fit_surface(p, num_threads=2)
    np.testing.assert_array_equal(a.points, b.points)


@pytest.mark.parametrize(
    "kwargs",
    [{"k": 4}, {"k": 10_000}, {"noise_sigma": -1.0}, {"weights": np.zeros(6400)},
     {"weights": np.ones(3)}, {"iterations": 0}],
)  # fmt: skip
def test_fit_bad_input_is_one_clear_error(kwargs):
    p, _ = _step(0.0002)
    with pytest.raises(InvalidInputError):
        fit_surface(p, **kwargs)


def _kinect_cloud():
    """A camera 1.1 m above flat ground, pitched 15 deg: its points in the camera frame, and the
    same points in a z-up world frame with the ground at z = 0 and the camera above it."""
    fx = 580.0
    u, v = np.meshgrid(np.arange(0, 640, 8), np.arange(0, 480, 8))
    rays = np.column_stack([(u.ravel() - 319.5) / fx, (v.ravel() - 239.5) / fx, np.ones(u.size)])
    a = np.radians(15.0)
    # camera axes in the world: z (optical axis) down and tilted, x along world x
    r_wc = np.array([[1, 0, 0], [0, -np.cos(a), np.sin(a)], [0, -np.sin(a), -np.cos(a)]]).T
    r_wc = r_wc.T
    o = np.array([0.2, -0.1, 1.1])
    d = rays @ r_wc.T
    world = o + d * (-o[2] / d[:, 2])[:, None]
    cam = (world - o) @ r_wc
    return cam, world, o


def test_kinect_noise_uses_range_from_the_sensor_not_height():
    cam, world, o = _kinect_cloud()
    assert np.all(cam[:, 2] > 0.9)  # in front of the camera
    cfg = GroundConfig()
    g_cam, g_world = fit_ground_plane(cam, cfg), fit_ground_plane(world, cfg)
    fine = FineConfig()
    k = 1.43e-3
    f_cam = kinect_frame(SensorData(cam, name="kinect"), g_cam, fine)
    f_world = kinect_frame(SensorData(world, name="kinect"), g_world, fine, origin=o)
    r = np.linalg.norm(cam, axis=1)
    # camera frame: depth = z, range = |p|; the model along the ray k z r
    np.testing.assert_allclose(f_cam.depth_m, cam[:, 2])
    np.testing.assert_allclose(f_cam.range_m, r)
    np.testing.assert_allclose(kinect_sigma(f_cam, k), k * cam[:, 2] * r)
    # the world frame with the sensor stated: the same ranges (the depth through the mean ray,
    # within 2 % of the true optical axis' here), not the points' heights (z ~ 0)
    np.testing.assert_allclose(f_world.range_m, r, rtol=1e-9)
    np.testing.assert_allclose(f_world.depth_m, cam[:, 2], rtol=0.02)
    np.testing.assert_allclose(kinect_sigma(f_world, k), kinect_sigma(f_cam, k), rtol=0.02)
    assert np.all(kinect_sigma(f_world, k) > 1e-3)  # the old model gave k z^2 ~ 0 at z ~ 0
    # a levelled cloud with its origin on the ground and no sensor stated: unknown, not wrong
    f_unknown = kinect_frame(SensorData(world, name="kinect"), g_world, fine)
    assert np.all(np.isnan(kinect_sigma(f_unknown, k)))
    d, rr = view_geometry(world, g_world)
    assert np.isnan(d).all() and np.isnan(rr).all()
