"""Pixel rays and ray-plane triangulation."""

from __future__ import annotations

from typing import Tuple

import numpy as np

from ...camera import Intrinsics, as_intrinsics
from .plane import LaserPlane

__all__ = ["pixel_rays", "triangulate"]


def pixel_rays(u: np.ndarray, v: np.ndarray, intrinsics: Intrinsics) -> np.ndarray:
    """Rays ``((x_n, y_n, 1))`` of pixels (u, v) after undistortion, (N, 3) float64."""
    k = as_intrinsics(intrinsics)
    uv = np.column_stack([np.asarray(u, np.float64).ravel(), np.asarray(v, np.float64).ravel()])
    if k.distortion:
        import cv2

        xy = cv2.undistortPoints(uv.reshape(-1, 1, 2), k.matrix, np.asarray(k.distortion))
        xy = xy.reshape(-1, 2)
    else:
        xy = np.column_stack([(uv[:, 0] - k.cx) / k.fx, (uv[:, 1] - k.cy) / k.fy])
    return np.column_stack([xy, np.ones(len(xy))])


def triangulate(
    u: np.ndarray, v: np.ndarray, intrinsics: Intrinsics, plane: LaserPlane
) -> Tuple[np.ndarray, np.ndarray]:
    """Intersect the pixels' rays with the laser plane.

    Parameters
    ----------
    u, v : ndarray, (N,)
        Pixel column and row (sub-pixel).
    intrinsics : Intrinsics
        Of the laser camera (its distortion is undone).
    plane : LaserPlane

    Returns
    -------
    points : ndarray, (N', 3) float64
        Camera frame, metres, in front of the camera.
    keep : ndarray, (N,) bool
        Which pixels gave a point (rays not parallel to the plane, depth > 0).
    """
    r = pixel_rays(u, v, intrinsics)
    nr = r @ plane.normal
    with np.errstate(divide="ignore", invalid="ignore"):
        t = plane.d / nr
    keep = np.isfinite(t) & (np.abs(nr) > 1e-9) & (t > 0)
    return r[keep] * t[keep, None], keep
