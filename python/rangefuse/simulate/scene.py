"""Terrain scenes with their ground truth: a sandy ground and box-shaped objects on it.

World frame: metres, z up, the ground's mean level at z = 0, x and y on the ground. The scenes
follow the terrain paper's experiments (section 3, Figures 2 and 4: objects of several kinds on
a sandy plane, a rectangular aluminium log, a plywood board carrying 15 rectangular sticks).

The ground is a smooth random surface (a sum of plane waves with random directions, a few mm
high) that extends without end; ``extent`` is the area the objects and the laser scan cover.
Every object is a prism with a flat top over a rectangular footprint (yaw about z), from
``base`` to ``height`` (both elevations above z = 0). Objects may stand on others (the sticks on
the board): the surface is the highest top over a point.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Protocol, runtime_checkable

import numpy as np

from .._validate import check_positive
from ..errors import InvalidInputError, InvalidTypeError

if TYPE_CHECKING:
    from ._raycast import Hits

__all__ = [
    "FINE_THRESHOLD_M",
    "SCENE_KINDS",
    "RayScene",
    "SceneObject",
    "TerrainScene",
    "terrain_scene",
]

#: The paper's threshold for fine regions: elevation above the ground > 4 cm (section 2.3).
FINE_THRESHOLD_M = 0.04

SCENE_KINDS = ("objects", "log", "plywood", "flat")


@runtime_checkable
class RayScene(Protocol):
    """What a sensor model needs of a scene: ray casting, occlusion tests and colours.

    :class:`TerrainScene` implements it; other scenes (an indoor room for the co-registration
    experiments) can too, and every sensor model that only needs these three methods (the Kinect,
    a terrestrial scanner) then samples them unchanged. World frame, metres.
    """

    kind: str
    seed: int

    def cast_rays(self, origins: np.ndarray, dirs: np.ndarray) -> Hits:
        """First hits of rays ``origins + t * dirs`` ((N, 3) each): ``t`` (inf for none),
        ``label`` (-1 none, 0 background, > 0 object id), ``normal`` (N, 3) unit, outward."""

    def occluded(self, points: np.ndarray, normals: np.ndarray, target: np.ndarray) -> np.ndarray:
        """Whether the segment from each surface point to ``target`` ((3,) or (N, 3)) is
        blocked, (N,) bool."""

    def albedo(self, points: np.ndarray, labels: np.ndarray) -> np.ndarray:
        """Surface colour at hit points, (N, 3) float64 in 0..255 (linear, before lighting)."""


@dataclass(frozen=True)
class SceneObject:
    """One prism on the ground: a rectangle of ``size`` at ``center``, turned by ``yaw``.

    Attributes
    ----------
    id : int
        Its label (>= 1; 0 is the ground).
    name : str
        E.g. ``"box-3"``, ``"aluminium-log"``, ``"plywood-board"``, ``"stick-07"``.
    center : (float, float)
        Footprint centre (x, y), metres, world frame.
    size : (float, float)
        Footprint side lengths along its own x and y axes, metres.
    yaw : float
        Turn of the footprint about world z, radians (its own x axis at ``yaw`` from world x).
    base, height : float
        Elevations of its bottom and of its flat top above z = 0, metres (``height`` is what the
        fine-region threshold compares).
    color : (int, int, int)
        Its RGB colour in simulated images.
    """

    id: int
    name: str
    center: tuple[float, float]
    size: tuple[float, float]
    yaw: float
    base: float
    height: float
    color: tuple[int, int, int] = (128, 128, 128)

    @property
    def footprint(self) -> np.ndarray:
        """The footprint's corners, ``(4, 2)`` float64, metres, counter-clockwise."""
        hx, hy = self.size[0] / 2, self.size[1] / 2
        local = np.array([[-hx, -hy], [hx, -hy], [hx, hy], [-hx, hy]])
        c, s = np.cos(self.yaw), np.sin(self.yaw)
        return local @ np.array([[c, s], [-s, c]]) + np.asarray(self.center)

    @property
    def bounding_box(self) -> tuple[float, float, float, float]:
        """``(xmin, ymin, xmax, ymax)`` of the footprint on the ground, metres."""
        fp = self.footprint
        return (*fp.min(axis=0), *fp.max(axis=0))

    def contains(self, x: np.ndarray, y: np.ndarray) -> np.ndarray:
        """Whether the ground points ``(x, y)`` lie on the footprint (boolean, same shape)."""
        c, s = np.cos(self.yaw), np.sin(self.yaw)
        dx, dy = x - self.center[0], y - self.center[1]
        lx = c * dx + s * dy
        ly = -s * dx + c * dy
        return (np.abs(lx) <= self.size[0] / 2) & (np.abs(ly) <= self.size[1] / 2)


@dataclass(frozen=True, eq=False)
class _Ground:
    """z = sum_k a_k cos(w_k . (x, y) + phi_k): band-limited, smooth, zero mean."""

    amplitudes: np.ndarray  # (K,)
    wavevectors: np.ndarray  # (K, 2), rad/m
    phases: np.ndarray  # (K,)

    def z(self, x: np.ndarray, y: np.ndarray) -> np.ndarray:
        out = np.zeros(np.broadcast(x, y).shape)
        for a, (kx, ky), ph in zip(self.amplitudes, self.wavevectors, self.phases):
            out += a * np.cos(kx * x + ky * y + ph)
        return out

    def gradient(self, x: np.ndarray, y: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        gx = np.zeros(np.broadcast(x, y).shape)
        gy = np.zeros_like(gx)
        for a, (kx, ky), ph in zip(self.amplitudes, self.wavevectors, self.phases):
            s = -a * np.sin(kx * x + ky * y + ph)
            gx += kx * s
            gy += ky * s
        return gx, gy


@dataclass(frozen=True, eq=False)
class TerrainScene:
    """A terrain scene and its ground truth (world frame, metres, z up, ground at z = 0).

    Build one with :func:`terrain_scene`. All queries are vectorised over numpy arrays of any
    (broadcastable) shape.

    Attributes
    ----------
    kind : str
        ``"objects"``, ``"log"``, ``"plywood"`` or ``"flat"``.
    seed : int
        The seed it was built from.
    extent : (float, float, float, float)
        ``(xmin, xmax, ymin, ymax)`` of the scene area, metres.
    objects : list of SceneObject
        The objects, ``objects[i].id == i + 1``.
    roughness_m : float
        The standard deviation of the ground's height, metres.
    """

    kind: str
    seed: int
    extent: tuple[float, float, float, float]
    objects: list[SceneObject]
    roughness_m: float
    _ground: _Ground = field(repr=False)

    def ground_height(self, x: np.ndarray, y: np.ndarray) -> np.ndarray:
        """The bare ground's elevation at ``(x, y)``, metres (float64, broadcast shape)."""
        return self._ground.z(np.asarray(x, float), np.asarray(y, float))

    def _top(self, x: np.ndarray, y: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        x = np.asarray(x, dtype=float)
        y = np.asarray(y, dtype=float)
        z = self._ground.z(x, y)
        label = np.zeros(z.shape, dtype=np.int32)
        for obj in self.objects:
            inside = obj.contains(x, y) & (obj.height > z)
            z = np.where(inside, obj.height, z)
            label = np.where(inside, obj.id, label)
        return z, label

    def height(self, x: np.ndarray, y: np.ndarray) -> np.ndarray:
        """The surface's elevation at ``(x, y)``: ground, or the highest object top there.

        Parameters
        ----------
        x, y : array_like
            Ground coordinates, metres, world frame; broadcast together.

        Returns
        -------
        ndarray, float64, the broadcast shape; metres.
        """
        return self._top(x, y)[0]

    def labels(self, x: np.ndarray, y: np.ndarray) -> np.ndarray:
        """The id of the surface seen from above at ``(x, y)`` (int32; 0 = ground)."""
        return self._top(x, y)[1]

    def fine_mask(
        self, x: np.ndarray, y: np.ndarray, threshold_m: float = FINE_THRESHOLD_M
    ) -> np.ndarray:
        """The ground-truth fine region: elevation above the ground plane > ``threshold_m``.

        The paper's criterion (section 2.3: "regions whose elevation is greater than 4 cm").
        Returns a boolean array of the broadcast shape.
        """
        return self.height(x, y) > float(threshold_m)

    def fine_objects(self, threshold_m: float = FINE_THRESHOLD_M) -> list[SceneObject]:
        """The objects whose top rises above ``threshold_m``."""
        return [o for o in self.objects if o.height > threshold_m]

    def fine_regions(
        self, threshold_m: float = FINE_THRESHOLD_M, margin_m: float = 0.02
    ) -> list[tuple[float, float, float, float]]:
        """Ground boxes ``(xmin, ymin, xmax, ymax)`` (world, metres) around each fine object,
        grown by ``margin_m``: where a scanner sent only to the fine regions would scan."""
        out = []
        for o in self.fine_objects(threshold_m):
            x0, y0, x1, y1 = o.bounding_box
            out.append((x0 - margin_m, y0 - margin_m, x1 + margin_m, y1 + margin_m))
        return out

    def cast_rays(self, origins: np.ndarray, dirs: np.ndarray) -> Hits:
        """First hits of rays ``origins + t * dirs`` ((N, 3) each, world frame) on the
        surface; see :class:`RayScene`. The ground is read from a 2 mm grid over the extent
        plus 0.2 m (bilinear, within micrometres of :meth:`ground_height`); beyond it the
        ground continues with its edge values."""
        from . import _raycast

        return _raycast.cast(self, origins, dirs)

    def occluded(self, points: np.ndarray, normals: np.ndarray, target: np.ndarray) -> np.ndarray:
        """Whether an object blocks the segment from each surface point to ``target`` (the
        ground's few-mm relief is taken not to occlude)."""
        from . import _raycast

        return _raycast.blocked(self, points, normals, target)

    def albedo(self, points: np.ndarray, labels: np.ndarray) -> np.ndarray:
        """Sand (textured in world coordinates) on the ground, each object's own colour with a
        faint texture; (N, 3) float64, 0..255."""
        from ._texture import sand_texture

        out = np.zeros((points.shape[0], 3))
        ground = labels == 0
        tex = sand_texture(points[ground, 0], points[ground, 1], self.seed)
        out[ground] = np.array([194.0, 168.0, 118.0]) * tex[:, None]
        palette = np.array([(0, 0, 0)] + [o.color for o in self.objects], dtype=np.float64)
        obj = labels > 0
        fine = sand_texture(points[obj, 0] * 0.5, points[obj, 1] * 0.5, self.seed + 7)
        out[obj] = palette[labels[obj]] * (0.92 + 0.08 * (fine - 0.7) / 0.5)[:, None]
        return out

    def surface_grid(
        self, resolution_m: float = 0.002
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """The true surface sampled on a regular grid over ``extent``.

        Returns
        -------
        xs : ndarray, shape (W,), float64, metres
        ys : ndarray, shape (H,), float64, metres
        z : ndarray, shape (H, W), float64, metres; ``z[i, j]`` is the height at
            ``(xs[j], ys[i])``.
        """
        res = check_positive(resolution_m, "resolution_m")
        x0, x1, y0, y1 = self.extent
        nx = round((x1 - x0) / res) + 1
        ny = round((y1 - y0) / res) + 1
        if nx * ny > 50_000_000:
            raise InvalidInputError(
                f"`resolution_m` = {resolution_m} gives {nx} x {ny} grid points; use a coarser one"
            )
        xs = np.linspace(x0, x1, nx)
        ys = np.linspace(y0, y1, ny)
        return xs, ys, self.height(xs[None, :], ys[:, None])

    def surface_mesh(self, resolution_m: float = 0.002):  # -> rangefuse.Mesh
        """The true surface as a triangulated grid (``rangefuse.Mesh``), for ``mesh_distance``.

        Vertices on a ``resolution_m`` grid over ``extent`` at the true height, two triangles per
        cell; the objects' vertical walls become steep triangles one cell wide, so the mesh is
        within ``resolution_m`` (horizontally) of the true walls.
        """
        from .. import Mesh

        xs, ys, z = self.surface_grid(resolution_m)
        ny, nx = z.shape
        gx, gy = np.meshgrid(xs, ys)
        vertices = np.column_stack([gx.ravel(), gy.ravel(), z.ravel()])
        idx = np.arange(nx * ny, dtype=np.int64).reshape(ny, nx)
        a = idx[:-1, :-1].ravel()
        b = idx[:-1, 1:].ravel()
        c = idx[1:, 1:].ravel()
        d = idx[1:, :-1].ravel()
        # Counter-clockwise seen from above (+z), so that normals point up.
        triangles = np.concatenate([np.column_stack([a, b, c]), np.column_stack([a, c, d])])
        return Mesh(vertices, triangles.astype(np.uint32))


_PALETTE = [
    (200, 40, 40),
    (40, 90, 200),
    (40, 160, 60),
    (230, 200, 30),
    (150, 60, 170),
    (240, 120, 20),
    (30, 170, 170),
    (220, 90, 150),
]


def _ground(rng: np.random.Generator, roughness_m: float) -> _Ground:
    # Wavelengths 4-40 cm, random directions, amplitude spectrum falling with frequency, then
    # scaled so that the height's standard deviation is roughness_m (sum of cosines with random
    # phases: variance = sum a_k^2 / 2).
    k = 24
    wavelength = np.exp(rng.uniform(np.log(0.04), np.log(0.40), k))
    theta = rng.uniform(0, 2 * np.pi, k)
    wave = (2 * np.pi / wavelength)[:, None] * np.column_stack([np.cos(theta), np.sin(theta)])
    amp = wavelength.copy()
    if roughness_m > 0:
        amp *= roughness_m / np.sqrt(np.sum(amp**2) / 2)
    else:
        amp *= 0.0
    return _Ground(amp, wave, rng.uniform(0, 2 * np.pi, k))


def _place(
    rng: np.random.Generator,
    sizes: Sequence[tuple[float, float]],
    area: tuple[float, float, float, float],
    gap: float = 0.03,
) -> list[tuple[tuple[float, float], float]]:
    """Centres and yaws for footprints of ``sizes`` inside ``area``, not overlapping (their
    bounding circles ``gap`` apart), by rejection sampling.

    Greedy placement can wall itself in (seeds 6, 22 and 24 of the default scene did), so a
    failed placement starts again from the first object, up to 50 times, from the same random
    stream: seeds whose first placement succeeds keep their scenes.
    """
    x0, x1, y0, y1 = area
    for _ in range(50):
        placed: list[tuple[tuple[float, float], float, float]] = []
        for lx, ly in sizes:
            r = 0.5 * np.hypot(lx, ly)
            for _ in range(2000):
                cx = rng.uniform(x0 + r, x1 - r)
                cy = rng.uniform(y0 + r, y1 - r)
                if all(np.hypot(cx - px, cy - py) > r + pr + gap for (px, py), _, pr in placed):
                    placed.append(((cx, cy), rng.uniform(-np.pi / 2, np.pi / 2), r))
                    break
            else:
                break
        if len(placed) == len(sizes):
            return [(c, yaw) for c, yaw, _ in placed]
    raise InvalidInputError(
        "the objects do not fit in the scene area: enlarge `extent` or pass fewer `box_heights_m`"
    )


def terrain_scene(
    seed: int = 0,
    *,
    kind: str = "objects",
    extent: tuple[float, float, float, float] = (-0.6, 0.6, -0.45, 0.45),
    roughness_m: float = 0.0015,
    box_heights_m: Sequence[float] | None = None,
) -> TerrainScene:
    """Build a terrain scene like the paper's experiments, deterministic by ``seed``.

    Parameters
    ----------
    seed : int
        Seeds the ground and the placement, sizes and turns of the objects.
    kind : {"objects", "log", "plywood", "flat"}
        ``"objects"``: boxes of several heights, 2 and 3 cm (below the 4 cm fine threshold) and
        5, 7, 10 and 14 cm (above), 6-20 cm wide (Figure 4(a, d)). ``"log"``: a rectangular
        aluminium log, 50 cm x 6 cm x 6 cm (Figure 4(b)). ``"plywood"``: a 60 x 45 cm plywood
        board, 12 mm thick, carrying 15 rectangular sticks 2 cm wide, 30-40 cm long and 2-5 cm
        high (Figure 4(c); its tops are partly below, partly above the threshold). ``"flat"``:
        the ground alone (for noise measurements; pass ``roughness_m=0`` for a plane).
    extent : (xmin, xmax, ymin, ymax)
        The scene area, metres; default 1.2 m x 0.9 m centred on the origin.
    roughness_m : float
        The ground's height standard deviation, metres (default 1.5 mm: sand smoothed by hand,
        an assumption; the paper gives no figure).
    box_heights_m : sequence of float, optional
        Override the box heights of ``kind="objects"``.

    Returns
    -------
    TerrainScene

    Raises
    ------
    InvalidInputError
        An unknown ``kind``, a negative roughness, an extent too small for the objects.
    """
    if isinstance(seed, bool) or not isinstance(seed, (int, np.integer)):
        raise InvalidTypeError(f"`seed` must be an int, got {type(seed).__name__}")
    if kind not in SCENE_KINDS:
        raise InvalidInputError(f"`kind` must be one of {SCENE_KINDS}, got {kind!r}")
    ext = tuple(float(v) for v in extent)
    if len(ext) != 4 or not np.all(np.isfinite(ext)) or ext[0] >= ext[1] or ext[2] >= ext[3]:
        raise InvalidInputError(f"`extent` must be (xmin, xmax, ymin, ymax), got {extent}")
    rough = float(roughness_m)
    if not np.isfinite(rough) or rough < 0:
        raise InvalidInputError(f"`roughness_m` must be finite and >= 0, got {roughness_m}")
    rng = np.random.default_rng([int(seed), SCENE_KINDS.index(kind)])
    ground = _ground(rng, rough)
    # Objects sit 1 cm into the sand so that the rough ground never shows through their base.
    sink = 0.01
    # Keep objects in the central part, which a Kinect 1 m above sees whole.
    x0, x1, y0, y1 = ext
    mx, my = 0.12 * (x1 - x0), 0.12 * (y1 - y0)
    area = (x0 + mx, x1 - mx, y0 + my, y1 - my)
    objects: list[SceneObject] = []
    if kind == "objects":
        heights = (
            list(box_heights_m)
            if box_heights_m is not None
            else [0.02, 0.03, 0.05, 0.07, 0.10, 0.14]
        )
        sizes = [tuple(rng.uniform(0.06, 0.20, 2)) for _ in heights]
        for i, ((c, yaw), h, s) in enumerate(zip(_place(rng, sizes, area), heights, sizes)):
            h = check_positive(h, "box_heights_m")
            objects.append(SceneObject(i + 1, f"box-{i + 1}", c, s, yaw, -sink, h, _PALETTE[i % 8]))
    elif kind == "log":
        ((c, yaw),) = _place(rng, [(0.50, 0.06)], area)
        objects.append(
            SceneObject(1, "aluminium-log", c, (0.50, 0.06), yaw, -sink, 0.06, (180, 185, 190))
        )
    elif kind == "plywood":
        board = (0.60, 0.45)
        c = (float(rng.uniform(-0.05, 0.05)), float(rng.uniform(-0.03, 0.03)))
        yaw = float(rng.uniform(-0.3, 0.3))
        top = 0.012
        objects.append(SceneObject(1, "plywood-board", c, board, yaw, -sink, top, (205, 170, 115)))
        cw, sw = np.cos(yaw), np.sin(yaw)
        for j in range(15):
            # 15 sticks across the board's length, 4 cm apart (2 cm sticks, 2 cm gaps).
            u = -0.28 + 0.04 * j
            length = float(rng.uniform(0.30, 0.40))
            v = float(rng.uniform(-(0.45 - length) / 2, (0.45 - length) / 2))
            h = float(rng.uniform(0.02, 0.05))
            centre = (c[0] + cw * u - sw * v, c[1] + sw * u + cw * v)
            objects.append(
                SceneObject(
                    j + 2,
                    f"stick-{j + 1:02d}",
                    centre,
                    (0.02, length),
                    yaw,
                    top,
                    top + h,
                    _PALETTE[j % 8],
                )
            )
    return TerrainScene(kind, int(seed), ext, objects, rough, ground)
