"""Ray casting on a terrain scene, vectorised over rays (numpy; no loop over rays).

Objects are prisms (oriented boxes): the slab method in each box's own frame, after a cheap
test that keeps only the rays passing within the box's bounding circle. The ground is a smooth
height field: the ray parameter is found by fixed-point iteration t <- (g(x(t), y(t)) - o_z)/d_z
from the plane z = 0, which converges because the ground's slopes times the rays' horizontal
slope are well below 1 (sand a few mm high over waves of 4 cm and more). The ground is read
from a grid cached per scene (2 mm, bilinear), within a few micrometres of the analytic surface.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .scene import SceneObject, TerrainScene

_GROUND_STEP_M = 0.002
_GROUND_MARGIN_M = 0.2
_GROUND_ITERATIONS = 4
_BIG = 1e15

_GRID_CACHE: dict[int, tuple[TerrainScene, _GroundGrid]] = {}


@dataclass(frozen=True)
class Hits:
    """Where rays first meet the surface.

    ``t``: ray parameter of the hit (units of the directions' length; ``inf`` for none),
    ``label``: -1 none, 0 ground, else the object id; ``normal``: (N, 3) unit outward normal.
    """

    t: np.ndarray
    label: np.ndarray
    normal: np.ndarray


@dataclass(frozen=True)
class _GroundGrid:
    x0: float
    y0: float
    step: float
    z: np.ndarray  # (ny, nx)
    gx: np.ndarray
    gy: np.ndarray

    def _weights(self, x: np.ndarray, y: np.ndarray):
        ny, nx = self.z.shape
        fx = np.clip((x - self.x0) / self.step, 0, nx - 1.000001)
        fy = np.clip((y - self.y0) / self.step, 0, ny - 1.000001)
        ix = fx.astype(np.intp)
        iy = fy.astype(np.intp)
        return iy * nx + ix, nx, fx - ix, fy - iy

    @staticmethod
    def _lerp(a: np.ndarray, flat, nx, wx, wy) -> np.ndarray:
        v = a.ravel()
        top = np.take(v, flat) * (1 - wx) + np.take(v, flat + 1) * wx
        bot = np.take(v, flat + nx) * (1 - wx) + np.take(v, flat + nx + 1) * wx
        return top * (1 - wy) + bot * wy

    def height(self, x: np.ndarray, y: np.ndarray) -> np.ndarray:
        return self._lerp(self.z, *self._weights(x, y))

    def normal(self, x: np.ndarray, y: np.ndarray) -> np.ndarray:
        w = self._weights(x, y)
        n = np.column_stack([-self._lerp(self.gx, *w), -self._lerp(self.gy, *w), np.ones(x.size)])
        return n / np.linalg.norm(n, axis=1, keepdims=True)


def ground_grid(scene: TerrainScene) -> _GroundGrid:
    """The scene's ground on a 2 mm grid over its extent plus 0.2 m (cached per scene); beyond it
    the ground continues with its edge values."""
    hit = _GRID_CACHE.get(id(scene))
    if hit is not None and hit[0] is scene:
        return hit[1]
    x0, x1, y0, y1 = scene.extent
    m, s = _GROUND_MARGIN_M, _GROUND_STEP_M
    xs = np.arange(x0 - m, x1 + m + s, s)
    ys = np.arange(y0 - m, y1 + m + s, s)
    # cos(kx x + ky y + phi) = cos(kx x) cos(ky y + phi) - sin(kx x) sin(ky y + phi): outer
    # products of 1-D tables, much cheaper than a cosine per grid point.
    g = scene._ground
    z = np.zeros((ys.size, xs.size))
    gx = np.zeros_like(z)
    gy = np.zeros_like(z)
    for a, (kx, ky), ph in zip(g.amplitudes, g.wavevectors, g.phases):
        cx, sx = np.cos(kx * xs), np.sin(kx * xs)
        cy, sy = np.cos(ky * ys + ph), np.sin(ky * ys + ph)
        z += a * (np.outer(cy, cx) - np.outer(sy, sx))
        sin_t = np.outer(cy, sx) + np.outer(sy, cx)
        gx -= (a * kx) * sin_t
        gy -= (a * ky) * sin_t
    grid = _GroundGrid(float(xs[0]), float(ys[0]), s, z, gx, gy)
    if len(_GRID_CACHE) > 8:
        _GRID_CACHE.clear()
    _GRID_CACHE[id(scene)] = (scene, grid)
    return grid


class _Segments:
    """Per ray, the ground-plane bounding box of the part of the ray inside the z range of all
    objects: a cheap first test before the exact one, shared by every object."""

    def __init__(self, scene: TerrainScene, o: np.ndarray, d: np.ndarray, t_max: np.ndarray):
        zlo = min((ob.base for ob in scene.objects), default=0.0)
        zhi = max((ob.height for ob in scene.objects), default=0.0)
        dz = d[:, 2]
        safe = np.where(np.abs(dz) < 1e-12, 1e-12, dz)
        ta = (zhi - o[:, 2]) / safe
        tb = (zlo - o[:, 2]) / safe
        lo = np.clip(np.minimum(ta, tb), 0.0, t_max)
        hi = np.clip(np.maximum(ta, tb), 0.0, t_max)
        xa, xb = o[:, 0] + lo * d[:, 0], o[:, 0] + hi * d[:, 0]
        ya, yb = o[:, 1] + lo * d[:, 1], o[:, 1] + hi * d[:, 1]
        self.xmin, self.xmax = np.minimum(xa, xb), np.maximum(xa, xb)
        self.ymin, self.ymax = np.minimum(ya, yb), np.maximum(ya, yb)
        self.live = hi > 0

    def near(self, obj: SceneObject) -> np.ndarray:
        x0, y0, x1, y1 = obj.bounding_box
        return np.flatnonzero(
            (self.xmax >= x0)
            & (self.xmin <= x1)
            & (self.ymax >= y0)
            & (self.ymin <= y1)
            & self.live
        )


def _candidates(obj: SceneObject, o: np.ndarray, d: np.ndarray, t_max: np.ndarray) -> np.ndarray:
    """Indices of rays that pass within the box's bounding circle while inside its z range."""
    dz = d[:, 2]
    safe = np.where(np.abs(dz) < 1e-12, 1e-12, dz)
    ta = (obj.height - o[:, 2]) / safe
    tb = (obj.base - o[:, 2]) / safe
    lo = np.clip(np.minimum(ta, tb), 0.0, t_max)
    hi = np.clip(np.maximum(ta, tb), 0.0, t_max)
    cx, cy = obj.center
    ax = o[:, 0] + lo * d[:, 0] - cx
    ay = o[:, 1] + lo * d[:, 1] - cy
    bx = (hi - lo) * d[:, 0]
    by = (hi - lo) * d[:, 1]
    bb = bx * bx + by * by
    s = np.clip(-(ax * bx + ay * by) / np.where(bb > 0, bb, 1.0), 0.0, 1.0)
    ex, ey = ax + s * bx, ay + s * by
    r = 0.5 * np.hypot(*obj.size) + 1e-9
    return np.flatnonzero((ex * ex + ey * ey <= r * r) & (hi > 0))


def _near(
    obj: SceneObject, seg: _Segments, o: np.ndarray, d: np.ndarray, t_max: np.ndarray
) -> np.ndarray:
    first = seg.near(obj)
    if first.size == 0:
        return first
    return first[_candidates(obj, o[first], d[first], t_max[first])]


def _slab(obj: SceneObject, o: np.ndarray, d: np.ndarray):
    """Entry and exit parameters of rays (o, d) through the box, and the entry face's normal."""
    c, s = np.cos(obj.yaw), np.sin(obj.yaw)
    px, py = o[:, 0] - obj.center[0], o[:, 1] - obj.center[1]
    lo_ = [c * px + s * py, -s * px + c * py, o[:, 2] - 0.5 * (obj.base + obj.height)]
    ld = [c * d[:, 0] + s * d[:, 1], -s * d[:, 0] + c * d[:, 1], d[:, 2]]
    half = [obj.size[0] / 2, obj.size[1] / 2, (obj.height - obj.base) / 2]
    t_in = np.full(o.shape[0], -np.inf)
    t_out = np.full(o.shape[0], np.inf)
    axis = np.zeros(o.shape[0], dtype=np.int8)
    for k in range(3):
        dk = ld[k]
        safe = np.where(np.abs(dk) < 1e-15, np.copysign(1e-15, dk), dk)
        t1 = (-half[k] - lo_[k]) / safe
        t2 = (half[k] - lo_[k]) / safe
        tmin = np.minimum(t1, t2)
        tmax = np.maximum(t1, t2)
        better = tmin > t_in
        axis[better] = k
        t_in = np.maximum(t_in, tmin)
        t_out = np.minimum(t_out, tmax)
    # Outward normal of the entry face, in the box frame, then turned into the world.
    sign = -np.sign(np.choose(axis, ld))
    n_local = np.zeros((o.shape[0], 3))
    n_local[np.arange(o.shape[0]), axis] = sign
    n = np.column_stack(
        [
            c * n_local[:, 0] - s * n_local[:, 1],
            s * n_local[:, 0] + c * n_local[:, 1],
            n_local[:, 2],
        ]
    )
    return t_in, t_out, n


def cast(scene: TerrainScene, origins: np.ndarray, dirs: np.ndarray) -> Hits:
    """First hits of rays ``origins + t * dirs`` (both (N, 3), world frame) on the surface."""
    o = np.broadcast_to(np.asarray(origins, float), dirs.shape)
    d = np.asarray(dirs, float)
    n_rays = d.shape[0]
    t = np.full(n_rays, np.inf)
    label = np.full(n_rays, -1, dtype=np.int32)
    normal = np.zeros((n_rays, 3))
    # Ground.
    grid = ground_grid(scene)
    down = np.flatnonzero(d[:, 2] < -1e-12)
    if down.size:
        od, dd = o[down], d[down]
        tg = -od[:, 2] / dd[:, 2]
        for _ in range(_GROUND_ITERATIONS):
            x = od[:, 0] + tg * dd[:, 0]
            y = od[:, 1] + tg * dd[:, 1]
            tg = (grid.height(x, y) - od[:, 2]) / dd[:, 2]
        ok = tg > 0
        down, tg = down[ok], tg[ok]
        t[down] = tg
        label[down] = 0
        normal[down] = grid.normal(o[down, 0] + tg * d[down, 0], o[down, 1] + tg * d[down, 1])
    # Objects: keep the nearest entry.
    t_max = np.where(np.isfinite(t), t, _BIG)
    seg = _Segments(scene, o, d, t_max)
    for obj in scene.objects:
        idx = _near(obj, seg, o, d, t_max)
        if idx.size == 0:
            continue
        t_in, t_out, n = _slab(obj, o[idx], d[idx])
        hit = (t_in <= t_out) & (t_out > 0) & (t_in < t[idx])
        idx, t_hit, n = idx[hit], np.maximum(t_in[hit], 0.0), n[hit]
        t[idx] = t_hit
        label[idx] = obj.id
        normal[idx] = n
    return Hits(t, label, normal)


def blocked(
    scene: TerrainScene, points: np.ndarray, normals: np.ndarray, target: np.ndarray
) -> np.ndarray:
    """Whether the segment from each surface point to ``target`` ((3,) or (N, 3)) crosses an
    object (a shadow of the projector, or the laser line hidden from the camera).

    The start is lifted 0.1 mm along the normal so that a point does not shadow itself. The
    ground does not occlude (its relief is a few mm).
    """
    start = points + 1e-4 * normals
    seg = np.broadcast_to(np.asarray(target, float), points.shape) - start
    out = np.zeros(points.shape[0], dtype=bool)
    ones = np.ones(points.shape[0])
    segs = _Segments(scene, start, seg, ones)
    for obj in scene.objects:
        idx = _near(obj, segs, start, seg, ones)
        if idx.size == 0:
            continue
        t_in, t_out, _ = _slab(obj, start[idx], seg[idx])
        out[idx[(t_in <= t_out) & (t_out > 0) & (t_in < 1.0)]] = True
    return out
