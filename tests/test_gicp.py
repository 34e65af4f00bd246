"""Generalised ICP on small_gicp's lidar pair and on a known motion; the thread cap."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

import rangefuse
from rangefuse import io as rio

from conftest import transform_error

SHARED = Path(__file__).resolve().parents[2] / "shared" / "data"
LIDAR = SHARED / "small-gicp-lidar-pair"


def wavy(n: int = 60) -> np.ndarray:
    g = np.linspace(-1, 1, n)
    x, y = np.meshgrid(g, g)
    z = 0.1 * np.sin(3 * x) * np.cos(2 * y) + 0.05 * np.sin(5 * x * y)
    return np.column_stack([x.ravel(), y.ravel(), z.ravel()])


def test_gicp_recovers_a_known_motion():
    target = wavy()
    c, s = np.cos(0.03), np.sin(0.03)
    t_true = np.eye(4)
    t_true[:3, :3] = [[c, -s, 0], [s, c, 0], [0, 0, 1]]
    t_true[:3, 3] = [0.02, -0.01, 0.005]
    source = (target - t_true[:3, 3]) @ t_true[:3, :3]
    r = rangefuse.icp(source, target, method="gicp", max_correspondence_distance=0.1)
    assert r.converged, r
    rot, trans = transform_error(r.t_target_source, t_true)
    assert rot < 1e-4 and trans < 1e-6


@pytest.mark.skipif(not LIDAR.exists(), reason="shared data not present")
def test_gicp_on_the_lidar_pair():
    source = rio.read_points(LIDAR / "source.ply").points
    target = rio.read_points(LIDAR / "target.ply").points
    t_true = np.loadtxt(LIDAR / "T_target_source.txt")
    # small_gicp's `align` settings: 0.25 m voxels, covariances from 10 neighbours, 1 m gate.
    r = rangefuse.icp(
        source,
        target,
        method="gicp",
        max_correspondence_distance=1.0,
        voxel_sizes=[0.25],
        normal_neighbors=10,
    )
    rot, trans = transform_error(r.t_target_source, t_true)
    # small_gicp's GICP lands 0.33 deg / 6.9 mm from the truth on this pair: within 1.5x of it.
    assert rot < 1.5 * 0.33 and trans < 1.5 * 6.9e-3, (rot, trans, r)
    p2p = rangefuse.icp(
        source,
        target,
        method="point_to_plane",
        max_correspondence_distance=1.0,
        voxel_sizes=[0.25],
    )
    assert trans < transform_error(p2p.t_target_source, t_true)[1]


def test_num_threads_is_capped_with_a_warning():
    target = wavy(30)
    source = target + [0.01, 0.0, 0.0]
    with pytest.warns(RuntimeWarning, match="num_threads"):
        r = rangefuse.icp(source, target, max_correspondence_distance=0.1, num_threads=10_000)
    one = rangefuse.icp(source, target, max_correspondence_distance=0.1, num_threads=1)
    np.testing.assert_array_equal(r.t_target_source, one.t_target_source)
