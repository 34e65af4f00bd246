"""Which side of a cloud's ground plane is up, found from the data or stated.

A plane fit gives the ground's normal up to its sign. The sign decides everything after it:
the elevation of each point, the fine regions (relief above the ground), the levelling of the
clouds for the global registration. Rules, the first that applies decides:

1. a stated up direction (``ground.up``, ``--up X Y Z``): the normal is turned to agree with it;
2. a stated sensor position (``ground.kinect_origin``, ``--kinect-origin X Y Z``): a range
   sensor sees the ground from above, so it lies on the up side;
3. a depth image: its points are in the camera's frame, the camera (the origin) is the sensor;
4. the relief: terrain stands up from its ground (boxes, rocks, plants), while below the ground a
   sensor above it sees nothing (the ground hides it) but the odd hole and noise. The side of the
   plane holding clearly more points beyond ``relief_m`` is up (decisive when it holds at least
   ``RELIEF_MAJORITY`` times the other side's and at least ``RELIEF_MIN_SHARE`` of the cloud);
5. the cloud's origin, when it lies well off the plane (a cloud in its sensor's own frame).

Otherwise the up side cannot be told and the caller is asked to state it. A stated up or
sensor that the relief contradicts (rule 4 decisive the other way) is kept, with a warning.

:func:`rangefuse.ground.fit_ground_plane` calls it for the Kinect cloud (``ground.up``,
``ground.kinect_origin``), and the global registration for the laser scan (the relief alone; both
sides are tried when it is not decisive).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Optional, Tuple

import numpy as np

from .errors import InvalidInputError

#: The relief decides when one side holds at least this many times the other's points beyond
#: the band: a terrain's objects stand on one side, a sensor's noise falls on both.
RELIEF_MAJORITY = 3.0
#: ... and at least this share of the cloud (below it, a few stray points would decide).
RELIEF_MIN_SHARE = 0.002
#: The origin counts as the sensor (rule 5) when it lies this far off the plane, metres: a
#: Kinect reads nothing nearer than 0.4 m, a line scanner's head sits tens of cm up.
ORIGIN_MIN_HEIGHT_M = 0.1


@dataclass(frozen=True)
class UpSide:
    """The up side chosen for one cloud's ground plane.

    Attributes
    ----------
    flip : bool
        Whether the fitted normal had to be turned round.
    rule : str
        Which rule decided: "stated up", "stated sensor", "depth image's camera", "relief",
        "origin as the sensor", or "both tried" (the caller tries both sides).
    relief_above, relief_below : int
        Points beyond the relief band above / below the plane (after the flip).
    warning : str
        Why a stated direction looks wrong ("" when it does not).
    """

    flip: bool
    rule: str
    relief_above: int
    relief_below: int
    warning: str = ""

    def as_dict(self) -> dict:
        return {
            "rule": self.rule,
            "flipped": self.flip,
            "relief_points_above": self.relief_above,
            "relief_points_below": self.relief_below,
            "warning": self.warning,
        }


def relief_votes(
    points: np.ndarray, normal: np.ndarray, d: float, relief_m: float
) -> Tuple[int, int]:
    """Points farther than ``relief_m`` from the plane ``normal . p + d = 0`` on its positive
    and on its negative side (``points`` ``(N, 3)`` metres; at most ~200k evenly spaced)."""
    p = points[:: max(1, len(points) // 200_000)]
    s = p @ normal + d
    scale = len(points) / max(1, len(p))
    return int(round(np.sum(s > relief_m) * scale)), int(round(np.sum(s < -relief_m) * scale))


def _relief_side(above: int, below: int, n: int) -> int:
    """+1 / -1 when the relief decides the positive / negative side, 0 when it cannot."""
    lo = RELIEF_MIN_SHARE * n
    if above >= lo and above >= RELIEF_MAJORITY * below:
        return 1
    if below >= lo and below >= RELIEF_MAJORITY * above:
        return -1
    return 0


def _vector3(value: Sequence[float], option: str) -> np.ndarray:
    try:
        v = np.asarray(value, dtype=np.float64)
    except (TypeError, ValueError):
        v = np.zeros(0)
    if v.shape != (3,) or not np.isfinite(v).all():
        raise InvalidInputError(f"{option} must be 3 finite numbers, got {value!r}")
    return v


def choose_up(
    points: np.ndarray,
    normal: np.ndarray,
    d: float,
    *,
    relief_m: float,
    name: str,
    stated_up: Optional[Sequence[float]] = None,
    stated_origin: Optional[Sequence[float]] = None,
    sensor_at_origin: bool = False,
    origin_may_be_sensor: bool = True,
    allow_both: bool = False,
) -> UpSide:
    """Which side of the plane ``normal . p + d = 0`` (``points``' frame, metres) is up.

    Parameters
    ----------
    points : (N, 3) float64, metres
    normal : (3,) float64
        The fitted unit normal; ``d`` its offset.
    relief_m : float
        Points farther than this from the plane are relief (metres).
    name : str
        The cloud's name, for messages.
    stated_up : (3,) floats, optional
        The up direction in the cloud's frame (any length > 0).
    stated_origin : (3,) floats, optional
        The sensor's position in the cloud's frame, metres.
    sensor_at_origin : bool
        The cloud is in its sensor's frame (a depth image).
    origin_may_be_sensor : bool
        Rule 5 applies (False for a cloud whose frame is known not to be its sensor's).
    allow_both : bool
        When no rule decides, answer ``rule = "both tried"`` (the caller tries both sides)
        instead of raising.

    Raises
    ------
    InvalidInputError
        A stated direction of zero length or on the plane; no rule decides (and not
        ``allow_both``).
    """
    above, below = relief_votes(points, normal, d, relief_m)
    relief = _relief_side(above, below, len(points))

    def result(sign: int, rule: str, warning: str = "") -> UpSide:
        a, b = (above, below) if sign > 0 else (below, above)
        return UpSide(sign < 0, rule, a, b, warning)

    def contradiction(sign: int, what: str) -> str:
        if relief and relief != sign:
            a, b = (above, below) if relief > 0 else (below, above)
            return (
                f"{what} puts the {name}'s relief below its ground: {a} points stand more than "
                f"{relief_m:g} m off the plane on the other side, {b} on the stated one"
            )
        return ""

    if stated_up is not None:
        up = _vector3(stated_up, "`ground.up` (--up)")
        norm = float(np.linalg.norm(up))
        if not (np.isfinite(norm) and norm > 0):
            raise InvalidInputError(f"`ground.up` (--up) must be a non-zero vector, got {up}")
        c = float(normal @ up) / norm
        if abs(c) < 0.5:
            raise InvalidInputError(
                f"`ground.up` (--up) {up.tolist()} is {np.degrees(np.arccos(abs(c))):.0f} deg "
                f"from the {name}'s ground normal: it cannot tell its up side"
            )
        sign = 1 if c > 0 else -1
        return result(sign, "stated up", contradiction(sign, "the stated up (--up)"))
    if stated_origin is not None:
        o = _vector3(stated_origin, "`ground.kinect_origin` (--kinect-origin)")
        h = float(normal @ o + d)
        if not abs(h) > 1e-3:
            raise InvalidInputError(
                f"`ground.kinect_origin` (--kinect-origin) {o.tolist()} lies on the {name}'s "
                "ground plane: a sensor sees the ground from above it"
            )
        sign = 1 if h > 0 else -1
        return result(sign, "stated sensor", contradiction(sign, "the stated sensor position"))
    if sensor_at_origin and abs(d) > 1e-3:
        return result(1 if d > 0 else -1, "depth image's camera")
    if relief:
        return result(relief, "relief")
    if origin_may_be_sensor and abs(d) > ORIGIN_MIN_HEIGHT_M:
        return result(1 if d > 0 else -1, "origin as the sensor")
    if allow_both:
        return result(1, "both tried")
    raise InvalidInputError(
        f"cannot tell which side of the {name}'s ground plane is up: its relief is not "
        f"decisive ({above} vs {below} points more than {relief_m:g} m off the plane) and its "
        "origin lies on the plane (not a sensor's frame); state it with `ground.up` (--up X Y Z) "
        "or `ground.kinect_origin` (--kinect-origin X Y Z)"
    )
