"""Small rigid-transform helpers for the simulator (4x4 float64, metres)."""

from __future__ import annotations

import numpy as np

from .._validate import as_rigid
from ..geometry import apply_rotation, apply_transform, invert_transform
from ..errors import InvalidInputError


def rigid(rotation: np.ndarray, translation) -> np.ndarray:
    """The 4x4 matrix of ``p -> R p + t``."""
    t = np.eye(4)
    t[:3, :3] = rotation
    t[:3, 3] = translation
    return t


def orthonormalize(rotation: np.ndarray) -> np.ndarray:
    """The rotation nearest to ``rotation`` in the Frobenius norm (polar decomposition, SVD)."""
    u, _, vt = np.linalg.svd(np.asarray(rotation, float))
    r = u @ vt
    if np.linalg.det(r) < 0:
        u[:, -1] *= -1
        r = u @ vt
    return r


def rot_x(angle: float) -> np.ndarray:
    c, s = np.cos(angle), np.sin(angle)
    return np.array([[1, 0, 0], [0, c, -s], [0, s, c]])


def rot_y(angle: float) -> np.ndarray:
    c, s = np.cos(angle), np.sin(angle)
    return np.array([[c, 0, s], [0, 1, 0], [-s, 0, c]])


def rot_z(angle: float) -> np.ndarray:
    c, s = np.cos(angle), np.sin(angle)
    return np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]])


def look_down_pose(
    height_m: float = 1.0,
    *,
    x_m: float = 0.0,
    y_m: float = 0.0,
    yaw_deg: float = 0.0,
    tilt_deg: float = 0.0,
) -> np.ndarray:
    """``t_world_camera`` of a camera ``height_m`` above the ground looking straight down.

    Camera frame as OpenCV's (x right, y down in the image, z along the optical axis). At zero
    yaw and tilt the camera's x is world x, its y is world -y, its z is world -z (down).
    ``yaw_deg`` turns the camera about world z, ``tilt_deg`` tilts it about its own x axis.
    """
    if not np.isfinite(height_m) or height_m <= 0:
        raise InvalidInputError(f"`height_m` must be finite and > 0, got {height_m}")
    down = np.diag([1.0, -1.0, -1.0])
    r = rot_z(np.radians(yaw_deg)) @ down @ rot_x(np.radians(tilt_deg))
    return rigid(r, [x_m, y_m, height_m])


def check_rigid(value, name: str) -> np.ndarray:
    """A 4x4 rigid transform (orthonormal rotation, det +1, last row 0 0 0 1), or raise."""
    return as_rigid(value, name)


# The package's rigid-transform helpers (einsum, not matmul: see rangefuse.geometry).
transform = apply_transform
rotate = apply_rotation
invert = invert_transform
