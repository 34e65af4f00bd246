"""Camera intrinsics: the pinhole model of a depth or colour camera, and its JSON form.

``INTRINSICS.json`` (the co-registration commands read it) holds ``fx``, ``fy``, ``cx``, ``cy``
(pixels), ``width``, ``height`` (pixels) and optionally ``distortion`` (OpenCV's
``k1, k2, p1, p2[, k3, ...]``).
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from .errors import InvalidInputError, InvalidTypeError

__all__ = ["KINECT_V1_DEPTH_INTRINSICS", "KINECT_V1_RGB_INTRINSICS", "Intrinsics"]


def _number(value: Any, name: str) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float, np.integer, np.floating)):
        raise InvalidTypeError(f"`{name}` must be a number, got {type(value).__name__}")
    return float(value)


@dataclass(frozen=True)
class Intrinsics:
    """Pinhole intrinsics of a camera, in pixels, with the image size they belong to.

    Parameters
    ----------
    fx, fy : float
        Focal lengths along image columns (x) and rows (y), pixels; finite and > 0.
    cx, cy : float
        Principal point (column, row), pixels; finite. Pixel centres are at integer coordinates.
    width, height : int
        Image size in pixels, >= 1.
    distortion : tuple of float, optional
        OpenCV distortion coefficients ``(k1, k2, p1, p2[, k3, ...])``; empty for none. They are
        carried with the camera; :func:`rangefuse.depth_to_points` does not apply them (it takes
        the depth image as undistorted).

    Raises
    ------
    InvalidInputError
        A non-finite or non-positive focal length, a non-finite principal point, a size < 1, a
        non-finite distortion coefficient. The message names the field.
    InvalidTypeError
        A field that is not a number.
    """

    fx: float
    fy: float
    cx: float
    cy: float
    width: int
    height: int
    distortion: tuple[float, ...] = field(default=())

    def __post_init__(self) -> None:
        for name in ("fx", "fy"):
            v = _number(getattr(self, name), name)
            if not (math.isfinite(v) and v > 0):
                raise InvalidInputError(f"`intrinsics.{name}` must be finite and > 0, got {v}")
            object.__setattr__(self, name, v)
        for name in ("cx", "cy"):
            v = _number(getattr(self, name), name)
            if not math.isfinite(v):
                raise InvalidInputError(f"`intrinsics.{name}` must be finite, got {v}")
            object.__setattr__(self, name, v)
        for name in ("width", "height"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, (int, np.integer)):
                raise InvalidTypeError(
                    f"`intrinsics.{name}` must be an int, got {type(v).__name__}"
                )
            if v < 1:
                raise InvalidInputError(f"`intrinsics.{name}` must be >= 1, got {v}")
            object.__setattr__(self, name, int(v))
        dist = tuple(_number(d, "distortion") for d in (self.distortion or ()))
        if not all(math.isfinite(d) for d in dist):
            raise InvalidInputError(f"`intrinsics.distortion` must be finite, got {dist}")
        object.__setattr__(self, "distortion", dist)

    @property
    def matrix(self) -> np.ndarray:
        """The camera matrix ``K``, ``(3, 3)`` float64, pixels."""
        return np.array([[self.fx, 0.0, self.cx], [0.0, self.fy, self.cy], [0.0, 0.0, 1.0]])

    @property
    def shape(self) -> tuple[int, int]:
        """The image shape ``(height, width)`` as numpy gives it."""
        return (self.height, self.width)

    def to_dict(self) -> dict:
        """The ``INTRINSICS.json`` form: ``fx, fy, cx, cy, width, height`` and ``distortion``."""
        d: dict = {
            "fx": self.fx,
            "fy": self.fy,
            "cx": self.cx,
            "cy": self.cy,
            "width": self.width,
            "height": self.height,
        }
        if self.distortion:
            d["distortion"] = list(self.distortion)
        return d

    @classmethod
    def from_dict(cls, data: Mapping[str, Any]) -> Intrinsics:
        """Read the ``INTRINSICS.json`` form; a missing or unknown key raises.

        Raises
        ------
        InvalidInputError
            A missing key, an unknown key, or a value out of range (named).
        """
        if not isinstance(data, Mapping):
            raise InvalidTypeError(f"`intrinsics` must be a mapping, got {type(data).__name__}")
        required = ("fx", "fy", "cx", "cy", "width", "height")
        missing = [k for k in required if k not in data]
        if missing:
            raise InvalidInputError(f"`intrinsics` lacks the key(s) {missing}")
        unknown = sorted(set(data) - set(required) - {"distortion"})
        if unknown:
            raise InvalidInputError(f"`intrinsics` has unknown key(s) {unknown}")
        dist = data.get("distortion") or ()
        if isinstance(dist, (str, bytes)) or not hasattr(dist, "__iter__"):
            raise InvalidTypeError("`intrinsics.distortion` must be a list of numbers")
        return cls(*(data[k] for k in required), distortion=tuple(dist))

    def scaled(self, factor: float) -> Intrinsics:
        """The same camera at ``factor`` times the resolution (e.g. 0.5 for half size)."""
        f = _number(factor, "factor")
        if not (math.isfinite(f) and f > 0):
            raise InvalidInputError(f"`factor` must be finite and > 0, got {factor}")
        # Pixel centres at integers: the centre of the image scales about -0.5.
        return Intrinsics(
            self.fx * f,
            self.fy * f,
            (self.cx + 0.5) * f - 0.5,
            (self.cy + 0.5) * f - 0.5,
            max(1, round(self.width * f)),
            max(1, round(self.height * f)),
            self.distortion,
        )


def as_intrinsics(value: Any, name: str = "intrinsics") -> Intrinsics:
    """An :class:`Intrinsics` from itself or its dict form."""
    if isinstance(value, Intrinsics):
        return value
    if isinstance(value, Mapping):
        return Intrinsics.from_dict(value)
    raise InvalidTypeError(
        f"`{name}` must be an Intrinsics or a dict with fx, fy, cx, cy, width, height; "
        f"got {type(value).__name__}"
    )


#: The depth (IR) camera of one real Kinect v1 at 640x480: RGBDemo's calibration
#: (the rgbdemo/rgbdemo repository, ``data/kinect_calibration.yml``),
#: with its distortion coefficients.
KINECT_V1_DEPTH_INTRINSICS = Intrinsics(
    fx=5.9425464969100040e02,
    fy=5.9248479436384002e02,
    cx=3.3978729959351779e02,
    cy=2.4250301427866111e02,
    width=640,
    height=480,
    distortion=(
        -2.6167161458989197e-01,
        9.9319844495479259e-01,
        -1.0221823575713733e-03,
        5.3621541487535148e-03,
        -1.2966457585622253e00,
    ),
)

#: The RGB camera of the same Kinect v1 (same file).
KINECT_V1_RGB_INTRINSICS = Intrinsics(
    fx=5.3009194943536181e02,
    fy=5.2635860167133876e02,
    cx=3.2821930715948992e02,
    cy=2.6872781351282777e02,
    width=640,
    height=480,
    distortion=(
        2.6172416643533958e-01,
        -8.2104703257074252e-01,
        -1.0637850248230928e-03,
        8.4946289275097779e-04,
        8.9012728224037985e-01,
    ),
)
