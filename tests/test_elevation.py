"""The yaw and x-y offset between two levelled clouds by elevation images
(``_core.register_elevation``): a known placement recovered, bad arguments refused."""

from __future__ import annotations

import numpy as np
import pytest
from rangefuse import _core


def test_register_elevation_recovers_a_known_yaw_and_offset() -> None:
    g = np.mgrid[0:0.8:0.004, 0:0.6:0.004].reshape(2, -1).T
    z = 0.06 * ((np.abs(g[:, 0] - 0.3) < 0.05) & (np.abs(g[:, 1] - 0.2) < 0.08))
    z += 0.04 * (np.hypot(g[:, 0] - 0.55, g[:, 1] - 0.4) < 0.06)
    fixed = np.column_stack([g, z])
    yaw, t = np.radians(250.0), np.array([0.4, -1.2])
    c, s = np.cos(yaw), np.sin(yaw)
    q = fixed[(fixed[:, 0] > 0.15) & (fixed[:, 0] < 0.7)]
    xy = (q[:, :2] - t) @ np.array([[c, -s], [s, c]])  # R^T (p - t)
    moving = np.column_stack([xy, q[:, 2]])
    h = _core.register_elevation(fixed, moving)
    assert h.shape[1] == 6 and len(h) >= 1
    assert abs(np.degrees(np.angle(np.exp(1j * (h[0, 0] - yaw))))) < 0.3
    # A start for ICP (whose capture range is centimetres): within two of the finest cells.
    assert np.allclose(h[0, 1:3], t, atol=0.01)


def test_register_elevation_refuses_bad_arguments() -> None:
    g = np.mgrid[0:0.4:0.004, 0:0.4:0.004].reshape(2, -1).T
    fixed = np.column_stack([g, 0.05 * (np.hypot(g[:, 0] - 0.2, g[:, 1] - 0.2) < 0.05)])
    with pytest.raises(ValueError, match="coarse_cell"):
        _core.register_elevation(fixed, fixed, coarse_cell=-1.0)
    with pytest.raises(ValueError, match="moving"):
        _core.register_elevation(fixed, np.zeros((2, 3)))
