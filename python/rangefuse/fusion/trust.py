"""Stage 6, the trust check: whether the alignment can be vouched for, and why not.

The measure is geometric: aligned right, the laser's points lie on the Kinect's surface within
the two sensors' noise (:func:`surface_tolerance`), and so do its *raised* points, the objects
above the ground, which are what pins the yaw and the offset down (a laser laid on the wrong
place of a flat ground still meets the Kinect's ground everywhere). :func:`surface_score`
counts both shares; the hypotheses of the global registration are ranked by it.

A good score is not enough: a symmetric or repetitive scene (two like boxes, a ridge) has
several placements that explain the data about as well. So the result must also be a strict
optimum: any start that ICP takes to another placement must leave clearly more of the laser's
points off the Kinect's surface (:func:`ambiguity`). Otherwise the data cannot tell the
placements apart, and the alignment is not vouched for, whatever its own score.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any, List, Optional, Sequence, Tuple

import numpy as np

from ..errors import RegistrationError
from .config import AlignConfig, FusionConfig
from .kinect_frame import KinectFrame
from .window import WindowRefinement


@dataclass(frozen=True)
class TrustVerdict:
    """Whether the alignment can be trusted, and why not.

    Attributes
    ----------
    trusted : bool
    reasons : list of str
        Empty when trusted.
    fitness : float
        Share of laser points with a Kinect point within ``tolerance_m``.
    fine_fitness : float
        The same among laser points above the fine threshold (the objects line up), or NaN.
    overlap : float
        Share of the laser's ground footprint cells that hold Kinect points too.
    rmse_m : float
        The final alignment's RMS error, metres: of the last refinement that ran (the window
        refinement's residual when it applied, else ICP's).
    converged : bool
        Of the last refinement that ran.
    scale_ratio : float
        RMS size of the laser cloud over that of the Kinect cloud (before alignment).
    tolerance_m : float
        The distance within which a laser point meets the Kinect's surface
        (:func:`surface_tolerance`), metres.
    """

    trusted: bool
    reasons: List[str]
    fitness: float
    fine_fitness: float
    overlap: float
    rmse_m: float
    converged: bool
    scale_ratio: float
    tolerance_m: float = math.nan


@dataclass(frozen=True)
class SurfaceScore:
    """How much of the laser meets the Kinect's surface at one alignment.

    Attributes
    ----------
    fitness : float
        Share of the laser's points (up to 20k, evenly spaced) with a Kinect point within the
        tolerance.
    raised : float
        The same among those above the fine threshold in the Kinect's ground frame (NaN when
        fewer than 10 are).
    """

    fitness: float
    raised: float

    @property
    def value(self) -> float:
        """The lower of the two shares (the fitness alone without raised points): what ranks
        hypotheses."""
        return self.fitness if math.isnan(self.raised) else min(self.fitness, self.raised)


def surface_tolerance(frame: KinectFrame, cfg: FusionConfig) -> float:
    """The distance within which an aligned laser point meets the Kinect's surface, metres.

    Three standard deviations of the two sensors' noise combined, the Kinect's measured as the
    RMS distance of its ground inliers from their plane (in any frame, with no range or sensor
    position needed; the model ``kinect_sigma_k_per_m * z^2`` at the median range when the
    plane was not fitted) and the laser's from ``merge.laser_sigma_m``; plus the Kinect's point
    spacing (median nearest-neighbour distance), since its nearest point to a laser point on
    the same surface lies up to about one spacing away.
    """
    sk = float(frame.ground.inlier_rms_m)
    if not math.isfinite(sk):
        z = float(np.median(np.linalg.norm(frame.points[:: max(1, len(frame.points) // 5000)],
                                           axis=1)))  # fmt: skip
        sk = cfg.merge.kinect_sigma_k_per_m * z * z
    sub = frame.points[:: max(1, len(frame.points) // 2000)]
    d, _ = frame.tree.query(sub, k=2, num_threads=cfg.num_threads)
    spacing = float(np.median(np.asarray(d)[:, 1]))
    noise = 3.0 * math.hypot(sk, cfg.merge.laser_sigma_m)
    return math.hypot(noise, spacing)


def surface_score(
    frame: KinectFrame,
    laser: np.ndarray,
    t_kinect_laser: np.ndarray,
    tol_m: float,
    threshold_m: Optional[float],
    num_threads: Optional[int] = None,
) -> SurfaceScore:
    """The :class:`SurfaceScore` of ``laser`` (``(L, 3)`` metres, laser frame) placed by
    ``t_kinect_laser``; ``threshold_m`` the elevation of a raised point (None: no raised
    share)."""
    from ..geometry import apply_transform

    p = apply_transform(t_kinect_laser, laser[:: max(1, len(laser) // 20000)])
    d, _ = frame.tree.query(p, num_threads=num_threads)
    hit = np.asarray(d) < tol_m
    raised = math.nan
    if threshold_m is not None:
        up = apply_transform(frame.t_ground_kinect, p)[:, 2] > threshold_m
        if up.sum() >= 10:
            raised = float(np.mean(hit[up]))
    return SurfaceScore(float(np.mean(hit)), raised)


def ambiguity(best: SurfaceScore, other: SurfaceScore) -> bool:
    """Whether another placement explains the laser about as well as the best one: it must
    leave at least twice the best's share of the laser's points (raised ones where there are)
    off the Kinect's surface, and 5 points in 100 more. (A wrong placement of an asymmetric
    scene misses the parts of the objects that do not overlap their images: tens of percent;
    the best misses the sensors' occlusions and the Kinect's smeared edges, a few.)"""
    miss_b, miss_o = 1.0 - best.value, 1.0 - other.value
    return not (miss_o >= 2.0 * miss_b and miss_o >= miss_b + 0.05)


@dataclass(frozen=True)
class Candidate:
    """A hypothesis of the global registration after ICP's first pass.

    Attributes
    ----------
    name : str
        The hypothesis's name.
    t_kinect_laser : (4, 4) float64
        Where ICP took it.
    score : SurfaceScore
        Its trust measure there.
    """

    name: str
    t_kinect_laser: np.ndarray
    score: SurfaceScore


def placement_distance(a: np.ndarray, b: np.ndarray, centre: np.ndarray) -> Tuple[float, float]:
    """(degrees, metres) between two placements of a cloud: the angle of ``a^-1 b`` and how far
    apart they put the cloud's ``centre`` (``(3,)``, laser frame)."""
    d = np.linalg.inv(a) @ b
    c = float(np.clip((np.trace(d[:3, :3]) - 1.0) / 2.0, -1.0, 1.0))
    moved = (a[:3, :3] @ centre + a[:3, 3]) - (b[:3, :3] @ centre + b[:3, 3])
    return math.degrees(math.acos(c)), float(np.linalg.norm(moved))


#: Two placements are one when they differ by less than this (degrees, metres at the laser's
#: centre): ICP's first pass ends within a few tenths of a degree and millimetres of its
#: basin's optimum; distinct basins of a scene lie an object's size or a symmetry apart.
SAME_PLACEMENT = (1.0, 0.01)


def rival(
    candidates: Sequence[Candidate], chosen: Candidate, centre: np.ndarray
) -> Optional[Candidate]:
    """The best-scored candidate in another placement than ``chosen`` (None when none)."""
    best = None
    for c in candidates:
        deg, dist = placement_distance(c.t_kinect_laser, chosen.t_kinect_laser, centre)
        if deg < SAME_PLACEMENT[0] and dist < SAME_PLACEMENT[1]:
            continue
        if best is None or c.score.value > best.score.value:
            best = c
    return best


def check_trust(
    frame: KinectFrame,
    laser_kinect: np.ndarray,
    laser_ground: np.ndarray,
    laser_cells: np.ndarray,
    icp_res: Any,
    scale_ratio: float,
    cfg: FusionConfig,
    window: Optional[WindowRefinement] = None,
    candidates: Sequence[Candidate] = (),
    chosen: Optional[Candidate] = None,
    laser_centre: Optional[np.ndarray] = None,
) -> TrustVerdict:
    """Whether the alignment can be trusted: converged, a small RMS error, most laser points
    (and most of its raised ones) on the Kinect's surface within the sensors' noise
    (:func:`surface_tolerance`), the laser's footprint on the Kinect's, and no other placement
    that explains the laser about as well (:func:`ambiguity`).

    Parameters
    ----------
    frame : KinectFrame
    laser_kinect, laser_ground : (L, 3) float64, metres
        The aligned laser points in the Kinect frame and in the ground frame.
    laser_cells : (L,) int64
        Their cells on ``frame.grid`` (-1 outside).
    icp_res : IcpResult
        The alignment's last ICP run.
    scale_ratio : float
        The laser's size over the Kinect's (:func:`rangefuse.fusion.inputs.check_scales`).
    cfg : FusionConfig
    window : WindowRefinement, optional
        The window refinement's outcome: when applied, its residual is the alignment's RMS.
    candidates : sequence of Candidate
        Every hypothesis after ICP's first pass (the global registration's), and
    chosen : Candidate, optional
        the one the alignment went on from; with ``laser_centre`` (``(3,)`` metres, laser
        frame), the rival placements are found among ``candidates``.

    Returns
    -------
    TrustVerdict
    """
    a = cfg.align
    reasons = []
    # The last refinement decides: an applied window refinement converged (else it is not
    # kept), and its residual is the alignment's RMS error.
    last = window if window is not None and window.applied else None
    converged = last is not None or bool(icp_res.converged)
    rmse = float(last.rmse_m if last is not None else icp_res.rmse)
    if not converged:
        reasons.append(f"ICP did not converge ({getattr(icp_res, 'stop_reason', '')})")
    if rmse > a.max_rmse_m:
        reasons.append(f"RMS error {1000 * rmse:.1f} mm > {1000 * a.max_rmse_m:.1f} mm")
    tol = surface_tolerance(frame, cfg)
    elevation = cfg.fine.method == "elevation"
    final = surface_score(
        frame, laser_kinect, np.eye(4), tol, cfg.fine.threshold_m if elevation else None,
        cfg.num_threads,
    )  # fmt: skip
    fitness = final.fitness
    if fitness < a.min_fitness:
        reasons.append(
            f"only {100 * fitness:.0f}% of the laser's points lie within {1000 * tol:.1f} mm of "
            f"the Kinect's surface (min {100 * a.min_fitness:.0f}%)"
        )
    kin_cells = frame.occupied
    las_cells = frame.grid.count(laser_cells) > 0
    n_las_cells = max(1, int(las_cells.sum()) + int(np.any(laser_cells < 0)))
    overlap = float((las_cells & kin_cells).sum()) / n_las_cells
    if overlap < a.min_overlap:
        reasons.append(f"the clouds barely overlap ({100 * overlap:.0f}% of the laser's footprint)")
    fine_fitness = final.raised
    if elevation:
        if math.isnan(fine_fitness):
            reasons.append(
                "the laser scan holds no point above the fine threshold: nothing pins its "
                "placement on the ground down"
            )
        elif fine_fitness < a.min_fine_fitness:
            reasons.append(
                f"only {100 * fine_fitness:.0f}% of the laser's raised points meet the "
                f"Kinect's (min {100 * a.min_fine_fitness:.0f}%): the objects do not line up"
            )
    if chosen is not None and laser_centre is not None:
        other = rival(candidates, chosen, laser_centre)
        if other is not None and ambiguity(chosen.score, other.score):
            deg, dist = placement_distance(
                other.t_kinect_laser, chosen.t_kinect_laser, laser_centre
            )
            reasons.append(
                f"ambiguous: the start {other.name!r} lands {deg:.1f} deg / {1000 * dist:.0f} mm "
                f"away, where {100 * (1 - other.score.value):.0f}% of the laser's points miss "
                f"the Kinect's surface against {100 * (1 - chosen.score.value):.0f}% here (a "
                "symmetric or repetitive scene?)"
            )
    return TrustVerdict(
        not reasons, reasons, fitness, fine_fitness, overlap,
        rmse, converged, float(scale_ratio), tol,
    )  # fmt: skip


def enforce_trust(trust: TrustVerdict, cfg: AlignConfig, notes: Any) -> None:
    """An untrusted alignment raises :class:`rangefuse.errors.RegistrationError` (naming its
    reasons), or, with ``cfg.on_untrusted`` = "warn", is noted as a warning on ``notes``."""
    if trust.trusted:
        return
    msg = "the alignment cannot be trusted: " + "; ".join(trust.reasons)
    if cfg.on_untrusted == "raise":
        raise RegistrationError(
            msg + ' (set align.on_untrusted = "warn", --allow-untrusted, to fuse anyway)'
        )
    notes.warn(msg)


__all__ = [
    "SAME_PLACEMENT",
    "Candidate",
    "SurfaceScore",
    "TrustVerdict",
    "ambiguity",
    "check_trust",
    "enforce_trust",
    "placement_distance",
    "rival",
    "surface_score",
    "surface_tolerance",
]
