"""Shared fixtures: the bunny scans with their ground truth, and seeded generators."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

DATA = Path(__file__).parent / "data"

#: Real data sets too large or not licensed to ship in tests/data, looked up in a ``shared/data``
#: folder beside the repository's own folder (one folder per data set, each with its SOURCE.md);
#: a test that reads one skips without it.
SHARED_DATA = Path(__file__).resolve().parents[2] / "shared" / "data"
SHARED_DATA_MISSING = "real data set not present (not shipped with rangefuse)"


def needs_shared_data(name: str) -> pytest.MarkDecorator:
    """Skip the test, with one message, unless the real data set ``name`` is present."""
    return pytest.mark.skipif(not (SHARED_DATA / name).exists(), reason=SHARED_DATA_MISSING)


def quaternion_matrix(qx: float, qy: float, qz: float, qw: float) -> np.ndarray:
    """The rotation matrix of the unit quaternion (x, y, z, w)."""
    q = np.array([qx, qy, qz, qw], dtype=float)
    x, y, z, w = q / np.linalg.norm(q)
    return np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
            [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
            [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
        ]
    )


def load_bunny(name: str) -> tuple[np.ndarray, np.ndarray]:
    """Points of scan ``name`` (e.g. "bun045") and its pose ``t_ref_scan`` (4x4, into bun000).

    bun.conf's convention is p_ref = R(q)^T p + t (tests/data/SOURCE.md); test_io checks that
    `read_stanford_conf` follows it.
    """
    from rangefuse import io as rio

    pts = rio.read_points(DATA / f"{name}.ply").points
    return pts, rio.read_stanford_conf(DATA / "bun.conf")[name]


def rotation_angle_deg(r: np.ndarray) -> float:
    """The angle of a 3x3 rotation, in degrees."""
    c = np.clip((np.trace(r) - 1.0) / 2.0, -1.0, 1.0)
    return float(np.degrees(np.arccos(c)))


def transform_error(t_est: np.ndarray, t_true: np.ndarray) -> tuple[float, float]:
    """(rotation error in degrees, translation error in data units) of t_est against t_true."""
    d = np.linalg.inv(t_true) @ t_est
    return rotation_angle_deg(d[:3, :3]), float(np.linalg.norm(d[:3, 3]))


@pytest.fixture
def rng() -> np.random.Generator:
    return np.random.default_rng(12345)
