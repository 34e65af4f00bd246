"""A Kinect v1 model: raw 11-bit disparity, depth, and a registered RGB image of a scene.

What is modelled, and on what it rests:

- **Camera**: 640x480, the depth (IR) intrinsics of one real Kinect v1 (RGBDemo's calibration, the
  rgbdemo/rgbdemo repository's ``data/kinect_calibration.yml``: fx 594.25, fy 592.48, cx 339.79, cy
  242.50). The lens is simulated without distortion, and the frame's intrinsics say so (no
  distortion coefficients).
- **Disparity <-> depth**: inverse depth linear in the raw value, ``1/z = a*raw + b`` with
  Burrus's fit a = -0.0030711016, b = 3.3309495161 (1/m), the form of Khoshelham and Elberink
  2012 (Sensors 12(2):1437) and of ROS's kinect_calibration/technical, ``z = 8 b f/(doff - kd)``
  (K. Konolige and P. Mihelich, "Technical description of Kinect calibration", ROS wiki).
  Raw values are integers, i.e. 1/8-pixel steps
  of disparity; 2047 means no reading (libfreenect's ``FREENECT_DEPTH_RAW_NO_VALUE``).
- **Noise**: Gaussian on the raw disparity before rounding, sigma 0.5 raw units, so that depth
  noise grows with the square of the depth, ``sigma_z = |a| z^2 sigma_d`` (Khoshelham and
  Elberink's error propagation); 0.5 gives their "about 4 cm at the maximum range" (5 m:
  3.8 cm) and 1.5 mm at 1 m. With the rounding the total is ``|a| z^2 sqrt(0.25 + 1/12)``:
  1.8 mm at 1 m, 7.1 mm at 2 m (:meth:`KinectV1.depth_noise_std`).
- **Lateral smoothing**: the device matches a 9x9 (or 9x7) correlation window (ROS
  kinect_calibration/technical), so its depth is a window average: modelled as the mean of the
  true disparity over a ``correlation_window`` box of valid pixels, which blurs depth edges over
  about 9 pixels (1.5 cm at 1 m). Averaging disparity, not picking one side of an edge, is an
  assumption.
- **Invalid pixels**: shadows of the IR projector (the scene point not visible from the
  projector, ``baseline = 1/(8 |a| fx)`` = 6.85 cm from the same fit; ROS says about 7.5 cm;
  placed at the camera's +x, since seen from the front the emitter is at the end of the bar
  left of the IR camera, per secondary sources: a blog, kinectgva.blogspot.com 2014-04, and
  GPU Pro's "IR transmitter is located at the far side"; so shadows fall left of objects in
  the image), surfaces seen at more than ``max_incidence_deg`` (assumption: 80 deg),
  windows with less than ``min_window_fill`` valid pixels, random dropouts (assumption:
  0.2 %), depths outside [0.4, 5.0] m, and the 8-pixel band on the right that never holds
  data (commonly cited from the ROS page, and not confirmed there).
- **RGB**: the same camera (the colour image is registered to the depth image, as if the
  RGB-to-depth mapping had been applied; the real RGB camera sits 2.5 cm away with other
  intrinsics), sand textured in world coordinates, objects in distinct colours, Lambertian
  shading, a smooth multiplicative bias field (non-uniform lighting, as in the segmentation
  model of Li et al. 2008), and sensor noise.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace
from typing import Any

import numpy as np

from .._validate import check_positive
from ..camera import KINECT_V1_DEPTH_INTRINSICS, Intrinsics
from ..errors import InvalidInputError, InvalidTypeError
from ._geometry import check_rigid, look_down_pose, rotate, transform
from .scene import RayScene

__all__ = [
    "KINECT_RAW_INVALID",
    "KinectFrame",
    "KinectV1",
    "kinect_depth_to_disparity",
    "kinect_disparity_to_depth",
]

#: libfreenect's "no reading" raw value.
KINECT_RAW_INVALID = 2047

#: Burrus's fit of inverse depth against raw disparity: 1/z [1/m] = A * raw + B.
DISPARITY_A = -0.0030711016
DISPARITY_B = 3.3309495161


def kinect_disparity_to_depth(
    raw: np.ndarray, a: float = DISPARITY_A, b: float = DISPARITY_B
) -> np.ndarray:
    """Depth in metres (float64) from raw 11-bit disparity; 0 where raw is 2047 or beyond the
    fit's infinity (``a*raw + b <= 0``)."""
    r = np.asarray(raw, dtype=np.float64)
    inv = a * r + b
    with np.errstate(divide="ignore"):
        z = np.where((inv > 0) & (r < KINECT_RAW_INVALID), 1.0 / np.where(inv > 0, inv, 1.0), 0.0)
    return z


def kinect_depth_to_disparity(
    depth_m: np.ndarray, a: float = DISPARITY_A, b: float = DISPARITY_B
) -> np.ndarray:
    """The continuous raw disparity (float64) of depths in metres (> 0): ``(1/z - b) / a``."""
    z = np.asarray(depth_m, dtype=np.float64)
    return (1.0 / z - b) / a


def frame_rng(seed: int, index: int) -> np.random.Generator:
    """The generator of frame ``index`` of a stream seeded with ``seed``."""
    return np.random.default_rng([seed, 0x4B31, index])


@dataclass(frozen=True)
class KinectFrame:
    """One simulated Kinect v1 frame and its ground truth.

    Attributes
    ----------
    depth : ndarray, (480, 640) float32
        Depth along the optical axis, metres; 0 = invalid.
    raw_disparity : ndarray, (480, 640) uint16
        Raw 11-bit disparity as libfreenect's 11-bit mode gives it; 2047 = invalid.
    rgb : ndarray, (480, 640, 3) uint8
        The colour image, registered to the depth image (same pixels).
    intrinsics : Intrinsics
        Of the depth camera (no distortion in the simulation).
    t_world_kinect : ndarray, (4, 4) float64
        Maps Kinect-frame points (x right, y down, z forward; metres) into the world.
    truth_depth : ndarray, (480, 640) float32
        The exact depth of the surface along each pixel's ray (no noise, smoothing or
        quantisation; also where the sensor has no reading), metres; 0 where the ray misses.
    labels : ndarray, (480, 640) int32
        The object id each pixel sees (0 ground, -1 nothing).
    bias_field : ndarray, (480, 640) float32
        The multiplicative lighting applied to the RGB image (truth for segmentation).
    index : int
        Frame number in a stream (0 for a single capture).
    timestamp_ns : int
        ``index`` at 30 frames per second.
    """

    depth: np.ndarray
    raw_disparity: np.ndarray
    rgb: np.ndarray
    intrinsics: Intrinsics
    t_world_kinect: np.ndarray
    truth_depth: np.ndarray
    labels: np.ndarray
    bias_field: np.ndarray
    index: int = 0
    timestamp_ns: int = 0

    @property
    def valid(self) -> np.ndarray:
        """``depth > 0``, (480, 640) bool."""
        return self.depth > 0

    @property
    def depth_mm(self) -> np.ndarray:
        """:attr:`depth` as a 16-bit image in millimetres (0 = invalid), (480, 640) uint16,
        the form of recorded depth PNGs."""
        return np.rint(self.depth.astype(np.float64) * 1000.0).astype(np.uint16)

    def truth_elevation(self) -> np.ndarray:
        """The true surface's elevation (world z, metres) at each pixel, (480, 640) float64;
        NaN where the ray misses. ``truth_elevation() > 0.04`` is the true fine-region mask in
        the image (the paper's 4 cm criterion)."""
        k = self.intrinsics
        v, u = np.mgrid[0 : k.height, 0 : k.width]
        z = self.truth_depth.astype(np.float64)
        p = np.stack([(u - k.cx) / k.fx * z, (v - k.cy) / k.fy * z, z], axis=-1).reshape(-1, 3)
        elev = transform(self.t_world_kinect, p)[:, 2].reshape(z.shape)
        return np.where(z > 0, elev, np.nan)

    def points(self, *, stride: int = 1) -> np.ndarray:
        """The valid pixels as points in the Kinect frame, (N, 3) float64, metres."""
        return self.points_and_pixels(stride=stride)[0]

    def points_and_pixels(self, *, stride: int = 1) -> tuple[np.ndarray, np.ndarray]:
        """``(points (N, 3) float64 metres, pixels (N, 2) int64 (v, u))`` of valid pixels."""
        from ..depth import depth_to_points

        return depth_to_points(self.depth, self.intrinsics, stride=stride)

    def truth_points(self) -> np.ndarray:
        """Noise-free points of the pixels that have a reading, (N, 3) float64, Kinect frame."""
        from ..depth import depth_to_points

        truth = np.where(self.valid, self.truth_depth, 0).astype(np.float32)
        return depth_to_points(truth, self.intrinsics)[0]

    def points_world(self) -> np.ndarray:
        """:meth:`points` in the world frame, (N, 3) float64, metres."""
        return transform(self.t_world_kinect, self.points())


@dataclass(frozen=True)
class _Render:
    """Everything of a capture that does not change between frames of a still scene."""

    truth_depth: np.ndarray
    labels: np.ndarray
    disparity: np.ndarray  # smoothed continuous raw disparity, float64
    valid: np.ndarray  # geometric validity after the window
    rgb_linear: np.ndarray  # (H, W, 3) float32 0..255, lit, before noise
    bias: np.ndarray


def _bias_field(shape: tuple[int, int], rng: np.random.Generator, contrast: float) -> np.ndarray:
    """A smooth lighting field, exp(contrast * f) with f in [-1, 1]: a linear gradient, a
    spotlight and a slow wave, randomly placed (max/min ratio exp(2 contrast))."""
    h, w = shape
    v, u = np.mgrid[0:h, 0:w]
    un, vn = u / w - 0.5, v / h - 0.5
    ang = rng.uniform(0, 2 * np.pi)
    f = np.cos(ang) * un + np.sin(ang) * vn
    sx, sy = rng.uniform(-0.3, 0.3, 2)
    f = f + 1.2 * np.exp(-((un - sx) ** 2 + (vn - sy) ** 2) / (2 * 0.25**2))
    k = rng.uniform(2, 4)
    f = f + 0.3 * np.cos(2 * np.pi * k * (un * np.sin(ang) - vn * np.cos(ang)))
    f = 2 * (f - f.min()) / max(f.max() - f.min(), 1e-12) - 1
    return np.exp(contrast * f)


@dataclass(frozen=True)
class KinectV1:
    """The Kinect v1 model (see the module's docstring for what each part rests on).

    Parameters
    ----------
    intrinsics : Intrinsics
        The depth camera; default the RGBDemo Kinect's, without distortion.
    t_world_kinect : ndarray (4, 4)
        Pose; default 1.0 m above the origin looking straight down (:func:`look_down_pose`).
    sigma_disparity : float
        Noise of the raw disparity, raw units (1/8 px); default 0.5.
    disparity_a, disparity_b : float
        The inverse-depth fit ``1/z = a*raw + b`` (1/m); default Burrus's.
    correlation_window : int
        Side of the box over which disparity is averaged (odd, >= 1; 1 = no smoothing).
    min_window_fill : float
        Least share of valid pixels in a window for a reading (0-1).
    dropout_rate : float
        Share of pixels dropped at random per frame.
    max_incidence_deg : float
        Surfaces seen more obliquely give no reading.
    invalid_band_px : int
        Width of the band on the right that never holds data (8).
    min_depth_m, max_depth_m : float
        Readings outside are invalid (0.4 m, 5.0 m).
    lighting_contrast : float
        Strength of the RGB bias field: max/min ratio ``exp(2 * contrast)`` (0.6: 3.3).
    rgb_noise : float
        RGB sensor noise, standard deviation in 8-bit steps.
    """

    intrinsics: Intrinsics = field(
        default_factory=lambda: replace(KINECT_V1_DEPTH_INTRINSICS, distortion=())
    )
    t_world_kinect: np.ndarray = field(default_factory=lambda: look_down_pose(1.0))
    sigma_disparity: float = 0.5
    disparity_a: float = DISPARITY_A
    disparity_b: float = DISPARITY_B
    correlation_window: int = 9
    min_window_fill: float = 0.6
    dropout_rate: float = 0.002
    max_incidence_deg: float = 80.0
    invalid_band_px: int = 8
    min_depth_m: float = 0.4
    max_depth_m: float = 5.0
    lighting_contrast: float = 0.6
    rgb_noise: float = 3.0

    def __post_init__(self) -> None:
        if not isinstance(self.intrinsics, Intrinsics):
            raise InvalidTypeError("`intrinsics` must be an Intrinsics")
        object.__setattr__(
            self, "t_world_kinect", check_rigid(self.t_world_kinect, "t_world_kinect")
        )
        if not (math.isfinite(self.sigma_disparity) and self.sigma_disparity >= 0):
            raise InvalidInputError(f"`sigma_disparity` must be >= 0, got {self.sigma_disparity}")
        if not (math.isfinite(self.disparity_a) and self.disparity_a < 0):
            raise InvalidInputError(f"`disparity_a` must be < 0, got {self.disparity_a}")
        check_positive(self.disparity_b, "disparity_b")
        w = self.correlation_window
        if isinstance(w, bool) or not isinstance(w, (int, np.integer)) or w < 1 or w % 2 == 0:
            raise InvalidInputError(f"`correlation_window` must be an odd int >= 1, got {w}")
        for name in ("min_window_fill", "dropout_rate"):
            v = getattr(self, name)
            if not (0.0 <= v <= 1.0):
                raise InvalidInputError(f"`{name}` must be in [0, 1], got {v}")
        if not (0 < self.max_incidence_deg <= 90):
            raise InvalidInputError(
                f"`max_incidence_deg` must be in (0, 90], got {self.max_incidence_deg}"
            )
        if not (0 <= self.invalid_band_px < self.intrinsics.width):
            raise InvalidInputError(
                f"`invalid_band_px` must be in [0, width), got {self.invalid_band_px}"
            )
        check_positive(self.min_depth_m, "min_depth_m")
        if not self.max_depth_m > self.min_depth_m:
            raise InvalidInputError("`max_depth_m` must be > `min_depth_m`")
        if not (math.isfinite(self.lighting_contrast) and self.lighting_contrast >= 0):
            raise InvalidInputError(
                f"`lighting_contrast` must be >= 0, got {self.lighting_contrast}"
            )
        if not (math.isfinite(self.rgb_noise) and self.rgb_noise >= 0):
            raise InvalidInputError(f"`rgb_noise` must be >= 0, got {self.rgb_noise}")

    # --- the model's numbers -------------------------------------------------------------
    @property
    def baseline_m(self) -> float:
        """Projector-camera baseline implied by the fit: ``1 / (8 |a| fx)``, metres."""
        return 1.0 / (8.0 * abs(self.disparity_a) * self.intrinsics.fx)

    def depth_resolution(self, depth_m: float) -> float:
        """Depth step between consecutive raw values at ``depth_m``: ``|a| z^2``, metres."""
        return abs(self.disparity_a) * depth_m**2

    def depth_noise_std(self, depth_m: float, *, quantised: bool = True) -> float:
        """Expected standard deviation of depth at ``depth_m`` on a flat, frontal surface:
        ``|a| z^2 sigma_d`` (Khoshelham and Elberink 2012), with the rounding's 1/12 added to
        the variance when ``quantised``. Metres."""
        var = self.sigma_disparity**2 + (1.0 / 12.0 if quantised else 0.0)
        return abs(self.disparity_a) * depth_m**2 * math.sqrt(var)

    def info(self) -> dict[str, Any]:
        """The model's parameters as plain data (for a Sensor's ``info()``)."""
        return {
            "model": "Kinect v1 (simulated)",
            "intrinsics": self.intrinsics.to_dict(),
            "t_world_kinect": self.t_world_kinect.tolist(),
            "disparity_model": {
                "a": self.disparity_a,
                "b": self.disparity_b,
                "form": "1/z = a*raw + b (z in m)",
            },
            "sigma_disparity": self.sigma_disparity,
            "baseline_m": self.baseline_m,
            "correlation_window": self.correlation_window,
            "invalid_band_px": self.invalid_band_px,
            "depth_range_m": [self.min_depth_m, self.max_depth_m],
        }

    # --- simulation ----------------------------------------------------------------------
    def _render(self, scene: RayScene, seed: int) -> _Render:
        import cv2

        if not isinstance(scene, RayScene):
            raise InvalidTypeError(
                f"`scene` must be a TerrainScene (or another RayScene), got {type(scene).__name__}"
            )
        k = self.intrinsics
        h, w = k.height, k.width
        v, u = np.mgrid[0:h, 0:w]
        # Rays through the pixel centres with z = 1 in the camera frame: t is then the depth.
        d_cam = np.column_stack(
            [((u - k.cx) / k.fx).ravel(), ((v - k.cy) / k.fy).ravel(), np.ones(h * w)]
        )
        r, origin = self.t_world_kinect[:3, :3], self.t_world_kinect[:3, 3]
        d_world = rotate(r, d_cam)
        hits = scene.cast_rays(np.broadcast_to(origin, d_world.shape), d_world)
        hit = np.isfinite(hits.t)
        depth = np.where(hit, hits.t, 0.0)
        p = origin + d_world * depth[:, None]
        # Incidence: the angle between the surface normal and the direction back to the camera.
        to_cam = -d_world / np.linalg.norm(d_world, axis=1, keepdims=True)
        cos_inc = np.einsum("ij,ij->i", hits.normal, to_cam)
        ok = hit & (cos_inc > math.cos(math.radians(self.max_incidence_deg)))
        ok &= (depth >= self.min_depth_m) & (depth <= self.max_depth_m)
        projector = origin + r @ np.array([self.baseline_m, 0.0, 0.0])
        idx = np.flatnonzero(ok)
        ok[idx[scene.occluded(p[idx], hits.normal[idx], projector)]] = False
        ok_img = ok.reshape(h, w)
        disp = np.zeros(h * w)
        disp[ok] = kinect_depth_to_disparity(depth[ok], self.disparity_a, self.disparity_b)
        disp_img = disp.reshape(h, w)
        win = self.correlation_window
        if win > 1:
            m = ok_img.astype(np.float64)
            fill = cv2.blur(m, (win, win), borderType=cv2.BORDER_REPLICATE)
            total = cv2.blur(disp_img * m, (win, win), borderType=cv2.BORDER_REPLICATE)
            valid = ok_img & (fill >= self.min_window_fill - 1e-9)
            disp_img = np.where(valid, total / np.maximum(fill, 1e-12), 0.0)
        else:
            valid = ok_img
        rng = np.random.default_rng([int(seed), 0x5267])
        bias = _bias_field((h, w), rng, self.lighting_contrast)
        rgb = self._shade(scene, p, hits, to_cam).reshape(h, w, 3) * bias[..., None]
        return _Render(
            depth.reshape(h, w).astype(np.float32),
            hits.label.reshape(h, w),
            disp_img,
            valid,
            rgb.astype(np.float32),
            bias.astype(np.float32),
        )

    @staticmethod
    def _shade(scene: RayScene, p: np.ndarray, hits, to_cam: np.ndarray) -> np.ndarray:
        albedo = scene.albedo(p, hits.label)
        light = np.array([0.3, 0.2, 1.0]) / np.linalg.norm([0.3, 0.2, 1.0])
        lambert = np.clip(np.einsum("ij,j->i", hits.normal, light), 0.0, 1.0)
        return albedo * (0.35 + 0.65 * lambert)[:, None]

    def _sample(self, render: _Render, rng: np.random.Generator, index: int = 0) -> KinectFrame:
        h, w = render.valid.shape
        valid = render.valid.copy()
        noisy = render.disparity + rng.normal(0.0, self.sigma_disparity, (h, w))
        raw = np.clip(np.rint(noisy), 0, KINECT_RAW_INVALID - 1)
        if self.dropout_rate > 0:
            valid &= rng.random((h, w)) >= self.dropout_rate
        if self.invalid_band_px:
            valid[:, w - self.invalid_band_px :] = False
        depth = kinect_disparity_to_depth(raw, self.disparity_a, self.disparity_b)
        valid &= (depth >= self.min_depth_m) & (depth <= self.max_depth_m)
        raw_u16 = np.where(valid, raw, KINECT_RAW_INVALID).astype(np.uint16)
        depth_f32 = np.where(valid, depth, 0.0).astype(np.float32)
        rgb = render.rgb_linear
        if self.rgb_noise > 0:
            rgb = rgb + rng.normal(0.0, self.rgb_noise, rgb.shape).astype(np.float32)
        rgb_u8 = np.clip(np.rint(rgb), 0, 255).astype(np.uint8)
        return KinectFrame(
            depth=depth_f32,
            raw_disparity=raw_u16,
            rgb=rgb_u8,
            intrinsics=self.intrinsics,
            t_world_kinect=self.t_world_kinect.copy(),
            truth_depth=render.truth_depth,
            labels=render.labels,
            bias_field=render.bias,
            index=index,
            timestamp_ns=round(index * 1e9 / 30),
        )

    def capture(self, scene: RayScene, seed: int = 0) -> KinectFrame:
        """One frame of ``scene``, deterministic by ``seed`` (noise, dropouts, lighting).

        Returns
        -------
        KinectFrame
        """
        if isinstance(seed, bool) or not isinstance(seed, (int, np.integer)):
            raise InvalidTypeError(f"`seed` must be an int, got {type(seed).__name__}")
        render = self._render(scene, int(seed))
        return self._sample(render, frame_rng(int(seed), 0))


# --- the device's wire formats, for simulated devices (capture.simdevice serves them over USB) ---
def pack_depth_11bit(raw: np.ndarray) -> bytes:
    """Pack raw disparities into the Kinect's 11-bit stream: one big-endian (MSB-first) bit
    stream, row-major, 8 pixels in 11 bytes (640x480 -> 422 400 bytes).

    The layout is libfreenect's (``src/cameras.c``).

    Parameters
    ----------
    raw : ndarray, integer, values 0..2047, size a multiple of 8
    """
    r = np.asarray(raw)
    if r.dtype.kind not in "ui":
        raise InvalidTypeError(f"`raw` must be an integer array, got dtype {r.dtype}")
    if r.size % 8 or (r.size and (r.min() < 0 or r.max() > 2047)):
        raise InvalidInputError("`raw` must hold values 0..2047, a multiple of 8 of them")
    # The 16 bits of each value MSB first; keep the low 11.
    bits = np.unpackbits(r.astype(">u2").reshape(-1, 1).view(np.uint8), axis=1)[:, 5:]
    return np.packbits(bits.ravel()).tobytes()


def unpack_depth_11bit(data: bytes, shape: tuple[int, int] = (480, 640)) -> np.ndarray:
    """The inverse of :func:`pack_depth_11bit`: uint16 values of ``shape``."""
    n = shape[0] * shape[1]
    if len(data) != n * 11 // 8:
        raise InvalidInputError(f"`data` must hold {n * 11 // 8} bytes, got {len(data)}")
    bits = np.unpackbits(np.frombuffer(data, np.uint8)).reshape(n, 11)
    weights = (1 << np.arange(10, -1, -1)).astype(np.uint16)
    return (bits.astype(np.uint16) @ weights).reshape(shape)


def rgb_to_bayer(rgb: np.ndarray) -> np.ndarray:
    """The Kinect's raw colour mosaic of an RGB image: row 0 ``G R G R ...``, row 1
    ``B G B G ...`` (GRBG at the top-left, libfreenect ``src/cameras.c``; OpenCV decodes it
    with ``cv2.COLOR_BayerGB2RGB``, libfreenect's ``src/cameras.c``). Returns (H, W) uint8."""
    a = np.asarray(rgb)
    if a.ndim != 3 or a.shape[2] != 3 or a.dtype != np.uint8:
        raise InvalidInputError(f"`rgb` must be (H, W, 3) uint8, got {a.shape} {a.dtype}")
    out = a[..., 1].copy()  # green on the checkerboard
    out[0::2, 1::2] = a[0::2, 1::2, 0]  # red: even rows, odd columns
    out[1::2, 0::2] = a[1::2, 0::2, 2]  # blue: odd rows, even columns
    return out
