"""Stage 6, the trust check: whether the alignment can be vouched for, and why not."""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any, List, Optional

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
        Share of laser points with a Kinect point within max(3 RMS errors, 2 grid cells).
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
    """

    trusted: bool
    reasons: List[str]
    fitness: float
    fine_fitness: float
    overlap: float
    rmse_m: float
    converged: bool
    scale_ratio: float


def check_trust(
    frame: KinectFrame,
    laser_kinect: np.ndarray,
    laser_ground: np.ndarray,
    laser_cells: np.ndarray,
    icp_res: Any,
    scale_ratio: float,
    cfg: FusionConfig,
    window: Optional[WindowRefinement] = None,
) -> TrustVerdict:
    """Whether the alignment can be trusted: converged, a small RMS error, most laser points
    (and most of its raised ones) on the Kinect's surface, and the laser's footprint on the
    Kinect's.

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
    # Fitness measured the same way whichever way ICP ran: the share of laser points with a
    # Kinect point within max(3 of ICP's RMS errors, the point pairs' scale, 2 grid cells).
    tree = frame.tree
    tol = max(3.0 * float(icp_res.rmse), 2.0 * cfg.fine.cell_m)
    sub = laser_kinect[:: max(1, len(laser_kinect) // 50000)]
    d, _ = tree.query(sub, num_threads=cfg.num_threads)
    fitness = float(np.mean(d < tol))
    if fitness < a.min_fitness:
        reasons.append(f"fitness {fitness:.2f} < {a.min_fitness}")
    kin_cells = frame.occupied
    las_cells = frame.grid.count(laser_cells) > 0
    n_las_cells = max(1, int(las_cells.sum()) + int(np.any(laser_cells < 0)))
    overlap = float((las_cells & kin_cells).sum()) / n_las_cells
    if overlap < a.min_overlap:
        reasons.append(f"the clouds barely overlap ({100 * overlap:.0f}% of the laser's footprint)")
    fine_fitness = math.nan
    if cfg.fine.method == "elevation":
        raised = laser_ground[:, 2] > cfg.fine.threshold_m
        if raised.sum() >= 10:
            sub = laser_kinect[raised][:: max(1, int(raised.sum()) // 20000)]
            d, _ = tree.query(sub, num_threads=cfg.num_threads)
            fine_fitness = float(np.mean(d < tol))
            if fine_fitness < a.min_fine_fitness:
                reasons.append(
                    f"only {100 * fine_fitness:.0f}% of the laser's raised points meet the "
                    f"Kinect's (min {100 * a.min_fine_fitness:.0f}%): the objects do not line up"
                )
        else:
            reasons.append("the laser scan holds no point above the fine threshold")
    return TrustVerdict(
        not reasons, reasons, fitness, fine_fitness, overlap,
        rmse, converged, float(scale_ratio),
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


__all__ = ["TrustVerdict", "check_trust", "enforce_trust"]
