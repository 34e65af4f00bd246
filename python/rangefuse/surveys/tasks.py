"""The survey's per-pair tasks: one pair fused, two pairs' fused clouds registered.

Each task reads its inputs from files and writes its large result to a file, returning only a
small record: a worker holds one pair at a time, and the scheduler moves kilobytes per task.
The tasks are deterministic (seeded RANSAC, thread-count-independent core), so a task that a
dead worker left unfinished and Dask ran again gives the same record and the same file (each
file is written under a temporary name and renamed: a half-written file never appears).
"""

from __future__ import annotations

import dataclasses
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Dict, List, Optional, Tuple

import numpy as np

from ..errors import RangefuseError
from ..fusion.global_registration import yaw_offset
from ..geometry import apply_transform, voxel_downsample
from ..io import atomic_path, unit_scale
from .inputs import read_cloud
from .pairs import PairSpec
from .tiles import _peak_rss_mb

#: Pair statuses: fused and trusted; fused but failing the trust check; not fused at all.
TRUSTED, UNTRUSTED, FAILED = "trusted", "untrusted", "failed"


@dataclass
class PairOutcome:
    """What fusing one pair gave (the fused points themselves are in ``path``).

    Attributes
    ----------
    index : int
    name : str
    status : str
        ``"trusted"``, ``"untrusted"`` (the trust check failed: left out of the site) or
        ``"failed"`` (an input could not be read or fused: left out).
    reasons : list of str
        Why not trusted, or the error.
    path : str
        The fused points (NPZ: ``points`` (M, 3) float64 in the pair's ground frame, metres;
        ``sigma_m`` (M,); ``source`` (M,) uint8); empty unless trusted.
    t_ground_kinect : (4, 4) list or None
    bounds : (xmin, ymin, xmax, ymax) or None
        The fused points' x-y bounds in the ground frame, metres.
    points : int
    trust : dict
        The trust check's numbers (fitness, overlap, rmse_m, ...).
    timings_s : dict
        The fusion's stages, and ``read`` for the inputs.
    peak_rss_mb : float
    """

    index: int
    name: str
    status: str
    reasons: List[str]
    path: str = ""
    t_ground_kinect: Optional[list] = None
    bounds: Optional[Tuple[float, float, float, float]] = None
    points: int = 0
    trust: Dict[str, Any] = field(default_factory=dict)
    timings_s: Dict[str, float] = field(default_factory=dict)
    peak_rss_mb: float = float("nan")


def _trust_numbers(trust: Any) -> Dict[str, Any]:
    return {
        k: (bool(v) if isinstance(v, (bool, np.bool_)) else float(v))
        for k, v in dataclasses.asdict(trust).items()
        if k not in ("reasons",) and isinstance(v, (bool, int, float, np.bool_, np.floating))
    }


def fuse_pair(spec: PairSpec, config: Any, scratch: str) -> PairOutcome:
    """Fuse one pair; write its fused points (ground frame) to ``scratch/pair-<index>.npz``.

    Untrusted alignments are fused with a warning (``align.on_untrusted = "warn"``) and
    reported as ``"untrusted"``; any rangefuse error (an unreadable file, a degenerate input)
    is reported as ``"failed"`` with its message. Neither stops the survey.
    """
    import warnings

    from ..fusion import fuse

    out = PairOutcome(spec.index, spec.name, FAILED, [])
    t0 = time.perf_counter()
    try:
        scale = unit_scale(spec.units, "units")
        kinect = read_cloud(spec.kinect) * scale
        laser = read_cloud(spec.laser) * scale
        read_s = time.perf_counter() - t0
        cfg = config.replace(**{"align.on_untrusted": "warn"})
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            result = fuse(kinect, laser, cfg)
        del kinect, laser
    except (RangefuseError, OSError, ValueError) as exc:
        out.reasons = [f"{type(exc).__name__}: {exc}"]
        out.peak_rss_mb = _peak_rss_mb()
        return out
    out.timings_s = {"read": read_s, **{k: float(v) for k, v in result.timings_s.items()}}
    out.trust = _trust_numbers(result.trust)
    out.t_ground_kinect = result.t_ground_kinect.tolist()
    out.points = int(len(result.points))
    out.peak_rss_mb = _peak_rss_mb()
    if not result.trust.trusted:
        out.status, out.reasons = UNTRUSTED, list(result.trust.reasons)
        return out
    pg = apply_transform(result.t_ground_kinect, result.points)
    path = Path(scratch) / f"pair-{spec.index:06d}.npz"
    path.parent.mkdir(parents=True, exist_ok=True)
    with atomic_path(path) as tmp, open(tmp, "wb") as fh:
        np.savez(fh, points=pg, sigma_m=result.sigma_m, source=result.source)
    out.status, out.path = TRUSTED, str(path)
    lo, hi = pg[:, :2].min(axis=0), pg[:, :2].max(axis=0)
    out.bounds = (float(lo[0]), float(lo[1]), float(hi[0]), float(hi[1]))
    return out


@dataclass
class EdgeOutcome:
    """A registration of pair ``j``'s fused cloud onto pair ``i``'s (ground frames).

    Attributes
    ----------
    i, j : int
        Pair indices.
    ok : bool
    t_i_j : (4, 4) list or None
        Maps pair ``j``'s ground frame into pair ``i``'s.
    fitness, rmse_m : float
    error : str
    seconds : float
    """

    i: int
    j: int
    ok: bool
    t_i_j: Optional[list] = None
    fitness: float = float("nan")
    rmse_m: float = float("nan")
    error: str = ""
    seconds: float = 0.0


#: Two elevation-image hypotheses scoring within this share of each other, but placing the
#: clouds apart, leave the overlap ambiguous (repetitive relief): no edge.
MAX_AMBIGUITY = 0.9
#: The least share of the source's points that ICP pairs with the target (the overlap).
MIN_FITNESS = 0.3


def _levelled_start(target: np.ndarray, source: np.ndarray) -> Tuple[np.ndarray, str]:
    """The yaw and x-y offset between two levelled clouds (both in ground frames: z up, the
    ground at z = 0) from the core's elevation-image registration (masked NCC over a yaw
    sweep), as a 4x4 start; and why it cannot be vouched for ("" when it can)."""
    from .. import _core

    hyp = np.asarray(_core.register_elevation(target, source))
    if hyp.size == 0:
        return np.eye(4), "the elevation images do not overlap"
    yaw, dx, dy = hyp[0, :3]
    t = yaw_offset(yaw, dx, dy)
    for other in hyp[1:]:
        apart = np.hypot(other[1] - dx, other[2] - dy) > 0.05 or abs(
            np.angle(np.exp(1j * (other[0] - yaw)))
        ) > np.radians(5)
        if apart and other[5] > MAX_AMBIGUITY * hyp[0, 5]:
            return t, (
                f"ambiguous: two placements {np.hypot(other[1] - dx, other[2] - dy):.3f} m apart "
                f"score {hyp[0, 5]:.3f} and {other[5]:.3f} (repetitive relief)"
            )
    return t, ""


def register_edge(i: int, path_i: str, j: int, path_j: str, voxel_m: float) -> EdgeOutcome:
    """Register pair ``j``'s fused points onto pair ``i``'s (both in their ground frames).

    The global step is the core's elevation-image registration of the two levelled clouds
    (yaw and x-y offset; the ground frames leave no other freedom but the small tilt of each
    fitted plane), refused when ambiguous; then point-to-plane ICP on ``voxel_m`` voxel means
    refines all six degrees of freedom, and its fitness must reach :data:`MIN_FITNESS`.
    """
    from ..registration import icp

    t0 = time.perf_counter()
    try:
        with np.load(path_i) as a, np.load(path_j) as b:
            target = voxel_downsample(a["points"], voxel_m)
            source = voxel_downsample(b["points"], voxel_m)
        start, why = _levelled_start(target, source)
        if why:
            return EdgeOutcome(i, j, False, error=why, seconds=time.perf_counter() - t0)
        gates = [4 * voxel_m, 2 * voxel_m]
        res = icp(source, target, init=start, max_correspondence_distance=gates,
                  voxel_sizes=[2 * voxel_m, voxel_m], max_iterations=50)  # fmt: skip
    except RangefuseError as exc:
        return EdgeOutcome(i, j, False, error=str(exc), seconds=time.perf_counter() - t0)
    if res.fitness < MIN_FITNESS:
        return EdgeOutcome(
            i, j, False, fitness=float(res.fitness), rmse_m=float(res.rmse),
            error=f"ICP pairs {100 * res.fitness:.0f}% of the points "
            f"(min {100 * MIN_FITNESS:.0f}%)",
            seconds=time.perf_counter() - t0,
        )  # fmt: skip
    return EdgeOutcome(
        i, j, True, np.asarray(res.t_target_source).tolist(), float(res.fitness),
        float(res.rmse), seconds=time.perf_counter() - t0,
    )  # fmt: skip


__all__ = ["FAILED", "TRUSTED", "UNTRUSTED", "EdgeOutcome", "PairOutcome", "fuse_pair",
           "register_edge"]  # fmt: skip
