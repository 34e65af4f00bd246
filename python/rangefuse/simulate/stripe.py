"""Laser-stripe camera images with known geometry, for the laser line scanner's image chain.

A camera (pinhole, no distortion) and a laser plane fixed to it (camera frame, metres: x right,
y down the image, z forward). For each image column the stripe lies where the column's rays,
intersected with the laser plane, meet the surface: that row is found to 1e-9 px by bisection on
the surface's implicit function, and the 3D point is the ray-plane intersection there. The image
is the stripe's Gaussian profile across rows (``stripe_sigma_px``) **integrated over each
pixel** (so a pixel's value is the light falling on it), times the surface's albedo, on a
background, with Gaussian noise, rounded to 8 bits.

What is not modelled: speckle, occlusion of the stripe by other parts of the surface (the
scenes here are smooth height fields and planes), lens distortion, blooming. Stripe centres are
therefore recoverable to well under 0.1 px; the tests check the extraction and the geometry,
not a speckle-limited real accuracy.

Surfaces are implicit functions ``F(X)`` of camera-frame points, positive on the camera's side:

- :func:`heightfield_surface`: a ground plane at depth ``ground_depth_m`` along the camera's z
  (the camera looks straight down) carrying heights ``h(x, y)`` (metres), the stage having moved
  the camera by ``s`` along +y: ``F = (ground - h(x, y + s)) - z``;
- :func:`plane_surface`: a plane (e.g. a calibration board).

:func:`render_chessboard` draws a chessboard seen at a known pose (a homography of a
high-resolution board, area-averaged) for the laser-plane calibration's image path.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Callable, Optional, Sequence, Tuple

import numpy as np

from ..camera import Intrinsics

if TYPE_CHECKING:
    from ..capture.laser import LaserPlane

__all__ = [
    "StripeImage",
    "StripeRig",
    "demo_heights",
    "heightfield_surface",
    "plane_surface",
    "render_chessboard",
]

Surface = Callable[[np.ndarray], np.ndarray]


def _erf(x: np.ndarray) -> np.ndarray:
    """The error function, Abramowitz and Stegun 7.1.26 (absolute error < 1.5e-7)."""
    x = np.asarray(x, dtype=np.float64)
    s = np.sign(x)
    a = np.abs(x)
    t = 1.0 / (1.0 + 0.3275911 * a)
    poly = t * (
        0.254829592 + t * (-0.284496736 + t * (1.421413741 + t * (-1.453152027 + t * 1.061405429)))
    )
    return s * (1.0 - poly * np.exp(-a * a))


def _default_intrinsics() -> Intrinsics:
    return Intrinsics(800.0, 800.0, 319.5, 239.5, 640, 480)


def heightfield_surface(
    height: Callable[[np.ndarray, np.ndarray], np.ndarray],
    ground_depth_m: float,
    stage_offset_m: float = 0.0,
) -> Surface:
    """A height field under a camera looking straight down (see the module docstring)."""

    def f(x: np.ndarray) -> np.ndarray:
        return (ground_depth_m - height(x[..., 0], x[..., 1] + stage_offset_m)) - x[..., 2]

    return f


def plane_surface(point: Sequence[float], normal: Sequence[float]) -> Surface:
    """A plane through ``point`` with ``normal`` (camera frame), positive on the camera side."""
    p0 = np.asarray(point, dtype=np.float64)
    n = np.asarray(normal, dtype=np.float64)
    n = n / np.linalg.norm(n)
    if n @ (np.zeros(3) - p0) < 0:
        n = -n

    def f(x: np.ndarray) -> np.ndarray:
        return (x - p0) @ n

    return f


def demo_heights(x: np.ndarray, y: np.ndarray) -> np.ndarray:
    """A smooth test relief, metres: a 4 cm Gaussian hill, a 2.5 cm rounded ridge, and a gentle
    tilt (a few mm), over x in [-0.15, 0.15], y in [0, 0.2]."""
    hill = 0.04 * np.exp(-((x - 0.03) ** 2 + (y - 0.07) ** 2) / (2 * 0.025**2))
    # A logistic step (written with tanh: no overflow) on both sides of y = 0.14.
    ridge = 0.0125 * (1 + np.tanh((0.02 - np.abs(y - 0.14)) / 0.008)) * (np.abs(x + 0.04) < 0.08)
    return hill + ridge + 0.01 * x


@dataclass(frozen=True)
class StripeImage:
    """A rendered stripe image and its truth.

    ``image`` (H, W) uint8; ``centre_v`` (W,) float64 the true stripe row per column (NaN: no
    stripe in the column); ``points`` (W, 3) float64 the true camera-frame points (NaN rows
    where no stripe); ``albedo`` (W,) float64 at the stripe.
    """

    image: np.ndarray
    centre_v: np.ndarray
    points: np.ndarray
    albedo: np.ndarray


@dataclass(frozen=True)
class StripeRig:
    """A camera with a laser plane, rendering stripe images.

    Parameters
    ----------
    intrinsics : Intrinsics
        Default 640x480, f = 800 px, no distortion.
    baseline_m : float
        The laser's offset from the camera along -y (default 0.15 m).
    crossing_depth_m : float
        Where the laser plane crosses the optical axis (default 0.5 m); the plane contains the
        camera's x direction, so the stripe runs across the columns.
    stripe_sigma_px, peak, background, noise_sigma
        The stripe's Gaussian width across rows (px), its peak above the background (grey
        levels, for albedo 1), the background level, the pixel noise.
    """

    intrinsics: Intrinsics = field(default_factory=_default_intrinsics)
    baseline_m: float = 0.15
    crossing_depth_m: float = 0.5
    stripe_sigma_px: float = 1.6
    peak: float = 180.0
    background: float = 12.0
    noise_sigma: float = 2.0

    @property
    def plane(self) -> LaserPlane:
        """The laser plane in the camera frame (through (0, -b, 0) and (0, 0, z0), containing x)."""
        from ..capture.laser import LaserPlane

        b, z0 = self.baseline_m, self.crossing_depth_m
        n = np.array([0.0, -z0, b])
        return LaserPlane(n, float(n @ np.array([0.0, 0.0, z0])))

    def _rays(self, u: np.ndarray, v: np.ndarray) -> np.ndarray:
        k = self.intrinsics
        return np.stack([(u - k.cx) / k.fx, (v - k.cy) / k.fy, np.ones_like(u)], axis=-1)

    def stripe_truth(self, surface: Surface) -> Tuple[np.ndarray, np.ndarray]:
        """``(centre_v (W,), points (W, 3))``: the exact stripe row per column and its point."""
        k = self.intrinsics
        plane = self.plane
        u = np.arange(k.width, dtype=np.float64)
        vs = np.arange(-20.0, k.height + 20.0, 0.5)
        uu, vv = np.meshgrid(u, vs)  # (V, W)

        def g(vq: np.ndarray, uq: np.ndarray) -> np.ndarray:
            r = self._rays(uq, vq)
            with np.errstate(divide="ignore", invalid="ignore", over="ignore"):
                nr = r @ plane.normal
                # Rays that miss the plane (behind or parallel) count as "in front".
                t = np.where(nr > 1e-12, plane.d / np.where(nr > 1e-12, nr, 1.0), np.nan)
                out = surface(r * t[..., None])
            return np.where(np.isfinite(out), out, 1.0)

        gv = g(vv, uu)
        sign = np.signbit(gv)
        change = sign[1:] != sign[:-1]
        has = change.any(axis=0)
        first = np.argmax(change, axis=0)
        lo = vs[first].copy()
        hi = vs[first + 1].copy()
        glo = g(lo, u)
        for _ in range(40):
            mid = 0.5 * (lo + hi)
            gm = g(mid, u)
            same = np.signbit(gm) == np.signbit(glo)
            lo = np.where(same, mid, lo)
            glo = np.where(same, gm, glo)
            hi = np.where(same, hi, mid)
        v0 = 0.5 * (lo + hi)
        r = self._rays(u, v0)
        pts = r * (plane.d / (r @ plane.normal))[:, None]
        inside = has & (v0 >= -0.5) & (v0 <= k.height - 0.5)
        return np.where(inside, v0, np.nan), np.where(inside[:, None], pts, np.nan)

    def render(
        self,
        surface: Surface,
        rng: np.random.Generator,
        *,
        albedo: Optional[Callable[[np.ndarray], np.ndarray]] = None,
        base_image: Optional[np.ndarray] = None,
    ) -> StripeImage:
        """One laser-on image of ``surface``.

        ``albedo(points (W, 3)) -> (W,)`` scales the stripe per column (default 1);
        ``base_image`` (H, W) float or uint8 replaces the flat background (e.g. a board).
        """
        erf = _erf
        k = self.intrinsics
        v0, pts = self.stripe_truth(surface)
        alb = np.ones(k.width) if albedo is None else np.asarray(albedo(np.nan_to_num(pts)))
        rows = np.arange(k.height, dtype=np.float64)[:, None]
        s = self.stripe_sigma_px * math.sqrt(2.0)
        c = np.where(np.isfinite(v0), v0, -1e6)[None, :]
        # The Gaussian integrated over each pixel [v - 0.5, v + 0.5], scaled to `peak` at 1.
        prof = 0.5 * (erf((rows + 0.5 - c) / s) - erf((rows - 0.5 - c) / s))
        prof /= erf(0.5 / s)
        base = (
            np.full((k.height, k.width), self.background)
            if base_image is None
            else np.asarray(base_image, dtype=np.float64)
        )
        img = base + self.peak * alb[None, :] * prof
        img = img + rng.normal(0.0, self.noise_sigma, img.shape)
        out = np.clip(np.rint(img), 0, 255).astype(np.uint8)
        return StripeImage(out, v0, pts, alb)


def render_chessboard(
    intrinsics: Intrinsics,
    t_camera_board: np.ndarray,
    pattern_size: Tuple[int, int] = (9, 6),
    square_size_m: float = 0.025,
    *,
    white: float = 200.0,
    black: float = 30.0,
    surround: float = 90.0,
    supersample: int = 3,
) -> Tuple[np.ndarray, Callable[[np.ndarray], np.ndarray]]:
    """A grey image (H, W) float64 of a chessboard at ``t_camera_board`` (4, 4: board points to
    the camera frame, metres), and its albedo function (camera-frame points -> 0..1) for
    :meth:`StripeRig.render`.

    The board has ``pattern_size`` inner corners (so one more square each way) and a white
    margin of one square; the board frame's origin is the first inner corner, as
    :func:`rangefuse.capture.calibration.board_points`.
    """
    import cv2

    cols, rows = pattern_size
    sq = square_size_m
    ppm = 60.0 / sq  # texture pixels per metre: 60 per square
    # Board texture over [-2 sq, (cols + 1) sq] x [-2 sq, (rows + 1) sq] (squares + margin).
    x0, y0 = -2 * sq, -2 * sq
    tw, th = int(round((cols + 3) * sq * ppm)), int(round((rows + 3) * sq * ppm))
    ty, tx = np.mgrid[0:th, 0:tw]
    bx, by = x0 + (tx + 0.5) / ppm, y0 + (ty + 0.5) / ppm
    ix, iy = np.floor(bx / sq + 1), np.floor(by / sq + 1)
    on_squares = (ix >= 0) & (ix <= cols) & (iy >= 0) & (iy <= rows)
    tex = np.where(on_squares & ((ix + iy) % 2 == 0), black, white).astype(np.float32)
    k = intrinsics
    r, t = t_camera_board[:3, :3], t_camera_board[:3, 3]
    # Texture pixel -> board metres -> image: H = K [r1 r2 t] A.
    a = np.array([[1 / ppm, 0, x0 + 0.5 / ppm], [0, 1 / ppm, y0 + 0.5 / ppm], [0, 0, 1]])
    hmat = k.matrix @ np.column_stack([r[:, 0], r[:, 1], t]) @ a
    ss = int(supersample)
    scale = np.diag([ss, ss, 1.0])
    big = cv2.warpPerspective(
        tex, scale @ hmat, (k.width * ss, k.height * ss), flags=cv2.INTER_AREA,
        borderMode=cv2.BORDER_CONSTANT, borderValue=-1.0,
    )  # fmt: skip
    big = np.where(big >= 0, big, surround)
    img = cv2.resize(big, (k.width, k.height), interpolation=cv2.INTER_AREA).astype(np.float64)

    def albedo(points: np.ndarray) -> np.ndarray:
        q = (np.asarray(points) - t) @ r  # camera -> board frame
        jx, jy = np.floor(q[:, 0] / sq + 1), np.floor(q[:, 1] / sq + 1)
        inb = (jx >= 0) & (jx <= cols) & (jy >= 0) & (jy <= rows)
        onb = (q[:, 0] > x0) & (q[:, 0] < x0 + (cols + 3) * sq) & (q[:, 1] > y0)
        onb &= q[:, 1] < y0 + (rows + 3) * sq
        val = np.where(inb & ((jx + jy) % 2 == 0), black, white) / 255.0
        return np.where(onb, val, surround / 255.0)

    return img, albedo
