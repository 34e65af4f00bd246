"""An independent family of Kinect + laser terrain cases for the fusion's robustness benchmark.

Written apart from ``rangefuse.simulate`` (whose scenes and seeds the fusion's rules were first
chosen on): its own height-field scenes, its own Kinect and laser models, its own poses.

Scene: a ground (flat, sloped by up to 10 degrees, or rippled by a few mm) with boxes,
half-cylinders, domes and rocks 4-15 cm high standing on it. Everything is a height field
``z = h(x, y)`` in a world frame whose z is up (vertical walls are the steps of the field).

Kinect: a VGA pinhole (f = 580 px) 0.8-1.3 m above the ground, pitched 0-20 degrees, any yaw;
the true depth is rasterised from a 2 mm mesh of the field, turned into raw disparity
(``1/z = a raw + b``), averaged over the 9x9 correlation window (a reading needs 60 % of the
window), given Gaussian noise of 0.5-1 raw units and rounded to whole raw units (about 3 mm at
1 m); 0.2 % of the pixels drop out and the right 8 columns never hold data. It is given to the
fusion as a depth image, as a cloud in its camera frame, or as a z-up world cloud (levelled, the
ground near z = 0, any yaw and x-y offset).

Laser: a line scanner 0.3-0.6 m above the ground on a stage of any direction, one fan of rays
per stage step, each ray meeting the first surface along it (exact on the field's 0.25 mm
profile), with 1-2 mm of Gaussian noise along the ray. It covers a rectangle of 10-100 % of the
Kinect's ground footprint (at most 1.2 M points: fine spacings go with small areas), spacing
0.5-5 mm each way, and its points are given in the scanner's own frame tilted by up to 20
degrees, turned by any yaw and shifted anywhere within the scene, as a grid of profiles x
angles (``profile``, ``angle_deg``) or as a plain cloud. Units m or mm, each cloud its own.

Ground truth: ``t_kinect_laser`` (the laser's frame into the Kinect input's), and a 1 mm mesh
of the field over the laser's footprint in the Kinect input's frame.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any, Optional

import cv2
import numpy as np

FX = FY = 580.0
CX, CY = 319.5, 239.5
WIDTH, HEIGHT = 640, 480
RAW_A, RAW_B = -0.0030711016, 3.3309495161  # 1/z = a raw + b (1/m), a Kinect v1 fit
MAX_LASER_POINTS = 1_200_000


# --------------------------------------------------------------------------------------------
# the scene: a height field


@dataclass(frozen=True)
class Obj:
    kind: str  # box, halfcyl, dome, rock
    cx: float
    cy: float
    yaw: float
    a: float  # half length (m)
    b: float  # half width (m)
    h: float  # height (m)
    salt: float


@dataclass(frozen=True)
class Ground:
    kind: str  # flat, sloped, rippled
    gx: float  # slope gradient dz/dx, dz/dy
    gy: float
    amp: float
    wave: float
    wdir: float


def ground_height(g: Ground, x: np.ndarray, y: np.ndarray) -> np.ndarray:
    z = g.gx * x + g.gy * y
    if g.kind == "rippled":
        u = x * math.cos(g.wdir) + y * math.sin(g.wdir)
        v = -x * math.sin(g.wdir) + y * math.cos(g.wdir)
        z = z + g.amp * np.sin(2 * np.pi * u / g.wave) * (0.6 + 0.4 * np.cos(2 * np.pi * v / 0.37))
    return z


def object_top(o: Obj, g: Ground, x: np.ndarray, y: np.ndarray) -> np.ndarray:
    """The object's surface height at (x, y); -inf outside its footprint."""
    c, s = math.cos(o.yaw), math.sin(o.yaw)
    u = (x - o.cx) * c + (y - o.cy) * s
    v = -(x - o.cx) * s + (y - o.cy) * c
    base = float(ground_height(g, np.array(o.cx), np.array(o.cy)))
    out = np.full(np.shape(x), -np.inf)
    if o.kind == "box":
        inside = (np.abs(u) <= o.a) & (np.abs(v) <= o.b)
        out[inside] = base + o.h
    elif o.kind == "halfcyl":  # lying along u, radius h
        inside = (np.abs(u) <= o.a) & (np.abs(v) < o.h)
        out[inside] = base + np.sqrt(o.h**2 - v[inside] ** 2)
    elif o.kind == "dome":  # a spherical cap of footprint radius a, height h
        r2 = u**2 + v**2
        big_r = (o.a**2 + o.h**2) / (2 * o.h)
        inside = r2 < o.a**2
        out[inside] = base + np.sqrt(big_r**2 - r2[inside]) - (big_r - o.h)
    else:  # rock: a lumpy half-ellipsoid
        q = (u / o.a) ** 2 + (v / o.b) ** 2
        ang = np.arctan2(v, u)
        lump = 1 + 0.12 * np.sin(3 * ang + o.salt) + 0.06 * np.cos(5 * ang + 2 * o.salt)
        q = q / lump**2
        inside = q < 1
        out[inside] = base + o.h * np.sqrt(1 - q[inside]) * (
            0.9 + 0.1 * np.cos(7 * u[inside] / o.a)
        )
    return out


@dataclass(frozen=True)
class Scene:
    ground: Ground
    objects: tuple

    def height(self, x: np.ndarray, y: np.ndarray) -> np.ndarray:
        z = ground_height(self.ground, x, y)
        for o in self.objects:
            z = np.maximum(z, object_top(o, self.ground, x, y))
        return z

    def mesh(self, x0: float, x1: float, y0: float, y1: float, cell: float):
        """(vertices (N, 3), triangles (M, 3) uint32) of the field over a box, world frame."""
        xs = np.arange(x0, x1 + cell, cell)
        ys = np.arange(y0, y1 + cell, cell)
        xx, yy = np.meshgrid(xs, ys)
        zz = self.height(xx, yy)
        v = np.column_stack([xx.ravel(), yy.ravel(), zz.ravel()])
        nx = len(xs)
        i = np.arange(len(ys) - 1)[:, None] * nx + np.arange(nx - 1)[None, :]
        i = i.ravel()
        tri = np.concatenate(
            [np.column_stack([i, i + 1, i + nx]), np.column_stack([i + 1, i + nx + 1, i + nx])]
        )
        return v, tri.astype(np.uint32)


# --------------------------------------------------------------------------------------------
# poses


def rot(axis: str, a: float) -> np.ndarray:
    c, s = math.cos(a), math.sin(a)
    if axis == "x":
        return np.array([[1, 0, 0], [0, c, -s], [0, s, c]])
    if axis == "y":
        return np.array([[c, 0, s], [0, 1, 0], [-s, 0, c]])
    return np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]])


def rigid(r: np.ndarray, t: Any) -> np.ndarray:
    m = np.eye(4)
    m[:3, :3] = r
    m[:3, 3] = t
    return m


def apply(t: np.ndarray, p: np.ndarray) -> np.ndarray:
    return p @ t[:3, :3].T + t[:3, 3]


def camera_pose(height: float, tilt: float, yaw: float, tilt_dir: float) -> np.ndarray:
    """``t_world_camera`` of a camera ``height`` above the origin looking down, tilted."""
    down = np.array([[1.0, 0, 0], [0, -1.0, 0], [0, 0, -1.0]])  # x right, y down, z forward
    r = rot("z", yaw) @ rot("z", tilt_dir) @ rot("x", tilt) @ rot("z", -tilt_dir) @ down
    return rigid(r, [0.0, 0.0, height])


# --------------------------------------------------------------------------------------------
# sensors


def kinect_depth(scene: Scene, t_world_cam: np.ndarray, noise: float, rng) -> np.ndarray:
    """The Kinect's depth image (metres, 0 = no reading) and the field it saw."""
    from rangefuse.camera import Intrinsics
    from rangefuse.evaluation import mesh_depth

    k = Intrinsics(fx=FX, fy=FY, cx=CX, cy=CY, width=WIDTH, height=HEIGHT)
    # the footprint of the view on the plane z = 0, padded for relief and slope
    u, v = np.meshgrid([0, WIDTH], [0, HEIGHT])
    rays = np.column_stack([(u.ravel() - CX) / FX, (v.ravel() - CY) / FY, np.ones(4)])
    d = rays @ t_world_cam[:3, :3].T
    o = t_world_cam[:3, 3]
    hit = o + d * (-o[2] / d[:, 2])[:, None] if np.all(d[:, 2] < 0) else None
    assert hit is not None
    lo, hi = hit[:, :2].min(axis=0) - 0.3, hit[:, :2].max(axis=0) + 0.3
    verts, tri = scene.mesh(lo[0], hi[0], lo[1], hi[1], 0.002)
    depth = np.asarray(mesh_depth((verts, tri), np.linalg.inv(t_world_cam), k))
    valid = np.isfinite(depth) & (depth > 0.4) & (depth < 5.0)
    raw = np.where(valid, (1.0 / np.where(valid, depth, 1.0) - RAW_B) / RAW_A, 0.0)
    # the 9x9 correlation window: disparity averaged over the valid pixels of the box
    w = cv2.boxFilter(valid.astype(np.float64), -1, (9, 9), normalize=True)
    s = cv2.boxFilter(raw * valid, -1, (9, 9), normalize=True)
    ok = valid & (w >= 0.6)
    raw_w = np.where(ok, s / np.maximum(w, 1e-9), 0.0)
    raw_n = np.rint(raw_w + rng.normal(0.0, 0.5 * noise, raw_w.shape))
    z = 1.0 / (RAW_A * raw_n + RAW_B)
    ok &= rng.random(ok.shape) > 0.002
    ok[:, WIDTH - 8 :] = False
    return np.where(ok & (z > 0), z, 0.0)


@dataclass
class LaserGrid:
    """A line scan as the fusion takes it: points with their profile and fan angle."""

    points: np.ndarray
    profile: np.ndarray
    angle_deg: np.ndarray
    units: str


def laser_scan(
    scene: Scene,
    center: np.ndarray,
    stage_dir: float,
    length: float,
    width: float,
    head_m: float,
    step_x: float,
    step_y: float,
    noise_m: float,
    rng,
):
    """A push-broom line scan of the rectangle ``length`` x ``width`` around ``center``.

    Returns ``(points in the scanner frame (m), profile, angle_deg, t_world_scanner)``; the
    scanner frame: x along the stage, y across it, z up, origin at the first profile's head.
    """
    ux = np.array([math.cos(stage_dir), math.sin(stage_dir)])
    uy = np.array([-ux[1], ux[0]])
    base = float(scene.height(np.array(center[0]), np.array(center[1])))
    z_head = base + head_m
    n_prof = max(2, int(length / step_x) + 1)
    half_angle = math.atan2(width / 2, head_m)
    dang = step_y / head_m
    angles = np.arange(-half_angle, half_angle + 1e-12, dang)
    # each profile's field, sampled at 0.25 mm across the stage (wider than the fan's reach)
    ys = np.arange(-(width / 2 + 0.08), width / 2 + 0.08, 0.00025)
    start = np.asarray(center, float) - ux * length / 2
    pts, prof, ang = [], [], []
    for i in range(n_prof):
        o = start + ux * (i * step_x)
        x = o[0] + ys * uy[0]
        y = o[1] + ys * uy[1]
        z = scene.height(x, y)
        # a ray at fan angle th (from the nadir, positive towards +ys) meets the first sample
        # whose angle seen from the head reaches th, on each side of the nadir
        phi = np.arctan2(ys, z_head - z)
        for side in (1, -1):
            sel = ys >= 0 if side > 0 else ys <= 0
            yy, zz, pp = ys[sel], z[sel], side * phi[sel]
            if side < 0:
                yy, zz, pp = yy[::-1], zz[::-1], pp[::-1]
            env = np.maximum.accumulate(pp)
            th = side * angles[(side * angles) >= 0] if side > 0 else -angles[angles < 0]
            j = np.searchsorted(env, th, side="left")
            good = (j > 0) & (j < len(yy))
            j, th_s = j[good], th[good]
            a = np.column_stack([yy[j - 1], zz[j - 1]])
            b = np.column_stack([yy[j], zz[j]])
            dray = np.column_stack([side * np.sin(th_s), -np.cos(th_s)])
            s = np.array([0.0, z_head])
            e = b - a
            den = e[:, 0] * dray[:, 1] - e[:, 1] * dray[:, 0]
            t = ((s[0] - a[:, 0]) * dray[:, 1] - (s[1] - a[:, 1]) * dray[:, 0]) / np.where(
                np.abs(den) > 1e-15, den, 1e-15
            )
            t = np.clip(t, 0, 1)
            hit = a + e * t[:, None]
            r = np.hypot(hit[:, 0], z_head - hit[:, 1])
            r = r + rng.normal(0.0, noise_m, len(r))
            yl = side * np.sin(th_s) * r
            zl = -np.cos(th_s) * r
            pts.append(np.column_stack([np.full(len(r), i * step_x), yl, zl]))
            prof.append(np.full(len(r), i, np.int32))
            ang.append(np.degrees(side * th_s))
    p = np.concatenate(pts)
    t_world_scanner = np.eye(4)
    t_world_scanner[:2, 0] = ux
    t_world_scanner[:2, 1] = uy
    t_world_scanner[:3, 3] = [start[0], start[1], z_head]
    return p, np.concatenate(prof), np.concatenate(ang), t_world_scanner


# --------------------------------------------------------------------------------------------
# cases


@dataclass
class Case:
    """One benchmark case: the inputs as a user would give them, and the truth."""

    seed: int
    kinect: Any  # a depth-image object, or (N, 3) points
    laser: Any  # a LaserGrid, or (L, 3) points
    kinect_units: str
    laser_units: str
    t_kinect_laser: np.ndarray  # metres, laser frame -> Kinect input frame
    truth_mesh: tuple  # (vertices (N, 3) metres in the Kinect input frame, triangles)
    params: dict
    kinect_origin: Optional[np.ndarray] = None  # the sensor in the Kinect input frame, metres
    t_world_input: Optional[np.ndarray] = None  # the Kinect input frame (metres) in the world
    laser_box: Optional[tuple] = None  # (x0, y0, x1, y1) of the laser's rectangle, world


def _objects(rng, fx0, fx1, fy0, fy1, n: int) -> list:
    kinds = ("box", "halfcyl", "dome", "rock")
    out = []
    for _ in range(n):
        kind = kinds[int(rng.integers(4))]
        h = rng.uniform(0.04, 0.15)
        a = rng.uniform(0.03, 0.09) if kind != "halfcyl" else rng.uniform(0.04, 0.10)
        b = rng.uniform(0.03, 0.09)
        if kind == "dome":
            h = min(h, 0.95 * a)
        if kind == "halfcyl":
            h = min(h, 0.10)
        out.append(
            Obj(
                kind,
                rng.uniform(fx0, fx1),
                rng.uniform(fy0, fy1),
                rng.uniform(0, np.pi),
                a,
                b,
                h,
                rng.uniform(0, 6.3),
            )  # fmt: skip
        )
    return out


def make_case(seed: int, **over: Any) -> Case:
    """The case of ``seed`` (deterministic). ``over`` sets any of ``ground``, ``tilt_deg``,
    ``step_x_mm``, ``step_y_mm``, ``coverage``, ``laser_tilt_deg``, ``laser_yaw_deg``,
    ``frame``, ``kinect_units``, ``laser_units``, ``laser_grid`` instead of its draw (the other
    draws stay those of the seed)."""
    rng = np.random.default_rng(10_000 + seed)

    def pick(name: str, value: Any) -> Any:
        return over.get(name, value)

    gkind = pick("ground", ("flat", "sloped", "rippled")[seed % 3])
    slope = math.radians(rng.uniform(2, 10)) if gkind == "sloped" else 0.0
    sdir = rng.uniform(0, 2 * np.pi)
    ground = Ground(
        gkind, math.tan(slope) * math.cos(sdir), math.tan(slope) * math.sin(sdir),
        rng.uniform(0.002, 0.006), rng.uniform(0.06, 0.2), rng.uniform(0, np.pi),
    )  # fmt: skip
    height = rng.uniform(0.8, 1.3)
    tilt = math.radians(pick("tilt_deg", rng.uniform(0, 20)))
    t_world_cam = camera_pose(height, tilt, rng.uniform(0, 2 * np.pi), rng.uniform(0, 2 * np.pi))
    # the Kinect's ground footprint (the plane z = 0)
    u, v = np.meshgrid([40, WIDTH - 48], [40, HEIGHT - 40])
    rays = np.column_stack([(u.ravel() - CX) / FX, (v.ravel() - CY) / FY, np.ones(4)])
    d = rays @ t_world_cam[:3, :3].T
    o = t_world_cam[:3, 3]
    corners = (o + d * (-o[2] / d[:, 2])[:, None])[:, :2]
    fp_area = 0.5 * abs(
        np.dot(corners[[0, 1, 3, 2], 0], np.roll(corners[[0, 1, 3, 2], 1], 1))
        - np.dot(corners[[0, 1, 3, 2], 1], np.roll(corners[[0, 1, 3, 2], 0], 1))
    )
    # laser spacing 0.5-5 mm each way (log-uniform), coverage 10-100 % within the point cap
    step_x = math.exp(rng.uniform(math.log(0.0005), math.log(0.005)))
    step_y = math.exp(rng.uniform(math.log(0.0005), math.log(0.005)))
    step_x, step_y = (
        0.001 * pick("step_x_mm", 1000 * step_x),
        0.001 * pick("step_y_mm", 1000 * step_y),
    )
    cap = MAX_LASER_POINTS * step_x * step_y / fp_area
    coverage = pick("coverage", rng.uniform(0.10, min(1.0, max(0.10, cap))))
    # a rectangle of that area, inside the footprint's inscribed box
    inner_lo = np.sort(corners, axis=0)[1]
    inner_hi = np.sort(corners, axis=0)[2]
    span = inner_hi - inner_lo
    stage_dir = rng.uniform(0, 2 * np.pi)
    area = coverage * fp_area
    aspect = rng.uniform(0.6, 1.6)
    length, width = math.sqrt(area * aspect), math.sqrt(area / aspect)
    center = inner_lo + span * rng.uniform(0.3, 0.7, 2)
    ux = np.array([math.cos(stage_dir), math.sin(stage_dir)])
    uy = np.array([-ux[1], ux[0]])
    # objects: most inside the laser's rectangle, some outside (seen by the Kinect alone)
    n_in = int(rng.integers(1, 5))
    objs = []
    for ob in _objects(rng, -0.35, 0.35, -0.35, 0.35, n_in):
        su, sv = ob.cx * length / 0.9, ob.cy * width / 0.9
        p = center + ux * su + uy * sv
        objs.append(Obj(ob.kind, p[0], p[1], ob.yaw, ob.a, ob.b, ob.h, ob.salt))
    lo, hi = corners.min(axis=0), corners.max(axis=0)
    objs += _objects(rng, lo[0], hi[0], lo[1], hi[1], int(rng.integers(0, 3)))
    scene = Scene(ground, tuple(objs))
    noise = rng.uniform(1.0, 2.0)
    depth = kinect_depth(scene, t_world_cam, noise, rng)
    head = rng.uniform(0.3, 0.6)
    lp, prof, ang, t_world_scanner = laser_scan(
        scene, center, stage_dir, length, width, head, step_x, step_y, 0.001 * noise, rng
    )
    # the laser's own frame: the scanner frame tilted by up to 20 deg, any yaw and offset
    lt = math.radians(pick("laser_tilt_deg", rng.uniform(0, 20)))
    lyaw = math.radians(pick("laser_yaw_deg", math.degrees(rng.uniform(0, 2 * np.pi))))
    t_scanner_laser = rigid(
        rot("z", lyaw) @ rot("x", lt) @ rot("z", rng.uniform(0, 6.3)),
        rng.uniform(-0.5, 0.5, 3),
    )
    laser_m = apply(np.linalg.inv(t_scanner_laser), lp)
    t_world_laser = t_world_scanner @ t_scanner_laser

    frame = pick("frame", ("depth", "camera", "world")[(seed // 3) % 3])
    kunits = pick("kinect_units", ("m", "mm")[int(rng.integers(2))])
    lunits = kunits if rng.random() < 0.7 else ("m", "mm")[int(rng.integers(2))]
    lunits = pick("laser_units", lunits)
    ks, ls = (1000.0 if kunits == "mm" else 1.0), (1000.0 if lunits == "mm" else 1.0)
    from rangefuse.camera import Intrinsics
    from rangefuse.depth import depth_to_points

    k = Intrinsics(fx=FX, fy=FY, cx=CX, cy=CY, width=WIDTH, height=HEIGHT)
    origin: Optional[np.ndarray] = np.zeros(3)
    if frame == "depth":
        kin: Any = _DepthFrame(depth * ks, k)
        t_input_world = np.linalg.inv(t_world_cam)
    else:
        cam_pts, _ = depth_to_points(depth, k)
        cam_pts = np.asarray(cam_pts)
        if frame == "camera":
            t_input_world = np.linalg.inv(t_world_cam)
        else:  # levelled, the ground near z = 0 under the camera, any yaw and offset
            t_input_world = rigid(rot("z", rng.uniform(0, 2 * np.pi)), [*rng.uniform(-3, 3, 2), 0])
            origin = apply(t_input_world, t_world_cam[:3, 3][None])[0]
        kin = apply(t_input_world @ t_world_cam, cam_pts) * ks
    las: Any = laser_m * ls
    grid = bool(pick("laser_grid", rng.random() < 0.7))
    if grid:
        las = LaserGrid(laser_m * ls, prof, ang, lunits)
    fl = np.array([[-length / 2, -width / 2], [length / 2, width / 2]])
    box = np.array([center + fl[0, 0] * ux + s * uy for s in fl[:, 1]]
                   + [center + fl[1, 0] * ux + s * uy for s in fl[:, 1]])  # fmt: skip
    b0, b1 = box.min(0) - 0.01, box.max(0) + 0.01
    tv, tt = scene.mesh(b0[0], b1[0], b0[1], b1[1], 0.001)
    params = dict(
        ground=gkind, slope_deg=math.degrees(slope), kinect_height_m=height,
        tilt_deg=math.degrees(tilt), laser_tilt_deg=math.degrees(lt), frame=frame,
        kinect_units=kunits, laser_units=lunits, step_x_mm=1000 * step_x,
        step_y_mm=1000 * step_y, coverage=coverage, objects=[o.kind for o in objs],
        noise=noise, laser_grid=grid, laser_points=len(laser_m),
        laser_yaw_deg=math.degrees(lyaw),
    )  # fmt: skip
    return Case(
        seed,
        kin,
        las,
        kunits,
        lunits,
        t_input_world @ t_world_laser,
        (apply(t_input_world, tv), tt),
        params,
        None if frame == "depth" else origin,
        np.linalg.inv(t_input_world),
        (float(b0[0]), float(b0[1]), float(b1[0]), float(b1[1])),
    )


@dataclass
class _DepthFrame:
    depth: np.ndarray
    intrinsics: Any
