"""Shared pieces of the rangefuse benchmarks: inputs, ground truth, timing, machine description.

Nothing here imports the test suite: the bunny loader is a small copy of the one in
``tests/conftest.py`` (same pose convention, see ``tests/data/SOURCE.md``).
"""

from __future__ import annotations

import contextlib
import importlib
import importlib.metadata
import os
import platform
import statistics
import sys
import tempfile
import time
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
DATA = ROOT / "tests" / "data"


# --------------------------------------------------------------------------------------------
# Rigid transforms and their errors
# --------------------------------------------------------------------------------------------


def rotation_about(axis: np.ndarray, angle_rad: float) -> np.ndarray:
    """The 3x3 rotation of ``angle_rad`` about ``axis`` (Rodrigues' formula)."""
    k = np.asarray(axis, dtype=float)
    k = k / np.linalg.norm(k)
    kx = np.array([[0.0, -k[2], k[1]], [k[2], 0.0, -k[0]], [-k[1], k[0], 0.0]])
    return np.eye(3) + np.sin(angle_rad) * kx + (1.0 - np.cos(angle_rad)) * (kx @ kx)


def rigid(r: np.ndarray, t: np.ndarray) -> np.ndarray:
    """The 4x4 transform ``[r | t]``."""
    m = np.eye(4)
    m[:3, :3] = r
    m[:3, 3] = t
    return m


def transform_points(t: np.ndarray, p: np.ndarray) -> np.ndarray:
    """``t`` (4x4) applied to ``(N, 3)`` points."""
    return p @ t[:3, :3].T + t[:3, 3]


def transform_error(t_est: np.ndarray, t_true: np.ndarray) -> tuple[float, float]:
    """(rotation error in degrees, translation error in data units) of ``t_est`` vs ``t_true``."""
    d = np.linalg.inv(t_true) @ np.asarray(t_est, dtype=float)
    c = np.clip((np.trace(d[:3, :3]) - 1.0) / 2.0, -1.0, 1.0)
    return float(np.degrees(np.arccos(c))), float(np.linalg.norm(d[:3, 3]))


# --------------------------------------------------------------------------------------------
# Inputs
# --------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class RegistrationPair:
    """A source and a target cloud and the true ``t_target_source`` (source -> target frame)."""

    name: str
    source: np.ndarray
    target: np.ndarray
    t_target_source: np.ndarray
    max_correspondence_distance: float
    description: str


# The terrain: a 3 m x 3 m patch of rough ground (long waves plus a 1/f spectrum of short
# waves, about 1 cm rms) with boxes standing on it, sampled from above (a 2.5D height field:
# no points on the box walls, as an overhead scanner sees it).
TERRAIN_HALF_EXTENT_M = 1.5
TERRAIN_NOISE_M = 0.002
TERRAIN_ROTATION_DEG = 5.0
TERRAIN_ROTATION_AXIS = (0.3, -0.2, 1.0)
TERRAIN_TRANSLATION_M = (0.05, -0.03, 0.02)
TERRAIN_MAX_CORRESPONDENCE_M = 0.2
TERRAIN_SEED = 20261214


class Terrain:
    """A seeded height field z = f(x, y) in metres: rough ground plus boxes."""

    def __init__(self, seed: int = TERRAIN_SEED) -> None:
        rng = np.random.default_rng(seed)
        # Short waves: 24 plane waves, wavelengths 5 cm - 60 cm, amplitude ~ wavelength (1/f).
        n_waves = 24
        self._wl = rng.uniform(0.05, 0.6, n_waves)
        theta = rng.uniform(0.0, np.pi, n_waves)
        self._kx = 2 * np.pi / self._wl * np.cos(theta)
        self._ky = 2 * np.pi / self._wl * np.sin(theta)
        self._phase = rng.uniform(0.0, 2 * np.pi, n_waves)
        self._amp = 0.012 * self._wl / self._wl.max()
        # Boxes: centre, half sizes, yaw, height above the ground at the centre.
        n_boxes = 14
        self._bc = rng.uniform(-1.3, 1.3, (n_boxes, 2))
        self._bh = rng.uniform(0.05, 0.25, (n_boxes, 2))
        self._byaw = rng.uniform(0.0, np.pi, n_boxes)
        self._bz = rng.uniform(0.05, 0.3, n_boxes)

    def ground(self, x: np.ndarray, y: np.ndarray) -> np.ndarray:
        z = 0.15 * np.sin(0.9 * x + 0.3) * np.cos(0.7 * y) + 0.05 * np.sin(2.3 * x + 1.1 * y)
        for kx, ky, ph, a in zip(self._kx, self._ky, self._phase, self._amp):
            z += a * np.sin(kx * x + ky * y + ph)
        return z

    def height(self, x: np.ndarray, y: np.ndarray) -> np.ndarray:
        z = self.ground(x, y)
        for (cx, cy), (hx, hy), yaw, h in zip(self._bc, self._bh, self._byaw, self._bz):
            c, s = np.cos(yaw), np.sin(yaw)
            u = c * (x - cx) + s * (y - cy)
            v = -s * (x - cx) + c * (y - cy)
            inside = (np.abs(u) <= hx) & (np.abs(v) <= hy)
            top = float(self.ground(np.array([cx]), np.array([cy]))[0]) + h
            z = np.where(inside, np.maximum(z, top), z)
        return z

    def sample(self, n: int, rng: np.random.Generator, noise_m: float) -> np.ndarray:
        """``n`` points uniform in x-y over the patch, with isotropic Gaussian noise."""
        xy = rng.uniform(-TERRAIN_HALF_EXTENT_M, TERRAIN_HALF_EXTENT_M, (n, 2))
        p = np.column_stack([xy, self.height(xy[:, 0], xy[:, 1])])
        return p + rng.normal(0.0, noise_m, p.shape)


def terrain_truth() -> np.ndarray:
    """The true ``t_target_source`` of the terrain pair."""
    r = rotation_about(np.array(TERRAIN_ROTATION_AXIS), np.radians(TERRAIN_ROTATION_DEG))
    return rigid(r, np.array(TERRAIN_TRANSLATION_M))


def terrain_pair(n: int, seed: int = TERRAIN_SEED) -> RegistrationPair:
    """Source and target sampled independently (``n`` points each) from the same terrain.

    The source is expressed in its own frame: ``p_source = inv(t_target_source) p_target``.
    """
    terrain = Terrain(seed)
    rng = np.random.default_rng(seed + n)
    target = terrain.sample(n, rng, TERRAIN_NOISE_M)
    source_in_target = terrain.sample(n, rng, TERRAIN_NOISE_M)
    t_true = terrain_truth()
    source = transform_points(np.linalg.inv(t_true), source_in_target)
    desc = (
        f"terrain {n // 1000}k: 3 m x 3 m rough ground + 14 boxes, source and target sampled "
        f"independently, {TERRAIN_NOISE_M * 1e3:.0f} mm noise, true motion "
        f"{TERRAIN_ROTATION_DEG:g} deg and "
        f"({', '.join(f'{v * 100:g}' for v in TERRAIN_TRANSLATION_M)}) cm"
    )
    return RegistrationPair(
        f"terrain-{_size_label(n)}", source, target, t_true, TERRAIN_MAX_CORRESPONDENCE_M, desc
    )


def load_bunny(name: str) -> tuple[np.ndarray, np.ndarray]:
    """Points of scan ``name`` (e.g. "bun045") and its pose ``t_ref_scan`` (4x4, into bun000)."""
    from rangefuse import io as rio

    pts = rio.read_points(DATA / f"{name}.ply").points
    return pts, rio.read_stanford_conf(DATA / "bun.conf")[name]


BUNNY_MAX_CORRESPONDENCE_M = 0.01


def bunny_pair() -> RegistrationPair:
    """bun045 (source) onto bun000 (target), from the identity; truth from bun.conf."""
    src, t_ref_src = load_bunny("bun045")
    tgt, t_ref_tgt = load_bunny("bun000")
    t_true = np.linalg.inv(t_ref_tgt) @ t_ref_src
    desc = (
        f"bunny: bun045 ({len(src)} pts) onto bun000 ({len(tgt)} pts) from the identity "
        f"(true motion {transform_error(np.eye(4), t_true)[0]:.1f} deg)"
    )
    return RegistrationPair("bunny", src, tgt, t_true, BUNNY_MAX_CORRESPONDENCE_M, desc)


def _size_label(n: int) -> str:
    if n >= 1_000_000 and n % 1_000_000 == 0:
        return f"{n // 1_000_000}M"
    if n >= 1000 and n % 1000 == 0:
        return f"{n // 1000}k"
    return str(n)


# --------------------------------------------------------------------------------------------
# Timing
# --------------------------------------------------------------------------------------------


@dataclass
class Entry:
    """One library's way of doing one case: ``run()`` returns a dict of outcomes."""

    library: str
    run: Callable[[], dict[str, Any]] | None
    skip_reason: str = ""
    times_s: list[float] = field(default_factory=list)
    outcome: dict[str, Any] = field(default_factory=dict)
    stages: list[dict[str, float]] = field(default_factory=list)
    failure: str = ""

    @property
    def median_s(self) -> float:
        return statistics.median(self.times_s) if self.times_s else float("nan")


def run_alternated(entries: list[Entry], repeats: int) -> None:
    """Run the entries in turn, A B C A B C ..., ``repeats`` rounds; keep the first outcome.

    Alternation spreads the slow drifts of a shared 2-core machine over every library instead
    of charging them to whichever ran last. A failed run (exception) is recorded, not raised.
    """
    for _ in range(repeats):
        for e in entries:
            if e.run is None or e.failure:
                continue
            try:
                t0 = time.perf_counter()
                out = e.run()
                dt = time.perf_counter() - t0
            except Exception as exc:  # noqa: BLE001 - a peer or kernel failing is a result
                if isinstance(exc, NotImplementedError):
                    e.failure = "not implemented yet in this build"
                else:
                    e.failure = f"{type(exc).__name__}: {exc}"[:160]
                continue
            e.times_s.append(dt)
            if out and "stages" in out:
                e.stages.append(out.pop("stages"))
            if not e.outcome:
                e.outcome = out or {}


@contextlib.contextmanager
def capture_fd_stdout() -> Iterator[list[str]]:
    """Capture what C/C++ code writes to file descriptor 1 (Open3D's logger prints there)."""
    sink: list[str] = []
    sys.stdout.flush()
    saved = os.dup(1)
    with tempfile.TemporaryFile() as tmp:
        os.dup2(tmp.fileno(), 1)
        try:
            yield sink
        finally:
            sys.stdout.flush()
            os.dup2(saved, 1)
            os.close(saved)
            tmp.seek(0)
            sink.append(tmp.read().decode(errors="replace"))


# --------------------------------------------------------------------------------------------
# Machine and libraries
# --------------------------------------------------------------------------------------------


def optional_import(name: str) -> tuple[Any | None, str]:
    """(module, "") or (None, why it could not be imported)."""
    try:
        return importlib.import_module(name), ""
    except Exception as exc:  # noqa: BLE001 - ImportError, OSError, AttributeError
        return None, f"{name} not importable ({type(exc).__name__}: {str(exc)[:80]})"


def dist_version(name: str) -> str:
    try:
        return importlib.metadata.version(name)
    except importlib.metadata.PackageNotFoundError:
        return "not installed"


def cpu_model() -> str:
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or "unknown"


def blas_description() -> str:
    """numpy's BLAS and the kernel it runs (OPENBLAS_CORETYPE can force a slower one)."""
    try:
        from threadpoolctl import threadpool_info

        for info in threadpool_info():
            if info.get("user_api") == "blas" and "numpy" in info.get("filepath", ""):
                return (
                    f"{info.get('internal_api')} {info.get('version')} ({info.get('architecture')})"
                )
    except ImportError:
        pass
    return "unknown BLAS"


def elf_section_names(data: bytes) -> list[str]:
    """Section names of a little-endian ELF64 file (empty if it is not one)."""
    import struct

    if data[:4] != b"\x7fELF" or data[4] != 2 or data[5] != 1:
        return []
    shoff = struct.unpack_from("<Q", data, 0x28)[0]
    shentsize, shnum, shstrndx = struct.unpack_from("<HHH", data, 0x3A)
    str_hdr = shoff + shstrndx * shentsize
    str_off = struct.unpack_from("<Q", data, str_hdr + 0x18)[0]
    names = []
    for i in range(shnum):
        name_off = struct.unpack_from("<I", data, shoff + i * shentsize)[0]
        end = data.index(b"\0", str_off + name_off)
        names.append(data[str_off + name_off : end].decode(errors="replace"))
    return names


def rangefuse_build() -> str:
    """'release build' or 'debug build' of the compiled core, read off its ELF sections.

    Cargo's dev profile keeps DWARF sections (`.debug_info`); the release profile drops them.
    """
    try:
        import rangefuse._core as core

        names = elf_section_names(Path(core.__file__).read_bytes())
    except (ImportError, OSError, AttributeError) as exc:
        return f"unknown build ({type(exc).__name__})"
    if not names:
        return "unknown build (not ELF64)"
    return "debug build (has .debug_info)" if ".debug_info" in names else "release build"


def machine_line(threads: int) -> str:
    env = ", ".join(
        f"{k}={os.environ[k]}" for k in ("OPENBLAS_CORETYPE", "OPENBLAS_L2_SIZE") if k in os.environ
    )
    libs = ", ".join(
        f"{n} {dist_version(n)}"
        for n in ("rangefuse", "open3d", "small_gicp", "scipy", "scikit-learn", "numpy")
    )
    return (
        f"machine: nproc={os.cpu_count()}, CPU {cpu_model()}, Python {platform.python_version()}; "
        f"{libs}; rangefuse {rangefuse_build()}; numpy BLAS {blas_description()}"
        f"{'; ' + env if env else '; OPENBLAS_CORETYPE unset'}; threads={threads}"
    )
