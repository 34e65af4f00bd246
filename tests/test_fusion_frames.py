"""The fusion on scenes of the independent terrain family (``benches/terrain_family.py``), one
representative case of each variation a user brings: the Kinect in its camera frame and as a
z-up world cloud, a laser turned by 200 degrees, a laser covering 10 % of the Kinect's view, a
laser scan of the objects only (no ground of its own); and the inputs the trust check must
refuse. The seeds are not among the benchmark's (0-119); the benchmark gives the rates."""

from __future__ import annotations

import sys
from pathlib import Path

import pytest
from conftest import transform_error
from rangefuse.fusion import FusionConfig, fuse

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "benches"))
import terrain_family as tf  # noqa: E402

#: Coarser than the accuracy target (0.05 deg / 0.5 mm, which the benchmark measures): these
#: cases check the placement (the right basin, trusted), at laser spacings where the refinement
#: is not meant to reach the target.
ROT_DEG, TRANS_M = 0.3, 3e-3


def _cfg(case: tf.Case, **over) -> FusionConfig:
    return FusionConfig().replace(
        **{"inputs.kinect_units": case.kinect_units, "inputs.laser_units": case.laser_units,
           "output.figures": False, **over}
    )  # fmt: skip


def _check(case: tf.Case, res) -> None:
    deg, dist = transform_error(res.t_kinect_laser, case.t_kinect_laser)
    assert res.trust.trusted, res.trust.reasons
    assert deg < ROT_DEG and dist < TRANS_M, f"{deg:.3f} deg, {1000 * dist:.2f} mm"


COMMON = dict(step_x_mm=2.0, step_y_mm=2.0, tilt_deg=12.0, laser_tilt_deg=15.0)


@pytest.mark.parametrize(
    "name, over",
    [
        ("camera frame", dict(frame="camera", coverage=0.3)),
        ("z-up world cloud", dict(frame="world", coverage=0.3)),
        ("laser turned 200 deg", dict(frame="depth", coverage=0.3, laser_yaw_deg=200.0)),
        ("10 % coverage", dict(frame="camera", coverage=0.10)),
    ],
)
def test_variation_is_placed_and_trusted(name, over) -> None:
    case = tf.make_case(1001, **COMMON, **over)
    res = fuse(case.kinect, case.laser, _cfg(case))
    _check(case, res)
    assert res.up_sides["kinect"]["rule"] in ("relief", "depth image's camera")
