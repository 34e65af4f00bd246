"""An indoor scene for co-registration: a lecture room with rows of chairs, textured so that
keypoints can be found, and the sensors of the co-registration paper around it.

The paper's scene (its Figure 3) is a room with rows of chairs seen from the front by a
terrestrial laser scanner (Leica HDS6000, 0.14 degree grid), a Kinect and a PMD CamCube 2.0.
:func:`room_scene` builds a smaller one (default 7 m x 10 m x 3 m, six rows of chairs) so that
the Kinect's 0.4-5 m range covers the front rows and the far ones drop out as in the paper.

World frame: metres, z up, the floor at z = 0, the devices near y = 0 looking along +y.

Surfaces carry a band-limited procedural texture fixed in the world (value noise on a 3D
lattice, smoothstep-interpolated, two octaves of 7 and 23 cm cells, sharpened into blobs): smooth
at the scale of a pixel, so that the scanner's angular grid and a camera's pinhole image sample
the same pattern and SIFT finds the same blobs in both. It is an assumption of this simulation,
not a model of any real room.

:func:`coreg_simulation` puts a :class:`~rangefuse.simulate.TerrestrialScanner` and a Kinect
(:class:`~rangefuse.simulate.KinectV1`) or a time-of-flight camera
(:class:`~rangefuse.simulate.ToFCamera`) at known poses and gives the true
``t_device_reference``; :func:`write_coreg_inputs` writes the files the ``rangefuse coreg`` and
``rangefuse evaluate`` commands read.
"""

from __future__ import annotations

import math
from collections.abc import Iterator
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any, Optional, Union

import numpy as np

from ..camera import Intrinsics
from ..errors import InvalidInputError, InvalidTypeError
from ._geometry import invert, rigid, rot_x, rot_z
from ._raycast import Hits
from .kinect import KinectV1
from .tls import ScanGrid, TerrestrialScanner
from .tof import ToFCamera

__all__ = [
    "CoregSimulation",
    "RoomScene",
    "coreg_simulation",
    "room_scene",
    "write_coreg_inputs",
]

_EPS = 1e-9


def _hash3(ix: np.ndarray, iy: np.ndarray, iz: np.ndarray, salt: int) -> np.ndarray:
    """A deterministic value in [0, 1) per integer lattice point (a 64-bit integer mix)."""
    h = ix.astype(np.uint64) * np.uint64(0x9E3779B97F4A7C15)
    h ^= iy.astype(np.uint64) * np.uint64(0xC2B2AE3D27D4EB4F)
    h ^= iz.astype(np.uint64) * np.uint64(0x165667B19E3779F9) + np.uint64(salt & 0xFFFFFFFF)
    h ^= h >> np.uint64(31)
    h *= np.uint64(0xBF58476D1CE4E5B9)
    h ^= h >> np.uint64(29)
    h *= np.uint64(0x94D049BB133111EB)
    h ^= h >> np.uint64(32)
    return (h >> np.uint64(11)).astype(np.float64) / float(1 << 53)


def value_noise(points: np.ndarray, cell_m: float, salt: int) -> np.ndarray:
    """Smooth value noise in [0, 1] at world points ``(N, 3)``: random values on a cubic lattice
    of ``cell_m``, interpolated with the smoothstep weights (C1-continuous)."""
    g = points / cell_m
    i0 = np.floor(g)
    f = g - i0
    w = f * f * (3.0 - 2.0 * f)
    i0 = i0.astype(np.int64)
    out = np.zeros(points.shape[0])
    with np.errstate(over="ignore"):
        for dx in (0, 1):
            wx = w[:, 0] if dx else 1.0 - w[:, 0]
            for dy in (0, 1):
                wy = w[:, 1] if dy else 1.0 - w[:, 1]
                for dz in (0, 1):
                    wz = w[:, 2] if dz else 1.0 - w[:, 2]
                    h = _hash3(i0[:, 0] + dx, i0[:, 1] + dy, i0[:, 2] + dz, salt)
                    out += wx * wy * wz * h
    return out


def room_texture(points: np.ndarray, salt: int) -> np.ndarray:
    """The blob texture of the room's surfaces, in [0, 1] (see the module docstring)."""
    n = (
        0.45 * value_noise(points, 0.04, salt)
        + 0.35 * value_noise(points, 0.12, salt + 1)
        + 0.20 * value_noise(points, 0.35, salt + 2)
    )
    t = np.clip((n - 0.38) / 0.24, 0.0, 1.0)
    return t * t * (3.0 - 2.0 * t)


@dataclass(frozen=True, eq=False)
class RoomScene:
    """A room (the inside of a box) with chairs made of axis-aligned boxes.

    Build one with :func:`room_scene`. Implements :class:`~rangefuse.simulate.RayScene`.

    Attributes
    ----------
    kind : str
        ``"room"``.
    seed : int
        Seeds the chair layout and the texture.
    bounds : (xmin, xmax, ymin, ymax, zmin, zmax)
        The room's inner walls, metres.
    boxes : ndarray, (M, 6) float64
        ``xmin, ymin, zmin, xmax, ymax, zmax`` of every chair part, metres; label ``i + 1``.
    parts : tuple of str
        ``"seat"``, ``"back"`` or ``"post"`` per box.
    rows : tuple of (int, int)
        The box index range ``[start, stop)`` of each row of chairs (for culling).
    """

    kind: str
    seed: int
    bounds: tuple[float, float, float, float, float, float]
    boxes: np.ndarray
    parts: tuple[str, ...]
    rows: tuple[tuple[int, int], ...]
    _row_boxes: np.ndarray = field(repr=False)

    # --- RayScene ----------------------------------------------------------------------------
    def cast_rays(self, origins: np.ndarray, dirs: np.ndarray) -> Hits:
        """First hits of rays ``origins + t * dirs`` ((N, 3) each, world frame, origins inside
        the room); see :class:`~rangefuse.simulate.RayScene`. The walls, floor and ceiling have
        label 0, chair parts their box index + 1."""
        d = np.asarray(dirs, dtype=np.float64)
        o = np.ascontiguousarray(np.broadcast_to(np.asarray(origins, dtype=np.float64), d.shape))
        t, axis, sign = self._shell(o, d)
        n = d.shape[0]
        normal = np.zeros((n, 3))
        normal[np.arange(n), axis] = sign
        label = np.zeros(n, dtype=np.int32)
        self._boxes_hit(o, d, t, label, normal, t_max=None)
        return Hits(t, label, normal)

    def occluded(self, points: np.ndarray, normals: np.ndarray, target: np.ndarray) -> np.ndarray:
        """Whether a chair blocks the segment from each surface point to ``target``."""
        start = points + 1e-4 * normals
        seg = np.broadcast_to(np.asarray(target, dtype=np.float64), points.shape) - start
        t = np.full(points.shape[0], np.inf)
        label = np.zeros(points.shape[0], dtype=np.int32)
        normal = np.zeros(points.shape)
        self._boxes_hit(start, seg, t, label, normal, t_max=1.0)
        return t < 1.0

    def albedo(self, points: np.ndarray, labels: np.ndarray) -> np.ndarray:
        """Surface colours, (N, 3) float64 in 0..255: the blob texture over a base colour per
        surface (floor, walls, ceiling, seats, backs, posts)."""
        p = np.asarray(points, dtype=np.float64)
        lab = np.asarray(labels)
        tex = room_texture(p, self.seed * 7919 + 11)
        x0, x1, y0, y1, z0, z1 = self.bounds
        base = np.empty((p.shape[0], 3))
        lo = np.empty(p.shape[0])
        base[:] = (210.0, 196.0, 170.0)  # walls
        lo[:] = 0.25
        floor = (lab <= 0) & (p[:, 2] < z0 + 1e-3)
        ceiling = (lab <= 0) & (p[:, 2] > z1 - 1e-3)
        base[floor] = (120.0, 128.0, 150.0)
        base[ceiling] = (235.0, 235.0, 230.0)
        lo[ceiling] = 0.55
        parts = np.array(("none",) + self.parts)
        kind = parts[np.clip(lab, 0, None)]
        base[kind == "seat"] = (200.0, 60.0, 50.0)
        base[kind == "back"] = (90.0, 90.0, 170.0)
        base[kind == "post"] = (70.0, 70.0, 70.0)
        return base * (lo + (1.0 - lo) * tex)[:, None]

    # --- internals ---------------------------------------------------------------------------
    def _shell(self, o: np.ndarray, d: np.ndarray):
        x0, x1, y0, y1, z0, z1 = self.bounds
        lo = np.array([x0, y0, z0])
        hi = np.array([x1, y1, z1])
        with np.errstate(divide="ignore", invalid="ignore"):
            t_axes = np.where(d > _EPS, (hi - o) / d, np.where(d < -_EPS, (lo - o) / d, np.inf))
        axis = np.argmin(t_axes, axis=1)
        t = t_axes[np.arange(d.shape[0]), axis]
        sign = -np.sign(d[np.arange(d.shape[0]), axis])
        t = np.where(np.isfinite(t) & (t > 0), t, np.inf)
        return t, axis, sign

    @staticmethod
    def _slab(o: np.ndarray, inv: np.ndarray, boxes: np.ndarray) -> np.ndarray:
        """Entry parameter of rays (K, 3) into boxes (B, 6), (K, B); inf for a miss or for a
        ray that starts inside."""
        t_in = np.full((o.shape[0], boxes.shape[0]), -np.inf)
        t_out = np.full((o.shape[0], boxes.shape[0]), np.inf)
        for k in range(3):
            a = (boxes[None, :, k] - o[:, k, None]) * inv[:, k, None]
            b = (boxes[None, :, k + 3] - o[:, k, None]) * inv[:, k, None]
            np.maximum(t_in, np.minimum(a, b), out=t_in)
            np.minimum(t_out, np.maximum(a, b), out=t_out)
        return np.where((t_out >= t_in) & (t_in > 0), t_in, np.inf)

    @staticmethod
    def _entry_axis(o: np.ndarray, inv: np.ndarray, boxes: np.ndarray) -> np.ndarray:
        """The axis (0, 1, 2) through whose face each ray (K, 3) enters its box (K, 6)."""
        tn = np.minimum((boxes[:, :3] - o) * inv, (boxes[:, 3:] - o) * inv)
        return np.argmax(tn, axis=1)

    def _boxes_hit(self, o, d, t, label, normal, t_max: Optional[float]) -> None:
        with np.errstate(divide="ignore"):
            inv = 1.0 / np.where(np.abs(d) < 1e-15, 1e-15, d)
        limit = t if t_max is None else np.full(t.shape, t_max)

        def near(idx: np.ndarray, box: np.ndarray) -> np.ndarray:
            # Rays of `idx` that enter `box` before what they hit so far, or start inside it.
            tb = self._slab(o[idx], inv[idx], box[None, :])[:, 0]
            inside = np.all((o[idx] >= box[:3]) & (o[idx] <= box[3:]), axis=1)
            return idx[(tb < limit[idx]) | inside]

        every = np.arange(o.shape[0])
        for (start, stop), row_box in zip(self.rows, self._row_boxes):
            cand_row = near(every, row_box)
            for c in range(start, stop, 3):
                if cand_row.size == 0:
                    break
                parts = self.boxes[c : c + 3]
                chair = np.concatenate([parts[:, :3].min(axis=0), parts[:, 3:].max(axis=0)])
                cand = near(cand_row, chair)
                if cand.size == 0:
                    continue
                tb = self._slab(o[cand], inv[cand], parts)
                j = np.argmin(tb, axis=1)
                tj = tb[np.arange(cand.size), j]
                better = tj < np.minimum(t[cand], limit[cand])
                idx = cand[better]
                if idx.size == 0:
                    continue
                jb = j[better]
                a = self._entry_axis(o[idx], inv[idx], parts[jb])
                t[idx] = tj[better]
                label[idx] = c + jb + 1
                normal[idx] = 0.0
                normal[idx, a] = -np.sign(d[idx, a])


def room_scene(
    seed: int = 0,
    *,
    size_m: tuple[float, float, float] = (7.0, 8.0, 3.0),
    rows: int = 5,
    chairs_per_row: int = 9,
) -> RoomScene:
    """Build the room, deterministic by ``seed``.

    Parameters
    ----------
    seed : int
        Seeds the texture and small shifts of the rows and chairs.
    size_m : (width, depth, height)
        The room's inner size, metres: x in [-width/2, width/2], y in [-1, depth - 1], z in
        [0, height].
    rows, chairs_per_row : int
        The chairs: rows about 1 m apart from y = 1.8 m, chairs about 0.62 m apart, each a seat
        (44 x 42 x 6 cm at 42-48 cm), a backrest (44 x 5 x 45 cm) and a post.

    Returns
    -------
    RoomScene
    """
    if isinstance(seed, bool) or not isinstance(seed, (int, np.integer)):
        raise InvalidTypeError(f"`seed` must be an int, got {type(seed).__name__}")
    w, depth, h = (float(v) for v in size_m)
    if not (w > 2 and depth > 4 and h > 1.2 and all(map(math.isfinite, (w, depth, h)))):
        raise InvalidInputError(f"`size_m` must be at least (2, 4, 1.2) metres, got {size_m}")
    for name, v in (("rows", rows), ("chairs_per_row", chairs_per_row)):
        if isinstance(v, bool) or not isinstance(v, (int, np.integer)) or v < 0:
            raise InvalidInputError(f"`{name}` must be an int >= 0, got {v}")
    rng = np.random.default_rng([int(seed), 0x200F])
    bounds = (-w / 2, w / 2, -1.0, depth - 1.0, 0.0, h)
    boxes: list[list[float]] = []
    parts: list[str] = []
    row_ranges: list[tuple[int, int]] = []
    row_boxes: list[np.ndarray] = []
    for r in range(rows):
        y = 1.8 + r * 1.0 + rng.uniform(-0.08, 0.08)
        if y + 0.3 > bounds[3]:
            break
        start = len(boxes)
        x_first = -0.31 * (chairs_per_row - 1) + rng.uniform(-0.1, 0.1)
        for c in range(chairs_per_row):
            x = x_first + 0.62 * c + rng.uniform(-0.03, 0.03)
            yc = y + rng.uniform(-0.03, 0.03)
            if abs(x) + 0.25 > w / 2:
                continue
            boxes.append([x - 0.22, yc - 0.21, 0.42, x + 0.22, yc + 0.21, 0.48])
            parts.append("seat")
            boxes.append([x - 0.22, yc + 0.16, 0.48, x + 0.22, yc + 0.21, 0.93])
            parts.append("back")
            boxes.append([x - 0.04, yc - 0.04, 0.0, x + 0.04, yc + 0.04, 0.42])
            parts.append("post")
        if len(boxes) > start:
            row_ranges.append((start, len(boxes)))
            b = np.array(boxes[start:])
            row_boxes.append(np.concatenate([b[:, :3].min(axis=0), b[:, 3:].max(axis=0)]))
    arr = np.array(boxes, dtype=np.float64).reshape(-1, 6)
    return RoomScene(
        "room",
        int(seed),
        bounds,
        arr,
        tuple(parts),
        tuple(row_ranges),
        np.array(row_boxes).reshape(-1, 6),
    )


# --------------------------------------------------------------------------------------------
# the devices of the co-registration experiment


def _looking_along_y(position, yaw_deg: float, tilt_deg: float) -> np.ndarray:
    """``t_world_camera`` of an OpenCV camera (x right, y down, z forward) at ``position``
    looking along world +y, turned by ``yaw_deg`` about world z (positive: to the left) and
    tilted down by ``tilt_deg``."""
    base = np.array([[1.0, 0.0, 0.0], [0.0, 0.0, 1.0], [0.0, -1.0, 0.0]])  # columns: cam axes
    r = rot_z(math.radians(yaw_deg)) @ base @ rot_x(-math.radians(tilt_deg))
    return rigid(r, position)


@dataclass(frozen=True)
class CoregSimulation:
    """A simulated co-registration experiment: one scan, one device at a known pose.

    Attributes
    ----------
    scene : RoomScene
    scanner : TerrestrialScanner
    scan : ScanGrid
        The reference scan (scanner frame).
    device : str
        ``"kinect"`` or ``"tof"``.
    model : KinectV1 or ToFCamera
        The device model (its pose in ``t_world_kinect`` / ``t_world_tof``).
    intrinsics : Intrinsics
        The device's depth (and intensity) camera.
    t_device_reference : ndarray, (4, 4) float64
        The truth: maps scanner-frame points into the device's camera frame, metres.
    seed : int
    """

    scene: RoomScene
    scanner: TerrestrialScanner
    scan: ScanGrid
    device: str
    model: Union[KinectV1, ToFCamera]
    intrinsics: Intrinsics
    t_device_reference: np.ndarray
    seed: int
    _cache: dict = field(default_factory=dict, repr=False, compare=False)

    @property
    def t_world_device(self) -> np.ndarray:
        """The device's pose in the world, (4, 4)."""
        m = self.model
        return m.t_world_kinect if isinstance(m, KinectV1) else m.t_world_tof

    def _render(self):
        if "render" not in self._cache:
            if isinstance(self.model, KinectV1):
                self._cache["render"] = self.model._render(self.scene, self.seed)
            else:
                self._cache["render"] = self.model._render(self.scene)
        return self._cache["render"]

    def frame(self, index: int = 0):
        """Frame ``index`` of the device (a KinectFrame or a ToFFrame), deterministic by the
        simulation's seed and the index."""
        from .kinect import frame_rng

        render = self._render()
        if isinstance(self.model, KinectV1):
            return self.model._sample(render, frame_rng(self.seed, index), index)
        rng = np.random.default_rng([self.seed, 0x70F, index])
        return self.model._sample(render, rng, index)

    def frames(self, count: int) -> Iterator[Any]:
        """``count`` successive frames."""
        for i in range(int(count)):
            yield self.frame(i)

    def intensity_image(self, index: int = 0) -> np.ndarray:
        """The device's passive intensity image, (H, W) uint8: the Kinect's registered RGB in
        grey, or the ToF camera's passive intensity."""
        f = self.frame(index)
        if isinstance(self.model, KinectV1):
            rgb = f.rgb.astype(np.float64)
            grey = rgb @ np.array([0.299, 0.587, 0.114])
        else:
            grey = f.intensity.astype(np.float64) * 255.0
        return np.clip(np.rint(grey), 0, 255).astype(np.uint8)

    def depth_mm(self, index: int = 0) -> np.ndarray:
        """Frame ``index``'s z-depth as a 16-bit image in millimetres, 0 = invalid."""
        f = self.frame(index)
        d = np.where(f.depth > 0, f.depth.astype(np.float64) * 1000.0, 0.0)
        return np.clip(np.rint(d), 0, 65535).astype(np.uint16)


def coreg_simulation(
    seed: int = 0,
    device: str = "kinect",
    *,
    scene: Optional[RoomScene] = None,
    step_deg: float = 0.14,
    sigma_range_m: float = 0.002,
    kinect: Optional[KinectV1] = None,
    tof: Optional[ToFCamera] = None,
) -> CoregSimulation:
    """The room scanned by a TLS and seen by a Kinect or a ToF camera at known poses.

    Parameters
    ----------
    seed : int
        Seeds the room, the device's pose (a few cm and degrees around its nominal one), the
        scan's noise and the frames.
    device : {"kinect", "tof"}
    scene : RoomScene, optional
        Default ``room_scene(seed)``.
    step_deg : float
        The scanner's angular grid step (default 0.14, the paper's HDS6000 setting).
    sigma_range_m : float
        The scanner's range noise (default 2 mm).
    kinect, tof : KinectV1 or ToFCamera, optional
        A device model to use instead of the default (its pose is replaced by the simulated
        one). The default ToF camera runs at 10 MHz (15 m unambiguous range) with a lower
        amplitude threshold, standing in for the paper's hardware unwrapping at 18 and 21 MHz.

    Returns
    -------
    CoregSimulation
    """
    if device not in ("kinect", "tof"):
        raise InvalidInputError(f"`device` must be 'kinect' or 'tof', got {device!r}")
    if isinstance(seed, bool) or not isinstance(seed, (int, np.integer)):
        raise InvalidTypeError(f"`seed` must be an int, got {type(seed).__name__}")
    seed = int(seed)
    room = scene if scene is not None else room_scene(seed)
    rng = np.random.default_rng([seed, 0xC0E6])
    # The scanner: 1.5 m above the floor at the front, its x axis (azimuth 0) along world +y.
    t_ws = rigid(np.array([[0.0, -1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 1.0]]), [0.0, 0.0, 1.5])
    scanner = TerrestrialScanner(
        t_world_scanner=t_ws,
        azimuth_deg=(-40.0, 40.0),
        elevation_deg=(-38.0, 22.0),
        step_deg=step_deg,
        sigma_range_m=sigma_range_m,
    )
    scan = scanner.scan(room, seed=seed)
    side = 0.35 if device == "kinect" else -0.35
    pos = [
        side + rng.uniform(-0.05, 0.05),
        0.1 + rng.uniform(-0.05, 0.05),
        1.3 + rng.uniform(-0.05, 0.05),
    ]
    yaw = float(rng.uniform(-4.0, 4.0)) - 4.0 * np.sign(side)
    tilt = float(rng.uniform(8.0, 14.0))
    t_wd = _looking_along_y(pos, yaw, tilt)
    model: Union[KinectV1, ToFCamera]
    if device == "kinect":
        model = replace(kinect or KinectV1(), t_world_kinect=t_wd)
        intr = model.intrinsics
    else:
        base = tof or ToFCamera(modulation_hz=10e6, min_amplitude=0.003)
        model = replace(base, t_world_tof=t_wd)
        intr = model.intrinsics
    t_dr = invert(t_wd) @ t_ws
    return CoregSimulation(room, scanner, scan, device, model, intr, t_dr, seed)


def write_coreg_inputs(
    out_dir: Union[str, Path],
    *,
    device: str = "kinect",
    seed: int = 0,
    frames: int = 100,
    simulation: Optional[CoregSimulation] = None,
) -> dict[str, Path]:
    """Write a simulated experiment as the files the commands read.

    Writes, in ``out_dir``: ``scan.ptx`` (the reference scan), ``intensity.png`` (the device's
    intensity image, 8-bit), ``intrinsics.json`` (the device's), ``depth/frame_0000.png`` ...
    (``frames`` 16-bit depth images in millimetres, 0 invalid) and ``truth.json``
    (``t_device_reference`` and the simulation's noise settings). Every file is written
    atomically.

    Returns
    -------
    dict of str -> Path
        ``reference``, ``intensity``, ``intrinsics``, ``frames`` (the folder), ``truth``.
    """
    from .. import io
    from ..ptx import write_ptx
    from ..report import write_json

    sim = simulation if simulation is not None else coreg_simulation(seed, device)
    out = Path(out_dir)
    paths = {
        "reference": write_ptx(out / "scan.ptx", sim.scan),
        "intensity": io.write_png(out / "intensity.png", sim.intensity_image(0)),
        "intrinsics": write_json(out / "intrinsics.json", sim.intrinsics.to_dict()),
    }
    depth_dir = out / "depth"
    for i in range(int(frames)):
        io.write_png(depth_dir / f"frame_{i:04d}.png", sim.depth_mm(i))
    paths["frames"] = depth_dir
    m = sim.model
    noise: dict[str, Any] = (
        {"sigma_disparity": m.sigma_disparity, "disparity_a": m.disparity_a}
        if isinstance(m, KinectV1)
        else {"sigma_m": m.sigma_m, "offset_m": m.offset_m}
    )
    paths["truth"] = write_json(
        out / "truth.json",
        {
            "device": sim.device,
            "seed": sim.seed,
            "t_device_reference": sim.t_device_reference,
            "scanner_sigma_range_m": sim.scanner.sigma_range_m,
            "device_noise": noise,
        },
    )
    return paths
