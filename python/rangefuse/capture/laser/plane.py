"""The laser plane in the camera frame, and a robust plane fit."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Dict, Sequence, Tuple

import numpy as np

from ...errors import DegenerateInputError, InvalidInputError

__all__ = ["LaserPlane", "fit_plane"]


@dataclass(frozen=True)
class LaserPlane:
    """The laser's plane in the camera frame: points X with ``normal . X = d`` (metres).

    ``normal`` is a unit (3,) float64 vector oriented so that ``d >= 0``.
    """

    normal: np.ndarray
    d: float

    def __post_init__(self) -> None:
        n = np.asarray(self.normal, dtype=np.float64).reshape(-1)
        if n.shape != (3,) or not np.all(np.isfinite(n)) or np.linalg.norm(n) < 1e-12:
            raise InvalidInputError(f"`normal` must be a finite non-zero 3-vector, got {n}")
        d = float(self.d)
        if not np.isfinite(d):
            raise InvalidInputError(f"`d` must be finite, got {d}")
        scale = np.linalg.norm(n)
        n, d = n / scale, d / scale
        if d < 0:
            n, d = -n, -d
        object.__setattr__(self, "normal", n)
        object.__setattr__(self, "d", d)

    @classmethod
    def through(cls, point: Sequence[float], normal: Sequence[float]) -> "LaserPlane":
        """The plane through ``point`` with ``normal`` (camera frame, metres)."""
        n = np.asarray(normal, dtype=np.float64)
        return cls(n, float(n @ np.asarray(point, dtype=np.float64)))

    def distance(self, points: np.ndarray) -> np.ndarray:
        """Signed distances of (N, 3) points to the plane, metres."""
        return np.asarray(points, dtype=np.float64) @ self.normal - self.d

    def angle_deg(self, other: "LaserPlane") -> float:
        """The angle between the two planes' normals, degrees."""
        c = abs(float(self.normal @ other.normal))
        return float(np.degrees(np.arccos(min(1.0, c))))

    def to_dict(self) -> Dict[str, Any]:
        """``{"normal": [3], "d_m": float}``."""
        return {"normal": self.normal.tolist(), "d_m": self.d}

    @classmethod
    def from_dict(cls, d: Dict[str, Any]) -> "LaserPlane":
        """The inverse of :meth:`to_dict`."""
        try:
            return cls(np.asarray(d["normal"], dtype=np.float64), float(d["d_m"]))
        except (KeyError, TypeError, ValueError) as exc:
            raise InvalidInputError(f"a laser plane needs `normal` and `d_m`: {exc}") from exc


def fit_plane(
    points: np.ndarray, *, iterations: int = 3, reject_sigma: float = 3.0
) -> Tuple[LaserPlane, np.ndarray]:
    """Least-squares plane through (N, 3) points (centroid + SVD), refitted ``iterations`` times
    without the points farther than ``reject_sigma`` robust sigmas (1.4826 x MAD).

    Returns ``(plane, inlier mask (N,) bool)``; :class:`DegenerateInputError` for fewer than 3
    points or (nearly) collinear ones.
    """
    p = np.asarray(points, dtype=np.float64)
    if p.ndim != 2 or p.shape[1] != 3:
        raise InvalidInputError(f"`points` must have shape (N, 3), got {p.shape}")
    keep = np.all(np.isfinite(p), axis=1)
    if keep.sum() < 3:
        raise DegenerateInputError(f"`points`: a plane needs >= 3 finite points, got {keep.sum()}")
    plane = None
    for _ in range(max(1, iterations) + 1):
        q = p[keep]
        c = q.mean(axis=0)
        _, s, vt = np.linalg.svd(q - c, full_matrices=False)
        if s[1] < 1e-6 * max(s[0], 1e-300):
            raise DegenerateInputError(
                "`points` are (nearly) collinear: the plane is undetermined (use board poses "
                "that differ in orientation or distance)"
            )
        n = vt[2]
        plane = LaserPlane(n, float(n @ c))
        dist = np.abs(plane.distance(p))
        mad = np.median(dist[keep])
        sigma = max(1.4826 * mad, 1e-12)
        new = np.all(np.isfinite(p), axis=1) & (dist <= reject_sigma * sigma)
        if new.sum() < 3 or np.array_equal(new, keep):
            break
        keep = new
    assert plane is not None
    return plane, keep
