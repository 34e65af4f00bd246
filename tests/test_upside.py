"""The ground's up side from the data (``rangefuse.upside.choose_up``): the relief, a stated
up, a stated sensor position, and a flat world-frame cloud no rule can decide."""

from __future__ import annotations

import numpy as np
import pytest
from rangefuse.errors import InvalidInputError
from rangefuse.upside import choose_up


def _plane_cloud(n: int = 20000, seed: int = 0) -> np.ndarray:
    rng = np.random.default_rng(seed)
    p = np.column_stack([rng.uniform(-1, 1, n), rng.uniform(-1, 1, n), rng.normal(0, 0.001, n)])
    box = (np.abs(p[:, 0] - 0.2) < 0.2) & (np.abs(p[:, 1]) < 0.2)
    p[box, 2] += 0.08  # relief stands up along +z
    return p


def test_relief_decides_the_up_side() -> None:
    p = _plane_cloud()
    up = choose_up(p, np.array([0.0, 0, -1]), 0.0, relief_m=0.02, name="cloud")
    assert up.rule == "relief" and up.flip
    assert up.relief_above > 100 * max(1, up.relief_below)


def test_stated_up_against_the_relief_warns_and_is_kept() -> None:
    p = _plane_cloud()
    up = choose_up(p, np.array([0.0, 0, 1]), 0.0, relief_m=0.02, name="cloud",
                   stated_up=[0, 0, -1])  # fmt: skip
    assert up.rule == "stated up" and up.flip and "below its ground" in up.warning


def test_no_rule_decides_on_a_flat_cloud_in_a_world_frame() -> None:
    p = _plane_cloud()
    p[:, 2] = np.random.default_rng(1).normal(0, 0.001, len(p))
    with pytest.raises(InvalidInputError, match="--up X Y Z"):
        choose_up(p, np.array([0.0, 0, 1]), 0.0, relief_m=0.02, name="Kinect cloud")
    up = choose_up(p, np.array([0.0, 0, 1]), 0.0, relief_m=0.02, name="c", allow_both=True)
    assert up.rule == "both tried"


def test_stated_origin_decides() -> None:
    p = _plane_cloud()
    p[:, 2] = 0.0
    up = choose_up(p, np.array([0.0, 0, 1]), 0.0, relief_m=0.02, name="c",
                   stated_origin=[0, 0, -1.0])  # fmt: skip
    assert up.rule == "stated sensor" and up.flip


def test_the_ground_plane_takes_its_up_side_from_the_settings_and_the_relief() -> None:
    from rangefuse.ground import GroundConfig, fit_ground_plane

    p = _plane_cloud()  # z-up, the origin on the ground: the relief decides
    plane = fit_ground_plane(p, GroundConfig(), strict=True)
    assert plane.up is not None and plane.up.rule == "relief" and plane.normal[2] > 0.99
    # a stated sensor position in mm (the Kinect input's units), below the ground
    below = fit_ground_plane(p, GroundConfig(kinect_origin=[0, 0, -900]), origin_scale=1e-3)
    assert below.up.rule == "stated sensor" and below.normal[2] < -0.99
    assert "below its ground" in below.up.warning  # the relief says otherwise
    with pytest.raises(InvalidInputError, match="3 finite numbers"):
        fit_ground_plane(p, GroundConfig(up=[0, 1]))
    flat = p.copy()
    flat[:, 2] = np.random.default_rng(2).normal(0, 0.001, len(p))
    with pytest.raises(InvalidInputError, match="ground.up"):
        fit_ground_plane(flat, GroundConfig(), strict=True)
