"""A time-of-flight camera like the PMD CamCube 2.0: 204 x 204 pixels, radial distance with
near-constant noise and a systematic shift, phase wrapping at the non-ambiguity range.

- Resolution 204 x 204 (the ``CAMCUBE_COLS``/``CAMCUBE_ROWS`` of a ROS ``pmd_camcube``
  driver).
  Field of view 40 x 40 degrees (a datasheet value, not confirmed): fx = fy = 102 / tan(20 deg).
- The camera measures the distance along each pixel's ray (radial), not z; ``depth`` gives z
  through ``Z = r / sqrt(1 + x_n^2 + y_n^2)`` (the ray's angle to the optical axis).
- Noise: Gaussian, ``sigma_m`` (default 1 cm), the same at every distance, and a systematic
  ``offset_m`` (default +2 cm) added to every distance: the co-registration paper's CamCube 2.0
  (its results: a near-constant noise and a systematic range shift); both numbers are assumptions.
- Non-ambiguity range ``c / (2 f_mod)`` (7.49 m at 20 MHz): farther surfaces come back wrapped.
- Amplitude: albedo luminance times the cosine of incidence over the squared distance
  (normalised at 1 m), in [0, 1]; pixels below ``min_amplitude`` are invalid (0).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from .._validate import check_positive
from ..camera import Intrinsics
from ..capture.base import EndOfStream, SensorBase
from ..errors import InvalidInputError, InvalidTypeError
from ._geometry import check_rigid, look_down_pose, rotate
from .scene import RayScene

__all__ = ["SimulatedToF", "ToFCamera", "ToFFrame"]

SPEED_OF_LIGHT = 299_792_458.0


def _camcube_intrinsics() -> Intrinsics:
    f = 102.0 / math.tan(math.radians(20.0))
    return Intrinsics(f, f, 101.5, 101.5, 204, 204)


@dataclass(frozen=True)
class ToFFrame:
    """One time-of-flight frame.

    Attributes
    ----------
    distance : ndarray, (204, 204) float32
        Radial distance along each pixel's ray, metres; 0 = invalid.
    depth : ndarray, (204, 204) float32
        The same as z-depth (along the optical axis), metres; 0 = invalid.
    amplitude : ndarray, (204, 204) float32
        Active-light amplitude in [0, 1].
    intrinsics : Intrinsics
    t_world_tof : ndarray, (4, 4) float64
        Camera (x right, y down, z forward) into the world, metres.
    truth_distance : ndarray, (204, 204) float32
        Noise-free, unshifted radial distance; 0 where nothing is hit.
    index, timestamp_ns : int
    intensity : ndarray, (204, 204) float32, or None
        Passive intensity (background light: albedo luminance under the room's light, with the
        same Lambertian shading as the Kinect model's RGB, plus noise ``sigma_intensity``), in
        [0, 1]; what the co-registration paper measures control points in.
    """

    distance: np.ndarray
    depth: np.ndarray
    amplitude: np.ndarray
    intrinsics: Intrinsics
    t_world_tof: np.ndarray
    truth_distance: np.ndarray
    index: int = 0
    timestamp_ns: int = 0
    intensity: np.ndarray | None = None

    @property
    def valid(self) -> np.ndarray:
        """``distance > 0``."""
        return self.distance > 0


@dataclass(frozen=True)
class ToFCamera:
    """The time-of-flight model (see the module docstring)."""

    intrinsics: Intrinsics = field(default_factory=_camcube_intrinsics)
    t_world_tof: np.ndarray = field(default_factory=lambda: look_down_pose(1.0))
    sigma_m: float = 0.01
    offset_m: float = 0.02
    modulation_hz: float = 20e6
    min_amplitude: float = 0.02
    frame_rate_hz: float = 25.0
    sigma_intensity: float = 0.01

    def __post_init__(self) -> None:
        if not isinstance(self.intrinsics, Intrinsics):
            raise InvalidTypeError("`intrinsics` must be an Intrinsics")
        object.__setattr__(self, "t_world_tof", check_rigid(self.t_world_tof, "t_world_tof"))
        if not (math.isfinite(self.sigma_m) and self.sigma_m >= 0):
            raise InvalidInputError(f"`sigma_m` must be finite and >= 0, got {self.sigma_m}")
        if not math.isfinite(self.offset_m):
            raise InvalidInputError(f"`offset_m` must be finite, got {self.offset_m}")
        check_positive(self.modulation_hz, "modulation_hz")
        check_positive(self.frame_rate_hz, "frame_rate_hz")
        if not (math.isfinite(self.sigma_intensity) and self.sigma_intensity >= 0):
            raise InvalidInputError(
                f"`sigma_intensity` must be finite and >= 0, got {self.sigma_intensity}"
            )

    @property
    def ambiguity_range_m(self) -> float:
        """``c / (2 f_mod)``, metres."""
        return SPEED_OF_LIGHT / (2.0 * self.modulation_hz)

    def info(self) -> dict[str, Any]:
        """The model's parameters as plain data."""
        return {
            "model": "time-of-flight camera (simulated, CamCube-like)",
            "intrinsics": self.intrinsics.to_dict(),
            "t_world_tof": self.t_world_tof.tolist(),
            "sigma_m": self.sigma_m,
            "offset_m": self.offset_m,
            "modulation_hz": self.modulation_hz,
        }

    def _render(self, scene: RayScene) -> tuple[np.ndarray, ...]:
        if not isinstance(scene, RayScene):
            raise InvalidTypeError(f"`scene` must be a RayScene, got {type(scene).__name__}")
        k = self.intrinsics
        v, u = np.mgrid[0 : k.height, 0 : k.width]
        d_c = np.column_stack(
            [((u - k.cx) / k.fx).ravel(), ((v - k.cy) / k.fy).ravel(), np.ones(u.size)]
        )
        norm = np.linalg.norm(d_c, axis=1)
        d_c /= norm[:, None]
        r, origin = self.t_world_tof[:3, :3], self.t_world_tof[:3, 3]
        d_w = rotate(r, d_c)
        hits = scene.cast_rays(np.broadcast_to(origin, d_w.shape), d_w)
        dist = np.where(np.isfinite(hits.t), hits.t, 0.0)
        p_w = origin + d_w * dist[:, None]
        lum = np.einsum("ij,j->i", scene.albedo(p_w, hits.label), [0.299, 0.587, 0.114]) / 255
        cos_inc = np.clip(-np.einsum("ij,ij->i", hits.normal, d_w), 0.0, 1.0)
        amp = np.where(dist > 0, lum * cos_inc / np.maximum(dist, 1e-3) ** 2, 0.0)
        # Passive intensity: the scene under a fixed light, the Kinect model's shading.
        light = np.array([0.3, 0.2, 1.0]) / np.linalg.norm([0.3, 0.2, 1.0])
        lambert = np.clip(np.einsum("ij,j->i", hits.normal, light), 0.0, 1.0)
        passive = np.where(dist > 0, lum * (0.35 + 0.65 * lambert), 0.0)
        shape = k.height, k.width
        return (
            dist.reshape(shape),
            np.clip(amp, 0, 1).reshape(shape),
            norm.reshape(shape),
            passive.reshape(shape),
        )

    def _sample(self, render, rng: np.random.Generator, index: int) -> ToFFrame:
        dist, amp, norm, passive = render
        meas = dist + self.offset_m + rng.normal(0.0, self.sigma_m, dist.shape)
        meas = np.mod(meas, self.ambiguity_range_m)
        valid = (dist > 0) & (amp >= self.min_amplitude)
        meas = np.where(valid, meas, 0.0)
        return ToFFrame(
            distance=meas.astype(np.float32),
            depth=(meas / norm).astype(np.float32),
            amplitude=amp.astype(np.float32),
            intrinsics=self.intrinsics,
            t_world_tof=self.t_world_tof.copy(),
            truth_distance=dist.astype(np.float32),
            index=index,
            timestamp_ns=round(index * 1e9 / self.frame_rate_hz),
            intensity=np.clip(
                passive + rng.normal(0.0, self.sigma_intensity, passive.shape), 0.0, 1.0
            ).astype(np.float32),
        )

    def capture(self, scene: RayScene, seed: int = 0) -> ToFFrame:
        """One frame of ``scene``, deterministic by ``seed``."""
        if isinstance(seed, bool) or not isinstance(seed, (int, np.integer)):
            raise InvalidTypeError(f"`seed` must be an int, got {type(seed).__name__}")
        return self._sample(self._render(scene), np.random.default_rng([int(seed), 0x70F, 0]), 0)


class SimulatedToF(SensorBase):
    """A time-of-flight camera watching a still scene: each :meth:`read` is a new noisy frame
    (frame ``i`` uses the generator ``(seed, i)``; frame 0 equals ``ToFCamera.capture``)."""

    name = "simulated-tof"
    kind = "tof"

    def __init__(
        self,
        scene: RayScene,
        model: ToFCamera | None = None,
        *,
        seed: int = 0,
        max_frames: int | None = None,
    ) -> None:
        super().__init__()
        self.scene = scene
        self.model = model if model is not None else ToFCamera()
        self.seed = int(seed)
        self.max_frames = max_frames
        self._render = None
        self._next = 0

    def _open(self) -> None:
        if self._render is None:
            self._render = self.model._render(self.scene)

    def _read(self) -> ToFFrame:
        if self.max_frames is not None and self._next >= self.max_frames:
            raise EndOfStream(f"`{self.name}`: all {self.max_frames} frames read")
        i = self._next
        self._next += 1
        return self.model._sample(self._render, np.random.default_rng([self.seed, 0x70F, i]), i)

    def info(self) -> dict[str, Any]:
        """Model, a fake serial, the calibration."""
        return {
            "model": "ToF (simulated)",
            "serial": f"SIM{self.seed:013d}",
            "calibration": self.model.info(),
        }
