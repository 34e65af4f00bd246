"""The site surface, tile by tile: points gathered with a halo, one pair per cell, a Delaunay
triangulation, and the triangles the tile owns.

The site frame's x-y plane is cut into square tiles ``[ix * tile_m, (ix + 1) * tile_m) x
[iy * tile_m, (iy + 1) * tile_m)`` (anchored at the origin, so a tile's bounds do not depend on
which pairs exist). A tile reads the fused points of the pairs whose footprint meets its *box*
(the tile grown by ``halo_m``) and keeps those inside the box.

**One pair per cell.** Where pairs overlap, their clouds disagree by their noise and residual
misregistration; triangulating the union would zig-zag between them. On the global grid of
``cell_m`` cells, each cell keeps the points of the pair whose points there have the lowest mean
standard uncertainty (``sigma_m``: laser beats Kinect, a near Kinect beats a far one), ties to
the lower pair index. The choice depends on that cell's points alone, and the box's edges lie on
cell edges, so every tile whose box holds a cell makes the same choice: the points of a region
are the same in every tile that sees it.

**Owned triangles.** Let P be the site's selected points and B a tile's box. A triangle of the
Delaunay triangulation of P ∩ B whose circumdisk lies inside B has no point of P ∩ B inside its
circumcircle, hence none of P: it is a triangle of the Delaunay triangulation of P itself, and
conversely (the empty-circle property is local). Each tile keeps the certified triangles
(circumdisk inside B) whose centroid lies in its own half-open tile: every certified triangle of
the site is kept by exactly one tile, so the union has no duplicate and, among the certified
triangles, no missing one. A triangle whose centroid is in the tile but whose circumdisk leaves
the box (a sliver beside an empty area wider than the halo) cannot be vouched for and is left
out and counted (``uncertified``).

**Ties.** Four co-circular points (a regular grid of equal heights: voxel means, a flat laser
profile) have two Delaunay triangulations, and which one a tile gets depends on the points
around; two tiles could each keep one triangle of a different diagonal, overlapping. So each
point is moved on x-y by at most :data:`JITTER_M` (0.1 micrometre), by an amount that is a
hash of its own x-y bits: the moved points are the same in every tile, exact co-circularity
is gone, and the triangulation is unique. The tile is triangulated on the moved x-y and
written with the original coordinates. Points enter in a canonical order (sorted by x, y, z),
so that equal x-y keep the same point in every tile.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Dict, List, Sequence, Tuple

import numpy as np

from ..geometry import apply_transform, delaunay_2_5d
from ..io import write_mesh

#: Largest x-y move of a point to break co-circular ties, metres (see the module docstring).
JITTER_M = 1e-7

#: A tile's ``(ix, iy)``.
TileKey = Tuple[int, int]


@dataclass(frozen=True)
class TileSpec:
    """A tile to build.

    Attributes
    ----------
    key : (int, int)
        ``(ix, iy)``.
    tile_m, halo_m, cell_m : float
        Tile side, halo and selection cell, metres (tile and halo whole cells).
    sources : list of (int, str, (4, 4) list)
        ``(pair index, fused-points file, t_site_ground)`` of each pair meeting the box.
    max_edge_length_m : float
        Triangles with an x-y edge longer than this are dropped (0 keeps all).
    path : str
        The PLY file to write.
    """

    key: TileKey
    tile_m: float
    halo_m: float
    cell_m: float
    sources: List[Tuple[int, str, list]]
    max_edge_length_m: float
    path: str

    @property
    def core(self) -> Tuple[float, float, float, float]:
        """``(xmin, ymin, xmax, ymax)`` of the tile itself (half-open), metres."""
        ix, iy = self.key
        return (ix * self.tile_m, iy * self.tile_m, (ix + 1) * self.tile_m, (iy + 1) * self.tile_m)

    @property
    def box(self) -> Tuple[float, float, float, float]:
        """The tile grown by the halo, metres."""
        x0, y0, x1, y1 = self.core
        h = self.halo_m
        return (x0 - h, y0 - h, x1 + h, y1 + h)


@dataclass
class TileOutcome:
    """What a tile task made (small: the mesh itself is in ``path``).

    Attributes
    ----------
    key : (int, int)
    core, box : (4,) tuple of float
        Bounds, metres.
    points : int
        Selected points in the box.
    vertices, triangles : int
        Of the tile's owned mesh.
    uncertified : int
        Triangles whose centroid lies in the tile but whose circumdisk leaves the box.
    pairs : list of int
        The pairs that gave the tile's vertices.
    path : str
    seconds : float
    peak_rss_mb : float
        The worker process's peak resident memory so far.
    """

    key: TileKey
    core: Tuple[float, float, float, float]
    box: Tuple[float, float, float, float]
    points: int
    vertices: int
    triangles: int
    uncertified: int
    pairs: List[int]
    path: str
    seconds: float
    peak_rss_mb: float
    extra: Dict[str, float] = field(default_factory=dict)


def tile_keys(bounds: Sequence[Tuple[float, float, float, float]], tile_m: float) -> List[TileKey]:
    """The tiles meeting any of the x-y ``bounds`` ``(xmin, ymin, xmax, ymax)``, sorted."""
    keys = set()
    for x0, y0, x1, y1 in bounds:
        for ix in range(math.floor(x0 / tile_m), math.floor(x1 / tile_m) + 1):
            for iy in range(math.floor(y0 / tile_m), math.floor(y1 / tile_m) + 1):
                keys.add((ix, iy))
    return sorted(keys)


def _in_box(xy: np.ndarray, box: Tuple[float, float, float, float]) -> np.ndarray:
    """Half-open box membership of (N, 2) points."""
    x0, y0, x1, y1 = box
    return (xy[:, 0] >= x0) & (xy[:, 0] < x1) & (xy[:, 1] >= y0) & (xy[:, 1] < y1)


def _cells(xy: np.ndarray, spec: TileSpec) -> Tuple[np.ndarray, int]:
    """Flat indices of the global ``cell_m`` cells of (N, 2) box points, and the box's cells."""
    c = spec.cell_m
    x0, y0, x1, y1 = spec.box
    o = np.array([round(x0 / c), round(y0 / c)], dtype=np.int64)
    nx, ny = round((x1 - x0) / c), round((y1 - y0) / c)
    k = np.clip(np.floor(xy / c).astype(np.int64) - o, 0, [nx - 1, ny - 1])
    return k[:, 1] * nx + k[:, 0], nx * ny


def gather(spec: TileSpec) -> Tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The selected points of the box (see the module docstring): ``(points (N, 3) site frame,
    source (N,) uint8, pair (N,) int32)``.

    The pairs are read one at a time, in ascending index; each cell keeps the points of the
    best pair so far (lowest mean ``sigma_m``; a later pair wins only when strictly lower, so
    ties go to the lower index), so a tile holds its kept points and one pair's file at a time.
    """
    keep_p, keep_s, keep_pair = np.zeros((0, 3)), np.zeros(0, np.uint8), np.zeros(0, np.int32)
    keep_cell = np.zeros(0, np.int64)
    best = None
    for index, path, t_site_ground in sorted(spec.sources, key=lambda s: s[0]):
        with np.load(path) as data:
            p = apply_transform(np.asarray(t_site_ground, dtype=np.float64), data["points"])
            inside = _in_box(p[:, :2], spec.box)
            p, sig, src = p[inside], data["sigma_m"][inside], data["source"][inside]
        if len(p) == 0:
            continue
        cell, n = _cells(p[:, :2], spec)
        if best is None:
            best = np.full(n, np.inf)
        count = np.bincount(cell, minlength=n)
        mean = np.bincount(cell, weights=sig, minlength=n) / np.maximum(count, 1)
        mean[count == 0] = np.inf
        wins = mean < best
        best = np.where(wins, mean, best)
        stay = ~wins[keep_cell]
        new = wins[cell]
        keep_p = np.concatenate([keep_p[stay], p[new]])
        keep_s = np.concatenate([keep_s[stay], src[new].astype(np.uint8)])
        keep_pair = np.concatenate([keep_pair[stay], np.full(int(new.sum()), index, np.int32)])
        keep_cell = np.concatenate([keep_cell[stay], cell[new]])
    return keep_p, keep_s, keep_pair


def circumcircles(xy: np.ndarray) -> Tuple[np.ndarray, np.ndarray]:
    """Circumcentres (T, 2) and radii (T,) of triangles given as (T, 3, 2) x-y corners."""
    a = xy[:, 0]
    b = xy[:, 1] - a
    c = xy[:, 2] - a
    d = 2.0 * (b[:, 0] * c[:, 1] - b[:, 1] * c[:, 0])
    b2 = (b**2).sum(axis=1)
    c2 = (c**2).sum(axis=1)
    with np.errstate(divide="ignore", invalid="ignore"):
        ux = (c[:, 1] * b2 - b[:, 1] * c2) / d
        uy = (b[:, 0] * c2 - c[:, 0] * b2) / d
    centre = a + np.column_stack([ux, uy])
    radius = np.hypot(ux, uy)
    radius[~np.isfinite(radius)] = np.inf
    return centre, radius


def owned_triangles(
    vertices: np.ndarray, triangles: np.ndarray, spec: TileSpec
) -> Tuple[np.ndarray, int]:
    """The tile's triangles (see the module docstring) and the count of uncertified ones."""
    corners = vertices[triangles.astype(np.int64)][:, :, :2]  # (T, 3, 2)
    mine = _in_box(corners.mean(axis=1), spec.core)
    centre, radius = circumcircles(corners[mine])
    x0, y0, x1, y1 = spec.box
    inside = (
        (centre[:, 0] - radius > x0)
        & (centre[:, 0] + radius < x1)
        & (centre[:, 1] - radius > y0)
        & (centre[:, 1] + radius < y1)
    )
    tris = triangles[mine]
    return tris[inside], int((~inside).sum())


def jittered(xy: np.ndarray) -> np.ndarray:
    """``xy`` (N, 2) moved by at most :data:`JITTER_M` per axis, by a hash of each row's bits
    (splitmix64): the same point moves alike wherever it is triangulated."""
    bits = np.ascontiguousarray(xy, dtype=np.float64).view(np.uint64)
    out = xy.astype(np.float64, copy=True)
    with np.errstate(over="ignore"):
        h = bits[:, 0] * np.uint64(0x9E3779B97F4A7C15) ^ bits[:, 1]
        for axis, salt in ((0, 0xBF58476D1CE4E5B9), (1, 0x94D049BB133111EB)):
            z = (h + np.uint64(salt)) * np.uint64(0xBF58476D1CE4E5B9)
            z ^= z >> np.uint64(31)
            z *= np.uint64(0x94D049BB133111EB)
            z ^= z >> np.uint64(29)
            u = (z >> np.uint64(11)).astype(np.float64) / float(1 << 53)  # [0, 1)
            out[:, axis] += (2.0 * u - 1.0) * JITTER_M
    return out


def _peak_rss_mb() -> float:
    """This process's peak resident memory, MB (Linux and macOS; NaN elsewhere)."""
    try:
        import resource
        import sys

        peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
        return peak / (1024.0 * 1024.0) if sys.platform == "darwin" else peak / 1024.0
    except (ImportError, OSError):
        return float("nan")


def build_tile(spec: TileSpec) -> TileOutcome:
    """Gather, select, triangulate and write one tile's owned mesh (PLY at ``spec.path``:
    vertices in the site frame, metres, with ``pair`` and ``source`` per vertex)."""
    t0 = time.perf_counter()
    pts, src, pair = gather(spec)
    order = np.lexsort((pts[:, 2], pts[:, 1], pts[:, 0]))
    pts, src, pair = pts[order], src[order], pair[order]
    tris = np.zeros((0, 3), dtype=np.uint32)
    verts = np.zeros((0, 3))
    uncertified = 0
    if len(np.unique(pts[:, :2], axis=0)) >= 3:
        mel = spec.max_edge_length_m
        moved = np.column_stack([jittered(pts[:, :2]), pts[:, 2]])
        mesh = delaunay_2_5d(moved, max_edge_length=mel if mel > 0 else None)
        tris, uncertified = owned_triangles(
            np.asarray(mesh.vertices), np.asarray(mesh.triangles), spec
        )
        voi = np.asarray(mesh.vertex_of_input)
        first = np.full(len(mesh.vertices), len(pts), dtype=np.int64)
        np.minimum.at(first, voi, np.arange(len(pts)))  # the first input point of each vertex
        verts, src, pair = pts[first], src[first], pair[first]
    used = np.unique(tris.astype(np.int64).ravel())
    remap = np.full(len(verts), -1, dtype=np.int64)
    remap[used] = np.arange(len(used))
    v_out = verts[used]
    t_out = remap[tris.astype(np.int64)].astype(np.uint32).reshape(-1, 3)
    fields = {"pair": pair[used].astype(np.int32), "source": src[used].astype(np.uint8)}
    Path(spec.path).parent.mkdir(parents=True, exist_ok=True)
    write_mesh(spec.path, v_out, t_out, vertex_fields=fields, comments=["units: m", "frame: site"])
    return TileOutcome(
        key=spec.key, core=spec.core, box=spec.box, points=int(len(pts)),
        vertices=int(len(v_out)), triangles=int(len(t_out)), uncertified=uncertified,
        pairs=sorted(int(p) for p in np.unique(fields["pair"])), path=spec.path,
        seconds=time.perf_counter() - t0, peak_rss_mb=_peak_rss_mb(),
    )  # fmt: skip


__all__ = [
    "TileKey", "TileOutcome", "TileSpec", "build_tile", "circumcircles", "gather",
    "jittered", "owned_triangles", "tile_keys",
]  # fmt: skip
