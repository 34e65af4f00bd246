"""A terrestrial laser scanner (TLS) on a regular angular grid, like the Leica HDS6000 of the
co-registration paper: range, intensity and x, y, z per grid cell.

Scanner frame: metres, z up along the scanner's turning axis, x at azimuth 0. Azimuth is
measured counter-clockwise about +z from +x, elevation up from the horizontal. The grid is
stored as an image: row 0 is the highest elevation, and columns run left to right as seen from
the scanner (decreasing azimuth), the order in which a scanner turning clockwise (seen from
above) records them. Rays leave the scanner's centre; a cell with no return (nothing hit,
beyond ``max_range_m``, grazing) has range 0 and is invalid.

Noise: Gaussian on the range, ``sigma_range_m`` (default 2 mm: an assumption of the right order
for a phase-based scanner at a few metres; no datasheet is stored here). Intensity: the
surface's albedo luminance times the cosine of the incidence angle, in [0, 1], with Gaussian
noise ``sigma_intensity``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from .._validate import check_positive
from ..errors import InvalidInputError, InvalidTypeError
from ._geometry import check_rigid, rigid, rotate
from .scene import RayScene

__all__ = ["ScanGrid", "TerrestrialScanner"]


@dataclass(frozen=True)
class ScanGrid:
    """One TLS scan on its grid (rows x columns).

    Attributes
    ----------
    xyz : ndarray, (rows, cols, 3) float64
        Measured points in the scanner frame, metres; 0 where invalid.
    range_m : ndarray, (rows, cols) float64
        Measured range, metres; 0 = no return.
    intensity : ndarray, (rows, cols) float32
        Return intensity in [0, 1]; 0 where invalid.
    azimuth_deg : ndarray, (cols,) float64
        Azimuth of each column (decreasing: left to right seen from the scanner).
    elevation_deg : ndarray, (rows,) float64
        Elevation of each row (decreasing: top to bottom).
    t_world_scanner : ndarray, (4, 4) float64
        Maps scanner-frame points into the world (metres).
    truth_range_m : ndarray, (rows, cols) float64
        Noise-free range along each cell's ray (inf where nothing is hit).
    labels : ndarray, (rows, cols) int32
        What each cell sees (-1 nothing, 0 background, > 0 object id).
    """

    xyz: np.ndarray
    range_m: np.ndarray
    intensity: np.ndarray
    azimuth_deg: np.ndarray
    elevation_deg: np.ndarray
    t_world_scanner: np.ndarray
    truth_range_m: np.ndarray
    labels: np.ndarray

    @property
    def valid(self) -> np.ndarray:
        """``range_m > 0``, (rows, cols) bool."""
        return self.range_m > 0

    @property
    def shape(self) -> tuple[int, int]:
        """``(rows, cols)``."""
        return self.range_m.shape

    def points(self) -> np.ndarray:
        """The valid cells' points in row-major order, (N, 3) float64, scanner frame."""
        return self.xyz[self.valid]


def _grid(lo: float, hi: float, step: float) -> np.ndarray:
    n = math.floor((hi - lo) / step + 1e-9) + 1
    return lo + step * np.arange(n)


@dataclass(frozen=True)
class TerrestrialScanner:
    """A TLS model (see the module docstring).

    Parameters
    ----------
    t_world_scanner : ndarray (4, 4)
        Pose; default 1.5 m above the world origin's ground, 2 m along -y, looking along +y
        (the scanner's x axis is world +y).
    azimuth_deg, elevation_deg : (float, float)
        The grid's ranges (inclusive of the start), degrees.
    step_deg : float
        Angular step in both directions, default 0.14 (the reference scanner's grid in the
        co-registration paper).
    sigma_range_m, sigma_intensity : float
        Noise; defaults 2 mm and 0.01.
    max_range_m : float
        Farther returns are dropped (default 80 m).
    max_incidence_deg : float
        More oblique returns are dropped (default 88).
    """

    t_world_scanner: np.ndarray = field(
        default_factory=lambda: rigid(
            np.array([[0.0, -1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 1.0]]), [0.0, -2.0, 1.5]
        )
    )
    azimuth_deg: tuple[float, float] = (-25.0, 25.0)
    elevation_deg: tuple[float, float] = (-50.0, -10.0)
    step_deg: float = 0.14
    sigma_range_m: float = 0.002
    sigma_intensity: float = 0.01
    max_range_m: float = 80.0
    max_incidence_deg: float = 88.0

    def __post_init__(self) -> None:
        object.__setattr__(
            self, "t_world_scanner", check_rigid(self.t_world_scanner, "t_world_scanner")
        )
        check_positive(self.step_deg, "step_deg")
        check_positive(self.max_range_m, "max_range_m")
        for name in ("azimuth_deg", "elevation_deg"):
            lo, hi = (float(v) for v in getattr(self, name))
            if not (math.isfinite(lo) and math.isfinite(hi) and lo < hi):
                raise InvalidInputError(f"`{name}` must be a finite (low, high) pair, low < high")
        lo, hi = self.elevation_deg
        if lo < -90 or hi > 90:
            raise InvalidInputError("`elevation_deg` must lie in [-90, 90]")
        for name in ("sigma_range_m", "sigma_intensity"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v >= 0):
                raise InvalidInputError(f"`{name}` must be finite and >= 0, got {v}")
        if not (0 < self.max_incidence_deg <= 90):
            raise InvalidInputError("`max_incidence_deg` must be in (0, 90]")

    def grid_angles(self) -> tuple[np.ndarray, np.ndarray]:
        """``(azimuth_deg (cols,), elevation_deg (rows,))``, both decreasing."""
        az = _grid(*self.azimuth_deg, self.step_deg)[::-1]
        el = _grid(*self.elevation_deg, self.step_deg)[::-1]
        return az, el

    def info(self) -> dict[str, Any]:
        """The model's parameters as plain data."""
        return {
            "model": "terrestrial laser scanner (simulated)",
            "t_world_scanner": self.t_world_scanner.tolist(),
            "azimuth_deg": list(self.azimuth_deg),
            "elevation_deg": list(self.elevation_deg),
            "step_deg": self.step_deg,
            "sigma_range_m": self.sigma_range_m,
        }

    def scan(self, scene: RayScene, seed: int = 0) -> ScanGrid:
        """Scan ``scene`` once, deterministic by ``seed``."""
        if not isinstance(scene, RayScene):
            raise InvalidTypeError(f"`scene` must be a RayScene, got {type(scene).__name__}")
        if isinstance(seed, bool) or not isinstance(seed, (int, np.integer)):
            raise InvalidTypeError(f"`seed` must be an int, got {type(seed).__name__}")
        az, el = self.grid_angles()
        a, e = np.meshgrid(np.radians(az), np.radians(el))
        d_s = np.column_stack(
            [(np.cos(e) * np.cos(a)).ravel(), (np.cos(e) * np.sin(a)).ravel(), np.sin(e).ravel()]
        )
        r, origin = self.t_world_scanner[:3, :3], self.t_world_scanner[:3, 3]
        d_w = rotate(r, d_s)
        hits = scene.cast_rays(np.broadcast_to(origin, d_w.shape), d_w)
        t = hits.t
        cos_inc = -np.einsum("ij,ij->i", hits.normal, d_w)
        ok = np.isfinite(t) & (t <= self.max_range_m)
        ok &= cos_inc > math.cos(math.radians(self.max_incidence_deg))
        rng = np.random.default_rng([int(seed), 0x7155])
        meas = np.where(ok, t + rng.normal(0.0, self.sigma_range_m, t.size), 0.0)
        ok &= meas > 0
        meas = np.where(ok, meas, 0.0)
        p_w = origin + d_w * np.where(np.isfinite(t), t, 0.0)[:, None]
        lum = np.einsum("ij,j->i", scene.albedo(p_w, hits.label), [0.299, 0.587, 0.114]) / 255.0
        inten = np.clip(lum * np.clip(cos_inc, 0, 1), 0, 1)
        inten = inten + rng.normal(0.0, self.sigma_intensity, t.size)
        inten = np.where(ok, np.clip(inten, 0.0, 1.0), 0.0)
        shape = el.size, az.size
        xyz = (d_s * meas[:, None]).reshape(*shape, 3)
        return ScanGrid(
            xyz=xyz,
            range_m=meas.reshape(shape),
            intensity=inten.reshape(shape).astype(np.float32),
            azimuth_deg=az,
            elevation_deg=el,
            t_world_scanner=self.t_world_scanner.copy(),
            truth_range_m=t.reshape(shape),
            labels=hits.label.reshape(shape),
        )
