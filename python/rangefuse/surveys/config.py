"""The survey's settings: :class:`SurveyConfig` (the tiles, the chaining, the merged mesh) and
the fusion's own :class:`~rangefuse.fusion.FusionConfig` for every pair."""

from __future__ import annotations

import math
from dataclasses import dataclass, field

from ..errors import InvalidInputError, InvalidTypeError
from ..fusion import FusionConfig


def _whole_cells(value: float, cell: float, name: str) -> None:
    k = value / cell
    if abs(k - round(k)) > 1e-9 * max(1.0, k) or round(k) < 1:
        raise InvalidInputError(
            f"`{name}` ({value} m) must be a whole number (>= 1) of `cell_m` ({cell} m) cells, "
            "so that the tiles' boxes lie on the selection grid"
        )


@dataclass(frozen=True)
class SurveyConfig:
    """Settings of :func:`rangefuse.survey`.

    Attributes
    ----------
    tile_m : float
        Side of the square x-y tiles of the site surface, metres (a whole number of cells).
    halo_m : float
        How far beyond its tile a tile reads points, metres (whole cells, < ``tile_m``): a
        triangle is vouched for when its circumcircle lies within the halo (see
        :mod:`rangefuse.surveys.tiles`); 5 cm is some 15 Kinect point spacings at 1 m.
    cell_m : float
        The cells in which one pair's points are kept where pairs overlap, metres.
    register_voxel_m : float
        Voxel size the fused clouds are averaged on before chaining registrations, metres.
    min_overlap : float
        Least footprint overlap (share of the smaller footprint, in (0, 1]) of two
        non-consecutive pairs for a loop-closing registration.
    max_loop_disagreement_m : float
        An edge whose residual after the pose-graph adjustment exceeds this contradicts the
        other registrations and is dropped, metres.
    max_merged_triangles : int
        The merged mesh (mesh.ply) is written when the site has at most this many triangles
        (0: never); the tiles are always written.
    fusion : FusionConfig
        Each pair's fusion settings.
    """

    tile_m: float = 1.0
    halo_m: float = 0.05
    cell_m: float = 0.01
    register_voxel_m: float = 0.004
    min_overlap: float = 0.3
    max_loop_disagreement_m: float = 0.05
    max_merged_triangles: int = 20_000_000
    fusion: FusionConfig = field(default_factory=FusionConfig)

    def __post_init__(self) -> None:
        for name in ("tile_m", "halo_m", "cell_m", "register_voxel_m", "max_loop_disagreement_m"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, (int, float)):
                raise InvalidTypeError(f"`{name}` must be a number, got {type(v).__name__}")
            if not (math.isfinite(v) and v > 0):
                raise InvalidInputError(f"`{name}` must be finite and > 0, got {v}")
        _whole_cells(self.tile_m, self.cell_m, "tile_m")
        _whole_cells(self.halo_m, self.cell_m, "halo_m")
        if self.halo_m >= self.tile_m:
            raise InvalidInputError(
                f"`halo_m` ({self.halo_m}) must be smaller than `tile_m` ({self.tile_m})"
            )
        if not (0 < self.min_overlap <= 1):
            raise InvalidInputError(f"`min_overlap` must be in (0, 1], got {self.min_overlap}")
        m = self.max_merged_triangles
        if isinstance(m, bool) or not isinstance(m, int) or m < 0:
            raise InvalidInputError(f"`max_merged_triangles` must be an int >= 0, got {m!r}")
        if not isinstance(self.fusion, FusionConfig):
            raise InvalidTypeError(
                f"`fusion` must be a FusionConfig, got {type(self.fusion).__name__}"
            )

    def to_dict(self) -> dict:
        """The settings as plain data (the fusion's as its own ``to_dict``)."""
        out = {k: getattr(self, k) for k in self.__dataclass_fields__ if k != "fusion"}
        out["fusion"] = self.fusion.to_dict()
        return out


__all__ = ["SurveyConfig"]
