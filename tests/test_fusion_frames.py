"""The fusion on scenes of the independent terrain family (``benches/terrain_family.py``), one
representative case of each variation a user brings: the Kinect in its camera frame and as a
z-up world cloud, a laser turned by 200 degrees, a laser covering 10 % of the Kinect's view; and
the inputs the trust check must refuse (a laser of the objects only, of another scene, of flat
ground only). The seeds are not among the benchmark's (0-119); the benchmark gives the rates."""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
import pytest
from conftest import transform_error
from rangefuse.errors import RegistrationError
from rangefuse.fusion import FusionConfig, FusionWarning, fuse
from rangefuse.ground import GroundConfig, fit_ground_plane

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
    "seed, over",
    [
        # flat ground: the frames' cases place the laser by ICP alone (no window refinement
        # without a depth image), which on seed 1001's rippled ground ends 0.24-0.28 deg /
        # 4.0-4.7 mm off (trusted, in the right basin; the benchmark counts such cases)
        (1002, {"frame": "camera", "coverage": 0.3, "ground": "flat"}),
        (1002, {"frame": "world", "coverage": 0.3, "ground": "flat"}),
        (1001, {"frame": "depth", "coverage": 0.3, "laser_yaw_deg": 200.0}),
        (1002, {"frame": "camera", "coverage": 0.10, "ground": "flat"}),
    ],
    ids=["camera frame", "z-up world cloud", "laser turned 200 deg", "10 % coverage"],
)
def test_variation_is_placed_and_trusted(seed, over) -> None:
    case = tf.make_case(seed, **COMMON, **over)
    if over["frame"] == "world":  # no sensor position: the noise model says it cannot weigh
        with pytest.warns(FusionWarning, match="position is unknown"):
            res = fuse(case.kinect, case.laser, _cfg(case))
    else:
        res = fuse(case.kinect, case.laser, _cfg(case))
    _check(case, res)
    rule = "depth image's camera" if over["frame"] == "depth" else "relief"
    assert res.up_sides["kinect"]["rule"] == rule
    assert res.start.startswith("elevation")


def _laser_m(case: tf.Case) -> np.ndarray:
    pts = case.laser.points if hasattr(case.laser, "points") else case.laser
    return np.asarray(pts, dtype=float) / (1000.0 if case.laser_units == "mm" else 1.0)


def test_laser_of_the_objects_only_is_refused_not_misplaced() -> None:
    # A laser scan of what stands more than 2 cm above the (flat) ground only: no ground of its
    # own to level on. Not placed yet (its plane is a box's top; FPFH + RANSAC finds no match
    # it can vouch for on these 9k points): it must be refused, never trusted.
    case = tf.make_case(1002, ground="flat", frame="depth", coverage=0.3, **COMMON)
    las = _laser_m(case)
    world = tf.apply(case.t_world_input @ case.t_kinect_laser, las)
    plane = fit_ground_plane(world, GroundConfig(), name="laser")
    raised = tf.apply(plane.t_ground_kinect, world)[:, 2] > 0.02
    with pytest.raises(RegistrationError, match="cannot be trusted"):
        fuse(case.kinect, las[raised], _cfg(case, **{"inputs.laser_units": "m"}))


def test_laser_of_another_scene_is_refused_with_what_failed() -> None:
    kin = tf.make_case(1003, frame="camera", coverage=0.3, **COMMON)
    other = tf.make_case(1004, frame="camera", coverage=0.3, **COMMON)
    cfg = _cfg(kin, **{"inputs.laser_units": "m"})
    with pytest.raises(RegistrationError, match="cannot be trusted"):
        fuse(kin.kinect, _laser_m(other), cfg)


def test_laser_of_flat_ground_only_is_refused() -> None:
    # Nothing raised: the laser can slide on the ground; no placement can be vouched for.
    case = tf.make_case(1002, ground="flat", frame="camera", coverage=0.3, **COMMON)
    las = _laser_m(case)
    world = tf.apply(case.t_world_input @ case.t_kinect_laser, las)
    plane = fit_ground_plane(world, GroundConfig(), name="laser")
    flat = np.abs(tf.apply(plane.t_ground_kinect, world)[:, 2]) < 0.01
    with pytest.raises(RegistrationError, match="nothing pins"):
        fuse(case.kinect, las[flat], _cfg(case, **{"inputs.laser_units": "m"}))


def test_up_and_kinect_origin_options_reach_the_config() -> None:
    from rangefuse.cli import build_parser
    from rangefuse.commands.fuse import config_from_args

    base = ["fuse", "--kinect", "k.ply", "--laser", "l.ply", "--out", "o"]
    args = build_parser().parse_args([*base, "--up", "0", "0", "1", "--kinect-origin", "0", "0",
                                      "1100"])  # fmt: skip
    cfg = config_from_args(args)
    assert cfg.ground.up == [0.0, 0.0, 1.0] and cfg.ground.kinect_origin == [0.0, 0.0, 1100.0]
    assert cfg.align.initial == "global"
